"""Blender's cloth as a second engine behind the same trial interface (sim/engine.py).

`BlenderSimulator(cfg).run(seeds)` returns the same `TrialBatch` as
`hangnet.sim.trial.Simulator`, from the same sampled pins (vertex, location,
yaw), so the generator, the dataset and the cross-check treat both engines
alike. The simulation runs in a separate Python that has `bpy` (see
`blender_worker.py` for why it must be separate and for the trial's phases);
this module prepares each trial, runs the worker, and survives its crashes:
a trial that crashes Blender is marked failed, and the worker restarts for
the trials after it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from hangnet.config import Config
from hangnet.errors import HangnetError
from hangnet.sim.camera import Camera
from hangnet.sim.garment import build_garment
from hangnet.sim.records import STATUS_FAILED, STATUS_OK, TrialBatch, label_floor
from hangnet.sim.rest import first_contact_lift, flat_placed, lowering_frames, turn_about_z
from hangnet.sim.sampling import sample_pins
from hangnet.sim.world import World

WORKER = Path(__file__).with_name("blender_worker.py")
EXIT_API = 3  # the worker's exit code when Blender's API lacks a feature
# A trial takes a few seconds; one that runs this long has hung Blender.
TRIAL_TIMEOUT_S = 300
INSTALL_HINT = (
    "run `make install-blender` (it creates .venv-blender with bpy==5.0.1), or set "
    "HANGNET_BLENDER_PYTHON to a Python 3.11 that has `pip install bpy==5.0.1`; bpy needs "
    "numpy<2, so it cannot live in hangnet's own environment"
)


# --- finding Blender -------------------------------------------------------------


def blender_python() -> str:
    """The Python that runs the worker: $HANGNET_BLENDER_PYTHON, or a .venv-blender."""
    if os.environ.get("HANGNET_BLENDER_PYTHON"):
        return os.environ["HANGNET_BLENDER_PYTHON"]
    project = Path(__file__).resolve().parents[3]  # an editable install's checkout
    for root in (Path.cwd(), project):
        candidate = root / ".venv-blender" / "bin" / "python"
        if candidate.exists():
            return str(candidate)
    raise HangnetError(f"--engine blender: no Python with bpy was found; {INSTALL_HINT}")


def blender_version(python: str | None = None) -> str:
    """Blender's version string (for example 5.0.1), asked from the worker's Python."""
    python = python or blender_python()
    try:
        proc = subprocess.run(
            [python, str(WORKER), "--version"], capture_output=True, text=True, timeout=120
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise HangnetError(
            f"--engine blender: cannot run {python} ({exc}); {INSTALL_HINT}"
        ) from None
    reply = _last_json(proc.stdout)
    if proc.returncode != 0 or "version" not in reply:
        why = reply.get("error", (proc.stderr.strip().splitlines() or ["no output"])[-1])
        raise HangnetError(f"--engine blender: {python} has no working bpy ({why}); {INSTALL_HINT}")
    return reply["version"]


def _text(out) -> str:
    return out.decode(errors="replace") if isinstance(out, bytes) else (out or "")


def _last_json(text: str) -> dict:
    for line in reversed(text.splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return {}


# --- the start of a trial --------------------------------------------------------


def hanging_sheet(rest: np.ndarray, pin_vertex: int) -> np.ndarray:
    """The garment turned rigidly so its centre hangs straight below the pin (pin at 0).

    This is the static pose of a rigid sheet held at that vertex, so Blender
    starts close to its own static shape. A garment held at its centre stays flat.
    """
    x = rest - rest[pin_vertex]
    d = x.mean(0)
    norm = np.linalg.norm(d)
    if norm < 1e-9:
        return x
    d /= norm
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(d, down)
    s, c = np.linalg.norm(axis), float(d @ down)
    if s < 1e-9:
        # Already below, or straight above: then half a turn about x.
        return x if c > 0 else x * np.array([1.0, -1.0, -1.0])
    k = axis / s
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + s * cross + (1 - c) * cross @ cross  # Rodrigues: d onto down
    return x @ rot.T


def garment_faces(cfg: Config, triangles: np.ndarray) -> list[list[int]]:
    """Faces for Blender's cloth: a towel's quads (Blender's shear springs need quads)."""
    if cfg.garment.kind != "towel":
        return triangles.tolist()
    nx, ny = cfg.garment.resolution
    idx = np.arange(nx * ny).reshape(ny, nx)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1)
    return quads.reshape(-1, 4).tolist()


class BlenderSimulator:
    """Runs trials in Blender's cloth, in `workers` Blender processes at once: an `Engine`
    (sim/engine.py), as `trial.Simulator` is."""

    # Each trial runs on its own in Blender, so its arrays do not depend on its batch.
    trials_are_independent = True

    def __init__(self, cfg: Config, python: str | None = None, workers: int = 1):
        self.cfg = cfg
        self.python = python or blender_python()
        self.workers = workers
        self.garment = build_garment(cfg.garment, cfg.material)
        self.world = World.from_config(cfg.scene)
        self.camera = Camera.from_config(cfg.camera)
        self.rest = self.garment.rest_positions.numpy().astype(np.float64)

    def start_positions(self, vertex: int, xyz: np.ndarray, yaw_deg: float):
        """World positions of the raised hanging sheet, and frames of lowering to the pin;
        for a flat start, the flat sheet at its pin and no lowering."""
        p = self.cfg.protocol
        if p.start == "flat":
            flat = torch.tensor(self.rest, dtype=torch.float32)
            shape, _ = flat_placed(flat, np.array([vertex]), xyz[None], np.array([yaw_deg]))
            return shape[0].numpy().astype(np.float64), 0
        sheet = torch.tensor(hanging_sheet(self.rest, vertex), dtype=torch.float32)
        sheet = turn_about_z(sheet[None], torch.tensor([math.radians(yaw_deg)]))[0]
        at_pin = sheet + torch.tensor(xyz, dtype=torch.float32)
        # Blender's sheet sags and stretches as it settles: test a longer one.
        longer = at_pin.clone()
        longer[:, 2] = xyz[2] + 1.1 * (at_pin[:, 2] - xyz[2])
        lift = first_contact_lift(
            longer[None], self.world, self.cfg.material.thickness_m, self.garment.max_edge_length
        )[0]
        step = p.lower_speed_m_s * p.frame_dt_s
        # One frame more than the default engine's, for the longer sheet's sag.
        n_lower = int(lowering_frames(lift, step)) + 1 if math.isfinite(lift) else 1
        start = at_pin.numpy().astype(np.float64)
        start[:, 2] += n_lower * step
        return start, n_lower

    def trials(self, vertex, xyz, yaw) -> list[dict]:
        """The worker's description of each trial: its pin and its raised start."""
        trials = []
        for k in range(len(vertex)):
            start, n_lower = self.start_positions(int(vertex[k]), xyz[k], float(yaw[k]))
            trials.append(
                {
                    "index": k,
                    "pin_vertex": int(vertex[k]),
                    "pin_xyz": [float(c) for c in xyz[k]],
                    "start_positions": start.tolist(),
                    "n_lower": n_lower,
                }
            )
        return trials

    def job(self, trials: list[dict]) -> dict:
        cfg = self.cfg
        data = cfg.to_dict()
        return {
            "primitives": data["scene"]["primitives"],
            "gravity": list(cfg.scene.gravity),
            "material": data["material"],
            "blender": data["engine"]["blender"],
            "protocol": data["protocol"],
            "max_speed_m_s": cfg.solver.max_speed_m_s,
            "camera": self.camera.attrs(),
            "faces": garment_faces(cfg, self.garment.triangles.numpy()),
            "triangles": self.garment.triangles.numpy().tolist(),
            "trials": trials,
        }

    def run(
        self, seeds: np.ndarray, record_frames: bool = False, timings=None, on_done=None
    ) -> TrialBatch:
        """One trial per seed, from the same sampled pins as the default engine.

        The `workers` Blender processes share the trials; `on_done(k)` is
        called as each group of k trials finishes (for a progress bar).
        """
        t0 = time.perf_counter()
        vertex, xyz, yaw = sample_pins(self.cfg, seeds, self.garment.n_vertices)
        results = self.simulate(self.trials(vertex, xyz, yaw), self.workers, on_done)
        batch = self._batch(results, seeds, vertex, xyz, yaw)
        if record_frames:
            batch.frames = np.stack([r["frames"] for r in results], 1)  # [T, B, V, 3]
        batch.reasons = [str(r.get("reason", "")) for r in results]
        if timings is not None:  # Blender runs the phases in one process: one figure
            timings["blender"] = timings.get("blender", 0.0) + time.perf_counter() - t0
        return batch

    def run_batches(self, batches, record_frames: bool = False, timings=None):
        """`run` on each (key, seeds) of `batches` in turn; yields (key, TrialBatch)."""
        for key, seeds in batches:
            yield key, self.run(seeds, record_frames, timings)

    def drop(self, positions: np.ndarray, n_frames: int) -> np.ndarray:
        """Free drops, no pin: positions [B, V, 3] -> frames [B, n_frames, V, 3] (NaN: failed)."""
        trials = [
            {"index": k, "pin_vertex": None, "start_positions": x.tolist(), "n_frames": n_frames}
            for k, x in enumerate(np.asarray(positions, dtype=np.float64))
        ]
        results = self.simulate(trials)
        return np.stack(
            [
                r["frames"] if int(r["status"]) == STATUS_OK else r["frames"] * np.nan
                for r in results
            ]
        )

    def simulate(self, trials: list[dict], workers: int = 1, on_done=None) -> list[dict]:
        """Results of `trials`, in order, from `workers` Blender processes in parallel."""
        if workers <= 1 and on_done is None:
            return self._simulate_group(trials)
        from concurrent.futures import ThreadPoolExecutor

        # Small groups keep both processes busy to the end and the progress bar moving.
        size = max(1, min(8, math.ceil(len(trials) / max(workers, 1))))
        groups = [trials[k : k + size] for k in range(0, len(trials), size)]
        results = []
        with ThreadPoolExecutor(max(workers, 1)) as pool:
            for group in pool.map(self._simulate_group, groups):
                results += group
                if on_done is not None:
                    on_done(len(group))
        return results

    def _simulate_group(self, trials: list[dict]) -> list[dict]:
        """Run the worker until every trial has a result; a crash fails one trial."""
        job = self.job(trials)
        results: dict[int, dict] = {}
        pending = list(trials)
        with tempfile.TemporaryDirectory(prefix="hangnet-blender-") as tmp:
            tmp = Path(tmp)
            while pending:
                (tmp / "job.json").write_text(json.dumps({**job, "trials": pending}))
                code, stdout, stderr = self._run_worker(tmp, len(pending))
                for t in pending:
                    path = tmp / f"trial-{t['index']}.npz"
                    if path.exists():
                        with np.load(path) as f:
                            results[t["index"]] = {k: f[k] for k in f.files}
                pending = [t for t in pending if t["index"] not in results]
                if pending:
                    crashed = self._crashed_trial(code, stdout, stderr, pending)
                    results[crashed["index"]] = self._crashed(crashed, code)
                    pending.remove(crashed)  # the rest go on in a new worker
        return [results[t["index"]] for t in job["trials"]]

    def _run_worker(self, tmp: Path, n_trials: int):
        """(exit code, stdout, stderr) of one worker run; None as the code on a timeout."""
        cmd = [self.python, str(WORKER), str(tmp / "job.json"), str(tmp)]
        try:
            proc = subprocess.run(
                cmd, capture_output=True, text=True, timeout=60 + TRIAL_TIMEOUT_S * n_trials
            )
        except subprocess.TimeoutExpired as exc:  # a hung Blender: the trial running fails
            return None, _text(exc.stdout), _text(exc.stderr)
        return proc.returncode, proc.stdout, proc.stderr

    def _crashed_trial(self, code, stdout: str, stderr: str, pending: list[dict]) -> dict:
        """The pending trial that stopped the worker, or a HangnetError if none did."""
        reply, last = _last_json(stdout), (stderr.strip().splitlines() or ["no output"])[-1]
        if code == EXIT_API:
            raise HangnetError(f"--engine blender: {reply.get('error', last)}")
        if code == -signal.SIGINT:
            raise KeyboardInterrupt
        if code is not None and code >= 0:
            # A Python error in the worker is a bug to report, not a Blender crash.
            raise HangnetError(f"--engine blender: the worker stopped (exit code {code}): {last}")
        running = [_last_json(ln).get("running") for ln in stdout.splitlines()]
        running = [r for r in running if r is not None]
        blamed = [t for t in pending if running and t["index"] == running[-1]]
        if not blamed:
            raise HangnetError(f"--engine blender: Blender crashed before its first trial: {last}")
        return blamed[0]

    def _crashed(self, trial: dict, code) -> dict:
        n = int(trial.get("n_frames", self.cfg.protocol.n_frames))
        why = "no answer in time" if code is None else f"signal {-code}"
        print(f"hangnet: Blender crashed ({why}) in trial {trial['index']}; marked failed",
              file=sys.stderr)  # fmt: skip
        return {
            "status": np.uint8(STATUS_FAILED),
            "settle_s": np.float64(math.inf),
            "frames": np.zeros((n, self.garment.n_vertices, 3), np.float32),
            "reason": f"Blender crashed ({why})",
        }

    def _batch(self, results, seeds, vertex, xyz, yaw) -> TrialBatch:
        cfg = self.cfg
        h, w = cfg.camera.height, cfg.camera.width
        status = np.array([int(r["status"]) for r in results], dtype=np.uint8)
        frames = np.stack([r["frames"] for r in results])  # [B, T, V, 3]
        frames = np.nan_to_num(frames, nan=0.0, posinf=0.0, neginf=0.0)
        com = frames.mean(2).astype(np.float32)
        floor = label_floor(com, status, cfg.protocol.floor_threshold_m)
        depth = np.stack(
            [r["depth_mm"] if "depth_mm" in r else np.zeros((h, w), np.uint16) for r in results]
        )
        return TrialBatch(
            depth_mm=depth.astype(np.uint16),
            com=com,
            floor=floor,
            pin_vertex=vertex.astype(np.int32),
            pin_xyz=xyz.astype(np.float32),
            pin_yaw_deg=yaw.astype(np.float32),
            seed=seeds.astype(np.uint64),
            status=status,
            settle_s=np.array([float(r["settle_s"]) for r in results], dtype=np.float32),
            verts_release=frames[:, 0].astype(np.float16),
            verts_final=frames[:, -1].astype(np.float16),
        )
