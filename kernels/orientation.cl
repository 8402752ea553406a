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
    !defined(LX) || !defined(LY) || !defined(PX) || !defined(MAX_CONF) || \
    !defined(COMBINE) || !defined(MIN_RESPONSE)
#error "orientation.cl needs -D RADIUS, NTAPS, NB, NANGLES, LX, LY, PX, MAX_CONF, MIN_RESPONSE, COMBINE"
#endif

#define NH (NB / 2)
#if PX == 4
#define VEC float4
#define VLOAD vload4
#define VSTORE vstore4
#elif PX == 8
#define VEC float8
#define VLOAD vload8
#define VSTORE vstore8
#elif PX == 16
#define VEC float16
#define VLOAD vload16
#define VSTORE vstore16
#else
#error "PX must be 4, 8 or 16"
#endif

/* lane p of a vector, p not a compile-time constant */
inline float lane_of(const VEC v, const int p)
{
    float tmp[PX];
    VSTORE(v, 0, tmp);
    return tmp[p];
}
#define LANE(v, p) lane_of((v), (p))
#define TW (LX * PX)               /* tile width in pixels: PX pixels per work-item */
#define SPANX (TW + 2 * RADIUS)
#define SPANY (LY + 2 * RADIUS)

/* F(theta_i) = |sum_m cos(m theta_i) S_m - sin(m theta_i) C_m| */
inline float response(const float *acc, __constant const float *trig, const int i)
{
    float r = 0.0f;
    for (int h = 0; h < NH; ++h)
        r += trig[(i * NH + h) * 2] * acc[2 * h] - trig[(i * NH + h) * 2 + 1] * acc[2 * h + 1];
    return fabs(r);
}

/* The response curve's analysis for one pixel, written to the maps at index p. */
inline void finish_pixel(const float *acc, __constant const float *trig, const size_t p,
                         const int use_mask, __global const uchar *mask,
                         __global float *theta, __global float *variance,
                         __global float *confidence)
{
    /* the response curve, its peak and floor */
    float F[NANGLES];
    float fhi = -1.0f, flo = INFINITY;
    int imax = 0;
    for (int i = 0; i < NANGLES; ++i) {
        const float r = response(acc, trig, i);
        F[i] = r;
        if (r > fhi) { fhi = r; imax = i; }
        flo = fmin(flo, r);
    }
    /* the parabola through the peak and its neighbours */
    const float fm = F[(imax + NANGLES - 1) % NANGLES];
    const float fp = F[(imax + 1) % NANGLES];
    const float step = HAIROCL_PI / (float)NANGLES;
    const float denom = fm - 2.0f * fhi + fp;
    float delta = denom < 0.0f ? 0.5f * (fm - fp) / denom : 0.0f;
    delta = clamp(delta, -0.5f, 0.5f);
    const float th = wrap_pi(((float)imax + delta) * step);

    /* floor-removed variance about theta* */
    float num = 0.0f, den = 0.0f;
    for (int i = 0; i < NANGLES; ++i) {
        const float f = F[i] - flo;
        float dd = fabs((float)i * step - th);
        dd = fmin(dd, HAIROCL_PI - dd);
        num += dd * dd * f;
        den += f;
    }
    const float flat_var = HAIROCL_PI * HAIROCL_PI / 12.0f;  /* uniform on [-pi/2, pi/2) */
    const int textured = (fhi - flo) > (float)MIN_RESPONSE;
    const float var = textured ? fmax(num / den, 1e-12f) : flat_var;
    float conf = textured ? fmin(1.0f / var, (float)MAX_CONF) : 0.0f;
    if (use_mask && mask[p] != 2) conf = 0.0f;
#if COMBINE
    if (!(conf > confidence[p])) return;
#endif
    theta[p] = th;
    variance[p] = var;
    confidence[p] = conf;
}

__kernel __attribute__((reqd_work_group_size(LX, LY, 1)))
void orientation_bank(__global const float *images,   /* [N, H, W] luminance */
                      __global const uchar *mask,     /* [N, H, W] labels, or 1 byte */
                      const int use_mask,
                      __global const int2 *taps,      /* [NTAPS] (dx, dy), half plane, row by row */
                      __global const float *weights,  /* [NTAPS, NB]: S_1, C_1, S_3, C_3, ... */
                      __constant const float *trig,   /* [NANGLES, NH, 2] cos, sin of m theta */
                      const int W, const int H,
                      __global float *theta, __global float *variance,
                      __global float *confidence)
{
    __local float tile[SPANX * SPANY];
    const int lx = get_local_id(0), ly = get_local_id(1);
    const int gx = get_group_id(0) * TW, gy = get_group_id(1) * LY;
    const int n = get_global_id(2);
    __global const float *img = images + (size_t)n * W * H;
    for (int j = ly; j < SPANY; j += LY)
        for (int i = lx; i < SPANX; i += LX)
            tile[j * SPANX + i] = fetch_clamped(img, W, H, gx - RADIUS + i, gy - RADIUS + j);
    barrier(CLK_LOCAL_MEM_FENCE);

    const int xb = gx + lx * PX, y = gy + ly;
    if (xb >= W || y >= H) return;

    VEC acc[NB];
    for (int b = 0; b < NB; ++b) acc[b] = (VEC)(0.0f);
    const int cx = lx * PX + RADIUS, cy = ly + RADIUS;
    /* every basis function is odd (m odd): w(-d) = -w(d), so each tap d of the half
       plane stands for the pair and multiplies I(x + d) - I(x - d); PX pixels of a row
       share each weight, one vector lane each */
    for (int t = 0; t < NTAPS; ++t) {
        const int2 d = taps[t];
        const VEC v = VLOAD(0, tile + (cy + d.y) * SPANX + cx + d.x)
                    - VLOAD(0, tile + (cy - d.y) * SPANX + cx - d.x);
        __global const float *w = weights + t * NB;
        for (int b = 0; b < NB; ++b) acc[b] = fma((VEC)(w[b]), v, acc[b]);
    }

    for (int p = 0; p < PX; ++p) {
        if (xb + p >= W) break;
        float a[NB];
        for (int b = 0; b < NB; ++b) a[b] = LANE(acc[b], p);
        finish_pixel(a, trig, (size_t)n * W * H + (size_t)y * W + xb + p, use_mask, mask,
                     theta, variance, confidence);
    }
}
