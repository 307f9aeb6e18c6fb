"""`meshbake submit --manifest`: many pairs, each with its own settings, N at once, one summary."""
import json
from datetime import datetime
from pathlib import Path

import pytest

from .conftest import HIGH, LOW, connect, meshbake
from .test_submit import jobs, pixels

SIZES = {"s128": 128, "s144": 144, "s160": 160, "s176": 176, "s192": 192}


def toml_manifest(path, entries: dict) -> None:
    lines = ["[defaults]", "front = 0.06", "back = 0.06", ""]
    for name, settings in entries.items():
        inline = ", ".join(f"{k} = {json.dumps(v)}" for k, v in settings.items())
        lines += ["[[bakes]]", f'name = "{name}"', f'low = "{LOW}"', f'high = "{HIGH}"', f"settings = {{ {inline} }}",
                  ""]
    path.write_text("\n".join(lines))


def overlap(bakes: list[dict]) -> int:
    """The most of these bakes that were in the server's hands at one moment (created, not yet finished)."""
    spans = [(datetime.fromisoformat(b["created_at"]), datetime.fromisoformat(b["finished_at"])) for b in bakes]
    return max(sum(1 for c, f in spans if c <= start < f) for start, _ in spans)


def test_six_bakes_three_at_once(farm, key, tmp_path):
    entries = {name: {"size": size} for name, size in SIZES.items()}
    entries["huge"] = {"size": 16384, "format": "exr"}  # accepted, then refused by the worker's memory limit
    manifest = tmp_path / "bakes.toml"
    toml_manifest(manifest, entries)

    run = meshbake("submit", "--manifest", manifest, "--parallel", "3", "-o", tmp_path / "out", *connect(farm, key))
    assert run.returncode == 1, (run.stdout, run.stderr)  # one failed

    header, *rows, tail = run.stdout.strip().splitlines()
    assert header.split() == ["bake", "status", "id", "time", "files", "detail"]
    assert tail == "5 of 6 succeeded, 1 failed"
    table = {r.split()[0]: r.split() for r in rows}
    assert set(table) == set(entries)
    server = {j["id"]: j for j in jobs(farm, key)}
    assert len(server) == 6
    for name, cells in table.items():
        status, job_id, files = cells[1], cells[2], cells[5]
        job = server[job_id]
        assert job["status"] == status
        assert job["settings"]["size"] == [entries[name]["size"]] * 2  # each bake got its own settings
        if name == "huge":
            assert status == "failed" and files == "0"
            assert "memory limit" in " ".join(cells[6:])
            assert not (tmp_path / "out" / name).exists()
        else:
            assert status == "succeeded" and files == "3"
            size = entries[name]["size"]
            assert pixels(tmp_path / "out" / name / "normal.png").shape == (size, size, 3)
            assert {p.name for p in (tmp_path / "out" / name).iterdir()} == {"normal.png", "low_baked.glb",
                                                                             "report.json"}
    # Never more than three at once: a bake was created only when one of the three before it had finished.
    assert overlap(list(server.values())) <= 3


def test_a_json_manifest_rerun_with_the_same_key_bakes_nothing_new(farm, key, tmp_path):
    manifest = tmp_path / "bakes.json"
    manifest.write_text(json.dumps({
        "defaults": {"front": 0.06, "back": 0.06, "size": 128},
        "bakes": [{"low": str(LOW), "high": str(HIGH)},
                  {"name": "object", "low": str(LOW), "high": str(HIGH), "settings": {"space": "object"}}],
    }))
    args = ["submit", "--manifest", manifest, "-o", tmp_path / "out", "--json", "--idempotency-key", "build-42",
            *connect(farm, key)]
    first = meshbake(*args)
    assert first.returncode == 0, first.stderr
    results = json.loads(first.stdout)
    assert [r["name"] for r in results] == ["spot_low", "object"]
    assert all(r["status"] == "succeeded" for r in results)
    assert [sorted(Path(f).name for f in r["files"]) for r in results] == [
        ["low_baked.glb", "normal.png", "report.json"], ["normal.png", "report.json"]]  # object space: no tangents
    assert all(Path(f).parent == tmp_path / "out" / r["name"] for r in results for f in r["files"])
    by_id = {j["id"]: j for j in jobs(farm, key)}
    assert by_id[results[1]["id"]]["settings"]["space"] == "object"
    assert by_id[results[0]["id"]]["settings"]["space"] == "tangent"

    again = meshbake(*args)  # a CI step rerun with the same build id
    assert again.returncode == 0, again.stderr
    assert [r["id"] for r in json.loads(again.stdout)] == [r["id"] for r in results]
    assert len(jobs(farm, key)) == 2


def test_a_bad_manifest_exits_2_before_any_upload(farm, key, tmp_path):
    manifest = tmp_path / "bakes.toml"
    toml_manifest(manifest, {"a": {"size": 128}, "b": {"size": 128}, "c": {"size": "huge"}})
    run = meshbake("submit", "--manifest", manifest, "-o", tmp_path / "out", *connect(farm, key))
    assert run.returncode == 2
    assert "bakes[2] (c): size:" in run.stderr

    toml_manifest(manifest, {"a": {"size": 128}})
    manifest.write_text(manifest.read_text().replace(f'high = "{HIGH}"', 'high = "missing.obj"'))
    run = meshbake("submit", "--manifest", manifest, "-o", tmp_path / "out", *connect(farm, key))
    assert run.returncode == 2
    assert "bakes[0]: high: no such file" in run.stderr and "missing.obj" in run.stderr
    assert jobs(farm, key) == []


def test_a_refused_bake_in_a_manifest_is_reported_and_exits_2(farm, key, tmp_path):
    manifest = tmp_path / "bakes.toml"
    notes = tmp_path / "notes.txt"
    notes.write_text("not a mesh")
    manifest.write_text(f'[[bakes]]\nname = "good"\nlow = "{LOW}"\nhigh = "{HIGH}"\n'
                        f'settings = {{ size = 128, front = 0.06, back = 0.06 }}\n'
                        f'[[bakes]]\nname = "notes"\nlow = "notes.txt"\nhigh = "{HIGH}"\n')
    run = meshbake("submit", "--manifest", manifest, "-o", tmp_path / "out", "--json", *connect(farm, key))
    assert run.returncode == 2, (run.stdout, run.stderr)  # nothing failed; one was refused
    good, notes_result = json.loads(run.stdout)
    assert good["status"] == "succeeded"
    assert notes_result["status"] == "refused" and "is not a file meshbake reads" in notes_result["detail"]
    assert len(jobs(farm, key)) == 1


def test_a_manifest_entry_without_high_needs_match_name(tmp_path):
    from api.client.manifest import ManifestError, load

    (tmp_path / "one.fbx").write_bytes(b"; FBX 7.4.0 project file\n")
    manifest = tmp_path / "bakes.toml"
    manifest.write_text('[[bakes]]\nlow = "one.fbx"\n')
    with pytest.raises(ManifestError, match='high is required.*match = "name"'):
        load(manifest)
    manifest.write_text('[[bakes]]\nlow = "one.fbx"\nsettings = { match = "name" }\n')
    (entry,) = load(manifest)
    assert entry.low == tmp_path / "one.fbx" and entry.high is None and entry.settings.match == "name"
