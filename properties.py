"""Settings stored in .blend files: render settings on the scene, particle settings and phase
materials on objects, and the add-on preferences."""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

KERNEL_ITEMS = [
    ("CUBIC_SPLINE", "Cubic Spline", "Monaghan's M4 spline, support 2h: smoother, more particle accesses"),
    ("EPANECHNIKOV", "Epanechnikov", "Support h: about 8x fewer particle accesses, less smooth"),
]


PRESET_ITEMS = [
    ("FAST", "Fast", "Noisy preview: few particles per cell (p_min, p_max from the presets table)"),
    ("QUALITY", "Quality", "Close to the reference at a fraction of its cost"),
    ("REFERENCE", "Reference", "No sampling: every particle is read"),
    ("CUSTOM", "Custom", "Your own p_min and p_max"),
]


def _keep_p_min_below(self, context):
    if self.p_min > self.p_max:
        self.p_max = self.p_min


def _keep_p_max_above(self, context):
    if self.p_max < self.p_min:
        self.p_min = self.p_max


class SPH_PG_render_settings(bpy.types.PropertyGroup):
    step_size: FloatProperty(
        name="Step Size", default=0.5, min=0.05, max=4.0, soft_max=2.0,
        description="Ray-marching step in units of the kernel support radius")
    kernel: EnumProperty(name="Kernel", items=KERNEL_ITEMS, default="CUBIC_SPLINE",
                         description="SPH kernel used to reconstruct the volume from the particles")
    samples: IntProperty(name="Samples", default=4, min=1, soft_max=256,
                         description="Passes averaged, each with its own random offsets")
    preset: EnumProperty(name="Quality", items=PRESET_ITEMS, default="QUALITY",
                         description="Stochastic particle sampling: how many particles each SPH evaluation reads")
    p_min: FloatProperty(name="p min", default=0.05, min=0.0, max=1.0, precision=3, update=_keep_p_min_below,
                         description="Smallest probability of reading a particle (Custom preset)")
    p_max: FloatProperty(name="p max", default=0.5, min=0.001, max=1.0, precision=3, update=_keep_p_max_above,
                         description="Largest probability, reached in important, visible cells (Custom preset)")
    importance_bins: IntProperty(name="Histogram Bins", default=32, min=1, max=64,
                                 description="Bins of the per-cell attribute histogram behind the data importance")
    importance_iterations: IntProperty(name="Dilation", default=1, min=0, max=4,
                                       description="Max-dilation steps of the importance grid")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Random seed: the same seed gives the same image")
    min_transmittance: FloatProperty(
        name="Termination", default=1e-3, min=0.0, max=0.5, precision=4,
        description="Stop a ray once its transmittance falls below this (early ray termination)")
    use_pass_column_density: BoolProperty(
        name="Column Density", default=False,
        description="Render pass: integral of SPH density along each camera ray between the clip planes")
    use_pass_sampling_debug: BoolProperty(
        name="Sampling Debug", default=False,
        description="Passes 'SPH Importance' (data importance p_i) and 'SPH Probability' (selection probability p)")
    column_density_phase: IntProperty(
        name="Phase", default=-1, min=-1,
        description="Phase value whose density the column pass integrates (-1: all phases)")


class SPH_PG_phase_material(bpy.types.PropertyGroup):
    """Shading material of one phase (identified by its value in the phase attribute)."""
    value: IntProperty(name="Phase Value", description="Value of the phase attribute this material is for")
    name: StringProperty(name="Name", default="Phase")
    visible: BoolProperty(name="Visible", default=True, description="Draw this phase's volume")
    color: FloatVectorProperty(name="Emission Color", subtype="COLOR", size=3, min=0.0, soft_max=1.0,
                               default=(0.8, 0.8, 0.8))
    emission: FloatProperty(name="Emission Strength", default=0.5, min=0.0, soft_max=20.0, precision=3,
                            description="Emitted radiance per unit length at scaled density 1 (see Density Scale)")
    absorption: FloatProperty(name="Absorption", default=0.5, min=0.0, soft_max=20.0, precision=3,
                              description="Extinction per unit length at scaled density 1 (see Density Scale)")


class SPH_PG_object_settings(bpy.types.PropertyGroup):
    is_particles: BoolProperty(
        name="SPH Particles", default=False,
        description="Render this object's vertices as SPH particles with the SPH Stochastic engine")
    phase_attribute: StringProperty(
        name="Phase Attribute", default="phase",
        description="Integer point attribute holding each particle's phase (empty: one phase)")
    support_radius: FloatProperty(
        name="Support Radius", default=0.1, min=0.0, soft_min=1e-4, precision=4, subtype="DISTANCE",
        description="Cubic-spline kernel support radius (2h) in the object's local units")
    mass_attribute: StringProperty(name="Mass Attribute", default="",
                                   description="Point attribute with particle masses (empty: 1)")
    density_attribute: StringProperty(
        name="Density Attribute", default="",
        description="Point attribute with particle rest densities (empty: 1; values <= 0 use the phase median)")
    density_scale: FloatProperty(
        name="Density Scale", default=1.0, min=0.0, precision=6,
        description="Materials see SPH density times this; 1 / rest density makes 'Absorption 1' "
                    "mean 1 per unit length inside the bulk, whatever the particle count")
    phases: CollectionProperty(type=SPH_PG_phase_material)
    active_phase: IntProperty(name="Active Phase", default=0)


def device_items(self, context):
    from .kernels.device import list_devices
    items = [("AUTO", "Automatic", "First GPU, else CPU (or the SPH_OPENCL_DEVICE environment variable)")]
    try:
        for p, d, platform, name, _ in list_devices():
            items.append((f"{p}:{d}", name, f"{name} on {platform}"))
    except Exception:  # no OpenCL at all: only 'Automatic', the render reports what to install
        pass
    return items


class SPH_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    device: EnumProperty(name="OpenCL Device", items=device_items,
                         description="Device the renderer runs on")

    def draw(self, context):
        self.layout.prop(self, "device")


def device_preference(context) -> str | None:
    """The preferred device string for kernels.device.get_device, or None for automatic."""
    addon = context.preferences.addons.get(__package__)
    if addon is None or addon.preferences is None:
        return None
    choice = addon.preferences.device
    return None if choice in ("", "AUTO") else choice


CLASSES = (SPH_PG_render_settings, SPH_PG_phase_material, SPH_PG_object_settings, SPH_AddonPreferences)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.sph = PointerProperty(type=SPH_PG_render_settings)
    bpy.types.Object.sph = PointerProperty(type=SPH_PG_object_settings)


def unregister():
    del bpy.types.Object.sph
    del bpy.types.Scene.sph
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

