"""The importer's looks: what each phase of an imported object looks like before the user
touches it (a palette colour per phase, a solid boundary for solid-sounding names, absorption
sized to the data). Plain Python: scene_data/looks.py sets them on Blender's phase rows, the
benchmarks build the importer's scenes with them (benchmarks/scenes.py)."""
from __future__ import annotations

import re

import numpy as np

from .scene import PHASE_PRESETS


def srgb_to_linear(c):
    """The sRGB decoding curve (IEC 61966-2-1), sRGB to linear Rec.709, of an array (its dtype kept)."""
    c = np.asarray(c)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(c.dtype, copy=False)


def linear_from_srgb(srgb):
    """An sRGB colour (0..1) in Blender's default scene-linear colour space (Rec.709)."""
    return tuple(float(c) for c in srgb_to_linear(np.asarray(srgb, np.float64)))


#: Okabe and Ito's colour-blind-safe palette (sRGB), the order the importer gives phases
IMPORT_PALETTE = tuple(linear_from_srgb(c) for c in (
    (0.337, 0.706, 0.914),     # sky blue
    (0.902, 0.624, 0.000),     # orange
    (0.000, 0.620, 0.451),     # bluish green
    (0.800, 0.475, 0.655),     # reddish purple
    (0.941, 0.894, 0.259),     # yellow
    (0.000, 0.447, 0.698),     # blue
    (0.835, 0.369, 0.000),     # vermillion
    (0.600, 0.600, 0.600),     # grey
))
#: words in a phase name that mean it is a solid (drawn as an opaque surface, no volume);
#: "_sb_": SPlisHSPlasH's cached boundary samples of a body, <mesh>_sb_<radius>_<scale>..._m1.bgeo
SOLID_WORDS = ("boundary", "bound", "wall", "solid", "obstacle", "rigid", "rb_particle", "_sb_", "_db_")


#: words in a phase name that mean it has no free surface to draw (an astrophysical code's gas
#: and dust, Phantom's particle types; a multiphase run's air): a volume only, Surface Opacity 0
VOLUME_WORDS = ("gas", "dust", "star", "dark matter", "bulge", "air", "smoke", "vapour", "vapor")


def is_solid_name(name: str) -> bool:
    low = name.lower()
    return any(word in low for word in SOLID_WORDS)


def is_volume_name(name: str) -> bool:
    """Whether ``name`` holds one of VOLUME_WORDS as a word ("gas 2", "dust", not "stardust3"
    or "chair")."""
    words = " ".join(re.findall(r"[a-z]+", name.lower()))
    return any(re.search(rf"\b{word}\b", words) for word in VOLUME_WORDS)


def import_look(index: int, name: str, extent: float) -> dict:
    """Material values the importer gives the ``index``-th phase named ``name`` of data
    ``extent`` across (object units): a palette-coloured volume of optical depth ~10 across
    the data with a visible specular surface (none for names without a free surface,
    is_volume_name) (``palette``: 1, a colour was used), or a solid boundary for solid-sounding
    names."""
    if is_solid_name(name):
        return dict(PHASE_PRESETS["SOLID_BOUNDARY"], tf_range="PERCENTILES")
    colour = IMPORT_PALETTE[index % len(IMPORT_PALETTE)]
    absorption = 10.0 / max(extent, 1e-9)
    return dict(visible=True, color=colour, emission=0.6 * absorption, absorption=absorption,
                scattering=0.0, anisotropy=0.0, surface_color=colour, specular_color=(0.6, 0.6, 0.6),
                shininess=64.0, surface_opacity=0.0 if is_volume_name(name) else 0.35,
                tf_range="PERCENTILES", palette=1)
