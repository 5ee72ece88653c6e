"""Panels in Render and Object properties, shown only while our engine is active."""
import bpy

from ..scene_data import ENGINE_ID
from ..scene_data.attributes import point_data


class SPHPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    COMPAT_ENGINES = {ENGINE_ID}

    @classmethod
    def poll(cls, context):
        return context.engine in cls.COMPAT_ENGINES


class RENDER_PT_sph_sampling(SPHPanel, bpy.types.Panel):
    bl_label = "SPH Rendering"
    bl_context = "render"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.sph
        col = layout.column()
        col.prop(s, "preset")
        sub = col.column(align=True)
        sub.enabled = s.preset == "CUSTOM"
        sub.prop(s, "p_min")
        sub.prop(s, "p_max")
        sub.prop(s, "row_stride")
        sub.prop(s, "coarse_step")
        sub.prop(s, "interior_step")
        sub.prop(s, "use_interior_cache")
        row = sub.row()
        row.enabled = s.use_interior_cache
        row.prop(s, "cache_cells")
        sub.prop(s, "use_volume_interface_search")
        sub.prop(s, "screen_tolerance")
        row = sub.row()
        row.enabled = s.screen_tolerance > 0.0
        row.prop(s, "screen_stride")
        row = col.row(heading="Noise Threshold")          # as Cycles' Sampling panel
        row.prop(s, "use_adaptive_sampling", text="")
        sub = row.row()
        sub.active = s.use_adaptive_sampling
        sub.prop(s, "adaptive_threshold", text="")
        col.prop(s, "samples")
        sub = col.column()
        sub.active = s.use_adaptive_sampling
        sub.prop(s, "adaptive_min_samples")
        col.prop(s, "time_limit")
        col.prop(s, "detail_samples")
        sub = col.column()
        sub.active = s.detail_samples > 1
        sub.prop(s, "detail_tolerance")
        col.prop(s, "viewport_samples")
        col.prop(s, "viewport_resolution")
        col.prop(s, "seed")
        col.prop(s, "kernel")
        col.prop(s, "step_size")
        col.prop(s, "bisection_steps")
        col.prop(s, "min_transmittance")
        col.prop(s, "importance_bins")
        col.prop(s, "importance_iterations")
        layout.operator("sph.add_denoise_compositing", icon="NODE_COMPOSITING")
        layout.operator("sph.add_cycles_mesh_compositing", icon="NODE_COMPOSITING")


class RENDER_PT_sph_film(SPHPanel, bpy.types.Panel):
    """Blender's own film settings, as this engine uses them (EEVEE's Film panel shows
    options of EEVEE too)."""
    bl_label = "SPH Film"
    bl_context = "render"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        rd = context.scene.render
        col = layout.column()
        col.prop(rd, "filter_size", text="Filter Size")
        col.prop(rd, "film_transparent", text="Transparent")


class RENDER_PT_sph_lighting(SPHPanel, bpy.types.Panel):
    bl_label = "SPH Lighting"
    bl_context = "render"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.sph
        col = layout.column()
        col.prop(s, "use_single_scattering")
        sub = col.column()
        sub.active = s.use_single_scattering
        sub.prop(s, "use_world_volume_light")
        col.prop(s, "use_world_sampling")
        col.prop(s, "use_shadows")
        sub = col.column()
        sub.active = s.use_shadows
        row = sub.row()
        row.enabled = s.preset == "CUSTOM"
        row.prop(s, "shadow_sampling_factor")
        sub.prop(s, "shadow_step")
        # set by Add Cycles Mesh Compositing; shown so that it can be seen and undone
        col.prop(s, "use_mesh_holdout")
        box = layout.column(align=True)
        box.label(text="Lamps: Sun, Point, Spot, Area; colour, strength, Exposure, Temperature,", icon="LIGHT")
        box.label(text="Spot cone, Area shape and Spread, soft shadows, Cast Shadow, Volume factor as in Cycles")
        box.label(text="World: its colour or equirectangular Environment Texture lights surfaces",
                  icon="WORLD")
        box.label(text="(by direction with World Sampling, else its mean) and, with Single Scattering, volumes")


class RENDER_PT_sph_motion_blur(SPHPanel, bpy.types.Panel):
    """Blender's own Motion Blur settings (the scene's render settings, which Cycles' and
    EEVEE's panels show only for their engines)."""
    bl_label = "SPH Motion Blur"
    bl_context = "render"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(context.scene.render, "use_motion_blur", text="")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        r = context.scene.render
        col = layout.column()
        col.active = r.use_motion_blur
        col.prop(r, "motion_blur_position")
        col.prop(r, "motion_blur_shutter")
        col.label(text="The particles move by their Velocity Attribute (Object › SPH Particles)", icon="INFO")


class _PassesPanel(SPHPanel):
    """A sub-panel of Blender's View Layer > Passes (render_passes.py lists the passes)."""
    bl_context = "view_layer"
    bl_parent_id = "VIEWLAYER_PT_layer_passes"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        self.draw_passes(layout.column(), context.view_layer, context.scene)


class VIEWLAYER_PT_sph_passes_data(_PassesPanel, bpy.types.Panel):
    bl_label = "Data"

    @staticmethod
    def draw_passes(col, view_layer, scene):
        col.prop(view_layer, "use_pass_z", text="Depth")
        col.prop(view_layer, "use_pass_normal")
        col.prop(view_layer.sph, "denoising_store_passes")


class VIEWLAYER_PT_sph_passes_light(_PassesPanel, bpy.types.Panel):
    bl_label = "Light"

    @staticmethod
    def draw_passes(col, view_layer, scene):
        col.prop(view_layer, "use_pass_emit", text="Emission")
        col.prop(view_layer.sph, "use_pass_volume_direct")
        col.prop(view_layer.sph, "use_pass_surface")
        col.prop(view_layer, "use_pass_environment")


class VIEWLAYER_PT_sph_passes_sph(_PassesPanel, bpy.types.Panel):
    bl_label = "SPH"

    @staticmethod
    def draw_passes(col, view_layer, scene):
        from ..session_state import last_matte_labels
        col.prop(view_layer.sph, "use_pass_phase_mattes")
        labels = last_matte_labels.get((scene.name, view_layer.name))
        if view_layer.sph.use_pass_phase_mattes and labels:
            box = col.column(align=True)
            for k, label in enumerate(labels):
                box.label(text=f"Matte {k + 1}: {label}")
        s = scene.sph
        col.prop(s, "use_pass_column_density")
        row = col.row()
        row.active = s.use_pass_column_density
        row.prop(s, "column_density_phase")
        col.prop(s, "use_pass_sampling_debug")


class OBJECT_PT_sph_particles(SPHPanel, bpy.types.Panel):
    bl_label = "SPH Particles"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        obj = context.object
        return super().poll(context) and obj is not None and obj.type in {"MESH", "POINTCLOUD"}

    def draw_header(self, context):
        self.layout.prop(context.object.sph, "is_particles", text="")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        obj = context.object
        s = obj.sph
        layout.active = s.is_particles
        col = layout.column()
        col.prop_search(s, "phase_attribute", point_data(obj), "attributes")
        per_file = obj.sph_source.is_sequence and obj.sph_source.support_per_file
        row = col.row()
        row.active = not per_file                        # written by each frame's file
        row.prop(s, "support_radius")
        if obj.sph_source.is_sequence:
            col.prop(obj.sph_source, "support_per_file")
        if s.support_source:
            col.label(text=f"Support radius {s.support_source}{', per frame' if per_file else ''}", icon="INFO")
        col.prop_search(s, "mass_attribute", point_data(obj), "attributes")
        col.prop_search(s, "density_attribute", point_data(obj), "attributes")
        col.prop(s, "density_scale")
        if not s.mass_attribute and not s.density_attribute:
            col.label(text="Mass and density 1 per particle", icon="INFO")
        elif s.density_attribute and not s.mass_attribute:
            col.prop(s, "particle_volume")
            col.label(text="Mass: particle volume x each phase's Rest Density (Phases › Volume; 0: its median)"
                      if s.particle_volume > 0 else "Mass 1 per particle (Particle Volume 0)", icon="INFO")
        blur = layout.column(heading="Motion Blur")
        blur.active = context.scene.render.use_motion_blur
        blur.prop_search(s, "velocity_attribute", point_data(obj), "attributes")
        blur.prop(s, "velocity_unit")
        blur.prop(s, "velocity_scale")


class SPH_UL_phases(bpy.types.UIList):
    """One row per phase material: visibility, (renameable) name, phase value."""
    bl_idname = "SPH_UL_phases"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.prop(item, "visible", text="", emboss=False, icon="HIDE_OFF" if item.visible else "HIDE_ON")
        row.prop(item, "name", text="", emboss=False)
        sub = row.row()
        sub.alignment = "RIGHT"
        sub.label(text=str(item.value))


def _particle_object(context):
    obj = getattr(context, "object", None)
    return obj if obj is not None and obj.type in {"MESH", "POINTCLOUD"} else None


def _active_phase(context):
    obj = _particle_object(context)
    if obj is None:
        return None
    s = obj.sph
    return s.phases[s.active_phase] if 0 <= s.active_phase < len(s.phases) else None


class OBJECT_PT_sph_phases(SPHPanel, bpy.types.Panel):
    bl_label = "Phase Materials"
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_sph_particles"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and _particle_object(context) is not None

    def draw(self, context):
        from ..scene_data.phases import PhaseScan, stored_scan
        layout = self.layout
        obj = _particle_object(context)
        s = obj.sph
        scan = stored_scan(obj)                  # read when the data changed: draw() reads no particle
        if scan is None:
            scan = PhaseScan([], "not_read", "Phase values not read yet: Find Phases reads them")
        if scan.message:
            col = layout.column(align=True)
            col.alert = scan.problem == "non_integer"
            col.label(text=scan.message, icon="ERROR" if scan.problem == "non_integer" else "INFO")
        if scan.merged:
            last = scan.values[scan.limit - 1]
            col = layout.column(align=True)
            col.label(text=f"{len(scan.values)} phases in '{s.phase_attribute}': at most {scan.limit} "
                           "are rendered", icon="ERROR")
            col.label(text=f"values {last}..{scan.values[-1]} are merged and drawn with the material of {last}")
        rowless = [v for v in scan.values if v not in {m.value for m in s.phases}] if not scan.problem else []
        if rowless:
            layout.label(text=f"Phase value{'s' if len(rowless) > 1 else ''} {', '.join(map(str, rowless[:6]))}"
                              f"{' ...' if len(rowless) > 6 else ''} in this frame without a material (drawn grey): "
                              "Find Phases adds them", icon="ERROR")
        row = layout.row()
        row.template_list("SPH_UL_phases", "", s, "phases", s, "active_phase", rows=4)
        col = row.column(align=True)
        col.operator("sph.phase_add", icon="ADD", text="")
        col.operator("sph.phase_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("sph.phase_move", icon="TRIA_UP", text="").direction = "UP"
        col.operator("sph.phase_move", icon="TRIA_DOWN", text="").direction = "DOWN"
        col.separator()
        col.operator_menu_enum("sph.phase_preset", "preset", text="", icon="PRESET")
        layout.operator("sph.sync_phases", icon="FILE_REFRESH")
        m = _active_phase(context)
        if m is None:
            layout.label(text="No phase materials: Find Phases adds one per phase value", icon="INFO")
            return
        col = layout.column()
        col.use_property_split = True
        col.prop(m, "name")
        col.prop(m, "value")
        if not scan.problem and m.value not in scan.values:
            col.label(text=f"Phase value {m.value} is not in the data", icon="INFO")
        first = next(i for i, other in enumerate(s.phases) if other.value == m.value)
        if first != s.active_phase:
            col.label(text=f"Row '{s.phases[first].name}' above has value {m.value} too: it is used, "
                           "not this one", icon="ERROR")


class _PhaseSubPanel(SPHPanel):
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_sph_phases"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and _active_phase(context) is not None


class OBJECT_PT_sph_phase_volume(_PhaseSubPanel, bpy.types.Panel):
    bl_label = "Volume"

    def draw_header(self, context):
        self.layout.prop(_active_phase(context), "visible", text="")

    def draw(self, context):
        m = _active_phase(context)
        layout = self.layout
        layout.use_property_split = True
        layout.active = m.visible
        col = layout.column()
        col.prop(m, "color")
        col.prop(m, "emission")
        col.prop(m, "absorption")
        col.prop(m, "scattering")
        sub = col.column()
        sub.active = m.scattering > 0
        sub.prop(m, "anisotropy")
        if context.object.sph.density_attribute:     # the masses' and the invalid densities' value
            col.prop(m, "rest_density")


class OBJECT_PT_sph_phase_surface(_PhaseSubPanel, bpy.types.Panel):
    bl_label = "Surface"

    def draw(self, context):
        m = _active_phase(context)
        layout = self.layout
        layout.use_property_split = True
        layout.active = m.visible
        col = layout.column()
        col.prop(m, "surface_opacity")
        sub = col.column()
        sub.active = m.surface_opacity > 0
        sub.prop(m, "surface_color")
        sub.prop(m, "specular_color")
        sub.prop(m, "shininess")
        sub.prop(m, "cutaway")


class OBJECT_PT_sph_phase_transfer(_PhaseSubPanel, bpy.types.Panel):
    bl_label = "Transfer Function"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_header(self, context):
        self.layout.prop(_active_phase(context), "use_transfer", text="")

    def draw(self, context):
        from ..scene_data.attributes import resolve_attribute
        m = _active_phase(context)
        obj = _particle_object(context)
        layout = self.layout
        layout.active = m.use_transfer
        tex = m.transfer_ramp
        if tex is None:
            layout.operator("sph.add_transfer_function", icon="ADD")
        else:
            if tex.use_color_ramp:
                layout.template_color_ramp(tex, "color_ramp", expand=True)
            else:
                layout.prop(tex, "use_color_ramp")
        col = layout.column()
        col.use_property_split = True
        col.prop(m, "transfer_ramp")
        col.prop(m, "tf_attribute")
        name, comp = m.tf_attribute_name, m.tf_component
        if name and resolve_attribute(point_data(obj), name, comp) is None:
            box = col.column(align=True)
            box.alert = True
            box.label(text=f"Attribute '{name}' not found on this object", icon="ERROR")
            box.label(text="The render uses the constant material")
        col.prop(m, "tf_range")
        sub = col.column(align=True)
        if m.tf_range == "FIXED":
            sub.prop(m, "tf_min")
            sub.prop(m, "tf_max")
        else:
            from ..session_state import last_tf_ranges
            last = last_tf_ranges.get((obj.name, m.value))
            sub.label(text=f"Last render: {last[0]:.4g} to {last[1]:.4g}" if last
                      else "Min to max over this phase's particles" if m.tf_range == "AUTO"
                      else "1st to 99th percentile over this phase's particles")
        col = layout.column(heading="Drives", align=True)
        col.use_property_split = True
        col.prop(m, "tf_volume_color")
        col.prop(m, "tf_volume_opacity")
        col.prop(m, "tf_surface_color")
        col.prop(m, "tf_surface_opacity")


class OBJECT_PT_sph_source(SPHPanel, bpy.types.Panel):
    """Source file(s) of an imported particle object and its time-series binding."""
    bl_label = "Source Files"
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_sph_particles"

    @classmethod
    def poll(cls, context):
        obj = context.object
        seq = getattr(obj, "sph_source", None) if obj is not None else None
        return super().poll(context) and seq is not None and len(seq.files) > 0

    def draw(self, context):
        import os
        from ..scene_data import series
        printable = series.printable                   # a label takes no file name that is no UTF-8
        layout = self.layout
        seq = context.object.sph_source
        files = seq.files
        col = layout.column(align=True)
        if any(seq.origin):              # points recentred at import (kernels/particles.py recentring_origin)
            where = ", ".join(f"{c:.10g}" for c in seq.origin)
            col.label(text=f"Points relative to ({where}) of the files", icon="ORIENTATION_GLOBAL")
        if seq.is_sequence:
            col.label(text=printable(f"{len(files)} files: {os.path.basename(files[0].path)} ... "
                                     f"{os.path.basename(files[-1].path)}"), icon="FILE_FOLDER")
            col.label(text=printable(os.path.dirname(files[0].path)))
            start, end = series.frame_range(seq)
            empty, partial = series.missing_steps(seq)
            col.label(text=f"Frames {start} - {end}" + (f", {empty} missing (empty frames)" if empty else "")
                      + (f", {partial} without every series" if partial else ""))
            col.label(text=printable(f"Now: {os.path.basename(seq.loaded_path) or 'empty frame'}"))
            sub = layout.column()
            sub.use_property_split = True
            sub.prop(seq, "is_sequence")
            sub.prop(seq, "frame_start")
            sub.prop(seq, "frame_offset")
            sub.prop(seq, "frame_step")
        else:
            for f in files[:8]:
                col.label(text=printable(os.path.basename(f.path)), icon="FILE")
            if len(files) > 8:
                col.label(text=f"... {len(files) - 8} more")
            col.label(text=printable(os.path.dirname(files[0].path)))
            if len(files) > 1:                   # a series turned off: it can be turned on again
                sub = layout.column()
                sub.use_property_split = True
                sub.prop(seq, "is_sequence")


class OBJECT_PT_sph_ray_visibility(SPHPanel, bpy.types.Panel):
    """Under Blender's Object › Visibility: what this engine reads of a mesh's rays (as Cycles:
    docs/meshes.md) and of a particle object's (Camera; Holdout and Shadow are said unread)."""
    bl_label = "Ray Visibility"
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_visibility"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and context.object is not None and context.object.type == "MESH"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        obj = context.object
        col = layout.column(heading="Ray Visibility")
        col.prop(obj, "visible_camera", text="Camera", toggle=False)
        col.prop(obj, "visible_shadow", text="Shadow", toggle=False)
        layout.column(heading="Mask").prop(obj, "is_holdout")
        if obj.sph.is_particles:
            layout.label(text="Particles: Shadow off and Holdout are not read", icon="INFO")


CLASSES = (SPH_UL_phases, RENDER_PT_sph_sampling, RENDER_PT_sph_film, RENDER_PT_sph_lighting, RENDER_PT_sph_motion_blur,
           VIEWLAYER_PT_sph_passes_data,
           VIEWLAYER_PT_sph_passes_light, VIEWLAYER_PT_sph_passes_sph,
           OBJECT_PT_sph_particles, OBJECT_PT_sph_phases, OBJECT_PT_sph_phase_volume, OBJECT_PT_sph_phase_surface,
           OBJECT_PT_sph_phase_transfer, OBJECT_PT_sph_source, OBJECT_PT_sph_ray_visibility)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
