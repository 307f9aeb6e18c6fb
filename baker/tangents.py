"""Per-corner tangent frames, and the tangent-space encode every baker kernel shares.

Two bases:

* ``mikktspace``: MikkTSpace (Mikkelsen 2008), the basis Blender, Unity, Unreal and glTF decode with. Written
  from the algorithm, and to match Blender's implementation of it (the one our reference data comes from) in
  its decisions, which are all made in float32 exactly as Blender makes them: the quad diagonal, welding of
  corners whose position, normal and UV are bitwise equal, degenerate triangles, UV orientation, the vertex
  groups found by walking the triangles around a vertex through shared edges with the same orientation, the
  angle weights (Blender's fast arc cosine), and the copies for degenerate triangles.
* ``per-triangle``: the seed's frames, dP/du of each triangle Gram-Schmidt-orthogonalised against each corner
  normal. Only consistent with itself; kept to reproduce old bakes.

Both return ``(tangents (T, 3, 3) float32 unit, signs (T, 3) float32 of +1/-1)``; the bitangent a decoder builds
is ``sign * cross(N, T)``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from baker.errors import MeshError, SettingsError
from baker.mesh import Mesh

ALGORITHMS = ("mikktspace", "per-triangle")

_FLT_MIN = np.float32(np.finfo(np.float32).tiny)  # MikkTSpace's "not zero" threshold


# --------------------------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------------------------


def compute_tangents(mesh: Mesh, algorithm: str = "mikktspace") -> tuple[np.ndarray, np.ndarray]:
    """Per-corner (tangents (T,3,3) float32, signs (T,3) float32) by ``"mikktspace"`` or ``"per-triangle"``."""
    if algorithm == "mikktspace":
        return mikktspace(mesh)
    if algorithm == "per-triangle":
        return per_triangle(mesh)
    raise SettingsError(
        f"unknown tangent algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}", field="tangents"
    )


def mikktspace(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """MikkTSpace tangents and bitangent signs per corner, as Blender computes them.

    A source quad (two consecutive triangles with one ``face_id``, fan-split (0,1,2),(0,2,3)) is handed to the
    algorithm as a quad, which re-splits it along the diagonal it chooses (shorter in UV, then in position).
    Corners that no non-degenerate triangle reaches get MikkTSpace's default: tangent +X, sign -1.
    """
    arrays = _validated(mesh)
    if len(arrays[1]) == 0:
        return np.zeros((0, 3, 3), np.float32), np.zeros((0, 3), np.float32)
    return _mikk_corners(*arrays)


def per_triangle(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The seed's frames: dP/dU of each triangle, orthogonalised against each corner normal.

    With E_a = P1 - P0, E_b = P2 - P0, UV deltas a = (a_u, a_v), b = (b_u, b_v) and c = a_v*b_u - a_u*b_v:
    dP/dU = (-b_v/c) E_a + (a_v/c) E_b and dP/dV = (b_u/c) E_a - (a_u/c) E_b (the solutions of
    m*a_u + n*b_u = 1, m*a_v + n*b_v = 0 and of m*a_u + n*b_u = 0, m*a_v + n*b_v = 1). The sign says whether
    dP/dV agrees with cross(N, T). Triangles with no UV area or no position area (relative to their size)
    get an arbitrary unit tangent perpendicular to the normal and sign +1.
    """
    p32, tris, uv, nrm, _, _ = _validated(mesh)
    positions = np.ascontiguousarray(mesh.positions, dtype=np.float64)
    uv64 = np.ascontiguousarray(mesh.corner_uvs, dtype=np.float64)
    return _per_triangle_kernel(positions, tris, uv64, nrm)


def encode_tangent_space(
    normals_obj: np.ndarray,
    tangent: np.ndarray,
    normal: np.ndarray,
    sign: np.ndarray,
    per_vertex_bitangent: np.ndarray | None = None,
) -> np.ndarray:
    """Tangent-space vectors (N,3) float64, unit, that decode back to ``normals_obj``.

    ``tangent`` and ``normal`` are the interpolated, unnormalised corner tangent and normal at each sample;
    the bitangent is ``sign * cross(normal, tangent)`` built from those (glTF, Blender), or the interpolated
    ``per_vertex_bitangent`` when given. The result solves [T B N] x = n with the exact inverse of that matrix
    (not its transpose, which is only an inverse for an orthonormal frame), then is normalised, so that the
    decoder's ``normalise(x*T + y*B + z*N)`` gives back the normal. A sample whose frame has no volume, or
    whose normal is zero, encodes as (0, 0, 1).
    """
    n = np.asarray(normals_obj, np.float64)
    t = np.asarray(tangent, np.float64)
    s = np.asarray(normal, np.float64)
    if per_vertex_bitangent is None:
        b = np.asarray(sign, np.float64).reshape(-1, 1) * np.cross(s, t)
    else:
        b = np.asarray(per_vertex_bitangent, np.float64)
    for name, arr in (("normals_obj", n), ("tangent", t), ("normal", s), ("bitangent", b)):
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) != len(n):
            raise ValueError(f"{name} must be (N, 3) with N = {len(n)}, got {arr.shape}")
    # Rows of the adjugate of M = [T B N] (columns); M^-1 = adj / det.
    r0 = np.cross(b, s)
    r1 = np.cross(s, t)
    r2 = np.cross(t, b)
    det = (t * r0).sum(1)
    x = np.stack([(r0 * n).sum(1), (r1 * n).sum(1), (r2 * n).sum(1)], 1)
    x *= np.sign(det)[:, None]
    length = np.linalg.norm(x, axis=1)
    ok = (det != 0.0) & (length > 0.0) & np.isfinite(length)
    out = np.zeros_like(x)
    out[:, 2] = 1.0
    out[ok] = x[ok] / length[ok, None]
    return out


@njit(cache=True, nogil=True, inline="always")
def _bitangent_one(sign, tx, ty, tz, sx, sy, sz):
    """B = sign * cross(N, T) for one sample (N = s, the interpolated surface normal); for use inside kernels."""
    return (sign * (sy * tz - sz * ty), sign * (sz * tx - sx * tz), sign * (sx * ty - sy * tx))


@njit(cache=True, nogil=True, inline="always")
def _as_float64(x):
    return np.float64(x)


@njit(cache=True, nogil=True, inline="always")
def _as_float32(x):
    return np.float32(x)


@njit(cache=True, nogil=True, inline="always")
def _encode_one(nx, ny, nz, tx, ty, tz, bx, by, bz, sx, sy, sz):
    """The per-sample ``encode_tangent_space`` for kernels, in float64.

    n: object-space normal to encode; t: interpolated tangent; b: bitangent (``_bitangent_one`` or the
    interpolated per-vertex one); s: interpolated surface normal (the frame's third column).
    Returns the unit tangent-space vector (x, y, z) with normalise(x*t + y*b + z*s) = n/|n|; (0, 0, 1) when
    the frame has no volume. Without branches, so that a loop of it vectorises (`shade`).
    """
    return _encode_as(_as_float64, nx, ny, nz, tx, ty, tz, bx, by, bz, sx, sy, sz)


@njit(cache=True, nogil=True, inline="always")
def _encode_one32(nx, ny, nz, tx, ty, tz, bx, by, bz, sx, sy, sz):
    """`_encode_one` in float32, for n, t and s of about unit length: twice the lanes where it vectorises
    (`shade`), within 3e-7 of float64, far below a 16-bit PNG's step."""
    return _encode_as(_as_float32, nx, ny, nz, tx, ty, tz, bx, by, bz, sx, sy, sz)


@njit(cache=True, nogil=True, inline="always")
def _encode_as(real, nx, ny, nz, tx, ty, tz, bx, by, bz, sx, sy, sz):
    """`_encode_one` computed in the type that real() converts to."""
    nx, ny, nz = real(nx), real(ny), real(nz)
    tx, ty, tz = real(tx), real(ty), real(tz)
    bx, by, bz = real(bx), real(by), real(bz)
    sx, sy, sz = real(sx), real(sy), real(sz)
    zero = real(0.0)
    one = real(1.0)
    # adjugate rows: b x s, s x t, t x b
    r0x = by * sz - bz * sy
    r0y = bz * sx - bx * sz
    r0z = bx * sy - by * sx
    r1x = sy * tz - sz * ty
    r1y = sz * tx - sx * tz
    r1z = sx * ty - sy * tx
    r2x = ty * bz - tz * by
    r2y = tz * bx - tx * bz
    r2z = tx * by - ty * bx
    det = tx * r0x + ty * r0y + tz * r0z
    x = r0x * nx + r0y * ny + r0z * nz
    y = r1x * nx + r1y * ny + r1z * nz
    z = r2x * nx + r2y * ny + r2z * nz
    l2 = x * x + y * y + z * z
    ok = (det != zero) & (l2 > zero) & (l2 < math.inf)
    inv = one / np.sqrt(l2) if ok else zero
    inv = -inv if det < zero else inv
    return (x * inv if ok else zero), (y * inv if ok else zero), (z * inv if ok else one)


# --------------------------------------------------------------------------------------------------------------
# Validation and the face layout MikkTSpace sees
# --------------------------------------------------------------------------------------------------------------


def _validated(mesh: Mesh):
    """(positions (V,3) float32, triangles (T,3) int64, corner uvs (T,3,2) float32, corner normals (T,3,3)
    float32, face ids (T,) int64, mesh ids (T,) int64), or MeshError."""
    tris = np.asarray(mesh.triangles)
    if tris.ndim != 2 or tris.shape[1] != 3 or not np.issubdtype(tris.dtype, np.integer):
        raise MeshError(f"triangles must be (T, 3) integers, got {tris.shape} {tris.dtype}", field="triangles")
    t = len(tris)
    if mesh.corner_uvs is None:
        raise MeshError("the mesh has no UVs; tangents need a UV layout", field="corner_uvs")
    positions = np.asarray(mesh.positions)
    uvs = np.asarray(mesh.corner_uvs)
    normals = np.asarray(mesh.corner_normals)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise MeshError(f"positions must be (V, 3), got {positions.shape}", field="positions")
    if uvs.shape != (t, 3, 2):
        raise MeshError(f"corner_uvs must be ({t}, 3, 2), got {uvs.shape}", field="corner_uvs")
    if normals.shape != (t, 3, 3):
        raise MeshError(f"corner_normals must be ({t}, 3, 3), got {normals.shape}", field="corner_normals")
    if t and (tris.min() < 0 or tris.max() >= len(positions)):
        raise MeshError("triangle indices out of range", field="triangles")
    ids = []
    for name in ("face_ids", "mesh_ids"):
        value = getattr(mesh, name)
        value = np.zeros(t, np.int64) if value is None else np.asarray(value)
        if value.shape != (t,):
            raise MeshError(f"{name} must be ({t},), got {value.shape}", field=name)
        ids.append(np.ascontiguousarray(value, dtype=np.int64))
    p32 = np.ascontiguousarray(positions, dtype=np.float32)
    uv32 = np.ascontiguousarray(uvs, dtype=np.float32)
    nrm32 = np.ascontiguousarray(normals, dtype=np.float32)
    if not np.isfinite(p32).all() and not np.isfinite(p32[np.unique(tris)]).all():
        raise MeshError("positions have non-finite values (or values beyond float32)", field="positions")
    for name, arr in (("corner_uvs", uv32), ("corner_normals", nrm32)):
        if not np.isfinite(arr).all():
            raise MeshError(f"{name} has non-finite values (or values beyond float32)", field=name)
    return p32, np.ascontiguousarray(tris, dtype=np.int64), uv32, nrm32, ids[0], ids[1]


def _mikk_corners(p32, tris, uv32, nrm32, face_ids, mesh_ids):
    """MikkTSpace on validated arrays: (tangents (T,3,3), signs (T,3)), float32."""
    uv_bits = uv32.view(np.uint32)
    nrm_bits = nrm32.view(np.uint32)
    face_off, slot_corner, corner_slot = _mikk_layout(tris, face_ids, mesh_ids, uv_bits, nrm_bits)
    slot_tangent, slot_orient = _mikk_core(p32, p32.view(np.uint32), tris, uv32, nrm32, uv_bits, nrm_bits,
                                           face_off, slot_corner)
    tangents = slot_tangent[corner_slot]
    signs = np.where(slot_orient[corner_slot], np.float32(1.0), np.float32(-1.0)).astype(np.float32)
    return tangents, signs


@njit(cache=True, nogil=True)
def _mikk_layout(tris, face_ids, mesh_ids, uv_bits, nrm_bits):
    """The faces MikkTSpace is given: a source quad (exactly two consecutive triangles with one face id and
    mesh id, fan-split (0,1,2),(0,2,3) over four distinct vertices, their shared corners bitwise equal) becomes
    a quad again; every other triangle is a face of its own.

    Returns face_off (F+1,) into the face vertices ("slots"); slot_corner (S,) the flat corner 3*t + c each
    slot reads its data from; corner_slot (T,3) the slot each corner takes its tangent from.
    """
    t_count = tris.shape[0]
    quad = np.zeros(t_count, np.bool_)
    n_quads = 0
    for t in range(t_count - 1):
        f = face_ids[t]
        if face_ids[t + 1] != f or mesh_ids[t + 1] != mesh_ids[t]:
            continue
        if (t > 0 and face_ids[t - 1] == f) or (t + 2 < t_count and face_ids[t + 2] == f):
            continue
        if tris[t + 1, 0] != tris[t, 0] or tris[t + 1, 1] != tris[t, 2]:
            continue
        d = tris[t + 1, 2]
        if d == tris[t, 0] or d == tris[t, 1] or d == tris[t, 2]:
            continue
        same = True
        for k in range(2):
            same &= uv_bits[t, 0, k] == uv_bits[t + 1, 0, k] and uv_bits[t, 2, k] == uv_bits[t + 1, 1, k]
        for k in range(3):
            same &= nrm_bits[t, 0, k] == nrm_bits[t + 1, 0, k] and nrm_bits[t, 2, k] == nrm_bits[t + 1, 1, k]
        if same:
            quad[t] = True
            n_quads += 1
    n_faces = t_count - n_quads
    face_off = np.empty(n_faces + 1, np.int64)
    slot_corner = np.empty(3 * t_count - 2 * n_quads, np.int64)
    corner_slot = np.empty((t_count, 3), np.int64)
    t = 0
    f = 0
    s = 0
    while t < t_count:
        face_off[f] = s
        for k in range(3):
            slot_corner[s + k] = 3 * t + k
            corner_slot[t, k] = s + k
        if quad[t]:
            slot_corner[s + 3] = 3 * (t + 1) + 2
            corner_slot[t + 1, 0] = s
            corner_slot[t + 1, 1] = s + 2
            corner_slot[t + 1, 2] = s + 3
            s += 4
            t += 2
        else:
            s += 3
            t += 1
        f += 1
    face_off[n_faces] = s
    return face_off, slot_corner, corner_slot


@njit(cache=True, nogil=True)
def _any_perpendicular(nx, ny, nz):
    """A unit vector perpendicular to n (float64), from the axis least along n; +X when n is zero."""
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    if not length > 0.0:
        return 1.0, 0.0, 0.0
    ux, uy, uz = nx / length, ny / length, nz / length
    ax, ay, az = 0.0, 0.0, 0.0
    if abs(ux) <= abs(uy) and abs(ux) <= abs(uz):
        ax = 1.0
    elif abs(uy) <= abs(uz):
        ay = 1.0
    else:
        az = 1.0
    d = ax * ux + ay * uy + az * uz
    px, py, pz = ax - d * ux, ay - d * uy, az - d * uz
    pl = np.sqrt(px * px + py * py + pz * pz)
    return px / pl, py / pl, pz / pl


@njit(cache=True, nogil=True)
def _per_triangle_kernel(positions, tris, uvs, normals):
    t_count = tris.shape[0]
    out_t = np.empty((t_count, 3, 3), np.float32)
    out_s = np.empty((t_count, 3), np.float32)
    for t in range(t_count):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        eax = positions[i1, 0] - positions[i0, 0]
        eay = positions[i1, 1] - positions[i0, 1]
        eaz = positions[i1, 2] - positions[i0, 2]
        ebx = positions[i2, 0] - positions[i0, 0]
        eby = positions[i2, 1] - positions[i0, 1]
        ebz = positions[i2, 2] - positions[i0, 2]
        au = uvs[t, 1, 0] - uvs[t, 0, 0]
        av = uvs[t, 1, 1] - uvs[t, 0, 1]
        bu = uvs[t, 2, 0] - uvs[t, 0, 0]
        bv = uvs[t, 2, 1] - uvs[t, 0, 1]
        c = av * bu - au * bv
        good = abs(c) > 1e-12 * max(au * au + av * av, bu * bu + bv * bv)
        # no position area either: dP/du and dP/dv would be parallel and the sign noise
        cx = eay * ebz - eaz * eby
        cy = eaz * ebx - eax * ebz
        cz = eax * eby - eay * ebx
        area = np.sqrt(cx * cx + cy * cy + cz * cz)
        good = good and area > 1e-12 * max(eax * eax + eay * eay + eaz * eaz, ebx * ebx + eby * eby + ebz * ebz)
        ux = uy = uz = vx = vy = vz = 0.0
        if good:
            m = -bv / c
            n = av / c
            ux, uy, uz = m * eax + n * ebx, m * eay + n * eby, m * eaz + n * ebz
            m = bu / c
            n = -au / c
            vx, vy, vz = m * eax + n * ebx, m * eay + n * eby, m * eaz + n * ebz
        ulen = np.sqrt(ux * ux + uy * uy + uz * uz)
        for k in range(3):
            nx = np.float64(normals[t, k, 0])
            ny = np.float64(normals[t, k, 1])
            nz = np.float64(normals[t, k, 2])
            ok = False
            if good:
                d = nx * ux + ny * uy + nz * uz
                gx, gy, gz = ux - d * nx, uy - d * ny, uz - d * nz
                glen = np.sqrt(gx * gx + gy * gy + gz * gz)
                ok = glen > 1e-12 * ulen and glen > 0.0
            if ok:
                gx, gy, gz = gx / glen, gy / glen, gz / glen
                # sign: does dP/dV agree with cross(N, T)?
                bx = ny * gz - nz * gy
                by = nz * gx - nx * gz
                bz = nx * gy - ny * gx
                out_s[t, k] = -1.0 if vx * bx + vy * by + vz * bz < 0.0 else 1.0
            else:
                gx, gy, gz = _any_perpendicular(nx, ny, nz)
                out_s[t, k] = 1.0
            out_t[t, k, 0] = gx
            out_t[t, k, 1] = gy
            out_t[t, k, 2] = gz
    return out_t, out_s


# --------------------------------------------------------------------------------------------------------------
# MikkTSpace kernels. All geometry is float32 with the operation order of Blender's implementation, so that every
# decision (diagonal, orientation, degeneracy) comes out the same; indices are "slots" (face vertices).
# --------------------------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _fast_acosf(x):
    """Blender's MikkTSpace angle weight: a float32 polynomial arc cosine (max error 4.5e-5 rad)."""
    one = np.float32(1.0)
    f = abs(x)
    m = one - (one - f) if f < one else one
    a = np.sqrt(one - m) * (
        np.float32(1.5707963267)
        + m * (np.float32(-0.213300989) + m * (np.float32(0.077980478) + m * np.float32(-0.02164095)))
    )
    return np.float32(3.1415926535897932) - a if x < 0 else a


@njit(cache=True, nogil=True)
def _normalize3(x, y, z):
    """float3::normalize: multiply by 1/length; a zero vector stays as it is."""
    length = np.sqrt(x * x + y * y + z * z)
    if length != np.float32(0.0):
        inv = np.float32(1.0) / length
        return x * inv, y * inv, z * inv
    return x, y, z


@njit(cache=True, nogil=True)
def _project3(nx, ny, nz, vx, vy, vz):
    """v projected onto the plane of n, normalised."""
    d = nx * vx + ny * vy + nz * vz
    return _normalize3(vx - nx * d, vy - ny * d, vz - nz * d)


@njit(cache=True, nogil=True)
def _mix64(h, w):
    h = (h ^ np.uint64(w)) * np.uint64(0x100000001B3)
    return h ^ (h >> np.uint64(29))


@njit(cache=True, nogil=True)
def _first_equal_rows(keys):
    """For each row of a (K, W) uint32 array, the first row with the same bits (open-addressing hash)."""
    k_rows, width = keys.shape
    size = 16
    while size < 2 * k_rows:
        size *= 2
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int64)
    out = np.empty(k_rows, np.int64)
    for r in range(k_rows):
        h = np.uint64(0xCBF29CE484222325)
        for j in range(width):
            h = _mix64(h, keys[r, j])
        h = h * np.uint64(0x9E3779B97F4A7C15)
        idx = np.int64((h >> np.uint64(20)) & mask)
        while True:
            e = table[idx]
            if e == -1:
                table[idx] = r
                out[r] = r
                break
            equal = True
            for j in range(width):
                if keys[e, j] != keys[r, j]:
                    equal = False
                    break
            if equal:
                out[r] = e
                break
            idx = (idx + 1) & (size - 1)
    return out


@njit(cache=True, nogil=True)
def _weld_slots(p_bits, slot_vertex, n_bits, uv_bits):
    """A representative slot per slot: slots weld when position, normal and UV are bitwise equal (as Blender's
    hash set has it: +0 and -0 never weld). Which slot represents a class does not matter to the algorithm.
    Positions are first merged by value over the vertices, then each vertex's few corners compared."""
    n_slots = slot_vertex.shape[0]
    n_verts = p_bits.shape[0]
    canon = _first_equal_rows(p_bits)
    start = np.zeros(n_verts + 1, np.int64)
    for s in range(n_slots):
        start[canon[slot_vertex[s]] + 1] += 1
    for v in range(n_verts):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    order = np.empty(n_slots, np.int64)
    for s in range(n_slots):
        v = canon[slot_vertex[s]]
        order[fill[v]] = s
        fill[v] += 1
    rep = np.empty(n_slots, np.int64)
    for v in range(n_verts):
        lo = start[v]
        hi = start[v + 1]
        if hi - lo <= 32:
            for a in range(lo, hi):
                s = order[a]
                rep[s] = s
                for b in range(lo, a):
                    r = order[b]
                    if rep[r] != r:
                        continue
                    if (
                        n_bits[r, 0] == n_bits[s, 0]
                        and n_bits[r, 1] == n_bits[s, 1]
                        and n_bits[r, 2] == n_bits[s, 2]
                        and uv_bits[r, 0] == uv_bits[s, 0]
                        and uv_bits[r, 1] == uv_bits[s, 1]
                    ):
                        rep[s] = r
                        break
        else:  # a vertex with very many corners: hash them rather than compare all pairs
            sub = np.empty((hi - lo, 5), np.uint32)
            for a in range(lo, hi):
                s = order[a]
                for j in range(3):
                    sub[a - lo, j] = n_bits[s, j]
                sub[a - lo, 3] = uv_bits[s, 0]
                sub[a - lo, 4] = uv_bits[s, 1]
            first = _first_equal_rows(sub)
            for a in range(lo, hi):
                rep[order[a]] = order[lo + first[a - lo]]
    return rep


@njit(cache=True, nogil=True)
def _initial_triangles(pos, uv, face_off):
    """Triangles of each face, in face order; quads split along MikkTSpace's diagonal (shorter in UV, then
    position). Returns (tv (nt,3) slots, tface (nt,))."""
    nf = face_off.shape[0] - 1
    nt = 0
    for f in range(nf):
        nt += 1 if face_off[f + 1] - face_off[f] == 3 else 2
    tv = np.empty((nt, 3), np.int64)
    tface = np.empty(nt, np.int64)
    t = 0
    for f in range(nf):
        o = face_off[f]
        if face_off[f + 1] - o == 3:
            tv[t, 0] = o
            tv[t, 1] = o + 1
            tv[t, 2] = o + 2
            tface[t] = f
            t += 1
            continue
        ax = uv[o + 2, 0] - uv[o, 0]
        ay = uv[o + 2, 1] - uv[o, 1]
        bx = uv[o + 3, 0] - uv[o + 1, 0]
        by = uv[o + 3, 1] - uv[o + 1, 1]
        d02 = ax * ax + ay * ay
        d13 = bx * bx + by * by
        if d02 != d13:
            diag02 = d02 < d13
        else:
            ax = pos[o + 2, 0] - pos[o, 0]
            ay = pos[o + 2, 1] - pos[o, 1]
            az = pos[o + 2, 2] - pos[o, 2]
            bx = pos[o + 3, 0] - pos[o + 1, 0]
            by = pos[o + 3, 1] - pos[o + 1, 1]
            bz = pos[o + 3, 2] - pos[o + 1, 2]
            diag02 = not ((bx * bx + by * by + bz * bz) < (ax * ax + ay * ay + az * az))
        if diag02:
            tv[t, 0], tv[t, 1], tv[t, 2] = o, o + 1, o + 2
            tv[t + 1, 0], tv[t + 1, 1], tv[t + 1, 2] = o, o + 2, o + 3
        else:
            tv[t, 0], tv[t, 1], tv[t, 2] = o, o + 1, o + 3
            tv[t + 1, 0], tv[t + 1, 1], tv[t + 1, 2] = o + 1, o + 2, o + 3
        tface[t] = f
        tface[t + 1] = f
        t += 2
    return tv, tface


@njit(cache=True, nogil=True)
def _tex_area2(uv, a, b, c):
    t21x = uv[b, 0] - uv[a, 0]
    t21y = uv[b, 1] - uv[a, 1]
    t31x = uv[c, 0] - uv[a, 0]
    t31y = uv[c, 1] - uv[a, 1]
    return abs(t21x * t31y - t21y * t31x)


@njit(cache=True, nogil=True)
def _triangle_frames(pos, uv, wv, tface):
    """Per good triangle: unit dP/du signed by orientation, orientation, and 'group with any' (no UV area or
    no derivative). Then a quad's two triangles are forced to one orientation (the one of larger UV area)."""
    ng = wv.shape[0]
    tang = np.zeros((ng, 3), np.float32)
    orient = np.zeros(ng, np.bool_)
    gwa = np.ones(ng, np.bool_)
    one = np.float32(1.0)
    for t in range(ng):
        a = wv[t, 0]
        b = wv[t, 1]
        c = wv[t, 2]
        t21x = uv[b, 0] - uv[a, 0]
        t21y = uv[b, 1] - uv[a, 1]
        t31x = uv[c, 0] - uv[a, 0]
        t31y = uv[c, 1] - uv[a, 1]
        d1x = pos[b, 0] - pos[a, 0]
        d1y = pos[b, 1] - pos[a, 1]
        d1z = pos[b, 2] - pos[a, 2]
        d2x = pos[c, 0] - pos[a, 0]
        d2y = pos[c, 1] - pos[a, 1]
        d2z = pos[c, 2] - pos[a, 2]
        area = t21x * t31y - t21y * t31x
        osx = t31y * d1x - t21y * d2x
        osy = t31y * d1y - t21y * d2y
        osz = t31y * d1z - t21y * d2z
        otx = -t31x * d1x + t21x * d2x
        oty = -t31x * d1y + t21x * d2y
        otz = -t31x * d1z + t21x * d2z
        orient[t] = area > 0
        if abs(area) > _FLT_MIN:
            len_os2 = osx * osx + osy * osy + osz * osz
            len_ot2 = otx * otx + oty * oty + otz * otz
            s = one if orient[t] else -one
            if len_os2 > _FLT_MIN:
                scale = s / np.sqrt(len_os2)
                tang[t, 0] = osx * scale
                tang[t, 1] = osy * scale
                tang[t, 2] = osz * scale
                if len_ot2 > _FLT_MIN:
                    gwa[t] = False
    for t in range(ng - 1):
        if tface[t] != tface[t + 1] or orient[t] == orient[t + 1]:
            continue
        first = gwa[t + 1] or (
            _tex_area2(uv, wv[t, 0], wv[t, 1], wv[t, 2]) >= _tex_area2(uv, wv[t + 1, 0], wv[t + 1, 1], wv[t + 1, 2])
        )
        if first:
            orient[t + 1] = orient[t]
        else:
            orient[t] = orient[t + 1]
    return tang, orient, gwa


@njit(cache=True, nogil=True)
def _neighbors(wv, nslots):
    """Neighbour across each edge (v[i], v[i+1]): the first later triangle (in triangle order) holding the same
    welded edge reversed whose edge is still free (Blender's pairing, also for non-manifold edges)."""
    ng = wv.shape[0]
    start = np.zeros(nslots + 1, np.int64)
    for t in range(ng):
        for i in range(3):
            start[wv[t, i] + 1] += 1
    for v in range(nslots):
        start[v + 1] += start[v]
    fill = start[:-1].copy()
    inc = np.empty(3 * ng, np.int64)  # 3*t + corner, grouped by vertex, in triangle order
    for t in range(ng):
        for i in range(3):
            v = wv[t, i]
            inc[fill[v]] = 3 * t + i
            fill[v] += 1
    nb = np.full((ng, 3), -1, np.int64)
    for t in range(ng):
        for i in range(3):
            if nb[t, i] != -1:
                continue
            i0 = wv[t, i]
            i1 = wv[t, (i + 1) % 3]
            if start[i0 + 1] - start[i0] <= start[i1 + 1] - start[i1]:
                for k in range(start[i0], start[i0 + 1]):
                    t2 = inc[k] // 3
                    if t2 <= t:
                        continue
                    e = (inc[k] % 3 + 2) % 3  # edge (v[c-1], v[c]) must be (i1, i0)
                    if wv[t2, e] == i1 and nb[t2, e] == -1:
                        nb[t, i] = t2
                        nb[t2, e] = t
                        break
            else:
                for k in range(start[i1], start[i1 + 1]):
                    t2 = inc[k] // 3
                    if t2 <= t:
                        continue
                    e = inc[k] % 3  # edge (v[c], v[c+1]) must be (i1, i0)
                    if wv[t2, (e + 1) % 3] == i0 and nb[t2, e] == -1:
                        nb[t, i] = t2
                        nb[t2, e] = t
                        break
    return nb


@njit(cache=True, nogil=True)
def _groups(wv, nb, orient, gwa):
    """MikkTSpace's vertex groups: from each unassigned corner of a triangle with UV area, walk the triangles
    around its vertex through shared edges (left, then right, depth first) while the orientation matches.
    A triangle without UV area takes the orientation of the first group that reaches it. Updates orient."""
    ng = wv.shape[0]
    grp = np.full((ng, 3), -1, np.int64)
    g_rep = np.empty(3 * ng, np.int64)
    g_orient = np.empty(3 * ng, np.bool_)
    stack = np.empty(2 * 3 * ng + 4, np.int64)
    count = 0
    for t in range(ng):
        for i in range(3):
            if gwa[t] or grp[t, i] != -1:
                continue
            g = count
            count += 1
            rep = wv[t, i]
            go = orient[t]
            g_rep[g] = rep
            g_orient[g] = go
            grp[t, i] = g
            sp = 0
            stack[sp] = nb[t, (i + 2) % 3]  # right, visited after the left subtree
            stack[sp + 1] = nb[t, i]  # left
            sp += 2
            while sp > 0:
                sp -= 1
                tt = stack[sp]
                if tt < 0:
                    continue
                j = 0
                while j < 3 and wv[tt, j] != rep:
                    j += 1
                if j == 3 or grp[tt, j] != -1:
                    continue
                if gwa[tt] and grp[tt, 0] == -1 and grp[tt, 1] == -1 and grp[tt, 2] == -1:
                    orient[tt] = go
                if orient[tt] != go:
                    continue
                grp[tt, j] = g
                stack[sp] = nb[tt, (j + 2) % 3]
                stack[sp + 1] = nb[tt, j]
                sp += 2
    return grp, g_rep[:count].copy(), g_orient[:count].copy()


@njit(cache=True, nogil=True)
def _group_tangents(pos, nrm, wv, tang, gwa, grp, ngroups):
    """Sum per group of each triangle's tangent projected onto the corner's normal plane, weighted by the corner
    angle in that plane; normalised."""
    gt = np.zeros((ngroups, 3), np.float32)
    ng = wv.shape[0]
    lo = np.float32(-1.0)
    hi = np.float32(1.0)
    for t in range(ng):
        if gwa[t]:
            continue
        for i in range(3):
            g = grp[t, i]
            if g == -1:
                continue
            a = wv[t, i]
            b = wv[t, (i + 1) % 3]
            c = wv[t, (i + 2) % 3]
            nx, ny, nz = nrm[a, 0], nrm[a, 1], nrm[a, 2]
            e1 = _project3(nx, ny, nz, pos[b, 0] - pos[a, 0], pos[b, 1] - pos[a, 1], pos[b, 2] - pos[a, 2])
            e2 = _project3(nx, ny, nz, pos[c, 0] - pos[a, 0], pos[c, 1] - pos[a, 1], pos[c, 2] - pos[a, 2])
            cos = e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]
            cos = min(max(cos, lo), hi)
            w = _fast_acosf(cos)
            p = _project3(nx, ny, nz, tang[t, 0], tang[t, 1], tang[t, 2])
            gt[g, 0] += p[0] * w
            gt[g, 1] += p[1] * w
            gt[g, 2] += p[2] * w
    for g in range(ngroups):
        gt[g, 0], gt[g, 1], gt[g, 2] = _normalize3(gt[g, 0], gt[g, 1], gt[g, 2])
    return gt


@njit(cache=True, nogil=True)
def _mikk_core(p32, p_bits, tris, uv32, nrm32, uv_bits, nrm_bits, face_off, slot_corner):
    """Slot tangents (S,3) float32 and orientations (S,) for the faces given by face_off / slot_corner."""
    nslots = slot_corner.shape[0]
    pos = np.empty((nslots, 3), np.float32)
    nrm = np.empty((nslots, 3), np.float32)
    uv = np.empty((nslots, 2), np.float32)
    n_bits = np.empty((nslots, 3), np.uint32)
    u_bits = np.empty((nslots, 2), np.uint32)
    slot_vertex = np.empty(nslots, np.int64)
    for s in range(nslots):
        t = slot_corner[s] // 3
        k = slot_corner[s] - 3 * t
        v = tris[t, k]
        slot_vertex[s] = v
        for j in range(3):
            pos[s, j] = p32[v, j]
            nrm[s, j] = nrm32[t, k, j]
            n_bits[s, j] = nrm_bits[t, k, j]
        for j in range(2):
            uv[s, j] = uv32[t, k, j]
            u_bits[s, j] = uv_bits[t, k, j]
    rep = _weld_slots(p_bits, slot_vertex, n_bits, u_bits)
    tv, tface = _initial_triangles(pos, uv, face_off)
    nt = tv.shape[0]
    wv = np.empty_like(tv)
    for t in range(nt):
        for i in range(3):
            wv[t, i] = rep[tv[t, i]]

    # Degenerate triangles (two equal positions) go last, in order; a quad with one of them is marked.
    degen = np.zeros(nt, np.bool_)
    for t in range(nt):
        a, b, c = wv[t, 0], wv[t, 1], wv[t, 2]
        pab = pos[a, 0] == pos[b, 0] and pos[a, 1] == pos[b, 1] and pos[a, 2] == pos[b, 2]
        pac = pos[a, 0] == pos[c, 0] and pos[a, 1] == pos[c, 1] and pos[a, 2] == pos[c, 2]
        pbc = pos[b, 0] == pos[c, 0] and pos[b, 1] == pos[c, 1] and pos[b, 2] == pos[c, 2]
        degen[t] = pab or pac or pbc
    quad_one_degen = np.zeros(nt, np.bool_)
    for t in range(nt - 1):
        if tface[t] == tface[t + 1] and degen[t] != degen[t + 1]:
            quad_one_degen[t] = True
            quad_one_degen[t + 1] = True
    order = np.concatenate((np.flatnonzero(~degen), np.flatnonzero(degen)))
    ng = nt - int(degen.sum())
    wv = wv[order]
    tv = tv[order]
    tface = tface[order]
    quad_one_degen = quad_one_degen[order]

    ts = np.zeros((nslots, 3), np.float32)
    ts[:, 0] = 1.0
    ts_orient = np.zeros(nslots, np.bool_)
    if ng == 0:
        return ts, ts_orient

    good = wv[:ng]
    tang, orient, gwa = _triangle_frames(pos, uv, good, tface[:ng])
    nb = _neighbors(good, nslots)
    grp, g_rep, g_orient = _groups(good, nb, orient, gwa)
    gt = _group_tangents(pos, nrm, good, tang, gwa, grp, g_rep.shape[0])

    counter = np.zeros(nslots, np.int64)
    for t in range(ng):
        for i in range(3):
            g = grp[t, i]
            if g == -1:
                continue
            s = tv[t, i]
            if counter[s] == 0:
                ts[s, 0], ts[s, 1], ts[s, 2] = gt[g, 0], gt[g, 1], gt[g, 2]
            elif not (ts[s, 0] == gt[g, 0] and ts[s, 1] == gt[g, 1] and ts[s, 2] == gt[g, 2]):
                ts[s, 0], ts[s, 1], ts[s, 2] = _normalize3(
                    ts[s, 0] + gt[g, 0], ts[s, 1] + gt[g, 1], ts[s, 2] + gt[g, 2]
                )
            counter[s] += 1
            ts_orient[s] = g_orient[g]

    if ng < nt:
        # Degenerate triangles copy the space of the first good corner with the same welded vertex ...
        first = np.full(nslots, -1, np.int64)
        for t in range(ng):
            for i in range(3):
                if first[wv[t, i]] == -1:
                    first[wv[t, i]] = 3 * t + i
        for t in range(ng, nt):
            if quad_one_degen[t]:
                continue
            for i in range(3):
                e = first[wv[t, i]]
                if e == -1:
                    continue
                src = tv[e // 3, e % 3]
                dst = tv[t, i]
                ts[dst, 0], ts[dst, 1], ts[dst, 2] = ts[src, 0], ts[src, 1], ts[src, 2]
                ts_orient[dst] = ts_orient[src]
        # ... and the missing corner of a quad with one good triangle copies the good corner at its position.
        for t in range(ng):
            if not quad_one_degen[t]:
                continue
            o = face_off[tface[t]]
            flag = 0
            for i in range(3):
                flag |= 1 << (tv[t, i] - o)
            missing = 0
            if flag & 2 == 0:
                missing = 1
            elif flag & 4 == 0:
                missing = 2
            elif flag & 8 == 0:
                missing = 3
            dst = o + missing
            for i in range(3):
                src = tv[t, i]
                if pos[src, 0] == pos[dst, 0] and pos[src, 1] == pos[dst, 1] and pos[src, 2] == pos[dst, 2]:
                    ts[dst, 0], ts[dst, 1], ts[dst, 2] = ts[src, 0], ts[src, 1], ts[src, 2]
                    ts_orient[dst] = ts_orient[src]
                    break
    return ts, ts_orient
