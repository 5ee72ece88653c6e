"""The world's Environment Texture: an equirectangular image the camera sees where nothing
covers the background, and whose mean lights the scene as a uniform world.

Directions map to the image as Cycles' Environment Texture node maps them (its
direction_to_equirectangular: u = 0.5 - atan2(y, x) / 2 pi, v = 1 - acos(z) / pi, +X at the
image's centre, the zenith at its top row), looked up with its Linear interpolation (pixel
centres at (i + 0.5) / size, the columns periodic, the rows clamped). Rows are bottom first,
as Blender's ``Image.pixels``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .constants import WORLD_MAP_HEAD, WORLD_MAP_MAX_COLUMNS, WORLD_TEXTURE_SHARE


@dataclass
class Environment:
    """An equirectangular radiance image (h, w, 3), scene-linear, times ``strength``;
    ``rotation``: the 3x3 map from world directions to the texture's (a Mapping node's)."""
    pixels: np.ndarray
    strength: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    unit_mean: np.ndarray | None = None     # the image's mean over the sphere, once computed
    importance: bool = True                 # sampled directions drawn from its texels too (world_map)

    def __post_init__(self):
        px = np.asarray(self.pixels, np.float32)
        if px.ndim != 3 or px.shape[2] != 3 or px.shape[0] < 1 or px.shape[1] < 1:
            raise ValueError(f"an environment image is (h, w, 3), got {px.shape}")
        self.pixels = px

    def mean_radiance(self) -> np.ndarray:
        """The image's mean over the sphere (each row weighted by the solid angle of its band
        of latitude) x strength: the uniform world that gives the same total light (whatever
        the rotation)."""
        if self.unit_mean is None:
            h = self.pixels.shape[0]
            polar = np.pi * (1.0 - np.arange(h + 1) / h)         # from the bottom row's lower edge
            band = np.abs(np.diff(np.cos(polar)))                # solid angle / 2 pi of each row
            rows = self.pixels.mean(axis=1, dtype=np.float64)    # (h, 3)
            self.unit_mean = (band @ rows) / band.sum()
        return self.strength * self.unit_mean

    def world_map(self, max_columns: int = WORLD_MAP_MAX_COLUMNS) -> tuple:
        """render.cl's world_map and world_shape's (width, height): (WORLD_MAP_HEAD + h w + h, 4)
        float32 as constants.py lays it out, the pixels x strength (rows bottom first) averaged
        down to at most ``max_columns`` columns (block_mean), and (w, h). render.cl
        world_radiance looks it up as ``radiance`` does; world_direction draws directions with
        a density proportional to the brightest mean radiance of each texel and its 8
        neighbours x the sine of its polar angle (constant over the texel in texture
        coordinates), world_density evaluates it. A
        Mapping that scales (rotation not orthonormal), a black image or ``importance`` False
        give the texture's share 0: directions follow the lobes alone."""
        pixels = self.pixels
        if pixels.shape[1] > max_columns:
            pixels = block_mean(pixels, -(-pixels.shape[1] // max_columns))
        h, w = pixels.shape[:2]
        rotation = np.asarray(self.rotation, np.float64)
        out = np.zeros((WORLD_MAP_HEAD + h * w + h, 4), np.float32)
        out[:3, :3] = rotation
        out[3:6, :3] = np.linalg.inv(rotation)
        texels = pixels * np.float32(self.strength)
        out[WORLD_MAP_HEAD:WORLD_MAP_HEAD + h * w, :3] = texels.reshape(-1, 3)
        polar = np.pi * (1.0 - (np.arange(h) + 0.5) / h)
        # each texel's brightest neighbour (the columns wrap, the rows clamp): the Linear lookup
        # spreads a bright texel half a texel into its neighbours, whose own dim values would
        # draw that spill seldom and weigh it high (fireflies beside a small sun)
        luminance = np.maximum(texels, 0.0).mean(axis=2, dtype=np.float64)
        padded = np.pad(luminance, ((1, 1), (0, 0)), mode="edge")
        rowwise = np.maximum(np.maximum(padded[:-2], padded[1:-1]), padded[2:])
        spread = np.maximum(np.maximum(np.roll(rowwise, 1, axis=1), rowwise), np.roll(rowwise, -1, axis=1))
        weight = spread * np.sin(polar)[:, None]
        rows = weight.sum(axis=1)
        total = rows.sum()
        within = np.cumsum(weight, axis=1)
        flat = rows <= 0.0
        within[flat] = np.arange(1, w + 1)[None, :]            # a black row: uniform, never drawn
        out[WORLD_MAP_HEAD:WORLD_MAP_HEAD + h * w, 3] = (within / within[:, -1:]).reshape(-1)
        if total > 0.0:
            out[WORLD_MAP_HEAD + h * w:, 0] = np.cumsum(rows) / total
            out[WORLD_MAP_HEAD + h * w:, 1] = rows / total
            out[-1, 0] = 1.0
        orthonormal = np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
        out[0, 3] = WORLD_TEXTURE_SHARE if self.importance and total > 0.0 and orthonormal else 0.0
        return out, (w, h)

    def radiance(self, directions: np.ndarray) -> np.ndarray:
        """(n, 3) radiance toward the world along (n, 3) world directions (any length)."""
        d = np.asarray(directions, np.float64) @ np.asarray(self.rotation, np.float64).T
        length = np.maximum(np.linalg.norm(d, axis=1), 1e-30)
        u = 0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2.0 * np.pi)
        v = 1.0 - np.arccos(np.clip(d[:, 2] / length, -1.0, 1.0)) / np.pi
        return self.strength * bilinear(self.pixels, u, v)


def bilinear(pixels: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Linear interpolation of (h, w, c) pixels at texture coordinates (u, v) in [0, 1]:
    columns wrap around (longitude), rows clamp at the poles."""
    h, w = pixels.shape[:2]
    x, y = u * w - 0.5, np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c0, c1 = x0.astype(np.int64) % w, (x0.astype(np.int64) + 1) % w
    r0 = y0.astype(np.int64)
    r1 = np.minimum(r0 + 1, h - 1)
    top = pixels[r1, c0] * (1 - fx) + pixels[r1, c1] * fx
    bottom = pixels[r0, c0] * (1 - fx) + pixels[r0, c1] * fx
    return (bottom * (1 - fy) + top * fy).astype(np.float32)


def block_mean(pixels: np.ndarray, k: int) -> np.ndarray:
    """(h, w, c) pixels averaged over blocks of k x k (the last row and column of blocks over
    the pixels they hold)."""
    h, w = pixels.shape[:2]
    starts_y, starts_x = np.arange(0, h, k), np.arange(0, w, k)
    rows = np.add.reduceat(pixels.astype(np.float64), starts_y, axis=0) / np.diff(np.append(starts_y, h))[:, None, None]
    blocks = np.add.reduceat(rows, starts_x, axis=1) / np.diff(np.append(starts_x, w))[None, :, None]
    return blocks.astype(np.float32)
