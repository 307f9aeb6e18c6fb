"""FBX input (binary and ASCII, FBX 6 and 7) through ufbx's Python bindings (PyPI `ufbx`, extra `[fbx]`).

Why ufbx: the ufbx C library is the most complete and most actively maintained open FBX reader (every
binary and ASCII version, pivots, geometric transforms, unit and axis conversion done by the library), it has
no dependencies and ships as a manylinux wheel, so `pip install` is all CI needs. The alternatives looked at:
- `pyufbx` 0.0.7 (Cython bindings to the same C library, without the crash below): a source package only
  (every install compiles the 30k-line C file, minutes on CI), and its `load_file` takes no options, so unit
  and axis conversion would be ours to get right;
- assimp (Debian's libassimp5 / python3-pyassimp 5.2.5): an apt package outside the venv, an FBX importer
  that keeps the file's axes and units and splits pivots into helper nodes, and its own binary FBX writer
  writes files that neither it nor ufbx can read back (a bad block offset).

The bindings (`ufbx` 0.0.5) have a use-after-free: an element wrapper that is dropped and fetched again, or
that outlives its scene, crashes the interpreter (`s.meshes[0]` twice after the first one was freed is a
segfault). So the file is read in a child process (`python -m baker.io.fbx`) that touches each element once,
keeps every wrapper alive, writes plain arrays to an .npz and leaves with os._exit before any destructor
runs. A crash or hang of the child, on any file, is a MeshError, never a dead bake worker; it also keeps
the C parser's memory out of the baker's process. About 0.3 s per file.

What it reads: every mesh instance (a node with a mesh; invisible nodes skipped), in world space through
the node and geometric transforms, converted by ufbx to metres and Y up, right-handed (as OBJ, glTF and
USD are read); polygons fan-triangulated (a polygon's triangles share face_ids), holes and faces with
fewer than 3 corners dropped; UVs from the first UV set, or the one `uv_set` names or numbers; normals
where the file has them, turned by the inverse transpose; per-face materials by name; part names
(mesh_ids) from the node names. External files (textures, referenced files) are never opened.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from baker.errors import MeshError
from baker.io import _common
from baker.mesh import Material, Mesh

CHILD_TIMEOUT_S = 600
_KEEP: list = []  # the child's ufbx wrappers, never freed (module level: they outlive _extract's return)
MAX_TRIANGLES = 200_000_000


def _extract(src: str, out: str, uv_set: str | None) -> None:
    """In the child: read src with ufbx and write the instances' arrays to out (.npz) and out.json."""
    import ufbx

    keep = _KEEP  # every wrapper stays alive until os._exit: the bindings' use-after-free never triggers
    y_up = ufbx.CoordinateAxes(right=ufbx.CoordinateAxis.POSITIVE_X, up=ufbx.CoordinateAxis.POSITIVE_Y,
                               front=ufbx.CoordinateAxis.POSITIVE_Z)
    try:
        scene = ufbx.load_file(src, target_unit_meters=1.0, target_axes=y_up,
                               space_conversion=ufbx.SpaceConversion.MODIFY_GEOMETRY,
                               load_external_files=False, ignore_embedded=True, ignore_animation=True)
    except ufbx.UfbxError as exc:
        kind = type(exc).__name__.removesuffix("Error")
        words = "".join(" " + c.lower() if c.isupper() else c for c in kind).strip()
        msg = str(exc).strip()
        if not msg or msg == "Failed to load":  # what the bindings say for most parse errors
            msg = "ufbx rejects it as malformed (truncated, corrupt, or not an FBX file)"
        info = {"error": f"cannot read FBX file ({words}): {msg}" if words and words != "unknown"
                else f"cannot read FBX file: {msg}"}
        Path(out + ".json").write_text(json.dumps(info))
        return
    keep.append(scene)
    settings = scene.settings
    keep.append(settings)
    arrays: dict[str, np.ndarray] = {}
    parts = []
    meshes = list(scene.meshes)
    keep.extend(meshes)
    for mi, mesh in enumerate(meshes):
        faces = np.asarray(mesh.faces, np.int64).reshape(-1, 2)
        vp = mesh.vertex_position
        keep.append(vp)
        vpv, vpi = vp.values, vp.indices
        keep.extend((vpv, vpi))
        base = {"positions": np.asarray(vpv, np.float64).reshape(-1, 3),
                "position_index": np.asarray(vpi, np.int64), "faces": faces}
        holes = mesh.face_hole
        keep.append(holes)
        base["hole"] = np.asarray(holes, bool) if len(holes) else np.zeros(len(faces), bool)
        fm = mesh.face_material
        keep.append(fm)
        base["face_material"] = np.asarray(fm, np.int64) if len(fm) else np.zeros(len(faces), np.int64)
        mats = list(mesh.materials)
        keep.extend(mats)
        mat_names = [m.name for m in mats]
        sets = list(mesh.uv_sets)
        keep.extend(sets)
        set_names = [s.name for s in sets]
        chosen = None
        if uv_set is None:
            chosen = 0 if sets else None
        elif uv_set.isdigit():
            chosen = int(uv_set) if int(uv_set) < len(sets) else None
        elif uv_set in set_names:
            chosen = set_names.index(uv_set)
        if chosen is not None:
            uv = sets[chosen].vertex_uv
            keep.append(uv)
            if uv.exists:
                uvv, uvi = uv.values, uv.indices
                keep.extend((uvv, uvi))
                base["uv"] = np.asarray(uvv, np.float64).reshape(-1, 2)
                base["uv_index"] = np.asarray(uvi, np.int64)
        vn = mesh.vertex_normal
        keep.append(vn)
        if vn.exists:
            vnv, vni = vn.values, vn.indices
            keep.extend((vnv, vni))
            base["normal"] = np.asarray(vnv, np.float64).reshape(-1, 3)
            base["normal_index"] = np.asarray(vni, np.int64)
        for k, v in base.items():
            arrays[f"m{mi}_{k}"] = v
        instances = list(mesh.instances)
        keep.extend(instances)
        for node in instances:
            g = node.geometry_to_world
            keep.append(g)
            m = np.array([list(g.c0), list(g.c1), list(g.c2), list(g.c3)], np.float64).T  # 3x4, columns
            arrays[f"i{len(parts)}_matrix"] = m
            parts.append({"mesh": mi, "name": node.name or mesh.name or f"mesh{mi}", "visible": bool(node.visible),
                          "materials": mat_names, "uv_sets": set_names, "uv_chosen": chosen})
    np.savez(out, **arrays)
    Path(out + ".json").write_text(json.dumps({
        "parts": parts, "unit_meters": float(settings.original_unit_meters),
        "up": str(settings.original_axis_up.name) if hasattr(settings.original_axis_up, "name") else "",
    }))


def load_fbx(path: Path, label: str, *, require_uvs: bool = False, uv_set: str | int | None = None) -> Mesh:
    try:
        import ufbx  # noqa: F401  (the child imports it; fail here with the extra's name)
    except ImportError:
        raise MeshError("FBX input needs the ufbx package: pip install 'meshbake[fbx]'") from None
    try:
        with path.open("rb") as f:
            head = f.read(32)
    except OSError as exc:
        raise MeshError(f"{label}: cannot read file: {exc.strerror or exc}") from None
    if not head.strip():
        raise MeshError(f"{label}: the file is empty")
    with tempfile.TemporaryDirectory(prefix="meshbake-fbx-") as tmp:
        out = os.path.join(tmp, "mesh.npz")
        cmd = [sys.executable, "-m", "baker.io.fbx", str(path), out, "" if uv_set is None else str(uv_set)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in [str(Path(__file__).resolve().parents[2]),
                                                                      os.environ.get("PYTHONPATH", "")] if p))
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S, env=env)
        except subprocess.TimeoutExpired:
            raise MeshError(f"{label}: reading the FBX file took more than {CHILD_TIMEOUT_S} s") from None
        meta_path = Path(out + ".json")
        if r.returncode != 0 or not meta_path.exists():
            why = f"signal {-r.returncode}" if r.returncode < 0 else f"exit code {r.returncode}"
            raise MeshError(f"{label}: the FBX reader failed on this file ({why}); the file is malformed or "
                            "uses something ufbx does not read")
        meta = json.loads(meta_path.read_text())
        if "error" in meta:
            raise MeshError(f"{label}: {meta['error']}")
        with np.load(out) as z:
            arrays = {k: z[k] for k in z.files}
    return _assemble(path, label, arrays, meta, require_uvs=require_uvs, uv_set=uv_set)


def _assemble(path, label, arrays, meta, *, require_uvs, uv_set) -> Mesh:
    stats = {"format": "fbx", "warnings": [], "unit_meters": meta["unit_meters"], "up_axis": meta["up"]}
    positions, triangles, uvs, normals, face_ids, mesh_ids, material_ids = [], [], [], [], [], [], []
    mesh_names: list[str] = []
    materials: list[Material] = []
    material_index: dict[str, int] = {}
    offset = faces_before = total = ngons = skipped = 0
    for pi, part in enumerate(meta["parts"]):
        if not part["visible"]:
            skipped += 1
            continue
        mi = part["mesh"]
        what = f"mesh {part['name']!r}"
        a = {k[len(f"m{mi}_"):]: v for k, v in arrays.items() if k.startswith(f"m{mi}_")}
        faces, hole = a["faces"], a["hole"]
        counts = faces[:, 1]
        ok = (counts >= 3) & ~hole
        if not ok.any():
            skipped += 1
            continue
        if uv_set is not None and part["uv_chosen"] is None:
            listed = ", ".join(repr(n) for n in part["uv_sets"]) or "none"
            raise MeshError(f"{label}: {what} has no UV set {uv_set!r} (its UV sets: {listed})")
        first, counts = faces[ok, 0], counts[ok]
        poly = np.flatnonzero(ok)
        ntri = counts - 2
        tri_face = np.repeat(np.arange(len(counts)), ntri)
        k = np.arange(len(tri_face)) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
        c0 = first[tri_face]
        corner = np.stack([c0, c0 + k, c0 + k + 1], axis=1)  # indices into the mesh's face-vertex corners
        n_corners = len(a["position_index"])
        if corner.size and corner.max() >= n_corners:
            raise MeshError(f"{label}: {what}: a face refers to a corner that does not exist")
        m = arrays[f"i{pi}_matrix"]
        m3 = m[:, :3]
        det = float(np.linalg.det(m3))
        if det < 0:
            corner = corner[:, [0, 2, 1]]
        with np.errstate(invalid="ignore", over="ignore"):
            p = a["positions"] @ m3.T + m[:, 3]
        if not np.isfinite(p).all():
            bad = int((~np.isfinite(p).all(axis=1)).sum())
            raise MeshError(f"{label}: {what}: {bad:,} of {len(p):,} vertices have NaN or infinite coordinates")
        tri = a["position_index"][corner]
        if tri.size and (tri.min() < 0 or tri.max() >= len(p)):
            raise MeshError(f"{label}: {what}: a face refers to a vertex that does not exist")
        total += len(tri)
        if total > MAX_TRIANGLES:
            raise MeshError(f"{label}: the scene holds more than {MAX_TRIANGLES:,} triangles")
        ngons += int((counts > 3).sum())
        welded, remap = _common.weld(p)
        positions.append(welded)
        triangles.append(remap[tri] + offset)
        offset += len(welded)
        if "uv" in a:
            ui = a["uv_index"][corner]
            if ui.min() < 0 or ui.max() >= len(a["uv"]):
                raise MeshError(f"{label}: {what}: a UV index points past the UV values")
            uvs.append(a["uv"][ui])
        else:
            uvs.append(len(tri))
        if "normal" in a:
            ni = a["normal_index"][corner]
            if ni.min() < 0 or ni.max() >= len(a["normal"]):
                raise MeshError(f"{label}: {what}: a normal index points past the normal values")
            normal_m = np.linalg.inv(m3) if abs(det) > 0 else m3.T
            with np.errstate(invalid="ignore", over="ignore"):
                normals.append(a["normal"][ni] @ normal_m)  # row vectors: n' = n · M^-1 = (M^-T n)^T
        else:
            normals.append(len(tri))
        fm = a["face_material"][poly][tri_face]
        ids = np.empty(len(tri), np.int64)
        names = part["materials"]
        for j in np.unique(fm):
            nm = names[j] if 0 <= j < len(names) else "default"
            if nm not in material_index:
                material_index[nm] = len(materials)
                materials.append(Material(name=nm))
            ids[fm == j] = material_index[nm]
        material_ids.append(ids)
        face_ids.append(poly[tri_face] + faces_before)
        faces_before += len(faces)
        mesh_ids.append(np.full(len(tri), len(mesh_names), np.int64))
        mesh_names.append(part["name"])

    if not triangles:
        raise MeshError(f"{label}: the FBX file has no visible meshes with faces to bake")
    if skipped:
        stats["parts_skipped"] = skipped

    return _common.finish_parts(
        label, path, positions=positions, triangles=triangles, uvs=uvs, normals=normals, face_ids=face_ids,
        mesh_ids=mesh_ids, material_ids=material_ids, mesh_names=mesh_names, materials=materials, stats=stats,
        polygons=faces_before, ngons=ngons, require_uvs=require_uvs,
        no_uvs="the FBX meshes have no UV coordinates (no UV set)")


if __name__ == "__main__":  # the child process: python -m baker.io.fbx SRC OUT.npz [UV_SET]
    _extract(sys.argv[1], sys.argv[2], sys.argv[3] if len(sys.argv) > 3 and sys.argv[3] else None)
    sys.stdout.flush()
    os._exit(0)
