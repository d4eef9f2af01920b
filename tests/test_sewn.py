"""Sewn garments (sim/sewing.py) and self-collision (material.self_collision_m).

The folded sheet is written here as a mesh file, its two layers a known
distance apart; what the layers must do follows from that distance alone.
"""

import numpy as np
import pytest
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

import hangnet
from hangnet.config.scene import GarmentConfig, MaterialConfig, Plane, SceneConfig
from hangnet.errors import HangnetError
from hangnet.sim.garment import build_garment
from hangnet.sim.sampling import sample_seeds
from hangnet.sim.sewing import garment_outline, sew
from hangnet.sim.solver import ClothState, Solver
from hangnet.sim.world import World

GAP = 0.01  # the folded sheet's layers start this far apart


def folded_sheet(path, nx=11, ny=21, dx=0.03):
    """A 0.3 x 0.6 m sheet folded in two across its length: the first half flat at
    z = 0, the fold's row at GAP / 2, the second half back over the first at GAP."""
    half = ny // 2
    verts = []
    for j in range(ny):
        y, z = (j * dx, 0.0) if j < half else ((2 * half - j) * dx, GAP if j > half else GAP / 2)
        verts += [((i - (nx - 1) / 2) * dx, y, z) for i in range(nx)]
    tris = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            tris += [(a, a + 1, a + nx + 1), (a, a + nx + 1, a + nx)]
    lines = [f"v {x} {y} {z}" for x, y, z in verts] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def drop_on_the_floor(mesh, self_collision_m, seconds=1.0):
    material = MaterialConfig(self_collision_m=self_collision_m)
    garment = build_garment(GarmentConfig(kind="mesh", mesh_path=str(mesh), mass_kg=0.05), material)
    solver = Solver(garment, World.from_config(SceneConfig(primitives=[Plane()])), material,
                    1 / 24, 96)  # fmt: skip
    start = garment.rest_positions[None] + torch.tensor([0.0, 0.0, 0.05])
    state = ClothState.from_positions(start)
    for _ in range(int(seconds * 24)):
        solver.step_frame(state)
    rest = garment.rest_positions[:, 2] - garment.rest_positions[:, 2].min()
    return state.positions()[0], rest


def test_a_folded_sheet_dropped_flat_on_the_floor_keeps_its_layers_apart(tmp_path):
    mesh = folded_sheet(tmp_path / "folded.obj")
    x, rest = drop_on_the_floor(mesh, self_collision_m=GAP)
    top, bottom = rest > 0.75 * GAP, rest < 0.25 * GAP
    thickness = MaterialConfig().thickness_m  # how far the floor keeps a vertex
    assert torch.isfinite(x).all()
    # The bottom layer lies on the floor; the top layer lies GAP above it, everywhere.
    assert x[bottom, 2].max() == pytest.approx(thickness, abs=2e-4)
    assert x[top, 2].min() == pytest.approx(thickness + GAP, abs=2e-4)
    assert x[top, 2].max() == pytest.approx(thickness + GAP, abs=2e-4)


def test_without_self_collision_the_folded_sheet_falls_through_itself(tmp_path):
    mesh = folded_sheet(tmp_path / "folded.obj")
    x, rest = drop_on_the_floor(mesh, self_collision_m=0.0)
    top = rest > 0.75 * GAP
    # Both layers end on the floor: the test above can fail.
    assert x[top, 2].max() == pytest.approx(MaterialConfig().thickness_m, abs=2e-4)


def boundary_loops(tris):
    """The mesh's boundary edges (used by one triangle) and how many loops they make."""
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    edges, uses = np.unique(e, axis=0, return_counts=True)
    assert set(uses) <= {1, 2}, "an edge shared by more than two triangles"
    border = edges[uses == 1]
    n = tris.max() + 1
    graph = coo_matrix((np.ones(len(border)), (border[:, 0], border[:, 1])), shape=(n, n))
    on_border = np.unique(border)
    labels = connected_components(graph, directed=False)[1]
    return border, len(np.unique(labels[on_border]))


@pytest.mark.parametrize("kind, openings", [("tshirt", 4), ("shorts", 3)])
def test_a_sewn_garment_is_closed_along_its_seams_and_open_at_its_openings(kind, openings):
    outline = garment_outline(kind, 0.4, 0.5)
    verts, tris, seams = sew(outline, 0.05, 0.005)
    border, loops = boundary_loops(tris)
    # Hem, two cuffs and the neck; or the waist and two legs.
    assert loops == openings
    # Every sewn piece of the outline is an edge of one front and one back triangle.
    front = len(tris) // 2  # sew lists the front layer's triangles first
    for a, b in seams:
        sharing = [k for k, t in enumerate(tris) if a in t and b in t]
        assert len(sharing) == 2
        assert sharing[0] < front <= sharing[1], "a seam must join the back layer to the front"
    # No seam edge is on the border, and the border lies on the outline's open sides.
    seam_set = {tuple(sorted(p)) for p in seams}
    assert not seam_set & {tuple(e) for e in border}
    # The two layers are apart by the gap, except at the seams, which join them.
    assert set(np.round(verts[:, 2], 6)) == {-0.0025, 0.0, 0.0025}


def sewn_config(kind="tshirt", **protocol):
    cfg = hangnet.preset(kind)
    p = cfg.protocol.model_copy(update={"hold_s": 0.5, "n_frames": 6, **protocol})
    return cfg.model_copy(update={"protocol": p})


def test_a_tshirt_hangs_and_drops_without_nan_each_trial_on_its_own():
    cfg = sewn_config()
    seeds = sample_seeds(0, np.arange(5))
    batch = hangnet.Simulator(cfg).run(seeds)
    assert (batch.status == 1).all()
    assert np.isfinite(batch.com).all() and np.isfinite(np.asarray(batch.released)).all()
    assert (batch.depth_mm > 0).any(axis=(1, 2)).all()  # the camera sees every shirt
    # A trial's result is its own, whatever else shares its block of lanes.
    alone = hangnet.Simulator(cfg).run(seeds[3:4])
    np.testing.assert_array_equal(np.asarray(alone.released)[0], np.asarray(batch.released)[3])


def test_the_torch_solver_refuses_self_collision():
    cfg = sewn_config()
    with pytest.raises(HangnetError, match="fused CPU solver only"):
        hangnet.Simulator(cfg, backend="torch")


def test_a_bad_sewn_garment_is_refused():
    with pytest.raises(HangnetError, match="unknown sewn garment"):
        garment_outline("sock", 0.4, 0.5)
    with pytest.raises(ValueError, match="edge_m"):
        GarmentConfig(kind="tshirt", edge_m=0.001)


def test_a_resized_sewn_garment_is_the_config_garment_stretched():
    """A sewn garment keeps its mesh at another size: stretched along x and y, its
    layers the same distance apart, its mass that of the new area; at factors
    of one it is the config's garment bit for bit."""
    from hangnet.sim.garment import (
        garment_mass_kg,
        garment_sizes,
        largest_garment_edge,
        sized_garments,
    )

    cfg = hangnet.preset("tshirt")
    garment = build_garment(cfg.garment, cfg.material)
    factors = np.array([[1.0, 1.0], [1.25, 1.0], [0.8, 1.5], [1.25, 1.5]])
    sizes = garment_sizes(cfg.garment, factors)
    sized = sized_garments(garment, cfg.garment, cfg.material, sizes)
    assert torch.equal(sized.flat[0], garment.rest_positions)
    assert torch.equal(sized.rest[:, 0], torch.cat([c.rest for c in garment.colors]))
    assert torch.equal(sized.mass[:, 0], garment.mass)
    base = garment.rest_positions.double()
    for b, (width, height) in enumerate(sizes):
        flat = sized.flat[b].double()
        stretch = torch.tensor([width / cfg.garment.width_m, height / cfg.garment.height_m])
        torch.testing.assert_close(flat[:, :2], base[:, :2] * stretch, rtol=0, atol=1e-6)
        assert torch.equal(flat[:, 2], base[:, 2])  # the layers as far apart
        total = garment_mass_kg(cfg.garment, width, height)
        assert sized.mass[:, b].double().sum().item() == pytest.approx(total, rel=1e-5)
    assert sizes[1] == pytest.approx([0.5, 0.625])  # 1.25 times the 0.4 x 0.5 m body
    # The contact search's margin covers the longest edge of any of them.
    bound = largest_garment_edge(garment, cfg.garment, (0.8, 1.25), (1.0, 1.5))
    longest = sized.longest_edges(garment.edges)
    assert (longest <= bound).all()
    # The bound is the longest edge times the largest stretch (1.25 sqrt(1.5) along x).
    assert bound == pytest.approx(garment.max_edge_length * 1.25 * 1.5**0.5, rel=2e-4)


def test_a_size_range_that_shrinks_edges_under_the_self_contact_distance_is_refused():
    """Self-contact leaves out the pairs within the config garment's longest edge
    along the cloth; a shirt shrunk until that edge is under twice the contact
    distance is refused, one just above it is not."""
    from hangnet.config.trials import RandomiseConfig
    from hangnet.sim.garment import check_self_contact_sizes

    cfg = hangnet.preset("tshirt")
    garment = build_garment(cfg.garment, cfg.material)
    limit = 2 * cfg.material.self_collision_m / garment.max_edge_length
    above = RandomiseConfig(garment_size_scale=(1.01 * limit, 1.0))
    check_self_contact_sizes(garment, cfg.material, above)
    below = RandomiseConfig(garment_size_scale=(0.99 * limit, 1.0))
    with pytest.raises(HangnetError, match="longest edge comes under twice"):
        check_self_contact_sizes(garment, cfg.material, below)
    # Through the aspect: the narrow side is the size times 1 / sqrt(aspect max).
    narrow = RandomiseConfig(garment_size_scale=(1.01 * limit, 1.0), garment_aspect_scale=(1, 2))
    with pytest.raises(HangnetError, match="longest edge comes under twice"):
        check_self_contact_sizes(garment, cfg.material, narrow)


def test_tshirts_of_their_own_sizes_hang_at_their_own_lengths():
    """Each trial's T-shirt keeps its own edge lengths, not the config's, and its
    result does not depend on the other sizes in its batch of lanes."""
    scales = {"garment_size_scale": (0.75, 1.25), "garment_aspect_scale": (0.8, 1.25)}
    cfg = sewn_config()
    cfg = cfg.model_copy(update={"randomise": cfg.randomise.model_copy(update=scales)})
    seeds = sample_seeds(3, np.arange(3))
    sim = hangnet.Simulator(cfg)
    batch = sim.run(seeds)
    assert (batch.status == 1).all() and np.isfinite(batch.com).all()
    sizes = sim.draw_physics(seeds, len(seeds))[1]
    np.testing.assert_array_equal(batch.garment_size_m, sizes.astype(np.float32))
    edges = sim.garment.edges.numpy()
    own = sim.sized(sizes)
    config_rest = np.linalg.norm(np.diff(sim.garment.rest_positions.numpy()[edges], axis=1), axis=2)
    for b in range(len(seeds)):
        x = np.asarray(batch.released)[b]
        length = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
        rest = np.linalg.norm(np.diff(own.verts[b][edges], axis=1), axis=2)[:, 0]
        assert np.median(length / rest) == pytest.approx(1.0, abs=0.02)
        area_ratio = np.prod(sizes[b]) / (cfg.garment.width_m * cfg.garment.height_m)
        if abs(area_ratio - 1) > 0.15:  # a shirt resized enough to tell apart
            assert abs(np.median(length / config_rest[:, 0]) - 1.0) > 0.05
    alone = hangnet.Simulator(cfg).run(seeds[1:2])
    np.testing.assert_array_equal(np.asarray(alone.released)[0], np.asarray(batch.released)[1])
