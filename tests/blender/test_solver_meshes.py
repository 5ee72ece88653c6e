"""Solver meshes in (issue 25, item 2): the boundaries and rigid bodies solvers write beside
their particles become Blender mesh objects, with the particles' up axis, bound to the frames;
STL, OBJ and PLY meshes come through Blender's own importers; bad mesh files cancel the import
with the file named and nothing made."""
import math
import os
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from conftest import ADDON

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
import fixtures_writers as fw  # noqa: E402
from public_data import public_set  # noqa: E402

OUT = str(public_set())
VTK = os.path.join(OUT, "vtk")
FLUID = os.path.join(VTK, "ParticleData_Fluid_2.vtk")


def import_function():
    return sys.modules[ADDON].operators.import_particles.import_particles


def local(obj):
    n = len(obj.data.vertices)
    buf = np.empty(n * 3, np.float32)
    obj.data.vertices.foreach_get("co", buf)
    return buf.reshape(n, 3)


def world(obj):
    p = local(obj).astype(np.float64)
    m = np.array(obj.matrix_world)
    return p @ m[:3, :3].T + m[:3, 3]


def triangles(obj):
    """Triangles of the object's mesh (every polygon a triangle is asserted)."""
    sizes = np.empty(len(obj.data.polygons), np.int32)
    obj.data.polygons.foreach_get("loop_total", sizes)
    assert (sizes == 3).all()
    return len(sizes)


def file_mesh(path):
    reader = sys.modules[ADDON + ".readers.meshes"]
    return reader.read_mesh(path)


def counts():
    return {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "materials", "cameras", "lights")}


def test_obstacle_folder_imports_fluid_container_and_obstacle(scene):
    made = import_function()(bpy.context, [OUT], set_up_scene=False)
    assert [o.name for o in made] == ["ParticleData_Fluid_2", "rb_data_0", "rb_data_1"]
    fluid, container, obstacle = made
    assert fluid.sph.is_particles and len(fluid.data.vertices) == 115128
    for obj, name in ((container, "rb_data_0_1.vtk"), (obstacle, "rb_data_1_1.vtk")):
        source = file_mesh(os.path.join(VTK, name))
        assert obj.type == "MESH" and not obj.sph.is_particles and obj.sph_source.kind == "MESH"
        assert triangles(obj) == len(source.triangles) == 12
        np.testing.assert_array_equal(local(obj), source.vertices)            # file coordinates kept
        np.testing.assert_allclose(np.array(obj.matrix_world), np.array(fluid.matrix_world), atol=1e-7)
        assert [f.path for f in obj.sph_source.files] == [os.path.join(VTK, name)]
    bpy.context.view_layer.update()
    # SPlisHSPlasH is Y up: the container's file y in [0, 4] is Blender's z, its file z is -y
    lo, hi = world(container).min(0), world(container).max(0)
    np.testing.assert_allclose(lo, (-1.75, -0.5, 0.0), atol=1e-6)
    np.testing.assert_allclose(hi, (0.75, 0.5, 4.0), atol=1e-6)
    # the water stands inside the container and on its floor, the obstacle in the container too
    w = world(fluid)
    assert (w >= lo - 1e-6).all() and (w <= hi + 1e-6).all()
    assert w[:, 2].min() < 0.02
    o = world(obstacle)
    assert (o >= lo - 1e-6).all() and (o <= hi + 1e-6).all()


def corner_normals(obj):
    """(corners, 3) normals Blender shades the mesh with, and each corner's face normal."""
    mesh = obj.data
    n = np.empty(3 * len(mesh.loops), np.float32)
    mesh.corner_normals.foreach_get("vector", n) if hasattr(mesh, "corner_normals") else \
        mesh.loops.foreach_get("normal", n)
    faces = np.repeat(np.array([p.normal[:] for p in mesh.polygons]), [p.loop_total for p in mesh.polygons], axis=0)
    return n.reshape(-1, 3), faces


def test_a_box_shades_flat_and_a_cylinder_smooth(scene, tmp_path):
    """Edges of more than 30 degrees are sharp (Blender's Shade Auto Smooth): the container's
    walls shade with their own normals (smooth, its eight shared corners gave them diagonal
    ones), a finely tessellated cylinder's side with its smooth ones."""
    normals, faces = corner_normals(import_function()(bpy.context, [os.path.join(VTK, "rb_data_0_1.vtk")]))
    np.testing.assert_allclose(normals, faces, atol=1e-5)
    k = 48
    angle = 2 * np.pi * np.arange(k) / k
    ring = np.stack([np.cos(angle), np.sin(angle), np.zeros(k)], -1)
    points = np.concatenate([ring, ring + [0.0, 0.0, 2.0]])
    quads = np.array([[i, (i + 1) % k, k + (i + 1) % k, k + i] for i in range(k)])
    path = str(tmp_path / "cylinder.vtu")
    fw.write_meshio_mesh(path, points, [("quad", quads)])
    cylinder = import_function()(bpy.context, [path])
    normals, faces = corner_normals(cylinder)
    radial = normals[:, :2] / np.linalg.norm(normals[:, :2], axis=1, keepdims=True)
    assert np.abs(normals[:, 2]).max() < 1e-5
    assert np.abs(np.sum(normals * faces, axis=1)).min() < 0.9999       # smooth: not the faces'
    assert np.allclose(np.linalg.norm(radial, axis=1), 1.0)


def outward_share(obj):
    """Share of the object's polygons whose normal points away from the mesh's centre."""
    centre = local(obj).mean(0)
    out = [np.dot(np.array(p.normal), np.array(p.center) - centre) > 0 for p in obj.data.polygons]
    return np.mean(out)


def test_the_scene_file_gives_the_bodies_their_colour_and_the_container_its_cutaway(scene):
    """obstacle_akinci.json: both bodies color (0.1, 0.4, 0.6); the container (body 0) is
    mapInvert: its triangles face the fluid (the file's face outward), its material culls back
    faces and it casts no shadow; the obstacle keeps the file's winding and casts shadows. A
    frame change that rereads the file keeps the container's winding flipped."""
    fluid, container, obstacle = import_function()(bpy.context, [OUT], set_up_scene=False)
    assert outward_share(obstacle) == 1.0
    assert outward_share(container) == 0.0
    for obj, inverted in ((container, True), (obstacle, False)):
        mat = obj.active_material
        node = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
        np.testing.assert_allclose(tuple(node.inputs["Base Color"].default_value), (0.1, 0.4, 0.6, 1.0), atol=1e-6)
        assert mat.use_backface_culling is inverted and obj.visible_shadow is not inverted
        assert obj.sph_source.flip_winding is inverted
    series = sys.modules[ADDON + ".scene_data.series"]
    assert series.update_mesh_object(container, 1, force=True) is None
    assert outward_share(container) == 0.0 and triangles(container) == 12
    assert container.active_material.use_backface_culling


def test_selecting_the_fluid_file_brings_its_boundaries_unless_switched_off(scene):
    before = len(bpy.data.objects)
    bpy.ops.sph.import_particles(filepath=FLUID, set_up_scene=False)
    new = [o for o in bpy.data.objects][before:]
    assert sorted(o.name for o in bpy.data.objects if o.sph_source.kind == "MESH") == ["rb_data_0", "rb_data_1"]
    assert len(bpy.data.objects) == before + 3
    bpy.ops.sph.import_particles(filepath=FLUID, set_up_scene=False, import_meshes=False)
    assert len(bpy.data.objects) == before + 4 and new
    # the file browser's Import with the folder open and no file selected
    bpy.ops.sph.import_particles(directory=VTK + os.sep, files=[{"name": ""}], set_up_scene=False)
    assert len(bpy.data.objects) == before + 7
    assert sum(o.sph.is_particles for o in bpy.data.objects) == 3


def test_rigid_body_file_alone_is_a_mesh_not_particles(scene):
    obj = import_function()(bpy.context, [os.path.join(VTK, "rb_data_0_1.vtk")])
    assert obj.type == "MESH" and not obj.sph.is_particles
    assert triangles(obj) == 12 and len(obj.data.vertices) == 8
    # its own title says SPlisHSPlasH: Y up, as that solver's particles
    assert tuple(obj.rotation_euler) == pytest.approx((math.pi / 2, 0, 0))


def moving_body_output(tmp_path, fluid_numbers=(2, 3, 4), body_numbers=(1, 2, 3, 4)):
    """<out>/partio fluid frames, <out>/vtk a static container (frame 1 only) and a cube
    translated by 0.1 in file x per frame number (rb_data_1_<n>.vtk)."""
    out = tmp_path / "out"
    (out / "partio").mkdir(parents=True)
    (out / "vtk").mkdir()
    pos = np.random.default_rng(0).uniform(0, 1, (30, 3)).astype(np.float32)
    for n in fluid_numbers:
        fw.write_bgeo(str(out / "partio" / f"ParticleData_Fluid_{n}.bgeo"), pos + 0.01 * n,
                      [("id", 1, np.arange(30, dtype=np.int32))])
    v, t = fw.cube_mesh(centre=(0.5, 1.0, 0.5), half=1.0)
    fw.write_splishsplash_rigid_body(out / "vtk" / "rb_data_0_1.vtk", v, t)
    for n in body_numbers:
        cv, ct = fw.cube_mesh(centre=(0.1 * n, 0.5, 0.5), half=0.1)
        fw.write_splishsplash_rigid_body(out / "vtk" / f"rb_data_1_{n}.vtk", cv, ct)
    return out, v


def test_without_a_scene_file_a_still_mesh_holding_the_particles_is_their_container(scene, tmp_path):
    """A run whose output has no copy of its scene file (the solver ran from the scene's own
    folder): the still mesh whose box holds the particles is drawn as their container, wound to
    face them, back faces culled, casting no shadow (before: a closed opaque box hiding every
    fluid pixel); the moving body keeps the file's winding and a plain look."""
    out, _ = moving_body_output(tmp_path)
    made = import_function()(bpy.context, [str(out)], set_up_scene=False)
    container = next(o for o in made if o.name == "rb_data_0")
    body = next(o for o in made if o.name == "rb_data_1")
    assert outward_share(container) == 0.0 and triangles(container) == 12
    assert container.active_material.use_backface_culling and not container.visible_shadow
    assert outward_share(body) == 1.0 and body.visible_shadow
    assert body.active_material is None or not body.active_material.use_backface_culling


def test_moving_body_follows_the_frames_and_a_static_one_holds(scene, tmp_path):
    out, container = moving_body_output(tmp_path)
    scene.frame_start = 1
    fluid, static, moving = import_function()(
        bpy.context, [str(out / "partio" / "ParticleData_Fluid_2.bgeo")], set_up_scene=True)
    assert (static.name, moving.name) == ("rb_data_0", "rb_data_1")
    assert not static.sph_source.is_sequence and moving.sph_source.is_sequence
    assert [f.number for f in moving.sph_source.files] == [1, 2, 3, 4]
    static_mesh = static.data
    for frame, number in ((1, 2), (2, 3), (3, 4), (7, 4)):
        scene.frame_set(frame)
        # the body's file numbered k shows with the particle file numbered k
        assert fluid.sph_source.loaded_number == number
        assert moving.sph_source.loaded_number == number
        np.testing.assert_allclose(local(moving).mean(0), (0.1 * number, 0.5, 0.5), atol=1e-6)
        assert triangles(moving) == 12
        assert static.data == static_mesh
        np.testing.assert_array_equal(local(static), container.astype(np.float32))
    # the scene frames over the fluid's frames; the container is in the camera's box
    assert (scene.frame_start, scene.frame_end) == (1, 3)
    scene.frame_set(0)                         # before the fluid's first: the body at the first fluid file
    assert moving.sph_source.loaded_number == 1


def test_a_moving_body_imported_alone_starts_at_the_first_frame(scene, tmp_path):
    out, _ = moving_body_output(tmp_path, fluid_numbers=())
    scene.frame_start = 5
    obj = import_function()(bpy.context, [str(out / "vtk" / "rb_data_1_3.vtk")])
    for frame, number in ((5, 1), (6, 2), (8, 4), (100, 4)):
        scene.frame_set(frame)
        np.testing.assert_allclose(local(obj).mean(0), (0.1 * number, 0.5, 0.5), atol=1e-6)


STL = """solid cube
{facets}endsolid cube
"""


def write_stl(path, vertices, tris):
    facets = ""
    for a, b, c in tris:
        facets += "facet normal 0 0 0\n outer loop\n" + "".join(
            f"  vertex {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in vertices[[a, b, c]]) + " endloop\nendfacet\n"
    Path(path).write_text(STL.format(facets=facets))


def test_stl_obj_ply_come_through_blenders_importers(scene, tmp_path):
    v, t = fw.cube_mesh(centre=(1.0, 2.0, 3.0), half=0.5)
    write_stl(tmp_path / "solid.stl", v, t)
    (tmp_path / "body.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v)
                                       + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in t))
    (tmp_path / "wall.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face 12\nproperty list uchar int vertex_indices\nend_header\n"
        + "".join(f"{x} {y} {z}\n" for x, y, z in v) + "".join(f"3 {a} {b} {c}\n" for a, b, c in t))
    for name, rotated in (("solid.stl", False), ("body.obj", True), ("wall.ply", False)):
        obj = import_function()(bpy.context, [str(tmp_path / name)])
        assert obj.type == "MESH" and not obj.sph.is_particles and obj.sph_source.kind == "MESH"
        assert len(obj.data.polygons) == 12, name
        bpy.context.view_layer.update()
        # file coordinates kept in the mesh (the importers' axis conversion is off); the up axis
        # is the object's rotation: Z for STL and PLY, Y for OBJ (its convention)
        lo, hi = local(obj).min(0), local(obj).max(0)
        np.testing.assert_allclose(lo, (0.5, 1.5, 2.5), atol=1e-5)
        np.testing.assert_allclose(hi, (1.5, 2.5, 3.5), atol=1e-5)
        expected = (0.5, -3.5, 1.5) if rotated else (0.5, 1.5, 2.5)
        np.testing.assert_allclose(world(obj).min(0), expected, atol=1e-5)
        assert obj.sph_source.files[0].mesh == obj.data


def test_stl_series_swaps_the_mesh_per_frame(scene, tmp_path):
    for n in (1, 2, 3):
        v, t = fw.cube_mesh(centre=(0.2 * n, 0.0, 0.0), half=0.1)
        write_stl(tmp_path / f"float_{n}.stl", v, t)
    scene.frame_start = 1
    obj = import_function()(bpy.context, [str(tmp_path / "float_1.stl")])
    assert obj.name == "float" and len(obj.sph_source.files) == 3
    assert len({f.mesh.name for f in obj.sph_source.files}) == 3
    assert len(bpy.data.objects) == 1                           # the importer's other objects are gone
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        assert obj.data == obj.sph_source.files[frame - 1].mesh
        np.testing.assert_allclose(local(obj).mean(0), (0.2 * frame, 0, 0), atol=1e-5)


def test_bad_mesh_cancels_the_whole_import(scene, tmp_path):
    out, _ = moving_body_output(tmp_path)
    v, t = fw.cube_mesh()
    fw.write_splishsplash_rigid_body(out / "vtk" / "rb_data_2_1.vtk", v, t + 20)     # corners past the points
    before = counts()
    with pytest.raises(RuntimeError, match="rb_data_2_1.vtk.*outside"):
        bpy.ops.sph.import_particles(filepath=str(out / "partio" / "ParticleData_Fluid_2.bgeo"))
    assert counts() == before
    (tmp_path / "broken.stl").write_bytes(b"solid x\nfacet normal 0 0 0\n outer loop\n  vertex 1 2")
    with pytest.raises(RuntimeError, match="broken.stl"):
        bpy.ops.sph.import_particles(filepath=str(tmp_path / "broken.stl"))
    assert counts() == before


def test_a_saved_blend_reopens_with_its_bodies_following_the_frames(scene, tmp_path):
    out, _ = moving_body_output(tmp_path)
    scene.frame_start = 1
    import_function()(bpy.context, [str(out)], set_up_scene=False)    # <out>: partio fluid, vtk bodies
    for n in (1, 2):
        v, t = fw.cube_mesh(centre=(0.0, 0.3 * n, 0.0), half=0.2)
        write_stl(tmp_path / f"float_{n}.stl", v, t)
    import_function()(bpy.context, [str(tmp_path / "float_1.stl")])
    blend = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.open_mainfile(filepath=blend)
    scene = bpy.context.scene
    moving, floating = bpy.data.objects["rb_data_1"], bpy.data.objects["float"]
    for frame, number in ((1, 2), (3, 4)):
        scene.frame_set(frame)
        np.testing.assert_allclose(local(moving).mean(0), (0.1 * number, 0.5, 0.5), atol=1e-6)
    scene.frame_set(2)
    np.testing.assert_allclose(local(floating).mean(0), (0.0, 0.6, 0.0), atol=1e-5)
    assert len(bpy.data.objects["rb_data_0"].data.polygons) == 12


def test_a_degenerate_triangle_is_dropped_not_kept_invalid(scene, tmp_path):
    v, t = fw.cube_mesh()
    t = np.vstack([t, [[0, 0, 1]]])                   # a corner twice: no triangle
    fw.write_splishsplash_rigid_body(tmp_path / "rb_data_0_1.vtk", v, t)
    obj = import_function()(bpy.context, [str(tmp_path / "rb_data_0_1.vtk")])
    assert triangles(obj) == 12
    assert not obj.data.validate(verbose=False)        # nothing left to correct


def test_a_body_file_gone_at_render_time_empties_that_frame_only(scene, tmp_path, capsys):
    out, _ = moving_body_output(tmp_path, fluid_numbers=())
    scene.frame_start = 1
    obj = import_function()(bpy.context, [str(out / "vtk" / "rb_data_1_1.vtk")])
    os.remove(out / "vtk" / "rb_data_1_3.vtk")
    scene.frame_set(3)                                     # never raises in a frame change
    assert len(obj.data.vertices) == 0 and obj.sph_source.loaded_path == ""
    assert "rb_data_1_3.vtk: no such file" in capsys.readouterr().out
    scene.frame_set(4)
    np.testing.assert_allclose(local(obj).mean(0), (0.4, 0.5, 0.5), atol=1e-6)


@pytest.mark.parametrize("fluid_numbers, body_numbers", [
    ((1, 11, 21, 26), (1, 6, 11, 16, 21, 26)),     # a step of 10 and a final dump (the gcd, 5, left
    ((1, 10, 20, 35), (1, 10, 20, 35)),             # every other frame empty); numbered irregularly
], ids=["final dump", "irregular"])
def test_a_body_beside_the_fluid_shows_the_file_of_the_fluids_frame(scene, tmp_path, fluid_numbers, body_numbers):
    """Fluid files 1, 11, 21 and a final dump 26 are four frames on a step of 10; files 1, 10, 20,
    35 are bound by rank (one per frame): at each fluid frame the moving body shows its last
    file at or before the fluid file's number (body file k with fluid file k; it stayed on its
    first file through the irregular fluid's four frames)."""
    out, _ = moving_body_output(tmp_path, fluid_numbers=fluid_numbers, body_numbers=body_numbers)
    scene.frame_start = 1
    made = import_function()(bpy.context, [str(out / "partio" / "ParticleData_Fluid_1.bgeo")], set_up_scene=False)
    fluid = made[0]
    body = next(o for o in made if o.name == "rb_data_1")
    for frame, n in enumerate(fluid_numbers, start=1):
        scene.frame_set(frame)
        assert os.path.basename(fluid.sph_source.loaded_path) == f"ParticleData_Fluid_{n}.bgeo"
        assert os.path.basename(body.sph_source.loaded_path) == f"rb_data_1_{n}.vtk"


def test_a_moving_bodys_file_cut_short_fails_its_frame_not_the_others(scene, tmp_path):
    """A body's file the binding lists but cannot read (cut short) fails the F12 of its frame,
    naming the file, as a particle file does (tests/blender/test_unread_files.py): the body
    vanished from that frame's image without a word to the render."""
    out, _ = moving_body_output(tmp_path)
    fluid, static, moving = import_function()(
        bpy.context, [str(out / "partio" / "ParticleData_Fluid_2.bgeo")], set_up_scene=True)
    body_file = out / "vtk" / "rb_data_1_3.vtk"
    body_file.write_bytes(body_file.read_bytes()[:40])
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(tmp_path / "f2.png")
    scene.frame_set(2)                                  # fluid file 3, body file 3
    with pytest.raises(RuntimeError, match="rb_data_1_3.vtk"):
        bpy.ops.render.render(write_still=True)
    assert not (tmp_path / "f2.png").exists()
    scene.frame_set(1)
    scene.render.filepath = str(tmp_path / "f1.png")
    bpy.ops.render.render(write_still=True)
    assert (tmp_path / "f1.png").exists()
