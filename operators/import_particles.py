"""File > Import > SPH Particles: ``bpy.ops.sph.import_particles`` and drag-and-drop.

The operator is a thin wrapper over :func:`import_particles`, which scripts and tests call::

    from sph_stochastic.operators.import_particles import import_particles
    obj = import_particles(bpy.context, ["out/Part_0000.vtk"])        # the whole series

What becomes what:

* one file of a numbered series (or several files of it) with ``as_sequence=True``: one
  object bound to the whole series, first file at ``scene.frame_start``, one file per frame
  (see ``scene_data/series.py`` for offset, step, gaps and the frame cache);
* several files that are not one series and ``phase_attribute="PER_FILE"``: one object, one
  phase per file (int attribute ``phase``, values 0, 1, ... in the order given, phase names
  = file names);
* otherwise one object per file (a list is returned when there are several).

With ``as_sequence=True`` every selected file that has numbered siblings brings in its whole
series (PER_FILE then means no phase attribute for that series); ``as_sequence=False``
imports exactly the selected files.

Options: ``phase_attribute`` "AUTO" (guess from the attribute names), "NONE" (one phase),
"PER_FILE" or an attribute name; ``support_radius`` 0 = what the file or the solver's
scene/case file says, else the support that reproduces the file's densities, else the solver's
spacing rule (``readers.guess_scales``; ``obj.sph.support_source`` says which), > 0 = that
value, in file units; ``scale`` and ``up_axis`` go into the object's transform ("AUTO": Y for
BGEO and Y-up solvers' output, readers/solvers.py; the points keep the file's coordinates and
the support radius is in the same, local, units); ``set_up_scene`` (the operator's default)
switches to SPH Stochastic, sets the frame range and frames the data (operators/scene_setup.py).

Density scale, mass and density: ``object.sph.density_scale`` and the Mass and Density
Attributes are set from ``readers.guess_scales`` (1 / an estimate of the bulk density, so that
"Absorption 1" means 1 per unit length inside the bulk); a file with density but no mass gets
``object.sph.particle_volume`` and each phase a Rest Density (masses = volume x the phase's
rest density, as the solver made them: its scene file's density0, else the phase's median
density, from a series' later frames where its first has no valid one). Every particle keeps
its own file density, also in an object that merges several series. Each phase gets a look of
its own (kernels/looks.py import_look).

Solver meshes (``import_meshes``, on by default): files that hold surface cells (VTK legacy,
VTU, VTP of triangles, quads, polygons) or are STL, OBJ or PLY meshes become mesh objects, not
particles (readers/meshes.py tells them apart; scene_data/mesh_object.py makes them), with the
up axis of the particles they came with (their own solver's, or the chosen one, when imported
alone; OBJ alone: Y up, its convention). Importing particles also brings the meshes the solver
wrote beside them (SPlisHSPlasH's ``<out>/vtk/rb_data_<body>_<frame>.vtk``); a folder in
``paths`` brings all its particles and meshes (SPlisHSPlasH's ``<out>``: its ``vtk`` or
``partio`` folder). A mesh series is bound like a particle series, its file numbered k at the
frame of the particle file numbered k; a static body's single file holds for every frame.
Selected mesh files are imported whatever the option.

Source files are stored on the object (``obj.sph_source.files``). Every bad input (missing
file, empty folder, 0 bytes, wrong magic, truncated, NaN positions, a mesh's corners outside
its points: any ParticleDataError) cancels the import with an error report and leaves
``bpy.data`` as it was.
"""
from __future__ import annotations

import bisect
import math
import os
import re
from dataclasses import replace

import bpy
import numpy as np
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       StringProperty)
from bpy_extras.io_utils import ImportHelper

from ..kernels.particles import ParticleDataError, merge_particles, positions_about, printable
from ..readers import SUPPORTED_EXTENSIONS, Scales, complete_rest_densities, frames, guess_scales, split_extension
from ..readers import meshes, phantom, pvd
from ..readers.sequence import FileSequence, frame_number, frame_numbers, spread
from ..readers.sequence import find_sequence as find_any_sequence
from ..readers.solvers import RigidBody, recognise, splishsplash_body
from ..scene_data import mesh_object, series
from ..scene_data.looks import CONTAINER_SHARE, apply_import_looks, cut_away_containers, share_inside
from ..scene_data.particle_object import create_particle_object
from ..scene_data.phases import distinct_values
from ..scene_data.preferences import apply_import_budget
from ..readers.support import UnusableSupport
from ..versioning import SOURCE_VERSION
from . import scene_setup

# Phantom names its dumps without an extension (readers/phantom.py)
FILTER_GLOB = ";".join([*(f"*{e}" for e in meshes.ALL_EXTENSIONS), f"*{pvd.EXTENSION}", phantom.FILE_GLOB])
# what a drop may end in: Blender's FileHandler matches a file's last extension only (.gz of
# .bgeo.gz; a .gz of something else is refused by the import, naming the file), and a ParaView
# collection stands for the files it lists
DROP_EXTENSIONS = tuple(sorted({os.path.splitext(e)[1] or e for e in (*SUPPORTED_EXTENSIONS, pvd.EXTENSION)}))
# the kind of a mesh group that is GPUSPH's walls (readers/meshes.py GPUSPH_PLANES)
PLANES = "PLANES"
# file numbers are stored in 32-bit properties
MAX_FILE_NUMBER = 2**31 - 1
# series frames read to estimate the support radius when the first holds fewer than two
# particles (an emitter's first frames)
SCALE_SCAN_FRAMES = 10

# ---------------------------------------------------------------------------------------
# planning and reading (no Blender data is touched until everything has been read)

def _group_paths(paths, as_sequence: bool, phase_option: str):
    """[(kind, files)] with kind SEQUENCE (a FileSequence), MERGED or SINGLE."""
    from ..readers import find_sequence
    groups, singles, covered = [], [], set()
    for p in paths:
        if p in covered:
            continue
        if as_sequence:
            seq = find_sequence(p)                  # raises for a missing file / a directory
            if len(seq) > 1:
                groups.append(("SEQUENCE", seq))
                covered.update(seq)
                continue
        singles.append(p)
    if phase_option == "PER_FILE" and len(singles) > 1:
        groups.append(("MERGED", singles))
    else:
        groups += [("SINGLE", [p]) for p in singles]
    return groups


def _read(path, read_phase, warnings):
    result = frames.decode(path, read_phase, warnings)
    return result.data, dict(result.phase_names), result.metadata


#: files of a series besides its first whose phases an import reads (evenly spread, the last
#: included; through the frame cache, which the framing then reads): a phase that appears
#: only later (a fluid poured in, a body that enters) gets its row and its look
PHASE_SCAN_FILES = 4


def _series_phases(files, read_phase, data, names: dict):
    """(the phase values of the series' sampled files that its first file lacks, each with
    the file it first shows in; the names their readers give them)."""
    if data.phase_attribute is None or len(files) < 2:
        return {}, names
    have = set(distinct_values(data.phases()))
    later, names = {}, dict(names)
    for i in spread(len(files), PHASE_SCAN_FILES + 1)[1:]:
        try:
            result = frames.decode(files[i], read_phase, [])
        except (ParticleDataError, OSError, MemoryError):
            continue                                   # said when its frame is shown
        frames.cache_put(files[i], read_phase, result.data)
        if result.data.phase_attribute != data.phase_attribute:
            continue
        for value in distinct_values(result.data.phases()):
            if value not in have and value not in later:
                later[value] = os.path.basename(files[i])
        names = {**result.phase_names, **names}
    return later, names


def _merge(paths, warnings):
    """One ParticleData from several files, phase = the file's index."""
    read = [_read(p, "NONE", warnings) for p in paths]
    names = {i: os.path.basename(p) for i, p in enumerate(paths)}
    return merge_particles([r[0] for r in read], warnings=warnings), names, read[0][2]


def _object_name(kind, files):
    if kind == "MERGED":
        return "SPH Particles"
    stem = split_extension(os.path.basename(files[0]), SUPPORTED_EXTENSIONS)[0]
    if kind == "SEQUENCE":                   # Part_0042 -> Part
        stem = re.sub(r"\d+(\D*)$", r"\1", stem).strip(" _-.") or stem
    return printable(stem) or "SPH Particles"      # Blender names must be valid UTF-8


def _multi_series_plan(series_plans, warnings):
    """Several series selected together -> one object, one phase per series."""
    firsts = [frames.load_frame(p["files"][0][0], "NONE") for p in series_plans]
    data = merge_particles(firsts, warnings=warnings)
    names = {i: p["name"] for i, p in enumerate(series_plans)}
    entries = [(path, number, s) for s, p in enumerate(series_plans) for path, number in p["files"]]
    steps = [p["number_step"] for p in series_plans]
    widest = max(series_plans, key=lambda p: p["support"] or 0.0)     # None: too few particles
    # the series' own density attribute, when they all have one of the same name (the merge
    # keeps attributes every series has), even where a series has no valid value yet: masses
    # = particle volume x each series' rest density (one volume: the solvers share the particle
    # radius among their fluids)
    densities = {p["density"] for p in series_plans}
    density = densities.pop() if len(densities) == 1 and not any(p["mass"] for p in series_plans) else ""
    volumes = [p["particle_volume"] for p in series_plans if p["particle_volume"] > 0]
    rest = {s: p["rest"][0] for s, p in enumerate(series_plans) if 0 in p["rest"]}
    return dict(kind="MULTISERIES", files=entries, data=data, phase_names=names, support=widest["support"],
                support_source=widest["support_source"], density_scale=series_plans[0]["density_scale"],
                mass="", density=density if density in data.attributes else "",
                particle_volume=float(np.median(volumes)) if density and volumes else 0.0,
                rest=rest if density else {}, rest_source="; ".join(
                    f"{names[s]}: {p['rest_source']}" for s, p in enumerate(series_plans) if p["rest_source"]),
                read_phase="NONE", number_step=int(np.gcd.reduce(steps)), name=" + ".join(names.values()),
                series_count=len(series_plans), up=widest["up"], frame_rate=widest["frame_rate"],
                file_numbers=series_plans[0]["file_numbers"])


def _plan(paths, phase_attribute, support_radius, as_sequence, warnings, scanned=frozenset()):
    plans = _plan_groups(paths, phase_attribute, support_radius, as_sequence, warnings, scanned)
    sequences = [p for p in plans if p["kind"] == "SEQUENCE"]
    # several series of files without their own phase attribute (one per fluid model):
    # one multi-phase time series, one phase per series
    if len(sequences) > 1 and (phase_attribute == "PER_FILE" or
                               (phase_attribute == "AUTO" and all(p["data"].phase_attribute is None for p in sequences))):
        plans = [p for p in plans if p["kind"] != "SEQUENCE"] + [_multi_series_plan(sequences, warnings)]
    return plans


def _plan_groups(paths, phase_attribute, support_radius, as_sequence, warnings, scanned=frozenset()):
    """One plan per series (or file, or merged set). A series a folder's scan found
    (``scanned``) that does not read as particles (PySPH's profile_info.csv beside its output)
    is left out with a warning, as long as another is read."""
    plans, left_out = [], []
    for kind, files in _group_paths(paths, as_sequence, phase_attribute):
        read_phase = "NONE" if phase_attribute == "PER_FILE" else phase_attribute
        if kind == "SEQUENCE":
            _check_numbers(files)
        try:
            if kind == "MERGED":
                data, names, metadata = _merge(files, warnings)
            else:
                data, names, metadata = _read(files[0], read_phase, warnings)
        except ParticleDataError as exc:
            if files[0] not in scanned:
                raise
            left_out.append(exc)
            continue
        scales = _scales(kind, files, data, support_radius, metadata, read_phase, warnings)
        conventions = scales.conventions
        later = {}
        if kind == "SEQUENCE":
            later, names = _series_phases(files, read_phase, data, names)
            numbers, step = frame_numbers(files.frames)
            ranked = numbers != list(files.frames)
            if ranked:
                warnings.append(_rebound_warning(files, numbers, step))
            entries = list(zip(files, numbers))
        else:
            step, entries, ranked = 1, [(p, i) for i, p in enumerate(files)], False
        # files that carry their own h: each frame gets its own support (series.update_object)
        per_file = kind == "SEQUENCE" and bool(data.support_radius) and scales.support_radius == data.support_radius
        plans.append(dict(kind=kind, files=entries, data=data, phase_names=names, support=scales.support_radius,
                          support_per_file=per_file, later_phases=later,
                          support_source=scales.support_source, density_scale=scales.density_scale,
                          mass=scales.mass_attribute, density=scales.density_attribute,
                          particle_volume=scales.particle_volume, read_phase=read_phase,
                          rest=dict(scales.rest_densities or {}), rest_source=scales.rest_source,
                          number_step=max(1, step), name=_object_name(kind, files),
                          up=(conventions.up_axis, conventions.up_reason),
                          frame_rate=_frame_rate(conventions.config) if kind == "SEQUENCE" else None,
                          # the files' own numbers where they are bound to others (the meshes' anchor)
                          file_numbers=list(files.frames) if ranked else None))
    if left_out and not plans:
        raise left_out[0]
    warnings += [f"{exc} (left out of the folder's import)" for exc in left_out]
    return plans


def _rebound_warning(files, numbers, step) -> str:
    """What a series bound to ``numbers`` other than its files' own (frame_numbers) says."""
    if step == 1:                                           # by rank
        return (f"{files[0]}: the series' files are numbered irregularly ("
                f"{', '.join(map(str, files.frames[:4]))}{', ...' if len(files) > 4 else ''}): "
                "one file per frame, in their order")
    moved = [(path, own) for path, own, bound in zip(files, files.frames, numbers) if own != bound]
    return "; ".join(f"{path}: its number {own} is off the series' step of {step}: it gets its own frame, "
                     "next to its neighbour's" for path, own in moved)


def _frame_rate(config):
    """(files per simulated second, where it says so) of the solver's run, or None."""
    if config is None or not config.frame_rate:
        return None
    return config.frame_rate, config.frame_rate_source


def _check_numbers(seq):
    """The series' file numbers must fit the 32-bit properties they are stored in."""
    largest = max(seq.frames)
    if largest > MAX_FILE_NUMBER:
        path = seq[seq.frames.index(largest)]
        raise ParticleDataError(f"{printable(path)}: file number {largest:,} is too large for a time "
                                f"series (at most {MAX_FILE_NUMBER:,}): import the files with Time "
                                "Series off, or renumber them")


def _scales(kind, files, data, support_radius, metadata, read_phase, warnings) -> Scales:
    """guess_scales of the plan's data. With fewer than two particles (an empty file, an
    emitter's first frames) a series' next frames are tried; failing those the object keeps
    the default support radius (None here) and a warning says so."""
    try:
        scales = guess_scales(data, support_radius, metadata, warnings)
    except UnusableSupport:                # an absurd file or setting: nothing is imported
        raise
    except ParticleDataError as exc:
        problem = str(exc)
    else:
        if kind != "SEQUENCE":
            return scales
        later = (frames.load_frame(path, read_phase, warnings=[]) for path in list(files)[1:1 + SCALE_SCAN_FRAMES])
        return complete_rest_densities(scales, data, later)
    if kind == "SEQUENCE":
        for path in list(files)[1:1 + SCALE_SCAN_FRAMES]:
            try:
                return guess_scales(frames.load_frame(path, read_phase, warnings=[]), support_radius, metadata,
                                    warnings)
            except UnusableSupport:
                raise
            except ParticleDataError:
                continue
    warnings.append(f"{problem}: the support radius keeps its default, set it in Object > SPH Particles")
    return Scales(None, 1.0, "", "", support_source="the default (too few particles to estimate one)",
                  conventions=recognise(data.source, metadata, data.attributes))


# ---------------------------------------------------------------------------------------
# solver meshes

def _sort_paths(paths, as_sequence: bool, import_meshes: bool):
    """(particle paths, [(mesh FileSequence, kind)], the particle paths a folder's scan found,
    the probe files left out): folders expanded, each selected file classified (once per
    series), the meshes beside the particles added (``import_meshes``)."""
    particles, groups, kinds, scanned = [], [], {}, set()
    # a ParaView collection (GPUSPH's VTUinp.pvd) stands for the particle files it lists
    listed = {p: pvd.collection_files(p) for p in paths if pvd.is_collection(p)}
    paths = [f for p in paths for f in listed.get(p, [p])]
    from_collection = {f for files in listed.values() for f in files}
    for p in paths:
        if os.path.isdir(p):
            found_particles, found = meshes.folder_contents(p, import_meshes)
            for seq in found_particles:
                particles += [seq[0]] if as_sequence else list(seq)
                scanned.update(seq)
            groups += found
            continue
        # the files of one series are of one kind: classified once (a selection of 200 frames)
        seq = find_any_sequence(p, meshes.ALL_EXTENSIONS) if as_sequence else FileSequence([p], [0])
        if seq[0] not in kinds:
            kinds[seq[0]] = meshes.classify(p)
        kind = kinds[seq[0]]
        if kind == meshes.PROBES:
            groups.append((seq, kind))
        elif kind == meshes.PARTICLES:
            particles.append(p)
        elif p in from_collection:
            # GPUSPH's PLANES.vtu, its walls as planes cut to the domain box all round the
            # fluid: a container (wound to face the fluid, its near walls culled); a
            # collection's other meshes are left to be selected themselves
            if import_meshes and meshes.GPUSPH_PLANES.match(os.path.basename(p)):
                groups.append((FileSequence([p], [0]), PLANES))
            continue
        elif as_sequence:
            groups.append((seq, kind))
        else:
            groups.append((FileSequence([p], [frame_number(p, meshes.ALL_EXTENSIONS) or 0]), kind))
    if import_meshes and particles:
        groups += meshes.meshes_beside(particles)
    unique, seen, probes = [], set(), []
    for files, kind in groups:
        key = tuple(files)
        if kind == meshes.PROBES:
            probes += [f for f in files if f not in probes]
        elif key not in seen:
            seen.add(key)
            unique.append((files, kind))
    return list(dict.fromkeys(particles)), unique, scanned, probes


ZERO = (0.0, 0.0, 0.0)


def _scene_origin(scene):
    """The origin an earlier import of far data stored in ``scene`` (its first object's with
    one), or None: a later import that must be recentred too takes it, so that the two line up."""
    return next((tuple(o.sph_source.origin) for o in scene.objects if any(o.sph_source.origin)), None)


def _import_origin(particle_plans, scene_origin=None):
    """The one origin every object of an import is relative to (so that they line up): the
    scene's (_scene_origin) where this import's data must be recentred too, else the first
    particle plan's that was recentred (kernels/particles.py recentring_origin), (0, 0, 0)
    where none was; None without particles (the meshes' own then, _mesh_origin)."""
    if not particle_plans:
        return None
    own = next((p["data"].origin for p in particle_plans if any(p["data"].origin)), ZERO)
    return scene_origin if scene_origin is not None and any(own) else own


def _rebase(particle_plans, origin):
    """Each plan's first frame relative to ``origin`` (a part recentred about another one, or
    not at all, beside recentred ones): its object stores ``origin`` (_place_origin)."""
    for plan in particle_plans:
        data = plan["data"]
        if data.origin != origin:
            plan["data"] = replace(data, positions=positions_about(data, origin), origin=origin)


def _mesh_origin(groups, origin, scene_origin=None):
    """(the first file's MeshData of each group (None: Blender's importers read it), the
    import's origin): ``origin``, or without particles (None) the first recentred mesh's."""
    read = [meshes.read_mesh(files[0], origin) if kind in (meshes.MESH, PLANES) else None for files, kind in groups]
    if origin is None:
        origin = next((d.origin for d in read if d is not None and any(d.origin)), ZERO)
        origin = scene_origin if scene_origin is not None and any(origin) else origin
        read = [d if d is None or d.origin == origin else meshes.read_mesh(d.source, origin) for d in read]
    return read, origin


def _mesh_plans(groups, particle_plans, origin, scene_origin=None):
    """One plan per mesh series, its first file read (a bad VTK mesh stops the import here,
    before anything is made) relative to the import's ``origin`` (_import_origin); anchored to
    the first particle plan's numbering and up axis."""
    anchor = particle_plans[0] if particle_plans else None
    first_files, origin = _mesh_origin(groups, origin, scene_origin)
    plans = []
    for (files, kind), data in zip(groups, first_files):
        paths, numbers = list(files), [int(n) for n in files.frames]
        if anchor is not None and anchor.get("file_numbers"):
            paths, numbers = _on_ranks(paths, numbers, anchor["file_numbers"])
        body, flip = None, False
        if kind == PLANES:
            # wound to face the particles here, so no flip: the container's look only
            held = anchor["data"].positions if anchor is not None else np.zeros((0, 3))
            centre = held.mean(axis=0) if len(held) else 0.0
            data, kind = meshes.facing(data, centre), meshes.MESH
            body, up = RigidBody(-1, is_wall=True, map_invert=True), ("Z", "GPUSPH output is Z-up")
        elif data is not None:
            up = recognise(files[0], data.metadata)
            body = splishsplash_body(files[0], up.config)
            flip = body is not None and body.map_invert          # a scene file's container, wound outward
            up = (up.up_axis, up.up_reason)
            held = anchor["data"].positions if anchor is not None else np.zeros((0, 3))
            if (body is None and len(files) == 1 and len(data.vertices)
                    and share_inside(held, data.vertices.min(axis=0), data.vertices.max(axis=0)) >= CONTAINER_SHARE):
                # no scene file says what it is (the solver ran elsewhere, or another solver): a
                # still mesh whose box holds the particles is their container, wound to face
                # them, its near walls culled, as a scene file's container
                data = meshes.facing(data, held.mean(axis=0))
                body = RigidBody(-1, is_wall=True, map_invert=True)
        elif files[0].lower().endswith(".obj") and recognise(files[0]).config is None:
            up = ("Y", "OBJ files are Y-up (as Blender's OBJ importer assumes)")
        else:
            up = recognise(files[0])
            up = (up.up_axis, up.up_reason)
        step = int(np.gcd.reduce(np.diff(numbers))) if len(numbers) > 1 else 1
        offset = 0
        if anchor is not None:
            up = anchor["up"][0], f"as the particles it came with ({anchor['up'][1]})"
            if anchor["kind"] in ("SEQUENCE", "MULTISERIES"):
                first = min(entry[1] for entry in anchor["files"])
                step = anchor["number_step"]
                offset = (min(numbers) - first) // max(1, step)
        # a body is named without its frame number (rb_data_0_1 -> rb_data_0), as a series is
        series_name = len(files) > 1 or os.path.basename(files[0]).lower().startswith(meshes.SPLISH_MESH_PREFIX)
        name = _object_name("SEQUENCE" if series_name else "SINGLE", list(files))
        plans.append(dict(kind=kind, files=list(zip(paths, numbers)), data=data, name=name, up=up,
                          number_step=max(1, step), frame_offset=offset, body=body, flip=flip, origin=origin))
    return plans


def _on_ranks(paths, numbers, particle_numbers):
    """A mesh series beside particles bound to numbers other than their files' own
    (readers.sequence.frame_numbers: ranks, or a file off the step at an end): each mesh file at
    the frame of the first particle file numbered at or after it, so that a frame shows the last
    mesh file at or before its particle file's number (the last of several there)."""
    bound, step = frame_numbers(particle_numbers)
    bound = bound + [bound[-1] + step]                  # a mesh file after the last particle file
    by_number = {}
    for path, number in zip(paths, numbers):            # sorted by number: the last one stays
        by_number[bound[bisect.bisect_left(particle_numbers, number)]] = path
    kept = sorted(by_number)
    return [by_number[n] for n in kept], kept


def _create_mesh(context, plan, scale, up_axis, notes, created):
    """The mesh object of one mesh plan, bound to its files."""
    entries, origin = plan["files"], plan["origin"]
    if plan["kind"] == meshes.MESH:
        flip = plan["flip"]
        obj = mesh_object.create_mesh_object(context, plan["data"], plan["name"], flip)
        obj.sph_source.flip_winding = flip
        created.append(obj)
        file_meshes = [None] * len(entries)
    else:
        obj = mesh_object.import_with_blender(context, entries[0][0], origin)
        created.append(obj)
        obj.name = plan["name"]
        file_meshes = [obj.data]
        for path, _ in entries[1:]:                      # a moving body: each file's mesh, kept
            other = mesh_object.import_with_blender(context, path, origin)
            file_meshes.append(other.data)
            bpy.data.objects.remove(other)
    obj.scale = (scale, scale, scale)
    axis, reason = plan["up"] if up_axis == "AUTO" else (up_axis, "as chosen")
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0) if axis == "Y" else (0.0, 0.0, 0.0)
    seq = obj.sph_source
    with series.binding_writes():              # its frame is loaded once, below
        seq.version = SOURCE_VERSION
        seq.kind = "MESH"
        seq.origin = origin                    # its later files are read about it (mesh_object.show_file)
        for (path, number), mesh in zip(entries, file_meshes):
            f = seq.files.add()
            f.path, f.number, f.mesh = path, number, mesh
        seq.number_step, seq.frame_offset = plan["number_step"], plan["frame_offset"]
        seq.frame_start = context.scene.frame_start
        seq.is_sequence = len(entries) > 1
    if plan["body"] is not None:
        mesh_object.solver_body_look(obj, plan["body"])
    triangles = sum(len(p.vertices) - 2 for p in obj.data.polygons)
    notes.append(f"{obj.name}: mesh of {triangles:,} triangles ({len(entries)} file(s)); {axis} up ({reason})"
                 + (f"; vertices relative to ({_coordinates(origin)})" if any(origin) else ""))
    if seq.is_sequence:
        series.update_mesh_object(obj, context.scene.frame_current, force=True)
        context.scene.render.use_lock_interface = True      # rendering swaps meshes per frame
    else:
        seq.loaded_path, seq.loaded_number = entries[0][0], entries[0][1]
    return obj


# ---------------------------------------------------------------------------------------
# the function scripts call

UP_AXES = ("AUTO", "Z", "Y")


def import_particles(context, paths, phase_attribute: str = "AUTO", support_radius: float = 0.0,
                     scale: float = 1.0, up_axis: str = "AUTO", as_sequence: bool = True,
                     warnings: list | None = None, set_up_scene: bool = False, notes: list | None = None,
                     import_meshes: bool = True):
    """Import particle files, solver meshes and folders of them; returns the new object (a list
    when several were made: particle objects first, then meshes).

    ``up_axis`` "AUTO" picks Y for BGEO and Y-up solvers' output, else Z (readers/solvers.py);
    ``set_up_scene`` switches the scene to our engine, sets its frame range to the series and
    frames the data with a camera and a sun (operators/scene_setup.py; the operator's default).
    ``import_meshes`` brings the solver's meshes beside the particles (module docstring).
    Raises ParticleDataError (nothing is added to bpy.data then). ``warnings`` receives the
    readers' warnings, ``notes`` what was chosen and why (the operator reports both).
    """
    warnings = [] if warnings is None else warnings
    notes = [] if notes is None else notes
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [series.absolute_path(p) for p in paths if os.fspath(p)]
    paths = list(dict.fromkeys(paths))
    if not paths:
        raise ParticleDataError("no file given")
    if up_axis not in UP_AXES:
        raise ParticleDataError(f"up_axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ParticleDataError(f"scale must be positive, got {scale}")
    phase_attribute = phase_attribute or "AUTO"
    apply_import_budget(context)
    particle_paths, mesh_groups, scanned, probes = _sort_paths(paths, as_sequence, import_meshes)
    if probes:
        notes.append(f"left out {len(probes)} file(s) of GPUSPH's wave gauges ({os.path.basename(probes[0])}"
                     f"{' ...' if len(probes) > 1 else ''}): probes, not particles")
    plans = _plan(particle_paths, phase_attribute, support_radius, as_sequence, warnings,
                  scanned) if particle_paths else []
    earlier = _scene_origin(context.scene)
    origin = _import_origin(plans, earlier)
    _rebase(plans, origin)
    mesh_plans = _mesh_plans(mesh_groups, plans, origin, earlier)

    created, colours = [], [0]
    before = {name: set(getattr(bpy.data, name)) for name in _MADE_BY_IMPORT}
    try:
        for plan in plans:
            _create(context, plan, scale, up_axis, warnings, notes, colours, created)
        notes.extend(cut_away_containers([(obj, plan["data"]) for obj, plan in zip(created, plans)]))
        for plan in mesh_plans:
            _create_mesh(context, plan, scale, up_axis, notes, created)
        if set_up_scene:
            rates = {p["frame_rate"] for p in plans if p.get("frame_rate")}
            notes.extend(scene_setup.set_up_scene(context, created, rates.pop() if len(rates) == 1 else None))
    except BaseException:
        _remove_new(before)
        raise
    return created[0] if len(created) == 1 else created


# what an import adds to bpy.data: objects and their meshes, transfer-function textures, the
# scene set-up's camera and sun, the materials and images Blender's mesh importers read
_MADE_BY_IMPORT = ("objects", "meshes", "textures", "cameras", "lights", "materials", "images")


def _remove_new(before: dict):
    """Remove what an import that failed had added (bpy.data is as it was before)."""
    for name in _MADE_BY_IMPORT:                 # objects first: they use the rest
        collection = getattr(bpy.data, name)
        for block in [b for b in collection if b not in before[name]]:
            collection.remove(block)


def _create(context, plan, scale, up_axis, warnings, notes, colours, created):
    """The object of one plan (phase looks, transform, source files, series binding);
    ``colours[0]``: palette colours the objects before it used."""
    later = plan.get("later_phases", {})
    obj, w = create_particle_object(context, plan["data"], plan["name"], plan["support"],
                                    plan["density_scale"], plan["phase_names"], extra_phases=later)
    if later:
        notes.append(f"{obj.name}: phases {', '.join(map(str, sorted(later)))} appear in later files (first in "
                     f"{later[min(later)]}): their materials are added too")
    created.append(obj)                    # removed again if anything below fails
    warnings.extend(w)
    s = obj.sph
    s.mass_attribute, s.density_attribute = plan["mass"], plan["density"]
    s.support_source = plan["support_source"]
    s.particle_volume = plan["particle_volume"] if plan["density"] and not plan["mass"] else 0.0
    rest = plan["rest"] if s.particle_volume > 0 else {}
    for row in s.phases:
        row.rest_density = rest.get(row.value, 0.0)
    colours[0] += apply_import_looks(obj, plan["data"], colours[0])
    obj.scale = (scale, scale, scale)
    axis, reason = plan["up"] if up_axis == "AUTO" else (up_axis, "as chosen")
    if axis == "Y":
        obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    _place_origin(obj, plan["data"], notes)
    notes.append(f"{obj.name}: {axis} up ({reason}); support radius {s.support_radius:.4g} "
                 f"({s.support_source})" + (f"; masses = particle volume {s.particle_volume:.4g} x rest density "
                                            f"({plan['rest_source'] or 'median density per frame'})"
                                            if s.particle_volume > 0 else ""))
    with series.binding_writes():              # the binding loads its first frame once, below
        _bind_files(context, obj, plan)
    return obj


def _place_origin(obj, data, notes):
    """Points recentred by the reader (float32 could not hold the file's detail so far from
    zero, kernels/particles.py recentring_origin) are relative to ``data.origin``, kept in
    ``sph_source.origin``: the series' later frames are written about the same origin
    (series.update_object). The object stays at the world origin: Blender's transforms and
    the renderer's camera are float32 in world space, so at the file's coordinates the rays
    would lose the detail the points keep (docs/formats.md)."""
    if not any(data.origin):
        return
    obj.sph_source.origin = data.origin
    notes.append(f"{obj.name}: the file's coordinates are far from zero for their detail (float32 keeps "
                 f"{max(abs(c) for c in data.origin) * 2.0 ** -24:.2g} there): the points are stored relative to "
                 f"({_coordinates(data.origin)}), as the meshes imported with them are; shown in Object > "
                 "SPH Particles > Source Files")


def _coordinates(origin) -> str:
    return ", ".join(f"{c:.10g}" for c in origin)


def _bind_files(context, obj, plan):
    seq = obj.sph_source
    seq.version = SOURCE_VERSION
    for entry in plan["files"]:
        f = seq.files.add()
        f.path, f.number = entry[0], int(entry[1])
        f.series = int(entry[2]) if len(entry) > 2 else 0
    seq.read_phase = plan["read_phase"]
    seq.series_count = plan.get("series_count", 1)
    if plan["kind"] == "MULTISERIES":
        seq.number_step = plan["number_step"]
        seq.frame_start = context.scene.frame_start
        seq.is_sequence = True
        series.update_object(obj, context.scene.frame_current, force=True)
        context.scene.render.use_lock_interface = True
    if plan["kind"] == "SEQUENCE":
        first_path, first_number = plan["files"][0][:2]
        frames.cache_put(first_path, plan["read_phase"], plan["data"])
        seq.number_step = plan["number_step"]
        seq.frame_start = context.scene.frame_start
        seq.loaded_path, seq.loaded_number = first_path, int(first_number)
        seq.support_per_file = plan["support_per_file"]
        seq.is_sequence = True
        series.update_object(obj, context.scene.frame_current)
        context.scene.render.use_lock_interface = True   # rendering swaps meshes per frame


# ---------------------------------------------------------------------------------------
# operator, menu entry, drag-and-drop

class SPH_OT_import_particles(bpy.types.Operator, ImportHelper):
    """Import SPH particle files (PLY, CSV, VTK, VTU, PVD collections, BGEO, HDF5/H5Part, NPZ, Phantom, DualSPHysics BI4), a numbered time series or a solver's output folder, with the solver's boundary and rigid-body meshes"""
    bl_idname = "sph.import_particles"
    bl_label = "Import SPH Particles"
    bl_options = {"REGISTER", "UNDO", "PRESET"}

    filename_ext = ""
    filter_glob: StringProperty(default=FILTER_GLOB, options={"HIDDEN"}, maxlen=1024)
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    directory: StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})

    phase_attribute: StringProperty(
        name="Phase", default="AUTO",
        description="Phase attribute: AUTO (guess from the names), NONE (one phase), "
                    "PER_FILE (one phase per selected file) or an attribute name")
    support_radius: FloatProperty(
        name="Support Radius", default=0.0, min=0.0, precision=5,
        description="Kernel support radius (2h) in file units; 0: from the file (or the solver's "
                    "scene/case file), else the one that reproduces the file's densities, else "
                    "from the particle spacing")
    scale: FloatProperty(name="Scale", default=1.0, min=1e-9, soft_max=1000.0,
                         description="Object scale (file units to Blender units)")
    up_axis: EnumProperty(name="Up Axis", default="AUTO",
                          items=[("AUTO", "Auto", "Y for BGEO and for Y-up solvers' output (SPlisHSPlasH; "
                                  "or where the solver's scene file puts gravity), Z otherwise"),
                                 ("Z", "Z Up", "The file's Z axis is up"),
                                 ("Y", "Y Up", "The file's Y axis is up (rotate to Blender's Z up)")])
    as_sequence: BoolProperty(
        name="Time Series", default=True,
        description="Import the whole numbered series the file belongs to, one file per frame")
    import_meshes: BoolProperty(
        name="Import Solver Meshes", default=True,
        description="Also import the boundary and rigid-body meshes the solver wrote beside the particles "
                    "(SPlisHSPlasH rb_data_*.vtk; with a folder selected, every VTK/VTU/VTP surface and STL, "
                    "OBJ, PLY mesh in it) as mesh objects following the frames")
    set_up_scene: BoolProperty(
        name="Set Up Scene", default=True,
        description="Render with SPH Stochastic, set the frame range to the series and frame the "
                    "data (over all its frames) with a camera and a sun")

    def paths(self):
        names = [f.name for f in self.files if f.name]
        if names:
            directory = self.directory or os.path.dirname(self.filepath)
            return [os.path.join(directory, n) for n in names]
        # the file browser with no file selected: the folder itself (a solver's output folder)
        folder = self.filepath or self.directory
        return [folder] if folder else []

    def invoke(self, context, event):
        if self.directory and len(self.files):         # dropped files: show the options
            if hasattr(self, "invoke_popup"):
                return self.invoke_popup(context)
            return self.execute(context)
        return ImportHelper.invoke(self, context, event)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        for name in ("phase_attribute", "support_radius", "scale", "up_axis", "as_sequence", "import_meshes",
                     "set_up_scene"):
            layout.prop(self, name)

    def execute(self, context):
        warnings, notes = [], []
        try:
            result = import_particles(context, self.paths(), phase_attribute=self.phase_attribute,
                                      support_radius=self.support_radius, scale=self.scale,
                                      up_axis=self.up_axis, as_sequence=self.as_sequence,
                                      warnings=warnings, set_up_scene=self.set_up_scene, notes=notes,
                                      import_meshes=self.import_meshes)
        except Exception as exc:  # noqa: BLE001 - every failure is a report, never a traceback
            # a ParticleDataError names its file; anything else is reported with the files
            msg = str(exc) if isinstance(exc, ParticleDataError) else \
                f"{', '.join(self.paths())}: {type(exc).__name__}: {exc}"
            self.report({"ERROR"}, printable(f"SPH import: {msg}"))
            return {"CANCELLED"}
        objects = result if isinstance(result, list) else [result]
        for w in warnings[:10]:
            self.report({"WARNING"}, printable(w))
        for note in notes:
            self.report({"INFO"}, printable(note))
        for o in context.view_layer.objects.selected:
            o.select_set(False)
        for o in objects:
            o.select_set(True)
        bodies = [o for o in objects if o.sph_source.kind == "MESH"]
        objects = [o for o in objects if o.sph_source.kind != "MESH"]
        context.view_layer.objects.active = (objects or bodies)[-1]
        n = sum(len(o.data.vertices) for o in objects)
        bound = [o for o in objects if o.sph_source.is_sequence]
        extra = f", {sum(len(o.sph_source.files) for o in bound)} files as a time series" if bound else ""
        empty, partial = (sum(c) for c in zip((0, 0), *(series.missing_steps(o.sph_source) for o in bound)))
        if empty:
            self.report({"WARNING"}, f"{empty} frame(s) of the series have no file: they are empty frames")
        if partial:
            self.report({"WARNING"}, f"{partial} frame(s) lack the file of some series: those series are "
                                     "empty there")
        meshes_made = f" and {len(bodies)} solver mesh(es)" if bodies else ""
        self.report({"INFO"}, f"Imported {n:,} SPH particles into {len(objects)} object(s){extra}{meshes_made}")
        return {"FINISHED"}


class SPH_FH_import_particles(bpy.types.FileHandler):
    bl_idname = "SPH_FH_import_particles"
    bl_label = "SPH Particles"
    bl_import_operator = "sph.import_particles"
    bl_file_extensions = ";".join(DROP_EXTENSIONS)

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"


def menu_func_import(self, context):
    self.layout.operator(SPH_OT_import_particles.bl_idname, text="SPH Particles")


CLASSES = (SPH_OT_import_particles, SPH_FH_import_particles)
