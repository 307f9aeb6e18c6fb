"""The bake API end to end on a real server: Spot against Blender, the cache, idempotency, listing, outputs,
events, deletion, webhooks, metrics and the OpenAPI document."""
import base64
import hashlib
import hmac
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import png
import pytest
from PIL import Image

from tests.conftest import REFERENCE

from .conftest import WEBHOOK_SECRET
from .server import assert_problem, sse_events, submit, wait_status

SMALL = {"size": 64, "front": 0.06, "back": 0.06}


def decode_normals(data: bytes) -> np.ndarray:
    """As shared/tools/compare_maps.py decodes a PNG normal map: pypng, rgb / (2^bits - 1) * 2 - 1."""
    w, h, rows, info = png.Reader(bytes=data).asDirect()
    im = np.vstack([np.asarray(r, np.float64) for r in rows]).reshape(h, w, info["planes"])
    return im[..., :3] / (2 ** info["bitdepth"] - 1) * 2 - 1


def angles_deg(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    na = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    nb = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip((na * nb).sum(-1), -1, 1)))[mask]


@pytest.mark.slow
def test_spot_1024_through_the_api_matches_blender(client, spot_low, spot_high_zip):
    settings = {"size": 1024, "space": "tangent", "front": 0.06, "back": 0.06}
    r = submit(client, spot_low, spot_high_zip, settings)
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/bakes/{job['id']}"
    assert job["status"] in ("queued", "running")
    assert job["inputs"]["high"]["member"] == "spot/spot_high.obj" and job["inputs"]["high"]["warnings"] == []

    events = sse_events(client, job["id"])
    statuses = [e["data"]["status"] for e in events if e["event"] == "status"]
    assert statuses == ["queued", "running", "succeeded"]
    progress = [e["data"]["fraction"] for e in events if e["event"] == "progress"]
    assert progress and progress == sorted(progress) and progress[-1] == 1.0
    assert [int(e["id"]) for e in events] == sorted(int(e["id"]) for e in events)

    done = client.get(f"/v1/bakes/{job['id']}").json()
    assert done["status"] == "succeeded" and done["report"]["cache_hit"] is False
    assert done["progress"] == {"stage": "done", "fraction": 1.0}
    outputs = {o["filename"]: o for o in done["outputs"]}
    assert {"normal.png", "report.json"} <= outputs.keys()

    png_response = client.get(outputs["normal.png"]["url"])
    assert png_response.status_code == 200 and png_response.headers["content-type"] == "image/png"
    report = client.get(outputs["report.json"]["url"])
    assert report.headers["content-type"].startswith("application/json") and "stages" in report.json()

    ours = decode_normals(png_response.content)
    ref = decode_normals((REFERENCE / "spot" / "spot_normal_tangent_1024.png").read_bytes())
    mask = np.asarray(Image.open(REFERENCE / "spot" / "spot_coverage_1024.png").convert("L")) > 127
    assert ours.shape == ref.shape
    ang = angles_deg(ours, ref, mask)
    print(f"Spot 1024 via API vs Blender: median {np.median(ang):.3f} deg, p95 {np.percentile(ang, 95):.3f} deg")
    assert np.median(ang) < 0.5
    assert np.percentile(ang, 95) < 2.0


def test_same_inputs_and_settings_hit_the_cache(client, spot_low, spot_high):
    settings = {**SMALL, "seed": 11}
    first = submit(client, spot_low, spot_high, settings).json()
    first = wait_status(client, first["id"])
    assert first["status"] == "succeeded" and first["report"]["cache_hit"] is False

    r = submit(client, spot_low, spot_high, settings)
    assert r.status_code == 202
    hit = r.json()
    assert hit["id"] != first["id"]
    assert hit["status"] == "succeeded" and hit["report"]["cache_hit"] is True
    a = client.get(f"/v1/bakes/{first['id']}/outputs/normal.png").content
    b = client.get(f"/v1/bakes/{hit['id']}/outputs/normal.png").content
    assert a == b
    # Other settings are another result.
    other = submit(client, spot_low, spot_high, {**settings, "seed": 12}).json()
    assert other["status"] in ("queued", "running")
    assert wait_status(client, other["id"])["report"]["cache_hit"] is False


def test_gltf_binary_inputs_bake(client):
    from .conftest import SPOT

    low = ("spot_low.glb", (SPOT / "spot_low.glb").read_bytes())
    high = ("spot_high.glb", (SPOT / "spot_high.glb").read_bytes())
    job = submit(client, low, high, {**SMALL, "seed": 91}).json()
    assert (job["inputs"]["low"]["format"], job["inputs"]["high"]["triangles"]) == ("glb", 5856)
    done = wait_status(client, job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert client.get(f"/v1/bakes/{job['id']}/outputs/normal.png").content[:8] == b"\x89PNG\r\n\x1a\n"


def test_idempotency_key_returns_the_same_job_and_refuses_another_body(client, spot_low, spot_high):
    headers = {"Idempotency-Key": "build-4711-spot"}
    a = submit(client, spot_low, spot_high, {**SMALL, "seed": 21}, headers=headers)
    b = submit(client, spot_low, spot_high, {**SMALL, "seed": 21}, headers=headers)
    assert a.status_code == b.status_code == 202
    assert a.json()["id"] == b.json()["id"]
    assert b.headers.get("idempotent-replayed") == "true"
    c = submit(client, spot_low, spot_high, {**SMALL, "seed": 22}, headers=headers)
    assert_problem(c, 422, "Idempotency-Key", "different request")
    wait_status(client, a.json()["id"])


def test_list_is_newest_first_and_paginates(client, spot_low, spot_high):
    ids = [submit(client, spot_low, spot_high, {**SMALL, "seed": 30 + i}).json()["id"] for i in range(3)]
    page = client.get("/v1/bakes", params={"limit": 2}).json()
    assert [j["id"] for j in page["items"]] == ids[::-1][:2]
    rest = client.get("/v1/bakes", params={"limit": 2, "cursor": page["next_cursor"]}).json()
    assert rest["items"][0]["id"] == ids[0]
    seen, cursor = [], None
    while True:
        params = {"limit": 3, **({"cursor": cursor} if cursor else {})}
        body = client.get("/v1/bakes", params=params).json()
        seen += [j["id"] for j in body["items"]]
        cursor = body["next_cursor"]
        if not cursor:
            break
    assert len(seen) == len(set(seen)) and set(ids) <= set(seen)
    for job_id in ids:
        wait_status(client, job_id)
    succeeded = client.get("/v1/bakes", params={"status": "succeeded", "limit": 200}).json()["items"]
    assert set(ids) <= {j["id"] for j in succeeded} and all(j["status"] == "succeeded" for j in succeeded)
    assert_problem(client.get("/v1/bakes", params={"cursor": "nonsense"}), 422, "cursor")
    assert_problem(client.get("/v1/bakes", params={"status": "lost"}), 422, "status")
    assert_problem(client.get("/v1/bakes", params={"limit": 0}), 422, "limit")


def test_outputs_and_unknown_things_are_problems(client, spot_low, spot_high):
    job = wait_status(client, submit(client, spot_low, spot_high, {**SMALL, "seed": 41}).json()["id"])
    base = f"/v1/bakes/{job['id']}"
    assert_problem(client.get(f"{base}/outputs/ao.png"), 404, "no output")
    assert_problem(client.get(f"{base}/outputs/..%2F..%2Fmeshbake.db"), 404)
    assert_problem(client.get(f"{base}/outputs/.hidden.png"), 404, "not an output name")
    assert_problem(client.get("/v1/bakes/AAAAAAAAAAAAAAAAAAAAAA"), 404, "no bake")
    assert_problem(client.get("/v1/nothing-here"), 404)
    assert_problem(client.put("/v1/bakes"), 405)
    assert_problem(client.post(f"{base}/cancel"), 409, "succeeded already")


def test_events_resume_after_last_event_id(client, spot_low, spot_high):
    job = wait_status(client, submit(client, spot_low, spot_high, {**SMALL, "seed": 51}).json()["id"])
    everything = sse_events(client, job["id"])
    assert everything[-1]["data"]["status"] == "succeeded"
    middle = int(everything[1]["id"])
    rest = sse_events(client, job["id"], last_event_id=middle)
    assert [e["id"] for e in rest] == [e["id"] for e in everything if int(e["id"]) > middle]
    assert sse_events(client, job["id"], last_event_id=int(everything[-1]["id"])) == []  # ended: closes at once


def test_delete_removes_the_job_and_files_no_other_job_uses(server, client, spot_low, spot_high):
    low = ("spot_low.obj", spot_low[1] + b"\n# a variant only this test uploads\n")
    a = wait_status(client, submit(client, low, spot_high, {**SMALL, "seed": 61}).json()["id"])
    b = wait_status(client, submit(client, low, spot_high, {**SMALL, "seed": 62}).json()["id"])
    store = server.store()
    result_dir = server.data / "results" / store.get(a["id"]).result_key
    sha = a["inputs"]["low"]["sha256"]
    upload = server.data / "sha256" / sha[:2] / sha
    assert (result_dir / "normal.png").is_file() and upload.is_file()
    assert client.delete(f"/v1/bakes/{a['id']}").status_code == 204
    assert_problem(client.get(f"/v1/bakes/{a['id']}"), 404)
    assert_problem(client.delete(f"/v1/bakes/{a['id']}"), 404)
    assert not result_dir.exists()
    assert upload.is_file()  # job b still uses it
    assert client.delete(f"/v1/bakes/{b['id']}").status_code == 204
    assert not upload.exists()


class _Receiver(BaseHTTPRequestHandler):
    received: list = []
    fail_first = 1

    def do_POST(self):
        body = self.rfile.read(int(self.headers["content-length"]))
        type(self).received.append((dict(self.headers), body))
        status = 500 if len(type(self).received) <= type(self).fail_first else 204
        self.send_response(status)
        self.send_header("content-length", "0")
        self.end_headers()

    def log_message(self, *args):
        pass


def test_webhook_is_signed_and_retried_after_a_failure(client, spot_low, spot_high):
    receiver = ThreadingHTTPServer(("127.0.0.1", 0), _Receiver)
    _Receiver.received = []
    thread = threading.Thread(target=receiver.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{receiver.server_address[1]}/hooks/meshbake"
        job = submit(client, spot_low, spot_high, {**SMALL, "seed": 71, "webhook_url": url}).json()
        assert job["webhook"]["url"] == url
        assert "webhook_url" not in job["settings"]  # a service field, not a bake setting
        wait_status(client, job["id"])
        import time

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            job = client.get(f"/v1/bakes/{job['id']}").json()
            if job["webhook"]["state"] in ("delivered", "failed"):
                break
            time.sleep(0.1)
    finally:
        receiver.shutdown()
    assert job["webhook"]["state"] == "delivered" and job["webhook"]["attempts"] == 2
    assert [d.get("status_code") for d in job["webhook"]["deliveries"]] == [500, 204]
    assert len(_Receiver.received) == 2
    (h1, b1), (h2, b2) = _Receiver.received
    assert h1["webhook-id"] == h2["webhook-id"]  # a retry is the same message
    # Verify as the Standard Webhooks specification tells a receiver to, independently of the server's code.
    key = base64.b64decode(WEBHOOK_SECRET.removeprefix("whsec_"))
    signed = f"{h2['webhook-id']}.{h2['webhook-timestamp']}.".encode() + b2
    expected = base64.b64encode(hmac.new(key, signed, hashlib.sha256).digest()).decode()
    assert ("v1," + expected) in h2["webhook-signature"].split()
    payload = json.loads(b2)
    assert payload["type"] == "bake.succeeded" and payload["data"]["id"] == job["id"]
    assert {o["filename"] for o in payload["data"]["outputs"]} >= {"normal.png", "report.json"}


def test_metrics_count_jobs_and_workers(client, spot_low, spot_high):
    wait_status(client, submit(client, spot_low, spot_high, {**SMALL, "seed": 81}).json()["id"])
    import time

    time.sleep(1.0)  # the metrics follower reads new events twice a second
    text = client.get("/metrics").text
    lines = {line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1]) for line in text.splitlines()
             if line and not line.startswith("#")}
    assert lines['meshbake_jobs{status="succeeded"}'] >= 1
    assert "meshbake_queue_depth" in lines
    assert lines['meshbake_workers{state="warm"}'] == 1
    assert lines["meshbake_bake_duration_seconds_count"] >= 1


def test_openapi_and_docs(client):
    spec = client.get("/openapi.json").json()
    for path in ("/v1/bakes", "/v1/bakes/{job_id}", "/v1/bakes/{job_id}/events", "/v1/bakes/{job_id}/cancel",
                 "/v1/bakes/{job_id}/outputs/{filename}", "/healthz", "/readyz", "/metrics"):
        assert path in spec["paths"], path
    assert "Problem" in spec["components"]["schemas"]
    assert "BakeSettings" in spec["components"]["schemas"]
    docs = client.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json()["status"] == "ready"
