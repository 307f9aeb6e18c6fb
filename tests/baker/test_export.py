"""low_baked.glb loads in two independent glTF readers with the tangents Blender computes and the normal map bound."""
import io

import numpy as np
import pytest
from PIL import Image

from baker.pipeline import bake_files
from baker.settings import BakeSettings


@pytest.fixture(scope="module")
def baked(meshes, tmp_path_factory):
    out = tmp_path_factory.mktemp("glb")
    spot = meshes / "spot"
    _, outputs = bake_files(spot / "spot_low.obj", spot / "spot_high.obj", out,
                            BakeSettings(size=256, front=0.06, back=0.06, green="down"))
    assert {o.map for o in outputs} >= {"normal", "low_baked", "report"}
    return out


def test_pygltflib_reads_tangents_equal_to_blenders(baked, reference):
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(baked / "low_baked.glb"))
    blob = gltf.binary_blob()
    prim = gltf.meshes[0].primitives[0]

    def read(index, width, dtype):
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        data = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset + (acc.byteOffset or 0))
        return data.reshape(acc.count, width) if width > 1 else data

    position = read(prim.attributes.POSITION, 3, np.float32)
    tangent = read(prim.attributes.TANGENT, 4, np.float32)
    uv = read(prim.attributes.TEXCOORD_0, 2, np.float32)
    index = read(prim.indices, 1, np.uint32)
    ref = np.load(reference / "spot" / "spot_low_mikktspace.npz")
    corner = ref["triangle_corners"].ravel()
    # Same triangles in the same order: corner k of the GLB is reference row corner[k].
    assert np.allclose(position[index], ref["corner_position"][corner], atol=1e-6)
    assert np.allclose(uv[index][:, 1], 1 - ref["corner_uv"][corner][:, 1], atol=1e-6)  # glTF's v runs down
    t, r = tangent[index, :3].astype(np.float64), ref["corner_tangent"][corner].astype(np.float64)
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(t, r), axis=1), (t * r).sum(1)))
    assert (angle < 0.01).mean() >= 0.999
    assert np.array_equal(tangent[index, 3], ref["corner_sign"][corner])
    material = gltf.materials[prim.material]
    assert material.normalTexture is not None
    image = gltf.images[gltf.textures[material.normalTexture.index].source]
    assert image.mimeType == "image/png"


def test_trimesh_loads_it_with_the_normal_texture_green_up(baked):
    import trimesh

    scene = trimesh.load(baked / "low_baked.glb")
    mesh = next(iter(scene.geometry.values()))
    assert len(mesh.faces) == 1664
    normal_image = mesh.visual.material.normalTexture
    assert normal_image is not None and normal_image.size == (256, 256)
    embedded = np.asarray(normal_image.convert("RGB"), np.float64) / 255
    import png

    w, h, rows, info = png.Reader(filename=str(baked / "normal.png")).asDirect()
    written = np.vstack([np.asarray(r, np.float64) for r in rows]).reshape(h, w, 3) / 65535
    # The files were baked green down; the GLB carries glTF's green-up convention.
    assert np.abs(embedded[..., 0] - written[..., 0]).max() < 1 / 255 + 1e-9
    assert np.abs(embedded[..., 1] - (1 - written[..., 1])).max() < 1 / 255 + 1e-9
