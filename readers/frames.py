"""Decoded particle files as a time series uses them: read, ordered by id, with derived
attributes, kept in a memory-bounded LRU cache and read ahead in a background thread.

* ``decode(path, read_phase)``: one file as the importer and a series store it (particles in
  id order when the file carries ids; every (N, 3) float attribute also as
  ``<name>_magnitude``).
* ``load_frame``: ``decode`` through the cache, so scrubbing back does not read files again;
  entries are keyed by the path, the file's size and modification time and the phase option.
  The cache is bounded by bytes (default 2 GiB) and by entries (default 4 per series: the
  frame shown, the one before, the one read ahead and one more; ``set_cache_limit``): an
  animation render visits each frame once, so keeping every frame only grows the process.
* ``prefetch``: decode a file into the cache in a background thread (readers are plain
  Python + numpy and release the GIL in file reads and decompression).

``read_phase`` is the importer's phase option: "AUTO" (guess), "NONE" or "PER_FILE" (no
phase attribute) or an attribute name.
"""
from __future__ import annotations

import os
import threading
import warnings as _warnings
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from . import ReaderWarning, read_particles_ex
from ._particles import ParticleData, ParticleDataError, sort_by_id


def phase_argument(option: str):
    """The readers' phase_attribute argument for an import option."""
    if option in ("AUTO", ""):
        return None
    if option in ("NONE", "PER_FILE"):
        return ""
    return option


def with_derived_attributes(data: ParticleData) -> ParticleData:
    """``data`` plus ``<name>_magnitude`` for every (N, 3) float attribute."""
    extra = {}
    for name, arr in data.attributes.items():
        arr = np.asarray(arr)
        if arr.ndim == 2 and arr.shape[1] == 3 and arr.dtype.kind == "f":
            mag = f"{name}_magnitude"
            if mag not in data.attributes:
                extra[mag] = np.linalg.norm(arr.astype(np.float64), axis=1).astype(np.float32)
    if not extra:
        return data
    attrs = dict(data.attributes)
    attrs.update(extra)
    return replace(data, attributes=attrs)


def decode(path: str, read_phase: str = "AUTO", warnings: list | None = None):
    """ReadResult of one file with its data in id order and with derived attributes.
    Reader warnings go to ``warnings`` (None: issued as ReaderWarning)."""
    result = read_particles_ex(path, phase_argument(read_phase))
    if warnings is not None:
        warnings.extend(result.warnings)
    else:
        for w in result.warnings:
            _warnings.warn(w, ReaderWarning, stacklevel=2)
    result.data = with_derived_attributes(sort_by_id(result.data))
    return result


# ---------------------------------------------------------------------------------------
# the cache

DEFAULT_CACHE_LIMIT = 2 << 30          # bytes
FRAMES_PER_SERIES = 4                 # entries per bound series: shown, previous, read ahead, spare
_cache: OrderedDict = OrderedDict()   # key -> (ParticleData, bytes)
_cache_lock = threading.RLock()       # the read-ahead thread writes into the cache too
# hits / misses: load_frame served from the cache or read the file itself; read_ahead: files
# the background thread decoded (a hit on one of them is a read the frame change did not wait for)
_cache_state = {"bytes": 0, "limit": DEFAULT_CACHE_LIMIT, "frames": FRAMES_PER_SERIES, "hits": 0, "misses": 0,
                "read_ahead": 0}


def set_cache_limit(nbytes: int | None = None, frames: int | None = None):
    """Limits of the decoded-frame cache: bytes (0 disables caching) and entries (at least 1);
    None keeps a limit as it is."""
    if nbytes is not None:
        _cache_state["limit"] = max(0, int(nbytes))
    if frames is not None:
        _cache_state["frames"] = max(1, int(frames))
    _evict()


def clear_cache():
    with _cache_lock:
        _cache.clear()
        _cache_state.update(bytes=0, hits=0, misses=0, read_ahead=0)


def cache_info() -> dict:
    return {"entries": len(_cache), **_cache_state}


def _key(path: str, read_phase: str):
    """The cache key of a file as it is now; None when it cannot be stat'ed."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return path, st.st_size, st.st_mtime_ns, read_phase


def _data_bytes(data: ParticleData) -> int:
    return int(data.positions.nbytes + sum(np.asarray(a).nbytes for a in data.attributes.values()))


def _evict():
    with _cache_lock:
        while _cache and (_cache_state["bytes"] > _cache_state["limit"]
                          or len(_cache) > _cache_state["frames"]):
            _, (_, size) = _cache.popitem(last=False)
            _cache_state["bytes"] -= size


def _store(key, data: ParticleData):
    size = _data_bytes(data)
    with _cache_lock:
        if key in _cache or size > _cache_state["limit"]:
            return
        _cache[key] = (data, size)
        _cache_state["bytes"] += size
    _evict()


def cache_put(path: str, read_phase: str, data: ParticleData):
    """Store already decoded particles (the importer's first frame) in the cache."""
    key = _key(path, read_phase)
    if key is not None:
        _store(key, data)


def load_frame(path: str, read_phase: str = "AUTO", warnings: list | None = None) -> ParticleData:
    """The decoded particles of one file, through the cache. Raises ParticleDataError for a
    missing or bad file."""
    key = _key(path, read_phase)
    if key is None:
        raise ParticleDataError(f"{path}: no such file")
    pending = _pending.get(key)
    if pending is not None:                 # being read ahead: wait instead of reading twice
        pending.exception()
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            _cache_state["hits"] += 1
            return hit[0]
        _cache_state["misses"] += 1
    data = decode(path, read_phase, warnings).data
    _store(key, data)
    return data


# ---------------------------------------------------------------------------------------
# read-ahead

READ_AHEAD = True
_executor = None
_pending: dict = {}                   # cache key -> Future


def prefetch(path: str | None, read_phase: str):
    """Start decoding ``path`` into the cache in the background (no-op if cached/pending)."""
    global _executor
    if not READ_AHEAD or not path or _cache_state["limit"] == 0:
        return None
    key = _key(path, read_phase)
    if key is None:
        return None
    with _cache_lock:
        if key in _cache or key in _pending:
            return _pending.get(key)
        if _executor is None:
            from concurrent.futures import ThreadPoolExecutor
            _executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sph-read-ahead")

        def job():
            try:
                _store(key, decode(path, read_phase, warnings=[]).data)
                with _cache_lock:
                    _cache_state["read_ahead"] += 1
            except Exception:  # noqa: BLE001 - a bad file is reported when its frame is shown
                pass
            finally:
                _pending.pop(key, None)

        _pending[key] = future = _executor.submit(job)
        return future


def wait_for_read_ahead():
    """Block until every pending read-ahead has finished (for scripts and tests)."""
    for future in list(_pending.values()):
        future.exception()


def stop_read_ahead():
    """Finish the read-ahead thread (the add-on is disabled)."""
    global _executor
    if _executor is not None:
        _executor.shutdown(wait=True, cancel_futures=True)
        _executor = None
    _pending.clear()
