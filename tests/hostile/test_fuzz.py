"""Property-based fuzzing (hypothesis) of everything that parses client bytes: glTF documents with hostile values
in any field, OBJ files built from hostile tokens, bit-flipped zips, PNGs and JPEGs, and settings JSON. The
property is the same everywhere: the input's own error (MeshError, a service error, a settings problem) or a
valid result; any other exception would be a 500 in the API and a traceback in the CLI."""
from __future__ import annotations

import io
import json
import math
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baker.errors import MeshError
from service.errors import ServiceError

from . import make_corpus, tally
from .conftest import HIGH_OBJ
from .guards import FileAudit, no_hang

FUZZ = settings(max_examples=150, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

hostile_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.integers(0, 3), st.just("2.0"), st.sampled_from([0, 1, -1, 2**31, 2**32, 2**63, 10**12]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from(["../../etc/passwd", "/etc/passwd", "file:///etc/passwd", "data:,", "http://127.0.0.1:9/"]))
hostile_values = st.recursive(hostile_scalars, lambda inner: st.lists(inner, max_size=4) |
                              st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=8)


def _paths(doc, prefix=()):
    """Every (path, value) in a JSON document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


def _set(doc, path, value):
    if not path:
        return value
    node = doc
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return doc


def _textured_gltf():
    g = make_corpus.tri_gltf()
    png = make_corpus.png_bytes(np.full((2, 2, 4), 9, np.uint8))
    g.doc["images"] = [{"bufferView": g.view(png), "mimeType": "image/png"}]
    g.doc["textures"] = [{"source": 0}]
    g.doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "baseColorFactor": [1, 1, 1, 1]}}]
    g.doc["meshes"][0]["primitives"][0]["material"] = 0
    g.doc["nodes"][0].update(translation=[1, 2, 3], rotation=[0, 0, 0, 1], scale=[1, 1, 1])
    return g


GLTF = _textured_gltf()
GLTF_PATHS = [p for p, _ in _paths(GLTF._doc())]


def _read_both(path, category):
    """The submission check and the loader on one file: (outcome, where)."""
    from baker.io import load_mesh
    from baker.io.images import texture_array
    from service.uploads.inspect import inspect_mesh

    outcomes = []
    for step in ("inspect", "load"):
        try:
            with no_hang(30):
                if step == "inspect":
                    inspect_mesh("high", path)
                else:
                    mesh = load_mesh(path, role="high")
                    for m in mesh.materials:
                        texture_array(m.base_color_texture)
            outcomes.append("ok")
        except (MeshError, ServiceError) as exc:
            assert exc.detail and isinstance(exc.detail, str)
            outcomes.append("refused")
    tally.record(category, f"inspect {outcomes[0]}, load {outcomes[1]}")


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(GLTF_PATHS), hostile_values), min_size=1, max_size=3), st.booleans())
def test_gltf_fields_with_hostile_values(tmp_path, edits, as_glb):
    doc = GLTF._doc() if as_glb else GLTF._doc("f.bin")
    for path, value in edits:
        try:
            doc = _set(doc, path, value)
        except (KeyError, IndexError, TypeError):  # an earlier edit replaced the parent
            continue
    target = tmp_path / ("f.glb" if as_glb else "f.gltf")
    try:
        text = json.dumps(doc)
    except (TypeError, ValueError):
        return
    if as_glb:
        GLTF.glb(target, doc=doc if isinstance(doc, dict) else {"x": doc})
    else:
        (tmp_path / "f.bin").write_bytes(bytes(GLTF.bin))
        target.write_text(text)
    with FileAudit() as audit:
        _read_both(target, "fuzz:gltf-fields")
    assert not audit.read_forbidden()


obj_token = st.one_of(
    st.sampled_from(["1", "2", "3", "-1", "0", "nan", "inf", "-inf", "1e999", "1e-320", "99999999999999999999",
                     "1/1", "1//1", "1/1/1", "/", "//", "-", "+", "0x10", "١", "", "\\", "#"]),
    st.integers(-5, 8).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr))
obj_line = st.tuples(st.sampled_from(["v", "vt", "vn", "f", "o", "g", "usemtl", "mtllib", "s", "l", "#", "vx", ""]),
                     st.lists(obj_token, max_size=7)).map(lambda t: " ".join([t[0], *t[1]]))


@FUZZ
@given(st.lists(obj_line, max_size=25), st.sampled_from(["\n", "\r\n", "\r"]))
def test_obj_from_hostile_tokens(tmp_path, lines, eol):
    path = tmp_path / "f.obj"
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1 2 3\n" + eol.join(lines).encode("utf-8", "surrogatepass"))
    with FileAudit() as audit:
        _read_both(path, "fuzz:obj-tokens")
    assert not audit.read_forbidden()


def _flip(data: bytes, flips, cut):
    b = bytearray(data[: cut % (len(data) + 1)] if cut is not None else data)
    for pos, bit in flips:
        if b:
            b[pos % len(b)] ^= 1 << bit
    return bytes(b)


damage = st.tuples(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 7)), min_size=1, max_size=6),
                   st.none() | st.integers(0, 10**6))
ZIP = make_corpus.textured(make_corpus.png_bytes(np.full((4, 4, 4), 7, np.uint8)))


@FUZZ
@given(damage)
def test_damaged_zip_extracts_inside_its_folder_or_is_refused(tmp_path, d):
    from service.uploads.archive import ZipLimits, extract
    from service.uploads.inspect import inspect_mesh

    raw = tmp_path / "u.zip"
    raw.write_bytes(_flip(ZIP, *d))
    dest = tmp_path / "files"
    with FileAudit() as audit, no_hang(30):
        try:
            member = extract("high", raw, dest, ZipLimits(50 << 20, 200.0, 100))
            inspect_mesh("high", dest / member)
            outcome = "extracted"
        except (ServiceError, MeshError) as exc:
            assert exc.detail
            outcome = "refused"
    assert not audit.written_outside(tmp_path), audit.written_outside(tmp_path)
    tally.record("fuzz:zip-damage", outcome)


PNG = make_corpus.png_bytes(np.arange(8 * 8 * 4, dtype=np.uint8).reshape(8, 8, 4))
JPEG = make_corpus.jpeg_with_size(8, 8)


@FUZZ
@given(st.sampled_from(["png", "jpeg"]), damage)
def test_damaged_images_decode_or_raise_mesh_error(kind, d):
    from baker.io.images import decode_image

    data = _flip(PNG if kind == "png" else JPEG, *d)
    try:
        with no_hang(30):
            out = decode_image(data, name=f"fuzz.{kind}", max_pixels=1 << 20)
        assert out.ndim == 3 and out.shape[2] == 4 and out.dtype == np.uint8
        outcome = "decoded"
    except MeshError as exc:
        assert f"fuzz.{kind}" in exc.detail
        outcome = "refused"
    tally.record("fuzz:image-damage", f"{kind} {outcome}")


from baker.settings import BakeSettings  # noqa: E402

FIELDS = list(BakeSettings.model_fields) + ["webhook_url", "bogus"]


@settings(max_examples=400, deadline=None, database=None)
@given(st.dictionaries(st.sampled_from(FIELDS), hostile_values, max_size=5) | hostile_values)
def test_settings_json_is_a_settings_problem_or_valid(value):
    """Whatever JSON arrives as `settings`: an InvalidSettings/limit problem naming settings.<field>, or settings
    that serialise as strict JSON (no NaN or Infinity, which the API's responses cannot carry)."""
    from api.bakes.schemas import parse_settings
    from service.config import ServiceConfig
    from service.errors import InvalidSettings, LimitExceeded
    from service.limits import check_settings

    try:
        text = json.dumps(value)
    except (ValueError, TypeError):
        return
    try:
        bake, _ = parse_settings(text)
        check_settings(bake, ServiceConfig(_env_file=None))
    except (InvalidSettings, LimitExceeded) as exc:
        assert exc.detail.startswith("settings") or "settings." in exc.detail, exc.detail
        tally.record("fuzz:settings", "refused")
        return
    json.dumps(bake.model_dump(mode="json"), allow_nan=False)
    assert all(not isinstance(v, float) or math.isfinite(v) for v in bake.model_dump().values())
    tally.record("fuzz:settings", "valid")
