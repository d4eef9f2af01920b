"""The fused CPU kernels (sim/kernels.py) against the torch solver they replace.

The torch solver is the readable reference; the kernels must compute the same
thing, to float32 rounding. How far rounding alone moves a result is measured,
not assumed: the torch solver runs the same start in float64 too. If the
kernels are as exact as float32 allows, both lie within that distance of the
float64 result, so by the triangle inequality they differ by at most twice it
(`rounding_bound`). A wrong term moves vertices by millimetres.
"""

from dataclasses import replace

import numpy as np
import pytest
import torch

from hangnet.config import Config
from hangnet.config.scene import Box, Capsule, Plane, SceneConfig
from hangnet.sim.garment import build_garment
from hangnet.sim.kernels import LANES
from hangnet.sim.rest import first_contact_lift, first_contact_lift_torch
from hangnet.sim.solver import ClothState, Solver
from hangnet.sim.world import World

PAPER = Config()
DT = PAPER.protocol.frame_dt_s / 96
# Every kind of primitive, each touched by some garment: the paper's hanger
# and floor, plus a box turned about the vertical under the bar.
SCENE = SceneConfig(
    primitives=[
        *PAPER.scene.primitives,
        Box(center=(0.0, 0.3, 0.96), half_extents=(0.05, 0.1, 0.03), yaw_deg=30.0),
    ]
)
F32 = np.float32


def rounding_bound(solver, x, v, per_trial=False, pin=None, pinned_damping=0.0):
    """Twice how far float32 rounding moves the torch solver's result from float64's,
    over a frame from positions x and velocities v [B, V, 3] (per trial: [B]).
    `pin` = (vertex, target, velocity) holds a vertex of each garment."""
    a = ClothState.from_positions(x.clone(), v.clone())
    exact = ClothState.from_positions(x.double(), v.double())
    if pin is None:
        solver.step_frame(a)
        solver.step_frame(exact)
    else:
        vertex, target, velocity = pin
        solver.step_frame(a, solver.pin(vertex, target.clone(), velocity), pinned_damping)
        held = solver.pin(vertex, target.double(), velocity.double())
        held = replace(held, max_distance=held.max_distance.double())
        solver.step_frame(exact, held, pinned_damping)
    gap = (a.x.double() - exact.x).abs()
    return 2 * gap.amax((0, 1)) if per_trial else 2 * gap.max().item()


def garments_on_the_scene(n: int, seed: int = 0):
    """Towels laid over the bar, the box and the floor, slightly crumpled and moving."""
    garment = build_garment(PAPER.garment, PAPER.material)
    rng = np.random.default_rng(seed)
    # Turned 20-70 degrees about the vertical: an edge parallel to the bar has
    # no unique closest point, and rounding alone would move its contact.
    yaw = torch.tensor(rng.uniform(0.35, 1.2, n), dtype=torch.float32)[:, None]
    flat = garment.rest_positions[None].repeat(n, 1, 1)
    x = flat.clone()
    x[..., 0] = flat[..., 0] * torch.cos(yaw) - flat[..., 1] * torch.sin(yaw)
    x[..., 1] = flat[..., 0] * torch.sin(yaw) + flat[..., 1] * torch.cos(yaw)
    x[..., 1] += torch.tensor(rng.uniform(-0.4, 0.4, n), dtype=torch.float32)[:, None]
    # On the bar, the box or the floor, up to a few mm into the 3 mm contact
    # shell, as the solver leaves them. (Deeper, an edge can pass through the
    # bar's axis, where its push direction is undefined.)
    height = rng.choice([1.0115, 0.9915, 0.0015], n)
    x[..., 2] += torch.tensor(height, dtype=torch.float32)[:, None]
    # Crumpled by 0.2 mm. (At 1 mm the first constraint pass moves vertices
    # further than the contact search's travel bound, which counts velocities
    # only; the two searches then differ, since the kernels test each edge at
    # its own distance and torch at its ends' distance plus half an edge.)
    x += torch.tensor(rng.normal(0, 0.0002, x.shape), dtype=torch.float32)
    v = torch.tensor(rng.normal(0, 0.5, x.shape), dtype=torch.float32)
    return garment, x, v


def solver_of(garment, world):
    """The torch solver over one frame of 24 substeps."""
    return Solver(garment, world, PAPER.material, 1 / 24, 24, backend="torch")


def both_solvers(garment, substeps: int, scene=SCENE):
    world = World.from_config(scene)
    return [
        Solver(garment, world, PAPER.material, DT * substeps, substeps, backend=b)
        for b in ("torch", "fused")
    ]


def test_batches_that_settle_together_equal_batches_run_alone():
    """run_batches lets a batch's slow settlers share blocks with the next batches'
    garments; each garment keeps its own clock, so every array is as run alone."""
    from hangnet.sim.sampling import sample_seeds
    from hangnet.sim.trial import Simulator

    sim = Simulator(PAPER)
    batches = [(k, sample_seeds(11, np.arange(12 * k, 12 * k + 12))) for k in range(3)]
    # The next batch joins once fewer than 4 garments settle: mid-way, in other lanes.
    together = dict(sim.run_batches(batches, refill_below=4))
    assert sorted(together) == [0, 1, 2]
    assert sum((together[k].settle_s > 0).sum() for k in together) > 12  # many settled
    for key, seeds in batches:
        alone = sim.run(seeds)
        for name in ("depth_mm", "com", "status", "settle_s", "verts_release", "verts_final"):
            assert np.array_equal(getattr(alone, name), getattr(together[key], name)), name


def test_the_torch_solver_runs_the_protocol_one_batch_at_a_time():
    """The GPU path, here on the CPU: with the torch solver trials are not
    independent, so each batch settles alone, and batches come back in order."""
    from conftest import tiny_config

    from hangnet.sim.sampling import sample_seeds
    from hangnet.sim.trial import Simulator

    cfg = tiny_config()
    torch_sim = Simulator(cfg, backend="torch")
    assert not torch_sim.trials_are_independent
    assert Simulator(cfg).trials_are_independent
    batches = [(k, sample_seeds(5, np.arange(8 * k, 8 * k + 8))) for k in range(3)]
    pools = []
    real = torch_sim.held_solver.step_frame

    def spy(state, *args):
        pools.append(state.batch)
        return real(state, *args)

    torch_sim.held_solver.step_frame = spy
    done = list(torch_sim.run_batches(batches, refill_below=64))
    assert [key for key, _ in done] == [0, 1, 2]
    assert max(pools) <= 8, "a batch's garments settled beside another batch's"
    status = np.concatenate([batch.status for _, batch in done])
    assert (status > 0).all() and (status == 1).mean() > 0.7, status
    assert all(np.isfinite(batch.com[batch.status == 1]).all() for _, batch in done)


@pytest.mark.parametrize("scene", [SCENE, PAPER.scene], ids=["with a box", "paper"])
def test_one_free_substep_matches_torch_to_rounding(scene):
    """(The paper's scene, one plane and no box, takes the kernels' floor-only path.)"""
    garment, x, v = garments_on_the_scene(2 * LANES + 5)  # a padded last block too
    torch_solver, fused = both_solvers(garment, substeps=1, scene=scene)
    a, b = (ClothState.from_positions(x.clone(), v.clone()) for _ in range(2))
    torch_solver.step_frame(a)
    fused.step_frame(b)
    assert (a.x - b.x).abs().max().item() <= rounding_bound(torch_solver, x, v)
    # Contacts acted: without the scene the substep ends elsewhere.
    empty = World.from_config(SceneConfig(primitives=[]))
    c = ClothState.from_positions(x.clone(), v.clone())
    Solver(garment, empty, PAPER.material, DT, 1, backend="torch").step_frame(c)
    assert (a.x - c.x).abs().max().item() > 1e-3


def test_one_held_substep_matches_torch_to_rounding():
    garment, x, v = garments_on_the_scene(LANES + 3, seed=1)
    torch_solver, fused = both_solvers(garment, substeps=1)
    rng = np.random.default_rng(2)
    vertex = torch.tensor(rng.integers(0, garment.n_vertices, len(x)))
    target = x[torch.arange(len(x)), vertex] + 0.002
    velocity = torch.tensor(rng.normal(0, 0.05, target.shape), dtype=torch.float32)
    pins = [s.pin(vertex, target.clone(), velocity) for s in (torch_solver, fused)]
    a, b = (ClothState.from_positions(x.clone(), v.clone()) for _ in range(2))
    torch_solver.step_frame(a, pins[0], pinned_damping=4.0)
    fused.step_frame(b, pins[1], pinned_damping=4.0)
    bound = rounding_bound(torch_solver, x, v, pin=(vertex, target, velocity), pinned_damping=4.0)
    assert (a.x - b.x).abs().max().item() <= bound
    assert torch.equal(pins[0].target, pins[1].target)
    held = b.x[:, vertex, torch.arange(len(x))]
    assert torch.allclose(held, pins[1].target, atol=1e-6)  # the held vertex is on its pin


@pytest.mark.parametrize("substeps", [8, 96])
def test_a_frame_stays_close_to_torch(substeps):
    """Over a frame, rounding grows through contact and friction: these towels start
    with random vertex speeds of 0.5 m/s, and over 96 substeps the odd trial
    strays by mm where a stick-slip threshold falls the other way. Float32
    against float64 strays as much, so the bound holds per trial's distribution:
    its median, 90th percentile and worst case."""
    garment, x, v = garments_on_the_scene(LANES, seed=3)
    torch_solver, fused = both_solvers(garment, substeps)
    a, b = (ClothState.from_positions(x.clone(), v.clone()) for _ in range(2))
    torch_solver.step_frame(a)
    fused.step_frame(b)
    per_trial = (a.x - b.x).abs().amax((0, 1)).double()
    bound = rounding_bound(torch_solver, x, v, per_trial=True)
    for q in (0.5, 0.9, 1.0):
        assert per_trial.quantile(q) <= bound.quantile(q), f"quantile {q}"


def test_a_trial_does_not_depend_on_its_block_mates():
    """Candidates are gathered per block of LANES trials; other trials must change nothing.

    The second half of one block stays; the first half is replaced by other
    garments, by the same ones lifted 30 cm, or by garments gone NaN (lane 0
    among them, where a search over lanes starts).
    """
    garment, x, v = garments_on_the_scene(LANES, seed=4)
    _, fused = both_solvers(garment, substeps=24)
    half = LANES // 2
    other, kept = x[:half], x[half:]
    diverged = other.clone()
    diverged[::3] = float("nan")  # a blown-up trial must not leak into the others
    mates = [other, other.flip(0) + torch.tensor([0.0, 0.0, 0.3]), diverged]
    results = []
    for mate in mates:
        state = ClothState.from_positions(torch.cat([mate, kept]))
        for _ in range(3):
            fused.step_frame(state)
        results.append(state.x[..., half:].clone())
    assert torch.isfinite(results[0]).all()
    assert torch.equal(results[0], results[1])
    assert torch.equal(results[0], results[2])


def test_an_empty_world_and_a_lone_capsule_run():
    """No planes or boxes, or no primitives at all: the kernels skip what is absent."""
    garment = build_garment(PAPER.garment, PAPER.material)
    x = garment.rest_positions[None].repeat(3, 1, 1) + torch.tensor([0.0, 0.0, 1.02])
    for primitives in ([], [Capsule(start=(0, -0.5, 1), end=(0, 0.5, 1), radius=0.01)]):
        world = World.from_config(SceneConfig(primitives=primitives))
        states = []
        for backend in ("torch", "fused"):
            solver = Solver(garment, world, PAPER.material, 1 / 24, 24, backend=backend)
            state = ClothState.from_positions(x.clone())
            solver.step_frame(state)
            states.append(state.x)
        bound = rounding_bound(solver_of(garment, world), x, torch.zeros_like(x))
        assert (states[0] - states[1]).abs().max().item() <= bound


def test_an_unknown_backend_is_refused():
    garment = build_garment(PAPER.garment, PAPER.material)
    world = World.from_config(SceneConfig(primitives=[Plane()]))
    with pytest.raises(ValueError, match="unknown solver backend"):
        Solver(garment, world, PAPER.material, 1 / 24, 24, backend="cuda-magic")


def test_damping_matches_torch():
    """The kernels' end-of-frame damping (float64 sums) against solver.damp_deformation,
    on the same moving garments: both keep the rigid motion and take the rest."""
    from hangnet.sim import kernels
    from hangnet.sim.fused import Held
    from hangnet.sim.solver import damp_deformation

    garment, x, v = garments_on_the_scene(LANES, seed=5)
    state = ClothState.from_positions(x.clone(), v.clone())
    fused = Solver(garment, World.from_config(SCENE), PAPER.material, DT, 1).fused
    block, mass = fused.block, fused.mass
    w = np.ones((garment.n_vertices, LANES), np.float32)
    xs, vs = state.x.numpy().copy(), state.v.numpy().copy()
    held = Held.none(garment.n_vertices)
    lanes = np.arange(LANES)
    kernels._load_block(xs, vs, w, held, lanes, block)
    kernels.damp_deformation(block, mass, np.float32(0.5))
    kernels._store_block(xs, vs, held, lanes, block)
    damp_deformation(state, garment.mass[:, None], 0.5)
    taken = (v.permute(2, 1, 0) - state.v).abs().max().item()
    assert taken > 0.1  # half the deformation velocity went
    assert np.abs(vs - state.v.numpy()).max() < 1e-6
    assert np.array_equal(xs, state.x.numpy())  # damping moves nothing


def test_a_trials_arrays_do_not_depend_on_its_batch():
    """On the CPU a trial's result is its own: same arrays alone, in a wider batch, reversed."""
    from hangnet.sim.sampling import sample_seeds
    from hangnet.sim.trial import Simulator

    sim = Simulator(PAPER)
    seeds = sample_seeds(7, np.arange(2 * LANES))
    alone = sim.run(seeds[:5])
    wide = sim.run(seeds)
    reversed_ = sim.run(seeds[::-1].copy())
    for name in ("depth_mm", "com", "floor", "status", "settle_s", "verts_release", "verts_final"):
        mine = getattr(alone, name)
        assert np.array_equal(mine, getattr(wide, name)[:5]), name
        assert np.array_equal(mine, getattr(reversed_, name)[::-1][:5]), name


@pytest.mark.parametrize("scene", [SCENE, PAPER.scene], ids=["with a box", "paper"])
def test_the_first_contact_sweep_matches_torch(scene):
    """The kernel's strided sweep finds the very lift torch's exhaustive one does."""
    garment = build_garment(PAPER.garment, PAPER.material)
    rng = np.random.default_rng(8)
    n = 200
    flat = garment.rest_positions[None].repeat(n, 1, 1)
    # Towels hanging down from their top edge, tilted, turned, anywhere near the hanger.
    tilt = torch.tensor(rng.uniform(1.2, 1.57, n), dtype=torch.float32)[:, None]
    yaw = torch.tensor(rng.uniform(0, 3.14, n), dtype=torch.float32)[:, None]
    u, h = flat[..., 0], flat[..., 1] - flat[..., 1].amax(-1, keepdim=True)
    shape = torch.stack([u, h * torch.cos(tilt), h * torch.sin(tilt)], -1)
    x, y = shape[..., 0].clone(), shape[..., 1].clone()
    shape[..., 0] = x * torch.cos(yaw) - y * torch.sin(yaw)
    shape[..., 1] = x * torch.sin(yaw) + y * torch.cos(yaw)
    offset = rng.normal([0.0, 0.0, 1.5], [0.15, 0.5, 0.2], (n, 3))
    shape = shape + torch.tensor(offset, dtype=torch.float32)[:, None]
    world = World.from_config(scene)
    thickness, edge = PAPER.material.thickness_m, garment.max_edge_length
    fast = first_contact_lift(shape, world, thickness, edge)
    reach, step = thickness + edge + 0.01, 0.01
    max_lift = (world.top() + reach - shape[..., 2].amin(-1)).clamp_min(0.0)
    n_lifts = int(max_lift.max().item() / step) + 2
    slow = first_contact_lift_torch(shape, world, reach, step, max_lift, n_lifts)
    np.testing.assert_array_equal(fast, np.where(slow >= 0, slow, np.inf))
    touching = np.isfinite(fast)
    assert 0.2 < touching.mean() < 0.9 and (fast[touching] > 0.05).any()


def test_a_block_searches_again_once_a_vertex_may_have_outrun_the_search():
    """The search allows for the travel its velocities bound; measured travel beyond it
    (a recoil from rest, at release) calls for a new search before the next substep."""
    from hangnet.sim import kernels as K
    from hangnet.sim.fused import Held

    garment, x, v = garments_on_the_scene(LANES, seed=9)
    _, fused = both_solvers(garment, substeps=8)
    fs = fused.fused
    w = fused._inverse_masses(ClothState.from_positions(x), None)
    w = np.ascontiguousarray(w.numpy(), dtype=np.float32)
    state = ClothState.from_positions(x.clone(), torch.zeros_like(v))  # at rest: a small bound
    block = fs.block
    K._load_block(state.x.numpy(), state.v.numpy(), w, Held.none(garment.n_vertices),
                  K._lanes(0, LANES), block)  # fmt: skip
    surface = (fs.friction, fs.thickness, fs.edges[2])
    K.find_contacts(block, fs.edges, fs.scene, F32(8) * fs.dt, surface)
    allowed = block.travel[0].copy()
    assert (allowed > 0).all() and (block.travel[1] == 0).all() and not K._outran(block)
    block.x_prev[:] = block.x[:, : 3 * LANES]
    block.x[:, K.Z] -= 0.5 * allowed[0]  # lane 0 moves half its allowance: no new search yet
    K._velocities(block, F32(1) / fs.dt, fs.dt)
    assert not K._outran(block)
    block.x_prev[:] = block.x[:, : 3 * LANES]
    block.x[:, K.Z] -= 0.6 * allowed[0]  # and on past it
    K._velocities(block, F32(1) / fs.dt, fs.dt)
    assert K._outran(block)
    K.find_contacts(block, fs.edges, fs.scene, F32(8) * fs.dt, surface)
    assert not K._outran(block)


COLD_RUN = """
import sys, numpy as np, hangnet
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator
batch = Simulator(hangnet.preset("paper")).run(sample_seeds(0, np.arange(32)))
np.savez(sys.argv[1], com=batch.com, depth=batch.depth_mm, released=batch.released.numpy())
"""


def test_a_cold_compile_reproduces_the_cached_kernels(tmp_path):
    """A new install's first run compiles the kernels afresh; every later run loads
    them from Numba's cache. Both must simulate the same trials bit for bit, or a
    dataset made right after `pip install` could not be made again."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}  # empty: a cold compile
    runs = []
    for name in ("cold", "cached"):
        out = tmp_path / f"{name}.npz"
        proc = subprocess.run([sys.executable, "-c", COLD_RUN, str(out)], env=env,
                              capture_output=True, text=True)  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
        runs.append(np.load(out))
    assert any((tmp_path / "numba").rglob("*.nbi")), "the first run should have filled the cache"
    cold, cached = runs
    for name in ("com", "depth", "released"):
        assert np.array_equal(cold[name], cached[name]), name
