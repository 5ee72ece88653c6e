"""Importing particles at UTM-like coordinates keeps their detail (float32 holds 0.25 m at
y = 4e6): the points are stored relative to a round origin (sph_source.origin), every frame of
a series about its first file's, and render as the same data at zero does."""
import sys

import bpy
import numpy as np

import fixtures_writers as fw
from conftest import ADDON, render_to_exr

SPACING = 0.01
UTM = np.array([5e5, 4e6, 10.0])


def importer():
    return sys.modules[ADDON + ".operators.import_particles"].import_particles


def lattice(offset, n=12):
    return fw.lattice(offset, n, SPACING)


def points(obj):
    buf = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", buf)
    return buf.reshape(-1, 3)


def test_a_series_at_utm_coordinates_keeps_its_spacing_frame_after_frame(scene, tmp_path):
    # the second file's centre rounds to another origin (x 500001): it is written about the first's
    files = [lattice(UTM), lattice(UTM + (0.6, 0.0, 0.0))]
    paths = [fw.write_csv_positions(tmp_path / f"utm_{k}.csv", f) for k, f in enumerate(files)]
    scene.frame_start = 1
    scene.frame_set(1)
    obj = importer()(bpy.context, paths[:1])
    origin = np.array(obj.sph_source.origin, np.float64)
    assert tuple(origin) == (5e5, 4e6, 10.0)
    for frame, expect in ((1, files[0]), (2, files[1]), (1, files[0])):
        scene.frame_set(frame)
        pos = points(obj)
        assert len(np.unique(pos, axis=0)) == len(expect)              # were 1/30 of them
        np.testing.assert_allclose(pos + origin, expect, atol=1e-5)
    assert abs(obj.sph.support_radius - 2.6 * SPACING) < 1e-3


def test_far_data_renders_as_the_same_data_at_zero(scene, tmp_path):
    images = []
    for name, offset in (("zero", (0.0, 0.0, 0.0)), ("utm", UTM)):
        bpy.ops.wm.read_homefile(use_empty=True)
        importer()(bpy.context, [fw.write_csv_positions(tmp_path / f"{name}.csv", lattice(offset))], set_up_scene=True)
        sc = bpy.context.scene
        sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 32, 24, 100
        sc.sph.samples = 2
        images.append(render_to_exr(sc, str(tmp_path / f"{name}.exr")))
    assert images[0][..., 3].max() > 0.5                               # the cube is in view
    np.testing.assert_allclose(images[1], images[0], atol=1e-4)


# ---------------------------------------------------------------------------------------
# solver meshes beside such particles: relative to the same origin, so that they line up

def world_points(obj):
    m = np.array(obj.matrix_world)
    return points(obj).astype(np.float64) @ m[:3, :3].T + m[:3, 3]


def write_ascii_stl(path, vertices, triangles):
    lines = ["solid box"]
    for t in triangles:
        lines += ["facet normal 0 0 0", "outer loop"] + [f"vertex {x:.9f} {y:.9f} {z:.9f}" for x, y, z in vertices[t]]
        lines += ["endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid box"]) + "\n")


def splishsplash_folder_at_utm(tmp_path):
    """<out>/vtk as a USE_DOUBLE SPlisHSPlasH build writes it at UTM coordinates (Y up: file z
    is north): two double particle files, the float32 container rb_data_0_1, a moving body of
    double vertices (rb_data_1_1, _2), and an STL obstacle (Blender's importer reads it)."""
    utm = np.array([5e5, 10.0, 4e6])
    (tmp_path / "vtk").mkdir()
    for k in (1, 2):
        fw.write_vtk_polydata(str(tmp_path / "vtk" / f"ParticleData_Fluid_{k}.vtk"), lattice(utm, 10),
                              [("id", np.arange(1000, dtype=np.int32))], title="SPlisHSPlasH particle data")
    fw.write_splishsplash_rigid_body(tmp_path / "vtk" / "rb_data_0_1.vtk", *fw.cube_mesh(centre=utm + 0.05, half=0.3))
    moving = {}
    for k in (1, 2):
        v, t = fw.cube_mesh(centre=utm + (0.02 * k, 0.013, 0.05), half=0.01)
        fw.write_meshio_mesh(tmp_path / "vtk" / f"rb_data_1_{k}.vtk", v, [("triangle", t)], file_format="vtk")
        moving[k] = v
    v, t = fw.cube_mesh(centre=utm + 0.05, half=0.02)
    write_ascii_stl(tmp_path / "vtk" / "obstacle.stl", v, t)
    return utm, moving, v


def test_meshes_beside_utm_particles_line_up_with_them_and_the_camera_frames_them(scene, tmp_path):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    utm, moving, obstacle = splishsplash_folder_at_utm(tmp_path)
    scene.frame_start = 1
    scene.frame_set(1)
    made = {o.name: o for o in importer()(bpy.context, [str(tmp_path)], set_up_scene=True)}
    fluid, container, body, stl = made["ParticleData_Fluid"], made["rb_data_0"], made["rb_data_1"], made["obstacle"]
    bpy.context.view_layer.update()
    water, box = world_points(fluid), world_points(container)
    assert ((water >= box.min(0)) & (water <= box.max(0))).all()         # none was inside it
    for obj in (fluid, container, body, stl):
        assert tuple(obj.sph_source.origin) == tuple(utm), obj.name
    # Y up: the file's (x, y, z) is Blender's (x, -z, y), about the origin (every mesh the same)
    for frame in (1, 2):
        scene.frame_set(frame)
        np.testing.assert_allclose(points(body).astype(np.float64) + utm, moving[frame], atol=1e-5)
    # Blender's STL importer reads float32 (0.25 m apart at 4e6): near the particles, not 4e6 off
    np.testing.assert_allclose(points(stl).mean(axis=0) + utm, obstacle.mean(axis=0), atol=0.3)
    for corner in (water.min(0), water.max(0)):
        view = world_to_camera_view(scene, scene.camera, Vector(corner))
        assert 0 <= view.x <= 1 and 0 <= view.y <= 1 and view.z > 0       # the camera was 6e6 away
    assert np.linalg.norm(np.array(scene.camera.location)) < 10


def test_a_far_mesh_alone_is_recentred_and_one_near_zero_is_not(scene, tmp_path):
    v, t = fw.cube_mesh(centre=UTM + 0.013, half=0.3)
    fw.write_meshio_mesh(tmp_path / "far.vtk", v, [("triangle", t)], file_format="vtk")
    far = importer()(bpy.context, [str(tmp_path / "far.vtk")])
    assert tuple(far.sph_source.origin) == tuple(UTM)
    np.testing.assert_allclose(points(far).astype(np.float64) + UTM, v, atol=1e-6)
    near_v = v - UTM
    fw.write_meshio_mesh(tmp_path / "near.vtk", near_v, [("triangle", t)], file_format="vtk")
    near = importer()(bpy.context, [str(tmp_path / "near.vtk")])
    assert tuple(near.sph_source.origin) == (0.0, 0.0, 0.0)
    np.testing.assert_allclose(points(near), near_v, atol=1e-6)


def test_particle_files_imported_together_share_one_origin(scene, tmp_path):
    # each file alone would be recentred about its own round centre (x 500000 and 500030)
    files = {"fluid": lattice(UTM), "tank": lattice(UTM + (30.0, 0.0, 0.0))}
    made = importer()(bpy.context, [fw.write_csv_positions(tmp_path / f"{name}.csv", f) for name, f in files.items()])
    for obj in made:
        assert tuple(obj.sph_source.origin) == tuple(UTM), obj.name
        np.testing.assert_allclose(points(obj).astype(np.float64) + UTM, files[obj.name], atol=1e-5)


def test_a_later_import_of_far_data_takes_the_scenes_origin(scene, tmp_path):
    """Two imports one after the other (a fluid, then its tank, 30 m along x): the second takes
    the origin the first stored, so that they line up (alone it was recentred about its own
    round centre, x 500030, and sat 30 m off); a mesh imported later does too, and data near
    zero imported later keeps its own coordinates."""
    fluid = importer()(bpy.context, [fw.write_csv_positions(tmp_path / "fluid.csv", lattice(UTM))])
    tank_file = lattice(UTM + (30.0, 0.0, 0.0))
    tank = importer()(bpy.context, [fw.write_csv_positions(tmp_path / "tank.csv", tank_file)])
    assert tuple(fluid.sph_source.origin) == tuple(tank.sph_source.origin) == tuple(UTM)
    np.testing.assert_allclose(points(tank).astype(np.float64) + UTM, tank_file, atol=1e-5)
    v, t = fw.cube_mesh(centre=UTM + (30.0, 0.0, 0.0), half=0.3)
    fw.write_meshio_mesh(tmp_path / "body.vtk", v, [("triangle", t)], file_format="vtk")
    body = importer()(bpy.context, [str(tmp_path / "body.vtk")])
    assert tuple(body.sph_source.origin) == tuple(UTM)
    np.testing.assert_allclose(points(body).astype(np.float64) + UTM, v, atol=1e-5)
    near = importer()(bpy.context, [fw.write_csv_positions(tmp_path / "near.csv", lattice((1.0, 2.0, 3.0)))])
    assert tuple(near.sph_source.origin) == (0.0, 0.0, 0.0)
