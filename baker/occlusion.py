"""Maps from secondary rays cast at the hit: ambient occlusion, bent normals and thickness.

Rays. Each sample casts `ao_rays` cosine-weighted directions around the high mesh's interpolated (shading) normal
n_s at the hit: ray k takes u1 = (k + ξ_k) / n (stratified, so elevation falls with k) and the azimuth
2π·(vdc(k) + ψ) (the van der Corput sequence, a Hammersley set rotated by ψ), where ξ_k and ψ come from a hash of
(seed, the sample's identity, k): no RNG state is shared, so results are byte-identical on any thread count. A
sample's identity is its fragment: (texel, low triangle, the centroid barycentrics' bits), which does not depend
on how the pipeline splits the fragment list into bands and chunks. Directions that point below the hit
triangle's own plane (n_s and the face normal n_g differ on a faceted mesh) are mirrored in that plane, so no ray
starts into the surface it leaves: a convex shape gets exactly 1. Rays start a hair (1e-6 of the high mesh's
diagonal) off the surface along ±n_g.

AO and bent normals (one kernel). The occlusion rays of one sample share their origin, so they are traced
together through a BVH of the high mesh (`build_bvh`: Morton-ordered, split at the highest differing code bit)
with culls that cost one test per node for the whole fan: a box wholly below the tangent plane of n_s or n_g is
skipped, and so is a box whose greatest elevation seen from the origin (bounded by its height over the plane
divided by its distance) is below that of every ray still unoccluded; only the rays low enough to reach a box are
slab-tested against it. Triangles are tested against the fan from the shared origin by the signs of d·(b×c),
d·(c×a), d·(a×b) (a, b, c the corners relative to the origin): exact on shared edges, no division, the distance
t = a·(b×c) / Σ for the range test. Any hit occludes. AO = unoccluded fraction (1 = open); the bent normal is the
mean unoccluded direction (n_s where every ray is blocked), in the normal map's space and encoded like it.

Thickness. Rays around −n_s, from just inside the surface, through the voxel grid (`raycast.cast_first`, nearest
hit). The value is the mean over rays that hit of the far side's depth along the normal, t·(d·−n_s): the width of a
slab, the radius of a sphere. (The mean ray length t itself would be 2·w on a slab under cosine weighting.) Depth
is measured from the surface point, not from the origin pushed inside it. A sample with no hit (an open sheet)
has thickness 0. PNG: value / range, range = the high mesh's smallest bounding-box extent or ao_distance if
shorter (reported; fixed per bake, so all bands agree); EXR: the distance itself.

Ray length: `ao_distance`, or unlimited, which is the voxel grid's diagonal (nothing is farther).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from .raycast import cast_first, grid_tuple

LEAF_SIZE = 4
OFFSET = 1e-6  # the hair, as a fraction of the high mesh's diagonal; float32 barycentrics err by ~1e-7 of a triangle
BLOCK = 64  # samples per parallel task (scratch arrays are allocated per task)
STACK = 256
_SALT_AO = 0x9E3779B97F4A7C15
_SALT_THICKNESS = 0xD1B54A32D192ED03


# --------------------------------------------------------------------------------------------------------------
# Hashing: per-sample, per-ray random numbers without shared state
# --------------------------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _mix(z):
    """splitmix64's finaliser: a bijective avalanche of a uint64."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def _uniform(key, k):
    """A float in [0, 1) from (key, k)."""
    z = _mix(key + (np.uint64(k) + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15))
    return np.float64(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True, parallel=True)
def _sample_keys(texel, triangle, bary_bits, base, out):
    for f in prange(texel.shape[0]):
        z = _mix(base ^ np.uint64(texel[f]))
        z = _mix(z ^ ((np.uint64(triangle[f]) << np.uint64(32)) | np.uint64(bary_bits[f, 0])))
        out[f] = _mix(z ^ np.uint64(bary_bits[f, 1]))


def sample_keys(frags, seed: int, salt: int = _SALT_AO) -> np.ndarray:
    """One uint64 per fragment from (seed, salt, texel, low triangle, barycentric bits)."""
    if not (0 <= int(seed) < 2**63):
        raise ValueError("seed must be a non-negative integer below 2**63")
    base = _mix(np.uint64((int(seed) * 0x2545F4914F6CDD1D + salt) % 2**64))
    bary = np.ascontiguousarray(frags.bary, np.float32)
    out = np.empty(len(frags.texel), np.uint64)
    _sample_keys(np.ascontiguousarray(frags.texel, np.int64), np.ascontiguousarray(frags.triangle, np.int32),
                 bary.view(np.uint32), np.uint64(base), out)
    return out


def _van_der_corput(n: int) -> np.ndarray:
    k = np.arange(n, dtype=np.uint64)
    out = np.zeros(n)
    scale = 0.5
    while k.any():
        out += (k & np.uint64(1)).astype(np.float64) * scale
        k >>= np.uint64(1)
        scale *= 0.5
    return out


def azimuth_table(n: int) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of 2π·vdc(k) for the n rays of a fan."""
    angle = 2.0 * math.pi * _van_der_corput(n)
    return np.cos(angle), np.sin(angle)


@njit(cache=True, inline="always")
def _frame(nx, ny, nz):
    """An orthonormal (t, b) completing n (Duff et al. 2017, branch on the sign of nz)."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return 1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny


@njit(cache=True, inline="always")
def _fan_rotation(key, n):
    """cos and sin of the sample's azimuth rotation ψ."""
    psi = 2.0 * math.pi * _uniform(key, n)
    return math.cos(psi), math.sin(psi)


@njit(cache=True, inline="always")
def _ray(key, k, inv_n, ct, st, cp, sp, tx, ty, tz, bx, by, bz, sx, sy, sz, gx, gy, gz):
    """Ray k of a sample's fan: u1 = (k + ξ_k) / n, azimuth 2π·vdc(k) + ψ (ct, st: cos and sin of 2π·vdc(k);
    cp, sp: of ψ), the cosine-weighted direction (√u1 cos φ, √u1 sin φ, √(1 − u1)) in the frame (t, b, s),
    mirrored in the plane of g if it points below it. Scalars only (see _ambient_occlusion)."""
    u1 = (k + _uniform(key, k)) * inv_n
    r = math.sqrt(u1)
    v = 1.0 - u1
    z = math.sqrt(v if v > 0.0 else 0.0)
    lx = r * (ct * cp - st * sp)
    ly = r * (st * cp + ct * sp)
    x = lx * tx + ly * bx + z * sx
    y = lx * ty + ly * by + z * sy
    w = lx * tz + ly * bz + z * sz
    below = x * gx + y * gy + w * gz
    m = -2.0 * below if below < 0.0 else 0.0
    return x + m * gx, y + m * gy, w + m * gz


@njit(cache=True, nogil=True, error_model="numpy")
def _fan(key, n, cos_t, sin_t, sx, sy, sz, gx, gy, gz, dx, dy, dz):
    """The n directions of one sample's fan around s (see _ray), into dx, dy, dz."""
    tx, ty, tz, bx, by, bz = _frame(sx, sy, sz)
    cp, sp = _fan_rotation(key, n)
    inv_n = 1.0 / n
    for k in range(n):
        dx[k], dy[k], dz[k] = _ray(key, k, inv_n, cos_t[k], sin_t[k], cp, sp, tx, ty, tz, bx, by, bz, sx, sy, sz,
                                   gx, gy, gz)


# --------------------------------------------------------------------------------------------------------------
# The BVH
# --------------------------------------------------------------------------------------------------------------


@dataclass
class BVH:
    # (N, 10) float32: box lo xyz, hi xyz (rounded outward, never smaller than the float64 box), then a unit
    # N and h with every corner of the node's triangles in N·x <= h (N = 0, h = inf where the normals cancel)
    nodes: np.ndarray
    links: np.ndarray  # (N, 2) int32: internal (right child, 0), left child = index + 1; leaf (first, count > 0)
    parents: np.ndarray  # (N,) int32, -1 for the root
    triangles: np.ndarray  # (T, 9) float64 corners in leaf order
    order: np.ndarray  # (T,) int64 mesh triangle of each leaf-order triangle
    leaf_of: np.ndarray  # (T,) int32 the leaf holding each mesh triangle
    build_s: float = 0.0

    def stats(self) -> dict:
        leaves = self.links[:, 1] > 0
        return {"nodes": int(len(self.links)), "leaves": int(leaves.sum()), "triangles": int(len(self.order)),
                "leaf_size": LEAF_SIZE, "build_s": round(self.build_s, 6)}


@njit(cache=True, inline="always")
def _spread21(x):
    x &= np.uint64(0x1FFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


@njit(cache=True, nogil=True, parallel=True)
def _centroid_bounds(corners, blocks):
    """Per block of triangles: min and max of the finite centroids, and how many triangles are not finite."""
    t = corners.shape[0]
    step = (t + blocks - 1) // blocks
    out = np.empty((blocks, 7))
    for b in prange(blocks):
        for a in range(3):
            out[b, a] = math.inf
            out[b, 3 + a] = -math.inf
        bad = 0
        for i in range(b * step, min(t, (b + 1) * step)):
            ok = True
            for c in range(3):
                for a in range(3):
                    v = corners[i, c, a]
                    ok = ok and abs(v) < math.inf
            if not ok:
                bad += 1
                continue
            for a in range(3):
                m = (corners[i, 0, a] + corners[i, 1, a] + corners[i, 2, a]) / 3.0
                out[b, a] = min(out[b, a], m)
                out[b, 3 + a] = max(out[b, 3 + a], m)
        out[b, 6] = bad
    return out


@njit(cache=True, nogil=True, parallel=True)
def _morton(corners, lo, scale, out):
    top = 2097151.0
    for t in prange(corners.shape[0]):
        code = np.uint64(0)
        for a in range(3):
            c = (corners[t, 0, a] + corners[t, 1, a] + corners[t, 2, a]) / 3.0
            v = (c - lo[a]) * scale[a]
            v = min(max(v, 0.0), top) if v == v else 0.0
            code |= _spread21(np.uint64(v)) << np.uint64(2 - a)
        out[t] = code


@njit(cache=True, nogil=True)
def _split(codes, lo, hi):
    a = codes[lo]
    b = codes[hi - 1]
    if a == b:
        return (lo + hi) // 2
    x = a ^ b
    bit = 63
    while ((x >> np.uint64(bit)) & np.uint64(1)) == np.uint64(0):
        bit -= 1
    mask = np.uint64(1) << np.uint64(bit)
    left = lo
    right = hi - 1  # codes[right] has the bit, codes[lo] has not
    while left + 1 < right:
        mid = (left + right) // 2
        if (codes[mid] & mask) != np.uint64(0):
            right = mid
        else:
            left = mid
    return right


@njit(cache=True, nogil=True)
def _topology(codes, leaf_size):
    """Nodes in depth-first order (a node's left child follows it): links, and each node's range of triangles."""
    t = codes.shape[0]
    links = np.zeros((max(2 * t - 1, 1), 2), np.int32)
    ranges = np.zeros((max(2 * t - 1, 1), 2), np.int64)
    stack = np.empty((STACK, 3), np.int64)  # pending right ranges: lo, hi, parent
    sp = 0
    count = 1
    node = 0
    lo = 0
    hi = t
    while True:
        ranges[node, 0] = lo
        ranges[node, 1] = hi
        if hi - lo <= leaf_size:
            links[node, 0] = lo
            links[node, 1] = hi - lo
            if sp == 0:
                break
            sp -= 1
            lo = stack[sp, 0]
            hi = stack[sp, 1]
            node = count
            count += 1
            links[stack[sp, 2], 0] = node
        else:
            mid = _split(codes, lo, hi)
            if sp >= STACK:
                raise ValueError("BVH too deep")
            stack[sp, 0] = mid
            stack[sp, 1] = hi
            stack[sp, 2] = node
            sp += 1
            links[node, 1] = 0
            node = count  # the left child is the next node: node + 1
            count += 1
            hi = mid
    return links[:count], ranges[:count]


@njit(cache=True, nogil=True, parallel=True)
def _gather(corners, order, tris, good):
    """Triangles in leaf order as rows of 9, and which are finite."""
    for i in prange(order.shape[0]):
        t = order[i]
        ok = True
        for c in range(3):
            for a in range(3):
                v = corners[t, c, a]
                tris[i, 3 * c + a] = v
                ok = ok and abs(v) < math.inf
        good[i] = ok


@njit(cache=True, nogil=True)
def _bounds(links, tris, good):
    """Float64 boxes and summed area-weighted face normals of every node, bottom-up; the second output's
    fourth column is the summed areas (doubled)."""
    n = links.shape[0]
    boxes = np.empty((n, 6))
    sums = np.zeros((n, 4))
    for i in range(n - 1, -1, -1):
        if links[i, 1] > 0:
            for a in range(3):
                boxes[i, a] = math.inf
                boxes[i, 3 + a] = -math.inf
            for t in range(links[i, 0], links[i, 0] + links[i, 1]):
                if not good[t]:
                    continue
                for c in range(3):
                    for a in range(3):
                        v = tris[t, 3 * c + a]
                        boxes[i, a] = min(boxes[i, a], v)
                        boxes[i, 3 + a] = max(boxes[i, 3 + a], v)
                ax = tris[t, 3] - tris[t, 0]
                ay = tris[t, 4] - tris[t, 1]
                az = tris[t, 5] - tris[t, 2]
                bx = tris[t, 6] - tris[t, 0]
                by = tris[t, 7] - tris[t, 1]
                bz = tris[t, 8] - tris[t, 2]
                cx = ay * bz - az * by
                cy = az * bx - ax * bz
                cz = ax * by - ay * bx
                sums[i, 0] += cx
                sums[i, 1] += cy
                sums[i, 2] += cz
                sums[i, 3] += math.sqrt(cx * cx + cy * cy + cz * cz)
        else:
            left = i + 1
            right = links[i, 0]
            for a in range(3):
                boxes[i, a] = min(boxes[left, a], boxes[right, a])
                boxes[i, 3 + a] = max(boxes[left, 3 + a], boxes[right, 3 + a])
            for a in range(4):
                sums[i, a] = sums[left, a] + sums[right, a]
    return boxes, sums


@njit(cache=True, nogil=True, parallel=True)
def _planes(ranges, tris, good, sums, span, out):
    """Per node: a unit N (the mean face normal, rounded to float32) and h = the greatest N·x over the corners of
    its triangles, plus a margin: the node's triangles lie in N·x <= h. N = 0, h = inf where normals cancel."""
    for i in prange(ranges.shape[0]):
        sx = sums[i, 0]
        sy = sums[i, 1]
        sz = sums[i, 2]
        length = math.sqrt(sx * sx + sy * sy + sz * sz)
        if not (length > 1e-6 * sums[i, 3] and length > 0.0):
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            out[i, 3] = math.inf
            continue
        # The bound must hold for the N the traversal reads: the float32 one.
        nx = np.float64(np.float32(sx / length))
        ny = np.float64(np.float32(sy / length))
        nz = np.float64(np.float32(sz / length))
        h = -math.inf
        for t in range(ranges[i, 0], ranges[i, 1]):
            if good[t]:
                h = max(h, nx * tris[t, 0] + ny * tris[t, 1] + nz * tris[t, 2],
                        nx * tris[t, 3] + ny * tris[t, 4] + nz * tris[t, 5],
                        nx * tris[t, 6] + ny * tris[t, 7] + nz * tris[t, 8])
        out[i, 0] = nx
        out[i, 1] = ny
        out[i, 2] = nz
        out[i, 3] = h + 1e-7 * span


@njit(cache=True, nogil=True)
def _parents(links, order):
    parents = np.full(links.shape[0], -1, np.int32)
    leaf_of = np.empty(order.shape[0], np.int32)
    for i in range(links.shape[0]):
        if links[i, 1] == 0:
            parents[i + 1] = i
            parents[links[i, 0]] = i
        else:
            for t in range(links[i, 0], links[i, 0] + links[i, 1]):
                leaf_of[order[t]] = i
    return parents, leaf_of


def _outward(values: np.ndarray, up: bool) -> np.ndarray:
    """float64 to float32 rounded away from the inside: never below (up) or above (down) the float64 value."""
    out = values.astype(np.float32)
    if up:
        return np.where(out < values, np.nextafter(out, np.float32(np.inf)), out)
    return np.where(out > values, np.nextafter(out, np.float32(-np.inf)), out)


def build_bvh(corners: np.ndarray) -> BVH:
    """A binary BVH over (T, 3, 3) triangle corners: Morton order of the centroids, split at the highest bit in
    which a range's first and last codes differ (halves where they are equal), leaves of up to LEAF_SIZE.
    Non-finite triangles are kept but never hit and never widen a node."""
    t0 = time.perf_counter()
    corners = np.ascontiguousarray(corners, np.float64)
    if corners.ndim != 3 or corners.shape[1:] != (3, 3) or len(corners) == 0:
        raise ValueError("corners must be (T, 3, 3) with T >= 1")
    part = _centroid_bounds(corners, 64)
    lo = part[:, :3].min(axis=0)
    hi = part[:, 3:6].max(axis=0)
    if not np.isfinite(lo).all():
        lo = hi = np.zeros(3)
    extent = hi - lo
    scale = np.divide(2097151.0, extent, out=np.zeros(3), where=extent > 0)
    codes = np.empty(len(corners), np.uint64)
    _morton(corners, lo, scale, codes)
    order = np.argsort(codes, kind="stable")
    links, ranges = _topology(codes[order], LEAF_SIZE)
    tris = np.empty((len(corners), 9))
    good = np.empty(len(corners), np.bool_)
    _gather(corners, order, tris, good)
    boxes64, sums = _bounds(links, tris, good)
    boxes64 = np.nan_to_num(boxes64, nan=0.0, posinf=0.0, neginf=0.0)  # nodes of only non-finite triangles
    span = float(np.max(boxes64[0, 3:] - boxes64[0, :3]))
    margin = 1e-7 * span
    planes = np.empty((len(links), 4))
    _planes(ranges, tris, good, sums, span, planes)
    nodes = np.empty((len(links), 10), np.float32)
    nodes[:, :3] = _outward(boxes64[:, :3] - margin, up=False)
    nodes[:, 3:6] = _outward(boxes64[:, 3:] + margin, up=True)
    nodes[:, 6:9] = planes[:, :3]  # already float32 values
    nodes[:, 9] = _outward(planes[:, 3], up=True)
    parents, leaf_of = _parents(links, order)
    return BVH(nodes, np.ascontiguousarray(links), parents, tris, order.astype(np.int64), leaf_of,
               time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------------------------
# AO and bent normals: the fan traversal
# --------------------------------------------------------------------------------------------------------------


# Numba increments and decrements the reference count of every array handed to a function, inlined or not, and
# those atomic operations cost more than a node test: so the helpers below take scalars only, and the loops over
# the fan's arrays are written out in _ambient_occlusion itself.


@njit(cache=True, inline="always")
def _node_bound(lx, ly, lz, hx, hy, hz, cnx, cny, cnz, h, ox, oy, oz, sx, sy, sz, gx, gy, gz, tmax2, low):
    """What to do with a node, for the whole fan at once. Returns (mode, e, base) and the box relative to the
    origin: mode 0, no live ray can hit its triangles; 1, descend without a ray test; 2, test the rays no higher
    than e against its volume (all of them when e >= 1).

    Culls, cheapest first: the box beyond tmax; the box wholly below the tangent plane of s or g; e, a bound on
    the sine of the elevation over s of every point of the node seen from the origin, below `low`, the lowest
    live ray's. base = h − N·o: the node's triangles lie in N·(x − o) <= base.
    """
    rx0 = lx - ox
    ry0 = ly - oy
    rz0 = lz - oz
    rx1 = hx - ox
    ry1 = hy - oy
    rz1 = hz - oz
    base = h - (cnx * ox + cny * oy + cnz * oz)
    qx = rx0 if rx0 > 0.0 else (-rx1 if rx1 < 0.0 else 0.0)
    qy = ry0 if ry0 > 0.0 else (-ry1 if ry1 < 0.0 else 0.0)
    qz = rz0 if rz0 > 0.0 else (-rz1 if rz1 < 0.0 else 0.0)
    d2 = qx * qx + qy * qy + qz * qz  # squared distance from the origin to the box
    e = 2.0
    mode = 0
    if d2 <= tmax2:
        # The greatest height over the tangent plane of s: the box's support, or tighter (below) ...
        hs = (sx * rx1 if sx > 0.0 else sx * rx0) + (sy * ry1 if sy > 0.0 else sy * ry0) + \
            (sz * rz1 if sz > 0.0 else sz * rz0)
        inv_d = 1.0 / math.sqrt(d2) if d2 > 0.0 else math.inf
        e = hs * inv_d if hs > 0.0 else 0.0  # height over distance: the elevation's sine is below it
        hg = (gx * rx1 if gx > 0.0 else gx * rx0) + (gy * ry1 if gy > 0.0 else gy * ry0) + \
            (gz * rz1 if gz > 0.0 else gz * rz0)
        if hs >= 0.0 and hg >= 0.0 and e * (1.0 + 1e-9) + 1e-12 >= low:
            mode = 1
            if base < math.inf:
                # ... for x in the node, s·(x − o) = N·(x − o) + (s − N)·(x − o) <= base + |s − N|·|x − o|, with
                # |x − o| in [sqrt(d2), reach]; over |x − o|, the elevation's sine is below ds + base / |x − o|.
                reach = math.sqrt(max(rx0 * rx0, rx1 * rx1) + max(ry0 * ry0, ry1 * ry1) + max(rz0 * rz0, rz1 * rz1))
                ds = math.sqrt((sx - cnx) ** 2 + (sy - cny) ** 2 + (sz - cnz) ** 2)
                if not (base + ds * reach >= 0.0):
                    mode = 0
                elif base <= 0.0:
                    e = min(e, ds + base / reach if reach > 0.0 else ds)
                elif d2 > 0.0:
                    e = min(e, ds + base * inv_d)
            if mode == 1:
                if e < 1.0:
                    e = e * (1.0 + 1e-9) + 1e-12
                    mode = 2 if low <= e else 0
                elif d2 > 0.0 or base < 0.0:
                    mode = 2
    return mode, e, base, rx0, ry0, rz0, rx1, ry1, rz1


@njit(cache=True, inline="always")
def _triangle_cone(ax, ay, az, bx, by, bz, cx, cy, cz, sx, sy, sz, gx, gy, gz, tmax2, low):
    """The fan against one triangle (corners relative to the origin): exact culls by the corners' heights over
    the tangent planes and their elevation bound e. Returns (ok, e, vol, e0, e1, e2): the cone from the origin
    through the triangle, with inward edge normals e0 = b×c, e1 = c×a, e2 = a×b (signs flipped so that its volume
    vol = a·(b×c) > 0); a ray d hits it iff d·e0, d·e1, d·e2 >= 0, at t = vol / Σ d·e_i."""
    zero = 0.0
    hs = max(sx * ax + sy * ay + sz * az, sx * bx + sy * by + sz * bz, sx * cx + sy * cy + sz * cz)
    hg = max(gx * ax + gy * ay + gz * az, gx * bx + gy * by + gz * bz, gx * cx + gy * cy + gz * cz)
    e = 2.0
    ok = hs > 0.0 and hg > 0.0
    if ok:
        lo = min(ax, bx, cx)
        hi = max(ax, bx, cx)
        qx = lo if lo > 0.0 else (-hi if hi < 0.0 else 0.0)
        lo = min(ay, by, cy)
        hi = max(ay, by, cy)
        qy = lo if lo > 0.0 else (-hi if hi < 0.0 else 0.0)
        lo = min(az, bz, cz)
        hi = max(az, bz, cz)
        qz = lo if lo > 0.0 else (-hi if hi < 0.0 else 0.0)
        d2 = qx * qx + qy * qy + qz * qz
        if d2 > 0.0:
            e = hs / math.sqrt(d2) * (1.0 + 1e-9) + 1e-12
            ok = d2 <= tmax2 and low <= e
    e0x = by * cz - bz * cy
    e0y = bz * cx - bx * cz
    e0z = bx * cy - by * cx
    e1x = cy * az - cz * ay
    e1y = cz * ax - cx * az
    e1z = cx * ay - cy * ax
    e2x = ay * bz - az * by
    e2y = az * bx - ax * bz
    e2z = ax * by - ay * bx
    vol = ax * e0x + ay * e0y + az * e0z
    flip = -1.0 if vol < zero else 1.0
    vol *= flip
    # vol = 0: the origin lies in the triangle's plane (or the triangle is degenerate): no proper crossing.
    ok = ok and vol > 0.0 and vol < math.inf
    return (ok, e, vol, flip * e0x, flip * e0y, flip * e0z, flip * e1x, flip * e1y, flip * e1z,
            flip * e2x, flip * e2y, flip * e2z)


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _ambient_occlusion(nodes, links, parents, tris, leaves, points, shading, geometric, keys, n, tmax, offset, cos_t,
                       sin_t, want_bent, ao, bent):
    """The fan of each sample against the BVH (see the module's docstring).

    Per sample: the walk starts at the leaf holding the triangle the origin sits on and climbs to the root,
    traversing at each step the sibling subtree of the node it came from: every node is reached once, the
    ancestors (whose boxes hold the origin, and which no cull could skip) cost nothing, and the nearest geometry,
    the likeliest to occlude, comes first. nodes (N, 10) float32: box lo xyz, hi xyz, then N xyz and h, the
    plane N·x <= h below which the node's triangles lie.
    """
    count = points.shape[0]
    for blk in prange((count + BLOCK - 1) // BLOCK):
        _ao_block(blk, nodes, links, parents, tris, leaves, points, shading, geometric, keys, n, tmax, offset, cos_t,
                  sin_t, want_bent, ao, bent)


@njit(cache=True, nogil=True, error_model="numpy")
def _ao_block(blk, nodes, links, parents, tris, leaves, points, shading, geometric, keys, n, tmax, offset, cos_t,
              sin_t, want_bent, ao, bent):
    """_ambient_occlusion's samples [blk·BLOCK, (blk + 1)·BLOCK). A function of its own, called from a small
    parallel loop: numba's parfor passes then never see this long body (measured: they took most of the 28 s
    that the kernel took to compile, the suite's slowest compile)."""
    count = points.shape[0]
    tmax2 = tmax * tmax
    inv_n = 1.0 / n
    dx = np.empty(n)
    dy = np.empty(n)
    dz = np.empty(n)
    el = np.empty(n)  # elevation d·s, falling with k
    pm = np.empty(n)  # running minimum of el
    fdx = np.empty(n, np.float32)  # float32 copies for the box tests
    fdy = np.empty(n, np.float32)
    fdz = np.empty(n, np.float32)
    fix = np.empty(n, np.float32)
    fiy = np.empty(n, np.float32)
    fiz = np.empty(n, np.float32)
    fel = np.empty(n, np.float32)
    alive = np.empty(n, np.uint8)
    stack = np.empty(STACK, np.int64)
    tiny = np.float32(1e-30)
    zero32 = np.float32(0.0)
    for f in range(blk * BLOCK, min(count, (blk + 1) * BLOCK)):
        leaf = leaves[f]
        if leaf < 0:
            ao[f] = 1.0
            bent[f, 0] = 0.0
            bent[f, 1] = 0.0
            bent[f, 2] = 0.0
            continue
        gx = geometric[f, 0]
        gy = geometric[f, 1]
        gz = geometric[f, 2]
        sx = shading[f, 0]
        sy = shading[f, 1]
        sz = shading[f, 2]
        if not (sx * gx + sy * gy + sz * gz > 0.0):  # shading normal on the wrong side: use the face's
            sx = gx
            sy = gy
            sz = gz
        ox = points[f, 0] + offset * gx
        oy = points[f, 1] + offset * gy
        oz = points[f, 2] + offset * gz
        # The fan.
        key = keys[f]
        tx, ty, tz, bx, by, bz = _frame(sx, sy, sz)
        cps, sps = _fan_rotation(key, n)
        for k in range(n):
            x, y, z = _ray(key, k, inv_n, cos_t[k], sin_t[k], cps, sps, tx, ty, tz, bx, by, bz, sx, sy, sz, gx,
                           gy, gz)
            dx[k] = x
            dy[k] = y
            dz[k] = z
            el[k] = x * sx + y * sy + z * sz
            fel[k] = np.float32(el[k])
            x32 = np.float32(x)
            y32 = np.float32(y)
            z32 = np.float32(z)
            fdx[k] = x32
            fdy[k] = y32
            fdz[k] = z32
            # A component under 1e-30 is taken as ±1e-30: no 0·inf in the slab test.
            fix[k] = np.float32(1.0) / (x32 if abs(x32) >= tiny else (tiny if x32 >= zero32 else -tiny))
            fiy[k] = np.float32(1.0) / (y32 if abs(y32) >= tiny else (tiny if y32 >= zero32 else -tiny))
            fiz[k] = np.float32(1.0) / (z32 if abs(z32) >= tiny else (tiny if z32 >= zero32 else -tiny))
            alive[k] = 1
        low = math.inf
        for k in range(n):
            low = min(low, el[k])
            pm[k] = low
        # The walk.
        left = n
        stack[0] = leaf
        sp = 1
        climb = leaf
        while left > 0:
            if sp == 0:
                if climb == 0:
                    break
                parent = parents[climb]
                stack[0] = links[parent, 0] if climb == parent + 1 else parent + 1
                sp = 1
                climb = parent
            sp -= 1
            node = stack[sp]
            low = pm[n - 1]
            mode, e, base, rx0, ry0, rz0, rx1, ry1, rz1 = _node_bound(
                np.float64(nodes[node, 0]), np.float64(nodes[node, 1]), np.float64(nodes[node, 2]),
                np.float64(nodes[node, 3]), np.float64(nodes[node, 4]), np.float64(nodes[node, 5]),
                np.float64(nodes[node, 6]), np.float64(nodes[node, 7]), np.float64(nodes[node, 8]),
                np.float64(nodes[node, 9]), ox, oy, oz, sx, sy, sz, gx, gy, gz, tmax2, low)
            if mode == 0:
                continue
            if mode == 2:
                # The rays no higher than e, against the box cut by N·(x − o) <= base, in float32 and
                # branch-free blocks of 16 (vector code), with the box grown by 1e-5 of its reach from the
                # origin, base by 1e-5 of (|base| + reach), e and tmax by 1e-6: far beyond float32 rounding.
                k0 = 0
                if e < 1.0:
                    hi = n - 1
                    while k0 < hi:
                        mid = (k0 + hi) // 2
                        if pm[mid] <= e:
                            hi = mid
                        else:
                            k0 = mid + 1
                reach = max(abs(rx0), abs(rx1), abs(ry0), abs(ry1), abs(rz0), abs(rz1))
                pad = 1e-5 * reach + 1e-30
                grow = 1e-5 * (abs(base) + reach) if abs(base) < math.inf else 0.0
                bx0 = np.float32(rx0 - pad)
                by0 = np.float32(ry0 - pad)
                bz0 = np.float32(rz0 - pad)
                bx1 = np.float32(rx1 + pad)
                by1 = np.float32(ry1 + pad)
                bz1 = np.float32(rz1 + pad)
                nx32 = np.float32(nodes[node, 6])
                ny32 = np.float32(nodes[node, 7])
                nz32 = np.float32(nodes[node, 8])
                base32 = np.float32(base + grow)
                e32 = np.float32(e * (1.0 + 1e-6) + 1e-6)
                t32 = np.float32(tmax * (1.0 + 1e-6))
                found = False
                for a in range(k0, n, 16):
                    for k in range(a, min(a + 16, n)):
                        ta = bx0 * fix[k]
                        tb = bx1 * fix[k]
                        near = ta if ta < tb else tb
                        far = tb if ta < tb else ta
                        ta = by0 * fiy[k]
                        tb = by1 * fiy[k]
                        lo = ta if ta < tb else tb
                        hi32 = tb if ta < tb else ta
                        near = lo if lo > near else near
                        far = hi32 if hi32 < far else far
                        ta = bz0 * fiz[k]
                        tb = bz1 * fiz[k]
                        lo = ta if ta < tb else tb
                        hi32 = tb if ta < tb else ta
                        near = lo if lo > near else near
                        far = hi32 if hi32 < far else far
                        nd = fdx[k] * nx32 + fdy[k] * ny32 + fdz[k] * nz32
                        tp = base32 / nd
                        far = tp if (nd > zero32) & (tp < far) else far
                        near = tp if (nd < zero32) & (tp > near) else near
                        found |= (near <= far) & (far >= zero32) & (near <= t32) & (alive[k] != 0) & \
                            (fel[k] <= e32) & ((nd != zero32) | (base32 >= zero32))
                    if found:
                        break
                if not found:
                    continue
            first = links[node, 0]
            size = links[node, 1]
            if size == 0:
                stack[sp] = first
                stack[sp + 1] = node + 1
                sp += 2
                continue
            for t in range(first, first + size):
                ok, e, vol, e0x, e0y, e0z, e1x, e1y, e1z, e2x, e2y, e2z = _triangle_cone(
                    tris[t, 0] - ox, tris[t, 1] - oy, tris[t, 2] - oz, tris[t, 3] - ox, tris[t, 4] - oy,
                    tris[t, 5] - oz, tris[t, 6] - ox, tris[t, 7] - oy, tris[t, 8] - oz, sx, sy, sz, gx, gy, gz,
                    tmax2, pm[n - 1])
                if not ok:
                    continue
                k0 = 0
                hi = n - 1
                while k0 < hi:
                    mid = (k0 + hi) // 2
                    if pm[mid] <= e:
                        hi = mid
                    else:
                        k0 = mid + 1
                cleared = 0
                for k in range(k0, n):
                    w0 = dx[k] * e0x + dy[k] * e0y + dz[k] * e0z
                    w1 = dx[k] * e1x + dy[k] * e1y + dz[k] * e1z
                    w2 = dx[k] * e2x + dy[k] * e2y + dz[k] * e2z
                    hit = (w0 >= 0.0) & (w1 >= 0.0) & (w2 >= 0.0) & (vol <= tmax * (w0 + w1 + w2)) & \
                        (el[k] <= e) & (alive[k] != 0)
                    cleared += hit
                    alive[k] = alive[k] & ~np.uint8(hit)
                left -= cleared
                if left == 0:
                    break
        ao[f] = left / n
        if want_bent:
            sumx = 0.0
            sumy = 0.0
            sumz = 0.0
            for k in range(n):
                w = np.float64(alive[k])
                sumx += w * dx[k]
                sumy += w * dy[k]
                sumz += w * dz[k]
            length = math.sqrt(sumx * sumx + sumy * sumy + sumz * sumz)
            if left > 0 and length > 0.0:
                bent[f, 0] = sumx / length
                bent[f, 1] = sumy / length
                bent[f, 2] = sumz / length
            else:
                bent[f, 0] = sx
                bent[f, 1] = sy
                bent[f, 2] = sz


def _check_samples(points, shading, geometric, valid, keys):
    points = np.ascontiguousarray(points, np.float64)
    shading = np.ascontiguousarray(shading, np.float64)
    geometric = np.ascontiguousarray(geometric, np.float64)
    valid = np.ascontiguousarray(valid, np.bool_)
    keys = np.ascontiguousarray(keys, np.uint64)
    n = len(points)
    if points.shape != (n, 3) or shading.shape != (n, 3) or geometric.shape != (n, 3):
        raise ValueError("points, shading and geometric normals must be (F, 3)")
    if valid.shape != (n,) or keys.shape != (n,):
        raise ValueError("valid and keys must be (F,)")
    return points, shading, geometric, valid, keys


def _check_rays(rays, distance):
    if not (1 <= int(rays) <= 1 << 16):
        raise ValueError("rays must be 1 to 65536")
    if not (distance > 0):
        raise ValueError("distance must be positive")
    return int(rays), float(distance)


def ambient_occlusion(bvh: BVH, points, shading, geometric, triangles, keys, rays: int, distance: float,
                      offset: float, bent: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """AO (F,) float32 (1 = open) and unit object-space bent normals (F, 3) float32 of samples on the BVH's mesh.

    points: where each sample lies, on mesh triangle triangles[f] (-1: not computed, AO 1 and bent 0);
    shading, geometric: unit normals there (interpolated, and that face's); keys: sample_keys; distance: ray
    length; offset: the origin's push along the face normal.
    """
    triangles = np.ascontiguousarray(triangles, np.int64)
    points, shading, geometric, _, keys = _check_samples(points, shading, geometric, triangles >= 0, keys)
    if triangles.shape != (len(points),) or (len(triangles) and not triangles.max(initial=-1) < len(bvh.leaf_of)):
        raise ValueError("triangles must be (F,) indices into the BVH's mesh, or -1")
    rays, distance = _check_rays(rays, distance)
    if not (offset >= 0):
        raise ValueError("offset must be non-negative")
    leaves = np.where(triangles >= 0, bvh.leaf_of[np.maximum(triangles, 0)], -1).astype(np.int32)
    cos_t, sin_t = azimuth_table(rays)
    ao = np.empty(len(points), np.float32)
    out = np.empty((len(points), 3), np.float32)
    _ambient_occlusion(bvh.nodes, bvh.links, bvh.parents, bvh.triangles, leaves, points, shading, geometric, keys,
                       rays, distance, float(offset), cos_t, sin_t, bool(bent), ao, out)
    return ao, out


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _fan_directions(shading, geometric, keys, n, cos_t, sin_t, out):
    for f in prange(shading.shape[0]):
        dx = np.empty(n)
        dy = np.empty(n)
        dz = np.empty(n)
        _fan(keys[f], n, cos_t, sin_t, shading[f, 0], shading[f, 1], shading[f, 2], geometric[f, 0],
             geometric[f, 1], geometric[f, 2], dx, dy, dz)
        for k in range(n):
            out[f, k, 0] = dx[k]
            out[f, k, 1] = dy[k]
            out[f, k, 2] = dz[k]


def fan_directions(shading, geometric, keys, rays: int) -> np.ndarray:
    """The (F, rays, 3) directions the AO kernel casts for these samples (for checks and references).

    The kernel substitutes the face normal for a shading normal on its wrong side; this function does not.
    """
    shading = np.ascontiguousarray(shading, np.float64).reshape(-1, 3)
    geometric = np.ascontiguousarray(geometric, np.float64).reshape(-1, 3)
    keys = np.ascontiguousarray(keys, np.uint64).reshape(-1)
    rays, _ = _check_rays(rays, 1.0)
    cos_t, sin_t = azimuth_table(rays)
    out = np.empty((len(keys), rays, 3))
    _fan_directions(shading, geometric, keys, rays, cos_t, sin_t, out)
    return out


# --------------------------------------------------------------------------------------------------------------
# Thickness
# --------------------------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _thickness(grid, points, shading, geometric, valid, keys, n, tmax, offset, cos_t, sin_t, out, hits):
    for blk in prange((points.shape[0] + BLOCK - 1) // BLOCK):
        _thickness_block(blk, grid, points, shading, geometric, valid, keys, n, tmax, offset, cos_t, sin_t, out,
                         hits)


@njit(cache=True, nogil=True, error_model="numpy")
def _thickness_block(blk, grid, points, shading, geometric, valid, keys, n, tmax, offset, cos_t, sin_t, out, hits):
    """_thickness's samples of block blk, apart from the parallel loop for the reason _ao_block gives."""
    count = points.shape[0]
    dx = np.empty(n)
    dy = np.empty(n)
    dz = np.empty(n)
    for f in range(blk * BLOCK, min(count, (blk + 1) * BLOCK)):
        out[f] = 0.0
        hits[f] = 0
        if not valid[f]:
            continue
        gx = -geometric[f, 0]
        gy = -geometric[f, 1]
        gz = -geometric[f, 2]
        sx = -shading[f, 0]
        sy = -shading[f, 1]
        sz = -shading[f, 2]
        if not (sx * gx + sy * gy + sz * gz > 0.0):
            sx = gx
            sy = gy
            sz = gz
        ox = points[f, 0] + offset * gx
        oy = points[f, 1] + offset * gy
        oz = points[f, 2] + offset * gz
        _fan(keys[f], n, cos_t, sin_t, sx, sy, sz, gx, gy, gz, dx, dy, dz)
        total = 0.0
        m = 0
        lift = offset * (gx * sx + gy * sy + gz * sz)  # the origin's own depth below the surface point
        for k in range(n):
            t, tri, b1, b2 = cast_first(grid, ox, oy, oz, dx[k], dy[k], dz[k], tmax, 0.0, 0.0, 0.0, False)
            if tri >= 0:
                total += lift + t * (dx[k] * sx + dy[k] * sy + dz[k] * sz)
                m += 1
        hits[f] = m
        if m > 0:
            out[f] = total / m


def thickness(grid, points, shading, geometric, valid, keys, rays: int, distance: float,
              offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: mean depth of the far side along the normal over the inward rays that hit (F,) float32, and
    how many of them hit (F,) int32. Rays run through the voxel grid of the same mesh."""
    points, shading, geometric, valid, keys = _check_samples(points, shading, geometric, valid, keys)
    rays, distance = _check_rays(rays, distance)
    cos_t, sin_t = azimuth_table(rays)
    out = np.empty(len(points), np.float32)
    hits = np.empty(len(points), np.int32)
    _thickness(grid_tuple(grid), points, shading, geometric, valid, keys, rays, distance, float(offset), cos_t,
               sin_t, out, hits)
    return out, hits


# --------------------------------------------------------------------------------------------------------------
# The samplers and resolvers of the registry
# --------------------------------------------------------------------------------------------------------------


def occlusion_bvh(ctx) -> BVH:
    bvh = ctx.cache.get("occlusion_bvh")
    if bvh is None:
        from .surface import high_corners

        bvh = build_bvh(high_corners(ctx))
        ctx.cache["occlusion_bvh"] = bvh
    return bvh


def _offset(ctx) -> float:
    from .surface import high_bounds

    lo, hi = high_bounds(ctx)
    return OFFSET * float(np.linalg.norm(hi - lo))


def ray_distance(ctx) -> float:
    """ao_distance, or the voxel grid's diagonal when unlimited."""
    if ctx.settings.ao_distance is not None:
        return float(ctx.settings.ao_distance)
    grid = ctx.grid
    return float(np.linalg.norm(np.asarray(grid.dims, np.float64) * grid.cell))


def _by_group(ctx, frags, hits):
    """For a grouped bake (match: name): per group, (its samples, their hit triangles as indices into the group's
    high triangles, the group's index). Ungrouped: None."""
    if ctx.groups is None:
        return None
    plan, _ = ctx.groups
    group = plan.low_group[frags.triangle]
    out = []
    for g, idx in enumerate(plan.high_sets):
        sel = np.flatnonzero(group == g)
        if not len(sel):
            continue
        key = f"group_local_{g}"
        if key not in ctx.cache:  # high triangle -> its index among the group's, -1 outside the group
            ctx.cache[key] = np.full(len(ctx.high.triangles), -1, np.int64)
            ctx.cache[key][idx] = np.arange(len(idx))
        local = ctx.cache[key]
        tri = hits.triangle[sel]
        out.append((sel, np.where(tri >= 0, local[np.maximum(tri, 0)], -1), g))
    return out


def _group_bvh(ctx, g: int) -> BVH:
    key = f"occlusion_bvh_{g}"
    if key not in ctx.cache:
        from .surface import high_corners

        plan, _ = ctx.groups
        ctx.cache[key] = build_bvh(np.ascontiguousarray(high_corners(ctx)[plan.high_sets[g]]))
    return ctx.cache[key]


def _occlusion_chunk(ctx, frags, hits):
    """(ao, object-space bent normals) of one chunk, computed once for both maps."""
    memo = ctx.cache.get("occlusion_chunk")
    if memo is not None and memo[0] is hits:
        return memo[1]
    from .surface import sample_geometry

    points, shading, geometric = sample_geometry(ctx, hits)
    keys = sample_keys(frags, ctx.settings.seed)
    want_bent = "bentnormal" in ctx.settings.maps
    args = (ctx.settings.ao_rays, ray_distance(ctx), _offset(ctx), want_bent)
    groups = _by_group(ctx, frags, hits)
    if groups is None:
        value = ambient_occlusion(occlusion_bvh(ctx), points, shading, geometric, hits.triangle, keys, *args)
    else:  # each group's samples against the BVH of its own high parts only
        ao = np.ones(len(points), np.float32)
        bent = np.zeros((len(points), 3), np.float32)
        for sel, local, g in groups:
            ao[sel], bent[sel] = ambient_occlusion(_group_bvh(ctx, g), points[sel], shading[sel], geometric[sel],
                                                   local, keys[sel], *args)
        value = (ao, bent)
    ctx.cache["occlusion_chunk"] = (hits, value)
    return value


def sample_ao(ctx, frags, hits, out):
    ao, _ = _occlusion_chunk(ctx, frags, hits)
    out[...] = 0.0
    out[:, 0] = ao
    out[hits.triangle < 0] = 0.0


def sample_bentnormal(ctx, frags, hits, out):
    _, bent = _occlusion_chunk(ctx, frags, hits)
    valid = hits.triangle >= 0
    if ctx.settings.space == "tangent":
        bent = _to_tangent_space(ctx, frags, bent, valid)
    out[...] = bent
    out[~valid] = 0.0


def _to_tangent_space(ctx, frags, vectors, valid):
    """Object-space vectors to the low mesh's tangent frame, through the normal map's own shading kernel: each
    sample "hits" a triangle whose three corners all carry its vector, so the kernel's interpolation returns it."""
    from .shade import shade_normals

    n = len(vectors)
    fake = np.ascontiguousarray(np.repeat(vectors[:, None, :], 3, axis=1), np.float32)
    tri = np.where(valid, np.arange(n, dtype=np.int32), np.int32(-1)).astype(np.int32)
    values = np.zeros((n, 4), np.float32)
    settings = ctx.settings
    shade_normals(tri, np.zeros((n, 2), np.float32), frags, fake, ctx.low_normals, ctx.tangents, ctx.signs,
                  settings.space, settings.bitangent == "per-vertex", settings.green_up, values)
    return values[:, :3]


def _report_rays(ctx) -> dict:
    bvh = ctx.cache.get("occlusion_bvh")
    entry = {"rays": ctx.settings.ao_rays, "seed": ctx.settings.seed, "distance": ray_distance(ctx),
             "unlimited": ctx.settings.ao_distance is None, "offset": _offset(ctx),
             "distribution": "cosine-weighted, stratified elevation, van der Corput azimuth"}
    if bvh is not None:
        entry["bvh"] = bvh.stats()
    if ctx.groups is not None:
        entry["occluders"] = "each bake group's own high parts (match: name)"
    return entry


def resolve_ao(ctx, mean, covered, report_maps):
    report_maps["ao"] = {**_report_rays(ctx), "encoding": "unoccluded fraction, 1 = open"}
    return np.clip(mean[..., :1], 0.0, 1.0).astype(np.float32)


def resolve_bentnormal(ctx, mean, covered, report_maps):
    from .surface import encode_directions

    report_maps["bentnormal"] = {**_report_rays(ctx), "space": ctx.settings.space, "encoding": "n / 2 + 1 / 2"}
    return encode_directions(mean)


def _thickness_chunk(ctx, frags, hits):
    from .surface import sample_geometry

    points, shading, geometric = sample_geometry(ctx, hits)
    keys = sample_keys(frags, ctx.settings.seed, _SALT_THICKNESS)
    valid = hits.triangle >= 0
    groups = _by_group(ctx, frags, hits)
    if groups is None:
        value, count = thickness(ctx.grid, points, shading, geometric, valid, keys, ctx.settings.ao_rays,
                                 ray_distance(ctx), _offset(ctx))
    else:  # through each group's own grid (baker.groups)
        value = np.zeros(len(points), np.float32)
        count = np.zeros(len(points), np.int32)
        for sel, _, g in groups:
            value[sel], count[sel] = thickness(ctx.groups[1][g], points[sel], shading[sel], geometric[sel],
                                               valid[sel], keys[sel], ctx.settings.ao_rays, ray_distance(ctx),
                                               _offset(ctx))
    stats = ctx.cache.setdefault("thickness_stats", {"samples": 0, "without_hit": 0})
    stats["samples"] += int(valid.sum())
    stats["without_hit"] += int((valid & (count == 0)).sum())
    return value


def sample_thickness(ctx, frags, hits, out):
    value = _thickness_chunk(ctx, frags, hits)
    out[...] = 0.0
    out[:, 0] = value
    out[hits.triangle < 0] = 0.0


def thickness_range(ctx) -> float:
    """What PNG maps to 1: the high mesh's smallest bounding-box extent (no slab of it is thicker along an axis),
    or ao_distance where that is shorter. Fixed per bake, so every band of the image shares it."""
    from .surface import high_bounds

    lo, hi = high_bounds(ctx)
    extent = hi - lo
    extent = extent[extent > 0]
    top = float(extent.min()) if len(extent) else 1.0
    if ctx.settings.ao_distance is not None:
        top = min(top, float(ctx.settings.ao_distance))
    return top


def resolve_thickness(ctx, mean, covered, report_maps):
    t = mean[..., :1]
    top = thickness_range(ctx)
    raw = ctx.settings.format == "exr"
    stats = ctx.cache.get("thickness_stats", {})
    report_maps["thickness"] = {
        "rays": ctx.settings.ao_rays, "seed": ctx.settings.seed, "distance": ray_distance(ctx),
        "range": [0.0, top], "range_rule": "the high mesh's smallest bounding-box extent, or ao_distance if less",
        "unit": "object space distance: mean depth of the far side along the normal",
        "encoding": "raw" if raw else "thickness / range[1]",
        "samples_without_hit": round(stats.get("without_hit", 0) / max(stats.get("samples", 0), 1), 6)}
    if raw:
        return t.astype(np.float32)
    return np.clip(t / top, 0.0, 1.0).astype(np.float32)
