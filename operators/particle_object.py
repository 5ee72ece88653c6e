"""Particle data -> a Blender object: vertices are particles, arrays are point attributes.

Shared by the demo operator and the importers. Either the whole object is created or nothing
is: a failure removes the half-built mesh again.
"""
import bpy
import numpy as np

from ..kernels.particles import ParticleData

# numpy dtype kind and width -> Blender attribute type and the foreach field to write
_ATTRIBUTE_TYPES = {
    ("i", 1): ("INT", "value"), ("u", 1): ("INT", "value"), ("b", 1): ("BOOLEAN", "value"),
    ("f", 1): ("FLOAT", "value"), ("f", 2): ("FLOAT2", "vector"), ("f", 3): ("FLOAT_VECTOR", "vector"),
    ("i", 2): ("INT32_2D", "value"),
}


def attribute_type(arr: np.ndarray):
    width = 1 if arr.ndim == 1 else arr.shape[1]
    return _ATTRIBUTE_TYPES.get((arr.dtype.kind, width))


def write_points(mesh, data: ParticleData, warnings: list | None = None):
    """Fill an empty mesh with the particles and their attributes."""
    mesh.vertices.add(data.count)
    mesh.attributes["position"].data.foreach_set("vector", data.positions.reshape(-1))
    for name, arr in data.attributes.items():
        arr = np.asarray(arr)
        kind = attribute_type(arr)
        if kind is None:
            if arr.ndim == 2 and arr.dtype.kind in "fiu" and arr.shape[1] > 3:
                for c in range(arr.shape[1]):           # wide arrays: one attribute per column
                    write_array(mesh, f"{name}_{c}", arr[:, c].astype(np.float32))
                continue
            if warnings is not None:
                warnings.append(f"attribute '{name}' ({arr.dtype}, shape {arr.shape}) cannot be stored; skipped")
            continue
        write_array(mesh, name, arr)
    mesh.update()


def write_array(mesh, name, arr):
    blender_type, field = attribute_type(arr)
    if name in mesh.attributes or name == "position":
        name = f"{name}_data"
    attr = mesh.attributes.new(name, blender_type, "POINT")
    cast = {"INT": np.int32, "INT32_2D": np.int32, "BOOLEAN": bool}.get(blender_type, np.float32)
    attr.data.foreach_set(field, np.ascontiguousarray(arr, dtype=cast).reshape(-1))


def create_particle_object(context, data: ParticleData, name: str, support_radius: float,
                           density_scale: float = 1.0, phase_names: dict | None = None):
    """A new object in the active collection holding ``data``, marked as SPH particles."""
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
    settings.support_radius = support_radius
    settings.density_scale = density_scale
    for value in np.unique(data.phases()):
        m = settings.phases.add()
        m.value = int(value)
        m.name = (phase_names or {}).get(int(value), f"Phase {int(value)}")
    context.collection.objects.link(obj)
    return obj, warnings
