"""Commands of the release planner: judge planners in closed loop, record their views."""

from __future__ import annotations

from pathlib import Path

import typer

from hangnet.cli.app import FORCE, app
from hangnet.errors import HangnetError


@app.command("plan")
def plan_command(
    models: list[Path] = typer.Argument(..., help="A state model and/or an image classifier"),
    trials: int = typer.Option(500, "--trials", help="Closed-loop trials per planner"),
    seed: int = typer.Option(0, "--seed", help="Draws the grasps and the placement noise"),
    out: Path = typer.Option(Path("plan"), "--out", help="Output folder (resumable)"),
    planners: str = typer.Option(
        "",
        "--planners",
        help="Comma-separated: random,centre,state,image,simulate "
        "(default: all that the models allow)",
    ),
    grasp: str = typer.Option("given", "--grasp", help="given: random grasps; choose: planned"),
    m: int = typer.Option(16, "--m", help="Candidates the image and simulate planners visit"),
    k: int = typer.Option(4, "--k", help="The simulate oracle's drops per candidate"),
    noise_mm: float = typer.Option(5.0, "--noise-mm", help="Placement noise per axis, mm"),
    stop_at: str = typer.Option(
        "0.85",  # plan.planners.STOP_AT
        "--stop-at",
        help="The image planner lets go on sight once P(hang) reaches this "
        "(off: it sees all M views and goes back to the best)",
    ),
    force: bool = FORCE,
) -> None:
    """Where to let go: planners judged by simulating every release they choose."""
    from hangnet import api

    names = tuple(p.strip() for p in planners.split(",") if p.strip()) or None
    summary = api.evaluate_planners(models, out, trials=trials, seed=seed, planners=names,
                                    grasp=grasp, m=m, k=k, noise_mm=noise_mm,
                                    stop_at=parse_stop_at(stop_at), force=force)  # fmt: skip
    for name, s in summary["planners"].items():
        lo, hi = s["interval_95"]
        typer.echo(f"{name:>8}: hanged {s['success_rate']:.1%} ({lo:.1%}-{hi:.1%}) of "
                   f"{s['trials']}, {s['images_per_decision']:.1f} images, "
                   f"{s['seconds_per_decision'] * 1000:.0f} ms per decision")  # fmt: skip
    typer.echo(f"wrote {out / 'report.md'}")


@app.command("plan-views")
def plan_views_command(
    state: Path = typer.Argument(..., help="A state model: its top M points are the views"),
    trials: int = typer.Option(..., "--trials", help="Grasps, each visited at M candidates"),
    seed: int = typer.Option(..., "--seed", help="Draws the grasps and the placement noise"),
    out: Path = typer.Option(..., "--out", help="The dataset to write (resumable)"),
    m: int = typer.Option(16, "--m", help="Views per grasp: the state model's top M"),
    noise_mm: float = typer.Option(5.0, "--noise-mm", help="Placement noise per axis, mm"),
    workers: int = typer.Option(1, "--workers", help="Processes"),
    force: bool = FORCE,
) -> None:
    """The image planner's views as a dataset, each let go: to fine-tune its image model."""
    from hangnet import api

    s = api.plan_views(
        state,
        out,
        trials=trials,
        seed=seed,
        m=m,
        noise_mm=noise_mm,
        workers=workers,
        force=force,
    )
    grasps = "1 grasp" if trials == 1 else f"{trials} grasps"
    typer.echo(f"{s['written']} views of {grasps} in {s['seconds']:.0f} s, "
               f"{s['failed']} failed, hang rate {s['hang_rate']:.1%}: {out}")  # fmt: skip


def parse_stop_at(text: str) -> float | None:
    """--stop-at's P(hang), or None for off."""
    if text.strip().lower() == "off":
        return None
    try:
        return float(text)
    except ValueError:
        raise HangnetError(f"--stop-at must be a P(hang) in (0, 1] or off (got {text!r})") from None
