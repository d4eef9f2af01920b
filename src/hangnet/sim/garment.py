"""Garments as triangle meshes plus the distance constraints that hold them together.

A garment is built once, on the CPU, then moved to the simulation device.
Every internal force is a distance constraint (stretch, shear or bending) with
its own compliance, so the solver has a single constraint type to handle.
Constraints are split into colours: no two constraints of one colour share a
vertex, so a colour can be projected in one vectorised Gauss-Seidel pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from hangnet.config import GarmentConfig, MaterialConfig, RandomiseConfig
from hangnet.errors import HangnetError
from hangnet.sim.sewing import garment_outline, sew

CONSTRAINT_KINDS = ("stretch", "shear", "bend")


@dataclass(frozen=True)
class ConstraintColor:
    i: torch.Tensor  # [K] long, first vertex
    j: torch.Tensor  # [K] long, second vertex
    rest: torch.Tensor  # [K] rest length, m
    compliance: torch.Tensor  # [K] XPBD alpha, m/N
    kind: torch.Tensor  # [K] long: the index in CONSTRAINT_KINDS (stretch, shear or bend)


@dataclass(frozen=True)
class Garment:
    rest_positions: torch.Tensor  # [V, 3] flat pose, centred on the origin
    triangles: torch.Tensor  # [F, 3] long
    edges: torch.Tensor  # [E, 2] long, the edges that collide with capsules
    mass: torch.Tensor  # [V] kg, area-weighted lumped masses
    colors: tuple[ConstraintColor, ...]
    geodesic: torch.Tensor  # [V, V] shortest rest-state path lengths, m
    name: str = "garment"
    # Vertex permutations [G, V] and the matching XY isometries [G, 2, 2] under
    # which the garment (mesh, masses, constraints) is unchanged; identity first.
    symmetries: tuple[torch.Tensor, torch.Tensor] | None = None

    @property
    def n_vertices(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def max_edge_length(self) -> float:
        e = self.rest_positions[self.edges]
        return float((e[:, 0] - e[:, 1]).norm(dim=-1).max())

    def to(self, device: torch.device | str) -> Garment:
        def move(t):
            return t.to(device)

        colors = tuple(
            ConstraintColor(move(c.i), move(c.j), move(c.rest), move(c.compliance), move(c.kind))
            for c in self.colors
        )
        return replace(
            self,
            rest_positions=move(self.rest_positions),
            triangles=move(self.triangles),
            edges=move(self.edges),
            mass=move(self.mass),
            colors=colors,
            geodesic=move(self.geodesic),
            symmetries=None if self.symmetries is None else tuple(map(move, self.symmetries)),
        )


def build_garment(cfg: GarmentConfig, material: MaterialConfig) -> Garment:
    """The garment the config describes, as a mesh with coloured constraints."""
    symmetries = None
    if cfg.kind == "towel":
        verts, tris, pairs = _towel(cfg.width_m, cfg.height_m, *cfg.resolution)
        symmetries = _grid_symmetries(verts, *cfg.resolution, cfg.width_m == cfg.height_m)
        # The grid edges bound every quad: a bar through a quad must cross two
        # of them, so the quads' diagonals need not collide.
        edges = pairs["stretch"]
        name = f"towel {cfg.width_m}x{cfg.height_m} m, {cfg.resolution[0]}x{cfg.resolution[1]}"
    elif cfg.kind == "mesh":
        verts, tris = _load_mesh(Path(cfg.mesh_path), cfg.mesh_scale)
        pairs = _mesh_pairs(tris)
        edges = _unique_edges(tris)
        name = f"mesh {Path(cfg.mesh_path).name}"
    else:
        verts, tris = _sewn_mesh(cfg, material)
        pairs = _mesh_pairs(tris)
        edges = _unique_edges(tris)
        name = f"{cfg.kind} {cfg.width_m}x{cfg.height_m} m, {len(verts)} vertices"
    compliance = {
        "stretch": material.stretch_compliance,
        "shear": material.shear_compliance,
        "bend": material.bend_compliance,
    }
    ij = np.concatenate([p for p in pairs.values()])
    alpha = np.concatenate([np.full(len(p), compliance[k]) for k, p in pairs.items()])
    kind = np.concatenate([np.full(len(p), CONSTRAINT_KINDS.index(k)) for k, p in pairs.items()])
    rest = np.linalg.norm(verts[ij[:, 0]] - verts[ij[:, 1]], axis=1)
    if cfg.kind == "towel":
        mass = _grid_mass(*cfg.resolution, cfg.mass_kg)
    else:
        mass = _lumped_mass(verts, tris, cfg.mass_kg)
    return Garment(
        rest_positions=torch.tensor(verts, dtype=torch.float32),
        triangles=torch.tensor(tris, dtype=torch.long),
        edges=torch.tensor(edges, dtype=torch.long),
        mass=torch.tensor(mass, dtype=torch.float32),
        colors=_color(ij, rest, alpha, kind),
        geodesic=torch.tensor(_geodesic(verts, _unique_edges(tris)), dtype=torch.float32),
        name=name,
        symmetries=symmetries,
    )


def garment_compliances(garment: Garment, material: MaterialConfig, scales) -> torch.Tensor:
    """Each trial's compliance per constraint [C, B] (float32, m/N, the constraints
    colour by colour): the material's, the stretch and shear ones times
    scales[:, 0], the bending ones times scales[:, 1] (scales [B, >= 2]).

    The products are those of a garment built with that trial's material, so
    its constraints' compliances are the same float32 values."""
    base = np.array(
        [material.stretch_compliance, material.shear_compliance, material.bend_compliance]
    )
    kind = torch.cat([c.kind for c in garment.colors]).cpu().numpy()
    scales = np.asarray(scales, np.float64)
    factor = np.where(kind[:, None] == CONSTRAINT_KINDS.index("bend"), scales[:, 1], scales[:, 0])
    return torch.tensor(base[kind][:, None] * factor, dtype=torch.float32)


def garment_sizes(cfg: GarmentConfig, scales) -> np.ndarray:
    """Each trial's garment width and height [B, 2], m, for its factors [B, 2] on the
    size (both sides) and the aspect (width over height): a towel's sides, or
    a sewn garment's body (`width_m`, `height_m`)."""
    scales = np.asarray(scales, np.float64)
    root = np.sqrt(scales[:, 1])
    return np.stack([cfg.width_m * scales[:, 0] * root, cfg.height_m * scales[:, 0] / root], 1)


def garment_mass_kg(cfg: GarmentConfig, width: float, height: float) -> float:
    """The mass of the config's garment resized to width x height: the same cloth,
    so the mass follows the area."""
    return cfg.mass_kg * (width * height) / (cfg.width_m * cfg.height_m)


def stretch_range(size_scale, aspect_scale) -> tuple[float, float]:
    """The least and the most any side of a garment is stretched by the factor ranges
    (`garment_sizes`: the width by size * sqrt(aspect), the height by size / sqrt(aspect))."""
    wide, tall = math.sqrt(aspect_scale[1]), math.sqrt(aspect_scale[0])
    least = size_scale[0] * min(tall, 1 / wide)
    return least, size_scale[1] * max(wide, 1 / tall)


def largest_garment_edge(garment: Garment, cfg: GarmentConfig, size_scale, aspect_scale) -> float:
    """The longest edge, m, of any garment the factor ranges can draw."""
    if cfg.kind == "towel":  # the grid's spacing along each side, at its longest
        size, wide, tall = size_scale[1], math.sqrt(aspect_scale[1]), math.sqrt(aspect_scale[0])
        nx, ny = cfg.resolution
        return max(cfg.width_m * size * wide / (nx - 1), cfg.height_m * size / tall / (ny - 1))
    # A stretch by (sx, sy) makes no edge longer than max(sx, sy) times itself;
    # the margin covers float32 rounding of the stretched rest positions.
    return garment.max_edge_length * stretch_range(size_scale, aspect_scale)[1] * 1.0001


def check_self_contact_sizes(garment: Garment, material: MaterialConfig,
                             randomise: RandomiseConfig) -> None:  # fmt: skip
    """Refuse size ranges that shrink a self-colliding garment below its contacts' scale.

    Self-contact leaves out the vertex pairs within the longest edge of each
    other along the config's cloth (`kernels.SelfContact`), whatever a trial's
    size. Shrunk until that edge is under twice the contact distance, pairs
    beyond that neighbourhood would start inside each other's reach and push
    apart.
    """
    distance = material.self_collision_m
    least = stretch_range(randomise.garment_size_scale, randomise.garment_aspect_scale)[0]
    if distance <= 0 or least >= 1 or least * garment.max_edge_length >= 2 * distance:
        return
    lowest = 2 * distance / garment.max_edge_length
    raise HangnetError(
        f"randomise's garment scales shrink the cloth to {least:.3g} of its size, where its "
        f"longest edge comes under twice material.self_collision_m ({distance} m): keep "
        f"garment_size_scale's min times min(sqrt(aspect min), 1 / sqrt(aspect max)) at "
        f"least {lowest:.3g}, or lower self_collision_m"
    )


@dataclass(frozen=True)
class SizedGarments:
    """Each trial's garment, resized: the config's mesh and constraints with their
    lengths and masses rescaled (`sized_garments`)."""

    flat: torch.Tensor  # [B, V, 3] rest positions, float32
    rest: torch.Tensor  # [C, B] rest lengths in the garment's colour order, float32
    mass: torch.Tensor  # [V, B] vertex masses, float32
    verts: tuple[np.ndarray, ...]  # B of [V, 3] float64, the rest positions as built
    edges: np.ndarray  # [E, 2] the mesh's edges, for the geodesics

    def longest_edges(self, edges: torch.Tensor) -> torch.Tensor:
        """Each trial's longest of the colliding `edges` [E, 2], m [B]."""
        return (self.flat[:, edges[:, 0]] - self.flat[:, edges[:, 1]]).norm(dim=-1).amax(1)

    def tethers(self, vertex) -> torch.Tensor:
        """Each trial's geodesic distances [V, B] (float32) to its pin vertex `vertex` [B]:
        in float32, the column of its garment's `geodesic`."""
        columns = [_geodesic(verts, self.edges, v) for verts, v in zip(self.verts, vertex)]
        return torch.tensor(np.stack(columns, 1), dtype=torch.float32)


def sized_garments(
    garment: Garment, cfg: GarmentConfig, material: MaterialConfig, sizes: np.ndarray
) -> SizedGarments:
    """The config's garment at each trial's width and height `sizes` [B, 2], with the
    mass of that area (`garment_mass_kg`).

    A towel is rebuilt at its sides: bit for bit the garment that `build_garment`
    makes with them. A sewn garment keeps its triangulation, stretched along x
    and y (not across its layers, which stay the self-collision distance apart):
    rebuilding it would cut another mesh, with other vertices to pin. Its
    masses are the config's scaled to the new area: lumped again over the
    stretched triangles, the tilted ones along the seams would move them.
    """
    i = torch.cat([c.i for c in garment.colors]).cpu().numpy()
    j = torch.cat([c.j for c in garment.colors]).cpu().numpy()
    tris = garment.triangles.cpu().numpy()
    base = None if cfg.kind == "towel" else _sewn_mesh(cfg, material)[0]
    flat, rest, mass, all_verts = [], [], [], []
    for width, height in sizes:
        total = garment_mass_kg(cfg, width, height)
        if base is None:
            verts = _grid_vertices(width, height, *cfg.resolution)
            masses = _grid_mass(*cfg.resolution, total)
        else:
            verts = base * np.array([width / cfg.width_m, height / cfg.height_m, 1.0])
            masses = _lumped_mass(base, tris, total)
        all_verts.append(verts)
        flat.append(torch.tensor(verts, dtype=torch.float32))
        rest.append(torch.tensor(np.linalg.norm(verts[i] - verts[j], axis=1), dtype=torch.float32))
        mass.append(torch.tensor(masses, dtype=torch.float32))
    return SizedGarments(torch.stack(flat), torch.stack(rest, 1), torch.stack(mass, 1),
                         tuple(all_verts), _unique_edges(tris))  # fmt: skip


def _grid_mass(nx: int, ny: int, total: float) -> np.ndarray:
    """Each quad gives a quarter of its mass to each corner: a uniform towel.

    (Lumping by triangles would make vertices on the alternating diagonals
    twice as heavy as their neighbours.)
    """
    share = np.zeros((ny, nx))
    for dr in (0, 1):
        for dc in (0, 1):
            share[dr : ny - 1 + dr, dc : nx - 1 + dc] += 0.25
    return (share / share.sum() * total).ravel()


def _grid_symmetries(verts: np.ndarray, nx: int, ny: int, square: bool):
    """Grid maps (r, c) -> (r', c') that keep the towel, with their XY isometries.

    A rectangle keeps its two mirror lines; a square grid all eight symmetries
    of the square. Odd resolutions keep the alternating triangulation too.
    """
    if nx % 2 == 0 or ny % 2 == 0:
        return None
    r, c = np.divmod(np.arange(nx * ny), nx)
    maps = [(r, c), (r, nx - 1 - c), (ny - 1 - r, c), (ny - 1 - r, nx - 1 - c)]
    if square and nx == ny:
        n = nx - 1
        maps += [(c, r), (c, n - r), (n - c, r), (n - c, n - r)]
    perms, isos = [], []
    for rr, cc in maps:
        perm = rr * nx + cc
        # The linear map taking each vertex's XY to its image's XY.
        iso, *_ = np.linalg.lstsq(verts[:, :2], verts[perm, :2], rcond=None)
        perms.append(perm)
        isos.append(iso.T)
    return torch.tensor(np.array(perms)), torch.tensor(np.array(isos), dtype=torch.float32)


def _towel(width: float, height: float, nx: int, ny: int):
    """A flat rectangular grid in the XY plane with the paper's constraint set.

    Stretch: the grid edges. Shear: both diagonals of each quad. Bending: pairs
    two apart along rows and columns (Provot's bend springs). The triangulation
    alternates its diagonal so that the mesh has the square's symmetry.
    """
    verts = _grid_vertices(width, height, nx, ny)
    idx = np.arange(nx * ny).reshape(ny, nx)

    def pairs(a, b):
        return np.stack([a.ravel(), b.ravel()], axis=1)

    stretch = np.concatenate([pairs(idx[:, :-1], idx[:, 1:]), pairs(idx[:-1, :], idx[1:, :])])
    shear = np.concatenate([pairs(idx[:-1, :-1], idx[1:, 1:]), pairs(idx[:-1, 1:], idx[1:, :-1])])
    bend = np.concatenate([pairs(idx[:, :-2], idx[:, 2:]), pairs(idx[:-2, :], idx[2:, :])])
    tris = []
    for r in range(ny - 1):
        for c in range(nx - 1):
            a, b, d, e = idx[r, c], idx[r, c + 1], idx[r + 1, c], idx[r + 1, c + 1]
            if (r + c) % 2 == 0:
                tris += [(a, b, e), (a, e, d)]
            else:
                tris += [(a, b, d), (b, e, d)]
    return verts, np.array(tris), {"stretch": stretch, "shear": shear, "bend": bend}


def _grid_vertices(width: float, height: float, nx: int, ny: int) -> np.ndarray:
    """The towel grid's vertices [nx * ny, 3], row by row, centred in the XY plane."""
    xs = np.linspace(-width / 2, width / 2, nx)
    ys = np.linspace(-height / 2, height / 2, ny)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(nx * ny)], axis=1)


def _sewn_mesh(cfg: GarmentConfig, material: MaterialConfig):
    """A sewn garment's flat vertices [V, 3] (float64) and triangles [F, 3]."""
    outline = garment_outline(cfg.kind, cfg.width_m, cfg.height_m)
    # The layers start apart by the self-collision distance (the contact
    # thickness when it is off), so the flat garment touches nothing.
    gap = material.self_collision_m or material.thickness_m
    verts, tris, _ = sew(outline, cfg.edge_m, gap)
    return verts, tris


def _load_mesh(path: Path, scale: float):
    """A triangle mesh from OBJ/PLY, centred on the origin, in metres."""
    import trimesh

    if not path.is_file():
        raise HangnetError(f"garment mesh {path} does not exist")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types
        raise HangnetError(f"garment mesh {path} could not be read: {exc}") from None
    if len(mesh.faces) == 0:
        raise HangnetError(f"garment mesh {path} has no triangles")
    verts = np.asarray(mesh.vertices, dtype=np.float64) * scale
    verts -= verts.mean(axis=0)
    return verts, np.asarray(mesh.faces, dtype=np.int64)


def _mesh_pairs(tris: np.ndarray):
    """Stretch on every mesh edge; bending across every interior edge.

    On a triangle mesh the edges already resist shear, so there is no separate
    shear set. Bending joins the two vertices opposite a shared edge.
    """
    edges = _unique_edges(tris)
    opposite: dict[tuple[int, int], list[int]] = {}
    for tri in tris:
        for k in range(3):
            a, b, c = tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]
            opposite.setdefault((min(a, b), max(a, b)), []).append(int(c))
    bend = np.array([o[:2] for o in opposite.values() if len(o) >= 2], dtype=np.int64)
    return {"stretch": edges, "shear": np.zeros((0, 2), np.int64), "bend": bend.reshape(-1, 2)}


def _unique_edges(tris: np.ndarray) -> np.ndarray:
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _lumped_mass(verts: np.ndarray, tris: np.ndarray, total: float) -> np.ndarray:
    """Each triangle gives a third of its area to each corner; scaled to `total` kg."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    mass = np.zeros(len(verts))
    for k in range(3):
        np.add.at(mass, tris[:, k], area / 3)
    if (mass <= 0).any():
        raise HangnetError("garment mesh has vertices that belong to no triangle")
    return mass * (total / mass.sum())


def _geodesic(verts: np.ndarray, edges: np.ndarray, source: int | None = None) -> np.ndarray:
    """Shortest path lengths along mesh edges, an upper bound on surface distance:
    [V, V], or [V] from one `source` vertex (a fraction of the cost).

    They bound how far a vertex can be from a held vertex (long-range
    attachments), so an upper bound keeps the bound safe. A path summed from
    the other end can differ in a float64's last bit; rounded to float32, the
    tethers are the same (tests/test_garment.py).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(verts)
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    graph = coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n))
    dist = dijkstra(graph, directed=False, indices=source)
    if np.isinf(dist).any():
        raise HangnetError("garment mesh is not connected: load one piece of cloth")
    return dist


def _color(ij: np.ndarray, rest: np.ndarray, alpha: np.ndarray, kind: np.ndarray):
    """Greedy colouring: each constraint takes the first colour free at both ends."""
    n_vertices = int(ij.max()) + 1
    used: list[set[int]] = [set() for _ in range(n_vertices)]
    color = np.empty(len(ij), dtype=np.int64)
    for k, (a, b) in enumerate(ij):
        taken = used[a] | used[b]
        c = next(c for c in range(len(taken) + 1) if c not in taken)
        color[k] = c
        used[a].add(c)
        used[b].add(c)
    out = []
    for c in range(color.max() + 1):
        m = color == c
        out.append(
            ConstraintColor(
                i=torch.tensor(ij[m, 0]),
                j=torch.tensor(ij[m, 1]),
                rest=torch.tensor(rest[m], dtype=torch.float32),
                compliance=torch.tensor(alpha[m], dtype=torch.float32),
                kind=torch.tensor(kind[m], dtype=torch.long),
            )
        )
    return tuple(out)
