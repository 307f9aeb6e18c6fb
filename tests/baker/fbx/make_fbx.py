"""How the FBX files next to this script were made (run once; the files are committed, CI needs no Blender).

Binary FBX: Blender 5.0.1's own FBX exporter (`pip install bpy==5.0.1` into a separate venv, ~1 GB), run as
    /path/to/bpy-venv/bin/python tests/baker/fbx/make_fbx.py /work/shared/meshes/spot tests/baker/fbx
Spot's OBJs are imported (Blender turns Y-up into its Z-up), shaded smooth (Blender's angle-weighted normals,
the rule meshbake uses for an OBJ without normals), and each mesh is moved under a parent empty with a
translated, rotated and scaled node transform whose inverse is baked into the vertices, so the world geometry is
Spot's own while the file's vertices and nodes are not (the scale is uniform: Blender computes the exported
normals in the mesh's own space, and angle weights change under a non-uniform scale). Written twice:
  spot_{low,high}.fbx      Blender's defaults: Y up, scale 1.0 (FBX units are centimetres: UnitScaleFactor 100)
  spot_{low,high}_zup.fbx  Z up, -Y forward: the other axes
The meshes are named spot_low / spot_high, the parents a_low / a_high.

ASCII FBX: Debian's assimp 5.2.5 (`apt-get install assimp-utils`; its binary FBX writer writes files neither it
nor ufbx can read, its ASCII one is fine), from the same OBJs:
    assimp export spot_low.obj spot_low_ascii.fbx -ffbxa
    assimp export spot_high.obj spot_high_ascii.fbx -ffbxa
assimp declares UnitScaleFactor 1 (centimetres) and writes the OBJ's numbers as they are, so in metres these
Spots are 1/100 the size of the OBJ's: a unit conversion the tests check.
"""
import math
import sys
from pathlib import Path

import bpy
from mathutils import Euler, Matrix, Vector

src, out = Path(sys.argv[-2]), Path(sys.argv[-1])


def load(name):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.obj_import(filepath=str(src / f"{name}.obj"))
    obj = [o for o in bpy.context.scene.objects if o.type == "MESH"][0]
    obj.name = obj.data.name = name
    for poly in obj.data.polygons:
        poly.use_smooth = True
    parent = bpy.data.objects.new(name.replace("spot", "a"), None)
    bpy.context.scene.collection.objects.link(parent)
    parent.matrix_world = Matrix.LocRotScale(Vector((0.3, -0.2, 0.5)), Euler((0.2, -0.4, 0.9)), Vector((1, 1, 1)))
    world = obj.matrix_world.copy()
    obj.parent = parent
    local = Matrix.LocRotScale(Vector((-0.1, 0.25, 0.05)), Euler((math.pi / 7, 0.1, -0.3)), Vector((1.7, 1.7, 1.7)))
    obj.matrix_parent_inverse = Matrix.Identity(4)
    obj.matrix_basis = local
    bpy.context.view_layer.update()
    obj.data.transform(obj.matrix_world.inverted() @ world)  # the vertices undo what the nodes do
    obj.data.update()


for name in ("spot_low", "spot_high"):
    load(name)
    bpy.ops.export_scene.fbx(filepath=str(out / f"{name}.fbx"), use_selection=False, object_types={"EMPTY", "MESH"},
                             mesh_smooth_type="OFF", add_leaf_bones=False, bake_anim=False)
    load(name)
    bpy.ops.export_scene.fbx(filepath=str(out / f"{name}_zup.fbx"), use_selection=False,
                             object_types={"EMPTY", "MESH"}, axis_up="Z", axis_forward="-Y", mesh_smooth_type="OFF", add_leaf_bones=False, bake_anim=False)
