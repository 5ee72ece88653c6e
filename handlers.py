"""Blender's application handlers: time-series objects follow the scene frame.

``frame_change_pre`` swaps each sequence object's points for the current frame
(``bpy.ops.render.render(animation=True)`` and ``blender -b -a`` call it before every frame);
``load_post`` brings data of older add-on versions up to date (versioning.py), then reloads
the current frame; ``save_pre`` stores source paths for the .blend being written as Blender
remaps its own (relative ones rebased onto its folder; absolute ones made relative when the
*Default Relative Paths* preference is on) and ``save_post`` puts them back after Save Copy,
which leaves the open file where it was; ``blend_import_post`` rebases an appended
object's relative paths onto this file; ``render_init`` and
``render_write`` give farm renders (``farm render``, ``blender -b -a`` with Overwrite off and
Placeholders on) their semantics (farm/ui.py), and ``render_init`` keeps a Cycles mesh scene in
step with the scene composited over it (scene_data/cycles_meshes.py); ``render_complete`` and
``render_cancel`` free the grid an animation render prepared for a frame it will not render
(render_engine/next_frame.py).
All are persistent (they survive loading a file) and registered once, however often the add-on
is enabled.
"""
import os

import bpy
from bpy.app.handlers import persistent

from . import render_engine, versioning
from .farm import ui as farm_ui
from .scene_data import app_handlers, cycles_meshes, series


@persistent
def sph_sequence_frame_change(scene, depsgraph=None):
    series.update_scene(scene)


@persistent
def sph_sequence_load_post(*_args):
    versioning.migrate(bpy.data.objects)               # before anything reads the bindings
    versioning.migrate_scenes(bpy.data.scenes)
    for scene in bpy.data.scenes:
        series.update_scene(scene, force=True)


@persistent
def sph_farm_render_init(scene, *_args):
    farm_ui.on_render_init(scene)


@persistent
def sph_cycles_meshes_render_init(scene, *_args):
    cycles_meshes.keep_in_step(scene)


@persistent
def sph_farm_render_write(scene, *_args):
    farm_ui.on_render_write(scene)


@persistent
def sph_render_end(*_args):
    render_engine.next_frame.discard()


@persistent
def sph_source_save_pre(blend_path="", *_args):
    versioning.stamp_scenes(bpy.data.scenes)
    _rebased.clear()
    if blend_path:
        _rebased[blend_path] = series.rebase_paths(bpy.data.objects, blend_path,
                                                   bpy.context.preferences.filepaths.use_relative_paths)


@persistent
def sph_source_save_post(blend_path="", *_args):
    """After Save Copy (or a failed save) the open file is where it was: its paths are put back."""
    before = _rebased.pop(blend_path, None)
    if before and os.path.normpath(bpy.data.filepath or "") != os.path.normpath(blend_path):
        series.restore_paths(bpy.data.objects, before)


_rebased: dict = {}      # the path being saved -> what rebase_paths changed, for save_post


@persistent
def sph_source_import_post(import_context, *_args):
    """Append: the appended objects' relative source paths rebased onto this file, and the
    render settings of scenes appended from older files brought up to date (as on opening)."""
    series.rebase_appended(import_context)
    versioning.migrate_scenes([item.id for item in import_context.import_items
                               if item.id_type == "SCENE" and item.id is not None])


HANDLERS = ((bpy.app.handlers.frame_change_pre, sph_sequence_frame_change),
            (bpy.app.handlers.load_post, sph_sequence_load_post),
            (bpy.app.handlers.render_init, sph_farm_render_init),
            (bpy.app.handlers.render_init, sph_cycles_meshes_render_init),
            (bpy.app.handlers.render_write, sph_farm_render_write),
            (bpy.app.handlers.render_complete, sph_render_end),
            (bpy.app.handlers.render_cancel, sph_render_end),
            (bpy.app.handlers.save_pre, sph_source_save_pre),
            (bpy.app.handlers.save_post, sph_source_save_post),
            (bpy.app.handlers.save_post_fail, sph_source_save_post),
            (bpy.app.handlers.blend_import_post, sph_source_import_post))


def register():
    app_handlers.install(HANDLERS)


def unregister():
    app_handlers.remove(HANDLERS)
