"""Commands for people: label images by hand, compare with a model, browse a dataset."""

from __future__ import annotations

from pathlib import Path

import typer

from hangnet.cli.app import app, echo_now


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

    from hangnet import api

    if name is None:
        try:
            name = getpass.getuser()
        except (OSError, KeyError):  # no user name in some containers
            name = "anonymous"
    api.run_labelling(dataset, labels, n, split, seed, name, port, browser, echo_now)


@app.command()
def compare(
    dataset: Path,
    human: Path = typer.Option(..., "--human", help="Labels file written by hangnet label"),
    model: Path = typer.Option(..., "--model", help="Trained classification model directory"),
    out: Path = typer.Option(..., "--out", help="Report directory (report.md and PNGs)"),
) -> None:
    """The paper's Table 2: a model against the human labels on the same samples."""
    from hangnet import api

    typer.echo(f"wrote {api.compare_with_model(dataset, human, model, out)}")


@app.command()
def view(
    dataset: Path,
    model: Path = typer.Option(None, "--model", help="Also show this model's predictions"),
    port: int = typer.Option(0, "--port", help="Port on 127.0.0.1 (default: a free one)"),
    browser: bool = typer.Option(True, "--browser/--no-browser", help="Open a browser"),
) -> None:
    """Browse a dataset: depth images, labels and CoM trajectories, by split and label."""
    from hangnet import api

    api.run_viewer(dataset, model, port, browser, echo_now)
