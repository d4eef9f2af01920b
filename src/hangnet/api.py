"""hangnet's public Python API: what each `hangnet` command does, as a function.

Every name here is also a lazy attribute of the package (`hangnet.generate`,
`hangnet.train`, ...), so `import hangnet` stays light until one is used.
Arguments after the first few are keyword-only; errors a user can fix are
`hangnet.HangnetError`, with one line that names the problem and the fix.
A name whose home already has the API's shape (`load_model`, `predict`, ...)
is handed on from there by `__getattr__` below, not wrapped.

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
from hangnet.outputs import claim_figure, claim_report

if TYPE_CHECKING:  # the names handed on are imported on first use, by __getattr__
    from hangnet.config import Config, load_config
    from hangnet.data.dataset import Dataset
    from hangnet.data.generate import Summary
    from hangnet.data.resim import ResimSummary
    from hangnet.label.compare import compare_with_model
    from hangnet.label.labelling import run_labelling
    from hangnet.label.view import run_viewer
    from hangnet.models.export import export_onnx
    from hangnet.models.files import load_model
    from hangnet.models.predict import align_depth, predict
    from hangnet.plan import plan_grasp, plan_release
    from hangnet.plan.closed_loop import evaluate_planners
    from hangnet.presets import preset
    from hangnet.sim.trial import Simulator

__all__ = [
    "Config", "preset", "load_config",
    "generate", "resim", "open_dataset", "check_dataset", "show", "split", "crosscheck",
    "train", "evaluate", "robustness", "load_model", "predict", "align_depth", "export_onnx",
    "run_labelling", "compare_with_model", "run_viewer",
    "Simulator", "plan_release", "plan_grasp", "evaluate_planners", "plan_views",
    "HangnetError",
]  # fmt: skip


def _as_config(config: Config | str | Path) -> Config:
    """A `Config` from itself, a preset's name, or a YAML/TOML file's path.

    >>> _as_config("tiny").garment.resolution
    (7, 7)
    """
    from hangnet.config import Config, load_config
    from hangnet.presets import preset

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
    force: bool = False,
) -> Summary:
    """Simulate `n` trials into the dataset `out`, or finish it if a run was killed.

    `config`: a `Config`, a preset's name or a config file. `batch` trials
    per shard (None: the config's; 64 under Blender). `engine` overrides the
    config's ("hangnet" or "blender"). `workers` processes of one CPU thread
    each, on this machine (`executor="local"`) or a Ray cluster ("ray", at
    `address`). `resim` > 0 also drops that many perturbed copies of each
    garment, with `sigma_mm` of noise on every vertex (see `resim`).
    `out` holding anything but this dataset is refused, unless `force`
    replaces it. Returns a `data.generate.Summary` (counts, hang rate, wall time).

    >>> s = generate("tiny", 8, "tiny-8.zarr", seed=1, progress=False)
    >>> s.n, s.ok + s.failed
    (8, 8)
    """
    from hangnet.data.generate import generate as run
    from hangnet.data.resim import ResimSpec

    cfg = _as_config(config)
    if engine is not None:
        cfg = cfg.with_engine(engine)
    cfg = cfg.with_batch(batch).with_seed(seed)
    spec = ResimSpec(resim, sigma_mm).check("--resim") if resim else None
    return run(cfg, n, out, workers, device, executor, address, compile, progress, resim=spec,
               force=force)  # fmt: skip


def resim(dataset: str | Path, *, k: int = 8, sigma_mm: float = 1.0, workers: int = 1,
          split: str | None = None, trajectories: bool = False, executor: str = "local",
          address: str | None = None, progress: bool = True) -> ResimSummary:  # fmt: skip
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


def open_dataset(path: str | Path) -> Dataset:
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


def check_dataset(dataset: str | Path, *, read: bool = True) -> list[str]:
    """Every problem of a dataset, one line each naming the array and the samples:
    a missing array, another length, a chunk of written samples missing or (with
    `read`, every chunk read once) unreadable. [] for a whole dataset.

    >>> check_dataset("tiny.zarr")
    []
    """
    from hangnet.data.check import damage

    return damage(open_dataset(dataset), read)


def show(dataset: str | Path, *, n: int = 16, out: str | Path = "grid.png", seed: int = 0,
         sensor: str | None = None) -> Path:  # fmt: skip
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

    claim_figure(out)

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

    from hangnet.data.layout import SPLIT_NAMES
    from hangnet.data.split import write_split

    codes = write_split(dataset, seed, test, val)
    counts = np.bincount(codes, minlength=256)
    return {name: int(counts[code]) for name, code in SPLIT_NAMES.items()}


def crosscheck(config: Config | str | Path, n: int, out: str | Path, *, seed: int = 0,
               workers: int = 1, progress: bool = True, force: bool = False) -> dict:  # fmt: skip
    """Run the same `n` trials (pins drawn by `seed`) in hangnet and in Blender
    (`make install-blender`), `workers` processes each; write out/report.md and
    return its summary: `agreement`, `both_ok`, `engines` (each's `hang_rate`).

    >>> crosscheck("tiny", 8, "tiny-crosscheck")["both_ok"]  # doctest: +SKIP
    8
    """
    from hangnet.eval.crosscheck import crosscheck as run

    claim_report(out, "report.md", force, progress)
    return run(_as_config(config).with_seed(seed), n, out, workers, progress)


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
    force: bool = False,
    **options,
) -> Path | list[Path]:
    """Train a model on a split dataset's train and val splits; resumes if killed.

    `task`: "classification" (HANGnet_classify), "regression" (HANGnet, the
    CoM at `time_step`), "multi" (trajectory and P(floor) together) or
    "state" (from the pin's vertex and location). `recipe`: "paper" (the
    paper's networks and training) or "res" (HANGres, task multi).
    `options` override the recipe's settings: any field of
    `training.recipes.TrainConfig`, e.g. `epochs=2, lr=1e-3`. `sweep` (regression
    only): "paper" (t = 0, 10, ..., 50), "all" (every frame) or a list of
    time steps, one model each under out/t00, out/t10, ...
    `out` resumes a run killed there; holding anything else (another model,
    a dataset, other files) it is refused, unless `force` replaces it.
    Returns the model directory (a list of them for a sweep).

    >>> train("tiny.zarr", "regression", "tiny-t50", epochs=1, progress=False).name
    'tiny-t50'
    >>> train("tiny.zarr", "regression", "tiny-sweep", sweep=[0, 50], epochs=1,
    ...       progress=False)[0].name
    't00'
    """
    from hangnet.data.dataset import Dataset
    from hangnet.training.checkpoint import claim_model_folder
    from hangnet.training.recipes import TrainConfig, checked_options, sweep_steps

    if sweep is not None and task != "regression":
        raise HangnetError("--sweep and --all-steps apply to --task regression only")
    if sweep is not None and options.get("time_step") is not None:
        raise HangnetError("give --time-step or --sweep/--all-steps, not both")
    if threads is not None and threads < 0:
        raise HangnetError(f"--threads must be 0 (all cores) or more (got {threads})")
    cfg = TrainConfig.for_task(task, recipe, **checked_options(options))
    steps = sweep_steps(sweep)
    ds = Dataset(dataset)  # opened once for the whole run
    claim_model_folder(out, ds, task, steps is not None, force, progress)
    if task == "state":
        from hangnet.training.state import train_state

        return train_state(ds, out, cfg, threads, progress)
    report = _network_report(ds, cfg)
    if progress:
        print(report)
    if steps is None:
        from hangnet.training.loop import train as run

        return run(ds, out, cfg, device, threads, progress)
    from hangnet.training.loop import train_sweep

    return train_sweep(ds, out, steps, cfg, device, threads, progress)


def _network_report(ds, cfg) -> str:
    """The network's layers and parameter count for the images of the dataset `ds`
    (a `data.dataset.Dataset`); an error if the images do not fit it."""
    from hangnet.models.architectures import parameter_report

    camera = ds.attrs["camera"]
    params = cfg.architecture_params(mirror=False, camera=camera)
    try:
        shape = cfg.transform((camera["height"], camera["width"])).input_hw
        return parameter_report(cfg.architecture_name(), shape, **params)
    except ValueError as exc:  # the images do not fit the network
        raise HangnetError(f"{ds.path}: {exc}") from None


def evaluate(dataset: str | Path, models: Sequence[str | Path], out: str | Path = "report", *,
             sensor: str = "ideal", align_camera: bool = False, force: bool = False,
             progress: bool = True) -> Path:  # fmt: skip
    """Evaluate models (directories or sweep folders) on the test split: the
    paper's Table 1 and Figs. 4-6, ROC/PR, calibration, baselines and the
    physics ceiling, into out/report.md with its figures. `sensor` passes the
    test images through a depth sensor model (docs/sensors.md); `align_camera`
    then aligns each from its camera's pose to the calibrated camera
    (docs/real-camera.md). An earlier report at `out` is rewritten; anything
    else there is refused, unless `force` replaces it. Returns report.md's path.

    >>> evaluate("tiny.zarr", ["tiny-t50", "tiny-sweep"], "tiny-report-2").exists()
    True
    >>> "kinect-v1" in evaluate("tiny.zarr", ["tiny-t50"], "tiny-kinect", sensor="kinect-v1"
    ...                         ).read_text()
    True
    """
    from hangnet.eval.report import evaluate as run

    claim_report(out, "report.md", force, progress)
    return run(dataset, [Path(m) for m in models], out, sensor, align_camera) / "report.md"


def robustness(datasets: Sequence[str | Path], models: Sequence[str | Path],
               out: str | Path = "robustness", *, sensors: Sequence[str] = ("ideal",),
               progress: bool = True, align_camera: bool = False,
               background: bool = False, force: bool = False) -> Path:  # fmt: skip
    """Score classifiers (and state models) on every test condition: each
    dataset's test split through each depth sensor model. Writes a table of
    ROC-AUC and hanged F1, rows models and columns conditions, to
    out/robustness.md (and robustness.json), with a progress bar unless
    `progress` is False; returns its path. With `align_camera`, each image is
    first aligned from its own camera pose (a dataset's `camera_pose`) to the
    calibrated camera, as a robot with a calibrated but moved camera would
    (docs/real-camera.md). With `background`, what stands behind each garment
    and robot (a dataset with a room stores each trial's background) is first
    replaced by the empty scene, as `predict --background` does.

    >>> "kinect-v1" in robustness(["tiny.zarr"], ["tiny-classify"], "tiny-robust",
    ...                           sensors=["ideal", "kinect-v1"], progress=False).read_text()
    True
    """
    from hangnet.eval.robustness import robustness as run

    claim_report(out, "robustness.md", force, progress)
    return run([Path(m) for m in models], [Path(d) for d in datasets], list(sensors), out,
               progress, align_camera, background)  # fmt: skip


def plan_views(state: str | Path, out: str | Path, *, trials: int, seed: int, m: int = 16,
               noise_mm: float = 5.0, workers: int = 1, progress: bool = True,
               force: bool = False) -> dict:  # fmt: skip
    """The image planner's views of `trials` grasps (drawn by `seed`) at the state
    model's top `m` release points, each let go with `noise_mm` of placement noise:
    a dataset at `out` to fine-tune its image model on. Resumable. Returns its
    summary (`written`, `failed`, `hang_rate`, `seconds`).

    >>> plan_views("pretrained/paper-state", "views.zarr", trials=1, seed=0, m=2,
    ...            progress=False)["written"]  # doctest: +SKIP
    2
    """
    from hangnet.plan.views import plan_views as run

    return run(state, out, trials=trials, seed=seed, m=m, noise_mm=noise_mm, workers=workers,
               progress=progress, force=force)  # fmt: skip


def __getattr__(name: str):
    # Lazy: the config pulls in pydantic, the simulator torch and Numba, the
    # planner and the models theirs; `hangnet info` needs none of them.
    if name in ("Config", "load_config"):
        from hangnet import config as home
    elif name == "preset":
        from hangnet import presets as home
    elif name == "Simulator":
        from hangnet.sim import trial as home
    elif name in ("plan_release", "plan_grasp"):
        from hangnet import plan as home
    elif name == "evaluate_planners":
        from hangnet.plan import closed_loop as home
    elif name in ("predict", "align_depth"):
        from hangnet.models import predict as home
    elif name == "export_onnx":
        from hangnet.models import export as home
    elif name == "load_model":
        from hangnet.models import files as home
    elif name == "run_labelling":
        from hangnet.label import labelling as home
    elif name == "compare_with_model":
        from hangnet.label import compare as home
    elif name == "run_viewer":
        from hangnet.label import view as home
    else:
        raise AttributeError(f"module 'hangnet.api' has no attribute {name!r}")
    return getattr(home, name)
