"""bpy.ops.sph.add_demo_dataset(): the built-in rising-bubble scene, with camera and light."""
import bpy
from bpy.props import IntProperty
from mathutils import Vector

from ..kernels import demo
from .particle_object import create_particle_object

# Looks for the demo's phases: (emission colour, strength, absorption), per unit length
DEMO_LOOKS = {
    demo.WATER: ((0.10, 0.35, 0.80), 1.0, 1.5),
    demo.AIR: ((1.00, 0.30, 0.10), 8.0, 8.0),
    demo.SOLID: ((0.50, 0.50, 0.50), 25.0, 25.0),
}


def add_demo_dataset(context, count=300_000, seed=0):
    """Add the demo object (and a camera and a sun if the scene has none); returns the object."""
    data = demo.make_demo(count, seed)
    spacing = demo.demo_spacing(count)
    obj, _ = create_particle_object(context, data, "SPH Demo", data.support_radius,
                                    density_scale=spacing ** 3, phase_names=demo.PHASE_NAMES)
    for m in obj.sph.phases:
        m.color, m.emission, m.absorption = DEMO_LOOKS[m.value]
    scene = context.scene
    centre = Vector((0.5, 0.5, 0.6))
    if scene.camera is None:
        cam = bpy.data.objects.new("SPH Camera", bpy.data.cameras.new("SPH Camera"))
        cam.location = (2.2, -1.8, 1.6)
        cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
        cam.data.lens = 35
        context.collection.objects.link(cam)
        scene.camera = cam
    if not any(o.type == "LIGHT" for o in scene.objects):
        sun = bpy.data.objects.new("SPH Sun", bpy.data.lights.new("SPH Sun", "SUN"))
        sun.rotation_euler = (0.6, 0.2, 0.8)
        context.collection.objects.link(sun)
    return obj


class SPH_OT_add_demo_dataset(bpy.types.Operator):
    """Add the built-in demo: an air bubble rising in a water column over a solid floor"""
    bl_idname = "sph.add_demo_dataset"
    bl_label = "SPH Demo Dataset"
    bl_options = {"REGISTER", "UNDO"}

    count: IntProperty(name="Particles", default=300_000, min=1000, soft_max=5_000_000,
                       description="Approximate number of particles")
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of the lattice jitter")

    def execute(self, context):
        obj = add_demo_dataset(context, self.count, self.seed)
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"Added {len(obj.data.vertices):,} SPH particles")
        return {"FINISHED"}


def menu_func(self, context):
    self.layout.operator(SPH_OT_add_demo_dataset.bl_idname, icon="MOD_FLUIDSIM")


CLASSES = (SPH_OT_add_demo_dataset,)
