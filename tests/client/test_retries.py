"""Transient failures between the build farm and the server, made by a TCP proxy on loopback (proxy.py) in front
of a real server: each is retried, and the Idempotency-Key keeps a retried submit from baking twice."""
import json

import numpy as np
import pytest

from .conftest import FAST, HIGH, LOW, meshbake
from .proxy import Proxy
from .test_submit import jobs, pixels


def is_submit(head: bytes) -> bool:
    return head.startswith(b"POST /v1/bakes ")


def is_events(head: bytes) -> bool:
    return head.startswith(b"GET /v1/bakes/") and b"/events " in head.split(b"\r\n", 1)[0]


@pytest.fixture
def proxy_for(farm):
    made = []

    def make(*rules):
        p = Proxy(farm.port, list(rules))
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def submit_through(proxy, key, out, *extra):
    return meshbake("submit", LOW, HIGH, "-o", out, "--size", "128", *FAST, "--server", proxy.url,
                    "--api-key", key, *extra)


def test_a_connection_killed_mid_upload_is_retried_and_bakes_once(farm, key, proxy_for, tmp_path):
    # Cut the first upload half-way through its body.
    proxy = proxy_for((is_submit, ("cut_request", 0.5)))
    run = submit_through(proxy, key, tmp_path / "out")
    assert run.returncode == 0, (run.stdout, run.stderr)

    posts = proxy.heads(b"POST /v1/bakes ")
    assert len(posts) == 2
    first, second = posts
    assert first["action"] == "cut_request" and 0 < first["cut_at"] < first["content_length"]  # mid-body
    assert second["action"] is None
    key_header = first["headers"][b"idempotency-key"]
    assert key_header and second["headers"][b"idempotency-key"] == key_header
    assert "retrying in" in run.stderr

    (job,) = jobs(farm, key)  # exactly one job, and it baked
    assert job["status"] == "succeeded"
    assert pixels(tmp_path / "out" / "normal.png").shape == (128, 128, 3)


def test_a_lost_answer_is_retried_with_the_same_key_and_bakes_once(farm, key, proxy_for, tmp_path):
    # The server takes the first upload and answers 202, but the answer never reaches the client: a retry
    # without the Idempotency-Key would make a second job.
    proxy = proxy_for((is_submit, ("drop_response", None)))
    run = submit_through(proxy, key, tmp_path / "out")
    assert run.returncode == 0, (run.stdout, run.stderr)

    (job,) = jobs(farm, key)  # one job, though the server took two uploads
    assert job["status"] == "succeeded"
    first, second = proxy.heads(b"POST /v1/bakes ")
    assert first["swallowed"].startswith(b"HTTP/1.1 202")  # the first try made the job
    assert first["headers"][b"idempotency-key"] == second["headers"][b"idempotency-key"]
    assert (tmp_path / "out" / "normal.png").is_file()


def test_a_503_from_a_load_balancer_is_retried(farm, key, proxy_for, tmp_path):
    body = json.dumps({"type": "about:blank", "title": "Service Unavailable", "status": 503,
                       "detail": "upstream is restarting"}).encode()
    reply = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/problem+json\r\nRetry-After: 0\r\n"
             b"Content-Length: " + str(len(body)).encode() + b"\r\nConnection: close\r\n\r\n" + body)
    proxy = proxy_for((is_submit, ("reply", reply)))
    run = submit_through(proxy, key, tmp_path / "out")
    assert run.returncode == 0, (run.stdout, run.stderr)
    assert "503 Service Unavailable: upstream is restarting; retrying in" in run.stderr
    assert len(proxy.heads(b"POST /v1/bakes ")) == 2
    assert len(jobs(farm, key)) == 1


def test_503_until_the_retries_run_out_exits_1_with_the_problem(farm, key, proxy_for, tmp_path):
    body = b'{"type": "about:blank", "title": "Service Unavailable", "status": 503, "detail": "down for upkeep"}'
    reply = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/problem+json\r\nContent-Length: "
             + str(len(body)).encode() + b"\r\n\r\n" + body)
    proxy = proxy_for(*[(is_submit, ("reply", reply))] * 3)
    run = submit_through(proxy, key, tmp_path / "out", "--retries", "2")
    assert run.returncode == 1, (run.stdout, run.stderr)
    assert "server error (503 Service Unavailable): down for upkeep" in run.stderr
    assert jobs(farm, key) == []


def test_a_broken_event_stream_is_resumed_where_it_stopped(farm, key, proxy_for, tmp_path):
    # The first /events connection breaks right after the first event (queued).
    proxy = proxy_for((is_events, ("cut_response_after", b"event: status")))
    run = submit_through(proxy, key, tmp_path / "out")
    assert run.returncode == 0, (run.stdout, run.stderr)

    streams = [e for e in proxy.log if is_events(e["head"])]
    assert len(streams) >= 2
    assert streams[0]["action"] == "cut_response_after" and b"last-event-id" not in streams[0]["headers"]
    resumed = int(streams[1]["headers"][b"last-event-id"])
    assert resumed >= 1
    (job,) = jobs(farm, key)
    assert run.stderr.count(f"bake {job['id']}: queued") == 1  # resumed after it, not replayed
    assert f"bake {job['id']}: succeeded" in run.stderr
    assert np.asarray(pixels(tmp_path / "out" / "normal.png")).shape == (128, 128, 3)
