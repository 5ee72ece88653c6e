"""The engine inside Blender: install, F12 render equals the kernels render, border, cancel,
bad input, Geometry Nodes edits, disable/enable."""
import math
import sys

import bpy
import numpy as np
import pytest

from kernels.image_error import rms_error

from conftest import (ADDON, add_camera, after_cancel, enable_addon, geometry_node_tree, particle_block, read_exr,
                      render_cancelling, render_multilayer_header, render_to_exr, tiles_between_polls)


def addon_module():
    return sys.modules[ADDON]


def independent_camera(scene):
    """kernels.Camera built from the Blender camera's matrix and lens, without view_frame."""
    from kernels.scene import Camera
    cam = scene.camera
    m = np.array(cam.matrix_world)
    eye, forward, up = m[:3, 3], -m[:3, 2], m[:3, 1]
    w, h = scene.render.resolution_x, scene.render.resolution_y
    fov = 2 * np.degrees(np.arctan(0.5 * cam.data.sensor_width / cam.data.lens))  # sensor fit AUTO, w > h
    return Camera.look_at(eye, eye + forward, up=up, fov_deg=fov, aspect=w / h,
                          clip_start=cam.data.clip_start, clip_end=cam.data.clip_end)


def set_world_colour(world, rgb):
    """Blender 5 shades the world with nodes only; 4.5 uses world.color without nodes."""
    if bpy.app.version >= (5, 0, 0):
        bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
        bg.inputs["Color"].default_value = (*rgb, 1.0)
        bg.inputs["Strength"].default_value = 1.0
    else:
        world.use_nodes = False
        world.color = rgb


def object_particles(obj):
    from kernels.scene import make_particle_set
    n = len(obj.data.vertices)
    pos = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", pos)
    phase = np.empty(n, np.int32)
    obj.data.attributes["phase"].data.foreach_get("value", phase)
    return make_particle_set(pos.reshape(n, 3), obj.sph.support_radius, phase,
                             local_to_world=np.array(obj.matrix_world))


def test_engine_operators_and_properties_are_registered(scene):
    assert "SPH_STOCHASTIC" in {getattr(e, "bl_idname", None) for e in bpy.types.RenderEngine.__subclasses__()}
    assert hasattr(bpy.types.Scene, "sph") and hasattr(bpy.types.Object, "sph")
    assert scene.sph.kernel in {"CUBIC_SPLINE", "EPANECHNIKOV"}
    assert bpy.ops.sph.add_demo_dataset.poll()


@pytest.mark.parametrize("preset", ["REFERENCE", "FAST"])
def test_f12_render_equals_kernels_render(scene, tmp_image, preset):
    from kernels.renderer import Renderer
    from kernels.scene import PRESETS, Light, PhaseMaterial, RenderSettings, preset_fields
    scene.sph.preset = preset
    bpy.ops.sph.add_demo_dataset(count=20000, look="MATERIALS")     # volumes, surfaces, a sun
    obj = bpy.data.objects["SPH Demo"]
    obj.location = (0.1, -0.05, 0.0)
    obj.rotation_euler = (0, 0, 0.3)
    scene.world = bpy.data.worlds.new("W")
    set_world_colour(scene.world, (0.2, 0.1, 0.05))
    bpy.context.view_layer.update()
    blender = render_to_exr(scene, tmp_image)

    ps = object_particles(obj)
    k = obj.sph.density_scale
    mats = {m.value: PhaseMaterial(tuple(m.color), m.emission * k, m.absorption * k, m.visible,
                                   surface_color=tuple(m.surface_color), specular_color=tuple(m.specular_color),
                                   shininess=m.shininess, surface_opacity=m.surface_opacity,
                                   scattering=m.scattering * k, anisotropy=m.anisotropy)
            for m in obj.sph.phases}
    sun = next(o for o in scene.objects if o.type == "LIGHT")
    light = Light("SUN", tuple(sun.data.color), sun.data.energy, tuple(-np.array(sun.matrix_world)[:3, 2]))
    r = Renderer()
    p_min, p_max = PRESETS[preset]["p_min"], PRESETS[preset]["p_max"]
    # an F12 of several samples traces every pixel of its first pass too (no screen sampling)
    settings = RenderSettings(samples=2, seed=scene.sph.seed,
                              background=(0.2, 0.1, 0.05), min_transmittance=scene.sph.min_transmittance,
                              lights=[light], bisection_steps=scene.sph.bisection_steps,
                              **{**preset_fields(preset, scene.sph.step_size, scene.sph.shadow_step),
                                 "screen_tolerance": 0.0})
    ours = r.render(r.prepare(ps), ps, independent_camera(scene), [mats[v] for v in ps.phase_values],
                    settings, 64, 48).rgba
    assert blender.shape == (48, 64, 4)
    assert np.ptp(blender[..., 2]) > 0.1                 # the demo is there, not a blank frame
    assert any(m.surface_opacity > 0 for m in obj.sph.phases)
    assert rms_error(blender, ours) < 1e-3
    stats = addon_module().render_engine.last_render_stats
    assert stats["particles"] == len(obj.data.vertices) and stats["phases"] == 3
    assert (stats["p_min"], stats["p_max"]) == (p_min, p_max) and stats["particle_accesses"] > 0


def test_presets_trade_accesses_for_error_and_custom_limits(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=20000)
    stats = addon_module().render_engine.last_render_stats
    images, accesses = {}, {}
    for preset in ("FAST", "QUALITY", "REFERENCE"):
        scene.sph.preset = preset
        images[preset] = render_to_exr(scene, str(tmp_path / f"{preset}.exr"))
        accesses[preset] = stats["particle_accesses"]
    assert accesses["FAST"] < accesses["QUALITY"] < accesses["REFERENCE"]
    err = {k: rms_error(v, images["REFERENCE"]) for k, v in images.items()}
    assert err["FAST"] > err["QUALITY"] > 0
    # the UI keeps p_min <= p_max and both in [0, 1]
    s = scene.sph
    s.preset = "CUSTOM"
    s.p_max = 0.3
    s.p_min = 0.6
    assert s.p_max == pytest.approx(0.6)
    s.p_max = 0.2
    assert s.p_min == pytest.approx(0.2)
    s.p_min = 7
    assert s.p_min == 1.0


def test_coarse_step_reaches_the_renderer(scene):
    """The presets' coarse steps (Fast 3, Quality 2, Reference 1) and volume interfaces (located by
    the Reference only), and Custom's Coarse Step and Locate Volume Interfaces, arrive in the
    kernels' settings, the step size staying the user's."""
    from kernels.scene import PRESETS
    final = addon_module().render_engine.final
    s = scene.sph
    for preset in ("FAST", "QUALITY", "REFERENCE"):
        s.preset = preset
        st = final.render_settings(scene)
        assert st.coarse_step == PRESETS[preset]["coarse_step"] and st.step_size == pytest.approx(s.step_size)
        assert st.locate_volume_interfaces == (preset == "REFERENCE")
    s.preset = "CUSTOM"
    s.coarse_step = 4
    assert final.render_settings(scene).coarse_step == 4
    assert final.render_settings(scene).locate_volume_interfaces
    s.use_volume_interface_search = False
    assert not final.render_settings(scene).locate_volume_interfaces


def test_screen_sampling_reaches_the_renderer(scene):
    """The presets' adaptive screen sampling (Fast and Quality on, Reference off) and Custom's
    Screen Tolerance and Screen Stride arrive in the kernels' settings; a render with it traces
    fewer pixels than the frame has when it is one pass; a render of several passes traces every
    pixel from the first on (their mean would keep the interpolation's error), as it does with
    the denoising passes on."""
    import bpy
    from kernels.scene import PRESETS
    final = addon_module().render_engine.final
    s = scene.sph
    for preset in ("FAST", "QUALITY", "REFERENCE"):
        s.preset = preset
        st = final.render_settings(scene)
        assert st.screen_tolerance == PRESETS[preset]["screen_tolerance"]
        assert st.screen_stride == PRESETS[preset]["screen_stride"]
    assert PRESETS["REFERENCE"]["screen_tolerance"] == 0 < PRESETS["QUALITY"]["screen_tolerance"]
    s.preset = "CUSTOM"
    assert final.render_settings(scene).screen_tolerance == 0.0
    s.screen_tolerance = 12.0
    s.screen_stride = "8"
    st = final.render_settings(scene)
    assert st.screen_tolerance == 12.0 and st.screen_stride == 8
    bpy.ops.sph.add_demo_dataset(count=20000)
    s.samples = 1
    bpy.ops.render.render()
    stats = final.last_render_stats
    assert stats["passes_done"] == 1
    assert 0 < stats["pixels_traced"] < 64 * 48
    s.samples = 3
    bpy.ops.render.render()
    assert final.last_render_stats["passes_done"] == 3
    assert final.last_render_stats["pixels_traced"] == 64 * 48 * 3
    # with the denoising passes on, every pixel is traced (a denoiser needs each one's noise)
    s.samples = 1
    bpy.context.view_layer.sph.denoising_store_passes = True
    bpy.ops.render.render()
    assert final.last_render_stats["pixels_traced"] == 64 * 48


def test_film_filter_size_reaches_the_renderer(scene):
    """Blender's Film > Filter Size is the width of the pixel filter the rays sample (0: the
    pixels' centres), shown in the SPH Film panel."""
    final = addon_module().render_engine.final
    for size in (0.0, 1.5, 2.75):
        scene.render.filter_size = size
        assert final.render_settings(scene).filter_width == pytest.approx(size)
    assert hasattr(bpy.types, "RENDER_PT_sph_film")


def test_sampling_debug_passes_are_written(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=20000)
    scene.sph.use_pass_sampling_debug = True
    header = render_multilayer_header(scene, str(tmp_path / "debug.exr"))
    assert b"SPH Importance" in header and b"SPH Probability" in header


def test_render_border_fills_only_the_border(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=20000)
    full = render_to_exr(scene, str(tmp_path / "full.exr"))
    r = scene.render
    r.use_border, r.use_crop_to_border = True, False
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.25, 0.75, 0.5, 1.0
    part = render_to_exr(scene, str(tmp_path / "border.exr"))
    assert part.shape == full.shape
    inside = (slice(24, 48), slice(16, 48))
    assert np.allclose(part[inside], full[inside], atol=1e-5)
    outside = part.copy()
    outside[inside] = 0
    assert np.abs(outside).max() == 0


def test_a_border_between_pixels_is_the_region_blender_and_cycles_render(scene, tmp_path):
    """Blender truncates the border's edges to pixels: a region whose right edge falls past a
    pixel's middle and its left edge before one (0.2-0.7 of 91 px) rendered a pixel wider than
    Blender's result (the render failed) and one pixel off."""
    bpy.ops.sph.add_demo_dataset(count=20000)
    scene.sph.preset = "REFERENCE"                 # every pixel traced: no lattice tied to the region
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 91, 68, 100
    r.film_transparent = False
    full = render_to_exr(scene, str(tmp_path / "full.exr"))
    r.use_border, r.use_crop_to_border = True, False
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = 0.2, 0.7, 0.2, 0.6
    part = render_to_exr(scene, str(tmp_path / "border.exr"))
    r.engine = "CYCLES"
    scene.cycles.samples = 1
    cycles = render_to_exr(scene, str(tmp_path / "cycles.exr"))
    r.engine = "SPH_STOCHASTIC"
    inside = cycles[..., 3] > 0                    # the opaque world covers Blender's region only
    rows, cols = np.nonzero(inside)
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (18, 62, 13, 39)
    assert np.array_equal(part[..., 3] > 0, inside)
    assert np.allclose(part[inside], full[inside], atol=1e-5)
    r.use_crop_to_border = True
    cropped = render_to_exr(scene, str(tmp_path / "cropped.exr"))
    assert cropped.shape[:2] == (27, 45)
    assert np.allclose(cropped, full[13:40, 18:63], atol=1e-5)


def test_a_scaled_object_renders_alike_alone_and_beside_another(scene, tmp_path):
    """An object's density field scales with it as a Cycles volume's does (its own density
    along world lengths): alone it rendered so, beside another object (both then in world
    space) its density fell by the scale cubed."""
    obj, phase = particle_block(scene)
    phase.absorption = 1.0                         # 1 per unit length in the bulk (density scale 1e-3)
    obj.scale, obj.location = (2.0, 2.0, 2.0), (-0.5, -0.5, -0.5)   # 2 units deep along the view
    add_camera(scene, location=(0.5, -6.0, 0.5))
    scene.sph.preset, scene.sph.samples = "REFERENCE", 4
    r = scene.render
    r.resolution_x = r.resolution_y = 32
    r.film_transparent = True
    centre = (slice(14, 18), slice(14, 18))
    alone = render_to_exr(scene, str(tmp_path / "alone.exr"))[centre][..., 3].mean()
    far, _ = particle_block(scene, offset=(30.0, 30.0, 30.0))      # outside the view
    beside = render_to_exr(scene, str(tmp_path / "beside.exr"))[centre][..., 3].mean()
    assert alone == pytest.approx(1 - math.exp(-2.0), abs=0.03)
    assert beside == pytest.approx(alone, abs=0.01)


def test_film_transparent_alpha_is_opacity(scene, tmp_image):
    bpy.ops.sph.add_demo_dataset(count=20000, look="VOLUME")    # emission-absorption only
    scene.render.film_transparent = True
    img = render_to_exr(scene, tmp_image)
    assert img[0, 0, 3] == 0                              # empty corner: fully transparent
    assert img[..., 3].max() > 0.5
    assert np.all(img[..., :3] <= img[..., 3:4] + 1e-4)   # premultiplied: rgb <= alpha here


def test_cancel_is_polled_before_every_tile_and_stops_the_render(scene, tmp_image, monkeypatch):
    """A cancel request (what Esc does through test_break) is polled before every tile (a
    short kernel launch, tests/test_extreme_data.py): the render launches nothing after the
    poll that sees it and returns with the passes it finished. Counted, not timed: the
    latency in seconds depends on the machine's load."""
    bpy.ops.sph.add_demo_dataset(count=100000)
    scene.render.resolution_x, scene.render.resolution_y = 480, 360
    scene.sph.samples = 64
    log, stats = render_cancelling(scene, tmp_image, monkeypatch, tiles=12)
    assert stats["cancelled"] and stats["passes_done"] < 64
    assert sum(e == ("tile",) for e in log) == 12
    assert tiles_between_polls(log) == 1 and after_cancel(log) == []


@pytest.mark.parametrize("interval, writes", [(0.0, 5), (1e9, 2)])
def test_the_image_in_progress_is_shown_after_the_first_pass_then_at_most_every_interval(
        scene, tmp_image, monkeypatch, interval, writes):
    """The render result gets the image in progress after the first pass, then only once
    DISPLAY_INTERVAL_S has passed since it was last shown, and the result after the last pass
    always: 5 passes write 4 images in progress + the result with no interval, the first
    pass's + the result with one no render reaches. Counted, not timed; the result is the
    same image either way."""
    final = sys.modules[ADDON + ".render_engine.final"]
    bpy.ops.sph.add_demo_dataset(count=20000)
    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    scene.sph.samples = 5
    monkeypatch.setattr(final, "DISPLAY_INTERVAL_S", interval)
    written = []
    write = final.FinalRender._write

    def counted(self, rgba, extra):
        written.append(np.array(rgba, copy=True))
        return write(self, rgba, extra)
    monkeypatch.setattr(final.FinalRender, "_write", counted)
    image = render_to_exr(scene, tmp_image)
    assert len(written) == writes and final.last_render_stats["passes_done"] == 5
    assert np.abs(written[-1] - image).max() < 1e-6            # the last write is the result
    assert not np.array_equal(written[0], written[-1])         # the first pass's, not the mean of 5


def failed_render_image(scene, tmp_image, match):
    """F12 with a transparent film where the render must fail: the operator reports an error
    matching ``match``; the Render Result it left, as an array."""
    scene.render.film_transparent = True
    with pytest.raises(RuntimeError, match=match):
        render_to_exr(scene, tmp_image)
    bpy.data.images["Render Result"].save_render(tmp_image, scene=scene)
    return read_exr(tmp_image)


@pytest.mark.parametrize("case", ["no vertices", "nan", "zero support"])
def test_bad_particles_give_an_error_and_a_background_image(scene, tmp_image, capfd, case):
    mesh = bpy.data.meshes.new("bad")
    if case != "no vertices":
        mesh.vertices.add(50)
        co = np.random.default_rng(0).uniform(0, 1, 150).astype(np.float32)
        if case == "nan":
            co[7] = np.nan
        mesh.vertices.foreach_set("co", co)
    obj = bpy.data.objects.new("bad", mesh)
    scene.collection.objects.link(obj)
    obj.sph.is_particles = True
    obj.sph.support_radius = 0.0 if case == "zero support" else 0.2
    add_camera(scene, (0.5, -3, 0.5))
    img = failed_render_image(scene, tmp_image, "SPH Stochastic")   # the operator reports the error
    out = capfd.readouterr().out
    assert "SPH Stochastic: error:" in out
    assert {"no vertices": "no vertices", "nan": "NaN", "zero support": "support radius"}[case] in out
    assert np.abs(img).max() == 0                          # empty (transparent) frame


def test_a_device_that_fails_its_self_check_ends_the_frame_and_is_not_used_again(scene, tmp_image, capfd,
                                                                                 monkeypatch):
    """kernels/self_check.py: a render program that computes wrong SPH sums (a stand-in for a
    miscompiling driver) ends its F12 on an error naming the device and the fault; the next
    F12's renderer is made again by the automatic choice, which passes the device over (it
    takes another device, or says there is none); a renderer that names the device renders
    with a warning in the frame's report."""
    addon = sys.modules[ADDON]
    final, device, self_check = addon.render_engine.final, addon.kernels.device, addon.kernels.self_check
    bpy.ops.sph.add_demo_dataset(count=2000)
    kept = final.get_renderer(None)
    assert final.get_renderer(None) is kept and not kept.named
    monkeypatch.setattr(device, "_failed_checks", {})               # forgotten after the test
    monkeypatch.setattr(final, "_renderers", dict(final._renderers))
    monkeypatch.setattr(self_check, "sums_failure", lambda *a: "7 of 1024 SPH densities wrong (test)")
    device.forget_programs()                                        # built and checked again
    final.final_grids.release()
    try:
        img = failed_render_image(scene, tmp_image, "failed the add-on's self-check")
        out = capfd.readouterr().out
        assert kept.device.label in out and "7 of 1024 SPH densities wrong" in out
        assert np.abs(img).max() == 0                              # a background frame
        assert device.check_failure(kept.device)
        try:
            again = final.get_renderer(None)
        except device.OpenCLUnavailable as exc:                    # the only device here
            assert "self-check" in str(exc)
        else:
            assert again is not kept and again.device.key != kept.device.key
        # named outright (the preference, SPH_OPENCL_DEVICE): the frame renders, and says it
        kept.named = True
        monkeypatch.setattr(final, "_renderers", {"auto": kept})
        image = render_to_exr(scene, tmp_image)
        out = capfd.readouterr().out
        assert "warning: the OpenCL device" in out and "its images may be wrong" in out
        assert np.abs(image).max() > 0
    finally:
        kept.named = False
        monkeypatch.undo()
        device.forget_programs()


def test_a_failure_before_the_render_starts_ends_the_frame_not_blender(scene, tmp_image, capfd, monkeypatch):
    """An exception while reading the settings (before anything is rendered) must not escape the
    engine, which would take the bpy module down: it ends the frame with a report and a background."""
    bpy.ops.sph.add_demo_dataset(count=2000)
    final = sys.modules[ADDON + ".render_engine.final"]

    def broken(*_):
        raise RuntimeError("settings broke")
    monkeypatch.setattr(final, "render_settings", broken)
    assert np.abs(failed_render_image(scene, tmp_image, "SPH Stochastic")).max() == 0
    assert "RuntimeError: settings broke" in capfd.readouterr().out


def test_an_engine_held_past_its_frame_goes_without_an_error(scene, monkeypatch):
    """Blender frees a render engine's data first when something still holds the engine after
    its frame (a reference cycle once did: tests/test_environment.py); the engine's __del__
    then finds its data gone, which must not print a traceback."""
    bpy.ops.sph.add_demo_dataset(count=2000)
    final = sys.modules[ADDON + ".render_engine.final"]
    held, make = [], final.FinalRender.__init__

    def holding(self, engine, depsgraph):
        held.append(engine)
        make(self, engine, depsgraph)
    monkeypatch.setattr(final.FinalRender, "__init__", holding)
    bpy.ops.render.render()
    assert len(held) == 1
    with pytest.raises(ReferenceError):
        held[0].viewport_session                         # Blender freed its data
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    held.clear()                                         # its __del__ runs now
    assert [u.exc_value for u in unraisable] == []


def test_geometry_nodes_edits_reach_the_renderer(scene):
    """The renderer reads the evaluated depsgraph: a node tree deleting x > 0.5 halves the data."""
    bpy.ops.sph.add_demo_dataset(count=20000)
    obj = bpy.data.objects["SPH Demo"]
    tree, n_in, n_out = geometry_node_tree("cut")
    delete = tree.nodes.new("GeometryNodeDeleteGeometry")
    pos = tree.nodes.new("GeometryNodeInputPosition")
    sep = tree.nodes.new("ShaderNodeSeparateXYZ")
    cmp = tree.nodes.new("FunctionNodeCompare")
    cmp.operation = "GREATER_THAN"
    cmp.inputs[1].default_value = 0.5
    tree.links.new(pos.outputs[0], sep.inputs[0])
    tree.links.new(sep.outputs[0], cmp.inputs[0])
    tree.links.new(n_in.outputs[0], delete.inputs[0])
    tree.links.new(cmp.outputs[0], delete.inputs[1])
    tree.links.new(delete.outputs[0], n_out.inputs[0])
    obj.modifiers.new("cut", "NODES").node_group = tree
    depsgraph = bpy.context.evaluated_depsgraph_get()
    exported = addon_module().render_engine.scene_export.export_particles(depsgraph)
    n = len(obj.data.vertices)
    assert 0.4 * n < exported.particles.count < 0.6 * n
    assert exported.particles.positions[:, 0].max() <= 0.5


@pytest.mark.parametrize("output", ["points", "mesh and points"])
def test_points_geometry_nodes_make_of_another_kind_are_rendered(scene, tmp_path, output):
    """Mesh to Points leaves the mesh empty and the points in a point cloud; a Join of the mesh
    and a moved point-cloud copy holds both: the render draws every point with its phases
    ("has no vertices" before, or half the particles), F12 as the viewport's export."""
    bpy.ops.sph.add_demo_dataset(count=6000)
    obj = bpy.data.objects["SPH Demo"]
    n = len(obj.data.vertices)
    tree, n_in, n_out = geometry_node_tree("points")
    to_points = tree.nodes.new("GeometryNodeMeshToPoints")
    tree.links.new(n_in.outputs[0], to_points.inputs[0])
    if output == "points":
        tree.links.new(to_points.outputs[0], n_out.inputs[0])
    else:
        move = tree.nodes.new("GeometryNodeTransform")
        move.inputs["Translation"].default_value = (3.0, 0.0, 0.0)
        join = tree.nodes.new("GeometryNodeJoinGeometry")
        tree.links.new(to_points.outputs[0], move.inputs[0])
        tree.links.new(move.outputs[0], join.inputs[0])
        tree.links.new(n_in.outputs[0], join.inputs[0])
        tree.links.new(join.outputs[0], n_out.inputs[0])
    obj.location.x = 2.0                           # off the origin: a transform applied twice shows
    bpy.context.view_layer.update()
    before = addon_module().render_engine.scene_export.export_particles(bpy.context.evaluated_depsgraph_get())
    obj.modifiers.new("points", "NODES").node_group = tree
    depsgraph = bpy.context.evaluated_depsgraph_get()
    exported = addon_module().render_engine.scene_export.export_particles(depsgraph)
    assert exported.particles.count == (n if output == "points" else 2 * n)
    assert exported.slot_values == list(before.particles.phase_values)          # the phases go with them
    session = addon_module().render_engine.viewport.ViewportSession()
    renderer = addon_module().render_engine.get_renderer(None)
    world = lambda e: e.particles.positions @ e.particles.local_to_world[:3, :3].T + e.particles.local_to_world[:3, 3]
    try:
        session.update(depsgraph, renderer, scene.sph)
        assert session.error is None and session.exported.particles.count == exported.particles.count
        # reused (a colour edit), then moved: where F12 puts them (merged, they were moved twice)
        for edit in (lambda: setattr(obj.sph.phases[0], "emission", 3.0), lambda: setattr(obj.location, "x", 3.0)):
            edit()
            bpy.context.view_layer.update()
            depsgraph = bpy.context.evaluated_depsgraph_get()
            session.update(depsgraph, renderer, scene.sph)
            fresh = addon_module().render_engine.scene_export.export_particles(depsgraph)
            assert np.allclose(world(session.exported), world(fresh), atol=1e-5)
    finally:
        session.release()
    obj.location.x = 0.0                           # in the demo camera's view again
    scene.render.film_transparent = True
    assert (render_to_exr(scene, str(tmp_path / "points.exr"))[..., 3] > 0.01).any()


@pytest.mark.parametrize("setting", ["mass_attribute", "density_attribute"])
def test_a_vector_chosen_as_mass_or_density_is_refused_by_name(scene, tmp_path, setting):
    bpy.ops.sph.add_demo_dataset(count=2000)
    obj = bpy.data.objects["SPH Demo"]
    setattr(obj.sph, setting, "velocity")
    obj.sph.particle_volume = 1e-3
    scene.render.filepath = str(tmp_path / "vector.png")
    what = "Mass" if setting == "mass_attribute" else "Density"
    with pytest.raises(RuntimeError, match=f"object 'SPH Demo': its {what} Attribute 'velocity' is a vector"):
        bpy.ops.render.render(write_still=True)


def test_column_density_pass_is_written(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=20000)
    scene.sph.use_pass_column_density = True
    header = render_multilayer_header(scene, str(tmp_path / "passes.exr"))
    assert b"Column Density" in header


def test_the_column_density_of_a_phase_value_is_that_phase_in_every_object(scene, tmp_path, capfd):
    """Column Density › Phase names a phase value: block A (phase 0) and block B (phase 1)
    side by side, a third object C with phase 0 behind nothing. Phase 0 is A's and C's (it
    was a slot number: B's phase 0 slot was read for 1); a value no object holds this frame
    gives an empty pass and a warning (the render failed)."""
    from conftest import read_exr_passes
    a, row_a = particle_block(scene)
    b, row_b = particle_block(scene, offset=(1.2, 0.0, 0.0))
    row_b.value = 1
    b.data.attributes.new("phase", "INT", "POINT").data.foreach_set("value", np.ones(1000, np.int32))
    b.sph.phase_attribute = "phase"
    add_camera(scene, location=(1.1, -4.5, 0.5))
    scene.render.resolution_x, scene.render.resolution_y = 64, 32
    scene.sph.use_pass_column_density = True
    columns = {}
    for value in (-1, 0, 1, 7):
        scene.sph.column_density_phase = value
        render_multilayer_header(scene, str(tmp_path / f"c{value}.exr"))
        column = read_exr_passes(str(tmp_path / f"c{value}.exr"))["ViewLayer.Column Density"]
        columns[value] = column[8:24, 6:26].mean(), column[8:24, 38:58].mean()      # over A, over B
    assert columns[-1][0] > 100 and columns[-1][1] > 100
    assert columns[0][0] == pytest.approx(columns[-1][0], rel=1e-3) and columns[0][1] < 1e-3 * columns[-1][1]
    assert columns[1][1] == pytest.approx(columns[-1][1], rel=1e-3) and columns[1][0] < 1e-3 * columns[-1][0]
    assert columns[7] == (0.0, 0.0)
    assert "no phase 7 in this frame" in capfd.readouterr().out


def engine_available(scene):
    """Whether the engine enum accepts our id (its items are dynamic, so try setting it)."""
    try:
        scene.render.engine = "SPH_STOCHASTIC"
        return True
    except TypeError:
        return False


def test_disable_removes_everything_and_enable_again_works(scene):
    import addon_utils
    addon_utils.disable(ADDON, default_set=True, handle_error=None)
    try:
        assert not engine_available(scene)
        assert not hasattr(bpy.types.Scene, "sph") and not hasattr(bpy.types.Object, "sph")
        assert not hasattr(bpy.types.ViewLayer, "sph") and not hasattr(bpy.types, "SPH_OT_add_denoise_compositing")
        assert not hasattr(bpy.types, "SPH_OT_add_demo_dataset")
        assert not hasattr(bpy.types, "OBJECT_PT_sph_particles")
        assert not hasattr(bpy.types, "SPHRenderEngine")
        blender_panels = [p for p in bpy.types.Panel.__subclasses__() if "sph_stochastic" not in p.__module__]
        still = [p.__name__ for p in blender_panels if "SPH_STOCHASTIC" in getattr(p, "COMPAT_ENGINES", ())]
        assert not still
    finally:
        enable_addon()
    assert hasattr(bpy.types.Scene, "sph")
    assert engine_available(scene)
    bpy.ops.sph.add_demo_dataset(count=2000)
    assert bpy.data.objects["SPH Demo"].sph.is_particles


def test_every_view_layer_is_rendered(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=5000)
    scene.view_layers.new("Second")
    header = render_multilayer_header(scene, str(tmp_path / "layers.exr"))
    assert b"ViewLayer.Combined" in header and b"Second.Combined" in header


def test_a_driver_error_is_reported_and_leaves_a_background_frame(scene, tmp_image, monkeypatch):
    import pyopencl as cl
    bpy.ops.sph.add_demo_dataset(count=2000)
    renderer_cls = sys.modules[ADDON + ".kernels.renderer"].Renderer

    def out_of_memory(*args, **kwargs):
        raise cl.MemoryError("clEnqueueNDRangeKernel failed: OUT_OF_RESOURCES")

    monkeypatch.setattr(renderer_cls, "render", out_of_memory)
    assert np.abs(failed_render_image(scene, tmp_image, "OpenCL error")).max() == 0


@pytest.mark.parametrize("preset", ["FAST", "QUALITY", "REFERENCE"])
def test_custom_starts_from_the_preset_chosen_before_it_and_renders_as_it(scene, tmp_path, preset):
    """The Custom fields show the chosen preset's values (greyed in the panel): switching to
    Custom then renders the same frame as the preset, which the user can edit from."""
    from conftest import add_camera, particle_block, render_to_exr
    import sys
    from conftest import ADDON
    presets = sys.modules[f"{ADDON}.kernels.scene"].PRESETS
    obj, row = particle_block(scene)
    row.emission, row.absorption = 1.0, 6.0
    add_camera(scene)
    s = scene.sph
    s.preset = "CUSTOM"
    s.preset = preset
    assert (s.p_min, s.p_max, s.coarse_step, s.use_interior_cache, s.screen_tolerance) == pytest.approx(
        tuple(presets[preset][k] for k in ("p_min", "p_max", "coarse_step", "interior_cache", "screen_tolerance")))
    as_preset = render_to_exr(scene, str(tmp_path / "preset.exr"))
    s.preset = "CUSTOM"
    as_custom = render_to_exr(scene, str(tmp_path / "custom.exr"))
    assert np.array_equal(as_preset, as_custom)


def test_a_new_scene_shows_the_default_presets_values_in_the_custom_fields(scene):
    import sys
    from conftest import ADDON
    quality = sys.modules[f"{ADDON}.kernels.scene"].PRESETS["QUALITY"]
    s = scene.sph
    assert s.preset == "QUALITY"
    assert (s.p_min, s.p_max, s.row_stride, s.coarse_step, int(s.interior_step), s.use_interior_cache,
            s.use_volume_interface_search, s.screen_tolerance, int(s.screen_stride),
            s.shadow_sampling_factor) == pytest.approx(tuple(quality[k] for k in (
                "p_min", "p_max", "row_stride", "coarse_step", "interior_step", "interior_cache",
                "locate_volume_interfaces", "screen_tolerance", "screen_stride", "shadow_sampling_factor")))


def test_a_custom_scene_saved_before_version_1_keeps_the_fields_it_rendered_with(scene, tmp_path, monkeypatch):
    import sys
    versioning = sys.modules[f"{ADDON}.versioning"]
    items = [i.identifier for i in scene.sph.bl_rna.properties["preset"].enum_items]
    scene.sph["preset"] = items.index("CUSTOM")          # chosen without the update (as before)
    assert scene.sph.preset == "CUSTOM" and not scene.sph.is_property_set("p_min")
    scene.sph.settings_version = 0                        # as the add-on before version 1 wrote it
    scene_name = scene.name
    monkeypatch.setattr(versioning, "stamp_scenes", lambda scenes: None)      # and saved it
    old = str(tmp_path / "old.blend")
    bpy.ops.wm.save_as_mainfile(filepath=old)
    monkeypatch.undo()
    bpy.ops.wm.open_mainfile(filepath=old)
    s = bpy.context.scene.sph
    assert s.settings_version == versioning.SETTINGS_VERSION
    assert (s.p_min, s.p_max, s.coarse_step, s.use_interior_cache, s.screen_tolerance, s.shadow_sampling_factor) \
        == pytest.approx((0.05, 0.5, 1, False, 0.0, 0.1))
    new = str(tmp_path / "new.blend")                       # saved again: stays so
    bpy.ops.wm.save_as_mainfile(filepath=new)
    bpy.ops.wm.open_mainfile(filepath=new)
    assert bpy.context.scene.sph.p_min == pytest.approx(0.05)
    bpy.ops.wm.read_homefile(use_empty=True)               # appended into another file: the same
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    bpy.ops.wm.append(directory=f"{old}/Scene/", filename=scene_name)
    appended = next(sc for sc in bpy.data.scenes if sc != bpy.context.scene)
    assert (appended.sph.settings_version, appended.sph.p_min, appended.sph.coarse_step) == \
        (versioning.SETTINGS_VERSION, pytest.approx(0.05), 1)


def test_a_custom_scene_saved_now_keeps_its_defaults(scene, tmp_path):
    import sys
    quality = sys.modules[f"{ADDON}.kernels.scene"].PRESETS["QUALITY"]
    items = [i.identifier for i in scene.sph.bl_rna.properties["preset"].enum_items]
    scene.sph["preset"] = items.index("CUSTOM")
    path = str(tmp_path / "now.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    s = bpy.context.scene.sph
    assert s.preset == "CUSTOM" and not s.is_property_set("p_min")
    assert (s.p_min, s.coarse_step) == pytest.approx((quality["p_min"], quality["coarse_step"]))


def test_the_cache_spacing_offers_what_the_renderer_takes(scene, tmp_path):
    import sys
    from conftest import add_camera, particle_block, render_to_exr
    widest = sys.modules[f"{ADDON}.kernels.scene"].MAX_CACHE_CELLS
    assert scene.sph.bl_rna.properties["cache_cells"].hard_max == widest
    assert scene.sph.bl_rna.properties["row_stride"].hard_max == pytest.approx(1e6)   # RenderSettings' bound
    particle_block(scene)
    add_camera(scene)
    scene.sph.preset, scene.sph.use_interior_cache, scene.sph.cache_cells = "CUSTOM", True, widest
    render_to_exr(scene, str(tmp_path / "widest.exr"))           # no "cache_cells must lie in" error
