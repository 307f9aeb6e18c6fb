"""Tangent-space bakes decode back to object space with Blender's MikkTSpace basis, and mirrored UVs bake flat."""
import numpy as np
import pytest

from baker.io import load_mesh
from baker.pipeline import bake
from baker.settings import BakeSettings
from tests.baker.test_bake import angles


def texel_centres(mesh, width, height):
    """Triangle and barycentrics (b1, b2) of every texel centre strictly inside a UV triangle."""
    out = []
    for t, uv in enumerate(mesh.corner_uvs):
        x, y = uv[:, 0] * width, (1 - uv[:, 1]) * height
        gx, gy = np.meshgrid(np.arange(int(x.min()), int(np.ceil(x.max())) + 1) + 0.5,
                             np.arange(int(y.min()), int(np.ceil(y.max())) + 1) + 0.5)
        det = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
        if det == 0:
            continue
        b1 = ((gx - x[0]) * (y[2] - y[0]) - (gy - y[0]) * (x[2] - x[0])) / det
        b2 = ((x[1] - x[0]) * (gy - y[0]) - (y[1] - y[0]) * (gx - x[0])) / det
        ok = (b1 > 1e-4) & (b2 > 1e-4) & (b1 + b2 < 1 - 1e-4) & (gx < width) & (gy < height)
        for r, c, u, v in zip(gy[ok].astype(int), gx[ok].astype(int), b1[ok], b2[ok]):
            out.append((r, c, t, u, v))
    a = np.array(out)
    return a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2].astype(int), a[:, 3:5]


def test_tangent_bake_decodes_to_the_object_space_bake(meshes, reference):
    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    common = dict(size=512, front=0.06, back=0.06, padding=0)
    tangent = bake(low, high, BakeSettings(space="tangent", **common)).images["normal"] * 2 - 1
    obj = bake(low, high, BakeSettings(space="object", **common)).images["normal"] * 2 - 1
    ref = np.load(reference / "spot" / "spot_low_mikktspace.npz")
    rows, cols, tri, bary = texel_centres(low, 512, 512)
    w = np.column_stack([1 - bary.sum(1), bary])
    corner = ref["triangle_corners"][tri]  # (n, 3) rows of Blender's per-corner data
    t = np.einsum("nk,nkd->nd", w, ref["corner_tangent"][corner].astype(np.float64))
    n = np.einsum("nk,nkd->nd", w, ref["corner_normal"][corner].astype(np.float64))
    b = ref["corner_sign"][corner][:, :1] * np.cross(n, t)
    x = tangent[rows, cols]
    decoded = x[:, :1] * t + x[:, 1:2] * b + x[:, 2:3] * n
    err = angles(decoded, obj[rows, cols])
    assert len(err) > 100_000
    assert np.percentile(err, 99) < 0.5, np.percentile(err, 99)


@pytest.mark.parametrize("bitangent", ["per-pixel", "per-vertex"])
def test_mirrored_uvs_bake_flat_onto_themselves(meshes, bitangent):
    high = load_mesh(meshes / "spot" / "spot_high.obj", require_uvs=True)
    result = bake(high, high, BakeSettings(size=512, front=0.01, back=0.01, padding=0, bitangent=bitangent))
    normal = result.images["normal"] * 2 - 1
    rows, cols, tri, _ = texel_centres(high, 512, 512)
    err = angles(normal[rows, cols], np.array([0.0, 0.0, 1.0]))
    assert np.median(err) < 0.2, np.median(err)
    assert err.max() < 2.0, err.max()
