// The labelling page: show the session's current image, send one answer per
// image, and move on only once the server has confirmed the answer is on disk.
"use strict";

const token = new URLSearchParams(location.search).get("token") || "";
const el = (id) => document.getElementById(id);
let state = null;   // {position, n, done, labeller} as the server last reported it
let busy = true;    // true while a request is out or the next image is loading

function requestId() {
  if (window.crypto && crypto.randomUUID) return crypto.randomUUID();
  return Date.now().toString(36) + Math.random().toString(36).slice(2);
}

async function call(path, body) {
  const init = {headers: {"X-Hangnet-Token": token}, cache: "no-store"};
  if (body) {
    init.method = "POST";
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const data = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(data.error || `HTTP ${response.status}`);
  return data;
}

function showMessage(text) {
  el("message").textContent = text;
  el("message").hidden = !text;
}

function setBusy(value) {
  busy = value;
  for (const id of ["hang", "floor", "undo", "undo-last"]) el(id).disabled = value;
  el("undo").disabled = value || !state || state.position === 0;
}

function render(next) {
  state = next;
  el("progress").textContent = `${state.position} / ${state.n}`;
  el("bar-fill").style.width = `${(100 * state.position) / state.n}%`;
  el("who").textContent = state.labeller ? `Labelling as ${state.labeller}.` : "";
  el("ask").hidden = state.done;
  el("finished").hidden = !state.done;
  if (state.done) {
    el("total").textContent = state.n;
    setBusy(false);
    return;
  }
  const image = el("depth");
  const src = `/api/image/${state.position}.png?token=${encodeURIComponent(token)}`;
  image.onload = () => { setBusy(false); prefetch(state.position + 1); };
  image.onerror = () => showMessage("Could not load the image: is the server still running?");
  if (image.getAttribute("src") === src && image.complete) setBusy(false);
  else image.src = src;
}

function prefetch(position) {
  if (state && position < state.n) {
    new Image().src = `/api/image/${position}.png?token=${encodeURIComponent(token)}`;
  }
}

async function send(path, body) {
  if (busy || !state) return;
  setBusy(true);
  try {
    showMessage("");
    render(await call(path, {...body, request: requestId()}));
  } catch (error) {
    showMessage(`Not saved: ${error.message}. Answers before this one are safe; ` +
                "restart the hangnet command if it stopped, then reload this page.");
    setBusy(false);
  }
}

const answer = (value) => state && !state.done && send("/api/answer", {position: state.position, answer: value});
const undo = () => state && state.position > 0 && send("/api/undo", {position: state.position - 1});

el("hang").addEventListener("click", () => answer("hang"));
el("floor").addEventListener("click", () => answer("floor"));
el("undo").addEventListener("click", undo);
el("undo-last").addEventListener("click", undo);
document.addEventListener("keydown", (event) => {
  if (event.repeat || event.ctrlKey || event.metaKey || event.altKey) return;
  const key = event.key.toLowerCase();
  if (key === "h") answer("hang");
  else if (key === "f") answer("floor");
  else if (key === "u" || key === "backspace") { event.preventDefault(); undo(); }
});

setBusy(true);  // until the first image is in
call("/api/state").then(render).catch((error) => showMessage(`Cannot reach the server: ${error.message}`));
