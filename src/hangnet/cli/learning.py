"""Commands that train, evaluate, run and export models."""

from __future__ import annotations

from pathlib import Path

import typer

from hangnet.cli.app import ALIGN_CAMERA, FORCE, app
from hangnet.errors import HangnetError


def train(
    dataset: Path,
    task: str = typer.Option(..., "--task", help="classification, regression, multi or state"),
    out: Path = typer.Option(..., "--out", help="Model directory (a sweep: a folder of t*/)"),
    recipe: str = typer.Option(
        "paper", "--recipe", help="paper (the paper's nets and training) or res (HANGres, multi)"
    ),
    sweep: bool = typer.Option(False, "--sweep", help="Regression: one model per t=0,10,..,50"),
    all_steps: bool = typer.Option(False, "--all-steps", help="Regression: sweep all 51 steps"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda"),
    threads: int = typer.Option(0, "--threads", help="CPU threads (0: all cores)"),
    force: bool = FORCE,
    **options,
) -> None:
    """Train HANGnet (regression), HANGnet_classify, the multi-head net or the state
    model; resumes if killed. The options after --threads are TrainConfig's."""
    from hangnet import api

    which = "all" if all_steps else "paper" if sweep else None
    result = api.train(dataset, task, out, recipe=recipe, sweep=which, device=device,
                       threads=threads or None, force=force, **options)  # fmt: skip
    if isinstance(result, list):
        typer.echo(f"wrote {len(result)} models under {out}")
    else:
        typer.echo(f"wrote {result}")


def with_train_options(command):
    """`command` with one option per TrainConfig field made by `option`, in
    place of its **options: the training options are declared once, there.
    Each defaults to None, which leaves the recipe's value."""
    import inspect
    import typing
    from dataclasses import fields

    from hangnet.training.recipes import TrainConfig, recipe_dependent

    hints = typing.get_type_hints(TrainConfig)
    varies = recipe_dependent()
    own = list(inspect.signature(command, eval_str=True).parameters.values())[:-1]
    annotations = {p.name: p.annotation for p in own} | {"return": None}
    for f in fields(TrainConfig):
        if "help" not in f.metadata:
            continue
        kind = next(t for t in typing.get_args(hints[f.name]) or (hints[f.name],)
                    if t is not type(None))  # fmt: skip
        name = "--" + f.name.replace("_", "-")
        flag = f.metadata["flag"] or (f"{name}/--no-{name[2:]}" if kind is bool else name)
        if f.name in varies:
            default = " (default: the task's or recipe's)"
        else:
            default = "" if f.default is None else f" (default {f.default})"
        info = typer.Option(None, flag, help=f.metadata["help"] + default)
        own.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=info))
        annotations[f.name] = kind | None
    command.__signature__ = inspect.Signature(own)
    command.__annotations__ = annotations
    return command


app.command()(with_train_options(train))


@app.command()
def evaluate(
    dataset: Path,
    models: list[Path] = typer.Argument(..., help="Model directories or sweep folders"),
    out: Path = typer.Option(Path("report"), "--out", help="Report folder"),
    sensor: str = typer.Option(
        "ideal", "--sensor", help="Test images through this depth sensor model (kinect-v1, tof)"
    ),
    align_camera: bool = ALIGN_CAMERA,
    force: bool = FORCE,
) -> None:
    """Table 1, Figs. 4-6, ROC/PR, calibration and baselines on the test split."""
    from hangnet import api

    path = api.evaluate(dataset, models, out, sensor=sensor, align_camera=align_camera, force=force)
    for line in headline(path.parent / "metrics.json"):
        typer.echo(line)
    typer.echo(f"wrote {path}")


def headline(metrics_json: Path) -> list[str]:
    """Each classifier's ROC-AUC and hanged F1 on the test split, and the physics
    ceiling's where the dataset has re-drops: the report's gist, one line each."""
    import json

    metrics = json.loads(metrics_json.read_text())
    rows = dict(metrics["classifiers"])
    ceiling = metrics.get("physics_ceiling")
    if ceiling:
        rows[f"physics ceiling ({ceiling['resim']['k']} re-drops)"] = ceiling
    width = max((len(name) for name in rows), default=0)
    return [f"{name:<{width}}  ROC-AUC {m['roc_auc']:.3f}  hanged F1 "
            f"{m['per_class']['hanged']['f1']:.2f}" for name, m in rows.items()]  # fmt: skip


@app.command()
def robustness(
    models: list[Path] = typer.Argument(..., help="Classifier or state model directories"),
    test: list[Path] = typer.Option(
        ..., "--test", help="A dataset whose test split is a condition"
    ),
    sensor: list[str] = typer.Option(
        ["ideal"], "--sensor", help="Also through this depth sensor model (ideal, kinect-v1, tof)"
    ),
    out: Path = typer.Option(Path("robustness"), "--out", help="Report folder"),
    align_camera: bool = ALIGN_CAMERA,
    background: bool = typer.Option(
        False,
        "--background",
        help="Swap what each trial's stored background shows for "
        "the empty scene (datasets with a room), as predict --background does",
    ),
    force: bool = FORCE,
) -> None:
    """ROC-AUC and hanged F1 of every model on every test split through every sensor."""
    from hangnet import api

    path = api.robustness(
        test,
        models,
        out,
        sensors=sensor,
        align_camera=align_camera,
        background=background,
        force=force,
    )
    typer.echo(f"wrote {path}")


@app.command()
def predict(
    model: Path,
    files: list[Path] = typer.Argument(..., help="16-bit PNG (mm) or .npy (float m, uint16 mm)"),
    as_json: bool = typer.Option(False, "--json", help="One JSON object per line"),
    intrinsics: Path = typer.Option(
        None, "--intrinsics", help="The images' camera (JSON fx, fy, cx, cy): remap to the model's"
    ),
    camera_pose: Path = typer.Option(
        None,
        "--camera-pose",
        help="The images' camera pose in the hanger's frame (JSON world_from_camera): align "
        "the view to the model's camera",
    ),
    background: Path = typer.Option(
        None,
        "--background",
        help="The same camera's picture of the scene with no garment or robot (16-bit PNG or "
        ".npy): what stands behind the garment is replaced by the model's scene",
    ),
) -> None:
    """Predict hanged/floor (or the position) for depth images."""
    import json

    from hangnet import api

    # One file: its error is the command's. Several: each bad one is a line, the rest go on.
    errors = "row" if len(files) > 1 else "raise"
    rows = api.predict(model, files, intrinsics=intrinsics, camera_pose=camera_pose,
                       background=background, errors=errors)  # fmt: skip
    failed = 0
    for row in rows:
        if "error" in row:  # one line each, and the files after it go on
            failed += 1
            typer.echo(f"hangnet: error: {row['error']}", err=True)
        else:
            typer.echo(json.dumps(row) if as_json else f"{row['file']}: {row['text']}")
    if failed:
        raise HangnetError(f"{failed} of {len(files)} files could not be predicted")


@app.command()
def export(
    model: Path,
    onnx: Path = typer.Option(..., "--onnx", help="ONNX file to write"),
    force: bool = typer.Option(False, "--force", help="Replace an existing --onnx file"),
) -> None:
    """Export a model to ONNX and check its outputs against PyTorch (onnxruntime)."""
    from hangnet import api

    diffs = api.export_onnx(model, onnx, force=force)
    worst = ", ".join(f"{k} {v:.1e}" for k, v in diffs.items())
    typer.echo(f"wrote {onnx}; max |onnxruntime - torch|: {worst}")
