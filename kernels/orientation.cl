/* Orientation filter bank (ALGORITHM.md, 2D orientation), one scale per launch.
 *
 * The rotated anisotropic first-derivative-of-Gaussian kernels K_theta are steered from
 * an angular-harmonic basis: K_theta = sum_m a_m(r) sin(m (phi - theta)), m odd, so
 * the response at any angle is sum_m cos(m theta) S_m - sin(m theta) C_m with S_m, C_m
 * the image correlated with a_m sin(m phi) and a_m cos(m phi). The cost is NB basis
 * correlations per pixel, whatever the number of angles K.
 *
 * Per pixel: F_i = |R(theta_i)|, theta* = argmax refined by a parabola, floor-removed
 * variance, confidence = min(1/var, MAX_CONF), 0 outside the hair mask. A second scale
 * launched with COMBINE keeps, per pixel, the scale whose confidence is higher.
 */
#if !defined(RADIUS) || !defined(NTAPS) || !defined(NB) || !defined(NANGLES) || \
    !defined(TILE) || !defined(MAX_CONF) || !defined(COMBINE) || !defined(MIN_RESPONSE)
#error "orientation.cl needs -D RADIUS, NTAPS, NB, NANGLES, TILE, MAX_CONF, MIN_RESPONSE, COMBINE"
#endif

#define NH (NB / 2)
#define SPAN (TILE + 2 * RADIUS)

/* F(theta_i) = |sum_m cos(m theta_i) S_m - sin(m theta_i) C_m| */
inline float response(const float *acc, __constant const float *trig, const int i)
{
    float r = 0.0f;
    for (int h = 0; h < NH; ++h)
        r += trig[(i * NH + h) * 2] * acc[2 * h] - trig[(i * NH + h) * 2 + 1] * acc[2 * h + 1];
    return fabs(r);
}

__kernel __attribute__((reqd_work_group_size(TILE, TILE, 1)))
void orientation_bank(__global const float *images,   /* [N, H, W] luminance */
                      __global const uchar *mask,     /* [N, H, W] labels, or 1 byte */
                      const int use_mask,
                      __global const int2 *taps,      /* [NTAPS] (dx, dy) */
                      __global const float *weights,  /* [NTAPS, NB]: S_1, C_1, S_3, C_3, ... */
                      __constant const float *trig,   /* [NANGLES, NH, 2] cos, sin of m theta */
                      const int W, const int H,
                      __global float *theta, __global float *variance,
                      __global float *confidence)
{
    __local float tile[SPAN * SPAN];
    const int lx = get_local_id(0), ly = get_local_id(1);
    const int x0 = get_group_id(0) * TILE - RADIUS, y0 = get_group_id(1) * TILE - RADIUS;
    const int n = get_global_id(2);
    __global const float *img = images + (size_t)n * W * H;
    for (int j = ly; j < SPAN; j += TILE)
        for (int i = lx; i < SPAN; i += TILE)
            tile[j * SPAN + i] = fetch_clamped(img, W, H, x0 + i, y0 + j);
    barrier(CLK_LOCAL_MEM_FENCE);

    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= W || y >= H) return;

    float acc[NB];
    for (int b = 0; b < NB; ++b) acc[b] = 0.0f;
    const int cx = lx + RADIUS, cy = ly + RADIUS;
    for (int t = 0; t < NTAPS; ++t) {
        const int2 d = taps[t];
        const float v = tile[(cy + d.y) * SPAN + cx + d.x];
        __global const float *w = weights + t * NB;
        for (int b = 0; b < NB; ++b) acc[b] = fma(w[b], v, acc[b]);
    }

    /* pass 1: the response curve's peak and floor */
    float fhi = -1.0f, flo = INFINITY;
    int imax = 0;
    for (int i = 0; i < NANGLES; ++i) {
        const float r = response(acc, trig, i);
        if (r > fhi) { fhi = r; imax = i; }
        flo = fmin(flo, r);
    }
    /* the peak's neighbours, for the parabola */
    float fn[2];
    for (int s = 0; s < 2; ++s) {
        const int i = (imax + (s == 0 ? NANGLES - 1 : 1)) % NANGLES;
        fn[s] = response(acc, trig, i);
    }
    const float step = HAIROCL_PI / (float)NANGLES;
    const float denom = fn[0] - 2.0f * fhi + fn[1];
    float delta = denom < 0.0f ? 0.5f * (fn[0] - fn[1]) / denom : 0.0f;
    delta = clamp(delta, -0.5f, 0.5f);
    const float th = wrap_pi(((float)imax + delta) * step);

    /* pass 2: floor-removed variance about theta* */
    float num = 0.0f, den = 0.0f;
    for (int i = 0; i < NANGLES; ++i) {
        const float f = response(acc, trig, i) - flo;
        float dd = fabs((float)i * step - th);
        dd = fmin(dd, HAIROCL_PI - dd);
        num += dd * dd * f;
        den += f;
    }
    const float flat_var = HAIROCL_PI * HAIROCL_PI / 12.0f;  /* uniform on [-pi/2, pi/2) */
    const int textured = (fhi - flo) > (float)MIN_RESPONSE;
    const float var = textured ? fmax(num / den, 1e-12f) : flat_var;
    float conf = textured ? fmin(1.0f / var, (float)MAX_CONF) : 0.0f;
    const size_t p = (size_t)n * W * H + (size_t)y * W + x;
    if (use_mask && mask[p] != 2) conf = 0.0f;
#if COMBINE
    if (!(conf > confidence[p])) return;
#endif
    theta[p] = th;
    variance[p] = var;
    confidence[p] = conf;
}
