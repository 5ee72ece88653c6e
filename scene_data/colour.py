"""An image's pixels in the blend file's working colour space, as Blender and Cycles take them.

Blender holds a float image converted to the working space, but an 8-bit image's ``pixels`` are
its stored values: they are converted here with OpenColorIO (bundled with Blender, the Python
module too) and the colour management config Blender runs on, from the image's colour space to
the working space (Blender 5.x: the file's, bpy.data.colorspace.working_space; 4.x: the config's
scene_linear role). Without OpenColorIO only the conversions needing no primaries are made
(sRGB's curve, Non-Color and the working space as they are), and any other is said."""
from __future__ import annotations

import functools
import glob
import importlib.util
import os
import sys

import numpy as np

from ..kernels.looks import srgb_to_linear

WORKING_SPACE_ITEM = "scene_linear"             # the image colour space item "Working Space" (5.x)

_configs: dict = {}                             # config path -> OpenColorIO Config (None: unreadable)
_processors: dict = {}                          # (config path, from, to) -> CPU processor


# colour spaces whose names say a display encoding (sRGB, Rec.1886, Filmic sRGB, AgX Base sRGB,
# Display P3, ...): without OpenColorIO their values are decoded with the sRGB curve
DISPLAY_ENCODED = ("sRGB", "Rec.1886", "Display P3", "Gamma")


# the colour space the add-on's own colours (the import palette, the phase presets, the demo's
# looks) are written in: Blender's scene-linear default
REC709 = "Linear Rec.709"


def from_rec709(rgb) -> tuple:
    """A scene-linear Rec.709 colour in the file's working space, which Blender's colour
    properties hold (Blender 5 can make it ACEScg or Linear Rec.2020): unchanged where the
    working space is Rec.709 (every 4.x file, 5.x's default) or OpenColorIO is missing."""
    working = working_space()
    processor = processor_for(REC709, working)[0] if working != REC709 else None
    if processor is None:
        return tuple(float(c) for c in rgb)
    pixel = np.array([[[float(c) for c in rgb[:3]]]], np.float32)
    processor.applyRGB(pixel)
    return tuple(float(c) for c in pixel.reshape(3))


def working_space_pixels(image, pixels: np.ndarray) -> tuple[np.ndarray, str | None]:
    """(pixels in the working space, warning or None) for ``image``'s pixels (h, w, 3) float32
    as Image.pixels gives them."""
    settings = image.colorspace_settings
    space, working = settings.name, working_space()
    if image.is_float or settings.is_data or space in (working, WORKING_SPACE_ITEM):
        return pixels, None
    processor, problem = processor_for(space, working)
    if processor is not None:
        converted = np.ascontiguousarray(pixels, np.float32)
        processor.applyRGB(converted)
        return converted, None
    if space == "sRGB" and working == REC709:
        return srgb_to_linear(pixels), None
    if any(curve in space for curve in DISPLAY_ENCODED):       # decoded at least: near, not twice as bright
        return srgb_to_linear(pixels), (f"the image '{image.name}' is in the colour space '{space}', which this "
                                        f"engine cannot convert to the working space '{working}' ({problem}): "
                                        "its values are decoded with the sRGB curve, its primaries kept")
    return pixels, (f"the image '{image.name}' is in the colour space '{space}', which this engine cannot "
                    f"convert to the working space '{working}' ({problem}): its stored values are used as they are")


def working_space() -> str:
    """The colour space Blender's scene-linear colours are in."""
    import bpy
    blend_colour = getattr(bpy.data, "colorspace", None)          # Blender 5.0 on
    if blend_colour is not None:
        return blend_colour.working_space
    ocio, config = opencolorio(), colour_config()
    if config is None:
        return REC709                           # the scene_linear role of the config Blender 4.x ships
    return config.getColorSpace(ocio.ROLE_SCENE_LINEAR).getName()


def processor_for(source: str, target: str):
    """(OpenColorIO CPU processor from ``source`` to ``target``, None) or (None, why not)."""
    config = colour_config()
    if config is None:
        return None, "OpenColorIO's Python module or Blender's config is missing"
    key = (config_path(), source, target)
    if key not in _processors:
        try:
            _processors[key] = config.getProcessor(source, target).getDefaultCPUProcessor()
        except Exception as error:                # OpenColorIO's own exception: a space it lacks
            return None, f"OpenColorIO: {error}"
    return _processors[key], None


def colour_config():
    """The OpenColorIO config Blender runs on (read once per path), or None."""
    ocio, path = opencolorio(), config_path()
    if ocio is None:
        return None
    if path not in _configs:
        try:
            _configs[path] = ocio.Config.CreateFromFile(path)
        except Exception:                         # a file OpenColorIO cannot read
            _configs[path] = None
    return _configs[path]


def config_path() -> str:
    """The OpenColorIO config Blender runs on: the OCIO variable's, else the one it ships."""
    import bpy
    blend_colour = getattr(bpy.data, "colorspace", None)
    if blend_colour is not None and blend_colour.ocio_config_path:
        return blend_colour.ocio_config_path
    return os.environ.get("OCIO") or os.path.join(bpy.utils.system_resource("DATAFILES"),
                                                  "colormanagement", "config.ocio")


@functools.cache
def opencolorio():
    """Blender's PyOpenColorIO, or None. Blender puts its bundled Python's site-packages on
    sys.path; the bpy module (pip's) does not, so it is looked for there, sys.path untouched."""
    try:
        import PyOpenColorIO
        return PyOpenColorIO
    except ImportError:
        pass
    import bpy
    python = bpy.utils.system_resource("PYTHON")
    inits = [os.path.join(python, "lib", *site, "PyOpenColorIO", "__init__.py")    # Linux, macOS; Windows
             for site in (("python3*", "site-packages"), ("site-packages",))]
    for init in (found for pattern in inits for found in glob.glob(pattern)):
        spec = importlib.util.spec_from_file_location("PyOpenColorIO", init,
                                                      submodule_search_locations=[os.path.dirname(init)])
        module = importlib.util.module_from_spec(spec)
        sys.modules["PyOpenColorIO"] = module
        try:
            spec.loader.exec_module(module)
            return module
        except ImportError:
            del sys.modules["PyOpenColorIO"]
    return None
