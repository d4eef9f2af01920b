"""The state a run resumes from: the optimiser and its schedule, built alike for a
fresh and a resumed run, and the checkpoint file that stores them with the weights.

After every epoch a checkpoint (weights, optimiser and schedule state,
history, best epoch) replaces the previous one; a run resumes from it only
where the checkpoint's identity (the training config and the dataset's
content hash) is the run's own.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import torch

from hangnet.data.layout import config_difference
from hangnet.errors import HangnetError
from hangnet.outputs import claim_folder
from hangnet.training.data import LoadedData
from hangnet.training.recipes import TrainConfig

CHECKPOINT = "checkpoint.pt"


def claim_model_folder(out, ds, task: str, sweep: bool, force: bool, progress: bool) -> None:
    """`out` for a training run: free, or this run's own (resumed), or refused
    (`outputs.claim_folder`). An image model's folder is its run's while it holds
    the checkpoint, which `load_checkpoint` then matches; a sweep's holds only
    such folders, t00, t10, ...; a state model trains in seconds with no
    checkpoint, and its folder is its run's where it holds a state model of the
    same dataset, which is trained again."""
    if task == "state":
        claim_folder(out, lambda path: _holds_state_model(path, ds), force, progress)
    else:
        claim_folder(out, _holds_sweep if sweep else _holds_run, force, progress)


def _holds_run(path: Path) -> bool:
    return (path / CHECKPOINT).is_file()


def _holds_sweep(path: Path) -> bool:
    return all(re.fullmatch(r"t\d\d", p.name) and _holds_run(p) for p in path.iterdir())


def _holds_state_model(path: Path, ds) -> bool:
    try:
        meta = json.loads((path / "model.json").read_text())
        return meta["task"] == "state" and meta["dataset"]["path"] == str(ds.path.resolve())
    except (OSError, ValueError, KeyError, TypeError):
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
