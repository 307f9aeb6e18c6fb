"""The in-memory mesh every stage works on: a struct of arrays, triangles only, attributes per corner.

Per-corner UVs and normals keep seams and hard edges exact without any vertex splitting.
UVs follow the OBJ convention (v = 0 at the bottom of the image); the glTF reader flips on load.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class Material:
    """What the transfer maps sample. Textures are decoded lazily: (H, W, 4) uint8, or None."""

    name: str = ""
    base_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # linear
    base_color_texture: object = None  # path or array; see baker.io.images
    metallic: float = 0.0
    roughness: float = 1.0
    metallic_roughness_texture: object = None  # glTF: G = roughness, B = metallic
    emissive: tuple[float, float, float] = (0.0, 0.0, 0.0)
    emissive_texture: object = None
    opacity: float = 1.0


@dataclass(eq=False)
class Mesh:
    positions: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int32, indices into positions
    corner_normals: np.ndarray  # (T, 3, 3) float32, unit length
    corner_uvs: np.ndarray | None = None  # (T, 3, 2) float64, v up
    corner_colors: np.ndarray | None = None  # (T, 3, 4) float32, linear
    face_ids: np.ndarray | None = None  # (T,) int32: source polygon; a quad's two triangles share one id
    mesh_ids: np.ndarray | None = None  # (T,) int32 into mesh_names
    material_ids: np.ndarray | None = None  # (T,) int32 into materials
    mesh_names: list[str] = field(default_factory=lambda: ["mesh"])
    materials: list[Material] = field(default_factory=lambda: [Material()])
    source: str = ""
    stats: dict = field(default_factory=dict)  # loader counts: degenerate_dropped, ngons_triangulated, ...
    # what `derived` made, for a mesh that is never modified (baker.io.keep_loaded_meshes); None: make afresh
    kept: dict | None = field(default=None, repr=False)

    def __post_init__(self):
        t = len(self.triangles)
        if self.face_ids is None:
            self.face_ids = np.arange(t, dtype=np.int32)
        if self.mesh_ids is None:
            self.mesh_ids = np.zeros(t, np.int32)
        if self.material_ids is None:
            self.material_ids = np.zeros(t, np.int32)

    @property
    def triangle_count(self) -> int:
        return len(self.triangles)

    def corner_positions(self) -> np.ndarray:
        """(T, 3, 3) float64."""
        return self.positions[self.triangles]

    def derived(self, name: str, make):
        """make(), the arrays of this mesh's own that a bake derives (the cast's triangle records, the bounds):
        made once and kept with a kept mesh, whose arrays nobody modifies; made afresh for any other. A warm
        daemon bake of the 1.3M-triangle sphere spent 35 to 50 ms of its 0.8 s on the two."""
        if self.kept is None:
            return make()
        if name not in self.kept:
            self.kept[name] = make()
        return self.kept[name]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the vertices that triangles use (all of them when there are no triangles)."""
        lo, hi = self.derived("bounds", self._bounds)
        return lo.copy(), hi.copy()

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        used = np.zeros(len(self.positions), bool)
        used[self.triangles] = True  # a mask, not np.unique: 0.22 s -> 0.02 s per call on 1.3M triangles
        points = self.positions if used.all() or not len(self.triangles) else self.positions[used]
        # column by column: numpy's axis-0 reduction of an (N, 3) array is several times slower
        return (np.array([points[:, k].min() for k in range(3)]), np.array([points[:, k].max() for k in range(3)]))

    def diagonal(self) -> float:
        lo, hi = self.bounds()
        return float(np.linalg.norm(hi - lo))


def face_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unnormalised (T, 3) face normals: cross(e01, e02), length twice the area."""
    p = positions[triangles]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def smooth_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-corner smooth normals, each face's unit normal weighted by its corner angle (Blender's rule).

    Corners are grouped by position index, so split UVs do not split the normal. Returns (T, 3, 3) float32.
    """
    return smooth_normals_cancelled(positions, triangles)[0]


def smooth_normals_cancelled(positions: np.ndarray, triangles: np.ndarray,
                             face_normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """smooth_normals, and a (T, 3) mask of the corners whose normals cancel to zero (left zero there).

    face_normals: the faces' unnormalised cross(e01, e02), (T, 3), where the caller has them already."""
    positions = np.ascontiguousarray(positions, np.float64)
    triangles = np.ascontiguousarray(triangles, np.int64)
    if len(triangles) and not (0 <= triangles.min() and triangles.max() < len(positions)):
        raise ValueError("triangle indices out of range")
    from ._mesh_kernels import face_normals_kernel, smooth_normals_kernel

    if face_normals is None:
        face_normals = face_normals_kernel(positions, triangles)
    face_normals = np.ascontiguousarray(face_normals, np.float64)
    if face_normals.shape != (len(triangles), 3):
        raise ValueError("face_normals must be (T, 3)")
    return smooth_normals_kernel(positions, triangles, face_normals)
