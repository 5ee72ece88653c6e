"""How phases look before the user touches them: the phase presets (kernels/scene.py holds
their values) and the importer's looks (kernels/looks.py: a palette colour per phase, a solid
boundary for solid-sounding names, absorption sized to the data) set on Blender's phase rows."""
from __future__ import annotations

import numpy as np

from ..kernels.looks import import_look, is_solid_name
from ..kernels.material import FIELDS_BY_NAME
from ..kernels.scene import PHASE_PRESET_DESCRIPTIONS, PHASE_PRESETS
from .colour import from_rec709

#: the sph.phase_preset menu
PHASE_PRESET_ITEMS = [(name, name.replace("_", " ").title(), PHASE_PRESET_DESCRIPTIONS[name])
                      for name in PHASE_PRESETS]


def apply_phase_preset(material, preset: str):
    """Set the preset's fields on a phase row; the others keep their values."""
    set_look(material, PHASE_PRESETS[preset])


def set_look(material, look: dict):
    """A look's fields on a phase row, its colours (written in Rec.709) in the file's working
    space, so that a palette colour looks the same in an ACEScg file."""
    for key, value in look.items():
        field = FIELDS_BY_NAME.get(key)
        setattr(material, key, from_rec709(value) if field is not None and field.kind == "COLOR" else value)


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
        look = import_look(first + used, _look_name(obj, material, rows), extent or 1.0)
        used += look.pop("palette", 0)
        set_look(material, look)
    return used


def _look_name(obj, material, rows) -> str:
    """The name a phase's look is chosen by: its own, a one-phase object's with the object's."""
    return material.name if len(rows) > 1 else f"{obj.name} {material.name}"


# a solid phase whose box holds at least this share of an import's other particles is their
# container (a splash may leave the tank); an obstacle's box holds a few of them
CONTAINER_SHARE = 0.9
# the share is counted on at most this many of them (evenly strided: 10^7 particles cost the
# import no noticeable time)
CONTAINER_SAMPLE = 200_000


def share_inside(positions: np.ndarray, lo, hi) -> float:
    """The share of ``positions`` (an even sample of at most CONTAINER_SAMPLE) inside the box
    [lo, hi]: at least CONTAINER_SHARE where the box is their container's."""
    if not len(positions):
        return 0.0
    held = positions[::max(1, -(-len(positions) // CONTAINER_SAMPLE))]
    return float(np.mean(np.all((held >= lo) & (held <= hi), axis=1)))


def cut_away_containers(imported) -> list:
    """Cut Away on for each solid-looking phase of an import (``imported``: (object, its
    ParticleData) pairs, in the files' coordinates) that contains the import's other
    particles, so a camera outside sees through its near walls onto what it holds, as a
    container mesh's culled back faces let it; obstacles stay drawn. Returns notes."""
    solids, others = [], []
    for obj, data in imported:
        rows = sorted(obj.sph.phases, key=lambda m: m.value)
        values = data.phases()
        for material in rows:
            positions = data.positions[values == material.value]
            if is_solid_name(_look_name(obj, material, rows)):
                solids.append((obj, material, positions))
            else:
                others.append(positions)
    total = sum(len(p) for p in others)
    stride = max(1, -(-total // CONTAINER_SAMPLE))
    held = np.concatenate([p[::stride] for p in others]) if others else np.zeros((0, 3))
    notes = []
    for obj, material, positions in solids:
        if not len(held) or not len(positions):
            continue
        share = share_inside(held, positions.min(axis=0), positions.max(axis=0))
        if share >= CONTAINER_SHARE:
            material.cutaway = True
            notes.append(f"{obj.name}: phase '{material.name}' holds {share:.0%} of the other particles: "
                         "its near walls are cut away (Surface > Cut Away)")
    return notes
