"""Frame lists: ``"1-200"``, ``"1-10,20,30-40"`` <-> sorted frame numbers, and the contiguous
ranges the array tasks render (``blender -s A -e B -a`` renders one range)."""
from __future__ import annotations

import re

from . import FarmError


_ITEM = re.compile(r"^(-?\d+)(?:-(-?\d+))?$")      # N or A-B (frames may be negative)


def parse_frames(spec: str, step: int = 1) -> list[int]:
    """Sorted unique frames of ``spec``, a range A-B taken every ``step`` frames from A;
    raises FarmError for bad syntax or no frames."""
    frames = set()
    for item in str(spec).replace(" ", "").split(","):
        if not item:
            continue
        m = _ITEM.match(item)
        if m is None:
            raise FarmError(f"frames '{spec}': '{item}' is not a frame N or a range A-B")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise FarmError(f"frames '{spec}': the range {a}-{b} has no frames (the end is before the start)")
        frames.update(range(a, b + 1, max(1, int(step))))
    if not frames:
        raise FarmError(f"frames '{spec}': no frames to render")
    return sorted(frames)


def runs(frames, step: int = 1) -> list[tuple[int, int]]:
    """``(first, last)`` runs of sorted frames ``step`` apart (contiguous at step 1)."""
    out = []
    for f in sorted(frames):
        if out and f == out[-1][1] + step:
            out[-1] = (out[-1][0], f)
        else:
            out.append((f, f))
    return out


def format_frames(frames) -> str:
    """``[1, 2, 3, 5]`` -> ``"1-3,5"`` (what parse_frames reads)."""
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs(frames))


def task_ranges(frames, chunk: int, step: int = 1) -> list[tuple[int, int]]:
    """The frames split into ranges of at most ``chunk`` frames ``step`` apart (a scene's Frame
    Step: a task renders first, first + step, ... last), one per array task."""
    if chunk < 1:
        raise FarmError(f"frames per task must be at least 1, got {chunk}")
    out = []
    for a, b in runs(frames, step):
        out.extend((s, min(s + (chunk - 1) * step, b)) for s in range(a, b + 1, chunk * step))
    return out


def blender_cli_frames(argv, scene_range) -> list[int] | None:
    """The frames a Blender executable renders by its command line: ``-f 3,5..7`` lists them,
    ``-a`` renders ``scene_range`` (``-s``/``-e`` have set it). None when a frame is given
    relative (``+2``), which only Blender resolves."""
    frames = set()
    for i, arg in enumerate(argv):
        if arg in ("-f", "--render-frame") and i + 1 < len(argv):
            for item in argv[i + 1].split(","):
                first, _, last = item.partition("..")
                if not _ITEM.match(first) or (last and not _ITEM.match(last)):
                    return None
                frames.update(range(int(first), int(last or first) + 1))
        elif arg in ("-a", "--render-anim"):
            frames.update(scene_range)
    return sorted(frames)
