"""A world lit by an equirectangular Environment Texture (render_engine/world.py): the backdrop
matches Cycles' in the same bpy (a float image, an 8-bit sRGB one, a Mapping's rotation, 8-bit
images of other colour spaces and other working spaces), the image's mean over the sphere
lights the volumes, and what is not read is reported."""
import math

import bpy
import numpy as np
import pytest

from conftest import ADDON, OWN_WORKING_SPACE, add_camera, particle_block, render_to_exr
from kernels.image_error import rms_error

H, W = 32, 64


def sky_pixels() -> np.ndarray:
    """A smooth equirectangular image, rows bottom first: a warm sun-ward side, a blue zenith."""
    v = (np.arange(H) + 0.5) / H
    u = (np.arange(W) + 0.5) / W
    uu, vv = np.meshgrid(u, v)
    r = 0.3 + 0.25 * np.cos(2 * np.pi * uu) + 0.2 * vv
    g = 0.25 + 0.15 * np.sin(4 * np.pi * uu) * vv + 0.3 * vv
    b = 0.2 + 0.6 * vv ** 2
    return np.stack([r, g, b, np.ones_like(r)], -1).astype(np.float32)


def sky_image(tmp_path, byte: bool):
    img = bpy.data.images.new("sky", W, H, alpha=True, float_buffer=not byte)
    px = sky_pixels()
    if byte:   # the stored values of an sRGB file: the linear image encoded
        lin = px[..., :3]
        px[..., :3] = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    img.pixels.foreach_set(px.ravel())
    if byte:
        path = str(tmp_path / "sky.png")
        img.filepath_raw, img.file_format = path, "PNG"
        img.save()
        bpy.data.images.remove(img)
        img = bpy.data.images.load(path)
        assert not img.is_float and img.colorspace_settings.name == "sRGB"
    return img


def node_world(scene, name):
    """A new world shaded by its nodes (Blender 4.x: Use Nodes), the scene's: (world, its tree)."""
    world = bpy.data.worlds.new(name)
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    scene.world = world
    return world, world.node_tree


def environment_world(scene, image, strength=0.8, rotation=None):
    world, nt = node_world(scene, "sky")
    bg = next(n for n in nt.nodes if n.type == "BACKGROUND")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = image
    reroute = nt.nodes.new("NodeReroute")                  # followed, as Cycles does
    nt.links.new(env.outputs["Color"], reroute.inputs[0])
    nt.links.new(reroute.outputs[0], bg.inputs["Color"])
    bg.inputs["Strength"].default_value = strength
    if rotation is not None:
        mapping = nt.nodes.new("ShaderNodeMapping")
        coords = nt.nodes.new("ShaderNodeTexCoord")
        mapping.inputs["Rotation"].default_value = rotation
        nt.links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
        nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    return world, bg, env


def backdrops(scene, tmp_path):
    """(ours, Cycles') rgb of the scene's backdrop: a wide camera looking across the horizon."""
    cam = add_camera(scene, location=(0.0, 0.0, 0.0))
    cam.rotation_euler = (math.radians(75), 0.0, math.radians(-60))
    cam.data.lens = 14.0
    scene.render.film_transparent = False
    ours = render_to_exr(scene, str(tmp_path / "ours.exr"))[..., :3].astype(np.float64)
    scene.render.engine = "CYCLES"
    scene.cycles.samples, scene.cycles.use_denoising, scene.cycles.device = 16, False, "CPU"
    scene.cycles.use_adaptive_sampling = False
    cycles = render_to_exr(scene, str(tmp_path / "cycles.exr"))[..., :3].astype(np.float64)
    scene.render.engine = "SPH_STOCHASTIC"
    return ours, cycles


@pytest.mark.parametrize("byte, rotation", [(False, None), (True, None), (False, (0.0, 0.3, 1.1))])
def test_the_backdrop_is_cycles_environment(scene, tmp_path, byte, rotation):
    """With nothing in front of it, every pixel is the environment along its ray, as Cycles
    maps it (Cycles' pixel filter blurs it by about a pixel, the rest is its noise)."""
    scattering_block(scene, offset=(0.0, 0.0, 40.0))          # high above, out of view
    environment_world(scene, sky_image(tmp_path, byte), rotation=rotation)
    ours, cycles = backdrops(scene, tmp_path)
    assert np.ptp(cycles[..., 0]) > 0.1                           # the view sees the image vary
    assert rms_error(ours, cycles) < 0.003 * cycles.mean()       # measured 0.05 %
    flat = np.broadcast_to(cycles.mean(axis=(0, 1)), cycles.shape)
    assert rms_error(ours, cycles) < 0.02 * rms_error(flat, cycles)     # measured 0.2 %


def sphere_mean(px) -> np.ndarray:
    """The mean of an equirectangular image (h, w, 3) over the sphere: rows by their solid angles."""
    band = np.abs(np.diff(np.cos(np.pi * (1 - np.arange(H + 1) / H))))
    return (band @ np.asarray(px, np.float64).mean(axis=1)) / band.sum()


def scattering_block(scene, offset=(0.0, 0.0, 0.0)):
    """A volume that only scatters (albedo 1) in the unit cube + offset, Single Scattering on,
    no lamp, the camera looking at it."""
    _, m = particle_block(scene, offset)
    m.scattering, m.surface_opacity = 2.0, 0.0
    scene.sph.use_single_scattering, scene.sph.preset, scene.sph.samples = True, "REFERENCE", 1
    add_camera(scene)


def test_the_images_mean_over_the_sphere_lights_the_volumes(scene, tmp_path, capfd):
    """Unshadowed, the scattering-only volume shows the uniform world of the image's mean over
    the sphere x strength times its opacity; a Sky Texture instead is reported, and the
    socket's own colour used."""
    scattering_block(scene)
    environment_world(scene, sky_image(tmp_path, False), strength=0.8)
    mean = 0.8 * sphere_mean(sky_pixels()[..., :3])
    scene.render.film_transparent = True
    rgba = render_to_exr(scene, str(tmp_path / "lit.exr")).astype(np.float64)
    assert rgba[..., 3].max() > 0.3
    np.testing.assert_allclose(rgba[..., :3], mean * rgba[..., 3:], rtol=2e-3, atol=1e-6)
    world = scene.world
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    sky = world.node_tree.nodes.new("ShaderNodeTexSky")
    world.node_tree.links.new(sky.outputs["Color"], bg.inputs["Color"])
    bg.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    capfd.readouterr()
    rgba = render_to_exr(scene, str(tmp_path / "sky.exr")).astype(np.float64)
    out = capfd.readouterr().out
    assert "Sky Texture" in out and "does not read" in out
    np.testing.assert_allclose(rgba[..., :3], 0.8 * np.array([0.1, 0.2, 0.3]) * rgba[..., 3:], rtol=2e-3, atol=1e-6)


def test_the_background_the_world_output_shows_is_read(scene, tmp_path):
    """Of two Background nodes, the one feeding the active World Output is the world."""
    scattering_block(scene)
    _, nt = node_world(scene, "two")
    first = next(n for n in nt.nodes if n.type == "BACKGROUND")
    first.inputs["Color"].default_value, first.inputs["Strength"].default_value = (1.0, 0.0, 0.0, 1.0), 1.0
    shown = nt.nodes.new("ShaderNodeBackground")
    shown.inputs["Color"].default_value, shown.inputs["Strength"].default_value = (0.1, 0.2, 0.4, 1.0), 2.0
    output = next(n for n in nt.nodes if n.type == "OUTPUT_WORLD")
    nt.links.new(shown.outputs["Background"], output.inputs["Surface"])
    light = world_module().world_lighting(scene)
    assert np.allclose(light.background, (0.2, 0.4, 0.8)) and light.environment is None and not light.warnings


def world_module(name="world"):
    return __import__(f"{ADDON}.render_engine.{name}", fromlist=["*"])


def byte_sky(tmp_path, space):
    """The 8-bit sky image, its colour space set to ``space``: (image, its stored values (h, w, 3))."""
    image = sky_image(tmp_path, byte=True)
    image.colorspace_settings.name = space
    stored = np.empty(W * H * 4, np.float32)
    image.pixels.foreach_get(stored)
    return image, stored.reshape(H, W, 4)[..., :3]


def rgb_to_xyz(primaries) -> np.ndarray:
    """The RGB -> CIE XYZ matrix of primaries ((x, y) of R, G, B) with the D65 white point."""
    xyz = np.array([[x / y, 1.0, (1 - x - y) / y] for x, y in primaries]).T
    white = np.array([0.3127 / 0.3290, 1.0, (1 - 0.3127 - 0.3290) / 0.3290])
    return xyz * np.linalg.solve(xyz, white)


REC2020_TO_REC709 = np.linalg.solve(rgb_to_xyz([(0.64, 0.33), (0.30, 0.60), (0.15, 0.06)]),
                                    rgb_to_xyz([(0.708, 0.292), (0.170, 0.797), (0.131, 0.046)]))


@pytest.mark.parametrize("working, space", [case for case in (
    ("Linear Rec.709", "Linear Rec.2020"), ("ACEScg", "sRGB"), ("Linear Rec.2020", "sRGB"), ("ACEScg", "Display P3"))
    if OWN_WORKING_SPACE or case[0] == "Linear Rec.709"])
def test_an_8bit_image_is_converted_from_its_colour_space_to_the_working_space(scene, tmp_path, working, space):
    """An 8-bit image's stored values are taken as Cycles takes them: from the image's colour space
    into the blend file's working space (Blender 5.x can set ACEScg or Linear Rec.2020). They were
    decoded to linear Rec.709 whatever both were: red off by 54 of 255 in an ACEScg file."""
    if working != "Linear Rec.709":
        bpy.ops.wm.set_working_color_space(working_space=working, convert_colors=True)
    assert __import__(f"{ADDON}.scene_data.colour", fromlist=["*"]).working_space() == working
    scattering_block(scene, offset=(0.0, 0.0, 40.0))          # high above, out of view
    environment_world(scene, byte_sky(tmp_path, space)[0])
    ours, cycles = backdrops(scene, tmp_path)
    assert rms_error(ours, cycles) < 0.003 * cycles.mean()       # measured 0.05 %


def test_the_converted_image_lights_the_volumes(scene, tmp_path):
    """The light on volumes is the mean of the converted image: an 8-bit image in Linear Rec.2020,
    in the Linear Rec.709 working space, lights them with its stored values' mean through the
    Rec.2020 -> Rec.709 matrix (it lit them with the stored values sRGB-decoded)."""
    scattering_block(scene)
    image, stored = byte_sky(tmp_path, "Linear Rec.2020")
    environment_world(scene, image, strength=0.8)
    mean = 0.8 * REC2020_TO_REC709 @ sphere_mean(stored)
    scene.render.film_transparent = True
    rgba = render_to_exr(scene, str(tmp_path / "lit.exr")).astype(np.float64)
    assert rgba[..., 3].max() > 0.3
    np.testing.assert_allclose(rgba[..., :3], mean * rgba[..., 3:], rtol=2e-3, atol=1e-6)
    assert not world_module().world_lighting(scene).warnings


def test_a_colour_space_it_cannot_convert_is_said(scene, tmp_path, monkeypatch):
    """Without OpenColorIO an 8-bit image whose colour space needs its primaries converted is said,
    naming the image and its colour space: a display-encoded one (Display P3) is decoded with the
    sRGB curve, its primaries kept (used as stored, it came out twice as bright), a linear one
    used as stored; an sRGB one is still decoded, unsaid."""
    colour = __import__(f"{ADDON}.scene_data.colour", fromlist=["*"])
    monkeypatch.setattr(colour, "colour_config", lambda: None)
    scattering_block(scene)
    image, stored = byte_sky(tmp_path, "Display P3")
    environment_world(scene, image)
    light = world_module().world_lighting(scene)
    assert any(f"'{image.name}'" in w and "'Display P3'" in w and "sRGB curve" in w for w in light.warnings)
    np.testing.assert_allclose(light.environment.pixels, colour.srgb_to_linear(stored), atol=1e-6)
    image.colorspace_settings.name = "Linear Rec.2020"
    light = world_module().world_lighting(scene)
    assert any("'Linear Rec.2020'" in w and "used as they are" in w for w in light.warnings), light.warnings
    np.testing.assert_allclose(light.environment.pixels, stored, atol=1e-6)
    image.colorspace_settings.name = "sRGB"
    light = world_module().world_lighting(scene)
    assert not light.warnings
    np.testing.assert_allclose(light.environment.mean_radiance(), 0.8 * sphere_mean(sky_pixels()[..., :3]), rtol=1e-2)
