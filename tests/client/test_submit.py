"""`meshbake submit | status | cancel | fetch` as a build farm runs them: subprocesses against a real server,
judged by their exit codes, their output and what the server holds afterwards."""
import io
import json
import sys

import numpy as np
import png
import pytest

from api.client import Bake, Client
from api.client.cli import ProgressDisplay
from tests.api.server import free_port

from .conftest import FAST, HIGH, LOW, connect, meshbake


def pixels(path) -> np.ndarray:
    width, height, rows, info = png.Reader(filename=str(path)).asDirect()
    return np.vstack([np.asarray(r) for r in rows]).reshape(height, width, info["planes"])


def jobs(server, key) -> list[dict]:
    with server.client(key) as c:
        return c.get("/v1/bakes", params={"limit": 200}).json()["items"]


def test_submit_writes_what_bake_writes(farm, key, tmp_path):
    options = ["--size", "128", "--maps", "normal,basecolor", *FAST]
    local = meshbake("bake", LOW, HIGH, "-o", tmp_path / "local", *options, "--no-daemon", "--quiet")
    assert local.returncode == 0, local.stderr
    remote = meshbake("submit", LOW, HIGH, "-o", tmp_path / "remote", *options, *connect(farm, key))
    assert remote.returncode == 0, remote.stderr

    files = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert files == ["basecolor.png", "low_baked.glb", "normal.png", "report.json"]
    assert sorted(p.name for p in (tmp_path / "remote").iterdir()) == files
    for name in ("normal.png", "basecolor.png"):  # basecolor needs spot_high.mtl and its texture on the server
        here, there = pixels(tmp_path / "local" / name), pixels(tmp_path / "remote" / name)
        assert here.shape == there.shape == (128, 128, 3)
        assert here.dtype == there.dtype
        assert np.array_equal(here, there), name
    assert pixels(tmp_path / "remote" / "normal.png").dtype == np.uint16
    local_report = json.loads((tmp_path / "local" / "report.json").read_text())
    remote_report = json.loads((tmp_path / "remote" / "report.json").read_text())
    assert remote_report["settings"] == local_report["settings"]
    assert remote_report["size"] == [128, 128]

    # What the command told the build log: the job, its progress as plain lines, the files written.
    (job,) = jobs(farm, key)
    assert job["status"] == "succeeded"
    assert f"bake {job['id']}: running" in remote.stderr
    assert f"bake {job['id']}: 100% done" in remote.stderr
    assert remote.stdout.startswith("wrote ") and "normal.png" in remote.stdout
    # The OBJ went up zipped with its MTL and texture, so the server read the same materials.
    high = job["inputs"]["high"]
    assert high["archive"] is True and high["member"] == "spot_high.obj"
    assert high["warnings"] == []


def test_a_bad_file_exits_2_and_prints_the_servers_detail(farm, key, tmp_path):
    bad = tmp_path / "broken.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")  # a face that names a vertex that is not there
    with farm.client(key) as c:
        r = c.post("/v1/bakes", files={"low": ("broken.obj", bad.read_bytes()), "high": ("spot_high.obj",
                                                                                          HIGH.read_bytes())})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]

    run = meshbake("submit", bad, HIGH, "-o", tmp_path / "out", "--size", "128", *FAST, *connect(farm, key))
    assert run.returncode == 2, (run.stdout, run.stderr)
    assert detail in run.stderr
    assert "refused (422" in run.stderr
    assert jobs(farm, key) == []
    assert not (tmp_path / "out").exists()


def test_a_failed_bake_exits_1_with_the_jobs_problem(farm, key, tmp_path):
    # 16384² in EXR (held whole, 3 GiB) passes the server's limits but not the worker's memory limit: the job is
    # accepted, then fails. (PNG maps stream to their files, and 16384² of those fits.)
    run = meshbake("submit", LOW, HIGH, "-o", tmp_path / "out", "--size", "16384", "--format", "exr", *FAST,
                   *connect(farm, key))
    assert run.returncode == 1, (run.stdout, run.stderr)
    (job,) = jobs(farm, key)
    assert job["status"] == "failed"
    assert job["error"]["detail"] in run.stderr
    assert "memory limit" in run.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_an_unreachable_server_exits_1_after_retrying(tmp_path):
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    run = meshbake("submit", LOW, HIGH, "-o", tmp_path / "out", "--size", "128", "--server", url, "--retries", "2")
    assert run.returncode == 1, (run.stdout, run.stderr)
    assert f"cannot reach {url}" in run.stderr
    assert run.stderr.count("retrying in") == 2


def test_local_mistakes_exit_2_before_anything_is_sent(farm, key, tmp_path):
    bake = meshbake("bake", LOW, HIGH, "-o", tmp_path / "b", "--size", "0")
    submit = meshbake("submit", LOW, HIGH, "-o", tmp_path / "s", "--size", "0", *connect(farm, key))
    assert bake.returncode == submit.returncode == 2
    assert bake.stderr.split("error: ", 1)[1] == submit.stderr.split("error: ", 1)[1]  # the same one line
    missing = meshbake("submit", tmp_path / "nope.obj", HIGH, "-o", tmp_path / "s", *connect(farm, key))
    assert missing.returncode == 2 and "nope.obj" in missing.stderr
    no_out = meshbake("submit", LOW, HIGH, *connect(farm, key))
    assert no_out.returncode == 2 and "--output" in no_out.stderr
    bad_url = meshbake("status", "x", "--server", "ftp://example")
    assert bad_url.returncode == 2 and "--server" in bad_url.stderr
    assert jobs(farm, key) == []


def test_no_wait_then_status_fetch_and_cancel(farm, key, tmp_path):
    sent = meshbake("submit", LOW, HIGH, "--no-wait", "--size", "160", *FAST, *connect(farm, key))
    assert sent.returncode == 0, sent.stderr
    job_id = sent.stdout.strip()
    assert [j["id"] for j in jobs(farm, key)] == [job_id]

    fetched = meshbake("fetch", job_id, "-o", tmp_path / "out", *connect(farm, key))  # waits for the end
    assert fetched.returncode == 0, fetched.stderr
    assert pixels(tmp_path / "out" / "normal.png").shape == (160, 160, 3)
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"normal.png", "low_baked.glb", "report.json"}

    as_json = meshbake("status", job_id, "--json", *connect(farm, key))
    assert as_json.returncode == 0
    bake = Bake.model_validate_json(as_json.stdout)
    assert bake.id == job_id and bake.status == "succeeded" and bake.settings.size == (160, 160)
    text = meshbake("status", job_id, *connect(farm, key))
    assert text.returncode == 0
    assert "succeeded" in text.stdout and "normal.png" in text.stdout
    listing = meshbake("status", *connect(farm, key))
    assert listing.returncode == 0 and job_id in listing.stdout and "160x160" in listing.stdout

    late = meshbake("cancel", job_id, *connect(farm, key))
    assert late.returncode == 2  # 409: it has finished
    assert "succeeded already" in late.stderr
    unknown = meshbake("status", "no-such-bake", *connect(farm, key))
    assert unknown.returncode == 2 and "no bake 'no-such-bake'" in unknown.stderr


def test_cancel_a_queued_bake_then_fetch_exits_1(idle, key, tmp_path):
    sent = meshbake("submit", LOW, HIGH, "--no-wait", "--size", "128", *FAST, *connect(idle, key))
    assert sent.returncode == 0, sent.stderr
    job_id = sent.stdout.strip()
    assert "queued" in meshbake("status", job_id, *connect(idle, key)).stdout
    canceled = meshbake("cancel", job_id, *connect(idle, key))
    assert canceled.returncode == 0, canceled.stderr
    assert canceled.stdout.strip() == f"bake {job_id}: canceled"
    fetched = meshbake("fetch", job_id, "-o", tmp_path / "out", *connect(idle, key))
    assert fetched.returncode == 1
    assert "was canceled" in fetched.stderr


def test_server_and_key_from_the_environment(farm, key):
    ok = meshbake("status", env={"MESHBAKE_SERVER": farm.url, "MESHBAKE_API_KEY": key})
    assert ok.returncode == 0, ok.stderr
    wrong = meshbake("status", env={"MESHBAKE_SERVER": farm.url, "MESHBAKE_API_KEY": "not-a-key"})
    assert wrong.returncode == 2
    assert "401" in wrong.stderr and "the bearer key is not valid" in wrong.stderr
    missing = meshbake("status", env={"MESHBAKE_SERVER": farm.url})
    assert missing.returncode == 2 and "missing Authorization header" in missing.stderr


def test_client_commands_load_neither_the_web_stack_nor_numba(farm, key):
    heavy = ("fastapi", "uvicorn", "sqlalchemy", "starlette", "numba", "numpy", "service.jobs")
    code = (f"import sys; from api.cli import main; rc = main(['status', '--server', {farm.url!r}, '--api-key', "
            f"{key!r}]); print('LOADED', [m for m in {heavy!r} if m in sys.modules]); sys.exit(rc)")
    import subprocess

    from tests.conftest import ROOT

    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "LOADED []" in p.stdout


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_a_bar_on_a_terminal_and_lines_in_a_log(farm, key):
    with Client(farm.url, api_key=key) as client:
        bake = client.submit(LOW, HIGH, settings={"size": 128, "front": 0.06, "back": 0.06})
        client.wait(bake.id)
        events = list(client.events(bake.id))
    assert [e.status for e in events if e.type == "status"] == ["queued", "running", "succeeded"]

    tty = _Terminal()
    display = ProgressDisplay("bake x", stream=tty)
    for e in events:
        display(e)
    out = tty.getvalue()
    assert out.count("\n") == 1 and out.endswith("\n")  # one line, redrawn in place
    assert "\r" in out and "[" + "#" * 30 + "] 100%" in out

    log = io.StringIO()
    display = ProgressDisplay("bake x", stream=log)
    for e in events:
        display(e)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines[:2] == ["bake x: queued", "bake x: running"] and lines[-1] == "bake x: succeeded"
    assert "bake x: 100% done" in lines


def test_submit_one_file_with_match_name_bakes_like_its_two_halves(farm, key, tmp_path):
    """`meshbake submit ONE.fbx --match name`: the file's _low and _high parts are the two sides. The reference is
    the local bake of the same two parts as two files."""
    pytest.importorskip("ufbx", reason="ufbx is not installed (pip install 'meshbake[fbx]')")
    from baker.io import load_mesh
    from tests.scenes import fbx_text

    low, high = load_mesh(LOW), load_mesh(HIGH)
    parts = {"hi": (high.positions, high.triangles, None), "lo": (low.positions, low.triangles, low.corner_uvs)}
    (tmp_path / "spot.fbx").write_bytes(fbx_text(parts, [("spot_high", "hi"), ("spot_low", "lo")]))
    (tmp_path / "spot_low.fbx").write_bytes(fbx_text({"lo": parts["lo"]}, [("spot_low", "lo")]))
    (tmp_path / "spot_high.fbx").write_bytes(fbx_text({"hi": parts["hi"]}, [("spot_high", "hi")]))
    options = ["--size", "128", *FAST]

    refused = meshbake("submit", tmp_path / "spot.fbx", "-o", tmp_path / "x", *options, *connect(farm, key))
    assert refused.returncode == 2 and "--match name" in refused.stderr, refused.stderr
    remote = meshbake("submit", tmp_path / "spot.fbx", "-o", tmp_path / "remote", *options, "--match", "name",
                      *connect(farm, key))
    assert remote.returncode == 0, remote.stderr
    local = meshbake("bake", tmp_path / "spot_low.fbx", tmp_path / "spot_high.fbx", "-o", tmp_path / "local",
                     *options, "--no-daemon", "--quiet")
    assert local.returncode == 0, local.stderr
    here = pixels(tmp_path / "local" / "normal.png").astype(np.float64) / 65535 * 2 - 1
    there = pixels(tmp_path / "remote" / "normal.png").astype(np.float64) / 65535 * 2 - 1
    covered = np.abs(here - [0, 0, 1]).sum(axis=2) > 1e-3  # texels the bake wrote (flat elsewhere)
    cos = (here * there).sum(axis=2) / np.linalg.norm(here, axis=2) / np.linalg.norm(there, axis=2)
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))[covered]
    assert covered.sum() > 3000 and np.median(angle) < 0.05 and np.percentile(angle, 99) < 0.5, angle.max()
    assert [j["status"] for j in jobs(farm, key)] == ["succeeded"]  # the refused command uploaded nothing
