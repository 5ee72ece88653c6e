"""Phantom's native binary dumps (``disc_00010``, ``dump_00000``: no extension), read directly.

The format (Phantom's docs/dumpfile.rst; shared with sphNG) is a Fortran unformatted
sequential file: every record is framed by its byte length, 4 bytes before and after.

1. ``i1, r1, i2, iversion, i3`` in the *default* integer and real kinds (4 or 8 bytes each):
   i1 = 60769, i2 = 60878, r1 = real(i2), i3 = 690706. They give the kinds and the byte
   order (the file is read in whichever order makes them right).
2. A 100-character file id: ``F`` (full dump) or ``S`` (small dump), then ``T`` for the tagged
   format (the only one written since sphNG's early days; an untagged file is refused).
3. The global header: for each of the 8 data types (default int, int*1, *2, *4, *8, default
   real, real*4, real*8) a count, 16-character tags and the values. Arrays in the header
   repeat their tag (``massoftype`` once per particle type).
4. The array blocks: their count (array lengths x MPI blocks, ``nblocks`` in the header);
   per MPI block, a header per array length (an 8-byte length and how many arrays of each
   data type), then each array as a tag record and a data record. Array length 1 is the
   SPH particles, 2 the sink particles, further ones (MHD) particle arrays again.

What is imported: the SPH particles, every per-particle array an attribute (``vx, vy, vz``
as the vector ``velocity``, other ``<p>x, <p>y, <p>z`` triples as ``<p>``, as
_common.columns_to_particles groups every table's columns), ``itype`` the
phase (named gas, boundary, star, dark matter, bulge, dust), and, from the header, each
particle's ``mass`` (``massoftype`` of its type, halved per APR level) and its ``density``
from Phantom's rho(h) = m (hfact / h)^3. Particles with h <= 0 (accreted onto a sink, or
killed) are dropped with a warning, as Phantom's own tools do. Sink particles are point
masses without an SPH density: they are not particles of the volume; their count and
positions are in the metadata (``sinks``). Positions stay in code units (``udist`` cm,
``umass`` g, ``utime`` s in ``metadata["units"]``).

Support radius: Phantom's M4 cubic spline has support 2h; h differs per particle, and the
renderer takes one support per object, so it is 2 x mean(h) (as for Phantom's HDF5 dumps,
readers/hdf5.py), with a warning when the smoothing lengths span a wide range.

Safety: every record length is checked against what the header declares and against the
file's size before anything is read, each array's size against the import memory budget,
and counts against the attribute limit (readers/budget.py); the file is read record by
record (arrays by seeking), never whole.
"""
from __future__ import annotations

import os

import numpy as np

from ._common import RawParticles, columns_to_particles, fail, native, unique_name
from .budget import check_attribute_count, check_declared
from .support import SUPPORT_PER_H, support_from_h, warn_wide_h

EXTENSIONS: tuple = ()                 # Phantom names dumps <prefix>_<nnnnn>: found by content

I1, I2, I3 = 60769, 60878, 690706      # the capture pattern's integers
FILE_ID_LENGTH = 100
TAG_LENGTH = 16
# the 8 data types in the order of the header and of the block headers' counts; the first and
# sixth are the file's default integer and real kinds
_TYPE_SIZES = ("int", 1, 2, 4, 8, "real", 4, 8)
#: records that only hold counts and tags are small; a larger one is a broken file
MAX_SMALL_RECORD = 1 << 24
#: Phantom's particle types (part.F90: igas 1, iboundary 3, istar 4, idarkmatter 5,
#: ibulge 6, idust 7 ...); 2 is unused
TYPE_NAMES = {1: "gas", 2: "empty", 3: "boundary", 4: "star", 5: "dark matter", 6: "bulge"}
DEFAULT_IDUST = 7
SUPPORT_SOURCE = f"{SUPPORT_PER_H:g} x mean(h) (Phantom M4 kernel)"


#: bytes that hold the capture pattern whatever the kinds (its record is at most 48 bytes)
HEAD_BYTES = 64


def _kinds(head: bytes):
    """(byte order, default int dtype, default real dtype, record length) that make the first
    record the capture pattern, or None."""
    if len(head) < 4:
        return None
    for order in "<>":
        length = int(np.frombuffer(head[:4], dtype=order + "i4")[0])
        for isz, rsz in ((4, 8), (4, 4), (8, 8), (8, 4)):
            if length != 4 * isz + rsz or len(head) < 8 + length:
                continue
            it, rt = np.dtype(f"{order}i{isz}"), np.dtype(f"{order}f{rsz}")
            at = 4
            i1 = int(np.frombuffer(head, it, 1, at)[0])
            r1 = float(np.frombuffer(head, rt, 1, at + isz)[0])
            i2 = int(np.frombuffer(head, it, 1, at + isz + rsz)[0])
            i3 = int(np.frombuffer(head, it, 1, at + 3 * isz + rsz)[0])
            end = int(np.frombuffer(head[4 + length:8 + length], dtype=order + "i4")[0])
            if (i1, i2, i3) == (I1, I2, I3) and r1 == float(I2) and end == length:
                return order, it, rt, length
    return None


def looks_like(head: bytes) -> bool:
    """Whether the file's first bytes are a Phantom (or sphNG) dump's capture pattern."""
    return _kinds(head) is not None


def is_dump(path) -> bool:
    """Whether the file at ``path`` starts as a Phantom dump does (HEAD_BYTES read; False for
    anything unreadable): how a folder's extensionless files are told apart."""
    try:
        with open(path, "rb") as f:
            return looks_like(f.read(HEAD_BYTES))
    except OSError:
        return False


#: the file browser's pattern for Phantom's dump names (<prefix>_<5 digits>, no extension):
#: "_", a digit and 4 more characters, because Blender's filter (BLI_path_extension_check_glob)
#: cuts each pattern at 15 characters; the reader tells dumps by content anyway
FILE_GLOB = "*_[0-9]????"
BLENDER_GLOB_PATTERN_MAX = 15


class _Records:
    """The file's records, one after the other, each checked against the file's size and
    its closing length."""

    def __init__(self, path, f, order: str):
        self.path, self.f, self.order = path, f, order
        self.size = os.fstat(f.fileno()).st_size

    def _length(self, what: str) -> int:
        at = self.f.tell()
        raw = self.f.read(4)
        if len(raw) < 4:
            fail(self.path, f"file is truncated: {what} expected at byte {at} of {self.size}")
        n = int(np.frombuffer(raw, self.order + "i4")[0])
        if n < 0:
            fail(self.path, f"{what} at byte {at} is split into gfortran subrecords (a record over "
                            "2 GiB: more than 268 million particles in one array), which is not read")
        if at + 8 + n > self.size:
            fail(self.path, f"file is truncated or corrupt: {what} at byte {at} declares {n} bytes, "
                            f"{max(self.size - at - 8, 0)} left in the file")
        return n

    def _close(self, n: int, what: str):
        raw = self.f.read(4)
        if len(raw) < 4 or int(np.frombuffer(raw, self.order + "i4")[0]) != n:
            fail(self.path, f"corrupt record: {what} does not end where its length says "
                            f"(byte {self.f.tell() - len(raw)})")

    def small(self, what: str, expect: int | None = None) -> bytes:
        """A whole record of at most MAX_SMALL_RECORD bytes (``expect``: its exact length)."""
        n = self._length(what)
        if (expect is not None and n != expect) or n > MAX_SMALL_RECORD:
            fail(self.path, f"corrupt record: {what} is {n} bytes, expected "
                            f"{expect if expect is not None else f'at most {MAX_SMALL_RECORD}'}")
        data = self.f.read(n)
        self._close(n, what)
        return data

    def array(self, dtype: np.dtype, count: int, what: str, keep: bool) -> np.ndarray | None:
        """An array record of ``count`` values: read when ``keep``, else skipped."""
        n = self._length(what)
        if n != count * dtype.itemsize:
            fail(self.path, f"corrupt record: {what} holds {n} bytes, the block header declares "
                            f"{count} values of {dtype.itemsize} bytes")
        if not keep:
            self.f.seek(n, os.SEEK_CUR)
            self._close(n, what)
            return None
        check_declared(self.path, what, n)
        values = np.fromfile(self.f, dtype=dtype, count=count)
        if len(values) != count:
            fail(self.path, f"file is truncated inside {what}")
        self._close(n, what)
        return values


def _types(order: str, it: np.dtype, rt: np.dtype) -> list[np.dtype]:
    return [it if s == "int" else rt if s == "real" else
            np.dtype(f"{order}{'i' if k < 5 else 'f'}{s}") for k, s in enumerate(_TYPE_SIZES)]


def _tags(raw: bytes) -> list[str]:
    text = raw.decode("ascii", "replace")
    return [text[i:i + TAG_LENGTH].strip() for i in range(0, len(text), TAG_LENGTH)]


def _count(rec: _Records, raw: bytes, what: str) -> int:
    if len(raw) not in (4, 8):
        fail(rec.path, f"corrupt record: {what} is {len(raw)} bytes, expected an integer")
    return int(np.frombuffer(raw, f"{rec.order}i{len(raw)}")[0])


def _header(rec: _Records, types: list[np.dtype]) -> dict:
    """Tag -> list of values (a header array repeats its tag)."""
    header: dict = {}
    for k, dtype in enumerate(types):
        nvars = _count(rec, rec.small(f"the header's count of type {k + 1}"), "a header count")
        if nvars < 0:
            fail(rec.path, f"corrupt header: {nvars} variables of type {k + 1}")
        check_attribute_count(rec.path, nvars, f"header variables of type {k + 1}")
        if nvars == 0:
            continue
        tags = _tags(rec.small(f"the header's tags of type {k + 1}", TAG_LENGTH * nvars))
        values = np.frombuffer(rec.small(f"the header's values of type {k + 1}", dtype.itemsize * nvars),
                               dtype, nvars)
        for tag, value in zip(tags, values):
            header.setdefault(tag, []).append(value.item())
    return header


def _block_headers(rec: _Records, count: int) -> list[tuple[int, np.ndarray]]:
    heads = []
    for i in range(count):
        # an 8-byte length and a count per data type, the counts in the default integer kind
        raw = rec.small(f"array block header {i + 1}")
        width = (len(raw) - 8) // len(_TYPE_SIZES)
        if width not in (4, 8) or len(raw) != 8 + width * len(_TYPE_SIZES):
            fail(rec.path, f"corrupt array block header {i + 1}: {len(raw)} bytes")
        n = int(np.frombuffer(raw, rec.order + "i8", 1)[0])
        nums = np.frombuffer(raw, f"{rec.order}i{width}", len(_TYPE_SIZES), 8).astype(np.int64)
        if n < 0 or (nums < 0).any():
            fail(rec.path, f"corrupt array block header {i + 1}: length {n}, arrays {nums.tolist()}")
        check_attribute_count(rec.path, int(nums.sum()), f"arrays in array block {i + 1}")
        heads.append((n, nums))
    return heads


def _read_blocks(rec: _Records, types: list[np.dtype], mpi_blocks: int):
    """(particle arrays: tag -> list of per-MPI-block arrays, sink arrays of the first block)."""
    number = _count(rec, rec.small("the number of array blocks"), "the number of array blocks")
    if number < 1 or mpi_blocks < 1 or number % mpi_blocks:
        fail(rec.path, f"corrupt file: {number} array blocks for {mpi_blocks} MPI blocks")
    lengths = number // mpi_blocks
    particles: dict = {}
    sinks: dict = {}
    for block in range(mpi_blocks):
        heads = _block_headers(rec, lengths)
        n_particles = heads[0][0]
        for index, (n, nums) in enumerate(heads):
            is_sink = index == 1
            # further array lengths (MHD) are particle arrays when they are as long
            keep_block = (is_sink and block == 0) or (not is_sink and n == n_particles)
            for k, dtype in enumerate(types):
                for _ in range(int(nums[k])):
                    tag = _tags(rec.small("an array tag", TAG_LENGTH))[0] or "unnamed"
                    where = f"array '{tag}' of block {block + 1}.{index + 1}"
                    values = rec.array(dtype, n, where, keep_block)
                    if values is None:
                        continue
                    if is_sink:
                        sinks[unique_name(tag, sinks)] = native(values)
                    else:
                        particles.setdefault(tag, {})
                        particles[tag].setdefault(block, []).append(native(values))
    return particles, sinks


def _joined(path, particles: dict, mpi_blocks: int) -> dict:
    """One array per tag over the MPI blocks (a tag written twice in a block: two attributes)."""
    arrays: dict = {}
    for tag, per_block in particles.items():
        if len(per_block) != mpi_blocks or len({len(v) for v in per_block.values()}) != 1:
            fail(path, f"array '{tag}' is missing from some MPI blocks or repeated unevenly")
        for copy in range(len(per_block[0])):
            parts = [per_block[b][copy] for b in range(mpi_blocks)]
            arrays[unique_name(tag, arrays)] = parts[0] if mpi_blocks == 1 else np.concatenate(parts)
    return arrays


def type_name(itype: int, idust: int = DEFAULT_IDUST, ntypes: int | None = None) -> str:
    """The name of Phantom's particle type ``itype`` (dust species counted from 1). Phantom's
    part.F90 has ``maxdustlarge`` dust types from ``idust``, then as many dust boundary types
    (idustbound = idustlast + 1): ``ntypes`` (the header's, 6 + 2 maxdustlarge) tells them apart."""
    species = (ntypes - idust + 1) // 2 if ntypes and ntypes > idust else None
    if species is not None and itype >= idust + species:
        k = itype - idust - species + 1
        return "dust boundary" if k == 1 else f"dust boundary {k}"
    if itype >= idust:
        return "dust" if itype == idust else f"dust {itype - idust + 1}"
    return TYPE_NAMES.get(int(itype), f"type {int(itype)}")


def masses_and_densities(path, h: np.ndarray, itype: np.ndarray | None, massoftype, hfact,
                         apr_level: np.ndarray | None, warnings: list):
    """Each particle's mass (``massoftype`` of its type, halved per APR level above 1) and
    Phantom's density rho = m (hfact / |h|)^3 (None where the header lacks what they need)."""
    if not massoftype:
        warnings.append(f"{path}: no 'massoftype' in the header: no particle masses or densities")
        return None, None
    table = np.asarray(massoftype, np.float64)
    if itype is None:
        mass = np.full(len(h), table[0])
    else:
        t = np.asarray(itype)
        if len(t) and (int(t.min()) < 1 or int(t.max()) > len(table)):
            bad = int(np.count_nonzero((t < 1) | (t > len(table))))
            fail(path, f"{bad} particles have a type outside 1..{len(table)} "
                       f"(the header's massoftype has {len(table)} entries)")
        # a table of one entry per possible type value: one gather, no index arithmetic per particle
        mass = np.concatenate([[0.0], table])[t]
    if apr_level is not None:
        mass = mass / np.exp2(np.asarray(apr_level, np.float64) - 1.0)
    if not hfact:
        warnings.append(f"{path}: no 'hfact' in the header: no densities")
        return mass, None
    hf = float(hfact[0] if isinstance(hfact, (list, tuple)) else hfact)
    q = hf / np.abs(np.asarray(h, np.float64))
    return mass, mass * (q * q * q)


def _read_file(path):
    """(file id, header, particle arrays by tag, sink arrays) of the dump at ``path``."""
    with open(path, "rb") as f:
        kinds = _kinds(f.read(HEAD_BYTES))
        if kinds is None:
            fail(path, "not a Phantom dump: the first record is not Phantom's capture pattern "
                       "(60769, 60878, 690706)")
        order, it, rt, length = kinds
        f.seek(8 + length)
        rec = _Records(path, f, order)
        file_id = rec.small("the file id", FILE_ID_LENGTH).decode("ascii", "replace").strip()
        if file_id[1:2] != "T":
            fail(path, f"untagged sphNG/Phantom dump (file id {file_id[:40]!r}): only the tagged format "
                       "is read; convert it with splash or Phantom's utilities")
        types = _types(order, it, rt)
        header = _header(rec, types)
        mpi_blocks = int(header.get("nblocks", [1])[0])
        particles, sinks = _read_blocks(rec, types, mpi_blocks)
    return file_id, header, _joined(path, particles, mpi_blocks), sinks


def active_mask(path, h, warnings: list):
    """Which particles Phantom keeps active (h > 0; accreted and killed ones have h <= 0), with
    a warning naming how many are left out; None when all are (or there is no h). A native
    dump's and an HDF5 dump's (readers/hdf5.py) particles are left out alike."""
    if h is None or np.ndim(h) != 1 or (h > 0).all():
        return None
    active = h > 0
    warnings.append(f"{path}: {int((~active).sum()):,} particles with h <= 0 (accreted or killed) left out")
    return active


def _active(path, arrays: dict, warnings: list) -> dict:
    """The arrays without the particles Phantom marks inactive."""
    active = active_mask(path, arrays.get("h"), warnings)
    return arrays if active is None else {k: v[active] for k, v in arrays.items()}


def _metadata(path, file_id: str, header: dict, sinks: dict, warnings: list) -> dict:
    metadata = {"format": "phantom", "file_id": file_id,
                "units": {u: float(header[u][0]) for u in ("udist", "umass", "utime") if u in header}}
    if "time" in header:
        metadata["time"] = float(header["time"][0])
    if sinks and all(c in sinks for c in "xyz"):
        metadata["sinks"] = {"count": len(sinks["x"]),
                             "positions": np.column_stack([sinks[c] for c in "xyz"]).tolist(),
                             "masses": sinks["m"].tolist() if "m" in sinks else None}
        warnings.append(f"{path}: {len(sinks['x'])} sink particle(s) (point masses, no SPH density) "
                        "not imported as particles")
    return metadata


def read(path, warnings: list, **_options) -> RawParticles:
    file_id, header, arrays, sinks = _read_file(path)
    arrays = _active(path, arrays, warnings)
    # x, y, z the positions, other <p>x, <p>y, <p>z triples one vector each, as for every table
    positions, arrays = columns_to_particles(path, list(arrays.items()), warnings)
    return particles_of_dump(path, positions, arrays, header, sinks, file_id, warnings)


def particles_of_dump(path, positions, arrays: dict, header: dict, sinks: dict, file_id: str,
                      warnings: list, file_format: str = "phantom") -> RawParticles:
    """A dump's particles (a native one's, or an HDF5 one's: readers/hdf5.py) as every Phantom
    file gives them: the velocity (vx, vy, vz or vxyz) named ``velocity``, the header's masses,
    densities and types, the units, time and sinks in the metadata (sinks warned about), the
    support 2 x mean(h) (a wide spread of h warned about)."""
    for name in ("v", "vxyz"):
        if name in arrays and "velocity" not in arrays:
            arrays["velocity"] = arrays.pop(name)
    arrays, phase_names = with_header_values(path, arrays, header, warnings)
    metadata = _metadata(path, file_id, header, sinks, warnings)
    metadata["format"] = file_format
    h = arrays.get("h")
    support = support_from_h(h) if h is not None else None
    if support is not None:
        metadata["support_radius_source"] = SUPPORT_SOURCE
        warn_wide_h(path, h, support, warnings, "Phantom")
    return RawParticles(positions=positions, attributes=arrays, support_radius=support,
                        phase_attribute="itype" if phase_names else None,
                        phase_names=phase_names, metadata=metadata)


def with_header_values(path, arrays: dict, header: dict, warnings: list) -> tuple[dict, dict]:
    """(the particle arrays with what Phantom keeps in the header added: each particle's
    ``mass`` and ``density`` where the file has none, ``itype`` as int32; the phase names of the
    types present). ``header``: tag -> list of values (a native dump's, or an HDF5 dump's header
    group, readers/hdf5.py)."""
    arrays = dict(arrays)
    h, itype = arrays.get("h"), arrays.get("itype")
    if itype is not None and np.ndim(itype) != 1:
        itype = None
    if h is not None and np.ndim(h) == 1:
        derived = masses_and_densities(path, h, itype, header.get("massoftype"), header.get("hfact"),
                                       arrays.get("apr_level"), warnings)
        for name, values in zip(("mass", "density"), derived):
            if values is not None and name not in arrays:
                arrays[name] = values
    if itype is None:
        return arrays, {}
    arrays["itype"] = np.asarray(itype).astype(np.int32)
    idust = int(header.get("idust", [DEFAULT_IDUST])[0])
    ntypes = int(header["ntypes"][0]) if header.get("ntypes") else None
    return arrays, {int(t): type_name(int(t), idust, ntypes) for t in np.unique(itype)}
