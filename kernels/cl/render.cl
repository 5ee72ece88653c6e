/* Ray marching of the SPH volume: emission-absorption, front to back, one work-item per pixel.
 *
 * Camera (world space): cam_origin.xyz and cam_origin.w = 1 for orthographic;
 * frame_corner + u * frame_u + v * frame_v (u, v in [0, 1]) is the image plane point of a pixel;
 * cam_forward the viewing direction; clip = (clip start, clip end) as depths along cam_forward.
 * world_to_local: three rows of the affine map into the particles' local space. The ray is
 * marched in local space with the parameter t kept in world units, so optical depth is
 * integrated over world length whatever the object's scale.
 *
 * Materials: two float4 per phase:
 *   [0] = (emission colour r, g, b, emission strength)
 *   [1] = (absorption, visible, 0, 0)
 * Volume coefficients are per unit density: sigma = absorption * rho, q = colour * strength * rho.
 */

#define CAMERA_ARGS float4 cam_origin, float4 frame_corner, float4 frame_u, float4 frame_v, \
    float4 cam_forward, float4 clip, float4 m0, float4 m1, float4 m2
#define CAMERA_PASS cam_origin, frame_corner, frame_u, frame_v, cam_forward, clip, m0, m1, m2

/* Ray of pixel (px, py) of a full_w x full_h frame, in local space: origin, direction (world
 * length per unit t), and the t range between the clip planes. */
inline void camera_ray(CAMERA_ARGS, int px, int py, int full_w, int full_h,
                       float3 *o_local, float3 *d_local, float2 *t_range)
{
    float3 fwd = normalize(cam_forward.xyz);
    float3 p = frame_corner.xyz + ((px + 0.5f) / full_w) * frame_u.xyz + ((py + 0.5f) / full_h) * frame_v.xyz;
    float3 o, d;
    float t0, t1;
    if (cam_origin.w > 0.5f) {
        /* orthographic: parallel rays from the camera plane */
        o = p - dot(p - cam_origin.xyz, fwd) * fwd;
        d = fwd;
        t0 = clip.x; t1 = clip.y;
    } else {
        o = cam_origin.xyz;
        d = normalize(p - o);
        float c = dot(d, fwd);
        t0 = clip.x / c; t1 = clip.y / c;
    }
    *o_local = (float3)(dot(m0.xyz, o) + m0.w, dot(m1.xyz, o) + m1.w, dot(m2.xyz, o) + m2.w);
    *d_local = (float3)(dot(m0.xyz, d), dot(m1.xyz, d), dot(m2.xyz, d));
    *t_range = (float2)(t0, t1);
}

/* Clip a ray's t range to the particles' box (local); returns 0 on a miss. */
inline int clip_to_box(float3 o, float3 d, float4 box_lo, float4 box_hi, float2 *t)
{
    float2 b = ray_box(o, d, box_lo.xyz, box_hi.xyz);
    float t0 = fmax(b.x, t->x), t1 = fmin(b.y, t->y);
    *t = (float2)(t0, t1);
    return t0 < t1;
}

typedef struct {
    int phase;          /* -1: empty */
    float sigma;        /* extinction per world length */
    float3 q;           /* emitted radiance per world length */
} VolumeSample;

inline VolumeSample volume_sample(PARTICLE_ARGS, global const float4 *materials, Sampler *smp, float3 x)
{
    float rho[MAX_PHASES], attr[MAX_PHASES], rho_max;
    VolumeSample s = { -1, 0.0f, (float3)(0.0f) };
    if (!sph_densities(PARTICLE_PASS, smp, x, rho, attr)) return s;
    s.phase = dominant_phase(rho, &rho_max);
    if (s.phase < 0) return s;
    float4 m_emit = materials[2 * s.phase];
    float4 m_abs = materials[2 * s.phase + 1];
    if (m_abs.y < 0.5f) return s;   /* invisible phase: occupies space, adds nothing */
    s.sigma = m_abs.x * rho_max;
    s.q = m_emit.xyz * (m_emit.w * rho_max);
    return s;
}

/* Composite a segment of constant extinction and emission (exact solution of eq. 1-2).
 * Returns the segment's share of the pixel's opacity, T_before (1 - exp(-tau)). */
inline float composite(float sigma, float3 q, float len, float3 *radiance, float *transmittance)
{
    float tau = sigma * len;
    float a = exp(-tau);
    float3 seg = (tau > 1e-6f) ? q * ((1.0f - a) / sigma) : q * len;
    *radiance += *transmittance * seg;
    float share = *transmittance * (1.0f - a);
    *transmittance *= a;
    return share;
}

/* A Sampler for pixel (px, py): keys from (pixel, pass, seed) and from the work-group. */
inline Sampler pixel_sampler(float2 p_range, int px, int py, int full_w, uint pass_index, uint seed)
{
    Sampler s = sampler_full();
    s.p_min = p_range.x;
    s.p_max = p_range.y;
    s.item_key = rng_key((uint)(py * full_w + px), pass_index, seed);
    /* the group is named by the frame pixel of its first work-item, so strips differ */
    int gx = px - (int)get_local_id(0), gy = py - (int)get_local_id(1);
    s.group_key = rng_key((uint)(gy * full_w + gx) ^ 0x68bc21ebU, pass_index, seed ^ 0x2545f491U);
    s.local_index = (uint)(get_local_id(1) * get_local_size(0) + get_local_id(0));
    return s;
}

/* One pass over a region of pixels, added into accum (rgb = radiance, a = transmittance).
 * p_range = (p_min, p_max) of the stochastic selection; (1, 1) reads every particle.
 * accesses[pixel] receives the number of particles read; debug[pixel] the importance p_i and
 * the selection probability p of the samples, averaged with the weight each sample has in
 * the pixel (its share of the opacity): what the paper's Figure 6 shows. */
kernel void render_pass(PARTICLE_ARGS, float4 box_lo, float4 box_hi, CAMERA_ARGS,
                        global const float4 *materials, float step_local, uint seed, uint pass_index,
                        float min_transmittance, float2 p_range, int4 region, int2 full_size,
                        global float4 *accum, global uint *accesses, global float2 *debug)
{
    int lx = get_global_id(0), ly = get_global_id(1);
    if (lx >= region.z || ly >= region.w) return;
    int px = region.x + lx, py = region.y + ly;
    Sampler smp = pixel_sampler(p_range, px, py, full_size.x, pass_index, seed);

    float3 o, d;
    float2 t;
    camera_ray(CAMERA_PASS, px, py, full_size.x, full_size.y, &o, &d, &t);
    float3 radiance = (float3)(0.0f);
    float transmittance = 1.0f;
    float3 debug_sum = (float3)(0.0f);                /* weighted p_i, weighted p, weights */

    if (clip_to_box(o, d, box_lo, box_hi, &t)) {
        float dt = step_local / length(d);            /* world length of one local step */
        uint key = rng_key((uint)(py * full_size.x + px), pass_index, seed);
        float t_prev = t.x;
        VolumeSample prev = { -1, 0.0f, (float3)(0.0f) };
        /* first sample at a random offset, so banding turns into noise */
        float jitter = rng_uniform(key, 0);
        for (int step = 0;; ++step) {
            float ti = t.x + (step + jitter) * dt;
            if (ti >= t.y) break;
            float opacity = 1.0f - transmittance;
            smp.p_t = 1.0f - opacity * opacity;                 /* eq. 10 */
            VolumeSample cur = volume_sample(PARTICLE_PASS, materials, &smp, o + ti * d);
            float len = ti - t_prev;
            float share;
            if (cur.phase == prev.phase) {
                /* homogeneous segment: trapezoid average of the two ends */
                share = composite(0.5f * (prev.sigma + cur.sigma), 0.5f * (prev.q + cur.q), len,
                                  &radiance, &transmittance);
            } else {
                /* phase change: old phase up to the midpoint, new phase after it */
                share = composite(prev.sigma, prev.q, 0.5f * len, &radiance, &transmittance);
                share += composite(cur.sigma, cur.q, 0.5f * len, &radiance, &transmittance);
            }
            if (cur.phase >= 0)
                debug_sum += share * (float3)(smp.last_importance, smp.last_p, 1.0f);
            prev = cur;
            t_prev = ti;
            if (transmittance < min_transmittance) break;   /* early ray termination */
        }
    }
    int idx = ly * region.z + lx;
    accum[idx] += (float4)(radiance, transmittance);
    accesses[idx] = smp.accesses;
    debug[idx] = debug_sum.z > 0.0f ? debug_sum.xy / debug_sum.z : (float2)(0.0f);
}

/* Column density: integral of rho (all phases, or one) along each camera ray between the
 * clip planes, by the midpoint rule at a jittered offset. */
kernel void column_density(PARTICLE_ARGS, float4 box_lo, float4 box_hi, CAMERA_ARGS,
                           float step_local, uint seed, uint pass_index, float2 p_range, int only_phase,
                           int4 region, int2 full_size, global float *out)
{
    int lx = get_global_id(0), ly = get_global_id(1);
    if (lx >= region.z || ly >= region.w) return;
    int px = region.x + lx, py = region.y + ly;
    Sampler smp = pixel_sampler(p_range, px, py, full_size.x, pass_index, seed);   /* p_t = 1 */
    float3 o, d;
    float2 t;
    camera_ray(CAMERA_PASS, px, py, full_size.x, full_size.y, &o, &d, &t);
    float sum = 0.0f;
    if (clip_to_box(o, d, box_lo, box_hi, &t)) {
        float dt = step_local / length(d);
        uint key = rng_key((uint)(py * full_size.x + px), 0, seed);
        float rho[MAX_PHASES], attr[MAX_PHASES];
        float jitter = rng_uniform(key, 0);
        for (int step = 0;; ++step) {
            float ti = t.x + (step + jitter) * dt;
            if (ti >= t.y) break;
            if (!sph_densities(PARTICLE_PASS, &smp, o + ti * d, rho, attr)) continue;
            float r = 0.0f;
            if (only_phase >= 0) r = rho[only_phase];
            else for (int k = 0; k < MAX_PHASES; ++k) r += rho[k];
            sum += r * dt;
        }
    }
    out[ly * region.z + lx] = sum;
}

/* Densities, attribute sums and density gradients at arbitrary points (local space); the
 * sums (not the gradients) sampled with p_range, p_t = 1, keyed by (point, pass, seed). */
kernel void evaluate_points(PARTICLE_ARGS, global const float4 *points, uint n_points,
                            float2 p_range, uint seed, uint pass_index,
                            global float *rho_out, global float *attr_out, global float4 *grad_out)
{
    uint q = get_global_id(0);
    if (q >= n_points) return;
    float3 x = points[q].xyz;
    float rho[MAX_PHASES], attr[MAX_PHASES];
    Sampler smp = pixel_sampler(p_range, (int)q, 0, 1, pass_index, seed);
    sph_densities(PARTICLE_PASS, &smp, x, rho, attr);
    for (int k = 0; k < MAX_PHASES; ++k) {
        rho_out[q * MAX_PHASES + k] = rho[k];
        attr_out[q * MAX_PHASES + k] = attr[k];
        grad_out[q * MAX_PHASES + k] = (float4)(sph_density_gradient(PARTICLE_PASS, x, k), 0.0f);
    }
}

/* For tests: the blocks cell_block picks for one cell of `count` particles, one per
 * work-item and pass: (offset, take) for pass = get_global_id(1). */
kernel void probe_cell_blocks(float2 p_range, float p_t, float cell_importance, uint count, uint seed,
                              global uint2 *out)
{
    int item = get_global_id(0), pass_index = get_global_id(1);
    Sampler smp = pixel_sampler(p_range, item, 0, get_global_size(0), (uint)pass_index, seed);
    smp.p_t = p_t;
    uint offset;
    float weight;
    uint take = cell_block(&smp, cell_importance, count, 0u, &offset, &weight);
    out[pass_index * get_global_size(0) + item] = (uint2)(offset, take);
}
