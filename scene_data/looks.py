"""How phases look before the user touches them: the phase presets (kernels/scene.py holds
their values) and the importer's looks (kernels/looks.py: a palette colour per phase, a solid
boundary for solid-sounding names, absorption sized to the data) set on Blender's phase rows."""
from __future__ import annotations

import numpy as np

from ..kernels.looks import import_look
from ..kernels.scene import PHASE_PRESET_DESCRIPTIONS, PHASE_PRESETS

#: the sph.phase_preset menu
PHASE_PRESET_ITEMS = [(name, name.replace("_", " ").title(), PHASE_PRESET_DESCRIPTIONS[name])
                      for name in PHASE_PRESETS]


def apply_phase_preset(material, preset: str):
    """Set the preset's fields on a phase row; the others keep their values."""
    for key, value in PHASE_PRESETS[preset].items():
        setattr(material, key, value)


def apply_import_looks(obj, data, first: int = 0) -> int:
    """Distinct default materials for the phases of an imported object (import_look), sized
    to the data's extent; palette colours from the ``first``-th on (an import of several
    objects continues the palette). A one-phase object is named by its object (file) name too.
    Returns the number of palette colours used."""
    if data.count:
        extent = float(np.median(data.positions.max(axis=0) - data.positions.min(axis=0)))
    else:
        extent = 1.0
    rows = sorted(obj.sph.phases, key=lambda m: m.value)
    used = 0
    for material in rows:
        name = material.name if len(rows) > 1 else f"{obj.name} {material.name}"
        look = import_look(first + used, name, extent or 1.0)
        used += look.pop("palette", 0)
        for key, value in look.items():
            setattr(material, key, value)
    return used
