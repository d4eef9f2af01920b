"""Numbers for the report: Table 1, AUCs, calibration, baselines, regression errors.

Class 0 is *hanged* and class 1 *floor*, as in the dataset's `floor` array;
every classifier is described by its P(floor). A class with no samples gets
support 0 and precision/recall/F1 of 0 (scikit-learn's zero_division=0), and
an AUC that needs both classes is reported as None rather than crashing.
"""

from __future__ import annotations

import numpy as np

from hangnet.data.scores import class_scores, roc_auc
from hangnet.sim.records import DECISION_THRESHOLD

CLASS_NAMES = ("hanged", "floor")


def classification_metrics(floor: np.ndarray, p_floor: np.ndarray, n_bins: int = 10) -> dict:
    """Table 1 per class, accuracy, confusion matrix, ROC-AUC, PR-AUC and ECE."""
    from sklearn.metrics import confusion_matrix

    floor = np.asarray(floor).astype(np.int64)
    p_floor = np.asarray(p_floor, dtype=np.float64)
    pred = (p_floor > DECISION_THRESHOLD).astype(np.int64)
    scores = [class_scores(floor == c, pred == c) for c in (0, 1)]
    per_class = dict(zip(CLASS_NAMES, scores))
    recalls = [s["recall"] for s in scores if s["support"]]
    return {
        "n": int(len(floor)),
        "per_class": per_class,
        "accuracy": float((pred == floor).mean()) if len(floor) else None,
        "balanced_accuracy": float(np.mean(recalls)) if recalls else None,
        "confusion": confusion_matrix(floor, pred, labels=[0, 1]).tolist(),  # rows: truth
        "brier": brier(floor, p_floor),
        **ranking_metrics(floor, p_floor),
        **calibration(floor, p_floor, n_bins),
    }


def brier(target: np.ndarray, p_floor: np.ndarray) -> float | None:
    """Mean squared difference between P(floor) and a target: the label, or a probability."""
    if not len(p_floor):
        return None
    diff = np.asarray(p_floor, np.float64) - np.asarray(target, np.float64)
    return float((diff * diff).mean())


def physics_ceiling(floor: np.ndarray, p_floor_sim: np.ndarray) -> dict | None:
    """Table 1 and the rest for the majority of each sample's perturbed re-drops.

    Its score is p_floor_sim itself (floor when above 0.5, as for a model).
    Samples whose copies all failed (NaN) are left out and counted.
    """
    has = np.isfinite(p_floor_sim)
    if not has.any():
        return None
    m = classification_metrics(np.asarray(floor)[has], p_floor_sim[has])
    return m | {"left_out": int((~has).sum())}


def ranking_metrics(floor: np.ndarray, p_floor: np.ndarray) -> dict:
    """ROC-AUC, and PR-AUC (average precision) for each class as the positive one."""
    from sklearn.metrics import average_precision_score

    if len(np.unique(floor)) < 2:
        return {"roc_auc": None, "pr_auc_floor": None, "pr_auc_hanged": None}
    return {
        "roc_auc": roc_auc(np.asarray(floor) == 1, p_floor),
        "pr_auc_floor": float(average_precision_score(floor, p_floor)),
        # The minority class is the informative one: a PR curve for hanged.
        "pr_auc_hanged": float(average_precision_score(1 - floor, 1 - p_floor)),
    }


def calibration(floor: np.ndarray, p_floor: np.ndarray, n_bins: int = 10) -> dict:
    """Reliability bins of P(floor) and the expected calibration error.

    ECE = sum over equal-width bins of (n_b / N) |observed floor rate - mean P(floor)|.
    """
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.digitize(p_floor, edges[1:-1]), 0, n_bins - 1)
    bins, ece = [], 0.0
    for b in range(n_bins):
        inside = which == b
        count = int(inside.sum())
        confidence = float(p_floor[inside].mean()) if count else None
        observed = float(floor[inside].mean()) if count else None
        if count:
            ece += count / len(floor) * abs(observed - confidence)
        bins.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "count": count,
                     "mean_p_floor": confidence, "floor_rate": observed})  # fmt: skip
    return {"ece": float(ece) if len(floor) else None, "reliability": bins}


def majority_baseline(train_floor: np.ndarray, n_test: int) -> np.ndarray:
    """P(floor) of the majority-class baseline: the majority label, with certainty."""
    majority = float(np.mean(train_floor) > 0.5)
    return np.full(n_test, majority)


def logistic_baseline(train_pin: np.ndarray, train_floor: np.ndarray, test_pin: np.ndarray):
    """P(floor) from logistic regression on the pin location (balanced class weights).

    None when the training split holds one class only (nothing to separate).
    """
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if len(np.unique(train_floor)) < 2:
        return None
    clf = make_pipeline(StandardScaler(), LogisticRegression(class_weight="balanced"))
    clf.fit(train_pin, train_floor)
    return clf.predict_proba(test_pin)[:, 1]


def regression_errors(pred: np.ndarray, truth: np.ndarray) -> dict:
    """MSE (mean over samples and axes), per-axis MSE and the spread of squared errors."""
    sq = (np.asarray(pred, np.float64) - np.asarray(truth, np.float64)) ** 2  # [N, 3]
    return {
        "mse": float(sq.mean()),
        "mse_xyz": sq.mean(0).tolist(),
        "sq_err_std_xyz": sq.std(0).tolist(),
        "sq_err_q25_xyz": np.quantile(sq, 0.25, axis=0).tolist(),
        "sq_err_q75_xyz": np.quantile(sq, 0.75, axis=0).tolist(),
        "rmse_xyz": np.sqrt(sq.mean(0)).tolist(),
    }
