"""Auth and isolation with keys configured: every operation of the service's own OpenAPI document (and /docs,
/openapi.json, /metrics) refuses a request without a valid key; a second key gets, for each of the first key's
jobs and outputs, the very 404 that a job that does not exist gets (no oracle); ids are 128 random bits."""
from __future__ import annotations

import json
import re
import secrets
import string

import httpx
import pytest

from . import tally
from .conftest import HIGH_OBJ, KEYS, LOW_OBJ, SMALL
from .guards import api_outcome, is_problem

OPEN = {"/healthz", "/readyz"}
BAD_AUTH = [{}, {"Authorization": "Bearer wrong-key"}, {"Authorization": f"Basic {KEYS[0]}"},
            {"Authorization": f"Bearer {KEYS[0]}x"}, {"Authorization": f"Bearer {KEYS[0][:-1]}"},
            {"Authorization": "Bearer"}, {"Authorization": f"{KEYS[0]}"}]


@pytest.fixture(scope="module")
def owned_job(hostile_server):
    """A succeeded bake of key A (its id and an output's name)."""
    with hostile_server.client(KEYS[0]) as a:
        r = a.post("/v1/bakes", files={"low": ("low.obj", LOW_OBJ), "high": ("high.obj", HIGH_OBJ)},
                   data={"settings": json.dumps({**SMALL, "seed": 777})})
        outcome, _, body = api_outcome(a, r)
        assert outcome == "baked", body
        return body


def operations(client) -> list[tuple[str, str]]:
    doc = client.get("/openapi.json").json()
    return [(method.upper(), path) for path, item in doc["paths"].items() for method in item
            if method in ("get", "post", "put", "patch", "delete")]


def concrete(path: str, job_id: str, filename: str = "normal.png") -> str:
    return (path.replace("{job_id}", job_id).replace("{filename}", filename).replace("{role}", "low"))


def test_every_operation_refuses_without_a_valid_key(hostile_server, owned_job):
    with hostile_server.client(KEYS[0]) as a:
        ops = operations(a)
    assert len(ops) >= 8, ops
    targets = [(m, concrete(p, owned_job["id"])) for m, p in ops] + [("GET", "/docs"), ("GET", "/openapi.json"),
                                                                       ("GET", "/metrics"), ("GET", "/v1/nowhere")]
    with httpx.Client(base_url=hostile_server.url, timeout=30) as c:
        for method, path in targets:
            for headers in BAD_AUTH:
                r = c.request(method, path, headers=headers)
                if path in OPEN:
                    assert r.status_code != 401, (method, path)
                    tally.record("auth", "open path answers")
                    continue
                body = is_problem(r)
                assert r.status_code == 401 and body["title"] == "Unauthorized", (method, path, headers, r.text)
                assert r.headers["www-authenticate"].startswith("Bearer")
                tally.record("auth", "401 without a valid key")
    # the job was not touched by any of it
    with hostile_server.client(KEYS[0]) as a:
        assert a.get(f"/v1/bakes/{owned_job['id']}").json()["status"] == "succeeded"


def _same_404(r_other: httpx.Response, r_none: httpx.Response, real: str, fake: str):
    assert r_other.status_code == r_none.status_code == 404, (r_other.status_code, r_other.text, r_none.status_code)
    a, b = is_problem(r_other), is_problem(r_none)
    assert json.dumps(a).replace(real, "ID") == json.dumps(b).replace(fake, "ID"), (a, b)


def test_another_key_cannot_see_or_touch_a_job_or_its_outputs(hostile_server, owned_job):
    job_id = owned_job["id"]
    fake = secrets.token_urlsafe(16)
    outputs = [o["filename"] for o in owned_job["outputs"]]
    assert outputs
    with hostile_server.client(KEYS[0]) as a:
        ops = operations(a)
    with hostile_server.client(KEYS[1]) as b:
        for method, path in ops:
            if "{job_id}" not in path:
                continue
            for name in (outputs if "{filename}" in path else [outputs[0]]):
                r_other = b.request(method, concrete(path, job_id, name))
                r_none = b.request(method, concrete(path, fake, name))
                _same_404(r_other, r_none, job_id, fake)
                tally.record("isolation", "other key's job: the same 404 as none")
        listing = b.get("/v1/bakes", params={"limit": 200}).json()
        assert job_id not in [j["id"] for j in listing["items"]]
        tally.record("isolation", "not in the other key's list")
    with hostile_server.client(KEYS[0]) as a:  # still there, still whole, for its owner
        again = a.get(f"/v1/bakes/{job_id}").json()
        assert again["status"] == "succeeded" and [o["filename"] for o in again["outputs"]] == outputs
        assert a.get(f"/v1/bakes/{job_id}/outputs/{outputs[0]}").status_code == 200


def test_ids_are_unguessable(hostile_server, owned_job):
    """New jobs (cache hits of one bake: no baking needed) get ids of 22 URL-safe characters (128 bits) that share
    no structure; 200 guessed ids near a real one find nothing."""
    with hostile_server.client(KEYS[0]) as a, hostile_server.client(KEYS[1]) as b:
        ids = []
        for _ in range(30):
            r = a.post("/v1/bakes", files={"low": ("low.obj", LOW_OBJ), "high": ("high.obj", HIGH_OBJ)},
                       data={"settings": json.dumps({**SMALL, "seed": 777})})
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        assert len(set(ids)) == len(ids)
        assert all(re.fullmatch(r"[A-Za-z0-9_-]{22}", i) for i in ids), ids
        common = max(len(__import__("os").path.commonprefix([x, y])) for x, y in zip(ids, ids[1:]))
        assert common <= 3, ids
        assert len(set("".join(ids))) > 45  # 660 characters drawn from 64
        real = ids[0]
        alphabet = string.ascii_letters + string.digits + "-_"
        guesses = {real[:-1] + ch for ch in alphabet if ch != real[-1]}
        guesses |= {real[:k] + alphabet[(alphabet.index(real[k]) + 1) % 64] + real[k + 1:] for k in range(22)}
        guesses |= {secrets.token_urlsafe(16) for _ in range(200 - len(guesses))}
        for g in sorted(guesses)[:200]:
            assert a.get(f"/v1/bakes/{g}").status_code == 404
            tally.record("isolation", "guessed id: 404")
        assert b.get(f"/v1/bakes/{real}").status_code == 404
