"""HDF5 particle files (``.h5``, ``.hdf5``, ``.h5part``), read with ``h5py``.

Layouts recognised, in this order:

1. **H5Part** (H5hut, many SPH codes): groups ``Step#0, Step#1, ...`` at the root, each with
   one 1-D dataset per quantity: ``x, y, z`` (positions) and e.g. ``id, vx, vy, vz, rho, h,
   type``.  One file may hold many steps: ``step=N`` picks ``Step#N`` (default: the lowest
   number; negative values count from the end, ``-1`` = last).  The available step numbers
   are in ``metadata["steps"]``.  Step attributes such as ``time``/``TimeValue`` go to
   ``metadata["time"]``.
2. **PySPH** output (``solver.utils.dump``): ``particles/<array name>/arrays/<prop>``, one
   group per particle array (``fluid``, ``boundary``, ``solid`` ...), props ``x, y, z, u, v,
   w, rho, m, h, p, tag, pid, gid ...``; ``solver_data`` attributes ``t, dt, count``.  Each
   particle array becomes one phase: the int32 attribute ``phase`` holds the array's index in
   the order the file lists the arrays (h5py's order: alphabetical for files written
   without creation-order tracking, which PySPH does not enable), and
   ``phase_names`` maps index -> array name.  Props missing from some arrays are filled with
   0 (with a warning); strided props stored flat (length k x N) become (N, k).
3. **Phantom** HDF5 dumps: ``particles/xyz`` (N, 3), ``particles/h``, ``particles/itype``,
   ``vxyz`` ...; ``header`` group/attributes (``time``).
4. **Generic**: datasets at the root (or in one group) named ``x, y, z`` or
   ``pos``/``positions``/``P``/``xyz`` (N, 3) plus other same-length datasets.

Support radius: a per-particle ``h`` (PySPH, Phantom, H5Part) gives support = 2 x mean(h),
the cubic-spline / M4 convention both PySPH (CubicSpline, radius_scale 2) and Phantom use;
a scalar attribute ``support_radius`` is used as is, a scalar ``h`` doubled.
Datasets of compound, string or object type are skipped with a warning.

Safety: only hard links are followed (soft and external links are skipped with a warning:
an external link can name any file, a named pipe that blocks forever included); datasets
stored in external raw files or mapped from other files (virtual datasets) are not read;
every dataset's declared size is checked against the import memory budget (readers/budget.py)
before anything is read, and a dataset that declares values none of which were written
(chunked and never filled: a few KB of file declaring gigabytes) is refused.
"""
from __future__ import annotations

import re

import numpy as np

from ._particles import ParticleDataError
from ._common import (RawParticles, columns_to_particles, fail, native, support_from_scalars)
from .budget import check_attribute_count, check_declared
from .support import support_from_h, warn_wide_h
from . import phantom

EXTENSIONS = (".h5", ".hdf5", ".h5part", ".hdf", ".he5")
MAGIC = b"\x89HDF\r\n\x1a\n"

_STEP_RE = re.compile(r"^Step#(\d+)$")
_POS_NAMES = ("positions", "position", "pos", "P", "xyz", "points", "coords", "x")


def _numeric(ds) -> bool:
    return ds.dtype.kind in "biuf"


def _child(path, grp, name, warnings):
    """``grp[name]`` when ``name`` is a hard link, else None (absent, or a soft or external
    link, which is not followed: it may lead out of the file, to a named pipe say)."""
    import h5py
    link = grp.get(name, getlink=True)
    if link is None:
        return None
    if not isinstance(link, h5py.HardLink):
        kind = "external link" if isinstance(link, h5py.ExternalLink) else "soft link"
        warnings.append(f"{path}: {kind} '{grp.name.rstrip('/')}/{name}' not followed")
        return None
    return grp[name]


def _children(path, grp, warnings):
    """(name, object) of a group's hard-linked members, in the group's order."""
    check_attribute_count(path, len(grp), f"members in group '{grp.name}'")
    for k in grp:
        obj = _child(path, grp, k, warnings)
        if obj is not None:
            yield k, obj


def _scalar_attrs(obj) -> dict:
    out = {}
    for k in obj.attrs:
        try:
            if obj.attrs.get_id(k).shape not in ((), (1,)):    # only scalars: not read
                continue
            a = np.asarray(obj.attrs[k])
        except Exception:  # noqa: BLE001 - h5py attribute of odd type
            continue
        if a.dtype.kind in "biuf" and a.size == 1:
            out[k] = float(a.reshape(-1)[0])
    return out


def read(path, warnings: list, step=None, **_options) -> RawParticles:
    try:
        import h5py
    except ImportError as e:  # pragma: no cover
        fail(path, f"reading HDF5 needs the 'h5py' package ({e})")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        fail(path, f"cannot open as HDF5 (truncated or not HDF5): {e}")
    try:
        with f:
            return _dispatch(path, f, step, warnings, h5py)
    except ParticleDataError:
        raise
    except (KeyError, RuntimeError, OSError, TypeError, ValueError) as e:
        fail(path, f"HDF5 file is corrupt or truncated: {type(e).__name__}: {e}")


def _dispatch(path, f, step, warnings, h5py):
    keys = list(f.keys())                 # H5Part: one Step#N per step, thousands are fine
    steps = sorted(int(m.group(1)) for k in keys for m in [_STEP_RE.match(k)] if m)
    if steps:
        return _h5part(path, f, steps, step, warnings)
    if step is not None:
        warnings.append(f"{path}: step={step} ignored, the file holds a single step")
    grp = _child(path, f, "particles", warnings)
    if isinstance(grp, h5py.Group):
        if _pysph_arrays(path, grp, warnings):
            return _pysph(path, f, warnings)
        if "xyz" in grp:
            return _phantom(path, f, warnings)
        return _generic(path, grp, f, warnings, "hdf5")
    return _generic(path, f, f, warnings, "hdf5")


def _pysph_arrays(path, grp, warnings) -> dict:
    """PySPH particle array name -> its 'arrays' group."""
    import h5py
    found = {}
    for k, obj in _children(path, grp, warnings):
        arrays = _child(path, obj, "arrays", warnings) if isinstance(obj, h5py.Group) else None
        if isinstance(arrays, h5py.Group):
            found[k] = arrays
    return found


def _readable(path, ds, warnings) -> bool:
    """Whether a dataset may be read: numeric, its data inside this file, and written."""
    if not _numeric(ds):
        warnings.append(f"{path}: skipped dataset '{ds.name}' of type {ds.dtype}")
        return False
    if ds.is_virtual or ds.id.get_create_plist().get_external_count():
        warnings.append(f"{path}: skipped dataset '{ds.name}': its data are stored in other files")
        return False
    nbytes = ds.size * ds.dtype.itemsize
    if nbytes and ds.id.get_storage_size() == 0:
        fail(path, f"dataset '{ds.name}' declares {ds.size:,} values ({ds.shape}) but none were "
                   "written (the file was not finished, or is not what it claims)")
    return True


def _columns_from_group(path, grp, warnings):
    """(name, array) for the numeric datasets of a group, in the group's order; their
    declared sizes are checked against the budget before any is read."""
    import h5py
    datasets = [(k, obj) for k, obj in _children(path, grp, warnings)
                if isinstance(obj, h5py.Dataset) and _readable(path, obj, warnings)]
    declared = sum(ds.size * ds.dtype.itemsize for _, ds in datasets)
    check_declared(path, f"the {len(datasets)} datasets of '{grp.name}'", declared)
    return [(k, native(ds[()])) for k, ds in datasets]


def _assemble(path, cols, warnings, where: str):
    """Positions + attributes from named datasets: (N,3) position datasets or x, y, z."""
    arrays = dict(cols)
    pos_key = next((k for k in _POS_NAMES if k in arrays and arrays[k].ndim == 2
                    and arrays[k].shape[1] == 3), None)
    if pos_key is not None:
        positions = arrays[pos_key]
        n = len(positions)
        attributes = {}
        for k, a in cols:
            if k == pos_key:
                continue
            a = _fit(path, k, a, n, warnings, where)
            if a is not None:
                attributes[k] = a
        return positions, attributes
    one_d = [(k, a) for k, a in cols if a.ndim == 1]
    lower = {k.lower(): k for k, _ in one_d}
    if "x" not in lower:
        fail(path, f"no positions in {where}: expected datasets x, y, z or an (N, 3) dataset "
                   f"named {'/'.join(_POS_NAMES[:5])}; found: {', '.join(k for k, _ in cols) or 'none'}")
    n = len(arrays[lower["x"]])
    same = [(k, a) for k, a in one_d if len(a) == n]
    positions, attributes = columns_to_particles(path, same, warnings)
    for k, a in cols:
        if a.ndim == 1 and len(a) == n:
            continue
        a = _fit(path, k, a, n, warnings, where)
        if a is not None:
            attributes[k] = a
    return positions, attributes


def _fit(path, name, a, n, warnings, where):
    if a.ndim >= 1 and a.shape[0] == n:
        return a.reshape(n, -1) if a.ndim > 2 else a
    if a.ndim == 1 and n and a.size % n == 0 and a.size > n:
        return a.reshape(n, a.size // n)          # strided property stored flat
    if a.size == 1:
        return None                                  # a scalar: not per particle
    warnings.append(f"{path}: dataset '{name}' in {where} has shape {a.shape}, not one row per "
                    f"particle ({n}): skipped")
    return None


def _h_support(path, attributes, warnings):
    """2 x mean(h) of a per-particle h (PySPH's), with a warning where h spans a wide range."""
    h = attributes.get("h")
    if h is None or h.ndim != 1 or h.dtype.kind not in "fiu" or not len(h):
        return None
    support = support_from_h(h)
    warn_wide_h(path, h, support, warnings, "PySPH")
    return support


def _h5part(path, f, steps, step, warnings):
    if step is None:
        chosen = steps[0]
    else:
        try:
            step = int(step)
        except (TypeError, ValueError):
            fail(path, f"step must be an integer, got {step!r}")
        if step < 0:
            if -step > len(steps):
                fail(path, f"step {step}: the file holds only {len(steps)} steps")
            chosen = steps[step]
        elif step in steps:
            chosen = step
        else:
            shown = ", ".join(map(str, steps[:20])) + (" ..." if len(steps) > 20 else "")
            fail(path, f"no Step#{step} in the file; steps present: {shown}")
    grp = _child(path, f, f"Step#{chosen}", warnings)
    if grp is None:
        fail(path, f"Step#{chosen} is a link to another place, not a group of this file")
    cols = _columns_from_group(path, grp, warnings)
    positions, attributes = _assemble(path, cols, warnings, f"Step#{chosen}")
    scal = {**_scalar_attrs(f), **_scalar_attrs(grp)}
    support, src = support_from_scalars(scal)
    if support is None:
        support = _h_support(path, attributes, warnings)
        src = "2 x mean(h)" if support else None
    meta = {"format": "h5part", "steps": steps, "step": chosen}
    for k, v in scal.items():
        if k.lower() in ("time", "timevalue", "t"):
            meta["time"] = v
    if src:
        meta["support_radius_source"] = src
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        metadata=meta)


def _pysph_stored(ds) -> bool:
    """Whether PySPH wrote a prop's values: it writes the props it did not save as empty
    datasets marked ``stored=False`` (dozens per array, not the user's to hear about)."""
    stored = ds.attrs.get("stored", True)
    return bool(np.asarray(stored).reshape(-1)[0]) if np.size(stored) else True


def _pysph(path, f, warnings):
    groups = _pysph_arrays(path, f["particles"], warnings)
    per_array, flat = [], []
    for name, arrays_group in groups.items():
        cols = [(k, a) for k, a in _columns_from_group(path, arrays_group, warnings)
                if _pysph_stored(arrays_group[k])]
        arrays = dict(cols)
        if not {"x", "y"} <= set(arrays):
            fail(path, f"PySPH particle array '{name}' has no x/y props "
                       f"(props: {', '.join(arrays) or 'none'})")
        n = len(arrays["x"])
        props = {}
        for k, a in cols:
            a = _fit(path, f"{name}/{k}", a, n, warnings, f"particles/{name}")
            if a is not None:
                props[k] = a
        if "z" not in props:
            props["z"] = np.zeros(n, dtype=props["x"].dtype)
            flat.append(name)
        per_array.append((name, n, props))
    if flat:
        # a 2-D run (PySPH stores no z): one plane of particles, whose support is a disc's
        warnings.append(f"{path}: PySPH array{'s' if len(flat) > 1 else ''} {', '.join(flat)} "
                        f"{'have' if len(flat) > 1 else 'has'} no z: read as 2-D particles with z = 0 (a 2-D "
                        "run's densities are per area, rendered here as a thin slab)")
    positions = np.concatenate([np.column_stack([p["x"], p["y"], p["z"]]) for _, _, p in per_array]) \
        if per_array else np.zeros((0, 3), np.float32)
    phase = np.concatenate([np.full(n, i, dtype=np.int32) for i, (_, n, _) in enumerate(per_array)]) \
        if per_array else np.zeros(0, np.int32)
    # union of props, in first-seen order
    order = []
    for _, _, p in per_array:
        for k in p:
            if k not in ("x", "y", "z") and k not in order:
                order.append(k)
    attributes, filled = {}, {}
    for k in order:
        shapes = {(p[k].shape[1:], p[k].dtype.kind) for _, _, p in per_array if k in p}
        if len(shapes) != 1:
            warnings.append(f"{path}: PySPH prop '{k}' differs in shape/type between arrays: skipped")
            continue
        ref = next(p[k] for _, _, p in per_array if k in p)
        parts = []
        for name, n, p in per_array:
            if k in p:
                parts.append(p[k].astype(ref.dtype, copy=False))
            else:
                parts.append(np.zeros((n,) + ref.shape[1:], dtype=ref.dtype))
                filled.setdefault(name, []).append(k)
        attributes[k] = np.concatenate(parts) if parts else ref[:0]
    for name, props in filled.items():
        warnings.append(f"{path}: PySPH array '{name}' has no prop{'s' if len(props) > 1 else ''} "
                        f"{', '.join(props)}: filled with 0")
    if all(c in attributes for c in "uvw") and "velocity" not in attributes:
        # PySPH's velocity: one vector, the attribute motion blur and speed colouring read
        attributes["velocity"] = np.column_stack([attributes.pop(c) for c in "uvw"])
    phase_name = "phase" if "phase" not in attributes else "pysph_array"
    attributes[phase_name] = phase
    support = _h_support(path, attributes, warnings)
    meta = {"format": "pysph", "arrays": {name: n for name, n, _ in per_array}}
    solver_data = _child(path, f, "solver_data", warnings) if "solver_data" in f else None
    if solver_data is not None:
        sd = _scalar_attrs(solver_data)
        meta["solver_data"] = sd
        if "t" in sd:
            meta["time"] = sd["t"]
    if support:
        meta["support_radius_source"] = "2 x mean(h) (PySPH cubic spline)"
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        phase_attribute=phase_name,
                        phase_names={i: name for i, (name, _, _) in enumerate(per_array)},
                        metadata=meta)


def _phantom(path, f, warnings):
    grp = f["particles"]
    cols = _columns_from_group(path, grp, warnings)
    positions, attributes = _assemble(path, cols, warnings, "particles")
    active = phantom.active_mask(path, attributes.get("h"), warnings)
    if active is not None:
        positions, attributes = positions[active], {k: v[active] for k, v in attributes.items()}
    header = _phantom_header(path, f, warnings)
    file_id = header.pop("fileident", [""])[0]
    return phantom.particles_of_dump(path, positions, attributes, header, _phantom_sinks(path, f, warnings),
                                     file_id if isinstance(file_id, str) else "", warnings, "phantom-hdf5")


def _phantom_sinks(path, f, warnings) -> dict:
    """The ``sinks`` group's positions (xyz) and masses (m) as a native dump's sink arrays."""
    import h5py
    grp = f.get("sinks")
    if not isinstance(grp, h5py.Group) or not isinstance(grp.get("xyz"), h5py.Dataset):
        return {}
    xyz = grp["xyz"]
    if not (_numeric(xyz) and xyz.ndim == 2 and xyz.shape[1] == 3 and xyz.shape[0] <= 1 << 20
            and _readable(path, xyz, warnings)):
        return {}
    xyz = np.asarray(xyz[()], np.float64)
    sinks = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    m = grp.get("m")
    if isinstance(m, h5py.Dataset) and _numeric(m) and m.shape == (len(xyz),) and _readable(path, m, warnings):
        sinks["m"] = np.asarray(m[()], np.float64)
    return sinks


def _phantom_header(path, f, warnings) -> dict:
    """The ``header`` group's attributes and small datasets as tag -> list of values (the
    native dumps' form, readers/phantom.py)."""
    hdr = _child(path, f, "header", warnings) if "header" in f else None
    if hdr is None:
        return {}
    header = {k: [v] for k, v in _scalar_attrs(hdr).items()}
    import h5py
    if isinstance(hdr, h5py.Group):
        for k, obj in _children(path, hdr, warnings):
            if (isinstance(obj, h5py.Dataset) and _numeric(obj) and obj.size <= 4096
                    and _readable(path, obj, warnings)):
                header[k] = np.asarray(obj[()], np.float64).reshape(-1).tolist()
    return header


def _generic(path, grp, f, warnings, fmt):
    cols = _columns_from_group(path, grp, warnings)
    where = "the file root" if grp.name == "/" else grp.name
    if not cols:
        import h5py
        sub = [k for k, obj in _children(path, grp, warnings) if isinstance(obj, h5py.Group)]
        fail(path, f"no particle datasets in {where} (groups: {', '.join(sub) or 'none'}); "
                   "supported layouts: H5Part Step#N/x,y,z; PySPH particles/<name>/arrays; "
                   "Phantom particles/xyz; x,y,z or positions datasets")
    positions, attributes = _assemble(path, cols, warnings, where)
    scal = {**_scalar_attrs(f), **(_scalar_attrs(grp) if grp is not f else {})}
    support, src = support_from_scalars(scal)
    if support is None:
        support = _h_support(path, attributes, warnings)
        src = "2 x mean(h)" if support else None
    meta = {"format": fmt}
    if src:
        meta["support_radius_source"] = src
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        metadata=meta)
