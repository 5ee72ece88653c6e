"""Lamps as Cycles reads them (issue 13, item 9): Exposure, Temperature and the Volume factor
change the render as they do in Cycles; what the renderer cannot do yet is reported."""
import math

import bpy
import numpy as np
import pytest

from conftest import add_camera, particle_block, render_to_exr


def lit_block(scene, look):
    """A block of particles in front of the camera, a sun, a black world: the image is linear
    in the lamp's light. look: SURFACE (opaque, no volume) or VOLUME (scattering only)."""
    _, m = particle_block(scene)
    if look == "SURFACE":
        m.surface_opacity, m.surface_color = 1.0, (0.8, 0.8, 0.8)
    else:
        m.scattering, m.surface_opacity = 2.0, 0.0
        scene.sph.use_single_scattering = True
    add_camera(scene)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = (0.5, 0.2, 0.3)
    sun.data.energy = 2.0
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("black")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
        bg.inputs["Color"].default_value = (0, 0, 0, 1)
    scene.world = world
    scene.sph.preset, scene.sph.samples = "REFERENCE", 1
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    return sun.data


def rgb(scene, tmp_path, name):
    return render_to_exr(scene, str(tmp_path / f"{name}.exr"))[..., :3].astype(np.float64)


@pytest.mark.parametrize("look", ["SURFACE", "VOLUME"])
def test_exposure_doubles_and_temperature_tints_the_light(scene, tmp_path, look):
    lamp = lit_block(scene, look)
    plain = rgb(scene, tmp_path, "plain")
    assert plain.max() > 0.01
    lamp.exposure = 1.0
    np.testing.assert_allclose(rgb(scene, tmp_path, "exposed"), 2 * plain, rtol=1e-4, atol=1e-6)
    lamp.exposure = 0.0
    lamp.use_temperature, lamp.temperature = True, 3000.0
    tint = np.array(lamp.temperature_color)
    assert tint[0] > 1.5 * tint[2]                                  # warm
    np.testing.assert_allclose(rgb(scene, tmp_path, "warm"), plain * tint, rtol=1e-4, atol=1e-6)


def test_volume_factor_scales_in_scattering_only(scene, tmp_path):
    lamp = lit_block(scene, "VOLUME")
    volume = rgb(scene, tmp_path, "volume")
    lamp.volume_factor = 0.5
    np.testing.assert_allclose(rgb(scene, tmp_path, "half"), 0.5 * volume, rtol=1e-4, atol=1e-6)
    obj = bpy.data.objects["block"]                 # a surface ignores the volume factor
    m = obj.sph.phases[0]
    m.scattering, m.surface_opacity = 0.0, 1.0
    scene.sph.use_single_scattering = False
    surface_half = rgb(scene, tmp_path, "surface_half")
    lamp.volume_factor = 1.0
    np.testing.assert_allclose(surface_half, rgb(scene, tmp_path, "surface"), rtol=1e-6, atol=1e-7)
    assert surface_half.max() > 0.01


def test_the_world_lights_the_volumes_with_single_scattering(scene, tmp_path):
    """The world's Background colour x Strength lights a scattering volume as a uniform
    radiance from every direction: unshadowed, a scattering-only medium (albedo 1) shows the
    world's radiance x its opacity (Film › Transparent), so with the film opaque it vanishes
    into the background it would otherwise darken; with Shadows, its inside sees less of it."""
    lamp = lit_block(scene, "VOLUME")
    lamp.energy = 0.0
    colour, strength = np.array([0.2, 0.4, 0.8]), 1.5
    world = scene.world
    world.color = colour                                  # what Blender 4.x reads without nodes
    radiance = colour
    if world.node_tree is not None and (bpy.app.version >= (5, 0, 0) or world.use_nodes):
        bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
        bg.inputs["Color"].default_value = (*colour, 1)
        bg.inputs["Strength"].default_value = strength
        radiance = colour * strength
    scene.render.film_transparent = True
    rgba = render_to_exr(scene, str(tmp_path / "world.exr")).astype(np.float64)
    assert rgba[..., 3].max() > 0.3
    np.testing.assert_allclose(rgba[..., :3], radiance * rgba[..., 3:], rtol=2e-3, atol=1e-6)
    scene.render.film_transparent = False
    opaque = rgb(scene, tmp_path, "opaque")
    np.testing.assert_allclose(opaque, np.broadcast_to(radiance, opaque.shape), rtol=2e-3, atol=1e-6)
    scene.render.film_transparent = True
    scene.sph.use_shadows, scene.sph.samples = True, 4
    shadowed = rgb(scene, tmp_path, "shadowed")
    inside = rgba[..., 3] > 0.3
    assert 0.0 < shadowed[inside].mean() < 0.9 * rgba[..., :3][inside].mean()
    scene.sph.use_world_volume_light = False                       # SPH Lighting › World on Volumes
    assert rgb(scene, tmp_path, "unlit").max() == 0.0


def test_unsupported_lamp_settings_are_reported_and_lamp_sizes_are_not(scene, tmp_path, capfd):
    lamp = lit_block(scene, "SURFACE")
    lamp.angle = math.radians(10.0)
    point = bpy.data.objects.new("bulb", bpy.data.lights.new("bulb", "POINT"))
    point.data.shadow_soft_size = 0.2
    point.location = (0.5, -1.0, 2.0)
    scene.collection.objects.link(point)
    spot = bpy.data.objects.new("cone", bpy.data.lights.new("cone", "SPOT"))
    spot.data.shadow_soft_size, spot.scale = 0.1, (1.0, 2.0, 1.0)
    scene.collection.objects.link(spot)
    area = bpy.data.objects.new("panel", bpy.data.lights.new("panel", "AREA"))
    area.data.spread = math.radians(90)
    scene.collection.objects.link(area)
    flat = bpy.data.objects.new("flat", bpy.data.lights.new("flat", "AREA"))
    flat.data.size = 0.0
    scene.collection.objects.link(flat)
    rgb(scene, tmp_path, "soft")
    out = capfd.readouterr().out
    assert "Sun angle" not in out and "radius" not in out          # soft shadows: nothing ignored
    assert "non-uniform scale (1, 2, 1)" in out
    assert "spread" not in out.lower()                          # Spread is rendered
    assert "'flat': an Area lamp of no area gives no light; skipped" in out
