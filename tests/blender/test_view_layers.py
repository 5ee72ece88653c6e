"""Several view layers in one render, as Cycles writes them: each layer gets the passes its own
View Layer › Passes turn on (not every layer's), and a layer that shows no particles (a meshes
layer for compositing) comes out empty with a warning instead of cancelling the render, which
would lose every layer's result."""
import bpy
import numpy as np
import pytest

from conftest import add_camera, particle_block, read_exr_passes


def multilayer(scene, path):
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):                    # Blender 5: before file_format
        settings.media_type = "MULTI_LAYER_IMAGE"
    settings.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.filepath = str(path)


@pytest.fixture
def layered(scene):
    obj, phase = particle_block(scene)
    phase.emission, phase.absorption = 1.0, 8.0
    add_camera(scene)
    scene.render.film_transparent = True
    return scene, obj


def layers_and_passes(path) -> dict:
    found = {}
    for name in read_exr_passes(str(path)):
        layer, _, render_pass = name.partition(".")
        found.setdefault(layer, set()).add(render_pass)
    return found


def meshes_layer(scene, obj):
    """A view layer "meshes" without the particles (their collection excluded there)."""
    fluid = bpy.data.collections.new("fluid")
    scene.collection.children.link(fluid)
    scene.collection.objects.unlink(obj)
    fluid.objects.link(obj)
    meshes = scene.view_layers.new("meshes")
    meshes.layer_collection.children["fluid"].exclude = True
    return meshes


def test_each_view_layer_gets_only_its_own_passes(layered, tmp_path):
    scene, _ = layered
    first = scene.view_layers[0]
    first.use_pass_z = True
    second = scene.view_layers.new("second")
    second.use_pass_normal = True
    multilayer(scene, tmp_path / "layers.exr")
    bpy.ops.render.render(write_still=True)
    found = layers_and_passes(tmp_path / "layers.exr")
    assert found[first.name] == {"Combined", "Depth"}
    assert found["second"] == {"Combined", "Normal"}


def test_a_view_layer_without_particles_is_empty_and_the_others_are_written(layered, tmp_path, capfd):
    scene, obj = layered
    meshes = meshes_layer(scene, obj)
    multilayer(scene, tmp_path / "layers.exr")
    bpy.ops.render.render(write_still=True)
    passes = read_exr_passes(str(tmp_path / "layers.exr"))
    particles = passes[f"{scene.view_layers[0].name}.Combined"]
    assert (particles[..., 3] > 0.5).sum() > 100                  # the particles' layer rendered
    assert not passes["meshes.Combined"].any()                    # the other: transparent background
    assert "warning: view layer 'meshes' shows no SPH particles" in capfd.readouterr().out


def test_a_scene_without_any_particles_still_fails_with_the_reason(scene, tmp_path):
    add_camera(scene)
    scene.render.filepath = str(tmp_path / "none.png")
    with pytest.raises(RuntimeError, match="no object is marked as SPH particles"):
        bpy.ops.render.render(write_still=True)


def test_an_empty_layers_passes_are_a_render_of_nothing(layered, tmp_path):
    """The layer without particles (its film opaque) writes its passes too: Environment the
    background (the light passes add up to Combined, as on the other layer), Depth the far
    clip, the rest zero (only Combined was written)."""
    scene, obj = layered
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("grey")
    scene.world.color = (0.05, 0.05, 0.05)
    if scene.world.node_tree is not None:
        scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.05, 0.05, 0.05, 1.0)
    meshes = meshes_layer(scene, obj)
    meshes.use_pass_z = meshes.use_pass_environment = meshes.use_pass_emit = True
    meshes.sph.use_pass_surface = meshes.sph.use_pass_volume_direct = meshes.sph.use_pass_phase_mattes = True
    multilayer(scene, tmp_path / "layers.exr")
    bpy.ops.render.render(write_still=True)
    passes = {k.split(".", 1)[1]: v for k, v in read_exr_passes(str(tmp_path / "layers.exr")).items()
              if k.startswith("meshes.")}
    environment, emission, volume = (("Environment", "Emission", "Volume Direct") if bpy.app.version >= (5, 0, 0)
                                     else ("Env", "Emit", "VolumeDir"))
    combined = passes["Combined"]
    assert np.allclose(combined[..., :3], 0.05, atol=1e-4)
    light = passes[environment] + passes[emission] + passes[volume] + passes["SPH Surface"]
    assert np.allclose(light, combined[..., :3], atol=1e-5)
    assert np.all(passes["Depth"] == np.float32(scene.camera.data.clip_end))
    assert not passes["Phase Matte 1"].any()


def _combined(path, layer):
    """(h, w, 4) RGBA of one view layer's Combined in a multilayer EXR."""
    return read_exr_passes(str(path))[layer + ".Combined"]


def test_a_view_layers_material_override_and_samples_apply_to_it_alone_as_in_cycles(layered, tmp_path):
    """View Layer › Override: the Material replaces every mesh slot's material in that layer, and
    Samples (above 0) its passes, the other layer keeping the scene's (both were ignored)."""
    import sys
    from conftest import ADDON
    scene, obj = layered
    obj.location.x = -1.2
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(1.5, 0.5, 0.5))
    materials = {}
    for name, colour in (("red", (1.0, 0.0, 0.0, 1.0)), ("green", (0.0, 1.0, 0.0, 1.0))):
        materials[name] = bpy.data.materials.new(name)
        if bpy.app.version < (5, 0, 0):
            materials[name].use_nodes = True
        materials[name].node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = colour
    bpy.context.object.data.materials.append(materials["red"])
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = (1.05, 0.0, 0.0)                       # onto the cube's face the camera sees
    scene.collection.objects.link(sun)
    add_camera(scene, location=(0.2, -6.0, 0.5))
    scene.sph.samples = 3
    override = scene.view_layers.new("override")
    override.material_override, override.samples = materials["green"], 1
    multilayer(scene, tmp_path / "override.exr")
    passes = {}
    final = sys.modules[ADDON + ".render_engine.final"]
    original = final.FinalRender._render_grid

    def counting(self, *args):
        original(self, *args)
        passes[self.view_layer] = final.last_render_stats["passes_done"]
    final.FinalRender._render_grid = counting
    try:
        bpy.ops.render.render(write_still=True)
    finally:
        final.FinalRender._render_grid = original
    assert passes == {scene.view_layers[0].name: 3, "override": 1}
    for layer, lit in ((scene.view_layers[0].name, 0), ("override", 1)):
        rgba = _combined(tmp_path / "override.exr", layer)
        cube = rgba[..., 3] > 0.99
        cube[:, : cube.shape[1] // 2] = False                   # the right half: the cube
        assert cube.sum() > 20
        assert rgba[..., lit][cube].mean() > 10 * rgba[..., 1 - lit][cube].mean() > 0.0   # white specular aside


def test_a_view_layers_world_override_is_its_background(layered, tmp_path):
    """View Layer › Override › World (Blender 5) is that layer's backdrop, the other layer's the
    scene's world; Blender 4.5 has no World Override: both layers show the scene's world."""
    scene, _ = layered
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("scene world")
    scene.world.color = (0.0, 0.0, 0.3)
    other = bpy.data.worlds.new("override world")
    other.color = (0.4, 0.0, 0.0)
    for world in (scene.world, other):           # (Blender 4.5's new world has no nodes: its colour)
        if world.node_tree is not None:
            background = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
            background.inputs["Color"].default_value = tuple(world.color) + (1.0,)
    layer = scene.view_layers.new("override")
    overrides = hasattr(layer, "world_override")
    if overrides:
        layer.world_override = other
    multilayer(scene, tmp_path / "world.exr")
    bpy.ops.render.render(write_still=True)
    shown = {scene.view_layers[0].name: (0.0, 0.3), "override": (0.4, 0.0) if overrides else (0.0, 0.3)}
    for layer, (r, b) in shown.items():
        rgba = _combined(tmp_path / "world.exr", layer)
        assert rgba[0, 0, 0] == pytest.approx(r, abs=1e-4) and rgba[0, 0, 2] == pytest.approx(b, abs=1e-4)


def test_each_view_layers_panel_lists_its_own_phase_mattes(layered, tmp_path):
    """The Passes › SPH panel's matte labels are the layer's own render's (every layer listed
    the last rendered layer's objects)."""
    import sys
    from conftest import ADDON
    scene, obj = layered
    oil, row = particle_block(scene, offset=(1.5, 0.0, 0.0))
    oil.name, row.emission, row.absorption = "Oil", 1.0, 8.0
    obj.name = "Water"
    first, second = scene.view_layers[0], scene.view_layers.new("oil only")
    for layer in (first, second):
        layer.sph.use_pass_phase_mattes = True
    fluid = bpy.data.collections.new("water")
    scene.collection.children.link(fluid)
    scene.collection.objects.unlink(obj)
    fluid.objects.link(obj)
    second.layer_collection.children["water"].exclude = True
    multilayer(scene, tmp_path / "mattes.exr")
    bpy.ops.render.render(write_still=True)
    labels = sys.modules[ADDON + ".session_state"].last_matte_labels
    assert [label.split(":")[0] for label in labels[scene.name, first.name]] == ["Water", "Oil"]
    assert [label.split(":")[0] for label in labels[scene.name, "oil only"]] == ["Oil"]
