"""Predictions as rows for `hangnet predict`: a label and probability, or a position."""

from __future__ import annotations

import numpy as np

from hangnet.sim.records import DECISION_THRESHOLD


def describe(result: dict[str, np.ndarray]) -> list[dict]:
    """One dict per image: machine-readable fields plus a human-readable 'text'."""
    n = len(next(iter(result.values())))
    rows = []
    for i in range(n):
        row: dict = {}
        text = []
        if "p_floor" in result:
            p = float(result["p_floor"][i])
            row |= {"label": "floor" if p > DECISION_THRESHOLD else "hanged", "p_floor": p}
            text.append(f"{row['label']} (P(floor) = {p:.3f})")
        if "com" in result:
            xyz = [float(v) for v in result["com"][i]]
            row |= {"t": int(result["t"][i]), "com": xyz}
            text.append(f"CoM at t={row['t']}: " + ", ".join(f"{v:+.3f}" for v in xyz) + " m")
        if "trajectory" in result:
            traj = result["trajectory"][i]
            row["trajectory"] = traj.tolist()
            final = ", ".join(f"{v:+.3f}" for v in traj[-1])
            # A mean over the outcomes (the loss is squared error), not one of them.
            text.append(f"expected final CoM {final} m")
        row["text"] = "; ".join(text)
        rows.append(row)
    return rows
