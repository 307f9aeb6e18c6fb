"""Intake of uploads: a quick look at meshes (against facts stated in shared/meshes/README.md) and safe zip
extraction (names, links, bombs, counts)."""
import io
import json
import stat
import struct
import zipfile
from pathlib import Path

import pytest

from baker.errors import MeshError
from service.errors import InvalidUpload, LimitExceeded
from service.uploads.archive import ZipLimits, extract
from service.uploads.inspect import inspect_mesh
from service.uploads.ingest import clean_filename, receive

LIMITS = ZipLimits(max_total=50 << 20, max_ratio=100, max_members=20)


def test_spot_triangle_counts_match_the_readme(meshes):
    spot = meshes / "spot"
    assert inspect_mesh("high", spot / "spot_high.obj").triangles == 5856
    assert inspect_mesh("low", spot / "spot_low.obj").triangles == 1664
    glb = inspect_mesh("high", spot / "spot_high.glb")
    assert (glb.format, glb.triangles, glb.has_uvs) == ("glb", 5856, True)
    assert inspect_mesh("low", spot / "spot_low.glb").triangles == 1664
    # The control cage has 4 triangles, 160 quads and 16 pentagons (counted with awk): 4 + 320 + 48 triangles,
    # the 372 that the README lists.
    assert inspect_mesh("high", spot / "spot_control_mesh.obj").triangles == 372


@pytest.mark.parametrize("content, message", [
    (b"\x00\x01binary\xff" * 10, "binary data"),
    (b"# just a comment\n", "no vertices"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    (b"v 0 0 0\nv 1 0 0\nf 1 2\n", "line 3: a face needs at least 3 vertices"),
])
def test_malformed_obj_says_what_is_wrong(tmp_path, content, message):
    path = tmp_path / "m.obj"
    path.write_bytes(content)
    with pytest.raises(MeshError, match=message) as info:
        inspect_mesh("high", path)
    assert info.value.field == "high"


def test_gltf_with_a_buffer_that_was_not_uploaded(tmp_path):
    doc = {"asset": {"version": "2.0"}, "buffers": [{"uri": "scene.bin", "byteLength": 36}],
           "accessors": [{"count": 3, "componentType": 5126, "type": "VEC3"}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]}
    (tmp_path / "m.gltf").write_text(json.dumps(doc))
    with pytest.raises(MeshError, match="'scene.bin', which was not uploaded"):
        inspect_mesh("high", tmp_path / "m.gltf")
    (tmp_path / "scene.bin").write_bytes(bytes(36))
    assert inspect_mesh("high", tmp_path / "m.gltf").triangles == 1


def test_truncated_glb_and_not_json(tmp_path):
    (tmp_path / "t.glb").write_bytes(b"glTF" + struct.pack("<II", 2, 1000))
    with pytest.raises(MeshError, match="truncated"):
        inspect_mesh("high", tmp_path / "t.glb")
    (tmp_path / "j.gltf").write_text("{not json")
    with pytest.raises(MeshError, match="not valid glTF JSON"):
        inspect_mesh("high", tmp_path / "j.gltf")


def _zip(path: Path, members: dict, *, link: str | None = None) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
        if link:
            info = zipfile.ZipInfo(link)
            info.external_attr = (stat.S_IFLNK | 0o777) << 16
            zf.writestr(info, "/etc/passwd")
    return path


def test_zip_of_obj_with_mtl_and_texture_extracts_in_place(tmp_path, meshes):
    spot = meshes / "spot"
    z = _zip(tmp_path / "high.zip", {
        "spot/spot_high.obj": (spot / "spot_high.obj").read_bytes(),
        "spot/spot_high.mtl": (spot / "spot_high.mtl").read_bytes(),
        "spot/spot_texture.png": (spot / "spot_texture.png").read_bytes(),
        "__MACOSX/spot/._spot_high.obj": b"junk",
    })
    dest = tmp_path / "out"
    mesh = extract("high", z, dest, LIMITS)
    assert mesh.as_posix() == "spot/spot_high.obj"
    assert (dest / "spot" / "spot_texture.png").read_bytes() == (spot / "spot_texture.png").read_bytes()
    assert not (dest / "__MACOSX").exists()
    assert inspect_mesh("high", dest / mesh).warnings == []  # the MTL came along


@pytest.mark.parametrize("name", ["../evil.obj", "a/../../evil.obj", "/abs/evil.obj", "C:/evil.obj",
                                  "dir\\..\\evil.obj"])
def test_zip_with_unsafe_names_is_refused(tmp_path, name):
    z = _zip(tmp_path / "x.zip", {name: b"v 0 0 0\n"})
    with pytest.raises(InvalidUpload, match="unsafe name"):
        extract("high", z, tmp_path / "out", LIMITS)
    assert not (tmp_path / "evil.obj").exists()


def test_zip_with_a_link_is_refused(tmp_path):
    z = _zip(tmp_path / "x.zip", {"m.obj": b"v 0 0 0\n"}, link="texture.png")
    with pytest.raises(InvalidUpload, match="link"):
        extract("high", z, tmp_path / "out", LIMITS)


def test_zip_bomb_is_refused_by_ratio_before_extraction(tmp_path):
    z = _zip(tmp_path / "bomb.zip", {"m.obj": b"v 0 0 0\n", "big.png": bytes(40 << 20)})
    with pytest.raises(LimitExceeded, match="MESHBAKE_MAX_ZIP_RATIO"):
        extract("high", z, tmp_path / "out", LIMITS)
    assert not (tmp_path / "out" / "big.png").exists()


def test_zip_total_and_member_count_limits(tmp_path):
    z = _zip(tmp_path / "many.zip", {f"t{i}.png": b"x" for i in range(25)} | {"m.obj": b"v 0 0 0\n"})
    with pytest.raises(LimitExceeded, match="MESHBAKE_MAX_ZIP_MEMBERS"):
        extract("high", z, tmp_path / "o1", LIMITS)
    z = _zip(tmp_path / "big.zip", {"m.obj": b"v 0 0 0\n", "a.bin": bytes(2000)})
    with pytest.raises(LimitExceeded, match="MESHBAKE_MAX_UNZIPPED_BYTES"):
        extract("high", z, tmp_path / "o2", ZipLimits(max_total=1000, max_ratio=1000, max_members=10))


def test_zip_must_hold_exactly_one_mesh(tmp_path):
    with pytest.raises(InvalidUpload, match="no mesh"):
        extract("high", _zip(tmp_path / "a.zip", {"t.png": b"x"}), tmp_path / "o1", LIMITS)
    with pytest.raises(InvalidUpload, match="2 meshes"):
        extract("high", _zip(tmp_path / "b.zip", {"a.obj": b"v", "b.glb": b"g"}), tmp_path / "o2", LIMITS)
    (tmp_path / "c.zip").write_bytes(b"PK\x03\x04 this is not really a zip")
    with pytest.raises(InvalidUpload, match="not a valid zip"):
        extract("high", tmp_path / "c.zip", tmp_path / "o3", LIMITS)


def test_receive_checks_kind_uvs_triangles_and_bytes(tmp_path, meshes):
    spot = meshes / "spot"
    kw = dict(budget=10 << 20, upload_limit=10 << 20, zip_limits=LIMITS, max_triangles=10_000)
    with open(spot / "spot_low.obj", "rb") as f:
        item, path = receive("low", "spot_low.obj", f, tmp_path / "a", **kw)
    assert (item.format, item.triangles, item.size) == ("obj", 1664, (spot / "spot_low.obj").stat().st_size)
    assert item.key == f"sha256/{item.sha256[:2]}/{item.sha256}"
    with pytest.raises(InvalidUpload, match="not a file meshbake reads"):
        receive("low", "model.blend", io.BytesIO(b"x"), tmp_path / "b", **kw)
    with pytest.raises(MeshError, match="has no UVs"):
        receive("low", "tri.obj", io.BytesIO(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), tmp_path / "c", **kw)
    with open(spot / "spot_high.obj", "rb") as f, pytest.raises(LimitExceeded, match="MESHBAKE_MAX_TRIANGLES"):
        receive("high", "spot_high.obj", f, tmp_path / "d", **{**kw, "max_triangles": 5000})
    with open(spot / "spot_high.obj", "rb") as f, pytest.raises(LimitExceeded, match="MESHBAKE_MAX_UPLOAD_BYTES"):
        receive("high", "spot_high.obj", f, tmp_path / "e", **{**kw, "budget": 1000, "upload_limit": 1000})


def test_client_filenames_are_cleaned():
    assert clean_filename("../../etc/passwd", "low") == "passwd"
    assert clean_filename("C:\\Users\\me\\spot low.obj", "low") == "spot low.obj"
    assert clean_filename("", "high") == "high"
    assert clean_filename("a\x00b;rm -rf.obj", "low") == "a_b_rm -rf.obj"


def test_zip_whose_header_claims_an_unknown_version_is_refused(tmp_path):
    """zipfile raises NotImplementedError (not BadZipFile) for a central directory needing version > 6.3."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("m.obj", "v 0 0 0\n")
    data = bytearray(buf.getvalue())
    central = data.index(b"PK\x01\x02")
    data[central + 6] = 84  # "version needed to extract": 8.4
    (tmp_path / "u.zip").write_bytes(bytes(data))
    with pytest.raises(InvalidUpload, match="not a valid zip"):
        extract("high", tmp_path / "u.zip", tmp_path / "out", ZipLimits(1 << 20, 100.0, 10))
