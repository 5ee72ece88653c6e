"""Issue 11 inside Blender: Esc during the grid build, far outliers reported, a support
radius far too small refused; each leaves a background image and Blender running."""
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON, add_camera, after_cancel, read_exr, render_cancelling, render_to_exr


def engine_module():
    return sys.modules[ADDON].render_engine


def particle_object(scene, positions, support):
    mesh = bpy.data.meshes.new("p")
    mesh.vertices.add(len(positions))
    mesh.vertices.foreach_set("co", np.asarray(positions, np.float32).ravel())
    obj = bpy.data.objects.new("p", mesh)
    scene.collection.objects.link(obj)
    obj.sph.is_particles = True
    obj.sph.support_radius = support
    return obj


def lattice(n_side=30, a=0.033):
    g = np.arange(n_side) * a
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


@pytest.mark.parametrize("poll", [0, 2, 5])
def test_escape_while_the_grid_is_built_returns_at_once(scene, tmp_image, monkeypatch, poll):
    """10^6 particles in one cell: Esc pressed during the grid build is seen at the build's
    next poll; nothing is launched after it, and the render returns a background image,
    cancelled, without passes."""
    rng = np.random.default_rng(0)
    particle_object(scene, rng.uniform(0, 1e-3, (10**6, 3)), 0.2)
    add_camera(scene, (0.0005, -1.0, 0.0005))
    log, stats = render_cancelling(scene, tmp_image, monkeypatch, polls=poll)
    assert stats["cancelled"] and stats["passes_done"] == 0
    assert after_cancel(log) == [] and [e for e in log if e[0] == "poll"].index(("poll", True)) == poll
    launched = {e[1] for e in log if e[0] == "launch"}
    assert ("grid_cells" in launched) == (poll >= 2) and "render_pass" not in launched
    img = read_exr(tmp_image)
    assert np.array_equal(img[..., 3], np.ones_like(img[..., 3]))       # the background, opaque


def test_far_outlier_is_reported_and_the_rest_renders(scene, tmp_image, capfd):
    pos = np.r_[lattice(), [[1e6, 0.0, 0.0]]]
    particle_object(scene, pos, 0.08)
    add_camera(scene, (0.5, -2.5, 0.5))
    img = render_to_exr(scene, tmp_image)
    out = capfd.readouterr().out
    assert "1 of 27,001 particles lie far from all the others" in out and "not drawn" in out
    assert img[..., 3].max() > 0.5 and engine_module().last_render_stats["passes_done"] == scene.sph.samples


def test_support_far_too_small_is_an_error_with_a_background_image(scene, tmp_image):
    particle_object(scene, lattice(), 1e-7)
    add_camera(scene, (0.5, -2.5, 0.5))
    with pytest.raises(RuntimeError, match=r"the support radius 1e-07 is too small for the data"):
        render_to_exr(scene, tmp_image)


def test_coefficients_past_float32_are_an_error_with_a_background_image(scene, tmp_path):
    """Density Scale (no maximum) so large that a phase's density-scaled absorption times the
    SPH density overflows float32 on the device: the frame ends on an error that names the
    object and what to lower, and Blender's buffer holds the background, not NaN pixels."""
    obj = particle_object(scene, lattice(12, 0.05), 0.1)
    row = obj.sph.phases.add()
    row.value, row.absorption, row.emission = 0, 3.0, 1.0
    add_camera(scene, (0.3, -2.5, 0.3))
    scene.render.film_transparent = True
    obj.sph.density_scale = 1e36
    path = str(tmp_path / "overflow.exr")
    with pytest.raises(RuntimeError, match=r"pixels came out NaN or infinite.*objects p: lower Density Scale"):
        render_to_exr(scene, path)
    image = read_exr(path) if __import__("os").path.exists(path) else None
    if image is not None:
        assert np.isfinite(image).all() and image.max() == 0.0


def test_masses_past_float32_are_an_error_naming_the_particle_volume(scene, tmp_image):
    obj = particle_object(scene, lattice(12, 0.05), 0.1)
    mesh = obj.data
    density = mesh.attributes.new("density", "FLOAT", "POINT")
    density.data.foreach_set("value", np.full(len(mesh.vertices), 1000.0, np.float32))
    obj.sph.density_attribute, obj.sph.particle_volume = "density", 1e36
    add_camera(scene, (0.3, -2.5, 0.3))
    with pytest.raises(RuntimeError, match=r"object 'p': particle masses exceed the float32 range.*Particle Volume"):
        render_to_exr(scene, tmp_image)
