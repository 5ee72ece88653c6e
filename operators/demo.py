"""bpy.ops.sph.add_demo_dataset(): the built-in rising-bubble scene, with camera and light."""
import bpy
from bpy.props import EnumProperty, IntProperty
from mathutils import Vector

from ..kernels import demo
from ..kernels.particles import ParticleDataError
from ..readers.budget import check_declared
from ..scene_data import ENGINE_ID
from ..scene_data.looks import apply_phase_preset, set_look
from ..scene_data.particle_object import create_particle_object
from . import scene_setup

# Looks for the demo's phases: (emission colour, strength, absorption), per unit length
DEMO_LOOKS = {
    demo.WATER: ((0.10, 0.35, 0.80), 1.0, 1.5),
    demo.AIR: ((1.00, 0.30, 0.10), 8.0, 8.0),
    demo.SOLID: ((0.50, 0.50, 0.50), 25.0, 25.0),
}
# look="MATERIALS": surfaces (phase presets) on top of DEMO_LOOKS' volumes
DEMO_SURFACES = {
    demo.WATER: dict(surface_color=(0.70, 0.85, 1.00), specular_color=(1.0, 1.0, 1.0), shininess=80.0,
                     surface_opacity=0.15),               # faint surface over the water's volume
    demo.AIR: "AIR_BUBBLE_SURFACE",
    demo.SOLID: "SOLID_BOUNDARY",
}
LOOK_ITEMS = [
    ("VOLUME", "Volume", "Emission-absorption volumes only"),
    ("MATERIALS", "Materials", "Volumes plus interface surfaces: a faint one on the water, a red specular "
                               "bubble, an opaque grey floor"),
    ("SPEED", "Materials + Speed", "Materials, and the water coloured by the flow speed (transfer function)"),
]


def apply_demo_look(obj, look="MATERIALS"):
    for m in obj.sph.phases:
        colour, emission, absorption = DEMO_LOOKS[m.value]
        set_look(m, dict(color=colour, emission=emission, absorption=absorption))
        if look == "VOLUME":
            continue
        if look == "SPEED" and m.value == demo.WATER:
            from ..scene_data.phases import add_transfer_function
            tex = add_transfer_function(obj, m)
            m.tf_attribute_name, m.tf_component = "speed", "VALUE"
            elements = tex.color_ramp.elements
            elements[0].color = (0.05, 0.15, 0.6, 0.6)      # still water: dark, thinner
            elements[-1].color = (0.9, 0.95, 1.0, 1.0)      # fast flow around the bubble: white
            m.tf_volume_color, m.tf_volume_opacity = True, True
        surface = DEMO_SURFACES[m.value]
        if isinstance(surface, str):
            apply_phase_preset(m, surface)
        else:
            set_look(m, surface)


def add_demo_dataset(context, count=300_000, seed=0, look="MATERIALS"):
    """Add the demo object, render with SPH Stochastic, and aim the scene's camera at it as
    the importer's Set Up Scene does (operators/scene_setup.py: the startup scene's camera
    saw the demo as 4 % of its frame); a scene without a camera gets the demo's own view. A
    sun is added when the scene has no light. Returns the object.
    look: "VOLUME" (emission-absorption) or "MATERIALS" (with interface surfaces)."""
    data = demo.make_demo(count, seed)
    spacing = demo.demo_spacing(count)
    obj, _ = create_particle_object(context, data, "SPH Demo", data.support_radius,
                                    density_scale=spacing ** 3, phase_names=demo.PHASE_NAMES)
    apply_demo_look(obj, look)
    scene = context.scene
    scene.render.engine = ENGINE_ID
    scene_setup.hide_startup_cube(scene)              # the demo lies inside it
    if scene.camera is not None and scene.camera.type == "CAMERA":
        context.view_layer.update()                   # the new object's matrix_world
        scene_setup.frame_camera(scene, *scene_setup.data_bounds([obj]), context.collection)
    else:
        centre = Vector((0.5, 0.5, 0.6))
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


# the largest demo offered; the import memory budget may allow fewer
MAX_DEMO_PARTICLES = 100_000_000
# bytes a demo particle takes while it is made: kernels.demo.make_demo peaks at 214 (its
# float64 lattices and jittered copies; tracemalloc, 1M particles), the mesh's float32 points
# and attributes come on top
DEMO_BYTES_PER_PARTICLE = 250


class SPH_OT_add_demo_dataset(bpy.types.Operator):
    """Add the built-in demo: an air bubble rising in a water column over a solid floor"""
    bl_idname = "sph.add_demo_dataset"
    bl_label = "SPH Demo Dataset"
    bl_options = {"REGISTER", "UNDO"}

    count: IntProperty(name="Particles", default=300_000, min=1000, soft_max=5_000_000, max=MAX_DEMO_PARTICLES,
                       description="Approximate number of particles")
    seed: IntProperty(name="Seed", default=0, min=0, description="Seed of the lattice jitter")
    look: EnumProperty(name="Look", items=LOOK_ITEMS, default="MATERIALS",
                       description="Phase materials of the demo")

    def execute(self, context):
        try:
            # the lattice and its attributes, about DEMO_BYTES_PER_PARTICLE each, before any is made
            check_declared("SPH Demo Dataset", f"{self.count:,} particles",
                           self.count * DEMO_BYTES_PER_PARTICLE, copies=1)
        except ParticleDataError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        obj = add_demo_dataset(context, self.count, self.seed, self.look)
        for o in context.selected_objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"Added {len(obj.data.vertices):,} SPH particles")
        return {"FINISHED"}


def menu_func(self, context):
    self.layout.operator(SPH_OT_add_demo_dataset.bl_idname, icon="MOD_FLUIDSIM")


CLASSES = (SPH_OT_add_demo_dataset,)
