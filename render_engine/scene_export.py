"""Blender scene -> kernels scene: particles from the evaluated depsgraph, camera, materials
(volume, surface, transfer functions), lamps (the world: world.py). Nothing here renders; it only
translates."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..kernels.constants import MAX_PHASES, TF_SIZE
from ..kernels.material import material_from
from ..kernels.particles import ParticleDataError, holds_whole_numbers
from ..kernels.scene import (MAX_LIGHTS, Camera, Lens, Light, ParticleSet, PhaseMaterial, density_masses,
                             fill_rest_density, make_particle_set, phase_slots)
from ..scene_data.render_visibility import disabled_in_renders, rendered_objects
from ..session_state import last_tf_ranges

# A phase value without a row of its own: the table's defaults (the properties' defaults too)
DEFAULT_MATERIAL = PhaseMaterial()


@dataclass
class ExportedScene:
    particles: ParticleSet
    materials: list          # PhaseMaterial per slot
    objects: list            # names of the SPH objects in it
    warnings: list = field(default_factory=list)
    slot_labels: list = field(default_factory=list)   # "object: phase (value)" per slot
    displacement: np.ndarray | None = None   # with motion: each particle's motion over a frame,
                                             # in the particle set's space (kernels/motion.py)
    instanced: bool = False  # an object is in it through an instance (objects: its placements)
    # Phase Matte passes: slot k's matte is matte matte_index[k] (None: k); matte_labels what
    # each matte holds. Numbered by the objects' phase rows, so a matte keeps its phase in
    # every frame of a series whatever phases a frame holds
    matte_index: list | None = None
    matte_labels: list = field(default_factory=list)
    slot_values: list | None = None   # each slot's phase value in its object (read: values_by_slot)
    in_world: bool = False   # merged in world space (several placements or data-blocks), not one object's own

    @property
    def values_by_slot(self) -> list:
        """Each slot's phase value in its object (an ExportedScene made without them: one
        object's, the particle set's own)."""
        return self.particles.phase_values if self.slot_values is None else self.slot_values


class EmptyFrame(ParticleDataError):
    """Every SPH object is an empty time-series frame: the image is the background, no error."""


def is_sph_object(obj) -> bool:
    settings = getattr(obj.original, "sph", None) or getattr(obj, "sph", None)
    return settings is not None and settings.is_particles and obj.type in {"MESH", "POINTCLOUD"}


def sph_settings(obj):
    """The SPH settings (properties.SPH_PG_object) to export ``obj`` with: the evaluated copy's
    where the object is animated (keys, drivers, an animated ramp: a render's own depsgraph, as an animation
    render's, evaluates them into the copy only and writes nothing back to the original),
    else the original's (a script's edit of an unkeyed value reaches the original at once and
    the evaluated copy only once something tags the object)."""
    original = getattr(obj, "original", obj)
    return obj.sph if _animated(original) else original.sph


def _animated(original) -> bool:
    """Whether an SPH object's settings change with time: it has keys or drivers, or a phase's
    transfer-function ramp has (a texture's own; the evaluated copy points to the evaluated one)."""
    if getattr(original, "animation_data", None) is not None:
        return True
    sph = getattr(original, "sph", None)
    return sph is not None and any(m.transfer_ramp is not None and m.transfer_ramp.animation_data is not None
                                   for m in sph.phases)


@dataclass(frozen=True)
class RayVisibility:
    """What the view layer and Object › Visibility say of a depsgraph instance, as Cycles reads
    them: an instance takes its instancer's collection flags and Holdout (an Empty instancing
    a held-out collection is not held out; an Empty in a held-out collection holds out what it
    instances), and its camera and shadow visibility are its own and its instancer's."""
    holdout: bool
    indirect_only: bool
    camera: bool
    shadow: bool

    @property
    def seen_by_camera(self) -> bool:
        return self.camera and not self.indirect_only


def ray_visibility(inst, view_layer, known: dict | None = None) -> RayVisibility:
    """The RayVisibility of a depsgraph instance; ``known``: those found so far in this pass
    over the instances (a geometry-nodes scatter's thousands of instances share one)."""
    obj = inst.object
    owner = (inst.parent if inst.is_instance and inst.parent is not None else obj).original
    key = (obj.original.as_pointer(), owner.as_pointer())
    if known is not None and key in known:
        return known[key]
    both = (obj, owner)
    found = RayVisibility(bool(owner.holdout_get(view_layer=view_layer)),
                          bool(owner.indirect_only_get(view_layer=view_layer)),
                          all(getattr(o, "visible_camera", True) for o in both),
                          all(getattr(o, "visible_shadow", True) for o in both))
    if known is not None:
        known[key] = found
    return found


def sph_objects(depsgraph):
    """Evaluated objects marked as SPH particles and visible in the render."""
    rendered = rendered_objects(depsgraph.scene)
    return [inst.object for inst in depsgraph.object_instances
            if not inst.is_instance and is_sph_object(inst.object) and not disabled_in_renders(inst.object, rendered)]


@dataclass
class SPHInstance:
    """One placement of an SPH object in the render: the object itself, or an instance of it
    made by another object (a collection instance, a collection linked from another .blend,
    another object's geometry nodes) with the instancer's transform."""
    obj: object              # the evaluated object (its settings)
    matrix: np.ndarray       # (4, 4) float64 local to world of this placement
    instancer: str | None    # the instancing object's name, None for the object itself
    data: object = None      # the Mesh or PointCloud holding its points (point_sources; None: obj.data)
    geometry: object = None  # the evaluated GeometrySet that owns ``data``, kept alive with it
    visibility: object = None  # RayVisibility (None: seen by every ray)

    @property
    def name(self) -> str:
        return self.obj.name if self.instancer is None else f"{self.obj.name} (instanced by {self.instancer})"

    @property
    def points(self):
        """The Mesh or PointCloud whose points and attributes this placement draws."""
        return self.obj.data if self.data is None else self.data


def _placed_elsewhere(inst) -> bool:
    """Whether a depsgraph instance shows an SPH object somewhere else: an instance of it made by
    another object (a collection instance, another object's geometry nodes), not a part of the
    object's own evaluated geometry (its geometry nodes' instances or point cloud, which the
    object's mesh is exported without, as before instances were)."""
    if not inst.is_instance or not inst.show_self or not is_sph_object(inst.object):
        return False
    return inst.parent is None or inst.parent.original != inst.object.original


def point_count(data) -> int:
    attr = data.attributes.get("position") if data is not None else None
    return len(attr.data) if attr is not None else 0


def point_sources(obj) -> tuple[list, object]:
    """(the data-blocks holding an evaluated SPH object's points, the GeometrySet owning them):
    its own Mesh or PointCloud and, where its geometry nodes put points in the other one too
    (Mesh to Points, Distribute Points on Faces, Points to Vertices, a Join of both), that one;
    the empty ones left out ([obj.data] when every one is empty)."""
    # only a modifier makes another component (and Blender 4.5 leaks a few bytes per read of one)
    geometry = obj.evaluated_geometry() if len(getattr(obj, "modifiers", ())) else None
    other = None
    if geometry is not None:
        other = {"MESH": geometry.pointcloud, "POINTCLOUD": geometry.mesh}.get(obj.type)
    sources = [d for d in (obj.data, other) if point_count(d)]
    return (sources or [obj.data]), geometry


def sph_instances(depsgraph) -> list[SPHInstance]:
    """Every placement of an SPH object the render shows: the objects (sph_objects) and their
    instances by other objects, each with its own world matrix, one per data-block holding
    points (point_sources)."""
    out, placed, rendered, known = [], set(), rendered_objects(depsgraph.scene), {}
    for inst in depsgraph.object_instances:
        if not (is_sph_object(inst.object) and not disabled_in_renders(inst.object, rendered) if not inst.is_instance
                else _placed_elsewhere(inst)):
            continue
        matrix = np.array(inst.matrix_world, np.float64)
        if not inst.is_instance:
            obj, instancer = inst.object, None
        else:
            # an instance's object lives only as long as the iteration (Blender 4.5 crashes
            # reading it afterwards): its source object's evaluated copy, which the depsgraph keeps
            obj = inst.object.original.evaluated_get(depsgraph)
            instancer = inst.parent.original.name if inst.parent is not None else "an instancer"
            # the depsgraph lists an instance once per component of its object's geometry (a
            # mesh and a point cloud): one placement, which point_sources reads whole
            key = (instancer, obj.original.as_pointer(), matrix.tobytes())
            if key in placed:
                continue
            placed.add(key)
        sources, geometry = point_sources(obj)
        visibility = ray_visibility(inst, depsgraph.view_layer, known)
        out += [SPHInstance(obj, matrix, instancer, data, geometry, visibility) for data in sources]
    return out


def unseen_particles(placed: SPHInstance, shadows: bool, warnings: list) -> bool:
    """Whether a placement is left out because no camera ray sees it (Ray Visibility › Camera
    off, an Indirect Only collection); what this engine does not read of its visibility is
    said: particles cast no shadow without being seen, and are never held out."""
    vis = placed.visibility
    if vis is None:
        return False
    if not vis.seen_by_camera:
        warnings.append(f"{placed.name}: hidden from the camera (Ray Visibility › Camera off or an Indirect Only "
                        f"collection): left out of the render{', its shadow too' if shadows else ''}")
        return True
    if vis.holdout:
        warnings.append(f"{placed.name}: Holdout (the object's or its collection's) is not read for particle "
                        "objects: it renders as usual")
    if shadows and not vis.shadow:
        warnings.append(f"{placed.name}: Ray Visibility › Shadow off is not read for particle objects: "
                        "it casts its shadow")
    return False


def has_sph_instances(depsgraph) -> bool:
    """Whether an SPH object is shown through another object's instance too."""
    return any(_placed_elsewhere(inst) for inst in depsgraph.object_instances)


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


def find_phase(settings, value: int):
    """The object's material row for a phase value, or None."""
    for m in settings.phases:
        if m.value == value:
            return m
    return None


def ramp_table(tex, size: int = TF_SIZE) -> np.ndarray:
    """(size, 4) RGBA table of a texture's colour ramp sampled at 0..1 (alpha = opacity)."""
    ramp = tex.color_ramp
    return np.array([tuple(ramp.evaluate(i / (size - 1))) for i in range(size)], np.float32)


def transfer_problem(m) -> str | None:
    """Why a phase row's transfer function cannot be used (None if it can or is off)."""
    if not m.use_transfer:
        return None
    tex = m.transfer_ramp
    if tex is None:
        return "has no colour ramp (Add Transfer Function)"
    if not tex.use_color_ramp or tex.color_ramp is None:
        return f"texture '{tex.name}' has no colour ramp (Use Color Ramp is off)"
    return None


def phase_material(settings, value: int, use_transfer: bool | None = None) -> PhaseMaterial:
    """Material of a phase value, volume coefficients converted to per unit SPH density (x the
    object's density scale; the rest density is left to the renderer, which measures it per
    phase from the data). ``use_transfer`` False forces the constant material (the attribute
    is missing); None: use the row's transfer function if it has a ramp."""
    k = settings.density_scale
    m = find_phase(settings, value)
    if m is None:
        return material_from(DEFAULT_MATERIAL, k)
    if use_transfer is None:
        use_transfer = m.use_transfer and transfer_problem(m) is None
    return material_from(m, k, transfer=ramp_table(m.transfer_ramp) if use_transfer else None)


def attribute_component(data, name: str, component: str, n: int):
    """Per-particle float64 values of a point attribute (a vector's magnitude or one axis), or
    None when the object has no such point attribute. Raises nothing."""
    from ..scene_data.attributes import resolve_attribute
    resolved = resolve_attribute(data, name, component)
    if resolved is None:
        return None
    w = []
    arr = read_attribute(data, name, n, "transfer function", w)
    if arr is None:
        return None
    arr = np.asarray(arr, np.float64)
    if arr.ndim == 1:
        return arr
    if resolved[1] == "MAGNITUDE":
        return np.linalg.norm(arr, axis=1)
    return arr[:, "XYZ".index(resolved[1])]


def normalise(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(A - lo) / (hi - lo), non-finite -> 0: lo at the ramp's left end and hi at its right, so
    a range with lo > hi runs the ramp backwards; a zero-width range maps to 0, 0.5 or 1."""
    values = np.where(np.isfinite(values), values, lo)
    if hi == lo:
        return np.where(values < lo, 0.0, np.where(values > lo, 1.0, 0.5))
    return (values - lo) / (hi - lo)


def auto_range(values, mode: str = "AUTO") -> tuple:
    """(lo, hi) of the finite values: min to max (AUTO) or the RANGE_PERCENTILES (robust to a
    few outliers); (0, 1) without finite values."""
    from ..scene_data.attributes import RANGE_PERCENTILES
    finite = values[np.isfinite(values)]
    if not len(finite):
        return 0.0, 1.0
    if mode == "PERCENTILES":
        lo, hi = np.percentile(finite, RANGE_PERCENTILES)
        return float(lo), float(hi)
    return float(finite.min()), float(finite.max())


def transfer_attributes(parts, slot_rows, warnings):
    """The transfer-function coordinate of every particle: the value of its phase's chosen
    attribute, normalised to that phase's range (auto: min/max over the phase's particles).

    parts: [(label, data, n, slots (n,))] in particle order; slot_rows: material row per slot
    (or None). Returns (t (N,) or None when no phase maps an attribute, usable per slot): a
    phase whose attribute is missing (or whose ramp is) falls back to the constant material,
    with a warning."""
    total = sum(p[2] for p in parts)
    usable = [row is not None and row.use_transfer for row in slot_rows]
    for k, row in enumerate(slot_rows):
        if usable[k] and transfer_problem(row):
            warnings.append(f"phase '{row.name}' ({row.value}): the transfer function {transfer_problem(row)}; "
                            "the constant material is used")
            usable[k] = False
    if not any(u and row.tf_attribute_name for u, row in zip(usable, slot_rows)):
        return None, usable                 # nothing to read: no pass over the particles
    raw = np.zeros(total)
    offset = 0
    for label, data, n, slots in parts:
        cache = {}
        for k in np.flatnonzero(np.bincount(slots, minlength=len(slot_rows))):
            row = slot_rows[k]
            if not usable[k] or not row.tf_attribute_name:
                continue
            key = (row.tf_attribute_name, row.tf_component)
            if key not in cache:
                cache[key] = attribute_component(data, *key, n)
            vals = cache[key]
            if vals is None:
                what = key[0] if key[1] in ("VALUE", "MAGNITUDE") else f"{key[0]}.{key[1].lower()}"
                warnings.append(f"{label}: phase '{row.name}' ({row.value}): transfer-function attribute "
                                f"'{what}' not found on the object; the constant material is used")
                usable[k] = False
                continue
            idx = np.nonzero(slots == k)[0]
            raw[offset + idx] = vals[idx]
        offset += n
    all_slots = parts[0][3] if len(parts) == 1 else np.concatenate([p[3] for p in parts])
    t = np.zeros(total)
    for k, row in enumerate(slot_rows):
        if not usable[k] or not row.tf_attribute_name:
            continue
        mask = all_slots == k
        a = raw[mask]
        if row.tf_range in ("AUTO", "PERCENTILES"):
            lo, hi = auto_range(a, row.tf_range)
            last_tf_ranges[(row.id_data.name, row.value)] = (lo, hi)
        else:
            lo, hi = row.tf_min, row.tf_max
        t[mask] = normalise(a, lo, hi)
    return t, usable


def particle_arrays(obj, data, settings, n: int, warnings: list) -> tuple:
    """(phases, masses, densities) of the ``n`` points of ``data`` (an SPH object's mesh, or
    anything with its attributes) by ``settings`` (its SPH settings): with a density and no mass
    attribute and a particle volume, masses = volume x each phase's rest density and invalid
    densities read as it. Each a float or int array, or None where the attribute is not set."""
    w = []
    phases = read_attribute(data, settings.phase_attribute, n, "phase", w)
    if phases is not None and phases.ndim > 1:
        w.append(f"phase attribute '{settings.phase_attribute}' is a vector; using its first component")
        phases = phases[:, 0]
    mass = read_attribute(data, settings.mass_attribute, n, "mass", w)
    density = read_attribute(data, settings.density_attribute, n, "density", w)
    for what, name, values in (("Mass", settings.mass_attribute, mass),
                               ("Density", settings.density_attribute, density)):
        if values is not None and values.ndim > 1:
            raise ParticleDataError(f"object '{obj.name}': its {what} Attribute '{name}' is a vector: choose a "
                                    "scalar (float or integer) attribute, or none")
    warnings += [f"{obj.name}: {m}" for m in w]
    phases = check_phase_values(obj, phases)
    if mass is None and density is not None and settings.particle_volume > 0:
        rest = {row.value: row.rest_density for row in settings.phases if row.rest_density > 0}
        mass = density_masses(density, phases, settings.particle_volume, rest)
        density = fill_rest_density(density, phases, rest)
    return phases, mass, density


def check_phase_values(obj, phases):
    """A float phase attribute is fine if it holds whole numbers; else a readable error."""
    if phases is None or np.issubdtype(phases.dtype, np.integer) or phases.dtype == bool:
        return phases
    if not holds_whole_numbers(phases):
        raise ParticleDataError(
            f"object '{obj.name}': the phase attribute '{sph_settings(obj).phase_attribute}' is a float "
            "attribute with non-integer values; choose an integer attribute")
    return np.rint(phases).astype(np.int64)


def _matrix(obj) -> np.ndarray:
    return np.array([list(row) for row in obj.matrix_world], dtype=np.float64)


def matte_numbering(keys) -> tuple[list, list]:
    """(each slot's matte, each matte's label) for the slots' (object, phase value) ``keys``:
    each object's phase rows in value order, objects in their first slot's order, then the
    values without a row (so a row's matte never moves); mattes past the last merged into it."""
    objects = list(dict.fromkeys(obj for obj, _ in keys))
    order = []
    for obj in objects:
        order += [(obj, v) for v in sorted({m.value for m in sph_settings(obj).phases})]
    order += sorted((key for key in dict.fromkeys(keys) if key not in order), key=lambda k: (objects.index(k[0]), k[1]))
    index = {key: min(k, MAX_PHASES - 1) for k, key in enumerate(order)}
    labels = [slot_label(*key) for key in order[:MAX_PHASES]]
    if len(order) > MAX_PHASES:
        labels[-1] += f" (and {len(order) - MAX_PHASES} more)"
    return [index[key] for key in keys], labels


def slot_label(obj, value: int) -> str:
    """What a phase slot holds, for the panels: "object: phase name (value)"."""
    row = find_phase(sph_settings(obj), value)
    return f"{obj.name}: {row.name if row is not None else 'phase'} ({value})"


def frame_motion(obj, data, n: int, fps: float, warnings: list) -> np.ndarray:
    """(n, 3) float32: how far each point moves in a frame by the object's velocity attribute,
    in its local units (zeros, and a warning, without one)."""
    s = sph_settings(obj)
    w = []
    velocity = read_attribute(data, s.velocity_attribute, n, "velocity", w)
    if velocity is not None and (velocity.ndim != 2 or velocity.shape[1] != 3):
        w.append(f"velocity attribute '{s.velocity_attribute}' is not a 3D vector; ignored")
        velocity = None
    if velocity is None:
        warnings += [f"{obj.name}: {m}; its particles are not motion blurred" for m in w or
                     ["no velocity attribute is set"]]
        return np.zeros((n, 3), np.float32)
    per_frame = s.velocity_scale / (fps if s.velocity_unit == "SECOND" else 1.0)
    seq = getattr(getattr(obj, "original", obj), "sph_source", None)
    if s.velocity_unit == "SECOND" and seq is not None and seq.is_sequence:
        # a scene frame shows every frame_step-th file: it spans that many files' time
        per_frame *= max(1, seq.frame_step)
    motion = velocity.astype(np.float32) * np.float32(per_frame)
    bad = ~np.isfinite(motion).all(axis=1)
    if bad.any():
        warnings.append(f"{obj.name}: {int(bad.sum())} particle velocities are NaN or infinite; those do not move")
        motion[bad] = 0.0
    return motion


def export_particles(depsgraph, motion: bool = False) -> ExportedScene:
    """Gather every SPH object into one ParticleSet. Raises ParticleDataError when there is
    nothing renderable, with a message naming the object. ``motion``: also each particle's
    motion over a frame (ExportedScene.displacement, from the objects' velocity attributes)."""
    scene = depsgraph.scene
    fps = scene.render.fps / scene.render.fps_base
    placements = sph_instances(depsgraph)
    if not placements:
        if any(is_sph_object(obj) for obj in scene.objects):
            # another view layer's (or hidden here): an error would cancel the render and
            # lose every layer's result, so this layer comes out empty, with the warning
            raise EmptyFrame(f"view layer '{depsgraph.view_layer.name}' shows no SPH particles: it renders "
                             "as the background (this engine draws meshes only with particles)")
        raise ParticleDataError("no object is marked as SPH particles (Object Properties > SPH Particles)")
    warnings, chunks = [], []
    shadows = bool(getattr(getattr(scene, "sph", None), "use_shadows", False))
    for placed in placements:
        if unseen_particles(placed, shadows, warnings):
            continue
        obj = placed.obj
        settings = sph_settings(obj)
        data = placed.points
        pos = object_positions(data)
        n = len(pos)
        seq = getattr(obj.original, "sph_source", None)
        if seq is not None and seq.is_sequence and getattr(obj.original.data, "library", None) is not None:
            warnings.append(f"{obj.name}: a time series linked from {obj.original.data.library.filepath} "
                            "shows the frame it was saved with (append it instead to follow the frames)")
        if n == 0:
            if seq is not None and seq.is_sequence:        # a gap in a time series
                warnings.append(f"{obj.name}: empty frame (no particle file for this frame)")
                continue
            raise ParticleDataError(f"object '{obj.name}' has no vertices")
        phases, mass, density = particle_arrays(obj, data, settings, n, warnings)
        moves = frame_motion(obj, data, n, fps, warnings) if motion else None
        chunks.append((placed, pos, phases, mass, density, moves))

    if not chunks:
        raise EmptyFrame("; ".join(warnings))
    instanced = any(c[0].instancer is not None for c in chunks)
    if len(chunks) == 1:
        placed, pos, phases, mass, density, moves = chunks[0]
        obj = placed.obj
        settings = sph_settings(obj)
        try:
            slotted = phase_slots(phases) if phases is not None else (np.zeros(len(pos), np.uint8), [0], [])
            rows = [find_phase(settings, v) for v in slotted[1]]
            t, usable = transfer_attributes([(obj.name, placed.points, len(pos), slotted[0])], rows, warnings)
            ps = make_particle_set(pos, settings.support_radius, phases, mass, density, attribute=t,
                                   local_to_world=placed.matrix, slots=slotted)
        except ParticleDataError as exc:
            raise ParticleDataError(f"object '{placed.name}': {exc}") from exc
        materials = [phase_material(settings, v, usable[k]) for k, v in enumerate(ps.phase_values)]
        labels = [slot_label(obj, v) for v in ps.phase_values]
        mattes, matte_labels = matte_numbering([(obj, v) for v in ps.phase_values])
        return ExportedScene(ps, materials, [placed.name], warnings + ps.warnings, labels, moves, instanced,
                             matte_index=mattes, matte_labels=matte_labels, slot_values=list(ps.phase_values))
    return _merge_in_world(chunks, warnings, motion, instanced)


def _merge_in_world(chunks, warnings, motion: bool, instanced: bool = False) -> ExportedScene:
    """Several SPH placements: particles move to world space, one phase per (object, value)
    (an object's instances share its phases)."""
    all_pos, all_ids, all_mass, all_density, keys, supports = [], [], [], [], [], []
    parts, all_moves, slot_of = [], [], {}
    for placed, pos, phases, mass, density, moves in chunks:
        obj = placed.obj
        settings = sph_settings(obj)
        m = placed.matrix
        if not np.isfinite(pos).all():
            raise ParticleDataError(f"object '{placed.name}': {int((~np.isfinite(pos).all(1)).sum())} "
                                    "particle positions are NaN or infinite")
        if settings.support_radius <= 0:
            raise ParticleDataError(f"object '{placed.name}': the support radius must be positive")
        all_pos.append(pos @ m[:3, :3].T + m[:3, 3])
        if moves is not None:
            all_moves.append(moves @ m[:3, :3].T.astype(np.float32))
        scale = abs(np.linalg.det(m[:3, :3])) ** (1 / 3)
        supports.append(settings.support_radius * scale)
        values = np.zeros(len(pos), np.int64) if phases is None else np.rint(phases).astype(np.int64)
        ids = np.empty(len(pos), np.int64)
        for v in np.unique(values):
            key = (obj.original.as_pointer(), int(v))     # the ID: a linked object may share a local one's name
            if key not in slot_of:
                slot_of[key] = len(keys)
                keys.append((obj, int(v)))
            ids[values == v] = slot_of[key]
        all_ids.append(ids)
        parts.append((obj.name, placed.points, len(pos), np.minimum(ids, MAX_PHASES - 1).astype(np.uint8)))
        # the object's density field goes with it, as a scaled Cycles volume's does (what one
        # object alone renders, in its own space along world lengths): each particle's mass
        # grows by the volume its placement scales space by, which its world density divides by
        volume_scale = abs(np.linalg.det(m[:3, :3]))
        all_mass.append(np.full(len(pos), volume_scale) if mass is None
                        else np.asarray(mass, np.float64).reshape(-1) * volume_scale)
        all_density.append(np.ones(len(pos)) if density is None else np.asarray(density, np.float64).reshape(-1))
    # each object's particles keep their support radius (in world units)
    own = np.concatenate([np.full(len(c[1]), s, np.float64) for c, s in zip(chunks, supports)])
    # slot k holds key k (ids are numbered in order; ids past the last slot are merged into it)
    rows = [find_phase(sph_settings(keys[i][0]), keys[i][1]) for i in range(min(len(keys), MAX_PHASES))]
    t, usable = transfer_attributes(parts, rows, warnings)
    if len(keys) > MAX_PHASES:
        # said by object and phase (the particle set would name the slot numbers as phases)
        merged = [slot_label(*key) for key in keys[MAX_PHASES - 1:]]
        warnings.append(f"{len(keys)} phases in the objects, at most {MAX_PHASES} are rendered: "
                        f"{', '.join(merged)} are drawn with the material of {merged[0]}")
    ps = make_particle_set(np.concatenate(all_pos), max(supports),
                           np.minimum(np.concatenate(all_ids), MAX_PHASES - 1),
                           np.concatenate(all_mass), np.concatenate(all_density), attribute=t, supports=own)
    materials = [phase_material(sph_settings(keys[i][0]), keys[i][1], usable[k])
                 for k, i in enumerate(ps.phase_values)]
    labels = [slot_label(*keys[i]) for i in ps.phase_values]
    mattes, matte_labels = matte_numbering([keys[i] for i in ps.phase_values])
    displacement = np.concatenate(all_moves).astype(np.float32) if motion else None
    return ExportedScene(ps, materials, list(dict.fromkeys(c[0].name for c in chunks)), warnings + ps.warnings,
                         labels, displacement,
                         instanced, matte_index=mattes, matte_labels=matte_labels,
                         slot_values=[keys[i][1] for i in ps.phase_values], in_world=True)


def export_camera(scene, camera_obj, matrix=None, shift_x: float | None = None) -> Camera:
    """Camera from Blender's view frame (sensor fit, shift, aspect, ortho scale included), or a
    panoramic camera's projection (panorama_camera). ``matrix`` and ``shift_x``: a view's pose
    and horizontal shift (RenderEngine.camera_model_matrix and camera_shift_x of a stereo
    view, the camera's without its scale, as Cycles takes it) instead of the object's."""
    if camera_obj is None:
        raise ParticleDataError("the scene has no camera")
    if camera_obj.type != "CAMERA":
        # Blender lets any object be the scene's camera; this engine needs a camera's lens
        raise ParticleDataError(f"the scene's camera '{camera_obj.name}' is a {camera_obj.type.lower()} object, "
                                "not a camera: choose a Camera object (Scene Properties > Camera)")
    if camera_obj.data.type == "PANO":
        return panorama_camera(scene, camera_obj, matrix)
    m = camera_obj.matrix_world if matrix is None else matrix
    local = [v for v in camera_obj.data.view_frame(scene=scene)]
    # the corners from the eye, in float64: mathutils' float32 `m @ v` rounds them to the
    # eye's precision (the frame lies a unit from an eye 1e7 from the origin: every corner one point)
    pose = np.array([list(row) for row in m], np.float64)
    origin = pose[:3, 3]
    from_eye = [pose[:3, :3] @ np.array(v, np.float64) for v in local]
    # identify corners by their local coordinates, not by list order
    bl = next(c for c, v in zip(from_eye, local) if v.x < 0 and v.y < 0)
    br = next(c for c, v in zip(from_eye, local) if v.x > 0 and v.y < 0)
    tl = next(c for c, v in zip(from_eye, local) if v.x < 0 and v.y > 0)
    rot = m.to_3x3().normalized()
    forward = -(rot.col[2])
    cam = camera_obj.data
    ortho = cam.type == "ORTHO"
    if cam.type not in {"PERSP", "ORTHO"}:
        raise ParticleDataError(f"camera type {cam.type} is not supported (use Perspective or Orthographic)")
    bl, right, up = origin + bl, br - bl, tl - bl
    if shift_x is not None and shift_x != cam.shift_x:
        # Blender's shift is in units of the frame's fitted side (the longer one with Auto)
        width, height = np.linalg.norm(right), np.linalg.norm(up)
        fit = cam.sensor_fit
        side = width if fit == "HORIZONTAL" or (fit == "AUTO" and width >= height) else height
        bl = bl + (shift_x - cam.shift_x) * side * right / width
    return Camera(origin, np.array(forward), bl, right, up, ortho, cam.clip_start, cam.clip_end,
                  camera_lens(camera_obj))


def panorama_camera(scene, camera_obj, matrix=None) -> Camera:
    """A panoramic camera (Equirectangular with its latitude and longitude range, Fisheye
    Equidistant with its field of view, Fisheye Equisolid with its lens, field of view and the
    sensor as its Sensor Fit gives it for the frame's aspect), as Cycles maps it; clip distances
    along the ray; its Depth of Field as Cycles' panoramic lens (render.cl camera_ray)."""
    from ..kernels.scene import PANORAMA_KINDS
    cam = camera_obj.data
    kind = cam.panorama_type
    if kind not in PANORAMA_KINDS:
        names = ", ".join(k.replace("_", " ").title() for k in PANORAMA_KINDS)
        raise ParticleDataError(f"panorama type {kind} is not supported (use {names})")
    if kind == "EQUIRECTANGULAR":
        values = (cam.longitude_min, cam.longitude_max - cam.longitude_min,
                  cam.latitude_min, cam.latitude_max - cam.latitude_min)
    elif kind == "FISHEYE_EQUIDISTANT":
        values = (0.5 * cam.fisheye_fov, 0.0, 0.0, 0.0)
    else:
        r = scene.render
        aspect = (r.resolution_x * r.pixel_aspect_x) / (r.resolution_y * r.pixel_aspect_y)
        # Auto fits the Sensor Width to the frame's longer side, the others its named side
        fit = cam.sensor_fit if cam.sensor_fit != "AUTO" else ("HORIZONTAL" if aspect >= 1 else "VERTICAL")
        if fit == "HORIZONTAL":
            width = cam.sensor_width
            height = width / aspect
        else:
            height = cam.sensor_width if cam.sensor_fit == "AUTO" else cam.sensor_height
            width = height * aspect
        values = (cam.fisheye_lens, 0.5 * cam.fisheye_fov, width, height)
    m = camera_obj.matrix_world if matrix is None else matrix
    rot = m.to_3x3().normalized()
    origin = np.array(m.translation)
    forward, right, up = -np.array(rot.col[2]), np.array(rot.col[0]), np.array(rot.col[1])
    return Camera(origin, forward, origin + forward, right, up, False, cam.clip_start, cam.clip_end,
                  camera_lens(camera_obj), panorama=kind, panorama_values=tuple(float(x) for x in values))


def camera_lens(camera_obj) -> Lens:
    """The thin lens of a camera's Depth of Field, read as Cycles reads it: an aperture radius
    of Focal Length / (2 F-Stop) (the focal length in mm taken as metres / 1000, so the blur
    depends on the scene's scale as in Cycles), 1 / (2 F-Stop) for an orthographic camera;
    the focus distance along the view to the Focus Object (or its bone) where one is set."""
    cam = camera_obj.data
    dof = cam.dof
    if not dof.use_dof:
        return Lens()
    fstop = max(dof.aperture_fstop, 1e-5)
    radius = 1.0 / (2.0 * fstop) if cam.type == "ORTHO" else cam.lens * 1e-3 / (2.0 * fstop)
    return Lens(radius, focus_distance(camera_obj), dof.aperture_blades, dof.aperture_rotation, dof.aperture_ratio)


def focus_distance(camera_obj) -> float:
    """Depth of the Focus Object's origin (or of its Focus Bone's head) along the camera's
    view; the Focus Distance where no object is set."""
    dof = camera_obj.data.dof
    target = dof.focus_object
    if target is None:
        return float(dof.focus_distance)
    where = target.matrix_world
    bone = target.pose.bones.get(dof.focus_subtarget) if target.pose and dof.focus_subtarget else None
    if bone is not None:
        where = where @ bone.matrix
    m = camera_obj.matrix_world
    view = -np.array(m.to_3x3().normalized().col[2])
    return float(abs(np.dot(view, np.array(where.translation) - np.array(m.translation))))


def lamp_radiance(lamp):
    """(colour, strength) of a lamp as Cycles reads them (blender/light.cpp): colour x the
    blackbody colour of its Temperature when that is on, strength x 2^Exposure."""
    colour = tuple(lamp.color)
    if getattr(lamp, "use_temperature", False):
        colour = tuple(c * t for c, t in zip(colour, lamp.temperature_color))
    return colour, float(lamp.energy) * 2.0 ** float(getattr(lamp, "exposure", 0.0))


def area_light(lamp, matrix, colour, strength) -> Light:
    """An Area lamp as a kernels Light: its Shape's rectangle or ellipse (Size, Size Y; Square
    and Disk of Size), both half extents through the object's matrix (scale included), and its
    Spread."""
    from mathutils import Vector
    width = lamp.size
    height = lamp.size_y if lamp.shape in ("RECTANGLE", "ELLIPSE") else lamp.size
    basis = matrix.to_3x3()
    half_u, half_v = basis @ Vector((0.5 * width, 0.0, 0.0)), basis @ Vector((0.0, 0.5 * height, 0.0))
    return Light("AREA", colour, strength, tuple(matrix.translation), 0.0, half_u=tuple(half_u),
                 half_v=tuple(half_v), round=lamp.shape in ("DISK", "ELLIPSE"),
                 spread=float(getattr(lamp, "spread", math.pi)))


def _unsupported(obj, lamp) -> list[str]:
    """What of a lamp's settings the renderer cannot do, one message each."""
    problems = []
    if lamp.type == "SPOT":
        scale = obj.matrix_world.to_scale()
        if max(scale) - min(scale) > 1e-4 * max(scale):
            problems.append(f"lamp '{obj.name}': the Spot's non-uniform scale ({scale.x:.3g}, {scale.y:.3g}, "
                            f"{scale.z:.3g}) does not squash its cone here (Cycles' does); the cone stays round")
    return problems


def fold_volume_factor(materials, factors, warnings):
    """Blender's *Light › Influence › Volume* scales a lamp's in-scattered light only. The
    renderer has one light table for surfaces and volumes, so the factor f goes into the
    phases: scattering x f, absorption + (1 - f) x scattering keeps the extinction (and the
    shadows) and scales in-scattering by f, exactly when every lamp has the same factor; for
    different factors their mean is used, with a warning. Returns the materials."""
    if not factors:
        return materials
    f = float(np.mean(factors))
    if max(factors) - min(factors) > 1e-6:
        warnings.append(f"lamps have different Volume factors ({', '.join(f'{v:g}' for v in factors)}); "
                        f"their mean {f:.3g} scales every lamp's in-scattering (one factor per lamp is not "
                        "supported yet)")
    if abs(f - 1.0) < 1e-9:
        return materials
    return [replace(m, scattering=m.scattering * f, absorption=m.absorption + (1.0 - f) * m.scattering)
            for m in materials]


def export_lights(depsgraph, exported: ExportedScene | None = None):
    """Sun, Point, Spot and Area lamps visible in the render as kernels Lights (world space), at most
    MAX_LIGHTS (the brightest); other lamp types are skipped. Colour, strength, Exposure and
    Temperature as Cycles reads them (``lamp_radiance``); the lamps' Volume factor is folded
    into ``exported``'s materials when given (``fold_volume_factor``). Returns (lights,
    warnings)."""
    from mathutils import Vector
    found, warnings, factors = [], [], {}
    rendered = rendered_objects(depsgraph.scene)
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "LIGHT" or disabled_in_renders(obj, rendered):
            continue
        lamp = obj.data
        m = inst.matrix_world.copy()
        colour, strength = lamp_radiance(lamp)
        if lamp.type == "SUN":
            d = (m.to_3x3() @ Vector((0.0, 0.0, -1.0))).normalized()
            light = Light("SUN", colour, strength, tuple(d), float(lamp.angle))
        elif lamp.type == "POINT":
            light = Light("POINT", colour, strength, tuple(m.translation), float(lamp.shadow_soft_size))
        elif lamp.type == "SPOT":
            axis = (m.to_3x3() @ Vector((0.0, 0.0, -1.0))).normalized()
            light = Light("SPOT", colour, strength, tuple(m.translation), float(lamp.shadow_soft_size),
                          axis=tuple(axis), spot_size=float(lamp.spot_size), spot_blend=float(lamp.spot_blend))
        elif lamp.type == "AREA":
            if getattr(getattr(lamp, "cycles", None), "is_portal", False):
                continue                                 # a portal guides Cycles' sampling, emits nothing
            light = area_light(lamp, m, colour, strength)
            if not light.area > 0.0:
                warnings.append(f"lamp '{obj.name}': an Area lamp of no area gives no light; skipped")
                continue
        else:
            warnings.append(f"lamp '{obj.name}': {lamp.type.title()} lamps are not supported "
                            "(Sun, Point, Spot and Area only); skipped")
            continue
        # Cast Shadow: off, neither particles nor meshes shadow its light (as in Cycles)
        found.append((obj.name, replace(light, casts_shadow=bool(getattr(lamp, "use_shadow", True)))))
        factors[obj.name] = float(getattr(lamp, "volume_factor", 1.0))
        warnings += _unsupported(obj, lamp)
    found.sort(key=lambda item: item[0])
    if len(found) > MAX_LIGHTS:
        order = sorted(range(len(found)), key=lambda i: -found[i][1].strength * max(found[i][1].color))
        keep = sorted(order[:MAX_LIGHTS])
        dropped = sorted(found[i][0] for i in order[MAX_LIGHTS:])
        warnings.append(f"{len(found)} lamps, at most {MAX_LIGHTS} are used: skipped the dimmest "
                        f"({', '.join(dropped)})")
        found = [found[i] for i in keep]
    if exported is not None:
        exported.materials = fold_volume_factor(exported.materials, [factors[n] for n, _ in found], warnings)
    return [light for _, light in found], warnings
