"""The release planner: choices inside the region, outcomes that were really simulated,
an oracle that agrees with direct simulation, determinism, resuming, and bad input."""

import json

import numpy as np
import pytest
from cli_helper import run_cli
from test_state import synthetic_state_dataset
from toy_dataset import write_toy_dataset

from hangnet.errors import HangnetError
from hangnet.models.files import load_model
from hangnet.plan import closed_loop as loop
from hangnet.plan import model_config, plan_release
from hangnet.plan.execute import simulate_releases
from hangnet.plan.image_planner import ImagePlanner, ImageSearch
from hangnet.plan.planners import (
    ORACLE_STREAM,
    CentrePlanner,
    Planner,
    SimulatePlanner,
    StatePlanner,
)
from hangnet.plan.region import ReleaseRegion, candidate_points
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.trial import Simulator
from hangnet.training.loop import train
from hangnet.training.recipes import TrainConfig
from hangnet.training.state import train_state


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A state model and an image classifier of one setup: the 7 x 7 towel of the
    tests, a 16 x 16 camera. (The state model learns a rule, not the physics.)"""
    root = tmp_path_factory.mktemp("plan")
    pins = synthetic_state_dataset(root / "pins.zarr", n=800)
    train_state(pins, root / "state", TrainConfig.for_task("state", epochs=10, batch_size=64),
                threads=1, progress=False)  # fmt: skip
    toy = write_toy_dataset(root / "toy.zarr", n=64, hw=(16, 16))
    cfg = TrainConfig.for_task("classification", epochs=1, batch_size=16)
    train(toy, root / "image", cfg, threads=1, progress=False)
    state, image = load_model(root / "state"), load_model(root / "image")
    assert model_config(state).to_dict() == model_config(image).to_dict()
    return root, state, image


@pytest.fixture(scope="module")
def sim(models):
    return Simulator(model_config(models[1]))


def test_every_planner_but_random_chooses_inside_the_region(models, sim):
    """`random` is the paper's protocol (the dataset's whole distribution); the
    others must choose among the region's reachable points."""
    _, state, image = models
    cfg = sim.cfg
    region = ReleaseRegion.default(cfg)
    planners = [
        CentrePlanner(cfg),
        StatePlanner(cfg, state),
        ImagePlanner(cfg, sim, image, state, m=4, stop_at=None),
        SimulatePlanner(cfg, sim, state, m=3, k=2),
    ]
    vertex, seeds = np.array([3, 24, 45]), np.array([1, 2, 3], np.uint64)
    for planner in planners:
        for grasp in (vertex, np.full(3, -1)):
            choice = planner.choose(grasp, seeds)
            assert region.contains(choice.xyz).all(), planner.name
            if grasp[0] >= 0:
                np.testing.assert_array_equal(choice.vertex, vertex)
            else:
                assert ((choice.vertex >= 0) & (choice.vertex < 49)).all()
    image_choice = planners[2].choose(vertex, seeds)
    assert (image_choice.images == 4).all()


def test_the_state_planner_takes_the_grid_point_the_model_rates_best(models, sim):
    _, state, _ = models
    grid = candidate_points(sim.cfg, ReleaseRegion.default(sim.cfg))
    choice = StatePlanner(sim.cfg, state).choose(np.array([10]), np.array([0], np.uint64))
    p_floor = state.predict(np.full(len(grid), 10), grid)["p_floor"]
    np.testing.assert_allclose(choice.xyz[0], grid[np.argmin(p_floor)])
    assert choice.p_hang[0] == pytest.approx(1 - p_floor.min(), abs=1e-6)


def test_a_chosen_grasps_candidates_start_at_the_state_planners_choice(models, sim):
    """With the grasp chosen, the image planner and the oracle search the state
    planner's window around its choice, best first: never worse-rated points
    elsewhere on the bar that the saturated state model ranks above it."""
    _, state, _ = models
    grasp, xyz, _, _ = StatePlanner(sim.cfg, state).decide(-1, 0)
    window_grasp, window = StatePlanner(sim.cfg, state).grasp_window()
    grid = candidate_points(sim.cfg, ReleaseRegion.default(sim.cfg))
    assert window_grasp == grasp and 1 < len(window) < len(grid)
    for planner in (ImagePlanner(sim.cfg, sim, models[2], state, m=4),
                    SimulatePlanner(sim.cfg, sim, state, m=4, k=1)):  # fmt: skip
        g, shortlist = planner.shortlist(-1)
        assert g == grasp and len(shortlist) == min(4, len(window))
        np.testing.assert_array_equal(shortlist[0], xyz)
        assert all((window == p).all(1).any() for p in shortlist)


def test_the_oracles_rate_is_that_of_direct_simulation_of_its_copies(models, sim):
    """Each of the oracle's K drops at its chosen point, simulated again on its own,
    gives the same outcomes: its estimate counts real releases."""
    _, state, _ = models
    oracle = SimulatePlanner(sim.cfg, sim, state, m=3, k=4, noise_m=0.005)
    seed = 11
    choice = oracle.choose(np.array([24]), np.array([seed], np.uint64))
    shortlist = oracle.shortlist(24)[1]
    best = int(np.flatnonzero((shortlist == choice.xyz[0]).all(1))[0])
    rng = np.random.default_rng([seed, ORACLE_STREAM])
    noise = rng.standard_normal((len(shortlist), 4, 3)) * 0.005
    points = shortlist[best] + noise[best]
    floor, status = simulate_releases(sim, np.full(4, 24), points)
    assert choice.p_hang[0] == pytest.approx(((floor == 0) & (status == 1)).mean())


class AlwaysFalls(Planner):
    """Lets go half a metre in front of the bar: nothing under it but the floor."""

    name = "random"

    def decide(self, vertex, seed):
        return max(vertex, 0), np.array([0.5, 0.0, 1.5]), float("nan"), 0


def test_success_is_counted_from_simulated_releases(models, sim, tmp_path, monkeypatch):
    monkeypatch.setattr(loop, "make_planners", lambda run, cfg, *a: {"random": AlwaysFalls(cfg)})
    run = small_run(("random",))
    result = loop.run_plan(run, tmp_path / "falls", sim, progress=False)
    s = result["summary"]["planners"]["random"]
    assert s["hanged"] == 0 and s["success_rate"] == 0.0
    parts = result["parts"]["random"]
    assert (parts["status"] == 1).all() and (parts["floor"] == 1).all()
    np.testing.assert_allclose(parts["executed"] - parts["xyz"], noise_of(run), atol=1e-12)


def small_run(planners, **update):
    fields = dict(trials=6, seed=5, planners=planners, grasp="given", m=3, k=2, noise_mm=5.0,
                  models=("x",), config={})  # fmt: skip
    return loop.PlanRun(**{**fields, **update})


def noise_of(run):
    from hangnet.plan.execute import placement_noise

    return np.stack(
        [placement_noise(run.seed, i, run.noise_mm / 1000)[0] for i in range(run.trials)]
    )


def test_a_run_is_deterministic_and_resumes_to_the_same_result(models, sim, tmp_path):
    _, state, image = models
    run = small_run(("random", "state", "image"))
    a = loop.run_plan(run, tmp_path / "a", sim, state, image, progress=False)["parts"]
    b = loop.run_plan(run, tmp_path / "b", sim, state, image, progress=False)["parts"]
    # A killed run: its last planner's chunk never written.
    (tmp_path / "b" / "parts" / "image-000000.npz").unlink()
    c = loop.run_plan(run, tmp_path / "b", sim, state, image, progress=False)["parts"]
    for name in a:
        for key in ("vertex", "xyz", "executed", "floor", "status", "p_hang", "images"):
            np.testing.assert_array_equal(a[name][key], b[name][key], err_msg=f"{name} {key}")
            np.testing.assert_array_equal(a[name][key], c[name][key], err_msg=f"{name} {key}")
    with pytest.raises(HangnetError, match="another noise_mm"):
        loop.run_plan(small_run(run.planners, noise_mm=1.0), tmp_path / "a", sim, state, image)


def test_the_cli_plans_reports_and_refuses_bad_input(models, tmp_path, capsys):
    root, _, _ = models
    out = tmp_path / "cli"
    args = ["plan", root / "state", root / "image", "--trials", 4, "--m", 2, "--k", 1,
            "--out", out]  # fmt: skip
    code, stdout, err = run_cli(args, capsys)
    assert code == 0, err
    summary = json.loads((out / "plan.json").read_text())
    assert list(summary["planners"]) == ["random", "centre", "state", "image", "simulate"]
    for name in ("report.md", "success.png", "maps.png", "grasp_map.png"):
        assert (out / name).stat().st_size > 0
    assert stdout.count("hanged") == 5
    bad = [
        (["--m", 0], "--m must be at least 1"),
        (["--k", 0], "--k must be at least 1"),
        (["--planners", "genius"], "unknown planner"),
        (["--grasp", "maybe"], "--grasp must be given or choose"),
        (["--stop-at", "1.5"], "stop-at must be a P(hang) in (0, 1]"),
        (["--stop-at", "0"], "stop-at must be a P(hang) in (0, 1]"),
        (["--stop-at", "soon"], "--stop-at must be a P(hang) in (0, 1] or off"),
    ]
    for extra, message in bad:
        code, _, err = run_cli([*args[:-1], tmp_path / "bad", *extra], capsys)
        assert code == 1 and message in err and err.count("\n") == 1, err
    code, _, err = run_cli(["plan", root / "image", "--planners", "state", "--out", tmp_path / "x"],
                           capsys)  # fmt: skip
    assert code == 1 and "needs a state model" in err
    # With the image classifier alone, every planner that needs no state model runs.
    code, stdout, err = run_cli(["plan", root / "image", "--trials", 2, "--m", 2, "--k", 1,
                                 "--out", tmp_path / "image-only"], capsys)  # fmt: skip
    assert code == 0, err
    ran = json.loads((tmp_path / "image-only" / "plan.json").read_text())["planners"]
    assert list(ran) == ["random", "centre", "image", "simulate"]


def test_plan_release_keeps_its_grid_and_gives_the_grids_best_point(models, sim):
    _, state, _ = models
    grid = candidate_points(sim.cfg, ReleaseRegion.default(sim.cfg))
    p_hang = 1 - state.predict(np.full(len(grid), 24), grid)["p_floor"]
    first = plan_release(state, 24)
    second = plan_release(state, 24)  # from the grid kept on the model
    for xyz, p in (first, second):
        np.testing.assert_array_equal(xyz, grid[np.argmax(p_hang)])
        assert p == pytest.approx(p_hang.max())
    xyz = first[0]
    xyz += 0.001  # the caller's own array, not a view of the kept grid
    np.testing.assert_array_equal(plan_release(state, 24)[0], second[0])


def test_plan_release_and_the_image_search_refuse_bad_input(models, sim):
    _, state, image = models
    xyz, p = plan_release(state, 24)
    assert ReleaseRegion.default(sim.cfg).contains(xyz).all() and 0 <= p <= 1
    with pytest.raises(HangnetError, match="not a vertex of the garment"):
        plan_release(state, 49)
    with pytest.raises(HangnetError, match="needs a model of task state"):
        plan_release(image, 0)
    with pytest.raises(HangnetError, match="candidates must be"):
        plan_release(state, 0, candidates=np.zeros((0, 3)))
    inside_bar = ReleaseRegion((0.0, 0.0), (-0.1, 0.1), (1.0, 1.0))
    with pytest.raises(HangnetError, match="reachable"):
        candidate_points(sim.cfg, inside_bar)
    with pytest.raises(HangnetError, match="empty along z"):
        candidate_points(sim.cfg, ReleaseRegion((0, 0), (0, 0), (1.5, 1.2)))
    with pytest.raises(HangnetError, match="needs a model of task classification or multi"):
        ImageSearch(state, np.zeros((1, 3)))


def test_the_image_search_visits_each_candidate_once_and_picks_the_best(models):
    _, _, image = models
    search = ImageSearch(image, np.array([[0, 0, 1.5], [0, 0.1, 1.5]]), stop_at=None)
    seen = []
    while (xyz := search.next()) is not None:
        seen.append(xyz)
        search.observe(np.full((16, 16), 1500 - 400 * len(seen), np.uint16))
    assert len(seen) == 2
    best, p = search.best()
    assert p == max(search.p_hang) and (best == seen[int(np.argmax(search.p_hang))]).all()
    with pytest.raises(HangnetError, match="every candidate"):
        search.observe(np.zeros((16, 16), np.uint16))


def test_the_image_search_lets_go_on_sight_once_a_view_reaches_stop_at(models):
    _, _, image = models
    views = [np.full((16, 16), mm, np.uint16) for mm in (1500, 1100, 700)]
    p = 1 - image.predict_mm(np.stack(views))["p_floor"]
    assert len(set(np.round(p, 6))) == 3, "the toy classifier must tell the views apart"
    order = np.argsort(p)  # visit the worst view first, then the others
    candidates = np.array([[0, 0.1 * k, 1.5] for k in range(3)])
    search = ImageSearch(image, candidates, stop_at=float(p[order[1]]))
    search.observe(views[order[0]])
    assert not search.stopped and (search.next() == candidates[1]).all()
    search.observe(views[order[1]])  # reaches stop_at: let go here, the third is never seen
    assert search.stopped and search.next() is None
    xyz, p_best = search.best()
    assert (xyz == candidates[1]).all() and p_best == pytest.approx(p[order[1]])
    with pytest.raises(HangnetError, match="the search is over"):
        search.observe(views[order[2]])
    with pytest.raises(HangnetError, match="stop-at must be a P"):
        ImageSearch(image, candidates, stop_at=1.5)


def test_an_on_sight_release_lets_go_of_the_state_that_was_photographed(models, sim, tmp_path):
    """Stopping at the first view, the closed loop releases at that visit's own point
    (its placement noise included), not at the aim plus the trial's noise, and the
    garment it lets go is the one the camera saw."""
    from hangnet.plan.execute import photograph, settle_at

    _, state, image = models
    run = small_run(("image",), trials=3, m=3, stop_at=1e-9)  # every view stops the search
    parts = loop.run_plan(run, tmp_path / "sight", sim, state, image, progress=False)["parts"]
    got = parts["image"]
    assert got["on_sight"].all() and (got["images"] == 1).all()
    planner = ImagePlanner(sim.cfg, sim, image, state, m=3, stop_at=1e-9, noise_m=0.005)
    seeds = sample_seeds(run.seed, np.arange(run.trials))
    for i, seed in enumerate(seeds):
        aim = planner.shortlist(int(got["vertex"][i]))[1]
        visits = aim + planner.visit_noise(int(seed), 3)
        np.testing.assert_array_equal(got["xyz"][i], aim[0])
        np.testing.assert_array_equal(got["executed"][i], visits[0])
    # The release, settled again on its own, is the state photographed among the visits.
    seen = settle_at(sim, np.full(3, got["vertex"][-1]), visits).positions
    released = settle_at(sim, got["vertex"][-1:], got["executed"][-1:]).positions
    np.testing.assert_array_equal(photograph(sim, released)[0], photograph(sim, seen)[0])
    never = loop.run_plan(small_run(("image",), trials=3, m=3, stop_at=None), tmp_path / "off",
                          sim, state, image, progress=False)["parts"]["image"]  # fmt: skip
    assert not never["on_sight"].any() and (never["images"] == 3).all()
    np.testing.assert_allclose(never["executed"] - never["xyz"], noise_of(small_run(
        ("image",), trials=3)), atol=1e-12)  # fmt: skip


def test_the_views_benchmark_predicts_the_closed_loops_rate_for_every_stop_at(
    models, sim, tmp_path
):
    """benchmarks/plan_views.py lets every view go once; its rate for a --stop-at must
    be what the closed loop gets with it on the same trials."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "benchmarks" / "plan_views.py"
    spec = importlib.util.spec_from_file_location("plan_views", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    _, state, image = models
    views = bench.measure(state, [image], trials=8, seed=5, m=3, noise_mm=5.0, sim=sim)[0]
    stops = sorted({float(p) for p in views["p_image"].ravel() if 0 < p <= 1})[::3] + [None]
    for stop in stops:
        run = small_run(("image",), trials=8, m=3, stop_at=stop)
        got = loop.run_plan(run, tmp_path / str(stop), sim, state, image, progress=False)
        rate, images = bench.on_sight_rate(views, stop)
        s = got["summary"]["planners"]["image"]
        assert s["success_rate"] == rate and s["images_per_decision"] == images, stop


def test_plan_views_writes_the_planners_views_and_lets_each_go(models, sim, tmp_path, capsys):
    """A view's image, point and label are those of the image planner's visit, let go
    in the simulator; a killed run resumes to the same arrays, two workers write the
    same as one, and another run's folder is refused."""
    from hangnet.data.dataset import Dataset
    from hangnet.plan.execute import photograph, settle_at
    from hangnet.plan.views import plan_views

    root, state, image = models
    one = plan_views(root / "state", tmp_path / "v1", trials=4, seed=3, m=3,
                     progress=False)  # fmt: skip
    assert one["written"] == 12 and one["failed"] == 0
    ds = Dataset(tmp_path / "v1")
    planner = ImagePlanner(sim.cfg, sim, image, state, m=3, noise_m=0.005)
    seeds = sample_seeds(3, np.arange(4))
    grasps = loop.trial_grasps(sim, seeds, "given")
    for i in (0, 3):
        g, aims = planner.shortlist(int(grasps[i]))
        visits = aims + planner.visit_noise(int(seeds[i]), 3)
        rows = slice(3 * i, 3 * i + 3)
        np.testing.assert_array_equal(ds["pin_vertex"][rows], np.full(3, g))
        np.testing.assert_allclose(ds["pin_xyz"][rows], visits, atol=1e-6)
        released = settle_at(sim, np.full(3, g), visits).positions
        np.testing.assert_array_equal(ds["depth_mm"][rows], photograph(sim, released))
        floor, status = simulate_releases(sim, np.full(3, g), visits)
        np.testing.assert_array_equal(ds["floor"][rows], floor)
    assert "the image planner's views" in ds.info()
    two = tmp_path / "v2"
    plan_views(root / "state", two, trials=20, seed=3, m=3, workers=2,
               progress=False)  # fmt: skip
    both = Dataset(two)
    for key in ("depth_mm", "floor", "pin_xyz", "com"):
        np.testing.assert_array_equal(both[key][:12], ds[key][:], err_msg=key)
    import zarr

    group = zarr.open_group(str(two), mode="r+")
    group["status"][24:] = 0  # a killed run: its last batch never written
    plan_views(root / "state", two, trials=20, seed=3, m=3, progress=False)
    np.testing.assert_array_equal(Dataset(two)["depth_mm"][:], both["depth_mm"][:])
    with pytest.raises(HangnetError, match="holds other views"):
        plan_views(root / "state", two, trials=20, seed=4, m=3, progress=False)
    code, _, err = run_cli(["plan-views", root / "image", "--trials", 2, "--seed", 1,
                            "--out", tmp_path / "v3"], capsys)  # fmt: skip
    assert code == 1 and "needs a model of task state" in err and err.count("\n") == 1
    code, out, err = run_cli(["plan-views", root / "state", "--trials", 2, "--seed", 1, "--m", 2,
                              "--out", tmp_path / "v3"], capsys)  # fmt: skip
    assert code == 0 and "4 views of 2 grasps" in out, err


@pytest.mark.parametrize("hung, n", [(0, 500), (500, 500), (3, 7), (1, 1)])
def test_the_wilson_interval_contains_the_rate_and_matches_a_hand_value(hung, n):
    lo, hi = loop.wilson(hung, n)
    assert 0 <= lo <= hung / n <= hi <= 1
    if (hung, n) == (3, 7):  # by hand: (p + z^2/2n +- z sqrt(p q / n + z^2/4n^2)) / (1 + z^2/n)
        assert (lo, hi) == (pytest.approx(0.1582, abs=1e-4), pytest.approx(0.7495, abs=1e-4))


def test_the_success_plot_draws_rates_of_zero_and_one(tmp_path):
    from hangnet.plan.report import plot_success

    planners = {}
    for name, hung in (("never", 0), ("always", 500)):
        lo, hi = loop.wilson(hung, 500)
        planners[name] = {"success_rate": hung / 500, "interval_95": [lo, hi]}
    plot_success(planners, tmp_path / "success.png")
    assert (tmp_path / "success.png").stat().st_size > 0
