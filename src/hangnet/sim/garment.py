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

from hangnet.config.scene import GarmentConfig, MaterialConfig
from hangnet.config.trials import RandomiseConfig
from hangnet.errors import HangnetError
from hangnet.sim.mesh import (
    geodesic,
    grid_mass,
    grid_symmetries,
    grid_vertices,
    load_mesh,
    lumped_mass,
    mesh_pairs,
    sewn_mesh,
    towel_mesh,
    unique_edges,
)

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
        verts, tris, pairs = towel_mesh(cfg.width_m, cfg.height_m, *cfg.resolution)
        symmetries = grid_symmetries(verts, *cfg.resolution, cfg.width_m == cfg.height_m)
        # The grid edges bound every quad: a bar through a quad must cross two
        # of them, so the quads' diagonals need not collide.
        edges = pairs["stretch"]
        name = f"towel {cfg.width_m}x{cfg.height_m} m, {cfg.resolution[0]}x{cfg.resolution[1]}"
    elif cfg.kind == "mesh":
        verts, tris = load_mesh(Path(cfg.mesh_path), cfg.mesh_scale)
        pairs = mesh_pairs(tris)
        edges = unique_edges(tris)
        name = f"mesh {Path(cfg.mesh_path).name}"
    else:
        verts, tris = sewn_mesh(cfg, material)
        pairs = mesh_pairs(tris)
        edges = unique_edges(tris)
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
        mass = grid_mass(*cfg.resolution, cfg.mass_kg)
    else:
        mass = lumped_mass(verts, tris, cfg.mass_kg)
    return Garment(
        rest_positions=torch.tensor(verts, dtype=torch.float32),
        triangles=torch.tensor(tris, dtype=torch.long),
        edges=torch.tensor(edges, dtype=torch.long),
        mass=torch.tensor(mass, dtype=torch.float32),
        colors=_color(ij, rest, alpha, kind),
        geodesic=torch.tensor(geodesic(verts, unique_edges(tris)), dtype=torch.float32),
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
    other along the config's cloth (`fused.SelfContact`), whatever a trial's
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
        columns = [geodesic(verts, self.edges, v) for verts, v in zip(self.verts, vertex)]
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
    base = None if cfg.kind == "towel" else sewn_mesh(cfg, material)[0]
    flat, rest, mass, all_verts = [], [], [], []
    for width, height in sizes:
        total = garment_mass_kg(cfg, width, height)
        if base is None:
            verts = grid_vertices(width, height, *cfg.resolution)
            masses = grid_mass(*cfg.resolution, total)
        else:
            verts = base * np.array([width / cfg.width_m, height / cfg.height_m, 1.0])
            masses = lumped_mass(base, tris, total)
        all_verts.append(verts)
        flat.append(torch.tensor(verts, dtype=torch.float32))
        rest.append(torch.tensor(np.linalg.norm(verts[i] - verts[j], axis=1), dtype=torch.float32))
        mass.append(torch.tensor(masses, dtype=torch.float32))
    return SizedGarments(torch.stack(flat), torch.stack(rest, 1), torch.stack(mass, 1),
                         tuple(all_verts), unique_edges(tris))  # fmt: skip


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
