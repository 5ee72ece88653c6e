"""The world's surface as Cycles shades it (render_engine/world.py world_lighting): the Cycles
World Output's Surface through muted nodes and links, Background and Emission, Add and Mix
Shader, Light Path's Is Camera Ray (the camera sees one side, the scene is lit by the other),
each backdrop against Cycles' in the same bpy; what is not read is reported with the colour
used."""
import bpy
import numpy as np
import pytest

from conftest import ADDON, render_to_exr
from test_meshes import PLANE_Z, grey_world_only, ortho_camera, render, stage  # noqa: F401
from test_world_texture import backdrops, environment_world, node_world, scattering_block, sky_image

BLUE, RED = (0.1, 0.2, 0.9), (0.9, 0.1, 0.1)


def world_module():
    return __import__(f"{ADDON}.render_engine.world", fromlist=["world_lighting"])


def parts(tree):
    """(World Output, Background) of a new world's tree."""
    return (next(n for n in tree.nodes if n.type == "OUTPUT_WORLD"),
            next(n for n in tree.nodes if n.type == "BACKGROUND"))


def background(tree, colour, strength=1.0):
    node = tree.nodes.new("ShaderNodeBackground")
    node.inputs["Color"].default_value, node.inputs["Strength"].default_value = (*colour, 1.0), strength
    return node


def unlinked(tree):
    tree.links.remove(parts(tree)[0].inputs["Surface"].links[0])


def muted_background(tree):
    parts(tree)[1].mute = True


def muted_link(tree):
    parts(tree)[0].inputs["Surface"].links[0].is_muted = True


def emission(tree):
    node = tree.nodes.new("ShaderNodeEmission")
    node.inputs["Color"].default_value, node.inputs["Strength"].default_value = (0.5, 0.3, 0.1, 1.0), 2.0
    tree.links.new(node.outputs[0], parts(tree)[0].inputs["Surface"])


def cycles_target(tree):
    """The active output is EEVEE's; Cycles shades with the second, a Cycles one."""
    parts(tree)[0].target = "EEVEE"
    output = tree.nodes.new("ShaderNodeOutputWorld")
    output.target = "CYCLES"
    tree.links.new(background(tree, (0.8, 0.6, 0.1)).outputs[0], output.inputs["Surface"])


def add_shader(tree):
    add = tree.nodes.new("ShaderNodeAddShader")
    tree.links.new(parts(tree)[1].outputs[0], add.inputs[0])
    tree.links.new(background(tree, (0.3, 0.1, 0.0), 2.0).outputs[0], add.inputs[1])
    tree.links.new(add.outputs[0], parts(tree)[0].inputs["Surface"])


def mix_shader(tree, fac=0.25):
    """Mix Shader of the first Background (input 1) and a blue one (input 2), its Fac unlinked."""
    mix = tree.nodes.new("ShaderNodeMixShader")
    mix.inputs[0].default_value = fac
    tree.links.new(parts(tree)[1].outputs[0], mix.inputs[1])
    tree.links.new(background(tree, BLUE).outputs[0], mix.inputs[2])
    tree.links.new(mix.outputs[0], parts(tree)[0].inputs["Surface"])
    return mix


def camera_ray_mix(tree, camera_first=False):
    """The classic trick: the camera sees a blue Background (Mix input 2, Fac 1), the scene is lit
    by a red one (input 1). ``camera_first``: the world's own Background (the tree's first) is the
    camera's, else the lighting one."""
    first, other = parts(tree)[1], background(tree, BLUE)
    camera, lighting = (first, other) if camera_first else (other, first)
    camera.inputs["Color"].default_value, lighting.inputs["Color"].default_value = (*BLUE, 1.0), (*RED, 1.0)
    mix = tree.nodes.new("ShaderNodeMixShader")
    tree.links.new(tree.nodes.new("ShaderNodeLightPath").outputs["Is Camera Ray"], mix.inputs[0])
    tree.links.new(lighting.outputs[0], mix.inputs[1])
    tree.links.new(camera.outputs[0], mix.inputs[2])
    tree.links.new(mix.outputs[0], parts(tree)[0].inputs["Surface"])


def colour_into_surface(tree):
    """An RGB node's colour linked straight into the Surface: Cycles' emission of it at strength 1."""
    rgb = tree.nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.3, 0.5, 0.7, 1.0)
    tree.links.new(rgb.outputs[0], parts(tree)[0].inputs["Surface"])


# what Cycles' backdrop is for each tree (measured in the same bpy; the engine showed the
# Background's (0.2, 0.4, 0.6), or the first Background's, for all but the first)
TREES = {unlinked: (0, 0, 0), muted_background: (0, 0, 0), muted_link: (0, 0, 0), emission: (1.0, 0.6, 0.2),
         cycles_target: (0.8, 0.6, 0.1), add_shader: (0.8, 0.6, 0.6), mix_shader: (0.175, 0.35, 0.675),
         camera_ray_mix: BLUE, colour_into_surface: (0.3, 0.5, 0.7)}


@pytest.mark.parametrize("edit", TREES, ids=[edit.__name__ for edit in TREES])
def test_the_backdrop_is_the_surface_cycles_shades(scene, tmp_path, edit):
    """Particles out of view: the backdrop is Cycles' (a uniform colour, the same in every pixel
    at any sample count), and nothing is reported."""
    scattering_block(scene, offset=(0.0, 0.0, 40.0))
    scene.render.resolution_x, scene.render.resolution_y = 8, 6
    _, tree = node_world(scene, "nodes")
    parts(tree)[1].inputs["Color"].default_value = (0.2, 0.4, 0.6, 1.0)
    edit(tree)
    ours, cycles = backdrops(scene, tmp_path)
    np.testing.assert_allclose(cycles, np.broadcast_to(TREES[edit], cycles.shape), atol=1e-4)
    np.testing.assert_allclose(ours, cycles, atol=1e-4)
    assert not world_module().world_lighting(scene).warnings


def test_a_world_without_a_surface_lights_nothing(scene, tmp_path):
    """An unlinked World Output is a black world, as in Cycles: the scattering volume in front of
    the camera is black too (it was lit by the Background node's colour)."""
    scattering_block(scene)
    _, tree = node_world(scene, "none")
    unlinked(tree)
    scene.render.film_transparent = True
    rgba = render_to_exr(scene, str(tmp_path / "none.exr")).astype(np.float64)
    assert rgba[..., 3].max() > 0.3
    assert np.abs(rgba[..., :3]).max() < 1e-6


def test_is_camera_ray_lights_the_volume_with_the_other_side(scene, tmp_path):
    """Light Path's Is Camera Ray: the camera sees the blue Background, the unshadowed
    scattering-only volume shows the red one (its uniform light) times its opacity (it showed
    the world's first Background, the camera's)."""
    scattering_block(scene)
    _, tree = node_world(scene, "trick")
    camera_ray_mix(tree, camera_first=True)
    scene.render.film_transparent = True
    rgba = render_to_exr(scene, str(tmp_path / "lit.exr")).astype(np.float64)
    assert rgba[..., 3].max() > 0.3
    np.testing.assert_allclose(rgba[..., :3], np.array(RED) * rgba[..., 3:], rtol=2e-3, atol=1e-6)
    light = world_module().world_lighting(scene)
    assert np.allclose(light.background, BLUE) and np.allclose(light.ambient, RED) and not light.warnings
    # the Rendered viewport's settings are F12's (render_engine/__init__.py view_draw)
    final = __import__(f"{ADDON}.render_engine.final", fromlist=["render_settings"])
    settings = final.render_settings(scene)
    assert np.allclose(settings.background, BLUE) and np.allclose(settings.ambient_color[:3], RED)


def test_is_camera_ray_lights_a_mesh_with_the_other_side_as_in_cycles(stage, scene, tmp_path):
    """A plane under the Is Camera Ray world, seen from above (no sky in view): albedo 0.8 x the
    red lighting side, as Cycles renders it (it was lit by the world's first Background, the
    camera's blue one)."""
    grey_world_only(scene, stage)
    camera_ray_mix(node_world(scene, "trick")[1], camera_first=True)
    ortho_camera(scene, (8.0, 5.0, PLANE_Z), (0.0, 0.0, -1.0), 0.5)       # far from the cube and the slab
    cycles = render(scene, tmp_path, "cycles", "CYCLES")["Combined"][..., :3].mean(axis=(0, 1))
    ours = render(scene, tmp_path, "ours")["Combined"][..., :3].mean(axis=(0, 1))
    print(f"engine {ours}, Cycles {cycles}")
    assert np.all(np.abs(ours / cycles - 1) < 0.03)
    assert np.allclose(ours, 0.8 * np.array(RED), rtol=1e-3)


def test_what_is_not_read_is_reported_with_the_colour_used(scene, tmp_path, capfd):
    """A shader the engine does not read (a Diffuse BSDF: no light, as in Cycles), a Fac from
    another node, and a camera side and a lighting side that cannot be held apart (an
    Environment Texture on one): the render report names the world and the node, and the
    colour used (nothing was said)."""
    scattering_block(scene, offset=(0.0, 0.0, 40.0))
    _, tree = node_world(scene, "odd")
    mix = mix_shader(tree, fac=0.5)
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    tree.links.new(diffuse.outputs[0], mix.inputs[1])
    capfd.readouterr()
    rgba = render_to_exr(scene, str(tmp_path / "odd.exr"))
    text = capfd.readouterr().out
    assert "World 'odd'" in text and "Diffuse BSDF node 'Diffuse BSDF'" in text, text
    assert "renders it as the colour (0.05, 0.1, 0.45)" in text, text
    np.testing.assert_allclose(rgba[..., :3], np.broadcast_to(0.5 * np.array(BLUE), rgba[..., :3].shape), atol=1e-4)
    glossy_ray = tree.nodes.new("ShaderNodeLightPath")
    tree.links.new(glossy_ray.outputs["Is Glossy Ray"], mix.inputs[0])
    text = "\n".join(world_module().world_lighting(scene).warnings)
    assert "Mix Shader 'Mix Shader' Fac" in text and "from Light Path's Is Glossy Ray" in text, text   # Factor in 5
    # an Environment Texture the camera sees, a uniform red light: the camera's world lights too
    _, sky, _ = environment_world(scene, sky_image(tmp_path, False))
    tree = scene.world.node_tree
    mix = mix_shader(tree)
    tree.links.new(tree.nodes.new("ShaderNodeLightPath").outputs["Is Camera Ray"], mix.inputs[0])
    tree.links.new(background(tree, RED).outputs[0], mix.inputs[1])
    tree.links.new(sky.outputs[0], mix.inputs[2])
    light = world_module().world_lighting(scene)
    text = "\n".join(light.warnings)
    assert light.environment is not None and light.ambient is None
    assert "Is Camera Ray" in text and "the camera's world lights the scene too" in text, text


def test_a_world_mixing_two_environment_textures_reads_each_once(scene, tmp_path):
    """A backplate mixed with a lighting HDRI (Mix Shader, Fac 0.5, no Light Path): both images
    stay read between calls (one kept image made every call, every viewport redraw, read both
    again) and the camera and the light are the same Look, so no Is Camera Ray is reported."""
    world = world_module()
    first = sky_image(tmp_path, byte=False)
    second = first.copy()
    second.name = "plate"
    _, tree = node_world(scene, "two")
    output, bg = parts(tree)
    mix = tree.nodes.new("ShaderNodeMixShader")
    for k, image in enumerate((first, second)):
        env = tree.nodes.new("ShaderNodeTexEnvironment")
        env.image = image
        node = bg if k == 0 else background(tree, (1.0, 1.0, 1.0))
        tree.links.new(env.outputs["Color"], node.inputs["Color"])
        tree.links.new(node.outputs[0], mix.inputs[1 + k])
    tree.links.new(mix.outputs[0], output.inputs["Surface"])
    world._pixels_cache.clear()
    light = world.world_lighting(scene)
    kept = dict(world._pixels_cache)
    again = world.world_lighting(scene)
    assert len(kept) == 2 and world._pixels_cache.keys() == kept.keys()
    assert all(world._pixels_cache[k] is kept[k] for k in kept)          # nothing read again
    assert not any("Is Camera Ray" in w for w in light.warnings + again.warnings)
