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
  and a warning is printed; no exception is raised.
* ``series_count`` > 1: several series (e.g. SPlisHSPlasH's one series per fluid model)
  merged into this object, one phase per series (phase value = series index, files tagged
  with ``series``); they share the numbering. A series without a file for a frame
  contributes no particles (with a warning).
* Particles are ordered by their id attribute when the files carry one (``id``, ``Idp``...):
  solvers may reorder particles every step.
* ``frame_start`` is ``scene.frame_start`` at import; ``frame_offset`` shifts the series by
  that many frames, ``frame_step`` advances that many series steps per frame (2 plays every
  other file).

The frame handlers (handlers.py) call ``update_scene`` on every frame change and after a
.blend is opened. When the point count and attribute layout stay the same, positions and
attributes are overwritten in place (particle_object.write_frame). Decoded frames come
through the cache of ``readers.frames`` (LRU, 2 GiB and 4 frames per series) so stepping back
does not read files again; after each frame change the next frame's files are read ahead in a
background thread.
"""
from __future__ import annotations

import os

import bpy

from ..kernels.particles import ParticleDataError, merge_particles, printable
from ..readers import frames
from .particle_object import write_frame
from .phases import scan_phases
from .preferences import apply_import_budget


def absolute_path(path) -> str:
    """A file path as stored and read: Blender's ``//`` (relative to the .blend) resolved,
    absolute and normalised."""
    return os.path.normpath(os.path.abspath(bpy.path.abspath(os.fspath(path))))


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


def make_paths_relative(objects, blend_path: str) -> int:
    """Store every source path relative to the .blend being saved at ``blend_path`` ('//'),
    as Blender does for images, so a project folder can be moved; paths that cannot be
    relative (another drive) stay absolute. Returns how many paths changed."""
    start = os.path.dirname(os.path.abspath(blend_path))
    changed = 0
    for obj in objects:
        seq = getattr(obj, "sph_source", None)
        if seq is None or getattr(obj, "library", None) is not None:
            continue
        for f in seq.files:
            if not f.path:
                continue
            try:
                relative = bpy.path.relpath(absolute_path(f.path), start=start)
            except ValueError:
                continue
            if relative != f.path:
                f.path = relative
                changed += 1
    return changed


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
    for f in seq.files:
        if f.number == number:
            found.setdefault(f.series, absolute_path(f.path))
    return [found.get(s) for s in range(seq.series_count)], number


def frame_range(seq) -> tuple[int, int]:
    """Scene frames of the first and the last series step."""
    n = series_length(seq)
    start = seq.frame_start + seq.frame_offset
    return start, start + max(0, -(-(n - 1) // max(1, seq.frame_step)))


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
    paths, number = files_for_frame(seq, frame)
    if not force and ";".join(p or "" for p in paths) == seq.loaded_path and number == seq.loaded_number:
        _read_ahead(seq, frame + max(1, step))         # an animation render starting here needs it
        return None
    if seq.is_surface:
        return _update_surface(obj, frame, paths[0], number)
    data, problems, loaded = _load(obj, paths, number)
    try:
        write_frame(obj.data, data)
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
    _read_ahead(seq, frame + max(1, step))
    return warning


def _update_surface(obj, frame: int, path, number) -> str | None:
    """A surface series (a solver's moving rigid body, readers/surfaces.read_mesh): the
    object's mesh becomes the triangles of ``frame``'s file; a gap or a bad file leaves it
    empty, with the warning printed and returned."""
    from ..readers.surfaces import read_mesh
    seq, mesh, problem = obj.sph_source, obj.data, None
    try:
        if path is None:
            raise ParticleDataError(f"no file numbered {number} (gap)")
        points, triangles, _ = read_mesh(path)
        mesh.clear_geometry()
        mesh.from_pydata(points.tolist(), [], triangles.tolist())
        mesh.update()
    except Exception as exc:  # noqa: BLE001 - a frame change must never raise
        problem = str(exc)
        mesh.clear_geometry()
        path = None
    seq.loaded_path, seq.loaded_number = path or "", number
    if problem is None:
        return None
    warning = f"SPH sequence '{obj.name}': frame {frame}: {problem}; empty frame"
    print(printable(f"Warning: {warning}"))
    return warning


def _read_ahead(seq, frame: int):
    """Start reading the files of ``frame`` in the background (readers/frames.py prefetch)."""
    if seq.is_surface:                              # small files, read on the frame change
        return
    for path in files_for_frame(seq, frame)[0]:
        frames.prefetch(path, seq.read_phase)


def sequence_objects(scene):
    return [o for o in scene.objects
            if o.type == "MESH" and getattr(o, "sph_source", None) is not None and o.sph_source.is_sequence]


def update_scene(scene, force: bool = False) -> list:
    """Bring every sequence object of ``scene`` to ``scene.frame_current``; the warnings. The
    frame cache keeps FRAMES_PER_SERIES entries per series shown."""
    warnings = []
    objects = sequence_objects(scene)
    if objects:
        apply_import_budget(bpy.context)
    frames.set_cache_limit(frames=frames.FRAMES_PER_SERIES * max(1, sum(o.sph_source.series_count for o in objects)))
    for obj in objects:
        try:
            w = update_object(obj, scene.frame_current, force, step=scene.frame_step)
        except Exception as exc:  # noqa: BLE001 - never break a frame change
            w = f"SPH sequence '{obj.name}': {exc}"
            print(printable(f"Warning: {w}"))
        if w:
            warnings.append(w)
    return warnings
