"""The "SPH Stochastic" RenderEngine: F12 and `bpy.ops.render.render` through the kernels."""
import bpy

from ..kernels.device import OpenCLUnavailable, clear_buffer_pools
from ..scene_data import ENGINE_ID
from ..scene_data.preferences import device_preference
from ..render_passes import enabled_passes
from . import particle_cache, viewport
from .next_frame import pipeline as next_frame
from .final import (FinalRender, _cancel_requested, _mesh_accelerators, _renderers, final_grids, frame_size,  # noqa: F401 (API)
                    get_renderer, last_render_stats, render_settings, request_cancel)


class SPHRenderEngine(bpy.types.RenderEngine):
    bl_idname = ENGINE_ID
    bl_label = "SPH Stochastic"
    bl_use_preview = False
    bl_use_postprocess = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.viewport_session = None

    def __del__(self):
        try:
            session = self.viewport_session
        except (AttributeError, ReferenceError):
            # never set, or Blender freed the engine's data first (it does so when something
            # else still holds the engine): the session's buffers go with the Python object
            return
        if session is not None:
            session.release()

    # ---- rendered viewport shading ---------------------------------------------------------
    def view_update(self, context, depsgraph):
        if self.viewport_session is None:
            # a new grid builds on a worker thread while the viewport shows its last image
            self.viewport_session = viewport.ViewportSession(background=True)
        try:
            renderer = get_renderer(device_preference(context))
        except OpenCLUnavailable as exc:      # no usable device (one failed its self-check)
            self.viewport_session.release()
            self.viewport_session.error, self.viewport_session.renderer = str(exc), None
            return
        try:                                  # the preset's interior cache, built with a new grid
            settings = render_settings(depsgraph.scene, depsgraph.view_layer)
            cache_cells = int(settings.cache_cells) if settings.interior_cache else None
        except ValueError:                    # view_draw reports the settings' problem
            cache_cells = None
        self.viewport_session.update(depsgraph, renderer, depsgraph.scene.sph, cache_cells=cache_cells)

    def view_draw(self, context, depsgraph):
        session = self.viewport_session
        if session is None or session.renderer is not self._renderer(context):
            # the first draw, or the renderer changed (a device that failed its self-check was
            # passed over, the device preference changed): the grid is the other device's
            self.view_update(context, depsgraph)
            session = self.viewport_session
        if session.error is not None and session.grid is None and not session.empty:
            self.update_stats("", f"SPH Stochastic: {session.error}")
            return
        scene = depsgraph.scene
        settings = render_settings(scene, depsgraph.view_layer)
        settings.samples = scene.sph.viewport_samples
        # the final render's Noise Threshold and Time Limit (Cycles has its own viewport ones)
        settings.use_adaptive_sampling, settings.time_limit = False, 0.0
        viewport.draw(self, session, context, depsgraph, session.renderer, settings)

    @staticmethod
    def _renderer(context):
        """The renderer the device preference gives now, or None when there is no usable device
        (view_update says why)."""
        try:
            return get_renderer(device_preference(context))
        except OpenCLUnavailable:
            return None

    def update_render_passes(self, scene=None, renderlayer=None):
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        for p in enabled_passes(scene, renderlayer):
            self.register_pass(scene, renderlayer, p.name, p.channels, p.chan_id, p.kind)

    def render(self, depsgraph):
        FinalRender(self, depsgraph).run()


def compatible_panels():
    """Blender's own panels that work with any engine which uses Blender's settings."""
    keep = {"RENDER_PT_format", "RENDER_PT_frame_range", "RENDER_PT_output", "RENDER_PT_encoding",
            "RENDER_PT_color_management", "RENDER_PT_film", "RENDER_PT_post_processing",
            "VIEWLAYER_PT_layer", "VIEWLAYER_PT_layer_passes", "VIEWLAYER_PT_override", "OBJECT_PT_visibility",
            "RENDER_PT_stamp", "DATA_PT_camera", "DATA_PT_lens", "DATA_PT_camera_dof", "DATA_PT_camera_dof_aperture",
            "DATA_PT_context_camera", "DATA_PT_light", "DATA_PT_context_light", "DATA_PT_EEVEE_light",
            "WORLD_PT_context_world", "DATA_PT_camera_display", "DATA_PT_camera_safe_areas"}
    for panel in bpy.types.Panel.__subclasses__():
        if panel.__name__ in keep and hasattr(panel, "COMPAT_ENGINES"):
            yield panel


_added_to = []


def register():
    bpy.utils.register_class(SPHRenderEngine)
    for panel in compatible_panels():
        if ENGINE_ID not in panel.COMPAT_ENGINES:
            panel.COMPAT_ENGINES.add(ENGINE_ID)
            _added_to.append(panel)


def unregister():
    for panel in _added_to:
        panel.COMPAT_ENGINES.discard(ENGINE_ID)
    _added_to.clear()
    next_frame.shutdown()                 # its worker and grid, as final_grids
    viewport.shutdown()                   # the viewports' grid builder
    final_grids.release()                 # its device buffers belong to a renderer dropped next
    particle_cache.release_all()          # and the Rendered viewports' grids
    _mesh_accelerators.clear()            # their trees give their buffers back to the mesh pool,
    clear_buffer_pools()                  # which frees them with what the grids gave back
    _renderers.clear()
    bpy.utils.unregister_class(SPHRenderEngine)
