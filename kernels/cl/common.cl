/* Shared OpenCL 1.2 helpers: SPH kernels, random numbers, grid addressing, particle sums.
 *
 * Every program is built as common.cl followed by its own source (see kernels/device.py),
 * so these functions exist once. Compile-time defines set by the host:
 *   MAX_PHASES     number of phase slots (phase ids are 0..MAX_PHASES-1)
 *   KERNEL_CUBIC   1 for the cubic spline (support 2h), 0 for Epanechnikov (support h)
 *   SAMPLER_BIASED_WEIGHTS  1 only in tests: a known-biased estimator the bias tests must catch
 *   PER_PARTICLE_SUPPORT    1 when the particles have different support radii (particle_kernel)
 *   SAMPLER_BIASED_PHASES   1 only in tests: sampled samples take their phase from their own
 *                           noisy sums (the selection on the sampled value the tests must catch)
 */
#ifndef KERNEL_CUBIC
#define KERNEL_CUBIC 1
#endif
#ifndef SAMPLER_BIASED_WEIGHTS
#define SAMPLER_BIASED_WEIGHTS 0
#endif
#ifndef SAMPLER_BIASED_PHASES
#define SAMPLER_BIASED_PHASES 0
#endif
#ifndef PER_PARTICLE_SUPPORT
#define PER_PARTICLE_SUPPORT 0
#endif

#define PI_F 3.14159265358979f

/* Inline forms of the builtins the hot loops use: PoCL (the CPU driver) calls fmin, fmax,
 * min, max, floor, dot, fabs, isfinite and vload3 out of line, which cost about as much as
 * the arithmetic around them in the per-row and per-particle loops (the BVH build's kernels,
 * mesh_build.cl, took up to two and a half times as long with them). Same results for finite
 * arguments (minf3 and maxf3 may differ from fmin and fmax in the sign of a zero). */
float maxf(float a, float b) { return a > b ? a : b; }
float minf(float a, float b) { return a < b ? a : b; }
float3 maxf3(float3 a, float3 b) { return a > b ? a : b; }
float3 minf3(float3 a, float3 b) { return a < b ? a : b; }
float3 absf3(float3 x) { return as_float3(as_uint3(x) & 0x7FFFFFFFu); }
/* Whether x is neither infinite nor NaN: its exponent not all ones. */
int finitef(float x) { return (as_uint(x) & 0x7F800000u) != 0x7F800000u; }
int maxi(int a, int b) { return a > b ? a : b; }
int mini(int a, int b) { return a < b ? a : b; }
int floori(float x) { int i = (int)x; return i - (x < (float)i); }   /* |x| < 2^31 */
float dot3(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

/* For the functions a sample passes through once per SPH evaluation (sph_densities_in,
 * volume_sample_in, primary_sample): PoCL keeps them functions of their own, and the calls,
 * with their VolumeSample returned through memory, cost the public set's Reference frame 2-4 %
 * (benchmarks/bench_kernel_ab.py). The sums' loops (sph_sums) stay a call: inlined they gain
 * nothing. */
#define ALWAYS_INLINE __attribute__((always_inline)) static inline

/* ---- SPH kernels (kernels/sph.py writes them out in r and H for the host) ---------------
 * As the hot loops use them: in q = r * SPH_Q_PER_R / H, with sigma = sph_sigma(H) and
 * SPH_Q_PER_R / H computed once per sum, and no branch per particle. */

#if KERNEL_CUBIC
/* Cubic spline (Monaghan 1992), h = H / 2, normalised in 3D. */
#define SPH_Q_PER_R 2.0f
float sph_sigma(float H) { float h = 0.5f * H; return 1.0f / (PI_F * h * h * h); }
float sph_w_scaled(float q, float sigma)
{
    /* (1 - 1.5 q^2 + 0.75 q^3) below q = 1 and (2 - q)^3 / 4 up to q = 2, written without
     * branches: (2 - q)_+^3 / 4 - (1 - q)_+^3 */
    float a = maxf(2.0f - q, 0.0f), b = maxf(1.0f - q, 0.0f);
    return sigma * (0.25f * a * a * a - b * b * b);
}
/* dW/dr / r, the factor of x - x_i in grad W (0 at r = 0, where the gradient vanishes, and
 * beyond the support); inv_h = SPH_Q_PER_R / H. dW/dq = sigma (3 (1 - q)_+^2 - 0.75 (2 - q)_+^2). */
float sph_grad_factor(float q, float r, float sigma, float inv_h)
{
    float a = maxf(2.0f - q, 0.0f), b = maxf(1.0f - q, 0.0f);
    float dw_dr = sigma * inv_h * (3.0f * b * b - 0.75f * a * a);
    return r > 0.0f ? dw_dr / r : 0.0f;
}
#else
/* Epanechnikov, support H = h, normalised in 3D. */
#define SPH_Q_PER_R 1.0f
float sph_sigma(float H) { return 15.0f / (8.0f * PI_F * H * H * H); }
float sph_w_scaled(float q, float sigma) { return sigma * maxf(1.0f - q * q, 0.0f); }
/* dW/dr / r = -2 sigma / H^2 inside the support (q / r = 1 / H), 0 beyond. */
float sph_grad_factor(float q, float r, float sigma, float inv_h)
{
    return q < 1.0f ? -2.0f * sigma * inv_h * inv_h : 0.0f;
}
#endif

/* ---- Counter-based random numbers: hash of (pixel, pass, seed) ------------------------ */

/* "lowbias32" integer hash (C. Wellons); mirrored bit for bit in kernels/rng.py. */
uint hash_u32(uint x)
{
    x ^= x >> 16; x *= 0x7feb352dU;
    x ^= x >> 15; x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
}

uint rng_key(uint pixel, uint pass_index, uint seed)
{
    return hash_u32(pixel ^ hash_u32(pass_index ^ hash_u32(seed)));
}

/* Uniform float in [0, 1) from a key and a stream index; advances nothing. */
float rng_uniform(uint key, uint stream)
{
    return (float)(hash_u32(key + 0x9e3779b9U * (stream + 1U)) >> 8) * (1.0f / 16777216.0f);
}

/* ---- Grid addressing ------------------------------------------------------------------ */

/* grid_origin.xyz: lower corner of cell (0,0,0); grid_origin.w: cell width (a fraction of the
 * support, see kernels/grid.py). grid_dims.xyz: number of cells per axis; grid_dims.w: the
 * reach, how many cells the support spans, so the (2 reach + 1)^3 cells around a cell hold
 * every particle that can touch a point in it. */
int4 cell_coord(float3 x, float4 grid_origin)
{
    float3 c = (x - grid_origin.xyz) / grid_origin.w;
    /* clamped first: a point far outside the grid must not overflow the int conversion */
    const float top = (float)(1 << 30);
    return (int4)(floori(minf(maxf(c.x, -1.0f), top)), floori(minf(maxf(c.y, -1.0f), top)),
                  floori(minf(maxf(c.z, -1.0f), top)), 0);
}

int cell_inside(int4 c, int4 dims)
{
    return c.x >= 0 && c.y >= 0 && c.z >= 0 && c.x < dims.x && c.y < dims.y && c.z < dims.z;
}

int cell_linear(int4 c, int4 dims)
{
    return (c.z * dims.y + c.y) * dims.x + c.x;
}

/* Line `line` of the grid's cells along `axis` (0 x, 1 y, 2 z): its first cell, the step
 * between its cells and its length; 0 past the last line (kernels/grid.py grid_lines). The
 * separable neighbourhood filters run one work-item per line. */
int grid_line(size_t line, int4 dims, int axis, int *base, int *stride, int *length)
{
    int plane = dims.x * dims.y;
    if (axis == 0) {
        if (line >= (size_t)(dims.y * dims.z)) return 0;
        *base = (int)line * dims.x; *stride = 1; *length = dims.x;
    } else if (axis == 1) {
        if (line >= (size_t)(dims.x * dims.z)) return 0;
        *base = ((int)line / dims.x) * plane + (int)line % dims.x; *stride = dims.x; *length = dims.y;
    } else {
        if (line >= (size_t)plane) return 0;
        *base = (int)line; *stride = plane; *length = dims.z;
    }
    return 1;
}

/* Per-cell flags (kernels/grid.py; the bits CELL_* are defines from kernels/constants.py):
 * CELL_NEAR, a particle lies within the support of some point of the cell; CELL_ONE_PHASE,
 * every particle within reach is of one phase, whose slot is stored from bit
 * CELL_PHASE_SHIFT up; CELL_INTERIOR, one phase and filled as that phase's bulk;
 * CELL_FREE_SURFACE, more than half of the cell's neighbourhood is empty; CELL_SURFACE_REACH,
 * the cell or one of its 26 neighbours holds particles; CELL_MIXED_NEAR (only without
 * CELL_ONE_PHASE, in the phase bits), a cell holding several phases lies within reach. */
/* The phase slot of a CELL_ONE_PHASE cell. */
int cell_phase_of(uint flags) { return (int)(flags >> CELL_PHASE_SHIFT); }

/* The x-slice (0 .. X_SLICES - 1) of a point u cells from the grid's x origin in its cell
 * cx = floor(u) (the grid's order and row_block's cut use this one expression). */
int x_slice(float u, int cx) { return mini((int)((u - (float)cx) * (float)X_SLICES), X_SLICES - 1); }

/* The grid's row index (kernels/grid.py), one uint4 per cell c and one past the last:
 * (start of c's particles, their count, where c's x-slices begin, where the previous cell's
 * slices end); its particles are ordered by x-slice (X_SLICES per cell), and SLICE_BITS bits
 * at s of .z count those of c in the slices below s, of .w those of c - 1 in the slices above
 * s (0 for a cell of more than SLICED_CELL_MAX particles, which is read whole). */
#define ROW_START(r) ((r).x)
#define ROW_COUNT(r) ((r).y)
uint slices_below(uint4 r, int s) { return (r.z >> (SLICE_BITS * s)) & SLICE_MASK; }
uint slices_above_previous(uint4 r, int s) { return (r.w >> (SLICE_BITS * s)) & SLICE_MASK; }

/* The particles of the x-row of cells at (y, z) that can lie within the support of x (rel:
 * x relative to the grid origin; g2: squared distance from x to the row's y-z extent): those
 * of the cells whose x-extent meets the support's chord at that row, which are consecutive
 * in memory, from the slice of the first cell to that of the last one that the chord
 * reaches: one block [start, end). Returns 0 when the row holds none. Reading rows clipped
 * to the support ball, to the slice, instead of whole cells, makes half of the reads land
 * inside the support (40 % with whole cells half the support wide). */
int row_block(global const uint4 *cell_rows, int4 grid_dims, float inv_w, float support2, float3 rel, int y,
                     int z, float g2, uint *start, uint *end)
{
    float half_chord = sqrt(support2 - g2);
    float lo = (rel.x - half_chord) * inv_w, hi = (rel.x + half_chord) * inv_w;
    int x0 = floori(lo), x1 = floori(hi);
    /* the chord's end slices in cells x0 and x1 (selects, not branches: they vectorise) */
    int s0 = x0 < 0 ? 0 : x_slice(lo, x0);
    int s1 = x1 > grid_dims.x - 1 ? X_SLICES - 1 : x_slice(hi, x1);
    x0 = maxi(x0, 0);
    x1 = mini(x1, grid_dims.x - 1);
    if (x0 > x1) return 0;
    int row = (z * grid_dims.y + y) * grid_dims.x;
    uint4 first = cell_rows[row + x0], after = cell_rows[row + x1 + 1];
    *start = ROW_START(first) + slices_below(first, s0);
    *end = ROW_START(after) - slices_above_previous(after, s1);
    return *end > *start;
}

/* Squared distance from coordinate v to the cell interval [i w, (i + 1) w]. */
float gap2(float v, int i, float w)
{
    float g = maxf(maxf(i * w - v, v - (i + 1) * w), 0.0f);
    return g * g;
}

/* The rows of cells around the point rel (relative to the grid origin, in cell cy, cz) that
 * hold particles within reach of its cell along x: its cell's row mask (grid.cl
 * grid_row_masks), every row for a point outside the grid. A row without its bit holds no
 * particle the support's chord from any point of the cell can reach, so row_block would find
 * it empty: testing the bit first skips its two row-index reads and nothing else (in sparse
 * data, a splash's, most of a sample's rows are empty, and their lookups were most of its time). */
uint rows_near(global const uint *row_masks, int4 grid_dims, float inv_w, float3 rel, int cy, int cz)
{
    int cx = floori(rel.x * inv_w);
    int4 c = (int4)(cx, cy, cz, 0);
    return cell_inside(c, grid_dims) ? row_masks[cell_linear(c, grid_dims)] : 0xffffffffu;
}

/* Whether the row at (y, z) is one of the `rows` (rows_near) of a point in cell (cy, cz). */
int row_occupied(uint rows, int4 grid_dims, int y, int z, int cy, int cz)
{
    return (rows >> ((z - cz + grid_dims.w) * (2 * grid_dims.w + 1) + y - cy + grid_dims.w)) & 1u;
}

/* Loop over the rows of cells around x that meet its support and hold particles: defines y, z,
 * g2 (squared distance from x to the row) and the row's block [start, end) for the body. */
#define FOR_EACH_SUPPORT_ROW(x, start, end)                                                        \
    float3 rel_ = (x) - grid_origin.xyz;                                                           \
    float cell_w_ = grid_origin.w, inv_w_ = 1.0f / grid_origin.w, support2_ = support * support;   \
    int cy_ = floori(rel_.y * inv_w_), cz_ = floori(rel_.z * inv_w_);                              \
    uint rows_ = rows_near(row_masks, grid_dims, inv_w_, rel_, cy_, cz_);                          \
    int z_lo_ = maxi(cz_ - grid_dims.w, 0), z_hi_ = mini(cz_ + grid_dims.w, grid_dims.z - 1);      \
    int y_lo_ = maxi(cy_ - grid_dims.w, 0), y_hi_ = mini(cy_ + grid_dims.w, grid_dims.y - 1);      \
    for (int z = z_lo_; z <= z_hi_; ++z)                                                           \
    for (int y = y_lo_; y <= y_hi_; ++y)                                                           \
    for (float g2 = gap2(rel_.y, y, cell_w_) + gap2(rel_.z, z, cell_w_);                          \
         g2 < support2_ && row_occupied(rows_, grid_dims, y, z, cy_, cz_); g2 = support2_)         \
    for (uint start, end, ok_ = row_block(cell_rows, grid_dims, inv_w_, support2_, rel_, y, z, g2, \
                                          &start, &end); ok_; ok_ = 0)

/* ---- Particle sums at a point ---------------------------------------------------------- */

/* The sorted particle arrays and grid, passed around as one argument list.
 * attr_weight: (m_i / rho_i * A_i, m_i / rho_i) per particle.
 * cell_rows: n_cells + 1 row-index entries (row_block); cell_flags: CELL_* bits per cell.
 * particle_kernel: with PER_PARTICLE_SUPPORT, each particle's own kernel as
 * (SPH_Q_PER_R / H_i, sph_sigma(H_i)) (objects of one render with different support radii);
 * `support` is then the largest, which the grid and the row clipping use.
 * importance: per-cell data importance p_i in [0, 1] (eq. 13, dilated).
 * cache_values, cache_cells, cache_dims: the interior cache (cached_sums; kernels/cache.py),
 * one-element placeholders and cache_dims 0 when it is not built.
 * row_masks: per cell, the rows of cells around it that hold particles (rows_near). */
#define PARTICLE_ARGS \
    global const float4 *pos_mass, global const float2 *attr_weight, \
    global const uchar *phase, global const uint4 *cell_rows, global const uchar *cell_flags, \
    global const float *importance, global const float2 *particle_kernel, int4 grid_dims, \
    float4 grid_origin, float support, \
    global const float4 *cache_values, global const uchar *cache_cells, int4 cache_dims, \
    global const uint *row_masks
#define PARTICLE_PASS pos_mass, attr_weight, phase, cell_rows, cell_flags, importance, \
    particle_kernel, grid_dims, grid_origin, support, cache_values, cache_cells, cache_dims, \
    row_masks

/* Stochastic particle selection (section 4): per visited row of cells, systematic sampling
 * with stride 1/p from a random start, each taken particle weighted by 1/p, so every
 * particle is read with probability p exactly and every SPH sum stays unbiased. */
typedef struct {
    float p_min, p_max;   /* p = p_min + (p_max - p_min) p_t p_i(c)   (eq. 9) */
    float p_t;            /* view-dependent ratio of the current sample (eq. 10) */
    uint item_key;        /* random key of this work-item (pixel, pass, seed) */
    uint group_key;       /* random key shared by the work-group */
    uint local_index;     /* linear index within the work-group */
    uint sample_index;    /* which SPH evaluation along the ray */
    uint accesses;        /* particles read so far */
    float last_importance;  /* p_i and p of the cell holding the last sample (debug passes) */
    float last_p;
    float scale;          /* p is multiplied by this (shadow rays from volumes, section 4.3) */
    uint last_flags;      /* CELL_* flags of the last sample's cell */
    float row_stride;     /* K: a row whose particles are read with probability p_j is visited
                             with probability min(1, K p_j) (sph_sums); 0: every row (shadow rays) */
    int use_cache;        /* cached lattice cells take their sums from the interior cache */
    uint density_only;    /* bit k: phase k's samples use its density alone (no transfer function
                             reads the attribute), so one-phase cells of k sum m_i W only */
} Sampler;

Sampler sampler_full(void)
{
    Sampler s = { 1.0f, 1.0f, 1.0f, 0u, 0u, 0u, 0u, 0u, 0.0f, 0.0f, 1.0f, 0u, 0.0f, 0, 0u };
    return s;
}

/* Selection probability of a sample in a cell of importance p_i. */
float sample_probability(const Sampler *smp, float cell_importance)
{
    return minf(1.0f, smp->scale * (smp->p_min + (smp->p_max - smp->p_min) * smp->p_t * cell_importance));
}

/* Start of the systematic sample of one row, in [0, stride): uniform for every work-item,
 * from a value shared by the work-group shifted by the item's golden-ratio offset (coherent
 * reads within a group, as the paper's shared block offset, yet different particles). */
float row_start(const Sampler *smp, uint stream, float stride)
{
    float u = rng_uniform(smp->group_key, stream) + 0.61803398875f * (float)smp->local_index;
    return (u - (float)floori(u)) * stride;
}

/* Particle i's kernel weight W at x times `weight`, and its mass in *mass (the kernel is 0
 * beyond the support, so no test is needed: a branch per read costs more than the zero terms). */
ALWAYS_INLINE float particle_weight(global const float4 *pos_mass, global const float2 *particle_kernel, uint i,
                                    float weight, float3 x, float inv_h, float sigma, float *mass)
{
    float4 pm = pos_mass[i];
    float3 d = pm.xyz - x;
#if PER_PARTICLE_SUPPORT
    float2 own = particle_kernel[i];
    inv_h = own.x;
    sigma = own.y;
#endif
    *mass = pm.w;
    return weight * sph_w_scaled(sqrt(dot3(d, d)) * inv_h, sigma);
}

/* Particle i's terms (m_i W, m_i / rho_i A_i W, m_i / rho_i W) of the sums at x, times `weight`. */
float3 particle_terms(global const float4 *pos_mass, global const float2 *attr_weight,
                             global const float2 *particle_kernel, uint i, float weight, float3 x, float inv_h,
                             float sigma)
{
    float mass;
    float w = particle_weight(pos_mass, particle_kernel, i, weight, x, inv_h, sigma, &mass);
    float2 aw = attr_weight[i];
    return (float3)(mass, aw.x, aw.y) * w;
}

/* Particle i's density term m_i W at x, times `weight`: particle_terms' first, by the same
 * operations (the sums of either agree bit for bit), without the read of attr_weight. */
float particle_density(global const float4 *pos_mass, global const float2 *particle_kernel, uint i,
                              float weight, float3 x, float inv_h, float sigma)
{
    float mass;
    float w = particle_weight(pos_mass, particle_kernel, i, weight, x, inv_h, sigma, &mass);
    return mass * w;
}

/* Adds particle i's terms to the per-phase sums, or, where every particle near x is of one
 * phase (`only` >= 0, from the cell's flags), to `one`, kept in registers (no phase read, no
 * array indexed by it). */
void add_particle(global const float4 *pos_mass, global const float2 *attr_weight, global const uchar *phase,
                         global const float2 *particle_kernel, uint i, float weight, float3 x, float inv_h,
                         float sigma, int only, float *rho, float *attr, float *vol, float3 *one)
{
    float3 c = particle_terms(pos_mass, attr_weight, particle_kernel, i, weight, x, inv_h, sigma);
    if (only >= 0) {
        *one += c;
        return;
    }
    int k = phase[i];
    rho[k] += c.x;
    attr[k] += c.y;
    vol[k] += c.z;
}

/* Per-phase density rho(tau, x) = sum m_i W (eq. 5), attribute sum
 * A(tau, x) = sum m_i / rho_i A_i W (eq. 4) and volume sum sum m_i / rho_i W (for a
 * normalised attribute A / V) over the particles near x, each read with a known probability
 * and weighted by its inverse (Horvitz-Thompson), so every sum stays unbiased; p = 1 reads
 * every particle. `only` >= 0: every particle near x is of that phase (add_particle).
 * Sampled (p < 1), the particles of the row of cells at (y, z) are read with probability
 * p_j = min(1, p ROW_GAIN a^3), a = 1 - g2 / support^2, g2 the squared distance from x to the
 * row: no particle of a row weighs more than the kernel at that distance, so rows near x,
 * which carry most of the sum and of its variance, are read (nearly) in full and the far
 * ones rarely (ROW_GAIN, kernels/constants.py, keeps the mean share of reads at p). A row is
 * visited with probability q_j = min(1, K p_j), K = the Sampler's row stride, by systematic
 * sampling over the rows (one random number per sample, q_j summed along the rows), and read
 * with stride q_j / p_j from a random start: a visit, not a read, is what a sample at low p
 * pays for. Small K: few rows, read densely (cheap, noisier); large K: more rows, sparsely. */
void sph_sums(PARTICLE_ARGS, Sampler *smp, float3 x, float p, int only, float *rho, float *attr,
                     float *vol)
{
    for (int k = 0; k < MAX_PHASES; ++k) { rho[k] = 0.0f; attr[k] = 0.0f; vol[k] = 0.0f; }
    float inv_h = SPH_Q_PER_R / support, sigma = sph_sigma(support), support2 = support * support;
    float3 one = (float3)(0.0f);
    /* one phase whose attribute nothing reads: its density alone (16 of the 24 bytes a read takes) */
    int plain = only >= 0 && ((smp->density_only >> only) & 1u);
    if (p >= 1.0f && plain) {
        float sum = 0.0f;
        FOR_EACH_SUPPORT_ROW(x, start, end) {
            smp->accesses += end - start;
            for (uint i = start; i < end; ++i)
                sum += particle_density(pos_mass, particle_kernel, i, 1.0f, x, inv_h, sigma);
        }
        rho[only] = sum;
        return;
    }
    if (p >= 1.0f) {
        FOR_EACH_SUPPORT_ROW(x, start, end) {
            smp->accesses += end - start;
            for (uint i = start; i < end; ++i)
                add_particle(pos_mass, attr_weight, phase, particle_kernel, i, 1.0f, x, inv_h, sigma, only,
                             rho, attr, vol, &one);
        }
        if (only >= 0) { rho[only] = one.x; attr[only] = one.y; vol[only] = one.z; }
        return;
    }
    float K = smp->row_stride > 0.0f ? smp->row_stride : INFINITY;      /* 0: visit every row */
    uint stream = smp->sample_index * 64u;
    float3 rel = x - grid_origin.xyz;
    float cell_w = grid_origin.w, inv_w = 1.0f / cell_w, inv_s2 = 1.0f / support2;
    int cy = floori(rel.y * inv_w), cz = floori(rel.z * inv_w), reach = grid_dims.w;
    uint rows = rows_near(row_masks, grid_dims, inv_w, rel, cy, cz);
    int z_lo = maxi(cz - reach, 0), z_hi = mini(cz + reach, grid_dims.z - 1);
    int y_lo = maxi(cy - reach, 0), y_hi = mini(cy + reach, grid_dims.y - 1);
    float visits = -rng_uniform(smp->item_key, stream);   /* systematic: visit when it passes an integer */
    float next_visit = (float)(floori(visits) + 1);      /* the next integer to pass (q_j <= 1: one per row) */
    float gy2[2 * CELLS_PER_SUPPORT + 1];                /* reach <= CELLS_PER_SUPPORT (cells only grow) */
    for (int y = y_lo; y <= y_hi; ++y) gy2[y - y_lo] = gap2(rel.y, y, cell_w);
    float pg = p * ROW_GAIN;
    for (int z = z_lo; z <= z_hi; ++z) {
        float gz = gap2(rel.z, z, cell_w);
        for (int y = y_lo; y <= y_hi; ++y) {
            float g2 = gz + gy2[y - y_lo];
            float a = 1.0f - g2 * inv_s2;
            if (a <= 0.0f) continue;                      /* the row lies beyond the support */
            float pj = minf(1.0f, pg * a * a * a);
            float qj = minf(1.0f, K * pj);
            visits += qj;
            if (visits < next_visit) continue;
            next_visit += 1.0f;
            uint start, end;
            /* after the visit's accounting: an empty row is skipped as row_block would skip it */
            if (!row_occupied(rows, grid_dims, y, z, cy, cz) ||
                !row_block(cell_rows, grid_dims, inv_w, support2, rel, y, z, g2, &start, &end)) continue;
            float stride = qj / pj, weight = 1.0f / pj;
            float count = (float)(end - start);
            float first = row_start(smp, stream + 1u + (uint)((z - z_lo) * (2 * reach + 1) + (y - y_lo)), stride);
#if SAMPLER_BIASED_WEIGHTS
            /* deliberately biased, for the tests that must catch it: |row| / taken instead of 1/p */
            float taken = first < count ? ceil((count - first) / stride) : 0.0f;
            weight = taken > 0.0f ? count / taken / qj : 0.0f;
#endif
            for (float f = first; f < count; f += stride) {
                ++smp->accesses;
                if (plain)
                    one.x += particle_density(pos_mass, particle_kernel, start + (uint)f, weight, x, inv_h, sigma);
                else
                    add_particle(pos_mass, attr_weight, phase, particle_kernel, start + (uint)f, weight, x, inv_h,
                                 sigma, only, rho, attr, vol, &one);
            }
        }
    }
    if (only >= 0) { rho[only] = one.x; attr[only] = one.y; vol[only] = one.z; }
}

/* Phase k's sums (rho_k, A_k, V_k) at x, every particle read and tested for phase k: what
 * sph_sums with p = 1 gives for k, the same terms added in the same order, without the
 * other phases' sums kept in arrays indexed by phase (the interior cache's vertices). */
float3 sph_sums_of_phase(PARTICLE_ARGS, float3 x, int k)
{
    float inv_h = SPH_Q_PER_R / support, sigma = sph_sigma(support);
    float3 sum = (float3)(0.0f);
    FOR_EACH_SUPPORT_ROW(x, start, end) {
        for (uint i = start; i < end; ++i) {
            float3 c = particle_terms(pos_mass, attr_weight, particle_kernel, i, 1.0f, x, inv_h, sigma);
            sum += (int)phase[i] == k ? c : (float3)(0.0f);
        }
    }
    return sum;
}

/* The interior cache, a deliberate approximation (RenderSettings.interior_cache;
 * kernels/cache.py): the sums of a phase at a lattice of cache_dims.xyz vertices every
 * cache_dims.w cells (RenderSettings.cache_cells) from the grid origin, where a lattice cell
 * lies in that phase's bulk (cache_cells: phase + 1, else 0). cache_lookup: the phase of x's
 * lattice cell (-1: none), the linear index of its lower corner and x's fraction in it. */
int cache_lookup(PARTICLE_ARGS, float3 x, int *corner, float3 *frac)
{
    if (cache_dims.w <= 0) return -1;             /* not built: no spacing to divide by */
    float3 u = (x - grid_origin.xyz) / (grid_origin.w * cache_dims.w);
    int cx = floori(maxf(u.x, -1.0f)), cy = floori(maxf(u.y, -1.0f)), cz = floori(maxf(u.z, -1.0f));
    int nx = cache_dims.x - 1, ny = cache_dims.y - 1, nz = cache_dims.z - 1;
    if (cx < 0 || cy < 0 || cz < 0 || cx >= nx || cy >= ny || cz >= nz) return -1;
    *corner = (cz * cache_dims.y + cy) * cache_dims.x + cx;
    *frac = u - (float3)((float)cx, (float)cy, (float)cz);
    return (int)cache_cells[(cz * ny + cy) * nx + cx] - 1;
}

int cached_phase(PARTICLE_ARGS, float3 x)
{
    int corner;
    float3 frac;
    return cache_lookup(PARTICLE_PASS, x, &corner, &frac);
}

/* Where x's lattice cell is cached for phase k: the sums of phase k at x, the trilinear
 * interpolation of its 8 corners' (no read, no noise), every other phase 0; returns 1.
 * Elsewhere 0, the sums untouched. */
int cached_sums(PARTICLE_ARGS, float3 x, int k, float *rho, float *attr, float *vol)
{
    int v;
    float3 f;
    if (k < 0 || cache_lookup(PARTICLE_PASS, x, &v, &f) != k) return 0;
    int sy = cache_dims.x, sz = cache_dims.x * cache_dims.y;
    float4 c00 = cache_values[v] * (1.0f - f.x) + cache_values[v + 1] * f.x;
    float4 c10 = cache_values[v + sy] * (1.0f - f.x) + cache_values[v + sy + 1] * f.x;
    float4 c01 = cache_values[v + sz] * (1.0f - f.x) + cache_values[v + sz + 1] * f.x;
    float4 c11 = cache_values[v + sz + sy] * (1.0f - f.x) + cache_values[v + sz + sy + 1] * f.x;
    float4 c = (c00 * (1.0f - f.y) + c10 * f.y) * (1.0f - f.z) + (c01 * (1.0f - f.y) + c11 * f.y) * f.z;
    for (int p = 0; p < MAX_PHASES; ++p) { rho[p] = 0.0f; attr[p] = 0.0f; vol[p] = 0.0f; }
    rho[k] = c.x;
    attr[k] = c.y;
    vol[k] = c.z;
    return 1;
}

/* The linear index of the cell holding x, -1 outside the grid. */
int cell_index_at(float3 x, int4 grid_dims, float4 grid_origin)
{
    int4 c = cell_coord(x, grid_origin);
    return cell_inside(c, grid_dims) ? cell_linear(c, grid_dims) : -1;
}

/* The sums at x (sph_sums) with the Sampler's probability for x's cell `cell`
 * (cell_index_at), or from the interior cache where the Sampler uses it (p is then 0: nothing
 * is read). Returns 0 when no particle can be near x (nothing is read then). */
ALWAYS_INLINE int sph_densities_in(PARTICLE_ARGS, Sampler *smp, float3 x, int cell, float *rho, float *attr,
                                   float *vol)
{
    uint flags = cell >= 0 ? cell_flags[cell] : 0u;
    if (!(flags & CELL_NEAR)) {
        for (int k = 0; k < MAX_PHASES; ++k) { rho[k] = 0.0f; attr[k] = 0.0f; vol[k] = 0.0f; }
        return 0;
    }
    smp->sample_index++;
    smp->last_flags = flags;
    smp->last_importance = importance[cell];
    if (smp->use_cache && (flags & CELL_ONE_PHASE) &&
        cached_sums(PARTICLE_PASS, x, cell_phase_of(flags), rho, attr, vol)) {
        smp->last_p = 0.0f;
        return 1;
    }
    smp->last_p = sample_probability(smp, smp->last_importance);
    sph_sums(PARTICLE_PASS, smp, x, smp->last_p, (flags & CELL_ONE_PHASE) ? cell_phase_of(flags) : -1,
             rho, attr, vol);
    return 1;
}

/* sph_densities_in for the cell that holds x. */
int sph_densities(PARTICLE_ARGS, Sampler *smp, float3 x, float *rho, float *attr, float *vol)
{
    return sph_densities_in(PARTICLE_PASS, smp, x, cell_index_at(x, grid_dims, grid_origin), rho, attr, vol);
}

/* Every particle near x read once: the per-phase sums, as sph_sums with p = 1, and the density
 * gradients grad rho(k, x) = sum m_i grad W (eq. 6) of phases ka and kb (-1: none) in *ga, *gb,
 * so a point of the interface search gives its phase, its Newton step and the surface normal
 * in one pass. */
void sph_sums_gradients(PARTICLE_ARGS, float3 x, int ka, int kb, float *rho, float *attr, float *vol,
                               float3 *ga, float3 *gb, uint *accesses)
{
    for (int k = 0; k < MAX_PHASES; ++k) { rho[k] = 0.0f; attr[k] = 0.0f; vol[k] = 0.0f; }
    float3 sum_a = (float3)(0.0f), sum_b = (float3)(0.0f);
    float inv_h = SPH_Q_PER_R / support, sigma = sph_sigma(support);
    FOR_EACH_SUPPORT_ROW(x, start, end) {
        *accesses += end - start;
        /* no branch per particle: half of those read lie beyond the support, where the
         * kernel and its gradient are 0, and an unpredictable test costs more than the sums */
        for (uint i = start; i < end; ++i) {
            float4 pm = pos_mass[i];
            float3 d = x - pm.xyz;
#if PER_PARTICLE_SUPPORT
            float2 own = particle_kernel[i];
            inv_h = own.x;
            sigma = own.y;
#endif
            float r = sqrt(dot3(d, d));
            float q = r * inv_h;
            float w = sph_w_scaled(q, sigma);
            float2 aw = attr_weight[i];
            int k = phase[i];
            rho[k] += pm.w * w;
            attr[k] += aw.x * w;
            vol[k] += aw.y * w;
            float3 g = (pm.w * sph_grad_factor(q, r, sigma, inv_h)) * d;
            sum_a += k == ka ? g : (float3)(0.0f);
            sum_b += k == kb ? g : (float3)(0.0f);
        }
    }
    *ga = sum_a;
    *gb = sum_b;
}

/* Gradient of the density of one phase, grad rho(tau, x), every particle read (counted into
 * *accesses). */
float3 sph_density_gradient(PARTICLE_ARGS, float3 x, int tau, uint *accesses)
{
    float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
    float3 g, unused;
    sph_sums_gradients(PARTICLE_PASS, x, tau, -1, rho, attr, vol, &g, &unused, accesses);
    return g;
}

/* Phase of highest density (eq. 7); -1 where every density is zero (empty space). */
int dominant_phase(const float *rho, float *rho_max)
{
    int best = -1;
    float best_rho = 0.0f;
    for (int k = 0; k < MAX_PHASES; ++k)
        if (rho[k] > best_rho) { best_rho = rho[k]; best = k; }
    *rho_max = best_rho;
    return best;
}

/* Henyey-Greenstein phase function, normalised over the sphere; cos_theta is the cosine
 * between the light's travel direction and the scattered direction. */
float henyey_greenstein(float cos_theta, float g)
{
    float d = 1.0f + g * g - 2.0f * g * cos_theta;
    return (1.0f - g * g) / (4.0f * PI_F * d * sqrt(d));
}

/* ---- Rays ------------------------------------------------------------------------------- */

/* Entry and exit distances of a ray through an axis-aligned box; t0 > t1 means a miss. */
float2 ray_box(float3 o, float3 d, float3 lo, float3 hi)
{
    float3 inv = 1.0f / d;
    float3 a = (lo - o) * inv;
    float3 b = (hi - o) * inv;
    float3 tmin = fmin(a, b);
    float3 tmax = fmax(a, b);
    float t0 = fmax(fmax(tmin.x, tmin.y), tmin.z);
    float t1 = fmin(fmin(tmax.x, tmax.y), tmax.z);
    return (float2)(t0, t1);
}
