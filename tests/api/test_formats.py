"""FBX and USD uploads through the API, bake groups (match: name) checked at submission, and one file that holds
both the low and the high parts. Every bake is judged against an independent one: the same Spot from its OBJs
through baker.pipeline.bake_files (what `meshbake bake` runs), or each copy of Spot baked alone."""
import json

import numpy as np
import pytest

from baker.io import load_mesh
from baker.pipeline import bake, bake_files
from baker.settings import BakeSettings
from tests.baker.test_bake import angles, texel_centre_points
from tests.baker.test_groups import SHIFT, combine, covered, halves

from .conftest import LIMITS, SPOT
from .server import Server, assert_problem, submit, wait_status
from .test_bakes import decode_normals

pxr = pytest.importorskip("pxr", reason="usd-core is not installed (pip install 'meshbake[usd]')")
pytest.importorskip("ufbx", reason="ufbx is not installed (pip install 'meshbake[fbx]')")
from pxr import Sdf  # noqa: E402

from tests.baker.test_fbx import HAND, HERE as FBX_DIR, no_uvs  # noqa: E402
from tests.baker.test_usd import quad_stage, write_usd  # noqa: E402
from tests.scenes import fbx_text, grid, usd_parts, usda_instanced  # noqa: E402

SETTINGS = {"size": 256, "space": "object", "front": 0.06, "back": 0.06, "padding": 0}
MAX_TRIANGLES = 20_000  # two Spots in one file (15,040 triangles) fit; the bombs below do not


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("formats") / "data",
               env={**LIMITS, "MESHBAKE_MAX_TRIANGLES": str(MAX_TRIANGLES),
                    "MESHBAKE_MAX_UPLOAD_BYTES": str(20_000_000)})
    s.start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def spot_obj():
    return (load_mesh(SPOT / "spot_low.obj", require_uvs=True, role="low"),
            load_mesh(SPOT / "spot_high.obj", role="high"))


@pytest.fixture(scope="module")
def obj_normals(tmp_path_factory):
    """Spot's OBJs baked as the CLI bakes them: the reference of every single-Spot upload here."""
    out = tmp_path_factory.mktemp("obj-bake")
    bake_files(SPOT / "spot_low.obj", SPOT / "spot_high.obj", out, BakeSettings(**SETTINGS))
    return decode_normals((out / "normal.png").read_bytes())


def baked_normals(client, low, high, settings=SETTINGS) -> tuple[dict, np.ndarray]:
    r = submit(client, low, high, settings) if high else client.post(
        "/v1/bakes", files={"low": low}, data={"settings": json.dumps(settings)})
    assert r.status_code == 202, r.text
    job = wait_status(client, r.json()["id"])
    assert job["status"] == "succeeded", job["error"]
    url = next(o["url"] for o in job["outputs"] if o["filename"] == "normal.png")
    return job, decode_normals(client.get(url).content)


def same_map(image, reference, low_obj, what):
    rows, cols, _ = texel_centre_points(low_obj, SETTINGS["size"], SETTINGS["size"])
    assert len(rows) > 20_000
    error = angles(image, reference)[rows, cols]
    print(f"{what}: median {np.median(error):.4f} deg, p99 {np.percentile(error, 99):.4f} deg over {len(rows)} texels")
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 99) < 0.5, np.percentile(error, 99)


# ------------------------------------------------------------------------------------------------ bakes
@pytest.mark.parametrize("ext", ["usda", "usdc", "usdz"])
def test_spot_as_usd_bakes_like_its_obj(client, spot_obj, obj_normals, tmp_path, ext):
    low_obj, high_obj = spot_obj
    # centimetres, Z up, under a scaled and moved xform: all undone on load
    low = write_usd(low_obj, tmp_path / f"spot_low.{'usdc' if ext == 'usdz' else ext}")
    high = write_usd(high_obj, tmp_path / f"spot_high.{ext}" if ext != "usdz" else tmp_path / "spot_high.usdc")
    if ext == "usdz":
        from pxr import UsdUtils

        for src in (low, high):
            assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(src.with_suffix(".usdz")))
        low, high = low.with_suffix(".usdz"), high.with_suffix(".usdz")
    job, image = baked_normals(client, (low.name, low.read_bytes()), (high.name, high.read_bytes()))
    assert (job["inputs"]["low"]["format"], job["inputs"]["low"]["triangles"]) == (ext, 1664)
    assert job["inputs"]["high"]["triangles"] == 5856
    same_map(image, obj_normals, low_obj, ext)


def test_spot_as_blender_fbx_bakes_like_its_obj_with_names_matched(client, spot_obj, obj_normals):
    """Blender named the meshes spot_low and spot_high: match: name pairs them at submission and in the bake."""
    files = [(n, (FBX_DIR / n).read_bytes()) for n in ("spot_low.fbx", "spot_high.fbx")]
    job, image = baked_normals(client, *files, {**SETTINGS, "match": "name"})
    assert job["inputs"]["low"]["format"] == "fbx" and job["inputs"]["high"]["triangles"] == 5856
    assert [g["name"] for g in job["report"]["groups"]["groups"]] == ["spot"]
    same_map(image, obj_normals, spot_obj[0], "fbx")


def test_one_fbx_file_holding_low_and_high_bakes_like_the_two_objs(client, spot_obj, obj_normals):
    low_obj, high_obj = spot_obj
    both = fbx_text({"hi": (high_obj.positions, high_obj.triangles, None),
                     "lo": (low_obj.positions, low_obj.triangles, low_obj.corner_uvs)},
                    [("spot_high", "hi"), ("spot_low", "lo")])  # the high part first: order says nothing
    job, image = baked_normals(client, ("spot.fbx", both), None, {**SETTINGS, "match": "name"})
    assert list(job["inputs"]) == ["low"] and job["inputs"]["low"]["triangles"] == 1664 + 5856
    group = job["report"]["groups"]["groups"][0]
    assert (group["low_triangles"], group["high_triangles"]) == (1664, 5856)
    same_map(image, obj_normals, low_obj, "one fbx")


def test_one_file_with_udim_tiles_or_a_named_uv_set_bakes_like_the_two_objs(client, spot_obj, obj_normals, tmp_path):
    """The other two ways a one-file job is baked: per UDIM tile (Spot's UVs are all in 1001), and with uv_set
    named, where the low side is read with it and the high side without."""
    low_obj, high_obj = spot_obj
    path = usd_parts(tmp_path / "spot.usdc", [("spot_low", low_obj, True), ("spot_high", high_obj, True)])
    upload = ("spot.usdc", path.read_bytes())
    r = client.post("/v1/bakes", files={"low": upload},
                    data={"settings": json.dumps({**SETTINGS, "match": "name", "tiles": [1001]})})
    assert r.status_code == 202, r.text
    job = wait_status(client, r.json()["id"])
    assert job["status"] == "succeeded", job["error"]
    tile = next(o["url"] for o in job["outputs"] if o["filename"] == "normal.1001.png")
    same_map(decode_normals(client.get(tile).content), obj_normals, low_obj, "one file, tile 1001")
    job, image = baked_normals(client, upload, None, {**SETTINGS, "match": "name", "uv_set": "st"})
    assert job["report"]["stages"][0] == {**job["report"]["stages"][0], "stage": "LoadMeshes", "count": 2}
    same_map(image, obj_normals, low_obj, "one file, uv_set st")
    # tangent space: MikkTSpace on the split-off low parts, and their low_baked.glb
    tangent = {**SETTINGS, "space": "tangent"}
    bake_files(SPOT / "spot_low.obj", SPOT / "spot_high.obj", tmp_path / "obj", BakeSettings(**tangent))
    job, image = baked_normals(client, upload, None, {**tangent, "match": "name"})
    assert "low_baked.glb" in {o["filename"] for o in job["outputs"]}
    same_map(image, decode_normals((tmp_path / "obj" / "normal.png").read_bytes()), low_obj, "one file, tangent")


def test_one_usd_file_with_two_intersecting_spots_bakes_each_as_if_alone(client, spot_obj, tmp_path):
    """a_low/a_high and b_low/b_high in one stage, the copies intersecting: each half of the map must be the copy
    baked by itself (tests/baker/test_groups.py), which it is not when the parts are not split and grouped."""
    low, high = spot_obj
    two_low = combine([low, low], ["a_low", "b_low"])
    two_high = combine([high, high], ["a_high", "b_high"], uv_halves=False)
    alone = []
    for k in range(2):
        one_low = combine([low], ["x_low"])
        one_low.positions = one_low.positions + k * SHIFT
        one_low.corner_uvs = one_low.corner_uvs + [0.5 * k, 0.0]
        one_high = combine([high], ["x_high"])
        one_high.positions = one_high.positions + k * SHIFT
        alone.append(bake(one_low, one_high, BakeSettings(**SETTINGS)).images["normal"])

    def part(mesh, i):
        keep = mesh.mesh_ids == i
        used, inverse = np.unique(mesh.triangles[keep], return_inverse=True)
        return type(mesh)(mesh.positions[used], inverse.reshape(-1, 3).astype(np.int32), mesh.corner_normals[keep],
                          None if mesh.corner_uvs is None else mesh.corner_uvs[keep])

    # high parts without UVs, interleaved with the low ones
    path = usd_parts(tmp_path / "pair.usdc", [("b_high", part(two_high, 1), False), ("a_low", part(two_low, 0), True),
                                              ("a_high", part(two_high, 0), False), ("b_low", part(two_low, 1), True)])
    job, image = baked_normals(client, ("pair.usdc", path.read_bytes()), None, {**SETTINGS, "match": "name"})
    groups = job["report"]["groups"]["groups"]
    assert [(g["name"], g["low_parts"], g["high_parts"]) for g in groups] == [
        ("a", ["a_low"], ["a_high"]), ("b", ["b_low"], ["b_high"])]
    for k in range(2):
        ref = halves(alone[k])[k]
        mask = covered(ref)
        assert 5_000 < mask.sum() < 0.8 * mask.size, mask.sum()
        err = angles(halves(image)[k], ref * 2 - 1)[mask]
        print(f"copy {'ab'[k]}: median {np.median(err):.4f} deg, {int((err > 5).sum())} texels over 5 deg")
        assert np.median(err) < 0.05 and np.percentile(err, 99.9) < 0.5
        assert int((err > 5).sum()) == 0


# ------------------------------------------------------------------------------------------------ refusals
BAD_USDA = b'#usda 1.0\ndef Mesh "m" {\n  point3f[] points = [(0,0,0), (1,0,0)\n}\n'


@pytest.mark.parametrize("high, needles", [
    (("high.fbx", b"Kaydara FBX Binary  \x00\x1a\x00\xe8\x1c\x00\x00" + b"\xff" * 40), ["cannot read FBX"]),
    (("high.fbx", b"not an fbx at all, just words\n"), ["cannot read FBX"]),
    (("high.fbx", (FBX_DIR / "spot_high.fbx").read_bytes()[:40_000]), ["high-poly mesh high.fbx"]),  # truncated
    (("high.fbx", HAND.replace('C: "OO",1001,2001', "").encode()), ["no visible meshes"]),
    (("high.usda", BAD_USDA), ["cannot read USD"]),
    (("high.usdc", b"PXR-USDC" + bytes(200)), ["high-poly mesh high.usdc"]),
    (("high.usdz", b"PK\x03\x04 not a package"), ["high-poly mesh high.usdz"]),
    (("high.usda", b'#usda 1.0\ndef Xform "empty" {}\n'), ["no meshes"]),
    (("high.usda", b"#usda 1.0\n(\n  subLayers = [@/var/lib/nothing-here/x.usda@]\n)\n"), ["is not read",
                                                                                         "absolute path"]),
    (("high.usda", b'#usda 1.0\ndef "x" (references = @../high/other.usda@</m>) {}\n'), ["is not read", "'..'"]),
])
def test_malformed_fbx_and_usd_are_422_problems_that_say_what_is_wrong(client, high, needles):
    body = assert_problem(submit(client, ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes()), high, SETTINGS),
                          422, *needles)
    assert body["field"] == "high"
    assert "/tmp" not in body["detail"] and "scratch" not in body["detail"], body["detail"]  # the client's names only


def test_low_fbx_or_usd_without_uvs_is_refused(client, tmp_path):
    high = ("spot_high.obj", (SPOT / "spot_high.obj").read_bytes())
    body = assert_problem(submit(client, ("board.fbx", no_uvs().encode()), high, SETTINGS), 422, "no UV")
    assert body["field"] == "low"
    path = quad_stage(tmp_path / "board.usda", uv=False)
    body = assert_problem(submit(client, ("board.usda", path.read_bytes()), high, SETTINGS), 422, "no UV")
    assert body["field"] == "low"
    # a UV set that the file does not have is the low file's problem too
    body = assert_problem(submit(client, ("board.fbx", HAND.encode()), high, {**SETTINGS, "uv_set": "uv9"}), 422,
                          "no UV set 'uv9'", "'main', 'lightmap'")
    assert body["field"] == "low"


def test_names_that_cannot_be_matched_are_refused_at_submission(client, spot_obj, tmp_path):
    low_obj, high_obj = spot_obj
    spot_high_fbx = ("spot_high.fbx", (FBX_DIR / "spot_high.fbx").read_bytes())
    grouped = {**SETTINGS, "match": "name"}
    body = assert_problem(submit(client, ("board.fbx", HAND.encode()), spot_high_fbx, grouped), 422,
                          "part 'board_low' has no high part named 'board_high'", "'spot_high'")
    assert body["field"] == "high"
    plain = write_usd(low_obj, tmp_path / "spot.usda")  # its prim is "spot": no _low
    body = assert_problem(submit(client, ("spot.usda", plain.read_bytes()), spot_high_fbx, grouped), 422,
                          "part 'spot' does not end in _low")
    assert body["field"] == "low"
    # OBJ parts are read for matching as well
    assert_problem(submit(client, ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes()), spot_high_fbx, grouped),
                   422, "does not end in _low")
    stray = usd_parts(tmp_path / "high.usda", [("spot_high", high_obj, False), ("stray", high_obj, False)])
    low = usd_parts(tmp_path / "low.usda", [("spot_low", low_obj, True)])
    body = assert_problem(submit(client, ("low.usda", low.read_bytes()), ("high.usda", stray.read_bytes()),
                                 {**grouped, "unmatched_high": "refuse"}), 422, "part 'stray' matches no low part")
    assert body["field"] == "high"
    # the same pair bakes the stray part onto every low part by default: accepted
    r = submit(client, ("low.usda", low.read_bytes()), ("high.usda", stray.read_bytes()), {**grouped, "size": 32})
    assert r.status_code == 202, r.text


def test_one_file_without_high_parts_or_with_unnamed_parts_is_refused(client, spot_obj, tmp_path):
    low_obj, high_obj = spot_obj
    grouped = {**SETTINGS, "match": "name"}

    def send(name, data, settings=grouped):
        return client.post("/v1/bakes", files={"low": (name, data)}, data={"settings": json.dumps(settings)})

    # without match: name the high mesh is required, as before
    assert_problem(send("spot_low.obj", (SPOT / "spot_low.obj").read_bytes(), SETTINGS), 422, "high is required")
    body = assert_problem(send("board.fbx", HAND.encode()), 422, "high is required",
                          "board.fbx holds no <name>_high parts")
    assert body["field"] == "high"
    odd = usd_parts(tmp_path / "odd.usda", [("spot_low", low_obj, True), ("spot_high", high_obj, False),
                                           ("ground", high_obj, False)])
    assert_problem(send("odd.usda", odd.read_bytes()), 422, "'ground'", "neither _low nor _high")
    bare = usd_parts(tmp_path / "bare.usda", [("spot_low", low_obj, False), ("spot_high", high_obj, False)])
    body = assert_problem(send("bare.usda", bare.read_bytes()), 422, "_low parts of bare.usda have no UVs")
    assert body["field"] == "low"
    caged = usd_parts(tmp_path / "caged.usda", [("spot_low", low_obj, True), ("spot_high", high_obj, False),
                                               ("spot_cage", low_obj, False)])
    assert_problem(send("caged.usda", caged.read_bytes()), 422, "cage part 'spot_cage'")


def test_instanced_triangles_count_against_the_limit(client, tmp_path):
    """A small file that draws one mesh many times: refused by the limit before it is expanded in full."""
    spot_low = ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes())
    p, tri = grid(4)  # 32 triangles
    fbx = fbx_text({"tile": (p, tri, None)}, [(f"tile{k}", "tile") for k in range(700)])  # 22,400
    body = assert_problem(submit(client, spot_low, ("tiles.fbx", fbx), SETTINGS), 413, "MESHBAKE_MAX_TRIANGLES",
                          f"more than {MAX_TRIANGLES:,} triangles")
    assert body["field"] == "high" and len(fbx) < 100_000
    usda = usda_instanced(p, tri, 10)  # 2^10 instances of 32 triangles: 32,768
    body = assert_problem(submit(client, spot_low, ("tiles.usda", usda), SETTINGS), 413, "MESHBAKE_MAX_TRIANGLES")
    assert body["field"] == "high" and len(usda) < 10_000


def test_server_is_healthy_after_the_refusals(client):
    job = submit(client, ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes()),
                 ("spot_high.fbx", (FBX_DIR / "spot_high.fbx").read_bytes()), {**SETTINGS, "size": 32}).json()
    assert wait_status(client, job["id"])["status"] == "succeeded"
