"""Blender's World -> the renderer's background and world light: its Background node's colour x
strength, or an Environment Texture's equirectangular image (kernels/environment.py: the
backdrop per pixel, and its mean over the sphere as the uniform light on surfaces and
volumes). What the engine does not read of the world is said in the render report."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..kernels.environment import Environment, block_mean

# One image's scene-linear pixels, kept between frames and viewport redraws: reading a 4K HDRI
# (foreach_get of 33M floats) takes a few tenths of a second. Keyed by what changes them.
_pixels_cache: dict = {}

# Wider images are kept averaged down to at most this many columns (blocks of whole texels,
# kernels/environment.py block_mean): a 16K HDRI would keep 1.6 GB; 8192 columns are 0.04 degrees.
MAX_ENVIRONMENT_COLUMNS = 8192


def background_node(world):
    """The Background node the world shades with (Blender 5 always uses the world's nodes, 4.x
    only with Use Nodes): the one feeding the active World Output, else the first, or None
    (then the world's colour)."""
    import bpy
    tree = getattr(world, "node_tree", None)
    if tree is None or not (bpy.app.version >= (5, 0, 0) or world.use_nodes):
        return None
    output = next((n for n in tree.nodes if n.type == "OUTPUT_WORLD" and n.is_active_output), None)
    if output is not None and output.inputs["Surface"].is_linked:
        fed = upstream(output.inputs["Surface"])
        if fed.type == "BACKGROUND":
            return fed
    return next((n for n in tree.nodes if n.type == "BACKGROUND"), None)


def world_lighting(scene) -> tuple:
    """(background colour, Environment or None, warnings). The colour is the uniform world's:
    the Background colour x strength, or the Environment Texture's mean x strength."""
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0), None, []
    node = background_node(world)
    if node is None:
        return tuple(world.color[:3]), None, []
    warnings = []
    strength = node.inputs["Strength"]
    if strength.is_linked:
        warnings.append(f"World '{world.name}': its Background Strength is driven by a node, which "
                        f"this engine does not read: it uses {strength.default_value:g}")
    colour = node.inputs["Color"]
    s = float(strength.default_value)
    fallback = tuple(float(c) * s for c in colour.default_value[:3])
    if not colour.is_linked:
        return fallback, None, warnings
    source = upstream(colour)
    environment, problem = environment_of(source, s)
    if environment is None:
        warnings.append(f"World '{world.name}': its Background Color comes from {problem}; this engine "
                        f"uses the socket's colour {tuple(round(c, 3) for c in fallback)} instead")
        return fallback, None, warnings
    mapping_warning = mapping_of(source)[1]
    if mapping_warning:
        warnings.append(f"World '{world.name}': {mapping_warning}")
    return tuple(environment.mean_radiance()), environment, warnings


def upstream(socket):
    """The node feeding a linked input socket, through any Reroute nodes."""
    node = socket.links[0].from_node
    while node.type == "REROUTE" and node.inputs[0].is_linked:
        node = node.inputs[0].links[0].from_node
    return node


def environment_of(node, strength: float):
    """(Environment, None) for an Environment Texture node with an equirectangular image, else
    (None, what it is instead)."""
    if node.type != "TEX_ENVIRONMENT":
        return None, f"a {node.bl_label} node, which it does not read"
    if node.projection != "EQUIRECTANGULAR":
        return None, f"an Environment Texture of {node.projection.replace('_', ' ').title()} projection " \
                     "(only Equirectangular is read)"
    image = node.image
    if image is None:
        return None, "an Environment Texture without an image"
    image_world = image_environment(image)
    if image_world is None:
        return None, f"the image '{image.name}', which has no pixels (is its file missing?)"
    return replace(image_world, strength=strength, rotation=mapping_of(node)[0]), None


def image_environment(image) -> Environment | None:
    """The image as an Environment of strength 1 (its mean kept with it), or None without
    pixels. Float images are scene-linear as Blender holds them; 8-bit images come as their
    stored values and are decoded with the sRGB curve unless their colour space is linear or
    Non-Color."""
    space = image.colorspace_settings.name
    key = (image.name, image.filepath_raw, tuple(image.size), space, image.is_float, image.is_dirty)
    if key not in _pixels_cache:
        w, h = image.size
        channels = image.channels
        if w < 1 or h < 1 or channels < 3:
            return None
        flat = np.empty(w * h * channels, np.float32)
        image.pixels.foreach_get(flat)
        pixels = np.ascontiguousarray(flat.reshape(h, w, channels)[..., :3])
        del flat
        if not image.is_float and not ("Linear" in space or space in ("Non-Color", "Raw")):
            pixels = srgb_to_linear(pixels)
        if w > MAX_ENVIRONMENT_COLUMNS:
            pixels = block_mean(pixels, -(-w // MAX_ENVIRONMENT_COLUMNS))
        environment = Environment(pixels)
        environment.mean_radiance()
        _pixels_cache.clear()                       # one image kept: the newest
        _pixels_cache[key] = environment
    return _pixels_cache[key]


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB decoding curve (IEC 61966-2-1)."""
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def mapping_of(env_node) -> tuple:
    """(3x3 map from world directions to the texture's, warning or None): what a Mapping node
    feeding the Environment Texture's Vector applies to the direction (its Rotation and Scale;
    the Texture type inverted); the identity without one, or with one this engine does not
    read (said in the warning)."""
    vector = env_node.inputs["Vector"]
    if not vector.is_linked:
        return np.eye(3), None
    node = upstream(vector)
    plain = "this engine does not read it: it looks the image up by the plain direction"
    if node.type != "MAPPING":
        return np.eye(3), f"the Environment Texture's Vector comes from a {node.bl_label} node; {plain}"
    source = node.inputs["Vector"]
    if any(node.inputs[name].is_linked for name in ("Location", "Rotation", "Scale")) or (
            source.is_linked and source.links[0].from_socket.name != "Generated"):
        return np.eye(3), f"the Environment Texture's Mapping has linked inputs; {plain}"
    from mathutils import Euler
    rotation = np.array(Euler(node.inputs["Rotation"].default_value, "XYZ").to_matrix(), np.float64)
    linear = rotation @ np.diag(np.asarray(node.inputs["Scale"].default_value, np.float64))
    moved = node.vector_type in ("POINT", "TEXTURE") and any(abs(v) > 0 for v in node.inputs["Location"].default_value)
    warning = "the Environment Texture's Mapping Location is not read (its Rotation and Scale are)" if moved else None
    return (np.linalg.inv(linear) if node.vector_type == "TEXTURE" else linear), warning
