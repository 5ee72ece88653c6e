"""What a render needs besides the device: particles, camera, materials, settings.

Images are float32 arrays of shape (height, width, channels) whose row 0 is the *bottom* row,
as in Blender's image buffers (``save_png`` flips for files).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .constants import (CACHE_CELLS, CAMERA_EQUIRECTANGULAR, CAMERA_FISHEYE_EQUIDISTANT, CAMERA_FISHEYE_EQUISOLID,
                        CAMERA_ORTHOGRAPHIC, CAMERA_PERSPECTIVE, FILTER_TENT_WIDTH, FOOTPRINT_LINES, FOOTPRINT_MARGIN,
                        LD_ALPHA_STEP, LD_ROTATION_PASS, LIGHT_AREA, LIGHT_POINT, LIGHT_SHADOW_ROW, LIGHT_SPOT,
                        LIGHT_STRIDE, LIGHT_SUN, MAX_COARSE_STEP, MAX_LIGHTS, MAX_PHASES, RNG_STREAM_LENS_INDEX,
                        RNG_STREAM_LENS_X, RNG_STREAM_LENS_Y, RNG_STREAM_PIXEL_X, RNG_STREAM_PIXEL_Y, RNG_STREAM_STEP,
                        TF_SIZE)
from .material import PhaseMaterial, check_values, pack_materials  # noqa: F401  (pack_materials: part of the scene API)
from .particles import ParticleDataError, holds_whole_numbers
from .screen import SCREEN_STRIDES
from .sph import KERNELS, hash_u32, rng_key


# ---- particles --------------------------------------------------------------------------

@dataclass
class ParticleSet:
    """Host-side particle arrays ready for upload, in the particles' local space.

    phase_slot: uint8 slot 0..MAX_PHASES-1 per particle; ``phase_values[slot]`` is the value
    of the phase attribute that slot stands for. ``attr_weight`` is (N, 2):
    (m_i / rho_i * A_i, m_i / rho_i).
    ``local_to_world`` is the object's 4x4 matrix (rays are transformed, not particles).
    """
    positions: np.ndarray
    phase_slot: np.ndarray
    phase_values: list
    mass: np.ndarray
    attr_weight: np.ndarray
    support_radius: float
    attr_value: np.ndarray | None = None     # A_i, for the importance histogram
    local_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    warnings: list = field(default_factory=list)
    supports: np.ndarray | None = None       # per-particle support radius (objects that differ);
                                             # support_radius is then their largest
    uniform: tuple | None = None             # (m, m / rho A, m / rho, A) when every particle has
                                             # these (no mass, density or attribute given): the
                                             # grid uploads and gathers none of them, and mass,
                                             # attr_weight, attr_value are read-only views of them

    def __post_init__(self):
        if self.attr_value is None:
            self.attr_value = np.zeros(len(self.positions), np.float32)

    @property
    def count(self) -> int:
        return len(self.positions)


# Integer phase values spanning at most this many consecutive values are mapped to slots by a
# table (one pass over the particles) instead of np.unique's sort of every value.
PHASE_TABLE_SPAN = 1 << 16


# Spans of at most this many values are tested value by value (_present).
FEW_VALUES = 8


def _present(offset: np.ndarray, span: int) -> np.ndarray:
    """Which of 0..span-1 occur in ``offset`` (integers in that range): one compare per value
    for a few values (bincount widens every value to intp first: 10M int32 values 25 CPU ms,
    three compares 8), else bincount."""
    if span <= FEW_VALUES:
        return np.array([np.count_nonzero(offset == v) > 0 for v in range(span)], bool)
    return np.bincount(offset, minlength=span) > 0


def _unique_inverse(values: np.ndarray):
    """np.unique(values, return_inverse=True) of integer values: the same result, by a
    presence table where the values span at most PHASE_TABLE_SPAN (solvers' phase numbers)."""
    if values.size and values.dtype.kind in "biu":
        lo, hi = int(values.min()), int(values.max())
        if hi - lo < PHASE_TABLE_SPAN:
            # bincount takes int64-castable values: other kinds, and an offset, go through int64
            direct = lo == 0 and (values.dtype.kind == "i" or (values.dtype.kind == "u" and values.dtype.itemsize < 8))
            offset = values if direct else values.astype(np.int64) - lo
            present = _present(offset.reshape(-1), hi - lo + 1)
            unique = np.flatnonzero(present) + lo
            table = np.cumsum(present) - 1
            return unique, table, offset.reshape(-1)
    unique, inverse = np.unique(values, return_inverse=True)
    return unique, None, inverse.reshape(-1)


def phase_slots(values: np.ndarray, max_phases: int = MAX_PHASES):
    """Map arbitrary integer phase values to slots 0..max_phases-1 in ascending value order.

    Values beyond the supported count are merged into the last slot; the warning says so.
    Returns (slots uint8, list of values per slot, warnings).
    """
    values = np.asarray(values)
    if values.size and not np.issubdtype(values.dtype, np.integer) and values.dtype != bool:
        if not holds_whole_numbers(values):
            raise ParticleDataError("the phase attribute holds non-integer values; choose an integer attribute")
        values = np.rint(values).astype(np.int64)
    unique, table, index = _unique_inverse(values)
    warnings = []
    if len(unique) > max_phases:
        merged = [int(v) for v in unique[max_phases - 1:]]
        warnings.append(f"{len(unique)} phases found, at most {max_phases} are supported: "
                        f"phases {merged[0]}..{merged[-1]} are merged into one")
        unique = unique[:max_phases]
        if table is not None:
            table = np.minimum(table, max_phases - 1)
        else:
            index = np.minimum(index, max_phases - 1)
    if table is not None and not np.array_equal(table, np.arange(len(table))):
        slots = table.astype(np.uint8)[index]
    else:              # no table, or every value 0..hi present and its own slot: no gather
        slots = index.astype(np.uint8)
    return slots, [int(v) for v in unique], warnings


def _phase_median_fill(values: np.ndarray, slots: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """``values`` with the ``bad`` entries replaced by the median good value of the same slot,
    or by the median of all good values (1 without any) where a slot has none."""
    values = np.asarray(values, dtype=np.float64).copy()
    if bad.any():
        overall = float(np.median(values[~bad])) if (~bad).any() else 1.0
        for s in np.unique(slots[bad]):
            ok = (slots == s) & ~bad
            values[(slots == s) & bad] = np.median(values[ok]) if ok.any() else overall
    return values


def _fallback_density(density: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """Replace density <= 0 or non-finite (solvers write 0 for just-emitted particles) by
    the median valid density of the same phase."""
    density = np.asarray(density, dtype=np.float64)
    return _phase_median_fill(density, slots, ~np.isfinite(density) | (density <= 0))


def density_masses(density, phases, volume: float, rest: dict | None = None) -> np.ndarray:
    """Masses of particles a file gives density but no mass (SPlisHSPlasH, DualSPHysics):
    ``volume`` x the rest density of the particle's phase (``rest``: {phase value: density},
    the solver's density0), else x the phase's median valid density: constant per phase as in
    those solvers (readers/guess.py finds the volume that reproduces the file's densities)."""
    density = np.asarray(density, np.float64).reshape(-1)
    if phases is None:
        slots, unique = np.zeros(len(density), np.int64), [0]
    else:
        unique, table, index = _unique_inverse(np.asarray(phases).reshape(-1))
        slots = index if table is None else table[index]
    out = np.ones(len(density))
    for s, v in enumerate(unique):
        sel = slots == s
        ok = sel & np.isfinite(density) & (density > 0)
        known = (rest or {}).get(int(v), 0.0)
        out[sel] = known if known > 0 else np.median(density[ok]) if ok.any() else 1.0
    return volume * out


def fill_rest_density(density, phases, rest: dict) -> np.ndarray:
    """``density`` with its invalid values (<= 0, NaN: solvers write 0 for just-emitted
    particles) replaced by their phase's rest density where ``rest`` has one; valid values
    are the particles' own."""
    density = np.asarray(density, np.float64).reshape(-1).copy()
    values = np.zeros(len(density), np.int64) if phases is None else np.asarray(phases).reshape(-1)
    bad = ~(np.isfinite(density) & (density > 0))
    for v, rho0 in rest.items():
        if rho0 > 0:
            density[bad & (values == v)] = rho0
    return density


def _per_particle(arr, name: str, n: int):
    """A per-particle array as float64 (N,), or None when not given."""
    if arr is None:
        return None
    arr = np.asarray(arr, dtype=np.float64).reshape(-1)
    if len(arr) != n:
        raise ParticleDataError(f"{len(arr)} {name} values for {n} particles")
    return arr


def _finite_positions(pos: np.ndarray) -> np.ndarray:
    """``pos`` as contiguous float32 (no copy when it is one already); raises for NaN or
    infinite positions. Two reductions, not an (N, 3) mask, unless one is bad."""
    pos = np.ascontiguousarray(pos, np.float32)
    if len(pos) and not (np.isfinite(pos.min()) and np.isfinite(pos.max())):
        bad = ~np.isfinite(pos).all(axis=1)
        raise ParticleDataError(f"{int(bad.sum())} of {len(pos)} particle positions are NaN or infinite")
    return pos


def make_particle_set(positions, support_radius, phases=None, mass=None, density=None,
                      attribute=None, local_to_world=None, max_phases: int = MAX_PHASES,
                      supports=None, slots=None) -> ParticleSet:
    """Validate and pack particle arrays. Raises ParticleDataError with a readable message.

    mass and density default to 1 per particle (as in the paper); attribute is the scalar
    visualised by transfer functions (zeros if None). ``slots``: phase_slots(phases) when the
    caller has it already (it is not computed twice). Float32 positions are used as they are
    (not copied); given arrays are computed with in float64 and stored as float32.
    """
    pos = np.asarray(positions)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ParticleDataError(f"positions must have shape (N, 3), got {pos.shape}")
    n = len(pos)
    if n == 0:
        raise ParticleDataError("the particle set has no particles (no vertices)")
    pos = _finite_positions(pos)
    own = None
    if supports is not None:
        own = np.asarray(supports, np.float64).reshape(-1)
        if len(own) != n:
            raise ParticleDataError(f"{len(own)} support radii for {n} particles")
        if not np.isfinite(own).all() or (own <= 0).any():
            raise ParticleDataError("every particle's support radius must be positive and finite")
        support_radius = float(own.max())
        own = None if own.min() == own.max() else own.astype(np.float32)
    if not np.isfinite(support_radius) or support_radius <= 0:
        raise ParticleDataError(f"the support radius must be positive, got {support_radius}")
    if slots is not None:
        slots, values, warnings = slots[0], list(slots[1]), list(slots[2])
    elif phases is None:
        slots, values, warnings = np.zeros(n, np.uint8), [0], []
    else:
        slots, values, warnings = phase_slots(phases, max_phases)
    if len(slots) != n:
        raise ParticleDataError(f"{len(slots)} phase values for {n} particles")

    m = _per_particle(mass, "mass", n)
    if m is not None:
        bad_mass = ~np.isfinite(m) | (m < 0)
        if bad_mass.any():            # boundary particles often carry NaN: like such densities
            warnings.append(f"{int(bad_mass.sum())} of {n} particle masses are NaN, infinite or negative; "
                            "they use the median mass of their phase")
            m = _phase_median_fill(m, slots, bad_mass)
    rho = _per_particle(density, "density", n)
    if rho is not None:
        rho = _fallback_density(rho, slots)
    a = _per_particle(attribute, "attribute", n)
    if a is not None:
        a = np.nan_to_num(a)
    matrix = np.eye(4) if local_to_world is None else np.asarray(local_to_world, dtype=np.float64)
    if matrix.shape != (4, 4) or abs(np.linalg.det(matrix[:3, :3])) < 1e-20:
        raise ParticleDataError("the particle object's transform is singular (scale 0?)")
    uniform = (1.0, 0.0, 1.0, 0.0) if m is None and rho is None and a is None else None
    if uniform is not None:
        # one value for every particle: read-only broadcast views of it, not three arrays of
        # n written (10M particles: 160 MB, ~40 ms of an export) that the grid never reads
        mass32 = np.broadcast_to(np.float32(uniform[0]), (n,))
        weight = np.broadcast_to(np.array(uniform[1:3], np.float32), (n, 2))
        value32 = np.broadcast_to(np.float32(uniform[3]), (n,))
        return ParticleSet(pos, slots, values, mass32, weight, float(support_radius), value32, matrix, warnings,
                           own, uniform)
    # (m / rho * A, m / rho); without mass and density m / rho is 1 exactly
    volume = m / rho if m is not None and rho is not None else (1.0 / rho if rho is not None else m)
    weight = np.empty((n, 2), np.float32)
    with np.errstate(over="ignore"):             # values past float32 are refused just below
        weight[:, 1] = 1.0 if volume is None else volume
        weight[:, 0] = 0.0 if a is None else (a if volume is None else volume * a)
        mass32 = np.ones(n, np.float32) if m is None else m.astype(np.float32)
        value32 = np.zeros(n, np.float32) if a is None else a.astype(np.float32)
    for what, stored, given in (("masses", mass32, m), ("volumes (mass / density)", weight[:, 1], volume)):
        if not np.isfinite(stored).all():         # past float32: the device's sums would be inf, the image NaN
            raise ParticleDataError(f"particle {what} exceed the float32 range (largest "
                                    f"{float(np.max(np.abs(given))):.3g}): "
                                    "lower the Particle Volume or the mass attribute's scale")
    return ParticleSet(pos, slots, values, mass32, weight, float(support_radius), value32, matrix, warnings, own,
                       uniform)


# ---- camera ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Lens:
    """A thin lens: Blender's Depth of Field as Cycles reads it. ``radius``: the aperture's
    radius in world units (0: a pinhole, everything sharp); ``focus_distance``: the depth
    along the view that is sharp; ``blades``: 0 a round aperture, >= 3 the regular polygon
    inscribed in it, turned by ``rotation`` (radians); ``ratio``: Blender's Aperture Ratio,
    the aperture's height over its width (anamorphic bokeh)."""
    radius: float = 0.0
    focus_distance: float = 1.0
    blades: int = 0
    rotation: float = 0.0
    ratio: float = 1.0

    @property
    def reach(self) -> float:
        """The farthest a point of the aperture lies from its centre (world units)."""
        return self.radius * max(1.0, 1.0 / self.ratio)

    def cl_values(self) -> dict:
        """render.cl's lens and aperture (of CAMERA_ARGS) by name: (radius, focus distance,
        1 / ratio, 0) and (blades, rotation)."""
        focus = max(float(self.focus_distance), MIN_FOCUS_DISTANCE)
        return {"lens": np.array([self.radius, focus, 1.0 / self.ratio, 0.0], np.float32),
                "aperture": np.array([float(self.blades) if self.blades >= 3 else 0.0, self.rotation], np.float32)}


PANORAMA_KINDS = {"EQUIRECTANGULAR": CAMERA_EQUIRECTANGULAR, "FISHEYE_EQUIDISTANT": CAMERA_FISHEYE_EQUIDISTANT,
                  "FISHEYE_EQUISOLID": CAMERA_FISHEYE_EQUISOLID}


def panorama_directions(kind: str, p, u, v) -> np.ndarray:
    """render.cl panorama_direction for arrays of image points (u, v): (..., 3) camera-space
    directions (x right, y up, -z the view), 0 outside a fisheye's circle."""
    u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
    if kind == "EQUIRECTANGULAR":
        lon, lat = p[0] + p[1] * u, p[2] + p[3] * v
        return np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), -np.cos(lat) * np.cos(lon)], -1)
    if kind == "FISHEYE_EQUIDISTANT":
        x, y = 2 * u - 1, 2 * v - 1
        r = np.hypot(x, y)
        inside, theta = r <= 1.0, r * p[0]
    else:
        x, y = (u - 0.5) * p[2], (v - 0.5) * p[3]
        s = np.hypot(x, y) / (2 * p[0])
        theta = 2 * np.arcsin(np.minimum(s, 1.0))
        inside = (s < 1.0) & (theta <= p[1])
        r = np.hypot(x, y)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(r > 0, np.sin(theta) / r, 0.0)
    out = np.stack([k * x, k * y, -np.cos(theta)], -1)
    return np.where(inside[..., None], out, 0.0)


# a focus distance of 0 (Blender allows it, and a focus object at the camera gives it) would
# put every ray's focus point at the lens: the nearest plane of focus used instead (world units)
MIN_FOCUS_DISTANCE = 1e-6


@dataclass
class Camera:
    """A pinhole or orthographic camera in world space, with a thin lens where ``lens`` has
    an aperture.

    The image plane point of pixel centre (u, v) in [0, 1]^2 (u right, v up) is
    ``frame_corner + u * frame_u + v * frame_v``; perspective rays start at ``origin``,
    orthographic rays run along ``forward`` from the camera plane through that point.
    Clip distances are depths along ``forward``. With a lens, a pixel's ray starts at a point
    of the aperture (centred on the pinhole ray's origin, in the camera's plane) and passes
    where the pinhole ray meets the plane of focus; a panoramic camera's, as Cycles', from a
    point of the aperture across the pinhole ray through its point at the focus distance.
    """
    origin: np.ndarray
    forward: np.ndarray
    frame_corner: np.ndarray
    frame_u: np.ndarray
    frame_v: np.ndarray
    orthographic: bool = False
    clip_start: float = 0.0
    clip_end: float = 1e30
    lens: Lens = field(default_factory=Lens)
    # a panoramic camera: its projection (PANORAMA_KINDS) and render.cl panorama_direction's
    # parameters; frame_u and frame_v then give only the camera's right and up, and clip
    # distances are along the ray ("": a pinhole or orthographic camera)
    panorama: str = ""
    panorama_values: tuple = (0.0, 0.0, 0.0, 0.0)

    @property
    def kind(self) -> int:
        """render.cl's cam_origin.w (constants.py CAMERA_*)."""
        if self.panorama:
            return PANORAMA_KINDS[self.panorama]
        return CAMERA_ORTHOGRAPHIC if self.orthographic else CAMERA_PERSPECTIVE

    @classmethod
    def look_at(cls, eye, target, up=(0, 0, 1), fov_deg=40.0, aspect=1.0, orthographic=False,
                ortho_scale=1.0, clip_start=0.0, clip_end=1e30):
        """Camera at eye looking at target; fov and ortho_scale span the wider image side."""
        eye = np.asarray(eye, np.float64)
        fwd = np.asarray(target, np.float64) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(up, np.float64))
        right /= np.linalg.norm(right)
        upv = np.cross(right, fwd)
        if orthographic:
            half_wide, dist = 0.5 * ortho_scale, 1.0
        else:
            dist = 1.0
            half_wide = np.tan(np.radians(fov_deg) / 2)
        hw, hh = (half_wide, half_wide / aspect) if aspect >= 1 else (half_wide * aspect, half_wide)
        centre = eye + dist * fwd
        corner = centre - hw * right - hh * upv
        return cls(eye, fwd, corner, 2 * hw * right, 2 * hh * upv, orthographic, clip_start, clip_end)

    def cl_values(self, local_from_world: np.ndarray, filter_width: float = 0.0) -> dict:
        """CAMERA_ARGS of render.cl by name, in the macro's order (filter_width: the pixel
        filter's width in pixels, RenderSettings.filter_width; 0: rays through pixel centres).
        The frame's corner goes relative to the origin: the frame lies about a unit from the
        eye, so in float32 at an eye 1e7 from the world origin its pixels would all be one point."""
        f4 = lambda v, w=0.0: np.array([*np.asarray(v, np.float64)[:3], w], dtype=np.float32)
        m = np.asarray(local_from_world, np.float64)
        corner_from_eye = np.asarray(self.frame_corner, np.float64) - np.asarray(self.origin, np.float64)
        return {"cam_origin": f4(self.origin, float(self.kind)), "frame_corner": f4(corner_from_eye),
                "frame_u": f4(self.frame_u), "frame_v": f4(self.frame_v), "cam_forward": f4(self.forward),
                "clip": np.array([self.clip_start, min(self.clip_end, 3e38), 0, 0], np.float32),
                "filter_width": np.float32(filter_width), **self.lens.cl_values(),
                "panorama": np.array(self.panorama_values, np.float32),
                "m0": m[0].astype(np.float32), "m1": m[1].astype(np.float32), "m2": m[2].astype(np.float32)}

    def blur_pixels(self, near: float, far: float, width: int, height: int) -> float:
        """The farthest, in pixels of a width x height frame, that a lens ray of a pixel
        passes from the pixel's pinhole ray at any depth in [near, far] along the view (0
        without a lens; inf where near is at or behind the lens of a perspective camera)."""
        lens = self.lens
        if lens.radius <= 0.0:
            return 0.0
        focus = max(float(lens.focus_distance), MIN_FOCUS_DISTANCE)
        fwd = np.asarray(self.forward, np.float64) / np.linalg.norm(self.forward)
        # pixels per world unit on the image plane, of the denser axis
        per_unit = max(width / np.linalg.norm(self.frame_u), height / np.linalg.norm(self.frame_v))
        if self.orthographic:     # a ray from aperture offset a meets depth z at a (1 - z / F) off its pinhole ray
            spread = max(abs(1.0 - near / focus), abs(1.0 - far / focus))
        else:                     # seen from the pinhole, a |1 / z - 1 / F| D off on the image plane at depth D
            if near <= 0.0:
                return float("inf")
            plane = float(np.dot(np.asarray(self.frame_corner, np.float64) - self.origin, fwd))
            spread = max(abs(1.0 / near - 1.0 / focus), abs(1.0 / far - 1.0 / focus)) * plane
        return float(lens.reach * spread * per_unit)


def tent_offset(u, width: float):
    """render.cl tent_offset: offsets from the pixel centre (pixels) of samples of the tent
    filter of total width ``width``, from uniforms u in [0, 1) (float32, as the device)."""
    one = np.float32(1.0)
    v = np.float32(2.0) * np.asarray(u, np.float32) - one
    return np.float32(0.5 * width) * np.where(v < 0, np.sqrt(one + v) - one, one - np.sqrt(one - v))


def _rotation_bits(pixel, seed: int, stream: int) -> np.ndarray:
    """render.cl rotation_bits: a pixel's shift of one dimension, the same in every pass."""
    key = rng_key(pixel, LD_ROTATION_PASS, seed)
    with np.errstate(over="ignore"):
        return hash_u32(np.asarray(key, np.uint32) + np.uint32(0x9E3779B9) * np.uint32(stream + 1))


def _bits_uniform(bits) -> np.ndarray:
    return (np.asarray(bits, np.uint32) >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / 16777216.0)


def sobol_2d(index: int) -> tuple[int, int]:
    """Point ``index`` of the 2-D Sobol sequence, 32-bit integers (render.cl: the index's bits
    reversed, sobol_y)."""
    x = _reverse_bits(index & 0xFFFFFFFF)
    y, v, i = 0, 1 << 31, index & 0xFFFFFFFF
    while i:
        if i & 1:
            y ^= v
        i >>= 1
        v ^= v >> 1
    return x, y


def _reverse_bits(x):
    """32-bit reversal of an int or a uint32 array."""
    if isinstance(x, int):
        return int(f"{x:032b}"[::-1], 2)
    x = np.asarray(x, np.uint32)
    out = np.zeros_like(x)
    for b in range(32):
        out |= ((x >> np.uint32(b)) & np.uint32(1)) << np.uint32(31 - b)
    return out


def _owen_reversed(x, seed):
    """render.cl owen_reversed (uint32 arrays, wrapping as the device)."""
    with np.errstate(over="ignore"):
        x = np.asarray(x, np.uint32) + np.asarray(seed, np.uint32)
        for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6):
            x = x ^ (x * np.uint32(c))
    return x


def _scrambled(sobol_bits: int, pixel, seed: int, stream: int) -> np.ndarray:
    """render.cl scrambled: a Sobol coordinate Owen-scrambled and shifted per pixel."""
    bits = _rotation_bits(pixel, seed, stream)
    owen = _owen_reversed(np.uint32(_reverse_bits(sobol_bits)), hash_u32(bits ^ np.uint32(0x5BD1E995)))
    return _reverse_bits(owen) ^ bits


def filter_uniforms(pixel, pass_index: int, seed: int) -> np.ndarray:
    """render.cl filter_uniforms: (n, 2) float32 uniforms of the pixel filter of ``pixel`` in
    a pass: the pass's Sobol point, Owen-scrambled and shifted per pixel."""
    sx, sy = sobol_2d(int(pass_index))
    return np.stack([_bits_uniform(_scrambled(sx, pixel, seed, RNG_STREAM_PIXEL_X)),
                     _bits_uniform(_scrambled(sy, pixel, seed, RNG_STREAM_PIXEL_Y))], -1)


def step_jitter(pixel, pass_index: int, seed: int) -> np.ndarray:
    """render.cl step_jitter: the march's jitter of ``pixel`` in a pass, in [0, 1) steps (the
    golden-ratio sequence, rotated per pixel)."""
    advance = np.uint64((int(pass_index) * LD_ALPHA_STEP) & 0xFFFFFFFF)
    bits = (_rotation_bits(pixel, seed, RNG_STREAM_STEP).astype(np.uint64) + advance) & np.uint64(0xFFFFFFFF)
    return _bits_uniform(bits.astype(np.uint32))


def filter_offsets(pixel, pass_index: int, seed: int, width: float) -> np.ndarray:
    """(n, 2) positions of the rays of ``pixel`` (linear frame indices) in pass ``pass_index``
    within their pixels, as render.cl camera_ray draws them for Filter Size ``width`` (0.5, 0.5
    is the centre): the pass's filter uniforms through the tent's inverse distribution, so
    each pass's offset follows the filter and a pixel's passes cover it stratified."""
    tent = np.float32(FILTER_TENT_WIDTH) * np.float32(width)
    u = filter_uniforms(np.atleast_1d(np.asarray(pixel)), pass_index, seed)
    return (np.float32(0.5) + tent_offset(u, tent)).astype(np.float64)


def _sobol_y_bits(index) -> np.ndarray:
    """render.cl sobol_y of a uint32 array of indices (its shift-XOR steps)."""
    x = _reverse_bits(np.asarray(index, np.uint32))
    for shift, mask in ((1, 0xAAAAAAAA), (2, 0xCCCCCCCC), (4, 0xF0F0F0F0), (8, 0xFF00FF00), (16, 0xFFFF0000)):
        x = x ^ ((x << np.uint32(shift)) & np.uint32(mask))
    return x


def lens_uniforms(pixel, pass_index: int, seed: int) -> np.ndarray:
    """render.cl lens_uniforms: (n, 2) float32 uniforms of the lens point of ``pixel`` in a
    pass: the Sobol point of the pass index shuffled per pixel (a nested scramble of its
    bits: the first 2^m passes take one aligned block of 2^m points, a (0, m, 2)-net, in
    another order than the filter's), Owen-scrambled and shifted per pixel as the filter's."""
    pixel = np.atleast_1d(np.asarray(pixel, np.uint32))
    shuffle = hash_u32(_rotation_bits(pixel, seed, RNG_STREAM_LENS_INDEX))
    index = _reverse_bits(_owen_reversed(np.full(pixel.shape, _reverse_bits(int(pass_index) & 0xFFFFFFFF), np.uint32),
                                         shuffle))
    return np.stack([_bits_uniform(_scrambled(_reverse_bits(index), pixel, seed, RNG_STREAM_LENS_X)),
                     _bits_uniform(_scrambled(_sobol_y_bits(index), pixel, seed, RNG_STREAM_LENS_Y))], -1)


def aperture_points(u: np.ndarray, lens: Lens) -> np.ndarray:
    """render.cl aperture_point: (n, 2) points of the unit aperture (x right, y up) from (n, 2)
    uniforms, uniform over its area: the disc by the concentric map (which keeps the strata of
    u), or with 3 or more blades the regular polygon inscribed in it, a flat side facing the
    direction ``rotation``, one triangle per side; then x / ratio."""
    u = np.asarray(u, np.float64)
    if lens.blades >= 3:
        n = float(lens.blades)
        side = np.minimum(np.floor(u[:, 0] * n), n - 1)
        radial, along = np.sqrt(u[:, 0] * n - side), u[:, 1]
        first = lens.rotation + (2.0 * side - 1.0) * np.pi / n
        second = first + 2.0 * np.pi / n
        x = radial * ((1 - along) * np.cos(first) + along * np.cos(second))
        y = radial * ((1 - along) * np.sin(first) + along * np.sin(second))
    else:
        a, b = 2.0 * u[:, 0] - 1.0, 2.0 * u[:, 1] - 1.0
        wide = np.abs(a) > np.abs(b)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(wide, a, b)
            phi = np.where(wide, 0.25 * np.pi * b / a, 0.5 * np.pi - 0.25 * np.pi * a / b)
        phi = np.where(r == 0.0, 0.0, phi)
        x, y = r * np.cos(phi), r * np.sin(phi)
    return np.stack([x / lens.ratio, y], -1)


def lens_offsets(pixel, pass_index: int, seed: int, lens: Lens) -> np.ndarray:
    """(n, 2) points of the unit aperture of the rays of ``pixel`` in pass ``pass_index``, as
    render.cl camera_ray draws them (camera_rays' on_lens)."""
    return aperture_points(lens_uniforms(pixel, pass_index, seed), lens)


def camera_rays(camera: Camera, width: int, height: int, region, local_from_world: np.ndarray, stride: int = 1,
                in_pixel: np.ndarray | None = None, on_lens: np.ndarray | None = None):
    """Per-pixel local origins, local directions and (t0, t1) clip ranges of the pixels of
    ``region`` (x, y, w, h), as render.cl makes them; with ``stride`` > 1 only of every
    stride-th pixel of each axis, the middle one of each stride x stride block. in_pixel: (n, 2)
    positions of the rays within their pixels (filter_offsets); None: the pixels' centres.
    on_lens: (n, 2) points of the unit aperture the rays start from (lens_offsets), where the
    camera's lens has one; None: the pinhole rays."""
    ys, xs = np.mgrid[region.y:region.y + region.h:stride, region.x:region.x + region.w:stride]
    if stride > 1:
        ys = np.minimum(ys + stride // 2, region.y + region.h - 1)
        xs = np.minimum(xs + stride // 2, region.x + region.w - 1)
    at = np.full(xs.shape + (2,), 0.5) if in_pixel is None else np.asarray(in_pixel).reshape(xs.shape + (2,))
    u = (xs + at[..., 0]) / width
    v = (ys + at[..., 1]) / height
    fwd = camera.forward / np.linalg.norm(camera.forward)
    p = camera.frame_corner + u[..., None] * camera.frame_u + v[..., None] * camera.frame_v
    if camera.panorama:
        local = panorama_directions(camera.panorama, camera.panorama_values, u, v)
        right, up = (w / np.linalg.norm(w) for w in (camera.frame_u, camera.frame_v))
        d = local[..., :1] * right + local[..., 1:2] * up - local[..., 2:] * fwd
        missed = (local ** 2).sum(-1) == 0.0
        d = np.where(missed[..., None], fwd, d)
        o = np.broadcast_to(camera.origin, p.shape)
        t0 = np.full(u.shape, camera.clip_start)
        t1 = np.where(missed, camera.clip_start, min(camera.clip_end, 3e38))
    elif camera.orthographic:
        o = p - ((p - camera.origin) @ fwd)[..., None] * fwd
        d = np.broadcast_to(fwd, p.shape)
        t0 = np.full(u.shape, camera.clip_start)
        t1 = np.full(u.shape, min(camera.clip_end, 3e38))
    else:
        o = np.broadcast_to(camera.origin, p.shape)
        d = p - camera.origin
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        c = d @ fwd
        t0, t1 = camera.clip_start / c, min(camera.clip_end, 3e38) / c
    if on_lens is not None and camera.lens.radius > 0.0:
        lens = camera.lens
        right, up = (v / np.linalg.norm(v) for v in (camera.frame_u, camera.frame_v))
        at = lens.radius * np.asarray(on_lens, np.float64).reshape(xs.shape + (2,))
        if camera.panorama:       # Cycles': the focus along the ray, the aperture across it
            focus = o + d * max(lens.focus_distance, MIN_FOCUS_DISTANCE)
            across = right - (d @ right)[..., None] * d
            flat = (across ** 2).sum(-1) < 1e-12
            across = np.where(flat[..., None], up - (d @ up)[..., None] * d, across)
            across /= np.linalg.norm(across, axis=-1, keepdims=True)
            o = o + at[..., :1] * across + at[..., 1:] * np.cross(across, d)
        else:
            focus = o + d * (max(lens.focus_distance, MIN_FOCUS_DISTANCE) / (d @ fwd))[..., None]
            o = o + at[..., :1] * right + at[..., 1:] * up
        d = focus - o
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        if not camera.panorama:   # clip distances along the view (a panorama's: along the ray)
            c = d @ fwd
            t0, t1 = camera.clip_start / c, min(camera.clip_end, 3e38) / c
    m = local_from_world
    o_l = o @ m[:3, :3].T + m[:3, 3]
    d_l = d @ m[:3, :3].T
    pixel = (ys * width + xs).astype(np.uint32)
    return o_l.reshape(-1, 3), d_l.reshape(-1, 3), t0.reshape(-1), t1.reshape(-1), pixel.reshape(-1)


def footprint_lines(camera: Camera, local_to_world: np.ndarray, lo, hi, width: int, height: int) -> np.ndarray:
    """(FOOTPRINT_LINES, 4) float32 half-planes (a, b, c, |a| + |b|), a x + b y + c >= 0, of a
    width x height frame's pixel coordinates (x along frame_u, y along frame_v, as render.cl's
    camera_ray places a ray's point) outside which no ray meets the local box lo..hi: the edges
    of the convex hull of its corners projected onto the image plane, (a, b) of unit length,
    pushed out by FOOTPRINT_MARGIN pixels and, with a lens, by the farthest its rays stray from
    their pixels' pinhole rays within the box's depths (Camera.blur_pixels). Lines (0, 0, 1, 0)
    hold everywhere: all of them where a corner lies on or behind the camera's plane (the box
    around or beside the camera), or where the outline or the blur is degenerate or beyond float
    precision. Where every corner lies behind the nearest depth a ray reaches (the camera's
    plane, through the camera normal to its view, or the clip start where that is behind it, as
    an orthographic viewport's may be), lines that hold nowhere (no_footprint)."""
    out = np.zeros((FOOTPRINT_LINES, 4), np.float32)
    out[:, 2] = 1.0
    if camera.panorama:                      # rays every way: nothing left out
        return out
    m = np.asarray(local_to_world, np.float64)
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    world = corners @ m.T
    world = world[:, :3] / world[:, 3:]
    forward = np.asarray(camera.forward, np.float64)
    depth = (world - np.asarray(camera.origin, np.float64)) @ (forward / np.linalg.norm(forward))
    if np.all(depth < min(0.0, float(camera.clip_start))):
        return no_footprint()
    # a lens ray passes up to `blur` pixels from its pixel's pinhole ray within the box's depths
    margin = FOOTPRINT_MARGIN + camera.blur_pixels(max(float(depth.min()), float(camera.clip_start)),
                                                   float(depth.max()), width, height)
    if not np.isfinite(margin) or margin > 1e6:
        return out
    fu, fv, corner = (np.asarray(v, np.float64) for v in (camera.frame_u, camera.frame_v, camera.frame_corner))
    points = []
    for c in world:
        if camera.orthographic:     # corner + u U + v V + s forward = c
            a, rhs = np.column_stack([fu, fv, camera.forward]), c - corner
        else:                       # corner + u U + v V = origin + s (c - origin), s > 0: in front
            a, rhs = np.column_stack([fu, fv, -(c - camera.origin)]), camera.origin - corner
        try:
            u, v, s = np.linalg.solve(a, rhs)
        except np.linalg.LinAlgError:
            return out
        if not camera.orthographic and not s > 1e-9:
            return out
        points.append((u * width, v * height))
    hull = _convex_hull(np.array(points))
    if len(hull) < 3 or not np.all(np.abs(hull) < 1e6):
        return out
    for i, (p, q) in enumerate(zip(hull, np.roll(hull, -1, axis=0))):
        n = np.array([p[1] - q[1], q[0] - p[0]])        # the inward normal of a counter-clockwise edge
        n /= np.linalg.norm(n)
        out[i] = (n[0], n[1], margin - n @ p, abs(n[0]) + abs(n[1]))
    return out


def no_footprint() -> np.ndarray:
    """(FOOTPRINT_LINES, 4) half-planes that hold nowhere, (0, 0, -1, 0): the meshes' outline
    in a scene without meshes (render.cl footprint_meets of either outline)."""
    out = np.zeros((FOOTPRINT_LINES, 4), np.float32)
    out[:, 2] = -1.0
    return out


def everywhere_footprint() -> np.ndarray:
    """(2 FOOTPRINT_LINES, 4) half-planes (0, 0, 1, 0) that hold everywhere, for both of
    render.cl's outlines: every pixel traces its ray (a camera that moves over the shutter)."""
    out = np.zeros((2 * FOOTPRINT_LINES, 4), np.float32)
    out[:, 2] = 1.0
    return out


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """The convex hull of 2-D points, counter-clockwise, no collinear vertices (monotone chain)."""
    pts = sorted(map(tuple, np.unique(points, axis=0)))
    if len(pts) < 3:
        return np.array(pts)
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    chain = []
    for part in (pts, pts[::-1]):
        half = []
        for p in part:
            while len(half) >= 2 and cross(half[-2], half[-1], p) <= 0:
                half.pop()
            half.append(p)
        chain += half[:-1]
    return np.array(chain)


def clip_box(o, d, lo, hi, t0, t1):
    """(t0, t1) of rays o + t d clipped to the box lo..hi (t0 > t1: a miss)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a = (lo - o) * inv
        b = (hi - o) * inv
    lo_t, hi_t = np.fmin(a, b), np.fmax(a, b)
    # the three axes by hand: a ufunc's reduce over a last axis of 3 took 0.6 ms per 14,400
    # rays (a tenth of a frame's host time in ray_steps); max and min are exact in any order
    tmin = np.fmax(np.fmax(lo_t[:, 0], lo_t[:, 1]), lo_t[:, 2])
    tmax = np.fmin(np.fmin(hi_t[:, 0], hi_t[:, 1]), hi_t[:, 2])
    return np.fmax(tmin, t0), np.fmin(tmax, t1)


# ---- materials and settings -------------------------------------------------------------

def resolve_materials(materials: list[PhaseMaterial], rest_densities) -> list[PhaseMaterial]:
    """Materials with every unset rest density taken from ``rest_densities`` (per slot)."""
    out = []
    for k in range(len(rest_densities)):
        m = materials[k] if k < len(materials) else PhaseMaterial()
        if m.rest_density is None:
            m = replace(m, rest_density=float(rest_densities[k]))
        out.append(m)
    return out


def rest_density_probe_indices(particles: "ParticleSet", per_phase: int = 512) -> list:
    """Deterministic subsample of each slot's particles at which rest densities are measured:
    per slot, ``per_phase`` of its particles drawn without replacement (all of them when it
    has fewer), in index order."""
    rng = np.random.default_rng(12345)
    slots = particles.phase_slot
    picks = []
    for k in range(len(particles.phase_values)):
        # counted and located chunk by chunk: the draw depends only on the slot's count, and
        # the drawn ranks are found without an index array of every particle of the slot
        # (10M particles: 3 such arrays of 70 MB each were a third of this function's time)
        counts = [np.count_nonzero(slots[c:c + PROBE_CHUNK] == k) for c in range(0, len(slots), PROBE_CHUNK)]
        total = int(sum(counts))
        if total <= per_phase:
            picks.append(np.flatnonzero(slots == k))
            continue
        ranks = np.sort(rng.choice(total, per_phase, replace=False))
        starts = np.cumsum([0] + counts)
        found = []
        for j, c in enumerate(range(0, len(slots), PROBE_CHUNK)):
            lo, hi = np.searchsorted(ranks, starts[j]), np.searchsorted(ranks, starts[j + 1])
            if hi > lo:
                found.append(c + np.flatnonzero(slots[c:c + PROBE_CHUNK] == k)[ranks[lo:hi] - starts[j]])
        picks.append(np.concatenate(found))
    return picks


# particles per step of rest_density_probe_indices' passes (their masks stay in cache)
PROBE_CHUNK = 1 << 18


def pack_transfer_functions(materials: list[PhaseMaterial], max_phases: int = MAX_PHASES) -> np.ndarray:
    """(max_phases * TF_SIZE, 4) float32: each phase's RGBA table (white, opaque if none)."""
    tables = np.ones((max_phases, TF_SIZE, 4), np.float32)
    for k, m in enumerate(materials[:max_phases]):
        if m.transfer is not None:
            tables[k] = resample_table(m.transfer)
    return tables.reshape(-1, 4)


def resample_table(table) -> np.ndarray:
    """An (n, 4) RGBA table resampled to TF_SIZE entries (linear), values clipped to >= 0."""
    table = np.asarray(table, np.float64)
    if table.ndim != 2 or table.shape[1] != 4 or len(table) < 2:
        raise ValueError(f"a transfer function is an (n >= 2, 4) RGBA table, got {table.shape}")
    x_old = np.linspace(0, 1, len(table))
    x_new = np.linspace(0, 1, TF_SIZE)
    return np.clip(np.stack([np.interp(x_new, x_old, table[:, c]) for c in range(4)], 1), 0, None).astype(np.float32)


@dataclass
class Light:
    """Blender's Sun (directional), Point, Spot or Area lamp. ``vector``: the direction the
    light travels (Sun) or the lamp position (Point, Spot; an Area's centre), in world space.
    Sun strength is irradiance (W/m^2); a Point lamp of power P gives irradiance P / (4 pi r^2)
    at distance r, and a Spot that times smoothstep((cos theta - cos(spot_size / 2)) / ((1 -
    cos(spot_size / 2)) x spot_blend)), theta the angle from its ``axis`` (the direction it
    points), as Cycles (measured against it: tests/blender/test_meshes.py). ``size``: the Sun's
    Angle (its disc's angular diameter, radians) or the Point's or Spot's Radius: glossy mesh
    highlights widen by it (cl/mesh.cl) and shadows soften (each shadow ray goes toward a
    sampled point of the lamp, render.cl shadow_ray); diffuse light takes the lamp's centre. An
    Area lamp of power P is the rectangle (or with ``round`` the ellipse) centre + a ``half_u``
    + b ``half_v``, a, b in [-1, 1], emitting radiance P / (pi area) toward -(half_u x half_v)
    (its local -Z) only, as Cycles' (measured: tests/blender/test_meshes.py); every evaluation
    samples a point of it, so the passes average to its soft light and shadows."""
    kind: str = "SUN"
    color: tuple = (1.0, 1.0, 1.0)
    strength: float = 1.0
    vector: tuple = (0.0, 0.0, -1.0)
    size: float = 0.0
    axis: tuple = (0.0, 0.0, -1.0)
    spot_size: float = np.pi
    spot_blend: float = 0.0
    half_u: tuple = (0.5, 0.0, 0.0)
    half_v: tuple = (0.0, 0.5, 0.0)
    round: bool = False
    spread: float = np.pi
    casts_shadow: bool = True            # Blender's Cast Shadow: off, nothing shadows its light

    @property
    def area(self) -> float:
        """An Area lamp's area (world units squared)."""
        spanned = float(np.linalg.norm(np.cross(self.half_u, self.half_v)))
        return (np.pi if self.round else 4.0) * spanned


# The most samples detail first gives a pixel in the first pass (RenderSettings.detail_samples).
MAX_DETAIL_SAMPLES = 64
# The widest interior-cache lattice spacing, in grid cells (RenderSettings.cache_cells)
MAX_CACHE_CELLS = 4


LIGHT_KINDS = {"SUN": LIGHT_SUN, "POINT": LIGHT_POINT, "SPOT": LIGHT_SPOT, "AREA": LIGHT_AREA}


def pack_lights(lights: list[Light]) -> np.ndarray:
    """(LIGHT_STRIDE * max(1, n), 4) float32, per lamp (constants.py LIGHT_STRIDE): (kind,
    rgb * strength), (vector, size), and a Spot's (axis, cos of half its cone), (1 / the
    blend's width in cosine (a sharp edge: 1e30), 0, 0, 0); an Area's rgb is colour x its
    radiance x area (P / pi) x its spread's gain, then (half_u, round), (half_v, 1 / tan(spread
    / 2)), both of spread_falloff; last (casts shadows 1 / 0, 0, 0, 0)."""
    if len(lights) > MAX_LIGHTS:
        raise ValueError(f"at most {MAX_LIGHTS} lights are supported, got {len(lights)}")
    table = np.zeros((LIGHT_STRIDE * max(1, len(lights)), 4), np.float32)
    for i, light in enumerate(lights):
        if light.kind not in LIGHT_KINDS:
            raise ValueError(f"light kind must be one of {', '.join(LIGHT_KINDS)}, got {light.kind}")
        v = np.asarray(light.vector, np.float64)
        if light.kind == "SUN":
            v = v / max(np.linalg.norm(v), 1e-12)
        row = LIGHT_STRIDE * i
        table[row] = (LIGHT_KINDS[light.kind], *(np.asarray(light.color[:3]) * light.strength))
        table[row + 1] = (*v, max(float(light.size), 0.0))
        table[row + LIGHT_SHADOW_ROW, 0] = 1.0 if light.casts_shadow else 0.0
        if light.kind == "SPOT":
            axis = np.asarray(light.axis, np.float64)
            cos_half = float(np.cos(0.5 * min(max(float(light.spot_size), 0.0), np.pi)))
            width = (1.0 - cos_half) * max(float(light.spot_blend), 0.0)
            table[row + 2] = (*(axis / max(np.linalg.norm(axis), 1e-12)), cos_half)
            table[row + 3] = (1.0 / width if width > 1e-30 else 1e30, 0.0, 0.0, 0.0)
        if light.kind == "AREA":
            if not light.area > 0.0:
                raise ValueError("an Area light needs two independent half extents")
            inverse_tan, gain = spread_falloff(light.spread)
            table[row, 1:] *= gain / np.pi
            table[row + 2] = (*light.half_u, 1.0 if light.round else 0.0)
            table[row + 3] = (*light.half_v, inverse_tan)
    return table


# the narrowest Spread taken (radians): 0 would emit along the normal only
MIN_SPREAD = 1e-3


def spread_falloff(spread: float) -> tuple[float, float]:
    """An Area lamp's Spread as Cycles' soft-box grid (measured against Cycles: its radiance
    times max(1 - tan(theta) / tan(spread / 2), 0) x gain at theta from the lamp's normal):
    (1 / tan(spread / 2), 0 at 180 degrees; gain, which keeps the lamp's power,
    1 / (sin^2 a - (a - sin a cos a) / tan a) for a = spread / 2)."""
    half = 0.5 * min(max(float(spread), MIN_SPREAD), np.pi)
    if half >= 0.5 * np.pi - 1e-6:
        return 0.0, 1.0
    tan_half = np.tan(half)
    return 1.0 / tan_half, 1.0 / (np.sin(half) ** 2 - (half - np.sin(half) * np.cos(half)) / tan_half)


def spot_attenuation(table: np.ndarray, i: int, toward: np.ndarray) -> np.ndarray:
    """render.cl spot_attenuation: light i's (a Spot's) factor on (n, 3) unit directions from
    the points toward it; 1 for other lamps."""
    if int(round(table[LIGHT_STRIDE * i, 0])) != LIGHT_SPOT:
        return np.ones(len(toward))
    axis, inv_width = table[LIGHT_STRIDE * i + 2], table[LIGHT_STRIDE * i + 3, 0]
    t = np.clip((-(toward @ axis[:3]) - axis[3]) * inv_width, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# The quality presets: the RenderSettings fields each one sets (the others stay the user's).
# p_min, p_max, row_stride: the stochastic particle selection (eq. 9; common.cl sph_sums);
# coarse_step: the preset samples every this many of the user's steps, and on the steps between
# only where a coarse step could jump a thin feature (render.cl may_hide); interior_step:
# coarser steps inside one-phase bulk; interior_cache: bulk sums interpolated from a lattice
# (kernels/cache.py) every cache_cells grid cells (Fast's 3 builds the 1M demo's cache in 0.04
# instead of 0.10 CPU s with its image unmoved; Quality's public-set error rose over its bound
# at 3, so it keeps 2; Reference's is unused); locate_volume_interfaces False: an interface between two phases drawn
# without a surface splits its segment at the first guess from the ends' densities, no point
# read; screen_tolerance, screen_stride: rays on a lattice of pixels, more only where the image
# varies, the rest interpolated (kernels/screen.py) (the five are approximations, measured in
# benchmarks/RESULTS.md);
# shadow rays sample with the primary probability (factor 1): smaller factors make exp(-tau)
# of a noisy optical depth too bright (Jensen gap). REFERENCE reads every particle, shadow
# rays included, at the user's step everywhere. Chosen from benchmarks/bench_presets.py.
PRESETS = {
    "FAST": dict(p_min=0.05, p_max=0.3, row_stride=3.0, coarse_step=3, interior_step=1,
                 interior_cache=True, cache_cells=3, locate_volume_interfaces=False, shadow_sampling_factor=1.0,
                 screen_tolerance=14.0, screen_stride=8),
    "QUALITY": dict(p_min=0.2, p_max=0.8, row_stride=4.0, coarse_step=2, interior_step=2,
                    interior_cache=True, cache_cells=CACHE_CELLS, locate_volume_interfaces=False,
                    shadow_sampling_factor=1.0,
                    screen_tolerance=6.0, screen_stride=4),
    "REFERENCE": dict(p_min=1.0, p_max=1.0, row_stride=4.0, coarse_step=1, interior_step=1,
                      interior_cache=False, cache_cells=CACHE_CELLS, locate_volume_interfaces=True,
                      shadow_sampling_factor=1.0,
                      screen_tolerance=0.0, screen_stride=4),
}


def preset_fields(name: str, step_size: float = 0.5, shadow_step: float = 2.0) -> dict:
    """RenderSettings fields of a preset for the user's step sizes: primary samples every
    coarse_step of the user's steps (and between them where a thin feature may hide), shadow
    rays at the user's step (a coarse shadow march makes exp(-tau) of a jittered thin occluder
    noisy, hence biased bright)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset '{name}', expected one of {sorted(PRESETS)}")
    return {**PRESETS[name], "step_size": step_size, "shadow_step": shadow_step}


def sampling_fields(name: str) -> dict:
    """Only the particle-selection fields of a preset (p_min, p_max, row_stride)."""
    return {k: PRESETS[name][k] for k in ("p_min", "p_max", "row_stride")}


#: what each quality preset is for (the Quality menu's tooltips)
PRESET_DESCRIPTIONS = {
    "FAST": "Noisy preview: few particles per cell (p_min, p_max from the presets table)",
    "QUALITY": "Close to the reference at a fraction of its cost",
    "REFERENCE": "No sampling: every particle is read",
}

# Phase presets (Blender's sph.phase_preset): fields of the material table (kernels/material.py),
# volume coefficients per unit length at scaled density 1; the others keep the phase's values.
PHASE_PRESETS = {
    "WATER": dict(visible=True, color=(0.10, 0.35, 0.80), emission=0.4, absorption=1.5, scattering=0.05,
                  anisotropy=0.0, surface_color=(0.70, 0.85, 1.00), specular_color=(1.0, 1.0, 1.0),
                  shininess=80.0, surface_opacity=0.15),
    "GAS": dict(visible=True, color=(0.90, 0.90, 0.95), emission=0.3, absorption=0.1, scattering=0.2,
                anisotropy=0.3, surface_opacity=0.0),
    "AIR_BUBBLE_SURFACE": dict(visible=True, color=(1.0, 1.0, 1.0), emission=0.0, absorption=0.0,
                               scattering=0.0, anisotropy=0.0, surface_color=(0.80, 0.05, 0.03),
                               specular_color=(1.0, 1.0, 1.0), shininess=64.0, surface_opacity=1.0),
    "SOLID_BOUNDARY": dict(visible=True, color=(0.5, 0.5, 0.5), emission=0.0, absorption=0.0, scattering=0.0,
                           anisotropy=0.0, surface_color=(0.5, 0.5, 0.5), specular_color=(0.1, 0.1, 0.1),
                           shininess=16.0, surface_opacity=1.0),
}
for _name, _values in PHASE_PRESETS.items():
    check_values(_values, f"phase preset {_name}")       # names and ranges of the material table
PHASE_PRESET_DESCRIPTIONS = {
    "WATER": "Clear blue absorbing volume with a faint specular surface",
    "GAS": "Thin, weakly absorbing, slightly forward-scattering volume, no surface",
    "AIR_BUBBLE_SURFACE": "Invisible volume, red opaque specular surface",
    "SOLID_BOUNDARY": "No volume, opaque grey surface",
}


def validate_probabilities(p_min: float, p_max: float):
    if not (0.0 <= p_min <= 1.0 and 0.0 <= p_max <= 1.0):
        raise ValueError(f"p_min and p_max must lie in [0, 1], got {p_min}, {p_max}")
    if p_min > p_max:
        raise ValueError(f"p_min ({p_min}) must not exceed p_max ({p_max})")
    if p_max <= 0.0:
        raise ValueError("p_max must be above 0: with p_max = 0 no particle is ever read")


@dataclass
class RenderSettings:
    step_size: float = 0.5           # ray-marching step, in units of the kernel support
    kernel: str = "CUBIC_SPLINE"     # or "EPANECHNIKOV"
    samples: int = 1                 # passes averaged, each with its own jitter
    seed: int = 0
    min_transmittance: float = 1e-3  # early ray termination below this
    background: tuple = (0.05, 0.05, 0.05)
    transparent: bool = False        # film transparent: no background, alpha = 1 - T
    column_step: float = 0.25        # step of the column-density pass, in support units
    p_min: float = 1.0               # stochastic selection (eq. 9); 1, 1 = every particle
    p_max: float = 1.0
    lights: list = field(default_factory=list)   # Light
    ambient: tuple | None = None     # ambient radiance on surfaces; None: the background colour
    environment: object = None       # kernels.environment.Environment: the background where the film
                                     # is opaque, looked up per pixel (background: its mean, for the
                                     # sampling's decisions)
    bisection_steps: int = 2         # points read locating a phase interface (render.cl find_interface)
    locate_volume_interfaces: bool = True   # False: between two phases drawn without a surface the
                                     # split is the first guess (no point read): an approximation
    free_surface_level: float = 0.5  # free surface = this fraction of the rest density (0: kernel edge)
    single_scattering: bool = False  # in-scattering of the lights by each phase's scattering (eq. 1)
    world_volume_light: bool = True  # with single scattering, the ambient (world) lights the volumes too
    world_sampling: bool = True      # the world lights meshes and surfaces by sampled directions (blocked,
                                     # an environment's own); False: its mean from every side, unblocked
    shadows: bool = False            # volumetric shadows: secondary rays toward each light
    shadow_step: float = 2.0         # shadow-ray step, in primary steps
    shadow_sampling_factor: float = 0.1   # p x this on shadow rays from volumes (section 4.3)
    coarse_step: int = 1             # primary samples every this many steps, the steps between
                                     # marched only where a thin feature may hide (render.cl may_hide)
    interior_step: int = 1           # steps inside one-phase bulk: this many coarse steps (1, 2, 4)
    row_stride: float = 8.0          # sampled rows: visited with probability min(1, row_stride p_j),
                                     # read with stride visit / p_j (1: whole rows, cheapest, noisiest)
    interior_cache: bool = False     # bulk samples interpolate cached sums (kernels/cache.py): an
                                     # approximation, no reads and no noise deep inside a phase
    cache_cells: int = CACHE_CELLS   # its lattice's spacing, grid cells (1-4): more builds faster
                                     # (vertices go with 1 / cache_cells^3), interpolates farther
    screen_tolerance: float = 0.0    # adaptive screen sampling (kernels/screen.py): a block of pixels
                                     # whose traced corners differ by at most this many display levels
                                     # (0-255) is interpolated, an approximation; 0: every pixel traced
    screen_stride: int = 4           # its coarsest lattice of traced pixels, pixels apart (2, 4, 8)
    filter_width: float = 1.5        # pixel filter (Film > Filter Size), pixels: each pass's rays pass
                                     # through their pixels at offsets drawn from a tent as spread as
                                     # Cycles' Blackman-Harris of this size, so the passes average to an
                                     # antialiased image; 0: pixel centres
    # Cycles' adaptive sampling and time limit (kernels/adaptive.py): after Min Samples passes a
    # pixel whose noise estimate is below the Noise Threshold is traced no more
    use_adaptive_sampling: bool = False
    adaptive_threshold: float = 0.01  # Noise Threshold; 0: automatic (Cycles' rule)
    adaptive_min_samples: int = 0     # Min Samples; 0: automatic (Cycles' rule)
    time_limit: float = 0.0           # seconds of passes; the render ends after the pass that
                                     # crosses it (0: no limit)
    # detail first (kernels/adaptive.py detail_pixels): in a render of several samples, a pixel
    # whose first sample is more than detail_tolerance display levels from a neighbour's gets
    # its first detail_samples samples in the first pass (the same samples, sooner); 1: off
    detail_samples: int = 4
    detail_tolerance: float = 24.0   # (16 flagged a third to half more pixels for 0.04-0.13 less RMSE)

    @classmethod
    def preset(cls, name: str, **kwargs) -> "RenderSettings":
        """Settings of a quality preset (FAST, QUALITY, REFERENCE), other fields as given."""
        steps = kwargs.pop("step_size", cls.step_size), kwargs.pop("shadow_step", cls.shadow_step)
        return cls(**{**preset_fields(name, *steps), **kwargs})

    @property
    def sampling(self) -> np.ndarray:
        """The kernels' `sampling` argument: (p_min, p_max, row stride, interior cache 0/1)."""
        return np.array([self.p_min, self.p_max, self.row_stride, float(bool(self.interior_cache))], np.float32)

    def validate(self):
        validate_probabilities(self.p_min, self.p_max)
        if self.kernel not in KERNELS:
            raise ValueError(f"unknown kernel '{self.kernel}', expected one of {KERNELS}")
        if not (0.01 <= self.step_size <= 10):
            raise ValueError(f"step_size must lie in [0.01, 10] support radii, got {self.step_size}")
        if not (0.01 <= self.column_step <= 10):
            raise ValueError(f"column_step must lie in [0.01, 10] support radii, got {self.column_step}")
        if int(self.samples) < 1:
            raise ValueError(f"samples must be at least 1, got {self.samples}")
        if not (0 <= self.min_transmittance < 1):
            raise ValueError("min_transmittance must lie in [0, 1)")
        if not (0.05 <= self.shadow_step <= 100):
            raise ValueError(f"shadow_step must lie in [0.05, 100] primary steps, got {self.shadow_step}")
        if not (0.0 < self.shadow_sampling_factor <= 1.0):
            raise ValueError(f"shadow_sampling_factor must lie in (0, 1], got {self.shadow_sampling_factor}")
        if not (0.0 <= self.free_surface_level < 1.0):
            raise ValueError(f"free_surface_level must lie in [0, 1), got {self.free_surface_level}")
        if not (1.0 <= self.row_stride <= 1e6):
            raise ValueError(f"row_stride must lie in [1, 1e6], got {self.row_stride}")
        if not (1 <= int(self.cache_cells) <= MAX_CACHE_CELLS):
            raise ValueError(f"cache_cells must lie in [1, {MAX_CACHE_CELLS}] grid cells, got {self.cache_cells}")
        if int(self.interior_step) not in (1, 2, 4):
            raise ValueError(f"interior_step must be 1, 2 or 4 coarse steps, got {self.interior_step}")
        if not (1 <= int(self.coarse_step) <= MAX_COARSE_STEP) or int(self.coarse_step) != self.coarse_step:
            raise ValueError(f"coarse_step must be a whole number of steps in 1..{MAX_COARSE_STEP}, "
                             f"got {self.coarse_step}")
        if not (0.0 <= self.filter_width <= 500.0):
            raise ValueError(f"filter_width must lie in [0, 500] pixels, got {self.filter_width}")
        if not (0.0 <= self.screen_tolerance <= 255.0):
            raise ValueError(f"screen_tolerance must lie in [0, 255] display levels, got {self.screen_tolerance}")
        if self.screen_stride not in SCREEN_STRIDES:
            raise ValueError(f"screen_stride must be one of {SCREEN_STRIDES} pixels, got {self.screen_stride}")
        if not (0.0 <= self.adaptive_threshold <= 1.0):
            raise ValueError(f"adaptive_threshold must lie in [0, 1], got {self.adaptive_threshold}")
        if int(self.adaptive_min_samples) < 0:
            raise ValueError(f"adaptive_min_samples must be 0 (automatic) or more, got {self.adaptive_min_samples}")
        if not (0.0 <= self.time_limit < float("inf")):
            raise ValueError(f"time_limit must be 0 (none) or a positive number of seconds, got {self.time_limit}")
        if not (1 <= int(self.detail_samples) <= MAX_DETAIL_SAMPLES):
            raise ValueError(f"detail_samples must lie in 1..{MAX_DETAIL_SAMPLES}, got {self.detail_samples}")
        if not (0.0 <= self.detail_tolerance <= 255.0):
            raise ValueError(f"detail_tolerance must lie in [0, 255] display levels, got {self.detail_tolerance}")
        if not (0 <= int(self.bisection_steps) <= 16):
            raise ValueError(f"bisection_steps must lie in 0..16, got {self.bisection_steps}")

    @property
    def interior_step_count(self) -> int:
        """interior_step, limited so that a step in the bulk spans at most two supports (the
        distance over which two interior samples of one phase rule out an interface)."""
        return int(max(1, min(int(self.interior_step), np.floor(2.0 / (self.step_size * self.coarse_step) + 1e-6))))

    @property
    def ambient_color(self) -> np.ndarray:
        """render.cl's ambient: the world's radiance on surfaces (rgb) and whether it lights
        the volumes too (w, 1 or 0: Lighting.world = rgb x w)."""
        a = self.background if self.ambient is None else self.ambient
        return np.array([*a[:3], float(self.world_volume_light)], np.float32)
