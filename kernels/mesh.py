"""Triangle meshes for the renderer: the mesh set, its BVH and the device buffers.

A MeshSet holds every triangle of a frame in world space (the Blender side flattens the
evaluated depsgraph's objects into one set with ``merge``). ``build_bvh`` builds a bounding
volume hierarchy over it on the host with NumPy alone, level by level, never a Python loop
over triangles: the triangles sorted by the 30-bit Morton code of their box centres, each node
split where its range's codes first differ in their highest differing bit (the split of a
Karras 2012 LBVH, found for a whole level at once by one ``searchsorted`` on the sorted
codes), leaves of at most LEAF_SIZE triangles, the bounds gathered bottom-up.
``build_device_mesh`` builds the same kind of tree on the device (cl/mesh_build.cl), the
renderer's build; the host's is its reference and fallback. The flattened arrays are what
cl/mesh.cl traverses (its header gives the layout; docs/meshes.md the design).
``MeshAccelerator`` rebuilds only when the set's content changes.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from .constants import (MESH_BUILD_GROUP, MESH_LEAF_SIZE, MESH_SHADING_HEAD, MESH_SHADING_STRIDE,
                        MESH_SPECULAR_MU_NODES, MESH_STACK_SIZE)
from .microfacet import Lobes, principled_lobes

#: most triangles a leaf holds (the host's build and the device's)
LEAF_SIZE = MESH_LEAF_SIZE
MORTON_BITS = 10            # per axis: 30-bit codes in a uint32


class MeshError(ValueError):
    """A mesh set that cannot be built (the message names the problem)."""


@dataclass(frozen=True)
class MeshSet:
    """Triangles in world space: vertices (V, 3) float32, triangles (T, 3) int32 corner
    indices, materials (T,) int32 material slot per triangle, normals (V, 3) float32 per
    vertex or None, smooth (T,) bool: which triangles interpolate the vertex normals (the
    others are shaded flat with their plane's normal)."""
    vertices: np.ndarray
    triangles: np.ndarray
    materials: np.ndarray
    normals: np.ndarray | None
    smooth: np.ndarray

    def __len__(self) -> int:
        return len(self.triangles)

    def same_content(self, other: "MeshSet") -> bool:
        """Whether ``other`` holds the same triangles, array for array (a frame whose meshes
        did not change reuses its BVH: MeshAccelerator). Where they differ this stops at the
        first array that does, and in the arrays' sizes at once; a NaN never equals itself,
        so a set holding one is always built again."""
        if (self.normals is None) != (other.normals is None):
            return False
        pairs = zip((self.triangles, self.vertices, self.materials, self.smooth, self.normals),
                    (other.triangles, other.vertices, other.materials, other.smooth, other.normals))
        return all(a is None or np.array_equal(a, b) for a, b in pairs)


def make_mesh_set(vertices, triangles, materials=None, normals=None, smooth=None) -> MeshSet:
    """A validated MeshSet. ``materials`` defaults to slot 0 everywhere; ``smooth`` defaults
    to every triangle when ``normals`` are given, else none."""
    v = np.ascontiguousarray(np.asarray(vertices, np.float32).reshape(-1, 3))
    tris = np.asarray(triangles)
    if tris.size and not np.issubdtype(tris.dtype, np.integer):
        raise MeshError(f"triangle indices must be integers, not {tris.dtype}")
    tris = np.ascontiguousarray(tris.reshape(-1, 3).astype(np.int32))
    if tris.size and (tris.min() < 0 or tris.max() >= len(v)):
        raise MeshError(f"triangle indices must lie in 0..{len(v) - 1}, found "
                        f"{int(tris.min())}..{int(tris.max())}")
    n = len(tris)
    mats = np.zeros(n, np.int32) if materials is None else np.asarray(materials).astype(np.int32).ravel()
    if len(mats) != n:
        raise MeshError(f"{len(mats)} material slots for {n} triangles")
    if normals is not None:
        normals = np.ascontiguousarray(np.asarray(normals, np.float32).reshape(-1, 3))
        if len(normals) != len(v):
            raise MeshError(f"{len(normals)} vertex normals for {len(v)} vertices")
    if smooth is None:
        smooth = np.full(n, normals is not None)
    smooth = np.asarray(smooth, bool).ravel()
    if len(smooth) != n:
        raise MeshError(f"{len(smooth)} smooth flags for {n} triangles")
    if smooth.any() and normals is None:
        raise MeshError("smooth triangles need vertex normals")
    return MeshSet(v, tris, mats, normals, smooth)


def empty_mesh_set() -> MeshSet:
    return make_mesh_set(np.zeros((0, 3)), np.zeros((0, 3), np.int32))


def merge(sets) -> MeshSet:
    """One MeshSet of several (objects of a frame), corner indices offset; normals kept where
    any set has them (a set without gets its triangles' plane normals and is shaded flat)."""
    sets = list(sets)
    if not sets:
        return empty_mesh_set()
    offsets = np.cumsum([0] + [len(s.vertices) for s in sets[:-1]])
    with_normals = any(s.normals is not None for s in sets)
    normals = None
    if with_normals:
        normals = np.concatenate([s.normals if s.normals is not None else np.zeros_like(s.vertices)
                                  for s in sets])
    return make_mesh_set(np.concatenate([s.vertices for s in sets]),
                         np.concatenate([s.triangles + o for s, o in zip(sets, offsets)]),
                         np.concatenate([s.materials for s in sets]), normals,
                         np.concatenate([s.smooth for s in sets]))


@dataclass(frozen=True)
class BVH:
    """The flattened tree (cl/mesh.cl's layout): nodes (2 N, 4) float32 lo and hi bounds,
    links (N, 2) int32, and per triangle in the tree's order triangles (3 T, 4) float32
    (v0, e1, e2), normals (3 T, 4) float32 at the corners, materials (T,) int32 and ids (T,)
    int32, its index in the MeshSet. depth: the deepest leaf's level (root 0); split: how
    the tree was split ("morton", or "median" where the Morton tree was too deep)."""
    nodes: np.ndarray
    links: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    materials: np.ndarray
    ids: np.ndarray
    depth: int
    split: str

    @property
    def n_triangles(self) -> int:
        """Triangles the tree's leaves hold (those of no area or with non-finite corners are
        left out; the arrays hold one placeholder where there are none)."""
        return int(self.links[self.links[:, 1] >= 0, 1].sum())

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.nodes, self.links, self.triangles, self.normals,
                                      self.materials, self.ids))


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """The 10 low bits of x moved to every third bit (bit i to bit 3 i)."""
    x = x.astype(np.uint32) & np.uint32(0x3FF)
    for shift, mask in ((16, 0x030000FF), (8, 0x0300F00F), (4, 0x030C30C3), (2, 0x09249249)):
        x = (x | (x << np.uint32(shift))) & np.uint32(mask)
    return x


def morton_codes(points: np.ndarray) -> np.ndarray:
    """30-bit Morton codes (uint32) of points quantised to 2^10 cells per axis of their box."""
    # the box of the points from their columns: min and max along axis 0 of an (N, 3) array
    # took 7 ms for 100k points, over the contiguous rows of its transpose 0.2 ms
    columns = np.ascontiguousarray(points.T)
    lo, hi = columns.min(1), columns.max(1)
    extent = hi.astype(np.float64) - lo
    scale = np.divide(float(1 << MORTON_BITS), extent, out=np.zeros(3), where=extent > 0).astype(np.float32)
    q = np.clip(((columns - lo[:, None]) * scale[:, None]).astype(np.int32), 0, (1 << MORTON_BITS) - 1)
    return (_spread_bits(q[0]) << np.uint32(2)) | (_spread_bits(q[1]) << np.uint32(1)) | _spread_bits(q[2])


def _splits(codes: np.ndarray, first: np.ndarray, last: np.ndarray, median: bool) -> np.ndarray:
    """Where each range [first, last] of the sorted codes splits: the first index of its right
    child. At the highest bit in which the range's end codes differ (every code of the range
    shares the bits above it, so the right child is the codes with that bit set), or at the
    middle where they do not differ (equal codes) or ``median`` is asked."""
    middle = (first + last + 1) // 2
    if median:
        return middle
    a = codes[first].astype(np.int64)
    x = a ^ codes[last].astype(np.int64)
    bit = np.frexp(x.astype(np.float64))[1] - 1         # highest set bit; -1 where x == 0
    bit = np.maximum(bit, 0)
    prefix = ((a >> bit) << bit) | (np.int64(1) << bit)
    split = np.searchsorted(codes, prefix, side="left")
    return np.where(x == 0, middle, split)


def _topology(codes: np.ndarray, leaf_size: int, median: bool):
    """The tree's nodes level by level: per level (first, last, child) of its nodes, child the
    first of an inner node's two children (adjacent ids) or -1 for a leaf. Node ids run level
    after level, so the ids of a level are consecutive."""
    first, last = np.zeros(1, np.int64), np.full(1, len(codes) - 1, np.int64)
    levels, next_id = [], 1
    while len(first):
        inner = last - first + 1 > leaf_size
        child = np.full(len(first), -1, np.int64)
        n_inner = int(inner.sum())
        child[inner] = next_id + 2 * np.arange(n_inner)
        next_id += 2 * n_inner
        levels.append((first, last, child))
        f, l = first[inner], last[inner]
        split = _splits(codes, f, l, median)
        first = np.empty(2 * n_inner, np.int64)
        last = np.empty(2 * n_inner, np.int64)
        first[0::2], last[0::2], first[1::2], last[1::2] = f, split - 1, split, l
    return levels, next_id


def _flatten(levels, n_nodes: int, tri_box: np.ndarray):
    """nodes (2 N, 4) bounds and links (N, 2) of the levels; leaf bounds from the sorted
    triangles' boxes ``tri_box`` (T, 6) = (lo, -hi) (the leaves partition them), inner bounds
    from the children, deepest level first. A box is kept as (lo, -hi), so that one minimum
    of six columns merges two (exactly: negation does not round)."""
    box = np.zeros((n_nodes, 6), np.float32)
    links = np.empty((n_nodes, 2), np.int32)
    base, bases = 0, []
    for first, last, child in levels:              # a level's ids are consecutive: one slice
        bases.append(base)
        leaf = child < 0
        links[base:base + len(first), 0] = np.where(leaf, first, child)
        links[base:base + len(first), 1] = np.where(leaf, last - first + 1, -1)
        base += len(first)
    leaf_ids = np.flatnonzero(links[:, 1] > 0)
    if len(leaf_ids):
        # the j-th triangle of every leaf at once (its last where it has fewer), a few takes
        # of rows: a leaf holds at most leaf_size (minimum.reduceat over the (T, 3) rows took
        # a fifth of the build)
        start, count = links[leaf_ids, 0], links[leaf_ids, 1]
        leaf_box = np.take(tri_box, start, axis=0)
        for j in range(1, int(count.max())):
            np.minimum(leaf_box, np.take(tri_box, start + np.minimum(j, count - 1), axis=0), out=leaf_box)
        box[leaf_ids] = leaf_box
    # a level's inner nodes have their children two by two, in order, as the next level's
    # nodes (_topology): slices of it, no gathers
    for k in range(len(levels) - 2, -1, -1):
        inner = np.flatnonzero(levels[k][2] >= 0)
        b = bases[k + 1]
        box[bases[k] + inner] = np.minimum(box[b:b + 2 * len(inner):2], box[b + 1:b + 2 * len(inner):2])
    nodes = np.zeros((n_nodes, 2, 4), np.float32)
    nodes[:, 0, :3], nodes[:, 1, :3] = _pad(box[:, :3], -1.0), _pad(-box[:, 3:], 1.0)
    return nodes.reshape(-1, 4), links


def _pad(x: np.ndarray, outward: float) -> np.ndarray:
    """Box faces moved out by two ulp and 1e-20: a ray that starts on a face and runs along it
    (a zero direction component, whose inverse the kernel takes of 1e-30) then lies strictly
    inside the slab instead of on its edge, where the slab test's product 0 * 1e30 would cut
    the interval to [.., 0]. Monotonic, so children stay inside their parents."""
    x = x.astype(np.float64)
    return (x + outward * (np.abs(x) * 2.0 ** -22 + 1e-20)).astype(np.float32)


def _write_corner_normals(out: np.ndarray, mesh: MeshSet, face_normals):
    """out (T, 3, 4)[..., :3]: the shading normals at the corners of the mesh set's triangles:
    the vertex normals of smooth triangles (a zero normal falls back to the plane's), the
    plane's normal elsewhere. ``face_normals()`` gives the planes' normals (T, 3), asked only
    where one is needed (a tessellated surface of smooth faces needs none)."""
    smooth = mesh.smooth if mesh.normals is not None else np.zeros(len(mesh), bool)
    planes = None
    if not smooth.all():
        planes = face_normals()
        for k in range(3):
            out[:, k, :3] = planes
    if not smooth.any():
        return
    # every triangle smooth (a tessellated surface): whole-array writes, no fancy indexing
    every = bool(smooth.all())
    at = slice(None) if every else np.flatnonzero(smooth)
    vn = np.take(mesh.normals, mesh.triangles if every else np.take(mesh.triangles, at, axis=0), axis=0)
    length = np.sqrt(np.einsum("ijk,ijk->ij", vn, vn))
    zero = length == 0
    vn /= np.where(zero, 1.0, length)[..., None]
    if zero.any():                                     # a zero vertex normal: the plane's
        t, corner = np.nonzero(zero)
        planes = face_normals() if planes is None else planes
        vn[t, corner] = planes[at][t]
    out[at, :, :3] = vn


def _sorted_by_code(codes: np.ndarray, first: int | None = None):
    """(sorted codes, the permutation that sorts them), ties in index order: one sort of
    code << 32 | index (NumPy sorts 64-bit keys far faster than it argsorts). ``first``: only
    the first so many of each, the permutation as int32 (the device build's), read from the
    keys' 32-bit halves instead of shifted out of them."""
    keys = np.sort((codes.astype(np.uint64) << np.uint64(32)) | np.arange(len(codes), dtype=np.uint64))
    if first is None:
        return (keys >> np.uint64(32)).astype(np.uint32), (keys & np.uint64(0xFFFFFFFF)).astype(np.int64)
    halves = keys[:first].view(np.uint32).reshape(-1, 2)
    low, high = (0, 1) if sys.byteorder == "little" else (1, 0)
    return np.ascontiguousarray(halves[:, high]), np.ascontiguousarray(halves[:, low]).view(np.int32)


def _tree(codes: np.ndarray, leaf_size: int, max_depth: int):
    """The levels of the Morton tree, or of the median tree where the Morton one is deeper than
    ``max_depth`` (see build_bvh); with the split's name and the node count."""
    for split in ("morton", "median"):
        levels, n_nodes = _topology(codes, leaf_size, median=split == "median")
        if len(levels) - 1 <= max_depth:
            return levels, n_nodes, split
    raise MeshError(f"a BVH of {len(codes)} triangles needs {len(levels) - 1} levels, more "
                    f"than the traversal stack's {max_depth}")


def build_bvh(mesh: MeshSet, leaf_size: int = LEAF_SIZE, max_depth: int = MESH_STACK_SIZE) -> BVH:
    """The BVH of ``mesh`` (see the module docstring). Triangles of no area or with non-finite
    corners are left out (no ray could hit them). A Morton tree deeper than ``max_depth``
    (the traversal's stack, MESH_STACK_SIZE) is rebuilt split at medians; a depth beyond even
    that is a MeshError, never a tree the device's stack could overflow on."""
    # np.take of rows: a quarter of the time of the same fancy index
    v0, v1, v2 = (np.take(mesh.vertices, mesh.triangles[:, k], axis=0) for k in range(3))
    # non-finite corners are expected here and left out below: their inf - inf is no warning
    with np.errstate(invalid="ignore", over="ignore"):
        e1, e2 = v1 - v0, v2 - v0
        cross = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1], e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                          e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
        # the squared area in float64: in float32 it overflows for edges of 1e10 and underflows
        # for edges of 1e-10, and such triangles would be dropped though the kernel hits them
        c64 = cross.astype(np.float64)
        area2 = np.einsum("ij,ij->i", c64, c64)
    # a non-finite corner makes an edge, and so area2, non-finite (inf - inf, nan)
    # (v0's columns one by one: isfinite(v0).all(axis=1) took fifteen times as long)
    keep = np.flatnonzero(np.isfinite(area2) & (area2 > 0) & np.isfinite(v0[:, 0]) & np.isfinite(v0[:, 1])
                          & np.isfinite(v0[:, 2]))
    tri_box = np.empty((len(mesh), 6), np.float32)     # (lo, -hi), as _flatten merges them
    lo, hi = tri_box[:, :3], tri_box[:, 3:]
    np.minimum(np.minimum(v0, v1), v2, out=lo)
    np.maximum(np.maximum(v0, v1), v2, out=hi)
    centres = 0.5 * (lo + hi)
    np.negative(hi, out=hi)
    if len(keep) < len(mesh):                          # the rest is gathered by ids below
        tri_box, centres = np.take(tri_box, keep, axis=0), np.take(centres, keep, axis=0)
    if len(keep):
        codes, order = _sorted_by_code(morton_codes(centres))
        levels, n_nodes, split = _tree(codes, leaf_size, max_depth)
    else:
        order = np.zeros(0, np.int64)
        levels, n_nodes, split = [(np.zeros(1, np.int64), np.full(1, -1, np.int64), np.full(1, -1, np.int64))], 1, "morton"
    nodes, links = _flatten(levels, n_nodes, np.take(tri_box, order, axis=0))
    ids = np.take(keep, order)                         # tree order -> the mesh set's triangles
    # a device buffer cannot be empty: one placeholder triangle where none is kept
    tris = normals = np.zeros((1, 3, 4), np.float32)
    materials = np.zeros(1, np.int32)
    if len(ids):
        # written in the mesh set's order (whole-column writes, the triangles left out too,
        # so that nothing is gathered twice), then gathered into the tree's order in one take
        # of whole rows: the strided writes of gathered columns took twice as long
        tris = np.zeros((len(mesh), 3, 4), np.float32)
        tris[:, 0, :3], tris[:, 1, :3], tris[:, 2, :3] = v0, e1, e2
        tris = np.take(tris, ids, axis=0)
        normals = np.zeros((len(mesh), 3, 4), np.float32)
        def face_normals():
            with np.errstate(divide="ignore", invalid="ignore"):   # the left-out ones: never gathered
                return c64 / np.sqrt(area2)[:, None]
        _write_corner_normals(normals, mesh, face_normals)
        normals = np.take(normals, ids, axis=0)
        materials = mesh.materials[ids]
    return BVH(nodes, links, tris.reshape(-1, 4), normals.reshape(-1, 4), materials,
               ids.astype(np.int32) if len(ids) else np.full(1, -1, np.int32), len(levels) - 1, split)


@dataclass(frozen=True)
class MeshMaterial:
    """How the renderer shades a mesh material slot: the Principled BSDF's lobes with Cycles'
    conventions (kernels/microfacet.py): a diffuse ``albedo`` (Base Color, or the object
    colour) under a dielectric GGX lobe of ``roughness`` (alpha = roughness^2) and index
    ``ior`` with F0 scaled by 2 x ``specular_ior_level`` (0: no lobe, the default: Lambertian,
    as a Diffuse BSDF) and by ``specular_tint``, mixed with a metallic lobe of F0 = albedo
    (its F82 tint ``specular_tint``) by ``metallic``; ``multiscatter``: the node's
    Multiscatter GGX distribution (energy compensation), else GGX. Covering with probability
    ``alpha`` (Alpha; the camera ray passes the rest), emitting ``emission`` (Emission Color
    x Strength, radiance); ``holdout``: the surface cuts a hole (alpha 0) instead.
    ``cull_backfaces``: camera rays pass the side its winding turns away from them
    (Blender's Backface Culling); ``casts_shadow`` False: shadow rays pass it (the object's
    Shadow ray visibility off)."""
    albedo: tuple = (0.8, 0.8, 0.8)
    alpha: float = 1.0
    emission: tuple = (0.0, 0.0, 0.0)
    holdout: bool = False
    cull_backfaces: bool = False
    casts_shadow: bool = True
    roughness: float = 0.5
    metallic: float = 0.0
    ior: float = 1.5
    specular_ior_level: float = 0.0
    specular_tint: tuple = (1.0, 1.0, 1.0)
    multiscatter: bool = True

    def lobes(self) -> Lobes:
        return principled_lobes(self.albedo, self.roughness, self.metallic, self.ior, self.specular_ior_level,
                                self.specular_tint, self.multiscatter)


def pack_mesh_materials(materials) -> np.ndarray:
    """(MESH_SHADING_STRIDE * max(1, n), 4) float32, cl/render.cl's mesh_shading table, per
    slot the rows constants.py's MESH_SHADING_STRIDE lists (the lobes' from
    kernels/microfacet.py principled_lobes)."""
    materials = list(materials) or [MeshMaterial()]
    table = np.zeros((len(materials), MESH_SHADING_STRIDE, 4), np.float32)
    nodes = slice(MESH_SHADING_HEAD, MESH_SHADING_HEAD + MESH_SPECULAR_MU_NODES)
    for k, m in enumerate(materials):
        lobes = m.lobes()
        table[k, 0, :3], table[k, 0, 3] = lobes.base, np.clip(m.alpha, 0.0, 1.0)
        table[k, 1, :3], table[k, 1, 3] = np.maximum(m.emission, 0.0), float(bool(m.holdout))
        table[k, 2] = (float(bool(m.cull_backfaces)), float(bool(m.casts_shadow)), lobes.alpha2, lobes.metallic)
        table[k, 3, :3], table[k, 3, 3] = lobes.metal_fms, lobes.eta
        table[k, 4, :3], table[k, 4, 3] = lobes.dielectric_fms, lobes.f0_exact
        table[k, 5, :3], table[k, 6, :3] = lobes.metal_b, lobes.dielectric_f0
        table[k, nodes] = lobes.nodes[:, :4]
        table[k, nodes.stop:] = lobes.nodes[:, 4].reshape(-1, 4)
    return table.reshape(-1, 4)


_MESH_BUFFERS = ("mesh_nodes", "mesh_links", "mesh_triangles", "mesh_normals", "mesh_materials", "mesh_ids")


class DeviceMesh:
    """A BVH's arrays as read-only device buffers; ``mesh_values()`` are cl/mesh.cl's
    MESH_ARGS by name. ``bvh``: the host's tree it was made of (None for a tree built on the
    device, build_device_mesh: ``download()`` reads that one back); ``n_triangles``,
    ``slots`` (the lowest and highest material slot of its triangles), ``depth`` and
    ``split`` as the BVH's."""

    def __init__(self, device, bvh: BVH):
        import pyopencl as cl
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        self.bvh = bvh
        self.device = device
        self.n_triangles, self.depth, self.split = bvh.n_triangles, bvh.depth, bvh.split
        self.slots = (int(bvh.materials.min()), int(bvh.materials.max())) if self.n_triangles else (0, 0)
        self._buffers = {name: cl.Buffer(device.context, flags, hostbuf=np.ascontiguousarray(a))
                         for name, a in zip(_MESH_BUFFERS, (bvh.nodes, bvh.links, bvh.triangles, bvh.normals,
                                                            bvh.materials, bvh.ids))}
        self._sizes = {name: buf.size for name, buf in self._buffers.items()}
        self._root = bvh.nodes[:2, :3].copy()

    @classmethod
    def _on_device(cls, device, buffers: dict, sizes: dict, n_triangles: int, slots: tuple, depth: int, pool):
        """A tree build_device_mesh left in ``buffers`` taken from ``pool`` (BufferPool), of
        ``sizes`` bytes used each (a pool's buffer may be larger): given back to the pool
        when the last reference to the DeviceMesh goes (the next build takes them instead of
        buffers whose pages are mapped at their first write). The device's one in-order
        queue runs a later build's writes after every kernel enqueued with the tree."""
        import weakref
        self = cls.__new__(cls)
        self.bvh, self.device, self._buffers, self._sizes = None, device, buffers, sizes
        self.n_triangles, self.slots, self.depth, self.split = n_triangles, slots, depth, "lbvh"
        self._root = None                              # read back when first asked for
        weakref.finalize(self, _give_all, pool, list(buffers.values()))
        return self

    def mesh_values(self) -> dict:
        return dict(self._buffers)

    def root_box(self) -> np.ndarray:
        """(2, 3) float32: the lo and hi corners of the tree's root box (world space), the
        bounds of every triangle it holds (a device build's read back once)."""
        if self._root is None:
            import pyopencl as cl
            node = np.empty((2, 4), np.float32)        # node 0's lo and hi (cl/mesh.cl's layout)
            cl.enqueue_copy(self.device.queue, node, self._buffers["mesh_nodes"], is_blocking=True)
            self._root = node[:, :3].copy()
        return self._root

    @property
    def n_nodes(self) -> int:
        """Nodes of the tree."""
        return self._sizes["mesh_links"] // 8

    @property
    def nbytes(self) -> int:
        return sum(self._sizes.values())

    def download(self) -> BVH:
        """The tree's arrays read back (the tests check a device build's tree with them)."""
        if self.bvh is not None:
            return self.bvh
        import pyopencl as cl
        shapes = {"mesh_nodes": ((-1, 4), np.float32), "mesh_links": ((-1, 2), np.int32),
                  "mesh_triangles": ((-1, 4), np.float32), "mesh_normals": ((-1, 4), np.float32),
                  "mesh_materials": ((-1,), np.int32), "mesh_ids": ((-1,), np.int32)}
        arrays = {}
        for name, (shape, dtype) in shapes.items():
            a = np.empty(self._sizes[name] // np.dtype(dtype).itemsize, dtype)
            cl.enqueue_copy(self.device.queue, a, self._buffers[name])
            arrays[name] = a.reshape(shape)
        return BVH(*(arrays[n] for n in _MESH_BUFFERS), self.depth, self.split)


def _give_all(pool, buffers):
    for buf in buffers:
        pool.give(buf)


def mesh_build_defines(device) -> dict:
    """The device BVH build's program defines: a sibling's box read through atomics where the
    device is not the host's CPU (cl/mesh_build.cl mesh_build_load_node)."""
    return {"MESH_ATOMIC_READS": int(not device.runs_on_host)}


def build_device_mesh(device, mesh: MeshSet) -> DeviceMesh:
    """The BVH of ``mesh`` built on the device (cl/mesh_build.cl, Karras' LBVH: the split of
    build_bvh's Morton tree, runs of equal codes split at their indices' highest differing
    bit), its buffers left there: what build_bvh and DeviceMesh make together, the same
    triangles left out, in the layout the traversal reads. Where its tree is deeper than the
    traversal's stack, or no triangle is kept, the host's build_bvh makes the tree instead
    (its median split). Every read-write buffer, the working ones and the tree's, is taken
    from the device's "mesh" BufferPool (kernels/device.py): the last build's working
    buffers and the buffers of trees no longer referenced, whatever they hold (no kernel
    reads a byte before a kernel of this build wrote it); buffers the device's memory has
    just been given are slow to write at first (the pages are mapped as they are touched:
    at 100k triangles a third of the build)."""
    from .device import buffer_pool
    n = len(mesh)
    if n == 0:
        return DeviceMesh(device, build_bvh(mesh))
    pool = buffer_pool(device, "mesh")
    taken = []
    pool.begin_build()
    try:
        return _build_on_device(device, mesh, pool, taken)
    finally:
        for buf in taken:                              # the working buffers, for the next build
            pool.give(buf)
        pool.end_build()


def _build_on_device(device, mesh: MeshSet, pool, taken: list) -> DeviceMesh:
    """build_device_mesh's build: the working buffers it takes from ``pool`` are listed in
    ``taken`` (given back by the caller), the tree's own given to the DeviceMesh."""
    import pyopencl as cl

    from .bindings import launch, work_items
    from .device import build_program
    n = len(mesh)
    prog = build_program(device, "mesh_build", mesh_build_defines(device))
    q = device.queue

    def work(nbytes):
        # no kernel of the build, and no reader of the tree (DeviceMesh keeps the sizes used),
        # reads past the bytes it was taken for: their tail is not zeroed
        taken.append(pool.take(max(int(nbytes), 4), q, zero_tail=False))
        return taken[-1]

    def upload(array):
        # into a pool's buffer: a new one's pages are mapped as the copy first touches them
        # (the 36 MB of a 1M-triangle soup's vertices took 27 ms so); not waited for, the
        # mesh set or the build holds the array until the build's end
        buf = work(array.nbytes)
        cl.enqueue_copy(q, buf, array, is_blocking=False)
        return buf
    vertices, corners = upload(mesh.vertices), upload(mesh.triangles)
    groups = (n + MESH_BUILD_GROUP - 1) // MESH_BUILD_GROUP
    tri_lo, tri_hi, partial = work(16 * n), work(16 * n), work(32 * groups)
    launch(prog.mesh_build_prepare, q, (groups * MESH_BUILD_GROUP,), (MESH_BUILD_GROUP,), vertices=vertices,
           corners=corners, n_triangles=np.int32(n), tri_lo=tri_lo, tri_hi=tri_hi, partial_bounds=partial)
    bounds = np.empty((groups, 2, 4), np.float32)
    cl.enqueue_copy(q, bounds, partial)
    kept = int(bounds[:, 0, 3].astype(np.int64).sum())
    if kept == 0:
        return DeviceMesh(device, build_bvh(mesh))
    lo, hi = bounds[:, 0, :3].min(0), bounds[:, 1, :3].max(0)
    extent = hi.astype(np.float64) - lo
    scale = np.divide(float(1 << MORTON_BITS), extent, out=np.zeros(3), where=extent > 0).astype(np.float32)
    codes_buf = work(4 * n)
    # work-groups within each kernel's own limit (bindings.work_items; some drivers allow 256 or
    # fewer): none of these kernels shares local memory
    launch(prog.mesh_build_morton, q, *work_items(prog.mesh_build_morton, q, n), tri_lo=tri_lo, tri_hi=tri_hi,
           n_triangles=np.int32(n), origin=np.append(lo, 0).astype(np.float32),
           scale=np.append(scale, 0).astype(np.float32), codes=codes_buf)
    codes = np.empty(n, np.uint32)
    cl.enqueue_copy(q, codes, codes_buf)
    # the left-out triangles' 0xFFFFFFFF sorts after every 30-bit code: the first `kept` are the tree's
    sorted_codes, order = _sorted_by_code(codes, kept)
    # the slots' range: of every triangle where all are kept or all share one (no gather of them)
    slots = mesh.materials
    if kept < n and slots.min() != slots.max():
        slots = np.take(slots, order)
    n_slots = 2 * kept - 1
    sorted_buf, order_buf = upload(sorted_codes), upload(order)
    n_inner = max(kept - 1, 1)
    far_ends, inner = work(4 * n_inner), work(4 * n_inner)
    links = work(8 * n_slots)                          # every slot; compacted below
    box_lo, box_hi = work(16 * n_slots), work(16 * n_slots)
    cl.enqueue_fill_buffer(q, far_ends, np.int32(-1), 0, 4 * n_inner)
    launch(prog.mesh_build_tree, q, *work_items(prog.mesh_build_tree, q, kept), tri_lo=tri_lo, tri_hi=tri_hi, codes=sorted_buf,
           order=order_buf, n_leaves=np.int32(kept), far_ends=far_ends, box_lo=box_lo, box_hi=box_hi,
           links=links, inner=inner)
    sizes = {"mesh_triangles": 48 * kept, "mesh_normals": 48 * kept, "mesh_materials": 4 * kept,
             "mesh_ids": 4 * kept}
    out = {name: work(size) for name, size in sizes.items()}
    has_normals = mesh.normals is not None
    normals = upload(mesh.normals) if has_normals else vertices   # read, not used
    launch(prog.mesh_build_gather, q, *work_items(prog.mesh_build_gather, q, kept), vertices=vertices, corners=corners,
           vertex_normals=normals, smooth=upload(mesh.smooth.view(np.uint8)),
           materials=upload(mesh.materials), order=order_buf, n_kept=np.int32(kept),
           has_normals=np.int32(has_normals), **{k: out[k] for k in _MESH_BUFFERS[2:]})
    root = np.empty(4, np.float32)
    cl.enqueue_copy(q, root, box_hi)                   # waits for the tree: the root's height
    depth = int(root.view(np.int32)[3])
    if depth > MESH_STACK_SIZE:
        return DeviceMesh(device, build_bvh(mesh, max_depth=MESH_STACK_SIZE))
    is_inner = np.empty(n_inner, np.int32)
    cl.enqueue_copy(q, is_inner, inner)
    if kept == 1:
        is_inner[:] = 0
    rank = np.cumsum(is_inner, dtype=np.int32) - 1
    n_nodes = 1 + 2 * int(rank[-1] + 1)
    sizes.update(mesh_nodes=32 * n_nodes, mesh_links=8 * n_nodes)
    out["mesh_nodes"], out["mesh_links"] = work(sizes["mesh_nodes"]), work(sizes["mesh_links"])
    rank_buf = upload(rank)
    launch(prog.mesh_build_compact, q, *work_items(prog.mesh_build_compact, q, n_inner), box_lo=box_lo, box_hi=box_hi, links=links,
           inner=inner, rank=rank_buf, n_inner=np.int32(kept - 1), mesh_nodes=out["mesh_nodes"],
           mesh_links=out["mesh_links"])
    q.finish()
    mine = {id(buf) for buf in out.values()}
    taken[:] = [buf for buf in taken if id(buf) not in mine]   # the tree's: given back with it
    return DeviceMesh._on_device(device, {k: out[k] for k in _MESH_BUFFERS}, sizes, kept,
                                 (int(slots.min()), int(slots.max())), depth, pool)


class SceneMeshes:
    """The meshes a render draws: a DeviceMesh and its material table on the device,
    ``values()`` cl/mesh.cl's MESH_SCENE_ARGS by name. ``present``: whether the tree holds a
    triangle (a render without builds the variant that has no mesh code)."""

    def __init__(self, device_mesh: DeviceMesh, materials=()):
        import pyopencl as cl
        table = pack_mesh_materials(materials)
        low, high = device_mesh.slots
        if device_mesh.n_triangles and (low < 0 or high >= len(table) // MESH_SHADING_STRIDE):
            raise MeshError(f"material slots {low}..{high} for {len(table) // MESH_SHADING_STRIDE} mesh materials")
        self.device_mesh = device_mesh
        self.present = device_mesh.n_triangles > 0
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        self._shading = cl.Buffer(device_mesh.device.context, flags, hostbuf=table)

    def values(self) -> dict:
        return {**self.device_mesh.mesh_values(), "mesh_shading": self._shading}

    def over(self, device_mesh: DeviceMesh) -> "SceneMeshes":
        """The same materials over another tree of the same triangles (a pass's meshes, moved
        to its time of the shutter: kernels/motion.py MeshMotion)."""
        other = SceneMeshes.__new__(SceneMeshes)
        other.device_mesh, other.present, other._shading = device_mesh, device_mesh.n_triangles > 0, self._shading
        return other


class MeshAccelerator:
    """The device BVH of the latest mesh set (build_device_mesh), rebuilt only when the set's
    content changes (a frame whose meshes are the previous frame's reuses the tree)."""

    def __init__(self, device):
        self.device = device
        self._mesh = None
        self._set = None
        self.builds = 0

    def update(self, mesh: MeshSet) -> DeviceMesh:
        """The tree of ``mesh``: the last one where the content is the same (the same MeshSet
        object, whose arrays nothing changes, without a look at them; another one compared
        array for array with the last, where a hash of the content cost as much in every
        frame, the first included), else a new build."""
        if mesh is self._set:
            return self._mesh
        if self._set is None or not mesh.same_content(self._set):
            # the last tree dropped first: its buffers go back to the pool for this build
            # where nothing else holds it (a render's SceneMeshes may still)
            self._mesh = self._set = None
            self._mesh = build_device_mesh(self.device, mesh)
            self.builds += 1
        self._set = mesh
        return self._mesh


@dataclass(frozen=True)
class Traced:
    """mesh_trace's answers per ray: t of the closest hit (-1 where none), its barycentrics u
    and v, ids the hit triangle's index in the MeshSet (-1 where none), blocked the any-hit
    answer for the same segment (-1 everywhere when not asked), normals the shading normal
    and materials the material slot at the hit (-1 where none)."""
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    ids: np.ndarray
    blocked: np.ndarray
    normals: np.ndarray
    materials: np.ndarray


def trace(device_mesh: DeviceMesh, origins, directions, t0=0.0, t1=np.inf, occlusion: bool = True) -> Traced:
    """Rays o + t d, t in [t0, t1] (scalars or one per ray), through cl/mesh.cl's mesh_trace
    kernel. For the tests and the benchmark; the renderer calls the traversal inside its own
    kernels."""
    import pyopencl as cl

    from .bindings import bind
    from .device import build_program
    device = device_mesh.device
    origins = np.asarray(origins, np.float32).reshape(-1, 3)
    n = len(origins)
    size = max(n, 1)                                     # a device buffer cannot be empty
    o = np.zeros((size, 4), np.float32)
    d = np.zeros((size, 4), np.float32)
    o[:n, :3], o[:n, 3] = origins, t0
    d[:n, :3], d[:n, 3] = np.asarray(directions, np.float32).reshape(-1, 3), t1
    ctx, q = device.context, device.queue
    ro = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
    out = {"hits": np.empty((size, 4), np.float32), "ids": np.empty((size, 2), np.int32),
           "surfaces": np.empty((size, 4), np.float32)}
    bufs = {k: cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, a.nbytes) for k, a in out.items()}
    kernel = build_program(device, "mesh").mesh_trace
    kernel(q, (size,), None, *bind("mesh", "mesh_trace", {
        **device_mesh.mesh_values(), "origins": cl.Buffer(ctx, ro, hostbuf=o),
        "directions": cl.Buffer(ctx, ro, hostbuf=d), "n_rays": np.int32(n),
        "occlusion": np.int32(occlusion), **bufs}))
    for k, a in out.items():
        cl.enqueue_copy(q, a, bufs[k])
    hits, ids, surfaces = (out[k][:n] for k in ("hits", "ids", "surfaces"))
    return Traced(hits[:, 0], hits[:, 1], hits[:, 2], ids[:, 0], ids[:, 1], surfaces[:, :3],
                  surfaces[:, 3].astype(np.int32))
