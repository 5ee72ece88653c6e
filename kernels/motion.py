"""Motion blur: each pass renders the particles where they are at one time of the shutter,
x + displacement x t (t in frames from the frame's own time, the displacement a frame's worth
of velocity), so the passes average over the shutter.

A pass's time is a base-2 radical inverse of its index, shifted per seed (Cranley-Patterson):
over seeds every pass's time is uniform over the shutter (the passes' mean is unbiased for the
shutter's), and the first 2^k passes take one time in each 1/2^k of it, so a render stopped
early (adaptive sampling, a time limit) has still sampled it evenly. Every pass builds the
grid (and interior cache) of its time: the particles are sorted anew. A moving camera
(``camera_path``: its matrices at the shutter's open and close) takes each pass's rays from
its pose at that time, rotation and translation interpolated (a quaternion's slerp, as Cycles
interpolates transforms). Moving meshes (``meshes``: a MeshMotion, their corners at the
shutter's open and close) get a tree per pass of their corners interpolated to its time.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .mesh import MeshSet
from .scene import Camera, ParticleSet
from .sph import hash_u32

# the seed's shift of the shutter times comes from its own hash stream
SHUTTER_SALT = 0x5bd1e995


@dataclass
class Motion:
    """Per-particle displacement over one frame (local units, (N, 3); None: the particles
    keep still) and the shutter, the times [open, close] in frames from the frame's time
    (Blender's Shutter and Position: Center (-s/2, s/2), Start (0, s), End (-s, 0));
    ``camera_path``: None, or the camera's 4x4 world matrices at the frame's time, at the
    shutter's open and at its close (camera_at); ``meshes``: None, or the moving meshes
    (MeshMotion)."""
    displacement: np.ndarray | None
    shutter: tuple
    importance: tuple = (32, 1)     # the grids' importance bins and dilations (Renderer.prepare)
    camera_path: tuple | None = None
    meshes: "MeshMotion | None" = None

    def __post_init__(self):
        if self.displacement is not None:
            d = np.ascontiguousarray(self.displacement, np.float32)
            if d.ndim != 2 or d.shape[1] != 3:
                raise ValueError(f"a displacement per particle is (N, 3), got {d.shape}")
            if not np.isfinite(d).all():
                raise ValueError("the particles' displacements must be finite")
            self.displacement = d
        a, b = map(float, self.shutter)
        if not b >= a:
            raise ValueError(f"the shutter closes before it opens: {self.shutter}")
        self.shutter = (a, b)
        if self.camera_path is not None:
            path = tuple(np.asarray(m, np.float64).reshape(4, 4) for m in self.camera_path)
            if len(path) != 3 or not all(np.isfinite(m).all() for m in path):
                raise ValueError("a camera path is three finite 4x4 matrices: at the frame, at open, at close")
            self.camera_path = path

    @property
    def moves_particles(self) -> bool:
        """Whether the passes need a grid each (some particle moves)."""
        return self.displacement is not None and bool(self.displacement.any())

    @staticmethod
    def from_shutter(displacement: np.ndarray | None, length: float, position: str = "CENTER",
                     importance: tuple = (32, 1), camera_path: tuple | None = None,
                     meshes: "MeshMotion | None" = None) -> "Motion":
        """Blender's Motion Blur Shutter (frames) and Position."""
        return Motion(displacement, shutter_times(length, position), importance, camera_path, meshes)

    def fraction(self, t: float) -> float:
        """Where time ``t`` lies in the shutter, 0 at its open, 1 at its close."""
        a, b = self.shutter
        return 0.0 if b <= a else (t - a) / (b - a)

    def camera_at(self, camera: Camera, t: float) -> Camera:
        """``camera`` (the frame's) as it stands at time ``t`` of the shutter: carried by the
        map from its pose at the frame to the pose interpolated between open and close."""
        if self.camera_path is None:
            return camera
        at_frame, opens, closes = self.camera_path
        pose = interpolate_pose(opens, closes, self.fraction(t))
        return moved_camera(camera, pose @ np.linalg.inv(at_frame))

    def time(self, pass_index: int, seed: int) -> float:
        """The time (frames) pass ``pass_index`` renders the particles at."""
        a, b = self.shutter
        return a + (b - a) * shutter_fraction(pass_index, seed)

    def moved(self, particles: ParticleSet, t: float) -> ParticleSet:
        """The particles at time ``t``."""
        if self.displacement is None:
            return particles
        positions = particles.positions + np.float32(t) * self.displacement
        return replace(particles, positions=positions.astype(np.float32, copy=False))

    def reach(self) -> tuple:
        """(lo, hi) (3,) of the displacements over the shutter, per axis: what the particles'
        box grows by."""
        if self.displacement is None:
            return np.zeros(3), np.zeros(3)
        a, b = self.shutter
        ends = np.stack([self.displacement * a, self.displacement * b])
        return ends.min(axis=(0, 1)), ends.max(axis=(0, 1))


def radical_inverse(i: int) -> float:
    """The base-2 radical inverse of i (its bits mirrored about the binary point)."""
    i = int(i) & 0xFFFFFFFF
    i = ((i >> 1) & 0x55555555) | ((i & 0x55555555) << 1)
    i = ((i >> 2) & 0x33333333) | ((i & 0x33333333) << 2)
    i = ((i >> 4) & 0x0F0F0F0F) | ((i & 0x0F0F0F0F) << 4)
    i = ((i >> 8) & 0x00FF00FF) | ((i & 0x00FF00FF) << 8)
    i = ((i >> 16) | (i << 16)) & 0xFFFFFFFF
    return i / 2.0 ** 32


def shutter_fraction(pass_index: int, seed: int) -> float:
    """Where in the shutter (0..1) pass ``pass_index`` of seed ``seed`` lies."""
    shift = int(hash_u32(np.uint32((int(seed) ^ SHUTTER_SALT) & 0xFFFFFFFF))) / 2.0 ** 32
    return (radical_inverse(pass_index) + shift) % 1.0


@dataclass
class MeshMotion:
    """The scene's meshes (``mesh_set``, world space, a vertex per triangle corner) with their
    corners at the shutter's open and close (``opens``, ``closes``: (V, 3), world): a pass's
    meshes are the same triangles with their corners linearly between the two. ``posed``:
    (start, end, to_open, to_close) for corner ranges that move rigidly (an animated object),
    the 4x4 world maps from the frame's pose to the open's and the close's: those corners (and
    normals) follow the pose interpolated between them (interpolate_pose: a turning object
    keeps its shape), not the straight line."""
    mesh_set: MeshSet
    opens: np.ndarray
    closes: np.ndarray
    posed: tuple = ()

    def __post_init__(self):
        n = len(self.mesh_set.vertices)
        self.opens = np.ascontiguousarray(self.opens, np.float32).reshape(-1, 3)
        self.closes = np.ascontiguousarray(self.closes, np.float32).reshape(-1, 3)
        if len(self.opens) != n or len(self.closes) != n:
            raise ValueError(f"{n} mesh corners, {len(self.opens)} at the open and {len(self.closes)} at the close")
        if not (np.isfinite(self.opens).all() and np.isfinite(self.closes).all()):
            raise ValueError("the meshes' corners must be finite over the shutter")

    def at(self, f: float) -> MeshSet:
        """The meshes a fraction ``f`` of the way from the shutter's open to its close."""
        corners = (np.float32(1.0 - f) * self.opens + np.float32(f) * self.closes).astype(np.float32)
        normals = self.mesh_set.normals
        if self.posed and normals is not None:
            normals = normals.copy()
        for start, end, to_open, to_close in self.posed:
            pose = interpolate_pose(np.asarray(to_open, np.float64), np.asarray(to_close, np.float64), f)
            frame_corners = self.mesh_set.vertices[start:end].astype(np.float64)
            corners[start:end] = frame_corners @ pose[:3, :3].T + pose[:3, 3]
            if normals is not None:
                normals[start:end] = normals[start:end].astype(np.float64) @ np.linalg.inv(pose[:3, :3])
        return replace(self.mesh_set, vertices=corners, normals=normals)


def shutter_times(length: float, position: str = "CENTER") -> tuple:
    """(open, close) in frames from the frame's time of Blender's Shutter (frames) at its
    Position."""
    opens = {"CENTER": -0.5 * length, "START": 0.0, "END": -length}[position]
    return opens, opens + length


def _quaternion(r: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0.0:
        s = 2.0 * np.sqrt(1.0 + t)
        return np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
    q = np.empty(4)
    q[0] = (r[k, j] - r[j, k]) / s
    q[1 + i] = 0.25 * s
    q[1 + j] = (r[j, i] + r[i, j]) / s
    q[1 + k] = (r[k, i] + r[i, k]) / s
    return q


def _rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def interpolate_pose(a: np.ndarray, b: np.ndarray, f: float) -> np.ndarray:
    """The 4x4 pose a fraction ``f`` of the way from ``a`` to ``b``: the translation linear,
    the rotation along the shorter great arc of their quaternions (slerp), a scale per axis
    taken out first and interpolated linearly."""
    sa, sb = np.linalg.norm(a[:3, :3], axis=0), np.linalg.norm(b[:3, :3], axis=0)
    qa, qb = _quaternion(a[:3, :3] / sa), _quaternion(b[:3, :3] / sb)
    if qa @ qb < 0.0:
        qb = -qb
    angle = float(np.arccos(np.clip(qa @ qb, -1.0, 1.0)))
    if angle < 1e-6:
        q = (1.0 - f) * qa + f * qb
    else:
        q = (np.sin((1.0 - f) * angle) * qa + np.sin(f * angle) * qb) / np.sin(angle)
    out = np.eye(4)
    out[:3, :3] = _rotation(q) * ((1.0 - f) * sa + f * sb)
    out[:3, 3] = (1.0 - f) * a[:3, 3] + f * b[:3, 3]
    return out


def moved_camera(camera: Camera, transform: np.ndarray) -> Camera:
    """``camera`` carried by the 4x4 world map ``transform``: its points (origin, the frame's
    corner) as points, its directions (forward, the frame's edges) as directions."""
    point = lambda p: transform[:3, :3] @ np.asarray(p, np.float64) + transform[:3, 3]
    direction = lambda v: transform[:3, :3] @ np.asarray(v, np.float64)
    return replace(camera, origin=point(camera.origin), forward=direction(camera.forward),
                   frame_corner=point(camera.frame_corner), frame_u=direction(camera.frame_u),
                   frame_v=direction(camera.frame_v))
