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
    compile: bool = typer.Option(False, "--compile/--no-compile", help="torch.compile the solver"),
) -> None:
    """Simulate trials and write (or finish) a dataset."""
    from hangnet.config import GenerationConfig, load_config
    from hangnet.config import preset as named
    from hangnet.data.generate import generate as run

    if preset and config:
        raise HangnetError("give --preset or --config, not both")
    cfg = load_config(config) if config else named(preset or "paper")
    if batch is not None:
        if batch <= 0 or batch % cfg.generation.chunk_size:
            raise HangnetError(
                f"--batch must be a positive multiple of the chunk size {cfg.generation.chunk_size}"
            )
        gen = GenerationConfig(batch_size=batch, chunk_size=cfg.generation.chunk_size)
        cfg = cfg.model_copy(update={"generation": gen})
    if seed < 0:
        raise HangnetError(f"--seed must be non-negative (got {seed})")
    summary = run(cfg.with_seed(seed), n, out, workers, device, executor, address, compile)
    typer.echo(f"{out}: {summary}")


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
        typer.echo("hangnet: interrupted; finished samples are kept, rerun to resume", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
