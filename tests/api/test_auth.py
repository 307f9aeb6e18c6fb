"""Bearer-key auth: everything but /healthz and /readyz needs a key, and a key sees only its own jobs."""
import hashlib

import pytest

from .server import Server, assert_problem, submit

SMALL = {"size": 64, "front": 0.06, "back": 0.06}


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory):
    # No workers: jobs stay queued, which is all these tests need.
    s = Server(tmp_path_factory.mktemp("auth") / "data", workers=0,
               env={"MESHBAKE_API_KEYS": "key-one, key-two", "MESHBAKE_MAX_QUEUED_PER_KEY": "2"})
    s.start(wait_ready=False)
    yield s
    s.stop()


def test_open_paths_need_no_key(auth_server):
    with auth_server.client() as c:
        assert c.get("/healthz").status_code == 200
        assert c.get("/readyz").status_code == 503  # no workers: not ready, but not 401 either


@pytest.mark.parametrize("path", ["/v1/bakes", "/v1/bakes/x", "/metrics", "/openapi.json", "/docs", "/nowhere"])
def test_everything_else_needs_a_valid_key(auth_server, path):
    with auth_server.client() as c:
        body = assert_problem(c.get(path), 401, "Authorization")
        assert body["title"] == "Unauthorized"
        r = c.get(path)
        assert r.headers["www-authenticate"].startswith("Bearer")
    with auth_server.client("key-three") as c:
        assert_problem(c.get(path), 401, "not valid")
    with auth_server.client() as c:
        assert_problem(c.get(path, headers={"Authorization": "Basic a2V5LW9uZQ=="}), 401)


def test_a_key_sees_only_its_own_jobs(auth_server, spot_low, spot_high):
    with auth_server.client("key-one") as one, auth_server.client("key-two") as two:
        r = submit(one, spot_low, spot_high, SMALL)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        assert one.get(f"/v1/bakes/{job_id}").status_code == 200
        assert job_id in [j["id"] for j in one.get("/v1/bakes").json()["items"]]
        assert_problem(two.get(f"/v1/bakes/{job_id}"), 404)
        assert_problem(two.post(f"/v1/bakes/{job_id}/cancel"), 404)
        assert_problem(two.delete(f"/v1/bakes/{job_id}"), 404)
        assert_problem(two.get(f"/v1/bakes/{job_id}/events"), 404)
        assert job_id not in [j["id"] for j in two.get("/v1/bakes").json()["items"]]
        assert one.get("/metrics").status_code == 200
        # The job stores a hash of its key, never the key.
        owner = auth_server.store().get(job_id).owner
        assert owner == hashlib.sha256(b"key-one").hexdigest()
        # The same Idempotency-Key under two keys is two jobs.
        h = {"Idempotency-Key": "same"}
        a = submit(one, spot_low, spot_high, {**SMALL, "seed": 1}, headers=h).json()["id"]
        b = submit(two, spot_low, spot_high, {**SMALL, "seed": 1}, headers=h).json()["id"]
        assert a != b


def test_queued_jobs_per_key_limit(auth_server, spot_low, spot_high):
    with auth_server.client("key-two") as two:
        queued = len(two.get("/v1/bakes", params={"status": "queued"}).json()["items"])
        for i in range(2 - queued):
            assert submit(two, spot_low, spot_high, {**SMALL, "seed": 100 + i}).status_code == 202
        r = submit(two, spot_low, spot_high, {**SMALL, "seed": 200})
        body = assert_problem(r, 429, "MESHBAKE_MAX_QUEUED_PER_KEY")
        assert body["limit"] == "MESHBAKE_MAX_QUEUED_PER_KEY" and r.headers["retry-after"]
        job_id = two.get("/v1/bakes", params={"status": "queued"}).json()["items"][0]["id"]
        assert two.post(f"/v1/bakes/{job_id}/cancel").json()["status"] == "canceled"
        assert submit(two, spot_low, spot_high, {**SMALL, "seed": 200}).status_code == 202
