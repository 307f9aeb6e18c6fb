"""FBX and USD at intake: read by their loaders in a child process (service/uploads/quicklook.py), USD layers
checked from their text before anything is opened, and the split of one file into its low and high parts
(service/uploads/groups.py), against the parts it was made of."""
from pathlib import Path

import numpy as np
import pytest

from baker.errors import MeshError
from baker.io import load_mesh
from service.errors import LimitExceeded
from service.uploads import quicklook
from service.uploads.groups import missing_uvs, select, side_of, split_sides
from service.uploads.inspect import inspect_mesh
from tests.baker.test_groups import SHIFT, combine
from tests.scenes import fbx_text, grid, usda_instanced, usdz_bytes

pytest.importorskip("pxr", reason="usd-core is not installed (pip install 'meshbake[usd]')")
pytest.importorskip("ufbx", reason="ufbx is not installed (pip install 'meshbake[fbx]')")

FBX = Path(__file__).resolve().parents[1] / "baker" / "fbx"
TRI = b'#usda 1.0\ndef Mesh "m" {\n  point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]\n  int[] faceVertexCounts = [3]\n' \
      b"  int[] faceVertexIndices = [0, 1, 2]\n}\n"


def test_fbx_and_usd_counts_uvs_and_parts_are_the_objs(meshes, tmp_path):
    """Blender's FBX of Spot holds the OBJ's triangles (shared/meshes/README.md: 1,664 and 5,856)."""
    low = inspect_mesh("low", FBX / "spot_low.fbx", max_triangles=10_000, require_uvs=True, parts=True)
    assert (low.format, low.triangles, low.has_uvs, low.uv_missing) == ("fbx", 1664, True, 0)
    assert low.parts == [{"name": "spot_low", "triangles": 1664, "uv_missing": 0}]
    assert inspect_mesh("high", FBX / "spot_high_ascii.fbx", max_triangles=10_000).triangles == 5856
    with pytest.raises(LimitExceeded, match="MESHBAKE_MAX_TRIANGLES") as exc:
        inspect_mesh("high", FBX / "spot_high.fbx", max_triangles=5000)
    assert exc.value.field == "high"
    (tmp_path / "pkg.usdz").write_bytes(usdz_bytes({"root.usda": b'#usda 1.0\ndef "a" (references = @./g.usda@</m>) '
                                                                  b'{}\ndef "b" (references = @./g.usda@</m>) {}\n',
                                                    "g.usda": TRI}))
    pkg = inspect_mesh("high", tmp_path / "pkg.usdz", max_triangles=10, parts=True)
    assert (pkg.format, pkg.triangles, pkg.has_uvs) == ("usdz", 2, False)
    assert sorted(p["name"] for p in pkg.parts) == ["a", "b"]
    # OBJ parts come from the OBJ loader too, only when asked for
    assert inspect_mesh("low", meshes / "spot" / "spot_low.obj").parts is None
    assert inspect_mesh("low", meshes / "spot" / "spot_low.obj", parts=True, max_triangles=10_000).parts[0][
        "triangles"] == 1664


def test_instances_count_and_the_read_stops_at_the_limit(tmp_path):
    p, tri = grid(2)  # 8 triangles
    (tmp_path / "i.usda").write_bytes(usda_instanced(p, tri, 6))  # 512
    assert inspect_mesh("high", tmp_path / "i.usda", max_triangles=512).triangles == 512
    with pytest.raises(LimitExceeded, match="more than 511 triangles"):
        inspect_mesh("high", tmp_path / "i.usda", max_triangles=511)
    (tmp_path / "i.fbx").write_bytes(fbx_text({"g": (p, tri, None)}, [(f"n{k}", "g") for k in range(40)]))
    assert inspect_mesh("high", tmp_path / "i.fbx", max_triangles=320).triangles == 320
    with pytest.raises(LimitExceeded):
        inspect_mesh("high", tmp_path / "i.fbx", max_triangles=319)


@pytest.mark.parametrize("arc", [
    b"(\n  subLayers = [@/nowhere/at/all.usda@]\n)\n",
    b'def "r" (references = @/nowhere/at/all.usda@</m>) {}\n',
    b'def "r" (payload = @../x.usda@</m>) {}\n',
    b'def "c" (clips = { dictionary default = { asset[] assetPaths = [@/nowhere/clip.usda@]\n'
    b'  string primPath = "/m"\n  double2[] active = [(0, 0)] } }) {}\n',
])
def test_usd_layers_outside_the_upload_are_refused_from_their_text(tmp_path, arc):
    """The loader alone bakes these (a missing layer is a warning to USD), so whether a file exists outside the
    upload would show in the answer; the intake refuses every such path before a layer is opened."""
    head, body = (arc, TRI[len(b"#usda 1.0\n"):]) if arc.startswith(b"(") else (b"", TRI[len(b"#usda 1.0\n"):] + arc)
    path = tmp_path / "up" / "high.usda"
    path.parent.mkdir()
    path.write_bytes(b"#usda 1.0\n" + head + body)
    assert load_mesh(path).triangle_count == 1
    with pytest.raises(MeshError, match="is not read") as exc:
        inspect_mesh("high", path, max_triangles=10)
    assert exc.value.field == "high" and str(tmp_path) not in exc.value.detail


def test_a_layer_inside_that_names_one_outside_is_refused_too(tmp_path):
    up = tmp_path / "up"
    up.mkdir()
    (up / "main.usda").write_bytes(b"#usda 1.0\n(\n  subLayers = [@./sub.usda@]\n)\n")
    (up / "sub.usda").write_bytes(TRI + b'def "r" (references = @/etc/x.usda@</m>) {}\n')
    with pytest.raises(MeshError, match="'/etc/x.usda', which is not read"):
        inspect_mesh("high", up / "main.usda", max_triangles=10)
    (up / "sub.usda").write_bytes(TRI)
    info = inspect_mesh("high", up / "main.usda", max_triangles=10)
    assert info.triangles == 1 and info.warnings == []
    # a layer named inside the upload but not sent: USD composes without it, and the upload says so
    (up / "main.usda").write_bytes(b"#usda 1.0\n(\n  subLayers = [@./sub.usda@, @./more/geo.usda@]\n)\n")
    info = inspect_mesh("high", up / "main.usda", max_triangles=10)
    assert info.triangles == 1
    assert info.warnings == ["high: main.usda: the layer './more/geo.usda' was not uploaded; the stage is baked "
                             "without it (send the stage and its layers as one .usdz)"], info.warnings


def test_a_crashing_reader_is_a_mesh_error_and_no_child_is_left(tmp_path, monkeypatch):
    crash = tmp_path / "crash.sh"
    crash.write_text("#!/bin/sh\nkill -SEGV $$\n")
    crash.chmod(0o755)
    monkeypatch.setattr(quicklook.sys, "executable", str(crash))
    with pytest.raises(MeshError, match=r"the FBX reader failed on this file \(signal 11\)"):
        inspect_mesh("high", FBX / "spot_low.fbx", max_triangles=10_000)
    hang = tmp_path / "hang.sh"
    hang.write_text("#!/bin/sh\nsleep 600 &\nwait\n")
    hang.chmod(0o755)
    monkeypatch.setattr(quicklook.sys, "executable", str(hang))
    monkeypatch.setattr(quicklook, "TIMEOUT_S", 1)
    with pytest.raises(MeshError, match="took more than 1 s"):
        inspect_mesh("high", FBX / "spot_low.fbx", max_triangles=10_000)
    sleepers = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _cmdline(p) == "sleep 600"]
    assert sleepers == []  # the child's own children went with it


def _cmdline(proc: Path) -> str:
    try:
        return (proc / "cmdline").read_bytes().replace(b"\x00", b" ").decode().strip()
    except OSError:
        return ""


def test_sides_by_suffix_and_the_split_of_one_file(meshes):
    assert [side_of(n) for n in ("a_low", "A_HIGH", "x_Cage", "_low", "low", "a_lowish")] == [
        "low", "high", "cage", None, None, None]
    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    high.corner_uvs = None
    both = combine([high, low, low], ["b_high", "a_low", "b_low"], uv_halves=False)
    both.corner_uvs = np.concatenate([np.zeros((high.triangle_count, 3, 2)), low.corner_uvs, low.corner_uvs + 1])
    both.stats = {"uv_missing": high.triangle_count}
    assert missing_uvs(both).sum() == high.triangle_count
    lows, highs = select(both, "low"), select(both, "high")
    assert lows.mesh_names == ["a_low", "b_low"] and highs.mesh_names == ["b_high"]
    assert lows.triangle_count == 2 * low.triangle_count and highs.triangle_count == high.triangle_count
    # each part as it was: the same corners, UVs and normals, in the file's order
    n = low.triangle_count
    assert np.array_equal(highs.positions[highs.triangles], high.positions[high.triangles])
    assert np.array_equal(lows.positions[lows.triangles], np.concatenate([low.positions[low.triangles] + SHIFT,
                                                                          low.positions[low.triangles] + 2 * SHIFT]))
    assert np.array_equal(lows.corner_uvs[n:], low.corner_uvs + 1) and not missing_uvs(lows).any()
    assert np.array_equal(lows.corner_normals[:n], low.corner_normals)
    assert len(highs.positions) == len(np.unique(highs.triangles))  # no vertex of the other side kept
    parts = [{"name": "a_low", "triangles": 10, "uv_missing": 0}, {"name": "a_high", "triangles": 20, "uv_missing": 20}]
    assert split_sides("f.usda", parts) == (parts[:1], parts[1:])
    with pytest.raises(MeshError, match="have 3 of 10 triangles without UVs"):
        split_sides("f.usda", [{**parts[0], "uv_missing": 3}, parts[1]])
