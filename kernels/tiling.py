"""Tiles of a frame for kernel launches: short launches, so a cancel request is seen
quickly, aligned to the work-groups, so the image does not depend on the tiling."""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .scene import Camera, ParticleSet, camera_rays, clip_box

if TYPE_CHECKING:
    from .grid import GridParticles

# Aim for kernel launches of about this long, so a cancel request is seen quickly.
TARGET_LAUNCH_S = 0.1
# A launch this short is mostly its fixed cost (arguments, copies): no rate is read from it.
RATE_MIN_S = 0.02
# How much a launch shorter than RATE_MIN_S may grow the next one's cost (a longer one: 2x).
SHORT_GROWTH_MAX = 8.0
# The rate that sizes the next tile is the slowest of the last this many tiles': rows of
# dense data lie together, so it is still the dense rows' rate, while a launch that a busy
# machine held up once (a tile of one work-group taking 30 ms) sizes only the next few tiles
# (as the slowest ever, it kept a whole pass in tiles of 64-192 pixels: 577 launches, 1.7 s
# wall where 10 launches took 0.67 s)
RATE_MEMORY = 4
# Work-groups of GROUP x GROUP pixels, aligned to the region: the sampler shares random
# offsets within a group, so a fixed layout keeps images identical for the same seed.
# (Smaller where a driver cannot execute 64 work-items of a kernel at once.)
GROUP = 8


@dataclass
class Region:
    """A sub-rectangle (render border) of a full_w x full_h frame; x, y from the bottom left."""
    x: int
    y: int
    w: int
    h: int

    @classmethod
    def full(cls, width, height):
        return cls(0, 0, width, height)


def launch_shape(w: int, h: int, group: int = GROUP):
    """(global size, local size) covering w x h pixels with whole work-groups."""
    return ((w + group - 1) // group * group, (h + group - 1) // group * group), (group, group)


class Tiler:
    """Tiles of a region for kernel launches of about TARGET_LAUNCH_S each: bands of whole
    work-group rows, split into chunks of whole work-group columns, sized by a per-pixel cost
    map, so a cancel request is seen quickly even where single rows are slow (shadows, big
    frames, dense data). The map is either a prediction (``ray_steps``: a ray missing the data
    costs next to nothing, one through it its steps), converted to time by the slowest rate
    seen so far (a tile at most twice the last one's cost), or (``seconds``) the time each
    pixel took in an earlier pass. Tiles are aligned to the region's work-groups, so the image
    does not depend on the tiling."""

    def __init__(self, region: Region, group: int, cost: np.ndarray | None = None, seconds: bool = False,
                 rate: float | None = None):
        self.region, self.group = region, group
        cost = np.ones((region.h, region.w)) if cost is None else np.asarray(cost, np.float64)
        # summed-area table: the cost of any tile in O(1); the sums made in place (the same
        # sums as two cumsums and a copy, at a third of the host time: a new one every pass)
        self.table = np.zeros((region.h + 1, region.w + 1))
        inner = self.table[1:, 1:]
        np.cumsum(cost, axis=0, out=inner)
        np.cumsum(inner, axis=1, out=inner)
        self.seconds = seconds
        self.slowest = float("inf") if rate is None else rate            # cost units per second
        self.rates = [] if rate is None else [rate]                    # the last RATE_MEMORY measured
        first = self.cost(0, 0, min(group, region.w), min(group, region.h))
        self.target = TARGET_LAUNCH_S if seconds else (
            first if rate is None else max(rate * TARGET_LAUNCH_S, first))  # one group first
        self.y = self.x = 0
        self.band = 0

    def cost(self, x: int, y: int, w: int, h: int) -> float:
        return float(self._costs(x, y, w, h))

    def _costs(self, x, y, w, h) -> np.ndarray:
        """The predicted cost of the tile (x, y, w, h) from the summed-area table; w or h may
        be an array of sizes (the same sums, elementwise)."""
        t = self.table
        return t[y + h, x + w] - t[y, x + w] - t[y + h, x] + t[y, x]

    def _fit(self, start: int, limit: int, cost_of) -> int:
        """The largest multiple of the group (at least one group, at most ``limit``) whose cost
        from ``start`` stays within the target; cost_of(sizes) gives the costs of an array of
        sizes (one call per tile, not one per size: those were a twentieth of a Reference
        frame's host time)."""
        g = self.group
        sizes = np.minimum(np.arange(g, limit - start + g, g), limit - start)
        costs = cost_of(sizes)
        ok = np.flatnonzero(costs <= self.target)
        return int(sizes[ok[-1]]) if len(ok) else int(sizes[0])

    def next_tile(self):
        r = self.region
        if self.x >= r.w:                                     # next band
            self.y += self.band
            self.x = self.band = 0
        if self.y >= r.h:
            return None
        if self.band == 0:
            self.band = self._fit(self.y, r.h, lambda h: self._costs(0, self.y, r.w, h))
        width = self._fit(self.x, r.w, lambda w: self._costs(self.x, self.y, w, self.band))
        tile = Region(r.x + self.x, r.y + self.y, width, self.band)
        self.x += width
        return tile

    def record(self, tile: Region, seconds: float):
        predicted = self.cost(tile.x - self.region.x, tile.y - self.region.y, tile.w, tile.h)
        if self.seconds:
            # measured costs: shrink the target when the device is slower than last pass
            self.target = TARGET_LAUNCH_S * min(1.0, predicted / max(seconds, 1e-6))
            return
        # The slowest recent rate (RATE_MEMORY) sizes the next tile (rays through dense data
        # cost many times their steps through empty space), growing at most 2x per tile. Tiles shorter than
        # RATE_MIN_S measure the launch's fixed cost, not the rate: they only grow the target,
        # by TARGET_LAUNCH_S / their time (their time bounds the rays' from above, so at the
        # same rate the next tile stays within the target), at most SHORT_GROWTH_MAX. A first
        # pass with screen sampling traces a tenth of its pixels: at 2x per tile it took ten
        # tiles of a few milliseconds, whose fixed costs and half-idle cores cost a quarter of
        # its wall time.
        # (a short tile measures no rate, but it takes an older rate's place in the memory)
        rate = predicted / seconds if seconds >= RATE_MIN_S else float("inf")
        self.rates = (self.rates + [rate])[-RATE_MEMORY:]
        self.slowest = min(self.rates)
        if seconds >= RATE_MIN_S:
            growth = 2.0
        else:
            growth = min(SHORT_GROWTH_MAX, TARGET_LAUNCH_S / max(seconds, 1e-9))
        self.target = float(min(self.slowest * TARGET_LAUNCH_S, growth * max(self.target, predicted)))


# A ray's fixed cost (launch, set-up, the pixel's output) in ray-marching steps.
RAY_OVERHEAD_STEPS = 4
# The cost map is predicted from one ray per COST_STRIDE x COST_STRIDE pixels: it only sizes
# tiles, and a ray per pixel cost as much host time as a fast frame's kernels.
COST_STRIDE = 4


def ray_steps(grid: GridParticles, particles: ParticleSet, camera: Camera, width: int, height: int,
              region: Region, step: float) -> np.ndarray:
    """(h, w) predicted cost of each pixel of ``region``: the ray's steps of ``step`` (local
    units) through the grid's box, plus RAY_OVERHEAD_STEPS; each COST_STRIDE x COST_STRIDE
    block of pixels takes the value of its middle ray."""
    local_from_world = np.linalg.inv(particles.local_to_world)
    o, d, t0, t1, _ = camera_rays(camera, width, height, region, local_from_world, stride=COST_STRIDE)
    lo, hi = grid.box_lo[:3].astype(np.float64), grid.box_hi[:3].astype(np.float64)
    t0, t1 = clip_box(o, d, lo, hi, t0, t1)
    length = np.maximum(t1 - t0, 0.0) * np.linalg.norm(d, axis=1)
    rows, cols = -(-region.h // COST_STRIDE), -(-region.w // COST_STRIDE)
    coarse = (np.nan_to_num(length, posinf=0.0) / step).reshape(rows, cols)
    full = np.repeat(np.repeat(coarse, COST_STRIDE, axis=0), COST_STRIDE, axis=1)[:region.h, :region.w]
    return full + RAY_OVERHEAD_STEPS
