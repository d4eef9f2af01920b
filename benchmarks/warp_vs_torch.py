"""Warp, PyTorch and the fused Numba kernels on the CPU for the solver's constraint pass.

    make bench    # or: .venv/bin/pip install warp-lang==1.19.0 (the optional [warp] extra)
    .venv/bin/python benchmarks/warp_vs_torch.py [--batches 64 128 256] [--substep]

One Gauss-Seidel XPBD pass over the 12 constraint colours of the paper's
21 x 21 towel (`Solver._project_distances`), timed on one thread, per trial
and pass, for:

- torch eager, and torch.compile(dynamic=True) of the same method;
- Warp, one launch per colour on [B, V] vec3 positions (a trial's vertices
  contiguous), and on [3, V, B] floats (torch's batch-last layout);
- Warp, one launch per pass: a thread per trial runs all colours in order.
  Constraints of one colour share no vertex, so this is the same arithmetic;
- the solver's fused Numba kernel (`kernels.project_distances`), the CPU
  default: blocks of LANES trials, each constraint vectorised across them.

Optionally (--substep) a whole free substep (gravity, integration, the pass,
the velocity update; no pin, no contact) as torch eager / compiled and as one
Warp launch. Every Warp variant is checked against torch eager (1e-5 m) from a
randomly perturbed state before it is timed. Warp kernels are built in a fresh
cache directory, so the first launch reports the real compile time.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time

import numpy as np
import torch
import warp as wp

from hangnet.config import Config
from hangnet.sim import kernels
from hangnet.sim.garment import build_garment
from hangnet.sim.solver import Solver
from hangnet.sim.world import World

TOLERANCE_M = 1e-5

wp.set_module_options({"enable_backward": False})


# --- Warp kernels ------------------------------------------------------------
# The arithmetic follows Solver._project_distances term for term, in float32.


@wp.func
def _correct(xa: wp.vec3, xb: wp.vec3, wa: float, wb: float, rest: float, alpha: float):
    d = xa - xb
    length = wp.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    dlam = (rest - length) / wp.max(wa + wb + alpha, 1e-12)
    scale = dlam / wp.max(length, 1e-9)
    return xa + (wa * scale) * d, xb - (wb * scale) * d


@wp.kernel
def color_bv(
    x: wp.array2d(dtype=wp.vec3),  # [B, V]
    w: wp.array2d(dtype=float),  # [B, V]
    i: wp.array(dtype=wp.int32),
    j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
):
    b, k = wp.tid()
    a = i[k]
    c = j[k]
    xa, xc = _correct(x[b, a], x[b, c], w[b, a], w[b, c], rest[k], alpha[k])
    x[b, a] = xa
    x[b, c] = xc


@wp.kernel
def color_3vb(
    x: wp.array3d(dtype=float),  # [3, V, B], torch's layout
    w: wp.array2d(dtype=float),  # [V, B]
    i: wp.array(dtype=wp.int32),
    j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
):
    k, b = wp.tid()
    a = i[k]
    c = j[k]
    xa = wp.vec3(x[0, a, b], x[1, a, b], x[2, a, b])
    xc = wp.vec3(x[0, c, b], x[1, c, b], x[2, c, b])
    xa, xc = _correct(xa, xc, w[a, b], w[c, b], rest[k], alpha[k])
    for m in range(3):
        x[m, a, b] = xa[m]
        x[m, c, b] = xc[m]


@wp.func
def _pass_one_trial(
    x: wp.array2d(dtype=wp.vec3),
    w: wp.array2d(dtype=float),
    b: int,
    i: wp.array(dtype=wp.int32),
    j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
):
    for k in range(i.shape[0]):
        a = i[k]
        c = j[k]
        xa, xc = _correct(x[b, a], x[b, c], w[b, a], w[b, c], rest[k], alpha[k])
        x[b, a] = xa
        x[b, c] = xc


@wp.kernel
def pass_per_trial(
    x: wp.array2d(dtype=wp.vec3),  # [B, V]
    w: wp.array2d(dtype=float),  # [B, V]
    i: wp.array(dtype=wp.int32),  # all colours, concatenated in the solver's order
    j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
):
    b = wp.tid()
    _pass_one_trial(x, w, b, i, j, rest, alpha)


@wp.kernel
def free_substep_per_trial(
    x: wp.array2d(dtype=wp.vec3),  # [B, V]
    v: wp.array2d(dtype=wp.vec3),
    x_prev: wp.array2d(dtype=wp.vec3),  # scratch
    w: wp.array2d(dtype=float),
    i: wp.array(dtype=wp.int32),
    j: wp.array(dtype=wp.int32),
    rest: wp.array(dtype=float),
    alpha: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
):
    b = wp.tid()
    for n in range(x.shape[1]):
        vn = v[b, n] + gravity * dt
        x_prev[b, n] = x[b, n]
        x[b, n] = x[b, n] + vn * dt
    _pass_one_trial(x, w, b, i, j, rest, alpha)
    for n in range(x.shape[1]):
        v[b, n] = (x[b, n] - x_prev[b, n]) / dt


# --- the two sides -----------------------------------------------------------


class WarpPass:
    """The constraint data of `solver` as Warp arrays, and recorded launches."""

    def __init__(self, solver: Solver):
        wp.init()  # a no-op once initialised; main() sets the kernel cache first

        def ints(t):
            return wp.from_torch(t.to(torch.int32).contiguous(), dtype=wp.int32)

        def floats(t):
            return wp.from_torch(t.reshape(-1).contiguous().float(), dtype=wp.float32)

        self.colors = [(ints(i), ints(j), floats(r), floats(a)) for i, j, r, a in solver.colors]
        cat = [torch.cat([c[n].reshape(-1) for c in solver.colors]) for n in range(4)]
        self.flat = (ints(cat[0]), ints(cat[1]), floats(cat[2]), floats(cat[3]))
        self.gravity = wp.vec3(*solver.gravity)
        self.dt = float(solver.dt)

    VARIANTS = ("color_bv", "color_3vb", "per_trial")

    def setup(self, variant: str, x: torch.Tensor, w: torch.Tensor):
        """Warp copies of x [3, V, B] and w [V, B] in `variant`'s layout, and the
        recorded launches of one pass. Returns `run` (one pass in place) and
        `result` (the positions as torch [3, V, B])."""
        batch = x.shape[-1]
        if variant == "color_3vb":
            xt, wt = x.contiguous().clone(), w.contiguous().clone()
            xa, wa = wp.from_torch(xt), wp.from_torch(wt)
            launches = [
                wp.launch(color_3vb, (c[0].shape[0], batch), [xa, wa, *c], record_cmd=True)
                for c in self.colors
            ]
            return self._runner(launches, xa, wa, wt), lambda: xt
        xt, wt = x.permute(2, 1, 0).contiguous(), w.T.contiguous()
        xa, wa = wp.from_torch(xt, dtype=wp.vec3), wp.from_torch(wt)
        if variant == "color_bv":
            launches = [
                wp.launch(color_bv, (batch, c[0].shape[0]), [xa, wa, *c], record_cmd=True)
                for c in self.colors
            ]
        elif variant == "per_trial":
            launches = [wp.launch(pass_per_trial, batch, [xa, wa, *self.flat], record_cmd=True)]
        else:
            raise ValueError(variant)
        return self._runner(launches, xa, wa, wt), lambda: xt.permute(2, 1, 0)

    def setup_substep(self, x: torch.Tensor, v: torch.Tensor, w: torch.Tensor):
        """As `setup`, for one free substep; `result` gives positions and velocities."""
        xt, vt = x.permute(2, 1, 0).contiguous(), v.permute(2, 1, 0).contiguous()
        xa, va = wp.from_torch(xt, dtype=wp.vec3), wp.from_torch(vt, dtype=wp.vec3)
        wa = wp.from_torch(w.T.contiguous())
        scratch = wp.empty_like(xa)
        inputs = [xa, va, scratch, wa, *self.flat, self.gravity, self.dt]
        launch = wp.launch(free_substep_per_trial, x.shape[-1], inputs, record_cmd=True)
        return self._runner([launch], xa, va, wa, scratch), lambda: (
            xt.permute(2, 1, 0),
            vt.permute(2, 1, 0),
        )

    @staticmethod
    def _runner(launches: list, *keep):
        """`keep`: the arrays behind the recorded launches, alive as long as `run`."""

        def run(keep=keep):
            for launch in launches:
                launch.launch()
            wp.synchronize()  # CPU launches are synchronous already; this keeps timings honest

        return run


def perturbed_state(solver: Solver, batch: int, seed: int = 0):
    """Positions [3, V, B] 1 cm off the rest shape; inverse masses [V, B], one pin per trial."""
    gen = torch.Generator().manual_seed(seed)
    x = solver.rest_state(batch).x
    x = x + 0.01 * torch.randn(x.shape, generator=gen)
    w = solver.inv_mass.expand(-1, batch).clone()
    w[torch.randint(0, w.shape[0], (batch,), generator=gen), torch.arange(batch)] = 0.0
    return x, w


def make_solver(cfg: Config) -> Solver:
    """The drop phase's solver: 1/24 s frames of 24 substeps, eager (compiled below)."""
    garment = build_garment(cfg.garment, cfg.material)
    world = World.from_config(cfg.scene)
    substeps = cfg.solver.substeps_per_frame
    return Solver(garment, world, cfg.material, cfg.protocol.frame_dt_s, substeps)


def free_substep_torch(solver: Solver):
    g = torch.tensor(solver.gravity).reshape(3, 1, 1)
    dt = solver.dt

    def step(x, v, w):
        x_prev = x
        v = v + g * dt
        x = solver._project_distances(x_prev + v * dt, w)
        return x, (x - x_prev) / dt

    return step


def fused_pass(solver: Solver, x: torch.Tensor, w: torch.Tensor):
    """The fused kernel's pass over every block of x [3, V, B]; and the result as [3, V, B]."""
    lanes = kernels.LANES
    batch = x.shape[-1]
    blocks = []
    for b0 in range(0, batch, lanes):
        cols = [min(b, batch - 1) for b in range(b0, b0 + lanes)]  # pad with the last trial
        rows = torch.cat([x[c][:, cols] for c in range(3)] + [w[:, cols]], dim=1)
        blocks.append(np.ascontiguousarray(rows.numpy(), dtype=np.float32))

    def run():
        for block in blocks:
            kernels.project_distances(block, *solver.fused.constraints)

    def result():
        out = torch.stack(
            [torch.cat([torch.from_numpy(b[:, c * lanes : (c + 1) * lanes]) for b in blocks], 1)
             for c in range(3)]
        )  # fmt: skip
        return out[..., :batch]

    return run, result


def check(name: str, got: torch.Tensor, want: torch.Tensor) -> float:
    err = float((got - want).abs().max())
    assert err <= TOLERANCE_M, f"{name} differs from torch eager by {err:.3g} m"
    return err


# --- timing ------------------------------------------------------------------


def us_per_trial(fn, batch: int, passes: int, repeats: int) -> tuple[float, float]:
    """Best of `repeats` runs of `passes` calls, in us per trial and pass; and CPU/wall time."""
    best, cpu, wall = float("inf"), 0.0, 0.0
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        for _ in range(passes):
            fn()
        dt = time.perf_counter() - t
        cpu += time.process_time() - c
        wall += dt
        best = min(best, dt)
    return best / passes / batch * 1e6, cpu / wall


def timed_first(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            flags = next(line for line in f if line.startswith("flags")).split()
    except (OSError, StopIteration):
        return ""
    return " ".join(f for f in ("avx2", "fma", "avx512f") if f in flags)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--passes", type=int, default=50, help="passes per timed run")
    p.add_argument("--repeats", type=int, default=5, help="timed runs; the best is reported")
    p.add_argument("--substep", action="store_true", help="also time a whole free substep")
    p.add_argument("--cache", help="Warp kernel cache (default: a fresh temporary one)")
    p.add_argument("--warp-opt", type=int, help="Warp CPU -O level (default: Warp's, -O2)")
    args = p.parse_args()
    torch.set_num_threads(1)
    cfg = Config()

    tmp = None
    if args.cache is None:
        tmp = tempfile.TemporaryDirectory(prefix="warp-cache-")
        args.cache = tmp.name
    wp.config.kernel_cache_dir = args.cache
    wp.config.optimization_level = args.warp_opt
    wp.init()

    print(f"CPU: {cpu_name()} ({cpu_flags()}), {torch.get_num_threads()} torch thread")
    print(
        f"python {platform.python_version()}, torch {torch.__version__}, warp {wp.__version__}, "
        f"Warp device {wp.get_device('cpu')}"
    )

    solver = make_solver(cfg)
    warp_pass = WarpPass(solver)
    n = sum(len(c[0]) for c in solver.colors)
    colours = len(solver.colors)
    print(f"garment: {solver.garment.n_vertices} vertices, {colours} colours, {n} constraints")

    eager = solver._project_distances
    compiled = torch.compile(solver._project_distances, dynamic=True)
    step_eager = free_substep_torch(solver)
    step_compiled = torch.compile(step_eager, dynamic=True)

    # Compile times: first calls, on a small batch.
    x, w = perturbed_state(solver, 8, seed=1)
    t_torch = timed_first(lambda: compiled(x, w))
    # The first launch (recorded or not) builds the whole Warp module.
    t_warp = timed_first(lambda: warp_pass.setup("color_bv", x, w)[0]())
    line = f"compile: torch.compile pass {t_torch:.1f} s"
    if args.substep:
        t_step = timed_first(lambda: step_compiled(x, torch.zeros_like(x), w))
        line += f", torch.compile substep {t_step:.1f} s"
    cache = "fresh cache" if tmp is not None else f"cache {args.cache}"
    print(f"{line}, Warp module (all kernels, {cache}) {t_warp:.1f} s")

    rows = []
    for batch in args.batches:
        x, w = perturbed_state(solver, batch)
        want = eager(x, w)
        errs = {"compiled": check("torch compiled", compiled(x, w), want)}
        row = {"batch": batch}
        row["eager"], _ = us_per_trial(
            lambda x=x, w=w: eager(x, w), batch, args.passes, args.repeats
        )
        row["compiled"], _ = us_per_trial(
            lambda x=x, w=w: compiled(x, w), batch, args.passes, args.repeats
        )
        run, result = fused_pass(solver, x, w)
        run()
        errs["fused"] = check("fused Numba", result(), want)
        row["fused"], _ = us_per_trial(run, batch, args.passes, args.repeats)
        for variant in warp_pass.VARIANTS:
            run, result = warp_pass.setup(variant, x, w)
            run()
            errs[variant] = check(f"Warp {variant}", result(), want)
            row[variant], row[variant + "_cpu"] = us_per_trial(
                run, batch, args.passes, args.repeats
            )
        if args.substep:
            v = torch.zeros_like(x)
            xs, _ = step_eager(x, v, w)
            errs["step_compiled"] = check("torch compiled substep", step_compiled(x, v, w)[0], xs)
            row["step_eager"], _ = us_per_trial(
                lambda x=x, v=v, w=w: step_eager(x, v, w), batch, args.passes, args.repeats
            )
            row["step_compiled"], _ = us_per_trial(
                lambda x=x, v=v, w=w: step_compiled(x, v, w), batch, args.passes, args.repeats
            )
            run, result = warp_pass.setup_substep(x, v, w)
            run()
            errs["step"] = check("Warp substep", result()[0], xs)
            row["step_warp"], _ = us_per_trial(run, batch, args.passes, args.repeats)
        rows.append(row)
        worst = max(errs.values())
        print(f"batch {batch}: every variant within {worst:.2g} m of torch eager")

    print()
    print("constraint pass, us per trial and pass (best of runs, one thread)")
    print(
        "batch   torch eager  torch compiled  Warp colour [B,V]  Warp colour [3,V,B]"
        "  Warp per-trial  fused Numba  Warp best / compiled  compiled / fused"
    )
    for r in rows:
        best = min(r["color_bv"], r["color_3vb"], r["per_trial"])
        print(
            f"{r['batch']:5d}  {r['eager']:12.2f}  {r['compiled']:14.2f}  {r['color_bv']:17.2f}  "
            f"{r['color_3vb']:19.2f}  {r['per_trial']:14.2f}  {r['fused']:11.2f}  "
            f"{best / r['compiled']:20.2f}  {r['compiled'] / r['fused']:16.2f}"
        )
    ratio = max(r[k + "_cpu"] for r in rows for k in ("color_bv", "color_3vb", "per_trial"))
    print(f"Warp CPU time / wall time, worst case: {ratio:.2f} (1.0 = one thread)")
    ns = min(min(r["color_bv"], r["color_3vb"], r["per_trial"]) for r in rows) * 1e3 / n
    print(f"fastest Warp variant: {ns:.1f} ns per constraint")
    ns = min(r["fused"] for r in rows) * 1e3 / n
    print(f"fused Numba: {ns:.2f} ns per constraint and trial")
    if args.substep:
        print()
        print("free substep (gravity, integration, pass, velocity), us per trial and substep")
        print("batch   torch eager  torch compiled  Warp per-trial  Warp / compiled")
        for r in rows:
            print(
                f"{r['batch']:5d}  {r['step_eager']:12.2f}  {r['step_compiled']:14.2f}  "
                f"{r['step_warp']:14.2f}  {r['step_warp'] / r['step_compiled']:15.2f}"
            )
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
