"""`meshbake bake` end to end: outputs, and one clear line with exit code 2 for every kind of bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest

CMD = [sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake"]


def meshbake(*args, cwd=None):
    return subprocess.run([*CMD, *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd)


def assert_bad_input(result, *words):
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    for w in words:
        assert w.lower() in lines[0].lower(), lines[0]


def test_bake_writes_the_map_and_report(meshes, tmp_path):
    spot = meshes / "spot"
    out = tmp_path / "out"
    r = meshbake(spot / "spot_low.obj", spot / "spot_high.obj", "-o", out, "--size", "64x32", "--front", "0.06",
                 "--back", "0.06", "--format", "exr", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["size"] == [64, 32] and report["rays"]["cast"] > 0
    assert (out / "normal.exr").exists() and json.loads((out / "report.json").read_text())["size"] == [64, 32]
    import OpenEXR

    with OpenEXR.File(str(out / "normal.exr")) as f:
        pixels = next(iter(f.channels().values())).pixels
    assert pixels.shape[:2] == (32, 64)
    assert np.nanmax(pixels) <= 1.0 and np.nanmin(pixels) >= 0.0  # encoded as n/2 + 1/2, in EXR too


def test_missing_file(tmp_path, meshes):
    r = meshbake(tmp_path / "nope.obj", meshes / "spot" / "spot_high.obj", "-o", tmp_path / "o")
    assert_bad_input(r, "nope.obj")


def test_mesh_without_uvs(tmp_path, meshes):
    low = tmp_path / "nouv.obj"
    low.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    r = meshbake(low, meshes / "spot" / "spot_high.obj", "-o", tmp_path / "o")
    assert_bad_input(r, "nouv.obj", "uv")


def test_empty_mesh(tmp_path, meshes):
    low = tmp_path / "empty.obj"
    low.write_text("# nothing here\n")
    r = meshbake(low, meshes / "spot" / "spot_high.obj", "-o", tmp_path / "o")
    assert_bad_input(r, "empty.obj")


def test_malformed_file(tmp_path, meshes):
    low = tmp_path / "bad.glb"
    low.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    r = meshbake(low, meshes / "spot" / "spot_high.obj", "-o", tmp_path / "o")
    assert_bad_input(r, "bad.glb")


def test_nan_coordinates(tmp_path, meshes):
    high = tmp_path / "nan.obj"
    high.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    r = meshbake(meshes / "spot" / "spot_low.obj", high, "-o", tmp_path / "o")
    assert_bad_input(r, "nan.obj")


def test_zero_area_uv_triangles_are_counted_and_skipped(tmp_path):
    low = tmp_path / "low.obj"
    low.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
                   "f 1/1 2/2 3/3\nf 1/1 3/3 4/1\n")  # the second triangle's UVs are collinear
    r = meshbake(low, low, "-o", tmp_path / "o", "--size", "16", "--front", "0.1", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["meshes"]["low"]["zero_uv_area"] == 1
    assert report["coverage"]["texels_covered"] > 0


@pytest.mark.parametrize("option, value, word", [("--size", "0", "size"), ("--samples", "3", "samples"),
                                                   ("--front", "-1", "front"), ("--maps", "normal,bogus", "bogus"),
                                                   ("--padding", "x", "padding")])
def test_bad_settings_name_the_option(tmp_path, meshes, option, value, word):
    spot = meshes / "spot"
    r = meshbake(spot / "spot_low.obj", spot / "spot_high.obj", "-o", tmp_path / "o", option, value)
    assert r.returncode == 2 and "Traceback" not in r.stderr and word in r.stderr, r.stderr


def test_unwritable_output(tmp_path, meshes):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    spot = meshes / "spot"
    r = meshbake(spot / "spot_low.obj", spot / "spot_high.obj", "-o", blocker / "sub", "--size", "8")
    assert_bad_input(r)


def test_memory_limit_refuses_a_bake_that_cannot_fit(tmp_path, meshes):
    spot = meshes / "spot"
    r = meshbake(spot / "spot_low.obj", spot / "spot_high.obj", "-o", tmp_path / "o", "--size", "8192",
                 "--memory-limit", "200M")
    assert_bad_input(r, "memory limit")
    assert not (tmp_path / "o" / "normal.png").exists()


def test_help_lists_every_setting_with_its_description():
    from baker.settings import BakeSettings

    r = subprocess.run([*CMD, "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    for name, info in BakeSettings.model_fields.items():
        assert "--" + name.replace("_", "-") in text
    assert "2% of the low mesh" in text


@pytest.mark.parametrize("one_shot", [False, True])
def test_a_one_shot_bake_takes_the_heap_settings_and_a_callers_process_does_not(meshes, tmp_path, monkeypatch,
                                                                                 one_shot):
    """run(one_shot=True), the command line's own process, applies pipeline.reuse_freed_memory before the bake;
    a caller's process (the daemon, a test, an embedding program) is left as it is."""
    import baker.cli
    import baker.pipeline as pipeline

    calls = []
    monkeypatch.setattr(pipeline, "reuse_freed_memory", lambda: calls.append(1) or True)
    spot = meshes / "spot"
    rc = baker.cli.main([str(spot / "spot_low.obj"), str(spot / "spot_high.obj"), "-o", str(tmp_path), "--size",
                         "32", "--front", "0.06", "--back", "0.06", "--quiet"], one_shot=one_shot)
    assert rc == 0
    assert calls == ([1] if one_shot else [])
