"""The OpenCL renderer: grid build, passes of ray marching, column density, point queries."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from .adaptive import detail_pixels, effective_min_samples, effective_threshold, pixel_error, spread_unconverged
from .bindings import launch, relaunch, set_argument, set_arguments, work_items
from .cache import build_interior_cache
from .device import (MAX_PHASES, Device, build_program, get_device, has_program, is_warm, names_a_device,
                     upload_points, warm_up)
from .grid import (Cancelled, GridParticles, build_grid, build_importance, grid_layout,  # noqa: F401 (Cancelled: API)
                   particle_kernel_defines, poll)
from .mesh import DeviceMesh, SceneMeshes, build_bvh, build_device_mesh, empty_mesh_set
from .motion import Motion
from .passes import AUX_STRIDE, cl_defines as pass_defines, finish_passes
from .screen import SCREEN_STRIDES, display_levels, lattice_offset, pass_tolerance, refine, side_weights
from .self_check import ensure_checked
from .scene import (Camera, ParticleSet, PhaseMaterial, RenderSettings, camera_rays, clip_box, everywhere_footprint,
                    footprint_lines, no_footprint, pack_lights, pack_materials, pack_transfer_functions,
                    resolve_materials, rest_density_probe_indices)
from .tiling import GROUP, RATE_MIN_S, TARGET_LAUNCH_S, Region, Tiler, launch_shape, ray_steps  # noqa: F401 (Region: API)
from .transfer import cached_preintegration
from .sph import kernel_support

# A ray of more steps than this (box diagonal / step) means a support radius far too small
# for the data (1e-7 on data a unit wide: 3e7 steps, seconds per ray): refused, since no
# launch of even one work-group could then be short. The data of the paper need ~10^3.
MAX_RAY_STEPS = 1 << 16
# Particles one launch may read near the densest cell, about: work-groups shrink (and
# rest-density probes go in smaller batches, fewer of them) where cells hold more than
# DENSE_CELL particles, so even a cell of 10^6 particles keeps launches short. Typical data
# hold a few to tens of particles per cell; the layout then depends on the data only, so
# the same seed still gives the same image.
DENSE_CELL = 2048
LAUNCH_READS = GROUP * GROUP * DENSE_CELL
REST_DENSITY_READS = 50_000_000          # particles the rest-density probes read at most, about


class DeviceMemoryError(ValueError):
    """The data does not fit the OpenCL device's memory (message says how much is needed)."""


class NonFiniteImage(ValueError):
    """A pass came out NaN or infinite: a phase's coefficients times the SPH density (or the
    light they give) overflowed float32 on the device. Raised as soon as such values arrive,
    before the host's screen sampling, detail search or accumulation read them."""


@dataclass
class RenderResult:
    """rgba: (h, w, 4) float32, row 0 at the bottom; premultiplied, scene-linear."""
    rgba: np.ndarray
    passes_done: int
    cancelled: bool
    stats: dict = field(default_factory=dict)
    importance: np.ndarray | None = None    # (h, w): p_i seen by each pixel (opacity-weighted)
    probability: np.ndarray | None = None   # (h, w): selection probability p, likewise
    passes: dict | None = None              # the compositor passes (kernels/passes.py), if asked for


def _sampling(p_range, row_stride=None) -> np.ndarray:
    """The kernels' `sampling` argument for (p_min, p_max) and a row stride (default: the
    RenderSettings default)."""
    stride = RenderSettings.row_stride if row_stride is None else row_stride
    return np.array([p_range[0], p_range[1], stride, 0.0], np.float32)


def _local_from_world(particles: ParticleSet) -> np.ndarray:
    return np.linalg.inv(particles.local_to_world)


class Renderer:
    """Renders ParticleSets on one OpenCL device; grids are cached per ParticleSet by the caller."""

    def __init__(self, device: Device | None = None, preference: str | None = None, defines: dict | None = None,
                 named: bool | None = None):
        self.device = device or get_device(preference)
        # chosen by its name: used even when it fails kernels/self_check.py (with a warning);
        # ``named`` None: whether ``preference`` (or SPH_OPENCL_DEVICE) names it, False for a given device
        self.named = (device is None and names_a_device(preference)) if named is None else bool(named)
        self._groups: dict = {}
        self.defines = dict(defines or {})      # extra OpenCL defines (tests build variants)

    def _group(self, kernel, grid: GridParticles | None = None) -> int:
        """Side of the square work-group for ``kernel`` on this device (GROUP unless the
        driver allows fewer work-items for it), smaller over dense cells (DENSE_CELL)."""
        key = id(kernel)          # one entry per built kernel (kernel type and defines differ)
        if key not in self._groups:
            import pyopencl as cl
            dev = self.device.context.devices[0]
            limit = kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, dev)
            g = GROUP
            while g > 1 and g * g > limit:
                g //= 2
            self._groups[key] = g
        g = self._groups[key]
        densest = grid.max_cell_count if grid is not None else 0
        while g > 1 and g * g * densest > LAUNCH_READS:
            g //= 2
        return g

    # ---- preprocessing -------------------------------------------------------------------
    def prepare(self, particles: ParticleSet, kernel: str = "CUBIC_SPLINE", importance_bins: int = 32,
                importance_iterations: int = 1, cancel: Callable[[], bool] | None = None,
                rest_density: np.ndarray | None = None) -> GridParticles:
        """Upload and grid the particles for ``kernel`` (cell width = its support) and compute
        the importance grid of ``particles.attr_value`` (the visualised attribute).
        ``cancel()`` is polled between the steps: Cancelled is raised (nothing stays on the
        device)."""
        support = kernel_support(kernel, particles.support_radius)
        layout = grid_layout(particles.positions, support)       # one pass over the positions, not two
        self.check_memory(particles, support, layout)
        grid = build_grid(self.device, particles, support, kernel, cancel, layout=layout)
        try:
            poll(cancel)
            values = particles.attr_value
            if particles.uniform is not None:          # one value for all (a view of it)
                attr_range = (float(particles.uniform[3]),) * 2
            else:
                attr_range = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
            build_importance(grid, attr_range, importance_bins, importance_iterations)
            t0 = time.perf_counter()
            # given: the rest densities of the same particles at another time (motion blur)
            grid.rest_density = self._rest_densities(grid, particles, cancel) if rest_density is None else rest_density
            grid.timings_ms["rest_density"] = 1e3 * (time.perf_counter() - t0)
        except BaseException:
            grid.release()
            raise
        return grid

    def _rest_densities(self, grid: GridParticles, particles: ParticleSet, cancel=None) -> np.ndarray:
        """Median SPH density of each phase at (a subsample of) its own particles inside the
        grid (far outliers left out of it are in no cell)."""
        densest = max(grid.max_cell_count, 1)
        per_phase = int(np.clip(REST_DENSITY_READS / densest / max(len(particles.phase_values), 1), 16, 512))
        lo, hi = grid.box_lo[:3], grid.box_hi[:3]
        picks = [idx[((particles.positions[idx] >= lo) & (particles.positions[idx] <= hi)).all(axis=1)]
                 for idx in rest_density_probe_indices(particles, per_phase)]
        rest = np.ones(MAX_PHASES)
        points = np.concatenate(picks) if picks else np.zeros(0, int)
        batch = int(np.clip(LAUNCH_READS // densest, 1, 4096))
        if len(points):
            parts = []
            for s in range(0, len(points), batch):
                poll(cancel)
                # fixed work-groups: one compiled variant whatever the probe count (PoCL compiles
                # one per work-group size it picks), the one kernels/self_check.py launches
                parts.append(self.evaluate(grid, particles.positions[points[s:s + batch]], gradients=False,
                                           fixed_groups=True)[0])
            rho = np.concatenate(parts)
            start = 0
            for k, idx in enumerate(picks):
                if len(idx):
                    rest[k] = max(float(np.median(rho[start:start + len(idx), k])), 1e-30)
                start += len(idx)
        return rest

    @staticmethod
    def check_ray_steps(grid: GridParticles, step: float):
        """Raise ValueError when a ray through the grid's box would take more than
        MAX_RAY_STEPS steps of ``step`` (local units)."""
        extent = float(np.linalg.norm(grid.box_hi[:3].astype(np.float64) - grid.box_lo[:3]))
        steps = extent / step
        if steps > MAX_RAY_STEPS:
            raise ValueError(
                f"the support radius {grid.support:.3g} is too small for the data, which span {extent:.3g}: "
                f"a ray would take up to {steps:,.0f} steps (at most {MAX_RAY_STEPS:,}); set the Support "
                f"Radius (Object > SPH Particles, about 2.6 x the particle spacing) or a larger Step Size")

    # bytes per particle on the device while the grid is built: the inputs (position 12,
    # mass 4, weights 8, value 4, phase 1; a GPU driver copies them), sorted arrays
    # (16 + 8 + 4 + 1), cell, rank, index 12, x-slice 1 and in grid order 1
    BYTES_PER_PARTICLE = 72
    # bytes per cell at the peak of the build: count, n_cells + 1 starts, the row index that
    # replaces them (16), flags, importance and its dilation buffer (4 + 4 + 16 + 1 + 4 + 4),
    # the cell phase (1), the two uint4 buffers of the neighbourhood filter (32) and the row
    # masks (4) with their two byte-wide passes (2)
    BYTES_PER_CELL = 72

    def device_memory(self) -> int:
        return int(self.device.context.devices[0].global_mem_size)

    def buffer_limit(self) -> int:
        """The most bytes the device allows in one buffer (OpenCL's max_mem_alloc_size: a
        quarter of its memory on many drivers)."""
        return int(self.device.context.devices[0].max_mem_alloc_size)

    def check_frame_buffer(self, region: Region, pixels: int, bytes_per_pixel: int, passes: bool = False):
        """Raise DeviceMemoryError (a ValueError) when one buffer of ``pixels`` x
        ``bytes_per_pixel`` for ``region``'s pixels exceeds the device's per-buffer limit: the
        driver would refuse it with a bare INVALID_BUFFER_SIZE, which names no setting.
        ``passes``: the buffer is the render passes' (turning them off is a way out too)."""
        need, have = pixels * bytes_per_pixel, self.buffer_limit()
        if need > have:
            raise DeviceMemoryError(
                f"a {region.w:,} x {region.h:,} pixel frame needs {need / 2**20:,.0f} MiB in one buffer on "
                f"{self.device.name}, which allows {have / 2**20:,.0f} MiB in one: lower the resolution "
                f"(or its %){', turn off the render passes' if passes else ''} or render a part of the frame "
                f"(Render Region)")

    def check_memory(self, particles: ParticleSet, support: float, layout=None):
        """Raise DeviceMemoryError (a ValueError) when the particles cannot fit the device.
        ``layout``: grid_layout(particles.positions, support) when the caller has it."""
        _, dims, _, _ = grid_layout(particles.positions, support) if layout is None else layout
        cells = int(np.prod(dims[:3].astype(np.int64)))
        need = particles.count * self.BYTES_PER_PARTICLE + cells * self.BYTES_PER_CELL
        have = self.device_memory()
        if need > 0.9 * have:
            raise DeviceMemoryError(
                f"{particles.count:,} particles need about {need / 2**30:.1f} GiB on {self.device.name}, "
                f"which has {have / 2**30:.1f} GiB: use fewer particles (e.g. a Geometry Nodes cut) or "
                f"another device")

    def program_defines(self, kernel: str, per_particle_support: bool = False, passes: bool = False,
                        meshes: bool = False) -> dict:
        """The defines of render.cl for ``kernel``; ``per_particle_support``: particles with their
        own support radii; ``passes``: the variant that also writes the compositor passes (a
        separate build, so renders without them pay nothing); ``meshes``: the variant that
        draws triangle meshes (likewise)."""
        return {"KERNEL_CUBIC": int(kernel == "CUBIC_SPLINE"), "PER_PARTICLE_SUPPORT": int(per_particle_support),
                **self.defines, **(pass_defines() if passes else {}), **({"SCENE_MESHES": 1} if meshes else {})}

    def _program(self, kernel: str, per_particle_support: bool = False, passes: bool = False, meshes: bool = False):
        """render.cl built with program_defines, checked once against NumPy (kernels/self_check.py:
        a miscompiling driver raises self_check.CheckFailed instead of drawing wrong images)."""
        program = build_program(self.device, "render", self.program_defines(kernel, per_particle_support, passes,
                                                                             meshes))
        ensure_checked(self, program, kernel, per_particle_support)
        return program

    def cache_defines(self, grid: GridParticles) -> dict:
        """The defines the interior cache of ``grid`` is built with (kernels/cache.py
        build_interior_cache), its program built and checked once against NumPy first
        (kernels/self_check.py)."""
        defines = self.program_defines(grid.kernel, grid.per_particle_support)
        program = build_program(self.device, "cache", defines)
        ensure_checked(self, program, grid.kernel, grid.per_particle_support, defines=defines)
        return defines

    def _grid_program(self, grid: GridParticles, passes: bool = False, meshes: bool = False):
        """render.cl built for a grid's kernel and support layout."""
        return self._program(grid.kernel, grid.per_particle_support, passes, meshes)

    def no_meshes(self) -> SceneMeshes:
        """The placeholder buffers render_pass takes in a scene without meshes."""
        if getattr(self, "_no_meshes", None) is None:
            self._no_meshes = SceneMeshes(DeviceMesh(self.device, build_bvh(empty_mesh_set())))
        return self._no_meshes

    def world_map(self, environment) -> tuple:
        """render_pass's world_map and its (width, height), world_shape's first two, for
        ``environment`` (an Environment or None: a placeholder and (0, 0)), the last one kept on
        the device (with the pixels its key names): a viewport redraw or the next frame under
        the same texture uploads nothing."""
        import pyopencl as cl
        key = None if environment is None else (id(environment.pixels), float(environment.strength),
                                                 np.asarray(environment.rotation, np.float64).tobytes(),
                                                 bool(environment.importance))
        kept = getattr(self, "_world_map", None)
        if kept is None or kept[0] != key:
            if environment is None:
                table, size = np.zeros((1, 4), np.float32), (0, 0)
            else:
                table, size = environment.world_map()
            flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
            self._world_map = kept = (key, cl.Buffer(self.device.context, flags, hostbuf=table), size,
                                      None if environment is None else environment.pixels)
        return kept[1], kept[2]

    # ---- tiles ----------------------------------------------------------------------------
    def _run_tiled(self, launch: Callable[[Region], None], region: Region, cancel, group: int = GROUP,
                   cost: np.ndarray | None = None):
        """Launch ``launch`` over the tiles of ``region`` (see Tiler; ``cost``: the predicted
        cost per pixel). Returns False when cancelled between tiles."""
        tiler = Tiler(region, group, cost)
        while (tile := tiler.next_tile()) is not None:
            if cancel is not None and cancel():
                return False
            t0 = time.perf_counter()
            launch(tile)
            self.device.queue.finish()
            tiler.record(tile, time.perf_counter() - t0)
        return True

    # ---- kernel variants, built before the first pass --------------------------------------
    def prepare_compiles(self, particles: ParticleSet, kernel: str = "CUBIC_SPLINE") -> bool:
        """Whether prepare() of ``particles`` has programs to build first (grid, importance,
        the render program its rest-density probes evaluate with): a first run's preprocessing
        then includes the driver's compile."""
        defines = self.program_defines(kernel, particles.supports is not None)
        grids = [None] + ([particle_kernel_defines(kernel)] if particles.supports is not None else [])
        return not all(has_program(self.device, name, d) for name, d in
                       (*(("grid", g) for g in grids), ("importance", None), ("render", defines)))

    def needs_compile(self, grid: GridParticles, settings: RenderSettings, passes: bool = False,
                      meshes: bool = False) -> bool:
        """Whether a render of ``grid`` still has programs to build (this process has not
        built them yet); its variants' first launches are cold then too."""
        defines = self.program_defines(grid.kernel, grid.per_particle_support)
        return not (has_program(self.device, "render", self.program_defines(grid.kernel, grid.per_particle_support,
                                                                               passes, meshes))
                    and (not settings.interior_cache or has_program(self.device, "cache", defines)))

    def build_programs(self, grid: GridParticles, settings: RenderSettings, passes: bool = False,
                       meshes: bool = False):
        """Build the programs a render of ``grid`` uses (render.cl with its defines, the
        interior cache's program when it is on)."""
        self._grid_program(grid, passes, meshes)
        if settings.interior_cache:
            self.cache_defines(grid)

    def precompile(self, job: "ProgressiveRender") -> int:
        """Launch once, over an empty region, every variant of render_pass the passes of
        ``job`` launch: the first pass's pixel lists (adaptive screen sampling, one dimension
        of group^2 work-items) and the other passes' tiles (group x group). Drivers may compile
        a kernel for a work-group size at its first launch (PoCL: seconds per variant), which
        would otherwise fall into the first pass of each kind. Returns how many it launched."""
        adaptive = [pass_tolerance(job.settings.screen_tolerance, k) > 0.0 for k in range(job.samples)]
        g = job.group
        listed = any(adaptive) or job.adaptive_sampling or job.detail_samples > job.detail_after  # all list pixels
        variants = ([(job.list_kernel, (g * g,))] if listed else []) + \
                   ([(job.prog.render_pass, (g, g))] if not all(adaptive) else [])
        cold = [(k, local) for k, local in variants if not is_warm(job.prog, "render_pass", local)]
        if cold:
            empty = job._kernel_values(Region(0, 0, 0, 0), 0)        # every work-item returns at once
            for kernel, local in cold:
                warm_up(self.device, job.prog, kernel, local, empty)
        return len(cold)

    # ---- rendering ------------------------------------------------------------------------
    def render(self, grid: GridParticles, particles: ParticleSet, camera: Camera,
               materials: list[PhaseMaterial], settings: RenderSettings, width: int, height: int,
               region: Region | None = None, cancel: Callable[[], bool] | None = None,
               progress: Callable[[int, int, Callable[[], np.ndarray] | None], None] | None = None,
               passes: bool = False, compiling: Callable[[], None] | None = None,
               clock: Callable[[], float] = time.perf_counter, meshes: SceneMeshes | None = None,
               debug_values: bool = True, motion: Motion | None = None) -> RenderResult:
        """Average ``settings.samples`` passes (fewer with adaptive sampling or a time limit,
        measured by ``clock``, kernels/adaptive.py). ``progress(done, total, image)`` after each pass (``image()``: the RGBA so far, made when
        called; None after the last: the result follows);
        ``cancel()`` is polled between tiles (a cancelled render returns what it has) and while
        the interior cache is built before the first pass (Cancelled is raised, as by prepare).
        ``passes``: also the compositor passes (RenderResult.passes, kernels/passes.py).
        Every program and kernel variant the passes use is built first (``compiling()`` is
        called before, when some are not built yet); that time is ``stats["compile_s"]``,
        outside ``stats["render_s"]``, which starts after it (``stats["render_start"]``,
        ``stats["compile_end"]``: perf_counter times). ``meshes``: the triangle meshes in the
        scene (kernels/mesh.py SceneMeshes; None or an empty set: none). ``debug_values``: the
        sampling's debug values (RenderResult.importance, .probability; None without).
        ``motion``: motion blur (kernels/motion.py), each pass at its time of the shutter."""
        t0 = time.perf_counter()
        with_meshes = meshes is not None and meshes.present
        cold = self.needs_compile(grid, settings, passes, with_meshes)
        if cold:
            if compiling is not None:
                compiling()
            self.build_programs(grid, settings, passes, with_meshes)
        compile_s = time.perf_counter() - t0 if cold else 0.0
        job = ProgressiveRender(self, grid, particles, camera, materials, settings, width, height, region,
                                passes=passes, clock=clock, meshes=meshes,
                                debug_values=debug_values, motion=motion, cancel=cancel)
        try:
            t1 = time.perf_counter()
            launched = self.precompile(job)
            if launched:
                if compiling is not None and not cold:
                    compiling()
                compile_s += time.perf_counter() - t1
            compile_end = time.perf_counter()
            job.t_start = job.t_pass = compile_end       # the render's time starts after the compile
            while not job.done:
                finished = job.passes_done
                job.step(float("inf"), cancel, stop_after_pass=True)
                if job.cancelled:
                    break
                if progress is not None and job.passes_done > finished:
                    # the image so far only where a pass follows (the result is the last one's),
                    # and made only when the caller shows it
                    progress(job.passes_done, job.samples, None if job.done else job.image)
            result = job.result()
            # builds: the programs built (when cold) and the kernel variants warmed, a count
            # the code controls, beside the time they took
            result.stats.update(compile_s=compile_s, compile_end=compile_end, render_start=job.t_start,
                                builds=int(cold) + launched)
            return result
        finally:
            job.release()

    @staticmethod
    def _combine(accum: np.ndarray, passes: int, settings: RenderSettings, backdrop=None) -> np.ndarray:
        """Mean radiance and transmittance -> premultiplied RGBA over the background (in place
        in the mean: the concatenated copies took 2.3 ms at 640 x 360, a tenth of a Reference
        frame's host time); ``backdrop``: (h, w, 3) per pixel (an environment), else the
        background colour."""
        out = accum / passes
        if settings.transparent:
            np.subtract(1.0, out[..., 3], out=out[..., 3])
        else:
            behind = np.asarray(settings.background[:3], np.float32) if backdrop is None else backdrop
            out[..., :3] += out[..., 3:4] * behind
            out[..., 3] = 1.0
        return out.astype(np.float32, copy=False)

    def column_density(self, grid: GridParticles, particles: ParticleSet, camera: Camera,
                       width: int, height: int, settings: RenderSettings | None = None,
                       phase_slot=-1, region: Region | None = None,
                       cancel: Callable[[], bool] | None = None, pass_index: int = 0,
                       passes: int = 1, motion: Motion | None = None) -> np.ndarray:
        """Integral of density along each camera ray between the clip planes: (h, w) float32
        (all phases: -1; or only ``phase_slot``, a slot or a list of them: zeros for an empty
        list, nothing launched), the mean of ``passes`` passes (pass_index,
        pass_index + 1, ...), each with its own jitter and, with settings.p_min/p_max < 1, its
        own stochastic selection (p_t = 1): an unbiased estimate whose noise falls like
        1/sqrt(passes), as the render's. ``motion``: motion blur, each pass with the particles
        and the camera at its time of the shutter, the render's pass of the same index (the
        meshes do not enter: the column is the particles' alone). None if cancelled."""
        import pyopencl as cl

        settings = settings or RenderSettings()
        settings.validate()
        self.check_ray_steps(grid, settings.column_step * grid.support)
        slots = range(MAX_PHASES) if np.ndim(phase_slot) == 0 and phase_slot == -1 else np.atleast_1d(phase_slot)
        if not all(0 <= s < MAX_PHASES for s in slots):
            raise ValueError(f"phase slot must be -1 (all) or 0..{MAX_PHASES - 1}, got {phase_slot}")
        phase_mask = np.uint32(sum(1 << s for s in {int(s) for s in slots}))
        region = region or Region.full(width, height)
        if not phase_mask:
            return np.zeros((region.h, region.w), np.float32)
        prog = self._grid_program(grid)
        q = self.device.queue
        out_host = np.zeros((region.h, region.w), np.float32)
        self.check_frame_buffer(region, region.w * region.h, 4)
        buf = cl.Buffer(self.device.context, cl.mem_flags.WRITE_ONLY, 4 * region.w * region.h)
        # what a pass launches with: its index, and under motion blur its grid and camera
        current = {"pass": pass_index, "grid": grid,
                   "camera": camera.cl_values(_local_from_world(particles), settings.filter_width)}

        def launch_strip(strip: Region):
            pass_grid = current["grid"]
            launch(prog.column_density, q, *launch_shape(strip.w, strip.h, group), **pass_grid.particle_values(),
                   box_lo=pass_grid.box_lo, box_hi=pass_grid.box_hi, **current["camera"],
                   step_local=np.float32(settings.column_step * grid.support), seed=np.uint32(settings.seed),
                   pass_index=np.uint32(current["pass"]), sampling=settings.sampling, phase_mask=phase_mask,
                   region=np.array([strip.x, strip.y, strip.w, strip.h], np.int32),
                   full_size=np.array([width, height], np.int32), out=buf)
            out = np.empty((strip.h, strip.w), np.float32)
            cl.enqueue_copy(q, out, buf, is_blocking=True)
            y0, x0 = strip.y - region.y, strip.x - region.x
            out_host[y0:y0 + strip.h, x0:x0 + strip.w] += out

        group = self._group(prog.column_density, grid)
        cost = ray_steps(grid, particles, camera, width, height, region, settings.column_step * grid.support)
        try:
            for k in range(pass_index, pass_index + int(passes)):
                current["pass"] = k
                if motion is not None:
                    self._column_pose(current, motion, k, grid, particles, camera, settings)
                if not self._run_tiled(launch_strip, region, cancel, group, cost):
                    return None
        finally:
            buf.release()
            if current["grid"] is not grid:
                current["grid"].release()
        return out_host / int(passes)

    def pass_pose(self, motion: Motion, pass_index: int, grid: GridParticles, particles: ParticleSet,
                  camera: Camera, settings: RenderSettings) -> tuple:
        """Motion blur: pass ``pass_index``'s (time, camera values, grid): the camera's
        kernel values at its pose then (None where the camera keeps still) and the grid of
        the particles moved to that time, built like ``grid`` (None where they keep still; the
        caller releases it). One home for the render's passes and column_density's."""
        t = motion.time(pass_index, settings.seed)
        cam_values = None if motion.camera_path is None else \
            motion.camera_at(camera, t).cl_values(_local_from_world(particles), settings.filter_width)
        moved = None if not motion.moves_particles else \
            self.prepare(motion.moved(particles, t), grid.kernel, *motion.importance, rest_density=grid.rest_density)
        return t, cam_values, moved

    def _column_pose(self, current: dict, motion: Motion, pass_index: int, grid: GridParticles,
                     particles: ParticleSet, camera: Camera, settings: RenderSettings):
        """Motion blur of column_density: pass ``pass_index``'s camera and grid in ``current``."""
        _, cam_values, moved = self.pass_pose(motion, pass_index, grid, particles, camera, settings)
        if cam_values is not None:
            current["camera"] = cam_values
        if moved is not None:
            if current["grid"] is not grid:
                current["grid"].release()
            current["grid"] = moved

    def evaluate(self, grid: GridParticles, points_local: np.ndarray, p_range=(1.0, 1.0),
                 seed: int = 0, pass_index: int = 0, gradients: bool = True, row_stride: float | None = None,
                 program=None, fixed_groups: bool = False):
        """Per-phase density, attribute sum and density gradient at points (local space):
        arrays (n, MAX_PHASES), (n, MAX_PHASES), (n, MAX_PHASES, 3). With p_range below 1 the
        sums are stochastic estimates (p_t = 1); gradients always use every particle.
        ``program``: the render program to evaluate with (default the grid's); ``fixed_groups``:
        work-groups of bindings.ITEM_GROUP (or the most the driver allows), else the driver's choice."""
        import pyopencl as cl

        from .scene import validate_probabilities
        validate_probabilities(*p_range)
        n = len(points_local)
        ctx, q = self.device.context, self.device.queue
        mf = cl.mem_flags
        pbuf = upload_points(self.device, points_local)
        rho = np.empty((n, MAX_PHASES), np.float32)
        attr = np.empty((n, MAX_PHASES), np.float32)
        grad = np.empty((n, MAX_PHASES, 4), np.float32)
        bufs = [cl.Buffer(ctx, mf.WRITE_ONLY, a.nbytes) for a in (rho, attr, grad)]
        program = self._grid_program(grid) if program is None else program
        kernel = program.evaluate_points
        launch(kernel, q, *(work_items(kernel, q, n) if fixed_groups else ((n,), None)), **grid.particle_values(),
               points=pbuf,
               n_points=np.uint32(n), sampling=_sampling(p_range, row_stride), seed=np.uint32(seed),
               pass_index=np.uint32(pass_index), with_gradients=np.int32(gradients),
               rho_out=bufs[0], attr_out=bufs[1], grad_out=bufs[2])
        for host, dev in zip((rho, attr, grad), bufs):
            cl.enqueue_copy(q, host, dev)
        q.finish()
        return rho, attr, grad[..., :3]


@lru_cache(maxsize=64)
def block_order(h: int, w: int, group: int) -> np.ndarray:
    """The flat indices of an h x w tile's pixels in the order of its group x group blocks (row
    after row of blocks, each block's rows in turn): listed so, a pass's pixels fill work-groups
    as a full launch's blocks do (neighbours together: the rows of 64 pixels cost a tenth more)."""
    rows, cols = -(-h // group) * group, -(-w // group) * group       # whole blocks
    padded = np.arange(rows * cols).reshape(rows // group, group, cols // group, group)
    flat = padded.transpose(0, 2, 1, 3).ravel()                       # block after block
    y, x = np.divmod(flat, cols)
    inside = (y < h) & (x < w)
    return y[inside] * w + x[inside]


def _placed(values: np.ndarray, listed: np.ndarray, h: int, w: int) -> np.ndarray:
    """(h, w, channels) zeros with the listed pixels' values in place."""
    out = np.zeros((h * w,) + values.shape[1:], values.dtype)
    out[listed] = values
    return out.reshape((h, w) + values.shape[1:])


# A moving camera's backdrop is the mean of the environment seen from its poses at this many
# evenly spread times of the shutter (host work: a lookup per pixel and time)
BACKDROP_TIMES = 8


def environment_backdrop(settings: RenderSettings, camera: Camera, width: int, height: int, region: Region):
    """The environment's radiance along each pixel's central camera ray, (h, w, 3) over the
    region, where the film is opaque and the settings carry an environment; else None (the
    background colour). The pixel filter's and the lens's spread of the rays is left out:
    what the backdrop shows is an image's texels, which the filter would blur by a pixel."""
    if settings.environment is None or settings.transparent:
        return None
    directions = camera_rays(camera, width, height, region, np.eye(4))[1]
    return settings.environment.radiance(directions).reshape(region.h, region.w, 3)


def background_image(settings: RenderSettings, camera: Camera | None, width: int, height: int,
                     region: Region | None = None) -> np.ndarray:
    """What a frame without particles shows, (h, w, 4) over the region: the world (its
    environment along each pixel's central ray where the settings carry one and there is a
    camera, else its colour) at alpha 1, or nothing where the film is transparent."""
    region = region or Region.full(width, height)
    rgba = np.zeros((region.h, region.w, 4), np.float32)
    if not settings.transparent:
        environment = environment_backdrop(settings, camera, width, height, region) if camera is not None else None
        rgba[..., :3] = settings.background if environment is None else environment
        rgba[..., 3] = 1.0
    return rgba


def swept_backdrop(settings: RenderSettings, camera: Camera, motion: Motion | None, width: int, height: int,
                   region: Region):
    """environment_backdrop, and for a camera that moves over the shutter the mean of those its
    poses at BACKDROP_TIMES evenly spread times see (the sky behind a blurred fly-through)."""
    still = environment_backdrop(settings, camera, width, height, region)
    if still is None or motion is None or motion.camera_path is None:
        return still
    a, b = motion.shutter
    times = a + (b - a) * (np.arange(BACKDROP_TIMES) + 0.5) / BACKDROP_TIMES
    return np.mean([environment_backdrop(settings, motion.camera_at(camera, t), width, height, region)
                    for t in times], axis=0)


class ProgressiveRender:
    """A render that advances in time slices: ``step(budget_s)`` launches tiles until about
    ``budget_s`` have passed, ``image()`` is the mean of the samples each pixel has so far
    (background where none yet). Renderer.render runs one to the end; the viewport steps one
    per redraw. Buffers are made once, so a step costs only its kernel launches."""

    def __init__(self, renderer: Renderer, grid: GridParticles, particles: ParticleSet, camera: Camera,
                 materials: list[PhaseMaterial], settings: RenderSettings, width: int, height: int,
                 region: Region | None = None, passes: bool = False, clock: Callable[[], float] = time.perf_counter,
                 meshes: SceneMeshes | None = None, debug_values: bool = True, motion: Motion | None = None,
                 cancel: Callable[[], bool] | None = None):
        """``clock``: the seconds the Time Limit is measured in (tests inject a fake one);
        ``meshes``: the scene's triangle meshes; ``debug_values``: whether the result carries
        the sampling's debug values (Renderer.render); ``motion``: motion blur, every pass
        with the grid of its time where the particles move (kernels/motion.py; ``grid`` is the
        frame's own, whose rest densities they share) and the camera of its time where the
        camera moves. ``cancel()`` is polled while the interior cache is built (Cancelled is
        raised: the grid keeps the cache it had; a large one takes seconds)."""
        import pyopencl as cl

        settings.validate()
        Renderer.check_ray_steps(grid, settings.step_size * grid.support)
        self.r, self.grid, self.particles, self.settings = renderer, grid, particles, settings
        self.base_grid, self.motion, self.camera = grid, motion, camera
        self.width, self.height = width, height
        self.region = region or Region.full(width, height)
        self.backdrop = swept_backdrop(settings, camera, motion, width, height, self.region)
        self.samples = int(settings.samples)
        dev = renderer.device
        self.passes = bool(passes)
        # without them a pass's tiles read back and add no debug values (a tenth of the
        # bytes a pass reads back; screen sampling's lists still carry them)
        self.debug_values = bool(debug_values)
        self.meshes = meshes if meshes is not None and meshes.present else renderer.no_meshes()
        self.base_meshes = self.meshes          # a pass's own under mesh motion (_move)
        self.world_map, size = renderer.world_map(settings.environment)
        self.world_shape = np.array([*size, int(settings.world_sampling), 0], np.int32)
        self.prog = renderer._grid_program(grid, self.passes, self.meshes.present)
        # the interior cache this render reads, pinned: a grid shared with a Rendered viewport
        # (render_engine/particle_cache.py) may switch to another preset's on the other thread
        self.cache_args = grid.cache_arguments()
        if settings.interior_cache and (motion is None or not motion.moves_particles):
            # (with moving particles each pass's grid builds its own)
            self.cache_args = build_interior_cache(grid, renderer.cache_defines(grid), int(settings.cache_cells),
                                                   cancel)
        self.group = renderer._group(self.prog.render_pass, grid)
        ctx, mf = dev.context, cl.mem_flags
        upload = lambda arr: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(arr, np.float32))
        materials = resolve_materials(materials, grid.rest_density)
        # pre-integration for the nominal world length of one coarse step (object scale included)
        scale = abs(np.linalg.det(particles.local_to_world[:3, :3])) ** (1 / 3)
        self.pi_length = float(settings.step_size * settings.coarse_step * grid.support * scale)
        self.inputs = [upload(pack_materials(materials, free_surface_level=settings.free_surface_level)),
                       upload(pack_transfer_functions(materials)),
                       upload(cached_preintegration(materials, self.pi_length)),
                       upload(pack_lights(settings.lights)),
                       upload(self._footprints(camera, width, height))]
        # adaptive screen sampling traces lists of frame pixels: a tile's blocks reach up to a
        # lattice stride beyond the region (their corners are traced, not written)
        self.screen = settings.screen_tolerance > 0.0     # the first pass samples adaptively
        reach = 2 * settings.screen_stride + 1 if self.screen else 0
        # detail first (kernels/adaptive.py): after the first pass that traced every pixel (the
        # second where the first samples the screen: its interpolated pixels have no sample of
        # their own), a pixel of detail has this many samples (a render of one has none to move)
        self.detail_after = 2 if self.screen else 1
        # (not with motion blur: a pixel's detail samples of several passes share one launch, so
        # they would share one time of the shutter)
        self.detail_samples = 1 if motion is not None else min(int(settings.detail_samples), self.samples)
        self.detail_count = 0             # pixels that got them
        self.detail_found = False         # whether they have been looked for
        self.detail_queue = None          # (ys, xs, cumulative predicted seconds) still to trace
        self.detail_next = 0
        self.detail_rate = 4.0            # their seconds over their predicted: edges are dear
        # the outputs of one launch: a region's pixels (and the blocks' corners beyond it), or
        # at least one pixel's detail samples (a region of a few pixels)
        n = self.list_capacity = max(min(self.region.w + reach, width) * min(self.region.h + reach, height),
                                     self.detail_samples)
        # the largest of the buffers below: the passes' values, else the colours
        renderer.check_frame_buffer(self.region, n, 4 * AUX_STRIDE if self.passes else 16, self.passes)
        self.out_buf = cl.Buffer(ctx, mf.READ_WRITE, 16 * n)
        self.access_buf = cl.Buffer(ctx, mf.READ_WRITE, 8 * n)
        self.debug_buf = cl.Buffer(ctx, mf.READ_WRITE, 8 * n)
        # the passes' per-pass values (a placeholder the kernel does not touch without them)
        self.aux_buf = cl.Buffer(ctx, mf.READ_WRITE, 4 * AUX_STRIDE * n if self.passes else 4)
        # adaptive sampling (kernels/adaptive.py) traces the pixels that have not converged
        self.adaptive_sampling = bool(settings.use_adaptive_sampling)
        detail_first = self.detail_samples > self.detail_after
        listed = self.screen or self.adaptive_sampling or detail_first
        self.list_buf = cl.Buffer(ctx, mf.READ_ONLY, 4 * n if listed else 4)
        # the screen fills' weights (render.cl screen_fill)
        self.side_weights = side_weights(max(SCREEN_STRIDES)) if self.screen else np.zeros((1, 1), np.float32)
        self.weights_buf = upload(self.side_weights)
        # its own kernel object: its arguments stay set between launches (the program's shared
        # one serves other renders too)
        self.list_kernel = cl.Kernel(self.prog.program, "render_pass") if listed else None
        self.list_args_pass = -1
        # the tiles' kernel likewise: a pass's tiles differ only in their region (setting every
        # argument took 0.4 ms a tile, a tenth of the host's time in a Reference frame)
        self.tile_kernel = cl.Kernel(self.prog.program, "render_pass")
        self.tile_args_pass = -1
        self.pixels_traced = 0
        self.aux = np.zeros((self.region.h, self.region.w, AUX_STRIDE) if self.passes else (0,), np.float64)
        self.accum = np.zeros((self.region.h, self.region.w, 4), np.float32)
        self.debug = np.zeros((self.region.h, self.region.w, 2), np.float32)
        self.counts = np.zeros((self.region.h, self.region.w), np.int32)
        # the half buffer of adaptive sampling: the sum of each pixel's 1st, 3rd, 5th ... samples
        self.half = np.zeros((self.region.h, self.region.w, 4), np.float32) if self.adaptive_sampling else None
        self.active = np.ones((self.region.h, self.region.w), bool)     # pixels the next pass traces
        self.unconverged = np.ones((self.region.h, self.region.w), bool)  # adaptive sampling's
        self.all_traced = True            # no pixel has stopped yet: every count is passes_done
        self.threshold = effective_threshold(settings.adaptive_threshold, self.samples)
        self.min_samples = effective_min_samples(settings.adaptive_min_samples, settings.adaptive_threshold,
                                                 self.samples)
        self.clock, self.time_limit = clock, float(settings.time_limit)
        self.stopped = False              # every pixel converged, or the time limit passed
        self.accesses = np.zeros(2, np.uint64)                 # primary rays, shadow rays
        self.cam_values = camera.cl_values(_local_from_world(particles), settings.filter_width)
        self.lighting = np.array([int(settings.single_scattering), int(settings.shadows),
                                  int(round(settings.shadow_step * 1000)),
                                  int(round(settings.shadow_sampling_factor * 1e6))], np.int32)
        self.passes_done, self.cancelled = 0, False
        self.pass_times: list = []
        # the first pass's tiles are sized by the rays' steps, later ones by what each pixel took
        self.pixel_seconds = np.zeros((self.region.h, self.region.w))
        self.predicted_cost = ray_steps(grid, particles, camera, width, height, self.region,
                                        settings.step_size * settings.coarse_step * grid.support)
        self.tiler = self._tiler(self.predicted_cost, seconds=False)
        if motion is not None:
            try:
                self._move(0, cancel)
            except BaseException:          # its buffers are the caller's only once it is made
                self.release()
                raise
        self.t_start = self.t_pass = time.perf_counter()
        self.clock_start = self.clock()   # the time limit counts the passes only, as Cycles'

    def _move(self, pass_index: int, cancel: Callable[[], bool] | None = None):
        """Motion blur: the grid (and interior cache) of the particles at this pass's time in
        place of the last pass's, and the camera's rays from its pose then. ``cancel()`` is
        polled while the cache is built (Cancelled)."""
        m = self.motion
        t, cam_values, grid = self.r.pass_pose(m, pass_index, self.base_grid, self.particles, self.camera,
                                               self.settings)
        if cam_values is not None:
            self.cam_values = cam_values
        if m.meshes is not None and self.base_meshes.present:
            self.meshes = self.base_meshes.over(build_device_mesh(self.r.device, m.meshes.at(m.fraction(t))))
        if grid is None:
            return
        try:
            cache_args = grid.cache_arguments()
            if self.settings.interior_cache:
                cache_args = build_interior_cache(grid, self.r.cache_defines(grid), int(self.settings.cache_cells),
                                                  cancel)
        except BaseException:              # this pass's grid (pass_pose's own) is not the render's yet
            grid.release()
            raise
        self.cache_args = cache_args
        if self.grid is not self.base_grid:
            self.grid.release()
        self.grid = grid

    def _footprints(self, camera: Camera, width: int, height: int) -> np.ndarray:
        """render.cl's footprint: the outline on the screen of the particles' box, then that
        of the meshes' (their tree's root box, world space; none without meshes): a pixel
        whose filter footprint meets neither is a miss without its ray."""
        grid, particles = self.grid, self.particles
        if self.motion is not None and (self.motion.camera_path is not None or self.motion.meshes is not None):
            return everywhere_footprint()          # the camera or the meshes move: every pixel may see them
        lo, hi = grid.box_lo[:3], grid.box_hi[:3]
        if self.motion is not None:                # every box over the shutter
            reach_lo, reach_hi = self.motion.reach()
            lo, hi = lo + reach_lo, hi + reach_hi
        box = footprint_lines(camera, particles.local_to_world, lo, hi, width, height)
        if not self.meshes.present:
            return np.concatenate([box, no_footprint()])
        lo, hi = self.meshes.device_mesh.root_box()
        return np.concatenate([box, footprint_lines(camera, np.eye(4), lo, hi, width, height)])

    @property
    def adaptive(self) -> bool:
        """Whether this pass samples the screen adaptively (kernels/screen.py: the first only)."""
        return pass_tolerance(self.settings.screen_tolerance, self.passes_done) > 0.0

    def _tiler(self, cost: np.ndarray, seconds: bool) -> Tiler:
        """Tiles of this pass. With adaptive screen sampling their edges lie on the pass's
        lattice lines (kernels/screen.py: lines of the frame, so a render border gets the full
        frame's pixels), and a tile's blocks reach at most one line beyond it: the tiler works
        on the region padded up to a line before it, _region_tile takes the padding off."""
        if not self.adaptive:
            return Tiler(self.region, self.group, cost, seconds=seconds)
        s, r = self.settings, self.region
        self.offset = lattice_offset(s.screen_stride, self.passes_done, s.seed)
        px, py = self.padding = ((r.x - self.offset[0]) % s.screen_stride, (r.y - self.offset[1]) % s.screen_stride)
        padded = Region(0, 0, r.w + px, r.h + py)
        # tiles of whole 4 x 4 blocks of the coarsest lattice: a smaller first tile would hold
        # about one block, all launch and no rays
        unit = max(GROUP, 4 * s.screen_stride)
        return Tiler(padded, unit, np.pad(cost, ((py, 0), (px, 0))), seconds=seconds)

    def _region_tile(self, tile: Region) -> Region | None:
        """The frame's pixels of one of the tiler's tiles (None: it holds only padding)."""
        if not self.adaptive:
            return tile
        px, py = self.padding
        x0, y0 = max(tile.x - px, 0), max(tile.y - py, 0)
        w, h = tile.x + tile.w - px - x0, tile.y + tile.h - py - y0
        return Region(self.region.x + x0, self.region.y + y0, w, h) if w > 0 and h > 0 else None

    @property
    def done(self) -> bool:
        return self.passes_done >= self.samples or self.stopped

    @property
    def sparse(self) -> bool:
        """Whether this pass traces only some pixels: those that have not converged and do not
        have its sample yet (detail first)."""
        return not self.active.all()

    def _after_pass(self):
        """Adaptive sampling's convergence check and the time limit, after a whole pass; the
        next pass traces the pixels that have not converged and lack its sample."""
        if self.time_limit > 0.0 and self.clock() - self.clock_start >= self.time_limit:
            self.stopped = True
        if self.adaptive_sampling and self.passes_done >= self.min_samples:
            self._converge()
        self.active = self.unconverged if self.all_traced else self.unconverged & (self.counts <= self.passes_done)

    def _converge(self):
        """Cycles' convergence check (kernels/adaptive.py) of the pixels still open."""
        n = np.maximum(self.counts, 1)[..., None].astype(np.float32)
        n_half = np.maximum((self.counts + 1) // 2, 1)[..., None].astype(np.float32)
        s = self.settings
        mean_all = Renderer._combine(self.accum / n, 1, s)
        mean_half = Renderer._combine(self.half / n_half, 1, s)
        error = pixel_error(mean_all, mean_half, with_alpha=s.transparent)
        converged = ~self.unconverged
        converged[self.unconverged] = error[self.unconverged] < self.threshold
        self.unconverged = ~spread_unconverged(converged)
        # a stopped pixel may open again next to one that has not converged, but its count
        # stays behind
        self.all_traced = self.all_traced and bool(self.unconverged.all())
        if not self.unconverged.any():
            self.stopped = True

    def _find_detail(self):
        """The pixels of detail (kernels/adaptive.py detail_pixels) of the image so far (every
        pixel has detail_after samples), queued for their samples up to detail_samples, with
        what each is predicted to cost (its pass's seconds a pixel, for each sample)."""
        s = self.settings
        shown = Renderer._combine(self.accum, self.detail_after, s)      # a new array: accum stays
        transmittance = self.accum[..., 3] / np.float32(self.detail_after)
        detail = detail_pixels(shown[..., :3], transmittance, s.detail_tolerance).ravel()
        if not detail.any():
            return
        self.all_traced = False           # the counts differ from here on
        # listed block by block, as a full launch's work-groups hold them: neighbours read the
        # same cells (shuffled, the 1M demo's Reference paid 4 times a ray of its full pass)
        order = block_order(self.region.h, self.region.w, self.group)
        ys, xs = np.divmod(order[detail[order]], self.region.w)
        self.detail_queue = (ys, xs, np.cumsum(self.pixel_seconds[ys, xs] * self.detail_more))
        self.detail_next = 0
        self.detail_count = len(ys)

    @property
    def detail_more(self) -> int:
        """The samples a detail pixel gets at once."""
        return self.detail_samples - self.detail_after

    def _detail_chunk(self):
        """The next of the queued detail pixels, about TARGET_LAUNCH_S of them (by their
        predicted cost, corrected by what the last chunk took), all their samples in one launch,
        added sample after sample as the passes would have added them."""
        ys, xs, cost = self.detail_queue
        start, more = self.detail_next, self.detail_more
        done = cost[start - 1] if start else 0.0
        limit = done + TARGET_LAUNCH_S / self.detail_rate
        n = int(np.searchsorted(cost, limit, side="right")) - start
        n = max(1, min(max(n, self.group * self.group), len(ys) - start, self.list_capacity // more))
        y, x = ys[start:start + n], xs[start:start + n]
        t0 = time.perf_counter()
        parts = self._start_list((y + self.region.y) * self.width + (x + self.region.x), self.detail_after, more)()
        seconds = time.perf_counter() - t0
        for k in range(more):
            self._accumulate((y, x), tuple(None if a is None else a[k * n:(k + 1) * n] for a in parts))
        predicted = cost[start + n - 1] - done
        if seconds >= RATE_MIN_S and predicted > 0.0:     # the edges' rays cost more than their tiles'
            self.detail_rate = float(np.clip(seconds / predicted, 0.25, 64.0))
        self.detail_next = start + n
        if self.detail_next >= len(ys):
            self.detail_queue = None

    def _kernel_values(self, region: Region, n_listed: int) -> dict:
        s = self.settings
        table, tf_buf, pi_buf, light_buf, footprint_buf = self.inputs
        return {
            **self.grid.particle_values(), **self.cache_args, "box_lo": self.grid.box_lo, "box_hi": self.grid.box_hi,
            **self.cam_values,
            "materials": table, "tf": tf_buf, "pi": pi_buf, "pi_length": np.float32(self.pi_length),
            "lights": light_buf, "n_lights": np.int32(len(s.lights)), "ambient": s.ambient_color,
            "world_map": self.world_map, "world_shape": self.world_shape,
            "footprint": footprint_buf,
            "bisection_steps": np.int32(s.bisection_steps),
            "volume_interface_steps": np.int32(s.bisection_steps if s.locate_volume_interfaces else 0),
            "lighting": self.lighting,
            "step_local": np.float32(s.step_size * self.grid.support), "interior_step": np.int32(s.interior_step_count),
            "coarse": np.int32(s.coarse_step),
            "seed": np.uint32(s.seed), "pass_index": np.uint32(self.passes_done),
            "min_transmittance": np.float32(s.min_transmittance), "sampling": s.sampling,
            "region": np.array([region.x, region.y, region.w, region.h], np.int32),
            "full_size": np.array([self.width, self.height], np.int32),
            "pixel_list": self.list_buf, "n_listed": np.int32(n_listed), "list_passes": np.int32(1),
            "pixel_group": np.int32(self.group),
            **self.meshes.values(),
            "accum": self.out_buf, "accesses": self.access_buf, "debug": self.debug_buf, "aux": self.aux_buf}

    def _trace(self, n: int, shape, debug: bool = True) -> Callable[[], tuple]:
        """Read back the n outputs of the launch just enqueued; the function returned waits for
        them: (radiance and transmittance (*shape, 4), the debug values (*shape, 2), the passes'
        values (*shape, aux) or None), each its own contiguous array: adding them to the
        accumulation reads them in order (a slice of one interleaved array, and making it,
        cost 5 ms a pass at 640 x 360); ``debug`` False: no debug values (None)."""
        import pyopencl as cl
        q = self.r.device.queue
        out = np.empty((n, 4), np.float32)
        counts = np.empty((n, 2), np.uint32)
        dbg = np.empty((n, 2), np.float32) if debug else None
        aux = np.empty((n, AUX_STRIDE), np.float32) if self.passes else None
        cl.enqueue_copy(q, counts, self.access_buf, is_blocking=False)
        if dbg is not None:
            cl.enqueue_copy(q, dbg, self.debug_buf, is_blocking=False)
        if aux is not None:
            cl.enqueue_copy(q, aux, self.aux_buf, is_blocking=False)
        last = cl.enqueue_copy(q, out, self.out_buf, is_blocking=False)

        def values():
            last.wait()                     # an in-order queue: the copies before it are done too
            # per column: a sum over the interleaved pairs into uint64 took 4 ms at 230k pixels
            self.accesses += np.array([counts[:, 0].sum(dtype=np.uint64), counts[:, 1].sum(dtype=np.uint64)])
            self.pixels_traced += n
            return (out.reshape(*shape, 4), None if dbg is None else dbg.reshape(*shape, 2),
                    None if aux is None else aux.reshape(*shape, AUX_STRIDE))
        return values

    @staticmethod
    def _joined(parts: tuple) -> np.ndarray:
        """One (..., 4 + 2 + aux) array of _trace's parts (what screen sampling's refine takes)."""
        return np.concatenate([p for p in parts if p is not None], axis=-1)

    def _trace_list(self, indices: np.ndarray):
        """Start tracing the frame's pixels ``indices`` (y * width + x); the function returned
        waits for their display levels and values (kernels/screen.py refine)."""
        pending = self._start_list(indices)

        def levels_and_values():           # refine fills the blocks it has decided meanwhile
            values = self._joined(pending())
            shown = Renderer._combine(values[:, :4], 1, self.settings)
            return display_levels(shown[:, :3], values[:, 3]), values
        return levels_and_values

    def _start_list(self, indices: np.ndarray, first: int | None = None, passes: int = 1) -> Callable[[], tuple]:
        """Start tracing the frame's pixels ``indices`` (y * width + x): their sample of this
        pass, or of the ``passes`` passes from index ``first`` on (at most list_capacity
        samples in all); the function returned waits for their values (_trace's parts, each
        (passes x n, channels), pass after pass)."""
        import pyopencl as cl
        q, n = self.r.device.queue, len(indices)
        cl.enqueue_fill_buffer(q, self.out_buf, np.float32(0), 0, 16 * n * passes)
        cl.enqueue_copy(q, self.list_buf, indices.astype(np.uint32))
        # a pass's launches differ only in the list's length: the other arguments are set once
        # per pass (setting forty of them took longer than a small list's rays)
        if self.list_args_pass != self.passes_done:
            set_arguments(self.list_kernel, **self._kernel_values(Region.full(self.width, self.height), n))
            self.list_args_pass = self.passes_done
        set_argument(self.list_kernel, "n_listed", np.int32(n))
        set_argument(self.list_kernel, "pass_index", np.uint32(self.passes_done if first is None else first))
        set_argument(self.list_kernel, "list_passes", np.int32(passes))
        items = self.group * self.group
        relaunch(self.list_kernel, q, (-(-n * passes // items) * items,), (items,))
        return self._trace(n * passes, (n * passes,))

    def _fill_blocks(self, payload: np.ndarray, blocks: np.ndarray, last: tuple[int, int]):
        """Screen sampling's fills of one tile's window on the device (kernels/screen.py refine's
        ``fill``; render.cl screen_fill): one launch for every block of the tile, where the
        host's NumPy fills took a handful of calls per block size at every level (a third of a
        one-pass Fast frame's host time)."""
        import pyopencl as cl
        q, ctx, mf = self.r.device.queue, self.r.device.context, cl.mem_flags
        wh, ww, channels = payload.shape
        src = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=payload)
        block_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(blocks))
        dst = cl.Buffer(ctx, mf.WRITE_ONLY, payload.nbytes)
        marks = cl.Buffer(ctx, mf.READ_WRITE, wh * ww)
        try:
            cl.enqueue_fill_buffer(q, marks, np.uint8(0), 0, wh * ww)
            kernel = self.prog.screen_fill
            launch(kernel, q, *work_items(kernel, q, len(blocks)), blocks=block_buf, n_blocks=np.int32(len(blocks)),
                   last=np.array(last, np.int32), width=np.int32(ww), channels=np.int32(channels),
                   f=self.weights_buf, side_stride=np.int32(self.side_weights.shape[1]), payload=src, out=dst,
                   filled=marks)
            values = np.empty_like(payload)
            filled = np.empty((wh, ww), np.uint8)
            cl.enqueue_copy(q, values, dst, is_blocking=False)
            cl.enqueue_copy(q, filled, marks, is_blocking=True)
        finally:
            for buf in (src, block_buf, dst, marks):
                buf.release()
        return values, filled.view(bool)

    def _accumulate(self, where, parts: tuple, traced: np.ndarray | None = None):
        """Add one pass's values at ``where`` (a slice pair or index arrays of the region):
        _trace's parts, or one joined array (screen sampling's); ``traced``: the pixels of a
        slice pair that have a sample in them (the others' values are zeros), None: all."""
        if isinstance(parts, np.ndarray):
            parts = (parts[..., :4], parts[..., 4:6], parts[..., 6:] if self.passes else None)
        rgba_t, dbg, aux = parts
        bad = ~np.isfinite(rgba_t).all(axis=-1)
        if bad.any():
            raise NonFiniteImage(f"{int(bad.sum())} pixels came out NaN or infinite: a phase's density-scaled "
                                 "coefficients times the SPH density exceed the float32 range")
        if self.half is not None:
            if self.all_traced:
                # every pixel has had every pass so far: one parity for all (the per-pixel
                # choice, in float64, took 5 ms a pass at 640 x 360)
                if self.passes_done % 2 == 0:                            # samples 1, 3, 5 ...
                    self.half[where] += rgba_t
            else:
                first_of_two = self.counts[where] % 2 == 0               # samples 1, 3, 5 ... of the pixel
                if traced is not None:
                    first_of_two &= traced
                self.half[where] += np.where(first_of_two[..., None], rgba_t, np.float32(0.0))
        self.accum[where] += rgba_t
        if dbg is not None:
            self.debug[where] += dbg
        if self.passes:
            self.aux[where] += aux
        self.counts[where] += 1 if traced is None else traced

    def _launch_sparse(self, tile: Region) -> int:
        """Trace the pixels of ``tile`` that this pass traces (not converged, not ahead of it);
        returns how many. They are listed block by block (``block_order``), as a full launch's
        work-groups hold them, and their values are added as the tile's, zeros elsewhere (the
        index pairs' scattered sums took twice as long: 24 ms a pass at 640 x 360)."""
        y0, x0, h, w = tile.y - self.region.y, tile.x - self.region.x, tile.h, tile.w
        where = (slice(y0, y0 + h), slice(x0, x0 + w))
        traced = self.active[where]
        order = block_order(h, w, self.group)
        listed = order[traced.ravel()[order]]
        if len(listed) == 0:
            return 0
        frame = (listed // w + tile.y) * self.width + (listed % w + tile.x)
        values = self._start_list(frame)()
        self._accumulate(where, tuple(None if v is None else _placed(v, listed, h, w) for v in values), traced)
        return len(listed)

    def _launch(self, tile: Region):
        import pyopencl as cl
        q, s = self.r.device.queue, self.settings
        y0, x0 = tile.y - self.region.y, tile.x - self.region.x
        if self.adaptive:
            values, _, _ = refine(self._trace_list, self.width, self.height, (tile.x, tile.y, tile.w, tile.h),
                                  s.screen_stride, self.offset, s.screen_tolerance, fill=self._fill_blocks)
        else:
            cl.enqueue_fill_buffer(q, self.out_buf, np.float32(0), 0, 16 * tile.w * tile.h)
            if self.tile_args_pass != self.passes_done:
                set_arguments(self.tile_kernel, **self._kernel_values(tile, 0))
                self.tile_args_pass = self.passes_done
            else:
                set_argument(self.tile_kernel, "region", np.array([tile.x, tile.y, tile.w, tile.h], np.int32))
            relaunch(self.tile_kernel, q, *launch_shape(tile.w, tile.h, self.group))
            values = self._trace(tile.w * tile.h, (tile.h, tile.w), self.debug_values)()
        self._accumulate((slice(y0, y0 + tile.h), slice(x0, x0 + tile.w)), values)

    def step(self, budget_s: float, cancel: Callable[[], bool] | None = None, stop_after_pass: bool = False):
        """Render tiles for about ``budget_s`` seconds (at least one tile)."""
        t_end = time.perf_counter() + budget_s
        while not self.done:
            if cancel is not None and cancel():
                self.cancelled = True
                return
            if self.detail_queue is not None:                  # the pass's detail samples
                self._detail_chunk()
                if time.perf_counter() >= t_end:
                    break
                continue
            tile = self.tiler.next_tile()
            if tile is None:                                   # a pass is complete
                if self.passes_done + 1 == self.detail_after < self.detail_samples and not self.detail_found:
                    self.detail_found = True
                    self._find_detail()
                    continue
                now = time.perf_counter()
                self.pass_times.append(now - self.t_pass)
                self.t_pass = now
                self.passes_done += 1
                self._after_pass()
                if self.done:              # no pass follows: no tiles to size for it
                    break
                if self.motion is not None:
                    try:
                        self._move(self.passes_done, cancel)
                    except Cancelled:      # Esc during the next pass's cache: the passes done stand
                        self.cancelled = True
                        return
                # tiles sized by what each pixel took, unless that pass interpolated most of
                # them and this one traces every pixel: then by the rays' predicted steps again;
                # a sparse pass's cost is that of its pixels still traced
                previous = pass_tolerance(self.settings.screen_tolerance, self.passes_done - 1)
                after_screen = previous > 0.0 and not self.adaptive
                self.tiler = (self._tiler(self.predicted_cost, seconds=False) if after_screen
                              else self._tiler(self.pixel_seconds * self.active, seconds=True))
                if stop_after_pass:
                    break
                continue
            pixels = self._region_tile(tile)
            if pixels is None:
                continue
            t0 = time.perf_counter()
            y0, x0 = pixels.y - self.region.y, pixels.x - self.region.x
            if self.sparse:
                traced = self._launch_sparse(pixels)
                dt = time.perf_counter() - t0
                mask = self.active[y0:y0 + pixels.h, x0:x0 + pixels.w]
                self.pixel_seconds[y0:y0 + pixels.h, x0:x0 + pixels.w][mask] = dt / max(traced, 1)
            else:
                self._launch(pixels)
                dt = time.perf_counter() - t0
                self.pixel_seconds[y0:y0 + pixels.h, x0:x0 + pixels.w] = dt / (pixels.w * pixels.h)
            self.tiler.record(tile, dt)
            if time.perf_counter() >= t_end:
                break

    def image(self) -> np.ndarray:
        """Premultiplied RGBA (h, w, 4) from the samples so far (background where none)."""
        n = np.maximum(self.counts, 1)[..., None].astype(np.float32)
        mean = self.accum / n
        mean[self.counts == 0] = (0.0, 0.0, 0.0, 1.0)          # nothing yet: fully transparent
        return Renderer._combine(mean, 1, self.settings, self.backdrop)

    def result(self) -> RenderResult:
        grid, s = self.grid, self.settings
        if self.passes_done:
            uniform = (self.counts == self.passes_done).all()
            rgba = Renderer._combine(self.accum, self.passes_done, s, self.backdrop) if uniform else self.image()
        else:
            rgba = Renderer._combine(np.dstack([np.zeros((self.region.h, self.region.w, 3), np.float32),
                                                np.ones((self.region.h, self.region.w, 1), np.float32)]), 1, s,
                                     self.backdrop)
        debug = self.debug / np.maximum(self.counts, 1)[..., None] if self.debug_values else None
        stats = {"particles": grid.count, "phases": len(self.particles.phase_values),
                 "resolution": (self.width, self.height),
                 "region": (self.region.x, self.region.y, self.region.w, self.region.h),
                 "preprocess_ms": sum(grid.timings_ms.values()), **{f"{k}_ms": v for k, v in grid.timings_ms.items()},
                 "render_s": time.perf_counter() - self.t_start, "pass_s": self.pass_times,
                 "device": self.r.device.label, "particle_accesses": int(self.accesses[0]),
                 "shadow_accesses": int(self.accesses[1]), "p_min": s.p_min, "p_max": s.p_max,
                 "pixels_traced": self.pixels_traced, "samples_per_pixel": self.counts.copy(),
                 "detail_pixels": self.detail_count,
                 "stopped_early": bool(self.stopped)}
        passes = (finish_passes(self.aux, self.accum[..., 3], self.counts, s, self.backdrop)
                  if self.passes and self.passes_done else None)
        return RenderResult(rgba, self.passes_done, self.cancelled, stats,
                            importance=None if debug is None else debug[..., 0],
                            probability=None if debug is None else debug[..., 1], passes=passes)

    def release(self):
        for buf in (*self.inputs, self.out_buf, self.access_buf, self.debug_buf, self.aux_buf, self.list_buf,
                    self.weights_buf):
            buf.release()
        self.inputs = []
        if self.grid is not self.base_grid:       # a pass's grid of motion blur
            self.grid.release()
            self.grid = self.base_grid
