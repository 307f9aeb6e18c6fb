"""USD input: Spot written through usd-core bakes to the same map as its OBJ; xforms, units, axes, subsets, bad files."""
import subprocess
import sys

import numpy as np
import pytest

from baker.errors import MeshError
from baker.io import load_mesh
from baker.pipeline import bake
from baker.settings import BakeSettings
from tests.baker.test_bake import angles, texel_centre_points

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (pip install 'meshbake[usd]')")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt  # noqa: E402

# the xform the writer puts above the mesh; the points are written through its inverse
TRANSLATE = Gf.Vec3d(10.0, -4.0, 2.5)
SCALE = 2.0


def y_up_to_z_up(v):
    """Inverse of the loader's Z-up to Y-up turn (x, y, z) -> (x, z, -y)."""
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def write_usd(mesh, path, *, name="spot", z_up=True, cm=True, normals="faceVarying", st="st"):
    """Write a Mesh as a USD stage under a translated, scaled Xform, in centimetres and Z up (the USD defaults)."""
    stage = Usd.Stage.CreateNew(str(path))
    unit = 100.0 if cm else 1.0
    if cm:
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if z_up else UsdGeom.Tokens.y)
    root = UsdGeom.Xform.Define(stage, "/root")
    root.AddTranslateOp().Set(TRANSLATE)
    root.AddScaleOp().Set(Gf.Vec3f(SCALE, SCALE, SCALE))
    p = mesh.positions * unit
    n = mesh.corner_normals.reshape(-1, 3).astype(np.float64)
    if z_up:
        p, n = y_up_to_z_up(p), y_up_to_z_up(n)
    local = (p - np.array(TRANSLATE)) / SCALE
    m = UsdGeom.Mesh.Define(stage, f"/root/{name}")
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.triangles), 3, np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.triangles.reshape(-1).astype(np.int32)))
    if normals == "faceVarying":
        m.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(n.astype(np.float32)))
        m.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    if st and mesh.corner_uvs is not None:
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar(st, Sdf.ValueTypeNames.TexCoord2fArray,
                                                  UsdGeom.Tokens.faceVarying)
        pv.Set(Vt.Vec2fArray.FromNumpy(mesh.corner_uvs.reshape(-1, 2).astype(np.float32)))
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def spot_obj(meshes):
    return (load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True),
            load_mesh(meshes / "spot" / "spot_high.obj"))


@pytest.fixture(scope="module")
def obj_bake(spot_obj):
    low, high = spot_obj
    return bake(low, high, SETTINGS).images["normal"]


SETTINGS = BakeSettings(size=256, space="object", front=0.06, back=0.06, padding=0)


@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_spot_through_usd_bakes_like_its_obj(spot_obj, obj_bake, tmp_path, ext):
    low_obj, high_obj = spot_obj
    low = load_mesh(write_usd(low_obj, tmp_path / f"low.{ext}"), require_uvs=True, role="low")
    high = load_mesh(write_usd(high_obj, tmp_path / f"high.{ext}"), role="high")
    # the xform, the centimetres and the Z-up axis are all undone on load
    assert np.abs(low.positions[low.triangles] - low_obj.positions[low_obj.triangles]).max() < 1e-5
    assert low.stats["up_axis"] == "Z" and low.stats["meters_per_unit"] == 0.01
    assert low.mesh_names == ["spot"] and low.stats["normals"] == "file"
    usd = bake(low, high, SETTINGS).images["normal"]
    rows, cols, _ = texel_centre_points(low_obj, *SETTINGS.size)  # texels inside the UV charts
    assert len(rows) > 20_000
    error = angles(usd * 2 - 1, obj_bake * 2 - 1)[rows, cols]
    print(f"{ext}: median {np.median(error):.4f} deg, p99 {np.percentile(error, 99):.4f} deg over {len(rows)} texels")
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 99) < 0.5, np.percentile(error, 99)


def test_usdz_package_reads(spot_obj, tmp_path):
    from pxr import UsdUtils

    low_obj, _ = spot_obj
    src = write_usd(low_obj, tmp_path / "low.usdc")
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(tmp_path / "low.usdz"))
    low = load_mesh(tmp_path / "low.usdz", require_uvs=True)
    assert np.allclose(low.corner_uvs, low_obj.corner_uvs, atol=1e-6)


def quad_stage(path, *, orientation="rightHanded", holes=None, subsets=True, uv=True):
    """Two unit quads side by side in the XY plane (normal +Z), Y up, metres: a closed form to compare against."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    m = UsdGeom.Mesh.Define(stage, "/board_low")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (2, 0, 0), (0, 1, 0), (1, 1, 0), (2, 1, 0)])
    m.CreateFaceVertexCountsAttr([4, 4])
    if orientation == "rightHanded":
        m.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    else:
        m.CreateFaceVertexIndicesAttr([0, 3, 4, 1, 1, 4, 5, 2])
        m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    if holes:
        m.CreateHoleIndicesAttr(holes)
    if uv:
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set([(0, 0), (0.5, 0), (1, 0), (0, 1), (0.5, 1), (1, 1)])
        pv2 = UsdGeom.PrimvarsAPI(m).CreatePrimvar("lightmap", Sdf.ValueTypeNames.TexCoord2fArray,
                                                   UsdGeom.Tokens.uniform)
        pv2.Set([(0.25, 0.25), (0.75, 0.75)])
    if subsets:
        for i, (nm, colour) in enumerate([("red", (1, 0, 0)), ("blue", (0, 0, 1))]):
            mat = UsdShade.Material.Define(stage, f"/mats/{nm}")
            sh = UsdShade.Shader.Define(stage, f"/mats/{nm}/surface")
            sh.CreateIdAttr("UsdPreviewSurface")
            sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(colour)
            mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
            sub = UsdGeom.Subset.CreateGeomSubset(m, nm, UsdGeom.Tokens.face, [i], "materialBind")
            UsdShade.MaterialBindingAPI.Apply(sub.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("orientation", ["rightHanded", "leftHanded"])
def test_quads_orientation_subsets_and_names(tmp_path, orientation):
    mesh = load_mesh(quad_stage(tmp_path / "q.usda", orientation=orientation), require_uvs=True)
    assert mesh.triangle_count == 4 and mesh.stats["polygons"] == 2 and mesh.stats["ngons_triangulated"] == 2
    assert list(mesh.face_ids) == [0, 0, 1, 1]
    assert np.allclose(mesh.corner_normals, [0, 0, 1], atol=1e-6)  # computed from the winding: +Z either way
    p = mesh.positions[mesh.triangles]
    assert np.allclose(mesh.corner_uvs[..., 0], p[..., 0] / 2) and np.allclose(mesh.corner_uvs[..., 1], p[..., 1])
    assert mesh.mesh_names == ["board_low"]
    assert [m.name for m in mesh.materials] == ["red", "blue"]
    assert list(mesh.material_ids) == [0, 0, 1, 1]
    assert mesh.materials[1].base_color == (0.0, 0.0, 1.0, 1.0)


def test_holes_are_dropped(tmp_path):
    mesh = load_mesh(quad_stage(tmp_path / "q.usda", holes=[0]))
    assert mesh.triangle_count == 2 and set(mesh.face_ids) == {1}


def test_uv_set_by_name_and_index(tmp_path):
    from baker.io.usd import load_usd

    path = quad_stage(tmp_path / "q.usda")
    by_name = load_usd(path, "q", uv_set="lightmap")
    assert np.allclose(by_name.corner_uvs[:2], 0.25) and np.allclose(by_name.corner_uvs[2:], 0.75)
    names = [load_usd(path, "q", uv_set=i).corner_uvs for i in (0, 1)]
    assert any(np.allclose(u, by_name.corner_uvs) for u in names)
    with pytest.raises(MeshError, match="no UV set 'uv9'.*'lightmap'"):
        load_usd(path, "q", uv_set="uv9")


def test_vertex_normals_turn_with_the_xform(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "n.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    x = UsdGeom.Xform.Define(stage, "/x")
    x.AddRotateYOp().Set(90.0)  # +Z turns to +X
    x.AddScaleOp().Set(Gf.Vec3f(1, 1, 5))  # non-uniform: normals need the inverse transpose
    m = UsdGeom.Mesh.Define(stage, "/x/tilted")
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 1), (0, 1, 0)])
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    nrm = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2)  # the triangle's true normal in its own space
    m.CreateNormalsAttr([tuple(nrm)] * 3)
    m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    stage.GetRootLayer().Save()
    mesh = load_mesh(tmp_path / "n.usda")
    p = mesh.positions[mesh.triangles[0]]
    true = np.cross(p[1] - p[0], p[2] - p[0])
    true /= np.linalg.norm(true)
    assert np.allclose(mesh.corner_normals[0], true, atol=1e-5), (mesh.corner_normals[0], true)


@pytest.mark.parametrize("content, words", [
    ("#usda 1.0\ndef Mesh \"m\" {\n  point3f[] points = [(0,0,0), (1,0,0)\n}\n", "cannot read USD"),
    ("#usda 1.0\ndef Xform \"empty\" {}\n", "no meshes"),
    ("#usda 1.0\ndef Mesh \"m\" {\n  point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]\n"
     "  int[] faceVertexCounts = [3]\n  int[] faceVertexIndices = [0, 1, 7]\n}\n", "point that does not exist"),
    ("#usda 1.0\ndef Mesh \"m\" {\n  point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]\n"
     "  int[] faceVertexCounts = [4]\n  int[] faceVertexIndices = [0, 1, 2]\n}\n", "faceVertexCounts add up"),
])
def test_bad_files_are_mesh_errors(tmp_path, content, words):
    path = tmp_path / "bad.usda"
    path.write_text(content)
    with pytest.raises(MeshError, match=words) as exc:
        load_mesh(path, role="low")
    assert str(path) in str(exc.value)


def test_a_layer_outside_the_folder_is_refused(tmp_path):
    outside = tmp_path / "elsewhere"
    inside = tmp_path / "asset"
    outside.mkdir()
    inside.mkdir()
    quad_stage(outside / "q.usda")
    (inside / "main.usda").write_text(f"#usda 1.0\n(\n  subLayers = [@{outside / 'q.usda'}@]\n)\n")
    with pytest.raises(MeshError, match="outside the file's folder"):
        load_mesh(inside / "main.usda")
    (inside / "q.usda").write_text((outside / "q.usda").read_text())
    (inside / "main.usda").write_text("#usda 1.0\n(\n  subLayers = [@./q.usda@]\n)\n")
    assert load_mesh(inside / "main.usda").triangle_count == 4


def test_no_uvs_on_the_low_mesh_is_refused_by_the_cli(tmp_path, meshes):
    quad_stage(tmp_path / "low.usda", uv=False)
    r = subprocess.run([sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake",
                        str(tmp_path / "low.usda"), str(meshes / "spot" / "spot_high.obj"), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "no UV coordinates" in r.stderr and "Traceback" not in r.stderr


def test_missing_usd_core_names_the_extra(tmp_path, monkeypatch):
    quad_stage(tmp_path / "q.usda")
    monkeypatch.setitem(sys.modules, "pxr", None)  # import pxr now raises ImportError
    with pytest.raises(MeshError, match=r"meshbake\[usd\]"):
        load_mesh(tmp_path / "q.usda")
