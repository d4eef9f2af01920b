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
    from hangnet.config import GenerationConfig, load_config
    from hangnet.config import preset as named
    from hangnet.data.generate import generate as run

    if preset and config:
        raise HangnetError("give --preset or --config, not both")
    cfg = load_config(config) if config else named(preset or "paper")
    if engine is not None:
        cfg = with_engine(cfg, engine)
    if batch is None and cfg.engine.name == "blender":
        batch = 64  # Blender runs trial by trial: small shards finish (and resume) sooner
    if batch is not None:
        # A batch smaller than a chunk becomes the chunk: each shard still owns its chunks.
        chunk = min(cfg.generation.chunk_size, batch) if batch > 0 else cfg.generation.chunk_size
        if batch <= 0 or batch % chunk:
            raise HangnetError(f"--batch must be a positive multiple of the chunk size {chunk}")
        gen = GenerationConfig(batch_size=batch, chunk_size=chunk)
        cfg = cfg.model_copy(update={"generation": gen})
    check_seed(seed)
    from hangnet.data.resim import ResimSpec

    spec = ResimSpec(resim, sigma_mm).check() if resim else None
    summary = run(cfg.with_seed(seed), n, out, workers, device, executor, address, compile,
                  resim=spec)  # fmt: skip
    typer.echo(f"{out}: {summary}")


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
    from hangnet.data.resim import resim as run

    summary = run(dataset, k, sigma_mm, workers, executor, address, split=split,
                  trajectories=trajectories)  # fmt: skip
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
    from hangnet.config import load_config
    from hangnet.config import preset as named
    from hangnet.eval.crosscheck import crosscheck as run

    if preset and config:
        raise HangnetError("give --preset or --config, not both")
    check_seed(seed)
    cfg = load_config(config) if config else named(preset or "paper")
    summary = run(cfg.with_seed(seed), n, out, workers)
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


def check_seed(seed: int) -> None:
    """A dataset seed the config accepts: Config.with_seed copies without validating."""
    if not 0 <= seed < 2**63:
        raise HangnetError(f"--seed must lie in 0..2**63-1 (got {seed})")


def with_engine(cfg, name: str):
    """The config with `engine.name` set; an unknown name is a one-line error."""
    from hangnet.config import EngineConfig

    if name not in ("hangnet", "blender"):
        raise HangnetError(f"unknown --engine {name!r}: use hangnet or blender")
    engine = EngineConfig(name=name, version=cfg.engine.version, blender=cfg.engine.blender)
    return cfg.model_copy(update={"engine": engine})


@app.command()
def info(dataset: Path) -> None:
    """Counts, hang rate, config summary and failures of a dataset."""
    from hangnet.data.dataset import Dataset

    typer.echo(Dataset(dataset).describe())


@app.command()
def show(
    dataset: Path,
    n: int = typer.Option(16, "--n", help="Depth images to draw"),
    out: Path = typer.Option(Path("grid.png"), "--out", help="PNG to write"),
) -> None:
    """Draw depth images (gist_stern) with labels, and CoM trajectories."""
    from hangnet.data.dataset import Dataset
    from hangnet.data.show import show as draw

    typer.echo(f"wrote {draw(Dataset(dataset), n, out)}")


@app.command()
def split(
    dataset: Path,
    seed: int = typer.Option(0, "--seed", help="Split seed (stored as split_seed)"),
    test: float = typer.Option(0.2, "--test", help="Fraction held out for test"),
    val: float = typer.Option(0.2, "--val", help="Fraction of the rest for validation"),
) -> None:
    """Write stratified train/val/test splits into a finished dataset."""
    import numpy as np

    from hangnet.data.split import write_split

    counts = np.bincount(write_split(dataset, seed, test, val), minlength=256)
    typer.echo(f"{dataset}: train {counts[0]}  val {counts[1]}  test {counts[2]} (seed {seed})")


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


@app.command()
def train(
    dataset: Path,
    task: str = typer.Option(..., "--task", help="classification, regression, multi or state"),
    out: Path = typer.Option(..., "--out", help="Model directory (a sweep: a folder of t*/)"),
    recipe: str = typer.Option(
        "paper", "--recipe", help="paper (the paper's nets and training) or res (HANGres, multi)"
    ),
    soft_labels: bool = typer.Option(
        None, "--soft-labels/--hard-labels", help="Train on p_floor_sim (needs hangnet resim)"
    ),
    mirror: str = typer.Option(
        None, "--mirror", help="auto, on or off: flip images where the setup is mirror-symmetric"
    ),
    train_limit: int = typer.Option(
        None, "--train-limit", help="Train on the first N training samples only (learning curves)"
    ),
    init: str = typer.Option(
        None, "--init", help="Start from this model directory's weights (fine-tuning)"
    ),
    anchor: bool = typer.Option(
        None,
        "--anchor/--no-anchor",
        help="HANGres: trajectory as offsets from the visible centroid",
    ),
    release_weight: float = typer.Option(
        None, "--release-weight", help="multi: extra weight of the t = 0 frame's error"
    ),
    epochs: int = typer.Option(None, "--epochs", help="Epochs (default 10, paper 4.1.1)"),
    batch_size: int = typer.Option(None, "--batch-size", help="Batch size (default 32)"),
    lr: float = typer.Option(None, "--lr", help="Adam learning rate (default 1e-4)"),
    micro_batch: int = typer.Option(
        None, "--micro-batch", help="Images per pass, gradients summed (0: 8 on CPU, all on GPU)"
    ),
    seed: int = typer.Option(0, "--seed", help="Weights and batch order seed"),
    time_step: int = typer.Option(None, "--time-step", help="Regression: frame (default 50)"),
    sweep: bool = typer.Option(False, "--sweep", help="Regression: one model per t=0,10,..,50"),
    all_steps: bool = typer.Option(False, "--all-steps", help="Regression: sweep all 51 steps"),
    l2: float = typer.Option(None, "--l2", help="L2 strength (classification default 0.001)"),
    channels_last: bool = typer.Option(
        True,
        "--channels-last/--no-channels-last",
        help="NHWC memory layout (faster, same arithmetic)",
    ),
    bf16: bool = typer.Option(
        None,
        "--bf16/--no-bf16",
        help="bfloat16 autocast for the forward pass (default: where the processor has it)",
    ),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda"),
    threads: int = typer.Option(0, "--threads", help="CPU threads (0: all cores)"),
) -> None:
    """Train HANGnet (regression), HANGnet_classify or the multi-head net; resumes if killed."""
    from hangnet.models.nets import parameter_report
    from hangnet.train.config import TrainConfig
    from hangnet.train.trainer import train as run
    from hangnet.train.trainer import train_sweep

    if (sweep or all_steps) and task != "regression":
        raise HangnetError("--sweep and --all-steps apply to --task regression only")
    if (sweep or all_steps) and time_step is not None:
        raise HangnetError("give --time-step or --sweep/--all-steps, not both")
    cfg = TrainConfig.for_task(task, recipe, epochs=epochs, batch_size=batch_size, lr=lr,
                               seed=seed, time_step=time_step, l2=l2, channels_last=channels_last,
                               bf16=bf16, micro_batch=micro_batch, soft_labels=soft_labels,
                               mirror=mirror, train_limit=train_limit, init=init,
                               anchor=anchor, release_weight=release_weight)  # fmt: skip
    if task == "state":
        from hangnet.train.state import train_state

        typer.echo(f"wrote {train_state(dataset, out, cfg, threads or None)}")
        return
    from hangnet.data.dataset import Dataset

    cam = Dataset(dataset).attrs["camera"]
    params = cfg.architecture_params(mirror=False, camera=cam)
    try:
        typer.echo(
            parameter_report(cfg.architecture_name(), (cam["height"], cam["width"]), **params)
        )
    except ValueError as exc:  # the images do not fit the network
        raise HangnetError(f"{dataset}: {exc}") from None
    if sweep or all_steps:
        steps = list(range(51)) if all_steps else [0, 10, 20, 30, 40, 50]
        dirs = train_sweep(dataset, out, steps, cfg, device, threads or None)
        typer.echo(f"wrote {len(dirs)} models under {out}")
    else:
        typer.echo(f"wrote {run(dataset, out, cfg, device, threads or None)}")


@app.command()
def evaluate(
    dataset: Path,
    models: list[Path] = typer.Argument(..., help="Model directories or sweep folders"),
    out: Path = typer.Option(Path("report"), "--out", help="Report folder"),
) -> None:
    """Table 1, Figs. 4-6, ROC/PR, calibration and baselines on the test split."""
    from hangnet.eval.report import evaluate as run

    typer.echo(f"wrote {run(dataset, models, out) / 'report.md'}")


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
) -> None:
    """Where to let go: planners judged by simulating every release they choose."""
    from hangnet.plan.closed_loop import plan

    check_seed(seed)
    names = tuple(p.strip() for p in planners.split(",") if p.strip()) or None
    summary = plan(models, out, trials=trials, seed=seed, planners=names, grasp=grasp, m=m,
                   k=k, noise_mm=noise_mm)  # fmt: skip
    for name, s in summary["planners"].items():
        lo, hi = s["interval_95"]
        typer.echo(f"{name:>8}: hanged {s['success_rate']:.1%} ({lo:.1%}-{hi:.1%}) of "
                   f"{s['trials']}, {s['images_per_decision']:.0f} images, "
                   f"{s['seconds_per_decision'] * 1000:.0f} ms per decision")  # fmt: skip
    typer.echo(f"wrote {out / 'report.md'}")


@app.command()
def predict(
    model: Path,
    files: list[Path] = typer.Argument(..., help="16-bit PNG (mm) or .npy (float m, uint16 mm)"),
    as_json: bool = typer.Option(False, "--json", help="One JSON object per line"),
) -> None:
    """Predict hanged/floor (or the position) for depth images."""
    import json

    from hangnet.models.depth_input import read_depth_file
    from hangnet.models.files import load_model
    from hangnet.models.predict_text import describe

    loaded = load_model(model)
    for path in files:
        depth_mm = read_depth_file(path)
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
