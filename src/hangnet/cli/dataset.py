"""Commands that make, inspect and split datasets: generate, resim, crosscheck, info,
check, show, split, and config (a preset to copy).
"""

from __future__ import annotations

from pathlib import Path

import typer

from hangnet.cli.app import FORCE, PRESET_HELP, app, named_config


@app.command()
def generate(
    out: Path = typer.Option(..., "--out", help="Output dataset directory, e.g. data/paper.zarr"),
    n: int = typer.Option(..., "--n", help="Number of trials"),
    seed: int = typer.Option(0, "--seed", help="Dataset seed"),
    preset: str = typer.Option(None, "--preset", help=PRESET_HELP),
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
    force: bool = FORCE,
) -> None:
    """Simulate trials and write (or finish) a dataset."""
    from hangnet import api

    summary = api.generate(named_config(preset, config), n, out, seed=seed, workers=workers,
                           batch=batch, engine=engine, device=device, executor=executor,
                           address=address, compile=compile, resim=resim,
                           sigma_mm=sigma_mm, force=force)  # fmt: skip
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
    preset: str = typer.Option(None, "--preset", help=PRESET_HELP),
    config: Path = typer.Option(None, "--config", help="YAML or TOML config file"),
    workers: int = typer.Option(1, "--workers", help="Processes per engine"),
    force: bool = FORCE,
) -> None:
    """Run the same trials in hangnet and in Blender, and compare (needs install-blender)."""
    from hangnet import api

    summary = api.crosscheck(
        named_config(preset, config), n, out, seed=seed, workers=workers, force=force
    )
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
def check(dataset: Path) -> None:
    """Read every array and chunk of a dataset once, and name what is missing or damaged."""
    from hangnet import api
    from hangnet.errors import HangnetError

    problems = api.check_dataset(dataset)
    for line in problems[1:]:
        typer.echo(f"hangnet: {dataset}: {line}", err=True)
    if problems:
        count = f"; {len(problems)} problems in all" if len(problems) > 1 else ""
        raise HangnetError(f"{dataset} is damaged: {problems[0]}{count}")
    typer.echo(f"{dataset}: whole: every array there, every chunk of its samples read")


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


@app.command("config")
def show_config(
    preset: str = typer.Option("paper", "--preset", help=PRESET_HELP),
    out: Path = typer.Option(None, "--out", help="Write it to a .yaml or .toml file"),
    force: bool = typer.Option(False, "--force", help="Replace an existing --out file"),
) -> None:
    """Print (or save) a preset's full config, to copy and edit."""
    import yaml

    from hangnet import api

    cfg = api.preset(preset)
    if out:
        cfg.save(out, force=force)
        typer.echo(f"wrote {out}")
    else:
        typer.echo(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
