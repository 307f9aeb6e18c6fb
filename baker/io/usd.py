"""USD input (.usd, .usda, .usdc, .usdz) through Pixar's `usd-core` (the `pxr` package, extra `[usd]`).

`usd-core` is the reference implementation: it is the only reader that composes a stage (sublayers,
references, variants, instancing) the way every DCC does, and it opens all four file kinds,
.usdz packages included. It is imported only when a USD file is read.

What it reads, at the stage's earliest time code:
- every `UsdGeom.Mesh` under the default traversal (instance proxies included; prims that are
  invisible or whose purpose is guide/proxy are skipped), moved to world space by its xforms;
- units and axes: a stage that authors metersPerUnit is scaled to meters, and a Z-up stage is turned
  to Y-up (x, y, z) -> (x, z, -y), so that USD meshes line up with OBJ, glTF and FBX ones (meters, Y up);
- faceVertexCounts / faceVertexIndices, polygons fan-triangulated (a polygon's triangles share a
  face_ids value), holeIndices dropped, orientation "leftHanded" wound back to right-handed;
- UVs: the `st` primvar, else the first texCoord2f primvar; `uv_set` picks another by name or by index
  among the mesh's texCoord primvars; constant, uniform, vertex, varying or faceVarying, indexed or not;
- normals: `primvars:normals`, else the `normals` attribute (vertex, varying, faceVarying or uniform),
  turned by the inverse transpose of the world matrix; a mesh whose subdivisionScheme is not "none"
  is baked as its control mesh with smooth normals (USD ignores authored normals on subdivision
  surfaces), with a warning;
- materials: the material bound to each `materialBind` GeomSubset, else to the mesh; the
  UsdPreviewSurface constants diffuseColor, metallic, roughness, emissiveColor and opacity;
- part names (mesh_ids): each mesh prim's name.
A stage whose composition reads a layer outside the file's folder is refused, as OBJ and glTF refuse
paths that leave it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from baker.errors import MeshError
from baker.io import _common
from baker.mesh import Material, Mesh

MAX_TRIANGLES = 200_000_000


def _import_pxr():
    try:
        from pxr import Sdf, Tf, Usd, UsdGeom, UsdShade  # noqa: F401
    except ImportError:
        raise MeshError(
            "USD input needs the usd-core package: pip install 'meshbake[usd]'"
        ) from None
    return Usd, UsdGeom, UsdShade, Sdf, Tf


def _inside(folder: Path, real: str) -> bool:
    if not real:
        return True  # anonymous or in-memory layers
    if "[" in real and real.endswith("]"):
        real = real[: real.index("[")]  # a layer inside a .usdz package: the package's path
    try:
        Path(real).resolve().relative_to(folder)
        return True
    except ValueError:
        return False


def _material(prim, UsdShade) -> Material:
    m = Material(name=prim.GetName())
    surface = UsdShade.Material(prim).ComputeSurfaceSource()[0]
    if not surface or surface.GetIdAttr().Get() != "UsdPreviewSurface":
        return m

    def const(name):
        inp = surface.GetInput(name)
        if not inp or inp.HasConnectedSource():
            return None
        return inp.Get()

    c = const("diffuseColor")
    if c is not None:
        m.base_color = (float(c[0]), float(c[1]), float(c[2]), 1.0)
    for key, attr in (("metallic", "metallic"), ("roughness", "roughness"), ("opacity", "opacity")):
        v = const(key)
        if v is not None:
            setattr(m, attr, float(v))
    e = const("emissiveColor")
    if e is not None:
        m.emissive = (float(e[0]), float(e[1]), float(e[2]))
    return m


def _per_corner(values, interp, counts, corner_vertex, label, what):
    """Per-polygon-corner values (C, k) from a primvar's flattened values, or None with a reason."""
    n_faces, n_corners = len(counts), len(corner_vertex)
    if interp == "faceVarying":
        need = n_corners
    elif interp in ("vertex", "varying"):
        need = int(corner_vertex.max()) + 1 if n_corners else 0
    elif interp == "uniform":
        need = n_faces
    elif interp == "constant":
        need = 1
    else:
        raise MeshError(f"{label}: {what} has unknown interpolation {interp!r}")
    if len(values) < need:
        raise MeshError(f"{label}: {what} has {len(values):,} values, its {interp} interpolation needs {need:,}")
    if interp == "faceVarying":
        return values[:n_corners]
    if interp in ("vertex", "varying"):
        return values[corner_vertex]
    if interp == "uniform":
        return np.repeat(values[:n_faces], counts, axis=0)
    return np.repeat(values[:1], n_corners, axis=0)


def _uv_primvar(api, UsdGeom, Sdf, uv_set):
    """The UV primvar to read and the names of all texCoord primvars of the mesh."""
    texcoords = [p for p in api.GetPrimvars()
                 if p.HasValue() and p.GetTypeName() in (Sdf.ValueTypeNames.TexCoord2fArray,
                                                         Sdf.ValueTypeNames.TexCoord2dArray,
                                                         Sdf.ValueTypeNames.TexCoord2hArray,
                                                         Sdf.ValueTypeNames.Float2Array,
                                                         Sdf.ValueTypeNames.Double2Array)]
    names = [p.GetPrimvarName() for p in texcoords]
    if uv_set is None:
        st = api.GetPrimvar("st")
        if st and st.HasValue():
            return st, names
        role = [p for p in texcoords if p.GetTypeName().role == "TextureCoordinate"]
        return (role[0] if role else None), names
    if isinstance(uv_set, int) or (isinstance(uv_set, str) and uv_set.isdigit()):
        i = int(uv_set)
        return (texcoords[i] if 0 <= i < len(texcoords) else None), names
    pv = api.GetPrimvar(uv_set)
    return (pv if pv and pv.HasValue() else None), names


def load_usd(path: Path, label: str, *, require_uvs: bool = False, uv_set: str | int | None = None) -> Mesh:
    Usd, UsdGeom, UsdShade, Sdf, Tf = _import_pxr()
    folder = path.resolve().parent
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        first = str(exc).strip().splitlines()
        raise MeshError(f"{label}: cannot read USD file: {first[-1] if first else 'malformed'}") from None
    if stage is None:
        raise MeshError(f"{label}: cannot read USD file")
    for layer in stage.GetUsedLayers():
        if layer.anonymous:
            continue
        if not _inside(folder, layer.realPath):
            raise MeshError(f"{label}: the stage reads the layer {layer.identifier!r} from outside the file's "
                            "folder; meshbake does not follow such paths")

    time = Usd.TimeCode.EarliestTime()
    xcache = UsdGeom.XformCache(time)
    bbox_purposes = {UsdGeom.Tokens.default_, UsdGeom.Tokens.render}
    scale = UsdGeom.GetStageMetersPerUnit(stage) if UsdGeom.StageHasAuthoredMetersPerUnit(stage) else 1.0
    to_y_up = np.eye(4)
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        to_y_up[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # row vectors: (x, y, z) -> (x, z, -y)
    stage_m = to_y_up * scale  # columns act on homogeneous rows; the scale on the w row is undone below
    stage_m[3, 3] = 1.0

    stats = {"format": "usd", "warnings": [], "up_axis": str(UsdGeom.GetStageUpAxis(stage)),
             "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage))}
    positions, triangles, uvs, normals, face_ids, mesh_ids, material_ids = [], [], [], [], [], [], []
    mesh_names: list[str] = []
    materials: list[Material] = []
    material_index: dict[str, int] = {}
    default_material = None
    offset = faces_before = 0
    total_tris = 0
    ngons = 0
    skipped = 0

    def material_id(mat_prim) -> int:
        nonlocal default_material
        if not mat_prim:
            if default_material is None:
                default_material = len(materials)
                materials.append(Material(name="default"))
            return default_material
        key = str(mat_prim.GetPath())
        if key not in material_index:
            material_index[key] = len(materials)
            materials.append(_material(mat_prim, UsdShade))
        return material_index[key]

    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible or img.ComputePurpose() not in bbox_purposes:
            skipped += 1
            continue
        what = f"mesh {prim.GetPath()}"
        points = mesh.GetPointsAttr().Get(time)
        counts = mesh.GetFaceVertexCountsAttr().Get(time)
        indices = mesh.GetFaceVertexIndicesAttr().Get(time)
        if points is None or counts is None or indices is None or len(points) == 0 or len(counts) == 0:
            stats["warnings"].append(f"{what} has no points or faces; skipped")
            skipped += 1
            continue
        p = np.asarray(points, np.float64).reshape(-1, 3)
        counts = np.asarray(counts, np.int64)
        corner_vertex = np.asarray(indices, np.int64)
        if counts.min() < 3:
            raise MeshError(f"{label}: {what} has a face with fewer than 3 corners")
        if counts.sum() != len(corner_vertex):
            raise MeshError(f"{label}: {what}: faceVertexCounts add up to {int(counts.sum()):,} corners, "
                            f"faceVertexIndices has {len(corner_vertex):,}")
        if corner_vertex.min() < 0 or corner_vertex.max() >= len(p):
            raise MeshError(f"{label}: {what}: a face refers to a point that does not exist")
        F = len(counts)

        world = np.asarray(xcache.GetLocalToWorldTransform(prim), np.float64) @ stage_m  # row-vector matrices
        with np.errstate(invalid="ignore", over="ignore"):
            p = p @ world[:3, :3] + world[3, :3]
        m3 = world[:3, :3]
        det = float(np.linalg.det(m3))
        normal_m = np.linalg.inv(m3).T if abs(det) > 0 else m3
        flip = (mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded) != (det < 0)

        # fan triangulation over polygon corners
        ntri = counts - 2
        face_of_tri = np.repeat(np.arange(F, dtype=np.int64), ntri)
        first = np.cumsum(counts) - counts
        k = np.arange(len(face_of_tri), dtype=np.int64) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
        c0 = first[face_of_tri]
        tri_corner = np.stack([c0, c0 + k, c0 + k + 1], axis=1)
        if flip:
            tri_corner = tri_corner[:, [0, 2, 1]]
        holes = mesh.GetHoleIndicesAttr().Get(time)
        keep = None
        if holes is not None and len(holes):
            keep = ~np.isin(face_of_tri, np.asarray(holes, np.int64))
            tri_corner, face_of_tri = tri_corner[keep], face_of_tri[keep]
        ngons += int((counts > 3).sum())
        total_tris += len(tri_corner)
        if total_tris > MAX_TRIANGLES:
            raise MeshError(f"{label}: the stage holds more than {MAX_TRIANGLES:,} triangles")

        api = UsdGeom.PrimvarsAPI(prim)
        pv, names = _uv_primvar(api, UsdGeom, Sdf, uv_set)
        uv = None
        if pv is not None:
            flat = pv.ComputeFlattened(time)
            if flat is not None:
                vals = np.asarray(flat, np.float64).reshape(-1, 2)
                uv = _per_corner(vals, pv.GetInterpolation(), counts, corner_vertex, label,
                                 f"{what} primvar {pv.GetPrimvarName()!r}")[tri_corner]
        elif uv_set is not None:
            listed = ", ".join(repr(n) for n in names) or "none"
            raise MeshError(f"{label}: {what} has no UV set {uv_set!r} (its texture coordinate primvars: {listed})")

        nrm = None
        scheme = mesh.GetSubdivisionSchemeAttr().Get(time)
        npv = api.GetPrimvar("normals")
        if npv and npv.HasValue():
            n_vals, n_interp = npv.ComputeFlattened(time), npv.GetInterpolation()
        else:
            n_vals, n_interp = mesh.GetNormalsAttr().Get(time), mesh.GetNormalsInterpolation()
        if n_vals is not None and len(n_vals):
            if scheme not in (None, UsdGeom.Tokens.none):
                stats["warnings"].append(f"{what} is a {scheme} subdivision surface: its control mesh is baked, "
                                         "with smooth normals")
            else:
                vals = np.asarray(n_vals, np.float64).reshape(-1, 3)
                nrm = _per_corner(vals, n_interp, counts, corner_vertex, label, f"{what} normals")[tri_corner]
                with np.errstate(invalid="ignore", over="ignore"):
                    nrm = nrm @ normal_m  # row vectors: n' = n · (M^-1)^T

        # materials: subsets first, then the mesh's own binding
        mat_of_face = np.full(F, -1, np.int64)
        for subset in UsdGeom.Subset.GetGeomSubsets(mesh, UsdGeom.Tokens.face, "materialBind"):
            idx = subset.GetIndicesAttr().Get(time)
            if idx is None or not len(idx):
                continue
            idx = np.asarray(idx, np.int64)
            if idx.min() < 0 or idx.max() >= F:
                raise MeshError(f"{label}: subset {subset.GetPath()} lists a face that does not exist")
            bound = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
            mat_of_face[idx] = material_id(bound.GetPrim() if bound else None)
        if (mat_of_face < 0).any():
            bound = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
            mat_of_face[mat_of_face < 0] = material_id(bound.GetPrim() if bound else None)

        if not np.isfinite(p).all():
            bad = int((~np.isfinite(p).all(axis=1)).sum())
            raise MeshError(f"{label}: {what}: {bad:,} of {len(p):,} points have NaN or infinite coordinates")
        welded, remap = _common.weld(p)
        positions.append(welded)
        triangles.append(remap[corner_vertex[tri_corner]] + offset)
        offset += len(welded)
        uvs.append(uv if uv is not None else len(tri_corner))
        normals.append(nrm if nrm is not None else len(tri_corner))
        face_ids.append(face_of_tri + faces_before)
        faces_before += F
        mesh_ids.append(np.full(len(tri_corner), len(mesh_names), np.int64))
        mesh_names.append(prim.GetName())
        material_ids.append(mat_of_face[face_of_tri])

    if not triangles:
        raise MeshError(f"{label}: the USD stage has no meshes with faces (UsdGeom.Mesh prims) to bake")
    if skipped:
        stats["parts_skipped"] = skipped

    return _common.finish_parts(
        label, path, positions=positions, triangles=triangles, uvs=uvs, normals=normals, face_ids=face_ids,
        mesh_ids=mesh_ids, material_ids=material_ids, mesh_names=mesh_names, materials=materials, stats=stats,
        polygons=faces_before, ngons=ngons, require_uvs=require_uvs,
        no_uvs="the USD meshes have no UV coordinates (a texCoord2f primvar such as primvars:st)")
