"""What `hangnet info` says about a dataset, in words: its counts, the config's gist,
its splits, how far its re-drops bear out its labels, and its failures."""

from __future__ import annotations

import numpy as np

from hangnet.data.layout import FORMAT
from hangnet.data.scores import agreement
from hangnet.sim.records import STATUS_FAILED, STATUS_OK

# The config keys `hangnet info` prints, by section.
DESCRIBED = {
    "engine": ("name", "version"),
    "garment": ("kind", "width_m", "height_m", "resolution", "mass_kg"),
    "sampling": ("pin_mean", "pin_std"),  # and pin_min, pin_max where "distribution" is uniform
}


def dataset_info(ds) -> str:
    """What `hangnet info` prints about the dataset `ds` (a `data.dataset.Dataset`):
    counts, hang rate, the config's gist, splits, re-drops, failures."""
    status = ds.status
    s = ds.summary(status)
    c = _described_config(ds)
    cam = ds.attrs["camera"]
    g = c["garment"]
    version = ds.attrs["hangnet_version"]
    fps = 1 / ds.attrs["frame_dt_s"]
    lines = [
        f"dataset   {ds.path}  (hangnet format {FORMAT}, written by {version})",
        f"engine    {c['engine']['name']} {c['engine']['version'] or version}",
        f"samples   {s['n']}  written {s['written']}  ok {s['ok']}  failed {s['failed']}",
        f"hang rate {s['hang_rate']:.1%} of ok samples "
        f"(floor threshold {ds.attrs['floor_threshold_m']} m)",
        f"garment   {_describe_garment(ds, g)}"
        + describe_material_scales(c.get("randomise", {}))
        + describe_garment_scales(c.get("randomise", {})),
        f"pins      {_describe_pins(ds.attrs, c)}",
        f"camera    {cam['width']}x{cam['height']} px, range {cam['max_range_m']} m"
        + describe_camera_moves(c.get("randomise", {})),
        f"frames    {ds.attrs['n_frames']} at {fps:.0f} fps; seed {c['seed']}",
    ]
    if "split" in ds:
        counts = np.bincount(ds["split"][status == STATUS_OK], minlength=3)
        lines.append(f"split     train {counts[0]}  val {counts[1]}  test {counts[2]}")
    if "resim" in ds.attrs and "resim_status" in ds:
        lines += _describe_redrops(ds, status)
    if s["failed"]:
        failed = np.flatnonzero(status == STATUS_FAILED)
        lines.append(
            f"failures  {s['failed']}: samples {', '.join(map(str, failed[:10]))}"
            + (" ..." if len(failed) > 10 else "")
        )
    return "\n".join(lines)


def _describe_garment(ds, g: dict) -> str:
    if g["kind"] == "towel":
        grid = f"{g['resolution'][0]}x{g['resolution'][1]} vertices"
    else:
        grid = f"{ds.group['verts_release'].shape[1]} vertices"
    return f"{g['kind']} {g['width_m']}x{g['height_m']} m, {grid}, {g['mass_kg']} kg"


def _described_config(ds) -> dict:
    """The config as `info` prints it: the stored dict, a full dump of the config,
    where it holds every key printed (no pydantic import); else the validated config."""
    c = ds.attrs["config"]
    try:
        for section, keys in DESCRIBED.items():
            for key in keys:
                c[section][key]  # noqa: B018 - a missing key raises
        c["seed"]  # noqa: B018
    except (KeyError, TypeError):
        c = ds.config.to_dict()
    return c


def _describe_redrops(ds, status: np.ndarray) -> list[str]:
    r = ds.attrs["resim"]
    ok = status == STATUS_OK
    a = agreement(ds["floor"][ok], ds["p_floor_sim"][ok])
    todo = int(((ds["resim_status"] == 0) & ok).sum())
    line = f"re-drops  {r['k']} per sample, {r['sigma_mm']} mm noise"
    if not a:
        return [line + f": none yet ({todo} samples to go)"]
    auc = "n/a" if a["majority_auc"] is None else f"{a['majority_auc']:.3f}"
    return [
        line + f": {a['samples']} samples" + (f" ({todo} to go)" if todo else ""),
        f"          labels kept {a['labels_kept']:.1%}, mixed outcomes {a['mixed']:.1%}; "
        f"majority of re-drops: ROC-AUC {auc}, F1 hanged {a['majority_f1_hanged']:.2f}, "
        f"floor {a['majority_f1_floor']:.2f}",
    ]


def pin_distribution(sampling: dict) -> str:
    """The sampling section's pin distribution in words (a dataset's stored config)."""
    if sampling.get("distribution", "normal") == "uniform":
        return f"uniform in {tuple(sampling['pin_min'])} to {tuple(sampling['pin_max'])} m"
    return f"mean {tuple(sampling['pin_mean'])} m, std {tuple(sampling['pin_std'])} m"


def _describe_pins(attrs, config: dict) -> str:
    """Where the pins were: the config's sampling, or the image planner's views."""
    views = attrs.get("views")
    if views is None:
        return pin_distribution(config["sampling"])
    return (
        f"the image planner's views (hangnet plan-views): {views['trials']} grasps of seed "
        f"{views['seed']}, each at {views['state_model']}'s top {views['m']} release points, "
        f"{views['noise_mm']} mm placement noise"
    )


def describe_camera_moves(randomise: dict) -> str:
    """The config's camera randomisation in words ('' where the camera stays put)."""
    shift = tuple(randomise.get("camera_shift_m", (0.0, 0.0)))
    turn = tuple(randomise.get("camera_turn_deg", (0.0, 0.0)))
    if shift == (0.0, 0.0) and turn == (0.0, 0.0):
        return ""
    return f"; moved per trial: shift {list(shift)} m, turn {list(turn)} deg per axis"


def describe_garment_scales(randomise: dict) -> str:
    """The config's garment size randomisation in words ('' where it is off)."""
    words = {"garment_size_scale": "size", "garment_aspect_scale": "aspect"}
    return _describe_factors(randomise, words, "resized per trial")


def describe_material_scales(randomise: dict) -> str:
    """The config's material randomisation in words ('' where every trial has the
    config's material)."""
    words = {"stretch_compliance_scale": "stretch", "bend_compliance_scale": "bend",
             "friction_scale": "friction", "thickness_scale": "thickness"}  # fmt: skip
    return _describe_factors(randomise, words, "material per trial")


def _describe_factors(randomise: dict, words: dict, lead: str) -> str:
    """'; lead x word [min, max], ...' for the factor ranges `words` that are not
    [1, 1]; '' where all are."""
    ranges = {name: tuple(randomise.get(name, (1.0, 1.0))) for name in words}
    varied = [f"x {words[name]} {list(r)}" for name, r in ranges.items() if r != (1.0, 1.0)]
    return f"; {lead} {', '.join(varied)}" if varied else ""
