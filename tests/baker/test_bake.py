"""Whole bakes against closed forms and Blender's reference maps."""
import numpy as np
import pytest
from PIL import Image

from baker.io import load_mesh
from baker.pipeline import bake
from baker.settings import BakeSettings


def angles(a, b):
    """Degrees between two (…, 3) vector fields."""
    na = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    nb = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip((na * nb).sum(-1), -1, 1)))


def read_png_vectors(path):
    """A 16-bit normal map decoded as n = 2·rgb − 1 (pypng: Pillow reads 16-bit RGB as 8-bit)."""
    import png

    w, h, rows, info = png.Reader(filename=str(path)).asDirect()
    image = np.vstack([np.asarray(r, np.float64) for r in rows]).reshape(h, w, info["planes"])
    return image[..., :3] / (2 ** info["bitdepth"] - 1) * 2 - 1


def texel_centre_points(mesh, width, height):
    """For every texel whose centre lies inside a low triangle in UV: (rows, cols, 3D point). A plain rasterizer."""
    rows, cols, points = [], [], []
    uv = mesh.corner_uvs
    corners = mesh.positions[mesh.triangles]
    for t in range(len(uv)):
        x = uv[t, :, 0] * width
        y = (1 - uv[t, :, 1]) * height
        xs = np.arange(int(np.floor(x.min())), int(np.ceil(x.max())) + 1)
        ys = np.arange(int(np.floor(y.min())), int(np.ceil(y.max())) + 1)
        gx, gy = np.meshgrid(xs + 0.5, ys + 0.5)
        det = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
        if det == 0:
            continue
        b1 = ((gx - x[0]) * (y[2] - y[0]) - (gy - y[0]) * (x[2] - x[0])) / det
        b2 = ((x[1] - x[0]) * (gy - y[0]) - (y[1] - y[0]) * (gx - x[0])) / det
        inside = (b1 > 1e-6) & (b2 > 1e-6) & (b1 + b2 < 1 - 1e-6)
        inside &= (gx > 0) & (gx < width) & (gy > 0) & (gy < height)
        b1, b2 = b1[inside], b2[inside]
        p = (1 - b1 - b2)[:, None] * corners[t, 0] + b1[:, None] * corners[t, 1] + b2[:, None] * corners[t, 2]
        rows.append(np.floor(gy[inside]).astype(int))
        cols.append(np.floor(gx[inside]).astype(int))
        points.append(p)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(points)


def test_sphere_object_space_matches_the_closed_form(meshes):
    low = load_mesh(meshes / "sphere" / "icosphere3_smart_uv.obj", require_uvs=True)
    high = load_mesh(meshes / "sphere" / "icosphere5_smart_uv.obj")
    size = 512
    result = bake(low, high, BakeSettings(size=size, space="object", front=0.05, back=0.05, padding=0))
    normals = result.images["normal"] * 2 - 1
    rows, cols, points = texel_centre_points(low, size, size)
    error = angles(normals[rows, cols], points)  # the unit sphere's normal at p is p, up to the radial offset
    assert len(error) > 50_000
    assert np.median(error) < 0.1, np.median(error)
    assert np.percentile(error, 95) < 0.25, np.percentile(error, 95)


@pytest.fixture(scope="module")
def spot(meshes):
    return (load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True),
            load_mesh(meshes / "spot" / "spot_high.obj"))


@pytest.fixture(scope="module")
def coverage(reference):
    return np.asarray(Image.open(reference / "spot" / "spot_coverage_1024.png").convert("L")) > 127


@pytest.mark.parametrize("rays", ["outside-in", "nearest"])
def test_spot_object_space_matches_blender(spot, reference, coverage, rays):
    low, high = spot
    result = bake(low, high, BakeSettings(size=1024, space="object", front=0.06, back=0.06, padding=0, rays=rays))
    ref = read_png_vectors(reference / "spot" / "spot_normal_object_1024.png")
    error = angles(result.images["normal"] * 2 - 1, ref)[coverage]
    assert np.median(error) < 0.5, np.median(error)
    assert np.percentile(error, 95) < 2.0, np.percentile(error, 95)


@pytest.mark.parametrize("rays", ["outside-in", "nearest"])
def test_report_counts_every_ray(spot, rays):
    low, high = spot
    report = bake(low, high, BakeSettings(size=128, space="object", front=0.06, back=0.06, rays=rays)).report
    assert report["rays"]["cast"] == report["rays"]["hits"] + report["rays"]["misses"]
    assert report["rays"]["cast"] > 128 * 128 * 0.5
    names = set(s["stage"] for s in report["stages"])
    assert {"FragmentTriangle", "FilterUncastPixels"} <= names
    if rays == "outside-in":  # by footprint (baker.footprint): no voxel grid is built
        assert report["grid"] is None and report["cast"]["method"] == "footprint"
        assert report["cast"]["pairs"] >= high.triangle_count and report["cast"]["low_triangles_walked"] == 0
        assert {"PairTriangles", "RayCastFootprint"} <= names and "VoxelizeMesh" not in names
    else:
        assert report["grid"]["records"] >= high.triangle_count and report["cast"] == {"method": "walk"}
        assert {"VoxelizeMesh", "RayCastVoxelGrid"} <= names


def test_result_is_the_same_on_one_thread_and_on_all(spot):
    import numba

    low, high = spot
    settings = BakeSettings(size=256, space="object", front=0.06, back=0.06, samples=4)
    many = bake(low, high, settings).images["normal"]
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = bake(low, high, settings).images["normal"]
    finally:
        numba.set_num_threads(threads)
    assert np.array_equal(one, many)


def test_spot_tangent_space_matches_blender(spot, reference, coverage):
    low, high = spot
    result = bake(low, high, BakeSettings(size=1024, space="tangent", front=0.06, back=0.06, padding=0))
    ref = read_png_vectors(reference / "spot" / "spot_normal_tangent_1024.png")
    error = angles(result.images["normal"] * 2 - 1, ref)[coverage]
    assert np.median(error) < 0.5, np.median(error)
    assert np.percentile(error, 95) < 2.0, np.percentile(error, 95)


def test_green_down_flips_only_the_green_channel(spot):
    low, high = spot
    up = bake(low, high, BakeSettings(size=128, front=0.06, back=0.06, padding=0, green="up")).images["normal"]
    down = bake(low, high, BakeSettings(size=128, front=0.06, back=0.06, padding=0, preset="unreal")).images["normal"]
    np.testing.assert_array_equal(up[..., [0, 2]], down[..., [0, 2]])
    np.testing.assert_allclose(up[..., 1], 1 - down[..., 1], atol=1e-6)


@pytest.mark.parametrize("padding, fill, bands", [(16, False, 7), (16, False, 20), (0, False, 7), (3, True, 7)])
def test_banded_bake_equals_the_whole_image_bake(spot, monkeypatch, padding, fill, bands):
    """Bands with a halo of `padding` rows give the same maps as one pass over the whole image, and cast each
    fragment once: a band takes its halo rows from the band before. With 20 bands, a band (13 rows) is thinner
    than its halo."""
    import baker.pipeline as pipeline

    low, high = spot
    settings = BakeSettings(size=256, front=0.06, back=0.06, padding=padding, fill=fill, maps="normal,miss")
    whole = bake(low, high, settings)
    monkeypatch.setattr(pipeline, "MAX_BUFFER_BYTES_PER_BAND", 256 * 256 * 5 * 4 // bands)
    banded = bake(low, high, settings)
    assert banded.report["bands"] >= bands
    for name in ("normal", "miss"):
        np.testing.assert_array_equal(banded.images[name], whole.images[name])
    assert banded.report["rays"]["cast"] == whole.report["rays"]["cast"]
    assert banded.report["fragments"] == whole.report["fragments"]


@pytest.mark.parametrize("kept", [False, True])
def test_band_size_follows_whether_the_process_keeps_its_freed_pages(spot, monkeypatch, kept):
    """A one-shot process bakes in bands of at most FRESH_FRAGMENTS_PER_BAND fragments, for a lower peak; one
    that keeps its heap from bake to bake (keep_freed_memory) in the larger MAX_FRAGMENTS_PER_BAND. The band
    count is that of the fragment estimate (the UV area in texels, a fifth more for chart edges) over the limit."""
    import math

    import baker.pipeline as pipeline
    from baker.fragment import uv_area_texels

    low, high = spot
    monkeypatch.setattr(pipeline, "MAX_FRAGMENTS_PER_BAND", 1 << 16)
    monkeypatch.setattr(pipeline, "FRESH_FRAGMENTS_PER_BAND", 1 << 13)
    monkeypatch.setattr(pipeline, "_heap_kept", kept)
    report = bake(low, high, BakeSettings(size=256, front=0.06, back=0.06)).report
    estimate = float(np.nansum(uv_area_texels(low.corner_uvs, 256, 256))) * 1.2 + 1
    limit = 1 << 16 if kept else 1 << 13
    rows = math.ceil(256 / math.ceil(estimate / limit))
    assert report["bands"] == math.ceil(256 / rows)
    assert (report["bands"] == 1) == kept  # Spot at 256² is about 42,000 fragments


def test_bake_files_streams_png_maps_band_by_band_to_the_same_codes(spot, meshes, tmp_path, monkeypatch):
    """bake_files encodes PNG maps band by band (no whole map held): the files decode to the codes of the
    whole-image bake's maps, rounded as the encoder documents, and low_baked.glb's texture too."""
    import io

    import png

    import baker.pipeline as pipeline

    low, high = spot
    settings = BakeSettings(size=256, front=0.06, back=0.06, maps="normal,height,ao", ao_rays=4, green="down")
    whole = bake(low, high, settings).images
    monkeypatch.setattr(pipeline, "MAX_BAND_BYTES", 1 << 20)
    report, outputs = pipeline.bake_files(meshes / "spot" / "spot_low.obj", meshes / "spot" / "spot_high.obj",
                                          tmp_path, settings)
    assert report["bands"] >= 4 and "EncodeBands" in [s["stage"] for s in report["stages"]]
    assert {o.map for o in outputs} == {"normal", "height", "ao", "low_baked", "report"}
    for name, bits in (("normal", 16), ("height", 16), ("ao", 8)):
        w, h, rows, info = png.Reader(filename=str(tmp_path / f"{name}.png")).read()
        codes = np.vstack([np.asarray(r, np.int64) for r in rows]).reshape(h, w, info["planes"])
        expected = np.rint(np.clip(whole[name].astype(np.float64), 0, 1) * (2**bits - 1)).astype(np.int64)
        np.testing.assert_array_equal(codes, expected, err_msg=name)
    glb = (tmp_path / "low_baked.glb").read_bytes()
    start = glb.index(b"\x89PNG\r\n\x1a\n")
    w, h, rows, _ = png.Reader(file=io.BytesIO(glb[start:])).read()
    texture = np.vstack([np.asarray(r, np.int64) for r in rows]).reshape(h, w, 3)
    green_up = whole["normal"].astype(np.float64).copy()
    green_up[..., 1] = 1 - green_up[..., 1]  # glTF reads normal maps green up
    np.testing.assert_array_equal(texture, np.rint(np.clip(green_up, 0, 1) * 255).astype(np.int64))
    assert not list(tmp_path.glob(".*.tmp"))


def _ripple_pair(width, periods, slope, segments):
    """A flat low quad (UV = xy, normal +z) over a ripple z = A·sin(2π·periods·x) whose vertex normals are the
    closed form; returns (low, high, normal(x))."""
    from baker.mesh import Mesh

    amp = slope / (2 * np.pi * periods)

    def normal(x):
        n = np.stack([-amp * 2 * np.pi * periods * np.cos(2 * np.pi * periods * x), 0 * x, 1 + 0 * x], -1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    tri = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    low = Mesh(quad, tri, np.tile(np.float32([0, 0, 1]), (2, 3, 1)), quad[tri][..., :2].copy())
    xs = np.linspace(-0.05, 1.05, segments + 1)
    pos = np.array([[x, y, amp * np.sin(2 * np.pi * periods * x)] for y in (-0.05, 1.05) for x in xs])
    k = np.arange(segments)
    a, b, c, d = k, k + 1, segments + 2 + k, segments + 1 + k
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)
    high = Mesh(pos, faces, normal(pos[:, 0])[faces].astype(np.float32))
    return low, high, normal, 2 * amp


@pytest.mark.parametrize("space,rays", [("object", "outside-in"), ("tangent", "outside-in"), ("tangent", "nearest")])
def test_sixteen_samples_average_the_closed_form_normal_over_each_texel(space, rays):
    """A ripple period every 3 texels: each texel of a 16-sample bake is the mean of the closed-form normal at
    its 4 × 4 sample centres (here, on a flat quad, the same in tangent and object space); one sample is not."""
    width, height = 32, 4
    low, high, normal, reach = _ripple_pair(width, 10.5, 0.6, 1400)
    result = bake(low, high, BakeSettings(size=(width, height), space=space, rays=rays, front=reach, back=reach,
                                          samples=16, padding=0))
    got = result.images["normal"] * 2 - 1
    centres = (np.arange(width)[:, None] + (np.arange(4)[None, :] + 0.5) / 4) / width  # (texel, sample) x
    mean = normal(centres).sum(1)
    want = np.broadcast_to(mean / np.linalg.norm(mean, axis=-1, keepdims=True), got.shape)
    one = np.broadcast_to(normal((np.arange(width) + 0.5) / width), got.shape)
    assert angles(one, want).max() > 3.0  # a single sample is far from the mean: the test tells them apart
    assert angles(got, want).max() < 0.1, angles(got, want).max()


def test_sixteen_samples_average_the_height_over_each_texel():
    """The other maps are summed per texel the same way: the height map of a 16-sample bake is the ripple's
    closed-form height averaged over each texel's 4 × 4 sample centres."""
    width, height = 32, 4
    low, high, _, reach = _ripple_pair(width, 10.5, 0.6, 1400)
    amp = reach / 2
    result = bake(low, high, BakeSettings(size=(width, height), maps="normal,height", front=reach, back=reach,
                                          samples=16, padding=0))
    got = result.images["height"][..., 0]
    centres = (np.arange(width)[:, None] + (np.arange(4)[None, :] + 0.5) / 4) / width
    mean = (amp * np.sin(2 * np.pi * 10.5 * centres)).mean(1)
    want = np.broadcast_to(0.5 + mean / (2 * reach), got.shape)
    one = np.broadcast_to(0.5 + amp * np.sin(2 * np.pi * 10.5 * (np.arange(width) + 0.5) / width) / (2 * reach),
                          got.shape)
    assert np.abs(one - want).max() > 0.02
    np.testing.assert_allclose(got, want, atol=2e-4)
