"""Retention: a finished job's files are swept after MESHBAKE_RETENTION_SECONDS; the job stays, marked expired,
and its outputs answer 410 Gone. Files another live job uses are kept."""
import time

import pytest

from .server import Server, assert_problem, submit, wait_status

SMALL = {"size": 64, "front": 0.06, "back": 0.06}


@pytest.fixture(scope="module")
def short_server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("retention") / "data",
               env={"MESHBAKE_RETENTION_SECONDS": "2", "MESHBAKE_SWEEP_INTERVAL": "0.5"})
    s.start()
    yield s
    s.stop()


def test_results_expire_and_are_swept(short_server, spot_low, spot_high):
    with short_server.client() as c:
        job = wait_status(c, submit(c, spot_low, spot_high, SMALL).json()["id"])
        assert job["status"] == "succeeded" and job["expires_at"]
        assert c.get(f"/v1/bakes/{job['id']}/outputs/normal.png").status_code == 200
        key = short_server.store().get(job["id"]).result_key
        deadline = time.monotonic() + 60
        while not c.get(f"/v1/bakes/{job['id']}").json()["expired"]:
            assert time.monotonic() < deadline, "never expired"
            time.sleep(0.2)
        expired = c.get(f"/v1/bakes/{job['id']}").json()
        assert expired["status"] == "succeeded" and expired["outputs"] == []
        assert_problem(c.get(f"/v1/bakes/{job['id']}/outputs/normal.png"), 410, "expired", "MESHBAKE_RETENTION_SECONDS")
        assert not (short_server.data / "results" / key).exists()
        sha = job["inputs"]["high"]["sha256"]
        assert not (short_server.data / "sha256" / sha[:2] / sha).exists()
        # An expired result is no cache hit: the same submission bakes again.
        again = submit(c, spot_low, spot_high, SMALL).json()
        assert again["status"] in ("queued", "running")
        assert wait_status(c, again["id"])["report"]["cache_hit"] is False
