"""Cloth-versus-scene contact: vertices against every primitive, edges against capsules.

Vertex-only collision lets a 1 cm bar slip between vertices 2.5 cm apart, so
every mesh edge also collides with every capsule (bars and posts): the closest
point of the edge to the capsule axis is pushed out and its slide is limited
by Coulomb friction, with the correction split over the edge's two vertices.

Most edges are far from the hanger most of the time. A broad phase (`find`)
lists the (edge, trial) and (vertex, trial) pairs that can reach a capsule
within the next few substeps; the narrow phase (`collide`) runs on those pairs
only. Planes and boxes are cheap and are tested densely.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from hangnet.config.scene import MaterialConfig
from hangnet.sim.compiling import compile_dynamic
from hangnet.sim.garment import Garment
from hangnet.sim.world import World, capsule_distance


class Near(NamedTuple):
    """Contact candidates, as flat indices into [V * B] (vertex-major, batch last)."""

    vertex: torch.Tensor  # [Kv] a vertex near a capsule
    vertex_capsule: torch.Tensor  # [Kv] which capsule
    edge_vertex: torch.Tensor  # [Ku] the distinct ends of the edges near a capsule
    edge_a: torch.Tensor  # [Ke] first end of an edge near a capsule, an index into edge_vertex
    edge_b: torch.Tensor  # [Ke] second end, an index into edge_vertex
    edge_capsule: torch.Tensor  # [Ke]


class Contacts:
    def __init__(self, garment: Garment, world: World, material: MaterialConfig):
        self.world = world
        self.thickness = material.thickness_m
        self.friction = material.friction
        self.edge_a, self.edge_b = garment.edges[:, 0], garment.edges[:, 1]
        self.max_edge = garment.max_edge_length
        dev = garment.mass.device
        caps = world.capsules
        self.cap_start = torch.tensor([c.start for c in caps], device=dev).reshape(-1, 3).T
        self.cap_end = torch.tensor([c.end for c in caps], device=dev).reshape(-1, 3).T
        self.cap_radius = torch.tensor([c.radius for c in caps], device=dev)
        self.gravity = sum(g * g for g in world.gravity) ** 0.5
        self.dense = len(world.planes) + len(world.boxes) > 0
        self.eager_kernels = self.kernels = (
            self._edges,
            self._capsule_vertices,
            self._planes_and_boxes,
        )

    def compile(self) -> None:
        """torch.compile the narrow-phase kernels, for any candidate count."""
        self.kernels = (
            compile_dynamic(self._edges, lambda *a: a[-1].edge_a.numel()),
            compile_dynamic(self._capsule_vertices, lambda *a: a[-1].vertex.numel()),
            compile_dynamic(self._planes_and_boxes, lambda x, *_: x.shape[-1]),
        )

    # --- broad phase -----------------------------------------------------------

    def find(self, x, v, w, horizon: float) -> Near:
        """Pairs that may touch a capsule within `horizon` seconds.

        A vertex moves at most (|v| + g t) t in time t, so anything farther
        than that plus the cloth thickness (and half an edge, for edges)
        cannot make contact before the next search.
        """
        b = x.shape[-1]
        speed = (v * v).sum(0).amax(0).sqrt()  # [B]
        reach = self.thickness + (speed + self.gravity * horizon) * horizon * 1.5 + 1e-4
        verts, vcaps, ea, eb, ecaps = [], [], [], [], []
        for c, cap in enumerate(self.world.capsules):
            sd, _ = capsule_distance(x, cap.start, cap.end, cap.radius)  # [V, B]
            vi, bi = torch.nonzero(sd < reach, as_tuple=True)
            verts.append(vi * b + bi)
            vcaps.append(torch.full_like(vi, c))
            edge_sd = torch.minimum(sd[self.edge_a], sd[self.edge_b])
            # An edge's closest point to the capsule is within half its length of an end.
            ei, bj = torch.nonzero(edge_sd < reach + 0.5 * self.max_edge, as_tuple=True)
            ea.append(self.edge_a[ei] * b + bj)
            eb.append(self.edge_b[ei] * b + bj)
            ecaps.append(torch.full_like(ei, c))
        if not verts:
            empty = torch.zeros(0, dtype=torch.long, device=x.device)
            return Near(empty, empty, empty, empty, empty, empty)
        ea, eb = torch.cat(ea), torch.cat(eb)
        # The narrow phase works on the candidate edges' vertices only, not on
        # every vertex of the batch: most are far from any capsule.
        edge_vertex, local = torch.unique(torch.cat([ea, eb]), return_inverse=True)
        return Near(
            torch.cat(verts),
            torch.cat(vcaps),
            edge_vertex,
            local[: len(ea)],
            local[len(ea) :],
            torch.cat(ecaps),
        )

    # --- narrow phase ----------------------------------------------------------

    def collide(self, x, x_prev, w, near: Near):
        """Resolve contacts of positions x [3, V, B]; x_prev is the substep's start."""
        shape = x.shape
        # A batch of one trial would be a new specialisation of the compiled kernels.
        edges, capsule_vertices, planes_and_boxes = (
            self.kernels if shape[-1] >= 2 else self.eager_kernels
        )
        free = (w > 0).to(x.dtype)  # a held vertex is kinematic
        x = x.reshape(3, -1)
        if near.edge_a.numel():
            x = edges(x, x_prev.reshape(3, -1), w.reshape(-1), near)
        if near.vertex.numel():
            x = capsule_vertices(x, x_prev.reshape(3, -1), free.reshape(-1), near)
        x = x.reshape(shape)
        return planes_and_boxes(x, x_prev, free)

    def _friction(self, tangential, depth):
        """Fraction of the slide to cancel: all within mu * depth (static), else mu * depth."""
        slide = (tangential * tangential).sum(0).sqrt()
        cancel = (self.friction * depth / slide.clamp_min(1e-12)).clamp_max(1.0)
        return torch.where(depth > 0, cancel, 0.0)

    def _respond(self, x, x_prev, normal, depth):
        """Push points out by `depth` along `normal` and apply friction to their slide."""
        x = x + depth * normal
        dx = x - x_prev
        tangential = dx - (dx * normal).sum(0) * normal
        return x - self._friction(tangential, depth) * tangential

    def _planes_and_boxes(self, x, x_prev, free):
        if not self.dense:
            return x
        sd, normal = self.world.signed_distance(x, capsules=False)
        depth = (self.thickness - sd).clamp_min(0.0) * free
        return self._respond(x, x_prev, normal, depth)

    def _capsule_vertices(self, xf, pf, free, near: Near):
        idx = near.vertex
        p = xf.index_select(1, idx)
        c = near.vertex_capsule
        sd, normal = _capsule_sd_normal(
            p,
            self.cap_start.index_select(1, c),
            self.cap_end.index_select(1, c),
            self.cap_radius[c],
        )
        depth = (self.thickness - sd).clamp_min(0.0) * free[idx]
        moved = self._respond(p, pf.index_select(1, idx), normal, depth) - p
        return xf.index_add(1, idx, moved)

    def _edges(self, xf, pf, wf, near: Near):
        """Push contacting edges out of the capsules, then apply friction at their vertices.

        The push moves the edge's closest point out along the contact normal.
        Friction acts on the vertices, where the mass is: each vertex's slide
        over the substep is limited by mu times its share of the push.
        """
        # Work on the candidate edges' vertices only; ia and ib index into them.
        verts, x_all = near.edge_vertex, xf
        xf, pf, wf = xf.index_select(1, verts), pf.index_select(1, verts), wf.index_select(0, verts)
        ia, ib, c = near.edge_a, near.edge_b, near.edge_capsule
        a, b = xf.index_select(1, ia), xf.index_select(1, ib)
        s, gap = _segment_segment(
            a, b - a, self.cap_start.index_select(1, c), self.cap_end.index_select(1, c)
        )
        dist = (gap * gap).sum(0).sqrt()
        depth = (self.cap_radius[c] + self.thickness - dist).clamp_min(0.0)
        normal = gap / dist.clamp_min(1e-9)
        wa, wb = wf[ia], wf[ib]
        # Smallest vertex motion that moves the contact point out by `depth`.
        lam = 1.0 / (wa * (1 - s) ** 2 + wb * s**2).clamp_min(1e-12)
        push = depth * normal
        hit = (depth > 0).to(xf.dtype)
        share_a, share_b = (hit * (1 - s))[None], (hit * s)[None]
        cap = (self.cap_start.index_select(1, c), self.cap_end.index_select(1, c))
        radial_a = _capsule_sd_normal(a, *cap, self.cap_radius[c])[1]
        radial_b = _capsule_sd_normal(b, *cap, self.cap_radius[c])[1]
        acc = torch.zeros(7, xf.shape[1], dtype=xf.dtype, device=xf.device)
        rows_a = [share_a * (wa * (1 - s) * lam) * push, share_a * radial_a, share_a]
        rows_b = [share_b * (wb * s * lam) * push, share_b * radial_b, share_b]
        acc = acc.index_add(1, ia, torch.cat(rows_a)).index_add(1, ib, torch.cat(rows_b))
        # A vertex on several contacting edges moves by their average, weighted by
        # its share of each contact.
        weight = acc[6].clamp_min(1e-12)
        moved = acc[:3] / weight
        xf = xf + moved
        # Friction resists each vertex's motion around the capsule's axis. (A
        # straight edge can roll round a thin bar with its contact point still:
        # friction at the contact point alone lets a strip slide off at a
        # tension ratio of 1.5, where the capstan law holds it to 4.8.)
        radial = acc[3:6] / (acc[3:6] * acc[3:6]).sum(0).sqrt().clamp_min(1e-12)
        dx = xf - pf
        tangential = dx - (dx * radial).sum(0) * radial
        xf = xf - self._friction(tangential, (moved * moved).sum(0).sqrt()) * tangential
        return x_all.index_copy(1, verts, xf)


def _capsule_sd_normal(p, start, end, radius):
    """sd [K] and outward normal [3, K] of points p [3, K], one capsule per point."""
    ab = end - start
    rel = p - start
    t = ((rel * ab).sum(0) / (ab * ab).sum(0).clamp_min(1e-12)).clamp(0.0, 1.0)
    d = rel - t * ab
    dist = (d * d).sum(0).sqrt()
    return dist - radius, d / dist.clamp_min(1e-9)


def _segment_segment(a, d1, p, q):
    """Closest points of segments a + s*d1 and p + t*(q-p), all [3, K] (Ericson, 5.1.9).

    Returns s [K] and the gap vector [3, K] from the second segment's point to the first's.
    """
    d2 = q - p
    r = a - p
    aa = (d1 * d1).sum(0).clamp_min(1e-12)
    ee = (d2 * d2).sum(0).clamp_min(1e-12)
    f = (r * d2).sum(0)
    c = (d1 * r).sum(0)
    bb = (d1 * d2).sum(0)
    denom = aa * ee - bb * bb
    s = torch.where(denom > 1e-12, (bb * f - c * ee) / denom.clamp_min(1e-12), 0.0).clamp(0, 1)
    t = (bb * s + f) / ee
    # Clamp t to the capsule axis and recompute s for that t.
    s = torch.where(
        t < 0, (-c / aa).clamp(0, 1), torch.where(t > 1, ((bb - c) / aa).clamp(0, 1), s)
    )
    t = t.clamp(0, 1)
    return s, a + s * d1 - (p + t * d2)
