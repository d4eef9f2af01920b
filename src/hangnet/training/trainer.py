"""Training as in the paper's section 4: Adam, the eq. 1 or weighted BCE loss, epochs of batches.

The run is deterministic for a seed on a given machine: the weights start
from `torch.manual_seed(seed)` and epoch e visits the training samples in the
order `default_rng([seed, e]).permutation(n)`. After every epoch a checkpoint
(weights, Adam state, history, best epoch) replaces the previous one, so a
killed run started again with the same command continues after the last
finished epoch and ends with the same weights as an uninterrupted run.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from hangnet.data.dataset import Dataset, config_difference
from hangnet.errors import HangnetError
from hangnet.models.files import save_model
from hangnet.models.nets import build
from hangnet.training.config import TrainConfig, native_bf16
from hangnet.training.data import (
    LoadedData,
    Split,
    batches,
    empty_scene,
    epoch_order,
    in_order,
    load_splits,
    require_nonempty,
    soft_targets,
)
from hangnet.training.losses import (
    balanced_class_weights,
    l2_penalty,
    weighted_bce,
    weighted_squared_error,
)

CHECKPOINT = "checkpoint.pt"
# Images per pass on the CPU, training (micro_batch 0) and validation alike:
# 8 x 16 x 240 x 240 bfloat16 is 15 MB a full-resolution layer, which stays in
# cache; 32 or 64 at once spill to memory and run 1.5-1.8x slower (docs/models.md).
CPU_PIECE = 8
GPU_EVAL_BATCH = 64  # bounds the activations held at once (about 240 MB a layer at 240 x 240)


def pick_device(device: str) -> torch.device:
    if device not in ("cpu", "cuda"):
        raise HangnetError(f"--device must be cpu or cuda (got {device!r})")
    if device == "cuda" and not torch.cuda.is_available():
        raise HangnetError("--device cuda: no CUDA device is available here; use --device cpu")
    return torch.device(device)


MIRROR_Y = torch.tensor([1.0, -1.0, 1.0])  # a trial reflected in the plane y = 0


def targets(split: Split, cfg: TrainConfig, idx, mirrored=None) -> dict[str, torch.Tensor]:
    """The tensors a task's loss compares the outputs with.

    `mirrored` [len(idx)] marks samples whose image was flipped: their CoM is
    the mirror trial's, with Y negated; the outcome is the same.
    """
    com = torch.from_numpy(split.com[idx])
    if mirrored is not None and mirrored.any():
        com = torch.where(torch.from_numpy(mirrored)[:, None, None], com * MIRROR_Y, com)
    if cfg.task == "regression":
        return {"com": com[:, cfg.time_step]}
    floor = {"floor": torch.from_numpy(split.floor[idx].astype(np.int64))}
    if cfg.soft_labels:
        floor["p_floor"] = torch.from_numpy(split.p_floor_sim[idx].astype(np.float32))
    if cfg.task == "classification":
        return floor
    return floor | {"trajectory": com}


def data_loss(out: dict, tgt: dict, cfg: TrainConfig, class_weights) -> torch.Tensor:
    """The task's loss without the L2 term (what validation compares)."""
    if cfg.task == "regression":
        return weighted_squared_error(out["com"].float(), tgt["com"], cfg.loss_weights)
    logit = out["floor_logit"].float()
    if cfg.soft_labels:  # the outcome's own probability as the target
        bce = F.binary_cross_entropy_with_logits(logit, tgt["p_floor"])
    else:
        bce = weighted_bce(logit, tgt["floor"], class_weights)
    if cfg.task == "classification":
        return bce
    trajectory = out["trajectory"].float()
    traj = weighted_squared_error(trajectory, tgt["trajectory"], cfg.loss_weights)
    if cfg.release_weight:
        release = weighted_squared_error(
            trajectory[:, 0], tgt["trajectory"][:, 0], cfg.loss_weights
        )
        traj = traj + cfg.release_weight * release
    return cfg.trajectory_weight * traj + cfg.floor_loss_weight * bce


class Runner:
    """Moves batches to the device in the configured layout and precision."""

    def __init__(self, net: torch.nn.Module, cfg: TrainConfig, device: torch.device):
        self.cfg, self.device = cfg, device
        on_cpu = device.type == "cpu"
        self.micro_batch = cfg.micro_batch or (CPU_PIECE if on_cpu else cfg.batch_size)
        self.eval_batch = CPU_PIECE if on_cpu else GPU_EVAL_BATCH
        self.bf16 = cfg.bf16 if cfg.bf16 is not None else native_bf16(device)
        self.net = net.to(device)
        if cfg.channels_last:
            self.net = self.net.to(memory_format=torch.channels_last)

    def __call__(self, images: np.ndarray) -> dict[str, torch.Tensor]:
        x = torch.from_numpy(np.ascontiguousarray(images))[:, None].to(self.device)
        if self.cfg.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        bf16 = torch.autocast(self.device.type, dtype=torch.bfloat16)
        with bf16 if self.bf16 else nullcontext():
            return self.net(x)

    @torch.no_grad()
    def outputs(self, split: Split) -> dict[str, torch.Tensor]:
        """Raw outputs for a whole split, in eval batches, on the CPU in float32."""
        self.net.eval()
        parts: dict[str, list] = {}
        for _, images in in_order(split):
            for start in range(0, len(images), self.eval_batch):
                for key, value in self(images[start : start + self.eval_batch]).items():
                    parts.setdefault(key, []).append(value.float().cpu())
        self.net.train()
        return {key: torch.cat(values) for key, values in parts.items()}


def validation_metrics(run: Runner, split: Split, cfg: TrainConfig, class_weights) -> dict:
    out = run.outputs(split)
    tgt = targets(split, cfg, slice(None))
    metrics = {"val_loss": float(data_loss(out, tgt, cfg, class_weights))}
    if "com" in out:
        sq = ((out["com"] - tgt["com"]) ** 2).mean(0)
        metrics |= {"val_mse": float(sq.mean()), "val_mse_xyz": sq.tolist()}
    if "trajectory" in out:
        sq = ((out["trajectory"] - tgt["trajectory"]) ** 2).mean((0, 2))
        metrics |= {"val_mse_per_t": sq.tolist(), "val_mse": float(sq.mean())}
    if "floor_logit" in out:
        pred = (out["floor_logit"] > 0).long()
        truth = tgt["floor"]
        recalls = [
            float((pred[truth == c] == c).float().mean()) for c in (0, 1) if (truth == c).any()
        ]
        metrics |= {
            "val_accuracy": float((pred == truth).float().mean()),
            "val_balanced_accuracy": float(np.mean(recalls)) if recalls else float("nan"),
        }
    return metrics


def batch_gradient(run, split, cfg, class_weights, idx, images, mirrored=None):
    """Backpropagate one batch's loss (split positions `idx`, their `images`, flipped
    where `mirrored`) in pieces of `run.micro_batch` images.

    Every loss is a mean over the batch, so the pieces' means weighted by
    their share of the batch sum to the batch's loss, and their gradients to
    its gradient: the update is the paper's batch of 32, computed in cache-sized
    pieces. The L2 term belongs to the batch and is added once.
    Returns the batch's loss and, for regression, its mean squared CoM error.
    """
    loss_sum, sq_sum = 0.0, 0.0
    if mirrored is not None:
        images = np.where(mirrored[:, None, None], images[..., ::-1], images)
    for start in range(0, len(idx), run.micro_batch):
        piece = idx[start : start + run.micro_batch]
        flips = None if mirrored is None else mirrored[start : start + run.micro_batch]
        out = run(images[start : start + run.micro_batch])
        tgt = {k: v.to(run.device) for k, v in targets(split, cfg, piece, flips).items()}
        share = len(piece) / len(idx)
        loss = data_loss(out, tgt, cfg, class_weights) * share
        loss.backward()
        loss_sum += loss.item()
        if "com" in out:
            sq_sum += ((out["com"].detach().float() - tgt["com"]) ** 2).mean().item() * share
    if cfg.l2:
        penalty = l2_penalty(run.net, cfg.l2)
        penalty.backward()
        loss_sum += penalty.item()
    return loss_sum, sq_sum


def train_epoch(run, opt, split, cfg, class_weights, epoch, progress, sched=None, mirror=False):
    n = len(split)
    total = {"loss": 0.0, "sq": 0.0}
    t0 = time.perf_counter()
    bar = tqdm(total=n, unit="img", desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress,
               leave=False, dynamic_ncols=True)  # fmt: skip
    seen = 0
    flips = np.random.default_rng([cfg.seed, epoch, 1])  # which images are mirrored
    order = epoch_order(split, cfg.seed, epoch)
    for idx, images in batches(split, order, cfg.batch_size, epoch):
        opt.zero_grad(set_to_none=True)
        mirrored = flips.random(len(idx)) < 0.5 if mirror else None
        loss, sq_err = batch_gradient(run, split, cfg, class_weights, idx, images, mirrored)
        opt.step()
        if sched is not None:
            sched.step()
        total["loss"] += loss * len(idx)
        total["sq"] += sq_err * len(idx)
        seen += len(idx)
        bar.update(len(idx))
        bar.set_postfix(loss=f"{loss:.4f}",
                        img_s=f"{seen / (time.perf_counter() - t0):.0f}")  # fmt: skip
    bar.close()
    seconds = time.perf_counter() - t0
    record = {"epoch": epoch + 1, "train_loss": total["loss"] / n, "seconds": seconds,
              "images_per_s": n / seconds}  # fmt: skip
    if cfg.task == "regression":
        record["train_mse"] = total["sq"] / n
    return record


@torch.no_grad()
def start_at_mean_trajectory(net: torch.nn.Module, split: Split) -> None:
    """The multi-head's linear trajectory head starts at the mean training trajectory
    (with an anchor: at its mean offset from the visible centroid).

    From a zero bias it would spend its first epochs learning that the
    garment starts 1.3 m up; from the mean it learns the deviations at once.
    """
    mean = split.com.mean(0)
    if getattr(net, "anchor", False):
        mean = mean - mean_visible_centroid(net, split)
    net.trajectory_head.bias.copy_(torch.from_numpy(mean.reshape(-1)))


def mean_visible_centroid(net: torch.nn.Module, split: Split, n: int = 1024) -> np.ndarray:
    """HANGres's visible centroid [3], averaged over the split's first n images."""
    images = torch.from_numpy(split.images.read(np.arange(min(n, len(split)))))[:, None]
    centroids = [net.visible_centroid(net.point_map(images[k : k + CPU_PIECE]))
                 for k in range(0, len(images), CPU_PIECE)]  # fmt: skip
    return torch.cat(centroids).mean(0).numpy()


@torch.no_grad()
def start_from(net: torch.nn.Module, directory: str, split: Split) -> None:
    """Load `directory`'s weights into `net` (`--init`): same architecture and shapes.

    Where the trajectory's base changes (a model without an anchor into one
    with it), the old trajectory head means something else: it restarts at
    its least-squares fit on the source's features (`refit_trajectory_head`),
    so fine-tuning starts from a sound trajectory rather than jolting the
    features that the classifier shares.
    """
    from hangnet.models.files import load_model

    source = load_model(directory)
    name = type(net).__name__
    if source.meta["architecture"] != name:
        raise HangnetError(
            f"--init {directory}: a {source.meta['architecture']} model cannot start a {name}"
        )
    ours = net.state_dict()
    theirs = source.net.state_dict()
    for key, value in theirs.items():
        if key not in ours or ours[key].shape != value.shape:
            raise HangnetError(
                f"--init {directory}: its {key} does not fit this network's (another "
                "--width, --crop or --downsample?)"
            )
    scene = net.scene.clone() if hasattr(net, "scene") else None
    net.load_state_dict(theirs)
    if scene is not None:  # this dataset's empty scene, not the source's
        net.scene.copy_(scene)
    if getattr(source.net, "anchor", False) != getattr(net, "anchor", False):
        refit_trajectory_head(net, split)


@torch.no_grad()
def refit_trajectory_head(net: torch.nn.Module, split: Split, n: int = 4096) -> None:
    """HANGres's linear trajectory head set to the ridge fit, over the split's first
    n samples, of their trajectories (less the base) on the network's features."""
    was_training = net.training
    net.eval()
    images = torch.from_numpy(split.images.read(np.arange(min(n, len(split)))))[:, None]
    parts = [net.features(images[k : k + 64]) for k in range(0, len(images), 64)]
    net.train(was_training)
    z = torch.cat([p[0] for p in parts]).double()
    base = torch.cat([p[1] for p in parts]).double()
    x = torch.cat([z, torch.ones(len(z), 1, dtype=z.dtype)], 1)
    y = (torch.from_numpy(split.com[: len(x)]).double() - base[:, None]).flatten(1)
    gram = x.T @ x
    ridge = 1e-3 * gram.diagonal().mean() * torch.eye(len(gram), dtype=gram.dtype)
    w = torch.linalg.solve(gram + ridge, x.T @ y)  # [features + 1, 51 x 3]
    net.trajectory_head.weight.copy_(w[:-1].T.float())
    net.trajectory_head.bias.copy_(w[-1].float())


def identity(cfg: TrainConfig, data: LoadedData) -> dict:
    """What a checkpoint must match to be resumed."""
    return {"train": cfg.to_dict(), "dataset_content_hash": data.content_hash}


def load_checkpoint(path: Path, expected: dict) -> dict | None:
    if not path.exists():
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - a torn or foreign file
        message = f"{path}: unreadable checkpoint ({exc}); delete it to start over"
        raise HangnetError(message) from None
    stored = dict(ckpt["identity"])
    # Through TrainConfig, so that fields added since with their defaults are no difference.
    stored["train"] = TrainConfig.from_dict(stored["train"]).to_dict()
    diff = config_difference(stored, expected)
    if diff:
        raise HangnetError(
            f"{path} was written by a different training run ({diff}); "
            "use another --out, or delete the checkpoint to start over"
        )
    return ckpt


def save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # atomic: a kill leaves the old checkpoint or the new one


def fit(
    data: LoadedData,
    out: str | Path,
    cfg: TrainConfig,
    device: str = "cpu",
    progress: bool = True,
    on_epoch_end: Callable[[dict], None] | None = None,
) -> Path:
    """Train one model on loaded splits, writing checkpoints and the model directory `out`."""
    cfg.check(data.n_frames)
    transform = cfg.transform(data.input_hw)
    data = data.transformed(transform)  # the splits' images as the network sees them
    train_split, val_split = require_nonempty(data, "train"), require_nonempty(data, "val")
    dev = pick_device(device)
    if dev.type == "cuda":
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
    if cfg.train_limit:
        train_split = train_split.head(cfg.train_limit)
    mirror = resolve_mirror(cfg, data)
    if cfg.soft_labels:
        ds = Dataset(data.path)
        train_split, val_split = (
            replace(s, p_floor_sim=soft_targets(ds, s.index, s.floor, name))
            for s, name in ((train_split, "train"), (val_split, "val"))
        )
    torch.manual_seed(cfg.seed)
    architecture = cfg.architecture_name()
    params = cfg.architecture_params(mirror, data.camera)
    try:
        net = build(architecture, transform.input_hw, **params)
    except ValueError as exc:  # the images do not fit the network
        raise HangnetError(f"{data.path}: {exc}") from None
    if hasattr(net, "set_scene"):  # HANGres finds the garment against the empty scene
        net.set_scene(empty_scene(data.config))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    expected = identity(cfg, data)
    ckpt = load_checkpoint(ckpt_path, expected)
    # A resumed run takes every weight from its checkpoint, so the starting point
    # (which with --init or an anchor reads thousands of images) is not needed.
    if ckpt is None and cfg.init:
        start_from(net, cfg.init, train_split)
    elif ckpt is None and cfg.task == "multi":
        start_at_mean_trajectory(net, train_split)
    run = Runner(net, cfg, dev)
    opt = make_optimizer(run.net, cfg)
    steps = cfg.epochs * -(-len(train_split) // cfg.batch_size)
    sched = make_schedule(opt, cfg, steps)
    history, best = [], None
    if ckpt:
        run.net.load_state_dict(ckpt["net"])
        opt.load_state_dict(ckpt["opt"])
        if sched is not None:
            sched.load_state_dict(ckpt["sched"])
        history, best = ckpt["history"], ckpt["best"]
    class_weights = (
        balanced_class_weights(train_split.floor) if cfg.class_weights == "balanced" else (1.0, 1.0)
    )

    for epoch in range(len(history), cfg.epochs):
        record = train_epoch(run, opt, train_split, cfg, class_weights, epoch, progress, sched,
                             mirror)  # fmt: skip
        record |= validation_metrics(run, val_split, cfg, class_weights)
        history.append(record)
        if best is None or record["val_loss"] < best["val_loss"]:
            state = {k: v.detach().cpu().clone() for k, v in run.net.state_dict().items()}
            best = {"epoch": record["epoch"], "val_loss": record["val_loss"], "state": state}
        progress_state = {"identity": expected, "net": run.net.state_dict(),
                          "opt": opt.state_dict(), "history": history, "best": best,
                          "sched": None if sched is None else sched.state_dict()}  # fmt: skip
        save_checkpoint(ckpt_path, progress_state)
        if progress:
            tqdm.write(epoch_line(record))
        if on_epoch_end:
            on_epoch_end(record)

    chosen = best["epoch"] if cfg.select == "best_val" else history[-1]["epoch"]
    final = build(architecture, transform.input_hw, **params)
    if cfg.select == "best_val":
        final.load_state_dict(best["state"])
    else:
        final.load_state_dict({k: v.cpu() for k, v in run.net.state_dict().items()})
    meta = {
        "architecture": architecture,
        "architecture_params": params,
        "input_hw": data.input_hw,
        "task": cfg.task,
        "time_step": cfg.time_step,
        "frame_dt_s": data.frame_dt_s,
        "training": cfg.to_dict() | runtime(device, class_weights, run.bf16),
        "dataset": data.describe(),
        "history": history,
        "selected_epoch": chosen,
        "metrics": {"val": {k: v for k, v in history[chosen - 1].items() if k.startswith("val")}},
    }
    save_model(out, final, meta, transform)
    return out


def resolve_mirror(cfg: TrainConfig, data: LoadedData) -> bool:
    """Whether this run mirrors its images: "auto" where the dataset's setup allows it."""
    if cfg.mirror == "off":
        return False
    if data.mirror_symmetric:
        return True
    if cfg.mirror == "on":
        raise HangnetError(
            f"--mirror on: {data.path}'s camera and scene are not mirror-symmetric, so a flipped "
            "image is not the image of a trial; use --mirror off or auto"
        )
    return False


def make_optimizer(net: torch.nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam (the paper), or AdamW with its decay on weights, not biases or norms.

    Both fused: one kernel over all parameters, 9 ms less per step on the CPU
    than PyTorch's default per-tensor loop there; the same update rule.
    """
    if cfg.optimizer == "adam":
        return torch.optim.Adam(net.parameters(), lr=cfg.lr, fused=True)
    decay = [p for p in net.parameters() if p.ndim > 1]
    rest = [p for p in net.parameters() if p.ndim <= 1]
    groups = [{"params": decay, "weight_decay": cfg.weight_decay},
              {"params": rest, "weight_decay": 0.0}]  # fmt: skip
    return torch.optim.AdamW(groups, lr=cfg.lr, fused=True)


def make_schedule(opt, cfg: TrainConfig, steps: int):
    """None for a constant rate; the one-cycle schedule, stepped once per batch."""
    if cfg.schedule == "constant":
        return None
    return torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=steps, pct_start=0.2)


def runtime(device: str, class_weights, bf16: bool) -> dict:
    """How the run ran (not part of its identity), recorded beside the config."""
    return {"device": device, "threads": torch.get_num_threads(),
            "class_weights": list(class_weights), "bf16_used": bf16}  # fmt: skip


def epoch_line(record: dict) -> str:
    parts = [f"epoch {record['epoch']}", f"loss {record['train_loss']:.4f}",
             f"val_loss {record['val_loss']:.4f}"]  # fmt: skip
    for key in ("val_mse", "val_accuracy", "val_balanced_accuracy"):
        if key in record:
            parts.append(f"{key} {record[key]:.4f}")
    parts.append(f"{record['images_per_s']:.0f} img/s")
    return "  ".join(parts)


def set_threads(threads: int | None) -> None:
    """All cores by default."""
    torch.set_num_threads(threads if threads else os.cpu_count() or 1)


def train(
    dataset: str | Path,
    out: str | Path,
    cfg: TrainConfig,
    device: str = "cpu",
    threads: int | None = None,
    progress: bool = True,
    on_epoch_end: Callable[[dict], None] | None = None,
) -> Path:
    """Load a split dataset's train and val splits and train one model into `out`."""
    set_threads(threads)
    data = load_splits(dataset, ("train", "val"), cfg.sensor, cfg.seed)
    return fit(data, out, cfg, device, progress, on_epoch_end)


def sweep_dir(out: Path, t: int) -> Path:
    return out / f"t{t:02d}"


def train_sweep(
    dataset: str | Path,
    out: str | Path,
    steps: list[int],
    cfg: TrainConfig,
    device: str = "cpu",
    threads: int | None = None,
    progress: bool = True,
) -> list[Path]:
    """Regression models for each time step (Figs. 4 and 5), into out/t00, out/t10, ...

    The data are loaded once for all of them; each model resumes on its own.
    """
    set_threads(threads)
    data = load_splits(dataset, ("train", "val"), cfg.sensor, cfg.seed)
    dirs = []
    for t in steps:
        step_cfg = replace(cfg, time_step=t)
        if progress:
            tqdm.write(f"time step {t}")
        dirs.append(fit(data, sweep_dir(Path(out), t), step_cfg, device, progress))
    return dirs
