"""Mesh input (baker.io) against independent answers: hand-written files with known contents, trimesh's
own loaders, closed forms (the unit icosphere), and the OBJ text itself counted by plain Python."""
from __future__ import annotations

import base64
import json
import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baker.errors import MeshError
from baker.io import load_mesh
from baker.io import gltf as gltf_mod
from baker.io import images
from baker.io.images import Texture, decode_image, texture_array

ROOT = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------- helpers

def write(path: Path, text: str, newline: str = "\n") -> Path:
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def canonical(corners: np.ndarray) -> np.ndarray:
    """(T, 3, K) per-corner rows -> the same triangles in a canonical order: each rotated (winding kept)
    so its smallest corner comes first, then triangles sorted. Independent of vertex numbering."""
    c = np.asarray(corners, dtype=np.float64)
    out = np.empty_like(c)
    for t in range(len(c)):
        rows = [tuple(r) for r in c[t]]
        k = min(range(3), key=lambda i: rows[i])
        out[t] = c[t][[k, (k + 1) % 3, (k + 2) % 3]]
    flat = out.reshape(len(c), -1)
    return out[np.lexsort(flat.T[::-1])]


def face_normal(p):
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def png_bytes(rgba: np.ndarray) -> bytes:
    """A PNG written by hand (zlib + struct), so decoding is checked against something not Pillow."""
    h, w, _ = rgba.shape
    raw = b"".join(b"\x00" + rgba[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


class Gltf:
    """Builds small glTF files by hand: accessors over one buffer, then .glb, .gltf + .bin, or data: URI."""

    def __init__(self):
        self.bin = bytearray()
        self.doc = {"asset": {"version": "2.0"}, "buffers": [], "bufferViews": [], "accessors": [],
                    "meshes": [], "nodes": [], "scenes": [{"nodes": []}], "scene": 0}

    def view(self, data: bytes, stride: int | None = None) -> int:
        while len(self.bin) % 4:
            self.bin += b"\x00"
        v = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if stride:
            v["byteStride"] = stride
        self.bin += data
        self.doc["bufferViews"].append(v)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, array, ctype: int, atype: str, *, normalized=False, view=None, offset=0, count=None) -> int:
        array = np.asarray(array)
        if view is None:
            view = self.view(array.tobytes())
        a = {"bufferView": view, "componentType": ctype, "type": atype,
             "count": int(count if count is not None else len(array))}
        if offset:
            a["byteOffset"] = offset
        if normalized:
            a["normalized"] = True
        self.doc["accessors"].append(a)
        return len(self.doc["accessors"]) - 1

    def positions(self, p):
        return self.accessor(np.asarray(p, "<f4"), 5126, "VEC3")

    def indices(self, t):
        return self.accessor(np.asarray(t, "<u4").ravel(), 5125, "SCALAR")

    def mesh(self, primitives, name=None) -> int:
        m = {"primitives": primitives}
        if name:
            m["name"] = name
        self.doc["meshes"].append(m)
        return len(self.doc["meshes"]) - 1

    def node(self, root=True, **kw) -> int:
        self.doc["nodes"].append(kw)
        j = len(self.doc["nodes"]) - 1
        if root:
            self.doc["scenes"][0]["nodes"].append(j)
        return j

    def _doc(self, uri=None):
        doc = json.loads(json.dumps(self.doc))
        buf = {"byteLength": len(self.bin)}
        if uri is not None:
            buf["uri"] = uri
        doc["buffers"] = [buf]
        return doc

    def glb(self, path: Path, doc=None) -> Path:
        doc = doc or self._doc()
        js = json.dumps(doc).encode()
        js += b" " * (-len(js) % 4)
        b = bytes(self.bin) + b"\x00" * (-len(self.bin) % 4)
        body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(b), 0x004E4942) + b
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
        return path

    def gltf(self, path: Path, external: bool = True, doc=None) -> Path:
        if external:
            (path.parent / (path.stem + ".bin")).write_bytes(bytes(self.bin))
            doc = doc or self._doc(path.stem + ".bin")
        else:
            doc = doc or self._doc("data:application/octet-stream;base64," + base64.b64encode(self.bin).decode())
        path.write_text(json.dumps(doc))
        return path


def triangle_gltf(**node):
    g = Gltf()
    pos = g.positions([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    idx = g.indices([0, 1, 2])
    m = g.mesh([{"attributes": {"POSITION": pos}, "indices": idx}])
    g.node(mesh=m, **node)
    return g


# ----------------------------------------------------------------------------- shared meshes

def test_spot_triangle_counts(meshes):
    assert load_mesh(meshes / "spot" / "spot_high.obj").triangle_count == 5856
    assert load_mesh(meshes / "spot" / "spot_low.obj").triangle_count == 1664
    assert load_mesh(meshes / "spot" / "spot_high.glb").triangle_count == 5856
    assert load_mesh(meshes / "spot" / "spot_low.glb").triangle_count == 1664


def test_control_mesh_polygons_fan_triangulated(meshes):
    path = meshes / "spot" / "spot_control_mesh.obj"
    sides = [len(line.split()) - 1 for line in path.read_text().splitlines() if line.startswith("f ")]
    m = load_mesh(path)
    assert m.triangle_count == sum(n - 2 for n in sides) == 372
    assert m.stats["polygons"] == len(sides) == 180
    assert m.stats["ngons_triangulated"] == sum(n > 3 for n in sides)
    # every polygon's triangles share its face id, in file order
    assert np.array_equal(np.bincount(m.face_ids, minlength=len(sides)), np.array(sides) - 2)
    assert np.all(np.diff(m.face_ids) >= 0)


@pytest.mark.parametrize("name", ["spot_high.obj", "spot_low.obj", "spot_control_mesh.obj"])
def test_obj_matches_trimesh(meshes, name):
    import trimesh

    ours = load_mesh(meshes / "spot" / name)
    ref = trimesh.load(meshes / "spot" / name, process=False)  # maintain_order=True would merge UV seams
    # trimesh triangulates polygons its own way; compare the triangles' corner sets for triangle files
    ref_uv = np.asarray(ref.visual.uv)[ref.faces]
    mine = np.concatenate([ours.corner_positions(), ours.corner_uvs], axis=2)
    theirs = np.concatenate([np.asarray(ref.vertices)[ref.faces], ref_uv], axis=2)
    if name != "spot_control_mesh.obj":
        assert np.allclose(canonical(mine), canonical(theirs), atol=1e-12, rtol=0)
    else:  # same surface: total area and UV area agree whatever the diagonal choice
        assert np.isclose(np.linalg.norm(face_normal(mine[..., :3]), axis=1).sum(),
                          np.linalg.norm(face_normal(theirs[..., :3]), axis=1).sum(), rtol=1e-2)


def test_spot_glb_equals_obj_after_v_flip(meshes):
    import trimesh

    obj = load_mesh(meshes / "spot" / "spot_high.obj")
    glb = load_mesh(meshes / "spot" / "spot_high.glb")
    a = canonical(np.concatenate([obj.corner_positions(), obj.corner_uvs], axis=2))
    b = canonical(np.concatenate([glb.corner_positions(), glb.corner_uvs], axis=2))
    assert np.allclose(a, b, atol=1e-6)  # the GLB holds float32
    # trimesh as an independent glTF reader (it also puts v = 0 at the bottom)
    ref = trimesh.load(meshes / "spot" / "spot_high.glb", force="mesh", process=False)
    c = canonical(np.concatenate([np.asarray(ref.vertices)[ref.faces], np.asarray(ref.visual.uv)[ref.faces]], axis=2))
    assert np.allclose(b, c, atol=1e-7)
    # the seam-split glTF vertices weld back to the OBJ's positions
    assert len(glb.positions) == len(obj.positions) == 2930


def test_spot_texture_embedded_equals_png(meshes):
    from PIL import Image

    glb = load_mesh(meshes / "spot" / "spot_high.glb")
    obj = load_mesh(meshes / "spot" / "spot_high.obj")
    tex = glb.materials[glb.material_ids[0]].base_color_texture
    assert isinstance(tex, Texture) and tex.data is not None
    ref = np.asarray(Image.open(meshes / "spot" / "spot_texture.png").convert("RGBA"))
    assert np.array_equal(texture_array(tex), ref)
    assert np.array_equal(texture_array(obj.materials[0].base_color_texture), ref)
    assert obj.materials[0].base_color_texture.path == (meshes / "spot" / "spot_texture.png").resolve()
    assert np.isclose(glb.materials[0].roughness, 0.9036020036098448)


@pytest.mark.parametrize("ext", ["ply", "stl", "off"])
def test_other_formats_through_trimesh(meshes, tmp_path, ext):
    import trimesh

    src = trimesh.load(meshes / "spot" / "spot_low.obj", process=False)
    path = tmp_path / f"low.{ext}"
    src.export(path)
    ours = load_mesh(path)
    obj = load_mesh(meshes / "spot" / "spot_low.obj")
    assert ours.stats["format"] == ext and ours.triangle_count == 1664
    assert np.allclose(canonical(ours.corner_positions()), canonical(obj.corner_positions()), atol=1e-6)
    assert len(ours.positions) == len(obj.positions) == 834  # STL's unshared corners welded
    (tmp_path / f"bad.{ext}").write_bytes(b"\x00garbage" * 3)
    check_error(tmp_path / f"bad.{ext}")


def test_icosphere_smooth_normals_are_radial(meshes):
    m = load_mesh(meshes / "sphere" / "icosphere5_smart_uv.obj", require_uvs=True)
    p = m.corner_positions()
    radial = p / np.linalg.norm(p, axis=2, keepdims=True)
    assert np.allclose(np.linalg.norm(m.corner_normals, axis=2), 1, atol=1e-6)
    assert np.degrees(np.arccos(np.clip((radial * m.corner_normals).sum(2), -1, 1))).max() < 1.0
    assert m.corner_normals.dtype == np.float32 and m.corner_uvs.dtype == np.float64
    assert m.triangles.dtype == np.int32 and m.positions.dtype == np.float64


# ----------------------------------------------------------------------------- tiny OBJ files

def test_obj_all_corner_forms_and_line_endings(tmp_path):
    body = """# a comment\r
mtllib none.mtl

v 0 0 0\t
v  1 0 0
\tv 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 2
vn 0 0 0
"""
    forms = {
        "v": "f 1 2 3 4",
        "v/vt": "f 1/1 2/2 3/3 4/4",
        "v//vn": "f 1//1 2//1 3//1 4//1",
        "v/vt/vn": "f 1/1/1 2/2/1 3/3/1 4/4/1",
        "negative": "f -4/-4/-2 -3/-3/-2 -2/-2/-2 -1/-1/-2",
    }
    for name, face in forms.items():
        for nl in ("\n", "\r\n", "\r"):
            m = load_mesh(write(tmp_path / f"{name.replace('/', '_')}.obj", body + face + "\n", nl))
            assert m.triangles.tolist() == [[0, 1, 2], [0, 2, 3]], (name, nl)
            assert m.face_ids.tolist() == [0, 0]
            if "vt" in name or name == "negative":
                assert np.array_equal(m.corner_uvs, [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]])
            else:
                assert m.corner_uvs is None
            if "vn" in name or name == "negative":
                assert m.stats["normals"] == "file"
            assert np.allclose(m.corner_normals, [0, 0, 1])  # vn 0 0 2 normalised; smooth is +z too


def test_obj_relative_indices_refer_to_what_came_before(tmp_path):
    m = load_mesh(write(tmp_path / "rel.obj", """
v 0 0 0
v 1 0 0
v 0 1 0
f -3 -2 -1
v 5 0 0
v 6 0 0
v 5 1 0
f -3 -2 -1
f 1 -2 -1
"""))
    assert m.triangles.tolist() == [[0, 1, 2], [3, 4, 5], [0, 4, 5]]


def test_obj_pentagon_fan_and_face_ids(tmp_path):
    m = load_mesh(write(tmp_path / "pent.obj", """
v 1 0 0
v 0.3 0.95 0
v -0.8 0.6 0
v -0.8 -0.6 0
v 0.3 -0.95 0
v 0 0 -1
f 1 2 3 4 5
f 1 5 6
"""))
    assert m.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]]
    assert m.face_ids.tolist() == [0, 0, 0, 1]
    assert m.stats["ngons_triangulated"] == 1 and m.stats["polygons"] == 2


def test_obj_degenerates_dropped_and_counted(tmp_path):
    m = load_mesh(write(tmp_path / "deg.obj", """
v 0 0 0
v 1 0 0
v 0 1 0
v 2 0 0
vt 0 0
vt 1 0
vt 0 1
f 1/1 2/2 3/3
f 1/1 1/2 2/3
f 1/1 2/2 4/3
f 1/1 2/1 3/1
"""))
    # (1 1 2) repeats a vertex, (1 2 4) is collinear: dropped; the last has zero UV area: kept, counted
    assert m.stats["degenerate_dropped"] == 2
    assert m.triangle_count == 2
    assert m.face_ids.tolist() == [0, 3]
    assert m.stats["zero_uv_area"] == 1


def test_obj_parts_materials_and_mtl(tmp_path):
    (tmp_path / "tex.png").write_bytes(png_bytes(np.full((2, 2, 4), 200, np.uint8)))
    (tmp_path.parent / "outside.png").write_bytes(png_bytes(np.zeros((1, 1, 4), np.uint8)))
    write(tmp_path / "m.mtl", f"""
newmtl red
Kd 1 0 0
d 0.5
map_Kd -s 1 1 1 tex.png
newmtl blue
Kd 0 0 1
map_Kd ../outside.png
newmtl abs
map_Kd {tmp_path.parent / "outside.png"}
""")
    m = load_mesh(write(tmp_path / "parts.obj", """
mtllib m.mtl
v 0 0 0
v 1 0 0
v 0 1 0
v 1 1 0
f 1 2 3
o Body
usemtl red
f 2 4 3
g Eyes
usemtl blue
f 1 2 4
o Body
usemtl red
f 1 4 3
usemtl unknown
f 3 2 4
"""))
    assert m.mesh_names == ["parts", "Body", "Eyes"]
    assert m.mesh_ids.tolist() == [0, 1, 2, 1, 1]
    assert [x.name for x in m.materials] == ["default", "red", "blue", "unknown"]
    assert m.material_ids.tolist() == [0, 1, 2, 1, 3]
    red = m.materials[1]
    assert red.base_color == (1.0, 0.0, 0.0, 0.5) and red.opacity == 0.5
    assert red.base_color_texture.path == (tmp_path / "tex.png").resolve()
    assert texture_array(red.base_color_texture)[0, 0].tolist() == [200] * 4
    assert m.materials[2].base_color_texture is None  # ../outside.png refused
    assert m.stats["paths_refused"] == 2  # and the absolute path of 'abs' (not used, still refused)


def test_obj_mtllib_outside_folder_not_read(tmp_path):
    (tmp_path / "lib.mtl").write_text("newmtl a\nKd 1 0 0\n")
    sub = tmp_path / "sub"
    sub.mkdir()
    with OpenAudit() as audit:
        m = load_mesh(write(sub / "x.obj", "mtllib ../lib.mtl\nusemtl a\n" + TRI + "f 1 2 3\n"))
    assert m.stats["paths_refused"] == 1 and m.materials[0].base_color == (1, 1, 1, 1)
    assert str(tmp_path / "lib.mtl") not in audit.opened


def test_obj_single_mtl_material_used_without_usemtl(meshes, tmp_path):
    write(tmp_path / "one.mtl", "newmtl only\nKd 0.25 0.5 0.75\n")
    m = load_mesh(write(tmp_path / "one.obj", "mtllib one.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"))
    assert [x.name for x in m.materials] == ["only"] and m.materials[0].base_color[:3] == (0.25, 0.5, 0.75)


def test_obj_comments_continuations_colours(tmp_path):
    m = load_mesh(write(tmp_path / "c.obj", """
v 0 0 0 1 0 0   # red
v 1 0 \\
  0 0 1 0
v 0 1 0 0 0 1
f 1 2 3 # the only face
"""))
    assert m.triangles.tolist() == [[0, 1, 2]]
    assert np.allclose(m.positions, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.allclose(m.corner_colors[0], [[1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]])


def test_obj_zero_normal_replaced_by_smooth(tmp_path):
    m = load_mesh(write(tmp_path / "zn.obj", """
v 0 0 0
v 1 0 0
v 0 1 0
vn 0 0 0
vn 0 0 3
f 1//1 2//2 3//2
"""))
    assert m.stats["normals_replaced"] == 1 and m.stats["normals"] == "mixed"
    assert np.allclose(m.corner_normals[0], [[0, 0, 1]] * 3)


def random_obj(rng, n_tri, form, stray_spaces=False):
    """A random triangle soup over shared vertices, written in one corner form (or a mix)."""
    nv = n_tri // 2 + 3
    v = rng.normal(size=(nv, 3))
    vt = rng.random((nv, 2))
    vn = rng.normal(size=(nv, 3))
    f = np.array([rng.choice(nv, 3, replace=False) for _ in range(n_tri)]) + 1
    lines = [f"v {a:.9g} {b:.9g} {c:.9g}" for a, b, c in v]
    lines += [f"vt {a:.9g} {b:.9g}" for a, b in vt]
    lines += [f"vn {a:.9g} {b:.9g} {c:.9g}" for a, b, c in vn]
    for t, tri in enumerate(f):
        kind = form if form != "mixed" else ["v", "v/vt", "v//vn", "v/vt/vn"][t % 4]
        corner = {"v": "{0}", "v/vt": "{0}/{0}", "v//vn": "{0}//{0}", "v/vt/vn": "{0}/{0}/{0}"}[kind]
        sep = "  " if stray_spaces and t % 3 == 0 else " "
        lines.append("f " + sep.join(corner.format(i) for i in tri) + (" " if stray_spaces else ""))
    return "\n".join(lines) + "\n", v, vt, f - 1


@pytest.mark.parametrize("form", ["v", "v/vt", "v//vn", "v/vt/vn"])
@pytest.mark.parametrize("stray_spaces", [False, True])
def test_generated_obj_matches_trimesh(tmp_path, form, stray_spaces):
    import trimesh

    text, v, vt, f = random_obj(np.random.default_rng(1), 3000, form, stray_spaces)
    path = write(tmp_path / "gen.obj", text)
    m = load_mesh(path)
    ref = trimesh.load(path, process=False)
    mine = m.corner_positions()
    theirs = np.asarray(ref.vertices)[ref.faces]
    if "vt" in form:
        mine = np.concatenate([mine, m.corner_uvs], axis=2)
        theirs = np.concatenate([theirs, np.asarray(ref.visual.uv)[ref.faces]], axis=2)
    assert np.allclose(canonical(mine), canonical(theirs), atol=1e-12, rtol=0)
    assert np.array_equal(m.triangles, f)  # and against the generator itself


def test_mixed_corner_forms(tmp_path):
    text, v, vt, f = random_obj(np.random.default_rng(2), 400, "mixed")
    m = load_mesh(write(tmp_path / "mixed.obj", text))
    assert np.array_equal(m.triangles, f)
    assert np.allclose(m.positions, v)
    has_uv = np.array([t % 4 in (1, 3) for t in range(len(f))])
    assert np.allclose(m.corner_uvs[has_uv], vt[f[has_uv]])
    assert np.all(m.corner_uvs[~has_uv] == 0)
    assert m.stats["uv_missing"] == (~has_uv).sum()
    with pytest.raises(MeshError, match="mixed.obj.*faces have no UV.*low-poly mesh needs UVs"):
        load_mesh(tmp_path / "mixed.obj", require_uvs=True)


def reference_obj(text: str):
    """A plain line-by-line OBJ reader (v, vt, f only), the oracle for the vectorised one."""
    v, vt, tris, uvs, fids = [], [], [], [], []
    face = 0
    for line in text.replace("\r\n", "\n").replace("\r", "\n").split("\n"):
        parts = line.split("#")[0].split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            corners = []
            for c in parts[1:]:
                fields = c.split("/")
                vi = int(fields[0])
                ti = int(fields[1]) if len(fields) > 1 and fields[1] else None
                corners.append((vi - 1 if vi > 0 else len(v) + vi,
                                None if ti is None else (ti - 1 if ti > 0 else len(vt) + ti)))
            for k in range(1, len(corners) - 1):
                tri = [corners[0], corners[k], corners[k + 1]]
                tris.append([c[0] for c in tri])
                uvs.append([vt[c[1]] if c[1] is not None else [0.0, 0.0] for c in tri])
                fids.append(face)
            face += 1
    return np.array(tris), np.array(uvs), np.array(fids)


def random_messy_obj(seed: int) -> str:
    rng = np.random.default_rng(seed)
    form = rng.choice(["v", "v/vt", "v//vn", "v/vt/vn", "mixed"])
    sep = lambda: rng.choice([" ", " ", " ", "  ", "\t", " \t "])
    eol = rng.choice(["\n", "\r\n"])
    out, nv, nvt = [], 0, 0
    for _ in range(rng.integers(1, 6)):  # blocks of data, then faces using what exists so far
        for _ in range(rng.integers(3, 12)):
            lead = rng.choice(["", "", " ", "\t"])
            out.append(lead + "v" + "".join(sep() + f"{x:.6g}" for x in rng.normal(size=3)))
            out.append("vt" + "".join(sep() + f"{x:.6g}" for x in rng.random(rng.choice([2, 2, 3]))))
            out.append("vn 0 0 1")
            nv += 1
            nvt += 1
        if rng.random() < 0.3:
            out.append(rng.choice(["# comment", "", "s 1", "o part", "g group name", "usemtl x"]))
        for _ in range(rng.integers(1, 8)):
            n = int(rng.integers(3, 8))
            ids = rng.choice(nv, size=min(n, nv), replace=False) + 1
            f = form if form != "mixed" else rng.choice(["v", "v/vt", "v//vn", "v/vt/vn"])
            corners = []
            for i in ids:
                vi = str(i) if rng.random() < 0.7 else str(i - nv - 1)  # negative: relative to the end
                ti = str(i) if rng.random() < 0.7 else str(i - nvt - 1)
                corners.append({"v": vi, "v/vt": f"{vi}/{ti}", "v//vn": f"{vi}//1",
                                "v/vt/vn": f"{vi}/{ti}/1"}[f])
            tail = rng.choice(["", "", " ", "\t", " # note"])
            out.append("f" + "".join(sep() + c for c in corners) + tail)
    return eol.join(out) + eol


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2**32 - 1))
def test_messy_obj_matches_plain_reader(tmp_path, seed):
    text = random_messy_obj(seed)
    path = tmp_path / "messy.obj"
    path.write_bytes(text.encode())
    tris, uvs, fids = reference_obj(text)
    m = load_mesh(path)
    assert m.stats["degenerate_dropped"] == 0
    assert np.array_equal(m.triangles, tris)
    assert np.array_equal(m.face_ids, fids)
    if m.corner_uvs is not None:
        assert np.allclose(m.corner_uvs, uvs, rtol=0, atol=0)
    else:
        assert "/" not in text.replace("//", "")


# ----------------------------------------------------------------------------- tiny glTF files

def test_gltf_trs_and_hierarchy(tmp_path):
    g = Gltf()
    pos = g.positions([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    m = g.mesh([{"attributes": {"POSITION": pos}}], name="tri")
    s = np.sqrt(0.5)
    child = g.node(root=False, mesh=m, rotation=[0, 0, s, s], scale=[2, 2, 2])  # 90 deg about z, then x2
    g.node(children=[child], matrix=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 10, 20, 30, 1])  # translate
    for path in (g.glb(tmp_path / "t.glb"), g.gltf(tmp_path / "t.gltf"), g.gltf(tmp_path / "d.gltf", external=False)):
        mesh = load_mesh(path)
        assert np.allclose(mesh.corner_positions()[0], [[10, 20, 30], [10, 22, 30], [8, 20, 30]], atol=1e-6)
        assert mesh.mesh_names == ["tri"]
        assert np.allclose(mesh.corner_normals[0], [0, 0, 1], atol=1e-6)


def test_gltf_transform_matches_trimesh(tmp_path):
    import trimesh

    rng = np.random.default_rng(3)
    g = Gltf()
    p = rng.normal(size=(30, 3))
    t = np.array([rng.choice(30, 3, replace=False) for _ in range(40)])
    m = g.mesh([{"attributes": {"POSITION": g.positions(p)}, "indices": g.indices(t)}])
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    kid = g.node(root=False, mesh=m, translation=[1, 2, 3], rotation=q.tolist(), scale=[1, 2, 3])
    g.node(children=[kid], translation=[-5, 0, 0], scale=[0.5, 0.5, 0.5])
    path = g.glb(tmp_path / "r.glb")
    ref = trimesh.load(path, force="mesh", process=False)
    ours = load_mesh(path)
    assert np.allclose(canonical(ours.corner_positions()), canonical(np.asarray(ref.vertices)[ref.faces]), atol=1e-5)


def test_gltf_two_primitives_materials_and_uv_flip(tmp_path):
    g = Gltf()
    pos = g.positions([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    uv = g.accessor(np.array([[0, 0], [1, 0], [0, 0.25], [1, 1]], "<f4"), 5126, "VEC2")
    a = {"attributes": {"POSITION": pos, "TEXCOORD_0": uv}, "indices": g.indices([0, 1, 2]), "material": 1}
    b = {"attributes": {"POSITION": pos, "TEXCOORD_0": uv}, "indices": g.indices([1, 3, 2]), "material": 0}
    c = {"attributes": {"POSITION": pos}, "indices": g.indices([0, 3, 2])}
    m = g.mesh([a, b, c], name="two")
    g.node(mesh=m)
    g.node(mesh=m, translation=[0, 0, 5], name="copy")
    g.doc["materials"] = [
        {"name": "m0", "pbrMetallicRoughness": {"baseColorFactor": [1, 0, 0, 0.5], "metallicFactor": 0.25}},
        {"name": "m1", "emissiveFactor": [1, 1, 0], "alphaMode": "BLEND",
         "pbrMetallicRoughness": {"baseColorFactor": [0, 1, 0, 0.5], "roughnessFactor": 0.125},
         "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 2}}},
    ]
    mesh = load_mesh(g.glb(tmp_path / "two.glb"))
    assert mesh.triangle_count == 6
    assert mesh.mesh_ids.tolist() == [0, 0, 0, 1, 1, 1] and mesh.mesh_names == ["two", "copy"]
    assert mesh.material_ids.tolist() == [1, 0, 2] * 2
    assert [x.name for x in mesh.materials] == ["m0", "m1", "default"]
    m0, m1 = mesh.materials[:2]
    assert m0.base_color == (1, 0, 0, 0.5) and m0.opacity == 1.0 and m0.metallic == 0.25 and m0.roughness == 1.0
    assert m1.opacity == 0.5 and m1.roughness == 0.125 and m1.metallic == 1.0 and m1.emissive == (2, 2, 0)
    assert np.allclose(mesh.corner_uvs[0], [[0, 1], [1, 1], [0, 0.75]])  # v' = 1 - v
    assert np.allclose(mesh.corner_uvs[1], [[1, 1], [1, 0], [0, 0.75]])
    assert mesh.stats["uv_missing"] == 2 and np.all(mesh.corner_uvs[2] == 0)
    assert len(mesh.positions) == 8  # 4 welded per instance, instances not welded together
    with pytest.raises(MeshError, match="no UV"):
        load_mesh(tmp_path / "two.glb", require_uvs=True)


def test_gltf_negative_determinant_flips_winding(tmp_path):
    g = triangle_gltf(scale=[-1, 1, 1])
    nrm = g.accessor(np.array([[0, 0, 1]] * 3, "<f4"), 5126, "VEC3")
    g.doc["meshes"][0]["primitives"][0]["attributes"]["NORMAL"] = nrm
    mesh = load_mesh(g.glb(tmp_path / "mirror.glb"))
    p = mesh.corner_positions()
    assert np.allclose(face_normal(p)[0] / np.linalg.norm(face_normal(p)[0]), [0, 0, 1])  # still +z
    assert np.allclose(mesh.corner_normals[0], [0, 0, 1])  # normals transform by the inverse transpose
    assert sorted(map(tuple, p[0].round(6))) == sorted([(0, 0, 0), (-1, 0, 0), (0, 1, 0)])


def test_gltf_stride_normalized_sparse_strip_fan(tmp_path):
    g = Gltf()
    # interleaved: position (3 x f4) + uv (2 x u16, normalized) + pad = 20 bytes
    rec = np.zeros(5, dtype=[("p", "<f4", 3), ("uv", "<u2", 2), ("pad", "<u4")])
    rec["p"] = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0]]
    rec["uv"] = [[0, 0], [65535, 0], [0, 65535], [65535, 65535], [32768, 0]]
    view = g.view(rec.tobytes(), stride=20)
    pos = g.accessor(np.zeros(0), 5126, "VEC3", view=view, count=5)
    uv = g.accessor(np.zeros(0), 5123, "VEC2", view=view, offset=12, normalized=True, count=5)
    # sparse: move vertex 4 to (2, 2, 0)
    si = g.view(np.array([4], "<u1").tobytes())
    sv = g.view(np.array([[2, 2, 0]], "<f4").tobytes())
    g.doc["accessors"][pos]["sparse"] = {"count": 1, "indices": {"bufferView": si, "componentType": 5121},
                                         "values": {"bufferView": sv}}
    strip = g.accessor(np.array([0, 1, 2, 3], "<u2"), 5123, "SCALAR")
    fan = g.accessor(np.array([1, 4, 3, 2], "<u1"), 5121, "SCALAR")
    m = g.mesh([{"attributes": {"POSITION": pos, "TEXCOORD_0": uv}, "indices": strip, "mode": 5},
                {"attributes": {"POSITION": pos, "TEXCOORD_0": uv}, "indices": fan, "mode": 6},
                {"attributes": {"POSITION": pos}, "mode": 1}])
    g.node(mesh=m)
    mesh = load_mesh(g.glb(tmp_path / "s.glb"))
    P = mesh.corner_positions()
    # strip 0 1 2 3 -> (0 1 2), (1 3 2) as the spec writes them; fan 1 4 3 2 -> (1 4 3), (1 3 2)
    want = np.array([[0, 1, 2], [1, 3, 2], [1, 4, 3], [1, 3, 2]])
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 2, 0]], float)
    assert np.allclose(P, verts[want])
    uvs = np.stack([np.array([0, 1, 0, 1, 32768 / 65535]), 1 - np.array([0, 0, 1, 1, 0])], axis=1)
    assert np.allclose(mesh.corner_uvs, uvs[want])
    assert mesh.stats["primitives_skipped"] == 1
    assert all(np.dot(n, [0, 0, 1]) > 0.999 for n in face_normal(P) / np.linalg.norm(face_normal(P), axis=1)[:, None])


def test_gltf_welds_seams_for_smooth_normals(tmp_path):
    # a bent strip of two triangles whose shared edge is split (different UVs), as glTF exporters do
    g = Gltf()
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1]], "<f4")
    uv = np.array([[0, 0], [1, 0], [0, 1], [0.5, 0.5], [0.6, 0.6], [1, 1]], "<f4")
    m = g.mesh([{"attributes": {"POSITION": g.positions(p), "TEXCOORD_0": g.accessor(uv, 5126, "VEC2")},
                 "indices": g.indices([0, 1, 2, 3, 5, 4])}])
    g.node(mesh=m)
    mesh = load_mesh(g.glb(tmp_path / "seam.glb"))
    assert len(mesh.positions) == 4
    # corner normals on the shared edge agree between the two triangles
    assert np.allclose(mesh.corner_normals[0, 1], mesh.corner_normals[1, 0], atol=1e-6)
    assert np.allclose(mesh.corner_normals[0, 2], mesh.corner_normals[1, 2], atol=1e-6)
    n0 = face_normal(mesh.corner_positions())[0]
    assert not np.allclose(mesh.corner_normals[0, 1], n0 / np.linalg.norm(n0))  # smoothed, not flat


def test_gltf_vertex_colors_and_default_scene(tmp_path):
    g = triangle_gltf()
    col = g.accessor(np.array([[255, 0, 0, 255], [0, 255, 0, 128], [0, 0, 255, 0]], "<u1"), 5121, "VEC4",
                     normalized=True)
    g.doc["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = col
    # a second scene that is not the default must not be drawn
    other = g.node(root=False, mesh=0, translation=[9, 9, 9])
    g.doc["scenes"].append({"nodes": [other]})
    mesh = load_mesh(g.glb(tmp_path / "c.glb"))
    assert mesh.triangle_count == 1
    assert np.allclose(mesh.corner_colors[0], [[1, 0, 0, 1], [0, 1, 0, 128 / 255], [0, 0, 1, 0]])
    g.doc["scene"] = 1
    assert np.allclose(load_mesh(g.glb(tmp_path / "c1.glb")).positions.min(axis=0), [9, 9, 9])


# ----------------------------------------------------------------------------- bad input

def check_error(path, *words, **kw):
    with pytest.raises(MeshError) as info:
        load_mesh(path, **kw)
    msg = str(info.value)
    assert str(path) in msg or Path(path).name in msg, msg
    for w in words:
        assert w.lower() in msg.lower(), msg
    return msg


def test_missing_unknown_and_directory(tmp_path):
    check_error(tmp_path / "nope.obj", "not found")
    check_error(write(tmp_path / "a.blend", "x"), "unknown mesh format", ".blend")
    check_error(write(tmp_path / "noext", "x"), "unknown mesh format")
    (tmp_path / "dir.obj").mkdir()
    check_error(tmp_path / "dir.obj", "not a regular file")


TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"


@pytest.mark.parametrize("text, words", [
    ("", ["no faces"]),
    ("# only a comment\n" + TRI, ["no faces"]),
    ("v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n", ["line 2", "bad number"]),
    ("v 0 0\nf 1 1 1\n", ["line 1", "fewer than 3"]),
    (TRI + "f 1 2 4\n", ["line 4", "index 4 out of range"]),
    (TRI + "f 1 2 -4\n", ["line 4", "index -4 out of range"]),
    (TRI + "f 0 1 2\n", ["line 4", "index 0"]),
    (TRI + "f 1 2\n", ["line 4", "fewer than 3"]),
    (TRI + "f 1 2 x\n", ["line 4", "unexpected character"]),
    (TRI + "f 1/1 2/1 3/1\n", ["texture coordinate index 1 out of range"]),
    (TRI + "vt 0 0\nf 1/1/1/1 2/1 3/1\n", ["line 5", "more than 3"]),
    (TRI + "f 1- 2 3\n", ["line 4", "malformed"]),
    (TRI + "f 1/ 2 3\n", ["line 4", "malformed"]),
    ("v 0 0 nan\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n", ["2 of 3 vertices", "nan or infinite"]),
    (TRI + "vt nan 0\nf 1/1 2/1 3/1\n", ["nan or infinite uv"]),
    ("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", ["degenerate"]),
    (TRI + "v\n", ["line 4", "without values"]),
    (TRI + "vt 0 0\nvt " + "1 " * 100000 + "\nf 1 2 3\n", ["line 5", "more than 3 numbers"]),
    (TRI + "vn 0 0\nf 1//1 2//1 3//1\n", ["line 4", "exactly 3"]),
])
def test_obj_errors(tmp_path, text, words):
    check_error(write(tmp_path / "bad.obj", text), *words)


def test_require_uvs_message_names_file_and_role(tmp_path):
    path = write(tmp_path / "nouv.obj", TRI + "f 1 2 3\n")
    msg = check_error(path, "low-poly mesh needs UVs", role="low", require_uvs=True)
    assert msg.startswith("low-poly mesh ")
    load_mesh(path)  # fine without the requirement


def test_gltf_container_errors(tmp_path):
    good = triangle_gltf().glb(tmp_path / "good.glb").read_bytes()
    js_len = struct.unpack_from("<I", good, 12)[0]
    cases = {
        "short": (good[:8], "truncated glb"),
        "header": (good[:40], "truncated glb"),
        "chunk": (good[: 20 + js_len + 4], "truncated glb"),
        "bin": (good[:-4], "truncated glb"),
        "version": (good[:4] + struct.pack("<I", 1) + good[8:], "glb version 1"),
        "firstchunk": (good[:16] + struct.pack("<I", 0x004E4942) + good[20:], "first chunk is not json"),
        "json": (b"{not json", "json"),
        "notobject": (b"[1, 2]", "not an object"),
        "empty": (b"", "empty file"),
    }
    for name, (data, words) in cases.items():
        p = tmp_path / f"{name}.glb"
        p.write_bytes(data)
        check_error(p, words)


def tri_doc_with(mutate):
    g = triangle_gltf()
    doc = g._doc()
    mutate(doc)
    return g, doc


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d["accessors"][0].update(count=10**12), ["accessors[0]", "bytes"]),
    (lambda d: d["accessors"][1].update(count=2), ["not a multiple of 3"]),
    (lambda d: d["accessors"][0].update(componentType=5130), ["componenttype"]),
    (lambda d: d["accessors"][0].update(type="VEC2"), ["expected vec3"]),
    (lambda d: d["bufferViews"][0].update(byteLength=10**9), ["run past its buffer"]),
    (lambda d: d["buffers"][0].update(byteLength=10**9), ["byteLength"]),
    (lambda d: d["meshes"][0]["primitives"][0].update(material=3), ["materials[3]"]),
    (lambda d: d["nodes"][0].update(children=[0]), ["cycle"]),
    (lambda d: d["nodes"][0].update(matrix=[1, 0]), ["matrix"]),
    (lambda d: d.update(extensionsRequired=["KHR_draco_mesh_compression"]), ["draco"]),
    (lambda d: d["asset"].update(version="1.0"), ["version 1.0"]),
    (lambda d: d.update(scene=4), ["scenes[4]"]),
    (lambda d: d["scenes"][0].update(nodes=[]), ["no triangles"]),
    (lambda d: d["accessors"][0].update(bufferView=None, count=10**10), ["implausibly large"]),
    (lambda d: d["accessors"][1].update(componentType=5126), ["unsigned integers"]),
])
def test_gltf_structure_errors(tmp_path, mutate, words):
    g, doc = tri_doc_with(mutate)
    check_error(g.glb(tmp_path / "bad.glb", doc=doc), *words)


def test_gltf_instancing_is_bounded_and_deep_chains_are_fast(tmp_path, monkeypatch):
    import time

    g = triangle_gltf()
    # a binary DAG: every level points twice at the next, 2**12 instances of one triangle
    level = g.node(root=False, mesh=0)
    for _ in range(12):
        level = g.node(root=False, children=[level, level])
    g.doc["scenes"][0]["nodes"] = [level]
    path = g.glb(tmp_path / "dag.glb")
    assert load_mesh(path).triangle_count == 2**12
    monkeypatch.setattr(gltf_mod, "MAX_TRIANGLES", 1000)
    check_error(path, "more than 1,000 triangles")
    monkeypatch.undo()
    g = triangle_gltf()
    kid = 0
    for _ in range(20000):  # a 20,000-deep chain of plain nodes
        kid = g.node(root=False, children=[kid])
    g.doc["scenes"][0]["nodes"] = [kid]
    t = time.perf_counter()
    assert load_mesh(g.glb(tmp_path / "chain.glb")).triangle_count == 1
    assert time.perf_counter() - t < 5


def test_gltf_index_out_of_range_and_nan(tmp_path):
    g = Gltf()
    pos = g.positions([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    m = g.mesh([{"attributes": {"POSITION": pos}, "indices": g.indices([0, 1, 3])}])
    g.node(mesh=m)
    check_error(g.glb(tmp_path / "oob.glb"), "index 3", "out of range", "3 vertices")
    g = Gltf()
    pos = g.positions([[0, 0, np.nan], [1, 0, 0], [0, 1, np.inf]])
    g.node(mesh=g.mesh([{"attributes": {"POSITION": pos}}]))
    check_error(g.glb(tmp_path / "nan.glb"), "2 of 3 vertices", "nan or infinite")
    g = triangle_gltf()
    uv = g.accessor(np.array([[0, 0], [np.nan, 0], [0, 1]], "<f4"), 5126, "VEC2")
    g.doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"] = uv
    check_error(g.glb(tmp_path / "nanuv.glb"), "nan or infinite uv")


def test_gltf_data_uri_limits(tmp_path, monkeypatch):
    g = triangle_gltf()
    path = g.gltf(tmp_path / "d.gltf", external=False)
    assert load_mesh(path).triangle_count == 1
    monkeypatch.setattr(gltf_mod, "MAX_DATA_URI_BYTES", 16)
    check_error(path, "data: uri", "larger than the limit")
    monkeypatch.undo()
    doc = g._doc("data:application/octet-stream;base64,@@@notbase64")
    check_error(g.gltf(tmp_path / "b.gltf", doc=doc), "not valid base64")


class OpenAudit:
    """Records every file the process opens while active (sys.addaudithook cannot be removed, so it idles)."""

    active: list | None = None
    installed = False

    @classmethod
    def install(cls):
        if not cls.installed:
            def hook(event, args):
                if event == "open" and cls.active is not None and isinstance(args[0], (str, bytes, Path)):
                    cls.active.append(str(Path(args[0] if not isinstance(args[0], bytes) else args[0].decode())))
            sys.addaudithook(hook)
            cls.installed = True

    def __enter__(self):
        self.install()
        OpenAudit.active = self.opened = []
        return self

    def __exit__(self, *exc):
        OpenAudit.active = None


@pytest.mark.parametrize("kind", ["buffer", "image"])
def test_gltf_uri_escapes_are_never_read(tmp_path, kind):
    folder = tmp_path / "upload"
    folder.mkdir()
    secret = tmp_path / "secret.bin"
    g = triangle_gltf()
    secret.write_bytes(bytes(g.bin) if kind == "buffer" else png_bytes(np.zeros((1, 1, 4), np.uint8)))
    escapes = ["../secret.bin", "..%2Fsecret.bin", str(secret), "file://" + str(secret),
               "http://example.com/secret.bin", "sub/../../secret.bin", "C:\\secret.bin", "//server/secret.bin"]
    for n, uri in enumerate(escapes):
        if kind == "buffer":
            doc = g._doc(uri)
        else:
            (folder / f"buf{n}.bin").write_bytes(bytes(g.bin))
            doc = g._doc(f"buf{n}.bin")
            doc["images"] = [{"uri": uri}]
            doc["textures"] = [{"source": 0}]
            doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
            doc["meshes"][0]["primitives"][0]["material"] = 0
        path = folder / f"esc{n}.gltf"
        path.write_text(json.dumps(doc))
        with OpenAudit() as audit:
            if kind == "buffer":
                check_error(path, "refused")
            else:
                mesh = load_mesh(path)
                assert mesh.materials[0].base_color_texture is None, uri
                assert mesh.stats["uris_refused"] == 1, uri
        outside = [p for p in audit.opened if not Path(p).resolve().is_relative_to(folder.resolve())
                   and Path(p).resolve() == secret.resolve()]
        assert outside == [], (uri, outside)


def test_gltf_relative_buffer_inside_folder_is_read(tmp_path):
    g = triangle_gltf()
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "my data.bin").write_bytes(bytes(g.bin))
    doc = g._doc("sub/my%20data.bin")
    assert load_mesh(g.gltf(tmp_path / "ok.gltf", doc=doc)).triangle_count == 1
    doc = g._doc("sub/missing.bin")
    check_error(g.gltf(tmp_path / "missing.gltf", doc=doc), "not found")


# ----------------------------------------------------------------------------- images

def test_decode_png_rgba_and_grey(tmp_path):
    rgba = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4) * 10
    out = decode_image(png_bytes(rgba))
    assert out.shape == (2, 3, 4) and out.dtype == np.uint8 and np.array_equal(out, rgba)
    p = tmp_path / "t.png"
    p.write_bytes(png_bytes(rgba))
    assert np.array_equal(Texture(path=p).load(), rgba)
    assert np.array_equal(texture_array(rgba[..., :3]), np.dstack([rgba[..., :3], np.full((2, 3), 255, np.uint8)]))
    assert texture_array(None) is None


def test_decode_16bit_grey_png_and_jpeg():
    from PIL import Image

    # 16-bit grey, written by hand: 0x1234 and 0xABCD keep their high bytes
    raw = b"\x00" + struct.pack(">HH", 0x1234, 0xABCD)
    ihdr = struct.pack(">IIBBBBB", 2, 1, 16, 0, 0, 0, 0)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    png16 = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
    assert decode_image(png16).tolist() == [[[0x12, 0x12, 0x12, 255], [0xAB, 0xAB, 0xAB, 255]]]
    buf = __import__("io").BytesIO()
    Image.new("L", (16, 16), 100).save(buf, "JPEG", quality=95)
    out = decode_image(buf.getvalue())
    assert out.shape == (16, 16, 4) and np.abs(out[..., :3].astype(int) - 100).max() <= 2 and (out[..., 3] == 255).all()


def test_gltf_external_image_is_a_lazy_path(tmp_path):
    g = triangle_gltf()
    (tmp_path / "tex dir").mkdir()
    (tmp_path / "tex dir" / "c.png").write_bytes(png_bytes(np.full((1, 2, 4), 7, np.uint8)))
    doc = g._doc("t.bin")
    doc["images"] = [{"uri": "tex%20dir/c.png"}, {"uri": "missing.png"}]
    doc["textures"] = [{"source": 0}, {"source": 1}]
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                  "metallicRoughnessTexture": {"index": 1}},
                         "emissiveTexture": {"index": 0}}]
    doc["meshes"][0]["primitives"][0]["material"] = 0
    mesh = load_mesh(g.gltf(tmp_path / "t.gltf", doc=doc))
    mat = mesh.materials[0]
    assert mat.base_color_texture.path == (tmp_path / "tex dir" / "c.png").resolve()
    assert mat.emissive_texture is mat.base_color_texture  # one image, one handle
    assert texture_array(mat.base_color_texture).tolist() == [[[7] * 4, [7] * 4]]
    assert mat.metallic_roughness_texture is None and mesh.stats["textures_missing"] == 1


def test_image_pixel_limit_checked_before_decoding(tmp_path, monkeypatch):
    # a header that declares 100000 x 100000 pixels and has no pixel data at all
    header = png_bytes(np.zeros((1, 1, 4), np.uint8))
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 6, 0, 0, 0)
    bomb = header[:8] + struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    with pytest.raises(MeshError, match="pixels|bomb"):
        decode_image(bomb, name="bomb.png")
    img = png_bytes(np.zeros((100, 100, 4), np.uint8))
    with pytest.raises(MeshError, match="10,000 pixels, more than the limit of 5,000"):
        decode_image(img, max_pixels=5000, name="x.png")
    monkeypatch.setattr(images, "MAX_PIXELS", 5000)
    with pytest.raises(MeshError, match="limit"):
        Texture(data=img, name="x.png").load()
    with pytest.raises(MeshError, match="not a PNG or JPEG"):
        decode_image(b"GIF89a....", name="g.gif")
    with pytest.raises(MeshError, match="t.png"):
        decode_image(img[:60], name="t.png")


# ----------------------------------------------------------------------------- robustness

SMALL_OBJ = (b"# test\r\nmtllib none.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n"
             b"vt 0 1\nvn 0 0 1\no quad\nusemtl a\nf 1/1/1 2/2/1 3/3/1 4/4/1\ng tri\nf -4//1 -3//1 -1//1\n"
             b"f 1 2 4\n")


def mutate(data: bytes, cut: int | None, flips: list[tuple[int, int]]) -> bytes:
    b = bytearray(data if cut is None else data[: cut % (len(data) + 1)])
    for pos, bit in flips:
        if b:
            b[pos % len(b)] ^= 1 << bit
    return bytes(b)


mutations = st.tuples(st.none() | st.integers(0, 10**6), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 7)),
                                                                 max_size=4))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations)
def test_damaged_obj_loads_or_raises_mesh_error(tmp_path, m):
    path = tmp_path / "damaged.obj"
    path.write_bytes(mutate(SMALL_OBJ, *m))
    try:
        mesh = load_mesh(path)
    except MeshError as exc:
        assert "damaged.obj" in str(exc)
    else:
        assert np.isfinite(mesh.corner_normals).all() and mesh.triangle_count > 0


def small_glb() -> bytes:
    g = Gltf()
    pos = g.positions([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    uv = g.accessor(np.array([[0, 0], [1, 0], [0, 1], [1, 1]], "<f4"), 5126, "VEC2")
    nrm = g.accessor(np.array([[0, 0, 1]] * 4, "<i1") * 127, 5120, "VEC3", normalized=True)
    m = g.mesh([{"attributes": {"POSITION": pos, "TEXCOORD_0": uv, "NORMAL": nrm},
                 "indices": g.accessor(np.array([0, 1, 2, 1, 3, 2], "<u2"), 5123, "SCALAR"), "material": 0}])
    g.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1]}}]
    g.node(mesh=m, translation=[1, 2, 3])
    with tempfile.TemporaryDirectory() as d:
        return g.glb(Path(d) / "s.glb").read_bytes()


SMALL_GLB = small_glb()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations)
def test_damaged_glb_loads_or_raises_mesh_error(tmp_path, m):
    path = tmp_path / "damaged.glb"
    path.write_bytes(mutate(SMALL_GLB, *m))
    try:
        mesh = load_mesh(path)
    except MeshError as exc:
        assert "damaged.glb" in str(exc)
    else:
        assert np.isfinite(mesh.corner_normals).all() and mesh.triangle_count > 0


def test_small_files_load_undamaged(tmp_path):
    (tmp_path / "s.obj").write_bytes(SMALL_OBJ)
    m = load_mesh(tmp_path / "s.obj")
    assert m.triangle_count == 4 and m.mesh_names == ["quad", "tri"] and m.face_ids.tolist() == [0, 0, 1, 2]
    assert m.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 3], [0, 1, 3]]
    (tmp_path / "s.glb").write_bytes(SMALL_GLB)
    g = load_mesh(tmp_path / "s.glb")
    assert g.triangle_count == 2 and np.allclose(g.positions.min(axis=0), [1, 2, 3])
    assert np.allclose(g.corner_normals, [0, 0, 1])


def test_readers_do_not_import_trimesh_or_pillow(meshes):
    """trimesh costs 0.67 s to import and Pillow is needed only to decode textures. (numba is allowed: the
    smooth-normal kernel of a file without normals uses it, and every bake loads it anyway.)"""
    code = (
        "import sys; from baker.io import load_mesh; "
        f"load_mesh({str(meshes / 'spot' / 'spot_high.obj')!r}); load_mesh({str(meshes / 'spot' / 'spot_high.glb')!r}); "
        "print(sorted(m for m in ('trimesh', 'PIL') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


# ----------------------------------------------------------------------------- duplicate faces, by brute force

def _brute_duplicates(triangles, keep_mask, most):
    """Copies past the first of each face (same cyclic order) listed more than `most` times, by counting."""
    seen: dict[tuple, list[int]] = {}
    for t, (a, b, c) in enumerate(triangles.tolist()):
        if keep_mask[t]:
            rot = min((a, b, c), (b, c, a), (c, a, b))
            seen.setdefault(rot, []).append(t)
    out = np.zeros(len(triangles), bool)
    for ts in seen.values():
        if len(ts) > most:
            out[ts[1:]] = True
    return out


@pytest.mark.parametrize("seed", range(4))
def test_duplicate_faces_match_counting(seed):
    """finish() drops exactly the copies past the first of faces listed more than MAX_COPIES times (rotations are
    the same face, the reversed winding another; degenerate faces are dropped and never count)."""
    from baker.io._common import MAX_COPIES, finish

    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(60, 3))
    tris = [rng.choice(60, 3, replace=False) for _ in range(400)]
    tris += [[7, 7, 8]] * (MAX_COPIES + 3)  # a repeated degenerate face: dropped as degenerate
    for copies in (MAX_COPIES, MAX_COPIES + 1, 3 * MAX_COPIES):  # at, just over and far over the limit
        face = rng.choice(60, 3, replace=False)
        for k in range(copies):
            tris.append(np.roll(face, k % 3))
            if k % 4 == 0:
                tris.append(face[::-1])
    tris = np.array(tris, np.int64)[rng.permutation(len(tris))]
    degenerate = np.array([len(set(t)) < 3 for t in tris.tolist()])
    want = _brute_duplicates(tris, ~degenerate, MAX_COPIES)
    mesh = finish("test", positions=positions, triangles=tris)
    assert want.sum() > 0
    assert mesh.stats["duplicates_dropped"] == want.sum()
    assert mesh.stats["degenerate_dropped"] == degenerate.sum()
    assert np.array_equal(mesh.triangles, tris[~degenerate & ~want])


def test_crowded_buckets_hold_every_copy_even_with_few_buckets():
    from baker._mesh_kernels import face_check_kernel

    rng = np.random.default_rng(3)
    tris = [rng.choice(1000, 3, replace=False) for _ in range(3000)]
    tris = np.array(tris + [[5, 6, 7]] * 9 + [[6, 7, 5]] * 3)
    positions = rng.normal(size=(1000, 3))
    for bits, most_crowded in ((4, len(tris)), (20, 100)):  # 16 buckets: nearly all crowded; 2**20: few
        _, zero, crowded = face_check_kernel(positions, tris.astype(np.int64), 1e-24, 8, bits)
        assert not zero.any() and crowded[-12:].all() and crowded.sum() <= most_crowded


def test_kept_meshes_are_handed_out_again_until_their_file_changes(tmp_path, monkeypatch):
    import os

    import baker.io as bio

    monkeypatch.setattr(bio, "_kept", None)
    monkeypatch.setattr(bio, "_kept_budget", 0)
    path = tmp_path / "tri.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert bio.load_mesh(path) is not bio.load_mesh(path)  # nothing is kept unless asked
    bio.keep_loaded_meshes(1 << 20)
    first = bio.load_mesh(path)
    assert bio.load_mesh(path) is first
    assert bio.load_mesh(path, role="high") is not first  # other arguments: read again
    mtime = path.stat().st_mtime_ns
    path.write_text("v 0 0 0\nv 2 0 0\nv 0 2 0\nf 1 2 3\n")  # the same size
    os.utime(path, ns=(mtime + 10**9, mtime + 10**9))
    changed = bio.load_mesh(path)
    assert changed is not first and changed.positions.max() == 2.0
    # a mesh whose materials come from beside it (an .mtl) is read every time
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 1 0 0\n")
    coloured = tmp_path / "coloured.obj"
    coloured.write_text("mtllib m.mtl\nusemtl red\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert bio.load_mesh(coloured) is not bio.load_mesh(coloured)
    # and the budget holds: a smaller one keeps nothing larger
    bio.keep_loaded_meshes(16)
    assert bio.load_mesh(path) is not bio.load_mesh(path)
    assert bio._kept == {}


def test_what_a_bake_derives_is_kept_with_a_kept_mesh_only(tmp_path, monkeypatch):
    """Mesh.derived: made once for a kept mesh (and counted against the budget), every time for another; the
    bounds it keeps are the vertices' own, and a caller cannot change the kept ones through its copy."""
    import baker.io as bio

    monkeypatch.setattr(bio, "_kept", None)
    monkeypatch.setattr(bio, "_kept_budget", 0)
    path = tmp_path / "tri.obj"
    path.write_text("v 0 0 0\nv 3 0 -1\nv 0 2 5\nf 1 2 3\n")
    made = []

    def make():
        made.append(1)
        return np.zeros(1000)

    loose = bio.load_mesh(path)
    loose.derived("x", make), loose.derived("x", make)
    assert len(made) == 2 and loose.kept is None
    bio.keep_loaded_meshes(1 << 20)
    kept = bio.load_mesh(path)
    before = bio._mesh_bytes(kept)
    assert kept.derived("x", make) is kept.derived("x", make) and len(made) == 3
    assert bio._mesh_bytes(kept) == before + 8000
    lo, hi = kept.bounds()
    assert lo.tolist() == [0, 0, -1] and hi.tolist() == [3, 2, 5]
    lo -= 10
    assert kept.bounds()[0].tolist() == [0, 0, -1]
    bio.keep_loaded_meshes(before + 4000)  # the derived array no longer fits: the next load evicts the mesh
    bio.load_mesh(path)
    assert bio._kept == {} and bio.load_mesh(path) is not kept
