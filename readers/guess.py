"""What a file's arrays mean, guessed from their names and values: the phase attribute, the
mass and density attributes, the support radius and the density scale.

Names match whatever their case, spaces, underscores, dashes and dots (``normalise_name``).

Density scale: renderers' materials see SPH density x the scale; ``guess_scales`` picks
1 / (an estimate of the bulk density), so that "absorption 1" means 1 per unit length inside
the bulk whatever the particle count or the solver's units:

* with per-particle mass and density (``mass``/``m`` and ``density``/``rho`` ...) the scale
  is 1 / median(density > 0);
* with masses but no valid density, mass per spacing^3: spacing^3 / median(mass > 0);
* otherwise every particle has m = rho = 1 and the SPH density in the bulk is about one
  particle per spacing^3, so the scale is ``mean_spacing ** 3`` (mean nearest-neighbour
  distance).

Support radius (``support_for``): what the user gave, else what the file says (an ``h`` array,
a support scalar, a sibling scene/case file of the solver, readers/solvers.py), else the
support that reproduces the file's densities (readers/sph_fit.py), else the solver's spacing
rule. ``Scales.support_source`` says which ("from file: ...", "estimated from densities",
"from spacing: ...").

Mass from density: a file with density but no mass (SPlisHSPlasH, DualSPHysics) gets a
particle volume V (``Scales.particle_volume``) and per-phase rest densities rho0
(``Scales.rest_densities``); the renderer gives each particle the mass V x rho0 of its phase,
as the solvers do (SPlisHSPlasH: m = density0 x volume). rho0 is the solver's own (the scene
file's density0, readers/solvers.py) where it says, else the phase's median valid density; V
is fitted so that these masses reproduce the file's densities at the chosen support, or, with
no valid density in the file (just-emitted particles carry 0), the solver's volume from its
particle radius. A density attribute is kept even when none of its values is valid yet: the
particles keep their own densities in later frames, and a phase missing its rest density here
gets it from the caller (operators/import_particles.py reads a series' later frames).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._common import normalise_name
from ._particles import ParticleData, ParticleDataError
from .solvers import Conventions, recognise
from .sph_fit import fit_support, particle_volume
from .support import (ISOLATED_FACTOR, SUPPORT_PER_SPACING, check_support, estimate_support_radius,
                      spacing_estimate)

#: normalised names tried in this order for the phase
PHASE_ATTRIBUTE_NAMES = (
    "phase", "phaseid", "phaseindex", "fluidphase",
    "type", "ptype", "particletype", "parttype", "itype", "typ", "kind",
    "fluidnumber", "fluidnum", "fluidid", "fluidindex", "fluid",
    "material", "materialid", "matid", "mat",
    "mk", "mkfluid", "tag", "objectid",
)
MASS_NAMES = ("mass", "m", "masses", "particlemass", "pmass")
DENSITY_NAMES = ("density", "rho", "dens", "densities", "rhop", "particledensity")


def match_name(names, candidates) -> str | None:
    """The first of ``names`` whose normalised form is the earliest of ``candidates``."""
    by_norm = {}
    for n in names:
        by_norm.setdefault(normalise_name(n), n)
    return next((by_norm[c] for c in candidates if c in by_norm), None)


def guess_phase_attribute(names) -> str | None:
    """The attribute name that most likely holds the phase, or None; priority is
    ``PHASE_ATTRIBUTE_NAMES``: phase > type (Type, ptype, itype, Part type) > fluid number >
    material > Mk > tag."""
    return match_name(list(names), PHASE_ATTRIBUTE_NAMES)


def scalar_attribute(data: ParticleData, candidates) -> str | None:
    """The numeric one-value-per-particle attribute named like one of ``candidates``."""
    scalars = [name for name, arr in data.attributes.items()
               if np.asarray(arr).dtype.kind in "fiu" and (np.ndim(arr) == 1 or np.shape(arr)[1] == 1)]
    return match_name(scalars, candidates)


class Scales(NamedTuple):
    support_radius: float
    density_scale: float
    mass_attribute: str          # "" when the particles have no usable masses
    density_attribute: str
    support_source: str = ""     # where the support radius came from (module docstring)
    particle_volume: float = 0.0  # > 0: mass = this x the phase's rest density
    conventions: Conventions | None = None
    rest_densities: dict | None = None   # phase value -> rest density (phases not known: absent)
    rest_source: str = ""                # where the rest densities came from


def _positive(arr) -> np.ndarray:
    a = np.asarray(arr, np.float64).reshape(-1)
    return a[np.isfinite(a) & (a > 0)]


def rest_densities(data: ParticleData, density: str | None, conventions: Conventions) -> tuple[dict, str]:
    """({phase value: rest density}, where from): the solver's density0 for a file that holds
    one fluid of a solver whose scene file gives it, and for each part of files merged one
    phase per file (ParticleData.part_sources) when it gives every part's; else each phase's
    median valid density (phases without one are absent)."""
    config = conventions.config
    if config is not None and data.phase_attribute is None:
        solver = config.rest_density(data.source)
        if solver is not None:
            return {0: float(solver[0])}, solver[1]
    elif config is not None and data.part_sources:
        said = {v: config.rest_density(path) for v, path in data.part_sources.items()}
        if all(said.values()):
            return {v: float(s[0]) for v, s in said.items()}, "; ".join(dict.fromkeys(s[1] for s in said.values()))
    if not density:
        return {}, ""
    values, rho = data.phases(), np.asarray(data.attributes[density], np.float64).reshape(-1)
    rest = {}
    for v in np.unique(values):
        ok = _positive(rho[values == v])
        if len(ok):
            rest[int(v)] = float(np.median(ok))
    return rest, "median density in the file" if rest else ""


def support_for(data: ParticleData, support_radius: float, conventions: Conventions, spacing,
                density: str | None, mass: str | None, file_says: str = "", rest: dict | None = None):
    """(support radius, where it came from, the density fit or None) by the order of the
    module docstring; ``file_says``: how the reader found the file's own value. Raises
    ParticleDataError when there is nothing to go by."""
    if support_radius > 0 or not np.isfinite(support_radius):     # NaN, inf: refused as given
        return float(support_radius), "given", None
    if data.support_radius:
        return float(data.support_radius), f"from file: {file_says}" if file_says else "from file", None
    config = conventions.config
    if config is not None and config.support_radius:
        return float(config.support_radius), f"from file: {config.support_source}", None
    if density and spacing is not None and len(_positive(data.attributes[density])) >= 50:
        masses = data.attributes[mass] if mass else None
        fit = fit_support(data.positions, data.attributes[density], spacing, data.phases(), masses, rest)
        if fit.support is not None:
            return fit.support, f"estimated from densities (misfit {100 * fit.misfit:.2g}%)", fit
    if spacing is None:
        estimate_support_radius(data.positions, source=data.source)      # raises with the reason
    factor, rule = conventions.spacing_rule
    return factor * spacing, f"from spacing: {rule}", None


def guess_scales(data: ParticleData, support_radius: float = 0.0, metadata: dict | None = None,
                 warnings: list | None = None) -> Scales:
    """Support radius (``support_for``), density scale, mass/density attributes and particle
    volume of ``data``; ``metadata``: the reader's (solver recognition, readers/solvers.py).
    Raises ParticleDataError (naming the file) when no support radius can be found (fewer
    than two points) or the support is absurd (support.check_support: not small against the
    data's extent, beyond the renderer's float32 range). ``warnings`` receives a note when isolated particles were left out of
    the spacing estimate (support.spacing_estimate)."""
    try:
        estimate = spacing_estimate(data.positions, source=data.source)   # raises for < 2 points
        spacing = estimate.mean
        if estimate.isolated and warnings is not None:
            warnings.append(f"{data.source}: {estimate.isolated} of the {estimate.queries} particles "
                            f"sampled are isolated (nearest neighbour beyond {ISOLATED_FACTOR:g} x the "
                            "median distance, e.g. far outliers) and were left out of the spacing estimate")
    except ParticleDataError:
        spacing = None
    # merged files: the first part's solver (its scene or case file), not the joined names
    conventions = recognise(next(iter(data.part_sources.values()), data.source), metadata, data.attributes)
    mass, density = scalar_attribute(data, MASS_NAMES), scalar_attribute(data, DENSITY_NAMES)
    rest, rest_source = rest_densities(data, density, conventions)
    support, source, fit = support_for(data, support_radius, conventions, spacing, density, mass,
                                       (metadata or {}).get("support_radius_source", ""), rest)
    check_support(data.positions, support, data.source, source)
    if spacing is None:
        spacing = support / SUPPORT_PER_SPACING
    extra = dict(support_source=source, conventions=conventions, rest_densities=rest, rest_source=rest_source)
    rho = _positive(data.attributes[density]) if density else np.zeros(0)
    if density and data.part_sources:
        # files merged a phase per file: the first file's bulk, as the importer's several
        # series (one per file) take their first's, so a frame renders alike either way
        first = _positive(np.asarray(data.attributes[density])[data.phases() == next(iter(data.part_sources))])
        rho = first if len(first) else rho
    bulk = float(np.median(rho)) if len(rho) else float(np.median(list(rest.values()))) if rest else 0.0
    if density and mass:
        if bulk:
            return Scales(support, 1.0 / bulk, mass, density, **extra)
    elif density:
        if len(rho):
            volume = fit.volume if fit is not None else particle_volume(
                data.positions, data.attributes[density], support, data.phases(), rest)
        else:                       # nothing valid yet (just emitted): the solver's own volume
            volume = conventions.config.particle_volume if conventions.config and rest else None
        return Scales(support, 1.0 / bulk if bulk else spacing ** 3, "", density,
                      particle_volume=float(volume or 0.0), **extra)
    if mass:
        m = _positive(data.attributes[mass])
        if len(m):                          # no valid density at all: mass per spacing^3
            return Scales(support, spacing ** 3 / float(np.median(m)), mass, density or "", **extra)
    return Scales(support, spacing ** 3, "", density or "", **extra)


def complete_rest_densities(scales: Scales, data: ParticleData, later_frames) -> Scales:
    """``scales`` of a series' first frame ``data`` with the rest density of every phase that
    had no valid density there (an emitter's first particles carry 0) taken from the median
    valid density of that phase in ``later_frames`` (ParticleData, read lazily, in order),
    and the particle volume fitted there when the first frame gave none."""
    density = scales.density_attribute
    rest = dict(scales.rest_densities or {})
    missing = {int(v) for v in np.unique(data.phases())} - set(rest)
    if not density or scales.mass_attribute or not missing:
        return scales
    volume, found_in = scales.particle_volume, ""
    for later in later_frames:
        if density not in later.attributes:
            continue
        values, rho = later.phases(), np.asarray(later.attributes[density], np.float64).reshape(-1)
        found = {v: _positive(rho[values == v]) for v in missing}
        found = {v: float(np.median(ok)) for v, ok in found.items() if len(ok)}
        if not found:
            continue
        rest.update(found)
        missing -= set(found)
        found_in = found_in or later.source
        if not volume and scales.support_radius:
            volume = particle_volume(later.positions, rho, scales.support_radius, values, rest) or 0.0
        if not missing:
            break
    if not found_in:
        return scales
    source = ", ".join(s for s in (scales.rest_source, f"median density in {found_in}") if s)
    bulk = float(np.median(list(rest.values())))
    scale = scales.density_scale if scales.rest_densities else 1.0 / bulk
    return scales._replace(rest_densities=rest, rest_source=source, particle_volume=float(volume),
                           density_scale=scale)
