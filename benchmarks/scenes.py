"""What the benchmarks measure, built through the kernels API (no Blender): the demo as its
operator makes it, two synthetic solver-like scenes and the public real set.

    SCENES[name](scale) -> (ParticleSet, [PhaseMaterial], Camera, (width, height))

  demo      the built-in demo, 1,000,000 particles, 512 x 512, demo looks and camera
  dambreak  a multi-phase dam break (two fluids in a tank with wall particles), support
            = 2 initial spacings as SPlisHSPlasH writes, 300,000 particles, 512 x 288
  wendland  one fluid column with support = 3.5 spacings (DualSPHysics-style Wendland
            support 2h, h = coefh sqrt(3) dp) and a heterogeneous attribute through a
            transfer function, 200,000 particles, 384 x 384
  obstacle  the public SPlisHSPlasH frame /work/shared/data/obstacle_akinci (its 115,128 fluid
            particles, partio BGEO) read and scaled as File > Import > SPH Particles does with
            its defaults, the importer's first look and its camera framing, 640 x 360

--scale multiplies particle counts and pixels of the synthetic scenes (the real set keeps its
particles; its pixels scale).
"""
from __future__ import annotations

import ast
import math
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from harness import ROOT
from kernels.demo import demo_spacing, make_demo
from kernels.looks import import_look
from kernels.material import MATERIAL_FIELDS, material_from
from kernels.scene import Camera, PhaseMaterial, RenderSettings, density_masses, make_particle_set
from public_data import public_set

# the demo operator's camera (operators/demo.py) and the renderer's default background
CAMERA_LOCATION = (2.2, -1.8, 1.6)
CAMERA_TARGET = (0.5, 0.5, 0.6)
CAMERA_LENS_MM = 35.0
CAMERA_SENSOR_MM = 36.0
BACKGROUND = tuple(RenderSettings().background[:3])

PUBLIC_SET = public_set()
PUBLIC_FLUID = "partio/ParticleData_Fluid_2.bgeo"


# ---- the demo ----------------------------------------------------------------------------------

def demo_looks() -> dict:
    """DEMO_LOOKS of operators/demo.py, {phase: (colour, emission, absorption)} per unit length,
    read from its source (that module needs bpy)."""
    from kernels import demo
    tree = ast.parse((ROOT / "operators" / "demo.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "DEMO_LOOKS" for t in node.targets):
            return eval(compile(ast.Expression(node.value), "operators/demo.py", "eval"), {"demo": demo})
    raise RuntimeError("DEMO_LOOKS not found in operators/demo.py")


def demo_materials(count: int) -> list[PhaseMaterial]:
    """PhaseMaterials per unit SPH density: per-length coefficients x spacing^3 (as the operator)."""
    s3 = demo_spacing(count) ** 3
    looks = demo_looks()
    return [PhaseMaterial(tuple(c), e * s3, a * s3) for _, (c, e, a) in sorted(looks.items())]


def demo_camera(width: int, height: int) -> Camera:
    """Lens 35 mm on a 36 mm sensor fitted to the wider side, as Blender's sensor fit AUTO."""
    fov = math.degrees(2 * math.atan(CAMERA_SENSOR_MM / 2 / CAMERA_LENS_MM))
    return Camera.look_at(CAMERA_LOCATION, CAMERA_TARGET, up=(0, 0, 1), fov_deg=fov, aspect=width / height)


def demo_scene(scale):
    n = int(1_000_000 * scale)
    data = make_demo(n)
    ps = make_particle_set(data.positions, data.support_radius, data.phases(), attribute=data.attributes["speed"])
    w = h = max(64, int(512 * math.sqrt(scale)))
    return ps, demo_materials(n), demo_camera(w, h), (w, h)


# ---- synthetic solver-like scenes --------------------------------------------------------------

def lattice(lo, hi, s, rng, jitter=0.0):
    axes = [np.arange(a + s / 2, b, s) for a, b in zip(lo, hi)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return g + (rng.uniform(-jitter, jitter, g.shape) * s if jitter else 0.0)


def dambreak_scene(scale):
    """Water (left) and a lighter oil (right) released in a 2 x 1 x 1 tank, a little after the
    start (a sloped front), floor and walls (left, right, back; open towards the camera) of two
    particle layers; support = 2 spacings."""
    rng = np.random.default_rng(1)
    s = (2.0 * 1.0 * 0.6 / (230_000 * scale)) ** (1 / 3)
    water = lattice((0, 0, 0), (0.8, 1, 0.6), s, rng, 0.05)
    water = water[water[:, 2] < 0.6 - 0.5 * np.maximum(water[:, 0] - 0.5, 0)]       # collapsing front
    oil = lattice((1.3, 0, 0), (2.0, 1, 0.45), s, rng, 0.05)
    walls = np.concatenate([lattice((-2 * s, -2 * s, -2 * s), (2 + 2 * s, 1 + 2 * s, 0), s, rng),      # floor
                            lattice((-2 * s, -2 * s, 0), (0, 1 + 2 * s, 0.8), s, rng),                 # left
                            lattice((2, -2 * s, 0), (2 + 2 * s, 1 + 2 * s, 0.8), s, rng),              # right
                            lattice((0, 1, 0), (2, 1 + 2 * s, 0.8), s, rng)])                          # back
    pos = np.concatenate([water, oil, walls])
    phase = np.r_[np.zeros(len(water), int), np.ones(len(oil), int), np.full(len(walls), 2)]
    ps = make_particle_set(pos, 2.0 * s, phase, attribute=pos[:, 2])
    s3 = s ** 3
    mats = [PhaseMaterial((0.15, 0.4, 0.9), 0.6 * s3, 2.5 * s3, surface_opacity=0.25, surface_color=(0.6, 0.8, 1)),
            PhaseMaterial((0.9, 0.6, 0.1), 1.2 * s3, 4.0 * s3, surface_opacity=0.4, surface_color=(1, 0.8, 0.3)),
            PhaseMaterial((0.5, 0.5, 0.5), 8 * s3, 30 * s3, surface_opacity=1.0)]
    w, h = max(64, int(512 * math.sqrt(scale))), max(36, int(288 * math.sqrt(scale)))
    cam = Camera.look_at((1.0, -2.4, 1.3), (1.0, 0.5, 0.25), fov_deg=50, aspect=w / h)
    return ps, mats, cam, (w, h)


def wendland_scene(scale):
    """A fluid column with support 3.5 spacings and a swirling speed attribute coloured by a
    transfer function (colour and opacity)."""
    rng = np.random.default_rng(2)
    s = (0.6 * 0.6 * 1.0 / (200_000 * scale)) ** (1 / 3)
    pos = lattice((0, 0, 0), (0.6, 0.6, 1.0), s, rng, 0.1)
    r = np.hypot(pos[:, 0] - 0.3, pos[:, 1] - 0.3)
    speed = 0.5 + 0.5 * np.sin(12 * r) * np.cos(9 * pos[:, 2]) + 0.1 * rng.normal(size=len(pos))
    ps = make_particle_set(pos, 3.5 * s, attribute=speed)
    tf = np.array([[0.1, 0.2, 0.9, 0.3], [0.2, 0.9, 0.6, 0.6], [1.0, 0.9, 0.2, 1.0], [1.0, 0.2, 0.1, 1.0]])
    s3 = s ** 3
    mats = [PhaseMaterial((1, 1, 1), 1.5 * s3, 3.0 * s3, transfer=tf)]
    w = h = max(64, int(384 * math.sqrt(scale)))
    cam = Camera.look_at((1.5, -1.2, 1.1), (0.3, 0.3, 0.5), fov_deg=40, aspect=1.0)
    return ps, mats, cam, (w, h)


# ---- real solver output: the public set, or any frame's files ------------------------------------

# the importer's camera framing (operators/scene_setup.py), restated here because that module
# needs bpy; its looks come from kernels/looks.py, which the importer uses too
VIEW_DIRECTION = (0.55, -1.0, 0.45)
MARGIN = 0.92
Y_UP_TO_Z_UP = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], np.float64)


def framing_camera(lo, hi, width, height, lens_mm=50.0, sensor_mm=36.0) -> Camera:
    """A perspective camera (Blender's default 50 mm lens) from VIEW_DIRECTION that keeps the
    world box (lo, hi) within MARGIN of the frame, as Set Up Scene aims it."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre = 0.5 * (lo + hi)
    back = np.asarray(VIEW_DIRECTION, np.float64) / np.linalg.norm(VIEW_DIRECTION)
    right = np.cross(-back, (0, 0, 1))
    right /= np.linalg.norm(right)
    up = np.cross(right, -back)
    tan_wide = sensor_mm / 2 / lens_mm
    tan_x, tan_y = (tan_wide, tan_wide * height / width) if width >= height else (tan_wide * width / height, tan_wide)
    corners = [np.array([x, y, z]) - centre for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    distance = max(max(abs(v @ right) / (tan_x * MARGIN), abs(v @ up) / (tan_y * MARGIN)) + v @ back
                   for v in corners)
    fov = math.degrees(2 * math.atan(tan_wide))
    return Camera.look_at(centre + distance * back, centre, up=(0, 0, 1), fov_deg=fov, aspect=width / height)


def public_fluid(path: Path | None = None):
    """The public set's fluid read as the importer does with its defaults: (ParticleData,
    readers.Scales)."""
    data, scales, _ = read_frame([Path(path or PUBLIC_SET / PUBLIC_FLUID)])
    return data, scales


def read_frame(paths):
    """(ParticleData, readers.Scales, {phase value: name}) of the particle files of one frame as
    File > Import > SPH Particles reads them with its defaults: one file with its own phases,
    several merged a phase per file (each file's solver conventions: its density0, as the
    importer's series of a solver's fluids)."""
    from kernels.particles import merge_particles
    from readers import frames, guess_scales
    paths = [Path(p) for p in paths]
    if len(paths) == 1:
        result = frames.decode(str(paths[0]), "AUTO", warnings=[])
        data, metadata, names = result.data, result.metadata, dict(result.phase_names)
    else:
        reads = [frames.decode(str(p), "NONE", warnings=[]) for p in paths]
        data, metadata = merge_particles([r.data for r in reads]), reads[0].metadata
        names = {k: p.name for k, p in enumerate(paths)}
    return data, guess_scales(data, 0.0, metadata, warnings=[]), names


def frame_scene(paths, scale=1.0):
    """A frame of real solver output (its particle files ``paths``) as a default import renders
    it: the importer's scales (support, density scale, masses = particle volume x each phase's
    rest density) and up axis, its looks (kernels/looks.py: a palette-coloured volume of optical
    depth ~10 across the data with a specular surface per phase, solids grey) and Set Up Scene's
    camera framing, 640 x 360 pixels x sqrt(scale)."""
    data, scales, names = read_frame(paths)
    phases = data.phases()
    rho = data.attributes[scales.density_attribute] if scales.density_attribute else None
    if scales.mass_attribute:
        mass = data.attributes[scales.mass_attribute]
    elif rho is not None and scales.particle_volume > 0:
        mass = density_masses(rho, phases, scales.particle_volume, scales.rest_densities)
    else:
        mass = None
    up = Y_UP_TO_Z_UP if scales.conventions.up_axis == "Y" else np.eye(4)
    ps = make_particle_set(data.positions, scales.support_radius, phases, mass, rho, local_to_world=up)
    extent = float(np.median(data.positions.max(axis=0) - data.positions.min(axis=0))) or 1.0
    base = {f.name: getattr(PhaseMaterial(), f.name) for f in MATERIAL_FIELDS}
    mats, palette = [], 0
    stem = Path(paths[0]).name.split(".")[0]
    for value in ps.phase_values:             # the importer's order: by phase value
        name = names.get(value, f"Phase {value}") if len(ps.phase_values) > 1 else f"{stem} {names.get(value, '')}"
        look = import_look(palette, name, extent)
        palette += look.pop("palette", 0)
        fields = {**base, **{k: v for k, v in look.items() if k in base}}
        mats.append(material_from(SimpleNamespace(**fields), scales.density_scale))
    local = np.c_[data.positions.min(axis=0) - scales.support_radius, data.positions.max(axis=0) + scales.support_radius]
    box = np.array([[x, y, z, 1.0] for x in local[0] for y in local[1] for z in local[2]]) @ up.T
    w, h = max(64, int(640 * math.sqrt(scale))), max(36, int(360 * math.sqrt(scale)))
    return ps, mats, framing_camera(box[:, :3].min(axis=0), box[:, :3].max(axis=0), w, h), (w, h)


def obstacle_scene(scale):
    """The public SPlisHSPlasH frame as a default import renders it (frame_scene)."""
    return frame_scene([PUBLIC_SET / PUBLIC_FLUID], scale)


SCENES = {"demo": demo_scene, "dambreak": dambreak_scene, "wendland": wendland_scene, "obstacle": obstacle_scene}
