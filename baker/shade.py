"""Per-sample values at the hit: the high-poly normal, in object space or in the low mesh's tangent frame.

Tangent space follows what glTF and Blender decode with: interpolate the corner tangent and normal without
renormalising, B = sign · cross(N, T) per sample (or the interpolated per-vertex bitangent), and solve with the
exact inverse of [T B N], then normalise.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .tangents import _bitangent_one, _encode_one32

SPACES = {"object": 0, "tangent": 1}


_BLOCK = 256  # samples per block: gathered without branches, then solved in loops that vectorise (measured 1.4x)


@njit(cache=True, nogil=True, inline="always")
def _blend(a, i, b0, b1, b2):
    """Barycentric blend of a[i]'s three corner rows (indexed in place: a view here measured slower)."""
    return (b0 * a[i, 0, 0] + b1 * a[i, 1, 0] + b2 * a[i, 2, 0],
            b0 * a[i, 0, 1] + b1 * a[i, 1, 1] + b2 * a[i, 2, 1],
            b0 * a[i, 0, 2] + b1 * a[i, 1, 2] + b2 * a[i, 2, 2])


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _shade_normals(hit_tri, hit_bary, frag_tri, frag_bary, high_nrm, low_nrm, low_tan, low_sign, space,
                   per_vertex_bitangent, green_down, values):
    n = hit_tri.shape[0]
    if high_nrm.shape[0] == 0:  # nothing can have been hit (the gathers below read triangle 0 for misses)
        values[:n] = 0.0
        return
    flip = -1.0 if green_down and space == 1 else 1.0
    one = np.float32(1.0)
    for k in prange((n + _BLOCK - 1) // _BLOCK):
        a = k * _BLOCK
        m = min(_BLOCK, n - a)
        # rows of hn: the high normal (0-2) and the weight (3): 0 for a miss or a high normal without length;
        # of g, the low frame: tangent (0-2), bitangent sign (3), normal (4-6). The frame and the solve are in
        # float32, twice the lanes (8.4 against 10.3 ns a sample); the high normal is blended in float64, as
        # object space stores it.
        hn = np.empty((4, _BLOCK))
        g = np.empty((7, _BLOCK), np.float32)
        for r in range(m):
            f = a + r
            h = max(hit_tri[f], 0)
            c1 = np.float64(hit_bary[f, 0])
            c2 = np.float64(hit_bary[f, 1])
            vx, vy, vz = _blend(high_nrm, h, 1.0 - c1 - c2, c1, c2)
            hn[0, r], hn[1, r], hn[2, r] = vx, vy, vz
            hn[3, r] = 1.0 if (hit_tri[f] >= 0) & (vx * vx + vy * vy + vz * vz > 0.0) else 0.0
            if space == 1:
                t = frag_tri[f]
                b1 = frag_bary[f, 0]
                b2 = frag_bary[f, 1]
                b0 = one - b1 - b2
                g[0, r], g[1, r], g[2, r] = _blend(low_tan, t, b0, b1, b2)
                g[4, r], g[5, r], g[6, r] = _blend(low_nrm, t, b0, b1, b2)
                g[3, r] = low_sign[t, 0]
        if space == 0:
            for r in range(m):
                l2 = hn[0, r] * hn[0, r] + hn[1, r] * hn[1, r] + hn[2, r] * hn[2, r]
                inv = 1.0 / math.sqrt(l2) if hn[3, r] > 0.0 else 0.0
                hn[0, r] *= inv
                hn[1, r] *= inv
                hn[2, r] *= inv
        elif per_vertex_bitangent:
            for r in range(m):
                t = frag_tri[a + r]
                b1 = frag_bary[a + r, 0]
                b2 = frag_bary[a + r, 1]
                bx = by = bz = np.float32(0.0)
                for j, w in ((0, one - b1 - b2), (1, b1), (2, b2)):
                    cx, cy, cz = _bitangent_one(low_sign[t, j], low_tan[t, j, 0], low_tan[t, j, 1], low_tan[t, j, 2],
                                                low_nrm[t, j, 0], low_nrm[t, j, 1], low_nrm[t, j, 2])
                    bx += w * cx
                    by += w * cy
                    bz += w * cz
                # _encode_one normalises its result whatever the length of v: 8% off, Spot bit for bit the same
                hn[0, r], hn[1, r], hn[2, r] = _encode_one32(hn[0, r], hn[1, r], hn[2, r], g[0, r], g[1, r], g[2, r],
                                                             bx, by, bz, g[4, r], g[5, r], g[6, r])
        else:
            for r in range(m):
                tx, ty, tz, nx, ny, nz = g[0, r], g[1, r], g[2, r], g[4, r], g[5, r], g[6, r]
                bx, by, bz = _bitangent_one(g[3, r], tx, ty, tz, nx, ny, nz)
                hn[0, r], hn[1, r], hn[2, r] = _encode_one32(hn[0, r], hn[1, r], hn[2, r], tx, ty, tz, bx, by, bz,
                                                             nx, ny, nz)
        for r in range(m):
            w = hn[3, r] > 0.0  # a select, not a product: a NaN normal of weight 0 must not reach the buffer
            values[a + r, 0] = hn[0, r] if w else 0.0
            values[a + r, 1] = hn[1, r] * flip if w else 0.0
            values[a + r, 2] = hn[2, r] if w else 0.0
            values[a + r, 3] = 1.0 if w else 0.0


def shade_normals(hit_tri, hit_bary, frags, high_normals, low_normals, low_tangents, low_signs, space: str,
                  per_vertex_bitangent: bool, green_up: bool, values: np.ndarray) -> None:
    """Write each sample's normal into values[:, 0:3] and its hit weight (1 or 0) into values[:, 3]."""
    _shade_normals(hit_tri, hit_bary, frags.triangle, frags.bary, high_normals, low_normals, low_tangents,
                   low_signs, SPACES[space], bool(per_vertex_bitangent), not green_up, values)
