"""Rendered viewport shading: view_update exports and grids the particles when they changed
(an edit of a material, a lamp or the camera reuses them); every redraw
advances a ProgressiveRender by a short time slice at a fraction of the viewport resolution
and draws what it has, so the image refines from a noisy first pass while the UI stays live.
A new grid (and its interior cache) is built on a worker thread while the viewport keeps
showing its last image: the UI waits only for the export, which must read Blender's data on
its own thread.
"""
from __future__ import annotations

import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import bpy
import numpy as np

from ..kernels.renderer import NonFiniteImage, ProgressiveRender, Region, background_image
from ..kernels.scene import Camera
from .particle_cache import ViewportParticles
from .world import rendered_world

# Seconds of rendering per redraw: the viewport stays responsive.
DRAW_BUDGET_S = 0.08


def _array(matrix) -> np.ndarray:
    return np.array([list(row) for row in matrix], dtype=np.float64)


def camera_from_view(view_matrix, window_matrix, is_perspective: bool) -> Camera:
    """kernels Camera of a 3D viewport (or any view/projection pair, e.g. a camera's
    ``matrix_world.inverted()`` and ``calc_matrix_camera``): the image plane is the near
    plane, unprojected from normalised device coordinates."""
    view, window = _array(view_matrix), _array(window_matrix)
    inverse = np.linalg.inv(window @ view)

    def unproject(x, y, z):
        p = inverse @ np.array([x, y, z, 1.0])
        return p[:3] / p[3]

    bl, br, tl = unproject(-1, -1, -1), unproject(1, -1, -1), unproject(-1, 1, -1)
    far = unproject(0, 0, 1)
    view_inv = np.linalg.inv(view)
    origin = view_inv[:3, 3]
    forward = -view_inv[:3, 2] / np.linalg.norm(view_inv[:3, 2])
    near_depth = float(np.dot(bl - origin, forward))
    far_depth = float(np.dot(far - origin, forward))
    return Camera(origin, forward, bl, br - bl, tl - bl, not is_perspective, near_depth, far_depth)


def view_camera(scene, rv3d) -> Camera:
    """The kernels Camera of a 3D view: looking through the scene's camera, with its depth of
    field (as Cycles' viewport); any other view a pinhole."""
    from .scene_export import camera_lens
    camera = camera_from_view(rv3d.view_matrix, rv3d.window_matrix, rv3d.is_perspective)
    if rv3d.view_perspective == "CAMERA" and scene.camera is not None and scene.camera.type == "CAMERA":
        camera.lens = camera_lens(scene.camera)
    return camera


# The worker that builds the viewports' new grids (one at a time: a build uses both cores)
_builder = None
_builder_lock = threading.Lock()


def _worker() -> ThreadPoolExecutor:
    global _builder
    with _builder_lock:
        if _builder is None:
            _builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sph-viewport-grid")
        return _builder


# Every build not yet stopped: shutdown cancels them (disabling the add-on waits for one
# build step, not for a whole build: at 10M particles a grid and cache take about a second)
_builds = weakref.WeakSet()


def shutdown():
    """Stop the worker (the add-on is disabled): builds are cancelled, the running one at its
    next step, and waited for."""
    global _builder
    with _builder_lock:
        builder, _builder = _builder, None
        builds = list(_builds)
    for build in builds:
        build.cancel()
    if builder is not None:
        builder.shutdown(wait=True, cancel_futures=True)


class _Build:
    """A grid being built on the worker for the session's newest export (``args``: GridCache
    grid_for's), with its interior cache every ``cache_cells`` grid cells (None: none).
    ``cancel()`` makes it stop at its next step (Renderer.prepare polls it); ``wait()`` until
    it has stopped. ``doing``: what the viewport's status line says meanwhile."""

    def __init__(self, grids, args: tuple, cache_cells, doing: str = "building the grid"):
        self.args, self.cache_cells, self.doing = args, cache_cells, doing
        self.stop = threading.Event()
        self.future = _worker().submit(self._run, grids, args, cache_cells)
        with _builder_lock:
            _builds.add(self)

    def serves(self, args: tuple, cache_cells) -> bool:
        """Whether this build's grid is the one ``args`` (grid_for's) ask for, with the
        interior cache every ``cache_cells`` grid cells (a preset change asks for another)."""
        from .particle_cache import GridCache, same_grid_input
        (renderer, particles, *grid_settings), (my_renderer, my_particles, *my_settings) = args, self.args
        return (cache_cells == self.cache_cells
                and GridCache.key_for(renderer, *grid_settings) == GridCache.key_for(my_renderer, *my_settings)
                and same_grid_input(my_particles, particles))

    def _run(self, grids, args, cache_cells):
        from ..kernels.cache import build_interior_cache
        grid = grids.grid_for(*args, cancel=self.stop.is_set)
        if cache_cells is not None and not self.stop.is_set():
            renderer = args[0]
            build_interior_cache(grid, renderer.cache_defines(grid), int(cache_cells), cancel=self.stop.is_set)
        return grid

    def cancel(self):
        self.stop.set()

    def wait(self):
        try:
            self.future.result()
        except BaseException:  # noqa: BLE001 - a superseded build's end, whatever it was
            pass


# Render settings outside Scene.sph that a viewport image depends on
_RENDER_FIELDS = ("film_transparent", "filter_size", "use_motion_blur")


def scene_signature(depsgraph) -> tuple:
    """What a Scene-only update can change that the viewport renders: the scene's SPH settings,
    its film, world, camera and frame, and which objects are visible (hiding one with its eye
    tags only the Scene); a selection or a colour-management edit changes none of them."""
    scene = depsgraph.scene
    sph = scene.sph
    values = tuple((p.identifier, tuple(v) if hasattr(v := getattr(sph, p.identifier), "__len__")
                    and not isinstance(v, str) else v)
                   for p in sph.bl_rna.properties if p.type not in {"POINTER", "COLLECTION"})
    render = tuple(getattr(scene.render, name) for name in _RENDER_FIELDS)
    world = rendered_world(scene, depsgraph.view_layer)
    ids = tuple(None if x is None else x.as_pointer() for x in (world, scene.camera))
    visible = frozenset(obj.original.as_pointer() for obj in depsgraph.objects)
    return values, render, ids, scene.frame_current, scene.frame_subframe, visible


def only_the_scene_updated(depsgraph) -> bool:
    """Whether this update tagged nothing but the Scene itself (a selection, the active object)."""
    return all(isinstance(u.id, bpy.types.Scene) for u in depsgraph.updates)


class ViewportSession:
    """What a viewport engine keeps between redraws (the engine instance lives as long as the
    viewport shows rendered shading): the exported particles and their grid, reused across
    edits that leave the particles alone (particle_cache.ViewportParticles), and the
    progressive render of the current view. ``background``: a grid to build is built on the
    worker thread (the engine's sessions; ``frame`` shows the last image until it is there),
    else in ``update``."""

    def __init__(self, background: bool = False):
        self.particles = ViewportParticles()
        self.exported = None
        self.grid = None
        self.error = None
        self.job = None
        self.key = None
        self.texture = None
        self.meshes, self.mesh_accelerators = None, {}
        self.background = background
        self.building = None             # _Build of the grid the newest export needs
        self.last_image = None           # the last image drawn: shown while a grid builds
        self.renderer = None             # the one of the last update: its device holds the grid
        self.signature = None            # scene_signature at the last update
        self.empty = False               # no particles to draw (an empty time-series frame): the world

    def update(self, depsgraph, renderer, scene_settings, cache_cells=None):
        """view_update: restart the render with the scene as it is now. The particles are
        exported and gridded again only when they changed (``depsgraph.updates``).
        ``cache_cells``: the spacing of the interior cache the viewport's preset reads, built
        with a new grid on the worker (None: at the first redraw, if the preset reads one)."""
        from ..kernels.device import OpenCLUnavailable
        from ..kernels.particles import ParticleDataError
        from .mesh_export import device_meshes
        from .scene_export import EmptyFrame, export_lights
        signature = scene_signature(depsgraph), cache_cells
        if (self.job is not None and renderer is self.renderer and signature == self.signature
                and only_the_scene_updated(depsgraph)):
            return                           # nothing rendered changed: the refinement goes on
        self.signature = signature
        self._stop_job()
        if renderer is not self.renderer:    # another device: nothing of the last one's is kept
            self.release()
            self.renderer = renderer
        try:
            exported = self.particles.update(depsgraph)
            self.lights, _ = export_lights(depsgraph, exported)
            self.meshes, _, _ = device_meshes(depsgraph, self.mesh_accelerators, renderer)
            args = (renderer, exported.particles, scene_settings.kernel, scene_settings.importance_bins,
                    scene_settings.importance_iterations)
            if self.building is not None and self.building.serves(args, cache_cells):
                self.exported, self.error = exported, None      # a colour edit while it builds: it goes on
                return
            self._end_build()
            grids = self.particles.grids
            grid = grids.current(*args)
            # on the worker: a new grid, or the interior cache the preset reads on a grid that
            # lacks it (another preset's F12 or viewport built it): the first redraw would
            # build it on the UI thread (at 10M particles 0.2-0.6 s)
            if self.background and (grid is None or (cache_cells is not None and not grid.has_cache(cache_cells))):
                doing = "building the grid" if grid is None else "building the interior cache"
                self.grid, self.building = None, _Build(grids, args, cache_cells, doing)
            else:
                self.grid = grids.grid_for(*args)
            self.exported, self.error = exported, None
        except (ParticleDataError, OpenCLUnavailable, ValueError) as exc:
            self.release()
            self.exported, self.error = None, str(exc)
            self.empty = isinstance(exc, EmptyFrame)     # drawn as the world, as F12 renders it
        else:
            self.empty = False

    def _end_build(self):
        """Stop a build the newest export no longer needs (at its next step) and wait for it:
        the session's grids are then touched by one thread at a time."""
        if self.building is not None:
            self.building.cancel()
            self.building.wait()
            self.building = None

    def _built(self) -> bool:
        """Whether the grid being built is there (then it is the session's), or its error."""
        from ..kernels.device import OpenCLUnavailable
        from ..kernels.particles import ParticleDataError
        if self.building is None:
            return True
        if not self.building.future.done():
            return False
        try:
            self.grid = self.building.future.result()
        except (ParticleDataError, OpenCLUnavailable, ValueError) as exc:
            self.exported, self.error = None, str(exc)
        except Exception as exc:  # noqa: BLE001 - a driver error ends the build, not the viewport
            kind = "OpenCL error" if type(exc).__module__.startswith("pyopencl") else type(exc).__name__
            self.exported, self.error = None, f"{kind}: {exc}"
        finally:
            self.building = None
        return True

    def frame(self, renderer, settings, camera: Camera, width: int, height: int, key,
              region: Region | None = None) -> np.ndarray | None:
        """Advance the progressive render of this view by one slice; RGBA (of ``region`` of
        the width x height view, default all of it) or None. While a grid is built, the last
        image (of any size), or None before the first."""
        from ..kernels.device import OpenCLUnavailable
        if self.empty:                  # as F12's empty frame
            return background_image(settings, camera, width, height, region)
        if not self._built():
            return self.last_image
        if self.grid is None:
            return None
        if key != self.key or self.job is None:
            if self.job is not None:
                self.job.release()
                self.job = None
            settings.lights = self.lights
            try:
                self.job = ProgressiveRender(renderer, self.grid, self.exported.particles, camera,
                                             self.exported.materials, settings, width, height, region=region,
                                             meshes=self.meshes)
            except (ValueError, OpenCLUnavailable) as exc:  # a support radius far too small to march;
                self.release()                              # a render program that failed its self-check
                self.error = str(exc)
                return None
            self.key = key
        if not self.job.done:
            try:
                self.job.step(DRAW_BUDGET_S)
            except NonFiniteImage as exc:               # coefficients past float32: said, not drawn
                self._stop_job()
                self.error = str(exc)
                return None
        self.last_image = self.job.image()
        return self.last_image

    @property
    def converged(self) -> bool:
        return self.empty or (self.job is not None and self.job.done)

    def _stop_job(self):
        if self.job is not None:
            self.job.release()
        self.job, self.key = None, None

    def release(self):
        """Free the render's and the grid's device buffers."""
        self._stop_job()
        self._end_build()
        self.particles.release()
        self.grid = None
        self.meshes, self.mesh_accelerators = None, {}


def camera_border(scene, rv3d, width: int, height: int) -> Region | None:
    """Looking through the camera with Output › Render Region on: the pixels of a width x
    height view that the region of the camera's frame covers (the viewport renders only
    those, as Cycles' does); None otherwise."""
    camera = scene.camera
    r = scene.render
    if rv3d.view_perspective != "CAMERA" or not r.use_border or camera is None or camera.type != "CAMERA":
        return None
    to_view = _array(rv3d.window_matrix) @ _array(rv3d.view_matrix)
    corners = np.array([list(camera.matrix_world @ v) + [1.0] for v in camera.data.view_frame(scene=scene)])
    projected = corners @ to_view.T
    ndc = projected[:, :2] / projected[:, 3:4]
    xs, ys = (ndc[:, 0] + 1) * 0.5 * width, (ndc[:, 1] + 1) * 0.5 * height
    x0, x1 = xs.min() + np.array([r.border_min_x, r.border_max_x]) * (xs.max() - xs.min())
    y0, y1 = ys.min() + np.array([r.border_min_y, r.border_max_y]) * (ys.max() - ys.min())
    x0, x1 = int(np.clip(np.floor(x0), 0, width - 1)), int(np.clip(np.ceil(x1), 1, width))
    y0, y1 = int(np.clip(np.floor(y0), 0, height - 1)), int(np.clip(np.ceil(y1), 1, height))
    return Region(x0, y0, max(1, x1 - x0), max(1, y1 - y0))


def draw(engine, session: ViewportSession, context, depsgraph, renderer, settings):
    """view_draw: render a slice, upload it, draw it over the viewport, ask for another redraw
    until converged."""
    import gpu
    from gpu_extras.presets import draw_texture_2d

    region, rv3d = context.region, context.region_data
    scene = depsgraph.scene
    scale = scene.sph.viewport_resolution
    width, height = max(1, int(region.width * scale)), max(1, int(region.height * scale))
    camera = view_camera(scene, rv3d)
    border = camera_border(scene, rv3d, width, height)
    key = (width, height, tuple(map(tuple, rv3d.view_matrix)), tuple(map(tuple, rv3d.window_matrix)), camera.lens,
           border)
    rgba = session.frame(renderer, settings, camera, width, height, key, border)
    building = session.building.doing if session.building is not None else ""
    if rgba is None:
        engine.update_stats("", f"SPH Stochastic: {building or session.error or 'nothing to render'}")
        if building:
            engine.tag_redraw()                     # look again until it is there
        return
    h, w = rgba.shape[:2]                           # the last image while a grid builds: its own size
    pixels = gpu.types.Buffer("FLOAT", w * h * 4, np.ascontiguousarray(rgba, np.float32).ravel())
    texture = gpu.types.GPUTexture((w, h), format="RGBA16F", data=pixels)
    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(scene)
    if border is not None and (h, w) == (border.h, border.w):      # the render region's pixels only
        sx, sy = region.width / width, region.height / height
        draw_texture_2d(texture, (border.x * sx, border.y * sy), border.w * sx, border.h * sy)
    else:
        draw_texture_2d(texture, (0, 0), region.width, region.height)
    engine.unbind_display_space_shader()
    gpu.state.blend_set("NONE")
    if building:
        engine.update_stats("", f"SPH Stochastic: {building}")
        engine.tag_redraw()
        return
    if session.empty:
        engine.update_stats("", f"SPH Stochastic: {session.error}")
        return
    job = session.job
    engine.update_stats("", f"SPH Stochastic | pass {job.passes_done}/{job.samples} | "
                            f"{job.particles.count:,} particles")
    if not session.converged:
        engine.tag_redraw()
