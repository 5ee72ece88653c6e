"""Operators on the phase rows of an SPH object's materials: bpy.ops.sph.sync_phases,
phase_add, phase_remove, phase_move, phase_preset, add_transfer_function. Each wraps a function
of scene_data.phases or scene_data.looks, which scripts and tests call directly."""
import bpy
from bpy.props import EnumProperty

from ..kernels.constants import MAX_PHASES
from ..scene_data.looks import PHASE_PRESET_ITEMS, apply_phase_preset
from ..scene_data.phases import (PARTICLE_TYPES, active_phase, add_phase, add_transfer_function, move_phase,
                                 remove_phase, scan_phases, sync_phases)


class _PhaseOperator:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = getattr(context, "object", None)
        return obj is not None and obj.type in PARTICLE_TYPES


class SPH_OT_sync_phases(_PhaseOperator, bpy.types.Operator):
    """Add a material for every phase found in the object's phase attribute"""
    bl_idname = "sph.sync_phases"
    bl_label = "Find Phases"

    def execute(self, context):
        obj = context.object
        scan = scan_phases(obj)
        if scan.problem:
            self.report({"WARNING"}, scan.message)
        added = sync_phases(obj, scan)
        if scan.merged:
            self.report({"WARNING"}, f"{len(scan.values)} phases found, at most {MAX_PHASES} are rendered: "
                                     "the extra ones are merged into the last")
        self.report({"INFO"}, f"{added} phase(s) added")
        return {"FINISHED"}


class SPH_OT_phase_add(_PhaseOperator, bpy.types.Operator):
    """Add a phase material (the next unused phase value)"""
    bl_idname = "sph.phase_add"
    bl_label = "Add Phase"

    def execute(self, context):
        add_phase(context.object)
        return {"FINISHED"}


class SPH_OT_phase_remove(_PhaseOperator, bpy.types.Operator):
    """Remove the active phase material"""
    bl_idname = "sph.phase_remove"
    bl_label = "Remove Phase"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and len(context.object.sph.phases) > 0

    def execute(self, context):
        return {"FINISHED"} if remove_phase(context.object) else {"CANCELLED"}


class SPH_OT_phase_move(_PhaseOperator, bpy.types.Operator):
    """Move the active phase material up or down the list"""
    bl_idname = "sph.phase_move"
    bl_label = "Move Phase"

    direction: EnumProperty(items=[("UP", "Up", ""), ("DOWN", "Down", "")], name="Direction")

    def execute(self, context):
        return {"FINISHED"} if move_phase(context.object, self.direction) else {"CANCELLED"}


class SPH_OT_phase_preset(_PhaseOperator, bpy.types.Operator):
    """Set the active phase's volume and surface to a preset look"""
    bl_idname = "sph.phase_preset"
    bl_label = "Phase Preset"

    preset: EnumProperty(items=PHASE_PRESET_ITEMS, name="Preset")

    @classmethod
    def poll(cls, context):
        return super().poll(context) and active_phase(context.object) is not None

    def execute(self, context):
        apply_phase_preset(active_phase(context.object), self.preset)
        return {"FINISHED"}


class SPH_OT_add_transfer_function(_PhaseOperator, bpy.types.Operator):
    """Give the active phase a transfer function: a colour ramp over a point attribute"""
    bl_idname = "sph.add_transfer_function"
    bl_label = "Add Transfer Function"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and active_phase(context.object) is not None

    def execute(self, context):
        obj = context.object
        add_transfer_function(obj, active_phase(obj))
        return {"FINISHED"}


CLASSES = (SPH_OT_sync_phases, SPH_OT_phase_add, SPH_OT_phase_remove, SPH_OT_phase_move,
           SPH_OT_phase_preset, SPH_OT_add_transfer_function)
