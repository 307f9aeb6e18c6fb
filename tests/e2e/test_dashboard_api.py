"""The API the dashboard adds, without a browser: the page served outside auth, map previews (PNG and EXR), the
uploads for the 3D view, and retry. Against a real server, like tests/api."""
from __future__ import annotations

import asyncio
import io
import json
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest
from PIL import Image
from starlette.applications import Starlette
from starlette.responses import PlainTextResponse
from starlette.routing import Route

from api.dashboard.serve import DashboardMiddleware
from service.previews import _exr_preview
from tests.api.server import Server, assert_problem, wait_status

from .conftest import LIMITS, SPOT, STALL

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def api_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("dash-api") / "data", env={**LIMITS, "MESHBAKE_TEST_HOOK": STALL})
    s.start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def client(api_server):
    with api_server.client() as c:
        yield c


def spot_files(high_zip: bool = False) -> dict:
    if high_zip:
        import zipfile
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as zf:
            for name in ("spot_high.obj", "spot_high.mtl", "spot_texture.png"):
                zf.write(SPOT / name, f"spot/{name}")
        high = ("spot_high.zip", buf.getvalue())
    else:
        high = ("spot_high.obj", (SPOT / "spot_high.obj").read_bytes())
    return {"low": ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes()), "high": high}


def bake(client, settings: dict, high_zip: bool = False) -> dict:
    r = client.post("/v1/bakes", files=spot_files(high_zip), data={"settings": json.dumps(settings)})
    assert r.status_code == 202, r.text
    return wait_status(client, r.json()["id"])


@pytest.fixture(scope="module")
def done(client):
    """One finished bake with PNG maps (16-bit normal, 8-bit miss, sRGB base colour from the zip's texture)."""
    job = bake(client, {"size": 96, "front": 0.06, "back": 0.06, "maps": ["normal", "miss", "basecolor"]},
               high_zip=True)
    assert job["status"] == "succeeded", job
    return job


def png(response) -> np.ndarray:
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    return np.asarray(Image.open(io.BytesIO(response.content)))


# ------------------------------------------------------------------------------------------------ the page
def test_the_page_is_served_outside_auth_with_a_strict_policy(tmp_path):
    inner = Starlette(routes=[Route("/v1/x", lambda r: PlainTextResponse("api"))])
    dist = tmp_path / "dist"
    app = DashboardMiddleware(inner, dist=dist)
    # In a thread of its own: Playwright's sync API keeps an event loop on this one while a browser is open.
    with ThreadPoolExecutor(1) as pool:
        pool.submit(asyncio.run, _page_checks(app, dist, tmp_path)).result()


async def _page_checks(app, dist, tmp_path):
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as c:
        r = await c.get("/")
        assert r.status_code == 503 and "not built" in r.text and "make dashboard" in r.text
        (dist / "chunks").mkdir(parents=True)
        (dist / "index.html").write_text("<!doctype html><title>x</title>")
        (dist / "main.js").write_text("export {}")
        (tmp_path / "secret.txt").write_text("no")
        r = await c.get("/")
        assert r.status_code == 200 and r.text.startswith("<!doctype html>")
        assert "script-src 'self'" in r.headers["content-security-policy"]
        assert r.headers["cache-control"] == "no-cache" and r.headers["x-content-type-options"] == "nosniff"
        assert (await c.get("/dashboard/main.js")).headers["content-type"].startswith("text/javascript")
        import gzip
        (dist / "main.js.gz").write_bytes(gzip.compress(b"export {}"))
        r = await c.get("/dashboard/main.js", headers={"Accept-Encoding": "gzip"})
        assert r.headers["content-encoding"] == "gzip" and r.text == "export {}"
        assert r.headers["content-type"].startswith("text/javascript") and r.headers["vary"] == "accept-encoding"
        r = await c.get("/dashboard/main.js", headers={"Accept-Encoding": "identity"})
        assert "content-encoding" not in r.headers and r.text == "export {}"
        for path in ("/dashboard/../secret.txt", "/dashboard/%2e%2e/secret.txt", "/dashboard/..%2fsecret.txt"):
            r = await c.get(path)
            assert r.status_code == 404 and r.text != "no", path
        r = await c.get("/dashboard/nothing.js")
        assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
        assert (await c.get("/v1/x")).text == "api"  # everything else passes through
        assert (await c.post("/")).status_code == 404


def test_the_served_page_needs_no_key_but_the_api_does(tmp_path):
    s = Server(tmp_path / "data", env={**LIMITS, "MESHBAKE_API_KEYS": "k1"})
    s.start(wait_ready=False)
    try:
        assert httpx.get(s.url + "/").status_code in (200, 503)  # 503: the dashboard is not built here
        assert httpx.get(s.url + "/v1/bakes").status_code == 401
        assert httpx.get(s.url + "/openapi.json").status_code == 401
        r = httpx.get(s.url + "/v1/bakes/x/previews/normal.png")
        assert r.status_code == 401
    finally:
        s.stop()


# ------------------------------------------------------------------------------------------------ previews
def test_png_previews_are_8_bit_box_filtered_and_never_enlarged(client, done):
    base = f"/v1/bakes/{done['id']}"
    full = png(client.get(f"{base}/previews/normal.png"))
    assert full.shape == (96, 96, 3) and full.dtype == np.uint8  # a 16-bit map, shown in 8 bits, not enlarged
    stored = np.asarray(Image.open(io.BytesIO(client.get(f"{base}/outputs/normal.png").content)))
    assert np.abs(full.astype(int) - stored.astype(int)).max() <= 1
    small = png(client.get(f"{base}/previews/normal.png", params={"max_side": 32}))
    assert small.shape == (32, 32, 3)
    boxes = stored.astype(float).reshape(32, 3, 32, 3, 3).mean(axis=(1, 3))
    assert np.abs(small - boxes).max() <= 1.0
    mask = png(client.get(f"{base}/previews/miss.png", params={"max_side": 48}))
    assert mask.shape[:2] == (48, 48)
    color = png(client.get(f"{base}/previews/basecolor.png", params={"max_side": 48}))
    assert color.shape == (48, 48, 3) and color.std() > 5  # Spot's texture came through the zip
    again = client.get(f"{base}/previews/normal.png", params={"max_side": 32})
    assert again.content == client.get(f"{base}/previews/normal.png", params={"max_side": 32}).content
    assert "immutable" in again.headers["cache-control"]


def test_preview_refusals_are_problems(client, done):
    base = f"/v1/bakes/{done['id']}"
    assert_problem(client.get(f"{base}/previews/normal.png", params={"max_side": 4}), 422, "max_side")
    assert_problem(client.get(f"{base}/previews/report.json"), 404, "not a map")
    assert_problem(client.get(f"{base}/previews/ao.png"), 404, "no output")
    assert_problem(client.get("/v1/bakes/nope/previews/normal.png"), 404)


def test_exr_maps_have_previews(client):
    job = bake(client, {"size": 64, "front": 0.06, "back": 0.06, "format": "exr", "maps": ["normal", "height"]})
    assert job["status"] == "succeeded", job
    names = {o["filename"] for o in job["outputs"]}
    assert "normal.exr" in names
    img = png(client.get(f"/v1/bakes/{job['id']}/previews/normal.exr"))
    assert img.shape == (64, 64, 3)
    exr_png = np.asarray(Image.open(io.BytesIO(client.get(f"/v1/bakes/{job['id']}/previews/normal.exr").content)))
    assert 100 < exr_png[..., 2].mean() < 256  # normals point out: blue high
    # Height in EXR is raw distance: the preview stretches it over its range and says which.
    height = client.get(f"/v1/bakes/{job['id']}/previews/height.exr")
    lo, hi = (float(v) for v in height.headers["x-preview-scale"].split())
    assert lo < hi <= 0.06 + 1e-6
    assert png(height).max() >= 250


def test_an_exr_outside_0_1_is_stretched_and_says_so(tmp_path):
    import OpenEXR
    height = np.linspace(-0.2, 0.6, 32 * 32, dtype=np.float32).reshape(32, 32)
    path = tmp_path / "height.exr"
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                      {"Y": height}) as f:
        f.write(str(path))
    result = _exr_preview(str(path), "linear", 16)
    assert result.scale == pytest.approx((-0.2, 0.6), abs=1e-6)
    img = np.asarray(Image.open(io.BytesIO(result.png)))
    assert img.shape[:2] == (16, 16) and img.min() <= 8 and img.max() >= 245  # 2x2 boxes of a ramp


# ------------------------------------------------------------------------------------------------ inputs
def test_inputs_come_back_as_they_were_sent(client, done):
    files = spot_files(high_zip=True)
    low = client.get(f"/v1/bakes/{done['id']}/inputs/low")
    assert low.status_code == 200 and low.content == files["low"][1]
    assert 'filename="spot_low.obj"' in low.headers["content-disposition"]
    high = client.get(f"/v1/bakes/{done['id']}/inputs/high")
    assert high.headers["content-type"] == "application/zip" and high.content[:2] == b"PK"
    assert_problem(client.get(f"/v1/bakes/{done['id']}/inputs/cage"), 404, "no cage input")


# ------------------------------------------------------------------------------------------------ retry
def test_retry_resubmits_the_stored_inputs_and_settings(client):
    settings = {"size": 64, "front": 0.06, "back": 0.06, "preset": "unreal"}
    r = client.post("/v1/bakes", files=spot_files(), data={"settings": json.dumps(settings)})
    job = r.json()
    wait_status(client, job["id"], statuses=("running",), timeout=120)
    assert_problem(client.post(f"/v1/bakes/{job['id']}/retry"), 409, "only a finished bake")
    client.post(f"/v1/bakes/{job['id']}/cancel")
    assert wait_status(client, job["id"])["status"] == "canceled"

    r = client.post(f"/v1/bakes/{job['id']}/retry")
    assert r.status_code == 202, r.text
    new = r.json()
    assert new["id"] != job["id"] and r.headers["location"] == f"/v1/bakes/{new['id']}"
    assert new["settings"] == job["settings"]
    assert {k: v["sha256"] for k, v in new["inputs"].items()} == {k: v["sha256"] for k, v in job["inputs"].items()}
    assert wait_status(client, new["id"])["status"] == "succeeded"
    assert_problem(client.post("/v1/bakes/nope/retry"), 404)
