"""Blender's World -> the renderer's background and world light: the surface of the World Output
Cycles shades with (none: black), its Background or Emission node's colour x strength, or an
Environment Texture's equirectangular image (kernels/environment.py: the backdrop per pixel,
and its mean over the sphere as the uniform light on surfaces and volumes), Add and Mix Shaders
of those, and a Light Path's Is Camera Ray keeping the camera's backdrop apart from the light.
What the engine does not read of the world is said in the render report, with what it uses."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..kernels.environment import Environment, block_mean
from ..scene_data.colour import working_space, working_space_pixels
from .shader_nodes import cycles_output, linked_node, linked_output

# The images' scene-linear pixels, kept between frames and viewport redraws: reading a 4K HDRI
# (foreach_get of 33M floats) takes a few tenths of a second. Keyed by what changes them; the
# newest KEPT_IMAGES (a world mixing a backplate with a lighting HDRI reads two on every call)
_pixels_cache: dict = {}
KEPT_IMAGES = 3

# Wider images are kept averaged down to at most this many columns (blocks of whole texels,
# kernels/environment.py block_mean): a 16K HDRI would keep 1.6 GB; 8192 columns are 0.04 degrees.
MAX_ENVIRONMENT_COLUMNS = 8192


@dataclass(frozen=True)
class Look:
    """Light of (part of) the world's surface as the renderer holds it: a uniform colour, or an
    Environment (its strength included; ``colour`` its mean)."""
    colour: tuple
    environment: Environment | None = None

    def scaled(self, weight: float) -> "Look":
        if self.environment is None:
            return Look(tuple(weight * c for c in self.colour))
        environment = replace(self.environment, strength=self.environment.strength * weight)
        return Look(tuple(environment.mean_radiance()), environment)

    def same(self, other: "Look") -> bool:
        if self.environment is None or other.environment is None:
            return self.environment is other.environment and np.allclose(self.colour, other.colour)
        a, b = self.environment, other.environment
        return a.pixels is b.pixels and a.strength == b.strength and np.allclose(a.rotation, b.rotation)

    def described(self) -> str:
        rgb = tuple(round(float(c), 3) for c in self.colour)
        if self.environment is None:
            return f"the colour {rgb}"
        return f"its Environment Texture x {self.environment.strength:g} (mean {rgb})"


BLACK = Look((0.0, 0.0, 0.0))


class WorldLight(NamedTuple):
    """The world as the renderer takes it (RenderSettings' fields of the same names):
    ``background`` what the camera sees (an Environment's mean where there is one), ``ambient``
    the uniform light on surfaces and volumes where it differs from that (a Light Path's Is
    Camera Ray), else None; ``warnings`` what of the world's nodes was not read."""
    background: tuple
    environment: Environment | None
    warnings: list
    ambient: tuple | None = None


def rendered_world(scene, view_layer=None):
    """The world a view layer renders with: its World Override (Blender 5's View Layer ›
    Override), else the scene's."""
    return getattr(view_layer, "world_override", None) or scene.world


def world_lighting(scene, view_layer=None) -> WorldLight:
    """The world's surface as Cycles shades it (the Cycles World Output's Surface): none, or
    one unlinked or muted, is a black world that lights nothing. Background and Emission nodes
    give colour x strength (or an Environment Texture's image), Add Shader the sum of its
    sides, Mix Shader their mix; a Fac or Strength from Light Path's Is Camera Ray is 1 for
    what the camera sees and 0 for the light on surfaces and volumes. Blender 4.x without Use
    Nodes: the world's colour."""
    import bpy
    world = rendered_world(scene, view_layer)
    if world is None:
        return WorldLight((0.0, 0.0, 0.0), None, [])
    tree = getattr(world, "node_tree", None)
    if tree is None or not (bpy.app.version >= (5, 0, 0) or world.use_nodes):
        return WorldLight(tuple(world.color[:3]), None, [])
    output = cycles_output(tree, "OUTPUT_WORLD")
    surface = output.inputs["Surface"] if output is not None else None
    warnings = []
    seen = shader_look(world, surface, True, warnings)
    lit = shader_look(world, surface, False, warnings)
    warnings = list(dict.fromkeys(warnings))        # each node's warning once (read for both rays)
    if seen.same(lit):
        light = WorldLight(seen.colour, seen.environment, warnings)
    elif seen.environment is None and lit.environment is None:
        light = WorldLight(seen.colour, None, warnings, lit.colour)
    else:
        # the renderer lights with the Environment it shows, or with a uniform colour
        warnings.append(f"World '{world.name}': its Light Path's Is Camera Ray shows the camera {seen.described()} "
                        f"and lights the scene with {lit.described()}; with an Environment Texture on either side "
                        "this engine cannot keep them apart: the camera's world lights the scene too")
        light = WorldLight(seen.colour, seen.environment, warnings)
    if warnings:
        shown = Look(light.background, light.environment).described()
        lights = "" if light.ambient is None else f", lit by {Look(light.ambient).described()}"
        warnings.append(f"World '{world.name}': this engine renders it as {shown}{lights}")
    return light


def shader_look(world, socket, camera_ray: bool, warnings: list) -> Look:
    """The light of what feeds shader input ``socket`` (nothing: black) for a camera ray or
    another ray. A colour or a value linked into it is an emission of that colour at strength
    1, as Cycles converts it."""
    feed = linked_output(socket) if socket is not None else None
    if feed is None:
        return BLACK
    node = feed.node
    if feed.type != "SHADER":
        return colour_look(world, feed, warnings)
    if node.type in ("BACKGROUND", "EMISSION"):
        return emitted_look(world, node, camera_ray, warnings)
    if node.type == "ADD_SHADER":
        sides = [(1.0, shader_look(world, s, camera_ray, warnings)) for s in node.inputs[:2]]
        return summed(world, node, sides, warnings)
    if node.type == "MIX_SHADER":
        fac = min(max(number(world, node, node.inputs[0], camera_ray, warnings), 0.0), 1.0)   # Cycles clamps it
        sides = [(weight, shader_look(world, s, camera_ray, warnings) if weight > 0.0 else BLACK)
                 for weight, s in ((1.0 - fac, node.inputs[1]), (fac, node.inputs[2]))]
        return summed(world, node, sides, warnings)
    warnings.append(f"World '{world.name}': its surface has a {node.bl_label} node '{node.name}', which this "
                    "engine does not read: it gives no light here")
    return BLACK


def colour_look(world, feed, warnings: list) -> Look:
    """A colour or value output linked into a shader socket: an Environment Texture's image or
    an RGB or Value node's colour (anything else is said, and gives no light)."""
    node = feed.node
    if node.type == "TEX_ENVIRONMENT":
        look, problem = textured_look(world, node, 1.0, warnings)
        if look is not None:
            return look
    elif node.type in ("RGB", "VALUE"):
        value = feed.default_value
        return Look(tuple(float(c) for c in value[:3]) if node.type == "RGB" else (float(value),) * 3)
    else:
        problem = f"a {node.bl_label} node, which it does not read"
    warnings.append(f"World '{world.name}': its surface's colour comes from {problem}: it gives no light here")
    return BLACK


def emitted_look(world, node, camera_ray: bool, warnings: list) -> Look:
    """A Background or Emission node's Color x Strength, or its Environment Texture's image."""
    s = number(world, node, node.inputs["Strength"], camera_ray, warnings)
    colour = node.inputs["Color"]
    fallback = Look(tuple(float(c) * s for c in colour.default_value[:3]))
    source = linked_node(colour)
    if source is None:
        return fallback
    look, problem = textured_look(world, source, s, warnings)
    if look is None:
        warnings.append(f"World '{world.name}': its {node.bl_label} Color comes from {problem}; this engine "
                        f"uses the socket's colour {tuple(round(c, 3) for c in fallback.colour)} instead")
        return fallback
    return look


def textured_look(world, node, strength: float, warnings: list):
    """(the Look of an Environment Texture ``node``'s image x ``strength``, None) with what its
    Mapping and the image's colour space leave unread said, or (None, what ``node`` is instead)."""
    environment, problem = environment_of(node, strength)
    if environment is None:
        return None, problem
    for warning in (mapping_of(node)[1], image_environment(node.image)[1]):
        if warning:
            warnings.append(f"World '{world.name}': {warning}")
    return Look(tuple(environment.mean_radiance()), environment), None


def number(world, node, socket, camera_ray: bool, warnings: list) -> float:
    """A float input's value: its own, or Light Path's Is Camera Ray (1 for a camera ray);
    anything else feeding it is said and the socket's own value used."""
    source = linked_output(socket)
    if source is None:
        return float(socket.default_value)
    if source.node.type == "LIGHT_PATH" and source.name == "Is Camera Ray":
        return float(camera_ray)
    warnings.append(f"World '{world.name}': its {node.bl_label} '{node.name}' {socket.name} comes from "
                    f"{source.node.bl_label}'s {source.name}, which this engine does not read: it uses "
                    f"{socket.default_value:g}")
    return float(socket.default_value)


def summed(world, node, sides: list, warnings: list) -> Look:
    """The weighted sum of an Add or Mix Shader's sides [(weight, Look)]: colours add; an
    Environment Texture cannot take other light with it (said: its side alone is kept)."""
    lit = [(weight, look) for weight, look in sides if weight > 0.0 and (look.environment is not None
                                                                          or any(look.colour))]
    textured = [(weight, look) for weight, look in lit if look.environment is not None]
    if not textured:
        return Look(tuple(sum(weight * look.colour[i] for weight, look in lit) for i in range(3)))
    if len(lit) > 1:
        warnings.append(f"World '{world.name}': its {node.bl_label} '{node.name}' adds an Environment Texture "
                        "to other light, which this engine cannot: it keeps the texture alone")
    weight, look = textured[0]
    return look.scaled(weight)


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
    image_world = image_environment(image)[0]
    if image_world is None:
        return None, f"the image '{image.name}', which has no pixels (is its file missing?)"
    return replace(image_world, strength=strength, rotation=mapping_of(node)[0]), None


def image_environment(image) -> tuple[Environment | None, str | None]:
    """(The image as an Environment of strength 1 (its mean kept with it), or None without
    pixels; a warning or None). Its pixels are taken in the working colour space
    (scene_data/colour.py: an 8-bit image's stored values converted from its colour space)."""
    space = image.colorspace_settings.name
    key = (image.name, image.filepath_raw, tuple(image.size), space, image.is_float, image.is_dirty,
           working_space())
    if key not in _pixels_cache:
        w, h = image.size
        channels = image.channels
        if w < 1 or h < 1 or channels < 3:
            return None, None
        flat = np.empty(w * h * channels, np.float32)
        image.pixels.foreach_get(flat)
        pixels = np.ascontiguousarray(flat.reshape(h, w, channels)[..., :3])
        del flat
        pixels, warning = working_space_pixels(image, pixels)
        if w > MAX_ENVIRONMENT_COLUMNS:
            pixels = block_mean(pixels, -(-w // MAX_ENVIRONMENT_COLUMNS))
        environment = Environment(pixels)
        environment.mean_radiance()
        while len(_pixels_cache) >= KEPT_IMAGES:
            _pixels_cache.pop(next(iter(_pixels_cache)))      # the least recently read
        _pixels_cache[key] = environment, warning
    _pixels_cache[key] = _pixels_cache.pop(key)               # now the most recently read
    return _pixels_cache[key]


def mapping_of(env_node) -> tuple:
    """(3x3 map from world directions to the texture's, warning or None): what a Mapping node
    feeding the Environment Texture's Vector applies to the direction (its Rotation and Scale;
    the Texture type inverted); the identity without one, or with one this engine does not
    read (said in the warning)."""
    node = linked_node(env_node.inputs["Vector"])
    if node is None:
        return np.eye(3), None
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
