"""How well a score bears out binary labels: ROC-AUC, precision, recall and F1, and
the re-drops' agreement with a dataset's labels. numpy only, so that `hangnet info`
stays light; `eval.metrics` takes its numbers from here too.
"""

from __future__ import annotations

import numpy as np

from hangnet.sim.records import DECISION_THRESHOLD


def roc_auc(positive: np.ndarray, score: np.ndarray) -> float | None:
    """ROC-AUC by the rank sum (Mann-Whitney), ties counted half; None without
    both classes. `positive` is [n] bool."""
    positive = np.asarray(positive, bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if not n_pos or not n_neg:
        return None
    values, inverse, counts = np.unique(score, return_inverse=True, return_counts=True)
    mean_rank = np.cumsum(counts) - (counts - 1) / 2.0  # 1-based, ties averaged
    ranks = mean_rank[inverse]
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def class_scores(truth: np.ndarray, pred: np.ndarray) -> dict:
    """Precision, recall and F1 of one class ([n] bool: is it, is it predicted) and its
    support; a score whose denominator is 0 is 0 (scikit-learn's zero_division=0)."""
    hits = float((truth & pred).sum())
    n_true, n_pred = float(truth.sum()), float(pred.sum())
    return {
        "precision": hits / n_pred if n_pred else 0.0,
        "recall": hits / n_true if n_true else 0.0,
        "f1": 2 * hits / (n_true + n_pred) if n_true + n_pred else 0.0,
        "support": int(n_true),
    }


def agreement(floor: np.ndarray, p_floor_sim: np.ndarray) -> dict:
    """How far the re-drops bear out the labels, over samples with re-drops.

    labels_kept: the share of copies that end as the trial did; mixed: samples
    whose copies ended both ways; and the majority of the copies as a
    predictor of the label (floor when p_floor_sim > 0.5): its ROC-AUC and
    the F1 of each class.
    """
    has = np.isfinite(p_floor_sim)
    y, p = np.asarray(floor)[has].astype(bool), p_floor_sim[has].astype(np.float64)
    if not len(y):
        return {}
    kept = np.where(y, p, 1.0 - p).mean()
    pred = p > DECISION_THRESHOLD
    return {
        "samples": int(len(y)),
        "labels_kept": float(kept),
        "mixed": float(((p > 0) & (p < 1)).mean()),
        "majority_auc": roc_auc(y, p),
        "majority_f1_hanged": class_scores(~y, ~pred)["f1"],
        "majority_f1_floor": class_scores(y, pred)["f1"],
    }
