"""Sizes the host code and the OpenCL code must agree on, in one place.

Every program is built with these as ``-D`` defines (``device.build_program``), so the .cl
files hold no copy of them: change a value here and both sides follow.
"""
import numpy as np

MAX_PHASES = 8              # phase slots (phase ids 0..MAX_PHASES-1)
TF_SIZE = 256               # entries of a transfer-function table over the normalised attribute
PI_SIZE = 64                # side of a phase's pre-integration table (PI_SIZE x PI_SIZE)
SCAN_CHUNK = 64             # values per work-item of the grid's exclusive scan (grid.cl)
MAX_IMPORTANCE_BINS = 64    # histogram bins of the importance grid at most (importance.cl)
RADIX_BITS = 4              # key bits per pass of the grid's radix sort (grid.cl)
RADIX_BLOCK = 256           # keys per work-item of a radix sort pass (grid.cl)

# Cells per support radius (kernels/grid.py): finer cells fit the support ball more tightly
# (fewer reads of particles outside it) but cost more rows per sample and more cells to filter.
CELLS_PER_SUPPORT = 2

# Slices per cell along x (kernels/grid.py, common.cl row_block): the particles of a cell are
# ordered by slice, and the grid's row index (one uint4 per cell: start, count, and per slice
# SLICE_BITS bits counting the cell's particles below and above it) lets a row's block start
# and end at the slices the support's chord reaches instead of at whole cells: 51 % of the
# reads land inside the support instead of 40 %, 22 % fewer reads, for 8 bytes more per cell
# than the starts and counts it replaces. A cell of more particles than SLICE_BITS count
# (SLICED_CELL_MAX; a support of ~2-4 spacings puts 1-8 in a cell) is read whole.
X_SLICES = 8
SLICE_BITS = 4
SLICE_MASK = (1 << SLICE_BITS) - 1
SLICED_CELL_MAX = SLICE_MASK            # the most a slice count can hold
assert X_SLICES * SLICE_BITS <= 32, "a cell's slice counts must fit one uint"
assert (2 * CELLS_PER_SUPPORT + 1) ** 2 <= 32, "a cell's rows around it must fit one uint (grid.cl grid_row_masks)"


def _row_gain(cells_per_support: int, n: int = 8) -> float:
    """Sampled sums read a row of cells at (y, z) with probability min(1, p G a^3),
    a = 1 - g2 / support^2, g2 the squared distance from the point to the row (common.cl
    sph_sums: rows near the point, whose particles weigh most, are read more often). G makes
    the expected share of reads p (below the cap) for points uniform in a cell of a uniform
    density: G = sum n / sum n a^3 over the rows, n the row's cells within the support chord."""
    w, reach = 1.0 / cells_per_support, cells_per_support
    u = (np.arange(n) + 0.5) / n * w                       # points on an n^3 lattice in a cell
    rows = np.arange(-reach, reach + 1)
    gap = lambda v, i: np.maximum(np.maximum(i * w - v, v - (i + 1) * w), 0.0)   # (points, rows)
    g2 = gap(u[:, None], rows)[:, None, :, None] ** 2 + gap(u[:, None], rows)[None, :, None, :] ** 2
    half = np.sqrt(np.maximum(1.0 - g2, 0.0))[None]        # (x, y, z, row y, row z)
    x = u[:, None, None, None, None]
    cells = np.where(g2[None] < 1.0, np.floor((x + half) / w) - np.floor((x - half) / w) + 1, 0.0)
    return float(cells.sum() / (cells * (1.0 - g2[None]) ** 3).sum())


ROW_GAIN = _row_gain(CELLS_PER_SUPPORT)

# Interface search (render.cl find_interface, reference.py): the gradient read at the search's
# last point serves as the surface normal when the final Newton step moved at most this many
# supports; farther off, the normal is read anew at the interface.
NORMAL_REUSE_REACH = 0.1
# ... and stops reading points at one whose Newton step is at most this many supports (at 0.1,
# normals read that far from the surface made Quality's error on the small Blender demo 36 %
# larger; at 0.05 it is no larger than with every point read)
NEWTON_CONVERGED = 0.05

# Coarse steps (RenderSettings.coarse_step, the Custom preset's Coarse Step): at most this many
# base steps per primary sample
MAX_COARSE_STEP = 8

# Interior cache (kernels/cache.py): SPH sums on a lattice every CACHE_CELLS grid cells, the
# default of RenderSettings.cache_cells (a preset may set its own: kernels/scene.py PRESETS).
# Not a define: the spacing reaches the kernels at run time in cache_dims.w, so one program
# serves the presets; a kept grid keeps a cache per spacing (GridParticles.spare_caches).
CACHE_CELLS = 2
# Each lattice vertex takes its sums at a point shifted within +-half a grid cell per axis, by
# the R3 sequence over the vertex index (fractions of 2^32 of 1/g, 1/g^2, 1/g^3, g^4 = g + 1):
# a lattice of particles whose spacing divides the cache's makes the sums ripple with the
# spacing, and unshifted vertices would all sit at one phase of the ripple (a uniform block
# came out 0.6 % brighter than the Reference); shifted over a grid cell (at least one spacing
# for a support of two or more) they sample the ripple evenly.
R3 = 1.22074408460575947536             # g, the root of g^4 = g + 1
CACHE_SHIFT_ALPHA = tuple(int(2 ** 32 / R3 ** k) for k in (1, 2, 3))

# Streams of a pixel's random numbers per pass (rng_uniform(rng_key(pixel, pass, seed), stream),
# render.cl and kernels/reference.py): the jitter of the ray's steps, of its shadow rays, and
# the ray's position in the pixel filter (x, y). The particle selection draws streams
# 64 x sample index + row from the same key (common.cl), so the filter's lie far above them:
# where the ray goes must not depend on which particles its samples read.
RNG_STREAM_STEP = 0
RNG_STREAM_LIGHT = 1
RNG_STREAM_COARSE = 2       # rotation_bits stream: the base step a coarse march starts on (render.cl)
RNG_STREAM_PIXEL_X = 0x7FFFFF00
RNG_STREAM_PIXEL_Y = 0x7FFFFF01
RNG_STREAM_MESH_ALPHA = 0x7FFFFE00   # + the layer: whether a camera ray stops at a surface of Alpha < 1
# the ray's point on the lens (x, y) and the shuffle of the pass index that pairs it with the
# filter's point (render.cl lens_uniforms; only with depth of field)
RNG_STREAM_LENS_X = 0x7FFFFD00
RNG_STREAM_LENS_Y = 0x7FFFFD01
RNG_STREAM_LENS_INDEX = 0x7FFFFD02
# a lamp's sampled point (an Area lamp's, a shadow ray's toward a lamp of a size): streams
# hashed from this, the evaluation and the lamp (render.cl lamp_uniforms)
RNG_STREAM_LAMP_POINT = 0x7FFFFC00
# the direction toward the world a volume sample's world-light shadow ray takes: streams
# hashed from this and the evaluation (render.cl world_uniforms)
RNG_STREAM_WORLD_POINT = 0x7FFFFB00
# a mesh point's sampled direction toward the world (render.cl mesh_world_light): its
# shuffled_sobol point from streams hashed from this, and (+ 3) the lobe it is drawn from
RNG_STREAM_MESH_WORLD = 0x7FFFFA00
# a particle surface's sampled direction toward an Environment Texture (render.cl composite_surface)
RNG_STREAM_SURFACE_WORLD = 0x7FFFF900

# The device's copy of an Environment Texture for lighting (kernels/environment.py world_map):
# averaged down to at most this many columns (32 MB of float4 at 2048 x 1024, 0.18 degrees a
# texel: a mirror reflects it as sharp as a 2K HDRI; the backdrop reads the full image)
WORLD_MAP_MAX_COLUMNS = 2048
# Its layout: WORLD_MAP_HEAD float4 rows (the map world -> texture, then texture -> world; row
# 0's w the probability that a sampled direction is drawn from the texture's own distribution),
# the texels (rgb, w: the row's cumulative distribution), then a float4 per row (its cumulative
# distribution, its probability)
WORLD_MAP_HEAD = 6
# ... that probability, where the texture can be sampled (the Mapping only turns it): the rest
# of a sampled direction's draws follow the surface's lobes or the phase function (a mixture:
# a sun small in the texture lights from its few texels, a wide sky from the lobes)
WORLD_TEXTURE_SHARE = 0.5

# The passes' low-discrepancy values (render.cl filter_uniforms and step_jitter, mirrored in
# kernels/scene.py): per-pixel shifts drawn from the key of this pass index (never a pass's
# own: 2^32 - 1 passes are never reached); the march's jitter advances by the golden ratio
# (32-bit fixed point) per pass.
LD_ROTATION_PASS = 0xFFFFFFFF
LD_ALPHA_STEP = int(round(2.0 ** 32 * (np.sqrt(5.0) - 1.0) / 2.0)) & 0xFFFFFFFF


def _tent_matching_blackman_harris() -> float:
    """Total width of the tent whose standard deviation is that of Cycles' default pixel filter
    (Film > Pixel Filter, Blackman-Harris) at width 1: a Blackman-Harris window 2 wide, as
    Cycles' film doubles the width for it (and EEVEE's filter reaches Filter Size each side);
    a tent of width w has variance w^2 / 24."""
    x = np.linspace(-1.0, 1.0, 100_001)
    t = 0.5 * x + 0.5
    w = 0.35875 - 0.48829 * np.cos(2 * np.pi * t) + 0.14128 * np.cos(4 * np.pi * t) - 0.01168 * np.cos(6 * np.pi * t)
    return float(np.sqrt(24.0 * (w * x * x).sum() / w.sum()))


# The pixel filter (render.cl camera_ray, RenderSettings.filter_width = Film > Filter Size): a
# tent as wide as this times the Filter Size, so that its spread is that of Cycles'
# Blackman-Harris filter at the same size (a tent is sampled in closed form)
FILTER_TENT_WIDTH = round(_tent_matching_blackman_harris(), 6)     # the digits the device gets too

# The box's outline on the screen (kernels/scene.py footprint_lines, render.cl
# footprint_meets): at most this many half-planes (a box's projection has at most six edges),
# each pushed out by FOOTPRINT_MARGIN pixels beyond the float rounding of the device's rays
FOOTPRINT_LINES = 8
FOOTPRINT_MARGIN = 2.0

# Bits of a cell's flags byte (grid.cl grid_flags; common.cl explains them)
CELL_NEAR = 1               # a particle lies within the support of some point of the cell
CELL_INTERIOR = 2           # one phase within reach, filled as that phase's bulk
CELL_FREE_SURFACE = 4       # more than half of the neighbourhood empty
CELL_ONE_PHASE = 8          # every particle within reach is of one phase ...
CELL_SURFACE_REACH = 16     # the cell or one of its 26 neighbours holds particles
CELL_PHASE_SHIFT = 5        # ... whose slot is stored in the bits from here up
# Without CELL_ONE_PHASE the phase bits are free; the lowest then says that a cell holding
# particles of several phases lies within reach (importance.cl importance_uniform's 1)
CELL_MIXED_NEAR = 1 << CELL_PHASE_SHIFT
assert MAX_PHASES <= 1 << (8 - CELL_PHASE_SHIFT), "a phase slot must fit the flags byte's top bits"

# Triangle meshes (kernels/mesh.py, cl/mesh.cl): the traversal stack's depth, which the host
# guarantees by refusing a deeper tree (a tree split at Morton bits is at most 30 levels plus
# the halvings of a run of equal codes; one split at medians has log2 of the leaves)
MESH_STACK_SIZE = 64
# Most triangles a BVH leaf holds (fewer make more nodes to test, more make more triangles to
# test), for the host's build and the device's (cl/mesh_build.cl collapses a subtree of at
# most this many triangles into a leaf)
MESH_LEAF_SIZE = 4
# Work-items per work-group of the device build's bounds reduction (cl/mesh_build.cl: a
# power of two, the size of its local arrays)
MESH_BUILD_GROUP = 64
# The view cosines at which a mesh material's specular rows are tabulated (kernels/microfacet.py,
# evenly from 0 to 1, read linearly between them as Cycles reads its 32 x 32 GGX albedo table)
MESH_SPECULAR_MU_NODES = 32
# float4 per mesh material in the renderer's table (kernels/mesh.py pack_mesh_materials,
# kernels/microfacet.py Lobes): MESH_SHADING_HEAD of constants, (albedo rgb, alpha), (emission
# rgb, holdout 0/1), (culls back faces for camera rays 0/1, casts shadows 0/1, GGX alpha^2,
# metallic), (metal Fms rgb, dielectric eta (1: no lobe)), (dielectric Fms rgb, the exact
# Fresnel's F0), (metal F82-Tint b rgb, 0), (dielectric F0 x tint rgb, 0); then one row per
# view cosine node (reflectance rgb, diffuse weight); then the nodes' multiscatter
# (1 - E) / E, four to a row
MESH_SHADING_HEAD = 7
MESH_SHADING_STRIDE = MESH_SHADING_HEAD + MESH_SPECULAR_MU_NODES + MESH_SPECULAR_MU_NODES // 4
assert MESH_SPECULAR_MU_NODES % 4 == 0, "the multiscatter values fill whole rows"
# Cycles evaluates no lamp light on a GGX lobe this smooth (alpha_x alpha_y <= 5e-7: a mirror,
# which only sampled rays see); cl/mesh.cl and kernels/microfacet.py follow
MESH_SINGULAR_ALPHA2 = 5e-7
# A lamp's disc (the Sun's Angle, the Point's Radius) widens a glossy mesh's highlight: GGX's
# D averaged over the disc of half-vectors the lamp covers, the rings the disc cuts integrated
# by Gauss-Legendre at these nodes in the lobe's cumulative (cl/mesh.cl mesh_ggx_disc_ratio,
# kernels/microfacet.py ggx_disc_ratio; 0.2 % of a brute-force average)
MESH_LAMP_QUADRATURE = 8
_legendre = np.polynomial.legendre.leggauss(MESH_LAMP_QUADRATURE)
MESH_LAMP_NODES = tuple(round(float(x), 9) for x in _legendre[0])
MESH_LAMP_WEIGHTS = tuple(round(float(w), 9) for w in _legendre[1])
# ... not taken where it changes D by less than about 0.2 %: a disc of radius^2 below this
# share of alpha^2 (the change is about radius^2 / alpha^2), or a half-vector beyond this many
# radii from the normal (about 2 radius^2 / t^2)
MESH_LAMP_NEGLIGIBLE_AREA = 2e-3
MESH_LAMP_FAR = 32.0
# most surfaces of Alpha < 1 a camera ray passes before it stops at the next one whatever its
# alpha (cl/render.cl mesh_primary_hit)
MESH_ALPHA_LAYERS = 8
# The Normal pass of a volume: where the density's gradient at the depth point is zero (a
# coarse step put the point where the 0.5 opacity crossing of its segment's mean lies, in front
# of the particles' support), it is looked for this many points further along the ray, a
# quarter of a support apart (cl/render.cl write_passes; a coarse step 3 spans 1.5 supports)
DEPTH_NORMAL_PROBES = 6

# The light table (kernels/scene.py pack_lights, render.cl light_at): LIGHT_STRIDE float4 per
# lamp, (kind, rgb x strength), (direction or position, size), then the kind's shape: a Spot's
# (axis, cos of half its cone) and (1 / the blend's width in cosine, 0, 0, 0); an Area's half
# extents (U, 1 round / 0 rectangle) and (V, 1 / tan(spread / 2), 0 at 180 degrees), rgb then
# colour x radiance x area x the spread's gain; last (1 casts shadows / 0 not (Blender's Cast
# Shadow), 0, 0, 0).
LIGHT_STRIDE = 5
LIGHT_SHADOW_ROW = 4
MAX_LIGHTS = 8
LIGHT_SUN, LIGHT_POINT, LIGHT_SPOT, LIGHT_AREA = 0, 1, 2, 3
# A volume sample's shadow ray toward the world is cast with probability min(1, the world's
# share of the unshadowed light / this) (render.cl in_scattering): where the world is this
# bright beside the lamps or brighter it is always cast (thinned there, its noise made Fast's
# screen sampling trace more pixels than the rays saved: benchmarks/RESULTS.md)
WORLD_RAY_FULL_SHARE = 0.25

# Camera kinds (cam_origin.w of render.cl's CAMERA_ARGS, kernels/scene.py Camera): a pinhole,
# orthographic, and Blender's panoramic projections as Cycles maps them (measured against
# Cycles' Position pass: tests/blender/test_camera_lens.py)
CAMERA_PERSPECTIVE, CAMERA_ORTHOGRAPHIC = 0, 1
CAMERA_EQUIRECTANGULAR, CAMERA_FISHEYE_EQUIDISTANT, CAMERA_FISHEYE_EQUISOLID = 2, 3, 4

CL_CONSTANTS = {
    "CAMERA_ORTHOGRAPHIC": CAMERA_ORTHOGRAPHIC,
    "CAMERA_EQUIRECTANGULAR": CAMERA_EQUIRECTANGULAR,
    "CAMERA_FISHEYE_EQUIDISTANT": CAMERA_FISHEYE_EQUIDISTANT,
    "CAMERA_FISHEYE_EQUISOLID": CAMERA_FISHEYE_EQUISOLID,
    "LIGHT_STRIDE": LIGHT_STRIDE,
    "LIGHT_SHADOW_ROW": LIGHT_SHADOW_ROW,
    "MAX_LIGHTS": MAX_LIGHTS,
    "WORLD_RAY_FULL_SHARE": f"{WORLD_RAY_FULL_SHARE}f",
    "LIGHT_SUN": LIGHT_SUN,
    "LIGHT_POINT": LIGHT_POINT,
    "LIGHT_SPOT": LIGHT_SPOT,
    "LIGHT_AREA": LIGHT_AREA,
    "MAX_PHASES": MAX_PHASES,
    "TF_SIZE": TF_SIZE,
    "PI_SIZE": PI_SIZE,
    "SCAN_CHUNK": SCAN_CHUNK,
    "MAX_IMPORTANCE_BINS": MAX_IMPORTANCE_BINS,
    "RADIX_BITS": RADIX_BITS,
    "RADIX_BLOCK": RADIX_BLOCK,
    "CELLS_PER_SUPPORT": CELLS_PER_SUPPORT,
    "X_SLICES": X_SLICES,
    "SLICE_BITS": SLICE_BITS,
    "SLICE_MASK": f"{SLICE_MASK}u",
    "SLICED_CELL_MAX": SLICED_CELL_MAX,
    "ROW_GAIN": f"{ROW_GAIN:.6f}f",
    "CACHE_SHIFT_ALPHA_X": f"{CACHE_SHIFT_ALPHA[0]}u",
    "CACHE_SHIFT_ALPHA_Y": f"{CACHE_SHIFT_ALPHA[1]}u",
    "CACHE_SHIFT_ALPHA_Z": f"{CACHE_SHIFT_ALPHA[2]}u",
    "NORMAL_REUSE_REACH": f"{NORMAL_REUSE_REACH}f",
    "NEWTON_CONVERGED": f"{NEWTON_CONVERGED}f",
    "FILTER_TENT_WIDTH": f"{FILTER_TENT_WIDTH}f",
    "FOOTPRINT_LINES": FOOTPRINT_LINES,
    "RNG_STREAM_STEP": RNG_STREAM_STEP,
    "RNG_STREAM_LIGHT": RNG_STREAM_LIGHT,
    "RNG_STREAM_COARSE": RNG_STREAM_COARSE,
    "RNG_STREAM_PIXEL_X": f"{RNG_STREAM_PIXEL_X}u",
    "RNG_STREAM_PIXEL_Y": f"{RNG_STREAM_PIXEL_Y}u",
    "RNG_STREAM_MESH_ALPHA": f"{RNG_STREAM_MESH_ALPHA}u",
    "RNG_STREAM_LENS_X": f"{RNG_STREAM_LENS_X}u",
    "RNG_STREAM_LENS_Y": f"{RNG_STREAM_LENS_Y}u",
    "RNG_STREAM_LENS_INDEX": f"{RNG_STREAM_LENS_INDEX}u",
    "RNG_STREAM_LAMP_POINT": f"{RNG_STREAM_LAMP_POINT}u",
    "RNG_STREAM_WORLD_POINT": f"{RNG_STREAM_WORLD_POINT}u",
    "RNG_STREAM_MESH_WORLD": f"{RNG_STREAM_MESH_WORLD}u",
    "RNG_STREAM_SURFACE_WORLD": f"{RNG_STREAM_SURFACE_WORLD}u",
    "WORLD_MAP_HEAD": WORLD_MAP_HEAD,
    "LD_ROTATION_PASS": f"{LD_ROTATION_PASS}u",
    "LD_ALPHA_STEP": f"{LD_ALPHA_STEP}u",
    "CELL_NEAR": CELL_NEAR,
    "CELL_INTERIOR": CELL_INTERIOR,
    "CELL_FREE_SURFACE": CELL_FREE_SURFACE,
    "CELL_ONE_PHASE": CELL_ONE_PHASE,
    "CELL_SURFACE_REACH": CELL_SURFACE_REACH,
    "CELL_PHASE_SHIFT": CELL_PHASE_SHIFT,
    "CELL_MIXED_NEAR": CELL_MIXED_NEAR,
    "MESH_STACK_SIZE": MESH_STACK_SIZE,
    "MESH_LEAF_SIZE": MESH_LEAF_SIZE,
    "MESH_BUILD_GROUP": MESH_BUILD_GROUP,
    "MESH_SHADING_STRIDE": MESH_SHADING_STRIDE,
    "MESH_SHADING_HEAD": MESH_SHADING_HEAD,
    "MESH_SPECULAR_MU_NODES": MESH_SPECULAR_MU_NODES,
    "MESH_SINGULAR_ALPHA2": f"{MESH_SINGULAR_ALPHA2}f",
    "MESH_LAMP_QUADRATURE": MESH_LAMP_QUADRATURE,
    "MESH_LAMP_NEGLIGIBLE_AREA": f"{MESH_LAMP_NEGLIGIBLE_AREA}f",
    "MESH_LAMP_FAR": f"{MESH_LAMP_FAR}f",
    "MESH_LAMP_NODES": "{" + ",".join(f"{x}f" for x in MESH_LAMP_NODES) + "}",
    "MESH_LAMP_WEIGHTS": "{" + ",".join(f"{w}f" for w in MESH_LAMP_WEIGHTS) + "}",
    "MESH_ALPHA_LAYERS": MESH_ALPHA_LAYERS,
    "DEPTH_NORMAL_PROBES": DEPTH_NORMAL_PROBES,
}
