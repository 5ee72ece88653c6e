"""Rendered viewport shading: view_update exports and grids the particles when they changed
(an edit of a material, a lamp or the camera reuses them); every redraw
advances a ProgressiveRender by a short time slice at a fraction of the viewport resolution
and draws what it has, so the image refines from a noisy first pass while the UI stays live.
"""
from __future__ import annotations

import numpy as np

from ..kernels.renderer import ProgressiveRender
from ..kernels.scene import Camera
from .particle_cache import ViewportParticles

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
    if rv3d.view_perspective == "CAMERA" and scene.camera is not None:
        camera.lens = camera_lens(scene.camera)
    return camera


class ViewportSession:
    """What a viewport engine keeps between redraws (the engine instance lives as long as the
    viewport shows rendered shading): the exported particles and their grid, reused across
    edits that leave the particles alone (particle_cache.ViewportParticles), and the
    progressive render of the current view."""

    def __init__(self):
        self.particles = ViewportParticles()
        self.exported = None
        self.grid = None
        self.error = None
        self.job = None
        self.key = None
        self.texture = None
        self.meshes, self.mesh_accelerators = None, {}

    def update(self, depsgraph, renderer, scene_settings):
        """view_update: restart the render with the scene as it is now. The particles are
        exported and gridded again only when they changed (``depsgraph.updates``)."""
        from ..kernels.device import OpenCLUnavailable
        from ..kernels.particles import ParticleDataError
        from .mesh_export import device_meshes
        from .scene_export import export_lights
        self._stop_job()
        try:
            exported = self.particles.update(depsgraph)
            self.lights, _ = export_lights(depsgraph, exported)
            self.meshes, _, _ = device_meshes(depsgraph, self.mesh_accelerators, renderer)
            self.grid = self.particles.grids.grid_for(renderer, exported.particles, scene_settings.kernel,
                                                      scene_settings.importance_bins,
                                                      scene_settings.importance_iterations)
            self.exported, self.error = exported, None
        except (ParticleDataError, OpenCLUnavailable, ValueError) as exc:
            self.release()
            self.exported, self.error = None, str(exc)

    def frame(self, renderer, settings, camera: Camera, width: int, height: int, key) -> np.ndarray | None:
        """Advance the progressive render of this view by one slice; RGBA or None."""
        if self.grid is None:
            return None
        if key != self.key or self.job is None:
            if self.job is not None:
                self.job.release()
                self.job = None
            settings.lights = self.lights
            try:
                self.job = ProgressiveRender(renderer, self.grid, self.exported.particles, camera,
                                             self.exported.materials, settings, width, height, meshes=self.meshes)
            except ValueError as exc:              # e.g. a support radius far too small to march
                self.release()
                self.error = str(exc)
                return None
            self.key = key
        if not self.job.done:
            self.job.step(DRAW_BUDGET_S)
        return self.job.image()

    @property
    def converged(self) -> bool:
        return self.job is not None and self.job.done

    def _stop_job(self):
        if self.job is not None:
            self.job.release()
        self.job, self.key = None, None

    def release(self):
        """Free the render's and the grid's device buffers."""
        self._stop_job()
        self.particles.release()
        self.grid = None
        self.meshes, self.mesh_accelerators = None, {}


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
    key = (width, height, tuple(map(tuple, rv3d.view_matrix)), tuple(map(tuple, rv3d.window_matrix)), camera.lens)
    rgba = session.frame(renderer, settings, camera, width, height, key)
    if rgba is None:
        engine.update_stats("", f"SPH Stochastic: {session.error or 'nothing to render'}")
        return
    pixels = gpu.types.Buffer("FLOAT", width * height * 4, np.ascontiguousarray(rgba, np.float32).ravel())
    texture = gpu.types.GPUTexture((width, height), format="RGBA16F", data=pixels)
    gpu.state.blend_set("ALPHA_PREMULT")
    engine.bind_display_space_shader(scene)
    draw_texture_2d(texture, (0, 0), region.width, region.height)
    engine.unbind_display_space_shader()
    gpu.state.blend_set("NONE")
    job = session.job
    engine.update_stats("", f"SPH Stochastic | pass {job.passes_done}/{job.samples} | "
                            f"{job.particles.count:,} particles")
    if not session.converged:
        engine.tag_redraw()
