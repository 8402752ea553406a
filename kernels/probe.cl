/* Device self-check: a small kernel that exercises the header, a build define and
 * float3 math. `hairocl devices --check` and the packaging tests run it. */
#ifndef PROBE_SCALE
#error "probe.cl needs -D PROBE_SCALE=<float>"
#endif

__kernel void probe_rotate(__global const float *rot, __global const float *xyz,
                           __global float *out, const int n)
{
    int i = get_global_id(0);
    if (i >= n) return;
    float3 p = vload3(i, xyz);
    float3 q = mat3_mul(rot, p) * (float)(PROBE_SCALE);
    vstore3(q, i, out);
}
