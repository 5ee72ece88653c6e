"""One frame of a user's own solver output as File > Import > SPH Particles brings it in with
every default: the files' series (one object, a phase per series: a solver's fluids), the
solver's meshes beside them, Set Up Scene's camera (framing every frame) and sun, and then the
scene at the frame that shows these files. For the benchmarks' --file (benchmarks/bench_clean.py,
bench_frames.py) and its test; needs bpy with the add-on enabled (blender_session)."""
import os
import sys
from pathlib import Path

from blender_session import ADDON


def frame_files_problem(paths) -> str | None:
    """What keeps ``paths`` from being the particle files of one frame, or None."""
    if not paths:
        return "no file given"
    missing = [str(p) for p in paths if not Path(p).is_file()]
    if missing:
        return f"not a file: {', '.join(missing)}"
    if len({Path(p).resolve().parent for p in paths}) > 1:
        return "the files of one frame must lie in one folder (as the file browser selects them)"
    return None


def frame_name(paths) -> str:
    """The frame's name: its first file's without the extension(s)."""
    return Path(paths[0]).resolve().name.split(".")[0]


def named_frames(frames, taken=()) -> dict:
    """{name: paths} of the benchmarks' --file frames (lists of particle files), each named
    after its first file and made unique against ``taken`` and the others (the figures' and
    CSV rows' names); ValueError with the problem of the first frame that is none."""
    named = {}
    for paths in frames:
        problem = frame_files_problem(paths)
        if problem:
            raise ValueError(f"--file: {problem}")
        name = frame_name(paths)
        while name in taken or name in named:
            name += "_"
        named[name] = paths
    return named


def import_frame(paths):
    """Import the particle files ``paths`` of one frame into the current scene (see the module's
    text) and go to their frame; RuntimeError naming them when the importer refuses them (its
    report says why) or no frame of the imported series shows them all."""
    import bpy

    problem = frame_files_problem(paths)
    if problem:
        raise ValueError(problem)
    paths = [Path(p).resolve() for p in paths]
    named = ", ".join(map(str, paths))
    if bpy.ops.sph.import_particles(filepath=str(paths[0]), directory=str(paths[0].parent),
                                    files=[{"name": p.name} for p in paths]) != {"FINISHED"}:
        raise RuntimeError(f"{named}: the import failed")
    scene = bpy.context.scene
    frame = frame_showing(scene, {os.path.realpath(p) for p in paths})
    if frame is None:
        raise RuntimeError(f"{named}: no frame of the imported series shows these files together")
    scene.frame_set(frame)


def frame_showing(scene, wanted: set):
    """The first scene frame at which the scene's particle series show every file of ``wanted``
    (real paths), the current frame where nothing is a series (a single file), else None. The
    frames tried are those of the wanted files' numbers (scene_data/series.py's mapping of a
    frame to a series step, inverted), each checked with files_for_frame."""
    series = sys.modules[f"{ADDON}.scene_data.series"]
    bound = [o.sph_source for o in scene.objects
             if o.type == "MESH" and o.sph.is_particles and o.sph_source.is_sequence]
    if not bound:
        return scene.frame_current
    candidates = set()
    for seq in bound:
        first = min(f.number for f in seq.files)
        for f in seq.files:
            if os.path.realpath(series.absolute_path(f.path)) in wanted:
                step = (f.number - first) // max(1, seq.number_step)
                candidates.add(seq.frame_start + seq.frame_offset + -(-step // max(1, seq.frame_step)))
    for frame in sorted(candidates):
        shown = {os.path.realpath(p) for seq in bound for p in series.files_for_frame(seq, frame)[0] if p}
        if wanted <= shown:
            return frame
    return None
