"""The typed client as a pipeline tool uses it, sync and async, against real servers; its models against every
response the OpenAPI document declares; and how it packs a mesh with its files."""
import asyncio
import hashlib
import json
import time
import zipfile

import httpx
import pytest

import api.client as client_module
from api.bakes import schemas
from api.client import (AsyncClient, Bake, BakeFailed, BakeSettings, Client, Event, ProblemError, RetryPolicy,
                        Unreachable)
from api.client._common import SSEParser, problem_of
from api.client.uploads import Upload, dependencies
from baker import settings as settings_module
from tests.api.server import Server, free_port

from .conftest import FARM_ENV, HIGH, LOW, KEYS

SMALL = {"size": 128, "front": 0.06, "back": 0.06}


# ---------------------------------------------------------------------------------------------- sync and async
def test_the_sync_client(farm, key, tmp_path):
    events = []
    with Client(farm.url, api_key=key) as c:
        bake = c.submit(LOW, HIGH, settings=BakeSettings(**SMALL))
        assert isinstance(bake, Bake) and bake.settings.size == (128, 128)
        done = c.wait(bake.id, progress=events.append)
        assert done.status == "succeeded" and done.id == bake.id
        assert [e.status for e in events if e.type == "status"] == ["queued", "running", "succeeded"]
        assert all(isinstance(e, Event) for e in events) and any(e.type == "progress" for e in events)
        paths = c.download(done, tmp_path / "out")
        assert [p.name for p in paths] == [o.filename for o in done.outputs]
        assert all(p.stat().st_size > 0 for p in paths)
        assert not list((tmp_path / "out").glob(".*.part"))

        second = c.submit(LOW, HIGH, settings={**SMALL, "size": 96})
        c.wait(second.id)
        page = c.list(limit=1)
        assert [b.id for b in page.items] == [second.id] and page.next_cursor
        older = c.list(limit=1, cursor=page.next_cursor)
        assert [b.id for b in older.items] == [bake.id] and older.next_cursor is None
        assert [b.id for b in c.list(status="succeeded").items] == [second.id, bake.id]

        with pytest.raises(ProblemError) as conflict:
            c.cancel(bake.id)
        assert conflict.value.status == 409 and conflict.value.refused
        assert conflict.value.problem.type == "urn:meshbake:problem:conflict"
        assert conflict.value.problem.model_extra["status_now"] == "succeeded"  # extra members are kept

        with pytest.raises(ProblemError) as invalid:
            c.submit(LOW, HIGH, settings={"size": "huge"})
        assert invalid.value.status == 422
        assert invalid.value.problem.model_extra["errors"][0]["field"] == "settings.size"

        failing = c.submit(LOW, HIGH, settings={**SMALL, "size": 16384, "format": "exr"})  # EXR is held whole
        with pytest.raises(BakeFailed) as failed:
            c.wait(failing.id)
        assert failed.value.bake.status == "failed"
        assert "memory limit" in failed.value.problem.detail
        with pytest.raises(BakeFailed):
            c.download(failing.id, tmp_path / "never")
        assert c.wait(failing.id, check=False).status == "failed"

        c.delete(bake.id)
        with pytest.raises(ProblemError) as gone:
            c.get(bake.id)
        assert gone.value.status == 404 and bake.id in gone.value.problem.detail


def test_the_async_client(farm, key, tmp_path):
    async def flow():
        events = []
        async with AsyncClient(farm.url, api_key=key) as c:
            bakes = await asyncio.gather(*(c.submit(LOW, HIGH, settings={**SMALL, "size": s}) for s in (64, 80)))
            done = await asyncio.gather(*(c.wait(b.id, progress=events.append) for b in bakes))
            assert [d.status for d in done] == ["succeeded", "succeeded"]
            paths = await c.download(done[0], tmp_path / "a")
            listed = await c.list()
            with pytest.raises(ProblemError) as missing:
                await c.get("no-such-bake")
            failing = await c.submit(LOW, HIGH, settings={**SMALL, "size": 16384, "format": "exr"})
            with pytest.raises(BakeFailed) as failed:
                await c.wait(failing.id)
            streamed = [e async for e in c.events(done[1].id)]
            return bakes, done, paths, listed, missing.value, failed.value, events, streamed

    bakes, done, paths, listed, missing, failed, events, streamed = asyncio.run(flow())
    assert {d.settings.size for d in done} == {(64, 64), (80, 80)}
    assert sorted(p.name for p in paths) == sorted(o.filename for o in done[0].outputs)
    assert {b.id for b in listed.items} == {bakes[0].id, bakes[1].id}
    assert missing.status == 404 and missing.refused
    assert failed.bake.status == "failed" and failed.problem.status == 413
    assert sum(1 for e in events if e.type == "status" and e.status == "succeeded") == 2
    assert [e.status for e in streamed if e.type == "status"] == ["queued", "running", "succeeded"]


def test_unreachable_carries_the_connection_error():
    url = f"http://127.0.0.1:{free_port()}"
    retries = []
    with Client(url, retry=RetryPolicy(retries=2, backoff=0.01),
                on_retry=lambda n, delay, why: retries.append(n)) as c:
        with pytest.raises(Unreachable) as caught:
            c.get("x")
    assert isinstance(caught.value.__cause__, httpx.ConnectError)
    assert retries == [1, 2] and url in str(caught.value)


# ---------------------------------------------------------------------------------------------- the models
@pytest.fixture(scope="module")
def stall(tmp_path_factory):
    """Its jobs' first attempt pauses inside the bake (MESHBAKE_TEST_HOOK), so a bake is surely running."""
    s = Server(tmp_path_factory.mktemp("stall") / "data", env={**FARM_ENV, "MESHBAKE_TEST_HOOK": "stall:60"})
    s.start()
    yield s
    s.stop()


# The client's operations: each response the OpenAPI document declares for them is produced below.
CLIENT_OPERATIONS = {
    ("post", "/v1/bakes"), ("get", "/v1/bakes"), ("get", "/v1/bakes/{job_id}"), ("delete", "/v1/bakes/{job_id}"),
    ("get", "/v1/bakes/{job_id}/outputs/{filename}"), ("get", "/v1/bakes/{job_id}/events"),
    ("post", "/v1/bakes/{job_id}/cancel"), ("get", "/healthz"), ("get", "/readyz"),
}
# Declared, but no request can get them (the reasons are checked below where they can be).
UNREACHABLE = {
    ("post", "/v1/bakes", "404"): "the router declares 404 for all its routes; a collection has no id to miss",
    ("get", "/v1/bakes", "404"): "the router declares 404 for all its routes; a collection has no id to miss",
}
FASTAPI_DEFAULT = "HTTPValidationError"  # FastAPI's default 422 entry; the app answers every 422 with a Problem


def round_trip(model, raw: bytes):
    """Parse with the client's model and dump again: the same JSON, every member kept."""
    parsed = model.model_validate_json(raw)
    assert json.loads(parsed.model_dump_json()) == json.loads(raw), model.__name__
    return parsed


def sse_data(raw: bytes) -> list[tuple[str, str]]:
    parser, out = SSEParser(), []
    for line in raw.decode().splitlines():
        item = parser.feed(line)
        if item:
            out.append((item[0], item[2]))
    return out


def wait_for(client: httpx.Client, job_id: str, test, timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        job = client.get(f"/v1/bakes/{job_id}").json()
        if test(job):
            return job
        if time.monotonic() > deadline:
            raise TimeoutError(job)
        time.sleep(0.05)


def test_the_models_round_trip_every_response_of_the_openapi_document(farm, idle, stall, tmp_path):
    key = KEYS[-1]
    files = {"low": ("spot_low.obj", LOW.read_bytes()), "high": ("spot_high.obj", HIGH.read_bytes())}
    seen: dict[tuple[str, str, str], httpx.Response] = {}

    def record(method, template, response: httpx.Response):
        seen.setdefault((method, template, str(response.status_code)), response)
        return response

    with farm.client(key) as c, farm.client() as anonymous, idle.client(key) as i, stall.client(key) as s:
        spec = c.get("/openapi.json").json()
        settings = json.dumps({**SMALL, "seed": 4242})  # a result no other test shares (its file is removed below)
        made = record("post", "/v1/bakes", c.post("/v1/bakes", files=files, data={"settings": settings}))
        job_id = made.json()["id"]
        record("post", "/v1/bakes", anonymous.post("/v1/bakes", files=files))
        record("post", "/v1/bakes", c.post("/v1/bakes", files={**files, "low": ("big.obj", b"v 0 0 0\n" * 400_000)}))
        record("post", "/v1/bakes", c.post("/v1/bakes", files=files, data={"settings": '{"size": "huge"}'}))
        queued = [i.post("/v1/bakes", files=files, data={"settings": json.dumps({**SMALL, "seed": n})}).json()["id"]
                  for n in (1, 2)]
        record("post", "/v1/bakes", i.post("/v1/bakes", files=files))  # 429: two queued is the limit there

        done = wait_for(c, job_id, lambda j: j["status"] == "succeeded")
        for template, path in (("/v1/bakes", "/v1/bakes"), ("/v1/bakes/{job_id}", f"/v1/bakes/{job_id}"),
                               ("/v1/bakes/{job_id}/events", f"/v1/bakes/{job_id}/events"),
                               ("/v1/bakes/{job_id}/outputs/{filename}", f"/v1/bakes/{job_id}/outputs/normal.png")):
            record("get", template, c.get(path))
            record("get", template, anonymous.get(path))
        record("get", "/v1/bakes", c.get("/v1/bakes", params={"limit": 0}))
        for template, path in (("/v1/bakes/{job_id}", "/v1/bakes/nope"),
                               ("/v1/bakes/{job_id}/events", "/v1/bakes/nope/events"),
                               ("/v1/bakes/{job_id}/outputs/{filename}", f"/v1/bakes/{job_id}/outputs/nope.png")):
            record("get", template, c.get(path))
        record("get", "/healthz", c.get("/healthz"))
        record("get", "/readyz", c.get("/readyz"))
        record("get", "/readyz", i.get("/readyz"))  # 503: no worker there

        for template, method, suffix in (("/v1/bakes/{job_id}/cancel", "post", "/cancel"),
                                         ("/v1/bakes/{job_id}", "delete", "")):
            record(method, template, anonymous.request(method, f"/v1/bakes/{job_id}{suffix}"))
            record(method, template, c.request(method, f"/v1/bakes/nope{suffix}"))
        record("post", "/v1/bakes/{job_id}/cancel", c.post(f"/v1/bakes/{job_id}/cancel"))  # 409: it succeeded
        record("post", "/v1/bakes/{job_id}/cancel", i.post(f"/v1/bakes/{queued[0]}/cancel"))  # 202, canceled
        record("delete", "/v1/bakes/{job_id}", i.delete(f"/v1/bakes/{queued[1]}"))  # 204

        running = s.post("/v1/bakes", files=files, data={"settings": json.dumps(SMALL)}).json()["id"]
        wait_for(s, running, lambda j: j["status"] == "running" and j["progress"]["stage"] is not None)
        record("delete", "/v1/bakes/{job_id}", s.delete(f"/v1/bakes/{running}"))  # 409: it is running
        stopping = s.post(f"/v1/bakes/{running}/cancel")
        assert stopping.status_code == 202 and stopping.json()["cancel_requested"] is True
        round_trip(Bake, stopping.content)
        wait_for(s, running, lambda j: j["status"] == "canceled")

        # 410: the stored file is gone (as after a retention sweep or a lost disk)
        result_key = farm.store().get(job_id).result_key
        (farm.data / "results" / result_key / "normal.png").unlink()
        record("get", "/v1/bakes/{job_id}/outputs/{filename}", c.get(f"/v1/bakes/{job_id}/outputs/normal.png"))

    # Every schema a response names, on any route, is a model the client exports: the API's own class.
    names = set()
    for path, operations in spec["paths"].items():
        for method, op in operations.items():
            for status, response in op["responses"].items():
                for media in response.get("content", {}).values():
                    ref = (media.get("schema") or {}).get("$ref")
                    if ref:
                        names.add(ref.rsplit("/", 1)[1])
    assert FASTAPI_DEFAULT in names and {"Bake", "BakeList", "Problem"} <= names
    for name in names - {FASTAPI_DEFAULT}:
        exported = getattr(client_module, name)
        assert exported is (getattr(schemas, name, None) or getattr(settings_module, name)), name

    # Every response of the client's operations was seen, and parses with the model the document names.
    missing = []
    for path, operations in spec["paths"].items():
        for method, op in operations.items():
            if (method, path) not in CLIENT_OPERATIONS:
                continue
            for status, declared in op["responses"].items():
                content = declared.get("content", {})
                refs = {(m.get("schema") or {}).get("$ref", "").rsplit("/", 1)[-1] for m in content.values()}
                if (method, path, status) in UNREACHABLE:
                    continue
                if status == "422" and refs == {FASTAPI_DEFAULT}:
                    # Only path parameters (plain strings): nothing there can fail validation.
                    assert all(p["in"] in ("path", "header") and "string" in json.dumps(p["schema"])
                               for p in op.get("parameters", [])), (method, path)
                    assert "requestBody" not in op
                    continue
                response = seen.get((method, path, status))
                if response is None:
                    missing.append(f"{method.upper()} {path} {status}")
                    continue
                media_type = response.headers.get("content-type", "").split(";")[0]
                if not content:  # 204, or a file of any type
                    if status == "204":
                        assert response.content == b""
                    else:
                        assert response.content[:8] == b"\x89PNG\r\n\x1a\n"  # the output asked for
                    continue
                assert media_type in content, (method, path, status, media_type, list(content))
                ref = refs.pop() if refs else ""
                if ref:
                    model = getattr(client_module, ref)
                    parsed = round_trip(model, response.content)
                    if model is schemas.Problem:
                        assert problem_of(response).problem == parsed
                elif media_type == "text/event-stream":
                    items = sse_data(response.content)
                    assert [k for k, _ in items] and all(k in ("status", "progress") for k, _ in items)
                    for _, data in items:
                        round_trip(Event, data.encode())
                else:
                    assert media_type == "application/json"
                    assert isinstance(response.json(), dict)  # /healthz, /readyz: no schema to hold them to
    assert not missing, f"no response seen for: {missing}"
    assert done["status"] == "succeeded"


# ---------------------------------------------------------------------------------------------- uploads
def test_an_obj_travels_with_its_mtl_and_textures_in_a_stable_zip(tmp_path):
    folder = tmp_path / "asset"
    (folder / "tex").mkdir(parents=True)
    (folder / "model.obj").write_text("mtllib my mat.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                                      "f 1/1 2/2 3/3\n")
    (folder / "my mat.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd -bm 0.5 -s 1 1 1 tex/diffuse map.png\n"
                                       "map_Ke ../outside.png\nmap_Pr missing.png\nbump tex/n.png # normal\n")
    (folder / "tex" / "diffuse map.png").write_bytes(b"png-1")
    (folder / "tex" / "n.png").write_bytes(b"png-2")
    (tmp_path / "outside.png").write_bytes(b"not packed: it leaves the folder, and the baker would not read it")

    deps = dependencies(folder / "model.obj")
    assert [p.relative_to(folder).as_posix() for p in deps] == ["my mat.mtl", "tex/diffuse map.png", "tex/n.png"]
    with Upload(folder / "model.obj", "high") as a, Upload(folder / "model.obj", "high") as b:
        assert a.filename == "model.zip"
        assert hashlib.sha256(a.path.read_bytes()).digest() == hashlib.sha256(b.path.read_bytes()).digest()
        with zipfile.ZipFile(a.path) as zf:
            assert zf.namelist() == ["model.obj", "my mat.mtl", "tex/diffuse map.png", "tex/n.png"]
            assert zf.read("tex/n.png") == b"png-2"
        made = a.path
    assert not made.exists()  # the temporary zip is removed

    plain = folder / "plain.obj"
    plain.write_text("v 0 0 0\n")
    with Upload(plain, "low") as u:
        assert u.filename == "plain.obj" and u.path == plain


def test_a_gltf_travels_with_its_buffers_and_images(tmp_path):
    (tmp_path / "scene.gltf").write_text(json.dumps({
        "asset": {"version": "2.0"},
        "buffers": [{"uri": "mesh%20data.bin", "byteLength": 4}, {"uri": "data:application/octet-stream;base64,AA=="}],
        "images": [{"uri": "images/albedo.png"}, {"uri": "../escape.png"}],
    }))
    (tmp_path / "mesh data.bin").write_bytes(b"\0\0\0\0")
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "albedo.png").write_bytes(b"png")
    assert [p.name for p in dependencies(tmp_path / "scene.gltf")] == ["albedo.png", "mesh data.bin"]
    assert dependencies(HIGH.with_suffix(".glb")) == []
