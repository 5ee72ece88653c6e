"""Which solver wrote a file, and what follows from its conventions: the up axis, the support
radius its sibling scene/case file states, and the spacing rule when nothing else is known.

Recognised (evidence in this order: a sibling configuration file, the file name, the VTK title,
the attribute names):

=============  ========================================  ==========================================
solver         output                                    conventions
=============  ========================================  ==========================================
SPlisHSPlasH   ``<out>/partio/ParticleData_<fluid>_<n>``  Y up (gravitation (0, -9.81, 0)); cubic
               ``.bgeo``, ``<out>/vtk/ParticleData_*``    spline, support = 4 x particleRadius =
               ``.vtk`` (title "SPlisHSPlasH particle     2 x initial spacing; the scene file is
               data"), ``rb_particle_data_<i>_<n>.vtk``;  copied to ``<out>/scene/<name>.json``
               density, no mass                           (``Configuration.particleRadius``,
                                                          default 0.025); mass = density0 x
                                                          (2 r)^3 per fluid (``Materials[].
                                                          density0`` of the fluid's id, default
                                                          1000)
DualSPHysics   ``<case>_out/<case>.xml`` (GenCase), VTK/  Z up; Wendland (or cubic), support 2h,
               CSV with ``Idp``, ``Rhop``/``Rho``,        h = coefh sqrt(3) dp (3D), the case file
               ``Type``, ``Mk``; density, no mass; the    holds ``execution/constants/h``, a bi4
               native ``data/Part_<nnnn>.bi4``            ``H``; ``Part_Head.ibi4``'s ``Gravity``
PySPH          HDF5 ``particles/<array>/arrays``          Z up; cubic spline, support 2h, h in the
                                                          file (hdx 1.2 - 1.3 x dx)
Houdini        any other ``.bgeo``                         Y up
Phantom        native dumps (readers/phantom.py), HDF5   Z up; M4 cubic spline, support 2h, h in
               dumps (``particles/xyz``)                  the file; rho = m (hfact / h)^3
GPUSPH         ``PART_<n>.vtp`` (VTKWriter) with ``Part    Z up; Wendland, support 2h, h = 1.3 dp
               type``, ``Part flags``, ``Part id``        (its problems' set_smoothing(1.3))
=============  ========================================  ==========================================

GPUSPH's and DualSPHysics' particle kinds (``SOLVER_KINDS``) name the phases and tell their
fluids apart. Everything else is Z up with PySPH's spacing rule (support 2.6 x spacing, readers/support.py).
Only small files beside the particle file (or one directory up, where the solvers put them)
are read, so a big output folder costs nothing.
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass

import numpy as np

from ._common import normalise_name
from ._particles import MAX_PHASES
from .support import SUPPORT_PER_SPACING

SPLISHSPLASH, DUALSPHYSICS, PYSPH, HOUDINI, PHANTOM, GPUSPH = (
    "SPlisHSPlasH", "DualSPHysics", "PySPH", "Houdini", "Phantom", "GPUSPH")
MAX_CONFIG_BYTES = 4 << 20             # a scene or case file is a few kB; skip anything big

_SPLISH_NAME = re.compile(r"^(ParticleData_.+_\d+|rb_particle_data_\d+_\d+|rb_data_\d+_\d+)\.(bgeo|vtk)$", re.I)
_SPLISH_FLUID = re.compile(r"^ParticleData_(.+)_\d+\.(bgeo|vtk)$", re.I)
_SPLISH_BODY = re.compile(r"^rb_data_(\d+)_\d+\.vtk$", re.I)
_DUALSPH_NAME = re.compile(r"^Part[A-Za-z]*_\d{4,}\.(vtk|csv|ply)$")
_DUALSPH_ATTRIBUTES = {"idp", "rhop", "mk"}
# GPUSPH's VTKWriter names its particle info arrays so (with a space): nobody else does
_GPUSPH_ATTRIBUTES = {"Part type", "Part flags", "Part id"}

#: support radius per mean nearest-neighbour spacing when only the spacing is known
SPACING_RULES = {
    SPLISHSPLASH: (2.0, "support = 2 x initial spacing (4 x particle radius), SPlisHSPlasH"),
    DUALSPHYSICS: (2.0 * math.sqrt(3.0), "support = 2h, h = coefh sqrt(3) dp with coefh 1, DualSPHysics"),
    # GPUSPH's problems set the smoothing length with set_smoothing(1.3): h = 1.3 dp, and its
    # Wendland kernel reaches 2h
    GPUSPH: (2.6, "support = 2h, h = 1.3 dp (set_smoothing(1.3)), GPUSPH's Wendland kernel"),
}
DEFAULT_SPACING_RULE = (SUPPORT_PER_SPACING, "support = 2h, h = 1.3 x spacing, PySPH's cubic spline")
#: up axis of a solver's world when no configuration file says where gravity points
SOLVER_UP = {SPLISHSPLASH: "Y", HOUDINI: "Y"}
#: SPlisHSPlasH's rest density of a fluid whose material does not set density0
SPLISHSPLASH_DENSITY0 = 1000.0
#: SPlisHSPlasH's output files per simulated second where its scene file sets no dataExportFPS
SPLISHSPLASH_EXPORT_FPS = 25.0
#: SPlisHSPlasH's particle volume per (2 x particleRadius)^3. The obstacle_akinci run
#: (SPlisHSPlasH 2.19) has mass = density0 (2r)^3 exactly: its densities / kernel sums are
#: 0.005832 = 1000 x 0.018^3 (and its run_info.json says so); the 2.16 sources scale the volume
#: by 0.8. Used only where no density in the file determines the volume (readers/guess.py fits
#: it to the densities first, which is right for either).
SPLISHSPLASH_VOLUME_PER_DIAMETER3 = 1.0


@dataclass(frozen=True)
class RigidBody:
    """One entry of a SPlisHSPlasH scene file's ``RigidBodies``; the solver writes body k of the
    list as ``rb_data_<k>_<frame>.vtk``. ``color`` (r, g, b, a) in [0, 1] or None where the file
    gives none; ``map_invert``: the fluid is inside the body (a container, normally with
    ``is_wall``), whose triangles the file winds with their normals outward, away from the fluid."""
    index: int
    color: tuple | None = None
    is_wall: bool = False
    map_invert: bool = False
    # where the solver puts the body: its geometry file's name without the extension, the
    # mesh's scale, then x_world = R(axis, angle) x + translation
    geometry: str = ""
    scale: tuple = (1.0, 1.0, 1.0)
    translation: tuple = (0.0, 0.0, 0.0)
    axis: tuple = (1.0, 0.0, 0.0)
    angle: float = 0.0

    def to_world(self, x: np.ndarray) -> np.ndarray:
        """Points of the body's own frame (its boundary samples) in the scene: rotated about
        ``axis`` by ``angle`` (Rodrigues), then translated."""
        k = np.asarray(self.axis, np.float64)
        k = k / np.linalg.norm(k) if np.linalg.norm(k) > 0 else np.array([1.0, 0.0, 0.0])
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + math.sin(self.angle) * K + (1 - math.cos(self.angle)) * (K @ K)
        return np.asarray(x, np.float64) @ R.T + np.asarray(self.translation, np.float64)


@dataclass
class SolverConfig:
    """What a sibling configuration file says (values None when it does not say)."""
    path: str
    solver: str
    support_radius: float | None = None
    support_source: str = ""
    gravity: tuple | None = None
    particle_radius: float | None = None
    rest_densities: dict | None = None      # fluid (material) id -> rest density (density0)
    rigid_bodies: tuple = ()                # RigidBody per SPlisHSPlasH RigidBodies entry, in order
    frame_rate: float | None = None         # output files per simulated second (SPlisHSPlasH's dataExportFPS)
    frame_rate_source: str = ""

    def rest_density(self, path) -> tuple[float, str] | None:
        """(rest density, where from) of the fluid the particle file at ``path`` holds, or
        None when this configuration does not say."""
        if self.solver != SPLISHSPLASH:
            return None
        fluid = splishsplash_fluid_id(path)
        if fluid is None:
            return None
        name = os.path.basename(self.path)
        if fluid in (self.rest_densities or {}):
            return self.rest_densities[fluid], f"density0 of '{fluid}' in {name}"
        return SPLISHSPLASH_DENSITY0, f"SPlisHSPlasH's default density0 ('{fluid}' has none in {name})"

    @property
    def particle_volume(self) -> float | None:
        """The solver's particle volume when the configuration gives the particle radius."""
        if self.solver != SPLISHSPLASH or not self.particle_radius:
            return None
        return SPLISHSPLASH_VOLUME_PER_DIAMETER3 * (2.0 * self.particle_radius) ** 3


@dataclass
class Conventions:
    """The solver behind a file and what it implies (see the module docstring)."""
    solver: str                         # one of the names above, or ""
    evidence: str                       # why we think so
    up_axis: str                        # "Y" or "Z"
    up_reason: str
    config: SolverConfig | None = None

    @property
    def spacing_rule(self) -> tuple:
        """(support per mean spacing, the rule in words)."""
        return SPACING_RULES.get(self.solver, DEFAULT_SPACING_RULE)


# ---------------------------------------------------------------------------------------
# sibling configuration files

def _small_files(directory, extension):
    try:
        names = sorted(os.listdir(directory))
    except OSError:
        return []
    out = []
    for name in names:
        p = os.path.join(directory, name)
        if name.lower().endswith(extension) and os.path.isfile(p):
            try:
                if os.path.getsize(p) <= MAX_CONFIG_BYTES:
                    out.append(p)
            except OSError:
                pass
    return out


def splishsplash_scene(path) -> SolverConfig | None:
    """The scene file SPlisHSPlasH copies to ``<out>/scene/`` for output under ``<out>/partio``
    or ``<out>/vtk``: support = 4 x ``Configuration.particleRadius`` (0.025 when absent). Where
    the folder holds several (runs of other scenes into the same output, copies beside it), the
    one that defines the particle file's fluid, and of those (or of all, where none does or the
    file names no fluid) the one written last: the last run's."""
    out_dir = os.path.dirname(os.path.dirname(os.path.abspath(path)))
    folders = [os.path.join(out_dir, "scene")]
    if os.path.basename(os.path.dirname(os.path.abspath(path))).lower() == "cache":
        folders.append(out_dir)             # a body's cached samples in <scene folder>/Cache
    scenes = []
    for candidate in (c for folder in folders for c in _small_files(folder, ".json")):
        try:
            with open(candidate, encoding="utf-8") as f:
                scene = json.load(f)
            config = scene.get("Configuration")
        except (OSError, ValueError, AttributeError):
            continue
        if isinstance(config, dict):
            scenes.append((candidate, scene, config))
    if not scenes:
        return None
    fluid = splishsplash_fluid_id(path)
    defining = [s for s in scenes if fluid is not None and fluid in _fluid_ids(s[1])]
    candidate, scene, config = max(defining or scenes, key=lambda s: (_modified(s[0]), s[0]))
    radius, said = config.get("particleRadius"), "particleRadius"
    if not isinstance(radius, (int, float)) or not radius > 0:
        radius, said = 0.025, "default particleRadius"
    gravity = config.get("gravitation", [0.0, -9.81, 0.0])
    name = os.path.relpath(candidate, out_dir)
    fps, fps_said = config.get("dataExportFPS"), f"dataExportFPS in {name}"
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        fps, fps_said = SPLISHSPLASH_EXPORT_FPS, f"SPlisHSPlasH's default dataExportFPS ({name} gives none)"
    return SolverConfig(candidate, SPLISHSPLASH, 4.0 * float(radius),
                        f"4 x {said} {float(radius):g} in {name}", _vector(gravity),
                        float(radius), _material_densities(scene.get("Materials")),
                        _rigid_bodies(scene.get("RigidBodies")), float(fps), fps_said)


def _fluid_ids(scene: dict) -> set:
    """The fluid ids a SPlisHSPlasH scene file names: its Materials', and its FluidBlocks',
    FluidModels' and Emitters' ("Fluid", the solver's default, where one has none)."""
    ids = set()
    for key in ("Materials", "FluidBlocks", "FluidModels", "Emitters"):
        entries = scene.get(key)
        for entry in entries if isinstance(entries, list) else []:
            if isinstance(entry, dict):
                fluid = entry.get("id", None if key == "Materials" else "Fluid")
                if isinstance(fluid, str):
                    ids.add(fluid)
    return ids


def _modified(path) -> float:
    try:
        return os.path.getmtime(path)
    except OSError:
        return 0.0


def _rigid_bodies(bodies) -> tuple:
    """RigidBody per entry of a SPlisHSPlasH scene file's ``RigidBodies`` (an entry that is no
    object still counts, so the indices stay the solver's); a colour that is not 3 or 4 finite
    numbers is None, its channels clamped to [0, 1]."""
    out = []
    for k, b in enumerate(bodies if isinstance(bodies, list) else []):
        b = b if isinstance(b, dict) else {}
        colour = None
        try:
            c = tuple(float(x) for x in b.get("color"))
            if len(c) in (3, 4) and all(math.isfinite(x) for x in c):
                colour = tuple(min(max(x, 0.0), 1.0) for x in (c + (1.0,))[:4])
        except (TypeError, ValueError):
            pass
        geometry = b.get("geometryFile")
        angle = b.get("rotationAngle", 0.0)
        out.append(RigidBody(k, colour, b.get("isWall") is True, b.get("mapInvert") is True,
                             os.path.splitext(os.path.basename(geometry))[0] if isinstance(geometry, str) else "",
                             _vector(b.get("scale"), (1.0, 1.0, 1.0)), _vector(b.get("translation"), (0.0, 0.0, 0.0)),
                             _vector(b.get("rotationAxis"), (1.0, 0.0, 0.0)),
                             float(angle) if isinstance(angle, (int, float)) and math.isfinite(angle) else 0.0))
    return tuple(out)


# SPlisHSPlasH's cache of a body's boundary samples: <mesh>_sb_<radius>_<sx>_<sy>_<sz>_<...>.bgeo,
# in the body's own frame (scaled, not moved): one file for every body of that mesh and scale
_SPLISH_SAMPLES = re.compile(r"^(?P<mesh>.+?)_sb_(?P<radius>[^_]+)_(?P<sx>[^_]+)_(?P<sy>[^_]+)_(?P<sz>[^_]+)"
                             r"(_[^.]*)?\.bgeo$", re.I)


def splishsplash_sample_bodies(path, config: SolverConfig | None) -> list:
    """The scene file's rigid bodies whose cached boundary samples the file at ``path`` holds
    (its mesh and scale), or [] (another name, no SPlisHSPlasH scene, no such body)."""
    match = _SPLISH_SAMPLES.match(os.path.basename(os.fspath(path)))
    if match is None or config is None or config.solver != SPLISHSPLASH:
        return []
    try:
        scale = tuple(float(match.group(a)) for a in ("sx", "sy", "sz"))
    except ValueError:
        return []
    return [b for b in config.rigid_bodies if b.geometry == match.group("mesh")
            and all(math.isclose(a, c, rel_tol=1e-5, abs_tol=1e-9) for a, c in zip(b.scale, scale))]


#: copies of one sample file placed at most (a scene of a thousand identical bodies is not
#: multiplied a thousand times at import)
MAX_SAMPLE_COPIES = 64


# the cache of a dynamic body's boundary samples: <mesh>_db_<...>.bgeo, in the body's frame of
# its principal axes (the solver turns them into place from the body's inertia at run time)
_SPLISH_DYNAMIC_SAMPLES = re.compile(r"^(?P<mesh>.+?)_db_.*\.bgeo$", re.I)


def placed_boundary_samples(path, positions: np.ndarray, warnings: list):
    """SPlisHSPlasH's cached boundary samples of a body where its scene file puts the body
    (one copy per body of that mesh and scale, in the scene's order), or None where the file
    is not such a cache or no body of the scene matches it."""
    name = os.path.basename(os.fspath(path))
    dynamic = _SPLISH_DYNAMIC_SAMPLES.match(name)
    if dynamic is not None:
        warnings.append(f"{path}: SPlisHSPlasH's boundary samples of the dynamic body '{dynamic.group('mesh')}', "
                        "in the frame of the body's principal axes: left there (not placed where the body is); "
                        "the body's rb_data_<k>_<frame>.vtk meshes show it where it moves")
        return None
    if not _SPLISH_SAMPLES.match(name):
        return None
    bodies = splishsplash_sample_bodies(path, splishsplash_scene(path))
    if not bodies:
        return None
    if len(bodies) > MAX_SAMPLE_COPIES:
        warnings.append(f"{path}: {len(bodies)} bodies of the scene share these boundary samples, more than "
                        f"{MAX_SAMPLE_COPIES}: left where the file has them (the body's own frame)")
        return None
    where = ", ".join(f"body {b.index} at ({', '.join(f'{c:g}' for c in b.translation)})" for b in bodies)
    warnings.append(f"{path}: SPlisHSPlasH's boundary samples of '{bodies[0].geometry}', in the body's own "
                    f"frame: placed as the scene places {where}")
    # float64: a scene placed at UTM coordinates keeps the samples' detail (ParticleData recentres them)
    return bodies, np.concatenate([b.to_world(positions) for b in bodies])


def splishsplash_body(path, config: SolverConfig | None) -> RigidBody | None:
    """The scene file's rigid body a SPlisHSPlasH boundary mesh ``rb_data_<k>_<n>.vtk`` shows,
    or None (another name, no SPlisHSPlasH configuration, no such entry)."""
    match = _SPLISH_BODY.match(os.path.basename(os.fspath(path)))
    if match is None or config is None or config.solver != SPLISHSPLASH:
        return None
    k = int(match.group(1))
    return config.rigid_bodies[k] if k < len(config.rigid_bodies) else None


def _material_densities(materials) -> dict:
    """{material id: density0} of a SPlisHSPlasH scene file's ``Materials`` (positive, finite
    values only)."""
    out = {}
    for m in materials if isinstance(materials, list) else []:
        if not isinstance(m, dict) or not isinstance(m.get("id"), str):
            continue
        rho0 = m.get("density0", SPLISHSPLASH_DENSITY0)
        if isinstance(rho0, (int, float)) and math.isfinite(rho0) and rho0 > 0:
            out[m["id"]] = float(rho0)
    return out


def splishsplash_fluid_id(path) -> str | None:
    """The fluid (material) id in a SPlisHSPlasH particle file's name:
    ``ParticleData_<id>_<n>.bgeo`` -> ``<id>``; None for other names."""
    match = _SPLISH_FLUID.match(os.path.basename(os.fspath(path)))
    return match.group(1) if match else None


def _vector(value, default=None):
    """Three finite numbers, else ``default``."""
    try:
        v = tuple(float(c) for c in value)
    except (TypeError, ValueError):
        return default
    return v if len(v) == 3 and all(math.isfinite(c) for c in v) else default


def _xml_float(node, attribute="value"):
    try:
        v = float(node.get(attribute)) if node is not None else None
    except (TypeError, ValueError):
        return None
    return v if v is not None and math.isfinite(v) and v > 0 else None


def dualsphysics_case(path) -> SolverConfig | None:
    """The GenCase case file (``<case>.xml``, ``<case>_Def.xml``) beside the particle file or
    one directory up: support = 2 x ``execution/constants/h``, else 2 coefh sqrt(3) dp from
    the definition."""
    import xml.etree.ElementTree as ET
    here = os.path.dirname(os.path.abspath(path))
    for directory in (here, os.path.dirname(here)):
        for candidate in _small_files(directory, ".xml"):
            try:
                root = ET.parse(candidate).getroot()
            except (ET.ParseError, OSError):
                continue
            if root.tag != "case":
                continue
            found = _case_support(root)
            if found is None:
                continue
            support, said = found
            gravity = next((g for g in (root.find("execution/constants/gravity"),
                                        root.find("casedef/constantsdef/gravity")) if g is not None), None)
            g = None if gravity is None else _vector(gravity.get(k, 0) for k in "xyz")
            return SolverConfig(candidate, DUALSPHYSICS, support,
                                f"{said} in {os.path.basename(candidate)}", g)
    return None


def dualsphysics_run_header(metadata: dict) -> SolverConfig | None:
    """The ``Part_Head.ibi4`` a bi4 reader found beside the file (readers/bi4.py puts what it
    says in the metadata) as a configuration that gives the run's own gravity; None without one."""
    head = metadata.get("part_head") or {}
    gravity = _vector(head.get("gravity"))
    return SolverConfig(head["path"], DUALSPHYSICS, gravity=gravity) if gravity else None


def _case_support(root):
    h = _xml_float(root.find("execution/constants/h"))
    if h:
        return 2.0 * h, f"2 x h {h:g}"
    coefh = _xml_float(root.find("casedef/constantsdef/coefh"))
    dp = _xml_float(root.find("casedef/geometry/definition"), "dp")
    if coefh and dp:
        return 2.0 * coefh * math.sqrt(3.0) * dp, f"2 coefh sqrt(3) dp (coefh {coefh:g}, dp {dp:g})"
    return None


# ---------------------------------------------------------------------------------------
# recognising the solver

def _by_name_or_content(path, metadata: dict, attribute_names) -> tuple[str, str]:
    name = os.path.basename(os.fspath(path))
    title = str(metadata.get("title", ""))
    if title.startswith(SPLISHSPLASH):
        return SPLISHSPLASH, f"VTK title '{title}'"
    if _SPLISH_NAME.match(name):
        return SPLISHSPLASH, f"file name {name}"
    if metadata.get("format") == "pysph":
        return PYSPH, "PySPH particle arrays"
    if metadata.get("format") in ("phantom", "phantom-hdf5"):
        return PHANTOM, "Phantom dump"
    if metadata.get("format") == "bi4":
        return DUALSPHYSICS, "DualSPHysics bi4 file"
    if len(_GPUSPH_ATTRIBUTES & set(attribute_names)) >= 2:
        return GPUSPH, f"attributes {', '.join(sorted(_GPUSPH_ATTRIBUTES & set(attribute_names)))}"
    names = {normalise_name(n) for n in attribute_names}
    if _DUALSPH_ATTRIBUTES & names and ("idp" in names or _DUALSPH_NAME.match(name)):
        return DUALSPHYSICS, f"attributes {', '.join(sorted(_DUALSPH_ATTRIBUTES & names))}"
    if metadata.get("format") == "bgeo":
        return HOUDINI, "Houdini BGEO"
    return "", ""


def _up_from_gravity(gravity) -> str | None:
    if not gravity:
        return None
    axis = max(range(3), key=lambda k: abs(gravity[k]))
    if gravity[axis] >= 0 or axis == 0:
        return None
    return "YZ"[axis - 1]


def recognise(path, metadata: dict | None = None, attribute_names=()) -> Conventions:
    """The Conventions of the particle file at ``path`` (``metadata``: the reader's)."""
    metadata = metadata or {}
    solver, evidence = _by_name_or_content(path, metadata, attribute_names)
    config = None
    if solver in (SPLISHSPLASH, HOUDINI):
        config = splishsplash_scene(path)
    elif solver in (DUALSPHYSICS, ""):
        # the run's own header first: the case file may have been edited after the run
        config = dualsphysics_run_header(metadata) or dualsphysics_case(path)
    if config is not None:
        solver = config.solver
        evidence = f"{evidence + ', ' if evidence else ''}{os.path.basename(config.path)}"
    up = _up_from_gravity(config.gravity if config else None)
    if up is not None:
        g = ", ".join(f"{c:g}" for c in config.gravity)
        reason = f"gravity ({g}) in {os.path.basename(config.path)}"
    elif solver in SOLVER_UP:
        up = SOLVER_UP[solver]
        reason = f"{solver} output is {up}-up ({evidence})"
    else:
        up = "Z"
        reason = f"{solver} output is Z-up" if solver else "no Y-up solver recognised"
    return Conventions(solver, evidence, up, reason, config)


# ---------------------------------------------------------------------------------------
# the solvers' particle kinds

@dataclass(frozen=True)
class ParticleKinds:
    """What a solver's particle-kind attribute holds (found by its exact name beside one of
    ``evidence``): each kind's name (kernels/looks.py draws names with "boundary" or "rigid"
    as opaque solids), the fluid kind, the attribute that tells the solver's fluids apart
    (``fluids_by``; a fluid is named ``fluid_name`` formatted with its value) and the kinds
    that are probes, not matter (left out)."""
    solver: str
    attribute: str
    names: dict
    fluid: int
    fluids_by: str
    fluid_name: str
    evidence: frozenset
    probes: tuple = ()
    # the solver writes fluids_by only in runs of several fluids: its fluids are named by
    # number even in a frame that holds one of them
    fluids_by_means_several: bool = False
    # the attribute that tells the solver's bodies apart (a tank, an obstacle, a floating box):
    # each boundary kind split by it where the phases stay within MAX_PHASES, so the importer
    # can cut a tank away and draw the obstacle in it (scene_data/looks.py)
    bodies_by: str = ""


#: DualSPHysics' particle kinds, its TpParticles (JParticlesDef.h): the Type PartVTK writes
#: and readers/bi4.py derives from the ids
DSPH_FIXED, DSPH_MOVING, DSPH_FLOATING, DSPH_FLUID = 0, 1, 2, 3

# GPUSPH's VTKWriter: PART_TYPE of the particle info (ParticleTypeName: fluid, boundary,
# vertex, testpoint); "Fluid number" only in runs of several fluids; test points are probes
# whose Density is NaN
GPUSPH_KINDS = ParticleKinds(GPUSPH, "Part type", {0: "fluid", 1: "boundary", 2: "boundary vertex", 3: "test point"},
                             fluid=0, fluids_by="Fluid number", fluid_name="fluid {}",
                             evidence=frozenset({"Part flags", "Part id"}), probes=(3,),
                             fluids_by_means_several=True)
# DualSPHysics' Type (PartVTK's, and readers/bi4.py's); each fluid block of the case has its own Mk
DUALSPHYSICS_KINDS = ParticleKinds(DUALSPHYSICS, "Type", {DSPH_FIXED: "fixed boundary", DSPH_MOVING: "moving boundary",
                                                          DSPH_FLOATING: "floating rigid body", DSPH_FLUID: "fluid"},
                                   fluid=DSPH_FLUID, fluids_by="Mk", fluid_name="fluid Mk {}",
                                   evidence=frozenset({"Idp", "Rhop"}), bodies_by="Mk")
SOLVER_KINDS = (GPUSPH_KINDS, DUALSPHYSICS_KINDS)
#: a split fluid's phase value is its kind + KIND_STRIDE x its ``fluids_by`` value: the other
#: kinds keep their own values, and a run of one fluid keeps the kind attribute's
KIND_STRIDE = 16


def particle_kinds(attributes: dict, phase: str | None) -> ParticleKinds | None:
    """The solver's ParticleKinds when ``phase`` is its kind attribute, else None."""
    return next((k for k in SOLVER_KINDS if phase == k.attribute and k.evidence & attributes.keys()), None)


def kind_phases(kinds: ParticleKinds, kind: np.ndarray, fluids_by: np.ndarray | None,
                bodies_by: np.ndarray | None = None, warnings: list | None = None) -> tuple[np.ndarray, dict]:
    """(every particle's phase value, phase value -> name) of particles of the solver's
    ``kind`` values; ``fluids_by`` (the values telling its fluids apart, or None) splits the
    fluid kind, one phase per fluid (named by its number where there are several);
    ``bodies_by`` splits the other kinds per body. Within the MAX_PHASES rendered: the bodies
    are split first while two fluid phases remain (a tank cut away, its obstacle drawn), and
    the fluids past the phases left are one phase (said in ``warnings``)."""
    kind = np.asarray(kind).astype(np.int64)
    phase = kind.copy()
    names = {int(v): _kind_name(kinds, v) for v in np.unique(kind)}
    fluid = kind == kinds.fluid
    by = None if fluids_by is None else np.asarray(fluids_by).astype(np.int64)
    bodies = None if bodies_by is None else np.asarray(bodies_by).astype(np.int64)
    fluids = np.unique(by[fluid]) if by is not None else np.unique(kind[fluid])
    others = len(np.unique(kind[~fluid]))
    split_bodies = bodies is not None and len(np.unique(np.stack([kind[~fluid], bodies[~fluid]]), axis=1).T)
    if split_bodies and split_bodies + min(len(fluids), 2) > MAX_PHASES:
        split_bodies = 0
    if by is not None:
        room = MAX_PHASES - (split_bodies or others)
        name = lambda k, v: kinds.fluid_name.format(v)
        if len(fluids) > room >= 1:
            merged = fluids[room - 1:]
            by = np.where(fluid & np.isin(by, merged), merged[0], by)
            name = lambda k, v: kinds.fluid_name.format(f"{v}-{merged[-1]}" if v == merged[0] else v)
            if warnings is not None:
                warnings.append(f"{len(fluids)} fluids ({kinds.fluids_by} {fluids[0]}..{fluids[-1]}) beside "
                                f"{split_bodies or others} other phase(s): more than the {MAX_PHASES} phases "
                                f"rendered, so {kinds.fluids_by} {merged[0]}..{merged[-1]} are one phase")
        _split(kinds, phase, names, fluid, by, kinds.fluids_by_means_several, name)
    if split_bodies:
        for k in np.unique(kind[~fluid]):
            _split(kinds, phase, names, kind == k, bodies, False,
                   lambda k, v: f"{_kind_name(kinds, k)} {kinds.bodies_by} {v}")
    return phase, names


def _kind_name(kinds: ParticleKinds, k: int) -> str:
    return kinds.names.get(int(k), f"{kinds.attribute} {int(k)}")


def _split(kinds, phase, names, of_kind, by, numbered_always: bool, name):
    """Phase values kind + KIND_STRIDE x ``by`` for the particles ``of_kind``, named
    ``name(kind, value)`` where there are several values (or ``numbered_always``), else by the
    kind's own name."""
    if not of_kind.any():
        return
    k = int(phase[of_kind][0])
    sub = by[of_kind]
    phase[of_kind] = k + KIND_STRIDE * sub
    names.pop(k, None)
    values = np.unique(sub)
    numbered = len(values) > 1 or numbered_always
    names.update({int(k + KIND_STRIDE * v): name(k, int(v)) if numbered else _kind_name(kinds, k) for v in values})
