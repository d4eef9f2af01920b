"""The markdown of `hangnet evaluate`'s report.md, from its metrics.json summary."""

from __future__ import annotations

from hangnet.eval.metrics import CLASS_NAMES

PAPER_TABLE_1 = {  # paper, Table 1: 3000 test items
    "hanged": {"precision": 0.51, "recall": 0.32, "f1": 0.39, "support": 819},
    "floor": {"precision": 0.78, "recall": 0.88, "f1": 0.83, "support": 2181},
}


CEILING = "physics ceiling"


def _f(value, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def table_1(m: dict, with_paper: bool) -> list[str]:
    head = "| class | precision | recall | F1 | support |"
    rule = "|---|---|---|---|---|"
    if with_paper:
        head += " paper precision | paper recall | paper F1 | paper support |"
        rule += "---|---|---|---|"
    lines = [head, rule]
    for name in CLASS_NAMES:
        c = m["per_class"][name]
        row = (
            f"| {name} | {c['precision']:.2f} | {c['recall']:.2f} | {c['f1']:.2f} "
            f"| {c['support']} |"
        )
        if with_paper:
            p = PAPER_TABLE_1[name]
            row += f" {p['precision']:.2f} | {p['recall']:.2f} | {p['f1']:.2f} | {p['support']} |"
        lines.append(row)
    return lines


def report_markdown(s: dict, notes: list[str]) -> str:
    d = s["dataset"]
    n_test = d["sizes"]["test"]
    lines = [
        "# hangnet evaluation report",
        "",
        f"Dataset `{d['path']}` (content hash `{d['content_hash'][:16]}`), split seed "
        f"{d['split_seed']}; test split: {n_test} samples, "
        f"floor rate {_f(d['floor_rate']['test'])}.",
        "",
        *(
            [f"Test images through the `{s['sensor']}` depth sensor model (docs/sensors.md).", ""]
            if s.get("sensor", "ideal") != "ideal"
            else []
        ),
        *(
            [
                "Each test image aligned from its camera's pose to the calibrated camera "
                "(docs/real-camera.md).",
                "",
            ]
            if s.get("aligned_camera")
            else []
        ),
        *[f"- Note: {n}" for n in notes],
        "",
        "| model | parameters | epochs | kept epoch | lr | L2 | val loss |",
        "|---|---|---|---|---|---|---|",
        *[
            f"| {name} | {m['parameters']:,} | {m['epochs']} | {m['selected_epoch']} | {m['lr']} "
            f"| {m['l2']} | {_f(m['val_loss'], 4)} |"
            for name, m in s["models"].items()
        ],
        "",
    ]
    lines += classification_section(s)
    lines += regression_section(s)
    return "\n".join(lines) + "\n"


def classification_section(s: dict) -> list[str]:
    if not s["classifiers"]:
        return []
    lines = ["## Classification (paper, Table 1 and Fig. 6)", ""]
    for name, m in s["classifiers"].items():
        lines += [f"### {name}", "", *table_1(m, with_paper=True), ""]
    lines += ["## Baselines (fitted on the train split)", ""]
    for name, m in s["baselines"].items():
        lines += [f"### {name}", "", *table_1(m, with_paper=False), ""]
    lines += ceiling_section(s["physics_ceiling"])
    lines += mistakes_section(s.get("mistakes"))
    lines += [
        "## Beyond the paper: ranking and calibration",
        "",
        "P(floor) > 0.5 means floor. PR-AUC is the average precision; 'hanged' takes the "
        "minority class as positive. ECE: 10 equal-width bins of P(floor). Brier: the mean "
        "squared difference of P(floor) from the label, and (where the dataset has re-drops) "
        "from p_floor_sim, the outcome's own probability: the honest calibration measure "
        "when outcomes are random.",
        "",
        "| model | accuracy | balanced acc. | ROC-AUC | PR-AUC floor | PR-AUC hanged | ECE "
        "| Brier | Brier vs p_floor_sim |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    rows = s["classifiers"] | {f"baseline: {k}": v for k, v in s["baselines"].items()}
    if s["physics_ceiling"] is not None:
        rows[CEILING] = s["physics_ceiling"]
    for name, m in rows.items():
        lines.append(
            f"| {name} | {_f(m['accuracy'])} | {_f(m['balanced_accuracy'])} | {_f(m['roc_auc'])} "
            f"| {_f(m['pr_auc_floor'])} | {_f(m['pr_auc_hanged'])} | {_f(m['ece'])} "
            f"| {_f(m['brier'])} | {_f(m.get('brier_sim'))} |"
        )
    lines += [
        "",
        "![Fig. 6: confusion matrices](fig6_confusion.png)",
        "",
        "![ROC and precision-recall curves](roc_pr.png)",
        "",
        "![Reliability diagram](reliability.png)",
        "",
    ]
    return lines


def mistakes_section(m: dict | None) -> list[str]:
    if not m:
        return []
    share = m["mistakes_on_mixed"] / m["mistakes"] if m["mistakes"] else 0.0
    return [
        f"## Where {m['model']} is wrong",
        "",
        f"Of {m['test']} test drops, {m['mixed']} ({m['mixed'] / m['test']:.1%}) have re-drops "
        f"that ended both ways: coin flips. The model is wrong on {m['mistakes']}: "
        f"{m['mistakes_on_mixed']} of them coin flips ({share:.0%}), {m['mistakes_on_decided']} "
        f"drops whose re-drops all agree. On {m['labels_against_majority']} drops the label "
        "itself is the re-drops' minority, which no predictor gets right.",
        "",
        "![The most confident mistakes](mistakes.png)",
        "",
    ]


def trajectory_rms_section(s: dict) -> list[str]:
    """Per-axis RMS error in cm of each trajectory head at t = 0, 5, ..., 50."""
    lines = []
    spread = s.get("ceiling_com_spread_m")
    view = s["in_view"]
    for name, rows in s["multi_trajectory"].items():
        head = "| t | RMS X | Y | Z | in view: X | Y | Z |"
        rule = "|---|---|---|---|---|---|---|"
        if spread is not None:
            head += " copies' spread: X | Y | Z |"
            rule += "---|---|---|"
        text = (f"All {view['of']} test samples, and the {view['count']} whose released "
                "garment is wholly in the image.")  # fmt: skip
        if spread is not None:
            text += (
                " Beside them, the RMS spread of the perturbed re-drops' CoM about their "
                "mean (`hangnet resim --trajectories`): the error no predictor can go below."
            )
        lines += [f"### {name}: trajectory RMS error, cm", "", text, "", head, rule]
        for t in range(0, len(rows), 5):
            r = rows[t]
            cells = [f"{100 * v:.2f}" for v in r["test"]["rmse_xyz"]]
            in_view_rms = r["in_view"]["rmse_xyz"] if "in_view" in r else None
            cells += [f"{100 * v:.2f}" for v in in_view_rms] if in_view_rms else ["-"] * 3
            if spread is not None:
                cells += [f"{100 * v:.2f}" for v in spread[t]]
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def ceiling_section(ceiling: dict | None) -> list[str]:
    if ceiling is None:
        return []
    r = ceiling["resim"]
    left = (f" {ceiling['left_out']} test samples without a re-drop (not re-dropped yet, "
            "or all copies failed) are left out." if ceiling["left_out"] else "")  # fmt: skip
    return [
        "## Physics ceiling",
        "",
        f"Each test garment was dropped again {r['k']} times with {r['sigma_mm']} mm of Gaussian "
        "noise on every vertex (`hangnet resim`); the predictor is the majority of those "
        "re-drops (p_floor_sim > 0.5 is floor). No model that knows the released garment only "
        f"to within that noise can do better on average.{left}",
        "",
        *table_1(ceiling, with_paper=False),
        "",
    ]


def regression_section(s: dict) -> list[str]:
    if not (s["time_sweep"] or s["multi_trajectory"]):
        return []
    lines = [
        "## Regression: the time sweep (paper, Figs. 4 and 5)",
        "",
        "MSE is the mean over samples and the three axes of the squared error, in m². Train "
        "and val MSE are from training, at the selected epoch (train: the mean over that "
        "epoch's batches); test MSE is measured here.",
        "",
    ]
    if s["time_sweep"]:
        lines += ["| t | train MSE | val MSE | test MSE | test MSE X | test MSE Y | test MSE Z |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in s["time_sweep"]:
            x, y, z = r["test"]["mse_xyz"]
            lines.append(f"| {r['t']} | {r['train_mse']:.5f} | {r['val_mse']:.5f} | "
                         f"{r['test']['mse']:.5f} | {x:.5f} | {y:.5f} | {z:.5f} |")  # fmt: skip
        lines.append("")
    lines += trajectory_rms_section(s)
    for name, rows in s["multi_trajectory"].items():
        steps = sorted({r["t"] for r in s["time_sweep"]}) or list(range(0, len(rows), 10))
        lines += [f"### {name}: trajectory head", "", "| t | test MSE | X | Y | Z |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for t in steps:
            m = rows[t]["test"]
            x, y, z = m["mse_xyz"]
            lines.append(f"| {t} | {m['mse']:.5f} | {x:.5f} | {y:.5f} | {z:.5f} |")
        lines.append("")
    lines += ["![Fig. 4: MSE against t](fig4_mse_vs_t.png)", "",
              "![Fig. 5: per-axis MSE against t](fig5_axis_mse_vs_t.png)", ""]  # fmt: skip
    return lines
