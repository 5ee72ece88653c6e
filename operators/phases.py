"""bpy.ops.sph.sync_phases(): one material row per phase value found in the data."""
import bpy
import numpy as np


def phase_values(obj):
    """Distinct values of the object's phase attribute (evaluated geometry), or [0]."""
    settings = obj.sph
    attr = obj.data.attributes.get(settings.phase_attribute) if settings.phase_attribute else None
    if attr is None or attr.domain != "POINT" or attr.data_type not in {"INT", "INT8", "BOOLEAN"}:
        return [0]
    buf = np.empty(len(attr.data), np.int32 if attr.data_type != "BOOLEAN" else bool)
    attr.data.foreach_get("value", buf)
    return [int(v) for v in np.unique(buf)] or [0]


def sync_phases(obj):
    """Add a row for every phase value without one; keeps existing rows. Returns rows added."""
    have = {m.value for m in obj.sph.phases}
    added = 0
    for v in phase_values(obj):
        if v not in have:
            m = obj.sph.phases.add()
            m.value, m.name = v, f"Phase {v}"
            added += 1
    return added


class SPH_OT_sync_phases(bpy.types.Operator):
    """Add a material for every phase found in the object's phase attribute"""
    bl_idname = "sph.sync_phases"
    bl_label = "Find Phases"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.object
        return obj is not None and obj.type == "MESH" and obj.sph.is_particles

    def execute(self, context):
        added = sync_phases(context.object)
        self.report({"INFO"}, f"{added} phase(s) added")
        return {"FINISHED"}


CLASSES = (SPH_OT_sync_phases,)
