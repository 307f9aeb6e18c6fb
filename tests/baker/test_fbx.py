"""FBX input: Spot exported by Blender (binary) and assimp (ASCII) bakes to the same map as its OBJ; transforms,
units, axes, polygons, materials, UV sets, bad files. How the committed files were made: fbx/make_fbx.py."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from baker.errors import MeshError
from baker.io import load_mesh
from baker.pipeline import bake
from baker.settings import BakeSettings
from tests.scenes import FBX_HEAD
from tests.baker.test_bake import angles, texel_centre_points

pytest.importorskip("ufbx", reason="ufbx is not installed (pip install 'meshbake[fbx]')")

HERE = Path(__file__).parent / "fbx"
SETTINGS = BakeSettings(size=256, space="object", front=0.06, back=0.06, padding=0)


@pytest.fixture(scope="module")
def spot_obj(meshes):
    return (load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True),
            load_mesh(meshes / "spot" / "spot_high.obj"))


@pytest.fixture(scope="module")
def obj_bake(spot_obj):
    low, high = spot_obj
    return bake(low, high, SETTINGS).images["normal"]


def same_map(image, reference, low_obj, what):
    rows, cols, _ = texel_centre_points(low_obj, *SETTINGS.size)  # texels inside the UV charts
    assert len(rows) > 20_000
    error = angles(image * 2 - 1, reference * 2 - 1)[rows, cols]
    print(f"{what}: median {np.median(error):.4f} deg, p99 {np.percentile(error, 99):.4f} deg, "
          f"max {error.max():.3f} deg over {len(rows)} texels")
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 99) < 0.5, np.percentile(error, 99)


@pytest.mark.parametrize("suffix", ["", "_zup"])
def test_blender_binary_fbx_bakes_like_the_obj(spot_obj, obj_bake, suffix):
    low_obj, high_obj = spot_obj
    low = load_mesh(HERE / f"spot_low{suffix}.fbx", require_uvs=True, role="low")
    high = load_mesh(HERE / f"spot_high{suffix}.fbx", role="high")
    # the file's vertices sit under two node transforms, in centimetres (and Z up): all undone on load
    assert np.abs(low.positions[low.triangles] - low_obj.positions[low_obj.triangles]).max() < 1e-5
    assert np.abs(low.corner_uvs - low_obj.corner_uvs).max() < 1e-6
    assert low.stats["normals"] == "file" and low.mesh_names == ["spot_low"]
    # Blender's smooth normals, turned back through the nodes, are the angle-weighted ones meshbake computes
    assert np.percentile(angles(low.corner_normals, low_obj.corner_normals), 99.9) < 0.1
    same_map(bake(low, high, SETTINGS).images["normal"], obj_bake, low_obj, f"binary{suffix}")


def test_assimp_ascii_fbx_is_read_in_centimetres_and_bakes_like_the_obj(spot_obj, obj_bake):
    low_obj, high_obj = spot_obj
    low = load_mesh(HERE / "spot_low_ascii.fbx", require_uvs=True)
    high = load_mesh(HERE / "spot_high_ascii.fbx")
    assert low.stats["unit_meters"] == 0.01
    # assimp writes the OBJ's numbers as centimetres: in metres, Spot is 1/100 the size
    assert np.abs(low.positions[low.triangles] * 100 - low_obj.positions[low_obj.triangles]).max() < 1e-5
    assert np.abs(high.positions[high.triangles] * 100 - high_obj.positions[high_obj.triangles]).max() < 1e-5
    low.positions = low.positions * 100
    high.positions = high.positions * 100
    same_map(bake(low, high, SETTINGS).images["normal"], obj_bake, low_obj, "ascii")


# A hand-written ASCII FBX 7.4 (the smallest file ufbx and Autodesk's SDK accept): one quad and one triangle under a
# node that is translated, turned 90 degrees about Y and scaled by 2, in a file whose unit is the metre
# (UnitScaleFactor 100), two UV sets and two materials.
HAND = FBX_HEAD + """Objects:  {
    Geometry: 1001, "Geometry::board", "Mesh" {
        Vertices: *15 {
            a: 0,0,0,1,0,0,1,1,0,0,1,0,2,0,0
        }
        PolygonVertexIndex: *7 {
            a: 0,1,2,-4,1,4,-3
        }
        GeometryVersion: 124
        LayerElementUV: 0 {
            Version: 101
            Name: "main"
            MappingInformationType: "ByPolygonVertex"
            ReferenceInformationType: "IndexToDirect"
            UV: *10 {
                a: 0,0,0.5,0,0.5,1,0,1,1,0
            }
            UVIndex: *7 {
                a: 0,1,2,3,1,4,2
            }
        }
        LayerElementUV: 1 {
            Version: 101
            Name: "lightmap"
            MappingInformationType: "ByPolygonVertex"
            ReferenceInformationType: "Direct"
            UV: *14 {
                a: 0.25,0.25,0.25,0.25,0.25,0.25,0.25,0.25,0.75,0.75,0.75,0.75,0.75,0.75
            }
        }
        LayerElementMaterial: 0 {
            Version: 101
            Name: ""
            MappingInformationType: "ByPolygon"
            ReferenceInformationType: "IndexToDirect"
            Materials: *2 {
                a: 0,1
            }
        }
        Layer: 0 {
            Version: 100
            LayerElement:  {
                Type: "LayerElementUV"
                TypedIndex: 0
            }
            LayerElement:  {
                Type: "LayerElementMaterial"
                TypedIndex: 0
            }
        }
        Layer: 1 {
            Version: 100
            LayerElement:  {
                Type: "LayerElementUV"
                TypedIndex: 1
            }
        }
    }
    Model: 2001, "Model::board_low", "Mesh" {
        Version: 232
        Properties70:  {
            P: "Lcl Translation", "Lcl Translation", "", "A",10,0,0
            P: "Lcl Rotation", "Lcl Rotation", "", "A",0,90,0
            P: "Lcl Scaling", "Lcl Scaling", "", "A",2,2,2
        }
    }
    Material: 3001, "Material::red", "" {
        Version: 102
        ShadingModel: "lambert"
    }
    Material: 3002, "Material::blue", "" {
        Version: 102
        ShadingModel: "lambert"
    }
}
Connections:  {
    C: "OO",2001,0
    C: "OO",1001,2001
    C: "OO",3001,2001
    C: "OO",3002,2001
}
"""


def hand_fbx(tmp_path, text=HAND, name="board.fbx"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_hand_written_ascii_fbx_transform_polygons_materials(tmp_path):
    mesh = load_mesh(hand_fbx(tmp_path), require_uvs=True)
    assert mesh.triangle_count == 3 and mesh.stats["polygons"] == 2 and mesh.stats["ngons_triangulated"] == 1
    assert list(mesh.face_ids) == [0, 0, 1]
    assert mesh.mesh_names == ["board_low"]
    assert [m.name for m in mesh.materials] == ["red", "blue"] and list(mesh.material_ids) == [0, 0, 1]
    # closed form: p' = T + 2 * R_y(90) p, R_y(90)(x, y, z) = (z, y, -x); metres, so no unit scale
    src = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)
    want = np.array([10, 0, 0]) + 2 * np.stack([src[:, 2], src[:, 1], -src[:, 0]], axis=1)
    got = mesh.positions[mesh.triangles]
    expect = want[[[0, 1, 2], [0, 2, 3], [1, 4, 2]]]
    assert np.abs(got - expect).max() < 1e-9, got
    assert np.allclose(mesh.corner_uvs[2], [[0.5, 0], [1, 0], [0.5, 1]])
    # the normals are computed (the file has none): the quad faced +Z, turned to +X
    assert mesh.stats["normals"] == "computed" and np.allclose(mesh.corner_normals, [1, 0, 0], atol=1e-6)


def test_uv_set_by_name_and_index(tmp_path):
    from baker.io.fbx import load_fbx

    path = hand_fbx(tmp_path)
    light = load_fbx(path, "b", uv_set="lightmap")
    assert np.allclose(light.corner_uvs[:2], 0.25) and np.allclose(light.corner_uvs[2], 0.75)
    assert np.allclose(load_fbx(path, "b", uv_set=1).corner_uvs, light.corner_uvs)
    assert np.allclose(load_fbx(path, "b", uv_set="main").corner_uvs, load_fbx(path, "b").corner_uvs)
    with pytest.raises(MeshError, match=r"no UV set 'uv9' \(its UV sets: 'main', 'lightmap'\)"):
        load_fbx(path, "b", uv_set="uv9")


def no_uvs():
    start = HAND.index("        LayerElementUV: 0")
    end = HAND.index("        LayerElementMaterial")
    text = HAND[:start] + HAND[end:]
    return text.replace('''            LayerElement:  {
                Type: "LayerElementUV"
                TypedIndex: 0
            }
''', "").replace('''            LayerElement:  {
                Type: "LayerElementUV"
                TypedIndex: 1
            }
''', "")


def test_no_uvs_is_refused_for_the_low_mesh_only(tmp_path):
    path = hand_fbx(tmp_path, no_uvs())
    assert load_mesh(path).corner_uvs is None
    with pytest.raises(MeshError, match="no UV coordinates"):
        load_mesh(path, require_uvs=True, role="low")


@pytest.mark.parametrize("content, words", [
    (b"Kaydara FBX Binary  \x00\x1a\x00\xe8\x1c\x00\x00" + b"\xff" * 40, "cannot read FBX"),
    (b"; FBX 7.4.0 project file\nObjects:  {\n    Geometry: 1, \"x\", \"Mesh\" {\n        Vertices: *3 {", "cannot read FBX"),
    (b"not an fbx at all, just words\n", "cannot read FBX"),
    (b"", "empty"),
    (HAND.replace("a: 0,1,2,-4,1,4,-3", "a: 0,1,2,-4,1,9,-3").encode(), "cannot read FBX"),  # ufbx checks indices
    (HAND.replace('C: "OO",1001,2001', "").encode(), "no visible meshes"),
])
def test_bad_files_are_mesh_errors(tmp_path, content, words):
    path = tmp_path / "bad.fbx"
    path.write_bytes(content)
    with pytest.raises(MeshError, match=words) as exc:
        load_mesh(path, role="high")
    assert str(path) in str(exc.value)


def test_truncated_blender_file_is_a_mesh_error(tmp_path):
    data = (HERE / "spot_low.fbx").read_bytes()
    (tmp_path / "cut.fbx").write_bytes(data[: len(data) // 2])
    with pytest.raises(MeshError, match="cut.fbx"):
        load_mesh(tmp_path / "cut.fbx")


def test_a_crashing_reader_is_a_mesh_error_not_a_dead_process(tmp_path, monkeypatch):
    crash = tmp_path / "crash.sh"
    crash.write_text("#!/bin/sh\nkill -SEGV $$\n")
    crash.chmod(0o755)
    import baker.io.fbx as fbx

    monkeypatch.setattr(fbx.sys, "executable", str(crash))
    with pytest.raises(MeshError, match=r"FBX reader failed on this file \(signal 11\)"):
        load_mesh(hand_fbx(tmp_path))


def test_cli_exits_2_on_a_malformed_fbx(tmp_path, meshes):
    (tmp_path / "low.fbx").write_bytes(b"Kaydara FBX Binary  \x00garbage")
    r = subprocess.run([sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake",
                        str(tmp_path / "low.fbx"), str(meshes / "spot" / "spot_high.obj"), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300, env=dict(os.environ, MESHBAKE_DAEMON="0"))
    assert r.returncode == 2, r.stderr
    assert "cannot read FBX" in r.stderr and "Traceback" not in r.stderr


def test_missing_ufbx_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ufbx", None)
    with pytest.raises(MeshError, match=r"meshbake\[fbx\]"):
        load_mesh(hand_fbx(tmp_path))


def test_a_mirroring_node_keeps_the_faces_outward(tmp_path):
    text = HAND.replace('"A",0,90,0', '"A",0,0,0').replace('"A",2,2,2', '"A",-1,1,1')
    mesh = load_mesh(hand_fbx(tmp_path, text))
    # diag(-1, 1, 1) mirrors x; the face normal +Z is unchanged by the mirror, so the winding is turned back
    assert np.allclose(np.sort(mesh.positions[:, 0]), [8, 9, 9, 10, 10])
    p = mesh.positions[mesh.triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (n[:, 2] > 0).all() and np.allclose(mesh.corner_normals, [0, 0, 1], atol=1e-6)


def test_uv_set_through_load_mesh_and_the_cli(tmp_path, meshes):
    path = hand_fbx(tmp_path, name="board_low.fbx")
    assert np.allclose(load_mesh(path, uv_set="lightmap").corner_uvs[2], 0.75)
    assert np.allclose(load_mesh(path, uv_set=0).corner_uvs, load_mesh(path).corner_uvs)
    with pytest.raises(MeshError, match="choosing the UV set 1 needs an FBX or USD file"):
        load_mesh(meshes / "spot" / "spot_low.obj", uv_set=1)
    high = tmp_path / "high.obj"
    high.write_text("v 9 -1 -1\nv 11 -1 -1\nv 11 3 -1\nv 9 3 -1\nf 1 2 3 4\n")  # a plane under the board
    cmd = [sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake", str(path),
           str(high), "-o", str(tmp_path / "o"), "--size", "16", "--front", "5", "--back", "5", "--quiet"]
    ok = subprocess.run([*cmd, "--uv-set", "lightmap"], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([*cmd, "--uv-set", "uv9"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "no UV set 'uv9'" in bad.stderr, bad.stderr
