# Renders a GLB lit in Blender (Cycles on the CPU, a grey world and a sun), framed on the scene's
# bounds, from the front: the look a user gets importing the file into Blender.
#   blender -b --factory-startup -P bench/blender_render.py -- IN.glb OUT.png [SIZE] [FRAME_FROM.glb] [SAMPLES]
# FRAME_FROM: frame the camera on that file's bounds instead (to compare an export with its original).
import sys, math
import numpy
import bpy

# Debian's Blender 3.4 glTF importer uses numpy.bool, which numpy 1.24 removed.
if not hasattr(numpy, "bool"):
    numpy.bool = bool
from mathutils import Vector

argv = sys.argv[sys.argv.index("--") + 1:]
src, out = argv[0], argv[1]
size = int(argv[2]) if len(argv) > 2 else 256
frame_from = argv[3] if len(argv) > 3 else src

def clear():
    bpy.ops.wm.read_factory_settings(use_empty=True)

def bounds():
    lo, hi = Vector((1e30,) * 3), Vector((-1e30,) * 3)
    for o in bpy.context.scene.objects:
        if o.type != 'MESH':
            continue
        for c in o.bound_box:
            w = o.matrix_world @ Vector(c)
            lo = Vector(map(min, lo, w)); hi = Vector(map(max, hi, w))
    return lo, hi

clear()
bpy.ops.import_scene.gltf(filepath=frame_from)
lo, hi = bounds()
clear()
bpy.ops.import_scene.gltf(filepath=src)
scene = bpy.context.scene
centre = (lo + hi) / 2
radius = max((hi - lo).length / 2, 1e-6)
cam_data = bpy.data.cameras.new("cam")
cam_data.angle = math.radians(30)
cam = bpy.data.objects.new("cam", cam_data)
scene.collection.objects.link(cam)
# glTF's +Z (front) is Blender's -Y after the importer's axis conversion.
cam.location = centre + Vector((0, -1, 0.27)).normalized() * (radius / math.sin(math.radians(15)) * 1.05)
cam.rotation_euler = (centre - cam.location).to_track_quat('-Z', 'Y').to_euler()
scene.camera = cam
sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", type='SUN'))
sun.data.energy = 3.0
sun.rotation_euler = (math.radians(50), 0, math.radians(30))
scene.collection.objects.link(sun)
world = bpy.data.worlds.new("w")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs[0].default_value = (0.5, 0.5, 0.5, 1)
world.node_tree.nodes["Background"].inputs[1].default_value = 1.0
scene.world = world
scene.render.engine = 'CYCLES'
scene.cycles.device = 'CPU'
scene.cycles.samples = int(argv[4]) if len(argv) > 4 else 128
scene.cycles.use_denoising = False
scene.cycles.seed = 1
scene.render.resolution_x = scene.render.resolution_y = size
scene.render.film_transparent = True  # alpha marks the model's pixels (the world still lights it)
scene.view_settings.view_transform = 'Standard'
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
