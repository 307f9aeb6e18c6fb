"""numba kernels behind baker.mesh, kept apart so that importing baker.mesh stays free of numba."""
import math

import numpy as np
from numba import njit, prange


@njit(cache=True, nogil=True, parallel=True)
def smooth_normals_kernel(positions, triangles):
    """Angle-weighted vertex normals gathered per corner. The scatter runs on one thread; the rest in parallel."""
    t_count = triangles.shape[0]
    weighted = np.empty((t_count, 3, 3))
    for t in prange(t_count):
        a = positions[triangles[t, 0]]
        b = positions[triangles[t, 1]]
        c = positions[triangles[t, 2]]
        nx = (b[1] - a[1]) * (c[2] - a[2]) - (b[2] - a[2]) * (c[1] - a[1])
        ny = (b[2] - a[2]) * (c[0] - a[0]) - (b[0] - a[0]) * (c[2] - a[2])
        nz = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if length > 0.0:
            nx /= length
            ny /= length
            nz /= length
        else:
            nx = ny = nz = 0.0
        for k in range(3):
            p = positions[triangles[t, k]]
            q = positions[triangles[t, (k + 1) % 3]]
            r = positions[triangles[t, (k + 2) % 3]]
            ux, uy, uz = q[0] - p[0], q[1] - p[1], q[2] - p[2]
            vx, vy, vz = r[0] - p[0], r[1] - p[1], r[2] - p[2]
            denom = math.sqrt((ux * ux + uy * uy + uz * uz) * (vx * vx + vy * vy + vz * vz))
            cos = (ux * vx + uy * vy + uz * vz) / denom if denom > 0.0 else 1.0
            angle = math.acos(min(1.0, max(-1.0, cos)))
            weighted[t, k, 0] = nx * angle
            weighted[t, k, 1] = ny * angle
            weighted[t, k, 2] = nz * angle
    vertex = np.zeros((positions.shape[0], 3))
    for t in range(t_count):  # the scatter into shared vertices: one thread, no race
        for k in range(3):
            v = triangles[t, k]
            vertex[v, 0] += weighted[t, k, 0]
            vertex[v, 1] += weighted[t, k, 1]
            vertex[v, 2] += weighted[t, k, 2]
    out = np.empty((t_count, 3, 3), np.float32)
    for t in prange(t_count):
        for k in range(3):
            v = triangles[t, k]
            length = math.sqrt(vertex[v, 0] ** 2 + vertex[v, 1] ** 2 + vertex[v, 2] ** 2)
            for c in range(3):
                out[t, k, c] = vertex[v, c] / length if length > 0.0 else 0.0
    return out
