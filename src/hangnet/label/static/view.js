// The dataset viewer: one page of sample cards at a time, filtered on the server.
"use strict";

const params = new URLSearchParams(location.search);
const token = params.get("token") || "";
const perPage = params.get("per_page") || "24";  // ?per_page=N in the URL for more or fewer
const el = (id) => document.getElementById(id);
const view = {split: "all", label: "all", page: 1, pages: 1};
let meta = null;

async function get(path) {
  const response = await fetch(path, {headers: {"X-Hangnet-Token": token}, cache: "no-store"});
  const data = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(data.error || `HTTP ${response.status}`);
  return data;
}

const labelName = (floor) => (floor ? "floor" : "hang");

// A small SVG plot of the CoM height against time, with the floor threshold.
function trajectory(comZ, floor) {
  const w = 200, h = 56, top = 1.9, pad = 3;
  const x = (k) => pad + ((w - 2 * pad) * k) / (comZ.length - 1);
  const y = (z) => pad + (h - 2 * pad) * (1 - Math.min(Math.max(z, 0), top) / top);
  const points = comZ.map((z, k) => `${x(k).toFixed(1)},${y(z).toFixed(1)}`).join(" ");
  const t = y(meta.floor_threshold_m).toFixed(1);
  const color = floor ? "var(--floor)" : "var(--hang)";
  const seconds = ((comZ.length - 1) * meta.frame_dt_s).toFixed(1);
  return `<svg viewBox="0 0 ${w} ${h}" preserveAspectRatio="none" role="img"
      aria-label="centre of mass height over ${seconds} s">
    <line class="threshold" x1="0" x2="${w}" y1="${t}" y2="${t}"></line>
    <polyline class="com" points="${points}" stroke="${color}"></polyline></svg>`;
}

function card(sample) {
  const div = document.createElement("div");
  div.className = "card";
  div.dataset.index = sample.index;
  let prediction = "";
  if (sample.p_floor !== null && sample.p_floor !== undefined) {
    const predicted = sample.p_floor > 0.5 ? 1 : 0;
    const wrong = predicted !== sample.floor ? " wrong" : "";
    prediction = `<div class="meta"><span class="index">model P(floor) ${sample.p_floor.toFixed(2)}</span>
      <span class="tag prediction ${labelName(predicted)}${wrong}">${labelName(predicted)}</span></div>`;
  }
  const split = sample.split ? ` · ${sample.split}` : "";
  div.innerHTML = `
    <img loading="lazy" alt="depth image of sample ${sample.index}"
      src="/api/depth/${sample.index}.png?token=${encodeURIComponent(token)}">
    <div class="meta"><span class="index">#${sample.index}${split}</span>
      <span class="tag truth ${labelName(sample.floor)}">${labelName(sample.floor)}</span></div>
    ${prediction}
    ${trajectory(sample.com_z, sample.floor)}`;
  return div;
}

// Filters and paging can fire requests faster than the server answers them;
// only the newest request's answer is drawn, so a late stale one never wins.
let latest = 0;

async function load() {
  const request = ++latest;
  try {
    const query = new URLSearchParams({split: view.split, label: view.label, page: view.page,
                                       per_page: perPage});
    const data = await get(`/api/samples?${query}`);
    if (request !== latest) return;
    view.page = data.page;
    view.pages = data.pages;
    el("grid").replaceChildren(...data.samples.map(card));
    el("empty").hidden = data.total > 0;
    el("count").textContent = `${data.total} samples`;
    el("page").textContent = `${data.page} / ${data.pages}`;
    el("prev").disabled = data.page <= 1;
    el("next").disabled = data.page >= data.pages;
    el("message").hidden = true;
  } catch (error) {
    if (request !== latest) return;
    el("message").textContent = `Cannot load samples: ${error.message}`;
    el("message").hidden = false;
  }
}

function filterChanged() {
  view.split = el("split").value;
  view.label = el("label").value;
  view.page = 1;
  load();
}

el("split").addEventListener("change", filterChanged);
el("label").addEventListener("change", filterChanged);
el("prev").addEventListener("click", () => { view.page -= 1; load(); });
el("next").addEventListener("click", () => { view.page += 1; load(); });
document.addEventListener("keydown", (event) => {
  if (event.target.tagName === "SELECT") return;
  if (event.key === "ArrowLeft" && view.page > 1) { view.page -= 1; load(); }
  if (event.key === "ArrowRight" && view.page < view.pages) { view.page += 1; load(); }
});

get("/api/meta").then((m) => {
  meta = m;
  el("title").textContent = m.dataset;
  document.title = `hangnet · ${m.dataset}`;
  el("split").disabled = !m.has_split;
  el("legend").textContent = m.has_model
    ? "First tag: the truth; second: the model's answer, outlined where it is wrong." : "";
  load();
}).catch((error) => {
  el("message").textContent = `Cannot reach the server: ${error.message}`;
  el("message").hidden = false;
});
