"""Garments from mesh files (`garment.kind: mesh`): masses, constraints, errors, and a trial.

Expected values are worked out by hand from meshes written here, not read
from the builder's output.
"""

import numpy as np
import pytest
import torch
from conftest import tiny_config

from hangnet.config import Config
from hangnet.config.scene import GarmentConfig, MaterialConfig, SceneConfig
from hangnet.errors import HangnetError
from hangnet.sim.garment import build_garment
from hangnet.sim.solver import ClothState, Solver
from hangnet.sim.world import World

MATERIAL = MaterialConfig()

# The unit square as two triangles sharing the diagonal 0-2.
SQUARE_VERTS = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
SQUARE_TRIS = [(0, 1, 2), (0, 2, 3)]


def write_obj(path, verts, tris):
    lines = [f"v {x} {y} {z}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tris]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_ply(path, verts, tris):
    header = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(verts)}",
        "property float x",
        "property float y",
        "property float z",
        f"element face {len(tris)}",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    body = [f"{x} {y} {z}" for x, y, z in verts] + [f"3 {a} {b} {c}" for a, b, c in tris]
    path.write_text("\n".join(header + body) + "\n")
    return path


def mesh_garment(path, scale=1.0, mass_kg=0.6):
    cfg = GarmentConfig(kind="mesh", mesh_path=str(path), mesh_scale=scale, mass_kg=mass_kg)
    return build_garment(cfg, MATERIAL)


def constraint_pairs(garment):
    """Every distance constraint as {(i, j): (rest length, compliance)}, i < j."""
    out = {}
    for c in garment.colors:
        for i, j, rest, alpha in zip(c.i.tolist(), c.j.tolist(), c.rest.tolist(), c.compliance):
            out[(min(i, j), max(i, j))] = (rest, float(alpha))
    return out


def vertex_order(garment, verts, scale=1.0):
    """The loaded index of each written vertex (a loader may reorder them)."""
    written = np.asarray(verts, float) * scale
    written -= written.mean(0)
    loaded = garment.rest_positions.numpy()
    dist = np.linalg.norm(written[:, None] - loaded[None], axis=-1)
    assert (dist.min(1) < 1e-6).all(), "the loaded vertices are not the written ones"
    return dist.argmin(1)


@pytest.mark.parametrize("writer", [write_obj, write_ply])
def test_a_two_triangle_square_gets_lumped_masses_edges_and_one_bending_pair(writer, tmp_path):
    """By hand: each triangle (area 1/2) gives 1/6 of area to each corner, so the
    diagonal's ends (in both) get 1/3 of the mass each, the other two 1/6. Five
    edges stretch, with rest lengths 1 (four sides) and sqrt 2 (the diagonal);
    the one interior edge, 0-2, bends: its opposite corners 1 and 3 are joined."""
    path = writer(tmp_path / f"square.{writer.__name__[-3:]}", SQUARE_VERTS, SQUARE_TRIS)
    garment = mesh_garment(path)
    k = vertex_order(garment, SQUARE_VERTS)
    np.testing.assert_allclose(
        garment.mass.numpy()[k], 0.6 * np.array([1 / 3, 1 / 6, 1 / 3, 1 / 6]), rtol=1e-6
    )
    np.testing.assert_allclose(garment.rest_positions.numpy().mean(0), 0, atol=1e-7)
    pairs = constraint_pairs(garment)

    def key(a, b):
        return tuple(sorted((int(k[a]), int(k[b]))))

    stretch = {key(0, 1): 1, key(1, 2): 1, key(2, 3): 1, key(0, 3): 1, key(0, 2): np.sqrt(2)}
    bend = {key(1, 3): np.sqrt(2)}
    assert set(pairs) == set(stretch) | set(bend)
    for pair, length in {**stretch, **bend}.items():
        rest, alpha = pairs[pair]
        assert rest == pytest.approx(length, rel=1e-6)
        want = MATERIAL.bend_compliance if pair in bend else MATERIAL.stretch_compliance
        assert alpha == pytest.approx(want)
    assert sorted(map(tuple, garment.edges.tolist())) == sorted(stretch)


def test_mesh_scale_scales_lengths_and_not_mass(tmp_path):
    path = write_obj(tmp_path / "square.obj", SQUARE_VERTS, SQUARE_TRIS)
    full, half = mesh_garment(path), mesh_garment(path, scale=0.5)
    np.testing.assert_allclose(half.rest_positions.numpy(), full.rest_positions.numpy() / 2)
    rest_full = sorted(r for r, _ in constraint_pairs(full).values())
    rest_half = sorted(r for r, _ in constraint_pairs(half).values())
    np.testing.assert_allclose(rest_half, np.array(rest_full) / 2, rtol=1e-6)
    assert half.mass.sum().item() == pytest.approx(0.6)


def test_no_two_constraints_of_a_colour_share_a_vertex(tmp_path):
    """The solver projects a colour in one vectorised pass, which is only
    Gauss-Seidel if its constraints are disjoint."""
    verts, tris = triangulated_grid(6, 0.3)
    garment = mesh_garment(write_obj(tmp_path / "grid.obj", verts, tris))
    for colour in garment.colors:
        ends = torch.cat([colour.i, colour.j])
        assert len(ends.unique()) == len(ends)


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "does not exist"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 0 0\nv 6 0 0\nv 5 1 0\nf 1 2 3\nf 4 5 6\n",
         "not connected"),
        ("this is not a mesh \x00\x01", "garment mesh"),
    ],
)  # fmt: skip
def test_a_bad_mesh_file_is_refused_in_one_line(content, message, tmp_path):
    path = tmp_path / "bad.obj"
    if content is not None:
        path.write_text(content)
    with pytest.raises(HangnetError, match=message) as err:
        mesh_garment(path)
    assert "\n" not in str(err.value)


def triangulated_grid(n, side):
    """An n x n vertex grid of side `side` metres, each quad split along one diagonal."""
    xs = np.linspace(-side / 2, side / 2, n)
    verts = [(x, y, 0.0) for y in xs for x in xs]
    tris = []
    for r in range(n - 1):
        for c in range(n - 1):
            a, b, d, e = r * n + c, r * n + c + 1, (r + 1) * n + c, (r + 1) * n + c + 1
            tris += [(a, b, e), (a, e, d)]
    return verts, tris


@pytest.mark.parametrize("backend", ["fused", "torch"])
def test_a_mesh_garment_falls_freely_and_drapes_over_the_bar(backend, tmp_path):
    """A triangulated 0.5 m square: dropped in empty space its centre of mass falls
    g t^2 / 2 in a second; dropped flat and centred over the paper's bar (z = 1 m),
    it folds over it and stays, its centre of mass between the floor-label
    threshold and the bar."""
    verts, tris = triangulated_grid(11, 0.5)
    garment = mesh_garment(write_obj(tmp_path / "towel.obj", verts, tris), mass_kg=0.15)
    paper = Config()
    for scene, height, seconds in [
        (SceneConfig(primitives=[]), 10.0, 1.0),
        (paper.scene, 1.1, 2.5),
    ]:
        solver = Solver(garment, World.from_config(scene), MATERIAL, 1 / 24, 24, backend=backend)
        start = garment.rest_positions[None] + torch.tensor([0.0, 0.0, height])
        state = ClothState.from_positions(start)
        for _ in range(int(seconds * 24)):
            solver.step_frame(state)
        z = state.com()[0, 2].item()
        if not scene.primitives:
            assert height - z == pytest.approx(9.81 / 2, rel=0.005)
        else:
            assert paper.protocol.floor_threshold_m < z < 1.0
            assert np.isfinite(state.positions().numpy()).all()


def test_a_mesh_garment_runs_whole_trials(tmp_path):
    """The paper's trial with a mesh garment: every trial settles and drops, and its
    label follows its final centre of mass (eq. 2)."""
    from hangnet.sim.sampling import sample_seeds
    from hangnet.sim.trial import Simulator

    verts, tris = triangulated_grid(7, 0.3)
    path = write_obj(tmp_path / "small.obj", verts, tris)
    cfg = tiny_config(garment=GarmentConfig(kind="mesh", mesh_path=str(path), mass_kg=0.05))
    # These garments take 2.0-3.3 s to get static, past the tiny preset's 3 s cap.
    cfg = cfg.model_copy(update={"protocol": cfg.protocol.model_copy(update={"settle_max_s": 5.0})})
    batch = Simulator(cfg).run(sample_seeds(5, np.arange(8)))
    assert (batch.status == 1).all()
    assert batch.depth_mm.shape[0] == 8 and (batch.depth_mm > 0).any()
    np.testing.assert_array_equal(batch.floor, batch.com[:, -1, 2] < 0.81)


def test_a_resized_towels_tethers_are_the_columns_of_its_all_pairs_geodesic():
    """Each trial's tethers come from one source vertex; they must be the float32
    values that the whole geodesic matrix of that towel gives (as for the config's)."""
    from hangnet.presets import preset
    from hangnet.sim.garment import garment_sizes, sized_garments
    from hangnet.sim.mesh import geodesic

    cfg = preset("paper-random")
    garment = build_garment(cfg.garment, cfg.material)
    factors = np.array([[0.63, 0.67], [1.0, 1.0], [1.46, 1.5], [0.8, 1.2]])
    towels = sized_garments(garment, cfg.garment, cfg.material, garment_sizes(cfg.garment, factors))
    everything = [torch.tensor(geodesic(v, towels.edges), dtype=torch.float32)
                  for v in towels.verts]  # fmt: skip
    for pin in range(garment.n_vertices):
        tethers = towels.tethers(np.full(len(factors), pin))
        for b, full in enumerate(everything):
            assert torch.equal(tethers[:, b], full[:, pin])
    config_sized = build_garment(cfg.garment, cfg.material)
    assert torch.equal(everything[1], config_sized.geodesic)
