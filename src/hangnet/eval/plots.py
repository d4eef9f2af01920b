"""The report's figures: Fig. 6 (confusion), Figs. 4 and 5 (time sweep), ROC/PR, reliability."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hangnet.eval.metrics import CLASS_NAMES  # noqa: E402

AXES = ("X", "Y", "Z")


def _log_if_wide(ax) -> None:
    """MSE grows from mm² to tens of cm² along the trajectory: log scale when it spans 20x."""
    values = np.concatenate([line.get_ydata() for line in ax.get_lines()] or [np.ones(1)])
    values = values[np.isfinite(values)]
    if len(values) and values.min() > 0 and values.max() / values.min() > 20:
        ax.set_yscale("log")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def confusion_matrices(results: dict[str, dict], path: Path) -> Path:
    """Fig. 6: one panel per classifier; counts with the row (true-class) percentage."""
    fig, axes = plt.subplots(1, len(results), figsize=(3.6 * len(results), 3.4), squeeze=False)
    for ax, (name, m) in zip(axes[0], results.items()):
        cm = np.asarray(m["confusion"], dtype=float)
        rows = cm.sum(1, keepdims=True)
        share = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for i in range(2):
            for j in range(2):
                colour = "white" if share[i, j] > 0.6 else "black"
                ax.text(j, i, f"{int(cm[i, j])}\n{share[i, j]:.0%}", ha="center", va="center",
                        color=colour, fontsize=11)  # fmt: skip
        ax.set_xticks([0, 1], CLASS_NAMES)
        ax.set_yticks([0, 1], CLASS_NAMES)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(name, fontsize=10)
    return _save(fig, path)


def roc_pr_curves(scores: dict[str, tuple[np.ndarray, np.ndarray]], path: Path) -> Path:
    """ROC (floor positive) and precision-recall for the minority class, hanged."""
    from sklearn.metrics import auc, average_precision_score, precision_recall_curve, roc_curve

    fig, (roc, pr) = plt.subplots(1, 2, figsize=(9, 4))
    for name, (floor, p) in scores.items():
        if len(np.unique(floor)) < 2:
            continue
        fpr, tpr, _ = roc_curve(floor, p)
        roc.plot(fpr, tpr, label=f"{name} (AUC {auc(fpr, tpr):.2f})")
        precision, recall, _ = precision_recall_curve(1 - floor, 1 - p)
        ap = average_precision_score(1 - floor, 1 - p)
        pr.step(recall, precision, where="post", label=f"{name} (AP {ap:.2f})")
    roc.plot([0, 1], [0, 1], color="grey", lw=0.8, ls=":")
    roc.set(xlabel="false positive rate (floor)", ylabel="true positive rate (floor)",
            title="ROC", xlim=(0, 1), ylim=(0, 1.01))  # fmt: skip
    hang_rate = 1 - np.mean(next(iter(scores.values()))[0]) if scores else 0
    pr.axhline(hang_rate, color="grey", lw=0.8, ls=":", label=f"chance ({hang_rate:.2f})")
    pr.set(xlabel="recall (hanged)", ylabel="precision (hanged)",
           title="Precision-recall, hanged class", xlim=(0, 1), ylim=(0, 1.01))  # fmt: skip
    for ax in (roc, pr):
        if ax.get_legend_handles_labels()[0]:  # none when no model classifies
            ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    return _save(fig, path)


def reliability(results: dict[str, dict], path: Path) -> Path:
    """Observed floor rate against mean P(floor) per bin, with the bin counts below."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5, 6), sharex=True,
                                      gridspec_kw={"height_ratios": [3, 1]})  # fmt: skip
    top.plot([0, 1], [0, 1], color="grey", lw=0.8, ls=":", label="perfect calibration")
    width = 1.0 / max(1, len(results[next(iter(results))]["reliability"])) / (len(results) + 1)
    for k, (name, m) in enumerate(results.items()):
        bins = [b for b in m["reliability"] if b["count"]]
        conf = [b["mean_p_floor"] for b in bins]
        top.plot(conf, [b["floor_rate"] for b in bins], marker="o",
                 label=f"{name} (ECE {m['ece']:.3f})")  # fmt: skip
        centres = [b["lo"] + (k + 0.5) * width for b in m["reliability"]]
        bottom.bar(centres, [b["count"] for b in m["reliability"]], width=width, label=name)
    top.set(ylabel="observed floor rate", title="Reliability of P(floor)", xlim=(0, 1),
            ylim=(0, 1))  # fmt: skip
    top.legend(fontsize=8)
    top.grid(alpha=0.3)
    bottom.set(xlabel="predicted P(floor)", ylabel="samples")
    bottom.set_yscale("symlog")
    return _save(fig, path)


def time_sweep_mse(sweep: list[dict], multi: dict[str, list[dict]], path: Path) -> Path:
    """Fig. 4: MSE (train, epoch mean) and validation MSE against the time step; test MSE too."""
    fig, ax = plt.subplots(figsize=(6, 4))
    if sweep:
        t = [r["t"] for r in sweep]
        ax.plot(t, [r["train_mse"] for r in sweep], marker="o", label="MSE (train)")
        ax.plot(t, [r["val_mse"] for r in sweep], marker="s", label="val MSE")
        ax.plot(t, [r["test"]["mse"] for r in sweep], marker="^", ls="--", label="test MSE")
    for name, rows in multi.items():
        ax.plot([r["t"] for r in rows], [r["test"]["mse"] for r in rows], ls=":",
                label=f"{name}: test MSE")  # fmt: skip
    ax.set(xlabel="time step t (1/24 s)", ylabel="MSE (m²)", title="MSE against time step")
    _log_if_wide(ax)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def time_sweep_axes(sweep: list[dict], multi: dict[str, list[dict]], path: Path) -> Path:
    """Fig. 5: per-axis test MSE against t; the band spans the 25-75 % squared errors."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharex=True)
    for a, ax in enumerate(axes):
        if sweep:
            t = np.array([r["t"] for r in sweep])
            mse = np.array([r["test"]["mse_xyz"][a] for r in sweep])
            lo = np.array([r["test"]["sq_err_q25_xyz"][a] for r in sweep])
            hi = np.array([r["test"]["sq_err_q75_xyz"][a] for r in sweep])
            std = np.array([r["test"]["sq_err_std_xyz"][a] for r in sweep])
            ax.errorbar(t, mse, yerr=std, marker="o", capsize=3, label="HANGnet: MSE ± std")
            ax.fill_between(t, lo, hi, alpha=0.25, label="25-75 % of squared errors")
        for name, rows in multi.items():
            ax.plot([r["t"] for r in rows], [r["test"]["mse_xyz"][a] for r in rows], ls=":",
                    label=f"{name}")  # fmt: skip
        ax.set(title=f"{AXES[a]}", xlabel="time step t", ylabel="MSE (m²)")
        _log_if_wide(ax)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Per-axis test MSE against time step")
    return _save(fig, path)


def mistakes(depth_mm: np.ndarray, captions: list[str], path: Path) -> Path:
    """A grid of depth images (gist_stern, the labelling page's colours) with captions."""
    n = len(depth_mm)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3.3 * rows), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, image, caption in zip(axes.flat, depth_mm, captions):
        shown = np.where(image == 0, np.nan, image / 1000.0)
        ax.imshow(shown, cmap="gist_stern", vmin=0.0, vmax=2.0)
        ax.set_title(caption, fontsize=8)
    return _save(fig, path)
