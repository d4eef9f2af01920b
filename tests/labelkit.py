"""Shared pieces of the labelling tests: one real dataset, the CLI server, the browser."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import tiny_config

from hangnet.config.scene import CameraConfig
from hangnet.config.trials import SamplingConfig, SolverConfig
from hangnet.data.generate import generate
from hangnet.data.split import write_split

N = 16
# Pins just above the bar, held by the towel's middle column (which hangs) or a
# corner (which falls), and a coarse solver: these tests need real samples of
# both classes, not accurate physics. Of these 16, 6 hang, 4 of them in the test
# split; `test_compare` checks that the test split has a hanged sample.
SAMPLING = SamplingConfig(
    pin_mean=(0.0, 0.0, 1.2),
    pin_std=(0.01, 0.06, 0.05),
    pin_vertices=[3, 10, 17, 24, 31, 38, 45, 0, 6, 42, 48],  # 7 x 7: column 3, corners
)
SOLVER = SolverConfig(substeps_per_frame=8, held_substeps_per_frame=24)
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    # Without these Chromium waits on the (closed) network at start-up.
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
_built: dict[str, Path] = {}


def labelled_dataset(root: Path) -> Path:
    """A real 16-sample dataset, simulated once per test session; 60 % of it is test."""
    if "path" not in _built:
        path = root / "label.zarr"
        camera = CameraConfig(width=64, height=64)
        cfg = tiny_config(seed=5, camera=camera, sampling=SAMPLING, solver=SOLVER)
        generate(cfg, N, path, workers=1, progress=False)
        write_split(path, seed=0, test_frac=0.6, val_frac=0.2)
        _built["path"] = path
    return _built["path"]


def hangnet(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hangnet.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


class CliServer:
    """`hangnet label|view ...` as a real subprocess; `url` is the one it printed."""

    def __init__(self, *args: str):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "hangnet.cli", *map(str, args), "--no-browser"]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        self.lines = []
        deadline = time.time() + 90
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if "open http" in line:
                self.url = line[line.index("http") :].strip()
                return
            if time.time() > deadline:
                break
        self.kill()
        raise RuntimeError(f"server did not start: {self.lines} {self.proc.stderr.read()}")

    @property
    def base(self) -> str:
        return self.url.split("/?")[0]

    @property
    def token(self) -> str:
        return self.url.split("token=")[1]

    def kill(self) -> None:
        """SIGKILL: no handler, no clean-up, the way a crash or `kill -9` ends it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.proc.stdout.close()
        self.proc.stderr.close()
