"""The rendered viewport: its camera from view/projection matrices, and its progressive
session (the GPU drawing itself needs a window and is not run here)."""
import sys

import bpy
import numpy as np
import pytest

from kernels.image_error import rms_error

from conftest import ADDON


def modules():
    return sys.modules[ADDON + ".render_engine.viewport"], sys.modules[ADDON + ".render_engine.scene_export"]


@pytest.mark.parametrize("kind", ["PERSP", "ORTHO"])
def test_view_matrices_give_the_same_rays_as_the_camera(scene, kind):
    from kernels.renderer import Renderer
    from kernels.scene import RenderSettings
    viewport, scene_export = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    cam = scene.camera
    cam.data.type = kind
    cam.data.ortho_scale = 2.4
    cam.data.shift_x = 0.1
    depsgraph = bpy.context.evaluated_depsgraph_get()
    w, h = scene.render.resolution_x, scene.render.resolution_y
    window = cam.calc_matrix_camera(depsgraph, x=w, y=h)
    view_cam = viewport.camera_from_view(cam.matrix_world.inverted(), window, kind == "PERSP")
    render_cam = scene_export.export_camera(scene, cam)
    exported = scene_export.export_particles(depsgraph)
    r = Renderer()
    grid = r.prepare(exported.particles)
    st = RenderSettings(samples=1, seed=2)
    a = r.render(grid, exported.particles, view_cam, exported.materials, st, w, h).rgba
    b = r.render(grid, exported.particles, render_cam, exported.materials, st, w, h).rgba
    assert np.ptp(b[..., 2]) > 0.05
    assert rms_error(a, b) < 1e-3


def test_viewport_session_refines_progressively_and_restarts_on_a_new_view(scene):
    from kernels.scene import RenderSettings
    viewport, scene_export = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    assert session.error is None and session.grid is not None
    cam = scene_export.export_camera(scene, scene.camera)
    st = RenderSettings(samples=3)
    first = session.frame(renderer, st, cam, 32, 24, key="view A")
    assert first.shape == (24, 32, 4) and np.isfinite(first).all()
    for _ in range(200):
        if session.converged:
            break
        session.frame(renderer, st, cam, 32, 24, key="view A")
    assert session.converged and session.job.passes_done == 3
    job_a = session.job
    session.frame(renderer, st, cam, 32, 24, key="view B")      # the view moved: start again
    assert session.job is not job_a and session.key == "view B"
    session.release()


def test_selecting_an_object_keeps_the_refinement_and_a_setting_restarts_it(scene):
    """A click that selects a lamp or makes it active tags only the Scene: nothing rendered
    changed, so the converged image stays (as Cycles'); a scene setting's edit restarts."""
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    updates = []

    def view_update(scene, depsgraph):               # when Blender calls it
        updates.append({type(u.id).__name__ for u in depsgraph.updates})
        session.update(depsgraph, renderer, scene.sph)
    session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    bpy.app.handlers.depsgraph_update_post.append(view_update)
    try:
        converged = _converged(session, renderer, scene)
        job = session.job
        sun = next(o for o in scene.objects if o.type == "LIGHT")
        sun.select_set(True)
        bpy.context.view_layer.objects.active = sun
        bpy.context.view_layer.update()
        assert updates == [{"Scene"}]
        assert session.job is job and session.converged
        assert np.array_equal(_converged(session, renderer, scene), converged)
        scene.sph.seed += 1
        scene.update_tag()
        bpy.context.view_layer.update()
        assert len(updates) == 2 and session.job is None      # the next redraw starts again
        _converged(session, renderer, scene)
        sun.hide_set(True)                           # the eye: it tags only the Scene too
        bpy.context.view_layer.update()
        assert updates[-1] == {"Scene"} and session.job is None and session.lights == []
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(view_update)
        session.release()


def test_a_view_without_particles_shows_the_world_as_f12_does(scene):
    """An empty time-series frame (or a view layer without particles) is the world's colour in
    F12 (a warning): the viewport draws it too, not nothing."""
    from kernels.scene import RenderSettings
    viewport, scene_export = modules()
    bpy.ops.sph.add_demo_dataset(count=2000)
    obj = next(o for o in scene.objects if o.sph.is_particles)
    obj.hide_render = obj.hide_viewport = True              # the view layer holds no particles
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    assert session.empty and session.error
    cam = scene_export.export_camera(scene, scene.camera)
    st = RenderSettings(background=(0.2, 0.4, 0.8))
    image = session.frame(renderer, st, cam, 32, 24, key="view")
    assert image.shape == (24, 32, 4) and session.converged
    assert np.allclose(image[..., :3], (0.2, 0.4, 0.8)) and np.all(image[..., 3] == 1)
    st.transparent = True
    assert np.all(session.frame(renderer, st, cam, 32, 24, key="view") == 0)
    obj.hide_viewport = obj.hide_render = False
    session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    assert not session.empty and session.grid is not None
    session.release()


def test_an_object_disabled_in_renders_leaves_the_viewport_as_it_leaves_f12(scene):
    """Disable in Renders, the object's or its collection's: F12 leaves the object out, and
    so does the viewport (as it does meshes and lamps disabled in renders); it drew it."""
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=2000)
    obj = next(o for o in scene.objects if o.sph.is_particles)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    try:
        session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        assert not session.empty and session.exported.particles.count == len(obj.data.vertices)
        obj.hide_render = True
        session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        assert session.empty
        obj.hide_render = False                          # its collection's camera icon instead
        fluid = bpy.data.collections.new("fluid")
        scene.collection.children.link(fluid)
        for collection in list(obj.users_collection):
            collection.objects.unlink(obj)
        fluid.objects.link(obj)
        session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        assert not session.empty
        fluid.hide_render = True
        session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        assert session.empty
    finally:
        session.release()


def test_a_background_sets_lamps_and_meshes_are_rendered(scene):
    """Objects of a Background Set scene are in no collection of the scene: they render (the
    collections' Disable in Renders check left them out, in F12 too)."""
    scene_export = sys.modules[ADDON + ".render_engine.scene_export"]
    mesh_export = sys.modules[ADDON + ".render_engine.mesh_export"]
    stage = bpy.data.scenes.new("stage")
    lamp = bpy.data.objects.new("set lamp", bpy.data.lights.new("set lamp", "POINT"))
    triangle = bpy.data.meshes.new("set mesh")
    triangle.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    stage.collection.objects.link(lamp)
    stage.collection.objects.link(bpy.data.objects.new("set mesh", triangle))
    scene.background_set = stage
    depsgraph = bpy.context.evaluated_depsgraph_get()
    assert [o.name for o, _, _, _ in mesh_export.mesh_instances(depsgraph)] == ["set mesh"]
    assert len(scene_export.export_lights(depsgraph)[0]) == 1


def test_viewport_session_reports_bad_data_instead_of_raising(scene):
    viewport, _ = modules()
    mesh = bpy.data.meshes.new("empty")
    obj = bpy.data.objects.new("empty", mesh)
    scene.collection.objects.link(obj)
    obj.sph.is_particles = True
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    assert session.grid is None and "no vertices" in session.error


def test_viewport_session_reports_a_pass_past_float32_instead_of_raising(scene, monkeypatch):
    """A pass that came out NaN or infinite (the renderer raises NonFiniteImage as its values
    arrive; tests/blender/test_engine_extreme_data.py makes one): the viewport says so (the
    frame is None, the error is the status line's) and raises nothing out of view_draw."""
    from kernels.scene import RenderSettings
    viewport, scene_export = modules()
    renderer_module = sys.modules[ADDON + ".kernels.renderer"]
    bpy.ops.sph.add_demo_dataset(count=8000)

    def overflowing(self, *args, **kwargs):
        raise renderer_module.NonFiniteImage("12 pixels came out NaN or infinite")
    monkeypatch.setattr(renderer_module.ProgressiveRender, "step", overflowing)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    try:
        session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        cam = scene_export.export_camera(scene, scene.camera)
        frames = [session.frame(renderer, RenderSettings(samples=2), cam, 32, 24, key="view") for _ in range(2)]
        assert frames == [None, None] and "NaN or infinite" in session.error and session.job is None
    finally:
        session.release()


def test_a_render_program_that_fails_its_self_check_is_reported_by_the_viewport(scene, monkeypatch):
    """The viewport's render program (kernels/self_check.py checks it at its first use, in the
    first redraw) fails: the session says why instead of raising out of view_draw at every
    redraw, and holds nothing on the device."""
    viewport, _ = modules()
    addon = sys.modules[ADDON]
    device, self_check = addon.kernels.device, addon.kernels.self_check
    bpy.ops.sph.add_demo_dataset(count=3000)
    renderer = addon.render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    session.update(depsgraph, renderer, scene.sph)                 # the grid: its program checked
    assert session.grid is not None and session.error is None
    monkeypatch.setattr(device, "_failed_checks", {})              # forgotten after the test
    monkeypatch.setattr(self_check, "sums_failure", lambda *a: "3 of 1024 SPH densities wrong (test)")
    monkeypatch.setattr(self_check, "_checked", {})                # the render program checked again
    try:
        settings = addon.render_engine.render_settings(scene)
        camera = addon.render_engine.scene_export.export_camera(scene, scene.camera)
        assert session.frame(renderer, settings, camera, 32, 24, key=1) is None
        assert "failed the add-on's self-check" in session.error and "3 of 1024" in session.error
        assert session.grid is None and session.job is None
    finally:
        monkeypatch.undo()
        session.release()


class _Region:
    def __init__(self, w, h):
        self.width, self.height = w, h


class _RegionData:
    def __init__(self, cam, depsgraph, w, h):
        self.view_matrix = cam.matrix_world.inverted()
        self.window_matrix = cam.calc_matrix_camera(depsgraph, x=w, y=h)
        self.is_perspective = cam.data.type == "PERSP"
        self.view_perspective = "CAMERA"


class _Context:
    def __init__(self, region, region_data):
        self.region, self.region_data = region, region_data


class _Engine:
    """Records what view_draw asks of the RenderEngine (the display-space shader binding
    itself is Blender's)."""

    def __init__(self):
        self.calls = []

    def bind_display_space_shader(self, scene):
        self.calls.append("bind")

    def unbind_display_space_shader(self):
        self.calls.append("unbind")

    def update_stats(self, a, b):
        self.calls.append(("stats", b))

    def tag_redraw(self):
        self.calls.append("redraw")


def drawn_offscreen(engine, session, context, depsgraph, renderer, settings, w, h):
    """What viewport.draw puts on a w x h screen, drawn into an offscreen buffer (Blender 5)."""
    import gpu
    from mathutils import Matrix
    viewport, _ = modules()
    gpu.init()
    offscreen = gpu.types.GPUOffScreen(w, h, format="RGBA32F")
    with offscreen.bind():
        fb = gpu.state.active_framebuffer_get()
        fb.clear(color=(0.0, 0.0, 0.0, 0.0))
        with gpu.matrix.push_pop():
            gpu.matrix.load_matrix(Matrix.Identity(4))
            proj = Matrix.Identity(4)                           # pixel coordinates -> NDC
            proj[0][0], proj[1][1], proj[0][3], proj[1][3] = 2 / w, 2 / h, -1, -1
            gpu.matrix.load_projection_matrix(proj)
            viewport.draw(engine, session, context, depsgraph, renderer, settings)
        shown = np.array(fb.read_color(0, 0, w, h, 4, 0, "FLOAT").to_list(), np.float32).reshape(h, w, 4)
    offscreen.free()
    return shown


def test_view_draw_puts_the_progressive_image_on_the_screen(scene):
    """Blender 5 can start its GPU module in background mode (gpu.init, EGL): draw into an
    offscreen buffer and read back what the viewport would show. Blender 4.5 has no GPU in
    background mode at all, so there the test checks the drawing refuses cleanly."""
    from kernels.scene import RenderSettings
    import gpu
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    scene.sph.viewport_resolution = 1.0
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    session = viewport.ViewportSession()
    session.update(depsgraph, renderer, scene.sph)
    w, h = 32, 24
    context = _Context(_Region(w, h), _RegionData(scene.camera, depsgraph, w, h))
    engine = _Engine()
    settings = RenderSettings(samples=512, transparent=True)     # far from converged after one slice
    if not hasattr(gpu, "init"):                                # Blender 4.5
        with pytest.raises(SystemError, match="background"):
            viewport.draw(engine, session, context, depsgraph, renderer, settings)
        return
    shown = drawn_offscreen(engine, session, context, depsgraph, renderer, settings, w, h)
    expected = session.job.image()
    assert engine.calls[:2] == ["bind", "unbind"] and "redraw" in engine.calls   # not converged yet
    assert np.abs(shown - expected).max() < 2e-3                # RGBA16F texture precision
    assert shown[..., 3].max() > 0.3
    session.release()


def test_in_camera_view_the_render_region_alone_is_rendered(scene):
    """Output › Render Region, looking through the camera: the viewport renders the region's
    pixels of the camera frame, as F12 and Cycles' viewport do (it rendered the whole view)."""
    from kernels.scene import RenderSettings
    viewport, scene_export = modules()
    bpy.ops.sph.add_demo_dataset(count=4000)
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 80, 60, 100
    r.use_border, r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = True, 0.4, 0.6, 0.4, 0.6
    depsgraph = bpy.context.evaluated_depsgraph_get()
    rv3d = _RegionData(scene.camera, depsgraph, 80, 60)       # the camera frame fills the view
    border = viewport.camera_border(scene, rv3d, 80, 60)
    f12 = sys.modules[ADDON + ".render_engine.final"].frame_size(scene)[2]
    assert abs(border.x - f12.x) <= 1 and abs(border.y - f12.y) <= 1
    assert abs(border.w - f12.w) <= 2 and abs(border.h - f12.h) <= 2
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession()
    try:
        session.update(depsgraph, renderer, scene.sph)
        image = session.frame(renderer, RenderSettings(samples=1), viewport.view_camera(scene, rv3d), 80, 60,
                              key="view", region=border)
        assert image.shape[:2] == (border.h, border.w)
        import gpu
        if hasattr(gpu, "init"):                               # Blender 5 draws offscreen
            scene.sph.viewport_resolution = 1.0
            shown = drawn_offscreen(_Engine(), session, _Context(_Region(80, 60), rv3d), depsgraph, renderer,
                                    RenderSettings(samples=1), 80, 60)
            outside = np.ones((60, 80), bool)
            outside[border.y:border.y + border.h, border.x:border.x + border.w] = False
            assert shown[..., 3][~outside].max() > 0.5 and shown[..., 3][outside].max() == 0
    finally:
        session.release()
    r.use_border = False
    assert viewport.camera_border(scene, rv3d, 80, 60) is None
    rv3d.view_perspective = "PERSP"                            # a free view: no region
    r.use_border = True
    assert viewport.camera_border(scene, rv3d, 80, 60) is None


def test_view_draw_after_its_device_failed_a_self_check_reports_and_keeps_nothing(scene, monkeypatch):
    """The Rendered viewport shows a grid of renderer A's device; an F12 (or a worker) then
    finds that device computes wrong sums (kernels/self_check.py): the next redraw takes the
    renderer the automatic choice gives now (get_renderer makes it again) and drops A's grid,
    and where no device is left it says why instead of raising out of view_draw."""
    addon = sys.modules[ADDON]
    engine_type, device, final = addon.render_engine.SPHRenderEngine, addon.kernels.device, addon.render_engine.final
    bpy.ops.sph.add_demo_dataset(count=3000)

    class Engine(_Engine):
        viewport_session = None
        view_update, view_draw = engine_type.view_update, engine_type.view_draw
        _renderer = engine_type.__dict__["_renderer"]             # the staticmethod itself

    engine = Engine()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    context = _Context(_Region(32, 24), _RegionData(scene.camera, depsgraph, 32, 24))
    context.preferences = bpy.context.preferences
    engine.view_update(context, depsgraph)
    session = engine.viewport_session
    try:
        first = session.renderer
        session.building.future.result(timeout=60)
        assert session._built() and session.grid is not None and first is final.get_renderer(None)
        monkeypatch.setattr(final, "_renderers", dict(final._renderers))
        monkeypatch.setattr(device, "_failed_checks", {first.device.key: "5 of 1024 SPH densities wrong (test)"})
        engine.view_draw(context, depsgraph)                      # raises nothing
        assert session.renderer is not first
        if session.renderer is None:                              # the only usable device here
            assert session.grid is None and "self-check" in session.error
            assert engine.calls[-1][0] == "stats" and "self-check" in engine.calls[-1][1]
        else:                                                     # another device: its own grid
            assert session.renderer.device.key != first.device.key and session.grid is None
    finally:
        monkeypatch.undo()
        session.release()


def _converged(session, renderer, scene, key="view"):
    """The session's image once its render of 2 samples has converged (waiting for a grid
    that builds on the worker), at 32 x 24 through the scene camera."""
    import time

    from kernels.scene import RenderSettings
    _, scene_export = modules()
    cam = scene_export.export_camera(scene, scene.camera)
    st = RenderSettings(samples=2, transparent=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        image = session.frame(renderer, st, cam, 32, 24, key=key)
        if session.building is None and session.converged:
            return image
        time.sleep(0.005)
    raise AssertionError("the viewport's render did not converge")


class _Gate:
    """Renderer.prepare held until opened, polling its cancel as a build step does."""

    def __init__(self, monkeypatch, renderer):
        import threading
        self.open, self.started, self.cancelled = threading.Event(), threading.Event(), []
        real = type(renderer).prepare
        cancelled_type = sys.modules[ADDON + ".kernels.grid"].Cancelled

        def held(r, particles, *args, cancel=None, **kwargs):
            self.started.set()
            while not self.open.wait(0.005):
                if cancel is not None and cancel():
                    self.cancelled.append(particles)
                    raise cancelled_type()
            return real(r, particles, *args, cancel=cancel, **kwargs)
        monkeypatch.setattr(type(renderer), "prepare", held)


class _CacheGate:
    """kernels/cache.py build_interior_cache held until opened (at most 5 s: without a cancel
    it goes on), polling its cancel as the build does; ``seen``: ("started", spacing, on the
    main thread) and ("cancelled", spacing) as they happen."""

    def __init__(self, monkeypatch):
        import threading
        cache = sys.modules[ADDON + ".kernels.cache"]
        cancelled_type = sys.modules[ADDON + ".kernels.grid"].Cancelled
        real = cache.build_interior_cache
        self.started, self.open, self.seen = threading.Event(), threading.Event(), []

        def held(grid, defines, cells, cancel=None):
            self.seen.append(("started", cells, threading.current_thread() is threading.main_thread()))
            self.started.set()
            for _ in range(1000):
                if self.open.wait(0.005):
                    break
                if cancel is not None and cancel():
                    self.seen.append(("cancelled", cells))
                    raise cancelled_type()
            return real(grid, defines, cells, cancel=cancel)
        monkeypatch.setattr(cache, "build_interior_cache", held)


def _background_demo(count=8000):
    """The demo of ``count`` particles and a viewport session of the engine's kind (its grids
    and caches built on the worker): (renderer, session)."""
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=count)
    return sys.modules[ADDON].render_engine.get_renderer(None), viewport.ViewportSession(background=True)


class _Driven:
    """Calls the session's update the way view_update is called: from a depsgraph update
    (``depsgraph.updates`` says what changed), with the preset's cache spacing."""

    def __init__(self, session, renderer, cache_cells=None):
        self.session, self.renderer, self.cache_cells = session, renderer, cache_cells

    def __call__(self, scene, depsgraph):
        self.session.update(depsgraph, self.renderer, scene.sph, cache_cells=self.cache_cells)

    def __enter__(self):
        bpy.app.handlers.depsgraph_update_post.append(self)
        self(bpy.context.scene, bpy.context.evaluated_depsgraph_get())
        return self

    def __exit__(self, *exc):
        bpy.app.handlers.depsgraph_update_post.remove(self)

    @staticmethod
    def move_a_particle(obj):
        obj.data.vertices[0].co.x += 0.2
        obj.data.update()
        bpy.context.view_layer.update()


def test_a_new_grid_builds_on_the_worker_while_the_viewport_shows_its_last_image(scene, monkeypatch):
    """The engine's viewport session builds a new grid (and the preset's interior cache) on a
    worker thread: view_update returns at once, view_draw shows the last image until the grid
    is there, and the image it then converges to is the one of a session that built in
    view_update, bit for bit."""
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    obj = next(o for o in scene.objects if o.sph.is_particles)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    plain = viewport.ViewportSession()
    plain.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
    expected = _converged(plain, renderer, scene)
    plain.release()

    gate = _Gate(monkeypatch, renderer)
    session = viewport.ViewportSession(background=True)
    try:
        with _Driven(session, renderer, cache_cells=3) as driven:
            assert gate.started.wait(10) and session.grid is None and session.building is not None
            assert session.frame(renderer, None, None, 32, 24, key="view") is None     # nothing drawn yet
            gate.open.set()
            first = _converged(session, renderer, scene)
            assert np.array_equal(first, expected)
            assert session.grid.cache_built and int(session.grid.cache_dims[3]) == 3  # built on the worker

            gate.open.clear()
            gate.started.clear()
            driven.move_a_particle(obj)                      # new particles: a new grid
            assert gate.started.wait(10) and session.building is not None
            assert session.frame(renderer, None, None, 32, 24, key="view") is first  # the last image meanwhile
            gate.open.set()
            assert not np.array_equal(_converged(session, renderer, scene), first)
    finally:
        gate.open.set()
        session.release()


def test_a_build_the_newest_export_no_longer_needs_is_cancelled(scene, monkeypatch):
    """An edit that changes the particles again while their grid builds stops that build at
    its next step (a colour edit, which leaves them alone, does not); the session ends with the
    grid and image of the particles as they are."""
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    obj = next(o for o in scene.objects if o.sph.is_particles)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    gate = _Gate(monkeypatch, renderer)
    session = viewport.ViewportSession(background=True)
    try:
        with _Driven(session, renderer) as driven:
            assert gate.started.wait(10)
            gate.started.clear()
            building = session.building
            obj.sph.phases[0].color = (0.9, 0.2, 0.1)         # a colour edit: the same particles
            obj.update_tag(refresh={"OBJECT", "DATA", "TIME"})
            bpy.context.view_layer.update()
            assert session.building is building and gate.cancelled == []     # the build goes on
            driven.move_a_particle(obj)
            assert len(gate.cancelled) == 1                   # the first build stopped...
            assert gate.started.wait(10)                      # ...and the second runs
            gate.open.set()
            image = _converged(session, renderer, scene)
        monkeypatch.undo()
        plain = viewport.ViewportSession()
        plain.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        assert np.array_equal(image, _converged(plain, renderer, scene))
        assert np.array_equal(session.exported.particles.positions, plain.exported.particles.positions)
        plain.release()
    finally:
        gate.open.set()
        session.release()


def test_a_build_superseded_during_its_interior_cache_stops_there(scene, monkeypatch):
    """The worker's build polls its cancel in the interior cache too (kernels/cache.py, after
    each batch of vertices): an edit that changes the particles while the cache builds waits
    for one batch, not for the rest of the cache (at 10M particles about half a second)."""
    viewport, _ = modules()
    gate = _CacheGate(monkeypatch)
    bpy.ops.sph.add_demo_dataset(count=8000)
    obj = next(o for o in scene.objects if o.sph.is_particles)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    session = viewport.ViewportSession(background=True)
    try:
        with _Driven(session, renderer, cache_cells=3) as driven:
            assert gate.started.wait(10)              # the grid is built, its cache is building
            gate.started.clear()
            driven.move_a_particle(obj)
            assert gate.seen[-1] == ("cancelled", 3)  # stopped in the cache, not after it
            assert gate.started.wait(10)              # the new particles' build runs
            gate.open.set()
            _converged(session, renderer, scene)
            assert session.grid.cache_built and int(session.grid.cache_dims[3]) == 3
    finally:
        gate.open.set()
        session.release()


def test_a_preset_change_builds_the_missing_interior_cache_on_the_worker(scene, monkeypatch):
    """A grid there without the cache the viewport's preset reads (another preset's, or an
    F12's) gets that cache on the worker, not in the first redraw on the UI thread; a cache
    built before (the grid keeps one per spacing) is switched to without a build."""
    import threading
    viewport, _ = modules()
    cache = sys.modules[ADDON + ".kernels.cache"]
    real = cache.build_interior_cache
    threads = []

    def recorded(grid, defines, cells, cancel=None):
        if not grid.has_cache(cells):
            threads.append((threading.current_thread() is threading.main_thread(), cells))
        return real(grid, defines, cells, cancel=cancel)
    monkeypatch.setattr(cache, "build_interior_cache", recorded)
    renderer, session = _background_demo()
    try:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        session.update(depsgraph, renderer, scene.sph, cache_cells=3)
        _converged(session, renderer, scene)
        grid = session.grid
        session.update(depsgraph, renderer, scene.sph, cache_cells=2)       # Fast -> Quality
        assert session.building is not None and session.grid is None
        assert session.building.doing == "building the interior cache"   # the viewport's status line
        _converged(session, renderer, scene)
        assert session.grid is grid and int(grid.cache_dims[3]) == 2        # the same grid, its new cache
        session.update(depsgraph, renderer, scene.sph, cache_cells=3)       # back: kept as a spare
        assert session.building is None and session.grid is grid
        assert threads == [(False, 3), (False, 2)]                          # each built on the worker
    finally:
        session.release()


def test_a_preset_change_during_a_cache_build_builds_the_new_presets_cache(scene, monkeypatch):
    """A build on the worker serves its own cache spacing only: a preset change while it
    builds another preset's cache stops it and builds the new preset's, on the worker."""
    gate = _CacheGate(monkeypatch)
    renderer, session = _background_demo()
    try:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        session.update(depsgraph, renderer, scene.sph, cache_cells=3)
        assert gate.started.wait(10)
        gate.started.clear()
        session.update(depsgraph, renderer, scene.sph, cache_cells=2)      # Fast -> Quality meanwhile
        assert gate.started.wait(10)
        gate.open.set()
        _converged(session, renderer, scene)
        assert int(session.grid.cache_dims[3]) == 2
        assert gate.seen == [("started", 3, False), ("cancelled", 3), ("started", 2, False)]
    finally:
        gate.open.set()
        session.release()


def test_disabling_the_add_on_stops_a_build_in_progress(scene, monkeypatch):
    """viewport.shutdown (unregister) cancels the worker's builds and waits for the running
    one to stop at its next step, not for the rest of the build."""
    import threading
    viewport, _ = modules()
    renderer, session = _background_demo()
    gate = _Gate(monkeypatch, renderer)
    try:
        with _Driven(session, renderer):
            assert gate.started.wait(10)
            stopping = threading.Thread(target=viewport.shutdown, daemon=True)
            stopping.start()
            stopping.join(10)
            assert not stopping.is_alive() and len(gate.cancelled) == 1    # stopped, the gate still shut
    finally:
        gate.open.set()
        session.release()


def test_a_failed_background_build_is_reported_by_the_viewport(scene, monkeypatch):
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)

    def too_big(*args, **kwargs):
        raise ValueError("the particles need 9 GiB, the device has 1 GiB")
    monkeypatch.setattr(type(renderer), "prepare", too_big)
    session = viewport.ViewportSession(background=True)
    try:
        session.update(bpy.context.evaluated_depsgraph_get(), renderer, scene.sph)
        session.building.future.exception(timeout=10)
        assert session.frame(renderer, None, None, 32, 24, key="view") is None
        assert session.building is None and "9 GiB" in session.error
    finally:
        session.release()


def test_view_draw_while_the_first_grid_builds_says_so_and_looks_again(scene, monkeypatch):
    """Before the first grid is there view_draw has no image: it draws nothing, says the grid
    is being built and asks for another redraw (to show the image once it is there)."""
    viewport, _ = modules()
    bpy.ops.sph.add_demo_dataset(count=8000)
    renderer = sys.modules[ADDON].render_engine.get_renderer(None)
    gate = _Gate(monkeypatch, renderer)
    session = viewport.ViewportSession(background=True)
    try:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        session.update(depsgraph, renderer, scene.sph)
        assert gate.started.wait(10)
        context = _Context(_Region(32, 24), _RegionData(scene.camera, depsgraph, 32, 24))
        engine = _Engine()
        viewport.draw(engine, session, context, depsgraph, renderer, None)
        assert engine.calls == [("stats", "SPH Stochastic: building the grid"), "redraw"]
    finally:
        gate.open.set()
        session.release()
