"""hangnet's public Python API: what each `hangnet` command does, as a function.

Every name here is also a lazy attribute of the package (`hangnet.generate`,
`hangnet.train`, ...), so `import hangnet` stays light until one is used.
Arguments after the first few are keyword-only; errors a user can fix are
`hangnet.errors.HangnetError`, with one line that names the problem and the fix.

The examples below form one pipeline on the "tiny" preset (seconds, not
minutes), run in order in one folder: each builds on the files written by the
ones before it, as a script would (tests/test_api.py runs them).

>>> import hangnet
>>> cfg = hangnet.preset("tiny")
>>> hangnet.generate(cfg, 32, "tiny.zarr", seed=0, progress=False).n
32
>>> counts = hangnet.split("tiny.zarr", seed=0)
>>> model_dir = hangnet.train("tiny.zarr", "classification", "tiny-classify",
...                           epochs=1, progress=False)
>>> report = hangnet.evaluate("tiny.zarr", [model_dir], "tiny-report")
>>> report.name
'report.md'
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from hangnet.errors import HangnetError

if TYPE_CHECKING:  # imported on first use, by __getattr__ below
    from hangnet.config import Config, load_config, preset
    from hangnet.plan import plan_grasp, plan_release
    from hangnet.sim.trial import Simulator

__all__ = [
    "Config",
    "preset",
    "load_config",
    "generate",
    "resim",
    "open_dataset",
    "show",
    "split",
    "train",
    "evaluate",
    "robustness",
    "load_model",
    "plan_release",
    "plan_grasp",
    "Simulator",
]

# The regression sweep of Figs. 4 and 5: the paper's time steps, or every frame.
SWEEPS = {"paper": (0, 10, 20, 30, 40, 50), "all": tuple(range(51))}


def as_config(config: Config | str | Path) -> Config:
    """A `Config` from itself, a preset's name, or a YAML/TOML file's path.

    >>> as_config("tiny").garment.resolution
    (7, 7)
    """
    from hangnet.config import Config, load_config, preset

    if isinstance(config, Config):
        return config
    path = Path(config)
    if path.suffix in (".yaml", ".yml", ".toml") or path.exists():
        return load_config(path)
    return preset(str(config))


def generate(
    config: Config | str | Path,
    n: int,
    out: str | Path,
    *,
    seed: int = 0,
    workers: int = 1,
    batch: int | None = None,
    engine: str | None = None,
    device: str = "cpu",
    executor: str = "local",
    address: str | None = None,
    compile: bool = False,
    resim: int = 0,
    sigma_mm: float = 1.0,
    progress: bool = True,
):
    """Simulate `n` trials into the dataset `out`, or finish it if a run was killed.

    `config`: a `Config`, a preset's name or a config file. `batch` trials
    per shard (None: the config's; 64 under Blender). `engine` overrides the
    config's ("hangnet" or "blender"). `workers` processes of one CPU thread
    each, on this machine (`executor="local"`) or a Ray cluster ("ray", at
    `address`). `resim` > 0 also drops that many perturbed copies of each
    garment, with `sigma_mm` of noise on every vertex (see `resim`).
    Returns a `data.generate.Summary` (counts, hang rate, wall time).

    >>> s = generate("tiny", 8, "tiny-8.zarr", seed=1, progress=False)
    >>> s.n, s.ok + s.failed
    (8, 8)
    """
    from hangnet.data.generate import generate as run
    from hangnet.data.resim import ResimSpec

    cfg = as_config(config)
    if engine is not None:
        cfg = cfg.with_engine(engine)
    cfg = cfg.with_batch(batch).with_seed(seed)
    spec = ResimSpec(resim, sigma_mm).check() if resim else None
    return run(cfg, n, out, workers, device, executor, address, compile, progress, resim=spec)


def resim(
    dataset: str | Path,
    *,
    k: int = 8,
    sigma_mm: float = 1.0,
    workers: int = 1,
    split: str | None = None,
    trajectories: bool = False,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
):
    """Drop each ok sample's released garment `k` more times, each with its own
    Gaussian noise of `sigma_mm` on every vertex: the outcome's own probability,
    stored as `p_floor_sim`. `split` limits it to one split's samples;
    `trajectories` keeps the copies' CoM mean and spread per frame. Resumable.
    Returns a `data.resim.ResimSummary`.

    >>> resim("tiny-8.zarr", k=2, progress=False).samples <= 8
    True
    """
    from hangnet.data.resim import resim as run

    return run(dataset, k, sigma_mm, workers, executor, address, progress, split=split,
               trajectories=trajectories)  # fmt: skip


def open_dataset(path: str | Path):
    """A dataset for reading (`data.dataset.Dataset`): arrays by name, `attrs`,
    `config`, `split_indices(name)` and `info()`.

    >>> ds = open_dataset("tiny.zarr")
    >>> len(ds), ds["depth_mm"].shape[1:]
    (32, (240, 240))
    >>> len(ds.split_indices("train")) > 0
    True
    """
    from hangnet.data.dataset import Dataset

    return Dataset(path)


def show(
    dataset: str | Path,
    *,
    n: int = 16,
    out: str | Path = "grid.png",
    seed: int = 0,
    sensor: str | None = None,
) -> Path:
    """Draw `n` of a dataset's depth images (chosen by `seed`) with their labels,
    and every sample's CoM height against time, into the PNG `out`. With
    `sensor` (a name of `data.sensors.SENSORS`), draw each image clean, through
    that sensor model, and their difference instead.

    >>> show("tiny.zarr", n=4, out="tiny.png").stat().st_size > 0
    True
    >>> show("tiny.zarr", n=2, out="tiny-kinect.png", sensor="kinect-v1").name
    'tiny-kinect.png'
    """
    from hangnet.data.show import show as draw
    from hangnet.data.show import show_sensor

    if sensor is not None:
        return show_sensor(open_dataset(dataset), sensor, n, out, seed)
    return draw(open_dataset(dataset), n, out, seed)


def split(
    dataset: str | Path, *, seed: int = 0, test: float = 0.2, val: float = 0.2
) -> dict[str, int]:
    """Write stratified train/val/test splits into a finished dataset: `test` of
    the ok samples held out, then `val` of the rest. Returns the counts.

    >>> sorted(split("tiny-8.zarr", seed=0))
    ['test', 'train', 'val']
    """
    import numpy as np

    from hangnet.data.split import SPLIT_NAMES, write_split

    codes = write_split(dataset, seed, test, val)
    counts = np.bincount(codes, minlength=256)
    return {name: int(counts[code]) for name, code in SPLIT_NAMES.items()}


def train(
    dataset: str | Path,
    task: str,
    out: str | Path,
    *,
    recipe: str = "paper",
    sweep: str | Sequence[int] | None = None,
    device: str = "cpu",
    threads: int | None = None,
    progress: bool = True,
    **options,
):
    """Train a model on a split dataset's train and val splits; resumes if killed.

    `task`: "classification" (HANGnet_classify), "regression" (HANGnet, the
    CoM at `time_step`), "multi" (trajectory and P(floor) together) or
    "state" (from the pin's vertex and location). `recipe`: "paper" (the
    paper's networks and training) or "res" (HANGres, task multi).
    `options` override the recipe's settings: any field of
    `training.config.TrainConfig`, e.g. `epochs=2, lr=1e-3`. `sweep` (regression
    only): "paper" (t = 0, 10, ..., 50), "all" (every frame) or a list of
    time steps, one model each under out/t00, out/t10, ...
    Returns the model directory (a list of them for a sweep).

    >>> train("tiny.zarr", "regression", "tiny-t50", epochs=1, progress=False).name
    'tiny-t50'
    >>> train("tiny.zarr", "regression", "tiny-sweep", sweep=[0, 50], epochs=1,
    ...       progress=False)[0].name
    't00'
    """
    from hangnet.training.config import TrainConfig

    if sweep is not None and task != "regression":
        raise HangnetError("--sweep and --all-steps apply to --task regression only")
    if sweep is not None and options.get("time_step") is not None:
        raise HangnetError("give --time-step or --sweep/--all-steps, not both")
    cfg = TrainConfig.for_task(task, recipe, **checked_options(options))
    if task == "state":
        from hangnet.training.state import train_state

        return train_state(dataset, out, cfg, threads, progress)
    steps = sweep_steps(sweep)
    report = network_report(dataset, cfg)
    if progress:
        print(report)
    if steps is None:
        from hangnet.training.trainer import train as run

        return run(dataset, out, cfg, device, threads, progress)
    from hangnet.training.trainer import train_sweep

    return train_sweep(dataset, out, steps, cfg, device, threads, progress)


def checked_options(options: dict) -> dict:
    """The training options, each a field of TrainConfig; an unknown one is an error."""
    from dataclasses import fields

    from hangnet.training.config import TrainConfig

    known = {f.name for f in fields(TrainConfig)} - {"task"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise HangnetError(
            f"unknown training option {unknown[0]!r}: use one of {', '.join(sorted(known))}"
        )
    return options


def sweep_steps(sweep: str | Sequence[int] | None) -> list[int] | None:
    """The time steps of a regression sweep, or None for a single model."""
    if sweep is None:
        return None
    if isinstance(sweep, str):
        if sweep not in SWEEPS:
            raise HangnetError(f"unknown sweep {sweep!r}: use {', '.join(SWEEPS)} or a list")
        return list(SWEEPS[sweep])
    return [int(t) for t in sweep]


def network_report(dataset: str | Path, cfg) -> str:
    """The network's layers and parameter count for the dataset's images; an
    error if the images do not fit it."""
    from hangnet.data.dataset import Dataset
    from hangnet.models.nets import parameter_report

    camera = Dataset(dataset).attrs["camera"]
    params = cfg.architecture_params(mirror=False, camera=camera)
    try:
        shape = cfg.transform((camera["height"], camera["width"])).input_hw
        return parameter_report(cfg.architecture_name(), shape, **params)
    except ValueError as exc:  # the images do not fit the network
        raise HangnetError(f"{dataset}: {exc}") from None


def evaluate(
    dataset: str | Path,
    models: Sequence[str | Path],
    out: str | Path = "report",
    *,
    sensor: str = "ideal",
    align_camera: bool = False,
) -> Path:
    """Evaluate models (directories or sweep folders) on the test split: the
    paper's Table 1 and Figs. 4-6, ROC/PR, calibration, baselines and the
    physics ceiling, into out/report.md with its figures. `sensor` passes the
    test images through a depth sensor model (docs/sensors.md); `align_camera`
    then aligns each from its camera's pose to the calibrated camera
    (docs/real-camera.md). Returns report.md's path.

    >>> evaluate("tiny.zarr", ["tiny-t50", "tiny-sweep"], "tiny-report-2").exists()
    True
    >>> "kinect-v1" in evaluate("tiny.zarr", ["tiny-t50"], "tiny-kinect", sensor="kinect-v1"
    ...                         ).read_text()
    True
    """
    from hangnet.eval.report import evaluate as run

    return run(dataset, [Path(m) for m in models], out, sensor, align_camera) / "report.md"


def robustness(
    models: Sequence[str | Path],
    datasets: Sequence[str | Path],
    out: str | Path = "robustness",
    *,
    sensors: Sequence[str] = ("ideal",),
    progress: bool = True,
    align_camera: bool = False,
) -> Path:
    """Score classifiers (and state models) on every test condition: each
    dataset's test split through each depth sensor model. Writes a table of
    ROC-AUC and hanged F1, rows models and columns conditions, to
    out/robustness.md (and robustness.json), with a progress bar unless
    `progress` is False; returns its path. With `align_camera`, each image is
    first aligned from its own camera pose (a dataset's `camera_pose`) to the
    calibrated camera, as a robot with a calibrated but moved camera would
    (docs/real-camera.md).

    >>> "kinect-v1" in robustness(["tiny-classify"], ["tiny.zarr"], "tiny-robust",
    ...                           sensors=["ideal", "kinect-v1"], progress=False).read_text()
    True
    """
    from hangnet.eval.robustness import robustness as run

    return run([Path(m) for m in models], [Path(d) for d in datasets], list(sensors), out,
               progress, align_camera)  # fmt: skip


def load_model(directory: str | Path):
    """A trained model from its directory (`models.files.Model`, or a
    `models.state.StateModel`), checked against its meta.json.

    >>> model = load_model("pretrained/paper-classify")
    >>> model.task
    'multi'
    """
    from hangnet.models.files import load_model as load

    return load(directory)


def __getattr__(name: str):
    # Lazy: the config pulls in pydantic, the simulator torch and Numba, the
    # planner its models; `hangnet info` needs none of them.
    if name in ("Config", "preset", "load_config"):
        from hangnet import config

        return getattr(config, name)
    if name == "Simulator":
        from hangnet.sim.trial import Simulator

        return Simulator
    if name in ("plan_release", "plan_grasp"):
        from hangnet import plan

        return getattr(plan, name)
    raise AttributeError(f"module 'hangnet.api' has no attribute {name!r}")
