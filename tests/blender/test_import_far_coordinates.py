"""Importing particles at UTM-like coordinates keeps their detail (float32 holds 0.25 m at
y = 4e6): the points are stored relative to a round origin (sph_source.origin), every frame of
a series about its first file's, and render as the same data at zero does."""
import sys

import bpy
import numpy as np

from conftest import ADDON, render_to_exr

SPACING = 0.01
UTM = np.array([5e5, 4e6, 10.0])


def importer():
    return sys.modules[ADDON + ".operators.import_particles"].import_particles


def lattice(offset, n=12):
    grid = np.stack(np.meshgrid(*[np.arange(n) * SPACING] * 3, indexing="ij"), -1).reshape(-1, 3)
    return grid + np.asarray(offset, np.float64)


def write_csv(path, positions):
    np.savetxt(path, positions, delimiter=",", header="x,y,z", comments="", fmt="%.6f")
    return str(path)


def points(obj):
    buf = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.vertices.foreach_get("co", buf)
    return buf.reshape(-1, 3)


def test_a_series_at_utm_coordinates_keeps_its_spacing_frame_after_frame(scene, tmp_path):
    # the second file's centre rounds to another origin (x 500001): it is written about the first's
    files = [lattice(UTM), lattice(UTM + (0.6, 0.0, 0.0))]
    paths = [write_csv(tmp_path / f"utm_{k}.csv", f) for k, f in enumerate(files)]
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
        importer()(bpy.context, [write_csv(tmp_path / f"{name}.csv", lattice(offset))], set_up_scene=True)
        sc = bpy.context.scene
        sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 32, 24, 100
        sc.sph.samples = 2
        images.append(render_to_exr(sc, str(tmp_path / f"{name}.exr")))
    assert images[0][..., 3].max() > 0.5                               # the cube is in view
    np.testing.assert_allclose(images[1], images[0], atol=1e-4)
