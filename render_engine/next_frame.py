"""An animation render (``-a``, ``bpy.ops.render.render(animation=True)``, ``farm render``)
builds frame N+1's grid while frame N's passes run -- by default where the device is not the
host's CPU (``PREPARE_AHEAD``).

What Blender allows: it renders an animation frame by frame on the main thread --
``frame_change_pre`` (the series handler loads the frame's file into the mesh), the depsgraph,
``RenderEngine.render`` (export, grid, passes), writing the image -- and bpy may be used from
that thread only. The mesh holds frame N until frame N is written, so frame N+1 cannot be
exported early. What can run beside frame N without bpy is everything after the file: the
series' read-ahead (readers/frames.py) decodes frame N+1's file in a thread already; this
module then predicts, from the decoded arrays alone, the ParticleSet that the export of that
frame will give, and builds its grid, importance, rest densities and interior cache in a worker
thread on a command queue of its own (the device runs both frames' kernels, the host's share of
the grid build runs beside the passes' waits).

The prediction mirrors the export's single-object path (render_engine/scene_export.py,
``export_particles``) on a stand-in of the mesh that ``write_frame`` would make of the decoded
particles. It is speculation and never decides what is drawn: frame N+1's render exports as
always and takes the prepared grid only when that export is bit for bit the ParticleSet the
grid was built from (particle_cache.same_grid_input) and the kernel and importance settings are
the same; otherwise the prepared grid is dropped and the frame builds its own. Scenes the
prediction does not cover (several SPH objects, modifiers, transfer functions, a frame whose
files do not change, a frame where a series of a merged object has no file) are not prepared
ahead. Several series merged into one object (a solver's fluids, one file each) are predicted
as the series handler merges them (scene_data/series.py ``_load``: every series' file, a phase
each, kernels/particles.py merge_particles).

Thread rules: the worker touches no bpy (everything it needs of the scene is copied on the
main thread in ``start``, once frame N's grid is in place) and uses its own command queue and its
own kernel objects (kernels/device.py Program); its buffers are complete (its queue finished)
before frame N+1 uses them on the main queue.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..scene_data.views import frame_files
from . import particle_cache

# None: prepare ahead where the device is not the host's CPU. On a CPU device the passes use
# every core already: the worker takes cores from them and repeats the export's work, so an
# animation costs more CPU time for no frames per minute that a 2-core CPU could show
# (benchmarks/RESULTS.md, time series). True / False: always / never (tests and benchmarks).
PREPARE_AHEAD = None


@dataclass
class _Job:
    key: tuple                      # the grid cache key (renderer, kernel, bins, iterations)
    paths: tuple                    # the next frame's file of each series
    future: object
    stop: threading.Event


class _Values:
    def __init__(self, array):
        self.array = array

    def __len__(self):
        return len(self.array)

    def foreach_get(self, _field, buf):
        buf[...] = self.array.reshape(-1)          # numpy casts as Blender's foreach_get does


class _Attribute:
    domain = "POINT"

    def __init__(self, data_type, array):
        self.data_type, self.data = data_type, _Values(array)


class StoredMesh:
    """What the export reads of the mesh ``write_frame`` makes of decoded particles: the
    point attributes by name, type and the values as stored (positions as float32)."""

    def __init__(self, data, origin=None):
        from ..kernels.particles import positions_about
        from ..scene_data.particle_object import point_layout
        positions = data.positions if origin is None else positions_about(data, origin)
        self.attributes = {"position": _Attribute("FLOAT_VECTOR", np.asarray(positions, np.float32))}
        for a in point_layout(data):
            self.attributes[a.name] = _Attribute(a.type, np.ascontiguousarray(a.values, dtype=a.dtype))


def predicted_particles(snapshot, data):
    """The ParticleSet the export of a single SPH object gives once ``data`` (decoded
    particles) is written into its mesh; ``snapshot``: the object's settings copied on the main
    thread. Raises what make_particle_set raises (the frame then builds its own grid)."""
    from ..kernels.scene import make_particle_set
    from ..scene_data.series import frame_support
    from .scene_export import object_positions, particle_arrays
    mesh, n = StoredMesh(data, snapshot.origin), data.count
    pos = object_positions(mesh)
    phases, mass, density = particle_arrays(snapshot.obj, mesh, snapshot, n, [])
    # no phase row uses a transfer function (start() checks): every coordinate is 0
    support = frame_support(snapshot.support_per_file, data, snapshot.support_radius)
    return make_particle_set(pos, support, phases, mass, density, attribute=np.zeros(n),
                             local_to_world=snapshot.matrix)


def _snapshot(obj):
    """The settings of an evaluated SPH object that predicted_particles reads, copied (bpy
    stays on the main thread)."""
    from .scene_export import _matrix, sph_settings
    s = sph_settings(obj)
    return SimpleNamespace(
        obj=SimpleNamespace(name=obj.name, sph=SimpleNamespace(phase_attribute=s.phase_attribute)),
        phase_attribute=s.phase_attribute, mass_attribute=s.mass_attribute, density_attribute=s.density_attribute,
        particle_volume=s.particle_volume, support_radius=s.support_radius,
        support_per_file=bool(getattr(obj.original.sph_source, "support_per_file", False)),
        phases=[SimpleNamespace(value=row.value, rest_density=row.rest_density) for row in s.phases],
        matrix=_matrix(obj), origin=tuple(getattr(obj.original.sph_source, "origin", (0.0, 0.0, 0.0))))


def next_file(scene, depsgraph):
    """(evaluated object, (file of each series), read option) of the frame an animation renders
    after this one (skipping those No Overwrite skips), or None where the prediction does not
    cover the scene, a series has no file there or the files stay the same."""
    from ..scene_data.series import files_for_frame
    from .scene_export import has_sph_instances, sph_objects
    step, render = max(1, scene.frame_step), scene.render
    following = scene.frame_current + step
    # No Overwrite (farm renders): Blender skips a frame whose image exists
    while (following <= scene.frame_end and not render.use_overwrite and not render.is_movie_format
           and all(os.path.exists(path) for path in frame_files(scene, following))):
        following += step
    if following > scene.frame_end:
        return None
    objects = sph_objects(depsgraph)
    if len(objects) != 1 or has_sph_instances(depsgraph):
        return None
    obj = objects[0]
    original = obj.original
    seq = getattr(original, "sph_source", None)
    if (obj.type != "MESH" or seq is None or not seq.is_sequence or len(original.modifiers)
            or any(row.use_transfer for row in original.sph.phases)):
        return None
    paths = tuple(files_for_frame(seq, following)[0])
    if None in paths or ";".join(paths) == seq.loaded_path:     # series_update's record of what it shows
        return None
    return obj, paths, seq.read_phase


def fits_twice(renderer, grid) -> bool:
    """Whether a second grid like ``grid`` fits beside it (Renderer.check_memory's estimate)."""
    cells = int(np.prod(np.asarray(grid.dims[:3], np.int64)))
    need = grid.count * renderer.BYTES_PER_PARTICLE + cells * renderer.BYTES_PER_CELL
    return 2 * need <= 0.9 * renderer.device_memory()


class NextFrame:
    """At most one grid being prepared ahead. Frame N's render (main thread) ``claim``s the job
    started for it, ``use``s it after its export (the grid if the exported particles are the
    predicted ones) and, once its grid is in place, ``start``s the job of frame N+1. ``drop``
    frees a job's grid."""

    def __init__(self):
        self.job: _Job | None = None
        self._executor = None

    def claim(self) -> _Job | None:
        job, self.job = self.job, None
        return job

    def start(self, scene, depsgraph, renderer, key: tuple, cache_cells: int, grid=None):
        """Prepare the grid of the frame after ``scene.frame_current`` in the worker, when
        the scene is one the prediction covers and, judged by this frame's ``grid``, two
        such grids fit the device; the job or None. ``cache_cells``: the spacing of the
        interior cache the frame's settings render with (RenderSettings.cache_cells), built
        ahead with the grid; 0: none."""
        self.discard()
        if not (PREPARE_AHEAD if PREPARE_AHEAD is not None else not renderer.device.runs_on_host):
            return None
        if grid is not None and not fits_twice(renderer, grid):
            return None
        try:
            found = next_file(scene, depsgraph)
        except Exception:  # noqa: BLE001 - preparing ahead is an optimisation, never a failure of the frame
            found = None
        if found is None:
            return None
        obj, paths, read_phase = found
        snapshot = _snapshot(obj)
        _renderer_key, kernel, bins, iterations = key
        stop = threading.Event()
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sph-next-frame")
        future = self._executor.submit(_prepare, renderer, snapshot, paths, read_phase, kernel, bins, iterations,
                                       cache_cells, stop)
        self.job = _Job(key, paths, future, stop)
        return self.job

    @staticmethod
    def use(job: _Job | None, renderer, particles, key: tuple):
        """The grid of ``job`` (waited for) if it was built from ``particles`` (bit for bit)
        with ``key``, else None (a grid that does not match is freed)."""
        if job is None:
            return None
        result = job.future.result()            # never raises: _prepare catches
        if result is None:
            return None
        predicted, grid = result
        if job.key == key and particle_cache.same_grid_input(predicted, particles):
            grid.device = renderer.device        # the passes use the main queue
            particle_cache.counters["grids_ahead_used"] += 1
            return grid
        grid.release()
        return None

    @staticmethod
    def drop(job: _Job | None):
        """Stop ``job`` and free its grid."""
        if job is None:
            return
        job.stop.set()
        result = job.future.result()
        if result is not None:
            result[1].release()

    def discard(self):
        self.drop(self.claim())

    def shutdown(self):
        self.discard()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None


def frame_data(paths, read_phase):
    """The decoded particles the series handler writes into the mesh for the files ``paths``
    (one per series, none missing): the file's, or the series merged a phase each."""
    from ..kernels.particles import merge_particles
    from ..readers import frames
    parts = [frames.load_frame(path, read_phase, warnings=[]) for path in paths]
    return parts[0] if len(parts) == 1 else merge_particles(parts, phase_values=list(range(len(parts))))


def _prepare(renderer, snapshot, paths, read_phase, kernel, bins, iterations, cache_cells, stop):
    """The worker: decode (through the read-ahead's cache), predict, build. (predicted
    ParticleSet, grid) or None; never raises (the frame then builds its own grid)."""
    from ..kernels.cache import build_interior_cache
    from ..kernels.renderer import Renderer
    try:
        data = frame_data(paths, read_phase)
        if stop.is_set() or data.count == 0:
            return None
        predicted = predicted_particles(snapshot, data)
        main = renderer.device
        device = main.with_own_queue()
        worker = Renderer(device=device, defines=renderer.defines, named=renderer.named)
        grid = worker.prepare(predicted, kernel, bins, iterations, cancel=stop.is_set)
        try:
            if cache_cells:
                build_interior_cache(grid, worker.cache_defines(grid), cache_cells)
            device.queue.finish()
        except BaseException:
            grid.release()
            raise
        particle_cache.counters["grids_ahead"] += 1
        return predicted, grid
    except Exception:  # noqa: BLE001 - a failure here only means the frame builds its own grid
        return None


pipeline = NextFrame()
