"""Panels in Render and Object properties, shown only while our engine is active."""
import bpy

from ..render_engine import ENGINE_ID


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
        col.prop(s, "samples")
        col.prop(s, "seed")
        col.prop(s, "kernel")
        col.prop(s, "step_size")
        col.prop(s, "min_transmittance")
        col.prop(s, "importance_bins")
        col.prop(s, "importance_iterations")


class RENDER_PT_sph_passes(SPHPanel, bpy.types.Panel):
    bl_label = "SPH Passes"
    bl_context = "view_layer"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        s = context.scene.sph
        layout.prop(s, "use_pass_column_density")
        row = layout.row()
        row.active = s.use_pass_column_density
        row.prop(s, "column_density_phase")
        layout.prop(s, "use_pass_sampling_debug")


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
        col.prop_search(s, "phase_attribute", obj.data, "attributes")
        col.prop(s, "support_radius")
        col.prop_search(s, "mass_attribute", obj.data, "attributes")
        col.prop_search(s, "density_attribute", obj.data, "attributes")
        col.prop(s, "density_scale")
        if not s.mass_attribute and not s.density_attribute:
            col.label(text="Mass and density 1 per particle", icon="INFO")


class OBJECT_PT_sph_phases(SPHPanel, bpy.types.Panel):
    bl_label = "Phase Materials"
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_sph_particles"

    def draw(self, context):
        layout = self.layout
        s = context.object.sph
        layout.operator("sph.sync_phases", icon="FILE_REFRESH")
        for m in s.phases:
            box = layout.box()
            row = box.row()
            row.prop(m, "visible", text="")
            row.prop(m, "name", text="")
            row.label(text=f"value {m.value}")
            col = box.column()
            col.use_property_split = True
            col.active = m.visible
            col.prop(m, "color")
            col.prop(m, "emission")
            col.prop(m, "absorption")


class OBJECT_PT_sph_source(SPHPanel, bpy.types.Panel):
    """Source file(s) of an imported particle object and its time-series binding."""
    bl_label = "Source Files"
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_sph_particles"

    @classmethod
    def poll(cls, context):
        obj = context.object
        seq = getattr(obj, "sph_sequence", None) if obj is not None else None
        return super().poll(context) and seq is not None and len(seq.files) > 0

    def draw(self, context):
        import os
        from ..operators import sequence
        layout = self.layout
        seq = context.object.sph_sequence
        files = seq.files
        col = layout.column(align=True)
        if seq.is_sequence:
            col.label(text=f"{len(files)} files: {os.path.basename(files[0].path)} ... "
                           f"{os.path.basename(files[-1].path)}", icon="FILE_FOLDER")
            col.label(text=os.path.dirname(files[0].path))
            start, end = sequence.frame_range(seq)
            gaps = sequence.series_length(seq) - len(files)
            col.label(text=f"Frames {start} - {end}" + (f", {gaps} missing (empty frames)" if gaps else ""))
            col.label(text=f"Now: {os.path.basename(seq.loaded_path) or 'empty frame'}")
            sub = layout.column()
            sub.use_property_split = True
            sub.prop(seq, "is_sequence")
            sub.prop(seq, "frame_start")
            sub.prop(seq, "frame_offset")
            sub.prop(seq, "frame_step")
        else:
            for f in files[:8]:
                col.label(text=os.path.basename(f.path), icon="FILE")
            if len(files) > 8:
                col.label(text=f"... {len(files) - 8} more")
            col.label(text=os.path.dirname(files[0].path))


CLASSES = (RENDER_PT_sph_sampling, RENDER_PT_sph_passes, OBJECT_PT_sph_particles, OBJECT_PT_sph_phases,
           OBJECT_PT_sph_source)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
