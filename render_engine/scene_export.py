"""Blender scene -> kernels scene: particles from the evaluated depsgraph, camera, materials,
world. Nothing here renders; it only translates."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..kernels.particles import ParticleDataError
from ..kernels.scene import Camera, ParticleSet, PhaseMaterial, make_particle_set

DEFAULT_MATERIAL = PhaseMaterial((0.8, 0.8, 0.8), 0.5, 0.5)


@dataclass
class ExportedScene:
    particles: ParticleSet
    materials: list          # PhaseMaterial per slot
    objects: list            # names of the SPH objects in it
    warnings: list = field(default_factory=list)


class EmptyFrame(ParticleDataError):
    """Every SPH object is an empty time-series frame: the image is the background, no error."""


def is_sph_object(obj) -> bool:
    settings = getattr(obj.original, "sph", None) or getattr(obj, "sph", None)
    return settings is not None and settings.is_particles and obj.type in {"MESH", "POINTCLOUD"}


def sph_objects(depsgraph):
    """Evaluated objects marked as SPH particles and visible in the render."""
    return [inst.object for inst in depsgraph.object_instances
            if not inst.is_instance and is_sph_object(inst.object)]


def read_attribute(data, name: str, n: int, label: str, warnings: list):
    """A point attribute as a numpy array (vectors (n, k)), or None with a warning if missing."""
    if not name:
        return None
    attr = data.attributes.get(name)
    if attr is None:
        warnings.append(f"'{label}' attribute '{name}' not found; using the default")
        return None
    if attr.domain != "POINT":
        warnings.append(f"attribute '{name}' is not on points; ignored")
        return None
    field_name, width, dtype = {
        "FLOAT": ("value", 1, np.float32), "INT": ("value", 1, np.int32), "INT8": ("value", 1, np.int32),
        "BOOLEAN": ("value", 1, bool), "FLOAT_VECTOR": ("vector", 3, np.float32),
        "FLOAT2": ("vector", 2, np.float32), "INT32_2D": ("value", 2, np.int32),
    }.get(attr.data_type, (None, 0, None))
    if field_name is None:
        warnings.append(f"attribute '{name}' has unsupported type {attr.data_type}; ignored")
        return None
    buf = np.empty(n * width, dtype)
    attr.data.foreach_get(field_name, buf)
    return buf.reshape(n, width) if width > 1 else buf


def object_positions(data) -> np.ndarray:
    """Point positions of an evaluated Mesh or PointCloud (local space)."""
    attr = data.attributes.get("position")
    n = len(attr.data) if attr is not None else 0
    pos = np.empty(n * 3, np.float32)
    if n:
        attr.data.foreach_get("vector", pos)
    return pos.reshape(n, 3)


def phase_material(settings, value: int) -> PhaseMaterial:
    """Material of a phase value, coefficients converted to per unit SPH density."""
    k = settings.density_scale
    for m in settings.phases:
        if m.value == value:
            return PhaseMaterial(tuple(m.color), m.emission * k, m.absorption * k, m.visible)
    d = DEFAULT_MATERIAL
    return PhaseMaterial(d.color, d.emission * k, d.absorption * k, d.visible)


def _matrix(obj) -> np.ndarray:
    return np.array([list(row) for row in obj.matrix_world], dtype=np.float64)


def export_particles(depsgraph) -> ExportedScene:
    """Gather every SPH object into one ParticleSet. Raises ParticleDataError when there is
    nothing renderable, with a message naming the object."""
    objects = sph_objects(depsgraph)
    if not objects:
        raise ParticleDataError("no object is marked as SPH particles (Object Properties > SPH Particles)")
    warnings, chunks = [], []
    for obj in objects:
        settings = obj.original.sph
        data = obj.data
        pos = object_positions(data)
        n = len(pos)
        if n == 0:
            seq = getattr(obj.original, "sph_sequence", None)
            if seq is not None and seq.is_sequence:        # a gap in a time series
                warnings.append(f"{obj.name}: empty frame (no particle file for this frame)")
                continue
            raise ParticleDataError(f"object '{obj.name}' has no vertices")
        w = []
        phases = read_attribute(data, settings.phase_attribute, n, "phase", w)
        if phases is not None and phases.ndim > 1:
            w.append(f"phase attribute '{settings.phase_attribute}' is a vector; using its first component")
            phases = phases[:, 0]
        mass = read_attribute(data, settings.mass_attribute, n, "mass", w)
        density = read_attribute(data, settings.density_attribute, n, "density", w)
        warnings += [f"{obj.name}: {m}" for m in w]
        chunks.append((obj, pos, phases, mass, density))

    if not chunks:
        raise EmptyFrame("; ".join(warnings))
    if len(chunks) == 1:
        obj, pos, phases, mass, density = chunks[0]
        settings = obj.original.sph
        try:
            ps = make_particle_set(pos, settings.support_radius, phases, mass, density,
                                   local_to_world=_matrix(obj))
        except ParticleDataError as exc:
            raise ParticleDataError(f"object '{obj.name}': {exc}") from exc
        materials = [phase_material(settings, v) for v in ps.phase_values]
        return ExportedScene(ps, materials, [obj.name], warnings + ps.warnings)
    return _merge_in_world(chunks, warnings)


def _merge_in_world(chunks, warnings) -> ExportedScene:
    """Several SPH objects: particles move to world space, one phase per (object, value)."""
    all_pos, all_ids, all_mass, all_density, keys, supports = [], [], [], [], [], []
    for obj, pos, phases, mass, density in chunks:
        settings = obj.original.sph
        m = _matrix(obj)
        if not np.isfinite(pos).all():
            raise ParticleDataError(f"object '{obj.name}': {int((~np.isfinite(pos).all(1)).sum())} "
                                    "particle positions are NaN or infinite")
        if settings.support_radius <= 0:
            raise ParticleDataError(f"object '{obj.name}': the support radius must be positive")
        all_pos.append(pos @ m[:3, :3].T + m[:3, 3])
        scale = abs(np.linalg.det(m[:3, :3])) ** (1 / 3)
        supports.append(settings.support_radius * scale)
        values = np.zeros(len(pos), np.int64) if phases is None else np.rint(phases).astype(np.int64)
        ids = np.empty(len(pos), np.int64)
        for v in np.unique(values):
            ids[values == v] = len(keys)
            keys.append((obj, int(v)))
        all_ids.append(ids)
        all_mass.append(np.ones(len(pos)) if mass is None else np.asarray(mass, np.float64).reshape(-1))
        all_density.append(np.ones(len(pos)) if density is None else np.asarray(density, np.float64).reshape(-1))
    support = max(supports)
    if max(supports) > 1.01 * min(supports):
        warnings.append(f"SPH objects have different support radii in world space; using the largest, {support:.4g}")
    ps = make_particle_set(np.concatenate(all_pos), support, np.concatenate(all_ids),
                           np.concatenate(all_mass), np.concatenate(all_density))
    materials = [phase_material(keys[i][0].original.sph, keys[i][1]) for i in ps.phase_values]
    return ExportedScene(ps, materials, [c[0].name for c in chunks], warnings + ps.warnings)


def export_camera(scene, camera_obj) -> Camera:
    """Camera from Blender's view frame (sensor fit, shift, aspect, ortho scale included)."""
    if camera_obj is None:
        raise ParticleDataError("the scene has no camera")
    m = camera_obj.matrix_world
    corners = [m @ v for v in camera_obj.data.view_frame(scene=scene)]
    local = [v for v in camera_obj.data.view_frame(scene=scene)]
    # identify corners by their local coordinates, not by list order
    bl = next(c for c, v in zip(corners, local) if v.x < 0 and v.y < 0)
    br = next(c for c, v in zip(corners, local) if v.x > 0 and v.y < 0)
    tl = next(c for c, v in zip(corners, local) if v.x < 0 and v.y > 0)
    rot = m.to_3x3().normalized()
    forward = -(rot.col[2])
    cam = camera_obj.data
    ortho = cam.type == "ORTHO"
    if cam.type not in {"PERSP", "ORTHO"}:
        raise ParticleDataError(f"camera type {cam.type} is not supported (use Perspective or Orthographic)")
    return Camera(np.array(m.translation), np.array(forward), np.array(bl), np.array(br - bl),
                  np.array(tl - bl), ortho, cam.clip_start, cam.clip_end)


def world_background(scene) -> tuple:
    """World colour (Background node colour x strength when the world uses nodes)."""
    world = scene.world
    if world is None:
        return (0.0, 0.0, 0.0)
    import bpy
    tree = getattr(world, "node_tree", None)
    # Blender 5 always shades the world with its nodes; 4.x only when use_nodes is on
    if tree is not None and (bpy.app.version >= (5, 0, 0) or world.use_nodes):
        for node in tree.nodes:
            if node.type == "BACKGROUND":
                c = node.inputs["Color"].default_value
                s = node.inputs["Strength"].default_value
                return (c[0] * s, c[1] * s, c[2] * s)
    return tuple(world.color)
