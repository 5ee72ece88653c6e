"""The final render (F12, `bpy.ops.render.render`, `blender -b`): Blender's scene through the
kernels into the render result, as BlendLuxCore's engine/final.py keeps it apart from the
RenderEngine class, whose render() only hands over to FinalRender."""
import math
import threading
import time
import traceback

import numpy as np

import bpy

from ..kernels.device import OpenCLUnavailable, check_failure
from ..kernels.motion import MeshMotion, Motion, shutter_times
from ..kernels.particles import ParticleDataError
from ..kernels.passes import lift_negative_light
from ..kernels.renderer import Cancelled, NonFiniteImage, Region, Renderer, background_image
from ..kernels.scene import RenderSettings, preset_fields
from ..scene_data.presets import PRESET_PROPERTIES, preset_field_value
from ..scene_data import series
from ..scene_data.cycles_meshes import particles_cycles_draws
from ..scene_data.views import render_views
from ..scene_data.preferences import device_preference
from ..render_passes import ENGINE_SOURCES, enabled_passes, needs_compositor_passes, needs_every_pixel_traced, pixels
from .. import session_state
from .next_frame import pipeline as next_frame
from .particle_cache import GridCache
from .mesh_export import affine, device_meshes, exported_parts
from .progress import progress_line
from .scene_export import EmptyFrame, export_camera, export_lights, export_particles
from .world import world_lighting

# The status and console line while the driver compiles the kernels a render needs
COMPILING = "compiling kernels (first run only)"
# The image in progress goes into Blender's render result at most this often (wall seconds),
# as Cycles updates its display periodically rather than after every sample: making the image
# and handing it over cost about 6 ms of host time a pass at 640 x 360, a tenth of a pass that
# misses everything. The first pass's image is shown at once, the result after the last always.
DISPLAY_INTERVAL_S = 0.2

# Kept at module level: Blender frees the engine after every frame.
_renderers: dict = {}
# Stats of the newest finished render (for scripts and tests).
last_render_stats: dict = {}
# The newest F12 grid, kept for the next render: a frame whose particles are bit for bit the
# same (an edit of a material, a lamp or the camera) renders without building it again.
final_grids = GridCache()
# The BVH of the newest frame's meshes per renderer: a frame whose meshes are the same (a
# fluid over a static container) reuses it.
_mesh_accelerators: dict = {}
# Set by request_cancel() from another thread (a script's watchdog); cleared per render.
_cancel_requested = threading.Event()


def request_cancel():
    """Ask the running render to stop, as Esc does (safe to call from any thread)."""
    _cancel_requested.set()


def get_renderer(preference):
    """The Renderer for a device preference, kept across frames; made again when its device
    failed a self-check (kernels/self_check.py) and was not named: the choice passes it over."""
    key = preference or "auto"
    kept = _renderers.get(key)
    if kept is None or (check_failure(kept.device) and not kept.named):
        _renderers[key] = kept = Renderer(preference=preference)
    return kept


def render_settings(scene, view_layer=None) -> RenderSettings:
    s = scene.sph
    if s.preset == "CUSTOM":
        sampling = {field: preset_field_value(field, getattr(s, prop)) for field, prop in PRESET_PROPERTIES.items()}
        sampling.update(step_size=s.step_size, shadow_step=s.shadow_step)
    else:
        sampling = preset_fields(s.preset, s.step_size, s.shadow_step)
    world = world_lighting(scene, view_layer)
    return RenderSettings(kernel=s.kernel, samples=s.samples, seed=s.seed, min_transmittance=s.min_transmittance,
                          background=world.background, environment=world.environment, ambient=world.ambient,
                          transparent=scene.render.film_transparent, filter_width=scene.render.filter_size,
                          bisection_steps=s.bisection_steps,
                          single_scattering=s.use_single_scattering, shadows=s.use_shadows,
                          world_volume_light=s.use_world_volume_light, world_sampling=s.use_world_sampling,
                          use_adaptive_sampling=s.use_adaptive_sampling, adaptive_threshold=s.adaptive_threshold,
                          adaptive_min_samples=s.adaptive_min_samples, time_limit=s.time_limit,
                          detail_samples=s.detail_samples, detail_tolerance=s.detail_tolerance, **sampling)


def stable_mattes(mattes: np.ndarray, matte_index: list) -> np.ndarray:
    """The render's mattes (h, w, slots) renumbered: slot k's into matte ``matte_index[k]``."""
    out = np.zeros_like(mattes)
    for slot, matte in enumerate(matte_index):
        out[..., matte] += mattes[..., slot]
    return out


def frame_size(scene):
    """Full frame size and the render region (render border) in pixels."""
    r = scene.render
    w = max(1, int(r.resolution_x * r.resolution_percentage / 100))
    h = max(1, int(r.resolution_y * r.resolution_percentage / 100))
    if not r.use_border:
        return w, h, Region.full(w, h)
    # Blender truncates both border edges to whole pixels, multiplying in single precision
    # (its render result is this size: a rounded edge gave a result a pixel wider or shifted)
    x0, x1 = (int(np.float32(edge) * np.float32(w)) for edge in (r.border_min_x, r.border_max_x))
    y0, y1 = (int(np.float32(edge) * np.float32(h)) for edge in (r.border_min_y, r.border_max_y))
    return w, h, Region(x0, y0, max(1, x1 - x0), max(1, y1 - y0))


def may_move(obj) -> bool:
    """Whether the object's pose can change with time: it or a parent has animation data
    (keys, drivers), constraints or rigid-body settings (else the shutter's evaluation, three
    depsgraph updates, is skipped)."""
    while obj is not None:
        if obj.animation_data is not None or len(obj.constraints) or obj.rigid_body is not None:
            return True
        obj = obj.parent
    return False


def unblurred_motion(scene) -> list[str]:
    """What moves over the shutter that this engine's motion blur leaves sharp, one warning
    each: a particle object's own keyed pose (its velocity attribute moves its particles) and a
    mesh's keyed deformation (shape keys; Cycles' Deformation blur)."""
    out = []
    for obj in scene.objects:
        if obj.type != "MESH" or obj.hide_render:
            continue
        if obj.sph.is_particles:
            if may_move(obj):
                out.append(f"object '{obj.name}': its animated transform is not motion blurred here "
                           "(its particles move by their velocity attribute)")
        elif getattr(getattr(obj.data.shape_keys, "animation_data", None), "action", None) is not None:
            out.append(f"object '{obj.name}': its shape keys' deformation is not motion blurred here "
                       "(its object's motion is)")
    return out


class FinalRender:
    """One view layer of one frame: export, grid, passes of the stochastic renderer, the result
    and its passes written into Blender's render result. Every failure ends the frame with a
    report and a background image (fail()), never an exception out of the engine, which would
    take Blender down."""

    def __init__(self, engine, depsgraph):
        self.engine, self.depsgraph = engine, depsgraph
        # the scene as this render's depsgraph evaluated it: an animation render (-a, the farm)
        # or another scene's render evaluates its own depsgraph and writes nothing back to the
        # originals, whose camera, lens, world and animated settings stay at the UI's frame
        self.scene = depsgraph.scene_eval
        self.view_layer = depsgraph.view_layer.name
        self.width, self.height, self.region = frame_size(self.scene)
        self.settings = None
        self.extra = []
        self.prepare_compiled = False
        self.prepared_ahead = False            # the grid was built while the previous frame rendered
        self.meshes, self.mesh_stats = None, {}
        self.views = render_views(self.scene)   # Stereo 3D / Multi-View: each its own camera
        self.view = self.views[0]

    def run(self):
        _cancel_requested.clear()
        try:
            self.settings = render_settings(self.scene, self.depsgraph.view_layer)
            if self.depsgraph.view_layer.samples > 0:      # View Layer › Override › Samples, as Cycles
                self.settings.samples = self.depsgraph.view_layer.samples
            self.extra = enabled_passes(self.scene, self.depsgraph.view_layer)
            if (self.depsgraph.view_layer.sph.denoising_store_passes or self.settings.samples > 1
                    or needs_every_pixel_traced(self.extra)):
                # a denoiser needs each pixel's own noise: interpolated blocks carry their
                # corners', which it cannot tell from detail; and the image of several passes
                # is their mean, which keeps the first pass's interpolation error (it does not
                # average away) for a first pass that costs about as much CPU time traced in
                # full (docs/sampling.md): screen sampling is a one-pass render's; and a depth
                # or a normal blended across a block is one no pixel sees
                self.settings.screen_tolerance = 0.0
            for p in self.extra:
                # this layer's own: a pass added without a layer goes into every layer
                self.engine.add_pass(p.name, p.channels, p.chan_id, layer=self.view_layer)
            self._render()
        except Cancelled:                         # Esc while the grid was built
            print("SPH Stochastic: cancelled while preparing the particles")
            last_render_stats.clear()
            last_render_stats.update(cancelled=True, passes_done=0)
            self._write_every_view(self._background())
        except EmptyFrame as exc:
            self.fail("WARNING", str(exc))
        except (ParticleDataError, OpenCLUnavailable, ValueError) as exc:
            self.fail("ERROR", str(exc))
        except Exception as exc:  # noqa: BLE001 - a driver error (out of device memory...) ends the frame, not Blender
            traceback.print_exc()
            kind = "OpenCL error" if type(exc).__module__.startswith("pyopencl") else type(exc).__name__
            self.fail("ERROR", f"{kind}: {exc} (details in the console)")

    def fail(self, level: str, message: str):
        """End the frame on a problem: the engine's report (its error state in the UI and the
        render log), the console, and a background image in the result."""
        self.engine.report({level}, f"SPH Stochastic: {message}")
        print(f"SPH Stochastic: {level.lower()}: {message}")
        try:
            self._write_every_view(self._background())
        except Exception:  # noqa: BLE001 - the report above says what failed; never raise out of render()
            traceback.print_exc()

    def warn(self, message: str):
        self.engine.report({"WARNING"}, f"SPH Stochastic: {message}")
        print(f"SPH Stochastic: warning: {message}")

    def cancelled(self) -> bool:
        return self.engine.test_break() or _cancel_requested.is_set()

    def _background(self):
        """What an empty frame shows (kernels/renderer.py background_image)."""
        if self.settings is None:                       # the settings themselves failed
            self.settings = RenderSettings(transparent=self.scene.render.film_transparent)
        camera = None
        if self.settings.environment is not None and self.scene.camera is not None:
            try:
                camera = self._view_camera(self.view)
            except ValueError:                         # a camera this engine refuses: its message ends the frame
                camera = None
        return background_image(self.settings, camera, self.width, self.height, self.region)

    def _write_every_view(self, rgba):
        """An empty frame (no particles, an error, a cancel) in every view: the background, and
        its passes as a render of nothing has them (Environment the background, so the light
        passes add up to Combined; Depth the far clip; the rest zero)."""
        camera = self.scene.camera
        far = camera.data.clip_end if camera is not None and camera.type == "CAMERA" else 1e10
        h, w = rgba.shape[:2]
        empty = {p.name: (np.full((h, w), far, np.float32) if p.source == "depth" else
                          np.ascontiguousarray(rgba[..., :3]) if p.source == "environment" else
                          np.zeros((h, w, p.channels), np.float32)) for p in self.extra}
        for view in self.views:
            self.view = view
            self._write(rgba, empty)

    def _write(self, rgba, extra_pixels):
        # with a render border, Blender's result covers only the border: offsets are relative;
        # render() runs once per view layer: write into that layer, and into this view
        region = self.region
        result = self.engine.begin_result(0, 0, region.w, region.h, layer=self.view_layer, view=self.view)
        layer = result.layers[0]
        layer.passes["Combined"].rect.foreach_set(np.ascontiguousarray(rgba, np.float32).reshape(-1))
        for name, pixels in extra_pixels.items():
            p = layer.passes.find_by_name(name, self.view)
            if p is not None:
                p.rect.foreach_set(np.ascontiguousarray(pixels, np.float32).reshape(-1))
        self.engine.end_result(result)

    def _render(self):
        t0 = time.perf_counter()
        ahead_job = next_frame.claim()            # this frame's grid, built while the last one rendered
        try:
            renderer = get_renderer(device_preference(bpy.context))
            key = GridCache.key_for(renderer, self.settings.kernel, self.scene.sph.importance_bins,
                                    self.scene.sph.importance_iterations)
            self._refuse_unread_files()
            exported = export_particles(self.depsgraph, motion=self.scene.render.use_motion_blur)
            ahead = next_frame.use(ahead_job, renderer, exported.particles, key)
            ahead_job = None
        finally:
            next_frame.drop(ahead_job)            # the export failed: free it
        self.settings.lights, light_warnings = export_lights(self.depsgraph, exported)
        for w in exported.warnings + light_warnings + world_lighting(self.scene, self.depsgraph.view_layer).warnings:
            self.warn(w)
        clouds = particles_cycles_draws(self.depsgraph.scene)
        if clouds:
            self.warn(f"point-cloud particle objects ({', '.join(clouds)}) are in a collection the Cycles mesh "
                      "scene links: Cycles draws their points too (use mesh particle objects)")
        cameras = [self._view_camera(view) for view in self.views]
        view_objects = [self._view_camera_object(view) for view in self.views]
        poses = self._shutter_poses({o.name for o in view_objects})
        for w in unblurred_motion(self.depsgraph.scene) if self.scene.render.use_motion_blur else ():
            self.warn(w)
        self.meshes = self._meshes(renderer)
        self.mesh_motion = self._mesh_motion(renderer, poses) if self.meshes is not None else None
        # a kept grid (an edit that left the particles alone), the Rendered viewport's of the
        # same particles or one built ahead builds nothing
        kept = final_grids.available(renderer, exported.particles, self.settings.kernel,
                                     self.scene.sph.importance_bins, self.scene.sph.importance_iterations)
        cold = self.prepare_compiled = (ahead is None and not kept
                                        and renderer.prepare_compiles(exported.particles, self.settings.kernel))
        if cold:
            print(f"SPH Stochastic: building grid, {COMPILING}", flush=True)
        if ahead is not None:
            final_grids.adopt(ahead, exported.particles, key)
            grid = ahead
        else:
            self.engine.update_stats("", f"SPH Stochastic: building grid{', ' + COMPILING if cold else ''}")
            grid = final_grids.grid_for(renderer, exported.particles, self.settings.kernel,
                                        self.scene.sph.importance_bins, self.scene.sph.importance_iterations,
                                        cancel=self.cancelled)
        self.prepared_ahead = ahead is not None
        if self.engine.is_animation:                  # the next frame's, while this one renders
            # after this frame's grid replaced the last one: at most two grids on the device
            cache_cells = int(self.settings.cache_cells) if self.settings.interior_cache else 0
            next_frame.start(self.scene, self.depsgraph, renderer, key, cache_cells, grid)
        try:
            for self.view, camera, seen_from in zip(self.views, cameras, view_objects):   # one grid, every view
                self.camera_path = poses.get(seen_from.name)          # a view's own camera's motion
                self._render_grid(exported, camera, renderer, grid, t0)
        except BaseException as exc:
            if not isinstance(exc, Cancelled):     # a device error may have left it unusable
                final_grids.release()
            raise

    def _refuse_unread_files(self):
        """A file this frame shows that is listed but could not be read (deleted, cut short, a
        disk not mounted) fails the frame: an empty image would pass for the data in an
        animation, and the farm would count it done (a gap of the numbering stays an empty
        frame, as the viewport shows both)."""
        shown = {inst.object.original for inst in self.depsgraph.object_instances}   # instanced sources too
        problems = [p for p in (series.unread_files(o) for o in shown) if p]
        if problems:
            raise ParticleDataError("; ".join(problems) + ": the frame is not rendered (render it again once "
                                    "the file can be read)")

    def _view_camera(self, view: str):
        """The camera of a view: its pose and shift in that view (Stereo 3D's eyes, Multi-View's
        cameras), without the object's scale, as Cycles takes them. The engine's camera_override
        is the camera the active view renders from (Multi-View's own camera per view, named by
        the view's suffix), as Cycles reads its lens from it."""
        camera = self.scene.camera
        if camera is None or camera.type != "CAMERA":
            return export_camera(self.scene, camera)       # says what is wrong
        camera = self._view_camera_object(view)
        spherical = self.engine.use_spherical_stereo(camera)
        matrix = self.engine.camera_model_matrix(camera, use_spherical_stereo=spherical)
        shift = self.engine.camera_shift_x(camera, use_spherical_stereo=spherical)
        return export_camera(self.scene, camera, matrix, shift)

    def _view_camera_object(self, view: str):
        """The camera object ``view`` renders from (the active view's camera_override), the
        scene camera where there is none."""
        if view:
            self.engine.active_view_set(view)
        override = self.engine.camera_override
        return override if override is not None and override.type == "CAMERA" else self.scene.camera

    def _render_grid(self, exported, camera, renderer, grid, t0):
        particles = exported.particles
        if grid.outside:
            w = (f"{grid.outside:,} of {particles.count:,} particles lie far from all the others "
                 "(beyond the widest gaps): they are outside the rendered region and not drawn")
            self.warn(w)
        head = (f"{particles.count:,} particles | {len(particles.phase_values)} phases | "
                f"grid {grid.timings_ms['grid']:.1f} ms, importance {grid.timings_ms['importance']:.1f} ms | "
                f"p {self.settings.p_min:g}-{self.settings.p_max:g}")
        pass_start = [time.perf_counter()]
        passes_start = pass_start[0]
        shown = [None]                                # when the last image in progress was shown

        def progress(done, total, image):
            now = time.perf_counter()
            if bpy.app.background:                    # the console is all a batch render shows
                print(progress_line(self.scene.frame_current, done, total, now - passes_start), flush=True)
            self.engine.update_progress(done / total)
            self.engine.update_stats("", f"SPH Stochastic | {head} | pass {done}/{total}, "
                                  f"{now - pass_start[0]:.2f} s/pass")
            pass_start[0] = now
            # show the image as it converges: the first pass's, then every DISPLAY_INTERVAL_S
            if image is not None and (shown[0] is None or now - shown[0] >= DISPLAY_INTERVAL_S):
                self._write(image(), {})
                shown[0] = time.perf_counter()

        self.engine.update_stats("", f"SPH Stochastic | {head} | pass 0/{self.settings.samples}")

        def compiling():                              # before the first pass, kept out of its time
            print(f"SPH Stochastic: {COMPILING}", flush=True)
            self.engine.update_stats("", f"SPH Stochastic | {head} | {COMPILING}")
        motion = self._motion(exported)
        try:
            result = renderer.render(grid, particles, camera, exported.materials, self.settings, self.width,
                                     self.height, region=self.region, cancel=self.cancelled, progress=progress,
                                     passes=needs_compositor_passes(self.extra), compiling=compiling,
                                     meshes=self.meshes,
                                     debug_values=any(p.source in ("importance", "probability") for p in self.extra),
                                     motion=motion)
        except NonFiniteImage as exc:         # what to lower, named for the objects of this frame
            raise ValueError(f"{exc} (objects {', '.join(exported.objects)}: lower Density Scale, or a phase's "
                             "Absorption, Scattering or Emission)") from None
        session_state.last_matte_labels[self.scene.name, self.view_layer] = (exported.matte_labels
                                                                            or exported.slot_labels)
        lift_negative_light(result.rgba, result.passes)
        failed = check_failure(renderer.device)
        if failed and renderer.named:                  # used as asked, but said in the UI too
            self.warn(f"the OpenCL device {renderer.device.label} failed the add-on's self-check "
                      f"({failed}): its images may be wrong")
        if result.passes is not None and "mattes" in result.passes and exported.matte_index is not None:
            result.passes["mattes"] = stable_mattes(result.passes["mattes"], exported.matte_index)
        extra_pixels = self._pass_pixels(result, renderer, grid, exported, camera, motion)
        self._write(result.rgba, extra_pixels)
        total = time.perf_counter() - t0
        # a grid kept from an earlier render (or the Rendered viewport's) cost this frame nothing
        preprocessing = (f"grid reused (built in {sum(grid.timings_ms.values()):.1f} ms before)"
                         if final_grids.reused else f"preprocessing {sum(grid.timings_ms.values()):.1f} ms")
        summary = (f"SPH Stochastic: {particles.count} particles, {len(particles.phase_values)} phases, "
                   f"{self.width}x{self.height} px, {preprocessing}"
                   f"{' (with compiling its kernels)' if self.prepare_compiled else ''}"
                   f"{' (while the previous frame rendered)' if self.prepared_ahead else ''}, "
                   f"render {result.stats['render_s']:.2f} s, "
                   f"{'kernels compiled in %.2f s (first run only), ' % result.stats['compile_s'] if result.stats['compile_s'] else ''}"
                   f"{result.passes_done}/{self.settings.samples} passes"
                   f"{' (%s pixels of detail sampled first)' % format(result.stats['detail_pixels'], ',') if result.stats.get('detail_pixels') else ''}, "
                   f"{result.stats['particle_accesses']:,} particle accesses (p {self.settings.p_min:g}-{self.settings.p_max:g})"
                   f"{', %s shadow-ray accesses' % format(result.stats['shadow_accesses'], ',') if self.settings.shadows else ''}"
                   f"{' (cancelled)' if result.cancelled else ''}, total {total:.2f} s on {renderer.device.name}")
        self.engine.update_stats("", summary)
        print(summary)
        last_render_stats.clear()
        last_render_stats.update(result.stats, cancelled=result.cancelled, passes_done=result.passes_done,
                                 grid_reused=final_grids.reused, grid_prepared_ahead=self.prepared_ahead,
                                 preprocess_compiled=self.prepare_compiled,
                                 **self.mesh_stats)

    def _motion(self, exported):
        """Render › Motion Blur of the particles (their velocity over the Shutter, at its
        Position) and of the camera (self.camera_path), or None: off, or nothing moves."""
        r = self.scene.render
        moves = exported.displacement
        moving = moves is not None and bool(moves.any())
        if not r.use_motion_blur or not (moving or self.camera_path is not None or self.mesh_motion is not None):
            return None
        sph = self.scene.sph
        return Motion.from_shutter(moves if moving else None, r.motion_blur_shutter, r.motion_blur_position,
                                   (sph.importance_bins, sph.importance_iterations), self.camera_path,
                                   self.mesh_motion)

    def _shutter_poses(self, cameras=frozenset()) -> dict:
        """With Render › Motion Blur, {object name: its world matrices at the frame's time, at
        the shutter's open and at its close} of the cameras (the scene's and ``cameras``, the
        views' names) and the meshes whose pose moves over the shutter (the scene evaluated
        there, as Cycles does, its sequence objects held at this frame); {} where it is off or
        nothing that may move (may_move) is there."""
        r = self.scene.render
        if not r.use_motion_blur:
            return {}
        scene = self.depsgraph.scene                  # the originals, each evaluated at each time
        movers = [o for o in scene.objects
                  if (o == scene.camera or o.name in cameras or (o.type == "MESH" and not o.sph.is_particles))
                  and may_move(o)]
        if not movers:
            return {}
        matrices = lambda: [np.array(o.evaluated_get(self.depsgraph).matrix_world, np.float64) for o in movers]
        at_frame = matrices()
        frame, subframe = scene.frame_current, scene.frame_subframe
        ends = []
        with series.holding_frame():
            try:
                for t in shutter_times(r.motion_blur_shutter, r.motion_blur_position):
                    time_at = frame + subframe + t
                    whole = math.floor(time_at)
                    self.engine.frame_set(int(whole), time_at - whole)
                    ends.append(matrices())
            finally:
                self.engine.frame_set(frame, subframe)
        poses = {}
        for o, m, opens, closes in zip(movers, at_frame, *ends):
            if not (np.allclose(opens, m, rtol=0.0, atol=1e-9) and np.allclose(closes, m, rtol=0.0, atol=1e-9)):
                poses[o.name] = (m, opens, closes)
        return poses

    def _mesh_motion(self, renderer, poses: dict):
        """The meshes' corners at the shutter's open and close (kernels/motion.py MeshMotion):
        a solver body moved by its neighbour frames' files (series.mesh_motion), an animated
        object by its poses there; None where none moves."""
        r = self.scene.render
        if not r.use_motion_blur:
            return None
        mesh_set, parts = exported_parts(_mesh_accelerators, renderer)
        opens, closes = mesh_set.vertices.copy(), mesh_set.vertices.copy()
        a, b = shutter_times(r.motion_blur_shutter, r.motion_blur_position)
        moved, posed = False, []
        for part in parts:
            obj = self.depsgraph.scene.objects.get(part.name)
            if obj is None or part.instanced:          # an instance's pose is not its object's
                continue
            seg, corners = slice(part.start, part.end), mesh_set.vertices[part.start:part.end]
            per_frame = series.mesh_motion(obj, self.scene.frame_current, part.n_vertices)
            if per_frame is not None:
                world = np.take(affine(per_frame.astype(np.float32), part.matrix[:3, :3]), part.corner_vertex, axis=0)
                opens[seg], closes[seg] = corners + np.float32(a) * world, corners + np.float32(b) * world
                moved = moved or bool(world.any())
            elif part.name in poses:
                at_frame, at_open, at_close = poses[part.name]
                to_open, to_close = (m @ np.linalg.inv(at_frame) for m in (at_open, at_close))
                opens[seg], closes[seg] = affine(corners, to_open), affine(corners, to_close)
                posed.append((part.start, part.end, to_open, to_close))
                moved = True
        return MeshMotion(mesh_set, opens, closes, tuple(posed)) if moved else None

    def _meshes(self, renderer):
        """The scene's meshes on the device (None without any); their counts and times in
        self.mesh_stats."""
        meshes, warnings, self.mesh_stats = device_meshes(self.depsgraph, _mesh_accelerators, renderer)
        for w in warnings:
            self.warn(w)
        return meshes

    def _pass_pixels(self, result, renderer, grid, exported, camera, motion) -> dict:
        """{pass name: pixels} of the enabled passes: the compositor passes the render gathered,
        the sampling debug values, the column density (rendered now, as many passes as the image,
        each at its pass's time of the shutter under motion blur)."""
        out = {}
        for p in self.extra:
            if p.source not in ENGINE_SOURCES:
                if result.passes is not None:
                    out[p.name] = pixels(p, result.passes)
            elif p.source in ("importance", "probability"):
                if result.passes_done:
                    out[p.name] = getattr(result, p.source)
            elif not result.cancelled:                      # column density
                # as many passes as the render, so the pass converges like Combined
                col = renderer.column_density(grid, exported.particles, camera, self.width, self.height, self.settings,
                                              phase_slot=self._column_slots(exported), region=self.region,
                                              cancel=self.cancelled, passes=result.passes_done, motion=motion)
                if col is not None:
                    out[p.name] = col
        return out

    def _column_slots(self, exported):
        """The slots of the Column Density's phase: -1 for all, else every object's slots of
        that phase value (none: an empty pass, said: a series frame before that phase flows in)."""
        value = self.scene.sph.column_density_phase
        if value < 0:
            return -1
        values = exported.values_by_slot
        slots = [k for k, v in enumerate(values) if v == value]
        if not slots:
            self.warn(f"column density: no phase {value} in this frame (phases: {sorted(set(values))}): "
                      "the pass is empty")
        return slots
