"""The depth camera's z-buffer as a Numba kernel: `Camera.garment_depth` on the CPU.

torch's version spends most of its time in temporaries; this one runs the
torch z-buffer's arithmetic (`Camera._rasterise`) operation for operation.
It shares no code or constant with sim/kernels.py, so it has a file, and a
Numba cache entry, of its own: the cache checks only the file a kernel is
compiled from.
"""

from __future__ import annotations

import math

import numba
import numpy as np

F32 = np.float32
ZERO, ONE, HALF = F32(0.0), F32(1.0), F32(0.5)
INF = F32(np.inf)


@numba.njit(error_model="numpy", cache=True, nogil=True)  # no fastmath: torch's rounding
def rasterise(u, v, z, triangles, height, width):
    """Z-buffer depth [B, H * W] of triangles [F, 3] projected to pixels u, v [B, V]
    at depths z [B, V]; inf where no triangle covers a pixel centre.

    Camera._rasterise's arithmetic, operation for operation, in float32:
    barycentrics in screen space and 1/depth interpolated.
    """
    zbuf = np.full((u.shape[0], height * width), INF, F32)
    for b in range(u.shape[0]):
        for f in range(triangles.shape[0]):
            i0, i1, i2 = triangles[f, 0], triangles[f, 1], triangles[f, 2]
            z0, z1, z2 = z[b, i0], z[b, i1], z[b, i2]
            if not (z0 > F32(1e-3) and z1 > F32(1e-3) and z2 > F32(1e-3)):
                continue  # behind or at the camera
            u0, u1, u2, v0, v1, v2 = u[b, i0], u[b, i1], u[b, i2], v[b, i0], v[b, i1], v[b, i2]
            area = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
            if not abs(area) > F32(1e-12):
                continue
            lo_u = max(int(math.ceil(min(u0, u1, u2) - HALF)), 0)
            hi_u = min(int(math.floor(max(u0, u1, u2) - HALF)), width - 1)
            lo_v = max(int(math.ceil(min(v0, v1, v2) - HALF)), 0)
            hi_v = min(int(math.floor(max(v0, v1, v2) - HALF)), height - 1)
            for py in range(lo_v, hi_v + 1):
                pv = F32(py) + HALF
                for px in range(lo_u, hi_u + 1):
                    pu = F32(px) + HALF
                    b0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) / area
                    b1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) / area
                    b2 = ONE - b0 - b1
                    inv_z = b0 / z0 + b1 / z1 + b2 / z2
                    if b0 >= ZERO and b1 >= ZERO and b2 >= ZERO and inv_z > ZERO:
                        k = py * width + px
                        zbuf[b, k] = min(zbuf[b, k], ONE / inv_z)
    return zbuf
