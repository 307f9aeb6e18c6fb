"""What every reader shares: the final validation that turns parsed arrays into a `Mesh`.

Readers hand over positions, triangles (indices into positions) and per-corner attributes; missing
corner normals are NaN. `finish` refuses non-finite coordinates, drops degenerate triangles,
counts zero-area UV triangles, fills normals and builds the Mesh with its stats.
"""
from __future__ import annotations

import math

import numpy as np

from baker.errors import MeshError
from baker.mesh import Material, Mesh, smooth_normals_cancelled

# A triangle whose corner-0 angle has a sine below this has zero area up to float64 rounding
# (exactly collinear corners, repeated corners), not merely a thin triangle.
ZERO_AREA_REL = 1e-12


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def weld(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly equal positions. Returns (unique positions in first-use order, old -> new index)."""
    n = len(positions)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    q = np.ascontiguousarray(positions, dtype=np.float64) + 0.0  # -0.0 becomes 0.0
    order = np.lexsort((q[:, 2], q[:, 1], q[:, 0]))  # stable: equal rows keep their input order
    s = np.take(q, order, axis=0)
    new_group = np.empty(n, bool)
    new_group[0] = True
    np.any(s[1:] != s[:-1], axis=1, out=new_group[1:])
    starts = np.flatnonzero(new_group)
    if len(starts) == n:
        return q, np.arange(n, dtype=np.int64)
    first = order[starts]  # each group's smallest input index, thanks to the stable sort
    by_first = np.argsort(first, kind="stable")
    rank = np.empty(len(starts), np.int64)
    rank[by_first] = np.arange(len(starts))
    remap = np.empty(n, np.int64)
    remap[order] = rank[np.cumsum(new_group) - 1]
    return np.take(q, first[by_first], axis=0), remap


MAX_COPIES = 8  # exact copies of one face that are kept as they are
_K1, _K2, _K3 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F), np.uint64(0x165667B19E3779F9)


def duplicates(triangles: np.ndarray, candidates: np.ndarray, corners=(), faces=()) -> np.ndarray | None:
    """Which triangles are copies, past the first, of a face listed more than MAX_COPIES times among `candidates`
    (a mask). A copy has the same three vertex indices in the same
    cyclic order, with the same per-corner values in `corners` ((T, 3, k) arrays or None: UVs, normals, colours)
    and the same per-triangle values in `faces` ((T,) arrays or None: part, material). A copy with the opposite
    winding, other UVs or another material is another face. None when there are none.

    A million copies of one triangle are a 14 MB OBJ that the voxel grid lists a million times in every voxel the
    triangle touches: the bake would run for hours. Keys are a hash of the canonical rotation; equal keys are
    confirmed on the indices and the corner values, so a collision can only keep a duplicate, never drop a face.
    """
    idx = np.flatnonzero(candidates)
    if len(idx) < 2:
        return None
    a, b, c = (triangles[idx, k].astype(np.int64) for k in range(3))
    lead_a = (a <= b) & (a <= c)  # rotate so that the smallest index leads; the winding is kept
    lead_b = ~lead_a & (b <= c)
    t = np.empty((len(idx), 3), np.int64)
    t[:, 0] = np.where(lead_a, a, np.where(lead_b, b, c))
    t[:, 1] = np.where(lead_a, b, np.where(lead_b, c, a))
    t[:, 2] = np.where(lead_a, c, np.where(lead_b, a, b))
    shift = np.where(lead_a, 0, np.where(lead_b, 1, 2))
    del a, b, c, lead_a, lead_b
    u = t.view(np.uint64)
    key = u[:, 0] * _K1 ^ u[:, 1] * _K2 ^ u[:, 2] * _K3  # wraps modulo 2**64
    order = np.argsort(key)
    ks = key[order]
    pos = np.flatnonzero(ks[1:] == ks[:-1])
    if len(pos) == 0:
        return None
    i, j = order[pos], order[pos + 1]
    equal = (t[i] == t[j]).all(axis=1)  # the same key and the same triangle
    turn = np.arange(3)
    for values in corners:
        if values is None:
            continue
        vi = values[idx[i][:, None], (shift[i][:, None] + turn) % 3]
        vj = values[idx[j][:, None], (shift[j][:, None] + turn) % 3]
        with np.errstate(invalid="ignore"):
            equal &= ((vi == vj) | (np.isnan(vi) & np.isnan(vj))).reshape(len(pos), -1).all(axis=1)
    for values in faces:
        if values is not None:
            equal &= values[idx[i]] == values[idx[j]]
    pos = pos[equal]
    if len(pos) == 0:
        return None
    # runs of one face in the sorted order: of a face listed more than MAX_COPIES times, keep the copy that comes
    # first in the file and drop the others (a face doubled by an exporter is left alone)
    cont = np.zeros(len(order), bool)
    cont[pos + 1] = True
    run = np.cumsum(~cont) - 1
    starts = np.flatnonzero(~cont)
    many = np.diff(np.r_[starts, len(order)]) > MAX_COPIES
    if not many.any():
        return None
    keep = np.minimum.reduceat(order, starts)[run]
    out = np.zeros(len(triangles), bool)
    out[idx[order[(order != keep) & many[run]]]] = True
    return out


def finish(
    label: str,
    *,
    positions: np.ndarray,
    triangles: np.ndarray,
    corner_uvs: np.ndarray | None = None,
    corner_normals: np.ndarray | None = None,
    corner_colors: np.ndarray | None = None,
    face_ids: np.ndarray | None = None,
    mesh_ids: np.ndarray | None = None,
    material_ids: np.ndarray | None = None,
    mesh_names: list[str] | None = None,
    materials: list[Material] | None = None,
    source: str = "",
    stats: dict | None = None,
    require_uvs: bool = False,
    uv_missing: int = 0,
) -> Mesh:
    """Validate, clean and assemble. `uv_missing` counts triangles that had no UVs in a mesh that has some."""
    stats = dict(stats or {})
    warnings_ = stats.setdefault("warnings", [])
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles).reshape(-1, 3)

    if not np.isfinite(positions).all():
        k = int((~np.isfinite(positions).all(axis=1)).sum())
        raise MeshError(
            f"{label}: {k:,} of {len(positions):,} vertices have NaN or infinite coordinates"
        )
    if len(triangles) == 0:
        raise MeshError(f"{label}: the file has no triangles (no faces to bake)")
    if len(positions) >= 2**31:
        raise MeshError(f"{label}: {len(positions):,} vertices is more than the 2**31 the baker indexes")
    if triangles.min() < 0 or triangles.max() >= len(positions):  # readers check; this is a backstop
        raise MeshError(f"{label}: a triangle refers to a vertex that does not exist")

    # degenerate triangles: zero area, which includes repeated indices (a zero-length edge).
    # |n| = |e1| |e2| sin(angle at corner 0): zero up to rounding means the corners are collinear
    # The same pass puts the faces in hash buckets: only faces in a bucket of more than MAX_COPIES can be copies
    # that `duplicates` drops, and most meshes have none, so its sort runs on few faces or none.
    from baker._mesh_kernels import face_check_kernel

    bits = int(min(26, max(12, math.ceil(math.log2(len(triangles))) + 2)))  # about 4 buckets per face
    n, drop, crowded = face_check_kernel(np.ascontiguousarray(positions), np.ascontiguousarray(triangles, np.int64),
                                         ZERO_AREA_REL**2, MAX_COPIES, bits)
    dropped = int(drop.sum())
    stats["degenerate_dropped"] = dropped
    if dropped:
        warnings_.append(f"{dropped:,} degenerate triangles (zero area or repeated vertices) dropped")
        if dropped == len(triangles):
            raise MeshError(f"{label}: all {dropped:,} triangles are degenerate (zero area); nothing to bake")
    dup = duplicates(triangles, crowded, (corner_uvs, corner_normals, corner_colors), (mesh_ids, material_ids))
    duplicated = int(dup.sum()) if dup is not None else 0
    stats["duplicates_dropped"] = duplicated
    if duplicated:
        warnings_.append(f"{duplicated:,} duplicate triangles dropped (faces listed more than {MAX_COPIES} times "
                         "over, the same vertices in the same order)")
        drop |= dup
    if dropped or duplicated:
        keep = ~drop
        triangles = triangles[keep]
        n = n[keep]
        corner_uvs = None if corner_uvs is None else corner_uvs[keep]
        corner_normals = None if corner_normals is None else corner_normals[keep]
        corner_colors = None if corner_colors is None else corner_colors[keep]
        face_ids = None if face_ids is None else face_ids[keep]
        mesh_ids = None if mesh_ids is None else mesh_ids[keep]
        material_ids = None if material_ids is None else material_ids[keep]
    T = len(triangles)

    # UVs
    if corner_uvs is None:
        if require_uvs:
            raise MeshError(
                f"{label}: the file has no UV coordinates (vt in OBJ, TEXCOORD_0 in glTF); "
                "the low-poly mesh needs UVs to bake into. Unwrap it and export again."
            )
        stats["zero_uv_area"] = 0
    else:
        corner_uvs = np.asarray(corner_uvs, dtype=np.float64).reshape(T, 3, 2)
        if not np.isfinite(corner_uvs).all():
            bad = ~np.isfinite(corner_uvs).all(axis=(1, 2))
            raise MeshError(f"{label}: {int(bad.sum()):,} triangles have NaN or infinite UV coordinates")
        if uv_missing and require_uvs:
            raise MeshError(
                f"{label}: {uv_missing:,} faces have no UV coordinates; the low-poly mesh needs UVs on "
                "every face to bake into"
            )
        u = corner_uvs[:, :, 0]
        v = corner_uvs[:, :, 1]
        au, av = u[:, 1] - u[:, 0], v[:, 1] - v[:, 0]
        bu, bv = u[:, 2] - u[:, 0], v[:, 2] - v[:, 0]
        cu, cv = bu - au, bv - av
        area2 = np.abs(au * bv - av * bu)
        longest_uv = np.maximum(np.maximum(au * au + av * av, bu * bu + bv * bv), cu * cu + cv * cv)
        stats["zero_uv_area"] = int(np.count_nonzero(area2 <= ZERO_AREA_REL * longest_uv))
    if uv_missing:
        warnings_.append(f"{uv_missing:,} faces have no UVs; their UVs were set to (0, 0)")
    stats["uv_missing"] = int(uv_missing)

    # normals: the file's where usable, else smooth; a smooth normal that cancels out falls back to the face's
    replaced = 0
    if corner_normals is not None:
        cn = np.array(corner_normals, dtype=np.float32).reshape(T, 3, 3)  # a copy: normalised in place
        with np.errstate(over="ignore", invalid="ignore"):
            l2 = np.einsum("tci,tci->tc", cn, cn)
            usable = np.isfinite(l2) & (l2 > 1e-30)
        if usable.all():
            cn /= np.sqrt(l2)[..., None]
            stats["normals"] = "file"
        else:
            absent = np.isnan(cn[..., 0])  # readers mark corners without a normal with NaN
            with np.errstate(invalid="ignore"):
                cn /= np.sqrt(np.where(usable, l2, 1.0))[..., None]
            smooth = _smooth(positions, triangles, n)
            cn[~usable] = smooth[~usable]
            replaced = int((~absent & ~usable).sum())
            stats["normals"] = "computed" if absent.all() else "mixed"
        normals = cn
    else:
        normals = _smooth(positions, triangles, n)
        stats["normals"] = "computed"
    stats["normals_replaced"] = replaced
    if replaced:
        warnings_.append(f"{replaced:,} zero or invalid normals in the file replaced by smooth normals")

    if corner_colors is not None:
        corner_colors = np.asarray(corner_colors, dtype=np.float32).reshape(T, 3, 4)
        if not np.isfinite(corner_colors).all():
            raise MeshError(f"{label}: vertex colors contain NaN or infinite values")

    stats["vertices"] = len(positions)
    stats["triangles"] = T
    return Mesh(
        positions=positions,
        triangles=triangles.astype(np.int32),
        corner_normals=normals,
        corner_uvs=corner_uvs,
        corner_colors=corner_colors,
        face_ids=None if face_ids is None else np.asarray(face_ids, np.int32),
        mesh_ids=None if mesh_ids is None else np.asarray(mesh_ids, np.int32),
        material_ids=None if material_ids is None else np.asarray(material_ids, np.int32),
        mesh_names=list(mesh_names) if mesh_names else ["mesh"],
        materials=list(materials) if materials else [Material()],
        source=source,
        stats=stats,
    )


def _smooth(positions: np.ndarray, triangles: np.ndarray, face_n: np.ndarray) -> np.ndarray:
    """baker.mesh.smooth_normals (float32), with the face normal where the smooth one cancels to zero."""
    sm, zero = smooth_normals_cancelled(positions, triangles, face_n)  # the kernel's mask: no (T, 3, 3) pass
    if zero.any():
        t = np.flatnonzero(zero.any(axis=1))
        fn = face_n[t] / np.sqrt(rowdot(face_n[t], face_n[t]))[:, None]
        sub = sm[t]
        sub[zero[t]] = np.broadcast_to(fn[:, None, :], sub.shape)[zero[t]]
        sm[t] = sub
    return sm


def finish_parts(label: str, path, *, positions: list, triangles: list, uvs: list, normals: list, face_ids: list,
                 mesh_ids: list, material_ids: list, mesh_names: list[str], materials: list[Material],
                 stats: dict, polygons: int, ngons: int, require_uvs: bool, no_uvs: str) -> Mesh:
    """finish() for a reader that gathers its meshes part by part (FBX, USD): per-part arrays are joined, and a
    part without UVs or normals is given as its corner count (UVs 0, normals NaN: recomputed by finish).
    no_uvs: what the file lacks, for the error when require_uvs and no part has UVs."""

    def corners(parts, width, fill):
        return np.concatenate([x.astype(np.float64) if isinstance(x, np.ndarray)
                               else np.full((x, 3, width), fill) for x in parts])

    corner_uvs = corner_normals = None
    uv_missing = 0
    if any(isinstance(x, np.ndarray) for x in uvs):
        corner_uvs = corners(uvs, 2, 0.0)
        uv_missing = int(sum(x for x in uvs if not isinstance(x, np.ndarray)))
    elif require_uvs:
        raise MeshError(f"{label}: {no_uvs}; the low-poly mesh needs UVs to bake into. Unwrap it and export again.")
    if any(isinstance(x, np.ndarray) for x in normals):
        corner_normals = corners(normals, 3, np.nan)
    stats["polygons"] = polygons
    stats["ngons_triangulated"] = ngons
    return finish(label, positions=np.concatenate(positions), triangles=np.concatenate(triangles),
                  corner_uvs=corner_uvs, corner_normals=corner_normals, face_ids=np.concatenate(face_ids),
                  mesh_ids=np.concatenate(mesh_ids), material_ids=np.concatenate(material_ids),
                  mesh_names=mesh_names, materials=materials, source=str(path), stats=stats,
                  require_uvs=require_uvs, uv_missing=uv_missing)
