"""Hostile and malformed submissions, and every configured limit: each is a 4xx problem+json that says what is
wrong, and the server stays healthy."""
import io
import zipfile

import pytest

from .server import assert_problem, submit, wait_status

SMALL = {"size": 64, "front": 0.06, "back": 0.06}
TRI = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"


def _zip(members: dict) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def _grid_obj(n: int) -> bytes:
    """An n x n grid of quads with UVs: 2 n^2 triangles."""
    lines = []
    for j in range(n + 1):
        for i in range(n + 1):
            lines.append(f"v {i / n} {j / n} 0\nvt {i / n} {j / n}")
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i + 1
            b, c, d = a + 1, a + n + 2, a + n + 1
            lines.append(f"f {a}/{a} {b}/{b} {c}/{c} {d}/{d}")
    return ("\n".join(lines) + "\n").encode()


@pytest.mark.parametrize("high, needles", [
    (("high.obj", b"\x89PNG\r\n\x1a\n\x00\x00binary"), ["high", "not an OBJ file"]),
    (("high.obj", b"v 0 0 0\nv 1 0 0\n"), ["high", "no faces"]),
    (("high.fbx", b"Kaydara FBX Binary"), ["high", "cannot read FBX"]),  # read since FBX is taken in
    (("high.usda", b"#usda 1.0\ndef Mesh"), ["high", "cannot read USD"]),
    (("high.blend", b"BLENDER-v300"), ["high", "not a file meshbake reads", "FBX or USD"]),
    (("high.gltf", b'{"asset": {"version": "2.0"}, "buffers": [{"uri": "x.bin"}], "meshes": []}'),
     ["high", "no triangles"]),
    (("high.glb", b"glTF\x02\x00\x00\x00"), ["high", "truncated GLB"]),
    (("high.zip", b"PK\x03\x04garbage"), ["high", "not a valid zip"]),
    (("high.zip", _zip({"../../escape.obj": TRI})), ["high", "unsafe name"]),
    (("high.zip", _zip({"a.obj": TRI, "b.obj": TRI})), ["high", "2 meshes"]),
    (("high.zip", _zip({"readme.txt": b"hi"})), ["high", "no mesh"]),
    (("high.obj", b""), ["high", "is empty"]),
])
def test_malformed_uploads_are_422_problems_that_say_what_is_wrong(client, spot_low, high, needles):
    body = assert_problem(submit(client, spot_low, high, SMALL), 422, *needles)
    assert body["field"] == "high"


@pytest.mark.parametrize("settings, status, needles", [
    ("{not json", 422, ["settings is not valid JSON"]),
    ("[1, 2]", 422, ["settings must be a JSON object"]),
    ({"size": "huge"}, 422, ["settings.size", "size must be N or WxH"]),
    ({"size": 64, "bogus": 1}, 422, ["settings.bogus", "Extra inputs are not permitted"]),
    ({"size": 64, "space": "world"}, 422, ["settings.space"]),
    ({"size": 64, "front": 0, "back": 0}, 422, ["front + back must be greater than 0"]),
    ({"size": 64, "webhook_url": "ftp://example.invalid/x"}, 422, ["settings.webhook_url"]),
])
def test_settings_errors_name_the_field(client, spot_low, spot_high, settings, status, needles):
    assert_problem(submit(client, spot_low, spot_high, settings), status, *needles)


def test_missing_parts_and_wrong_content_type(client, spot_low):
    assert_problem(client.post("/v1/bakes", files={"low": spot_low}), 422, "high", "required")
    assert_problem(client.post("/v1/bakes", json={"low": "x"}), 422, "low")
    assert_problem(client.post("/v1/bakes", files={"low": spot_low, "high": ("h.obj", TRI)},
                               headers={"Idempotency-Key": "x" * 300}), 422, "Idempotency-Key")


def test_low_mesh_without_uvs_is_refused(client, spot_high):
    body = assert_problem(submit(client, ("low.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"), spot_high, SMALL),
                          422, "has no UVs")
    assert body["field"] == "low"


@pytest.mark.parametrize("low_name", ["low.obj", "low.gltf"])
def test_a_uv_set_other_than_the_first_is_refused_at_submission_for_formats_with_one(client, spot_high, low_name):
    """OBJ and glTF give meshbake one UV set: uv_set 1 is refused when the files arrive, not when the bake runs."""
    low = TRI if low_name.endswith(".obj") else b'{"asset": {"version": "2.0"}}'
    body = assert_problem(submit(client, (low_name, low), spot_high, {**SMALL, "uv_set": "1"}), 422,
                          "choosing the UV set '1' needs an FBX or USD file")
    assert body["field"] == "uv_set"
    r = client.get("/v1/bakes", params={"limit": 200})
    assert r.status_code == 200 and all(j["settings"].get("uv_set") != "1" for j in r.json()["items"])


@pytest.mark.parametrize("settings, limit, field", [
    ({"size": 4096}, "MESHBAKE_MAX_MAP_SIZE", "settings.size"),
    ({"size": "64x3000"}, "MESHBAKE_MAX_MAP_SIZE", "settings.size"),
    ({"size": 64, "samples": 64}, "MESHBAKE_MAX_SAMPLES", "settings.samples"),
    ({"size": 64, "ao_rays": 512}, "MESHBAKE_MAX_AO_RAYS", "settings.ao_rays"),
])
def test_setting_limits_are_422_and_name_the_limit(client, spot_low, spot_high, settings, limit, field):
    body = assert_problem(submit(client, spot_low, spot_high, settings), 422, limit)
    assert body["limit"] == limit and body["field"] == field


def test_triangle_limit_is_413(client, spot_low):
    grid = _grid_obj(64)  # 8,192 triangles, over the server's 8,000
    body = assert_problem(submit(client, spot_low, ("grid.obj", grid), SMALL), 413, "MESHBAKE_MAX_TRIANGLES",
                          "8,192 triangles")
    assert body["field"] == "high"


def test_upload_limit_is_413_by_content_length_and_by_counting(server, client, spot_low):
    big = ("high.obj", b"# padding\n" * 350_000)  # 3.5 MB, over the 3 MB limit
    assert_problem(submit(client, spot_low, big, SMALL), 413, "MESHBAKE_MAX_UPLOAD_BYTES")

    def chunked():  # no Content-Length: the server must count
        boundary = b"xyzzy"
        yield b"--" + boundary + b'\r\nContent-Disposition: form-data; name="low"; filename="l.obj"\r\n\r\n'
        for _ in range(600):  # 6 MB, over the limit and its allowance for form overhead
            yield b"#" * 10_000 + b"\n"
        yield b"\r\n--" + boundary + b"--\r\n"

    r = client.post("/v1/bakes", content=chunked(), headers={"content-type": "multipart/form-data; boundary=xyzzy"})
    assert_problem(r, 413, "MESHBAKE_MAX_UPLOAD_BYTES")


def test_zip_bomb_is_413(client, spot_low):
    bomb = _zip({"m.obj": TRI, "texture.png": bytes(30 << 20)})  # 30 MB of zeros in ~30 KB
    assert len(bomb) < 100_000
    assert_problem(submit(client, spot_low, ("high.zip", bomb), SMALL), 413, "MESHBAKE_MAX_ZIP_RATIO")


def test_server_is_healthy_after_all_that(client, spot_low, spot_high):
    assert client.get("/healthz").status_code == 200
    assert client.get("/readyz").status_code == 200
    job = submit(client, spot_low, spot_high, {**SMALL, "seed": 99}).json()
    assert wait_status(client, job["id"])["status"] == "succeeded"
