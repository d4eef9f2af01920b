"""Pictures of a dataset: depth images with their labels, and CoM trajectories."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hangnet.data.dataset import Dataset  # noqa: E402
from hangnet.data.preprocess import preprocess_depth  # noqa: E402
from hangnet.errors import HangnetError  # noqa: E402
from hangnet.sim.records import STATUS_OK  # noqa: E402

HANG_COLOR, FLOOR_COLOR = "tab:green", "tab:red"


def sample_images(dataset: Dataset, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """The ok samples, a seeded choice of `n` of them (ascending), and their depth
    images [n, H, W] mm."""
    if n < 1:
        raise HangnetError(f"--n must be at least 1 (got {n})")
    ok = np.flatnonzero(dataset.status == STATUS_OK)
    if len(ok) == 0:
        raise HangnetError(f"{dataset.path} has no finished samples to show")
    pick = np.sort(np.random.default_rng(seed).choice(ok, size=min(n, len(ok)), replace=False))
    everything = slice(None)
    depth = dataset.group["depth_mm"].get_orthogonal_selection((pick, everything, everything))
    return ok, pick, depth


def save_figure(fig, out: str | Path) -> Path:
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def show(dataset: Dataset, n: int, out: str | Path, seed: int = 0) -> Path:
    """Write a PNG: `n` depth images (gist_stern) labelled, and every CoM height vs time."""
    ok, pick, depth = sample_images(dataset, n, seed)
    floor = dataset["floor"]
    com = dataset["com"]
    cols = int(np.ceil(np.sqrt(len(pick))))
    rows = int(np.ceil(len(pick) / cols))
    fig = plt.figure(figsize=(2.2 * cols + 6, 2.3 * rows + 0.6))
    grid = fig.add_gridspec(rows, cols + 3)
    for k, i in enumerate(pick):
        ax = fig.add_subplot(grid[k // cols, k % cols])
        ax.imshow(preprocess_depth(depth[k]), cmap="gist_stern", vmin=0, vmax=1)
        label = "floor" if floor[i] else "hanged"
        ax.set_title(f"#{i} {label}", fontsize=8, color=FLOOR_COLOR if floor[i] else HANG_COLOR)
        ax.set_xticks([])
        ax.set_yticks([])
    ax = fig.add_subplot(grid[:, cols:])
    t = np.arange(com.shape[1]) * dataset.attrs["frame_dt_s"]
    for i in ok:
        ax.plot(t, com[i, :, 2], color=FLOOR_COLOR if floor[i] else HANG_COLOR, alpha=0.25, lw=0.8)
    ax.axhline(dataset.attrs["floor_threshold_m"], color="k", ls="--", lw=1, label="T_floor")
    ax.set_xlabel("time after release (s)")
    ax.set_ylabel("centre of mass height (m)")
    hang = 1.0 - floor[ok].mean()
    ax.set_title(f"{len(ok)} trials: hanged (green) {hang:.0%}, floor (red) {1 - hang:.0%}")
    ax.legend(loc="upper right")
    return save_figure(fig, out)


def show_sensor(dataset: Dataset, sensor_name: str, n: int, out: str | Path, seed: int = 0) -> Path:
    """Write a PNG: for `n` samples, the clean depth, the sensor model's, and their
    difference in mm (holes show as the clean depth, in the difference's extremes)."""
    from hangnet.data.sensors import apply_sensor, sensor

    model = sensor(sensor_name)
    _, pick, clean = sample_images(dataset, n, seed)
    noisy = apply_sensor(model, clean, pick, dataset.attrs["camera"], seed=seed)
    fig, axes = plt.subplots(len(pick), 3, figsize=(10, 2.6 * len(pick)), squeeze=False)
    for row, (i, a, b) in enumerate(zip(pick, clean, noisy)):
        diff = b.astype(np.float64) - a.astype(np.float64)
        panels = [(preprocess_depth(a), "gist_stern", (0, 1), f"#{i} clean"),
                  (preprocess_depth(b), "gist_stern", (0, 1), f"{model.name}"),
                  (diff, "coolwarm", (-20, 20), "difference (mm)")]  # fmt: skip
        for ax, (image, cmap, (lo, hi), title) in zip(axes[row], panels):
            shown = ax.imshow(image, cmap=cmap, vmin=lo, vmax=hi)
            ax.set_title(title, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(shown, ax=axes[row, 2], fraction=0.046)
    return save_figure(fig, out)
