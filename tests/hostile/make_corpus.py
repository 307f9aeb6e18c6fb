"""Writes the hostile-input corpus: broken, absurd and crafted meshes, archives and images, each with what must
happen to it (corpus/manifest.json). Deterministic: `python -m tests.hostile.make_corpus` rewrites the same files,
and test_corpus.py checks that the committed corpus is what this script makes. Files that are large on disk (bombs
of more than a few hundred KB) are made at test time by `big_cases()` instead.

Each case names its category, the role it is uploaded as (low or high), and two expectations, for the loader/CLI
and for the API: "refuse" (a MeshError / exit 2 / a 4xx problem, whose text holds every needle), "warn" (refused
so, or baked with the bad part left out and named in the report's warnings: a texture that is never decoded),
"any" (anything but a crash, a 5xx or a hang: odd but valid input may bake) or "skip".
"""
from __future__ import annotations

import io
import json
import struct
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CORPUS = HERE / "corpus"
sys.path.insert(0, str(HERE.parents[1]))

from tests.baker.test_io import Gltf, png_bytes  # noqa: E402  (the glTF builder and hand-written PNG)
from tests.hostile.conftest import HIGH_OBJ, LOW_OBJ  # noqa: E402

STAMP = (1980, 1, 1, 0, 0, 0)
ESCAPES = ["../../etc/passwd", "/etc/passwd", "file:///etc/passwd", "http://127.0.0.1:9/x.bin",
           "C:\\Windows\\x.bin", "%2e%2e%2f%2e%2e%2fetc%2fpasswd", "sub/../../x.bin", "//server/share/x.bin"]


def zip_bytes(members: dict, *, method=zipfile.ZIP_DEFLATED, link: str | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, STAMP)
            info.compress_type = method
            info.external_attr = 0o644 << 16
            zf.writestr(info, data)
        if link:
            info = zipfile.ZipInfo(link, STAMP)
            info.external_attr = (0o120777) << 16
            zf.writestr(info, "/etc/passwd")
    return buf.getvalue()


def expect(kind: str, *needles: str) -> dict:
    return {"expect": kind, "needles": list(needles)}


ANY = expect("any")
SKIP = expect("skip")


class Corpus:
    def __init__(self):
        self.files: dict[str, bytes] = {}
        self.cases: list[dict] = []

    def add(self, category, name, ext, data, loader, api, role="high", settings=None, note=""):
        fname = f"{name}.{ext}"
        assert fname not in self.files, fname
        self.files[fname] = data
        case = {"name": name, "category": category, "role": role, "file": fname, "loader": loader, "api": api}
        if settings:
            case["settings"] = settings
        if note:
            case["note"] = note
        self.cases.append(case)


def rng(seed):
    return np.random.default_rng(seed)


def flips(data: bytes, seed: int, n: int) -> bytes:
    b = bytearray(data)
    r = rng(seed)
    for _ in range(n):
        b[int(r.integers(len(b)))] ^= 1 << int(r.integers(8))
    return bytes(b)


TRI = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"


def tri_gltf(uv=True) -> Gltf:
    g = Gltf()
    pos = g.positions([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    attrs = {"POSITION": pos}
    if uv:
        attrs["TEXCOORD_0"] = g.accessor(np.array([[0, 0], [1, 0], [0, 1]], "<f4"), 5126, "VEC2")
    m = g.mesh([{"attributes": attrs, "indices": g.indices([0, 1, 2])}])
    g.node(mesh=m)
    return g


def glb_of(g: Gltf, doc=None) -> bytes:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        return g.glb(Path(d) / "x.glb", doc=doc).read_bytes()


def gltf_text(g: Gltf, doc=None, uri=None) -> bytes:
    import base64

    doc = doc or g._doc(uri or "data:application/octet-stream;base64," + base64.b64encode(bytes(g.bin)).decode())
    return json.dumps(doc).encode()


def obj_cases(c: Corpus):
    for k, cut in enumerate((7, 40, 95, 131, len(HIGH_OBJ) // 2)):
        c.add("obj", f"obj-truncated-{k}", "obj", HIGH_OBJ[:cut], ANY, ANY)
    for k in range(6):
        c.add("obj", f"obj-bitflip-{k}", "obj", flips(HIGH_OBJ, 100 + k, 1 + k), ANY, ANY)
    c.add("obj", "obj-binary-junk", "obj", bytes(rng(1).integers(0, 256, 4000, dtype=np.uint8)),
          expect("refuse"), expect("refuse", "not an OBJ"))
    c.add("obj", "obj-utf16", "obj", HIGH_OBJ.decode().encode("utf-16"), expect("refuse"), expect("refuse", "not an OBJ"))
    c.add("obj", "obj-index-huge", "obj", TRI + b"f 1/1 2/2 99999999999999999999999/3\n",
          expect("refuse", "line 7"), expect("refuse"))
    c.add("obj", "obj-index-zero", "obj", TRI + b"f 0/1 1/2 2/3\n", expect("refuse", "index 0"), expect("refuse", "index 0"))
    c.add("obj", "obj-index-negative", "obj", TRI + b"f -1/1 -2/2 -9/3\n", expect("refuse", "out of range"),
          expect("refuse", "out of range"))
    c.add("obj", "obj-index-out-of-range", "obj", TRI + b"f 1/1 2/2 4/3\n", expect("refuse", "out of range"),
          expect("refuse", "out of range"))
    c.add("obj", "obj-no-faces", "obj", TRI, expect("refuse", "no faces"), expect("refuse", "no faces"))
    c.add("obj", "obj-comments-only", "obj", b"# nothing\n" * 50, expect("refuse", "no faces"),
          expect("refuse", "no vertices"))
    c.add("obj", "obj-empty-statements", "obj", TRI + b"v\nf\n", expect("refuse", "without values"), expect("refuse"))
    c.add("obj", "obj-long-line", "obj", TRI + b"vt " + b"1 " * 30_000 + b"\nf 1/1 2/2 3/3\n",
          expect("refuse", "more than 3 numbers"), expect("refuse"))
    c.add("obj", "obj-face-3000-corners", "obj",
          b"".join(b"v %d %d 0\nvt 0 0\n" % (i % 317, i // 317) for i in range(3_000)) +
          b"f " + b" ".join(b"%d/%d" % (i, i) for i in range(1, 3_001)) + b"\n", ANY, ANY)
    c.add("obj", "obj-mtllib-escape", "obj", b"mtllib ../../../../etc/passwd\nmtllib /etc/shadow\n" + HIGH_OBJ, ANY, ANY)
    c.add("obj", "obj-mtllib-name-too-long", "obj", b"mtllib " + b"m" * 300 + b".mtl\n" + HIGH_OBJ, ANY, ANY,
          note="found by test_fuzz: ENAMETOOLONG from is_file() was a 500 and a traceback")


def geometry_cases(c: Corpus):
    c.add("geometry", "nan-coordinates", "obj", b"v 0 0 nan\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
          expect("refuse", "nan or infinite"), expect("refuse", "nan or infinite"))
    c.add("geometry", "inf-coordinates", "obj", b"v 0 0 1e999\nv 1 0 -inf\nv 0 1 0\nf 1 2 3\n",
          expect("refuse", "2 of 3 vertices"), expect("refuse", "nan or infinite"))
    c.add("geometry", "nan-uv-low", "obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt nan 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
          expect("refuse", "nan or infinite uv"), expect("refuse", "nan or infinite uv"), role="low")
    c.add("geometry", "inf-uv-low", "obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt inf 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
          expect("refuse", "nan or infinite uv"), expect("refuse", "nan or infinite uv"), role="low")
    c.add("geometry", "zero-area-only", "obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n",
          expect("refuse", "degenerate"), expect("refuse", "degenerate"))
    c.add("geometry", "zero-area-mixed", "obj", HIGH_OBJ + b"v 5 5 5\nf 1 2 26\nf 1 1 2\n", ANY, ANY)
    c.add("geometry", "duplicate-triangles", "obj", HIGH_OBJ + b"f 1/1 2/2 7/7\n" * 3, ANY, ANY)
    c.add("geometry", "zero-uv-area-low", "obj", b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n"
          b"f 1/1 2/2 3/3\nf 1/1 3/3 4/1\n", ANY, ANY, role="low")
    million = TRI + b"f 1/1 2/2 3/3\n" * 1_000_000
    c.add("geometry", "million-copies-zipped", "zip", zip_bytes({"copies.obj": million}),
          expect("any"), expect("refuse", "MESHBAKE_MAX_ZIP_RATIO"),
          note="14 MB of one face: the API refuses the zip as a bomb; the loader keeps one copy")
    g = tri_gltf()
    level = g.node(root=False, mesh=0)
    for _ in range(17):
        level = g.node(root=False, children=[level, level])
    g.doc["scenes"][0]["nodes"] = [level]
    c.add("geometry", "instanced-dag-131072", "glb", glb_of(g), SKIP, expect("refuse", "MESHBAKE_MAX_TRIANGLES"),
          note="2**17 instances of one triangle in 1 KB")
    g = tri_gltf()
    mid = g.node(root=False, children=[0] * 400)
    g.doc["nodes"][0] = {"mesh": 0}
    g.doc["scenes"][0]["nodes"] = [g.node(root=False, children=[mid] * 400)]
    c.add("geometry", "instanced-wide-160000", "glb", glb_of(g), expect("refuse", "100,000 mesh instances"),
          expect("refuse", "MESHBAKE_MAX_TRIANGLES"))


def gltf_cases(c: Corpus):
    base = tri_gltf()
    text = gltf_text(base)
    for k, cut in enumerate((1, len(text) // 3, len(text) - 2)):
        c.add("gltf", f"gltf-truncated-{k}", "gltf", text[:cut], expect("refuse"), expect("refuse"))
    for k in range(5):
        c.add("gltf", f"gltf-bitflip-{k}", "gltf", flips(text, 200 + k, 2), ANY, ANY)

    def mutated(name, mutate, loader, api, role="high"):
        g = tri_gltf()
        doc = g._doc()
        mutate(doc)
        c.add("gltf", name, "glb", glb_of(g, doc), loader, api, role=role)

    mutated("gltf-count-1e12", lambda d: d["accessors"][0].update(count=10**12), expect("refuse", "accessors[0]"),
            expect("refuse", "count too large"))
    mutated("gltf-count-negative", lambda d: d["accessors"][0].update(count=-5), expect("refuse", "count"),
            expect("refuse"))
    mutated("gltf-count-string", lambda d: d["accessors"][0].update(count="3"), expect("refuse", "count"),
            expect("refuse"))
    mutated("gltf-index-count-1e12", lambda d: d["accessors"][2].update(count=10**12), expect("refuse"),
            expect("refuse", "MESHBAKE_MAX_TRIANGLES"))
    mutated("gltf-component-type", lambda d: d["accessors"][0].update(componentType=5999),
            expect("refuse", "componenttype"), expect("refuse"))
    mutated("gltf-indices-float", lambda d: d["accessors"][2].update(componentType=5126),
            expect("refuse", "unsigned"), expect("refuse"))
    mutated("gltf-bufferview-past-end", lambda d: d["bufferViews"][0].update(byteOffset=2**40),
            expect("refuse", "run past"), expect("refuse", "run past"))
    mutated("gltf-stride-1", lambda d: d["bufferViews"][0].update(byteStride=1), expect("refuse", "bytestride"),
            expect("refuse"))
    mutated("gltf-buffer-length-huge", lambda d: d["buffers"][0].update(byteLength=2**62), expect("refuse"),
            expect("refuse"))
    mutated("gltf-node-cycle", lambda d: d["nodes"][0].update(children=[0]), expect("refuse", "cycle"),
            expect("refuse", "cycle"))
    mutated("gltf-scene-missing", lambda d: d.update(scene=7), expect("refuse", "scenes[7]"), expect("refuse"))
    mutated("gltf-mesh-missing", lambda d: d["nodes"][0].update(mesh=9), expect("refuse", "meshes[9]"),
            expect("refuse"))
    mutated("gltf-draco-required", lambda d: d.update(extensionsRequired=["KHR_draco_mesh_compression"]),
            expect("refuse", "draco"), expect("refuse"))
    mutated("gltf-version-1", lambda d: d["asset"].update(version="1.0"), expect("refuse", "version"),
            expect("refuse", "only glTF 2.0"))
    mutated("gltf-matrix-short", lambda d: d["nodes"][0].update(matrix=[1, 0, 0]), expect("refuse", "matrix"),
            expect("refuse"))
    mutated("gltf-fields-wrong-types", lambda d: d.update(meshes={"a": 1}, accessors="x"), expect("refuse"),
            expect("refuse"))

    g = tri_gltf()
    idx = g.indices([0, 1, 7])
    g.doc["meshes"][0]["primitives"][0]["indices"] = idx
    c.add("gltf", "gltf-index-out-of-range", "glb", glb_of(g), expect("refuse", "out of range"),
          expect("refuse", "out of range"))
    g = Gltf()
    pos = g.positions([[0, 0, np.nan], [1, 0, 0], [0, 1, np.inf]])
    g.node(mesh=g.mesh([{"attributes": {"POSITION": pos}}]))
    c.add("gltf", "gltf-nan-positions", "glb", glb_of(g), expect("refuse", "nan or infinite"),
          expect("refuse", "nan or infinite"))
    g = tri_gltf()
    g.doc["accessors"][1] = dict(g.doc["accessors"][1])
    uv = g.accessor(np.array([[0, 0], [np.inf, 0], [0, 1]], "<f4"), 5126, "VEC2")
    g.doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"] = uv
    c.add("gltf", "gltf-inf-uv-low", "glb", glb_of(g), expect("refuse", "nan or infinite uv"),
          expect("refuse", "nan or infinite uv"), role="low")
    g = tri_gltf()
    si = g.view(np.array([200], "<u1").tobytes())
    sv = g.view(np.array([[2, 2, 0]], "<f4").tobytes())
    g.doc["accessors"][0]["sparse"] = {"count": 1, "indices": {"bufferView": si, "componentType": 5121},
                                       "values": {"bufferView": sv}}
    c.add("gltf", "gltf-sparse-out-of-range", "glb", glb_of(g), expect("refuse", "sparse index"), expect("refuse"))
    c.add("gltf", "gltf-deep-json", "gltf", b"[" * 20_000 + b"]" * 20_000, expect("refuse"), expect("refuse"))
    c.add("gltf", "gltf-not-object", "gltf", b"[1, 2, 3]", expect("refuse", "not an object"), expect("refuse"))
    c.add("gltf", "gltf-empty-object", "gltf", b"{}", expect("refuse"), expect("refuse", "no 'asset'"))
    c.add("gltf", "gltf-not-utf8", "gltf", b'{"asset": {"version": "2.0\xff\xfe"}}', expect("refuse"),
          expect("refuse"))
    c.add("gltf", "gltf-nan-count-json", "gltf",
          gltf_text(base).replace(b'"count": 3', b'"count": NaN', 1), expect("refuse"), expect("refuse"))
    c.add("gltf", "gltf-inf-count-json", "gltf",
          gltf_text(base).replace(b'"count": 3', b'"count": 1e400', 1), expect("refuse"), expect("refuse"))


def glb_cases(c: Corpus):
    good = glb_of(tri_gltf())
    js = struct.unpack_from("<I", good, 12)[0]
    for k, cut in enumerate((3, 11, 19, 20 + js // 2, 20 + js + 6, len(good) - 4)):
        c.add("glb", f"glb-truncated-{k}", "glb", good[:cut], expect("refuse", "truncated"), expect("refuse"))
    for k in range(8):
        c.add("glb", f"glb-bitflip-{k}", "glb", flips(good, 300 + k, 1 + k % 3), ANY, ANY)
    c.add("glb", "glb-length-huge", "glb", good[:8] + struct.pack("<I", 2**32 - 1) + good[12:],
          expect("refuse", "truncated"), expect("refuse"))
    c.add("glb", "glb-chunk-length-huge", "glb", good[:12] + struct.pack("<I", 2**31) + good[16:],
          expect("refuse", "truncated"), expect("refuse"))
    c.add("glb", "glb-version-1", "glb", good[:4] + struct.pack("<I", 1) + good[8:], expect("refuse", "version 1"),
          expect("refuse", "version 1"))
    c.add("glb", "glb-first-chunk-bin", "glb", good[:16] + struct.pack("<I", 0x004E4942) + good[20:],
          expect("refuse", "first chunk"), expect("refuse"))
    c.add("glb", "glb-magic-only", "glb", b"glTF", expect("refuse", "truncated"), expect("refuse"))
    c.add("glb", "glb-json-not-utf8", "glb", good[:20] + b"\xff\xfe" + good[22:], expect("refuse"), expect("refuse"))


def uri_cases(c: Corpus):
    g = tri_gltf()
    for k, uri in enumerate(ESCAPES):
        c.add("uri-escape", f"buffer-uri-escape-{k}", "gltf", gltf_text(g, uri=uri), expect("refuse", "refused"),
              expect("refuse", "refused"), note=uri)
    bin_ = bytes(g.bin)
    for k, uri in enumerate(ESCAPES):
        doc = g._doc("t.bin")
        doc["images"] = [{"uri": uri}]
        doc["textures"] = [{"source": 0}]
        doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        doc["meshes"][0]["primitives"][0]["material"] = 0
        c.add("uri-escape", f"image-uri-escape-{k}", "zip",
              zip_bytes({"scene/t.gltf": json.dumps(doc).encode(), "scene/t.bin": bin_}), ANY, ANY,
              settings={"maps": ["normal", "basecolor"]}, note=uri)
    c.add("uri-escape", "buffer-uri-too-long", "gltf", gltf_text(g, uri="b" * 300 + ".bin"),
          expect("refuse", "too long"), expect("refuse"))
    doc = g._doc("t.bin")
    doc["images"] = [{"uri": "i" * 300 + ".png"}]
    c.add("uri-escape", "image-uri-too-long", "zip",
          zip_bytes({"scene/t.gltf": json.dumps(doc).encode(), "scene/t.bin": bin_}), ANY, ANY)
    c.add("uri-escape", "obj-texture-escape", "zip",
          zip_bytes({"m/m.obj": b"mtllib m.mtl\nusemtl a\n" + HIGH_OBJ,
                     "m/m.mtl": b"newmtl a\nmap_Kd /etc/passwd\nmap_Ke ../../../etc/shadow\n"}), ANY, ANY,
          settings={"maps": ["normal", "basecolor"]})


def data_uri_cases(c: Corpus):
    g = tri_gltf()
    c.add("data-uri", "data-uri-not-base64", "gltf",
          gltf_text(g, uri="data:application/octet-stream;base64,@@@not*base64"), expect("refuse", "base64"),
          expect("refuse", "base64"))
    c.add("data-uri", "data-uri-not-base64-kind", "gltf", gltf_text(g, uri="data:text/plain,abc"),
          expect("refuse", "only base64"), expect("refuse", "only base64"))
    import base64

    payload = base64.b64encode(bytes(rng(5).integers(0, 256, 30_000, dtype=np.uint8))).decode()
    doc = g._doc("data:application/octet-stream;base64," + payload)
    doc["buffers"][0]["byteLength"] = 10**9
    c.add("data-uri", "data-uri-shorter-than-declared", "gltf", json.dumps(doc).encode(),
          expect("refuse", "bytelength"), expect("refuse", "bytelength"))
    doc = g._doc("data:application/octet-stream;base64," + "A" * 40_000_000)
    doc["buffers"][0]["byteLength"] = 30_000_000
    c.add("data-uri", "data-uri-30mb-zipped", "zip", zip_bytes({"big.gltf": json.dumps(doc).encode()}),
          ANY, expect("refuse", "MESHBAKE_MAX_ZIP_RATIO"))


def zip_cases(c: Corpus):
    ok = {"m.obj": HIGH_OBJ}
    c.add("zip", "zip-bomb-ratio", "zip", zip_bytes({"m.obj": HIGH_OBJ, "tex.png": bytes(30 << 20)}),
          expect("refuse", "MESHBAKE_MAX_ZIP_RATIO"), expect("refuse", "MESHBAKE_MAX_ZIP_RATIO"))
    c.add("zip", "zip-many-members", "zip", zip_bytes({**ok, **{f"t/{i}.txt": b"x" for i in range(1001)}}),
          expect("refuse", "MESHBAKE_MAX_ZIP_MEMBERS"), expect("refuse", "MESHBAKE_MAX_ZIP_MEMBERS"))
    for k, name in enumerate(["../../evil.obj", "/etc/evil.obj", "a\\..\\..\\evil.obj", "C:/evil.obj",
                              "ok/../../evil.obj"]):
        c.add("zip", f"zip-unsafe-name-{k}", "zip", zip_bytes({name: HIGH_OBJ}), expect("refuse", "unsafe name"),
              expect("refuse", "unsafe name"), note=name)
    c.add("zip", "zip-unsafe-texture-name", "zip", zip_bytes({**ok, "../../../tmp/evil.png": b"x"}),
          expect("refuse", "unsafe name"), expect("refuse", "unsafe name"))
    c.add("zip", "zip-symlink", "zip", zip_bytes(ok, link="tex.png"), expect("refuse", "link"),
          expect("refuse", "link"))
    c.add("zip", "zip-duplicate-names", "zip", zip_bytes({"a.obj": HIGH_OBJ, "dir/x.png": b"1", "DIR/X.PNG": b"2"}),
          expect("refuse", "twice"), expect("refuse", "twice"))
    enc = bytearray(zip_bytes(ok, method=zipfile.ZIP_STORED))
    enc[6] |= 1  # general purpose flag: encrypted, in the local header
    cd = enc.rfind(b"PK\x01\x02")
    enc[cd + 8] |= 1  # and in the central directory
    c.add("zip", "zip-encrypted", "zip", bytes(enc), expect("refuse", "encrypted"), expect("refuse", "encrypted"))
    lying = bytearray(zip_bytes({"m.obj": HIGH_OBJ * 4}))
    cd = lying.rfind(b"PK\x01\x02")
    struct.pack_into("<I", lying, 22, 100)  # local header: uncompressed size 100
    struct.pack_into("<I", lying, cd + 24, 100)  # central directory: the same lie
    c.add("zip", "zip-lying-size", "zip", bytes(lying), expect("refuse"), expect("refuse"))
    method = bytearray(zip_bytes(ok))
    cd = method.rfind(b"PK\x01\x02")
    struct.pack_into("<H", method, 8, 99)
    struct.pack_into("<H", method, cd + 10, 99)
    c.add("zip", "zip-unknown-compression", "zip", bytes(method), expect("refuse"), expect("refuse"))
    whole = zip_bytes({"m.obj": HIGH_OBJ * 8})
    c.add("zip", "zip-truncated", "zip", whole[: len(whole) // 2], expect("refuse", "not a valid zip"),
          expect("refuse", "not a valid zip"))
    c.add("zip", "zip-empty", "zip", zip_bytes({}), expect("refuse", "no mesh"), expect("refuse", "no mesh"))
    c.add("zip", "zip-nested-zip", "zip", zip_bytes({"inner.zip": zip_bytes(ok)}), expect("refuse", "no mesh"),
          expect("refuse", "no mesh"))
    c.add("zip", "zip-two-meshes", "zip", zip_bytes({"a.obj": HIGH_OBJ, "b/c.glb": b"glTF"}),
          expect("refuse", "2 meshes"), expect("refuse", "2 meshes"))
    c.add("zip", "zip-long-name", "zip", zip_bytes({**ok, "t/" + "x" * 300 + ".png": b"x"}), expect("refuse"),
          expect("refuse"))
    c.add("zip", "zip-deep-folders", "zip", zip_bytes({"/".join(["d"] * 60) + "/m.obj": HIGH_OBJ}), ANY, ANY)
    c.add("zip", "zip-unicode-names", "zip", zip_bytes({"m\u202egpj.obj": HIGH_OBJ, "\u00e9t\u00e9/\u4e2d.png": b"x"}),
          ANY, ANY)
    c.add("zip", "zip-not-a-zip", "zip", b"PK\x03\x04" + bytes(200), expect("refuse"), expect("refuse"))


def png_header(w: int, h: int, depth=8, colour=6) -> bytes:
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b"")


def real_png_bomb(side: int = 30000) -> bytes:
    """A valid 1-bit grey PNG of side x side pixels: ~112 MB of pixel rows that deflate to ~110 KB."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    row = b"\x00" + bytes((side + 7) // 8)
    comp = zlib.compressobj(9)
    parts = [comp.compress(row * 1000) for _ in range(side // 1000)]
    parts.append(comp.compress(row * (side % 1000)) + comp.flush())
    ihdr = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b"")


def jpeg_with_size(w: int, h: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (8, 8), (10, 20, 30)).save(buf, "JPEG", quality=90)
    b = bytearray(buf.getvalue())
    sof = b.find(b"\xff\xc0")
    struct.pack_into(">HH", b, sof + 5, h, w)
    return bytes(b)


def textured(image: bytes, name="tex.png") -> bytes:
    return zip_bytes({"m/m.obj": b"mtllib m.mtl\nusemtl a\n" + HIGH_OBJ, "m/m.mtl": f"newmtl a\nmap_Kd {name}\n".encode(),
                      f"m/{name}": image})


def image_cases(c: Corpus):
    bake = {"maps": ["normal", "basecolor"]}
    good = png_bytes(np.full((4, 4, 4), 128, np.uint8))
    c.add("image-bomb", "png-header-30000", "zip", textured(png_header(30000, 30000)),
          expect("warn", "bomb"), expect("warn", "bomb"), settings=bake)
    c.add("image-bomb", "png-header-65535x40000", "zip", textured(png_header(65535, 40000)),
          expect("warn"), expect("warn"), settings=bake)
    c.add("image-bomb", "png-header-9000", "zip", textured(png_header(9000, 9000)),
          expect("warn", "refused before decoding"), expect("warn", "refused before decoding"), settings=bake,
          note="81 M pixels: under Pillow's own bomb limit, over meshbake's 64 Mi")
    c.add("image-bomb", "jpeg-sof-60000", "zip", textured(jpeg_with_size(60000, 60000), "tex.jpg"),
          expect("warn", "bomb"), expect("warn", "bomb"), settings=bake)
    c.add("image-bomb", "png-zero-size", "zip", textured(png_header(0, 0)), expect("warn"), expect("warn"),
          settings=bake)
    c.add("image-bomb", "png-truncated", "zip", textured(good[:50]), expect("warn"), expect("warn"), settings=bake)
    bad_crc = bytearray(good)
    bad_crc[29] ^= 0xFF
    c.add("image-bomb", "png-bad-crc", "zip", textured(bytes(bad_crc)), expect("warn"), expect("warn"),
          settings=bake)
    c.add("image-bomb", "gif-named-png", "zip", textured(b"GIF89a" + bytes(40)), expect("warn", "not a png or jpeg"),
          expect("warn", "not a PNG or JPEG"), settings=bake)
    g = tri_gltf()
    img = g.view(png_header(30000, 30000))
    g.doc["images"] = [{"bufferView": img, "mimeType": "image/png"}]
    g.doc["textures"] = [{"source": 0}]
    g.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    g.doc["meshes"][0]["primitives"][0]["material"] = 0
    c.add("image-bomb", "glb-embedded-bomb", "glb", glb_of(g), expect("warn", "bomb"), expect("warn", "bomb"),
          settings=bake)


def fbx_cases(c: Corpus):
    from tests.scenes import fbx_text, grid

    p, tri = grid(2)
    good = fbx_text({"board": (p, tri, p[tri][..., :2])}, [("board", "board")])
    c.add("fbx", "fbx-binary-junk", "fbx", b"Kaydara FBX Binary  \x00\x1a\x00" + bytes(rng(20).integers(0, 256, 2000,
          dtype=np.uint8)), expect("refuse", "cannot read FBX"), expect("refuse", "cannot read FBX"))
    c.add("fbx", "fbx-words", "fbx", b"not an fbx at all, just words\n", expect("refuse", "cannot read FBX"),
          expect("refuse", "cannot read FBX"))
    blender = (HERE.parents[0] / "baker" / "fbx" / "spot_low.fbx").read_bytes()
    for k, cut in enumerate((27, 1_000, 20_000)):
        c.add("fbx", f"fbx-blender-truncated-{k}", "fbx", blender[:cut], expect("refuse"), expect("refuse"))
    for k, cut in enumerate((60, len(good) // 2, len(good) - 3)):
        c.add("fbx", f"fbx-ascii-truncated-{k}", "fbx", good[:cut], ANY, ANY)
    for k in range(4):
        c.add("fbx", f"fbx-ascii-bitflip-{k}", "fbx", flips(good, 400 + k, 1 + k), ANY, ANY)
    c.add("fbx", "fbx-index-out-of-range", "fbx", good.replace(b"a: 0,1,-5", b"a: 0,99,-5", 1),
          expect("refuse", "cannot read FBX"), expect("refuse", "cannot read FBX"))
    c.add("fbx", "fbx-count-huge", "fbx", good.replace(f"Vertices: *{p.size}".encode(), b"Vertices: *999999999", 1),
          ANY, ANY, note="ufbx reads the values, not the count")
    c.add("fbx", "fbx-no-model", "fbx", good[: good.index(b"    Model:")] + b"}\nConnections:  {\n}\n",
          expect("refuse", "no visible meshes"), expect("refuse", "no visible meshes"))
    c.add("fbx", "fbx-no-uvs-low", "fbx", fbx_text({"board": (p, tri, None)}, [("board", "board")]),
          expect("refuse", "no UV"), expect("refuse", "no UV"), role="low")
    tile, tiles = grid(6)  # 72 triangles, drawn by 125 models: 9,000
    c.add("fbx", "fbx-instanced-9000", "fbx", fbx_text({"t": (tile, tiles, None)}, [(f"t{i}", "t") for i in range(125)]),
          ANY, expect("refuse", "MESHBAKE_MAX_TRIANGLES"), note="one geometry, 125 instances")


USD_TRI = (b'def Mesh "m" {\n  point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]\n  int[] faceVertexCounts = [3]\n'
           b"  int[] faceVertexIndices = [0, 1, 2]\n}\n")


def usd_cases(c: Corpus):
    from tests.scenes import grid, usda_instanced, usdz_bytes

    head = b"#usda 1.0\n"
    c.add("usd", "usda-unclosed", "usda", head + USD_TRI[:-3], expect("refuse", "cannot read USD"),
          expect("refuse", "cannot read USD"))
    c.add("usd", "usda-no-meshes", "usda", head + b'def Xform "empty" {}\n', expect("refuse", "no meshes"),
          expect("refuse", "no meshes"))
    c.add("usd", "usda-index-out-of-range", "usda", head + USD_TRI.replace(b"0, 1, 2", b"0, 1, 7"),
          expect("refuse", "point that does not exist"), expect("refuse", "point that does not exist"))
    c.add("usd", "usda-counts-mismatch", "usda", head + USD_TRI.replace(b"= [3]", b"= [4]"),
          expect("refuse", "faceVertexCounts add up"), expect("refuse", "faceVertexCounts add up"))
    c.add("usd", "usda-nan-points", "usda", head + USD_TRI.replace(b"(1,0,0)", b"(nan,0,inf)"),
          expect("refuse", "nan or infinite"), expect("refuse", "nan or infinite"))
    c.add("usd", "usda-low-no-uvs", "usda", head + USD_TRI, expect("refuse", "no UV"), expect("refuse", "no UV"),
          role="low")
    c.add("usd", "usdc-junk", "usdc", b"PXR-USDC" + bytes(rng(21).integers(0, 256, 2000, dtype=np.uint8)),
          expect("refuse", "cannot read USD"), expect("refuse", "cannot read USD"))
    c.add("usd", "usdz-junk", "usdz", b"PK\x03\x04" + bytes(rng(22).integers(0, 256, 500, dtype=np.uint8)),
          expect("refuse", "cannot read USD"), expect("refuse", "cannot read USD"))
    for k, path in enumerate(ESCAPES):
        c.add("usd-escape", f"usda-sublayer-escape-{k}", "usda",
              head + b"(\n  subLayers = [@" + path.encode() + b".usda@]\n)\n" + USD_TRI, ANY,
              expect("refuse", "is not read"), note=path)
    arcs = {"reference": b'def "r" (references = @/etc/evil.usda@</m>) {}\n',
            "payload": b'def "r" (payload = @../../evil.usda@</m>) {}\n',
            "variant": b'def "v" (variantSets = "s"\n  variants = { string s = "one" }) {\n  variantSet "s" = {\n'
                       b'    "one" (references = @/etc/evil.usda@) {}\n  }\n}\n',
            "clip": b'def "c" (clips = { dictionary default = { asset[] assetPaths = [@/etc/evil.usda@]\n'
                    b'  string primPath = "/m"\n  double2[] active = [(0, 0)] } }) {}\n'}
    for kind, text in arcs.items():
        c.add("usd-escape", f"usda-{kind}-escape", "usda", head + USD_TRI + text, ANY, expect("refuse", "is not read"))
    c.add("usd-escape", "usdz-layer-escape", "usdz",
          usdz_bytes({"root.usda": head + b"(\n  subLayers = [@../../evil.usda@]\n)\n" + USD_TRI}), ANY,
          expect("refuse", "is not read"))
    c.add("usd", "usdz-nested-layers", "usdz",
          usdz_bytes({"root.usda": head + b'def "a" (references = @./geo.usda@</m>) {}\n', "geo.usda": head + USD_TRI}),
          ANY, ANY, note="a layer inside the package: read")
    c.add("usd", "usda-reference-cycle", "usda",
          head + b'def "a" (references = </b>) {}\ndef "b" (references = </a>) {}\n' + USD_TRI, ANY, ANY)
    tile, tiles = grid(8)  # 128 triangles, drawn 2^7 times: 16,384
    c.add("usd", "usda-instanced-16384", "usda", usda_instanced(tile, tiles, 7), ANY,
          expect("refuse", "MESHBAKE_MAX_TRIANGLES"), note="nested instanceable references")


def build() -> Corpus:
    c = Corpus()
    for part in (obj_cases, geometry_cases, gltf_cases, glb_cases, uri_cases, data_uri_cases, zip_cases, image_cases,
                 fbx_cases, usd_cases):
        part(c)
    return c


def big_cases() -> list[tuple[dict, bytes]]:
    """Cases too large to keep in git, made at test time."""
    bake = {"maps": ["normal", "basecolor"]}
    return [({"name": "png-real-bomb-30000", "category": "image-bomb", "role": "high", "file": "bomb.zip",
              "settings": bake, "loader": expect("warn", "bomb"), "api": expect("warn", "bomb"),
              "note": "a valid 30000 x 30000 PNG, 112 MB of pixels"}, textured(real_png_bomb())),
            ({"name": "obj-over-upload-limit", "category": "obj", "role": "high", "file": "big.obj",
              "loader": ANY, "api": expect("refuse", "MESHBAKE_MAX_UPLOAD_BYTES")}, HIGH_OBJ + b"# pad\n" * 700_000)]


def write(folder: Path = CORPUS) -> Corpus:
    c = build()
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.iterdir():
        old.unlink()
    for name, data in c.files.items():
        (folder / name).write_bytes(data)
    (folder / "manifest.json").write_text(json.dumps({"low": "quad with UVs (tests/hostile/conftest.py LOW_OBJ)",
                                                      "cases": c.cases}, indent=1) + "\n")
    return c


if __name__ == "__main__":
    c = write()
    print(f"{len(c.cases)} cases, {sum(map(len, c.files.values())):,} bytes in {CORPUS}")
