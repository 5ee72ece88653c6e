"""Settings stored in .blend files: render settings on the scene, particle settings, phase
materials and source files (time-series binding) on objects, and the add-on preferences.

Only the property definitions live here; what their callbacks do with the data (the attributes
an enum offers, the devices, the memory budget) is the Blender-side API's (scene_data/)."""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

from .kernels.constants import MAX_COARSE_STEP, MAX_IMPORTANCE_BINS
from .readers.budget import DEFAULT_FRACTION, format_bytes, physical_memory
from .kernels.material import MATERIAL_FIELDS
from .kernels.scene import MAX_CACHE_CELLS, MAX_DETAIL_SAMPLES, PRESET_DESCRIPTIONS, PRESETS, RenderSettings
from .kernels.screen import SCREEN_STRIDES
from .scene_data.attributes import RANGE_PERCENTILES, transfer_choice_index, transfer_choices
from .scene_data.preferences import choose_device, device_choice_index, device_choices, use_import_budget
from .scene_data.presets import PRESET_PROPERTIES, preset_property_value

KERNEL_ITEMS = [
    ("CUBIC_SPLINE", "Cubic Spline", "Monaghan's M4 spline, support 2h: smoother, more particle accesses"),
    ("EPANECHNIKOV", "Epanechnikov", "Support h: about 8x fewer particle accesses, less smooth"),
]


PRESET_ITEMS = [(name, name.title(), PRESET_DESCRIPTIONS[name]) for name in PRESETS] + [
    ("CUSTOM", "Custom", "Your own p_min and p_max"),
]


def _keep_p_min_below(self, context):
    if self.p_min > self.p_max:
        self.p_max = self.p_min


def _keep_p_max_above(self, context):
    if self.p_max < self.p_min:
        self.p_min = self.p_max


_SHOWN_FIRST = PRESETS["QUALITY"]      # the default preset: its values are the fields' defaults


def _copy_preset(self, context):
    """A preset chosen: its values into the Custom fields (p_min before p_max, whose updates
    keep them ordered)."""
    if self.preset == "CUSTOM":
        return
    for field, prop in PRESET_PROPERTIES.items():
        setattr(self, prop, preset_property_value(field, PRESETS[self.preset][field]))


def update_render_passes(self, context):
    """A pass was turned on or off: Blender asks the engine for its passes again (the Render
    Layers node's sockets follow)."""
    view_layer = getattr(context, "view_layer", None)
    if view_layer is not None:
        view_layer.update_render_passes()


def pass_toggle(name: str, description: str) -> BoolProperty:
    """The checkbox of a render pass (off by default; Blender re-asks for the passes)."""
    return BoolProperty(name=name, default=False, update=update_render_passes, description=description)


class SPH_PG_render_settings(bpy.types.PropertyGroup):
    settings_version: IntProperty(
        name="Settings Version", default=0, options={"HIDDEN"},
        description="The layout these settings were saved in (versioning.py migrate_scenes)")
    step_size: FloatProperty(
        name="Step Size", default=0.5, min=0.05, max=4.0, soft_max=2.0,
        description="Ray-marching step in units of the kernel support radius")
    kernel: EnumProperty(name="Kernel", items=KERNEL_ITEMS, default="CUBIC_SPLINE",
                         description="SPH kernel used to reconstruct the volume from the particles")
    samples: IntProperty(name="Samples", default=4, min=1, soft_max=256,
                         description="Passes averaged, each with its own random offsets")
    # adaptive sampling and time limit, with Cycles' names and meaning (kernels/adaptive.py)
    use_adaptive_sampling: BoolProperty(
        name="Noise Threshold", default=False,
        description="Adaptive sampling: stop tracing a pixel once its noise is below the threshold "
                    "(Cycles' Noise Threshold)")
    adaptive_threshold: FloatProperty(
        name="Noise Threshold", default=0.01, min=0.0, max=1.0, soft_min=0.001, precision=4, step=0.1,
        description="Noise level at which a pixel stops being sampled; lower values mean less noise. "
                    "0: automatic, from the sample count")
    adaptive_min_samples: IntProperty(
        name="Min Samples", default=0, min=0, soft_max=256,
        description="Passes every pixel receives before adaptive sampling may stop it. 0: automatic, "
                    "from the noise threshold")
    time_limit: FloatProperty(
        name="Time Limit", default=0.0, min=0.0, subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE",
        description="Render until this time or the sample count is reached (the pass that crosses the "
                    "limit completes; preprocessing not counted). 0: no limit")
    # detail first (kernels/adaptive.py): the same samples, sooner where the image has detail
    detail_samples: IntProperty(
        name="Detail Samples", default=RenderSettings.detail_samples, min=1, max=MAX_DETAIL_SAMPLES,
        description="In a render of several samples, pixels whose first sample differs from a neighbour's by "
                    "more than Detail Tolerance (edges of meshes and of the fluid, droplets, thin sheets) get "
                    "their first this many samples in the first pass (the second, after a first pass that "
                    "samples the screen) and skip the passes that would have given them: the same samples and "
                    "the same final image, clean sooner. 1: off")
    detail_tolerance: FloatProperty(
        name="Detail Tolerance", default=RenderSettings.detail_tolerance, min=0.0, max=255.0, soft_max=64.0,
        precision=1,
        description="Display levels (0-255, sRGB, and opacity) between a pixel and a neighbour after the "
                    "first pass above which the pixel gets its Detail Samples at once")
    viewport_samples: IntProperty(name="Viewport Samples", default=16, min=1, soft_max=256,
                                  description="Passes the rendered viewport refines to")
    viewport_resolution: FloatProperty(
        name="Viewport Resolution", default=0.5, min=0.1, max=1.0, subtype="FACTOR",
        description="Scale of the viewport's width and height rendered (0.5: a quarter of its pixels; "
                    "lower is faster)")
    preset: EnumProperty(name="Quality", items=PRESET_ITEMS, default="QUALITY", update=_copy_preset,
                         description="Stochastic particle sampling: how many particles each SPH evaluation reads")
    p_min: FloatProperty(name="p min", default=_SHOWN_FIRST["p_min"], min=0.0, max=1.0, precision=3,
                         update=_keep_p_min_below,
                         description="Smallest probability of reading a particle (Custom preset)")
    p_max: FloatProperty(name="p max", default=_SHOWN_FIRST["p_max"], min=0.001, max=1.0, precision=3,
                         update=_keep_p_max_above,
                         description="Largest probability, reached in important, visible cells (Custom preset)")
    row_stride: FloatProperty(
        name="Row Stride", default=_SHOWN_FIRST["row_stride"], min=1.0, max=1e6, soft_max=64.0, precision=1,
        description="Custom preset: a row of cells whose particles are read with probability p_j is visited "
                    "with probability min(1, stride x p_j) and read densely; 1 reads whole rows (cheapest, noisiest)")
    use_interior_cache: BoolProperty(
        name="Interior Cache", default=_SHOWN_FIRST["interior_cache"],
        description="Custom preset: deep inside a phase, interpolate SPH sums cached on a lattice every support "
                    "(computed once per frame, every particle read) instead of reading particles: an "
                    "approximation that smooths the bulk (Fast and Quality use it, Reference does not)")
    cache_cells: IntProperty(
        name="Cache Spacing", default=_SHOWN_FIRST["cache_cells"], min=1, max=MAX_CACHE_CELLS,
        description="Custom preset: the interior cache's lattice spacing, in grid cells (about supports): "
                    "wider is built sooner and interpolates more (" +
                    ", ".join(f"{name.title()} uses {PRESETS[name]['cache_cells']}" for name in PRESETS
                              if PRESETS[name]["interior_cache"]) + ")")
    coarse_step: IntProperty(
        name="Coarse Step", default=_SHOWN_FIRST["coarse_step"], min=1, max=MAX_COARSE_STEP,
        description="Custom preset: primary samples every this many steps, with the steps between marched "
                    "only where a coarse step could jump a thin feature (a ray grazing an edge, a thin wall, "
                    "a gap); Fast uses 3, Quality 2, Reference 1")
    use_volume_interface_search: BoolProperty(
        name="Locate Volume Interfaces", default=_SHOWN_FIRST["locate_volume_interfaces"],
        description="Custom preset: between two phases drawn without a surface, locate where one "
                    "turns into the other with the Interface Steps (off: split the segment at the first "
                    "guess from its ends' densities, nothing read: an approximation; Fast and Quality "
                    "turn it off, Reference keeps it)")
    screen_tolerance: FloatProperty(
        name="Screen Tolerance", default=_SHOWN_FIRST["screen_tolerance"], min=0.0, max=255.0, soft_max=32.0,
        precision=1,
        description="Custom preset: in the first pass of a one-sample render or the viewport, trace rays on a "
                    "lattice of pixels and interpolate each block whose traced corners differ by at most this "
                    "many display levels (0-255, sRGB), tracing more where they differ (and interpolating the "
                    "halves of a block whose new corners its interpolation foretold): an approximation that "
                    "can miss features narrower than the lattice (the passes after the first, F12 renders of "
                    "several samples and renders with Denoising Data trace every pixel); "
                    "0 traces every pixel (" + ", ".join(f"{name.title()} uses {PRESETS[name]['screen_tolerance']:g}"
                                                for name in PRESETS) + ")")
    screen_stride: EnumProperty(
        name="Screen Stride", default=preset_property_value("screen_stride", _SHOWN_FIRST["screen_stride"]),
        items=[(str(n), f"{n} px", f"First trace one pixel in {n} along each row and column") for n in SCREEN_STRIDES],
        description="Custom preset: spacing of the first lattice of traced pixels when Screen Tolerance is above "
                    "0 (larger is faster and misses more small features; " +
                    ", ".join(f"{name.title()} uses {PRESETS[name]['screen_stride']}" for name in PRESETS
                              if PRESETS[name]["screen_tolerance"] > 0) + ")")
    interior_step: EnumProperty(
        name="Interior Step", default=preset_property_value("interior_step", _SHOWN_FIRST["interior_step"]),
        items=[("1", "1x", "The step size everywhere"),
               ("2", "2x", "Twice the step inside one-phase bulk (approximation, Custom preset)"),
               ("4", "4x", "Four times the step inside one-phase bulk (approximation, Custom preset)")],
        description="Longer steps (this many coarse steps) where a sample and the point that far ahead lie inside one phase's bulk, "
                    "away from every interface and free surface (Custom preset; the presets set their own)")
    importance_bins: IntProperty(name="Histogram Bins", default=32, min=1, max=MAX_IMPORTANCE_BINS,
                                 description="Bins of the per-cell attribute histogram behind the data importance")
    importance_iterations: IntProperty(name="Dilation", default=1, min=0, max=4,
                                       description="Max-dilation steps of the importance grid")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Random seed: the same seed gives the same image")
    min_transmittance: FloatProperty(
        name="Termination", default=1e-3, min=0.0, max=0.5, precision=4,
        description="Stop a ray once its transmittance falls below this (early ray termination)")
    use_pass_column_density: pass_toggle(
        "Column Density", "Render pass: integral of SPH density along each camera ray between the clip planes")
    use_pass_sampling_debug: pass_toggle(
        "Sampling Debug", "Passes 'SPH Importance' (data importance p_i) and 'SPH Probability' (selection probability p)")
    column_density_phase: IntProperty(
        name="Phase", default=-1, min=-1,
        description="Phase value whose density the column pass integrates, in every object that has it "
                    "(-1: all phases)")
    bisection_steps: IntProperty(
        name="Interface Steps", default=2, min=0, max=16,
        description="Points read with every particle to locate a phase interface (surface) inside "
                    "a ray segment: false position from the segment's ends, narrowed like bisection, "
                    "and a Newton step from the last point (0: the first guess only)")
    use_single_scattering: BoolProperty(
        name="Single Scattering", default=False,
        description="Volumes scatter the lamps' and the world colour's light toward the camera "
                    "(each phase's scattering coefficient and Henyey-Greenstein anisotropy)")
    use_world_volume_light: BoolProperty(
        name="World on Volumes", default=True,
        description="With Single Scattering the world's colour lights the volumes too, as in Cycles. "
                    "With Shadows each volume sample casts a shadow ray toward the world (fewer where "
                    "the world is a small share of the light): a world as bright as the lamps can make "
                    "a frame 2-3x dearer")
    use_world_sampling: BoolProperty(
        name="World Sampling", default=True,
        description="The world lights meshes by direction, as in Cycles: blocked by other meshes (and "
                    "particles, with Shadows), an Environment Texture's bright side and sun brighter, "
                    "glossy meshes reflecting it; particle surfaces and volumes take the texture's light "
                    "from their side. One sampled direction a pass, so noisy where much of the sky is "
                    "blocked. Off: the world's mean from every side, unblocked, without noise")
    use_shadows: BoolProperty(
        name="Shadows", default=False,
        description="Volumetric shadows: light is attenuated by the particles between it and each "
                    "shaded point (volumes and surfaces)")
    use_mesh_holdout: BoolProperty(
        name="Meshes as Holdout", default=False,
        description="Every mesh is a holdout: this engine renders the particles in front of the meshes "
                    "with alpha, for a Cycles render of the meshes behind them in the compositor "
                    "(Add Cycles Mesh Compositing)")
    shadow_sampling_factor: FloatProperty(
        name="Shadow Ray Sampling Factor", default=_SHOWN_FIRST["shadow_sampling_factor"], min=0.001, max=1.0,
        precision=3,
        description="Custom preset: shadow rays from volumes read particles with the sampling probability "
                    "times this (surfaces use the full probability); lower is faster, noisier and brighter "
                    "(exp of a noisy optical depth); the presets use 1")
    shadow_step: FloatProperty(
        name="Shadow Step", default=2.0, min=0.1, max=20.0, precision=2,
        description="Step of the shadow rays, in primary ray-marching steps")


class SPH_PG_view_layer_passes(bpy.types.PropertyGroup):
    """The engine's own passes of a view layer (ViewLayer.sph), beside Blender's Depth, Normal,
    Emission and Environment checkboxes (render_passes.py, kernels/passes.py)."""
    use_pass_volume_direct: pass_toggle(
        "Volume Light", "Pass 'Volume Direct': lamp light single-scattered in the volumes")
    use_pass_surface: pass_toggle(
        "Surface Light", "Pass 'SPH Surface': the phase surfaces' Blinn-Phong light (ambient and lamps)")
    denoising_store_passes: pass_toggle(
        "Denoising Data", "Passes 'Denoising Albedo' and 'Denoising Normal' for the compositor's Denoise node: "
                          "colour and normal weighted by each piece's share of the pixel's opacity")
    use_pass_phase_mattes: pass_toggle(
        "Phase Mattes", "Passes 'Phase Matte 1' to 'Phase Matte 8': each phase's share of the opacity "
                       "(they sum to the alpha of a transparent film where no mesh is seen; meshes are in none)")


# ---- transfer-function attribute: a dynamic enum over the object's point attributes ------

COMPONENT_ITEMS = [
    ("VALUE", "Value", "A scalar attribute"),
    ("MAGNITUDE", "Magnitude", "Length of a vector attribute"),
    ("X", "X", "First component of a vector attribute"),
    ("Y", "Y", "Second component of a vector attribute"),
    ("Z", "Z", "Third component of a vector attribute"),
]
# Blender keeps only pointers to the strings of dynamic enum items: keep them alive here
_enum_cache: dict = {}


def _tf_attribute_items(self, context):
    items = [(ident, label, f"Point attribute '{name}'" if name else "No attribute: the transfer "
              "function is looked up at 0", icon, k)
             for k, (ident, label, name, _, icon) in enumerate(transfer_choices(self))]
    _enum_cache[self.as_pointer()] = items
    return items


def _tf_attribute_set(self, value):
    choices = transfer_choices(self)
    if 0 <= value < len(choices):
        _, _, name, comp, _ = choices[value]
        self.tf_attribute_name, self.tf_component = name, comp


def _is_blend_texture(self, tex):
    return tex.type == "BLEND"


# saved as the item's number: new items go last
RANGE_ITEMS = [
    ("AUTO", "Auto (Min to Max)", "Minimum and maximum of the attribute over this phase's particles, per render"),
    ("FIXED", "Fixed", "The range given below"),
    ("PERCENTILES", "Auto (Percentiles)", "Percentiles {:g} to {:g} of the attribute over this phase's "
     "particles, per render: one outlier does not wash the colours out (imports use it)".format(*RANGE_PERCENTILES)),
]


class SPH_PG_phase_material(bpy.types.PropertyGroup):
    """Shading material of one phase (identified by its value in the phase attribute): the
    fields of the material table (kernels/material.py: volume, interface surface, what the
    transfer function drives), added below, and the transfer function's ramp and attribute.
    Volume coefficients are per unit length at scaled density 1."""
    value: IntProperty(name="Phase Value", description="Value of the phase attribute this material is for")
    name: StringProperty(name="Name", default="Phase")
    # transfer function
    use_transfer: BoolProperty(name="Transfer Function", default=False,
                               description="Map a point attribute through a colour ramp onto this phase")
    transfer_ramp: PointerProperty(type=bpy.types.Texture, name="Ramp", poll=_is_blend_texture,
                                   description="Blend texture whose colour ramp is the transfer function "
                                               "(alpha = opacity)")
    tf_attribute_name: StringProperty(name="Attribute Name", default="",
                                      description="Point attribute the transfer function reads")
    tf_component: EnumProperty(name="Component", items=COMPONENT_ITEMS, default="VALUE",
                               description="Scalar value, or the magnitude or a component of a vector")
    tf_attribute: EnumProperty(name="Attribute", items=_tf_attribute_items, get=transfer_choice_index,
                               set=_tf_attribute_set,
                               description="Point attribute mapped through the transfer function")
    tf_range: EnumProperty(name="Range", items=RANGE_ITEMS, default="AUTO",
                           description="Attribute values mapped onto the ramp's 0..1")
    tf_min: FloatProperty(name="Min", default=0.0, description="Attribute value at the ramp's left end")
    tf_max: FloatProperty(name="Max", default=1.0, description="Attribute value at the ramp's right end")
    rest_density: FloatProperty(
        name="Rest Density", default=0.0, min=0.0, precision=3,
        description="With the object's Particle Volume: this phase's particles weigh Particle Volume x "
                    "this (the solver's density0; the importer sets it); 0: the phase's median density "
                    "in each frame")


def material_property(f):
    """The Blender property of a material field (kernels/material.py): its default, range
    and text come from the table."""
    common = dict(name=f.label, description=f.description, default=f.default)
    if f.kind == "BOOL":
        return BoolProperty(**common)
    limits = {k: v for k, v in (("min", f.min), ("max", f.max), ("soft_max", f.soft_max),
                                ("precision", f.precision)) if v is not None}
    if f.kind == "COLOR":
        return FloatVectorProperty(subtype="COLOR", size=f.width, **common, **limits)
    return FloatProperty(subtype="FACTOR" if f.factor else "NONE", **common, **limits)


# every field of the material table is a property of a phase row, registered with the rest
SPH_PG_phase_material.__annotations__.update({f.name: material_property(f) for f in MATERIAL_FIELDS})


def _tag_object(self, context):
    """The object's data means something else now: the depsgraph update that follows lets
    scene_data.phases read the phase attribute again (the panels only look its values up)."""
    self.id_data.update_tag()


class SPH_PG_object_settings(bpy.types.PropertyGroup):
    is_particles: BoolProperty(
        name="SPH Particles", default=False,
        description="Render this object's vertices as SPH particles with the SPH Stochastic engine")
    phase_attribute: StringProperty(
        name="Phase Attribute", default="phase", update=_tag_object,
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
    particle_volume: FloatProperty(
        name="Particle Volume", default=0.0, min=0.0, precision=6,
        description="With a density attribute and no mass attribute: each particle's mass is this "
                    "times its phase's Rest Density (the solver's, else the phase's median density; the "
                    "importer sets the volume that reproduces the file's densities); 0: mass 1")
    velocity_attribute: StringProperty(
        name="Velocity Attribute", default="velocity",
        description="Vector point attribute with each particle's velocity: with Render > Motion Blur "
                    "each pass renders the particles moved by it to its time of the shutter")
    velocity_unit: EnumProperty(
        name="Velocity Unit", default="SECOND",
        items=[("SECOND", "Second", "Velocity in the object's units per second (the scene's frame rate "
                                    "turns it into a frame's motion)"),
               ("FRAME", "Frame", "Velocity in the object's units per frame")],
        description="The time unit of the velocity attribute (as the Mesh Sequence Cache modifier's)")
    velocity_scale: FloatProperty(
        name="Velocity Scale", default=1.0, soft_min=0.0, soft_max=10.0,
        description="Motion blur moves the particles by the velocity times this (a solver whose output "
                    "frames are not the scene's, say: its frame interval x the scene's frame rate)")
    support_source: StringProperty(
        name="Support Radius Source", default="",
        description="Where the importer took the support radius from")
    phases: CollectionProperty(type=SPH_PG_phase_material)
    active_phase: IntProperty(name="Active Phase", default=0, min=0)


# ---- where an imported particle object's data comes from ----------------------------------


def _binding_changed(self, context):
    from .scene_data.series import binding_changed
    binding_changed(self, context)


def _support_per_file_changed(self, context):
    from .scene_data.series import support_per_file_changed
    support_per_file_changed(self, context)


class SPH_PG_source_file(bpy.types.PropertyGroup):
    """One source file of a particle object."""
    path: StringProperty(name="Path", subtype="FILE_PATH", options={"PATH_SUPPORTS_BLEND_RELATIVE"},
                         description="Particle file ('//' = relative to the .blend)")
    # the binding's number, not always the name's: the binding (series.files_for_frame) needs the
    # computed one, and the panel shows the file's name, its own number with it
    number: IntProperty(name="Number", description=(
        "The number the series binds to its frame: the one in the file name, except for a first or last file "
        "off the series' step (a final dump: one step beyond its neighbour), files numbered irregularly (their "
        "rank) and merged files (their index); readers/sequence.py frame_numbers"))
    series: IntProperty(name="Series", default=0,
                        description="Which series (= phase) of a multi-series object the file belongs to")
    mesh: PointerProperty(type=bpy.types.Mesh, name="Mesh",
                          description="The file's mesh as Blender's importer read it (STL, OBJ, PLY bodies): "
                                      "the frame shows it without reading the file")


class SPH_PG_source(bpy.types.PropertyGroup):
    """The files an imported particle object was read from (static imports too) and, for a
    time series, its frame binding (scene_data/series.py). ``version``: the layout the data was
    written in (versioning.py brings older files up to date)."""
    version: IntProperty(name="Data Version", default=0, min=0,
                         description="Layout version of this binding in the .blend (see versioning.py)")
    files: CollectionProperty(type=SPH_PG_source_file)
    kind: EnumProperty(
        name="Kind", default="PARTICLES",
        items=[("PARTICLES", "Particles", "The files hold SPH particles: the mesh's points"),
               ("MESH", "Mesh", "The files hold a triangle mesh (a solver's boundary or rigid body): a frame "
                                "shows the last file at or before its number, a static body's one file every frame")],
        description="What the files hold")
    is_sequence: BoolProperty(
        name="Time Series", default=False,
        description="Load the file of the current frame on every frame change", update=_binding_changed)
    read_phase: StringProperty(
        name="Phase Option", default="AUTO",
        description="Phase attribute used when reading the files: AUTO (guess), NONE or a name")
    number_step: IntProperty(name="Number Step", default=1, min=1,
                             description="Spacing of the numbers in the file names", update=_binding_changed)
    frame_start: IntProperty(name="Start Frame", default=1,
                             description="Scene frame showing the first file", update=_binding_changed)
    frame_offset: IntProperty(name="Frame Offset", default=0,
                              description="Shift the series by this many scene frames", update=_binding_changed)
    frame_step: IntProperty(name="Frame Step", default=1, min=1,
                            description="Series steps (files) advanced per scene frame", update=_binding_changed)
    support_per_file: BoolProperty(
        name="Support From Each File", default=False, update=_support_per_file_changed,
        description="Each frame's support radius is its file's own (2 x the mean smoothing length h its "
                    "particles carry, as Phantom writes them): a collapsing cloud's h shrinks from dump to dump")
    series_count: IntProperty(name="Series", default=1, min=1,
                              description="Series merged into this object, one phase each (e.g. one per fluid model)")
    # a file path (as each file's path is): a name that is no UTF-8 (b'caf\xe9_1.npz' on Linux)
    # is held in the file system's encoding, where a plain string property refuses it
    loaded_path: StringProperty(name="Loaded File", default="", subtype="FILE_PATH",
                                description="File whose particles the mesh holds now ('' = empty frame)")
    loaded_number: IntProperty(name="Loaded Number", default=0)
    origin: FloatVectorProperty(
        name="Origin", size=3, default=(0.0, 0.0, 0.0),
        description="The file coordinates of the mesh's (0, 0, 0): points and mesh vertices of files far from zero "
                    "(UTM coordinates) are stored relative to it, float32 holds their detail; one origin for "
                    "everything one import made, so it lines up (kernels/particles.py)")
    flip_winding: BoolProperty(
        name="Flip Winding", default=False,
        description="Reverse the triangles of the mesh files (a container the fluid fills: its normals then "
                    "face the fluid)")


def _device_items(self, context):
    items = device_choices(self)
    _enum_cache[self.as_pointer()] = items
    return items


def _device_set(self, value):
    choose_device(self, value)


def _apply_import_budget(self, context):
    use_import_budget(self)


class SPH_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    device: EnumProperty(name="OpenCL Device", items=_device_items, get=device_choice_index, set=_device_set,
                         description="Device the renderer runs on")
    # the device chosen, by its name, platform and hardware id (kernels/device.py device_identity): the
    # enum's items are positions in the device list now, which another driver or CUDA_VISIBLE_DEVICES changes
    device_identity: StringProperty(name="OpenCL Device Identity", default="",
                                    description="The chosen OpenCL device as '<device> (<platform>) [<PCI address>]' "
                                                "('' = Automatic)")
    import_memory_budget: FloatProperty(
        name="Import Memory Budget", default=DEFAULT_FRACTION, min=0.02, max=0.9, subtype="FACTOR",
        update=_apply_import_budget,
        description="Fraction of this computer's memory one particle file may take while it is read: "
                    "a file whose header declares more (a decompression bomb, a damaged count) is refused "
                    "before anything is allocated (SPH_IMPORT_MEMORY_BUDGET, in bytes, overrides it)")

    def draw(self, context):
        self.layout.prop(self, "device")
        row = self.layout.row()
        row.prop(self, "import_memory_budget")
        row.label(text=f"{format_bytes(self.import_memory_budget * physical_memory())} of "
                       f"{format_bytes(physical_memory())}")


CLASSES = (SPH_PG_render_settings, SPH_PG_view_layer_passes, SPH_PG_phase_material, SPH_PG_object_settings, SPH_PG_source_file,
           SPH_PG_source, SPH_AddonPreferences)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.sph = PointerProperty(type=SPH_PG_render_settings)
    bpy.types.ViewLayer.sph = PointerProperty(type=SPH_PG_view_layer_passes)
    bpy.types.Object.sph = PointerProperty(type=SPH_PG_object_settings)
    bpy.types.Object.sph_source = PointerProperty(type=SPH_PG_source)


def unregister():
    del bpy.types.Object.sph_source
    del bpy.types.Object.sph
    del bpy.types.ViewLayer.sph
    del bpy.types.Scene.sph
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

