"""Issue 26, finding 10: what a new user meets first. Add > SPH Demo Dataset in Blender's
startup scene (cube, lamp, camera) frames the data with the startup camera, as the
importer's Set Up Scene does; a first render builds its kernels before the first pass and
reports that time apart from the render's."""
import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from conftest import ADDON, enable_addon


def startup_scene():
    """Blender's factory startup scene, with the add-on enabled."""
    bpy.ops.wm.read_homefile(use_factory_startup=True)
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    return bpy.context.scene


def projected_box(scene, obj):
    """(x0, y0, x1, y1) of the object's data box (support radius included) projected into
    the camera frame (0..1 each way), and whether every corner is in front of the camera."""
    bpy.context.view_layer.update()
    pos = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", pos)
    pos = pos.reshape(-1, 3)
    r = obj.sph.support_radius
    lo, hi = pos.min(axis=0) - r, pos.max(axis=0) + r
    m = obj.matrix_world
    corners = [world_to_camera_view(scene, scene.camera, m @ Vector((x, y, z)))
               for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    xs, ys = [c.x for c in corners], [c.y for c in corners]
    return (min(xs), min(ys), max(xs), max(ys)), all(c.z > 0 for c in corners)


def covered_fraction(box):
    """The part of the frame the box covers (clipped to the frame)."""
    x0, y0, x1, y1 = box
    return max(0.0, min(x1, 1) - max(x0, 0)) * max(0.0, min(y1, 1) - max(y0, 0))


def test_demo_in_the_startup_scene_is_framed_by_the_startup_camera(addon):
    scene = startup_scene()
    camera = scene.camera
    assert camera is not None and camera.name == "Camera"          # the startup scene's
    assert bpy.ops.sph.add_demo_dataset(count=3000) == {"FINISHED"}
    obj = bpy.context.view_layer.objects.active
    assert scene.camera == camera and len([o for o in scene.objects if o.type == "CAMERA"]) == 1
    box, in_front = projected_box(scene, obj)
    fraction = covered_fraction(box)
    print(f"projected box {tuple(round(v, 3) for v in box)}: {100 * fraction:.0f} % of the frame")
    assert in_front and min(box) >= 0.0 and max(box) <= 1.0          # all of it in view
    assert fraction > 0.25                                           # the startup camera saw 4 %
    assert max(box[2] - box[0], box[3] - box[1]) > 0.8               # it fills the frame one way
    assert scene.render.engine == "SPH_STOCHASTIC"


def test_the_startup_cube_is_hidden_by_the_demo_and_an_import_and_an_edited_one_is_kept(addon, tmp_path):
    """The startup file's Cube holds the demo inside it and stands in front of imported data
    (this engine draws meshes): Add Demo and an import that sets the scene up hide it, in the
    viewport and the render; a Cube the user moved or edited is theirs and stays."""
    scene = startup_scene()
    cube = scene.objects["Cube"]
    assert bpy.ops.sph.add_demo_dataset(count=3000) == {"FINISHED"}
    assert cube.hide_render and cube.hide_get()
    scene = startup_scene()
    path = tmp_path / "points.csv"
    path.write_text("x,y,z\n" + "\n".join(f"{x},{y},{z}" for x, y, z in np.random.default_rng(1).uniform(2, 3, (300, 3))))
    assert bpy.ops.sph.import_particles(filepath=str(path)) == {"FINISHED"}
    assert scene.objects["Cube"].hide_render
    scene = startup_scene()
    scene.objects["Cube"].location.x = 0.5                          # the user's now
    assert bpy.ops.sph.import_particles(filepath=str(path)) == {"FINISHED"}
    assert not scene.objects["Cube"].hide_render and not scene.objects["Cube"].hide_get()


def test_demo_in_a_scene_without_camera_keeps_its_own_view(addon):
    bpy.ops.wm.read_homefile(use_empty=True)
    if ADDON not in bpy.context.preferences.addons:
        enable_addon()
    scene = bpy.context.scene
    bpy.ops.sph.add_demo_dataset(count=3000)
    cam = scene.camera
    assert cam.name == "SPH Camera" and tuple(cam.location) == pytest.approx((2.2, -1.8, 1.6))
    box, in_front = projected_box(scene, bpy.context.view_layer.objects.active)
    assert in_front and covered_fraction(box) > 0.2


def test_a_first_render_says_it_compiles_and_keeps_that_out_of_its_render_time(scene, tmp_path, capfd):
    import re
    import sys
    from conftest import render_to_exr
    addon = sys.modules[ADDON]
    bpy.ops.sph.add_demo_dataset(count=3000)
    scene.sph.samples = 2
    addon.kernels.device.forget_programs()             # as in a new Blender session:
    addon.render_engine.final_grids.release()          # no programs and no grid kept
    capfd.readouterr()
    render_to_exr(scene, str(tmp_path / "first.exr"))
    lines = capfd.readouterr().out.splitlines()
    said = [k for k, ln in enumerate(lines) if "compiling kernels (first run only)" in ln]
    first_pass = next(k for k, ln in enumerate(lines) if "| Pass 1/2" in ln)
    assert said and max(said) < first_pass, lines                  # in the console before pass 1
    assert lines[said[0]] == "SPH Stochastic: building grid, compiling kernels (first run only)"
    summary = next(ln for ln in lines if ln.startswith("SPH Stochastic: ") and " render " in ln)
    match = re.search(r"render ([\d.]+) s, kernels compiled in ([\d.]+) s \(first run only\)", summary)
    assert match, summary
    stats = addon.render_engine.last_render_stats
    # the line reports a compile because the render built programs (a count, not a time)
    assert stats["builds"] > 0
    assert stats["render_start"] >= stats["compile_end"]          # the render's clock starts after it
    assert "(with compiling its kernels)" in summary
    # the next render has nothing to compile and says nothing about it
    render_to_exr(scene, str(tmp_path / "second.exr"))
    out = capfd.readouterr().out
    assert "compiling kernels" not in out and "kernels compiled" not in out
    assert addon.render_engine.last_render_stats["builds"] == 0


def test_installing_the_extension_prints_no_warning(addon, capfd):
    """The demo and the tests install the checkout as Blender installs an extension
    (tools/blender_session.py): refreshing the repositories, as that does, says nothing of a
    missing folder (it warned that extensions.blender.org had none)."""
    capfd.readouterr()
    assert bpy.ops.extensions.repo_refresh_all() == {"FINISHED"}
    out = capfd.readouterr()
    assert "Warning" not in out.out + out.err and "No such file" not in out.out + out.err


def test_a_scene_camera_that_is_not_a_camera_object(scene, tmp_path):
    """Blender lets any object be the scene's camera (Set Active Object as Camera): the demo and
    Set Up Scene then add a real camera and frame the data with it; F12 with a lamp as the
    camera ends on an error that says so, not a traceback."""
    lamp = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", "POINT"))
    scene.collection.objects.link(lamp)
    scene.camera = lamp
    assert bpy.ops.sph.add_demo_dataset(count=2000) == {"FINISHED"}
    assert scene.camera.type == "CAMERA" and scene.camera is not lamp
    assert bpy.ops.sph.frame_data() == {"FINISHED"}
    scene.camera = lamp
    scene.render.filepath = str(tmp_path / "lamp.png")
    with pytest.raises(RuntimeError, match="the scene's camera 'lamp' is a light object, not a camera"):
        bpy.ops.render.render(write_still=True)


def test_a_demo_too_large_for_the_memory_budget_is_refused_before_anything_is_made(scene, monkeypatch):
    import sys
    monkeypatch.setattr(sys.modules[f"{ADDON}.readers.budget"], "memory_budget", lambda: 2.0 ** 30)   # 1 GiB
    objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="import memory budget"):
        bpy.ops.sph.add_demo_dataset(count=10_000_000)                 # about 2.5 GB while it is made
    assert len(bpy.data.objects) == objects
    assert bpy.ops.sph.add_demo_dataset(count=2000) == {"FINISHED"}
