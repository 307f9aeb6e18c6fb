"""Small FBX and USD files written here, for the service's tests and the hostile corpus: ASCII FBX 7.4 of given
geometry (each model its own, or instances of one), USD stages of mesh prims, a stage that instances one mesh
2^k times, and .usdz packages. Only usd_parts needs usd-core; the rest is text and bytes."""
from __future__ import annotations

import io
import struct
import zipfile

import numpy as np

# The smallest header ufbx reads as FBX 7.4: Y up, right-handed, in metres (UnitScaleFactor 100 cm).
FBX_HEAD = """; FBX 7.4.0 project file
FBXHeaderExtension:  {
    FBXHeaderVersion: 1003
    FBXVersion: 7400
}
GlobalSettings:  {
    Version: 1000
    Properties70:  {
        P: "UpAxis", "int", "Integer", "",1
        P: "UpAxisSign", "int", "Integer", "",1
        P: "FrontAxis", "int", "Integer", "",2
        P: "FrontAxisSign", "int", "Integer", "",1
        P: "CoordAxis", "int", "Integer", "",0
        P: "CoordAxisSign", "int", "Integer", "",1
        P: "UnitScaleFactor", "double", "Number", "",100
    }
}
"""


def _numbers(values) -> str:
    return ",".join("%.17g" % v for v in np.asarray(values, np.float64).ravel())


def fbx_text(geometries: dict, models: list) -> bytes:
    """geometries {key: (positions (V, 3), triangles (T, 3), corner_uvs (T, 3, 2) or None)}; models [(name, key)]:
    models that share a key are instances of one geometry. No normals: the loader computes them."""
    ids = {key: 1000 + k for k, key in enumerate(geometries)}
    objects, links = [], []
    for key, (p, tri, uv) in geometries.items():
        idx = np.asarray(tri, np.int64).copy()
        idx[:, 2] = -idx[:, 2] - 1  # a polygon's last corner is written as -(i + 1)
        objects += [f'    Geometry: {ids[key]}, "Geometry::{key}", "Mesh" {{',
                    f"        Vertices: *{np.size(p)} {{", f"            a: {_numbers(p)}", "        }",
                    f"        PolygonVertexIndex: *{idx.size} {{", "            a: " + ",".join(map(str, idx.ravel())),
                    "        }", "        GeometryVersion: 124"]
        if uv is not None:
            objects += ["        LayerElementUV: 0 {", "            Version: 101", '            Name: "map1"',
                        '            MappingInformationType: "ByPolygonVertex"',
                        '            ReferenceInformationType: "Direct"', f"            UV: *{np.size(uv)} {{",
                        f"                a: {_numbers(uv)}", "            }", "        }",
                        "        Layer: 0 {", "            Version: 100", "            LayerElement:  {",
                        '                Type: "LayerElementUV"', "                TypedIndex: 0", "            }",
                        "        }"]
        objects.append("    }")
    for k, (name, key) in enumerate(models):
        objects += [f'    Model: {5000 + k}, "Model::{name}", "Mesh" {{', "        Version: 232", "    }"]
        links += [f'    C: "OO",{5000 + k},0', f'    C: "OO",{ids[key]},{5000 + k}']
    text = FBX_HEAD + "Objects:  {\n" + "\n".join(objects) + "\n}\nConnections:  {\n" + "\n".join(links) + "\n}\n"
    return text.encode()


def grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid of quads over the unit square (z = 0), as 2 n^2 triangles."""
    ij = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1)), -1).reshape(-1, 2)
    p = np.c_[ij / n, np.zeros(len(ij))]
    a = (np.arange(n)[None, :] + (n + 1) * np.arange(n)[:, None]).ravel()
    return p, np.concatenate([np.c_[a, a + 1, a + n + 2], np.c_[a, a + n + 2, a + n + 1]])


def usda_mesh(name: str, p, tri, *, indent: str = "", uvs: bool = False) -> list[str]:
    lines = [f'{indent}def Mesh "{name}" {{',
             f"{indent}  point3f[] points = [" + ", ".join("(%.9g,%.9g,%.9g)" % tuple(v) for v in p) + "]",
             f"{indent}  int[] faceVertexCounts = [{', '.join(['3'] * len(tri))}]",
             f"{indent}  int[] faceVertexIndices = [{', '.join(map(str, np.ravel(tri)))}]"]
    if uvs:
        lines.append(f"{indent}  texCoord2f[] primvars:st = [" + ", ".join("(%.9g,%.9g)" % (v[0], v[1]) for v in p)
                     + f'] (\n{indent}    interpolation = "vertex"\n{indent}  )')
    return lines + [f"{indent}}}"]


def usda_instanced(p, tri, levels: int) -> bytes:
    """A stage that draws one mesh 2^levels times through nested instanceable references: a few hundred bytes."""
    lines = ["#usda 1.0", 'class "P0" {', *usda_mesh("m", p, tri, indent="  "), "}"]
    for k in range(1, levels + 1):
        lines += [f'class "P{k}" {{', *(f'  def "{c}" (instanceable = true\n    references = </P{k - 1}>) {{}}'
                                        for c in "ab"), "}"]
    lines.append(f'def "top" (references = </P{levels}>) {{}}')
    return ("\n".join(lines) + "\n").encode()


def usdz_bytes(members: dict[str, bytes]) -> bytes:
    """A .usdz: an uncompressed zip whose members' data start on 64-byte boundaries (as USD requires), the first
    member being the stage's root layer. Deterministic: fixed times, padding in an extra field."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0))
            start = buf.tell() + 30 + len(name.encode()) + 4  # local header, name, the extra field's own header
            info.extra = struct.pack("<HH", 0x1986, -start % 64) + bytes(-start % 64)
            zf.writestr(info, data)
    return buf.getvalue()


def usd_parts(path, parts):
    """A stage (Y up, metres, no xforms) with a mesh prim per (name, Mesh, with_uvs): faceVarying normals and st."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    for name, mesh, with_uvs in parts:
        m = UsdGeom.Mesh.Define(stage, f"/{name}")
        m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(mesh.positions.astype(np.float32)))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(mesh.triangle_count, 3, np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.triangles.reshape(-1).astype(np.int32)))
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(mesh.corner_normals.reshape(-1, 3).astype(np.float32)))
        m.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
        if with_uvs:
            pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                      UsdGeom.Tokens.faceVarying)
            pv.Set(Vt.Vec2fArray.FromNumpy(mesh.corner_uvs.reshape(-1, 2).astype(np.float32)))
    stage.GetRootLayer().Save()
    return path
