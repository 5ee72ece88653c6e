/* Ray marching of the SPH volume, front to back, one work-item per pixel, with the paper's
 * multi-material segment shading (section 3.3, Figure 1): homogeneous segments are volume
 * (pre-integrated where a transfer function applies); a segment whose ends lie in different
 * phases is split at the interface x_s (find_interface): volume of the old phase, a Blinn-Phong
 * surface of the new phase at x_s (normal -grad rho of the new phase, eq. 8), volume of the
 * new phase. Entering a phase from empty space (a free surface) is an interface too.
 *
 * Camera (world space): cam_origin.xyz and cam_origin.w its kind (constants.py CAMERA_*: 0
 * perspective, 1 orthographic, 2-4 panoramic, whose projection's parameters are `panorama`,
 * kernels/scene.py Camera.panorama, frame_u and frame_v then the camera's right and up);
 * cam_origin + frame_corner + u * frame_u + v * frame_v (u, v in [0, 1]) is the image plane point of a
 * pixel: the corner is sent relative to the camera (Camera.cl_values), so a camera far from the world
 * origin keeps its pixels' directions (the frame lies ~1 unit from the eye, below float precision of
 * an eye at 1e7);
 * cam_forward the viewing direction; clip = (clip start, clip end) as depths along cam_forward.
 * Depth of field (kernels/scene.py Lens): lens = (aperture radius, focus distance, 1 / aperture
 * ratio, 0), aperture = (blades, rotation); a radius of 0 is a pinhole.
 * m0..m2: three rows of the affine map world -> particles' local space. The ray is marched in
 * local space with the parameter t kept in world units, so optical depth is integrated over
 * world length whatever the object's scale.
 *
 * Materials: MATERIAL_STRIDE float4 per phase, read only through the MAT_<NAME>(k) accessors
 * that kernels/material.py generates from its one table (the layout lives there). The free
 * surface is the iso-surface MAT_FREE_SURFACE_DENSITY, not the kernels' outer edge.
 * Volume coefficients are per unit density: sigma = (absorption + scattering) * rho,
 * q = colour * strength * rho, both times the transfer function's opacity where it drives it.
 * Transfer functions: TF_SIZE float4 per phase over the normalised attribute t in [0, 1].
 * Pre-integration: PI_SIZE x PI_SIZE float4 per phase (kernels/transfer.py).
 * Lights: LIGHT_STRIDE float4 each (kernels/scene.py pack_lights): (LIGHT_SUN / _POINT / _SPOT /
 * _AREA, rgb * strength), (direction or position, size), a Spot's (axis, cos half cone), (1 / blend
 * width), an Area's (U, round), (V, 1 / tan(spread / 2)), and at LIGHT_SHADOW_ROW (casts shadows).
 */
#define CAMERA_ARGS float4 cam_origin, float4 frame_corner, float4 frame_u, float4 frame_v, \
    float4 cam_forward, float4 clip, float filter_width, float4 lens, float2 aperture, float4 panorama, \
    float4 m0, float4 m1, float4 m2
#define CAMERA_PASS cam_origin, frame_corner, frame_u, frame_v, cam_forward, clip, filter_width, lens, aperture, \
    panorama, m0, m1, m2

/* RENDER_PASSES 1 builds the variant that also writes the compositor passes (kernels/passes.py:
 * PASS_LAYOUT gives each one's offset AUX_<NAME> in the AUX_STRIDE floats of a pixel); 0, the
 * default, compiles every pass statement away, so renders without passes cost nothing extra. */
#ifndef RENDER_PASSES
#define RENDER_PASSES 0
#endif

/* What a ray has gathered so far: radiance and transmittance (the Combined pass) and, with
 * RENDER_PASSES, per piece of the ray with its share of the opacity (T_before (1 - exp(-tau))):
 * the light passes (radiance = emission + scattered + surface), the opacity-weighted albedo
 * and denoising normal (Cycles' camera space: x right, y up, z forward), the opacity of each
 * phase, and where the opacity 1 - T first reaches 0.5 (ray parameter, phase, surface normal). */
typedef struct {
    float3 radiance;
    float transmittance;
#if RENDER_PASSES
    float3 emission, scattered, surface, albedo, denoise_normal, depth_normal;
    float matte[MAX_PHASES];
    float depth_t;        /* -1 until the opacity reaches 0.5 */
    int depth_phase;
#endif
} RayState;

/* Offset from a pixel's centre, in pixels, of a sample of the tent filter of total width
 * `width` along one axis, from a uniform u in [0, 1) by inverting the tent's distribution. */
float tent_offset(float u, float width)
{
    float v = 2.0f * u - 1.0f;
    return 0.5f * width * (v < 0.0f ? sqrt(1.0f + v) - 1.0f : 1.0f - sqrt(1.0f - v));
}

/* ---- Low-discrepancy sequences across passes ---------------------------------------------
 * A pixel's filter offset in pass k is the k-th point of the 2-D Sobol sequence (a (0, 2)-
 * sequence: any 2^m first points put one point in every elementary interval, each axis's
 * 1/2^m strata included), Owen-scrambled per pixel (Burley's hash-based nested uniform
 * scramble: a random point inside each stratum, so a smooth integrand converges like
 * N^-1.5) and then digitally shifted by per-pixel random bits (XOR: exactly uniform in every
 * pass whatever the hash, and keeps the strata). The march jitter is the k-th point of the
 * golden-ratio sequence, rotated per pixel (Cranley-Patterson). The scrambles depend on the
 * pixel and seed only: in every pass each value is uniform over seeds (every estimator stays
 * unbiased), and across a pixel's passes the points are stratified, so edges converge faster
 * than 1/sqrt(passes). 32-bit integers throughout (no float error growing with k); mirrored
 * bit for bit by kernels/scene.py. */
uint rotation_bits(uint pixel, uint seed, uint stream)
{
    uint key = rng_key(pixel, LD_ROTATION_PASS, seed);
    return hash_u32(key + 0x9e3779b9U * (stream + 1U));
}

float bits_uniform(uint bits)
{
    return (float)(bits >> 8) * (1.0f / 16777216.0f);
}

uint reverse_bits(uint i)
{
    i = (i << 16) | (i >> 16);
    i = ((i & 0x00ff00ffU) << 8) | ((i & 0xff00ff00U) >> 8);
    i = ((i & 0x0f0f0f0fU) << 4) | ((i & 0xf0f0f0f0U) >> 4);
    i = ((i & 0x33333333U) << 2) | ((i & 0xccccccccU) >> 2);
    return ((i & 0x55555555U) << 1) | ((i & 0xaaaaaaaaU) >> 1);
}

/* Laine-Karras style permutation of bit-reversed values (Burley 2020): each bit flipped by a
 * hash of the bits below it, the nested uniform scramble of the reversed order */
uint owen_reversed(uint x, uint seed)
{
    x += seed;
    x ^= x * 0x6c50b47cU;
    x ^= x * 0xb82f1e52U;
    x ^= x * 0xc7afe638U;
    x ^= x * 0x8d22f6e6U;
    return x;
}

/* An Owen-scrambled, digitally shifted Sobol coordinate from its 32 bits */
uint scrambled(uint sobol_bits, uint pixel, uint seed, uint stream)
{
    uint bits = rotation_bits(pixel, seed, stream);
    return reverse_bits(owen_reversed(reverse_bits(sobol_bits), hash_u32(bits ^ 0x5bd1e995U))) ^ bits;
}

/* Sobol's second dimension (the first is the van der Corput sequence, the index's bits
 * reversed; direction numbers v_{j+1} = v_j ^ v_j >> 1, Pascal's triangle mod 2): bit k from
 * the top is the XOR of the index's bits j whose binary digits hold k's (Lucas), a superset
 * sum over the bit positions, five shift-XOR steps on the reversed index instead of a loop
 * over its bits (a shuffled index has all 32) */
uint sobol_y(uint i)
{
    uint x = reverse_bits(i);
    x ^= (x << 1) & 0xaaaaaaaaU;
    x ^= (x << 2) & 0xccccccccU;
    x ^= (x << 4) & 0xf0f0f0f0U;
    x ^= (x << 8) & 0xff00ff00U;
    x ^= (x << 16) & 0xffff0000U;
    return x;
}

/* INDEPENDENT_PASSES 1 (a variant the benchmarks and a test build, benchmarks/bench_clean.py):
 * every pass draws its filter offset, jitter, lens point and Area lamps' points independently,
 * as before the sequences, to compare with */
#ifndef INDEPENDENT_PASSES
#define INDEPENDENT_PASSES 0
#endif

/* The pixel filter's two uniforms of a pass */
float2 filter_uniforms(uint pixel, uint pass_index, uint seed)
{
#if INDEPENDENT_PASSES
    uint key = rng_key(pixel, pass_index, seed);
    return (float2)(rng_uniform(key, RNG_STREAM_PIXEL_X), rng_uniform(key, RNG_STREAM_PIXEL_Y));
#endif
    return (float2)(bits_uniform(scrambled(reverse_bits(pass_index), pixel, seed, RNG_STREAM_PIXEL_X)),
                    bits_uniform(scrambled(sobol_y(pass_index), pixel, seed, RNG_STREAM_PIXEL_Y)));
}

/* The march's jitter of a pass, in [0, 1) steps */
float step_jitter(uint pixel, uint pass_index, uint seed)
{
#if INDEPENDENT_PASSES
    return rng_uniform(rng_key(pixel, pass_index, seed), RNG_STREAM_STEP);
#endif
    return bits_uniform(rotation_bits(pixel, seed, RNG_STREAM_STEP) + pass_index * LD_ALPHA_STEP);
}

/* Two uniforms of a pass from streams (x, y, index) of a pixel: the Sobol point of the pass
 * index shuffled per pixel (a nested scramble of the index's bits, Burley 2020: the first 2^m
 * passes take one aligned block of 2^m points, a (0, m, 2)-net, paired with the filter's
 * points in another order), then scrambled and shifted per pixel as the filter's; the
 * INDEPENDENT_PASSES variant draws them independently. For the lens (lens_uniforms) and the
 * lamps' sampled points (lamp_uniforms). */
float2 shuffled_sobol(uint pixel, uint pass_index, uint seed, uint stream_x, uint stream_y,
                             uint stream_index)
{
#if INDEPENDENT_PASSES
    uint key = rng_key(pixel, pass_index, seed);
    return (float2)(rng_uniform(key, stream_x), rng_uniform(key, stream_y));
#endif
    uint shuffle = hash_u32(rotation_bits(pixel, seed, stream_index));
    uint index = reverse_bits(owen_reversed(reverse_bits(pass_index), shuffle));
    return (float2)(bits_uniform(scrambled(reverse_bits(index), pixel, seed, stream_x)),
                    bits_uniform(scrambled(sobol_y(index), pixel, seed, stream_y)));
}

/* The lens point's two uniforms of a pass */
float2 lens_uniforms(uint pixel, uint pass_index, uint seed)
{
    return shuffled_sobol(pixel, pass_index, seed, RNG_STREAM_LENS_X, RNG_STREAM_LENS_Y, RNG_STREAM_LENS_INDEX);
}

/* A point of the unit disc from uniforms u in [0, 1)^2, uniform over its area (the concentric
 * map of Shirley and Chiu: it keeps the strata of u) */
float2 concentric_disc(float2 u)
{
    float a = 2.0f * u.x - 1.0f, b = 2.0f * u.y - 1.0f;
    float r, phi;
    if (fabs(a) > fabs(b)) { r = a; phi = 0.25f * M_PI_F * b / a; }
    else if (b != 0.0f) { r = b; phi = 0.5f * M_PI_F - 0.25f * M_PI_F * a / b; }
    else { r = 0.0f; phi = 0.0f; }
    return (float2)(r * cos(phi), r * sin(phi));
}

/* A point of the unit aperture (x right, y up) from uniforms u, uniform over its area: the
 * disc (concentric_disc), or with 3 or more
 * blades the regular polygon inscribed in it, a flat side facing the direction aperture.y,
 * one triangle per side; x then scaled by lens.z (1 / Aperture Ratio: anamorphic bokeh). */
float2 aperture_point(float2 u, float4 lens, float2 aperture)
{
    float x, y;
    if (aperture.x >= 3.0f) {
        float n = aperture.x;
        float side = fmin(floor(u.x * n), n - 1.0f);
        float radial = sqrt(u.x * n - side), along = u.y;
        float first = aperture.y + (2.0f * side - 1.0f) * M_PI_F / n, second = first + 2.0f * M_PI_F / n;
        x = radial * ((1.0f - along) * cos(first) + along * cos(second));
        y = radial * ((1.0f - along) * sin(first) + along * sin(second));
    } else {
        float2 d = concentric_disc(u);
        x = d.x;
        y = d.y;
    }
    return (float2)(x * lens.z, y);
}

/* The camera-space direction (x right, y up, -z the view) of image point (u, v) in [0, 1]^2
 * of a panoramic camera of kind `kind`, as Cycles maps it; 0 outside a fisheye's circle.
 * Equirectangular: p = (longitude min, range, latitude min, range), longitude growing to the
 * right; fisheye equidistant: p.x = half the field of view, the unit circle stretched over
 * the frame, the angle from the view growing with the radius; equisolid: p = (focal length,
 * half the field of view, sensor width, height) in mm, angle 2 asin(r / (2 focal length)). */
/* Whether the camera of CAMERA_ARGS' cam_origin is panoramic (its kind above orthographic) */
int panoramic(float4 cam_origin)
{
    return cam_origin.w > CAMERA_ORTHOGRAPHIC + 0.5f;
}

float3 panorama_direction(float kind, float4 p, float u, float v)
{
    if (kind < CAMERA_FISHEYE_EQUIDISTANT - 0.5f) {
        float lon = p.x + p.y * u, lat = p.z + p.w * v;
        return (float3)(cos(lat) * sin(lon), sin(lat), -cos(lat) * cos(lon));
    }
    float x, y, theta;
    if (kind < CAMERA_FISHEYE_EQUISOLID - 0.5f) {
        x = 2.0f * u - 1.0f;
        y = 2.0f * v - 1.0f;
        float r = sqrt(x * x + y * y);
        if (r > 1.0f) return (float3)(0.0f);
        theta = r * p.x;
    } else {
        x = (u - 0.5f) * p.z;
        y = (v - 0.5f) * p.w;
        float s = sqrt(x * x + y * y) / (2.0f * p.x);
        if (s >= 1.0f) return (float3)(0.0f);
        theta = 2.0f * asin(s);
        if (theta > p.y) return (float3)(0.0f);
    }
    float r = sqrt(x * x + y * y);
    float k = r > 0.0f ? sin(theta) / r : 0.0f;
    return (float3)(k * x, k * y, -cos(theta));
}

/* Ray of pixel (px, py) of a full_w x full_h frame, in local space: origin, direction (world
 * length per unit t), and the t range between the clip planes. The ray passes through the
 * pixel at an offset drawn from the pixel filter (the film's Filter Size filter_width, in
 * pixels; 0: the centre): a tent FILTER_TENT_WIDTH x filter_width wide, as spread as Cycles'
 * Blackman-Harris filter of that size, each axis through the tent's inverse distribution from
 * the pass's point of the pixel's shifted Sobol sequence, so the passes' mean is the antialiased
 * image (sampled stratified), and every compositor pass sees the same rays. */
void camera_ray(CAMERA_ARGS, int px, int py, int full_w, int full_h, uint pass_index, uint seed,
                       float3 *o_local, float3 *d_local, float2 *t_range, float3 *o_world, float3 *d_world)
{
    float3 fwd = normalize(cam_forward.xyz);
    float tent = FILTER_TENT_WIDTH * filter_width;
    uint pixel = (uint)(py * full_w + px);
    float2 u = filter_uniforms(pixel, pass_index, seed);
    float sx = px + 0.5f + tent_offset(u.x, tent);
    float sy = py + 0.5f + tent_offset(u.y, tent);
    float3 p = frame_corner.xyz + (sx / full_w) * frame_u.xyz + (sy / full_h) * frame_v.xyz;  /* from the eye */
    float3 o, d;
    float t0, t1;
    if (panoramic(cam_origin)) {
        /* panoramic: the direction of image point (sx, sy) as Cycles maps it, clip distances
         * along the ray; outside a fisheye's circle no ray (an empty range) */
        float3 seen = panorama_direction(cam_origin.w, panorama, sx / full_w, sy / full_h);
        int none = dot(seen, seen) == 0.0f;
        o = cam_origin.xyz;
        d = none ? fwd : seen.x * normalize(frame_u.xyz) + seen.y * normalize(frame_v.xyz) - seen.z * fwd;
        t0 = clip.x;
        t1 = none ? clip.x : clip.y;
    } else if (cam_origin.w > 0.5f) {
        /* orthographic: parallel rays from the camera plane */
        o = cam_origin.xyz + (p - dot(p, fwd) * fwd);
        d = fwd;
        t0 = clip.x; t1 = clip.y;
    } else {
        o = cam_origin.xyz;
        d = normalize(p);
        float c = dot(d, fwd);
        t0 = clip.x / c; t1 = clip.y / c;
    }
    if (lens.x > 0.0f && panoramic(cam_origin)) {
        /* depth of field of a panoramic camera, as Cycles': the focus lies lens.y along the
         * ray, the aperture across the ray (its x the camera's right made perpendicular to
         * the ray), clip distances still along it */
        float2 a = lens.x * aperture_point(lens_uniforms(pixel, pass_index, seed), lens, aperture);
        float3 right = normalize(frame_u.xyz), across = right - dot(right, d) * d;
        if (dot(across, across) < 1e-12f) across = normalize(frame_v.xyz) - dot(normalize(frame_v.xyz), d) * d;
        across = normalize(across);
        float3 focus = o + d * lens.y;
        o += a.x * across + a.y * cross(across, d);
        d = normalize(focus - o);
    } else if (lens.x > 0.0f) {
        /* depth of field: from the pass's point of the aperture, in the camera's plane, to
         * where the pinhole ray meets the plane of focus (lens.y along the view) */
        float2 a = lens.x * aperture_point(lens_uniforms(pixel, pass_index, seed), lens, aperture);
        float3 focus = o + d * (lens.y / dot(d, fwd));
        o += a.x * normalize(frame_u.xyz) + a.y * normalize(frame_v.xyz);
        d = normalize(focus - o);
        float c = dot(d, fwd);
        t0 = clip.x / c; t1 = clip.y / c;
    }
    *o_local = (float3)(dot(m0.xyz, o) + m0.w, dot(m1.xyz, o) + m1.w, dot(m2.xyz, o) + m2.w);
    *d_local = (float3)(dot(m0.xyz, d), dot(m1.xyz, d), dot(m2.xyz, d));
    *t_range = (float2)(t0, t1);
    *o_world = o;
    *d_world = d;
}

/* Whether a ray of pixel (px, py) may meet a box (the particles' or the meshes'): whether
 * the pixel filter's footprint, the square `reach` pixels around the pixel's centre that its
 * rays pass through (camera_ray), meets every half-plane a x + b y + c >= 0 of `footprint`,
 * (a, b, c, |a| + |b|) each (FOOTPRINT_LINES of them, kernels/scene.py footprint_lines: a
 * box's outline on the screen, a margin beyond it).
 * A pixel outside misses whatever its filter offset, known without its ray: three pixels in
 * four of the public set's default framing, whose camera ray and sampler keys took about a
 * twentieth of its Reference frame. */
int footprint_meets(global const float4 *footprint, int px, int py, float reach)
{
    float cx = (float)px + 0.5f, cy = (float)py + 0.5f;
    int meets = 1;
    for (int i = 0; i < FOOTPRINT_LINES; ++i) {
        float4 l = footprint[i];
        meets &= l.x * cx + l.y * cy + l.z + reach * l.w >= 0.0f;
    }
    return meets;
}

/* Clip a ray's t range to the particles' box (local); returns 0 on a miss. */
int clip_to_box(float3 o, float3 d, float4 box_lo, float4 box_hi, float2 *t)
{
    float2 b = ray_box(o, d, box_lo.xyz, box_hi.xyz);
    float t0 = fmax(b.x, t->x), t1 = fmin(b.y, t->y);
    *t = (float2)(t0, t1);
    return t0 < t1;
}

/* Everything the shading needs to know about one sample point. */
typedef struct {
    int phase;          /* phase for interfaces; -1: empty, or below the free-surface density */
    int material;       /* dominant phase, whose material shades the volume; -1: no particles */
    float rho;          /* density of that phase */
    float t;            /* its normalised attribute (transfer function coordinate) */
    float sigma;        /* extinction per world length */
    float3 q;           /* emitted radiance per world length */
    float scatter;      /* scattering coefficient per world length */
    float3 s_in;        /* in-scattered radiance per world length (single scattering) */
    int exact;          /* 1: the densities are not sampled (every particle read, or cached) */
    int next;           /* with exact: the phase of second highest density, -1 if none has any */
    float rho_next;     /* its density */
#if RENDER_PASSES
    float3 colour;      /* volume colour clamped to [0, 1] (the Denoising Albedo of a volume) */
#endif
} VolumeSample;


/* Linear interpolation in a phase's transfer function. */
float4 tf_lookup(global const float4 *tf, int phase, float t)
{
    float x = clamp(t, 0.0f, 1.0f) * (TF_SIZE - 1);
    int i = min((int)x, TF_SIZE - 2);
    float f = x - i;
    global const float4 *row = tf + phase * TF_SIZE;
    return row[i] * (1.0f - f) + row[i + 1] * f;
}

/* Bilinear interpolation in a phase's pre-integration table. */
float4 preintegrated(global const float4 *pi, int phase, float t_front, float t_back)
{
    float x = clamp(t_front, 0.0f, 1.0f) * (PI_SIZE - 1), y = clamp(t_back, 0.0f, 1.0f) * (PI_SIZE - 1);
    int i = min((int)x, PI_SIZE - 2), j = min((int)y, PI_SIZE - 2);
    float fx = x - i, fy = y - j;
    global const float4 *tab = pi + phase * PI_SIZE * PI_SIZE;
    float4 a = tab[i * PI_SIZE + j] * (1.0f - fy) + tab[i * PI_SIZE + j + 1] * fy;
    float4 b = tab[(i + 1) * PI_SIZE + j] * (1.0f - fy) + tab[(i + 1) * PI_SIZE + j + 1] * fy;
    return a * (1.0f - fx) + b * fx;
}

/* A phase drawn as a volume only (no surface): its free surface is no interface. */
int surfaceless(global const float4 *materials, int k)
{
    return k >= 0 && MAT_SURFACE_OPACITY(k) <= 0.0f;
}

/* Phase label of a sample whose densities are rho, k its dominant phase: k at or above the
 * phase's free-surface density, else -1 (outside). A phase without a surface is labelled k
 * wherever it has density: its free surface is not drawn, and its density fades smoothly to
 * zero there, so no threshold splits the ray (see same_segment). */
int phase_label(global const float4 *materials, int k, float rho_k)
{
    return k >= 0 && (surfaceless(materials, k) || rho_k >= MAT_FREE_SURFACE_DENSITY(k)) ? k : -1;
}

/* Whether a cell's samples may use sampled sums, their phase taken from the grid: interior
 * cells, and cells that see one phase only when that phase has no surface (no decision
 * there depends on the density's value, see phase_label). Elsewhere, near interfaces and
 * drawn free surfaces, every particle is read. */
int samples_in_cell(global const float4 *materials, uint flags)
{
    return (flags & CELL_INTERIOR) ||
           ((flags & CELL_ONE_PHASE) && surfaceless(materials, cell_phase_of(flags)));
}

/* The Sampler's density_only bits: the phases without a transfer function, whose samples use
 * their density alone (the attribute's sums feed only tf_lookup and the pre-integration, which
 * apply where a transfer function does; a surface's attribute is read anew, every particle). */
uint density_only_phases(global const float4 *materials)
{
    uint bits = 0u;
    for (int k = 0; k < MAX_PHASES; ++k) bits |= (MAT_HAS_TRANSFER(k) > 0.5f ? 0u : 1u) << k;
    return bits;
}

/* A sample where no particle reaches: nothing in it, and that known exactly. */
VolumeSample empty_sample(void)
{
    VolumeSample s = { -1, -1, 0.0f, 0.0f, 0.0f, (float3)(0.0f), 0.0f, (float3)(0.0f), 1, -1, 0.0f };
    return s;
}

/* The phase of highest density other than k (-1 where no other has any), its density in *rho_next. */
int runner_up(const float *rho, int k, float *rho_next)
{
    int best = -1;
    float best_rho = 0.0f;
    for (int j = 0; j < MAX_PHASES; ++j)
        if (j != k && rho[j] > best_rho) { best_rho = rho[j]; best = j; }
    *rho_next = best_rho;
    return best;
}

/* The sample at local point x in cell `cell` (cell_index_at): sums sampled as the Sampler
 * says. A sampled sample lies in a cell where samples_in_cell holds (primary rays read every
 * particle elsewhere, see render_pass), whose phase is known from the grid: the phase of a sampled sample never
 * depends on its own noise, so the decisions that split a ray into segments do not select on
 * the sampled values. The same rule labels the samples of every preset, Reference included. */
ALWAYS_INLINE VolumeSample volume_sample_in(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                                            Sampler *smp, float3 x, int cell)
{
    float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
    VolumeSample s = empty_sample();
    if (!sph_densities_in(PARTICLE_PASS, smp, x, cell, rho, attr, vol)) return s;
    int k;
    uint flags = smp->last_flags;
    if (!SAMPLER_BIASED_PHASES && samples_in_cell(materials, flags)) {
        k = cell_phase_of(flags);
        s.rho = rho[k];
        /* an interior cell of a drawn phase lies inside its free surface (sampled), or is
         * tested against it (every particle read: the Reference, where it costs nothing) */
        s.phase = smp->last_p < 1.0f ? k : phase_label(materials, k, s.rho);
    } else {
        k = dominant_phase(rho, &s.rho);
        if (k < 0) return s;
        s.phase = phase_label(materials, k, s.rho);
    }
    s.material = k;
    s.exact = smp->last_p >= 1.0f || smp->last_p <= 0.0f;   /* read in full, or cached */
    /* one phase within reach: no other has density (nothing to search for) */
    s.next = (flags & CELL_ONE_PHASE) ? -1 : runner_up(rho, k, &s.rho_next);
    s.t = vol[k] > 0.0f ? clamp(attr[k] / vol[k], 0.0f, 1.0f) : 0.0f;
    if (MAT_VISIBLE(k) < 0.5f) return s;   /* invisible phase: occupies space, adds nothing */
    float3 colour = MAT_COLOR(k);
    float opacity = 1.0f;
    if (MAT_HAS_TRANSFER(k) > 0.5f) {
        float4 c = tf_lookup(tf, k, s.t);
        if (MAT_TF_VOLUME_COLOR(k) > 0.5f) colour = c.xyz;
        if (MAT_TF_VOLUME_OPACITY(k) > 0.5f) opacity = c.w;
    }
    s.sigma = (MAT_ABSORPTION(k) + MAT_SCATTERING(k)) * opacity * s.rho;
    s.q = colour * (MAT_EMISSION(k) * opacity * s.rho);
#if RENDER_PASSES
    s.colour = clamp(colour, 0.0f, 1.0f);
#endif
    s.scatter = MAT_SCATTERING(k) * opacity * s.rho;
    return s;
}

/* volume_sample_in at x in the cell that holds it (the march passes the cell it looked up). */
VolumeSample volume_sample(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                                  Sampler *smp, float3 x)
{
    return volume_sample_in(PARTICLE_PASS, materials, tf, smp, x, cell_index_at(x, grid_dims, grid_origin));
}

/* CELL_* flags of the cell holding local point x (0 outside the grid). */
uint flags_at(global const uchar *cell_flags, int4 grid_dims, float4 grid_origin, float3 x)
{
    int cell = cell_index_at(x, grid_dims, grid_origin);
    return cell >= 0 ? cell_flags[cell] : 0u;
}

/* Steps to the next primary sample: `interior_step` base steps when this sample and the point
 * that far ahead lie in interior cells of the same phase (no interface can lie between two
 * such points up to two supports apart, so only the quadrature of a smooth bulk coarsens),
 * else 1. Samples stay on the base grid of jittered steps. */
int next_step(global const uchar *cell_flags, int4 grid_dims, float4 grid_origin, uint flags,
                     float3 x, float3 step, int interior_step)
{
    if (interior_step <= 1 || !(flags & CELL_INTERIOR)) return 1;
    uint ahead = flags_at(cell_flags, grid_dims, grid_origin, x + (float)interior_step * step);
    return (ahead & CELL_INTERIOR) && cell_phase_of(ahead) == cell_phase_of(flags) ? interior_step : 1;
}

/* Whether a phase draws a surface where its label begins or ends: outside (-1) and phases
 * without a surface do not. */
int draws_surface(global const float4 *materials, int k)
{
    return k >= 0 && !surfaceless(materials, k);
}

/* Whether the base steps between two samples labelled a and b, n base steps apart from t0, may
 * hide a thin feature that a coarse step jumps (RenderSettings.coarse_step):
 * - both outside (a = b = -1): a point between lies within a cell of particles
 *   (CELL_SURFACE_REACH: a ray grazing an edge or a corner, a thin wall; a free surface lies
 *   within half a support of its particles, so the cells next to occupied ones count too: at
 *   an edge that the surface rounds off, all of the thin chord through it may lie in cells
 *   that hold no particle);
 * - both in a phase k with a drawn surface: a point between lies in another phase's bulk (a
 *   thin layer of it). Empty cells and cells of several phases inside k are not tested:
 *   testing them costs up to a quarter more reads (a lattice leaves single cells empty in
 *   its bulk) for little gain in the image (benchmarks/RESULTS.md, the coarse steps' runs).
 *   A phase without a surface has no feature to miss: its volume is integrated either way;
 * - different labels, one of which draws a surface: a point between lies near particles of
 *   a phase other than a and b (a cell of several phases, or the bulk of a third): where two
 *   phases meet at a rim, a sliver of a third may lie between them, shorter than a coarse
 *   step, such as a floor's edge seen through water, whose ends then read water and outside
 *   (without this test, Fast x32 misses the Blender demo's floor edge and the ball's outline on
 *   two rays in three). Between ends that draw no surface (outside, volumes) nothing is tested,
 *   as for one such phase: two volumes' integrals hide no surface to miss. */
int may_hide(global const uchar *cell_flags, int4 grid_dims, float4 grid_origin,
                    global const float4 *materials, int a, int b, float3 o, float3 d, float t0, float dt, int n)
{
    if (a == b ? a >= 0 && surfaceless(materials, a) :
        !draws_surface(materials, a) && !draws_surface(materials, b)) return 0;
    for (int j = 1; j < n; ++j) {
        float3 x = o + (t0 + j * dt) * d;
        int4 c = cell_coord(x, grid_origin);
        if (!cell_inside(c, grid_dims)) continue;
        uint f = cell_flags[cell_linear(c, grid_dims)];
        int one = (f & CELL_ONE_PHASE) ? cell_phase_of(f) : -2;     /* -2: none, or several */
        if (a != b ? (f & CELL_NEAR) && one != a && one != b :
            a < 0 ? (f & CELL_SURFACE_REACH) : one >= 0 && one != a) return 1;
    }
    return 0;
}

/* Whether consecutive samples of phases a and b bound one homogeneous segment (composited as a
 * trapezoid) rather than an interface (split at find_interface, Figure 1b): the same phase, or
 * outside (-1) next to a phase without a surface, whose density just fades out. */
int same_segment(global const float4 *materials, int a, int b)
{
    return a == b || (a < 0 && surfaceless(materials, b)) || (b < 0 && surfaceless(materials, a));
}

/* Composite a segment of constant extinction sigma, emission q and in-scattered radiance s_in
 * (exact solution of eq. 1-2). Returns the segment's share of the pixel's opacity,
 * T_before (1 - exp(-tau)). */
float composite(RayState *r, float sigma, float3 q, float3 s_in, float len)
{
    float tau = sigma * len;
    float a = exp(-tau);
    float f = (tau > 1e-6f) ? (1.0f - a) / sigma : len;
    r->radiance += r->transmittance * ((q + s_in) * f);
#if RENDER_PASSES
    r->emission += r->transmittance * (q * f);
    r->scattered += r->transmittance * (s_in * f);
#endif
    float share = r->transmittance * (1.0f - a);
    r->transmittance *= a;
    return share;
}

#if RENDER_PASSES
/* matte[k] += share with constant indices only: a private array indexed by a run-time value
 * leaves registers for memory on GPUs and stops CPU drivers from vectorising across pixels. */
void add_matte(RayState *r, int k, float share)
{
    for (int i = 0; i < MAX_PHASES; ++i) r->matte[i] += i == k ? share : 0.0f;
}

/* How far into a piece whose extinction runs linearly from sigma_a to sigma_b over len the
 * optical depth reaches `depth`: the root of sigma_a s + (sigma_b - sigma_a) s^2 / (2 len) =
 * depth in [0, len] (a trapezoid's ends: the point lies where its density rises, at a free
 * surface that a coarse step crosses, not where its mean would put it, in front of the fluid). */
float optical_crossing(float sigma_a, float sigma_b, float len, float depth)
{
    if (!(depth > 0.0f) || !(len > 0.0f)) return 0.0f;
    float k = 0.5f * (sigma_b - sigma_a) / len;
    float s = fabs(k) * depth < 1e-4f * sigma_a * sigma_a ? depth / sigma_a
              : 2.0f * depth / (sigma_a + sqrt(fmax(sigma_a * sigma_a + 4.0f * k * depth, 0.0f)));
    return isfinite(s) ? clamp(s, 0.0f, len) : 0.0f;
}

/* Pass bookkeeping of a volume piece of phase k with `share` of the opacity, composited from
 * ray parameter t0 (transmittance t_before) over len with extinction from sigma_a to sigma_b:
 * albedo, the camera-facing denoising normal (Cycles' convention for volumes), the matte, and
 * the depth where the opacity crosses 0.5 inside it (T_before exp(-optical depth) = 0.5). */
void passes_volume(RayState *r, int k, float3 colour, float share, float t_before, float t0,
                   float sigma_a, float sigma_b, float len)
{
    if (k < 0 || !(share > 0.0f)) return;
    r->albedo += share * colour;
    r->denoise_normal.z -= share;
    add_matte(r, k, share);
    if (r->depth_t < 0.0f && r->transmittance <= 0.5f) {
        r->depth_t = t0 + optical_crossing(sigma_a, sigma_b, len, log(2.0f * t_before));
        r->depth_phase = k;
    }
}
#endif

/* A homogeneous segment [t0, t0 + len] between samples a and b: the trapezoid of the two ends.
 * Its opacity is shared between the ends' phases in proportion to their extinction. */
float composite_trapezoid(RayState *r, VolumeSample a, VolumeSample b, float t0, float len)
{
#if RENDER_PASSES
    float t_before = r->transmittance;
#endif
    float sigma = 0.5f * (a.sigma + b.sigma);
    float share = composite(r, sigma, 0.5f * (a.q + b.q), 0.5f * (a.s_in + b.s_in), len);
#if RENDER_PASSES
    float wa = a.sigma + b.sigma > 0.0f ? a.sigma / (a.sigma + b.sigma) : 0.5f;
    if (a.material == b.material) {
        passes_volume(r, b.material, 0.5f * (a.colour + b.colour), share, t_before, t0, a.sigma, b.sigma, len);
    } else if (wa > 0.5f) {            /* the larger share first: it owns the depth */
        passes_volume(r, a.material, a.colour, wa * share, t_before, t0, a.sigma, b.sigma, len);
        passes_volume(r, b.material, b.colour, (1.0f - wa) * share, t_before, t0, a.sigma, b.sigma, len);
    } else {
        passes_volume(r, b.material, b.colour, (1.0f - wa) * share, t_before, t0, a.sigma, b.sigma, len);
        passes_volume(r, a.material, a.colour, wa * share, t_before, t0, a.sigma, b.sigma, len);
    }
#endif
    return share;
}

/* The volume of sample s over [t0, t0 + len] (one side of an interface). */
float composite_volume(RayState *r, VolumeSample s, float t0, float len)
{
#if RENDER_PASSES
    float t_before = r->transmittance;
#endif
    float share = composite(r, s.sigma, s.q, s.s_in, len);
#if RENDER_PASSES
    passes_volume(r, s.material, s.colour, share, t_before, t0, s.sigma, s.sigma, len);
#endif
    return share;
}

/* Composite a homogeneous segment of a phase with a transfer function from its
 * pre-integration table, corrected for the segment's density and length (transfer.py). */
float composite_preintegrated(global const float4 *pi, global const float4 *materials,
                                     VolumeSample a, VolumeSample b, float t0, float len, float table_length,
                                     RayState *r)
{
    float4 e = preintegrated(pi, b.material, a.t, b.t);
    float rest = MAT_REST_DENSITY(b.material);
    float ratio = 0.5f * (a.rho + b.rho) * len / (rest * table_length);
    /* optical depth tau = ratio x the table's -log(1 - alpha): one log and one exp, where
     * pow() and the log of the new opacity took two of each (a third of Fast's time on the
     * Wendland scene went to this function) */
    float tau = ratio > 0.0f ? -ratio * log(fmax(1.0f - e.w, 0.0f)) : 0.0f;
    float alpha = 1.0f - exp(-tau);
    float3 colour = e.w > 1e-6f ? e.xyz * (alpha / e.w) : e.xyz * ratio;
    /* in-scattered light (not in the table): a constant source over the segment's extinction */
    float3 source = 0.5f * (a.s_in + b.s_in);
    float sigma = tau / len;
    float3 scattered = source * (sigma > 1e-6f ? alpha / sigma : len);
    r->radiance += r->transmittance * (colour + scattered);
    float share = r->transmittance * alpha;
#if RENDER_PASSES
    float t_before = r->transmittance;
    r->emission += r->transmittance * colour;
    r->scattered += r->transmittance * scattered;
#endif
    r->transmittance *= 1.0f - alpha;
#if RENDER_PASSES
    passes_volume(r, b.material, 0.5f * (a.colour + b.colour), share, t_before, t0, sigma, sigma, len);
#endif
    return share;
}

/* A Spot's factor toward unit direction l from a point (Cycles': smoothstep of the cosine
 * from its axis over the blend's width, from the cone's edge inward) */
float spot_attenuation(global const float4 *lights, int i, float3 l)
{
    float4 axis = lights[LIGHT_STRIDE * i + 2];
    float t = clamp((-dot(l, axis.xyz) - axis.w) * lights[LIGHT_STRIDE * i + 3].x, 0.0f, 1.0f);
    return t * t * (3.0f - 2.0f * t);
}

/* Direction toward light i (world), its irradiance at world point p (on a surface facing the
 * light), and the distance to it (infinite for a Sun). An Area lamp is sampled: u picks its
 * point y (uniform over the rectangle or ellipse centre + a U + b V, (a, b) in [-1, 1]^2 or the
 * unit disc), and the irradiance is its radiance x area x cos at y / |y - p|^2 (head: colour x
 * radiance x area; 0 behind it, which emits toward -(U x V) only): unbiased over u, so the
 * passes average to its soft light and shadows. */
float3 light_at(global const float4 *lights, int i, float3 p, float2 u, float3 *irradiance, float *distance)
{
    float4 head = lights[LIGHT_STRIDE * i], vec = lights[LIGHT_STRIDE * i + 1];
    if (head.x == LIGHT_SUN) {
        *irradiance = head.yzw;
        *distance = INFINITY;
        return -normalize(vec.xyz);
    }
    float3 to, l;
    float r2;
    if (head.x == LIGHT_AREA) {
        float4 su = lights[LIGHT_STRIDE * i + 2], sv = lights[LIGHT_STRIDE * i + 3];
        float2 a = su.w > 0.5f ? concentric_disc(u) : 2.0f * u - 1.0f;
        to = (vec.xyz + (a.x * su.xyz + a.y * sv.xyz)) - p;
        r2 = fmax(dot(to, to), 1e-12f);
        *distance = sqrt(r2);
        l = to / *distance;
        /* its Spread (kernels/scene.py spread_falloff): 1 - tan(theta) / tan(spread / 2) */
        float cos_l = fmax(dot(l, normalize(cross(su.xyz, sv.xyz))), 0.0f);
        float tan_l = sqrt(fmax(1.0f - cos_l * cos_l, 0.0f)) / fmax(cos_l, 1e-30f);
        float falloff = sv.w > 0.0f ? fmax(1.0f - tan_l * sv.w, 0.0f) : 1.0f;
        *irradiance = head.yzw * (cos_l * falloff / r2);
        return l;
    }
    to = vec.xyz - p;
    r2 = fmax(dot(to, to), 1e-12f);
    *distance = sqrt(r2);
    l = to / *distance;
    *irradiance = head.yzw / (4.0f * PI_F * r2);
    if (head.x == LIGHT_SPOT) *irradiance *= spot_attenuation(lights, i, l);
    return l;
}

/* The angular radius of light i seen from a point at `distance` (light_at's): half the Sun's
 * Angle, the asin of the Point's Radius over the distance; 0 for a point source. */
float light_angular_radius(global const float4 *lights, int i, float distance)
{
    float4 head = lights[LIGHT_STRIDE * i], vec = lights[LIGHT_STRIDE * i + 1];
    if (head.x == LIGHT_SUN) return 0.5f * vec.w;
    if (head.x == LIGHT_AREA) return 0.0f;           /* a sampled point of it */
    return asin(fmin(vec.w / fmax(distance, 1e-12f), 1.0f));
}

/* The unit vector at angle (cos_t, sin_t) from the unit `axis`, at azimuth phi about it (from
 * a fixed perpendicular of the axis) */
float3 about_axis(float3 axis, float cos_t, float sin_t, float phi)
{
    float3 t = normalize(fabs(axis.x) > 0.5f ? (float3)(axis.y, -axis.x, 0.0f) : (float3)(0.0f, axis.z, -axis.y));
    return cos_t * axis + sin_t * (cos(phi) * t + sin(phi) * cross(axis, t));
}

/* The texture coordinates (u, v) world direction d maps to (Environment.radiance's: the
 * texture's rotation, then Cycles' direction_to_equirectangular); *z the cosine of its polar
 * angle in the texture */
float2 world_texture_uv(global const float4 *world_map, float3 d, float *z)
{
    float3 r = (float3)(dot(world_map[0].xyz, d), dot(world_map[1].xyz, d), dot(world_map[2].xyz, d));
    *z = clamp(r.z / fmax(length(r), 1e-30f), -1.0f, 1.0f);
    return (float2)(0.5f - atan2(r.y, r.x) / (2.0f * PI_F), 1.0f - acos(*z) / PI_F);
}

/* The world's radiance toward world direction d: its Environment Texture's (world_map: the
 * maps to and from the texture, the texels x strength, rows bottom first, and the sampling
 * tables, as constants.py WORLD_MAP_HEAD lays them out and kernels/environment.py world_map
 * fills them; world_shape: its width and height, and whether the world's light is sampled by
 * direction, RenderSettings.world_sampling), looked up as Environment.radiance does (Linear
 * interpolation, the columns periodic, the rows clamped), or without one (world_shape.x 0)
 * the uniform `uniform`. */
float3 world_radiance(global const float4 *world_map, int4 world_shape, float3 uniform, float3 d)
{
    int w = world_shape.x, h = world_shape.y;
    if (w <= 0) return uniform;
    float z;
    float2 uv = world_texture_uv(world_map, d, &z);
    float x = uv.x * (float)w - 0.5f, y = clamp(uv.y * (float)h - 0.5f, 0.0f, (float)(h - 1));
    float x0 = floor(x), y0 = floor(y);
    int c0 = (int)x0 % w;
    if (c0 < 0) c0 += w;
    int c1 = (c0 + 1) % w, r0 = (int)y0, r1 = min(r0 + 1, h - 1);
    global const float4 *px = world_map + WORLD_MAP_HEAD;
    float3 bottom = mix(px[r0 * w + c0].xyz, px[r0 * w + c1].xyz, x - x0);
    float3 top = mix(px[r1 * w + c0].xyz, px[r1 * w + c1].xyz, x - x0);
    return mix(bottom, top, y - y0);
}

/* The probability that a sampled direction is drawn from the texture (Environment.world_map:
 * 0 without one, or where it cannot be sampled) */
float world_texture_share(global const float4 *world_map, int4 world_shape)
{
    return world_shape.x > 0 ? world_map[0].w : 0.0f;
}

/* The first index of cumulative values c[0], c[stride], ... (n of them, the last 1) above u */
int world_search(global const float *c, int n, int stride, float u)
{
    int lo = 0, hi = n - 1;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (c[mid * stride] > u) hi = mid; else lo = mid + 1;
    }
    return lo;
}

/* The density over solid angle of world_direction at world direction d: its texel's
 * probability x texels per unit texture area / (2 pi^2 sin polar) */
float world_density(global const float4 *world_map, int4 world_shape, float3 d)
{
    int w = world_shape.x, h = world_shape.y;
    global const float4 *px = world_map + WORLD_MAP_HEAD, *rows = px + w * h;
    float z;
    float2 uv = world_texture_uv(world_map, d, &z);
    int c = clamp((int)floor(uv.x * (float)w), 0, w - 1), row = clamp((int)floor(uv.y * (float)h), 0, h - 1);
    float in_row = px[row * w + c].w - (c > 0 ? px[row * w + c - 1].w : 0.0f);
    return rows[row].y * in_row * (float)(w * h) / (2.0f * PI_F * PI_F * fmax(sqrt(1.0f - z * z), 1e-7f));
}

/* The density of a direction l drawn from the texture with probability e and else from a lobe
 * of density `lobe` there (one-sample MIS over the mixture) */
float world_mixture_density(global const float4 *world_map, int4 world_shape, float e, float lobe, float3 l)
{
    return (1.0f - e) * lobe + (e > 0.0f ? e * world_density(world_map, world_shape, l) : 0.0f);
}

/* A direction of the cosine lobe about the unit normal n (density cos / pi) */
float3 cosine_direction(float3 n, float2 u)
{
    return about_axis(n, sqrt(u.x), sqrt(1.0f - u.x), 2.0f * PI_F * u.y);
}

/* A world direction drawn with world_density's density (u uniform in [0, 1)^2): a row by its
 * cumulative distribution, a texel of it by the row's, a point uniform in the texel */
float3 world_direction(global const float4 *world_map, int4 world_shape, float2 u)
{
    int w = world_shape.x, h = world_shape.y;
    global const float4 *px = world_map + WORLD_MAP_HEAD, *rows = px + w * h;
    int row = world_search((global const float *)rows, h, 4, u.x);
    float below = row > 0 ? rows[row - 1].x : 0.0f, p_row = rows[row].x - below;
    float fy = p_row > 0.0f ? clamp((u.x - below) / p_row, 0.0f, 1.0f) : 0.5f;
    global const float4 *texels = px + row * w;
    int c = world_search((global const float *)texels + 3, w, 4, u.y);
    float left = c > 0 ? texels[c - 1].w : 0.0f, p_c = texels[c].w - left;
    float fx = p_c > 0.0f ? clamp((u.y - left) / p_c, 0.0f, 1.0f) : 0.5f;
    float polar = PI_F * (1.0f - ((float)row + fy) / (float)h);
    float phi = 2.0f * PI_F * (0.5f - ((float)c + fx) / (float)w);
    float s = sin(polar);
    float3 t = (float3)(s * cos(phi), s * sin(phi), cos(polar));
    return normalize((float3)(dot(world_map[3].xyz, t), dot(world_map[4].xyz, t), dot(world_map[5].xyz, t)));
}

/* The direction of a shadow ray from p toward light i and its length (`distance`: light_at's
 * on entry): toward a point of the lamp that u picks, so the passes average the share of the
 * lamp p sees: soft shadows. A Sun's direction is uniform in the cone of its Angle, a Point's
 * or Spot's in the cone the sphere of its Radius subtends (to the sphere's near side); an Area
 * lamp's is light_at's own sampled l, as is a lamp's without a size. The light itself (its
 * irradiance and the shading's direction) stays light_at's: visibility x unshadowed shading,
 * noise-free where the lamp is wholly in view and exact in the limit of a small lamp (against
 * Cycles, a 12-degree Sun at 60 degrees incidence leaves the penumbra 3.5 % darker). */
float3 shadow_ray(global const float4 *lights, int i, float2 u, float3 l, float *distance)
{
    float4 head = lights[LIGHT_STRIDE * i], vec = lights[LIGHT_STRIDE * i + 1];
    if (head.x == LIGHT_AREA || vec.w <= 0.0f) return l;
    float sin_max = head.x == LIGHT_SUN ? sin(fmin(0.5f * vec.w, 0.5f * PI_F)) : fmin(vec.w / *distance, 1.0f);
    float cos_max = sqrt(fmax(1.0f - sin_max * sin_max, 0.0f));
    float cos_t = 1.0f - u.x * (1.0f - cos_max), sin_t = sqrt(fmax(1.0f - cos_t * cos_t, 0.0f));
    float3 d = about_axis(l, cos_t, sin_t, 2.0f * PI_F * u.y);
    if (head.x != LIGHT_SUN) {
        float reach = *distance * cos_t, gap = vec.w * vec.w - *distance * *distance * sin_t * sin_t;
        *distance = reach - sqrt(fmax(gap, 0.0f));
    }
    return d;
}

/* SCENE_MESHES 1 builds the variant for a scene with triangle meshes (cl/mesh.cl): camera rays
 * end at the first mesh hit, shadow rays are blocked by meshes. 0, the default, compiles every
 * mesh statement away: a scene without meshes renders as before, bit for bit. */
#ifndef SCENE_MESHES
#define SCENE_MESHES 0
#endif

#if SCENE_MESHES
/* What a shadow ray from a local point needs to test the meshes (world space): the tree and
 * the map local -> world, world = w0 y.x + w1 y.y + w2 y.z for y = local - wt. */
typedef struct {
    global const float4 *nodes;
    global const int2 *links;
    global const float4 *triangles, *normals;
    global const int *materials, *ids;
    global const float4 *shading;
    float3 w0, w1, w2, wt;
    int active;
} MeshShadows;

/* The inverse of the affine rows m0..m2 (world -> local) by cross products */
MeshShadows mesh_shadows(MESH_SCENE_ARGS, float4 m0, float4 m1, float4 m2)
{
    float3 a0 = m0.xyz, a1 = m1.xyz, a2 = m2.xyz;
    float inv = 1.0f / dot(a0, cross(a1, a2));
    MeshShadows ms = { MESH_SCENE_PASS, cross(a1, a2) * inv, cross(a2, a0) * inv, cross(a0, a1) * inv,
                       (float3)(m0.w, m1.w, m2.w), 1 };
    return ms;
}

int mesh_blocks(const MeshShadows *ms, float3 x, float3 l, float distance, uint key)
{
    float3 y = x - ms->wt;
    float3 xw = ms->w0 * y.x + ms->w1 * y.y + ms->w2 * y.z;
    return mesh_occluded_alpha(ms->nodes, ms->links, ms->triangles, ms->normals, ms->materials, ms->ids,
                               ms->shading, xw, l, 0.0f, distance, key);
}
#endif

/* Lighting options of a pass: single scattering and shadows on/off, the shadow rays' step
 * (local units) and sampling factor, the per-pixel shadow jitter, shadow accesses so far, and
 * the pixel, pass and seed (the lamps' sampled points, lamp_uniforms). */
typedef struct {
    int scattering, shadows;
    float step_local, factor, jitter;
    uint accesses;
    uint pixel, pass_index, seed;
    float3 world;                     /* the world's radiance on volumes (in_scattering); 0: none */
    global const float4 *world_map;   /* its Environment Texture and whether the world is sampled */
    int4 world_shape;                 /* (world_radiance) */
#if SCENE_MESHES
    MeshShadows meshes;               /* meshes.active 0: shadow rays ignore the meshes */
#endif
} Lighting;

/* The salts of lamp_uniforms for a surface of the particles and for a mesh (a volume sample
 * uses its index, far below these) */
#define LAMP_SALT_SURFACE 0x40000000u
#define LAMP_SALT_MESH 0x40000001u

/* Whether light i casts shadows (Blender's Cast Shadow): off, nothing blocks its light, and its
 * point is not sampled for a shadow ray */
int light_casts_shadow(global const float4 *lights, int i)
{
    return lights[LIGHT_STRIDE * i + LIGHT_SHADOW_ROW].x > 0.5f;
}

/* Two uniforms for the point of light i that an evaluation samples (an Area lamp's, or a
 * Sun's or Point's or Spot's of a size where `shadowed`, a shadow ray is cast toward it:
 * shadow_ray; else (0.5, 0.5), unused) at the evaluation `salt` of a pixel's ray (a volume
 * sample's index; one salt for surfaces, one for meshes): shuffled_sobol's point per (pixel,
 * salt, lamp), so a pixel's passes cover the lamp stratified and each pass's point is uniform
 * over seeds. */
float2 lamp_uniforms(global const float4 *lights, int i, const Lighting *lit, uint salt, int shadowed)
{
    if (lights[LIGHT_STRIDE * i].x != LIGHT_AREA && (!shadowed || lights[LIGHT_STRIDE * i + 1].w <= 0.0f))
        return (float2)(0.5f);
    uint stream = hash_u32(RNG_STREAM_LAMP_POINT + salt * MAX_LIGHTS + (uint)i) & ~3u;
    return shuffled_sobol(lit->pixel, lit->pass_index, lit->seed, stream, stream + 1u, stream + 2u);
}

/* The first of the four streams of a volume sample's shadow ray toward the world at the
 * evaluation `salt` (its sample index): its direction's shuffled_sobol point per (pixel, salt)
 * as a lamp's (lamp_uniforms: streams +0, +1, +2) and whether it is cast (+3, in_scattering) */
uint world_streams(uint salt)
{
    return hash_u32(RNG_STREAM_WORLD_POINT + salt) & ~3u;
}

/* A direction l toward the light drawn with the density henyey_greenstein(dot(l, view), g)
 * over the sphere (its inverse CDF in the cosine, a uniform azimuth); `view` a unit vector. */
float3 henyey_greenstein_direction(float3 view, float g, float2 u)
{
    float cos_t;
    if (fabs(g) < 1e-3f) {
        cos_t = 2.0f * u.x - 1.0f;
    } else {
        float s = (1.0f - g * g) / (1.0f - g + 2.0f * g * u.x);
        cos_t = clamp((1.0f + g * g - s * s) / (2.0f * g), -1.0f, 1.0f);
    }
    return about_axis(view, cos_t, sqrt(fmax(1.0f - cos_t * cos_t, 0.0f)), 2.0f * PI_F * u.y);
}

/* Optical depth from local point x toward the light in world direction l, up to `distance`
 * (world) or out of the particles' box: a secondary march with the same SPH evaluation,
 * sampled with p x `scale` (section 4.3), summed separately over the even and the odd steps
 * (tau_half; each half is an unbiased estimate of half the depth). */
void shadow_optical_depth(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                                 float4 box_lo, float4 box_hi, float4 m0, float4 m1, float4 m2,
                                 const Sampler *primary, float scale, Lighting *lit,
                                 float3 x, float3 l, float distance, uint salt, float *tau_half)
{
    float3 dl = (float3)(dot(m0.xyz, l), dot(m1.xyz, l), dot(m2.xyz, l));
    float2 tb = ray_box(x, dl, box_lo.xyz, box_hi.xyz);
    float t_end = fmin(tb.y, distance);
    float dt = lit->step_local / length(dl);
    Sampler smp = *primary;
    smp.scale = scale;
    smp.sample_index = 0u;
    smp.accesses = 0u;
    smp.row_stride = 0.0f;                /* every row: shadow depth noise is exp()ed */
    uint salt_key = hash_u32(salt * 0x9e3779b9U + primary->sample_index);
    smp.item_key = hash_u32(primary->item_key ^ salt_key);
    smp.group_key = hash_u32(primary->group_key ^ salt_key);
    tau_half[0] = tau_half[1] = 0.0f;
    for (int k = 0;; ++k) {
        float t = (k + lit->jitter) * dt;
        if (t >= t_end || tau_half[0] + tau_half[1] > 30.0f) break;
        tau_half[k & 1] += volume_sample(PARTICLE_PASS, materials, tf, &smp, x + t * dl).sigma * dt;
    }
    lit->accesses += smp.accesses;
}

/* Transmittance toward the light (shadow_optical_depth). A sampled optical depth tau is
 * unbiased, but exp(-tau) is not (E[exp(-tau)] > exp(-E[tau]), by about Var(tau) / 2): with
 * sampling, the transmittance is the jackknife of the two interleaved half-marches (even and
 * odd steps, each an unbiased depth estimate at twice the step),
 * 2 exp(-tau) - (exp(-2 tau_even) + exp(-2 tau_odd)) / 2, which cancels that first-order bias
 * at no extra cost (Peters 2025), clamped to [0, 1]. */
float shadow_transmittance(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                                  float4 box_lo, float4 box_hi, float4 m0, float4 m1, float4 m2,
                                  const Sampler *primary, float scale, Lighting *lit,
                                  float3 x, float3 l, float distance, uint salt)
{
#if SCENE_MESHES
    if (lit->meshes.active &&
        mesh_blocks(&lit->meshes, x, l, distance, hash_u32(primary->item_key ^ (salt * 0x68e31da4U + primary->sample_index))))
        return 0.0f;
#endif
    float tau_half[2];
    shadow_optical_depth(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, primary, scale, lit,
                         x, l, distance, salt, tau_half);
    float tau = tau_half[0] + tau_half[1];
    if (scale * primary->p_min >= 1.0f) return exp(-tau);
    float jackknife = 2.0f * exp(-tau) - 0.5f * (exp(-2.0f * tau_half[0]) + exp(-2.0f * tau_half[1]));
    return clamp(jackknife, 0.0f, 1.0f);
}

/* In-scattered radiance per unit length at a volume sample (eq. 1, Henyey-Greenstein):
 * sum over lights of kappa_s f_HG(omega, omega_l) L_i T(x', x_l). `view` is the camera ray's
 * travel direction (world). Shadow rays from volumes sample with p x the shadow factor. */
float3 in_scattering(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                            global const float4 *lights, int n_lights, float4 box_lo, float4 box_hi,
                            float4 m0, float4 m1, float4 m2, const Sampler *primary, Lighting *lit,
                            const VolumeSample *s, float3 x, float3 xw, float3 view)
{
    float3 total = (float3)(0.0f);
    if (!lit->scattering || s->material < 0 || s->scatter <= 0.0f) return total;
    float g = MAT_ANISOTROPY(s->material);
    float lamps = 0.0f;                   /* the lamps' unshadowed in-scattering, r + g + b per unit kappa_s */
    for (int i = 0; i < n_lights; ++i) {
        float3 e;
        float distance;
        int shadowed = lit->shadows && light_casts_shadow(lights, i);
        float2 u = lamp_uniforms(lights, i, lit, primary->sample_index, shadowed);
        float3 l = light_at(lights, i, xw, u, &e, &distance);
        float visibility = 1.0f;
        if (shadowed) {
            float3 ls = shadow_ray(lights, i, u, l, &distance);
            visibility = shadow_transmittance(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, primary,
                                              lit->factor, lit, x, ls, distance, (uint)i + 1u);
        }
        float phase = henyey_greenstein(dot(l, view), g);
        lamps += (e.x + e.y + e.z) * phase;
        total += e * (s->scatter * phase * visibility);
    }
    float world = lit->world.x + lit->world.y + lit->world.z;
    if (world > 0.0f) {
        /* the world, lit->world its mean radiance over the sphere: the phase function
         * integrates to 1 over the directions, so unshadowed a uniform world adds kappa_s
         * L_world, and so does an Environment Texture for an isotropic phase (g = 0). Else one
         * direction drawn with the phase function's density (whose weight is then 1) looks the
         * texture up, and shadowed its shadow ray estimates the phase-weighted mean of
         * radiance x transmittance out of the particles' box, blocked by the meshes as a
         * lamp's ray is. That ray, toward every side, crosses more of the data than a lamp's:
         * where the world is a small share of the unshadowed light (a dim world beside a bright
         * lamp) it is cast with probability share / WORLD_RAY_FULL_SHARE (Russian roulette,
         * weighted by its inverse: unbiased) */
        float visibility = 1.0f;
        float3 radiance = lit->world;
        if (lit->shadows || (lit->world_shape.x > 0 && lit->world_shape.z && fabs(g) >= 1e-3f)) {
            float cast = lit->shadows ? fmin(world / (world + lamps) / WORLD_RAY_FULL_SHARE, 1.0f) : 1.0f;
            uint stream = world_streams(primary->sample_index);
            uint key = rng_key(lit->pixel, lit->pass_index, lit->seed);
            if (cast < 1.0f && rng_uniform(key, stream + 3u) >= cast)
                return total;
            float2 u = shuffled_sobol(lit->pixel, lit->pass_index, lit->seed, stream, stream + 1u, stream + 2u);
            /* an Environment Texture's share of the directions follows its own distribution:
             * the weight is then the phase function over the mixture's density */
            float e = lit->world_shape.z ? world_texture_share(lit->world_map, lit->world_shape) : 0.0f;
            float3 l;
            float weight = 1.0f;
            if (e > 0.0f) {
                l = rng_uniform(key, stream + 4u) < e
                    ? world_direction(lit->world_map, lit->world_shape, u) : henyey_greenstein_direction(view, g, u);
                float phase = henyey_greenstein(dot(l, view), g);
                weight = phase / world_mixture_density(lit->world_map, lit->world_shape, e, phase, l);
            } else {
                l = henyey_greenstein_direction(view, g, u);
            }
            if (lit->shadows)
                visibility = shadow_transmittance(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, primary,
                                                  lit->factor, lit, x, l, INFINITY, (uint)MAX_LIGHTS + 1u) / cast;
            if (lit->world_shape.z)                   /* World Sampling off: the mean */
                radiance = world_radiance(lit->world_map, lit->world_shape, lit->world, l) * weight;
        }
        total += radiance * (s->scatter * visibility);
    }
    return total;
}

/* Radiance leaving a Blinn-Phong surface point toward the viewer (normalised Blinn-Phong
 * specular, Lambert diffuse, ambient = diffuse x ambient radiance). World space. */
float3 blinn_phong(float3 n, float3 l, float3 view, float3 e, float3 diffuse, float3 specular,
                          float shininess)
{
    float nl = dot(n, l);
    if (nl <= 0.0f) return (float3)(0.0f);
    float3 h = normalize(l + view);
    float spec = (shininess + 8.0f) / (8.0f * PI_F) * pow(fmax(dot(n, h), 0.0f), shininess);
    return e * nl * (diffuse / PI_F + specular * spec);
}

/* The interface from phase a to phase b (either may be -1, outside) is the zero of
 * f = rho_b - rho_b^s entering b from outside (rho^s the free-surface density),
 * f = rho_a^s - rho_a leaving a for outside, and f = rho_b - rho_a between two phases: the
 * iso-surface and the change of the dominant phase (eq. 7) that the labels switch at. */
float interface_f(global const float4 *materials, int a, int b, float rho_a, float rho_b)
{
    if (a < 0) return rho_b - MAT_FREE_SURFACE_DENSITY(b);
    if (b < 0) return MAT_FREE_SURFACE_DENSITY(a) - rho_a;
    return rho_b - rho_a;
}

/* The density of phase k at a sample, where its sums are exact and it knows it (its dominant
 * or runner-up phase, or 0 where no other phase has density); returns 0 where it does not
 * (sampled sums: a guess from noisy ends would make the segment lengths depend on the noise
 * of the densities composited over them). */
int density_known(const VolumeSample *s, int k, float *rho)
{
    if (!s->exact) return 0;
    if (s->material < 0 || k == s->material) { *rho = s->material < 0 ? 0.0f : s->rho; return 1; }
    if (s->next < 0 || k == s->next) { *rho = s->next < 0 ? 0.0f : s->rho_next; return 1; }
    return 0;
}

int interface_f_known(global const float4 *materials, const VolumeSample *s, int a, int b, float *f)
{
    float rho_a = 0.0f, rho_b = 0.0f;
    if ((a >= 0 && !density_known(s, a, &rho_a)) || (b >= 0 && !density_known(s, b, &rho_b))) return 0;
    *f = interface_f(materials, a, b, rho_a, rho_b);
    return 1;
}

/* The next point of the interface search in [lo, hi]: where the chord through the ends'
 * values of f crosses zero (false position), kept off the ends, where both are known and
 * bracket the change; else the midpoint (bisection). */
float interface_guess(float lo, float hi, float f_lo, float f_hi, int known)
{
    if (known && f_lo <= 0.0f && f_hi >= 0.0f && f_hi > f_lo)
        return lo + clamp(-f_lo / (f_hi - f_lo), 0.05f, 0.95f) * (hi - lo);
    return 0.5f * (lo + hi);
}

/* Where the interface search ended: the interface's ray parameter, and with `have` the
 * gradient of the entered phase's density and its normalised attribute there (the
 * surface's normal and transfer-function coordinate, read in the same pass). */
typedef struct {
    float t;
    int have;
    float3 grad_b;
    float attr_b;
} Interface;

/* The interface between t_a (sample a, phase pa) and t_b (sample b, phase pb), section 4.3,
 * every particle read at each of `steps` points: each at interface_guess of the bracket,
 * which the phase found there narrows (as bisection does; it is bisection where the ends'
 * densities are unknown). Each point's pass also gives the gradients there: one Newton step
 * on f from the last point, kept in the bracket, is the interface, and the entered phase's
 * gradient and attribute come with it; a point whose Newton step is at most
 * NEWTON_CONVERGED supports long is the last. steps = 0: the first guess, nothing read. */
Interface find_interface(PARTICLE_ARGS, global const float4 *materials, float3 o, float3 d, float t_a,
                                float t_b, const VolumeSample *a, const VolumeSample *b, int steps, uint *accesses)
{
    int pa = a->phase, pb = b->phase;
    float lo = t_a, hi = t_b, f_lo = 0.0f, f_hi = 0.0f;
    int known_lo = interface_f_known(materials, a, pa, pb, &f_lo);
    int known_hi = interface_f_known(materials, b, pa, pb, &f_hi);
    Interface out = { 0.0f, 0, (float3)(0.0f), 0.0f };
    for (int i = 0; i < steps; ++i) {
        float tm = interface_guess(lo, hi, f_lo, f_hi, known_lo && known_hi);
        float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES], rho_max;
        float3 ga, gb;
        sph_sums_gradients(PARTICLE_PASS, o + tm * d, pa, pb, rho, attr, vol, &ga, &gb, accesses);
        int k = dominant_phase(rho, &rho_max);
        float fm = interface_f(materials, pa, pb, pa >= 0 ? rho[pa] : 0.0f, pb >= 0 ? rho[pb] : 0.0f);
        if (phase_label(materials, k, rho_max) == pb) { hi = tm; f_hi = fm; known_hi = 1; }
        else { lo = tm; f_lo = fm; known_lo = 1; }
        float slope = dot3(pb >= 0 ? gb : (float3)(0.0f), d) - dot3(pa >= 0 ? ga : (float3)(0.0f), d);
        float newton = slope > 0.0f ? tm - fm / slope : lo - 1.0f;
        int inside = newton >= lo && newton <= hi;
        /* converged: a Newton step this short leaves an error far below it, so the points
         * still allowed are not read (its gradient, this close, serves as the normal) */
        int converged = inside && fabs(newton - tm) * length(d) <= NEWTON_CONVERGED * support;
        if (i == steps - 1 || converged) {
            /* safeguarded: a step that leaves the bracket (f flat, far from the interface)
             * falls back to the bracket's guess */
            out.t = inside ? newton : interface_guess(lo, hi, f_lo, f_hi, known_lo && known_hi);
            /* the gradient read at tm serves as the normal's where the step moved little (farther
             * off, composite_surface reads it anew at the interface: a normal from a point in
             * the flat bulk, or out in the thin edge, shades visibly wrong) */
            out.have = fabs(out.t - tm) * length(d) <= NORMAL_REUSE_REACH * support;
            out.grad_b = gb;
            out.attr_b = pb >= 0 && vol[pb] > 0.0f ? attr[pb] / vol[pb] : 0.0f;
            return out;
        }
    }
    out.t = interface_guess(lo, hi, f_lo, f_hi, known_lo && known_hi);
    return out;
}

/* The primary sample at local point x (world xw) in a cell of `flags`, with its in-scattered
 * light: sampled sums only where samples_in_cell holds (bulk, and the fading edge of a phase
 * drawn without a surface); near interfaces and drawn free surfaces every particle is read (as
 * the paper does for the interface search, section 4.3), so a sample's phase and the ray's
 * segments never depend on sampling noise. Interior-cached bulk (kernels/cache.py) is read
 * from the cache in any cell. p_t follows the opacity gathered so far (eq. 10). */
ALWAYS_INLINE VolumeSample primary_sample(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                                          global const float4 *lights, int n_lights, float4 box_lo, float4 box_hi,
                                          float4 m0, float4 m1, float4 m2, float4 sampling, Sampler *smp,
                                          Lighting *lit, float transmittance, uint flags, int cell, float3 x,
                                          float3 xw, float3 dw)
{
    float opacity = 1.0f - transmittance;
    smp->p_t = 1.0f - opacity * opacity;
    Sampler *use = smp;
    Sampler full = sampler_full();
    full.density_only = smp->density_only;
    if (sampling.x < 1.0f && !samples_in_cell(materials, flags) &&
        !(smp->use_cache && (flags & CELL_ONE_PHASE) && cached_phase(PARTICLE_PASS, x) >= 0)) use = &full;
    VolumeSample cur = volume_sample_in(PARTICLE_PASS, materials, tf, use, x, cell);
    if (use == &full) {
        smp->accesses += full.accesses;
        smp->last_importance = full.last_importance;
        smp->last_p = 1.0f;
    }
    /* tested here too: PoCL keeps in_scattering a function, called for every sample */
    if (lit->scattering)
        cur.s_in = in_scattering(PARTICLE_PASS, materials, tf, lights, n_lights, box_lo, box_hi, m0, m1, m2,
                                 smp, lit, &cur, x, xw, dw);
    return cur;
}

/* The surface of phase k at local point x (world point xw), composited with its opacity.
 * The attribute and normal are sampled anew with every particle (section 4.3): those the
 * interface search read at its last point (is->have), else at x. */
float composite_surface(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                               global const float4 *lights, int n_lights, float3 ambient,
                               float4 box_lo, float4 box_hi, CAMERA_ARGS, const Sampler *primary,
                               Lighting *lit, int k, float3 x, float3 xw, float3 view, const Interface *is,
                               RayState *r, uint *accesses)
{
    float opacity = MAT_SURFACE_OPACITY(k);
    if (opacity <= 0.0f) return 0.0f;
    float3 diffuse = MAT_SURFACE_COLOR(k);
    int tf_colour = MAT_TF_SURFACE_COLOR(k) > 0.5f, tf_opacity = MAT_TF_SURFACE_OPACITY(k) > 0.5f;
    if (MAT_HAS_TRANSFER(k) > 0.5f && (tf_colour || tf_opacity)) {
        float t_attr = is->attr_b;
        if (!is->have) {
            float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
            Sampler full = sampler_full();
            sph_densities(PARTICLE_PASS, &full, x, rho, attr, vol);
            *accesses += full.accesses;
            t_attr = vol[k] > 0.0f ? attr[k] / vol[k] : 0.0f;
        }
        float4 c = tf_lookup(tf, k, t_attr);
        if (tf_colour) diffuse = c.xyz;
        if (tf_opacity) opacity *= c.w;
    }
    float3 g = is->have ? is->grad_b : sph_density_gradient(PARTICLE_PASS, x, k, accesses);
    /* normal -grad rho (eq. 8), to world space with the inverse transpose */
    float3 n = -(g.x * m0.xyz + g.y * m1.xyz + g.z * m2.xyz);
    float len_n = length(n);
    if (len_n <= 0.0f) return 0.0f;
    n /= len_n;
    float3 c = diffuse * ambient;
    if (lit->world_shape.x > 0 && lit->world_shape.z) {
        /* under an Environment Texture, its light from one direction a pass, drawn from the
         * cosine lobe about the normal or the texture's distribution (their mixture's density;
         * the mean over passes is the irradiance / pi; the particles and meshes do not block it,
         * as they do not block a uniform world here) */
        uint stream = hash_u32(RNG_STREAM_SURFACE_WORLD) & ~3u;
        float2 u = shuffled_sobol(lit->pixel, lit->pass_index, lit->seed, stream, stream + 1u, stream + 2u);
        float e = world_texture_share(lit->world_map, lit->world_shape);
        float3 l = rng_uniform(rng_key(lit->pixel, lit->pass_index, lit->seed), stream + 3u) < e
                   ? world_direction(lit->world_map, lit->world_shape, u) : cosine_direction(n, u);
        float nl = dot(n, l);
        float pdf = world_mixture_density(lit->world_map, lit->world_shape, e, fmax(nl, 0.0f) / PI_F, l);
        c = nl > 0.0f && pdf > 0.0f
            ? diffuse * world_radiance(lit->world_map, lit->world_shape, ambient, l) * (nl / PI_F / pdf)
            : (float3)(0.0f);
    }
    for (int i = 0; i < n_lights; ++i) {
        float3 e;
        float distance;
        int shadowed = lit->shadows && light_casts_shadow(lights, i);
        float2 u = lamp_uniforms(lights, i, lit, LAMP_SALT_SURFACE, shadowed);
        float3 l = light_at(lights, i, xw, u, &e, &distance);
        float3 lit_term = blinn_phong(n, l, view, e, diffuse, MAT_SPECULAR_COLOR(k), MAT_SHININESS(k));
        if (shadowed && (lit_term.x > 0.0f || lit_term.y > 0.0f || lit_term.z > 0.0f)) {
            float3 ls = shadow_ray(lights, i, u, l, &distance);
            lit_term *= shadow_transmittance(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, primary,
                                             1.0f, lit, x, ls, distance, (uint)i + 101u);   /* full p */
        }
        c += lit_term;
    }
    r->radiance += r->transmittance * opacity * c;
    float share = r->transmittance * opacity;
#if RENDER_PASSES
    r->surface += r->transmittance * opacity * c;
    r->albedo += share * clamp(diffuse, 0.0f, 1.0f);
    float3 fwd = normalize(cam_forward.xyz);
    r->denoise_normal += share * (float3)(dot(n, normalize(frame_u.xyz)), dot(n, normalize(frame_v.xyz)), dot(n, fwd));
    add_matte(r, k, share);
    if (r->depth_t < 0.0f && r->transmittance * (1.0f - opacity) <= 0.5f) {
        r->depth_t = is->t;
        r->depth_phase = k;
        r->depth_normal = n;
    }
#endif
    r->transmittance *= 1.0f - opacity;
    return share;
}

#if SCENE_MESHES
typedef struct {
    int j;              /* the hit triangle in the tree's order, -1: none */
    float t, u, v;
} MeshHit;

/* The surface a camera ray o + t d (world, t in `range`) stops at: the first mesh hit, where
 * a surface of Alpha a < 1 stops it with probability a (passes average to a x the surface
 * over what lies behind); past MESH_ALPHA_LAYERS such surfaces the next one stops it whatever
 * its alpha (an opaque wall behind them is seen, not the world); a back face its material
 * culls is passed (mesh_closest_visible_hit). */
MeshHit mesh_primary_hit(MESH_SCENE_ARGS, float3 o, float3 d, float2 range, uint key)
{
    MeshHit h = { -1, 0.0f, 0.0f, 0.0f };
    float t0 = range.x;
    for (int layer = 0;; ++layer) {
        h.j = mesh_closest_visible_hit(MESH_SCENE_PASS, o, d, t0, range.y, &h.t, &h.u, &h.v);
        if (h.j < 0 || layer == MESH_ALPHA_LAYERS) return h;
        float alpha = mesh_albedo_alpha(mesh_shading, mesh_materials[h.j]).w;
        if (alpha >= 1.0f || rng_uniform(key, RNG_STREAM_MESH_ALPHA + (uint)layer) < alpha) return h;
        t0 = h.t + 1e-6f * fabs(h.t);                 /* past this surface */
    }
}

/* GGX's half vector about the unit normal n drawn with density D(h) (n.h) over the sphere */
float3 ggx_half_vector(float3 n, float alpha2, float2 u)
{
    float c2 = (1.0f - u.x) / (1.0f + (alpha2 - 1.0f) * u.x);
    return about_axis(n, sqrt(c2), sqrt(fmax(1.0f - c2, 0.0f)), 2.0f * PI_F * u.y);
}

/* The world's light that mesh surface s (shading normal n, geometric ng facing the viewer,
 * world point `origin` just off it, local point x) reflects toward `view`: reflectance x
 * `mean` (the uniform world's or the Environment Texture's mean: exact, without noise, where
 * nothing blocks the world) plus, for one direction l per pass, f cos (L(l) V(l) - mean) /
 * pdf(l). Its mean is the rest of the integral of f cos L V, what blocks the world (the meshes,
 * the particles with Shadows) and how the texture differs from its mean (a control variate:
 * only those add noise). l comes from an Environment Texture's own distribution (its share,
 * world_texture_share: a small sun is found) or else the diffuse's cosine lobe or GGX's
 * (D(h) (n.h)), picked by their shares of the reflectance; pdf is the mixture's (one-sample
 * MIS). A mirror's lobe
 * (alpha^2 at most MESH_SINGULAR_ALPHA2, which mesh_lamp_radiance leaves out) reflects the
 * mirror direction with the reflectance's specular part. The shadows' particle accesses go
 * to lit->accesses. */
float3 mesh_world_light(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                               float4 box_lo, float4 box_hi, float4 m0, float4 m1, float4 m2,
                               MESH_SCENE_ARGS, global const float4 *world_map, int4 world_shape,
                               const Sampler *primary, Lighting *lit, const MeshSurface *s, float3 n,
                               float3 ng, float3 view, float3 origin, float3 x, float3 mean, uint key)
{
    float3 c = s->reflectance * mean;
    float3 diffuse = ((1.0f - s->metallic) * s->diffuse) * s->base;
    float3 specular = fmax(s->reflectance - diffuse, (float3)(0.0f));
    float d_share = diffuse.x + diffuse.y + diffuse.z, s_share = specular.x + specular.y + specular.z;
    int mirror = s->alpha2 <= MESH_SINGULAR_ALPHA2;
    float q = 0.0f;                                   /* the probability of GGX's lobe */
    if (!mirror && s_share > 0.0f)
        q = d_share > 0.0f ? clamp(s_share / (s_share + d_share), 0.1f, 0.9f) : 1.0f;
    uint stream = hash_u32(RNG_STREAM_MESH_WORLD) & ~3u;
    float2 u = shuffled_sobol(lit->pixel, lit->pass_index, lit->seed, stream, stream + 1u, stream + 2u);
    float3 dirs[2];
    float3 weights[2];
    int n_dirs = 0;
    if (d_share > 0.0f || q > 0.0f) {
        float3 l;
        float e = world_texture_share(world_map, world_shape);
        float pick = rng_uniform(key, RNG_STREAM_MESH_WORLD + 3u);
        if (pick < e) {
            l = world_direction(world_map, world_shape, u);
        } else if ((pick - e) / (1.0f - e) < q) {
            float3 h = ggx_half_vector(n, s->alpha2, u);
            l = 2.0f * dot(view, h) * h - view;
        } else {
            l = cosine_direction(n, u);
        }
        float nl = dot(n, l);
        if (nl > 0.0f) {
            float pdf = (1.0f - q) * nl / PI_F;
            if (q > 0.0f) {
                float3 h = normalize(view + l);
                float nh = dot(n, h), vh = dot(view, h);
                float t = 1.0f + (s->alpha2 - 1.0f) * nh * nh;
                if (nh > 0.0f && vh > 0.0f) pdf += q * s->alpha2 / (PI_F * t * t) * nh / (4.0f * vh);
            }
            pdf = world_mixture_density(world_map, world_shape, e, pdf, l);
            if (pdf > 0.0f) {
                dirs[n_dirs] = l;
                weights[n_dirs++] = mesh_lamp_radiance(s, n, view, l, (float3)(1.0f), 0.0f, 1.0f) / pdf;
            }
        }
    }
    if (mirror && s_share > 0.0f) {
        dirs[n_dirs] = 2.0f * dot(view, n) * n - view;
        weights[n_dirs++] = specular;
    }
    for (int k = 0; k < n_dirs; ++k) {
        float3 l = dirs[k];
        float3 seen = (float3)(0.0f);                /* L V: below the surface, nothing */
        if (dot(ng, l) > 0.0f && !mesh_occluded_alpha(MESH_SCENE_PASS, origin, l, 0.0f, INFINITY,
                                                      hash_u32(key ^ (0x2c1b3c6dU * (uint)(k + 1))))) {
            float visible = 1.0f;
            if (lit->shadows) {
                float3 dl = (float3)(dot(m0.xyz, l), dot(m1.xyz, l), dot(m2.xyz, l));
                float2 tb = ray_box(x, dl, box_lo.xyz, box_hi.xyz);
                float start = fmax(tb.x, 0.0f);
                if (tb.y > start)
                    visible = shadow_transmittance(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, primary,
                                                   1.0f, lit, x + start * dl, l, tb.y - start,
                                                   (uint)(MAX_LIGHTS + 301 + k));
            }
            seen = world_radiance(world_map, world_shape, mean, l) * visible;
        }
        c += weights[k] * (seen - mean);
    }
    return c;
}

/* The opaque surface where the camera ray stopped (MeshHit, world ray ow + t dw) behind what
 * the ray gathered in front of it: the world's light (mesh_world_light, or with World Sampling
 * off its reflectance toward the viewer x the world's mean) + emission +
 * each lamp's light through the diffuse and the GGX lobes (cl/mesh.cl mesh_lamp_radiance),
 * blocked by meshes (a shadow ray from just off the surface)
 * and times the particles' transmittance toward the lamp (every particle read, as on a
 * particle surface). A holdout surface adds nothing and keeps the transmittance: the pixel's
 * alpha is the opacity in front of it. Returns the shadow rays' particle accesses. */
uint shade_mesh_hit(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                           global const float4 *lights, int n_lights, float3 ambient,
                           global const float4 *world_map, int4 world_shape, float4 box_lo,
                           float4 box_hi, CAMERA_ARGS, MESH_SCENE_ARGS, const Sampler *primary,
                           int4 lighting, float step_local, uint key, uint3 ld, MeshHit hit, float3 ow,
                           float3 dw, RayState *r)
{
    int slot = mesh_materials[hit.j];
    float4 eh = mesh_emission_holdout(mesh_shading, slot);
    if (eh.w > 0.5f) return 0u;
    float3 p = ow + hit.t * dw;
    float3 ng = mesh_geometric_normal(mesh_triangles, hit.j);
    float3 n = mesh_shading_normal(mesh_normals, hit.j, hit.u, hit.v);
    if (dot(ng, dw) > 0.0f) { ng = -ng; n = -n; }   /* the side the ray sees (two-sided, as Cycles) */
    float3 view = -normalize(dw);
    MeshSurface surface = mesh_surface(mesh_shading, slot, dot(n, view));
    Lighting lit = { lighting.x, lighting.y, step_local * (lighting.z / 1000.0f), lighting.w / 1000000.0f,
                     rng_uniform(key, RNG_STREAM_LIGHT), 0u, ld.x, ld.y, ld.z };
    /* off the surface by more than the rounding of p, toward the side that is lit */
    float3 origin = p + (1e-5f * (fmax(fmax(fabs(p.x), fabs(p.y)), fabs(p.z)) + hit.t) + 1e-30f) * ng;
    float3 x = (float3)(dot(m0.xyz, origin) + m0.w, dot(m1.xyz, origin) + m1.w, dot(m2.xyz, origin) + m2.w);
    float3 c = eh.xyz;
    if (!world_shape.z)
        c += surface.reflectance * ambient;           /* World Sampling off: the mean, unblocked */
    else if (ambient.x + ambient.y + ambient.z > 0.0f || world_shape.x > 0)
        c += mesh_world_light(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, MESH_SCENE_PASS, world_map,
                              world_shape, primary, &lit, &surface, n, ng, view, origin, x, ambient, key);
    for (int i = 0; i < n_lights; ++i) {
        float3 e;
        float distance;
        int casts = light_casts_shadow(lights, i);                      /* meshes block, where it casts */
        float2 u = lamp_uniforms(lights, i, &lit, LAMP_SALT_MESH, casts);
        float3 l = light_at(lights, i, origin, u, &e, &distance);
        if (dot(ng, l) <= 0.0f || dot(n, l) <= 0.0f) continue;
        float radius = light_angular_radius(lights, i, distance);
        float reach = distance;
        float3 ls = shadow_ray(lights, i, u, l, &reach);
        if (dot(ng, ls) <= 0.0f)
            continue;                                 /* that point of the lamp lies below the surface */
        if (casts && mesh_occluded_alpha(MESH_SCENE_PASS, origin, ls, 0.0f, reach,
                                         hash_u32(key ^ (0x68e31da4U * (uint)(i + 1)))))
            continue;
        float visible = 1.0f;
        if (lit.shadows && casts) {
            /* the particles' shadow, marched from where the ray enters their box */
            float3 dl = (float3)(dot(m0.xyz, ls), dot(m1.xyz, ls), dot(m2.xyz, ls));
            float2 tb = ray_box(x, dl, box_lo.xyz, box_hi.xyz);
            float start = fmax(tb.x, 0.0f);
            if (tb.y > start && start < reach)
                visible = shadow_transmittance(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, primary,
                                               1.0f, &lit, x + start * dl, ls, reach - start, (uint)i + 201u);
        }
        c += mesh_lamp_radiance(&surface, n, view, l, e, radius, visible);
    }
#if RENDER_PASSES
    float share = r->transmittance;
    r->emission += share * eh.xyz;                    /* its own light is Emission, as Cycles' */
    r->surface += share * (c - eh.xyz);
    r->albedo += share * surface.reflectance;
    r->denoise_normal += share * (float3)(dot(n, normalize(frame_u.xyz)), dot(n, normalize(frame_v.xyz)),
                                          dot(n, normalize(cam_forward.xyz)));
    if (r->depth_t < 0.0f) {
        r->depth_t = hit.t;
        r->depth_normal = n;
    }
#endif
    r->radiance += r->transmittance * c;
    r->transmittance = 0.0f;
    return lit.accesses;
}
#endif

#if RENDER_PASSES
/* One pass's values of the compositor passes of a pixel (kernels/passes.py): the depth along
 * the camera axis where the opacity first reached 0.5 (the far clip where it never did), the
 * world normal there (the surface's, or -grad rho of the phase there, normalised, every
 * particle read), and the rest as gathered. */
void write_passes(PARTICLE_ARGS, CAMERA_ARGS, const RayState *r, float3 o, float3 d, float3 dw,
                         uint *accesses, global float *out)
{
    float depth = clip.y;
    float3 n = (float3)(0.0f);
    if (r->depth_t >= 0.0f) {
        /* along the view (a panoramic camera's: along the ray, as Cycles) */
        depth = r->depth_t * (panoramic(cam_origin) ? 1.0f : dot(dw, normalize(cam_forward.xyz)));
        n = r->depth_normal;
        if (n.x == 0.0f && n.y == 0.0f && n.z == 0.0f) {
            float3 g = (float3)(0.0f);
            float t = r->depth_t, probe = 0.25f * support / length(d);
            for (int k = 0; k <= DEPTH_NORMAL_PROBES; ++k, t += probe) {
                g = sph_density_gradient(PARTICLE_PASS, o + t * d, r->depth_phase, accesses);
                if (g.x != 0.0f || g.y != 0.0f || g.z != 0.0f) break;
            }
            n = -(g.x * m0.xyz + g.y * m1.xyz + g.z * m2.xyz);
            float len = length(n);
            n = len > 0.0f ? n / len : (float3)(0.0f);
        }
    }
    out[AUX_DEPTH] = depth;
    vstore3(n, 0, out + AUX_NORMAL);
    vstore3(r->albedo, 0, out + AUX_ALBEDO);
    vstore3(r->denoise_normal, 0, out + AUX_DENOISING_NORMAL);
    vstore3(r->emission, 0, out + AUX_EMISSION);
    vstore3(r->scattered, 0, out + AUX_VOLUME_DIRECT);
    vstore3(r->surface, 0, out + AUX_SURFACE);
    for (int k = 0; k < MAX_PHASES; ++k) out[AUX_MATTES + k] = r->matte[k];
}
#endif

/* A Sampler for pixel (px, py), at (lid_x, lid_y) of a group_w wide group of pixels: keys
 * from (pixel, pass, seed) and from the group. */
Sampler group_pixel_sampler(float4 sampling, int px, int py, int full_w, int lid_x, int lid_y, int group_w,
                                   uint pass_index, uint seed)
{
    Sampler s = sampler_full();
    s.p_min = sampling.x;
    s.p_max = sampling.y;
    s.row_stride = sampling.z;
    s.use_cache = sampling.w > 0.5f;
    s.item_key = rng_key((uint)(py * full_w + px), pass_index, seed);
    /* the group is named by the frame pixel of its first item, so strips differ */
    int gx = px - lid_x, gy = py - lid_y;
    s.group_key = rng_key((uint)(gy * full_w + gx) ^ 0x68bc21ebU, pass_index, seed ^ 0x2545f491U);
    s.local_index = (uint)(lid_y * group_w + lid_x);
    return s;
}

/* The same for the work-item's own work-group. */
Sampler pixel_sampler(float4 sampling, int px, int py, int full_w, uint pass_index, uint seed)
{
    return group_pixel_sampler(sampling, px, py, full_w, (int)get_local_id(0), (int)get_local_id(1),
                               (int)get_local_size(0), pass_index, seed);
}

/* One pass over a region of pixels, added into accum (rgb = radiance, a = transmittance).
 * sampling = (p_min, p_max, row stride, interior cache 0/1) of the stochastic selection;
 * p (1, 1) without the cache reads every particle. step_local: the base step; samples every
 * `coarse` base steps (RenderSettings.coarse_step), the ones between where may_hide says a
 * thin feature could hide; interior_step: coarse steps inside one-phase bulk (next_step).
 * bisection_steps: points of each interface search (find_interface); volume_interface_steps:
 * those of a search between two phases drawn without a surface (RenderSettings.
 * locate_volume_interfaces; 0: the split at the first guess, nothing read).
 * accesses[pixel] receives the number of particles read; debug[pixel] the importance p_i and
 * the selection probability p of the samples, averaged with the weight each sample has in
 * the pixel (its share of the opacity): what the paper's Figure 6 shows.
 * aux[pixel * AUX_STRIDE ...] receives this pass's compositor passes (RENDER_PASSES builds
 * only; otherwise aux is not touched and may be a one-element buffer).
 * n_listed > 0: a 1-D launch over pixel_list's n_listed pixels of `region` (y * width + x),
 * every output in the list's order (adaptive screen sampling, kernels/screen.py), each pixel
 * for list_passes passes: work-item i traces pixel_list[i % n_listed] as pass pass_index +
 * i / n_listed traces it (detail first, kernels/adaptive.py: one launch for all of a pixel's
 * samples); 0: a 2-D launch over the region, pixel_list unused. pixel_group: side of the
 * squares of the region whose pixels share the sampler's group key (the work-groups of a 2-D
 * launch). */
kernel void render_pass(PARTICLE_ARGS, float4 box_lo, float4 box_hi, CAMERA_ARGS,
                        global const float4 *materials, global const float4 *tf, global const float4 *pi,
                        float pi_length, global const float4 *lights, int n_lights, float4 ambient,
                        global const float4 *world_map, int4 world_shape, global const float4 *footprint, int bisection_steps, int volume_interface_steps, int4 lighting, float step_local,
                        int interior_step, int coarse, uint seed, uint pass_index,
                        float min_transmittance, float4 sampling, int4 region, int2 full_size,
                        global const uint *pixel_list, int n_listed, int list_passes, int pixel_group,
                        MESH_SCENE_ARGS, global float4 *accum, global uint *accesses, global float2 *debug, global float *aux)
{
    /* lighting: (single scattering, shadows, shadow step in 1/1000 primary steps, sampling
     * factor in 1/1000000) */
    int lx, ly, idx;                                  /* pixel in the region, output entry */
    if (n_listed > 0) {
        /* the pixels of a list (kernels/screen.py), outputs in the list's order */
        idx = get_global_id(0);
        if (idx >= n_listed * list_passes) return;
        uint listed = pixel_list[idx % n_listed];
        pass_index += (uint)(idx / n_listed);
        lx = (int)(listed % (uint)region.z);
        ly = (int)(listed / (uint)region.z);
    } else {                                          /* every pixel of the region */
        lx = get_global_id(0);
        ly = get_global_id(1);
        if (lx >= region.z || ly >= region.w) return;
        idx = ly * region.z + lx;
    }
    int px = region.x + lx, py = region.y + ly;
    uint pixel = (uint)(py * full_size.x + px);       /* in the frame */
    /* the sampler's group is a pixel_group x pixel_group square of the region, whichever
     * work-items trace it, so a pixel's value does not depend on the list it is traced in
     * (in a full launch of a region aligned to them, these are the work-groups) */
    /* a pixel whose rays all miss the particles' box and the meshes' is a miss without its
     * ray (footprint: the outlines of both, kernels/renderer.py _footprints) */
    float reach = 0.5f * FILTER_TENT_WIDTH * filter_width;
    int meets = footprint_meets(footprint, px, py, reach) ||
                footprint_meets(footprint + FOOTPRINT_LINES, px, py, reach);
    Sampler smp = sampler_full();
    uint key = 0u;                                    /* rng_key of (pixel, pass, seed) */
    float3 o = (float3)(0.0f), d = o, ow = o, dw = o;
    float2 t = (float2)(0.0f);
    if (meets) {
        smp = group_pixel_sampler(sampling, px, py, full_size.x, lx % pixel_group, ly % pixel_group, pixel_group,
                                  pass_index, seed);
        smp.density_only = density_only_phases(materials);
        key = smp.item_key;
        camera_ray(CAMERA_PASS, px, py, full_size.x, full_size.y, pass_index, seed, &o, &d, &t, &ow, &dw);
    }
    RayState ray = { (float3)(0.0f), 1.0f };
    /* outside a fisheye's circle (no ray: an empty range) the image is opaque black, as Cycles' */
    if (meets && panoramic(cam_origin) && !(t.y > t.x)) ray.transmittance = 0.0f;
#if RENDER_PASSES
    ray.depth_t = -1.0f;
    ray.depth_phase = -1;
#endif
    float3 debug_sum = (float3)(0.0f);                /* weighted p_i, weighted p, weights */
    uint lit_accesses = 0u;
#if SCENE_MESHES
    MeshHit hit = { -1, 0.0f, 0.0f, 0.0f };
    if (meets) hit = mesh_primary_hit(MESH_SCENE_PASS, ow, dw, t, key);
    if (hit.j >= 0) t.y = hit.t;                      /* nothing behind the surface shows */
#endif

    float2 t_clip = t;
    if (meets && clip_to_box(o, d, box_lo, box_hi, &t)) {
        /* where the ray enters and leaves the particles' box (a support beyond every particle)
         * rather than at a clip plane, no particle reaches the grid points just outside it */
        int box_entry = t.x > t_clip.x, box_exit = t.y < t_clip.y;
        float dt = step_local / length(d);            /* world length of one local step */
        VolumeSample prev = empty_sample();
        /* first sample at a random offset within a coarse step, so banding turns into noise;
         * samples lie every `coarse` base steps from there, and on the base steps between
         * where may_hide says a coarse step could jump a thin feature. The offset is the
         * Reference's jitter plus a whole number of base steps, rotated per pixel and advanced
         * by one each pass (uniform over the coarse step in every pass, over seeds, and the
         * passes cycle through its base steps), so every sample lies on the Reference's grid
         * of the same seed: where
         * both march base steps (across a drawn surface) they bracket it alike, and a lit
         * surface's highlights match the Reference's pass for pass (with a jitter scaled by
         * the coarse step, Quality's one-pass image was RMSE 5.3 from the same-seed Reference
         * on the public set under a sun, 0.3 with coarse steps off) */
        float jitter = step_jitter(pixel, pass_index, seed) +
                       (float)((rotation_bits(pixel, seed, RNG_STREAM_COARSE) + pass_index) % (uint)coarse);
        /* prev: the grid point a coarse step before the first sample, outside the box, so the
         * trapezoids of a uniformly shifted grid over density that is zero beyond the box
         * integrate it without bias whatever the step; ending at the box's entry instead
         * weighted the first sample by less than a step (a density ramp within a step of the
         * box's faces came out thin: a Coarse Step of 3 made a uniform block 2.5 % brighter) */
        float t_prev = box_entry ? t.x + (jitter - (float)coarse) * dt : t.x;
        Lighting lit = { lighting.x, lighting.y, step_local * (lighting.z / 1000.0f),
                         lighting.w / 1000000.0f, rng_uniform(key, RNG_STREAM_LIGHT), 0u, pixel, pass_index,
                         seed, ambient.xyz * ambient.w, world_map, world_shape };
#if SCENE_MESHES
        lit.meshes = mesh_shadows(MESH_SCENE_PASS, m0, m1, m2);
#endif
        int prev_empty = 1;                           /* prev lies where no particle reaches */
        /* base step of prev (at a clip plane, the base step before the first sample), so the
         * first coarse step is checked like the others */
        int prev_step = box_entry ? -coarse : -(int)ceil(jitter);
        /* Cut Away (MAT_CUTAWAY): the surface where the ray meets such a phase before any
         * other is drawn provisionally, the ray as it was before it kept in `uncut`; when
         * anything lies behind (another phase's particles, this phase entered again, a mesh)
         * the ray goes on from `uncut`: the near walls of a container of boundary particles
         * are left out, its far walls, its floor seen from above and what it holds are drawn */
        int met = 0;                                  /* the ray has met a phase that is not cut away */
        int cut_phase = -1;                           /* the phase whose surface is drawn provisionally */
        RayState uncut = ray;
        int pending_step = -1;                        /* a coarse sample waiting for the base steps before it */
        VolumeSample pending = empty_sample();
        float2 pending_p = (float2)(0.0f);            /* its p_i and p, for the debug pass */
        float3 coarse_vec = (float)coarse * (dt * d);   /* one coarse step, local */
        for (int step = 0;;) {
            float ti = t.x + (step + jitter) * dt;
            /* the first grid point past the box's exit closes the last segment, as the one
             * before the entry opens the first: no particle reaches it */
            int beyond = ti >= t.y;
            if (beyond && (prev_empty || !box_exit)) break;
            float3 x = o + ti * d;
            int cell = beyond ? -1 : cell_index_at(x, grid_dims, grid_origin);
            uint flags = cell >= 0 ? cell_flags[cell] : 0u;
            if (pending_step < 0 && !(flags & CELL_NEAR) && prev_empty) {
                /* empty after empty: a segment with nothing in it, which changes nothing,
                 * unless the coarse step jumped over a corner that particles reach */
                if (coarse > 1 && step > prev_step + 1 &&
                    may_hide(cell_flags, grid_dims, grid_origin, materials, -1, -1, o, d, t_prev, dt, step - prev_step)) {
                    pending = empty_sample();
                    pending_step = step;
                    step = prev_step + 1;
                    continue;
                }
                t_prev = ti;
                prev_step = step;
                step += cut_phase >= 0 ? 1 : coarse;    /* base steps behind a provisional surface */
                continue;
            }
            int cur_empty = !(flags & CELL_NEAR);
            VolumeSample cur;
            if (step == pending_step) {
                cur = pending;                        /* evaluated before the base steps in front of it */
                pending_step = -1;
                smp.last_importance = pending_p.x;
                smp.last_p = pending_p.y;
            } else if (beyond) {
                cur = empty_sample();
            } else {
                cur = primary_sample(PARTICLE_PASS, materials, tf, lights, n_lights, box_lo, box_hi, m0, m1, m2,
                                     sampling, &smp, &lit, ray.transmittance, flags, cell, x, ow + ti * dw, dw);
            }
            /* a coarse step may jump a thin feature between its ends, or cross a drawn surface,
             * whose segment is composited as two volumes of its ends' constant densities (the
             * density's ramp at a free surface lies within it): march the base steps in front
             * of this sample first (coarse surface segments left Fast and Quality at RMSE 2.3-2.5
             * from the Reference on the public set after 16 passes, the Reference at 1.5) */
            if (coarse > 1 && pending_step < 0 && step > prev_step + 1 &&
                ((prev.phase != cur.phase && (draws_surface(materials, prev.phase) ||
                                              draws_surface(materials, cur.phase))) ||
                 may_hide(cell_flags, grid_dims, grid_origin, materials, prev.phase, cur.phase, o, d, t_prev, dt,
                          step - prev_step))) {
                pending = cur;
                pending_step = step;
                pending_p = (float2)(smp.last_importance, smp.last_p);
                step = prev_step + 1;
                continue;
            }
            if (cut_phase >= 0 && ((cur.material >= 0 && cur.material != cut_phase) ||
                                   (cur.phase == cut_phase && prev.phase != cut_phase))) {
                ray = uncut;                          /* something lies behind the cut surface */
                cut_phase = -1;
                met = 1;
            }
            int advance = pending_step >= 0 ? 1 :
                coarse * next_step(cell_flags, grid_dims, grid_origin, flags, x, coarse_vec, interior_step);
            float len = ti - t_prev;
            float share;
            if (same_segment(materials, prev.phase, cur.phase)) {
                /* homogeneous segment: pre-integrated, or the trapezoid of the two ends */
                if (cur.phase >= 0 && cur.material == prev.material &&
                    MAT_HAS_TRANSFER(cur.phase) > 0.5f && MAT_VISIBLE(cur.phase) > 0.5f)
                    share = composite_preintegrated(pi, materials, prev, cur, t_prev, len, pi_length, &ray);
                else
                    share = composite_trapezoid(&ray, prev, cur, t_prev, len);
            } else {
                /* interface: old volume, surface of the new phase, new volume (Figure 1b); where
                 * neither phase draws a surface, only the split between two volumes is placed */
                int steps = draws_surface(materials, prev.phase) || draws_surface(materials, cur.phase) ?
                            bisection_steps : volume_interface_steps;
                Interface is = find_interface(PARTICLE_PASS, materials, o, d, t_prev, ti, &prev, &cur,
                                              steps, &smp.accesses);
                float ts = is.t;
                share = composite_volume(&ray, prev, t_prev, ts - t_prev);
                if (cur.phase >= 0 && !met && MAT_CUTAWAY(cur.phase) > 0.5f) {
                    uncut = ray;
                    cut_phase = cur.phase;
                }
                if (cur.phase >= 0)
                    share += composite_surface(PARTICLE_PASS, materials, tf, lights, n_lights, ambient.xyz,
                                               box_lo, box_hi, CAMERA_PASS, &smp, &lit, cur.phase,
                                               o + ts * d, ow + ts * dw, -dw, &is, &ray, &smp.accesses);
                share += composite_volume(&ray, cur, ts, ti - ts);
            }
            if (cur.material >= 0)
                debug_sum += share * (float3)(smp.last_importance, smp.last_p, 1.0f);
            if (cur.material >= 0 && MAT_CUTAWAY(cur.material) <= 0.5f)
                met = 1;
            prev = cur;
            prev_empty = cur_empty;
            t_prev = ti;
            prev_step = step;
            /* behind a provisional surface, base steps: whether anything follows it (a gap
             * between two walls, the water behind) is then decided on the Reference's samples,
             * not jumped by a coarse step (Fast's image of a real tank was RMSE 3.95 from the
             * Reference along the cut's edges with coarse steps there, 1.07 without) */
            step += cut_phase >= 0 ? 1 : advance;
            /* early termination on what the ray would be without a provisional surface */
            if (beyond || (cut_phase >= 0 ? uncut.transmittance : ray.transmittance) < min_transmittance) break;
        }
#if SCENE_MESHES
        if (cut_phase >= 0 && hit.j >= 0)
            ray = uncut;                              /* a mesh behind the cut surface */
        /* the piece between the last sample and a surface inside the box (a ray that leaves
         * the box first ends as without meshes: there the piece is empty) */
        if (hit.j >= 0 && t.y == hit.t && t_prev < t.y && ray.transmittance >= min_transmittance)
            composite_volume(&ray, prev, t_prev, t.y - t_prev);
#endif
        lit_accesses = lit.accesses;
    }
#if SCENE_MESHES
    if (hit.j >= 0 && ray.transmittance >= min_transmittance)
        lit_accesses += shade_mesh_hit(PARTICLE_PASS, materials, tf, lights, n_lights, ambient.xyz, world_map,
                                       world_shape, box_lo, box_hi,
                                       CAMERA_PASS, MESH_SCENE_PASS, &smp, lighting, step_local, key,
                                       (uint3)(pixel, pass_index, seed), hit, ow, dw,
                                       &ray);
#endif
    accum[idx] += (float4)(ray.radiance, ray.transmittance);
#if RENDER_PASSES
    write_passes(PARTICLE_PASS, CAMERA_PASS, &ray, o, d, dw, &smp.accesses, aux + idx * AUX_STRIDE);
#endif
    accesses[2 * idx] = smp.accesses;
    accesses[2 * idx + 1] = lit_accesses;
    debug[idx] = debug_sum.z > 0.0f ? debug_sum.xy / debug_sum.z : (float2)(0.0f);
}

/* Column density: integral of rho (all phases, or one) along each camera ray between the
 * clip planes, by the midpoint rule at a jittered offset. */
kernel void column_density(PARTICLE_ARGS, float4 box_lo, float4 box_hi, CAMERA_ARGS,
                           float step_local, uint seed, uint pass_index, float4 sampling, uint phase_mask,
                           int4 region, int2 full_size, global float *out)
{
    int lx = get_global_id(0), ly = get_global_id(1);
    if (lx >= region.z || ly >= region.w) return;
    int px = region.x + lx, py = region.y + ly;
    Sampler smp = pixel_sampler(sampling, px, py, full_size.x, pass_index, seed);   /* p_t = 1 */
    smp.use_cache = 0;             /* column density is a linear quantity: never approximated */
    float3 o, d, ow, dw;
    float2 t;
    camera_ray(CAMERA_PASS, px, py, full_size.x, full_size.y, pass_index, seed, &o, &d, &t, &ow, &dw);
    float sum = 0.0f;
    if (clip_to_box(o, d, box_lo, box_hi, &t)) {
        float dt = step_local / length(d);
        float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
        float jitter = step_jitter((uint)(py * full_size.x + px), pass_index, seed);
        for (int step = 0;; ++step) {
            float ti = t.x + (step + jitter) * dt;
            if (ti >= t.y) break;
            if (!sph_densities(PARTICLE_PASS, &smp, o + ti * d, rho, attr, vol)) continue;
            float r = 0.0f;
            for (int k = 0; k < MAX_PHASES; ++k)
                if (phase_mask & (1u << k)) r += rho[k];
            sum += r * dt;
        }
    }
    out[ly * region.z + lx] = sum;
}

/* Densities, attribute sums and density gradients at arbitrary points (local space); the
 * sums (not the gradients) sampled as `sampling` says, p_t = 1, keyed by (point, pass, seed). */
kernel void evaluate_points(PARTICLE_ARGS, global const float4 *points, uint n_points,
                            float4 sampling, uint seed, uint pass_index, int with_gradients,
                            global float *rho_out, global float *attr_out, global float4 *grad_out)
{
    uint q = get_global_id(0);
    if (q >= n_points) return;
    float3 x = points[q].xyz;
    float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
    Sampler smp = pixel_sampler(sampling, (int)q, 0, 1, pass_index, seed);
    sph_densities(PARTICLE_PASS, &smp, x, rho, attr, vol);
    for (int k = 0; k < MAX_PHASES; ++k) {
        rho_out[q * MAX_PHASES + k] = rho[k];
        attr_out[q * MAX_PHASES + k] = attr[k];
        uint unused = 0u;
        grad_out[q * MAX_PHASES + k] = with_gradients && rho[k] > 0.0f ?
            (float4)(sph_density_gradient(PARTICLE_PASS, x, k, &unused), 0.0f) : (float4)(0.0f);
    }
}

/* ---- Adaptive screen sampling's fills (kernels/screen.py refine, _fill) ------------------
 * One work-item per block (rows y0..y1, columns x0..x1 of the window: blocks[b] = (y0, y1, x0,
 * x1)): the bilinear interpolation of its four traced corners into the pixels it owns (short
 * of its top row and right column, but for the region's last row and column, last = (row,
 * column) in the window), and filled[pixel] = 1. f: the weights i / side of a side of
 * `side_stride` - 1 pixels at most, f[side * side_stride + i] (screen.py's, from the host);
 * 1 - f here. The same products and sums as screen.py's NumPy, each rounded on its own (no
 * contraction into fused multiply-adds), so the pixels are the host's bit for bit: at the top
 * row and right column the weights 0 and 1 give the host's top row, right column and corner. */
kernel void screen_fill(global const int4 *blocks, int n_blocks, int2 last, int width, int channels,
                        global const float *f, int side_stride, global const float *payload, global float *out,
                        global uchar *filled)
{
#pragma OPENCL FP_CONTRACT OFF
    int b = get_global_id(0);
    if (b >= n_blocks) return;
    int4 k = blocks[b];
    int bh = k.y - k.x, bw = k.w - k.z;
    int rows = maxi(bh, 1) + (bh > 0 && k.y == last.x), cols = maxi(bw, 1) + (bw > 0 && k.w == last.y);
    size_t first = (size_t)k.x * width + k.z;
    global const float *c00 = payload + first * channels, *c01 = payload + (first + bw) * channels;
    global const float *c10 = payload + (first + (size_t)bh * width) * channels;
    global const float *c11 = payload + (first + (size_t)bh * width + bw) * channels;
    for (int i = 0; i < rows; ++i) {
        float fy = f[bh * side_stride + i], gy = 1.0f - fy;
        for (int j = 0; j < cols; ++j) {
            float fx = f[bw * side_stride + j], gx = 1.0f - fx;
            size_t p = first + (size_t)i * width + j;
            for (int c = 0; c < channels; ++c) {
                float bottom = gx * c00[c] + fx * c01[c];
                float top = gx * c10[c] + fx * c11[c];
                float v = gy * bottom;
                v += fy * top;
                out[p * channels + c] = v;
            }
            filled[p] = 1;
        }
    }
}
