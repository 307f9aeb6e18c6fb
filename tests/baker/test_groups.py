"""Bake groups matched by name: two intersecting Spots, a_low/a_high and b_low/b_high, each bake as if alone; without
matching, each picks up the other's surface. Unmatched and misnamed parts."""
import subprocess
import sys

import numpy as np
import pytest

from baker.errors import MeshError
from baker.io import load_mesh
from baker.mesh import Mesh
from baker.pipeline import bake
from baker.settings import BakeSettings
from tests.baker.test_bake import angles

SHIFT = np.array([0.35, 0.1, 0.0])  # Spot is 0.9 wide: the copies intersect
SETTINGS = dict(size=256, space="object", front=0.06, back=0.06, padding=0)


def combine(parts, names, uv_halves=True):
    """One Mesh of several parts (mesh_ids/mesh_names), the k-th moved by k·SHIFT; UVs halved side by side."""
    positions, triangles, normals, uvs, ids = [], [], [], [], []
    offset = 0
    for k, m in enumerate(parts):
        positions.append(m.positions + k * SHIFT)
        triangles.append(m.triangles + offset)
        offset += len(m.positions)
        normals.append(m.corner_normals)
        if m.corner_uvs is not None and uv_halves:
            uvs.append(m.corner_uvs * [0.5, 1.0] + [0.5 * k, 0.0])
        ids.append(np.full(m.triangle_count, k, np.int32))
    return Mesh(np.concatenate(positions), np.concatenate(triangles).astype(np.int32), np.concatenate(normals),
                np.concatenate(uvs) if uvs else None, mesh_ids=np.concatenate(ids), mesh_names=list(names))


@pytest.fixture(scope="module")
def spots(meshes):
    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    return low, high


@pytest.fixture(scope="module")
def alone(spots):
    """Each copy baked by itself, into its own half of the image: what a grouped bake must give."""
    low, high = spots
    images = []
    for k in range(2):
        one_low = combine([low], ["x_low"])
        one_low.positions = one_low.positions + k * SHIFT
        one_low.corner_uvs = one_low.corner_uvs + [0.5 * k, 0.0]
        one_high = combine([high], ["x_high"])
        one_high.positions = one_high.positions + k * SHIFT
        images.append(bake(one_low, one_high, BakeSettings(**SETTINGS)).images["normal"])
    return images


def halves(image):
    w = image.shape[1] // 2
    return image[:, :w], image[:, w:]


def covered(image):
    return (image != 0).any(axis=-1)  # the background is encoded (0, 0, 0)


def test_matched_groups_bake_as_if_alone_and_unmatched_picks_up_the_other(spots, alone):
    low, high = spots
    two_low = combine([low, low], ["a_low", "b_low"])
    two_high = combine([high, high], ["a_high", "b_high"], uv_halves=False)
    grouped = bake(two_low, two_high, BakeSettings(**SETTINGS, match="name"))
    mixed = bake(two_low, two_high, BakeSettings(**SETTINGS)).images["normal"]
    report = grouped.report["groups"]
    assert [g["name"] for g in report["groups"]] == ["a", "b"]
    assert report["groups"][0]["low_parts"] == ["a_low"] and report["groups"][1]["high_parts"] == ["b_high"]
    assert report["groups"][0]["high_triangles"] == high.triangle_count and report["unmatched_high"] == []
    image = grouped.images["normal"]
    for k in range(2):
        ref = halves(alone[k])[k]
        mask = covered(ref)
        assert 5_000 < mask.sum() < 0.8 * mask.size, mask.sum()
        err_grouped = angles(halves(image)[k] * 2 - 1, ref * 2 - 1)[mask]
        err_mixed = angles(halves(mixed)[k] * 2 - 1, ref * 2 - 1)[mask]
        wrong_grouped = int((err_grouped > 5).sum())
        wrong_mixed = int((err_mixed > 5).sum())
        print(f"copy {'ab'[k]}: grouped median {np.median(err_grouped):.4f} deg, {wrong_grouped} texels over 5 deg; "
              f"ungrouped {wrong_mixed} texels over 5 deg of {int(mask.sum())}")
        assert np.median(err_grouped) < 0.01 and np.percentile(err_grouped, 99.9) < 0.5
        assert wrong_grouped == 0
        assert wrong_mixed > 200  # without matching, rays land on the other copy's surface


def test_unmatched_high_parts_bake_everywhere_or_are_refused(spots):
    low, high = spots
    two_low = combine([low, low], ["a_low", "b_low"])
    three_high = combine([high, high, high], ["a_high", "b_high", "stray"], uv_halves=False)
    result = bake(two_low, three_high, BakeSettings(size=32, space="object", front=0.06, back=0.06, match="name"))
    rep = result.report["groups"]
    assert rep["unmatched_high"] == ["stray"]
    assert all(g["high_triangles"] == 2 * high.triangle_count for g in rep["groups"])
    with pytest.raises(MeshError, match="part 'stray' matches no low part"):
        bake(two_low, three_high, BakeSettings(size=32, front=0.06, back=0.06, match="name", unmatched_high="refuse"))


@pytest.mark.parametrize("low_names, high_names, words", [
    (["a_low", "b"], ["a_high", "b_high"], "part 'b' does not end in _low"),
    (["a_low", "c_low"], ["a_high", "b_high"], "part 'c_low' has no high part named 'c_high'"),
])
def test_names_that_cannot_be_matched_are_refused(spots, low_names, high_names, words):
    low, high = spots
    with pytest.raises(MeshError, match=words):
        bake(combine([low, low], low_names), combine([high, high], high_names, uv_halves=False),
             BakeSettings(size=32, front=0.06, back=0.06, match="name"))


def test_suffixes_match_in_any_case(spots):
    low, high = spots
    result = bake(combine([low], ["Body_LOW"]), combine([high], ["Body_High"], uv_halves=False),
                  BakeSettings(size=32, space="object", front=0.06, back=0.06, match="name"))
    assert result.report["groups"]["groups"][0]["name"] == "Body"


def test_cli_exits_2_when_names_do_not_match(meshes, tmp_path):
    spot = meshes / "spot"
    r = subprocess.run([sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake",
                        str(spot / "spot_low.obj"), str(spot / "spot_high.obj"), "-o", str(tmp_path / "o"),
                        "--size", "32", "--match", "name"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "does not end in _low" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("name", ["ao", "thickness"])
def test_occlusion_rays_see_only_their_own_group(spots, name):
    """AO and thickness of a grouped bake equal those of the same meshes with the other copy moved 100 units away
    (same triangles, texels and sample keys, so the same rays; raw EXR values, as the thickness encoding scales by
    the mesh's extent; the ray origin's push scales with it too, hence a few AO texels a ray apart, and thickness
    within 0.002); with the
    copies intersecting and no matching, each copy shades the other."""
    low, high = spots
    settings = dict(SETTINGS, maps=name, ao_rays=16, ao_distance=0.3, format="exr")
    two_low = combine([low, low], ["a_low", "b_low"])
    two_high = combine([high, high], ["a_high", "b_high"], uv_halves=False)
    grouped = bake(two_low, two_high, BakeSettings(**settings, match="name"))
    mixed = bake(two_low, two_high, BakeSettings(**settings)).images[name]
    for k in range(2):
        far_low, far_high = combine([low, low], ["a_low", "b_low"]), combine([high, high], ["a", "b"], False)
        for mesh, part in ((far_low, low), (far_high, high)):
            other = np.arange(part.triangle_count * (1 - k), part.triangle_count * (2 - k))
            moved = np.unique(mesh.triangles[other])
            mesh.positions = mesh.positions.copy()
            mesh.positions[moved] += 100.0
        alone = bake(far_low, far_high, BakeSettings(**settings)).images[name]
        ours, ref, other = (halves(a)[k][..., 0] for a in (grouped.images[name], alone, mixed))
        mask = covered(halves(bake(two_low, two_high, BakeSettings(**SETTINGS, match="name")).images["normal"])[k])
        diff = np.abs(ours - ref)[mask]
        print(f"{name} copy {'ab'[k]}: {int((diff > 1e-5).sum())} of {int(mask.sum())} texels differ from alone, "
              f"p99 {np.percentile(diff, 99):.4f}; "
              f"{int((np.abs(other - ref)[mask] > 0.05).sum())} differ by > 0.05 without matching")
        assert np.percentile(diff, 99) < 0.002  # thickness: the push's share of each depth
        if name == "ao":
            assert (diff > 1e-5).mean() < 0.01 and diff.max() <= 2 / 16 + 1e-6
        assert (np.abs(other - ref)[mask] > 0.05).sum() > 200
