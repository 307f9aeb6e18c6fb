"""The generated corpus (corpus/manifest.json, made by make_corpus.py) through every surface that reads meshes:
the loader (baker.io, with every texture decoded), the CLI (`meshbake bake`: exit 2 with one line, or a bake),
and the API (a 4xx problem+json, or a job that bakes or fails with a 4xx problem). Nothing may end in a 5xx,
another exception, a traceback, a hang, a worker crash, a read of /etc/passwd or a file written outside the case's
folder."""
from __future__ import annotations

import io
import json
import shutil
import tempfile
import zipfile
from contextlib import redirect_stderr
from pathlib import Path

import pytest

from baker.errors import MeshError
from service.errors import ServiceError

from . import make_corpus, tally
from .conftest import HIGH_OBJ, LOW_OBJ, SMALL
from .guards import FileAudit, api_outcome, contains, no_hang

MANIFEST = json.loads((make_corpus.CORPUS / "manifest.json").read_text())
CASES = MANIFEST["cases"]
BIG = make_corpus.big_cases()
ALL = [(c, None) for c in CASES] + [(c, data) for c, data in BIG]
IDS = [c["name"] for c, _ in ALL]
ZIP_LIMITS = None


def case_bytes(case, data):
    return data if data is not None else (make_corpus.CORPUS / case["file"]).read_bytes()


def test_committed_corpus_is_what_make_corpus_makes():
    """The corpus in git and the script agree: same cases, same files (zips compared by their members)."""
    built = make_corpus.build()
    assert built.cases == CASES
    on_disk = {p.name for p in make_corpus.CORPUS.iterdir()} - {"manifest.json"}
    assert on_disk == set(built.files)
    for name, data in built.files.items():
        kept = (make_corpus.CORPUS / name).read_bytes()
        if name.endswith(".zip") and data[:2] == kept[:2] == b"PK" and data != kept:
            try:
                a, b = zipfile.ZipFile(io.BytesIO(data)), zipfile.ZipFile(io.BytesIO(kept))
                assert [(i.filename, a.read(i)) for i in a.infolist()] == [(i.filename, b.read(i)) for i in b.infolist()]
            except zipfile.BadZipFile:
                assert data == kept, name
        else:
            assert data == kept, name
    tally.record("corpus", "checked")


def lay_out(case, data, folder: Path) -> Path:
    """The case's file in folder; a zip is extracted as the service extracts it (its default limits)."""
    from service.uploads.archive import ZipLimits, extract

    raw = folder / case["file"]
    raw.write_bytes(case_bytes(case, data))
    if not raw.name.endswith(".zip"):
        return raw
    member = extract(case["role"], raw, folder / "files", ZipLimits(2 * 2**30, 200.0, 1000))
    return folder / "files" / member


def decode_textures(mesh):
    from baker.io.images import texture_array

    for m in mesh.materials:
        for tex in (m.base_color_texture, m.metallic_roughness_texture, m.emissive_texture):
            texture_array(tex)


@pytest.mark.parametrize("case, data", ALL, ids=IDS)
def test_loader(case, data, tmp_path, monkeypatch):
    want = case["loader"]
    if want["expect"] == "skip":
        pytest.skip(case.get("note", "not for the loader"))
    from baker.io import load_mesh

    folder = tmp_path / "case"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))  # the FBX reader's scratch folder counts as inside
    outcome, text = "loaded", ""
    with FileAudit() as audit, no_hang(60):
        try:
            path = lay_out(case, data, folder)
            mesh = load_mesh(path, require_uvs=case["role"] == "low", role=case["role"])
            decode_textures(mesh)
            assert mesh.triangle_count > 0
        except (MeshError, ServiceError) as exc:
            outcome, text = "refused", exc.detail
    try:
        assert not audit.written_outside(folder), audit.written_outside(folder)
        assert not audit.read_forbidden(), audit.read_forbidden()
        if want["expect"] in ("refuse", "warn"):
            assert outcome == "refused", f"{case['name']} was loaded"
            assert not contains(text, want["needles"]), (want["needles"], text)
    except AssertionError:
        tally.failed("loader:" + case["category"])
        raise
    tally.record("loader:" + case["category"], outcome)


@pytest.mark.parametrize("case, data", ALL, ids=IDS)
def test_cli(case, data, tmp_path):
    """`meshbake bake` in this process (the same main() as the command): exit 2 with one line naming the problem."""
    want = case["loader"]
    if want["expect"] == "skip":
        pytest.skip(case.get("note", "not for the CLI"))
    from api.cli import main

    folder = tmp_path / "case"
    folder.mkdir()
    try:
        path = lay_out(case, data, folder)
    except ServiceError:
        pytest.skip("the archive is refused before any mesh exists (see test_loader)")
    low, high = (path, folder / "high.obj") if case["role"] == "low" else (folder / "low.obj", path)
    (folder / "low.obj").write_bytes(LOW_OBJ)
    (folder / "high.obj").write_bytes(HIGH_OBJ)
    args = ["bake", str(low), str(high), "-o", str(folder / "out"), "--size", "16", "--front", "0.1", "--back", "0.1",
            "--quiet", "--no-daemon"]
    if case.get("settings", {}).get("maps"):
        args += ["--maps", ",".join(case["settings"]["maps"])]
    err = io.StringIO()
    with redirect_stderr(err), no_hang(120):
        try:
            rc = main(args)
        except SystemExit as exc:  # argparse
            rc = exc.code
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    try:
        assert rc in (0, 2), (rc, err.getvalue()[-2000:])
        assert "Traceback" not in err.getvalue(), err.getvalue()[-2000:]
        if rc == 2:
            assert len(lines) == 1 and lines[0].startswith("meshbake: error: "), lines
        if want["expect"] == "refuse":
            assert rc == 2, f"{case['name']} baked"
            assert not contains(lines[0], want["needles"]), (want["needles"], lines[0])
        if want["expect"] == "warn":  # refused, or baked with the bad texture named in the report's warnings
            text = lines[0] if rc == 2 else (folder / "out" / "report.json").read_text()
            assert rc == 2 or "warnings" in text, text[:2000]
            assert not contains(text, want["needles"]), (want["needles"], text[:2000])
    except AssertionError:
        tally.failed("cli:" + case["category"])
        raise
    finally:
        shutil.rmtree(folder / "out", ignore_errors=True)
    tally.record("cli:" + case["category"],
                 "exit-2" if rc == 2 else "baked-texture-refused" if want["expect"] == "warn" else "baked")


def submit_case(client, case, data, seed: int):
    raw = case_bytes(case, data)
    name = case["file"]
    low, high = ((name, raw), ("high.obj", HIGH_OBJ)) if case["role"] == "low" else (("low.obj", LOW_OBJ), (name, raw))
    settings = {**SMALL, **case.get("settings", {}), "seed": seed}
    return client.post("/v1/bakes", files={"low": low, "high": high}, data={"settings": json.dumps(settings)})


@pytest.mark.parametrize("case, data", ALL, ids=IDS)
def test_api(case, data, hclient):
    want = case["api"]
    if want["expect"] == "skip":
        pytest.skip(case.get("note", "not for the API"))
    with no_hang(180):
        r = submit_case(hclient, case, data, seed=1000 + IDS.index(case["name"]))
        try:
            outcome, text, body = api_outcome(hclient, r)
            if want["expect"] == "refuse":
                assert outcome != "baked", f"{case['name']} baked: {body}"
            if want["expect"] == "warn" and outcome == "baked":
                assert "warnings" in text, text[:2000]
                outcome = "baked-texture-refused"
            if want["expect"] in ("refuse", "warn"):
                assert not contains(text, want["needles"]), (want["needles"], text[:2000])
        except AssertionError:
            tally.failed("api:" + case["category"])
            raise
    tally.record("api:" + case["category"], outcome)


def test_after_the_corpus_the_server_is_whole(hostile_server, hclient):
    """No worker was replaced, nothing logged a traceback, no file landed outside the data folder's own places."""
    log = hostile_server.log()
    assert "replacing it" not in log, log[-3000:]
    assert "Traceback" not in log, log[-5000:]
    assert hclient.get("/readyz").json()["workers"]["alive"] == 1
    data = hostile_server.data
    assert {p.name for p in data.iterdir()} <= {"meshbake.db", "meshbake.db-wal", "meshbake.db-shm", "sha256",
                                                 "results", ".tmp", "ingest", "work"}
    base = data.parent
    strays = [p for p in base.rglob("*") if p.name.startswith("evil") or p.name == "passwd"]
    assert strays == [] and not Path("/tmp/evil.png").exists() and not Path("/etc/evil.obj").exists()
    tally.record("containment", "server whole after corpus")
