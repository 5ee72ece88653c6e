"""One frame of a user's own solver output imported as File > Import > SPH Particles imports
it: every default but Time Series (off: these files, not the first frame of their series).
Several files are one object of a phase per file, as the importer makes of a solver's fluids
(one series each) with Time Series on; the solver's meshes beside them come with them. For
the benchmarks' --file (benchmarks/bench_clean.py) and its test; needs bpy with the add-on
enabled (blender_session.enable_extension)."""
from pathlib import Path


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


def import_frame(paths):
    """Import the particle files ``paths`` of one frame into the current scene (see the module's
    text); RuntimeError naming them when the importer refuses them (its report says why)."""
    import bpy

    problem = frame_files_problem(paths)
    if problem:
        raise ValueError(problem)
    paths = [Path(p).resolve() for p in paths]
    options = dict(filepath=str(paths[0]), directory=str(paths[0].parent),
                   files=[{"name": p.name} for p in paths], as_sequence=False)
    if len(paths) > 1:
        options["phase_attribute"] = "PER_FILE"
    if bpy.ops.sph.import_particles(**options) != {"FINISHED"}:
        raise RuntimeError(f"{', '.join(map(str, paths))}: the import failed")
