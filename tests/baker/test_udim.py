"""UDIM tiles: Spot's charts moved into tiles 1001, 1002 and 1011 bake to three images, each the single-tile bake of
its own charts; one voxel grid for all tiles; files, settings and bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest

import baker.voxelize
from baker.errors import SettingsError
from baker.io import load_mesh
from baker.mesh import Mesh
from baker.pipeline import bake, bake_files
from baker.settings import BakeSettings
from baker.udim import bake_tiles, triangle_tiles

OFFSETS = {1001: (0, 0), 1002: (1, 0), 1011: (0, 1)}
SETTINGS = dict(size=128, space="object", front=0.06, back=0.06, padding=4)


def uv_charts(mesh):
    """Chart label per triangle: triangles that share a UV corner (the same position and the same UV) are one chart."""
    keys = np.concatenate([mesh.triangles.reshape(-1, 1).astype(np.float64), mesh.corner_uvs.reshape(-1, 2)], axis=1)
    _, vertex = np.unique(keys, axis=0, return_inverse=True)
    vertex = vertex.reshape(-1, 3)
    label = np.arange(len(vertex))
    while True:
        best = np.full(vertex.max() + 1, len(vertex))
        np.minimum.at(best, vertex.ravel(), np.repeat(label, 3))
        new = best[vertex].min(axis=1)
        if np.array_equal(new, label):
            return label
        label = new


@pytest.fixture(scope="module")
def spot(meshes):
    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    charts = uv_charts(low)
    ids, sizes = np.unique(charts, return_counts=True)
    assert len(ids) >= 3, len(ids)
    tile_of_chart = {c: list(OFFSETS)[i % 3] for i, c in enumerate(ids[np.argsort(-sizes)])}  # largest first
    tile = np.array([tile_of_chart[c] for c in charts])
    moved = low.corner_uvs.copy()
    for t, (du, dv) in OFFSETS.items():
        moved[tile == t] += (du, dv)
    udim = Mesh(low.positions, low.triangles, low.corner_normals, moved, source="spot_udim")
    return low, high, udim, tile


def single_tile_reference(low, high, tile, t, settings):
    """The ordinary bake of only the charts of tile t, at their original UVs."""
    keep = tile == t
    part = Mesh(low.positions, low.triangles[keep], low.corner_normals[keep], low.corner_uvs[keep])
    return bake(part, high, settings).images["normal"]


def test_three_tiles_each_equal_the_single_tile_bake_of_its_charts(spot, monkeypatch):
    low, high, udim, tile = spot
    assert set(triangle_tiles(udim.corner_uvs)) == set(OFFSETS)
    assert np.array_equal(triangle_tiles(udim.corner_uvs), tile)
    calls = []
    real = baker.voxelize.voxelize
    monkeypatch.setattr(baker.voxelize, "voxelize", lambda *a, **k: calls.append(1) or real(*a, **k))
    results, report = bake_tiles(udim, high, BakeSettings(**SETTINGS, tiles="auto"))
    assert len(calls) == 1  # one grid over the high mesh for all three tiles
    assert sorted(results) == [1001, 1002, 1011] and report["tiles"] == [1001, 1002, 1011]
    plain = BakeSettings(**SETTINGS)
    for t in OFFSETS:
        image = results[t].images["normal"]
        ref = single_tile_reference(low, high, tile, t, plain)
        covered = (ref != 0).any(axis=-1)  # the background is encoded (0, 0, 0)
        assert 500 < covered.sum() < 0.7 * covered.size, (t, covered.sum())
        diff = np.abs(image - ref).max()
        print(f"tile {t}: {int(covered.sum())} covered texels, largest difference {diff:.2e}")
        assert diff < 1e-6, (t, diff)
        assert report["tile_reports"][str(t)]["triangles"] == int((tile == t).sum())
    # the three tiles are different images: each holds only its own charts
    a, b = results[1001].images["normal"], results[1002].images["normal"]
    assert np.abs(a - b).max() > 0.5
    assert report["rays"]["cast"] == sum(r["rays"]["cast"] for r in report["tile_reports"].values())


def test_a_single_tile_bake_of_the_moved_mesh_only_sees_tile_1001(spot):
    low, high, udim, tile = spot
    plain = BakeSettings(**SETTINGS)
    one = bake(udim, high, plain).images["normal"]
    assert np.abs(one - single_tile_reference(low, high, tile, 1001, plain)).max() < 1e-6


def test_bake_files_writes_one_image_per_listed_tile(spot, tmp_path):
    _, high, udim, _ = spot
    udim_path = tmp_path / "udim.obj"
    write_obj(udim, udim_path)
    report, outputs = bake_files(udim_path, write_obj_high(high, tmp_path / "high.obj"), tmp_path / "out",
                                 BakeSettings(**SETTINGS, tiles=[1011, 1002]))
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["normal.1002.png", "normal.1011.png", "report.json"], names
    saved = json.loads((tmp_path / "out" / "report.json").read_text())
    assert saved["tiles"] == [1002, 1011] and saved["settings"]["tiles"] == [1002, 1011]
    assert saved["triangles_outside_tiles"] == int((triangle_tiles(udim.corner_uvs) == 1001).sum())


def write_obj(mesh, path):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in mesh.positions]
    lines += [f"vt {float(u)!r} {float(v)!r}" for u, v in mesh.corner_uvs.reshape(-1, 2)]
    lines += [f"f {a + 1}/{3 * t + 1} {b + 1}/{3 * t + 2} {c + 1}/{3 * t + 3}" for t, (a, b, c) in
              enumerate(mesh.triangles)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_obj_high(mesh, path):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in mesh.positions]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.triangles]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("value, want", [
    ("auto", "auto"), ("1001,1011", (1001, 1011)), ([1002, 1001, 1002], (1001, 1002)), (1001, (1001,)), (None, None),
])
def test_tiles_setting_parses(value, want):
    assert BakeSettings(tiles=value).tiles == want


@pytest.mark.parametrize("value", ["1000", [1101], "1001,x", [], True, "every"])
def test_tiles_setting_refuses_bad_values(value):
    with pytest.raises(ValueError, match="tile"):
        BakeSettings(tiles=value)


def test_a_listed_tile_without_triangles_is_refused(spot):
    _, high, udim, _ = spot
    with pytest.raises(SettingsError, match="tile 1003 has no triangles.*1001, 1002, 1011"):
        bake_tiles(udim, high, BakeSettings(**SETTINGS, tiles=[1001, 1003]))


def test_cli_tiles(spot, tmp_path):
    _, high, udim, _ = spot
    low_path = write_obj(udim, tmp_path / "udim.obj")
    high_path = write_obj_high(high, tmp_path / "high.obj")
    cmd = [sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake", str(low_path),
           str(high_path), "-o", str(tmp_path / "o"), "--size", "32", "--front", "0.06", "--back", "0.06"]
    ok = subprocess.run([*cmd, "--tiles", "auto", "--quiet"], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert sorted(p.name for p in (tmp_path / "o").glob("normal.*.png")) == [
        "normal.1001.png", "normal.1002.png", "normal.1011.png"]
    bad = subprocess.run([*cmd, "--tiles", "1005"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "tile 1005 has no triangles" in bad.stderr, bad.stderr
