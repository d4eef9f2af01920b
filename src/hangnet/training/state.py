"""Training the state model (models/state.py) on a dataset's pins and outcomes.

The inputs are a few numbers per sample, so the whole split sits in memory
and an epoch of 85,000 samples takes about a second. AdamW with a one-cycle
schedule, plain BCE (or BCE against p_floor_sim with `soft_labels`), the
epoch with the lowest validation loss kept. Deterministic for a seed, like
the image trainer, but cheap enough to need no checkpoints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from hangnet.data.dataset import Dataset, split_indices
from hangnet.data.scene import garment, trial_mirrors
from hangnet.errors import HangnetError
from hangnet.models.files import save_model
from hangnet.models.state import HANGstate, canonical_inputs
from hangnet.training.checkpoint import make_optimizer, make_schedule
from hangnet.training.data import content_hash, soft_targets
from hangnet.training.recipes import TrainConfig
from hangnet.training.runner import set_threads


def state_net(ds: Dataset) -> HANGstate:
    """An untrained state model for a dataset's garment, scene mirrors and sampling."""
    cfg = ds.config
    if cfg.sampling.yaw_range_deg > 0:  # then the vertex and location do not fix the garment
        raise HangnetError(
            f"{ds.path}: its garments turn by up to {cfg.sampling.yaw_range_deg} degrees "
            "(sampling.yaw_range_deg), which the state model does not read: train an image model"
        )
    cloth = garment(ds)
    mirrors = trial_mirrors(ds, cloth)
    net = HANGstate(cloth.n_vertices, len(mirrors))
    rest_xy = cloth.rest_positions[:, :2].numpy()
    s = cfg.sampling
    return net.configure(rest_xy, mirrors, s.location_mean(), s.location_std())


def split_inputs(ds: Dataset, net: HANGstate, name: str, soft: bool, limit: int = 0):
    """(vertex, xyz, target, sample indices) of a split; `limit` keeps its first N."""
    idx = split_indices(ds, name)
    idx = idx[:limit] if limit else idx
    if len(idx) == 0:
        raise HangnetError(f"{ds.path}: the {name} split is empty; re-split with other fractions")
    vertex, xyz = canonical_inputs(net, ds["pin_vertex"][idx], ds["pin_xyz"][idx])
    floor = ds["floor"][idx]
    target = soft_targets(ds, idx, floor, name) if soft else floor
    return vertex, xyz, torch.from_numpy(target.astype(np.float32)), idx


def train_state(
    dataset: str | Path | Dataset,
    out: str | Path,
    cfg: TrainConfig,
    threads: int | None = None,
    progress: bool = True,
) -> Path:
    """Train HANGstate on a split dataset's train split (from its path, or the dataset
    already open), keeping the best val epoch."""
    set_threads(threads)
    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    torch.manual_seed(cfg.seed)
    net = state_net(ds)
    train = split_inputs(ds, net, "train", cfg.soft_labels, cfg.train_limit)
    val = split_inputs(ds, net, "val", cfg.soft_labels)
    opt = make_optimizer(net, cfg)
    per_epoch = -(-len(train[0]) // cfg.batch_size)
    sched = make_schedule(opt, cfg, cfg.epochs * per_epoch)
    history, best = [], None
    for epoch in range(cfg.epochs):
        loss = _epoch(net, opt, sched, train, cfg, epoch)
        record = {"epoch": epoch + 1, "train_loss": loss} | _validate(net, val)
        history.append(record)
        if best is None or record["val_loss"] < best[0]["val_loss"]:
            best = (record, {k: v.clone() for k, v in net.state_dict().items()})
        if progress:
            print(f"epoch {epoch + 1}  loss {loss:.4f}  val_loss {record['val_loss']:.4f}  "
                  f"val_accuracy {record['val_accuracy']:.4f}", flush=True)  # fmt: skip
    chosen, state = best
    net.load_state_dict(state)
    meta = {
        "architecture": "HANGstate",
        "architecture_params": {
            "n_vertices": net.embedding.num_embeddings,
            "n_mirrors": len(net.mirror_signs),
        },  # fmt: skip
        "input_hw": [0, 0],  # no image
        "task": "state",
        "time_step": None,
        "frame_dt_s": float(ds.attrs["frame_dt_s"]),
        "training": cfg.to_dict() | {"device": "cpu", "threads": torch.get_num_threads()},
        "dataset": {
            "path": str(ds.path.resolve()),
            "config": ds.attrs["config"],
            "content_hash": content_hash(ds),
            "split_seed": ds.attrs.get("split_seed"),
            "sizes": {"train": len(train[0]), "val": len(val[0])},
        },  # fmt: skip
        "history": history,
        "selected_epoch": chosen["epoch"],
        "metrics": {"val": {k: v for k, v in chosen.items() if k.startswith("val")}},
    }
    return save_model(out, net, meta)


def _epoch(net, opt, sched, data, cfg: TrainConfig, epoch: int) -> float:
    vertex, xyz, target, _ = data
    order = torch.from_numpy(np.random.default_rng([cfg.seed, epoch]).permutation(len(vertex)))
    total = 0.0
    net.train()
    for start in range(0, len(order), cfg.batch_size):
        i = order[start : start + cfg.batch_size]
        loss = F.binary_cross_entropy_with_logits(net(vertex[i], xyz[i])["floor_logit"], target[i])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        total += loss.item() * len(i)
    return total / len(order)


@torch.no_grad()
def _validate(net, data) -> dict:
    vertex, xyz, target, _ = data
    net.eval()
    logit = net(vertex, xyz)["floor_logit"]
    loss = F.binary_cross_entropy_with_logits(logit, target)
    accuracy = ((logit > 0).float() == (target > 0.5).float()).float().mean()
    return {"val_loss": float(loss), "val_accuracy": float(accuracy)}
