/* Test probes: kernels that expose single steps of the renderer (the sampler's row selection,
 * the interface search, the phase function, the shadow optical depth, the grid's neighbour
 * sets) so tests can check them directly. Built after common.cl and render.cl
 * (kernels/device.py PROGRAM_SOURCES); nothing in a render uses them (kernels/probes.py). */

/* For tests: number of particles within the support of each query point, the sum and xor of
 * their original indices (a cheap fingerprint of the neighbour set), and the particles read
 * to find them. */
kernel void grid_neighbour_fingerprint(PARTICLE_ARGS, global const uint *sorted_index,
                                       global const float4 *queries, uint n_queries,
                                       global uint4 *result)
{
    uint q = get_global_id(0);
    if (q >= n_queries) return;
    float3 x = queries[q].xyz;
    uint count = 0, sum = 0, xr = 0, reads = 0;
    FOR_EACH_SUPPORT_ROW(x, start, end) {
        reads += end - start;
        for (uint i = start; i < end; ++i) {
            float3 d = pos_mass[i].xyz - x;
            if (dot(d, d) < support * support) {
                ++count; sum += sorted_index[i]; xr ^= sorted_index[i];
            }
        }
    }
    result[q] = (uint4)(count, sum, xr, reads);
}

/* For tests: the systematic sample the sampler takes from a row of `count` particles, one per
 * work-item and pass (pass = get_global_id(1)): (first, stride, taken), the particles
 * floor(first + j stride) < count. */
kernel void probe_row_selection(float p, uint count, uint seed, global float4 *out)
{
    int item = get_global_id(0), pass_index = get_global_id(1);
    Sampler smp = pixel_sampler((float4)(p, p, 0.0f, 0.0f), item, 0, get_global_size(0), (uint)pass_index, seed);
    float stride = 1.0f / p, first = row_start(&smp, 1u, stride);
    uint taken = 0u;
    for (float f = first; f < (float)count; f += stride) ++taken;
    out[pass_index * get_global_size(0) + item] = (float4)(first, stride, (float)taken, 0.0f);
}

/* The phase, densities and runner-up at x, every particle read (what render_pass knows of a
 * segment's ends near an interface). */
VolumeSample interface_end(PARTICLE_ARGS, global const float4 *materials, float3 x)
{
    float rho[MAX_PHASES], attr[MAX_PHASES], vol[MAX_PHASES];
    VolumeSample s = empty_sample();
    Sampler full = sampler_full();
    sph_densities(PARTICLE_PASS, &full, x, rho, attr, vol);
    s.material = dominant_phase(rho, &s.rho);
    s.phase = phase_label(materials, s.material, s.rho);
    s.exact = 1;
    s.next = runner_up(rho, s.material, &s.rho_next);
    return s;
}

/* For tests: the interface the renderer finds between t_a and t_b on ray (o, d) (local
 * space), and its shading normal -grad rho / |grad rho| of the phase entered (local). */
kernel void probe_interfaces(PARTICLE_ARGS, global const float4 *materials, global const float4 *origins,
                             global const float4 *directions, uint n_rays, int target_phase, int steps,
                             global float4 *out)
{
    uint r = get_global_id(0);
    if (r >= n_rays) return;
    float3 o = origins[r].xyz, d = directions[r].xyz;
    uint unused = 0u;
    float t_a = origins[r].w, t_b = directions[r].w;
    VolumeSample a = interface_end(PARTICLE_PASS, materials, o + t_a * d);
    VolumeSample b = interface_end(PARTICLE_PASS, materials, o + t_b * d);
    b.phase = target_phase;
    Interface is = find_interface(PARTICLE_PASS, materials, o, d, t_a, t_b, &a, &b, steps, &unused);
    float ts = is.t;
    float3 g = is.have ? is.grad_b : sph_density_gradient(PARTICLE_PASS, o + ts * d, target_phase, &unused);
    float len = length(g);
    out[2 * r] = (float4)(o + ts * d, ts);
    out[2 * r + 1] = (float4)(len > 0.0f ? -g / len : (float3)(0.0f), 0.0f);
}

/* For tests: the Henyey-Greenstein phase function at given cosines. */
kernel void probe_hg(float g, global const float *cos_theta, uint n, global float *out)
{
    uint i = get_global_id(0);
    if (i < n) out[i] = henyey_greenstein(cos_theta[i], g);
}

/* For tests: henyey_greenstein_direction about the unit vector `view` for each pair of uniforms. */
kernel void probe_hg_direction(float g, float4 view, global const float2 *uniforms, uint n, global float4 *out)
{
    uint i = get_global_id(0);
    if (i < n) out[i] = (float4)(henyey_greenstein_direction(view.xyz, g, uniforms[i]), 0.0f);
}

/* For tests: optical depth along the shadow ray from each local point toward light 0,
 * sampled like a shadow ray from a volume (p x factor, p_t = 1), keyed by
 * (point, pass, seed); accesses receives the particles read. */
kernel void probe_shadow_depth(PARTICLE_ARGS, global const float4 *materials, global const float4 *tf,
                               float4 box_lo, float4 box_hi, float4 m0, float4 m1, float4 m2,
                               global const float4 *lights, global const float4 *points_local,
                               global const float4 *points_world, uint n, float4 sampling, float factor,
                               float step_local, uint seed, uint pass_index, global float *out,
                               global uint *accesses)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    Sampler smp = pixel_sampler(sampling, (int)i, 0, 1, pass_index, seed);
    Lighting lit = { 1, 1, step_local, factor, 0.5f, 0u, i, pass_index, seed };
    float3 e;
    float distance;
    float3 l = light_at(lights, 0, points_world[i].xyz, (float2)(0.5f), &e, &distance);
    float tau_half[2];
    shadow_optical_depth(PARTICLE_PASS, materials, tf, box_lo, box_hi, m0, m1, m2, &smp, factor, &lit,
                         points_local[i].xyz, l, distance, 1u, tau_half);
    out[i] = tau_half[0] + tau_half[1];
    accesses[i] = lit.accesses;
}

/* For tests: light_at of light 0 at each world point with its uniforms: direction (xyz) and
 * distance (w), irradiance (xyz). */
kernel void probe_light(global const float4 *lights, global const float4 *points_world, global const float2 *uniforms,
                        uint n, global float4 *direction, global float4 *irradiance)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    float3 e;
    float distance;
    float3 l = light_at(lights, 0, points_world[i].xyz, uniforms[i], &e, &distance);
    direction[i] = (float4)(l, distance);
    irradiance[i] = (float4)(e, 0.0f);
}
