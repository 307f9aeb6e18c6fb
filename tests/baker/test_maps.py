"""The auxiliary maps against closed forms, brute force and independent data."""
import json
import math

import numba
import numpy as np
import pytest
from PIL import Image

from baker.encode import srgb_encode
from baker.io import load_mesh
from baker.mesh import Material, Mesh, smooth_normals
from baker.pipeline import bake
from baker.settings import BakeSettings
from tests.baker.test_bake import angles, texel_centre_points
from tests.reference.occlusion_reference import polygon_form_factor, ray_hits


# --------------------------------------------------------------------------------------------------------------
# Meshes built here
# --------------------------------------------------------------------------------------------------------------


def quads(quad_list, uv_rect=None, normals=None, **extra):
    """A mesh of planar quads, each (4, 3) corners in order; flat normals from each quad's winding unless given.
    uv_rect: for the first quad only (a low mesh), UVs spanning [0, 1]² in corner order (0,0), (1,0), (1,1), (0,1)."""
    positions = np.concatenate([np.asarray(q, np.float64) for q in quad_list])
    triangles = np.array([[4 * i, 4 * i + 1, 4 * i + 2] for i in range(len(quad_list))]
                         + [[4 * i, 4 * i + 2, 4 * i + 3] for i in range(len(quad_list))], np.int32)
    order = np.argsort(np.r_[np.arange(len(quad_list)), np.arange(len(quad_list))], kind="stable")
    triangles = triangles[order]
    p = positions[triangles]
    face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    corner_normals = np.repeat(face[:, None, :], 3, axis=1).astype(np.float32) if normals is None else normals
    uvs = None
    if uv_rect:
        square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
        uvs = square[triangles % 4]
    return Mesh(positions, triangles, corner_normals, uvs, **extra)


def scaled(mesh, factor):
    return Mesh(mesh.positions * factor, mesh.triangles, mesh.corner_normals, mesh.corner_uvs, source=mesh.source)


def flipped(mesh):
    """The same surface facing inward: reversed winding and negated normals."""
    tri = mesh.triangles[:, ::-1].copy()
    normals = -mesh.corner_normals[:, ::-1]
    uvs = mesh.corner_uvs[:, ::-1] if mesh.corner_uvs is not None else None
    return Mesh(mesh.positions, tri, np.ascontiguousarray(normals), uvs)


def texel_xy(size):
    """Texel centres of a size² map as (u, v) with v up."""
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, 1.0 - c)
    return u, v


@pytest.fixture(scope="module")
def sphere5(meshes):
    return load_mesh(meshes / "sphere" / "icosphere5_smart_uv.obj", require_uvs=True)


@pytest.fixture(scope="module")
def sphere3(meshes):
    return load_mesh(meshes / "sphere" / "icosphere3_smart_uv.obj", require_uvs=True)


@pytest.fixture(scope="module")
def spot(meshes):
    return (load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True),
            load_mesh(meshes / "spot" / "spot_high.obj", require_uvs=True))


def covered_of(result):
    """Texels that a ray hit: an object-space normal map's background is (0, 0, 0), a unit normal never is."""
    return np.any(result.images["normal"] != 0, axis=-1)


# --------------------------------------------------------------------------------------------------------------
# Transfer
# --------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["spot_high.obj", "spot_high.glb"])
def test_basecolor_of_spot_onto_itself_reproduces_its_texture(meshes, name):
    spot_high = load_mesh(meshes / "spot" / name, require_uvs=True)  # MTL map_Kd, or glTF baseColorTexture
    texture = np.asarray(Image.open(meshes / "spot" / "spot_texture.png").convert("RGB"), np.float64)
    h, w = texture.shape[:2]
    result = bake(spot_high, spot_high, BakeSettings(size=(w, h), maps=("normal", "basecolor"), space="object",
                                                     padding=0))
    covered = covered_of(result)
    assert covered.mean() > 0.4
    ours = np.round(srgb_encode(result.images["basecolor"]) * 255)
    mse = ((ours[covered] - texture[covered]) ** 2).mean()
    psnr = 10 * math.log10(255 ** 2 / mse)
    assert psnr > 35, psnr


def test_bilinear_sampling_wraps_and_puts_v_up():
    from baker.transfer import sample_materials

    texture = np.zeros((2, 2, 4), np.float32)
    texture[0, 0] = (1, 0, 0, 1)  # top left
    texture[0, 1] = (0, 1, 0, 1)  # top right
    texture[1, 0] = (0, 0, 1, 1)  # bottom left
    texture[1, 1] = (1, 1, 1, 0)  # bottom right
    points = [(0.25, 0.75), (0.75, 0.75), (0.25, 0.25), (0.0, 0.75), (0.5, 0.5), (1.25, -0.75), (0.25, 1.0)]
    uvs = np.array([[p, p, p] for p in points], np.float64)  # each triangle's UV is one point, whatever the hit
    out = sample_materials([texture], np.ones((1, 4)), np.zeros(len(points), np.int32), uvs, None,
                           np.arange(len(points), dtype=np.int32), np.full((len(points), 2), 0.3, np.float32))
    np.testing.assert_allclose(out[0], texture[0, 0], atol=1e-6)
    np.testing.assert_allclose(out[1], texture[0, 1], atol=1e-6)
    np.testing.assert_allclose(out[2], texture[1, 0], atol=1e-6)
    np.testing.assert_allclose(out[3], (texture[0, 0] + texture[0, 1]) / 2, atol=1e-6)  # u = 0: across the wrap
    np.testing.assert_allclose(out[4], texture.reshape(4, 4).mean(0), atol=1e-6)
    np.testing.assert_allclose(out[5], texture[1, 0], atol=1e-6)  # (1.25, -0.75) wraps to (0.25, 0.25)
    np.testing.assert_allclose(out[6], (texture[0, 0] + texture[1, 0]) / 2, atol=1e-6)  # v = 1: top edge wraps


def test_textures_decode_srgb_to_linear_before_filtering():
    from baker.transfer import linear_texture

    texture = np.array([[[0, 128, 255, 128]]], np.uint8)
    colour = linear_texture(texture, srgb=True)[0, 0]
    data = linear_texture(texture, srgb=False)[0, 0]
    # IEC 61966-2-1: 128/255 = 0.50196 -> ((0.50196 + 0.055) / 1.055) ** 2.4 = 0.21586
    np.testing.assert_allclose(colour, [0.0, 0.2158605, 1.0, 128 / 255], atol=1e-6)
    np.testing.assert_allclose(data, [0.0, 128 / 255, 1.0, 128 / 255], atol=1e-6)


def plane(material=None, colors=None):
    quad = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]
    extra = {}
    if material is not None:
        extra["materials"] = [material]
    if colors is not None:
        extra["corner_colors"] = colors
    return quads([quad], uv_rect=True, **extra)


def test_flat_material_factors_are_transferred():
    material = Material(name="m", base_color=(0.2, 0.4, 0.6, 0.5), opacity=0.5, metallic=0.7, roughness=0.3,
                        emissive=(0.1, 0.2, 0.3))
    high = plane(material)
    low = plane()
    images = bake(low, high, BakeSettings(size=16, maps=("basecolor", "opacity", "roughness", "metallic",
                                                          "emissive"), front=0.1, back=0.1)).images
    np.testing.assert_allclose(images["basecolor"], np.broadcast_to([0.2, 0.4, 0.6], (16, 16, 3)), atol=1e-6)
    np.testing.assert_allclose(images["opacity"], 0.5, atol=1e-6)
    np.testing.assert_allclose(images["roughness"], 0.3, atol=1e-6)
    np.testing.assert_allclose(images["metallic"], 0.7, atol=1e-6)
    np.testing.assert_allclose(images["emissive"], np.broadcast_to([0.1, 0.2, 0.3], (16, 16, 3)), atol=1e-6)


def test_vertex_colours_multiply_the_base_colour():
    colors = np.zeros((2, 3, 4), np.float32)
    colors[..., :] = (0.5, 0.25, 1.0, 0.8)
    high = plane(Material(name="m", base_color=(0.8, 0.8, 0.8, 1.0)), colors)
    images = bake(plane(), high, BakeSettings(size=16, maps=("basecolor", "opacity"), front=0.1, back=0.1)).images
    np.testing.assert_allclose(images["basecolor"], np.broadcast_to([0.4, 0.2, 0.8], (16, 16, 3)), atol=1e-6)
    np.testing.assert_allclose(images["opacity"], 0.8, atol=1e-6)


def test_metallic_roughness_texture_channels():
    texture = np.zeros((1, 1, 4), np.uint8)
    texture[0, 0] = (10, 200, 50, 255)  # glTF: G roughness, B metallic, linear
    material = Material(name="m", metallic=0.5, roughness=1.0, metallic_roughness_texture=texture)
    images = bake(plane(), plane(material), BakeSettings(size=8, maps=("roughness", "metallic"), front=0.1,
                                                          back=0.1)).images
    np.testing.assert_allclose(images["roughness"], 200 / 255, atol=1e-6)
    np.testing.assert_allclose(images["metallic"], 0.5 * 50 / 255, atol=1e-6)


def two_part_plane(by_mesh):
    left = [[-1, -1, 0], [0, -1, 0], [0, 1, 0], [-1, 1, 0]]
    right = [[0, -1, 0], [1, -1, 0], [1, 1, 0], [0, 1, 0]]
    ids = np.array([0, 0, 1, 1], np.int32)
    if by_mesh:
        return quads([left, right], mesh_ids=ids, mesh_names=["left", "right"])
    return quads([left, right], material_ids=ids, materials=[Material(name="a"), Material(name="b")])


@pytest.mark.parametrize("by_mesh", [True, False])
def test_id_map_gives_each_part_its_palette_colour(by_mesh):
    from baker.transfer import palette

    result = bake(plane(), two_part_plane(by_mesh), BakeSettings(size=32, maps=("id",), front=0.1, back=0.1))
    shown = srgb_encode(result.images["id"])
    colours = palette(2)
    np.testing.assert_allclose(shown[:, :15], np.broadcast_to(colours[0], (32, 15, 3)), atol=1e-4)
    np.testing.assert_allclose(shown[:, 17:], np.broadcast_to(colours[1], (32, 15, 3)), atol=1e-4)
    entry = result.report["maps"]["id"]
    assert entry["by"] == ("mesh" if by_mesh else "material")
    assert len(entry["colors"]) == 2


def test_id_palette_is_well_separated():
    from baker.transfer import palette

    colours = palette(12)
    distance = np.linalg.norm(colours[:, None] - colours[None], axis=-1)
    distance[np.arange(12), np.arange(12)] = np.inf
    assert distance[:6, :6].min() > 0.25  # the first few ids, the common case, are far apart
    assert distance.min() > 0.05


# --------------------------------------------------------------------------------------------------------------
# Height, position, objectnormal, curvature
# --------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["png16", "exr"])
def test_height_of_a_larger_sphere_is_its_offset(sphere5, fmt):
    high = scaled(sphere5, 1.05)
    result = bake(sphere5, high, BakeSettings(size=96, maps=("normal", "height"), space="object", front=0.1,
                                              back=0.1, padding=0, format=fmt))
    covered = covered_of(result)
    value = result.images["height"][..., 0][covered]
    lo, hi = result.report["maps"]["height"]["range"]
    assert (lo, hi) == (-0.1, 0.1)
    d = value if fmt == "exr" else lo + value * (hi - lo)
    assert len(d) > 3000
    np.testing.assert_allclose(d, 0.05, atol=1e-3)


def test_height_range_setting_and_inward_offsets(sphere5):
    high = scaled(sphere5, 0.97)
    result = bake(sphere5, high, BakeSettings(size=64, maps=("normal", "height"), space="object", front=0.05,
                                              back=0.05, padding=0, height_range=0.06))
    value = result.images["height"][..., 0][covered_of(result)]
    np.testing.assert_allclose(value, 0.5 - 0.03 / 0.12, atol=2e-3)  # d = -0.03 over [-0.06, 0.06]


def test_position_and_objectnormal_of_the_unit_sphere(sphere5, sphere3):
    size = 128
    result = bake(sphere3, sphere5, BakeSettings(size=size, maps=("normal", "position", "objectnormal"),
                                                 space="tangent", padding=0, front=0.05, back=0.05))
    rows, cols, _ = texel_centre_points(sphere3, size, size)
    entry = result.report["maps"]["position"]
    lo, hi = np.array(entry["bounds_min"]), np.array(entry["bounds_max"])
    np.testing.assert_allclose(lo, -1, atol=1e-6)
    np.testing.assert_allclose(hi, 1, atol=1e-6)
    p = lo + result.images["position"][rows, cols] * (hi - lo)
    n = result.images["objectnormal"][rows, cols] * 2 - 1
    radius = np.linalg.norm(p, axis=1)
    assert np.percentile(np.abs(radius - 1), 99) < 2e-3  # on the icosphere's facets
    assert np.percentile(angles(n, p), 95) < 1.0  # the unit sphere's normal at p is p


def test_objectnormal_in_a_tangent_bake_is_the_object_space_normal_map(spot):
    low, high = spot
    common = dict(size=64, padding=0, front=0.06, back=0.06)
    tangent = bake(low, high, BakeSettings(maps=("normal", "objectnormal"), space="tangent", **common)).images
    obj = bake(low, high, BakeSettings(maps=("normal",), space="object", **common)).images
    covered = np.any(obj["normal"] != 0, axis=-1)
    np.testing.assert_allclose(tangent["objectnormal"][covered], obj["normal"][covered], atol=1e-5)
    assert not np.allclose(tangent["normal"][covered], obj["normal"][covered], atol=0.05)


@pytest.mark.parametrize("inward", [False, True])
def test_curvature_of_a_sphere_is_its_inverse_radius(sphere5, inward):
    radius = 2.0
    high = scaled(sphere5, radius)
    if inward:
        high = flipped(high)
    low = scaled(sphere5, radius)
    if inward:
        low = flipped(low)
    result = bake(low, high, BakeSettings(size=64, maps=("normal", "curvature"), space="object", padding=0,
                                          front=0.05, back=0.05, format="exr"))
    h = result.images["curvature"][..., 0][covered_of(result)]
    expected = -1 / radius if inward else 1 / radius
    assert abs(np.median(h) - expected) < 0.01 / radius, np.median(h)
    assert np.percentile(np.abs(h - expected), 99) < 0.05 / radius


def test_curvature_png_maps_convex_above_half_with_its_scale(sphere5):
    bumps = sphere5.positions * (1 + 0.08 * np.sin(6 * sphere5.positions[:, :1]))  # troughs curve 0.08·36 > 1
    high = Mesh(bumps, sphere5.triangles, smooth_normals(bumps, sphere5.triangles), sphere5.corner_uvs)
    result = bake(sphere5, high, BakeSettings(size=64, maps=("normal", "curvature"), space="object", padding=0,
                                              front=0.12, back=0.12))
    from baker.surface import vertex_mean_curvature

    scale = result.report["maps"]["curvature"]["scale"]
    h = vertex_mean_curvature(bumps, sphere5.triangles)
    assert scale == pytest.approx(np.percentile(np.abs(h), 95))
    value = result.images["curvature"][..., 0][covered_of(result)]
    assert 0 <= value.min() < 0.5 < value.max() <= 1


# --------------------------------------------------------------------------------------------------------------
# AO and bent normals
# --------------------------------------------------------------------------------------------------------------


def test_ao_of_a_lone_convex_shape_is_one(sphere5, sphere3):
    for low in (sphere5, sphere3):
        result = bake(low, sphere5, BakeSettings(size=96, maps=("normal", "ao"), space="object", padding=0,
                                                 front=0.05, back=0.05))
        ao = result.images["ao"][..., 0][covered_of(result)]
        assert len(ao) > 3000
        assert ao.min() == 1.0


WALL = 500.0


@pytest.fixture(scope="module")
def floor_and_wall():
    """A floor (x >= 0) with a tall wall along x = 0 facing it; the low mesh is a patch of floor near the wall,
    x in [0.02, 0.62], y in [-0.3, 0.3], its UVs spanning [0, 1]²."""
    floor = [[0, -WALL, 0], [WALL, -WALL, 0], [WALL, WALL, 0], [0, WALL, 0]]
    wall = [[0, -WALL, 0], [0, WALL, 0], [0, WALL, WALL], [0, -WALL, WALL]]  # winding: normal +x
    high = quads([floor, wall])
    assert np.allclose(high.corner_normals[2:, 0], [1, 0, 0])
    low = quads([[[0.02, -0.3, 0], [0.62, -0.3, 0], [0.62, 0.3, 0], [0.02, 0.3, 0]]], uv_rect=True)
    return low, high


def test_ao_beside_a_tall_wall_is_one_half(floor_and_wall):
    low, high = floor_and_wall
    size = 64
    result = bake(low, high, BakeSettings(size=size, maps=("ao", "bentnormal"), space="object", padding=0,
                                          front=0.05, back=0.05))
    ao = result.images["ao"][..., 0]
    u, v = texel_xy(size)
    x, y = 0.02 + 0.6 * u, -0.3 + 0.6 * v
    wall = np.array([[0, -WALL, 0], [0, WALL, 0], [0, WALL, WALL], [0, -WALL, WALL]])
    exact = np.array([[1 - polygon_form_factor((x[j, i], y[j, i], 0), (0, 0, 1), wall) for i in range(size)]
                      for j in range(size)])
    # Cosine weighting: the wall covers exactly the half of the hemisphere facing it, whose cosine-weighted
    # measure is 1/2 by symmetry; the finite wall lets through only a sliver near the zenith.
    assert abs(exact - 0.5).max() < 0.002
    assert abs(ao - 0.5).max() < 0.03
    assert abs(ao.mean() - exact.mean()) < 0.005
    assert abs(ao - exact).max() < 0.03
    # Bent normal: the mean cosine-weighted direction over the open half, (4/(3π), 0, 2/3), normalised.
    bent = result.images["bentnormal"] * 2 - 1
    expected = np.array([4 / (3 * math.pi), 0, 2 / 3])
    error = angles(bent.reshape(-1, 3), np.broadcast_to(expected, (size * size, 3)))
    assert np.median(error) < 1.5 and np.percentile(error, 99) < 5, (np.median(error), np.percentile(error, 99))


def test_ao_distance_limits_what_occludes(floor_and_wall):
    low, high = floor_and_wall
    common = dict(size=32, maps=("ao",), padding=0, front=0.05, back=0.05)
    near = bake(low, high, BakeSettings(ao_distance=0.015, **common))  # the wall is at least 0.02 away
    assert (near.images["ao"] == 1.0).all()
    assert near.report["maps"]["ao"]["distance"] == 0.015
    far = bake(low, high, BakeSettings(ao_distance=2.0, **common)).images["ao"][..., 0]
    assert far.max() < 0.75  # within 2 of every point the wall fills much of the side facing it
    assert far[:, 0].mean() < far[:, -1].mean()  # nearer the wall, darker


def sample_points(mesh, count, seed):
    """Points on random triangles of a mesh: (triangle, point, shading normal, face normal); independent data."""
    rng = np.random.default_rng(seed)
    tri = rng.integers(0, mesh.triangle_count, count)
    b = rng.dirichlet([1, 1, 1], count)
    corners = mesh.positions[mesh.triangles[tri]]
    p = (b[:, :, None] * corners).sum(1)
    s = (b[:, :, None] * mesh.corner_normals[tri].astype(np.float64)).sum(1)
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    g = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return tri, p, s, g


def test_ao_kernel_matches_brute_force_rays(spot):
    from baker.occlusion import ambient_occlusion, build_bvh, fan_directions

    _, high = spot
    corners = high.positions[high.triangles]
    tri, p, s, g = sample_points(high, 120, seed=7)
    keys = np.arange(len(p), dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    rays, distance, offset = 32, 0.5, 1e-5
    ao, bent = ambient_occlusion(build_bvh(corners), p, s, g, tri, keys, rays, distance, offset)
    s_used = np.where(((s * g).sum(1) > 0)[:, None], s, g)
    directions = fan_directions(s_used, g, keys, rays)
    reference = np.empty(len(p))
    mismatch = []
    for f in range(len(p)):
        hit, _ = ray_hits(corners, p[f] + offset * g[f], directions[f], distance)
        reference[f] = 1 - hit.mean()
        open_dirs = directions[f][~hit]
        if len(open_dirs):
            mean = open_dirs.sum(0)
            mismatch.append(angles(bent[f][None], mean[None])[0])
    assert 0.05 < (reference < 1).mean()  # Spot has occluded places: the check is not about empty hemispheres
    assert np.count_nonzero(np.abs(ao - reference) > 1e-6) <= 2  # grazing rays on shared edges may differ
    assert np.abs(ao - reference).max() <= 1 / rays + 1e-6
    assert np.percentile(mismatch, 98) < 0.05  # degrees: float32 storage alone reads as 0.01° through arccos


def test_ao_directions_are_cosine_weighted():
    from baker.occlusion import fan_directions

    n = 4000
    normal = np.array([[0.0, 0.6, 0.8]])
    d = fan_directions(normal, normal, np.array([12345], np.uint64), n)[0]
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    c = d @ normal[0]
    assert c.min() >= 0
    # Cosine-weighted: P(cos θ <= c) = c², so cos² θ is uniform; E[cos θ] = 2/3 and the mean direction is the normal.
    assert np.abs(np.sort(c ** 2) - (np.arange(n) + 0.5) / n).max() < 2 / n
    np.testing.assert_allclose(d.mean(0), 2 / 3 * normal[0], atol=0.01)


def test_ao_is_byte_identical_across_runs_and_thread_counts(spot):
    low, high = spot
    settings = BakeSettings(size=64, maps=("ao", "bentnormal"), front=0.06, back=0.06, ao_rays=16, seed=3)
    before = numba.get_num_threads()
    try:
        first = bake(low, high, settings).images
        numba.set_num_threads(1)
        one = bake(low, high, settings).images
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = bake(low, high, settings).images
    finally:
        numba.set_num_threads(before)
    for name in ("ao", "bentnormal"):
        assert first[name].tobytes() == one[name].tobytes() == two[name].tobytes()
    assert first["ao"].min() < 0.9  # Spot occludes itself somewhere
    other = bake(low, high, settings.model_copy(update={"seed": 4})).images["ao"]
    assert other.tobytes() != first["ao"].tobytes()


# --------------------------------------------------------------------------------------------------------------
# Thickness
# --------------------------------------------------------------------------------------------------------------


def box(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    return [
        [[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]],  # top, +z
        [[x0, y0, z0], [x0, y1, z0], [x1, y1, z0], [x1, y0, z0]],  # bottom, -z
        [[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]],  # -y
        [[x0, y1, z0], [x0, y1, z1], [x1, y1, z1], [x1, y1, z0]],  # +y
        [[x0, y0, z0], [x0, y0, z1], [x0, y1, z1], [x0, y1, z0]],  # -x
        [[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]],  # +x
    ]


@pytest.mark.parametrize("fmt", ["exr", "png8"])
def test_thickness_of_a_slab_is_its_width(fmt):
    width = 0.1
    high = quads(box((-2, -2, -width / 2), (2, 2, width / 2)))
    assert np.allclose(high.corner_normals[:2], [0, 0, 1])
    low = quads([[[-0.5, -0.5, width / 2], [0.5, -0.5, width / 2], [0.5, 0.5, width / 2], [-0.5, 0.5, width / 2]]],
                uv_rect=True)
    result = bake(low, high, BakeSettings(size=32, maps=("thickness",), padding=0, front=0.02, back=0.02,
                                          format=fmt))
    value = result.images["thickness"][..., 0]
    entry = result.report["maps"]["thickness"]
    t = value if fmt == "exr" else value * entry["range"][1]
    # Every inward ray meets the far face at depth `width` along the normal, but for the rare ray within 4° of
    # the slab's plane that reaches a side wall first (1.5 away): one of a texel's 64 at most.
    assert np.median(t) == pytest.approx(width, rel=1e-4)
    assert np.mean(np.abs(t - width) < 1e-4 * width) > 0.8
    assert np.abs(t - width).max() < 0.02 * width
    assert entry["range"] == [0.0, pytest.approx(width)]  # the slab's thinnest extent


def test_thickness_of_the_unit_sphere_is_its_radius(sphere5):
    # A chord at angle θ to the inward normal is 2 cos θ long, 2 cos² θ deep; under cosine weighting E[cos² θ] = 1/2.
    result = bake(sphere5, sphere5, BakeSettings(size=48, maps=("normal", "thickness"), space="object", padding=0,
                                                 front=0.02, back=0.02, format="exr"))
    t = result.images["thickness"][..., 0][covered_of(result)]
    assert np.median(t) == pytest.approx(1.0, abs=0.02)
    assert np.percentile(np.abs(t - 1), 95) < 0.1  # 64 rays: sampling noise of a few percent per texel


def test_thickness_kernel_matches_brute_force(spot):
    from baker.occlusion import fan_directions, thickness
    from baker.voxelize import voxelize

    _, high = spot
    corners = high.positions[high.triangles]
    tri, p, s, g = sample_points(high, 40, seed=11)
    keys = np.arange(len(p), dtype=np.uint64) * np.uint64(977)
    rays, offset = 16, 1e-5
    value, count = thickness(voxelize(high.positions, high.triangles), p, s, g, tri >= 0, keys, rays, 10.0, offset)
    s_used = np.where(((s * g).sum(1) > 0)[:, None], -s, -g)
    directions = fan_directions(s_used, -g, keys, rays)
    for f in range(len(p)):
        hit, t = ray_hits(corners, p[f] - offset * g[f], directions[f], 10.0)
        assert count[f] == hit.sum()
        if hit.any():
            depth = (offset * (g[f] @ -s_used[f]) + t[hit] * (directions[f][hit] @ s_used[f])).mean()
            assert value[f] == pytest.approx(depth, rel=1e-4)


# --------------------------------------------------------------------------------------------------------------
# One pass, the files and the report
# --------------------------------------------------------------------------------------------------------------


def test_every_map_in_one_bake_writes_its_file(meshes, tmp_path):
    from baker.cli import main

    maps = "normal,basecolor,roughness,metallic,opacity,emissive,id,height,ao,bentnormal,curvature,thickness," \
           "position,objectnormal"
    code = main([str(meshes / "spot" / "spot_low.obj"), str(meshes / "spot" / "spot_high.obj"), "-o", str(tmp_path), "--size", "32", "--maps", maps,
                 "--ao-rays", "8", "--front", "0.06", "--back", "0.06", "--quiet"])
    assert code == 0
    for name in maps.split(","):
        assert (tmp_path / f"{name}.png").is_file(), name
    report = json.loads((tmp_path / "report.json").read_text())
    assert set(report["maps"]) == set(maps.split(",")) - {"normal"}
    basecolor = np.asarray(Image.open(tmp_path / "basecolor.png"))
    assert basecolor.shape == (32, 32, 3) and basecolor.std() > 10  # Spot's texture, not a flat colour


def test_banded_bake_gives_the_same_maps(spot, monkeypatch):
    """Per-band resolves must not depend on the band: every range and scale is fixed per bake, every ray's random
    numbers come from its fragment, not from where the fragment list was cut."""
    import baker.pipeline as pipeline

    low, high = spot
    maps = ("normal", "basecolor", "id", "height", "ao", "bentnormal", "curvature", "thickness", "position",
            "objectnormal")
    settings = BakeSettings(size=64, maps=maps, front=0.06, back=0.06, ao_rays=8)
    whole = bake(low, high, settings)
    channels = 4 + 3 * (len(maps) - 1)
    monkeypatch.setattr(pipeline, "MAX_BUFFER_BYTES_PER_BAND", 64 * 64 * (channels + 1) * 4 // 5)
    banded = bake(low, high, settings)
    assert banded.report["bands"] >= 5
    for name in maps:
        np.testing.assert_array_equal(banded.images[name], whole.images[name], err_msg=name)

    def untimed(entry):
        return {k: ({**v, "build_s": 0} if k == "bvh" else v) for k, v in entry.items()}

    assert {k: untimed(v) for k, v in banded.report["maps"].items()} == \
        {k: untimed(v) for k, v in whole.report["maps"].items()}


def test_exr_files_hold_raw_heights(sphere5, tmp_path):
    import OpenEXR

    from baker.pipeline import write_outputs

    high = scaled(sphere5, 0.96)
    settings = BakeSettings(size=48, maps=("normal", "height"), space="object", front=0.06, back=0.06, padding=0,
                            format="exr")
    result = bake(sphere5, high, settings)
    files = {o.map: o.path for o in write_outputs(result, tmp_path, settings)}
    assert files["height"].name == "height.exr"
    with OpenEXR.File(str(files["height"])) as exr:
        height = exr.channels()["Y"].pixels
    covered = covered_of(result)
    np.testing.assert_allclose(height[covered], -0.04, atol=1e-3)  # inside the low surface: negative, as is
