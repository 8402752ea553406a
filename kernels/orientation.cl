/* Orientation filter bank (ALGORITHM.md, 2D orientation), one scale per launch.
 *
 * The rotated anisotropic derivative-of-Gaussian kernels K_theta are steered from an
 * angular-harmonic basis. The odd kernel (first derivative across the strand: edges) is
 * K_theta = sum_m a_m(r) sin(m (phi - theta)), m odd; the even one (second derivative:
 * lines, a strand's crest) is sum_m b_m(r) cos(m (phi - theta)), m even. Either way the
 * response at any angle is sum_m cos(m theta) U_m - sin(m theta) V_m with U_m, V_m the
 * image correlated with two basis functions per harmonic; the cost is NB basis
 * correlations per pixel and parity, whatever the number of angles K.
 *
 * PARITY: 1 odd, 2 even, 3 both as a quadrature pair, F = sqrt(odd^2 + even^2) (phase-
 * free: a strand's edges and crest answer alike). Per pixel: F_i = |R(theta_i)| (or the
 * pair's energy), theta* = argmax refined by a parabola, floor-removed variance,
 * confidence = min(1/var, MAX_CONF), 0 outside the hair mask. A second scale launched
 * with COMBINE keeps, per pixel, the scale whose confidence is higher. With NSC > 1 one
 * launch runs NSC scales on one tap list (the largest scale's; the smaller ones' weights
 * are zero past their discs) and their curves are summed before the analysis,
 * F_i = sum_s F_i^s (orientation.scales = "sum").
 */
#if !defined(RADIUS) || !defined(NTAPS) || !defined(NB) || !defined(NANGLES) || \
    !defined(LX) || !defined(LY) || !defined(PX) || !defined(RY) || !defined(MAX_CONF) || \
    !defined(COMBINE) || !defined(MIN_RESPONSE) || !defined(PARITY)
#error "orientation.cl needs -D RADIUS, NTAPS, NB, NANGLES, LX, LY, PX, RY, MAX_CONF, MIN_RESPONSE, COMBINE, PARITY"
#endif
#if PARITY < 1 || PARITY > 3
#error "PARITY must be 1 (odd), 2 (even) or 3 (both)"
#endif

#ifndef NSC
#define NSC 1
#endif
#define NH (NB / 2)
#define ODD (PARITY & 1)
#define EVEN ((PARITY & 2) >> 1)
#define NW1 (NB * (ODD + EVEN))     /* weights per tap and scale: the odd basis, then the even one */
#define NW (NW1 * NSC)              /* weights per tap: scale after scale */
#define EOFF (NB * ODD)             /* where the even basis starts in a tap's weights */
#if PX == 4
#define VEC float4
#define VINT int4
#define VLOAD vload4
#define VSTORE vstore4
#elif PX == 8
#define VEC float8
#define VINT int8
#define VLOAD vload8
#define VSTORE vstore8
#elif PX == 16
#define VEC float16
#define VINT int16
#define VLOAD vload16
#define VSTORE vstore16
#else
#error "PX must be 4, 8 or 16"
#endif

#define TW (LX * PX)               /* tile width in pixels: PX pixels per work-item */
#define SPANX (TW + 2 * RADIUS)
#define TH (LY * RY)               /* tile height in pixels: RY rows per work-item */
#define SPANY (TH + 2 * RADIUS)

/* The response curves of PX pixels at once, R_i = sum_m cos(m theta_i) U_m -
 * sin(m theta_i) V_m per parity, F_i = |R_i| or the pair's energy; and their analysis:
 * theta* (argmax and parabola), the floor-removed variance and the confidence, each a
 * vector of PX lanes. acc holds NW accumulators: the odd basis, then the even one. */
inline VEC steer(const VEC *acc, __constant const float *trig, const int i)
{
    VEC r = (VEC)(0.0f);
    for (int h = 0; h < NH; ++h)
        r += trig[(i * NH + h) * 2] * acc[2 * h] - trig[(i * NH + h) * 2 + 1] * acc[2 * h + 1];
    return r;
}

inline VEC curve_one(const VEC *acc, __constant const float *trig,
                     __constant const float *trig_e, const int i)
{
#if PARITY == 1
    return fabs(steer(acc, trig, i));
#elif PARITY == 2
    return fabs(steer(acc, trig_e, i));
#else
    const VEC o = steer(acc, trig, i), e = steer(acc + EOFF, trig_e, i);
    return sqrt(o * o + e * e);
#endif
}

inline VEC curve_at(const VEC *acc, __constant const float *trig,
                    __constant const float *trig_e, const int i)
{
    VEC f = curve_one(acc, trig, trig_e, i);
    for (int s = 1; s < NSC; ++s) f += curve_one(acc + s * NW1, trig, trig_e, i);
    return f;
}

inline void analyse(const VEC *acc, __constant const float *trig,
                    __constant const float *trig_e,
                    VEC *theta_out, VEC *var_out, VEC *conf_out)
{
    /* pass 1: peak, floor, and the peak's two neighbours, tracked as the curve goes by
       (no per-angle storage: the curve is cheap to evaluate again) */
    VEC prev = curve_at(acc, trig, trig_e, NANGLES - 1), first = (VEC)(0.0f);
    VEC fhi = (VEC)(-1.0f), flo = (VEC)(INFINITY), imax = (VEC)(0.0f);
    VEC fm = (VEC)(0.0f), fp = (VEC)(0.0f);
    VINT pending = (VINT)(0);
    for (int i = 0; i < NANGLES; ++i) {
        const VEC r = curve_at(acc, trig, trig_e, i);
        if (i == 0) first = r;
        fp = select(fp, r, pending);
        const VINT up = isgreater(r, fhi);
        pending = up;
        fm = select(fm, prev, up);
        imax = select(imax, (VEC)((float)i), up);
        fhi = fmax(fhi, r);
        flo = fmin(flo, r);
        prev = r;
    }
    fp = select(fp, first, pending);  /* a peak at the last angle wraps to the first */
    const float step = HAIROCL_PI / (float)NANGLES;
    const VEC denom = fm - 2.0f * fhi + fp;
    VEC delta = select((VEC)(0.0f), 0.5f * (fm - fp) / denom, isless(denom, (VEC)(0.0f)));
    delta = clamp(delta, -0.5f, 0.5f);
    VEC th = (imax + delta) * step;
    th = select(th, th + HAIROCL_PI, isless(th, (VEC)(0.0f)));
    th = select(th, th - HAIROCL_PI, isgreaterequal(th, (VEC)(HAIROCL_PI)));

    VEC num = (VEC)(0.0f), den = (VEC)(0.0f);
    for (int i = 0; i < NANGLES; ++i) {
        const VEC f = curve_at(acc, trig, trig_e, i) - flo;
        VEC dd = fabs((float)i * step - th);
        dd = fmin(dd, HAIROCL_PI - dd);
        num += dd * dd * f;
        den += f;
    }
    const VEC textured = select((VEC)(0.0f), (VEC)(1.0f),
                                isgreater(fhi - flo, (VEC)((float)MIN_RESPONSE)));
    const float flat_var = HAIROCL_PI * HAIROCL_PI / 12.0f;  /* uniform on [-pi/2, pi/2) */
    const VEC var = select((VEC)(flat_var), fmax(num / den, (VEC)(1e-12f)),
                           isgreater(textured, (VEC)(0.5f)));
    *conf_out = textured * fmin(1.0f / var, (VEC)((float)MAX_CONF));
    *theta_out = th;
    *var_out = var;
}

__kernel __attribute__((reqd_work_group_size(LX, LY, 1)))
void orientation_bank(__global const float *images,   /* [N, H, W] luminance */
                      __global const uchar *mask,     /* [N, H, W] labels, or 1 byte */
                      const int use_mask,
                      __global const int2 *taps,      /* [NTAPS] (dx, dy), half plane, row by row */
                      __global const float *weights,  /* [NTAPS, NW]: odd U_1, V_1, U_3, ...;
                                                         then even U_0, V_0, U_2, ... */
                      __global const float *centre,   /* [NW] the centre tap's weights */
                      __constant const float *trig,   /* [NANGLES, NH, 2] cos, sin of m theta, odd m */
                      __constant const float *trig_e, /* the same for even m (PARITY & 2) */
                      const int W, const int H,
                      __global float *theta, __global float *variance,
                      __global float *confidence)
{
    __local float tile[SPANX * SPANY];
    const int lx = get_local_id(0), ly = get_local_id(1);
    const int gx = get_group_id(0) * TW, gy = get_group_id(1) * TH;
    const int n = get_global_id(2);
    __global const float *img = images + (size_t)n * W * H;
    for (int j = ly; j < SPANY; j += LY)
        for (int i = lx; i < SPANX; i += LX)
            tile[j * SPANX + i] = fetch_clamped(img, W, H, gx - RADIUS + i, gy - RADIUS + j);
    barrier(CLK_LOCAL_MEM_FENCE);

    const int xb = gx + lx * PX, yb = gy + ly * RY;
    if (xb >= W || yb >= H) return;

    VEC acc[RY][NW];
    for (int r = 0; r < RY; ++r)
        for (int b = 0; b < NW; ++b) acc[r][b] = (VEC)(0.0f);
    const int cx = lx * PX + RADIUS, cy = ly * RY + RADIUS;
    /* odd basis functions have w(-d) = -w(d), even ones w(-d) = w(d): each tap d of the
       half plane stands for the pair and multiplies I(x + d) -/+ I(x - d); PX pixels of a
       row share each weight, one vector lane each, and RY rows share each weight load */
    for (int t = 0; t < NTAPS; ++t) {
        const int2 d = taps[t];
        __global const float *w = weights + t * NW;
        for (int r = 0; r < RY; ++r) {
            const VEC a = VLOAD(0, tile + (cy + r + d.y) * SPANX + cx + d.x);
            const VEC c = VLOAD(0, tile + (cy + r - d.y) * SPANX + cx - d.x);
#if ODD
            const VEC vo = a - c;
#endif
#if EVEN
            const VEC ve = a + c;
#endif
            for (int s = 0; s < NSC; ++s) {   /* every scale reads the same tap pair */
                const int o = s * NW1;
#if ODD
                for (int b = 0; b < NB; ++b) acc[r][o + b] = fma((VEC)(w[o + b]), vo, acc[r][o + b]);
#endif
#if EVEN
                for (int b = 0; b < NB; ++b)
                    acc[r][o + EOFF + b] = fma((VEC)(w[o + EOFF + b]), ve, acc[r][o + EOFF + b]);
#endif
            }
        }
    }
#if EVEN
    for (int r = 0; r < RY; ++r) {   /* the centre tap (even kernels only are non-zero there) */
        const VEC v0 = VLOAD(0, tile + (cy + r) * SPANX + cx);
        for (int s = 0; s < NSC; ++s)
            for (int b = 0; b < NB; ++b)
                acc[r][s * NW1 + EOFF + b] = fma((VEC)(centre[s * NW1 + EOFF + b]), v0,
                                                 acc[r][s * NW1 + EOFF + b]);
    }
#endif

    for (int r = 0; r < RY; ++r) {
        const int y = yb + r;
        if (y >= H) break;
        VEC th, var, conf;
        analyse(acc[r], trig, trig_e, &th, &var, &conf);
        float ths[PX], vars[PX], confs[PX];
        VSTORE(th, 0, ths);
        VSTORE(var, 0, vars);
        VSTORE(conf, 0, confs);
        for (int p = 0; p < PX; ++p) {
            if (xb + p >= W) break;
            const size_t q = (size_t)n * W * H + (size_t)y * W + xb + p;
            const float c = (use_mask && mask[q] != 2) ? 0.0f : confs[p];
#if COMBINE
            if (!(c > confidence[q])) continue;
#endif
            theta[q] = ths[p];
            variance[q] = vars[p];
            confidence[q] = c;
        }
    }
}
