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
        col.prop(s, "samples")
        col.prop(s, "seed")
        col.prop(s, "kernel")
        col.prop(s, "step_size")
        col.prop(s, "min_transmittance")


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


CLASSES = (RENDER_PT_sph_sampling, RENDER_PT_sph_passes, OBJECT_PT_sph_particles, OBJECT_PT_sph_phases)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
