"""Particle objects bound to files: which file (one per series) a scene frame shows, and
loading it into the object's mesh.

Binding (``Object.sph_source``, properties.py, saved in the .blend):

* ``files``: the source files (path + the number in the file name), sorted by number.
* ``is_sequence``: the object follows the scene frame. The file shown at scene frame ``f``
  is the series step ``k = (f - frame_start - frame_offset) * frame_step`` (0 = first file),
  i.e. the file numbered ``first + k * number_step`` (``number_step`` is the spacing of the
  numbers in the names, e.g. 10 for ``out_0, out_10, ...``). Before the first step the first
  file is shown, after the last the last one (held). A step whose file is absent (a gap in
  the numbering, a deleted or unreadable file) is an *empty frame*: the mesh has zero points
  and a warning is printed; no exception is raised. A file that is listed but cannot be read
  (deleted, cut short, a disk not mounted) is also recorded (``unread_files``): a final render
  fails such a frame (render_engine/final.py) instead of writing a blank image that an
  animation or the farm would count as done.
* ``series_count`` > 1: several series (e.g. SPlisHSPlasH's one series per fluid model)
  merged into this object, one phase per series (phase value = series index, files tagged
  with ``series``); they share the numbering. A series without a file for a frame
  contributes no particles (with a warning).
* Particles are ordered by their id attribute when the files carry one (``id``, ``Idp``...):
  solvers may reorder particles every step.
* ``frame_start`` is ``scene.frame_start`` at import; ``frame_offset`` shifts the series by
  that many frames, ``frame_step`` advances that many series steps per frame (2 plays every
  other file).
* ``kind == "MESH"``: a solver's boundary or rigid body (scene_data/mesh_object.py). A frame
  shows the last file numbered at or before its step's number (before the first: the first),
  never an empty frame: a static body written once holds for every frame, a body written every
  n-th step holds in between. The importer sets ``frame_offset`` so that a body's file numbered
  k shows at the frame of the particle file numbered k.

The frame handlers (handlers.py) call ``update_scene`` on every frame change and after a
.blend is opened. When the point count and attribute layout stay the same, positions and
attributes are overwritten in place (particle_object.write_frame). Decoded frames come
through the cache of ``readers.frames`` (LRU, 2 GiB and 4 frames per series) so stepping back
does not read files again; after each frame change the next frame's files are read ahead in a
background thread.
"""
from __future__ import annotations

import os
from contextlib import contextmanager

import bpy
import numpy as np

from ..kernels.particles import ParticleDataError, merge_particles, printable
from ..readers import frames
from ..readers import meshes as mesh_files
from . import mesh_object
from .particle_object import write_frame
from .phases import scan_phases
from .preferences import apply_import_budget


_quiet_writes = 0     # > 0 while an import or a migration writes a binding's fields


@contextmanager
def binding_writes():
    """Writes of a binding's frame fields that load nothing (an import, a migration): the code
    making them loads the frame once when it is done."""
    global _quiet_writes
    _quiet_writes += 1
    try:
        yield
    finally:
        _quiet_writes -= 1


def binding_changed(seq, context):
    """The update of a binding's frame fields (Start Frame, Frame Offset, Frame Step, Number
    Step, Time Series): the object shows the file of the current frame at once, not at the next
    frame change (the mesh, the viewport and the panel's Now: line kept the old file)."""
    target = _edited_binding(seq, context)
    if target is not None:
        update_object(target[0], target[1].frame_current, step=max(1, target[1].frame_step))


def _edited_binding(seq, context):
    """(object, scene) whose binding a UI or script edit changed, None where nothing is to be
    loaded (an import or a migration writing quietly, no scene, a linked object)."""
    obj = seq.id_data
    scene = getattr(context, "scene", None)
    if _quiet_writes or scene is None or not isinstance(obj, bpy.types.Object) or obj.library is not None:
        return None
    return obj, scene


def frame_support(per_file: bool, data, support: float) -> float:
    """The support radius a series frame renders with: its file's own where Support From Each
    File is on and the file gives one (in single precision, as the property stores it: the
    grids built ahead must see what the frame's export reads), else the object's ``support``."""
    if per_file and data is not None and data.support_radius:
        return float(np.float32(data.support_radius))
    return support


def support_per_file_changed(seq, context):
    """Support From Each File turned on: the current frame's file gives the support now."""
    target = _edited_binding(seq, context)
    if target is not None and seq.support_per_file:
        update_object(target[0], target[1].frame_current, force=True, step=max(1, target[1].frame_step))


def absolute_path(path, library=None) -> str:
    """A file path as stored and read: Blender's ``//`` (relative to the .blend, or to the
    ``library`` file a linked object's path was saved in) resolved, absolute and normalised."""
    return os.path.normpath(os.path.abspath(bpy.path.abspath(os.fspath(path), library=library)))


def _library(seq):
    """The library a binding's paths are relative to: its object's, None for a local one."""
    return getattr(seq.id_data, "library", None)


def rebase_appended(import_context):
    """Appended objects' relative source paths ('//', relative to the .blend they came from)
    made to point where they did: relative to this file, or absolute while it is unsaved.
    Blender rebases its own paths on append, not an add-on's; linked objects keep theirs
    (resolved against their library)."""
    if "LINK" in import_context.options:
        return
    here = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else None
    for item in import_context.import_items:
        obj, library = item.id, item.source_library
        if (item.id_type != "OBJECT" or obj is None or obj.library is not None or library is None
                or item.append_action not in ("MAKE_LOCAL", "COPY_LOCAL")):
            continue
        source = os.path.dirname(os.path.abspath(bpy.path.abspath(library.filepath)))
        for f in obj.sph_source.files:
            if f.path.startswith("//"):
                target = os.path.normpath(os.path.join(source, f.path[2:]))
                f.path = (_relative_to(target, here) if here else None) or target


def _relative_to(path: str, folder: str) -> str | None:
    """``path`` relative to ``folder`` as a .blend there stores it ('//'), None where it cannot
    be (another drive)."""
    try:
        return bpy.path.relpath(path, start=folder)
    except ValueError:
        return None


def series_length(seq) -> int:
    """Number of series steps from the first to the last file (gaps included)."""
    if not seq.files:
        return 0
    numbers = [f.number for f in seq.files]
    return (max(numbers) - min(numbers)) // max(1, seq.number_step) + 1


def missing_steps(seq) -> tuple[int, int]:
    """(series steps with no file at all: empty frames, steps where only some of the series
    have a file), counted per step, whatever the number of series."""
    if not seq.files:
        return 0, 0
    first, step = min(f.number for f in seq.files), max(1, seq.number_step)
    series_at = {}
    for f in seq.files:
        if (f.number - first) % step == 0:
            series_at.setdefault(f.number, set()).add(f.series)
    partial = sum(1 for present in series_at.values() if len(present) < seq.series_count)
    return series_length(seq) - len(series_at), partial


def rebase_paths(objects, blend_path: str, make_relative: bool) -> list:
    """Store the source paths for the .blend being written at ``blend_path``, as Blender remaps
    its own: a relative path ('//', resolved against the file open now) relative to the new
    file's folder, and, with ``make_relative`` (the *Default Relative Paths* preference), an
    absolute one too, so a project folder can be moved; paths that cannot be relative (another
    drive) stay absolute. Linked objects' paths are their library's. Returns
    [(object name, file index, the path before)] for restore_paths."""
    start = os.path.dirname(os.path.abspath(blend_path))
    before = []
    for obj in objects:
        seq = getattr(obj, "sph_source", None)
        if seq is None or getattr(obj, "library", None) is not None:
            continue
        for i, f in enumerate(seq.files):
            if not f.path or not (make_relative or f.path.startswith("//")):
                continue
            relative = _relative_to(absolute_path(f.path), start)
            if relative is not None and relative != f.path:
                before.append((obj.name, i, f.path))
                f.path = relative
    return before


def restore_paths(objects, before: list):
    """Put back the paths rebase_paths changed (a copy was saved: the open file stays where it is)."""
    for name, i, path in before:
        obj = objects.get(name)
        seq = getattr(obj, "sph_source", None) if obj is not None else None
        if seq is not None and i < len(seq.files):
            seq.files[i].path = path


def files_for_frame(seq, frame: int) -> tuple[list, int]:
    """``([path or None, one per series], file number)`` shown at scene ``frame``; None where
    a series has no file with that number (a gap)."""
    n = series_length(seq)
    if n == 0:
        return [None] * seq.series_count, 0
    k = (frame - seq.frame_start - seq.frame_offset) * seq.frame_step
    k = min(max(k, 0), n - 1)
    number = min(f.number for f in seq.files) + k * seq.number_step
    found = {}
    library = _library(seq)
    for f in seq.files:
        if f.number == number:
            found.setdefault(f.series, absolute_path(f.path, library))
    return [found.get(s) for s in range(seq.series_count)], number


def mesh_file_for_frame(seq, frame: int):
    """(the file entry a mesh binding shows at scene ``frame`` or None, its number): the last
    file numbered at or before the step's number, else the first (see the module docstring)."""
    if not seq.files:
        return None, 0
    first = min(f.number for f in seq.files)
    if seq.is_sequence:
        wanted = first + (frame - seq.frame_start - seq.frame_offset) * seq.frame_step * max(1, seq.number_step)
    else:
        wanted = first
    at_or_before = [f for f in seq.files if f.number <= wanted]
    entry = max(at_or_before, key=lambda f: f.number) if at_or_before else min(seq.files, key=lambda f: f.number)
    return entry, entry.number


# Objects whose files of the frame they show could not be read, by name: ((loaded_path,
# loaded_number) when recorded, the problem). Kept beside the binding, not in it: a .blend
# saved with one would carry a stale problem into the next session.
_unread: dict[str, tuple[tuple, str]] = {}


def _record_unread(obj, problem: str | None):
    seq = obj.sph_source
    if problem:
        _unread[obj.name] = ((seq.loaded_path, seq.loaded_number), problem)
    else:
        _unread.pop(obj.name, None)


def unread_files(obj) -> str | None:
    """The problem of the file(s) ``obj`` shows at its frame that are listed but could not be
    read (not a gap of the numbering), or None."""
    seq = getattr(obj, "sph_source", None)
    record = _unread.get(obj.name)
    if seq is None or record is None or record[0] != (seq.loaded_path, seq.loaded_number):
        return None
    return record[1]


def update_mesh_object(obj, frame: int, force: bool = False) -> str | None:
    """Show the file of ``frame`` in a mesh binding's object; the problem (printed) or None."""
    seq = obj.sph_source
    entry, number = mesh_file_for_frame(seq, frame)
    path = absolute_path(entry.path, _library(seq)) if entry is not None else ""
    if not force and path == seq.loaded_path and number == seq.loaded_number:
        return None
    problem = mesh_object.show_file(obj, entry, path or None)
    seq.loaded_path, seq.loaded_number = ("" if problem else path), number
    if problem:
        problem = f"SPH mesh '{obj.name}': frame {frame}: {problem}; the mesh is empty"
        print(printable(f"Warning: {problem}"))
    _record_unread(obj, problem if entry is not None else None)
    return problem


def _mesh_points(entry, path: str, origin):
    """(V, 3) float32 points of a bound mesh file (its kept mesh, or the file read about
    ``origin``, the object's), or None where it cannot be read."""
    if entry is not None and entry.mesh is not None:
        points = np.empty(3 * len(entry.mesh.vertices), np.float32)
        entry.mesh.vertices.foreach_get("co", points)
        return points.reshape(-1, 3)
    try:
        return np.asarray(mesh_files.load_mesh(path, origin).vertices, np.float32) if path else None
    except ParticleDataError:
        return None


def mesh_motion(obj, frame: int, n_vertices: int):
    """A mesh binding's points' motion over one scene frame (V, 3, object units) at ``frame``:
    from the files its neighbour frames show (the central difference, or the one side that
    has a file of its own), for motion blur; None where the object is no moving body, or where
    the neighbours' points are not ``n_vertices`` (the frame's, as the render reads it)."""
    seq = getattr(obj, "sph_source", None)
    if seq is None or seq.kind != "MESH" or not seq.is_sequence or not seq.files:
        return None
    here, number = mesh_file_for_frame(seq, frame)
    points = {}
    for step in (-1, 1):
        entry, n = mesh_file_for_frame(seq, frame + step)
        if entry is not None and n != number:
            p = _mesh_points(entry, absolute_path(entry.path), seq.origin)
            if p is not None and len(p) == n_vertices:
                points[step] = p
    if not points:
        return None
    if len(points) == 2:
        return (points[1] - points[-1]) / 2.0
    current = _mesh_points(here, absolute_path(here.path), seq.origin) if here is not None else None
    if current is None or len(current) != n_vertices:
        return None
    step, p = next(iter(points.items()))
    return (p - current) * step


def frame_range(seq) -> tuple[int, int]:
    """Scene frames of the first and the last series step."""
    n = series_length(seq)
    start = seq.frame_start + seq.frame_offset
    return start, start + max(0, -(-(n - 1) // max(1, seq.frame_step)))


# (object, its series' first file, reader warning without its file's path) already printed:
# what a solver writes into every frame (Phantom's sink particles, a wide range of smoothing
# lengths) is said once, at the first frame that has it, not once per frame of an animation
_said: set = set()
_SAID_MAX = 10_000


def _first_time(key: tuple) -> bool:
    if key in _said:
        return False
    if len(_said) >= _SAID_MAX:
        _said.clear()
    _said.add(key)
    return True


def _load(obj, paths, number):
    """The particles of one frame (series merged, one phase each) or None, the problems,
    and the paths that loaded ('' for the others)."""
    seq = obj.sph_source
    parts, values, problems, loaded = [], [], [], []
    for s, path in enumerate(paths):
        label = f"series {s}: " if seq.series_count > 1 else ""
        loaded.append("")
        if path is None:
            problems.append(f"{label}no file numbered {number} (gap)")
            continue
        reader_warnings = []
        try:
            parts.append(frames.load_frame(path, seq.read_phase, warnings=reader_warnings))
        except ParticleDataError as exc:
            problems.append(f"{label}{exc}")
            continue
        values.append(s)
        loaded[-1] = path
        for w in reader_warnings:
            if _first_time((obj.name, seq.files[0].path if len(seq.files) else "", w.replace(path, ""))):
                print(printable(f"Warning: SPH sequence '{obj.name}': {w}"))
    if seq.series_count == 1 or not parts:
        return (parts[0] if parts else None), problems, loaded
    data = merge_particles(parts, phase_values=values)
    if obj.sph.phase_attribute != data.phase_attribute:
        obj.sph.phase_attribute = data.phase_attribute
    return data, problems, loaded


def update_object(obj, frame: int, force: bool = False, step: int = 1) -> str | None:
    """Load the file(s) of ``frame`` into a sequence object's mesh and start reading those of
    ``frame + step`` (the scene's Frame Step: the frame an animation render or playback shows
    next). Never raises for a missing or bad file: that series is empty, the warning is
    printed and returned."""
    seq = obj.sph_source
    if not seq.is_sequence or obj.type != "MESH" or obj.data is None:
        return None
    if obj.data.library is not None:
        return _linked_warning(obj)
    if seq.kind == "MESH":
        return update_mesh_object(obj, frame, force)
    paths, number = files_for_frame(seq, frame)
    if not force and ";".join(p or "" for p in paths) == seq.loaded_path and number == seq.loaded_number:
        _read_ahead(seq, frame + max(1, step))         # an animation render starting here needs it
        return None
    data, problems, loaded = _load(obj, paths, number)
    support = frame_support(seq.support_per_file, data, obj.sph.support_radius)
    if support != obj.sph.support_radius:
        obj.sph.support_radius = support                      # this file's own h
    try:
        write_frame(obj.data, data, origin=seq.origin)       # every frame about the first file's origin
    except Exception as exc:  # noqa: BLE001 - a frame change must never raise
        problems.append(f"cannot write the mesh: {exc}")
        obj.data.clear_geometry()
        data, loaded = None, [""] * len(paths)
    scan_phases(obj)                        # the panel shows this frame's phases without reading them
    seq.loaded_path, seq.loaded_number = ";".join(loaded), number
    warning = None
    if problems:
        warning = (f"SPH sequence '{obj.name}': frame {frame}: " + "; ".join(problems)
                   + ("; empty frame" if data is None else "; those series are empty"))
        print(printable(f"Warning: {warning}"))
    _record_unread(obj, warning if any(path and not got for path, got in zip(paths, loaded)) else None)
    _read_ahead(seq, frame + max(1, step))
    return warning


_warned_linked: set = set()


def _linked_warning(obj) -> str:
    """A series whose mesh is linked from another .blend cannot be given this frame's points
    (Blender drops writes to linked data without a word): it stays at the frame it was saved
    with. Said once per object and library."""
    library = obj.data.library
    warning = (f"SPH sequence '{obj.name}': its mesh is linked from {library.filepath}, which cannot be "
               "changed here, so it keeps the frame it was saved with; append the object instead (File > "
               "Append: its files are then found from this file) to follow the frames")
    key = (obj.name, library.filepath)
    if key not in _warned_linked:
        _warned_linked.add(key)
        print(printable(f"Warning: {warning}"))
    return warning


def _read_ahead(seq, frame: int):
    """Start reading the files of ``frame`` in the background (readers/frames.py prefetch)."""
    for path in files_for_frame(seq, frame)[0]:
        frames.prefetch(path, seq.read_phase)


def sequence_objects(scene):
    return [o for o in scene.objects
            if o.type == "MESH" and getattr(o, "sph_source", None) is not None and o.sph_source.is_sequence]


# frame changes while a render evaluates the camera at the shutter's subframes leave the
# sequence objects at the frame being rendered (holding_frame)
_held = [0]


@contextmanager
def holding_frame():
    """Within it, frame changes leave every sequence object as it is: a motion-blurred render
    evaluates the scene at the shutter's open and close (RenderEngine.frame_set), and the
    frame's own particles (moved by their velocities) are what it renders."""
    _held[0] += 1
    try:
        yield
    finally:
        _held[0] -= 1


def update_scene(scene, force: bool = False) -> list:
    """Bring every sequence object of ``scene`` to ``scene.frame_current``; the warnings. The
    frame cache keeps FRAMES_PER_SERIES entries per series shown. Nothing while a render holds
    its frame (holding_frame), unless forced."""
    if _held[0] and not force:
        return []
    warnings = []
    objects = sequence_objects(scene)
    if objects:
        apply_import_budget(bpy.context)
    frames.set_cache_limit(frames=frames.FRAMES_PER_SERIES * max(1, sum(o.sph_source.series_count for o in objects
                                                                        if o.sph_source.kind == "PARTICLES")))
    for obj in objects:
        try:
            w = update_object(obj, scene.frame_current, force, step=scene.frame_step)
        except Exception as exc:  # noqa: BLE001 - never break a frame change
            w = f"SPH sequence '{obj.name}': {exc}"
            print(printable(f"Warning: {w}"))
        if w:
            warnings.append(w)
    return warnings
