"""Per-sample values at the hit: the high-poly normal, in object space or in the low mesh's tangent frame.

Tangent space follows what glTF and Blender decode with: interpolate the corner tangent and normal without
renormalising, B = sign · cross(N, T) per sample (or the interpolated per-vertex bitangent), and solve with the
exact inverse of [T B N], then normalise.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .raycast import _interpolate
from .tangents import _bitangent_one, _encode_one

SPACES = {"object": 0, "tangent": 1}


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _shade_normals(hit_tri, hit_bary, frag_tri, frag_bary, high_nrm, low_nrm, low_tan, low_sign, space,
                   per_vertex_bitangent, green_down, values):
    for f in prange(hit_tri.shape[0]):
        h = hit_tri[f]
        if h < 0:
            for c in range(4):
                values[f, c] = 0.0
            continue
        c1 = np.float64(hit_bary[f, 0])
        c2 = np.float64(hit_bary[f, 1])
        vx, vy, vz = _interpolate(high_nrm[h], 1.0 - c1 - c2, c1, c2)
        length = math.sqrt(vx * vx + vy * vy + vz * vz)
        if not (length > 0.0):
            for c in range(4):
                values[f, c] = 0.0
            continue
        if space == 0:
            vx /= length
            vy /= length
            vz /= length
        else:  # _encode_one normalises its result whatever the length of v: 8% off, Spot bit for bit the same
            t = frag_tri[f]
            b1 = np.float64(frag_bary[f, 0])
            b2 = np.float64(frag_bary[f, 1])
            b0 = 1.0 - b1 - b2
            tx, ty, tz = _interpolate(low_tan[t], b0, b1, b2)
            nx, ny, nz = _interpolate(low_nrm[t], b0, b1, b2)
            if per_vertex_bitangent:
                bx = 0.0
                by = 0.0
                bz = 0.0
                for k, w in ((0, b0), (1, b1), (2, b2)):
                    ct = low_tan[t, k]
                    cn = low_nrm[t, k]
                    cx, cy, cz = _bitangent_one(low_sign[t, k], ct[0], ct[1], ct[2], cn[0], cn[1], cn[2])
                    bx += w * cx
                    by += w * cy
                    bz += w * cz
            else:
                bx, by, bz = _bitangent_one(low_sign[t, 0], tx, ty, tz, nx, ny, nz)
            vx, vy, vz = _encode_one(vx, vy, vz, tx, ty, tz, bx, by, bz, nx, ny, nz)
            if green_down:
                vy = -vy
        values[f, 0] = vx
        values[f, 1] = vy
        values[f, 2] = vz
        values[f, 3] = 1.0


def shade_normals(hit_tri, hit_bary, frags, high_normals, low_normals, low_tangents, low_signs, space: str,
                  per_vertex_bitangent: bool, green_up: bool, values: np.ndarray) -> None:
    """Write each sample's normal into values[:, 0:3] and its hit weight (1 or 0) into values[:, 3]."""
    _shade_normals(hit_tri, hit_bary, frags.triangle, frags.bary, high_normals, low_normals, low_tangents,
                   low_signs, SPACES[space], bool(per_vertex_bitangent), not green_up, values)
