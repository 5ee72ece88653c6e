/* Uniform acceleration grid: every particle's cell, the per-cell counts and their prefix sum
 * (chunked, host-driven), then the particles in (cell, x-slice, original index) order, so the
 * order (and thus every sampled image) does not depend on the order atomics were served in:
 * where every cell is small, a scatter by the atomics' ranks and a per-cell insertion sort
 * (cheap for tens of particles); else a stable radix sort of (cell, slice) keys (a cell of
 * 10^6 particles costs what any 10^6 particles cost; kernels/grid.py chooses). Cells are
 * CELLS_PER_SUPPORT times finer than the support; cell_start has n_cells + 1 entries, so the
 * particles of the cells x0..x1 of one x-row are the one block cell_start[x0] ..
 * cell_start[x1 + 1]; the row index cell_rows (common.cl) keeps the starts with where in a
 * cell each of its X_SLICES slices along x begins, so the block starts and ends at slices. A
 * particle outside the grid's box (a far outlier the layout left out, kernels/grid.py) gets
 * the key n_cells: it sorts after every cell and belongs to none. */
#define EMPTY_CELL 254
#define MIXED_CELL 255
#define RADIX (1 << RADIX_BITS)

/* A particle's tag: its x-slice in its cell and its phase slot in one byte (kernels/grid.py
 * checks that X_SLICES x MAX_PHASES fit), so the phases reach grid order with the slices,
 * which the sort reads anyway, instead of by a second read scattered by original index. */
#define TAG_SLICE(tag) ((tag) % X_SLICES)
#define TAG_PHASE(tag) ((tag) / X_SLICES)

/* Cell key of every particle, its rank among its cell's particles (as the atomics happened
 * to serve them), the particle counts per cell and its tag (TAG_SLICE, TAG_PHASE: its
 * x-slice in its cell, common.cl x_slice, 0 outside the grid, and its phase slot, in one
 * byte). The cell is tested in float, before any conversion to int, so a particle at 1e30
 * cannot overflow it. */
kernel void grid_cells(global const float *positions, global const uchar *phase_in, uint n, int4 grid_dims,
                       float4 grid_origin, global uint *cell_of, global uint *rank_in_cell,
                       global volatile uint *cell_count, global uchar *slice_of)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    float3 u = (vload3(i, positions) - grid_origin.xyz) / grid_origin.w;
    float3 c = floor(u);
    float3 dims = convert_float3(grid_dims.xyz);
    if (c.x < 0.0f || c.y < 0.0f || c.z < 0.0f || c.x >= dims.x || c.y >= dims.y || c.z >= dims.z) {
        cell_of[i] = (uint)(grid_dims.x * grid_dims.y * grid_dims.z);
        slice_of[i] = (uchar)(X_SLICES * phase_in[i]);          /* slice 0 */
        return;
    }
    uint cell = (uint)cell_linear((int4)((int)c.x, (int)c.y, (int)c.z, 0), grid_dims);
    cell_of[i] = cell;
    rank_in_cell[i] = atomic_inc(&cell_count[cell]);
    slice_of[i] = (uchar)(x_slice(u.x, (int)c.x) + X_SLICES * phase_in[i]);
}

/* Where every cell is small (grid_sort_cells): each particle's index, tag and data straight
 * to its slot in its cell's block (the atomics' rank), read in the original order and written
 * scattered, so no later pass reads them scattered by original index (the gather did, the
 * sort read the tags so: at 10^7 particles the scattered reads cost more than the writes);
 * the per-cell sort then orders the block. grid_scatter_uniform: one mass for every
 * particle (the weights and values are filled, kernels/grid.py). */
#define SCATTER_PARTICLE(MASS)                                                                  \
    uint i = get_global_id(0);                                                                  \
    if (i >= n) return;                                                                         \
    uint j = cell_start[cell_of[i]] + rank_in_cell[i];                                          \
    sorted_index[j] = i;                                                                        \
    sorted_slice[j] = slice_of[i];                                                              \
    pos_mass[j] = (float4)(vload3(i, positions), MASS);

kernel void grid_scatter_uniform(uint n, global const uint *cell_of, global const uint *rank_in_cell,
                                 global const uint *cell_start, global const uchar *slice_of,
                                 global const float *positions, float uniform_mass,
                                 global uint *sorted_index, global uchar *sorted_slice, global float4 *pos_mass)
{
    SCATTER_PARTICLE(uniform_mass)
}

kernel void grid_scatter_particles(uint n, global const uint *cell_of, global const uint *rank_in_cell,
                                   global const uint *cell_start, global const uchar *slice_of,
                                   global const float *positions, global const float *mass,
                                   global const float2 *attr_weight_in, global const float *attr_value_in,
                                   global uint *sorted_index, global uchar *sorted_slice, global float4 *pos_mass,
                                   global float2 *attr_weight, global float *attr_value)
{
    SCATTER_PARTICLE(mass[i])
    attr_weight[j] = attr_weight_in[i];
    attr_value[j] = attr_value_in[i];
}

/* Radix keys (cell, slice): the cells' order, and each cell's particles by slice. */
kernel void grid_slice_keys(uint n, global const uchar *slice_of, global uint *cell_of)
{
    uint i = get_global_id(0);
    if (i < n) cell_of[i] = cell_of[i] * X_SLICES + TAG_SLICE(slice_of[i]);
}

/* The tags in grid order where the radix sort ordered the particles (grid_sort_cells
 * writes them itself). */
kernel void grid_sorted_slices(uint n, global const uint *sorted_index, global const uchar *slice_of,
                               global uchar *sorted_slice)
{
    uint j = get_global_id(0);
    if (j < n) sorted_slice[j] = slice_of[sorted_index[j]];
}

/* Bits per slice s, SLICE_BITS each, of a cell's particles in the slices below s and in the
 * slices above s (common.cl row_block; ordered by slice: sorted_slice in grid order);
 * 0 for a cell of more than SLICED_CELL_MAX, which is read whole. */
void slice_counts(uint start, uint count, global const uchar *sorted_slice, uint *below, uint *above)
{
    uint per[X_SLICES];
    for (int s = 0; s < X_SLICES; ++s) per[s] = 0u;
    int sliced = count <= SLICED_CELL_MAX;
    if (sliced)
        for (uint i = 0; i < count; ++i) per[TAG_SLICE(sorted_slice[start + i])]++;
    uint n = 0u;
    *below = *above = 0u;
    for (int s = 0; s < X_SLICES; ++s) {
        *below |= n << (SLICE_BITS * s);
        n += per[s];
        *above |= (sliced ? count - n : 0u) << (SLICE_BITS * s);
    }
}

/* Insertion sort of each cell's block by (slice, original index) (used where every cell
 * holds at most SMALL_CELL particles: at most SMALL_CELL^2 / 2 moves per cell), moving each
 * particle's index, tag and data as grid_scatter_* put them in the block (`attributes`: the
 * weights and values too, else they are filled), then, while the block is in cache, what
 * later steps would otherwise read it again for: the phases in grid order (from the tags), the
 * row index entries (as grid_cell_rows writes them) and the cell's phase (as grid_cell_phase
 * finds it). Launched over n_cells + 1 work-items: the last writes the row index's end entry. */
kernel void grid_sort_cells(uint n_cells, global const uint *cell_start, global const uint *cell_count,
                            int attributes, global uint *sorted_index, global uchar *sorted_slice,
                            global float4 *pos_mass, global float2 *attr_weight, global float *attr_value,
                            global uchar *phase_out, global uint *rows, global uchar *cell_phase)
{
    uint cell = get_global_id(0);
    if (cell > n_cells) return;
    if (cell == n_cells) {
        rows[4 * cell] = cell_start[cell];
        rows[4 * cell + 1] = 0u;
        rows[4 * cell + 2] = 0u;
        if (cell == 0) rows[3] = 0u;
        return;
    }
    uint start = cell_start[cell];
    uint count = cell_count[cell];
    if (count == 0u) {            /* most cells of sparse data: what the general path writes */
        rows[4 * cell] = start;
        rows[4 * cell + 1] = 0u;
        rows[4 * cell + 2] = 0u;
        rows[4 * (cell + 1) + 3] = 0u;
        if (cell == 0) rows[3] = 0u;
        cell_phase[cell] = EMPTY_CELL;
        return;
    }
    for (uint a = 1; a < count; ++a) {
        uint v = sorted_index[start + a];
        uchar tv = sorted_slice[start + a], sv = TAG_SLICE(tv);
        float4 pv = pos_mass[start + a];
        float2 wv = attributes ? attr_weight[start + a] : (float2)(0.0f);
        float av = attributes ? attr_value[start + a] : 0.0f;
        uint b = a;
        for (; b > 0; --b) {
            uint u = sorted_index[start + b - 1];
            uchar tu = sorted_slice[start + b - 1], su = TAG_SLICE(tu);
            if (su < sv || (su == sv && u < v)) break;
            sorted_index[start + b] = u;
            sorted_slice[start + b] = tu;
            pos_mass[start + b] = pos_mass[start + b - 1];
            if (attributes) {
                attr_weight[start + b] = attr_weight[start + b - 1];
                attr_value[start + b] = attr_value[start + b - 1];
            }
        }
        if (b == a) continue;                        /* already in place */
        sorted_index[start + b] = v;
        sorted_slice[start + b] = tv;
        pos_mass[start + b] = pv;
        if (attributes) {
            attr_weight[start + b] = wv;
            attr_value[start + b] = av;
        }
    }
    uchar first = 0, phase = EMPTY_CELL;
    for (uint a = 0; a < count; ++a) {
        uchar p = TAG_PHASE(sorted_slice[start + a]);
        phase_out[start + a] = p;
        if (a == 0) first = phase = p;
        else if (p != first) phase = MIXED_CELL;
    }
    cell_phase[cell] = phase;
    uint below, above;
    slice_counts(start, count, sorted_slice, &below, &above);
    rows[4 * cell] = start;
    rows[4 * cell + 1] = count;
    rows[4 * cell + 2] = below;
    rows[4 * (cell + 1) + 3] = above;
    if (cell == 0) rows[3] = 0u;                   /* no cell before the first */
}

/* The row index (common.cl cell_rows): per cell and one past the last, (start, count, its
 * slices below, the previous cell's slices above). Work-item c counts cell c's slices once
 * and writes them to entries c and c + 1 (rows: the uint4s as uints, distinct words). */
kernel void grid_cell_rows(uint n_cells, global const uint *cell_start, global const uint *cell_count,
                           global const uchar *sorted_slice, global uint *rows)
{
    uint cell = get_global_id(0);
    if (cell > n_cells) return;
    uint count = cell < n_cells ? cell_count[cell] : 0u, below = 0u, above = 0u;
    if (cell < n_cells) slice_counts(cell_start[cell], count, sorted_slice, &below, &above);
    rows[4 * cell] = cell_start[cell];
    rows[4 * cell + 1] = count;
    rows[4 * cell + 2] = below;
    if (cell < n_cells) rows[4 * (cell + 1) + 3] = above;
    if (cell == 0) rows[3] = 0u;                   /* no cell before the first */
}

/* The largest cell count (what one sample near the densest cell may read), per chunk of
 * SCAN_CHUNK cells, then one atomic per chunk. */
kernel void grid_max_count(global const uint *cell_count, uint n_cells, global volatile uint *result)
{
    uint start = get_global_id(0) * SCAN_CHUNK, end = min(start + SCAN_CHUNK, n_cells);
    uint m = 0u;
    for (uint i = start; i < end; ++i) m = max(m, cell_count[i]);
    if (m) atomic_max(result, m);
}

kernel void grid_iota(uint n, global uint *values)
{
    uint i = get_global_id(0);
    if (i < n) values[i] = i;
}

/* One pass of a stable LSD radix sort on RADIX_BITS key bits at `shift`: each work-item
 * counts the digits of its block of RADIX_BLOCK consecutive keys, stored digit-major, so the
 * exclusive scan of the whole table is each (digit, block)'s first output slot... */
kernel void radix_count(global const uint *keys, uint n, uint shift, uint n_blocks, global uint *table)
{
    uint b = get_global_id(0);
    if (b >= n_blocks) return;
    uint counts[RADIX];
    for (int d = 0; d < RADIX; ++d) counts[d] = 0u;
    uint end = min((b + 1u) * RADIX_BLOCK, n);
    for (uint i = b * RADIX_BLOCK; i < end; ++i) counts[(keys[i] >> shift) & (RADIX - 1)]++;
    for (int d = 0; d < RADIX; ++d) table[d * n_blocks + b] = counts[d];
}

/* ... and each work-item moves its block's keys and values there, in order: stable. */
kernel void radix_scatter(global const uint *keys, global const uint *values, uint n, uint shift,
                          uint n_blocks, global const uint *table, global uint *keys_out, global uint *values_out)
{
    uint b = get_global_id(0);
    if (b >= n_blocks) return;
    uint slot[RADIX];
    for (int d = 0; d < RADIX; ++d) slot[d] = table[d * n_blocks + b];
    uint end = min((b + 1u) * RADIX_BLOCK, n);
    for (uint i = b * RADIX_BLOCK; i < end; ++i) {
        uint k = keys[i], o = slot[(k >> shift) & (RADIX - 1)]++;
        keys_out[o] = k;
        values_out[o] = values[i];
    }
}

/* Particle arrays in grid order (positions packed as float3, as Blender and NumPy hold them:
 * no padded host copy). */
kernel void grid_gather(uint n, global const uint *sorted_index,
                        global const float *positions, global const float *mass,
                        global const float2 *attr_weight_in, global const float *attr_value_in,
                        global const uchar *sorted_slice,
                        global float4 *pos_mass, global float2 *attr_weight, global float *attr_value,
                        global uchar *phase)
{
    uint j = get_global_id(0);
    if (j >= n) return;
    uint i = sorted_index[j];
    pos_mass[j] = (float4)(vload3(i, positions), mass[i]);
    attr_weight[j] = attr_weight_in[i];
    attr_value[j] = attr_value_in[i];
    phase[j] = TAG_PHASE(sorted_slice[j]);
}

/* The same where every particle has one mass, weight and value (no mass, density or
 * visualised attribute: the demo, many files): only positions and phases are read, the
 * weights and values are filled (kernels/grid.py). */
kernel void grid_gather_uniform(uint n, global const uint *sorted_index, global const float *positions,
                                float uniform_mass, global const uchar *sorted_slice,
                                global float4 *pos_mass, global uchar *phase)
{
    uint j = get_global_id(0);
    if (j >= n) return;
    uint i = sorted_index[j];
    pos_mass[j] = (float4)(vload3(i, positions), uniform_mass);
    phase[j] = TAG_PHASE(sorted_slice[j]);
}

/* Each particle's own kernel, (SPH_Q_PER_R / H, sph_sigma(H)) from its support H, in grid
 * order (objects with different support radii; common.cl PER_PARTICLE_SUPPORT). */
kernel void grid_particle_kernels(uint n, global const uint *sorted_index, global const float *support_in,
                                  global float2 *particle_kernel)
{
    uint j = get_global_id(0);
    if (j >= n) return;
    float H = support_in[sorted_index[j]];
    particle_kernel[j] = (float2)(SPH_Q_PER_R / H, sph_sigma(H));
}

/* Per cell: its phase when all its particles share one, MIXED_CELL when they do not,
 * EMPTY_CELL without particles. */
kernel void grid_cell_phase(uint n_cells, global const uint *cell_start, global const uint *cell_count,
                            global const uchar *phase, global uchar *cell_phase)
{
    uint cell = get_global_id(0);
    if (cell >= n_cells) return;
    uint count = cell_count[cell], start = cell_start[cell];
    if (count == 0) { cell_phase[cell] = EMPTY_CELL; return; }
    uchar first = phase[start];
    for (uint i = start + 1; i < start + count; ++i)
        if (phase[i] != first) { cell_phase[cell] = MIXED_CELL; return; }
    cell_phase[cell] = first;
}

/* Per cell, what the neighbourhood filters combine: (occupied cells, phase code for a max,
 * phase code for a min, particle count). The occupied cells are counted twice in .x: within
 * the reach in the low STATS_NEAR_ONE bits, within one cell (the 26 neighbours) in the bits
 * above, so that grid_flags reads CELL_SURFACE_REACH off the same filter instead of 27
 * cells' phases (at most (2 CELLS_PER_SUPPORT + 1)^3 = 125 and 27: neither half overflows).
 * Phase codes: phase k -> k + 1 in both, a mixed cell -> 255 in both, an empty cell neutral
 * (0 for the max, 255 for the min), so over a neighbourhood max == min == k + 1 exactly when
 * every non-empty cell holds phase k only, and max == 255 exactly when a mixed cell lies
 * within reach. */
#define STATS_NEAR_ONE 16
#define STATS_REACH_MASK ((1u << STATS_NEAR_ONE) - 1u)
uint4 cell_stats(uint count, uint c)
{
    uint hi = c == EMPTY_CELL ? 0u : (c == MIXED_CELL ? 255u : c + 1u);
    uint lo = c == EMPTY_CELL ? 255u : (c == MIXED_CELL ? 255u : c + 1u);
    uint occupied = count > 0 ? 1u : 0u;
    return (uint4)(occupied | (occupied << STATS_NEAR_ONE), hi, lo, count);
}

/* One axis of the separable box filter of the cell stats over the cells within `reach` cells
 * along `axis` (sum, max, min, sum; the high bits of .x summed over the cells within one;
 * outside the grid: empty). Three passes (x, y, z) give the (2 reach + 1)^3 neighbourhood
 * that covers the support, at 3 (2 reach + 1) reads per cell.
 * One work-item per line of cells along the axis (grid_line): no index arithmetic per cell,
 * and neighbouring work-items read neighbouring cells. At the nominal reach of 2 (cells half
 * the support wide) the window's five cells are named registers shifted along the line: one
 * read per cell and no loop over the window, which compilers keep in registers; other reaches
 * (cells widened to fit the cell cap) take the loop. LOAD(j): cell j's stats. */
uint4 stats_combine(uint4 a, uint4 b)
{
    return (uint4)(a.x + b.x, max(a.y, b.y), min(a.z, b.z), a.w + b.w);
}

/* A window's stats with .x's count within one cell taken from `one` (the sum of .x over the
 * cells within one), the reach's from the window. */
uint4 with_near_one(uint4 window, uint one)
{
    window.x = (window.x & STATS_REACH_MASK) | (one & ~STATS_REACH_MASK);
    return window;
}

#define BOX_STATS(LOAD)                                                                          \
    int base, stride, length;                                                                    \
    if (!grid_line(get_global_id(0), grid_dims, axis, &base, &stride, &length)) return;         \
    const uint4 empty = (uint4)(0u, 0u, 255u, 0u);                                               \
    if (reach == 2) {                               /* cells i - 2 .. i + 2: a, b, c, d, e */    \
        uint4 a = empty, b = empty, c = LOAD(base);                                              \
        uint4 d = length > 1 ? LOAD(base + stride) : empty;                                      \
        uint4 e = length > 2 ? LOAD(base + 2 * stride) : empty;                                  \
        /* the last cell read with an occupied cell within reach (.x > 0): a window of none is \
         * empty without combining (sparse data's long empty runs: a third of the time) */      \
        int last = e.x ? 2 : (d.x ? 1 : (c.x ? 0 : -3));                                          \
        for (int i = 0; i < length; ++i) {                                                       \
            dst[base + i * stride] = last < i - 2 ? empty : with_near_one(                       \
                stats_combine(stats_combine(stats_combine(a, b), stats_combine(c, d)), e), b.x + c.x + d.x); \
            a = b; b = c; c = d; d = e;                                                          \
            e = i + 3 < length ? LOAD(base + (i + 3) * stride) : empty;                          \
            if (e.x) last = i + 3;                                                               \
        }                                                                                        \
        return;                                                                                  \
    }                                                                                            \
    for (int i = 0; i < length; ++i) {                                                           \
        uint4 acc = empty;                                                                       \
        uint one = 0u;                                                                           \
        for (int k = max(i - reach, 0); k <= min(i + reach, length - 1); ++k) {                  \
            uint4 v = LOAD(base + k * stride);                                                   \
            acc = stats_combine(acc, v);                                                         \
            if (k >= i - 1 && k <= i + 1) one += v.x;                                            \
        }                                                                                        \
        dst[base + i * stride] = with_near_one(acc, one);                                        \
    }

#define LOAD_SRC(j) src[j]
kernel void box_stats(int4 grid_dims, int axis, int reach, global const uint4 *src, global uint4 *dst)
{
    BOX_STATS(LOAD_SRC)
}

/* The first axis's pass, taking each cell's stats from its count and phase as it reads them
 * (cell_stats): the stats of every cell are never written and read back. */
#define LOAD_CELL(j) cell_stats(cell_count[j], cell_phase[j])
kernel void box_stats_cells(int4 grid_dims, int axis, int reach, global const uint *cell_count,
                            global const uchar *cell_phase, global uint4 *dst)
{
    BOX_STATS(LOAD_CELL)
}

/* The cell flags (CELL_NEAR, CELL_ONE_PHASE with the phase in CELL_PHASE_SHIFT, CELL_INTERIOR,
 * CELL_FREE_SURFACE, CELL_SURFACE_REACH, CELL_MIXED_NEAR) from the filtered stats (occupied cells, phase max, phase min, particles
 * within reach). near: some cell within reach holds particles. one phase: every non-empty
 * cell within reach holds one and the same phase. interior: one phase, the reach holds at
 * least `interior_fill` of that phase's typical count, and at most half of its cells are
 * empty (so no interface or free surface can lie in the cell, and a sample in it has that
 * phase; single empty cells, as lattice-aligned data with about one particle per cell has,
 * do not matter). The second test is for phases without a bulk, such as walls of two particle
 * layers: their typical count is a wall's, which the cells next to a wall's surface also
 * reach, and samples there would take the wall's phase from the grid and see through it
 * (26-40 % of the neighbourhood is occupied there, 58 % and more in the dam break's bulk).
 * free surface: an occupied cell with fewer than min_filled occupied cells within reach.
 * surface reach: a particle lies in the cell or a neighbour, so a free surface (which lies
 * within half a support, one cell, of its particles) may pass through it. mixed near (in a
 * cell without one phase, CELL_MIXED_NEAR): a cell of several phases lies within reach. */
kernel void grid_flags(int4 grid_dims, global const uchar *cell_phase, global const uint4 *near_stats,
                       global const float *typical_count, float interior_fill, uint min_filled,
                       global uchar *flags)
{
    int cell = get_global_id(0);
    if (cell >= grid_dims.x * grid_dims.y * grid_dims.z) return;
    uint4 st = near_stats[cell];
    uint occupied = st.x & STATS_REACH_MASK;
    uchar f = occupied ? CELL_NEAR : 0;
    if (st.x >> STATS_NEAR_ONE) f |= CELL_SURFACE_REACH;
    if (cell_phase[cell] != EMPTY_CELL && occupied < min_filled) f |= CELL_FREE_SURFACE;
    if (st.y >= 1u && st.y < 255u && st.z == st.y) {
        f |= CELL_ONE_PHASE | (uchar)((st.y - 1u) << CELL_PHASE_SHIFT);
        if ((float)st.w >= interior_fill * typical_count[st.y - 1u] && occupied >= min_filled) f |= CELL_INTERIOR;
    } else if (st.y == 255u) {
        f |= CELL_MIXED_NEAR;
    }
    flags[cell] = f;
}

/* Per cell: whether a particle lies in the cells within `reach` of it along x (the cells a
 * support's chord from a point in it can reach in its own row), one work-item per x-line, a
 * running count of the occupied cells in the window. */
kernel void grid_x_near(int4 grid_dims, int reach, global const uint *cell_count, global uchar *x_near)
{
    int base, stride, length;
    if (!grid_line(get_global_id(0), grid_dims, 0, &base, &stride, &length)) return;
    int occupied = 0;
    for (int i = 0; i < mini(reach, length); ++i) occupied += cell_count[base + i] > 0u;
    for (int i = 0; i < length; ++i) {
        if (i + reach < length) occupied += cell_count[base + i + reach] > 0u;
        x_near[base + i] = occupied > 0;
        if (i - reach >= 0) occupied -= cell_count[base + i - reach] > 0u;
    }
}

/* Per cell: which rows of cells around it can hold particles within the support of a point in
 * it (row_occupied, common.cl): bit (dz + reach) (2 reach + 1) + dy + reach for the row at
 * (y + dy, z + dz), set where a cell of that row within reach along x holds particles. Built
 * separably, one work-item per line with a window shifted along it: along y the x_near of the
 * 2 reach + 1 rows (a byte per cell), then along z those bytes side by side. */
kernel void grid_row_masks_y(int4 grid_dims, global const uchar *x_near, global uchar *y_bits)
{
    int base, stride, length;
    if (!grid_line(get_global_id(0), grid_dims, 1, &base, &stride, &length)) return;
    int reach = grid_dims.w;
    uint window = 0u;                                  /* bit dy + reach: x_near of row y + dy */
    for (int i = 0; i < mini(reach, length); ++i) window |= (uint)x_near[base + i * stride] << (reach + 1 + i);
    for (int i = 0; i < length; ++i) {
        window >>= 1;
        if (i + reach < length) window |= (uint)x_near[base + (i + reach) * stride] << (2 * reach);
        y_bits[base + i * stride] = (uchar)window;
    }
}

kernel void grid_row_masks(int4 grid_dims, global const uchar *y_bits, global uint *row_masks)
{
    int base, stride, length;
    if (!grid_line(get_global_id(0), grid_dims, 2, &base, &stride, &length)) return;
    int reach = grid_dims.w, side = 2 * reach + 1;
    uint window = 0u;                                  /* bits (dz + reach) side + dy + reach */
    for (int i = 0; i < mini(reach, length); ++i) window |= (uint)y_bits[base + i * stride] << ((reach + 1 + i) * side);
    for (int i = 0; i < length; ++i) {
        window >>= side;
        if (i + reach < length) window |= (uint)y_bits[base + (i + reach) * stride] << (2 * reach * side);
        row_masks[base + i * stride] = window;
    }
}

/* Exclusive prefix sum in place, by chunks of SCAN_CHUNK values per work-item (a define
 * from kernels/constants.py): chunk sums, a (recursive, host-driven) scan of those, then
 * each chunk scanned from its offset. */

kernel void scan_chunk_sums(global const uint *values, uint n, global uint *chunk_sums)
{
    uint c = get_global_id(0);
    uint start = c * SCAN_CHUNK, end = min(start + SCAN_CHUNK, n);
    if (c > 0 && start >= n) return;           /* past the last chunk (whole work-groups) */
    uint s = 0;
    for (uint i = start; i < end; ++i) s += values[i];
    chunk_sums[c] = s;
}

kernel void scan_chunks(global uint *values, uint n, global const uint *chunk_offsets)
{
    uint c = get_global_id(0);
    uint start = c * SCAN_CHUNK, end = min(start + SCAN_CHUNK, n);
    if (c > 0 && start >= n) return;
    uint s = chunk_offsets[c];
    for (uint i = start; i < end; ++i) { uint v = values[i]; values[i] = s; s += v; }
}
