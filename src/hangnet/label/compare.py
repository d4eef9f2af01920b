"""The paper's Table 2 and Figure 6: a model against a human on the same samples.

`Comparison` holds the per-sample facts (truth, the human's answer, the
model's P(floor)) and computes everything from them; `write_report` turns one
into report.md and its pictures. Only `compare_with_model` loads a model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hangnet.data.dataset import Dataset  # noqa: E402
from hangnet.errors import HangnetError  # noqa: E402
from hangnet.label.images import depth_png  # noqa: E402
from hangnet.label.labels_file import LabelsFile, load_answers  # noqa: E402
from hangnet.sim.records import DECISION_THRESHOLD  # noqa: E402

CLASSES = ("Hanged", "Floor")  # class 0 and 1 of `floor`, in the paper's row order
# Table 2 of the paper (200 items): precision, recall, F1, support.
PAPER_TABLE2 = {
    "model": {"Hanged": (0.60, 0.39, 0.47, 54), "Floor": (0.80, 0.90, 0.85, 146)},
    "human": {"Hanged": (0.38, 0.56, 0.45, 54), "Floor": (0.80, 0.66, 0.72, 146)},
}


@dataclass(frozen=True)
class ClassMetrics:
    precision: float  # NaN when nothing was predicted as this class
    recall: float  # NaN when the class has no samples
    f1: float
    support: int


def confusion(truth: np.ndarray, predicted: np.ndarray) -> np.ndarray:
    """2x2 counts: rows the true class (hanged, floor), columns the predicted one."""
    matrix = np.zeros((2, 2), dtype=np.int64)
    np.add.at(matrix, (truth.astype(np.intp), predicted.astype(np.intp)), 1)
    return matrix


def class_metrics(truth: np.ndarray, predicted: np.ndarray) -> dict[str, ClassMetrics]:
    """Precision, recall, F1 and support of each class, the class taken as positive."""
    matrix = confusion(truth, predicted)
    result = {}
    for k, name in enumerate(CLASSES):
        hits, predicted_k, support = matrix[k, k], matrix[:, k].sum(), matrix[k, :].sum()
        precision = hits / predicted_k if predicted_k else float("nan")
        recall = hits / support if support else float("nan")
        f1 = (
            2 * precision * recall / (precision + recall)
            if precision + recall > 0
            else (0.0 if support and predicted_k else float("nan"))
        )
        result[name] = ClassMetrics(float(precision), float(recall), float(f1), int(support))
    return result


@dataclass(frozen=True)
class Comparison:
    """Model and human on the same samples. Arrays are aligned with `indices`."""

    indices: np.ndarray
    truth: np.ndarray  # 1 = floor
    human: np.ndarray  # 1 = floor
    p_floor: np.ndarray  # the model's probability of floor

    def __post_init__(self):
        sizes = {len(self.indices), len(self.truth), len(self.human), len(self.p_floor)}
        if len(sizes) != 1:
            raise ValueError(f"indices, truth, human and p_floor differ in length: {sizes}")

    @property
    def model(self) -> np.ndarray:
        return (self.p_floor > DECISION_THRESHOLD).astype(np.uint8)

    def metrics(self, who: str) -> dict[str, ClassMetrics]:
        return class_metrics(self.truth, self.model if who == "model" else self.human)

    def accuracy(self, who: str) -> float:
        return float(np.mean((self.model if who == "model" else self.human) == self.truth))

    def confusion(self, who: str) -> np.ndarray:
        return confusion(self.truth, self.model if who == "model" else self.human)

    @property
    def disagreements(self) -> np.ndarray:
        """Positions (into `indices`) where the human and the model answer differently."""
        return np.flatnonzero(self.human != self.model)


def _number(value: float) -> str:
    return "–" if np.isnan(value) else f"{value:.2f}"


def table2(cmp: Comparison) -> str:
    """Markdown: ours and the paper's, row for row."""
    lines = [
        "| | Class | Precision | Recall | F1 | # items "
        "| paper: Precision | Recall | F1 | # items |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for who, title in (("model", "Model"), ("human", "Human")):
        ours = cmp.metrics(who)
        for name in CLASSES:
            m, paper = ours[name], PAPER_TABLE2[who][name]
            lines.append(
                f"| {title} | {name} | {_number(m.precision)} | {_number(m.recall)} "
                f"| {_number(m.f1)} | {m.support} | {paper[0]:.2f} | {paper[1]:.2f} "
                f"| {paper[2]:.2f} | {paper[3]} |"
            )
    return "\n".join(lines)


def plot_confusions(cmp: Comparison, out: Path) -> Path:
    """Figure 6: the two confusion matrices side by side, counts and row shares."""
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.9))
    for ax, (who, title) in zip(axes, (("model", "Model"), ("human", "Human"))):
        matrix = cmp.confusion(who)
        shares = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
        ax.imshow(shares, cmap="Blues", vmin=0, vmax=1)
        for (r, c), count in np.ndenumerate(matrix):
            color = "white" if shares[r, c] > 0.6 else "black"
            ax.text(c, r, f"{count}\n{shares[r, c]:.0%}", ha="center", va="center", color=color)
        ax.set_xticks([0, 1], CLASSES)
        ax.set_yticks([0, 1], CLASSES)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{title} (accuracy {cmp.accuracy(who):.0%})")
    fig.suptitle(f"{len(cmp.indices)} samples")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _label(floor: int) -> str:
    return "floor" if floor else "hang"


def disagreement_table(cmp: Comparison, ds: Dataset, out: Path) -> str:
    """Markdown rows of the samples where human and model differ, each with its image."""
    folder = out / "disagreements"
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["| sample | truth | human | model P(floor) | depth |", "|---|---|---|---|---|"]
    for k in cmp.disagreements:
        index = int(cmp.indices[k])
        (folder / f"{index}.png").write_bytes(depth_png(ds.group["depth_mm"][index]))
        lines.append(
            f"| {index} | {_label(cmp.truth[k])} | {_label(cmp.human[k])} "
            f"| {cmp.p_floor[k]:.2f} ({_label(cmp.model[k])}) "
            f"| ![{index}](disagreements/{index}.png) |"
        )
    return "\n".join(lines)


def write_report(
    cmp: Comparison, ds: Dataset, labels: LabelsFile, model_name: str, out: str | Path
) -> Path:
    """report.md, confusion.png and disagreements/*.png in `out`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plot_confusions(cmp, out / "confusion.png")
    labellers = sorted({row.labeller for row in labels.answers})
    key = labels.key
    n_wrong = len(cmp.disagreements)
    text = f"""# Model vs human baseline (paper, Table 2 and Figure 6)

- Dataset: `{ds.path}`; {key.split} split, subset seed {key.seed}.
- Human: `{labels.path}` by {", ".join(labellers)}: **{len(cmp.indices)} of the session's {key.n}
  samples answered**, and every number below uses those {len(cmp.indices)}.
- Model: `{model_name}`; floor when P(floor) > 0.5.
- Accuracy: model {cmp.accuracy("model"):.2f}, human {cmp.accuracy("human"):.2f}.

## Table 2

{table2(cmp)}

A dash is a ratio with nothing to divide by (no sample of the class, or none predicted as it).

## Confusion matrices (Figure 6)

![confusion matrices](confusion.png)

## Where the human and the model disagree ({n_wrong} of {len(cmp.indices)})

{disagreement_table(cmp, ds, out) if n_wrong else "Nowhere: they agree on every sample."}
"""
    report = out / "report.md"
    report.write_text(text, encoding="utf-8")
    return report


def human_comparison(
    ds: Dataset, labels_path: str | Path, predict
) -> tuple[Comparison, LabelsFile]:
    """Read the human's standing answers and ask `predict(indices)` for P(floor) on them."""
    labels, indices, human = load_answers(ds, labels_path)
    if len(indices) == 0:
        raise HangnetError(f"{labels_path} has no answers yet: label some with hangnet label")
    truth = ds["floor"][indices]
    return Comparison(indices, truth, human, np.asarray(predict(indices), dtype=float)), labels


def compare_with_model(
    dataset: str | Path, labels_path: str | Path, model_dir: str | Path, out: str | Path
) -> Path:
    """`hangnet compare`: the paper's Table 2, the labels in `labels_path` (written by
    `run_labelling`) against the model in `model_dir` on the same samples, into
    out/report.md with its confusion matrices; returns report.md's path. The one
    path of this package that loads a trained model.

    >>> compare_with_model("tiny.zarr", "labels.csv", "tiny-classify",
    ...                    "tiny-table2").name  # doctest: +SKIP
    'report.md'
    """
    from hangnet.label.model import floor_probability

    ds = Dataset(dataset)
    labels, _, _ = load_answers(ds, labels_path)  # refuse a wrong file before loading a model
    cmp, labels = human_comparison(ds, labels_path, floor_probability(ds, model_dir))
    return write_report(cmp, ds, labels, str(model_dir), out)
