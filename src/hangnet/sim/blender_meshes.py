"""The scene's primitives as closed meshes, for Blender's collision objects.

Blender collides cloth with meshes only, so blender_worker.py stands in for
each capsule, box and plane with one of these. Like the worker, it runs in
Blender's own Python and imports only numpy and the standard library.
"""

from __future__ import annotations

import math

import numpy as np


def capsule_mesh(start, end, radius, around=24, cap_rings=6):
    """Vertices and quads of a closed capsule (a cylinder with hemispherical ends)."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    axis = b - a
    length = np.linalg.norm(axis)
    w = axis / length if length > 0 else np.array([0.0, 0.0, 1.0])
    u = np.cross(w, [1.0, 0.0, 0.0] if abs(w[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    # Rings from the bottom pole to the top pole: (height along w, ring radius).
    rings = []
    for k in range(1, cap_rings + 1):
        phi = -math.pi / 2 + math.pi / 2 * k / cap_rings
        rings.append((radius * math.sin(phi), radius * math.cos(phi)))
    for k in range(cap_rings + 1):
        phi = math.pi / 2 * k / cap_rings
        rings.append((length + radius * math.sin(phi), radius * math.cos(phi)))
    theta = np.linspace(0, 2 * math.pi, around, endpoint=False)
    verts = [a - radius * w]
    for h, r in rings[:-1]:
        for t in theta:
            verts.append(a + h * w + r * (math.cos(t) * u + math.sin(t) * v))
    verts.append(a + (length + radius) * w)
    faces = []
    n_rings = len(rings) - 1
    for i in range(around):
        j = (i + 1) % around
        faces.append((0, 1 + j, 1 + i))
        for r in range(n_rings - 1):
            lo, hi = 1 + r * around, 1 + (r + 1) * around
            faces.append((lo + i, lo + j, hi + j, hi + i))
        last = 1 + (n_rings - 1) * around
        faces.append((last + i, last + j, len(verts) - 1))
    return [tuple(p) for p in verts], faces


def box_mesh(center, half, yaw_deg):
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    verts = corners * np.asarray(half) @ rot.T + np.asarray(center)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return [tuple(p) for p in verts], faces


def plane_mesh(point, normal, half=10.0):
    """A square of side 2 * half m standing in for the infinite plane."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    p = np.asarray(point, float)
    verts = [p + half * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return [tuple(q) for q in verts], [(0, 1, 2, 3)]


def primitive_mesh(prim: dict):
    if prim["kind"] == "capsule":
        return capsule_mesh(prim["start"], prim["end"], prim["radius"])
    if prim["kind"] == "box":
        return box_mesh(prim["center"], prim["half_extents"], prim.get("yaw_deg", 0.0))
    return plane_mesh(prim["point"], prim["normal"])
