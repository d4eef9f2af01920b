"""The `hangnet` command line: a thin layer over the library.

Every command turns a HangnetError into one line on stderr and exit code 1.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from hangnet.errors import HangnetError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False)


@app.command()
def generate(
    out: Path = typer.Option(..., "--out", help="Output dataset directory, e.g. data/paper.zarr"),
    n: int = typer.Option(..., "--n", help="Number of trials"),
    seed: int = typer.Option(0, "--seed", help="Dataset seed"),
    preset: str = typer.Option(None, "--preset", help="Named config (default: paper)"),
    config: Path = typer.Option(None, "--config", help="YAML or TOML config file"),
    workers: int = typer.Option(1, "--workers", help="Worker processes (one CPU thread each)"),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda"),
    batch: int = typer.Option(None, "--batch", help="Trials per batch (part of the config)"),
    executor: str = typer.Option("local", "--executor", help="local or ray"),
    address: str = typer.Option(None, "--address", help="Ray cluster address"),
    compile: bool = typer.Option(
        False,
        "--compile/--no-compile",
        help="torch.compile the torch solver (--device cuda); the CPU's fused solver needs none",
    ),
    engine: str = typer.Option(
        None, "--engine", help="hangnet (default) or blender (needs `make install-blender`)"
    ),
    resim: int = typer.Option(
        0, "--resim", help="Also drop K perturbed copies of each garment (as `hangnet resim`)"
    ),
    sigma_mm: float = typer.Option(1.0, "--sigma-mm", help="With --resim: noise per vertex, mm"),
) -> None:
    """Simulate trials and write (or finish) a dataset."""
    from hangnet import api

    summary = api.generate(named_config(preset, config), n, out, seed=seed, workers=workers,
                           batch=batch, engine=engine, device=device, executor=executor,
                           address=address, compile=compile, resim=resim,
                           sigma_mm=sigma_mm)  # fmt: skip
    typer.echo(f"{out}: {summary}")


def named_config(preset: str | None, config: Path | None):
    """The config that --preset or --config names (default: the paper preset)."""
    from hangnet.config import load_config
    from hangnet.config import preset as named

    if preset and config:
        raise HangnetError("give --preset or --config, not both")
    return load_config(config) if config else named(preset or "paper")


@app.command("resim")
def resim_command(
    dataset: Path,
    k: int = typer.Option(8, "--k", help="Perturbed copies dropped per sample"),
    sigma_mm: float = typer.Option(1.0, "--sigma-mm", help="Gaussian noise on every vertex, mm"),
    workers: int = typer.Option(1, "--workers", help="Worker processes (one CPU thread each)"),
    executor: str = typer.Option("local", "--executor", help="local or ray"),
    address: str = typer.Option(None, "--address", help="Ray cluster address"),
    split: str = typer.Option(None, "--split", help="Only this split's samples (train, val, test)"),
    trajectories: bool = typer.Option(
        False, "--trajectories", help="Run every copy to the end; keep their CoM's mean and spread"
    ),
) -> None:
    """Drop each garment again K times with noise: the outcome's probability, p_floor_sim."""
    from hangnet import api

    summary = api.resim(dataset, k=k, sigma_mm=sigma_mm, workers=workers, split=split,
                        trajectories=trajectories, executor=executor,
                        address=address)  # fmt: skip
    typer.echo(f"{dataset}: {summary}")


@app.command()
def crosscheck(
    out: Path = typer.Option(..., "--out", help="Report directory"),
    n: int = typer.Option(200, "--n", help="Number of trials"),
    seed: int = typer.Option(0, "--seed", help="Seed of the trials' pins"),
    preset: str = typer.Option(None, "--preset", help="Named config (default: paper)"),
    config: Path = typer.Option(None, "--config", help="YAML or TOML config file"),
    workers: int = typer.Option(1, "--workers", help="Processes per engine"),
) -> None:
    """Run the same trials in hangnet and in Blender, and compare (needs install-blender)."""
    from hangnet.eval.crosscheck import crosscheck as run

    summary = run(named_config(preset, config).with_seed(seed), n, out, workers)
    agreement = summary["agreement"]
    rates = "  ".join(
        f"{name} hang rate {s['hang_rate']:.1%}" if s["hang_rate"] is not None else f"{name} -"
        for name, s in summary["engines"].items()
    )
    typer.echo(
        f"{out}/report.md: label agreement "
        f"{'-' if agreement is None else f'{agreement:.1%}'} over {summary['both_ok']} trials; "
        + rates
    )


@app.command()
def info(dataset: Path) -> None:
    """Counts, hang rate, config summary and failures of a dataset."""
    from hangnet import api

    typer.echo(api.open_dataset(dataset).info())


@app.command()
def show(
    dataset: Path,
    n: int = typer.Option(16, "--n", help="Depth images to draw"),
    out: Path = typer.Option(Path("grid.png"), "--out", help="PNG to write"),
    sensor: str = typer.Option(
        None, "--sensor", help="Draw clean, through this sensor model, and the difference"
    ),
) -> None:
    """Draw depth images (gist_stern) with labels, and CoM trajectories."""
    from hangnet import api

    typer.echo(f"wrote {api.show(dataset, n=n, out=out, sensor=sensor)}")


@app.command()
def split(
    dataset: Path,
    seed: int = typer.Option(0, "--seed", help="Split seed (stored as split_seed)"),
    test: float = typer.Option(0.2, "--test", help="Fraction held out for test"),
    val: float = typer.Option(0.2, "--val", help="Fraction of the rest for validation"),
) -> None:
    """Write stratified train/val/test splits into a finished dataset."""
    from hangnet import api

    counts = api.split(dataset, seed=seed, test=test, val=val)
    text = "  ".join(f"{name} {count}" for name, count in counts.items())
    typer.echo(f"{dataset}: {text} (seed {seed})")


def _echo_now(message: str) -> None:
    """Print and flush at once: a server's URL must reach a pipe before it blocks."""
    typer.echo(message)
    sys.stdout.flush()


@app.command()
def label(
    dataset: Path,
    labels: Path = typer.Option(..., "--labels", help="CSV the answers are appended to"),
    n: int = typer.Option(200, "--n", help="Samples to label (a seeded subset of the split)"),
    split: str = typer.Option("test", "--split", help="train, val or test"),
    seed: int = typer.Option(0, "--seed", help="Seed of the subset and its order"),
    name: str = typer.Option(None, "--name", help="Labeller's name (default: your user name)"),
    port: int = typer.Option(0, "--port", help="Port on 127.0.0.1 (default: a free one)"),
    browser: bool = typer.Option(True, "--browser/--no-browser", help="Open a browser"),
) -> None:
    """Label depth images by hand (hang or floor) in a browser: the human baseline."""
    import getpass

    from hangnet.label.labelling import run_labelling

    if name is None:
        try:
            name = getpass.getuser()
        except (OSError, KeyError):  # no user name in some containers
            name = "anonymous"
    run_labelling(dataset, labels, n, split, seed, name, port, browser, _echo_now)


@app.command()
def compare(
    dataset: Path,
    human: Path = typer.Option(..., "--human", help="Labels file written by hangnet label"),
    model: Path = typer.Option(..., "--model", help="Trained classification model directory"),
    out: Path = typer.Option(..., "--out", help="Report directory (report.md and PNGs)"),
) -> None:
    """The paper's Table 2: a model against the human labels on the same samples."""
    from hangnet.label.compare import compare_with_model

    typer.echo(f"wrote {compare_with_model(dataset, human, model, out)}")


@app.command()
def view(
    dataset: Path,
    model: Path = typer.Option(None, "--model", help="Also show this model's predictions"),
    port: int = typer.Option(0, "--port", help="Port on 127.0.0.1 (default: a free one)"),
    browser: bool = typer.Option(True, "--browser/--no-browser", help="Open a browser"),
) -> None:
    """Browse a dataset: depth images, labels and CoM trajectories, by split and label."""
    from hangnet.label.view import run_viewer

    run_viewer(dataset, model, port, browser, _echo_now)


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
    **options,
) -> None:
    """Train HANGnet (regression), HANGnet_classify, the multi-head net or the state
    model; resumes if killed. The options after --threads are TrainConfig's."""
    from hangnet import api

    which = "all" if all_steps else "paper" if sweep else None
    result = api.train(dataset, task, out, recipe=recipe, sweep=which, device=device,
                       threads=threads or None, **options)  # fmt: skip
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

    from hangnet.training.config import TrainConfig, recipe_dependent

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


# Shared by evaluate and robustness: both read each sample's stored camera pose.
ALIGN_CAMERA = typer.Option(
    False, "--align-camera", help="Align each image from its camera's pose to the calibrated one"
)


@app.command()
def evaluate(
    dataset: Path,
    models: list[Path] = typer.Argument(..., help="Model directories or sweep folders"),
    out: Path = typer.Option(Path("report"), "--out", help="Report folder"),
    sensor: str = typer.Option(
        "ideal", "--sensor", help="Test images through this depth sensor model (kinect-v1, tof)"
    ),
    align_camera: bool = ALIGN_CAMERA,
) -> None:
    """Table 1, Figs. 4-6, ROC/PR, calibration and baselines on the test split."""
    from hangnet import api

    path = api.evaluate(dataset, models, out, sensor=sensor, align_camera=align_camera)
    typer.echo(f"wrote {path}")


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
) -> None:
    """ROC-AUC and hanged F1 of every model on every test split through every sensor."""
    from hangnet import api

    path = api.robustness(models, test, out, sensors=sensor, align_camera=align_camera)
    typer.echo(f"wrote {path}")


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
) -> None:
    """Where to let go: planners judged by simulating every release they choose."""
    from hangnet.plan.closed_loop import plan

    names = tuple(p.strip() for p in planners.split(",") if p.strip()) or None
    summary = plan(models, out, trials=trials, seed=seed, planners=names, grasp=grasp, m=m,
                   k=k, noise_mm=noise_mm, stop_at=_stop_at(stop_at))  # fmt: skip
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
) -> None:
    """The image planner's views as a dataset, each let go: to fine-tune its image model."""
    from hangnet.plan.views import plan_views

    s = plan_views(state, out, trials=trials, seed=seed, m=m, noise_mm=noise_mm, workers=workers)
    grasps = "1 grasp" if trials == 1 else f"{trials} grasps"
    typer.echo(f"{s['written']} views of {grasps} in {s['seconds']:.0f} s, "
               f"{s['failed']} failed, hang rate {s['hang_rate']:.1%}: {out}")  # fmt: skip


def _stop_at(text: str) -> float | None:
    if text.strip().lower() == "off":
        return None
    try:
        return float(text)
    except ValueError:
        raise HangnetError(f"--stop-at must be a P(hang) in (0, 1] or off (got {text!r})") from None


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
) -> None:
    """Predict hanged/floor (or the position) for depth images."""
    import json

    from hangnet.models.depth_input import read_depth_file
    from hangnet.models.files import load_model
    from hangnet.models.predict_text import describe
    from hangnet.models.reproject import (
        align_to_model,
        model_intrinsics,
        read_camera_pose,
        read_intrinsics,
        reproject,
    )

    loaded = load_model(model)
    source = read_intrinsics(intrinsics) if intrinsics else None
    target = model_intrinsics(loaded) if intrinsics else None
    pose = read_camera_pose(camera_pose) if camera_pose else None
    for path in files:
        depth_mm = read_depth_file(path)
        if pose is not None:
            depth_mm = align_to_model(depth_mm, loaded, pose, source)
        elif source is not None:
            depth_mm = reproject(depth_mm, source, target)
        result = loaded.predict_mm(depth_mm)
        for i, row in enumerate(describe(result)):
            name = str(path) if len(result[next(iter(result))]) == 1 else f"{path}[{i}]"
            typer.echo(json.dumps({"file": name, **row}) if as_json else f"{name}: {row['text']}")


@app.command()
def export(
    model: Path,
    onnx: Path = typer.Option(..., "--onnx", help="ONNX file to write"),
) -> None:
    """Export a model to ONNX and check its outputs against PyTorch (onnxruntime)."""
    from hangnet.models.export import export_onnx

    diffs = export_onnx(model, onnx)
    worst = ", ".join(f"{k} {v:.1e}" for k, v in diffs.items())
    typer.echo(f"wrote {onnx}; max |onnxruntime - torch|: {worst}")


@app.command("config")
def show_config(
    preset: str = typer.Option("paper", "--preset"),
    out: Path = typer.Option(None, "--out", help="Write it to a .yaml or .toml file"),
) -> None:
    """Print (or save) a preset's full config, to copy and edit."""
    import yaml

    from hangnet.config import preset as named

    cfg = named(preset)
    if out:
        cfg.save(out)
        typer.echo(f"wrote {out}")
    else:
        typer.echo(yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def main() -> None:
    try:
        app()
    except HangnetError as exc:
        typer.echo(f"hangnet: error: {exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("hangnet: interrupted; rerun the same command to resume", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
