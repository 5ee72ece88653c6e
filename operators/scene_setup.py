"""A first render that shows the data: the importer's *Set Up Scene* and *View › Frame SPH Data*
(``bpy.ops.sph.frame_data``).

* ``data_bounds``: the world-space box of SPH objects over every frame of their series (plus
  the support radius; where the matter is, far outliers left out: kernels/grid.py
  connected_box), read through the frame cache; a series of more than ``MAX_BOUND_FILES``
  files is sampled evenly (first and last included) and the notes say so.
* ``frame_camera``: the scene camera (a new "SPH Camera" when there is none) looks at the box
  from the front, above and to the side, at the distance where all eight corners project
  inside the frame (perspective: the closed form per corner; orthographic: the ortho scale).
* ``set_up_scene``: SPH Stochastic as the engine, the frame range of the series and the camera
  (both over the series and particle objects the scene already holds too: a second import
  beside the first keeps its frames and its view), a sun ("SPH Sun") when the scene has none,
  and the startup file's Cube hidden (untouched: an 8-vertex cube of edge 2 at the origin),
  which would stand in front of the data.

Blender's own importers leave the scene alone; this add-on's users import to render, so the
importer does it by default (its *Set Up Scene* option switches it off).
"""
from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Vector

from ..kernels.grid import connected_box
from ..kernels.particles import positions_about
from ..scene_data import ENGINE_ID
from ..readers import frames
from ..readers.sequence import spread
from ..scene_data import series
from ..scene_data.render_visibility import shown_in_render

MAX_BOUND_FILES = 64
VIEW_DIRECTION = (0.55, -1.0, 0.45)      # from the data's centre toward the camera
MARGIN = 0.92                            # the box fills at most this fraction of the frame
SUN_STRENGTH = 3.0                       # W/m^2: Blinn-Phong white about 0.75 at normal incidence


def _box(obj, pos):
    """(lo, hi) of points in local space: a particle object's where its matter is (a few
    particles ejected far away do not shrink the data to a dot in the frame)."""
    if obj.sph.is_particles and obj.sph.support_radius > 0:
        return connected_box(pos, obj.sph.support_radius)
    return pos.min(axis=0), pos.max(axis=0)


def _local_boxes(obj, notes):
    """(lo, hi) boxes of the object's points in local space: one per file read for a series,
    the mesh's for other objects."""
    seq = obj.sph_source
    if not seq.is_sequence or not seq.files or seq.kind == "MESH":      # a solver mesh: as shown now
        n = len(obj.data.vertices)
        if n == 0:
            return []
        pos = np.empty(n * 3, np.float32)
        obj.data.vertices.foreach_get("co", pos)
        return [_box(obj, pos.reshape(n, 3))]
    files = list(seq.files)
    if len(files) > MAX_BOUND_FILES:
        keep = spread(len(files), MAX_BOUND_FILES)
        notes.append(f"{obj.name}: framed on {len(keep)} of its {len(files)} files")
        files = [files[i] for i in keep]
    boxes = []
    for f in files:
        try:
            # its warnings are the series' own, said when a frame shows them (series.py), not
            # once per framed file here
            data = frames.load_frame(series.absolute_path(f.path), seq.read_phase, warnings=[])
            pos = positions_about(data, seq.origin)
        except Exception:  # noqa: BLE001 - a bad frame is reported when it is shown
            continue
        if len(pos):
            boxes.append(_box(obj, pos))
    return boxes


def data_bounds(objects, notes: list | None = None):
    """World-space (lo, hi) of the objects over all their frames, grown by each particle
    object's support radius (a solver mesh: its current frame's box); None when there are no
    points."""
    notes = [] if notes is None else notes
    extremes = []
    for obj in objects:
        m = np.array(obj.matrix_world)
        radius = obj.sph.support_radius * max(abs(c) for c in obj.matrix_world.to_scale()) if obj.sph.is_particles else 0.0
        for lo, hi in _local_boxes(obj, notes):
            local = np.array([(x, y, z, 1.0) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                              for z in (lo[2], hi[2])])
            world = (local @ m.T)[:, :3]
            extremes += [world.min(axis=0) - radius, world.max(axis=0) + radius]
    if not extremes:
        return None
    return np.min(extremes, axis=0), np.max(extremes, axis=0)


def _frame_tangents(cam_obj, scene):
    """Half-width and half-height of the camera's view frame per unit depth (perspective) or
    in world units (orthographic)."""
    frame = [Vector(v) for v in cam_obj.data.view_frame(scene=scene)]
    half_w = max(abs(v.x) for v in frame)
    half_h = max(abs(v.y) for v in frame)
    if cam_obj.data.type == "ORTHO":
        return half_w, half_h
    depth = abs(frame[0].z)
    return half_w / depth, half_h / depth


def frame_camera(scene, lo, hi, collection):
    """Aim the scene camera (made if missing, or if the scene's is another kind of object,
    which Blender allows) at the box (lo, hi) so all of it is in view."""
    cam = scene.camera
    if cam is None or cam.type != "CAMERA":
        cam = bpy.data.objects.new("SPH Camera", bpy.data.cameras.new("SPH Camera"))
        collection.objects.link(cam)
        scene.camera = cam
    centre = 0.5 * (np.asarray(lo) + np.asarray(hi))
    back = np.asarray(VIEW_DIRECTION, np.float64)
    back /= np.linalg.norm(back)
    forward = Vector(-back)
    rotation = forward.to_track_quat("-Z", "Y")
    right = np.array(rotation @ Vector((1, 0, 0)))
    up = np.array(rotation @ Vector((0, 1, 0)))
    tan_x, tan_y = _frame_tangents(cam, scene)
    corners = [np.array([x, y, z]) - centre for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
               for z in (lo[2], hi[2])]
    size = float(np.linalg.norm(np.asarray(hi) - np.asarray(lo))) or 1.0
    if cam.data.type == "ORTHO":
        need = max(max(abs(v @ right) / tan_x, abs(v @ up) / tan_y) for v in corners)
        cam.data.ortho_scale *= need / MARGIN
        distance = max(v @ back for v in corners) + size
    else:
        # a corner v is inside when |v.right| <= tan_x (D - v.back) * MARGIN, likewise up
        distance = max(max(abs(v @ right) / (tan_x * MARGIN), abs(v @ up) / (tan_y * MARGIN)) + v @ back
                       for v in corners)
    cam.rotation_mode = "XYZ"
    cam.rotation_euler = rotation.to_euler()
    cam.location = Vector(centre + distance * back)
    cam.data.clip_start = min(cam.data.clip_start, 0.01 * distance)
    cam.data.clip_end = max(cam.data.clip_end, distance + 2.0 * size)
    return cam


def add_sun(scene, collection):
    """A sun from above and the camera's side when the scene has none; returns it or None."""
    if any(o.type == "LIGHT" and o.data.type == "SUN" for o in scene.objects):
        return None
    sun = bpy.data.objects.new("SPH Sun", bpy.data.lights.new("SPH Sun", "SUN"))
    sun.data.energy = SUN_STRENGTH
    sun.rotation_euler = (math.radians(40.0), 0.0, math.radians(30.0))
    collection.objects.link(sun)
    return sun


def startup_cube(scene):
    """The startup file's Cube as Blender made it (its name, an unedited 8-vertex cube of edge 2
    at the origin, unturned and unscaled), or None: imported data lies behind or around it, and
    this engine draws meshes."""
    obj = scene.objects.get("Cube")
    if obj is None or obj.type != "MESH" or obj.sph.is_particles or obj.hide_render or obj.parent is not None:
        return None
    mesh = obj.data
    if mesh.name != "Cube" or len(mesh.vertices) != 8 or len(mesh.polygons) != 6 or obj.modifiers:
        return None
    corners = np.array([v.co for v in mesh.vertices])
    placed = (tuple(obj.location), tuple(obj.rotation_euler), tuple(obj.scale)) == ((0, 0, 0), (0, 0, 0), (1, 1, 1))
    if not (placed and np.allclose(np.abs(corners), 1.0)):
        return None
    return obj


def hide_startup_cube(scene) -> str | None:
    """Hide the startup file's Cube (startup_cube) in the viewport and the render; a note, or None."""
    cube = startup_cube(scene)
    if cube is None:
        return None
    cube.hide_render = True
    cube.hide_set(True)
    return f"hid the startup file's '{cube.name}' (in the viewport and the render)"


def set_frame_rate(scene, rate: float) -> bool:
    """The scene's frame rate (fps / fps_base) set to ``rate`` frames a second; whether it changed."""
    fps = max(1, math.ceil(rate - 1e-6))
    base = fps / rate
    if abs(base - 1.0) < 1e-6:
        base = 1.0
    if scene.render.fps == fps and abs(scene.render.fps_base - base) < 1e-6:
        return False
    scene.render.fps, scene.render.fps_base = fps, base
    return True


def _set_frame_range(scene, objects, frame_rate) -> list:
    """The scene's frame range over the series of ``objects`` and every series the scene held
    before that its render shows (an import beside them keeps their frames; one hidden from
    the render, which the camera does not frame either, sets none); notes."""
    held = shown_in_render(scene, [o for o in series.sequence_objects(scene) if o not in objects])
    bound = [o for o in objects if o.sph_source.is_sequence] + held
    # the particles' frames set the range; a body's files (a static one written before the
    # fluid's first frame) set it only when no particle series came with them
    bound = [o for o in bound if o.sph_source.kind == "PARTICLES"] or bound
    if not bound:
        return []
    ranges = [series.frame_range(o.sph_source) for o in bound]
    scene.frame_start = min(r[0] for r in ranges)
    scene.frame_end = max(r[1] for r in ranges)
    notes = [f"frame range {scene.frame_start} - {scene.frame_end}"]
    if frame_rate is not None and set_frame_rate(scene, frame_rate[0]):
        notes.append(f"frame rate {frame_rate[0]:g} fps ({frame_rate[1]})")
    return notes


def set_up_scene(context, objects, frame_rate: tuple | None = None) -> list:
    """Engine, frame range, camera and sun for the imported ``objects`` (range and camera
    taking in the series and particle objects already in the scene too), and the startup file's
    Cube hidden (it would stand in front of the data); ``frame_rate``: (the series' files per
    simulated second, where it says so), which the scene plays them at (playback in real time,
    and motion blur's velocity per frame is velocity / frame rate). Returns notes."""
    scene, notes = context.scene, []
    scene.render.engine = ENGINE_ID
    hidden = hide_startup_cube(scene)
    if hidden:
        notes.append(hidden)
    notes += _set_frame_range(scene, objects, frame_rate)
    context.view_layer.update()                       # matrix_world of the new objects
    box = data_bounds(list(objects) + [o for o in sph_objects(scene) if o not in objects], notes)
    if box is not None:
        cam = frame_camera(scene, *box, context.collection)
        notes.append(f"camera '{cam.name}' frames the data over all frames")
    if add_sun(scene, context.collection) is not None:
        notes.append("added a sun")
    return notes


def sph_objects(scene):
    """The particle objects of ``scene`` its render shows (Frame SPH Data's, and with the
    series for the frame range the objects Set Up Scene takes in beside an import's)."""
    particles = [o for o in scene.objects if o.type in {"MESH", "POINTCLOUD"} and o.sph.is_particles]
    return shown_in_render(scene, particles)


class SPH_OT_frame_data(bpy.types.Operator):
    """Aim the scene camera (or a new one) so every SPH object, over every frame of its series, is in view"""
    bl_idname = "sph.frame_data"
    bl_label = "Frame SPH Data"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        notes = []
        objects = sph_objects(context.scene)
        box = data_bounds(objects, notes)
        if box is None:
            self.report({"WARNING"}, "No SPH particles in the scene to frame")
            return {"CANCELLED"}
        cam = frame_camera(context.scene, *box, context.collection)
        for note in notes:
            self.report({"INFO"}, note)
        self.report({"INFO"}, f"Camera '{cam.name}' frames {len(objects)} SPH object(s)")
        return {"FINISHED"}


def menu_func(self, context):
    self.layout.operator(SPH_OT_frame_data.bl_idname)


CLASSES = (SPH_OT_frame_data,)
