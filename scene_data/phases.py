"""Phase rows of an SPH object's materials (find, add, remove, reorder, transfer functions) and
what the phase attribute holds."""
import zlib
from dataclasses import dataclass
from typing import ClassVar

import bpy
import numpy as np

from ..kernels.constants import MAX_PHASES
from ..kernels.particles import holds_whole_numbers
from ..properties import attribute_choices

PARTICLE_TYPES = {"MESH", "POINTCLOUD"}
_INT_TYPES = {"INT", "INT8", "BOOLEAN"}


@dataclass
class PhaseScan:
    """What the phase attribute holds: ``values`` (distinct phase values, [0] when there is no
    usable attribute), ``problem`` (None or 'missing', 'not_points', 'unsupported',
    'non_integer'), ``message`` (for the panel) and ``merged`` (more values than the
    ``limit`` of phases rendered: the rest are merged into the last)."""

    values: list
    problem: str | None = None
    message: str = ""
    limit: ClassVar[int] = MAX_PHASES

    @property
    def merged(self) -> bool:
        return len(self.values) > self.limit


_scan_cache: dict = {}


def scan_phases(obj) -> PhaseScan:
    """Distinct values of the object's phase attribute and any problem with it. Cheap to call
    from a panel's draw(): values are recomputed only when the attribute's data changes."""
    settings = obj.sph
    name = settings.phase_attribute
    data = getattr(obj, "data", None)
    if not name:
        return PhaseScan([0])
    attributes = getattr(data, "attributes", None)
    attr = attributes.get(name) if attributes is not None else None
    if attr is None:
        return PhaseScan([0], "missing", f"Phase attribute '{name}' not found: one phase")
    if attr.domain != "POINT":
        return PhaseScan([0], "not_points", f"Phase attribute '{name}' is not on points: one phase")
    if attr.data_type not in _INT_TYPES | {"FLOAT"}:
        return PhaseScan([0], "unsupported", f"Phase attribute '{name}' is {attr.data_type}, "
                                             "not an integer: one phase")
    n = len(attr.data)
    buf = np.empty(n, {"BOOLEAN": bool, "FLOAT": np.float32}.get(attr.data_type, np.int32))
    if n:
        attr.data.foreach_get("value", buf)
    key = (obj.as_pointer(), name)
    digest = (attr.data_type, n, zlib.crc32(buf.tobytes()))
    hit = _scan_cache.get(key)
    if hit is not None and hit[0] == digest:
        return hit[1]
    scan = _scan_values(name, buf, attr.data_type)
    if len(_scan_cache) > 64:
        _scan_cache.clear()
    _scan_cache[key] = (digest, scan)
    return scan


def _scan_values(name, buf, data_type) -> PhaseScan:
    if data_type == "FLOAT":
        if not holds_whole_numbers(buf):
            return PhaseScan([0], "non_integer",
                             f"Phase attribute '{name}' is a float attribute with non-integer values: "
                             "choose an integer attribute (the render reports an error)")
        values = [int(v) for v in np.unique(buf.astype(np.int64))] or [0]
        return PhaseScan(values, None, f"Phase attribute '{name}' is a float attribute; its values "
                                       "are whole numbers and are used as phases")
    return PhaseScan([int(v) for v in np.unique(buf.astype(np.int64))] or [0])


def sync_phases(obj, scan=None):
    """Add a row for every phase value without one (of ``scan``, read now if None); keeps
    existing rows. Returns rows added."""
    have = {m.value for m in obj.sph.phases}
    added = 0
    for v in (scan or scan_phases(obj)).values:
        if v not in have:
            m = obj.sph.phases.add()
            m.value, m.name = v, f"Phase {v}"
            added += 1
    return added


def add_phase(obj, value=None):
    """A new row (the next unused value unless given); it becomes the active one."""
    phases = obj.sph.phases
    if value is None:
        used = {m.value for m in phases}
        value = max(used) + 1 if used else 0
    m = phases.add()
    m.value, m.name = int(value), f"Phase {int(value)}"
    obj.sph.active_phase = len(phases) - 1
    return m


def remove_phase(obj, index=None):
    s = obj.sph
    index = s.active_phase if index is None else index
    if not 0 <= index < len(s.phases):
        return False
    s.phases.remove(index)
    s.active_phase = max(0, min(index, len(s.phases) - 1))
    return True


def move_phase(obj, direction: str, index=None):
    s = obj.sph
    index = s.active_phase if index is None else index
    target = index + (-1 if direction == "UP" else 1)
    if not (0 <= index < len(s.phases) and 0 <= target < len(s.phases)):
        return False
    s.phases.move(index, target)
    s.active_phase = target
    return True


def active_phase(obj):
    s = obj.sph
    return s.phases[s.active_phase] if 0 <= s.active_phase < len(s.phases) else None


def add_transfer_function(obj, material):
    """Give the phase a Blend texture with a colour ramp (blue -> red, opaque) and switch the
    transfer function on; picks the first attribute other than the phase if none is set."""
    tex = material.transfer_ramp
    if tex is None:
        tex = bpy.data.textures.new(f"SPH TF {obj.name} {material.name}", "BLEND")
        tex.use_color_ramp = True
        elements = tex.color_ramp.elements
        elements[0].position, elements[0].color = 0.0, (0.0, 0.2, 1.0, 1.0)
        elements[-1].position, elements[-1].color = 1.0, (1.0, 0.1, 0.0, 1.0)
        material.transfer_ramp = tex
    elif not tex.use_color_ramp:
        tex.use_color_ramp = True
    if not material.tf_attribute_name:
        for _, _, name, comp in attribute_choices(obj.data):
            if name != obj.sph.phase_attribute:
                material.tf_attribute_name, material.tf_component = name, comp
                break
    material.use_transfer = True
    return tex
