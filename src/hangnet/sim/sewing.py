"""Sewn garments: a flat 2D outline, triangulated, cut twice and sewn front to back.

A T-shirt or a pair of shorts is two layers of cloth, a front and a back cut
from the same outline and joined along its seams. Here the outline is a
polygon whose sides are marked sewn or open (hem, neck, cuffs, waist, leg
openings). It is triangulated once (Shewchuk's Triangle, quality mesh with a
target edge length and no new points on the outline, so both layers share
its boundary points), the triangles are copied for the back layer, and the
back's points on sewn sides are merged into the front's: the mesh is closed
along every seam and open only at the openings.

The flat garment lies in the XY plane, the front layer `gap` above the back,
the seam points half-way between them. `gap` is the self-collision distance,
so the flat garment starts with its layers exactly apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hangnet.errors import HangnetError

SEWN, OPEN = 1, 0


@dataclass(frozen=True)
class Outline:
    """A closed polygon [P, 2], counter-clockwise; side k joins corner k to k + 1."""

    corners: np.ndarray  # [P, 2] metres
    sewn: np.ndarray  # [P] bool: side k is a seam (True) or an opening

    def boundary(self, edge_m: float):
        """Points along the outline at most `edge_m` apart, and each piece's seam flag.

        Returns points [Q, 2] and, per piece q (from point q to q + 1), whether it is sewn.
        """
        points, sewn = [], []
        n = len(self.corners)
        for k in range(n):
            a, b = self.corners[k], self.corners[(k + 1) % n]
            pieces = max(1, int(np.ceil(np.linalg.norm(b - a) / edge_m - 1e-9)))
            for s in range(pieces):
                points.append(a + (b - a) * (s / pieces))
                sewn.append(bool(self.sewn[k]))
        return np.array(points), np.array(sewn)


def tshirt_outline(width: float, length: float) -> Outline:
    """A short-sleeved T-shirt, front view: body `width` x `length`, hem at the bottom.

    Sleeves reach 0.36 `width` beyond each side and slope down a little; the
    neck is a notch 0.36 `width` wide and 0.12 `length` deep. Open: hem,
    cuffs, neck. Sewn: side seams, underarm seams, shoulders and sleeve tops.
    """
    w, h = width / 2, length / 2
    sleeve = 0.36 * width
    armpit = h - 0.32 * length  # where the side seam meets the sleeve
    cuff_low, cuff_high = armpit - 0.06 * length, h - 0.12 * length
    neck_w, neck_d = 0.18 * width, 0.12 * length
    return _mirrored(
        [
            ((0.0, -h), OPEN),  # the hem's right half
            ((w, -h), SEWN),  # side seam
            ((w, armpit), SEWN),  # underarm seam
            ((w + sleeve, cuff_low), OPEN),  # cuff
            ((w + sleeve, cuff_high), SEWN),  # sleeve top and shoulder
            ((neck_w, h), OPEN),  # the neck, in two sides
            ((neck_w * 0.5, h - neck_d * 0.85), OPEN),
            ((0.0, h - neck_d), None),
        ]
    )


def shorts_outline(width: float, length: float) -> Outline:
    """A pair of shorts, front view: waist `width` wide at the top, `length` long.

    Each leg flares 0.08 `width` outward; the crotch is 0.42 `length` above
    the leg openings, which are 0.06 `width` apart. Open: waist, leg
    openings. Sewn: outer side seams and the inseam.
    """
    w, h = width / 2, length / 2
    flare, crotch, gap = 0.08 * width, -h + 0.42 * length, 0.03 * width
    return _mirrored(
        [
            ((0.0, crotch), SEWN),  # inseam, down from the crotch
            ((gap, -h), OPEN),  # leg opening
            ((w + flare, -h), SEWN),  # outer seam
            ((w, h), OPEN),  # the waist's right half
            ((0.0, h), None),
        ]
    )


def _mirrored(right) -> Outline:
    """The whole outline from its right half.

    `right` runs counter-clockwise from a corner on the centre line (x = 0) at
    the bottom to one on it at the top, each corner with the flag of the side
    that leaves it (None for the last). The left half is its mirror image,
    walked from the top back down, each side keeping its twin's flag.
    """
    corners = [c for c, _ in right]
    flags = [f for _, f in right[:-1]]
    left = [(-x, y) for x, y in corners[-2:0:-1]]
    return Outline(
        np.array(corners + left, dtype=np.float64),
        np.array(flags + flags[::-1], dtype=bool),
    )


def sew(outline: Outline, edge_m: float, gap: float):
    """The sewn two-layer mesh of `outline`: vertices [V, 3], triangles [F, 3], seams.

    `seams` [S, 2] are the outline's sewn pieces as vertex pairs (each shared
    by a front and a back triangle); the open pieces appear twice, once per layer.
    """
    import triangle

    points, sewn = outline.boundary(edge_m)
    q = len(points)
    segments = np.stack([np.arange(q), (np.arange(q) + 1) % q], axis=1)
    area = np.sqrt(3) / 4 * edge_m**2
    # p: a polygon with its segments; q30: no angle under 30 degrees; a: the
    # largest triangle; Y: no new points on the outline, so the two layers'
    # boundaries match point for point.
    mesh = triangle.triangulate(dict(vertices=points, segments=segments), f"pq30a{area:.10f}Y")
    flat, tris = mesh["vertices"], mesh["triangles"].astype(np.int64)
    if not np.allclose(flat[:q], points):
        raise HangnetError("garment outline: the triangulation moved its boundary points")
    n = len(flat)
    # A boundary point is sewn if a sewn piece starts or ends at it.
    on_seam = np.zeros(n, bool)
    on_seam[:q] = sewn | np.roll(sewn, 1)
    # The back layer: the same triangles, wound the other way; its seam points
    # are the front's.
    back_index = np.arange(n) + n
    back_index[on_seam] = np.flatnonzero(on_seam)
    back_tris = back_index[tris[:, ::-1]]
    verts = np.zeros((2 * n, 3))
    verts[:n, :2] = flat
    verts[n:, :2] = flat
    verts[:n, 2] = np.where(on_seam, 0.0, gap / 2)
    verts[n:, 2] = -gap / 2
    keep = np.concatenate([np.ones(n, bool), ~on_seam])
    new_index = np.cumsum(keep) - 1
    all_tris = new_index[np.concatenate([tris, back_tris])]
    seams = segments[sewn]
    return verts[keep], all_tris, new_index[seams]


def garment_outline(kind: str, width: float, length: float) -> Outline:
    if kind == "tshirt":
        return tshirt_outline(width, length)
    if kind == "shorts":
        return shorts_outline(width, length)
    raise HangnetError(f"unknown sewn garment {kind!r}: use tshirt or shorts")
