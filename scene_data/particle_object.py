"""Particle data -> a Blender mesh: vertices are particles, arrays are point attributes.

Shared by the demo operator, the importers and the time series (scene_data/series.py), which
writes every frame into the same mesh. ``create_particle_object`` creates the whole object or
nothing: a failure removes the half-built mesh again.

Arrays become attributes by ``ATTRIBUTE_TYPES``; wider float/int arrays become one FLOAT
attribute per column (``name_0``, ``name_1``, ...); a name taken already (``position``) gets
``_data``. Derived attributes (``<name>_magnitude`` of every vector) come from
``readers.frames.with_derived_attributes``.
"""
from __future__ import annotations

from typing import NamedTuple

import bpy
import numpy as np

from ..kernels.particles import ParticleData, positions_about
from .phases import scan_phases

# numpy dtype kind and width -> Blender attribute type, the foreach field and the dtype written
ATTRIBUTE_TYPES = {
    ("i", 1): ("INT", "value", np.int32), ("u", 1): ("INT", "value", np.int32),
    ("b", 1): ("BOOLEAN", "value", bool), ("f", 1): ("FLOAT", "value", np.float32),
    ("f", 2): ("FLOAT2", "vector", np.float32), ("f", 3): ("FLOAT_VECTOR", "vector", np.float32),
    ("i", 2): ("INT32_2D", "value", np.int32),
}


class PointArray(NamedTuple):
    name: str           # the attribute's name in Blender
    type: str           # Blender data type
    field: str          # foreach_set field
    dtype: type
    values: np.ndarray


def attribute_type(arr: np.ndarray):
    """(Blender type, field, dtype) of an array, or None when no attribute type fits."""
    width = 1 if arr.ndim == 1 else arr.shape[1]
    return ATTRIBUTE_TYPES.get((arr.dtype.kind, width))


def point_layout(data: ParticleData, warnings: list | None = None) -> list:
    """The PointArrays ``data`` is stored as, in order; arrays no type fits are skipped (with a
    warning)."""
    layout, taken = [], {"position"}
    for name, arr in data.attributes.items():
        arr = np.asarray(arr)
        if attribute_type(arr) is not None:
            columns = [(name, arr)]
        elif arr.ndim == 2 and arr.dtype.kind in "fiu" and arr.shape[1] > 3:
            columns = [(f"{name}_{c}", arr[:, c].astype(np.float32)) for c in range(arr.shape[1])]
        else:
            if warnings is not None:
                warnings.append(f"attribute '{name}' ({arr.dtype}, shape {arr.shape}) cannot be stored; skipped")
            continue
        for column, values in columns:
            if column in taken:
                column = f"{column}_data"
            taken.add(column)
            layout.append(PointArray(column, *attribute_type(values), values))
    return layout


def _set(attribute, array: PointArray):
    attribute.data.foreach_set(array.field, np.ascontiguousarray(array.values, dtype=array.dtype).reshape(-1))


def write_points(mesh, data: ParticleData, warnings: list | None = None, origin=None):
    """Fill an empty mesh with the particles and their attributes (none for 0 particles:
    an empty mesh has no position attribute to fill); positions relative to ``origin`` (the
    object's, sph_source.origin; None: the data's own)."""
    if data.count == 0:
        mesh.update()
        return
    mesh.vertices.add(data.count)
    mesh.attributes["position"].data.foreach_set("vector", _positions(data, origin).reshape(-1))
    for array in point_layout(data, warnings):
        _set(mesh.attributes.new(array.name, array.type, "POINT"), array)
    mesh.update()


def _point_attributes(mesh) -> dict:
    return {a.name: a.data_type for a in mesh.attributes
            if a.domain == "POINT" and a.name != "position" and not a.name.startswith(".")}


def _positions(data: ParticleData, origin):
    return data.positions if origin is None else positions_about(data, origin)


def write_frame(mesh, data: ParticleData | None, warnings: list | None = None, origin=None) -> bool:
    """Replace the mesh's points by ``data`` (None: zero points), relative to ``origin`` (see
    write_points). Returns True when the buffers were reused in place (same count and
    attribute layout: a time series' next frame), False when the geometry was written again."""
    if data is not None and data.count == len(mesh.vertices) and data.count:
        layout = point_layout(data)
        if {a.name: a.type for a in layout} == _point_attributes(mesh):
            mesh.attributes["position"].data.foreach_set("vector", _positions(data, origin).reshape(-1))
            for array in layout:
                _set(mesh.attributes[array.name], array)
            mesh.update()
            return True
    mesh.clear_geometry()
    for name in list(_point_attributes(mesh)):            # clear_geometry removes them already
        mesh.attributes.remove(mesh.attributes[name])
    if data is not None and data.count:
        write_points(mesh, data, warnings, origin)
    else:
        mesh.update()
    return False


def create_particle_object(context, data: ParticleData, name: str, support_radius: float | None,
                           density_scale: float = 1.0, phase_names: dict | None = None, extra_phases=()):
    """A new object in the active collection holding ``data``, marked as SPH particles
    (``support_radius`` None: the property's default), a phase row for each of its phase values
    and of ``extra_phases`` (those a time series' later files hold)."""
    mesh = bpy.data.meshes.new(name)
    try:
        warnings = []
        write_points(mesh, data, warnings)
        obj = bpy.data.objects.new(name, mesh)
    except Exception:
        bpy.data.meshes.remove(mesh)
        raise
    settings = obj.sph
    settings.is_particles = True
    settings.phase_attribute = data.phase_attribute or ""
    if support_radius is not None:
        settings.support_radius = support_radius
    settings.density_scale = density_scale
    for value in sorted(set(np.unique(data.phases()).tolist()) | set(extra_phases)):
        m = settings.phases.add()
        m.value = int(value)
        m.name = (phase_names or {}).get(int(value), f"Phase {int(value)}")
    scan_phases(obj)                        # what the Phase Materials panel shows
    context.collection.objects.link(obj)
    return obj, warnings
