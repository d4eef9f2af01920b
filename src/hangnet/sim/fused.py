"""The fused solver's host side: what sim/kernels.py's compiled frame loop is given.

`FusedSolver` packs one solver's constant arrays for the kernels, keeps their
scratch space, and advances a batch by a frame with one kernel call. The
records it hands them (`Scene`, `Held`, `Block`, `SelfContact`) are plain
NamedTuples, built here and only read there. None of this file is compiled,
so it lives apart from the jitted code: kernels.py's top says why the
kernels themselves share one file.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from hangnet.sim import raycast
from hangnet.sim.kernels import F32, HALF, LANES, ONE, PACK, ZERO, step_frame


class FusedSolver:
    """One solver's constant arrays, packed for the kernels, and its scratch space."""

    def __init__(self, garment, world, material, colors, dt: float, max_edge_length=None):
        def flat(k):
            return np.concatenate([c[k].reshape(-1).cpu().numpy() for c in colors])

        edges = garment.edges.cpu().numpy()
        self.constraints = (
            flat(0).astype(np.int64),
            flat(1).astype(np.int64),
            flat(2).astype(F32),
            flat(3).astype(F32),  # XPBD's alpha / dt^2
        )
        self.edges = (
            np.ascontiguousarray(edges[:, 0], dtype=np.int64),
            np.ascontiguousarray(edges[:, 1], dtype=np.int64),
            # Half the longest edge of any trial's garment: the edge search's
            # margin for a whole block (each lane's own is in `contact`).
            F32(HALF * (max_edge_length or garment.max_edge_length)),
        )
        self.scene = Scene.pack(world)
        # Every trial's friction and contact thickness, unless it has its own.
        self.friction = F32(material.friction)
        self.thickness = F32(material.thickness_m)
        self.mass = garment.mass.cpu().numpy().astype(F32)
        self.dt = F32(dt)
        self.block = Block.allocate(
            len(self.mass), len(edges), len(world.capsules), len(world.boxes),
            len(self.constraints[0]),
        )  # fmt: skip
        self.self_contact = SelfContact.build(garment, material.self_collision_m)

    def step_frame(
        self, state, w, pin, keep: float, substeps: int, refresh: int, damping: float,
        own=None,
    ) -> None:  # fmt: skip
        """Advance state (float32 CPU tensors [3, V, B]) by one frame, in place.

        `damping` is the fraction of deformation velocity removed at the frame's end.
        `own`, if given, holds each trial's own physics, float32 arrays keyed
        `rest` and `alpha` [C, B] (rest length and XPBD alpha / dt^2 per
        constraint, in the order of `constraints`), `mass` [V, B], and
        `friction`, `thickness` (against the scene) and `edge` (its garment's
        longest edge) [B].
        """
        constraints, mass = self.constraints, self.mass
        if own is not None:
            constraints = (*constraints[:2], _f32(own["rest"]), _f32(own["alpha"]))
            mass = _f32(own["mass"])
        n_vertices = len(self.mass)
        x, v = state.x.contiguous(), state.v.contiguous()
        if pin is None:
            held = Held.none(n_vertices)
        else:
            pin.target = pin.target.contiguous()
            held = Held(
                True,
                pin.vertex.numpy().astype(np.int64),
                pin.target.numpy(),  # updated in place
                np.ascontiguousarray(pin.velocity.numpy(), dtype=F32),
                np.ascontiguousarray(pin.max_distance.numpy(), dtype=F32),
                F32(keep),
            )
        w = np.ascontiguousarray(w.numpy(), dtype=F32)
        xs, vs = x.numpy(), v.numpy()
        # The friction, thickness and half the longest edge: every trial's, or
        # each trial's own [3, B].
        contact = (self.friction, self.thickness, self.edges[2])
        if own is not None:
            contact = np.stack([_f32(own["friction"]), _f32(own["thickness"]),
                                HALF * _f32(own["edge"])])  # fmt: skip
        # Self-contact candidates go in a list of fixed size. If a frame finds
        # more, it runs again from its start with a list twice as long: the
        # same candidates, so the same result.
        start = (xs.copy(), vs.copy(), held.target.copy()) if self.self_contact.on else None
        while True:
            self.self_contact.count[1] = 0
            step_frame(xs, vs, w, contact, mass, constraints, self.edges, self.scene,
                       held, substeps, self.dt, refresh, F32(damping), self.block,
                       self.self_contact)  # fmt: skip
            if not self.self_contact.count[1]:
                break
            xs[:], vs[:], held.target[:] = start
            self.self_contact = self.self_contact.grown()
        state.x, state.v = x, v


def _f32(array) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=F32)


class Scene(NamedTuple):
    """The world's primitives as the kernels read them."""

    gravity: np.ndarray  # [3]
    capsules: np.ndarray  # [C, 7]: start, end, radius
    planes: np.ndarray  # [P, 6]: point, unit normal
    boxes: np.ndarray  # [Q, 8]: centre, half extents, cos and sin of the yaw

    @staticmethod
    def pack(world) -> Scene:
        """The world as `raycast.scene_arrays` packs it, in float32; of a box's rotation,
        only the cosine and sine of its yaw (the first column)."""
        planes, capsules, boxes = raycast.scene_arrays(world)
        return Scene(
            np.array(world.gravity, F32),
            capsules.astype(F32),
            planes.astype(F32),
            boxes[:, [0, 1, 2, 3, 4, 5, 6, 9]].astype(F32),
        )


class Held(NamedTuple):
    """The pins of a batch; with `on` False the arrays are empty and unused."""

    on: bool
    vertex: np.ndarray  # [B] int64
    target: np.ndarray  # [3, B], moved along by the kernel
    velocity: np.ndarray  # [3, B]
    tether: np.ndarray  # [V, B] longest distance allowed from the pin
    keep: np.float32  # velocity kept per substep relative to the pin

    @staticmethod
    def none(n_vertices: int) -> Held:
        empty = np.zeros((3, 0), F32)
        return Held(False, np.zeros(0, np.int64), empty, empty, np.zeros((n_vertices, 0), F32), ONE)


class Block(NamedTuple):
    """Scratch space for one block of trials, reused from block to block."""

    x: np.ndarray  # [V, 4L] positions and inverse masses (0 for a held vertex)
    v: np.ndarray  # [V, 3L] velocities
    x_prev: np.ndarray  # [V, 3L] positions at the substep's start
    pin: np.ndarray  # [2, 3L] pin targets and velocities
    pin_vertex: np.ndarray  # [L]
    tether: np.ndarray  # [V, L]
    acc: np.ndarray  # [V, 7L] edge contacts' sums per vertex: push, radial, weight (0 when unused)
    scratch: np.ndarray  # [4L] short-lived per-lane values: margins, the nearest plane, spins
    spin: np.ndarray  # [2L] a held substep's sums for the spin about the pin
    reach: np.ndarray  # [L] how far a vertex may get before the next search
    travel: np.ndarray  # [2, L] the travel the search allowed for, and the most since it
    sd: np.ndarray  # [C, V, L] distances to each capsule at the last search
    gap: np.ndarray  # [C, V] least distance less reach over the lanes, at the last search
    near_vertices: np.ndarray  # [C * V * L, 2] (vertex, lane) near a capsule, capsule by capsule
    vertex_start: np.ndarray  # [C + 1] where each capsule's vertices start in near_vertices
    moves: np.ndarray  # [3, C * V * L] each near vertex's correction by its capsule
    edge_pairs: np.ndarray  # [E * C * L, 2] ends of an edge near a capsule, as _slot offsets
    capsule_start: np.ndarray  # [C + 1] where each capsule's pairs start in edge_pairs
    # [9 * PACK] a chunk of pairs' ends (x, y, z and w of a, then of b) and their
    # lane's thickness; or of vertices (x, y, z, w, start x, y, z, friction, thickness)
    pack: np.ndarray
    terms: np.ndarray  # [14 * PACK] their contact terms, 7 per end (see _add_terms)
    touched: np.ndarray  # [V] vertices on an edge in contact in some lane, this substep
    mark: np.ndarray  # [V] 1 where a vertex is in touched
    ground: np.ndarray  # [V] vertices near a plane or box in some lane
    counts: np.ndarray  # [4] lengths of near_vertices, edge_pairs, touched, ground
    bounds: np.ndarray  # [6, L] the block's bounding box per lane: low x, y, z, high x, y, z
    box_on: np.ndarray  # [Q] 1 where a box is near the block's bounding box at the last search
    ground_boxes: np.ndarray  # [V] per ground vertex, a bit per box it is near (`_box_bit`)
    lane_boxes: np.ndarray  # [L] int64: while searching, a vertex's boxes near it per lane
    box_lanes: np.ndarray  # [V, L] 1 where the vertex is near a box in that lane
    box_pairs: np.ndarray  # [V * L, 3] (vertex, lane, box bits) near a box
    box_count: np.ndarray  # [1] the length of box_pairs
    no_boxes: np.ndarray  # [L] zeros: box_lanes' row for a vertex near no box
    alpha: np.ndarray  # [C, L] each lane's own XPBD alpha / dt^2, where trials have their own
    friction: np.ndarray  # [L] each lane's friction coefficient against the scene
    thickness: np.ndarray  # [L] each lane's contact distance from the scene, m
    half_edge: np.ndarray  # [L] half each lane's longest edge: its edge search margin
    rest: np.ndarray  # [C, L] each lane's rest lengths, where trials have their own
    mass: np.ndarray  # [V, L] each lane's vertex masses, kg

    @staticmethod
    def allocate(
        n_vertices: int, n_edges: int, n_capsules: int, n_boxes: int, n_constraints: int
    ) -> Block:
        def rows(width):
            return np.zeros((n_vertices, width), F32)

        return Block(
            rows(4 * LANES), rows(3 * LANES), rows(3 * LANES),
            np.zeros((2, 3 * LANES), F32), np.zeros(LANES, np.int64), rows(LANES),
            rows(7 * LANES), np.zeros(4 * LANES, F32), np.zeros(2 * LANES, F32),
            np.zeros(LANES, F32), np.zeros((2, LANES), F32),
            np.zeros((max(n_capsules, 1), n_vertices, LANES), F32),
            np.zeros((max(n_capsules, 1), n_vertices), F32),
            np.zeros((max(n_capsules, 1) * n_vertices * LANES, 2), np.int64),
            np.zeros(n_capsules + 1, np.int64),
            np.zeros((3, max(n_capsules, 1) * n_vertices * LANES), F32),
            np.zeros((max(n_edges * n_capsules, 1) * LANES, 2), np.int64),
            np.zeros(n_capsules + 1, np.int64), np.zeros(9 * PACK, F32),
            np.zeros(14 * PACK, F32),
            np.zeros(n_vertices, np.int64), np.zeros(n_vertices, np.int64),
            np.zeros(n_vertices, np.int64), np.zeros(4, np.int64),
            np.zeros((6, LANES), F32), np.zeros(max(n_boxes, 1), np.int64),
            np.zeros(n_vertices, np.int64), np.zeros(LANES, np.int64), rows(LANES),
            np.zeros((n_vertices * LANES, 3), np.int64), np.zeros(1, np.int64),
            np.zeros(LANES, F32), np.zeros((n_constraints, LANES), F32), np.zeros(LANES, F32),
            np.zeros(LANES, F32), np.zeros(LANES, F32), np.zeros((n_constraints, LANES), F32),
            rows(LANES),
        )  # fmt: skip


class SelfContact(NamedTuple):
    """The garment's self-contact data and scratch space; with `on` False, all unused."""

    on: bool
    distance: np.float32  # the least distance kept between a vertex and a triangle, m
    triangles: np.ndarray  # [F, 3] int64
    skip: np.ndarray  # [V, V] uint8: 1 where two vertices are too close along the cloth
    cell: np.float32  # the hash's cell side, m
    first: np.ndarray  # [S + 1] int64: where each hash slot's vertices start in `entries`
    cursor: np.ndarray  # [S] int64 scratch, for filling `entries`
    entries: np.ndarray  # [V] int64: the lane's vertices, slot by slot
    slot: np.ndarray  # [V] int64: each vertex's slot, -1 for a NaN
    found: np.ndarray  # [V] int64: one triangle's candidate vertices
    pairs: np.ndarray  # [P, 3] int64: candidate (vertex, triangle, lane)
    count: np.ndarray  # [2] int64: the candidates found, and those that did not fit this frame
    travel: np.ndarray  # [2, L]: relative travel the last search allowed for, and the most since
    mean: np.ndarray  # [3L] scratch: a lane's mean velocity
    spread: np.ndarray  # [L] scratch: a lane's largest squared speed relative to it
    points: np.ndarray  # [V, 3] scratch: one lane's positions
    sorted_points: np.ndarray  # [V, 3] scratch: the same, in `entries` order
    moves: np.ndarray  # [V, 3L] scratch: a substep's moves so far

    def grown(self) -> SelfContact:
        """The same, with room for twice as many candidates."""
        return self._replace(pairs=np.zeros((2 * len(self.pairs), 3), np.int64))

    @staticmethod
    def build(garment, distance: float, pairs_per_vertex: int = 16) -> SelfContact:
        """For `garment`; `distance` 0 turns self-contact off."""
        n = garment.n_vertices
        if distance <= 0:
            i1, f1, none = np.zeros(1, np.int64), np.zeros(1, F32), np.zeros((0, 3), np.int64)
            return SelfContact(
                False, ZERO, none, np.zeros((0, 0), np.uint8), ONE, i1, i1, i1, i1, i1, none,
                np.zeros(2, np.int64), np.zeros((2, 1), F32), f1, f1, np.zeros((1, 3), F32),
                np.zeros((1, 3), F32), np.zeros((1, 3 * LANES), F32),
            )  # fmt: skip
        # Vertices this close along the cloth are its own neighbourhood (a fold's
        # bend, a seam's two sides), not another layer: they never collide.
        near = max(garment.max_edge_length, 2 * distance) * 1.001
        skip = (garment.geodesic.cpu().numpy() <= near).astype(np.uint8)
        slots = 2 * n + 1
        return SelfContact(
            True,
            F32(distance),
            np.ascontiguousarray(garment.triangles.cpu().numpy(), dtype=np.int64),
            skip,
            # A triangle and its reach then span two or three cells a side.
            F32(max(garment.max_edge_length, 2 * distance)),
            np.zeros(slots + 1, np.int64),
            np.zeros(slots, np.int64),
            np.zeros(n, np.int64),
            np.zeros(n, np.int64),
            np.zeros(n, np.int64),
            np.zeros((pairs_per_vertex * n * LANES, 3), np.int64),
            np.zeros(2, np.int64),
            np.zeros((2, LANES), F32),
            np.zeros(3 * LANES, F32),
            np.zeros(LANES, F32),
            np.zeros((n, 3), F32),
            np.zeros((n, 3), F32),
            np.zeros((n, 3 * LANES), F32),
        )
