"""What a training run is: everything that changes the weights it produces.

A resumed run must be the same run, so the checkpoint stores this config and
`hangnet train` refuses to resume under a different one, naming the key.
The device and thread count are *how* it runs, not *what*, and are left out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING

from hangnet.errors import HangnetError

if TYPE_CHECKING:  # torch is imported where a device is asked about, not to read a config
    import torch

TASKS = ("classification", "regression", "multi", "state")
RECIPES = ("paper", "res")
REGRESSION_WEIGHTS = (0.033, 0.033, 0.33)  # eq. 1: Z, which decides the label, counts 10x
L2_STRENGTH = 0.001  # the paper's published code; its text says 0.01


def option(default, help: str, flag: str | None = None):
    """A field that is also a `hangnet train` option: `help` is its help text,
    `flag` its switch pair where the default "--name/--no-name" reads badly."""
    return field(default=default, metadata={"help": help, "flag": flag})


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a training run. The fields made with `option` are
    `hangnet train`'s options (cli.py builds them from here) and the keyword
    options of `hangnet.train`."""

    task: str
    epochs: int = option(10, "Epochs (paper 4.1.1)")
    batch_size: int = option(32, "Batch size (paper 4.1.1)")
    lr: float = option(1e-4, "Learning rate (paper 4.1.1 and 4.2.1)")
    seed: int = option(0, "Weights and batch order seed")
    time_step: int | None = option(None, "Regression: the frame whose CoM is predicted")
    loss_weights: tuple[float, float, float] = REGRESSION_WEIGHTS  # eq. 1
    # Classification: 0.001, the paper's published training code (its text says
    # 0.01, which stops learning: docs/models.md).
    l2: float = option(0.0, "L2 strength on the kernels (classification: 0.001)")
    floor_loss_weight: float = option(1.0, "multi: the BCE's weight beside the trajectory loss")
    trajectory_weight: float = option(1.0, "multi: eq. 1's weight beside the BCE")
    # multi: eq. 1 at t = 0 once more, with this weight beside the whole
    # trajectory's mean. The release frame is certain while later frames are
    # partly chance, whose errors would otherwise drown its own.
    release_weight: float = option(0.0, "multi: extra weight of the t = 0 frame's error")
    # The network: None is the paper's for the task; "HANGres" with its width
    # and downsampling (models/nets.py).
    architecture: str | None = option(
        None, "A network of models/nets.py for the task (none: the task's own, e.g. HANGnet)"
    )
    width: int = option(16, "HANGres: filters of its first stage")
    crop: int = option(112, "HANGres: the garment's crop, in pixels of the image")
    downsample: int = option(1, "HANGres: image pixels per input pixel")
    anchor: bool = option(False, "HANGres: the trajectory as offsets from the visible centroid")
    # HANGres's garment is the pixels nearer than the empty scene. None takes
    # the margins that --sensor's noise needs (data/sensors.py, garment_margin):
    # 3 mm and 1 pixel for exact images.
    garment_mm: float | None = option(
        None, "HANGres: garment pixels lie this much nearer than the empty scene (none: --sensor's)"
    )
    scene_window: int | None = option(
        None, "HANGres: the empty scene's nearest depth over this many pixels (none: --sensor's)"
    )
    init: str | None = option(None, "Start from this model directory's weights (fine-tuning)")
    optimizer: str = option("adam", "adam (the paper's) or adamw (decoupled weight decay)")
    weight_decay: float = option(0.0, "adamw's weight decay")
    # "constant" (the paper), or "onecycle": the rate rises for the first 20 %
    # of the steps to `lr`, then falls along a cosine to nearly 0.
    schedule: str = option("constant", "constant (the paper's) or onecycle")
    # "balanced" (the paper: N / (2 N_c) per class), or "none": plain BCE,
    # whose probabilities are calibrated.
    class_weights: str = option("balanced", "balanced (the paper's) or none (calibrated)")
    # "off", or "on": flip each training image left to right at random, its
    # targets mirrored, and average each test image with its flip. Valid
    # only where the setup is mirror-symmetric as the camera sees it
    # (sim/symmetry.py); "auto" decides that from the dataset's config.
    mirror: str = option("off", "auto, on or off: flip images where the setup is symmetric")
    soft_labels: bool = option(
        False, "Train on p_floor_sim (needs hangnet resim)", "--soft-labels/--hard-labels"
    )
    # Train on the first N training samples only (0: all), e.g. for a learning curve.
    train_limit: int = option(0, "Train on the first N training samples only (0: all)")
    select: str = option("last", "last, or best_val: keep the epoch of lowest validation loss")
    # NHWC: the same float32 arithmetic, 2-2.5x faster on the CPU (docs/models.md).
    channels_last: bool = option(True, "NHWC memory layout (faster, same arithmetic)")
    # bfloat16 autocast for the forward pass (weights, loss and Adam stay float32):
    # 1.6-2.2x faster at the same validation accuracy where the processor does
    # bfloat16 itself (AMX or AVX-512 BF16, or a GPU), 9x slower where it must
    # emulate it (AVX2 only; docs/models.md). None: use it where it is native.
    bf16: bool | None = option(None, "bfloat16 autocast (default: where the processor has it)")
    # Images per forward/backward pass. Each batch's gradient is accumulated over
    # pieces of this size: the losses are means over the batch, so the update is
    # the batch's (up to float rounding). 0: 8 on the CPU, where a piece's
    # full-resolution activations then stay in cache (1.5-1.7x faster than 32 at
    # once, docs/models.md), and the whole batch on a GPU.
    micro_batch: int = option(0, "Images per pass, gradients summed (0: 8 on CPU, all on GPU)")
    # Training and validation images go through this depth sensor model
    # (data/sensors.py), its noise drawn anew in each epoch.
    sensor: str = option("ideal", "Depth sensor model for the images: ideal, kinect-v1 or tof")
    # What the network sees of the preprocessed image (data/preprocess.py):
    # "plain", the image itself; "published", the paper's code's resize of
    # 240 x 320 images to 180 x 240 with anti-aliasing, in [-1, 1]. "auto" is
    # "published" for 240 x 320 images (the published camera), else "plain".
    input_transform: str = option("auto", "auto, plain or published: the image the network sees")

    @staticmethod
    def for_task(task: str, recipe: str = "paper", **overrides) -> TrainConfig:
        """A recipe's settings for a task, with `overrides` (None values ignored).

        "paper": the paper's networks and training (sections 3 and 4).
        "res": HANGres, trajectory and P(floor) together (task multi only),
        trained as measured best on the 2-core CPU (docs/models.md).
        """
        if task not in TASKS:
            raise HangnetError(f"unknown task {task!r}: use one of {', '.join(TASKS)}")
        if recipe not in RECIPES:
            raise HangnetError(f"unknown recipe {recipe!r}: use one of {', '.join(RECIPES)}")
        if recipe == "res" and task != "multi":
            raise HangnetError("--recipe res trains the multi task: use --task multi")
        defaults = {"task": task, **TASK_DEFAULTS[task], **(RES_RECIPE if recipe == "res" else {})}
        defaults |= {k: v for k, v in overrides.items() if v is not None}
        cfg = TrainConfig(**defaults)
        cfg.check()
        return cfg

    def check(self, n_frames: int = 51) -> None:
        if self.epochs <= 0 or self.batch_size <= 0:
            raise HangnetError("--epochs and --batch-size must be positive")
        if self.micro_batch < 0:
            raise HangnetError(f"--micro-batch must be 0 (auto) or more (got {self.micro_batch})")
        if self.lr <= 0:
            raise HangnetError(f"--lr must be positive (got {self.lr})")
        if self.select not in ("last", "best_val"):
            raise HangnetError(f"select must be 'last' or 'best_val' (got {self.select!r})")
        for key, allowed in (("optimizer", ("adam", "adamw")),
                             ("schedule", ("constant", "onecycle")),
                             ("class_weights", ("balanced", "none")),
                             ("mirror", ("off", "on", "auto")),
                             ("input_transform", ("auto", "plain", "published"))):  # fmt: skip
            value = getattr(self, key)
            if value not in allowed:
                flag = key.replace("_", "-")
                raise HangnetError(f"--{flag} must be one of {', '.join(allowed)} (got {value!r})")
        if self.architecture is not None:
            from hangnet.models.architectures import TASK_OF_ARCHITECTURE

            task = TASK_OF_ARCHITECTURE.get(self.architecture)
            if task is None:
                known = ", ".join(TASK_OF_ARCHITECTURE)
                raise HangnetError(f"unknown architecture {self.architecture!r}: one of {known}")
            if task != self.task:
                raise HangnetError(
                    f"{self.architecture} is a {task} network: use --task {task} with it"
                )
        if self.train_limit < 0:
            raise HangnetError(f"--train-limit must be 0 (all) or more (got {self.train_limit})")
        if self.release_weight < 0:
            raise HangnetError(f"--release-weight must be 0 or more (got {self.release_weight})")
        from hangnet.data.sensors import sensor

        sensor(self.sensor)  # a one-line error for an unknown name
        if self.sensor != "ideal" and self.task == "state":
            raise HangnetError("--sensor applies to image models, not the state model")
        if self.init and self.task == "state":
            raise HangnetError("--init fine-tunes an image model, not the state model")
        if self.anchor and self.architecture != "HANGres":
            raise HangnetError("--anchor is HANGres's: use --recipe res")
        if self.width <= 0 or self.downsample <= 0 or self.crop <= 0:
            raise HangnetError("--width, --crop and --downsample must be positive")
        if self.garment_mm is not None and not self.garment_mm >= 0:
            raise HangnetError(f"--garment-mm must be 0 or more (got {self.garment_mm})")
        window = self.scene_window
        if window is not None and (window < 1 or window % 2 == 0):
            raise HangnetError(f"--scene-window must be an odd count of pixels (got {window})")
        if self.task == "regression":
            if self.time_step is None or not 0 <= self.time_step < n_frames:
                raise HangnetError(
                    f"--time-step must lie in 0..{n_frames - 1} (got {self.time_step})"
                )
        elif self.time_step is not None:
            raise HangnetError(f"--time-step applies to regression only, not {self.task}")

    def architecture_name(self) -> str:
        from hangnet.models.architectures import ARCHITECTURE_FOR_TASK

        if self.task == "state":
            return "HANGstate"
        return self.architecture or ARCHITECTURE_FOR_TASK[self.task]

    def transform(self, image_hw: tuple[int, int]):
        """The input transform for images of `image_hw` (`data.preprocess.InputTransform`)."""
        from hangnet.data.preprocess import PUBLISHED_SOURCE_HW, InputTransform

        name = self.input_transform
        if name == "auto":
            published = tuple(image_hw) == PUBLISHED_SOURCE_HW and self.task != "state"
            name = "published" if published and self.architecture_name() != "HANGres" else "plain"
        if name != "plain" and self.architecture_name() in ("HANGres", "HANGstate"):
            raise HangnetError(
                f"--input-transform {name}: {self.architecture_name()} reads the image at "
                "the camera's own pixels; use --input-transform plain"
            )
        return InputTransform.named(name, image_hw)

    def architecture_params(self, mirror: bool, camera: dict) -> dict:
        """What `models.nets.build` needs beyond the input size (HANGres: the camera too)."""
        if self.architecture_name() != "HANGres":
            return {}
        from hangnet.data.sensors import garment_margin, sensor

        margin_mm, window = garment_margin(sensor(self.sensor), camera)
        return {"camera": camera, "width": self.width, "crop": self.crop,
                "downsample": self.downsample, "mirror": mirror, "anchor": self.anchor,
                "garment_mm": margin_mm if self.garment_mm is None else self.garment_mm,
                "scene_window": self.scene_window or window}  # fmt: skip

    def to_dict(self) -> dict:
        d = asdict(self)
        d["loss_weights"] = list(self.loss_weights)
        return d

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        known = {f.name for f in fields(TrainConfig)}
        values = {k: v for k, v in d.items() if k in known}
        values["loss_weights"] = tuple(values.get("loss_weights", REGRESSION_WEIGHTS))
        return TrainConfig(**values)


def recipe_dependent() -> set[str]:
    """The fields whose default a task or a recipe sets (`for_task`)."""
    return set().union(*TASK_DEFAULTS.values(), RES_RECIPE)


# The "res" recipe (docs/models.md, "HANGres"): batch norm over whole batches
# of 64 (so no micro-batches), AdamW with a one-cycle schedule, calibrated
# plain BCE, mirrored images where the setup allows them.
RES_RECIPE = {
    "architecture": "HANGres",
    # A 128-pixel crop at half resolution: on 9,600 paper images as accurate
    # as 112 pixels at full resolution, at 2.5x the speed (docs/models.md).
    "crop": 128,
    "downsample": 2,
    "epochs": 12,
    "batch_size": 64,
    "micro_batch": 64,
    "lr": 2e-3,
    "optimizer": "adamw",
    "weight_decay": 0.05,
    "schedule": "onecycle",
    "class_weights": "none",
    "mirror": "auto",
    "trajectory_weight": 100.0,
}

# The state model (models/state.py): a few numbers per sample, so large
# batches and many epochs; measured on 85,000 paper trials (docs/models.md).
STATE_RECIPE = {
    "epochs": 30,
    "batch_size": 512,
    "lr": 2e-3,
    "optimizer": "adamw",
    "weight_decay": 0.05,
    "schedule": "onecycle",
    "class_weights": "none",
    "select": "best_val",
}


# Each task's own settings, beside the fields' defaults.
TASK_DEFAULTS = {
    "regression": {"time_step": 50},  # the last frame: hanged or floor
    "classification": {"l2": L2_STRENGTH, "select": "best_val"},  # paper, 4.2.1
    "multi": {"select": "best_val"},
    "state": STATE_RECIPE,
}


def native_bf16(device: str | torch.device) -> bool:
    """Whether `device` computes in bfloat16 natively, so that bf16 autocast pays.

    On the CPU that takes AMX tiles or AVX-512 BF16; AVX2 emulates bfloat16
    convolutions, 9x slower than float32 (measured: HANGres's training step,
    17 against 160 img/s on a 2-core AMD EPYC).
    """
    import torch

    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in probes)


def checked_options(options: dict) -> dict:
    """The training options, each a field of TrainConfig; an unknown one is an error."""
    known = {f.name for f in fields(TrainConfig)} - {"task"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise HangnetError(
            f"unknown training option {unknown[0]!r}: use one of {', '.join(sorted(known))}"
        )
    return options


# The regression sweep of Figs. 4 and 5: the paper's time steps, or every frame.
SWEEPS = {"paper": (0, 10, 20, 30, 40, 50), "all": tuple(range(51))}


def sweep_steps(sweep) -> list[int] | None:
    """The time steps of a regression sweep ("paper", "all" or a list of steps), or
    None for a single model."""
    if sweep is None:
        return None
    if isinstance(sweep, str):
        if sweep not in SWEEPS:
            raise HangnetError(f"unknown sweep {sweep!r}: use {', '.join(SWEEPS)} or a list")
        return list(SWEEPS[sweep])
    return [int(t) for t in sweep]
