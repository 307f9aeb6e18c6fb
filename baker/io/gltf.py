"""glTF 2.0 reader (.gltf with its buffers, and .glb) over json and numpy, without trimesh.

What it reads:
- the default scene (`scene`, else the first scene, else every root node, else every mesh once),
  walking the node hierarchy and applying each node's `matrix` or TRS; a node transform with a
  negative determinant flips the triangles' winding so faces keep pointing outwards;
- every mesh primitive of mode 4 (triangles), 5 (strip) or 6 (fan), merged into one Mesh: each
  triangle keeps its mesh instance (mesh_ids, named after the node, else the mesh) and its
  material (material_ids = the glTF material index; a default material is appended for primitives
  without one); points and lines are skipped and counted in stats["primitives_skipped"];
- attributes POSITION, NORMAL, TEXCOORD_0, COLOR_0 through accessors with byteStride, normalized
  integer types and sparse substitution; every count and offset is checked against the buffer
  lengths before anything is allocated, and indices are checked against the vertex count;
- UVs are flipped on load (v' = 1 - v): glTF's texture origin is the top left, a Mesh's the bottom;
- positions are welded by exact equality within each mesh instance before smooth normals are
  computed, so UV seams do not split normals (glTF splits vertices at every seam);
- materials: pbrMetallicRoughness base colour factor and texture, metallic and roughness factors
  and texture, emissive factor (times KHR_materials_emissive_strength) and texture, and opacity
  (the base colour's alpha unless alphaMode is OPAQUE). Textures become lazy
  `baker.io.images.Texture` handles; samplers and KHR_texture_transform are not applied.

Where files come from: a buffer or image URI is either a `data:` URI (base64, at most
MAX_DATA_URI_BYTES decoded) or a relative path that stays inside the folder of the given file.
Absolute paths, `..`, and every other scheme (`file:`, `http:`, ...) are refused before anything is
opened: a refused buffer is a MeshError, a refused image is dropped and counted in
stats["uris_refused"].
"""
from __future__ import annotations

import base64
import binascii
import json
import re
import struct
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from baker.errors import MeshError
from baker.io import _common
from baker.mesh import Material, Mesh

MAX_DATA_URI_BYTES = 256 * 1024 * 1024  # decoded bytes of one data: URI
MAX_NODE_VISITS = 1_000_000  # node instances in one scene walk (a DAG can multiply them)
MAX_TRIANGLES = 100_000_000  # triangles a scene may expand to through instancing
MAX_INSTANCES = 100_000  # mesh instances one scene may draw (each costs a transform and a weld)

_GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942

_COMPONENTS = {
    5120: np.dtype("<i1"),
    5121: np.dtype("<u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
# extensions a file may require that change nothing this reader returns
_HARMLESS_REQUIRED = {
    "KHR_mesh_quantization",
    "KHR_materials_emissive_strength",
    "KHR_materials_unlit",
    "KHR_materials_ior",
    "KHR_materials_specular",
    "KHR_materials_clearcoat",
    "KHR_materials_transmission",
    "KHR_materials_volume",
    "KHR_materials_sheen",
    "KHR_materials_iridescence",
    "KHR_materials_anisotropy",
    "KHR_texture_basisu",
    "EXT_texture_webp",
}
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
_REQUIRED = object()


class _Reader:
    def __init__(self, path: Path, label: str):
        self.path = path
        self.label = label
        self.folder = path.parent
        self.stats: dict = {"warnings": []}
        self.bin: memoryview | None = None
        self._buffers: dict[int, memoryview] = {}
        self._textures: dict[int, object] = {}
        self._floats: dict[tuple, np.ndarray] = {}
        self.doc: dict = {}

    # ----- errors and JSON access -----
    def err(self, msg: str) -> MeshError:
        return MeshError(f"{self.label}: {msg}")

    def warn(self, msg: str, counter: str | None = None):
        self.stats["warnings"].append(msg)
        if counter:
            self.stats[counter] = self.stats.get(counter, 0) + 1

    def array(self, name: str) -> list:
        value = self.doc.get(name, [])
        if not isinstance(value, list):
            raise self.err(f"'{name}' is not a list")
        return value

    def item(self, name: str, index, what: str) -> dict:
        items = self.array(name)
        if not _is_int(index) or not 0 <= index < len(items):
            raise self.err(f"{what} refers to {name}[{index!r}], which does not exist ({len(items)} defined)")
        value = items[index]
        if not isinstance(value, dict):
            raise self.err(f"{name}[{index}] is not an object")
        return value

    def integer(self, obj: dict, key: str, what: str, default=_REQUIRED, lo: int = 0):
        value = obj.get(key, default)
        if value is _REQUIRED:
            raise self.err(f"{what} has no '{key}'")
        if value is None and default is None:
            return None
        if not _is_int(value) or value < lo:
            raise self.err(f"{what} has an invalid '{key}': {value!r}")
        return value

    def numbers(self, obj: dict, key: str, n: int, default, what: str) -> list[float]:
        value = obj.get(key, default)
        if (
            not isinstance(value, list)
            or len(value) != n
            or not all(_is_num(x) for x in value)
            or not all(np.isfinite(float(x)) for x in value)
        ):
            raise self.err(f"{what} has an invalid '{key}' (expected {n} finite numbers): {str(value)[:80]}")
        return [float(x) for x in value]

    def number(self, obj: dict, key: str, default: float, what: str) -> float:
        value = obj.get(key, default)
        if not _is_num(value) or not np.isfinite(float(value)):
            raise self.err(f"{what} has an invalid '{key}': {value!r}")
        return float(value)

    def dict_of(self, obj: dict, key: str, what: str) -> dict:
        value = obj.get(key, {})
        if not isinstance(value, dict):
            raise self.err(f"{what} has an invalid '{key}' (not an object)")
        return value

    # ----- container -----
    def read(self, data: bytes):
        if data[:4] == _GLB_MAGIC:
            text = self._glb(data)
            self.stats["format"] = "glb"
        else:
            text = data
            self.stats["format"] = "gltf"
        text = bytes(text).rstrip(b" \t\r\n\x00")
        if text.startswith(b"\xef\xbb\xbf"):
            text = text[3:]
        if not text:
            raise self.err("empty file (neither GLB nor glTF JSON)")
        try:
            doc = json.loads(text)
        except RecursionError:
            raise self.err("glTF JSON is nested too deeply") from None
        except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
            what = "glTF JSON chunk" if self.stats["format"] == "glb" else "not a GLB (no glTF header) nor glTF JSON"
            raise self.err(f"{what}: {str(exc)[:120]}") from None
        if not isinstance(doc, dict):
            raise self.err("glTF JSON is not an object")
        self.doc = doc
        asset = doc.get("asset", {})
        version = asset.get("version") if isinstance(asset, dict) else None
        if isinstance(version, str) and not version.startswith("2"):
            raise self.err(f"glTF version {version} is not supported (meshbake reads glTF 2.0)")
        required = doc.get("extensionsRequired", [])
        if not isinstance(required, list):
            raise self.err("'extensionsRequired' is not a list")
        unknown = [str(x) for x in required if not isinstance(x, str) or x not in _HARMLESS_REQUIRED]
        if unknown:
            raise self.err(
                f"the file requires glTF extensions meshbake does not read: {', '.join(unknown)} "
                "(export it without compression or re-save it uncompressed)"
            )

    def _glb(self, data: bytes) -> memoryview:
        if len(data) < 12:
            raise self.err(f"truncated GLB: {len(data)} bytes, shorter than the 12-byte header")
        _, version, length = struct.unpack_from("<4sII", data, 0)
        if version != 2:
            raise self.err(f"GLB version {version} is not supported (meshbake reads glTF 2.0)")
        if length > len(data):
            raise self.err(f"truncated GLB: the header says {length:,} bytes, the file has {len(data):,}")
        if length < 20:
            raise self.err(f"GLB header declares a length of {length} bytes, too short for any chunk")
        mv = memoryview(data)[:length]
        offset = 12
        json_chunk = None
        while offset < length:
            if offset + 8 > length:
                raise self.err(f"truncated GLB: chunk header at byte {offset:,} runs past the end")
            clen, ctype = struct.unpack_from("<II", mv, offset)
            start = offset + 8
            if start + clen > length:
                raise self.err(
                    f"truncated GLB: chunk at byte {offset:,} declares {clen:,} bytes, only {length - start:,} remain"
                )
            body = mv[start : start + clen]
            if json_chunk is None:
                if ctype != _CHUNK_JSON:
                    raise self.err("malformed GLB: the first chunk is not JSON")
                json_chunk = body
            elif ctype == _CHUNK_BIN and self.bin is None:
                self.bin = body
            offset = start + clen  # chunk data includes its padding
        if json_chunk is None:
            raise self.err("malformed GLB: no JSON chunk")
        return json_chunk

    # ----- URIs -----
    def resolve_uri(self, uri, what: str) -> tuple[str, object]:
        """("data", bytes) or ("path", Path inside the folder); raises MeshError when refused."""
        if not isinstance(uri, str) or not uri:
            raise self.err(f"{what} has an invalid uri")
        if uri[:5].lower() == "data:":
            head, sep, payload = uri.partition(",")
            if not sep or not head.lower().endswith(";base64"):
                raise self.err(f"{what}: only base64 data: URIs are supported")
            if len(payload) // 4 * 3 > MAX_DATA_URI_BYTES:
                raise self.err(
                    f"{what}: data: URI of about {len(payload) // 4 * 3:,} bytes is larger than the limit "
                    f"of {MAX_DATA_URI_BYTES:,}"
                )
            try:
                return "data", base64.b64decode(payload, validate=True)
            except (binascii.Error, ValueError):
                raise self.err(f"{what}: data: URI is not valid base64") from None
        if _SCHEME.match(uri):
            raise self.err(
                f"{what}: URI scheme {uri.split(':', 1)[0]!r} refused (only data: URIs and relative paths "
                "inside the file's folder are read)"
            )
        rel = unquote(uri.split("?", 1)[0].split("#", 1)[0])
        if "\x00" in rel or _SCHEME.match(rel):
            raise self.err(f"{what}: URI {uri[:80]!r} refused")
        rel = rel.replace("\\", "/")
        if rel.startswith("/") or re.match(r"^[A-Za-z]:", rel):
            raise self.err(f"{what}: absolute path {uri[:80]!r} refused (only paths inside the file's folder)")
        if ".." in rel.split("/"):
            raise self.err(f"{what}: path {uri[:80]!r} leaves the file's folder; refused")
        root = self.folder.resolve()
        target = (root / rel).resolve()
        if not target.is_relative_to(root):  # a symbolic link pointing out
            raise self.err(f"{what}: path {uri[:80]!r} resolves outside the file's folder; refused")
        return "path", target

    # ----- buffers, views, accessors -----
    def buffer(self, i) -> memoryview:
        if i in self._buffers:
            return self._buffers[i]
        buf = self.item("buffers", i, "a bufferView")
        what = f"buffers[{i}]"
        length = self.integer(buf, "byteLength", what, lo=1)
        uri = buf.get("uri")
        if uri is None:
            if self.bin is None:
                raise self.err(f"{what} has no uri and the file has no GLB binary chunk")
            if i != 0:
                raise self.err(f"{what} has no uri; only buffers[0] may refer to the GLB binary chunk")
            data = self.bin
        else:
            kind, value = self.resolve_uri(uri, what)
            if kind == "data":
                data = memoryview(value)
            else:
                try:
                    if value.exists() and not value.is_file():
                        raise self.err(f"{what}: {uri!r} is not a regular file")
                    size = value.stat().st_size
                    if size < length:
                        raise self.err(f"{what}: {uri!r} has {size:,} bytes, byteLength says {length:,}")
                    with open(value, "rb") as fh:
                        data = memoryview(fh.read(length))
                except FileNotFoundError:
                    raise self.err(f"{what}: buffer file {uri!r} not found beside the glTF file") from None
                except OSError as exc:
                    raise self.err(f"{what}: cannot read {uri!r}: {exc.strerror or exc}") from None
        if len(data) < length:
            raise self.err(f"{what}: has {len(data):,} bytes, byteLength says {length:,} (truncated file?)")
        data = data[:length]
        self._buffers[i] = data
        return data

    def view(self, i, what: str):
        """(buffer bytes, offset into them, length, byteStride or None) of bufferViews[i]."""
        view = self.item("bufferViews", i, what)
        vw = f"bufferViews[{i}]"
        data = self.buffer(self.integer(view, "buffer", vw))
        offset = self.integer(view, "byteOffset", vw, default=0)
        length = self.integer(view, "byteLength", vw, lo=1)
        stride = self.integer(view, "byteStride", vw, default=None, lo=1)
        if offset + length > len(data):
            raise self.err(f"{vw}: bytes {offset:,}..{offset + length:,} run past its buffer ({len(data):,} bytes)")
        return data, offset, length, stride

    def _strided(self, view_i, byte_offset, count, dtype, ncomp, what, allow_stride=True) -> np.ndarray:
        data, voff, vlen, stride = self.view(view_i, what)
        elem = dtype.itemsize * ncomp
        if stride is None or not allow_stride:
            stride = elem
        if stride < elem:
            raise self.err(f"{what}: byteStride {stride} is smaller than an element ({elem} bytes)")
        need = byte_offset + stride * (count - 1) + elem
        if need > vlen:
            raise self.err(
                f"{what}: {count:,} elements need {need:,} bytes but bufferViews[{view_i}] has {vlen:,} "
                "(count too large or file truncated)"
            )
        arr = np.ndarray((count, ncomp), dtype=dtype, buffer=data, offset=voff + byte_offset,
                         strides=(stride, dtype.itemsize))
        return arr.copy()

    def accessor(self, i, what: str, types: tuple[str, ...]) -> tuple[np.ndarray, dict]:
        acc = self.item("accessors", i, what)
        aw = f"accessors[{i}] ({what})"
        ctype = acc.get("componentType")
        if not _is_int(ctype) or ctype not in _COMPONENTS:
            raise self.err(f"{aw} has an invalid componentType {ctype!r}")
        dtype = _COMPONENTS[ctype]
        atype = acc.get("type")
        if atype not in types:
            raise self.err(f"{aw} has type {atype!r}; expected {' or '.join(types)}")
        ncomp = _NCOMP[atype]
        count = self.integer(acc, "count", aw, lo=1)
        offset = self.integer(acc, "byteOffset", aw, default=0)
        view_i = acc.get("bufferView")
        if view_i is not None:
            arr = self._strided(view_i, offset, count, dtype, ncomp, aw)
        else:
            # all zeros, filled in by sparse: bound the allocation by what the file can hold
            limit = max(1 << 20, sum(len(b) for b in self._all_buffers()))
            if count > limit:
                raise self.err(f"{aw}: count {count:,} without a bufferView is implausibly large")
            arr = np.zeros((count, ncomp), dtype)
        sparse = acc.get("sparse")
        if sparse is not None:
            if not isinstance(sparse, dict):
                raise self.err(f"{aw}: 'sparse' is not an object")
            scount = self.integer(sparse, "count", aw + " sparse", lo=1)
            if scount > count:
                raise self.err(f"{aw}: sparse count {scount:,} exceeds the accessor's count {count:,}")
            ind = self.dict_of(sparse, "indices", aw + " sparse")
            val = self.dict_of(sparse, "values", aw + " sparse")
            ict = ind.get("componentType")
            if ict not in (5121, 5123, 5125) or isinstance(ict, bool):
                raise self.err(f"{aw}: sparse indices have an invalid componentType {ict!r}")
            idx = self._strided(
                self.integer(ind, "bufferView", aw + " sparse indices"),
                self.integer(ind, "byteOffset", aw + " sparse indices", default=0),
                scount, _COMPONENTS[ict], 1, aw + " sparse indices", allow_stride=False,
            )[:, 0].astype(np.int64)
            values = self._strided(
                self.integer(val, "bufferView", aw + " sparse values"),
                self.integer(val, "byteOffset", aw + " sparse values", default=0),
                scount, dtype, ncomp, aw + " sparse values", allow_stride=False,
            )
            if idx.size and idx.max() >= count:
                raise self.err(f"{aw}: sparse index {int(idx.max())} is out of range (count {count:,})")
            arr[idx] = values
        return arr, acc

    def _all_buffers(self):
        for i in range(len(self.array("buffers"))):
            try:
                yield self.buffer(i)
            except MeshError:
                continue

    def floats(self, i, what: str, types: tuple[str, ...]) -> np.ndarray:
        """The accessor as float64 (normalized integers scaled); cached, so treat it as read-only."""
        key = (i, types) if _is_int(i) else None
        if key in self._floats:
            return self._floats[key]
        out = self._floats_uncached(i, what, types)
        if key is not None:
            self._floats[key] = out
        return out

    def _floats_uncached(self, i, what: str, types: tuple[str, ...]) -> np.ndarray:
        arr, acc = self.accessor(i, what, types)
        normalized = acc.get("normalized", False) is True
        if arr.dtype.kind == "f":
            return arr.astype(np.float64)
        out = arr.astype(np.float64)
        if normalized:
            if arr.dtype.kind == "u":
                out /= float(np.iinfo(arr.dtype).max)
            else:
                out = np.maximum(out / float(np.iinfo(arr.dtype).max), -1.0)
        return out

    # ----- materials and textures -----
    def texture(self, info, what: str):
        if info is None:
            return None
        if not isinstance(info, dict):
            raise self.err(f"{what} is not an object")
        t = info.get("index")
        tex = self.item("textures", t, what)
        if _is_int(info.get("texCoord", 0)) and info.get("texCoord", 0) != 0:
            self.warn(f"{what} uses TEXCOORD_{info['texCoord']}; meshbake reads only TEXCOORD_0",
                      "textures_other_uv_set")
        if "KHR_texture_transform" in self.dict_of(info, "extensions", what):
            self.warn(f"{what} has a KHR_texture_transform, which meshbake does not apply",
                      "texture_transforms_ignored")
        src = tex.get("source")
        if src is None:
            for ext in self.dict_of(tex, "extensions", f"textures[{t}]").values():
                if isinstance(ext, dict) and "source" in ext:
                    src = ext["source"]
                    break
        if src is None:
            self.warn(f"textures[{t}] has no image source; ignored", "textures_missing")
            return None
        image = self.item("images", src, f"textures[{t}]")
        if src in self._textures:
            return self._textures[src]
        result = self._image(src, image)
        self._textures[src] = result
        return result

    def _image(self, i: int, image: dict):
        from baker.io.images import Texture

        name = f"{self.path.name} images[{i}]"
        if image.get("bufferView") is not None:
            data, off, length, _ = self.view(image["bufferView"], f"images[{i}]")
            return Texture(data=bytes(data[off : off + length]), name=name)
        uri = image.get("uri")
        if uri is None:
            self.warn(f"images[{i}] has neither uri nor bufferView; ignored", "textures_missing")
            return None
        try:
            kind, value = self.resolve_uri(uri, f"images[{i}]")
        except MeshError as exc:
            if isinstance(uri, str) and uri[:5].lower() == "data:":
                raise
            self.warn(exc.detail.split(": ", 1)[-1], "uris_refused")
            return None
        if kind == "data":
            return Texture(data=value, name=name)
        try:
            found = value.is_file()
        except OSError:  # a name too long to look up, say
            found = False
        if not found:
            self.warn(f"images[{i}]: {uri!r} not found; ignored", "textures_missing")
            return None
        return Texture(path=value, name=str(value))

    def material(self, i: int) -> Material:
        m = self.item("materials", i, "a primitive")
        what = f"materials[{i}]"
        pbr = self.dict_of(m, "pbrMetallicRoughness", what)
        pw = what + ".pbrMetallicRoughness"
        base = self.numbers(pbr, "baseColorFactor", 4, [1.0, 1.0, 1.0, 1.0], pw)
        emissive = self.numbers(m, "emissiveFactor", 3, [0.0, 0.0, 0.0], what)
        strength = self.dict_of(self.dict_of(m, "extensions", what), "KHR_materials_emissive_strength", what)
        k = self.number(strength, "emissiveStrength", 1.0, what)
        alpha_mode = m.get("alphaMode", "OPAQUE")
        name = m.get("name")
        return Material(
            name=name if isinstance(name, str) else f"material{i}",
            base_color=tuple(base),
            base_color_texture=self.texture(pbr.get("baseColorTexture"), pw + ".baseColorTexture"),
            metallic=self.number(pbr, "metallicFactor", 1.0, pw),
            roughness=self.number(pbr, "roughnessFactor", 1.0, pw),
            metallic_roughness_texture=self.texture(pbr.get("metallicRoughnessTexture"),
                                                    pw + ".metallicRoughnessTexture"),
            emissive=tuple(x * k for x in emissive),
            emissive_texture=self.texture(m.get("emissiveTexture"), what + ".emissiveTexture"),
            opacity=1.0 if alpha_mode == "OPAQUE" else min(max(base[3], 0.0), 1.0),
        )

    # ----- scene -----
    def node_matrix(self, node: dict, what: str) -> np.ndarray:
        if "matrix" in node:
            m = np.array(self.numbers(node, "matrix", 16, None, what)).reshape(4, 4).T  # column-major
            return m
        t = self.numbers(node, "translation", 3, [0.0, 0.0, 0.0], what)
        x, y, z, w = self.numbers(node, "rotation", 4, [0.0, 0.0, 0.0, 1.0], what)
        s = self.numbers(node, "scale", 3, [1.0, 1.0, 1.0], what)
        q = np.sqrt(x * x + y * y + z * z + w * w)
        if q == 0:
            raise self.err(f"{what} has a zero rotation quaternion")
        x, y, z, w = x / q, y / q, z / q, w / q
        r = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        m = np.eye(4)
        m[:3, :3] = r * np.array(s)[None, :]
        m[:3, 3] = t
        return m

    def instances(self) -> list[tuple[int, np.ndarray, str]]:
        """(mesh index, world matrix, instance name) for every mesh the default scene draws."""
        nodes = self.array("nodes")
        scenes = self.array("scenes")
        if scenes:
            s = self.doc.get("scene", 0)
            scene = self.item("scenes", s, "'scene'")
            roots = scene.get("nodes", [])
            if not isinstance(roots, list):
                raise self.err(f"scenes[{s}] has an invalid 'nodes'")
        elif nodes:
            children = set()
            for j, node in enumerate(nodes):
                if isinstance(node, dict) and isinstance(node.get("children"), list):
                    children.update(c for c in node["children"] if _is_int(c))
            roots = [j for j in range(len(nodes)) if j not in children]
        else:
            meshes = self.array("meshes")
            if meshes:
                self.warn("the file has no nodes; every mesh is read once, untransformed")
            return [(j, np.eye(4), self._mesh_name(j, None)) for j in range(len(meshes))]
        out = []
        visits = 0
        on_path: set[int] = set()
        stack: list = [("enter", r, np.eye(4)) for r in reversed(roots)]
        while stack:
            step, j, parent = stack.pop()
            if step == "exit":
                on_path.discard(j)
                continue
            visits += 1
            if visits > MAX_NODE_VISITS:
                raise self.err(f"the node hierarchy expands to more than {MAX_NODE_VISITS:,} nodes")
            node = self.item("nodes", j, "a scene or node")
            if j in on_path:
                raise self.err(f"the node hierarchy has a cycle through nodes[{j}]")
            world = parent @ self.node_matrix(node, f"nodes[{j}]")
            if node.get("mesh") is not None:
                mi = node["mesh"]
                self.item("meshes", mi, f"nodes[{j}]")
                if len(out) >= MAX_INSTANCES:
                    raise self.err(f"the scene draws more than {MAX_INSTANCES:,} mesh instances (nodes sharing "
                                   "meshes); merge them before baking")
                out.append((mi, world, self._mesh_name(mi, node)))
            kids = node.get("children", [])
            if not isinstance(kids, list):
                raise self.err(f"nodes[{j}] has an invalid 'children'")
            on_path.add(j)
            stack.append(("exit", j, None))
            for c in reversed(kids):
                stack.append(("enter", c, world))
        return out

    def _mesh_name(self, mi: int, node: dict | None) -> str:
        mesh = self.item("meshes", mi, "a node")
        for name in (node.get("name") if node else None, mesh.get("name")):  # the object name, as DCCs show it
            if isinstance(name, str) and name:
                return name
        return f"mesh{mi}"


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _triangles(r: _Reader, prim: dict, what: str, n: int) -> np.ndarray | None:
    mode = prim.get("mode", 4)
    if mode not in (0, 1, 2, 3, 4, 5, 6) or isinstance(mode, bool):
        raise r.err(f"{what} has an invalid mode {mode!r}")
    if mode < 4:
        r.warn(f"{what} draws points or lines (mode {mode}); skipped", "primitives_skipped")
        return None
    if prim.get("indices") is not None:
        arr, acc = r.accessor(prim["indices"], what + " indices", ("SCALAR",))
        if arr.dtype.kind != "u":
            raise r.err(f"{what}: indices must be unsigned integers, not {arr.dtype}")
        idx = arr[:, 0].astype(np.int64)
        if idx.size and idx.max() >= n:
            raise r.err(f"{what}: index {int(idx.max()):,} is out of range ({n:,} vertices)")
    else:
        idx = np.arange(n, dtype=np.int64)
    m = len(idx)
    if mode == 4:
        if m % 3:
            raise r.err(f"{what}: {m:,} triangle indices is not a multiple of 3")
        return idx.reshape(-1, 3)
    if m < 3:
        return np.zeros((0, 3), np.int64)
    i = np.arange(m - 2)
    if mode == 5:  # strip: every other triangle reversed to keep one winding
        odd = i % 2 == 1
        a = idx[i]
        b = np.where(odd, idx[i + 2], idx[i + 1])
        c = np.where(odd, idx[i + 1], idx[i + 2])
        return np.stack([a, b, c], axis=1)
    return np.stack([np.full(m - 2, idx[0]), idx[i + 1], idx[i + 2]], axis=1)  # fan


def load_gltf(path: Path, label: str, *, require_uvs: bool = False) -> Mesh:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(f"{label}: cannot read file: {exc.strerror or exc}") from None
    r = _Reader(path, label)
    r.read(data)

    positions, triangles, uvs, normals, colors = [], [], [], [], []
    mesh_ids, material_ids, mesh_names = [], [], []
    have_uv = have_n = have_c = False
    uv_missing = 0
    offset = 0
    total_tris = 0
    default_material = len(r.array("materials"))
    used_default = False
    for mi, world, name in r.instances():
        mesh = r.item("meshes", mi, "a node")
        prims = mesh.get("primitives", [])
        if not isinstance(prims, list):
            raise r.err(f"meshes[{mi}] has an invalid 'primitives'")
        m3 = world[:3, :3]
        det = float(np.linalg.det(m3))
        if abs(det) > 0:
            normal_m = np.linalg.inv(m3).T
        else:
            normal_m = m3  # the triangles are all degenerate then and get dropped
        inst_p, inst_t, inst_uv, inst_n, inst_c, inst_mat = [], [], [], [], [], []
        base = 0
        for pj, prim in enumerate(prims):
            what = f"meshes[{mi}].primitives[{pj}]"
            if not isinstance(prim, dict):
                raise r.err(f"{what} is not an object")
            attrs = r.dict_of(prim, "attributes", what)
            if "POSITION" not in attrs:
                r.warn(f"{what} has no POSITION; skipped", "primitives_skipped")
                continue
            p = r.floats(attrs["POSITION"], what + " POSITION", ("VEC3",))
            n = len(p)
            tri = _triangles(r, prim, what, n)
            if tri is None:
                continue

            def attr(key, types):
                if attrs.get(key) is None:
                    return None
                a = r.floats(attrs[key], f"{what} {key}", types)
                if len(a) != n:
                    raise r.err(f"{what}: {key} has {len(a):,} elements, POSITION has {n:,}")
                return a

            nrm = attr("NORMAL", ("VEC3",))
            uv = attr("TEXCOORD_0", ("VEC2",))
            col = attr("COLOR_0", ("VEC3", "VEC4"))
            if col is not None and col.shape[1] == 3:
                col = np.concatenate([col, np.ones((n, 1))], axis=1)
            mat = prim.get("material")
            if mat is None:
                mat = default_material
                used_default = True
            else:
                r.item("materials", mat, what)
            with np.errstate(invalid="ignore", over="ignore"):  # non-finite input is refused below
                p = p @ world[:3, :3].T + world[:3, 3]
                if nrm is not None:
                    nrm = nrm @ normal_m.T
                    have_n = True
            if uv is not None:
                uv = uv.copy()
                uv[:, 1] = 1.0 - uv[:, 1]  # glTF's origin is the top left
                have_uv = True
            if col is not None:
                have_c = True
            if det < 0:
                tri = tri[:, [0, 2, 1]]
            total_tris += len(tri)
            if total_tris > MAX_TRIANGLES:
                raise r.err(f"the scene expands to more than {MAX_TRIANGLES:,} triangles")
            inst_p.append(p)
            inst_t.append(tri + base)
            inst_uv.append(uv if uv is not None else n)
            inst_n.append(nrm if nrm is not None else n)
            inst_c.append(col if col is not None else n)
            inst_mat.append(np.full(len(tri), mat, np.int64))
            base += n
        if not inst_p:
            continue
        p_all = np.concatenate(inst_p)
        t_local = np.concatenate(inst_t)
        if not np.isfinite(p_all).all():
            k = int((~np.isfinite(p_all).all(axis=1)).sum())
            raise r.err(f"{k:,} of {len(p_all):,} vertices have NaN or infinite coordinates")
        welded, remap = _common.weld(p_all)
        positions.append(welded)
        triangles.append(remap[t_local] + offset)
        offset += len(welded)
        uvs.append((inst_uv, t_local))
        normals.append((inst_n, t_local))
        colors.append((inst_c, t_local))
        mesh_ids.append(np.full(len(t_local), len(mesh_names), np.int64))
        mesh_names.append(name)
        material_ids.append(np.concatenate(inst_mat))

    if not triangles:
        raise r.err("the file has no triangles (no mesh primitive with triangles in the scene)")
    T = sum(len(t) for t in triangles)

    def corners(groups, width, fill):
        """Per-corner values from per-vertex arrays, and which corners came from primitives without them."""
        out = np.empty((T, 3, width))
        absent = np.zeros((T, 3), bool)
        row = 0
        for parts, t_local in groups:
            verts = np.concatenate([
                x if isinstance(x, np.ndarray) else np.full((x, width), fill) for x in parts
            ])
            lacks = np.concatenate([np.zeros(len(x), bool) if isinstance(x, np.ndarray) else np.ones(x, bool)
                                    for x in parts])
            out[row : row + len(t_local)] = np.take(verts, t_local, axis=0)
            absent[row : row + len(t_local)] = np.take(lacks, t_local)
            row += len(t_local)
        return out, absent

    corner_uvs = corner_normals = corner_colors = None
    if have_uv:
        corner_uvs, absent = corners(uvs, 2, 0.0)
        uv_missing = int(absent.any(axis=1).sum())
    if have_n:
        corner_normals, _ = corners(normals, 3, np.nan)  # NaN: no normal, finish() computes one
    if have_c:
        corner_colors, _ = corners(colors, 4, 1.0)

    materials = [r.material(i) for i in range(default_material)]
    if used_default:
        materials.append(Material(name="default"))
    r.stats["instances"] = len(mesh_names)
    return _common.finish(
        label,
        positions=np.concatenate(positions),
        triangles=np.concatenate(triangles),
        corner_uvs=corner_uvs,
        corner_normals=corner_normals,
        corner_colors=corner_colors,
        face_ids=np.arange(T),
        mesh_ids=np.concatenate(mesh_ids),
        material_ids=np.concatenate(material_ids),
        mesh_names=mesh_names,
        materials=materials,
        source=str(path),
        stats=r.stats,
        require_uvs=require_uvs,
        uv_missing=uv_missing,
    )
