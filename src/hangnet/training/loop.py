"""Training as in the paper's section 4: Adam, the eq. 1 or weighted BCE loss, epochs of batches.

The run is deterministic for a seed on a given machine: the weights start
from `torch.manual_seed(seed)` and epoch e visits the training samples in the
order `default_rng([seed, e]).permutation(n)`. After every epoch a checkpoint
(weights, Adam state, history, best epoch) replaces the previous one, so a
killed run started again with the same command continues after the last
finished epoch and ends with the same weights as an uninterrupted run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from hangnet.data.dataset import Dataset
from hangnet.data.scene import empty_scene
from hangnet.errors import HangnetError
from hangnet.models.architectures import build
from hangnet.models.files import save_model
from hangnet.outputs import say
from hangnet.training.checkpoint import (
    CHECKPOINT,
    identity,
    load_checkpoint,
    make_optimizer,
    make_schedule,
    save_checkpoint,
)
from hangnet.training.data import (
    LoadedData,
    Split,
    batches,
    epoch_order,
    load_splits,
    require_nonempty,
    soft_targets,
)
from hangnet.training.losses import balanced_class_weights, data_loss, l2_penalty, targets
from hangnet.training.recipes import TrainConfig
from hangnet.training.runner import Runner, pick_device, set_threads
from hangnet.training.warm_start import start_at_mean_trajectory, start_from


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
        ds = data.dataset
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
        net.set_scene(empty_scene(data.dataset))
    out = Path(out)
    ckpt_path = out / CHECKPOINT
    expected = identity(cfg, data)
    ckpt = load_checkpoint(ckpt_path, expected)
    if ckpt is not None and progress:
        say(f"resuming {out}: {len(ckpt['history'])} of {cfg.epochs} epochs done")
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

    out.mkdir(parents=True, exist_ok=True)  # only now: a refused start leaves nothing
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


def train(
    dataset: str | Path | Dataset,
    out: str | Path,
    cfg: TrainConfig,
    device: str = "cpu",
    threads: int | None = None,
    progress: bool = True,
    on_epoch_end: Callable[[dict], None] | None = None,
) -> Path:
    """Load a split dataset's train and val splits (from its path, or the dataset
    already open) and train one model into `out`."""
    set_threads(threads)
    data = load_splits(dataset, ("train", "val"), cfg.sensor, cfg.seed)
    return fit(data, out, cfg, device, progress, on_epoch_end)


def sweep_dir(out: Path, t: int) -> Path:
    return out / f"t{t:02d}"


def train_sweep(
    dataset: str | Path | Dataset,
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
