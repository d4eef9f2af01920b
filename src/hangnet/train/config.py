"""What a training run is: everything that changes the weights it produces.

A resumed run must be the same run, so the checkpoint stores this config and
`hangnet train` refuses to resume under a different one, naming the key.
The device and thread count are *how* it runs, not *what*, and are left out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from hangnet.errors import HangnetError
from hangnet.train.losses import L2_STRENGTH, REGRESSION_WEIGHTS

TASKS = ("classification", "regression", "multi")


@dataclass(frozen=True)
class TrainConfig:
    task: str
    epochs: int = 10  # paper, 4.1.1
    batch_size: int = 32  # paper, 4.1.1
    lr: float = 1e-4  # paper, 4.1.1 and 4.2.1
    seed: int = 0
    time_step: int | None = None  # regression: the frame whose CoM is predicted
    loss_weights: tuple[float, float, float] = REGRESSION_WEIGHTS  # eq. 1
    l2: float = 0.0  # classification: 0.01 (paper, 4.2.1)
    floor_loss_weight: float = 1.0  # multi: BCE weight beside the trajectory loss
    select: str = "last"  # "best_val": keep the epoch with the lowest validation loss
    # NHWC: the same float32 arithmetic, 2-2.5x faster on the CPU (docs/models.md).
    channels_last: bool = True
    # bfloat16 autocast for the forward pass (weights, loss and Adam stay float32):
    # 1.6-2.2x faster on this CPU at the same validation accuracy (docs/models.md).
    bf16: bool = True
    # Images per forward/backward pass. Each batch's gradient is accumulated over
    # pieces of this size: the losses are means over the batch, so the update is
    # the batch's (up to float rounding). 0: 8 on the CPU, where a piece's
    # full-resolution activations then stay in cache (1.5-1.7x faster than 32 at
    # once, docs/models.md), and the whole batch on a GPU.
    micro_batch: int = 0

    @staticmethod
    def for_task(task: str, **overrides) -> TrainConfig:
        """The paper's settings for a task, with `overrides` (None values ignored)."""
        if task not in TASKS:
            raise HangnetError(f"unknown task {task!r}: use one of {', '.join(TASKS)}")
        defaults: dict = {"task": task}
        if task == "regression":
            defaults["time_step"] = 50  # the last frame: hanged or floor
        if task == "classification":
            defaults |= {"l2": L2_STRENGTH, "select": "best_val"}  # paper, 4.2.1
        if task == "multi":
            defaults["select"] = "best_val"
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
        if self.task == "regression":
            if self.time_step is None or not 0 <= self.time_step < n_frames:
                raise HangnetError(
                    f"--time-step must lie in 0..{n_frames - 1} (got {self.time_step})"
                )
        elif self.time_step is not None:
            raise HangnetError(f"--time-step applies to regression only, not {self.task}")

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
