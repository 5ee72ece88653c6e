"""Numbered file series: ``Part_0000.vtk ... Part_0199.vtk``, ``ParticleData_Fluid_1.bgeo``.

The frame number is the *last* run of digits in the file name once the (possibly compound)
extension is taken off (``out_12.h5`` -> 12, not 5; ``frame_0007.bgeo.gz`` -> 7).  Siblings
belong to the series when they have the same directory, the same text before and after the
number and the same extension (compared case-insensitively); the number may have any width,
so unpadded series (``_1, _2, ..., _10``) sort numerically.  Gaps are allowed and reported.
"""
from __future__ import annotations

import math
import os
import re

from ._particles import ParticleDataError

_DIGITS = re.compile(r"^(.*?)(\d+)(\D*)$")


class FileSequence(list):
    """A list of paths (str), sorted by frame number, with the numbers alongside.

    frames:  frame number of each path (same order).
    missing: frame numbers absent between the first and the last frame (the gaps).
    pattern: ``(directory, prefix, suffix, extension)`` of the series.

    A file name without digits gives a one-path sequence with frame number 0.
    """

    def __init__(self, paths=(), frames=(), pattern=None):
        super().__init__(paths)
        self.frames = list(frames)
        self.pattern = pattern

    @property
    def missing(self) -> list[int]:
        """The gaps, listed when asked for (files numbered by iteration, 0 and 2,000,000,
        would list two million)."""
        present = set(self.frames)
        return [f for f in range(min(present), max(present) + 1) if f not in present] if present else []

    def frame_of(self, path) -> int | None:
        try:
            return self.frames[self.index(os.fspath(path))]
        except ValueError:
            return None


def split_extension(name: str, extensions=()) -> tuple[str, str]:
    """``(stem, extension)``, with the longest matching known extension (``.bgeo.gz``)."""
    low = name.lower()
    for ext in sorted(extensions, key=len, reverse=True):
        if low.endswith(ext) and len(name) > len(ext):
            return name[: -len(ext)], name[-len(ext):]
    stem, ext = os.path.splitext(name)
    return stem, ext


def frame_number(path, extensions=()) -> int | None:
    """The frame number in a file name, or None when the name has no digits."""
    stem, _ = split_extension(os.path.basename(os.fspath(path)), extensions)
    m = _DIGITS.match(stem)
    return int(m.group(2)) if m else None


def find_sequence(path, extensions=()) -> FileSequence:
    """All files of the numbered series ``path`` belongs to, sorted by frame number.

    A name without digits gives a one-element sequence.  Raises ParticleDataError when
    ``path`` does not exist or is not a file.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ParticleDataError(f"{path}: no such file")
    if os.path.isdir(path):
        raise ParticleDataError(f"{path}: is a directory, not a particle file")
    directory = os.path.dirname(path) or "."
    name = os.path.basename(path)
    stem, ext = split_extension(name, extensions)
    m = _DIGITS.match(stem)
    if not m:
        return FileSequence([path], [0], (directory, stem, "", ext))
    prefix, _, suffix = m.groups()
    rx = re.compile(re.escape(prefix) + r"(\d+)" + re.escape(suffix) + r"\Z")
    found = []
    try:
        entries = os.listdir(directory)
    except OSError as e:
        raise ParticleDataError(f"{path}: cannot list directory: {e}") from e
    for entry in entries:
        e_stem, e_ext = split_extension(entry, extensions)
        if e_ext.lower() != ext.lower():
            continue
        mm = rx.match(e_stem)
        if not mm:
            continue
        full = os.path.join(os.path.dirname(path), entry)
        if not os.path.isfile(full):
            continue
        found.append((int(mm.group(1)), len(mm.group(1)), entry, full))
    if not any(f[3] == path or os.path.basename(f[3]) == name for f in found):
        found.append((int(m.group(2)), len(m.group(2)), name, path))
    # one file per number: of frame_1 and frame_0001, the one written as the picked file is
    width = len(m.group(2))
    found.sort(key=lambda f: (f[0], f[1] != width, f[2]))
    found = [f for i, f in enumerate(found) if i == 0 or f[0] != found[i - 1][0]]
    return FileSequence([f[3] for f in found], [f[0] for f in found],
                        (directory, prefix, suffix, ext))


#: numbers on their common step leaving more than this many steps per file: numbered by an
#: irregular count (PySPH numbers its dumps by iteration: an adaptive time step's output
#: times, 0, 200, 370, 543), so each file is one frame
IRREGULAR_STEPS_PER_FILE = 2
#: the intervals between files that must share a step before a shorter first or last one is
#: set aside (frame_numbers): with fewer, 0, 100, 150 is a step of 50 with a gap
MIN_REGULAR_INTERVALS = 2


def spread(length: int, count: int) -> list[int]:
    """At most ``count`` indices of a series of ``length`` files, evenly spread, its first and
    last included (what framing and the import's phase scan read of a long series)."""
    if length <= count:
        return list(range(length))
    return sorted({round(k * (length - 1) / (count - 1)) for k in range(count)}) if count > 1 else [0]


def _regular_intervals(intervals) -> tuple[int, int]:
    """(start, stop) of the file intervals that set the series' step: all of them, less a first
    or a last one shorter than the others' common step (a solver's final dump at the last
    iteration, 1050 after 0, 100, ..., 1000) while at least ``MIN_REGULAR_INTERVALS`` stay."""
    start, stop = 0, len(intervals)
    if stop - start > MIN_REGULAR_INTERVALS and intervals[stop - 1] < math.gcd(*intervals[start:stop - 1]):
        stop -= 1
    if stop - start > MIN_REGULAR_INTERVALS and intervals[start] < math.gcd(*intervals[start + 1:stop]):
        start += 1
    return start, stop


def frame_numbers(numbers) -> tuple[list[int], int]:
    """(the numbers a series binds to frames, their step) for its files' sorted ``numbers``:
    the numbers on their common step (a gap is an empty frame; a file a short interval off it
    at either end is its own frame, one step beyond its neighbour), or their ranks 0, 1, 2, ... where
    that step would leave most frames without a file."""
    numbers = [int(n) for n in numbers]
    if len(numbers) < 2:
        return numbers, 1
    intervals = [b - a for a, b in zip(numbers, numbers[1:])]
    start, stop = _regular_intervals(intervals)
    step = math.gcd(*intervals[start:stop]) or 1
    bound = numbers[start:stop + 1]
    bound = [bound[0] - step] * start + bound + [bound[-1] + step] * (len(intervals) - stop)
    if (bound[-1] - bound[0]) // step + 1 > IRREGULAR_STEPS_PER_FILE * len(numbers):
        return list(range(len(numbers))), 1
    return bound, step
