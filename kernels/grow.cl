/* Temporally consistent growth (paper §3.2-3.3, ALGORITHM.md). This file holds the
 * observed 3D orientation o at hair tips (Eq. 1-2); the joint Levenberg-Marquardt
 * segment step joins it here.
 *
 * For a tip P in frame k: the cameras that see P are the visibility bits of its nearest
 * hull-surface voxel; each reads the confidence-weighted doubled-angle average of its
 * orientation map over the disk that the sphere of radius |PP'| = |ld(P)| (at least one
 * pixel) projects to (one pyramid lookup). Its line and the camera centre span a plane
 * with normal n_j; the weight is the mean confidence times the coherence, which is the
 * length of the averaged doubled-angle vector. o is the eigenvector of
 * M = sum_j w_j n_j n_j^T with the smallest eigenvalue, empty with fewer than two cameras
 * or when (l1 - l0) / tr M < DEGENERACY; its sign agrees with the previous direction.
 * With TANGENT_PRIOR mu (growth.tangent_prior; not in the paper), the eigen-solve (and the
 * degeneracy test) is of M / tr M + mu n n^T, n the unit gradient of ld at P (the hull's
 * normal there; skipped where |grad ld| < 1/4, on the hull's medial axis): cameras on one
 * side hold the line's depth loosely, and the prior keeps it along the hull's surface.
 * With TANGENT_VIEWS V (growth.tangent_views > 0), mu is TANGENT_PRIOR * max(1, V / n), n
 * the cameras used: the fewer views say the line, the more the prior does.
 * With COHERENCE_POWER p (growth.coherence_power; 1, ALGORITHM.md's, when undefined), the
 * weight is the mean confidence times the coherence to the power p: views whose disc
 * reads many directions count for less.
 * With TRUST_DECAY (growth.trust_decay > 0), a tip deeper than TRUST_DEPTH inside the hull
 * whose previous direction's w is set (growth.trust_root_depth's pick, made per hair on the
 * host) takes w o + (1 - w) d_prev, normalised, w = exp(-(ld - TRUST_DEPTH) / TRUST_DECAY):
 * there the cameras read the hair over the tip.
 *
 * With FLOW (frames f >= 1), the same cameras also give the normal-flow constraint of the
 * position term E_F (ALGORITHM-style notes in docs/DECISIONS.md): camera j's backward
 * optical flow b_j (frame f to f - 1) at the tip, across its line, says how far the point
 * moved off plane j: n_j . (X_{f-1} - X_f) = s_j = e_perp . b_j / |J^T e_perp| (metres).
 * With weights w_j / sum w, the quadratic sum_j w_j (n_j . D - s_j)^2 is written as three
 * rows |R D - t|^2 (R = L^T, L the Cholesky factor of M / tr M + FLOW_RIDGE I, t = L^-1 b,
 * up to a constant): flow_out[3 i + r] = (R_r, t_r). Zero rows where no camera saw it.
 */
#if !defined(NCAM) || !defined(VIS_T) || !defined(DEGENERACY) || !defined(LEVELS)
#error "grow.cl needs -D NCAM, VIS_T, DEGENERACY, LEVELS"
#endif
#ifndef FLOW
#define FLOW 0
#endif
#ifndef TANGENT_PRIOR
#define TANGENT_PRIOR 0.0f
#define TANGENT_PRIOR_ON 0
#else
#define TANGENT_PRIOR_ON 1
#endif
#if FLOW && (!defined(FLOW_W) || !defined(FLOW_H) || !defined(FLOW_RIDGE))
#error "grow.cl's flow rows need -D FLOW_W, FLOW_H, FLOW_RIDGE"
#endif

typedef struct {
    float ox, oy, oz, voxel;
    int nx, ny, nz, pad;
} grid_t;

inline size_t voxel_index(const grid_t g, const int f, int x, int y, int z)
{
    x = clamp(x, 0, g.nx - 1);
    y = clamp(y, 0, g.ny - 1);
    z = clamp(z, 0, g.nz - 1);
    return (((size_t)f * g.nx + x) * g.ny + y) * g.nz + z;
}

/* Trilinear ld (stored as half) at p, continued past the grid by the distance to it. */
inline float ld_at(__global const half *ld, const grid_t g, const int f, const float3 p)
{
    const float3 c = (p - (float3)(g.ox, g.oy, g.oz)) / g.voxel - 0.5f;
    const float3 cc = clamp(c, (float3)(0.0f), (float3)(g.nx - 1, g.ny - 1, g.nz - 1));
    const float3 fl = floor(cc);
    const int x = (int)fl.x, y = (int)fl.y, z = (int)fl.z;
    const float3 t = cc - fl;
    float v = 0.0f;
    for (int dx = 0; dx < 2; ++dx)
        for (int dy = 0; dy < 2; ++dy)
            for (int dz = 0; dz < 2; ++dz) {
                const float w = (dx ? t.x : 1.0f - t.x) * (dy ? t.y : 1.0f - t.y)
                              * (dz ? t.z : 1.0f - t.z);
                v += w * vload_half(voxel_index(g, f, x + dx, y + dy, z + dz), ld);
            }
    return v - length(c - cc) * g.voxel;
}

#if FLOW
/* Bilinear backward flow (pixels, stored as half pairs) of image `img` at (u, v). */
inline float2 flow_at(__global const half *flow, const int img, float u, float v)
{
    u = clamp(u, 0.0f, (float)(FLOW_W - 1));
    v = clamp(v, 0.0f, (float)(FLOW_H - 1));
    const int x0 = min((int)floor(u), FLOW_W - 1), y0 = min((int)floor(v), FLOW_H - 1);
    const int x1 = min(x0 + 1, FLOW_W - 1), y1 = min(y0 + 1, FLOW_H - 1);
    const float fx = u - (float)x0, fy = v - (float)y0;
    const size_t base = (size_t)img * FLOW_W * FLOW_H;
    const float2 a = vload_half2(base + (size_t)y0 * FLOW_W + x0, flow);
    const float2 b = vload_half2(base + (size_t)y0 * FLOW_W + x1, flow);
    const float2 c = vload_half2(base + (size_t)y1 * FLOW_W + x0, flow);
    const float2 d = vload_half2(base + (size_t)y1 * FLOW_W + x1, flow);
    return mix(mix(a, b, fx), mix(c, d, fx), fy);
}
#endif

__kernel void grow_observe(__global const float4 *points,   /* [N] tips (xyz) */
                           __global const float4 *previous, /* [N] previous directions (w: trust) */
                           __global const int *frames,      /* [N] frame of each tip */
                           const int n,
                           __global const float *cams,      /* [NCAM, CAM_STRIDE] */
                           __global const VIS_T *vis,       /* [F, nx, ny, nz] */
                           __global const half *ld,         /* [F, nx, ny, nz] */
                           const grid_t g,
                           __global const float4 *pyr,      /* all pyramids, float4 cells */
                           __global const int4 *levels,     /* [F * NCAM, LEVELS] */
                           __global const half *flow,       /* [F * NCAM, H, W, 2] (FLOW) */
                           __global float4 *out,            /* [N] (o, cameras used) */
                           __global float4 *flow_out)       /* [N, 3] rows (R, t) (FLOW) */
{
    const int i = get_global_id(0);
    if (i >= n) return;
    const float3 P = points[i].xyz;
    const int f = frames[i];
    const float3 c = (P - (float3)(g.ox, g.oy, g.oz)) / g.voxel - 0.5f;
    const VIS_T bits = vis[voxel_index(g, f, (int)floor(c.x + 0.5f), (int)floor(c.y + 0.5f),
                                       (int)floor(c.z + 0.5f))];
    const float ldp = ld_at(ld, g, f, P);
    const float rho = fabs(ldp);
    float m00 = 0.0f, m01 = 0.0f, m02 = 0.0f, m11 = 0.0f, m12 = 0.0f, m22 = 0.0f;
    int used = 0;
#if FLOW
    float3 fb = (float3)(0.0f);  /* sum_j w_j s_j n_j */
#endif
    for (int j = 0; j < NCAM; ++j) {
        if (!((bits >> j) & 1)) continue;
        __global const float *cam = cams + j * CAM_STRIDE;
        const float3 uvz = project_point(cam, P);
        if (uvz.z <= 1e-9f || uvz.x < -0.5f || uvz.y < -0.5f ||
            uvz.x >= cam[22] - 0.5f || uvz.y >= cam[23] - 0.5f) continue;
        const float rpx = fmax(rho * cam[0] / uvz.z, 1.0f);
        const float4 a = pyr_disk(pyr, levels + (f * NCAM + j) * LEVELS, LEVELS,
                                  uvz.x, uvz.y, rpx);
#ifdef COHERENCE_POWER   /* mean confidence x coherence^p, coherence = |a.xy| / a.z */
        const float w = length(a.xy) * pow(length(a.xy) / fmax(a.z, 1e-30f),
                                           (float)COHERENCE_POWER - 1.0f);
#else
        const float w = length(a.xy);          /* mean confidence x coherence */
#endif
        if (!(w > 0.0f)) continue;
        const float theta = 0.5f * atan2(a.y, a.x);
        const float3 gj = line_plane_gradient(cam, P, theta);
        const float gl = length(gj);
        const float3 nj = gj / gl;
#if FLOW
        if (f > 0) {
            const float2 b = flow_at(flow, f * NCAM + j, uvz.x, uvz.y);
            fb += (w * (-sin(theta) * b.x + cos(theta) * b.y) / gl) * nj;
        }
#endif
        m00 += w * nj.x * nj.x; m01 += w * nj.x * nj.y; m02 += w * nj.x * nj.z;
        m11 += w * nj.y * nj.y; m12 += w * nj.y * nj.z; m22 += w * nj.z * nj.z;
        ++used;
    }
    float4 result = (float4)(0.0f);
    const float tr = m00 + m11 + m22;
    if (used >= 2 && tr > 0.0f) {
        const float s = 1.0f / tr;  /* scale-free: the eigen-solve works on M / tr M */
        float a00 = m00 * s, a01 = m01 * s, a02 = m02 * s, a11 = m11 * s, a12 = m12 * s,
              a22 = m22 * s;
#if TANGENT_PRIOR_ON
        {   /* the hair runs along the hull's surface: + mu n n^T, n = grad ld at P */
            const float h = 0.5f * g.voxel;
            const float3 gr = (float3)(
                ld_at(ld, g, f, P + (float3)(h, 0.0f, 0.0f)) - ld_at(ld, g, f, P - (float3)(h, 0.0f, 0.0f)),
                ld_at(ld, g, f, P + (float3)(0.0f, h, 0.0f)) - ld_at(ld, g, f, P - (float3)(0.0f, h, 0.0f)),
                ld_at(ld, g, f, P + (float3)(0.0f, 0.0f, h)) - ld_at(ld, g, f, P - (float3)(0.0f, 0.0f, h)));
            const float gl = length(gr);
            if (gl > 0.5f * h) {   /* |grad ld| = gl / 2h > 1/4: off the medial axis */
                const float3 nn = gr / gl;
#ifdef TANGENT_VIEWS   /* mu is TANGENT_PRIOR from TANGENT_VIEWS cameras up, more with fewer */
                const float mu = (float)TANGENT_PRIOR * fmax(1.0f, (float)TANGENT_VIEWS / (float)used);
#else
                const float mu = (float)TANGENT_PRIOR;
#endif
                a00 += mu * nn.x * nn.x; a01 += mu * nn.x * nn.y; a02 += mu * nn.x * nn.z;
                a11 += mu * nn.y * nn.y; a12 += mu * nn.y * nn.z; a22 += mu * nn.z * nn.z;
            }
        }
#endif
        float3 lam;
        float3 o = sym3_smallest(a00, a01, a02, a11, a12, a22, &lam);
        if (lam.y - lam.x >= (float)DEGENERACY) {
            if (dot(o, previous[i].xyz) < 0.0f) o = -o;
#ifdef TRUST_DECAY   /* deeper than TRUST_DEPTH, o gives way to the previous direction */
            if (ldp > (float)TRUST_DEPTH && previous[i].w > 0.0f &&   /* w: this tip may */
                length(previous[i].xyz) > 0.0f) {
                const float w = exp(-(ldp - (float)TRUST_DEPTH) / (float)TRUST_DECAY);
                o = normalize(w * o + (1.0f - w) * normalize(previous[i].xyz));
            }
#endif
            result = (float4)(o, (float)used);
        }
    }
    out[i] = result;
#if FLOW
    float4 R0 = (float4)(0.0f), R1 = (float4)(0.0f), R2 = (float4)(0.0f);
    if (f > 0 && used >= 1 && tr > 0.0f) {
        const float s = 1.0f / tr, rg = (float)FLOW_RIDGE;
        /* Cholesky of M / tr M + ridge I (positive definite), then t = L^-1 b / tr M */
        const float l00 = sqrt(m00 * s + rg);
        const float l10 = m01 * s / l00, l20 = m02 * s / l00;
        const float l11 = sqrt(fmax(m11 * s + rg - l10 * l10, 1e-12f));
        const float l21 = (m12 * s - l20 * l10) / l11;
        const float l22 = sqrt(fmax(m22 * s + rg - l20 * l20 - l21 * l21, 1e-12f));
        const float3 b = fb * s;
        const float t0 = b.x / l00;
        const float t1 = (b.y - l10 * t0) / l11;
        const float t2 = (b.z - l20 * t0 - l21 * t1) / l22;
        R0 = (float4)(l00, l10, l20, t0);
        R1 = (float4)(0.0f, l11, l21, t1);
        R2 = (float4)(0.0f, 0.0f, l22, t2);
    }
    flow_out[3 * i] = R0;
    flow_out[3 * i + 1] = R1;
    flow_out[3 * i + 2] = R2;
#endif
}

/* ------------------------------------------------------------------------------------
 * The segment step (Eq. 3-9): for one hair, d_k for all frames at once, by
 * Levenberg-Marquardt on two tangent-plane parameters per frame.
 *
 * Residuals of frame k (rows of NROW, unused rows zero), each a function of d_k and,
 * for the smoothness terms, d_{k-1}; columns: d/d(a_{k-1}, b_{k-1}, a_k, b_k):
 *   0-2  E_o   d_k - o_k (chord) or 1 - d_k.o_k (paper, row 0), where o_k exists
 *   3-5  E_s   sqrt(alpha1 W) (d_k - d_{k-1}) (chord) or (1 - d_k.d_{k-1}) (paper), k >= 1
 *   6-8  E_SS  sqrt(alpha2) ((d_k - p_k) - (d_{k-1} - p_{k-1})), k >= 1 (p: previous segment)
 *   9-11 E_C   sqrt(alpha3) (R0 / Ls)^2 theta^2 n, theta = angle(d_k, p_k), n the unit
 *              direction from p_k towards d_k in p_k's tangent plane (|.|^2 = the paper's
 *              (R0 theta / Ls)^4), segments l >= 2
 *   12   E_B^S sqrt(alpha4) max(0, (A2 - ld(P_k + Ls d_k)) / (A2 - A1)), or (DEPTH_TERM)
 *        E_B^D sqrt(alpha4) max(0, (ld - D1) / DR) where ld > D1 >= A2 (not in the paper)
 *   13   E_B^H sqrt(alpha4 scalp_weight) max(0, (B2 - lh(P_k + Ls d_k)) / (B2 - B1)), B2 the
 *        hair's own where the tips' w carries one (growth.lift_depth), else RB2
 *   14-16 E_F  sqrt(alpha5) (R_k (X_{k-1} - X_k) - t_k) / Ls, X_k = P_k + Ls d_k, k >= 1, with
 *              frame k's flow rows (R_k, t_k) from grow_observe (FLOW_TERM; zero rows: unseen)
 * ------------------------------------------------------------------------------------ */
#if defined(NF)
#if !defined(DIST_PAPER) || !defined(ALPHA1) || !defined(ALPHA2) || !defined(ALPHA3) || \
    !defined(ALPHA4) || !defined(ALPHA4H) || !defined(LS) || !defined(R0) || !defined(RA1) || \
    !defined(RA2) || !defined(RB1) || !defined(RB2) || !defined(WMIN) || !defined(WSCALE) || \
    !defined(MAXIT) || !defined(TOL) || !defined(LAMBDA0) || !defined(ALPHA5) || \
    !defined(FLOW_TERM) || !defined(DEPTH_TERM) || !defined(RD1) || !defined(RDR)
#error "grow.cl's segment step needs the growth defines (see hairocl/growth.py)"
#endif
#define NROW 17

/* Trilinear value and gradient of a float or half grid, continued past the grid. */
inline float4 field_at(__global const half *hgrid, __global const float *fgrid, const grid_t g,
                       const int f, const float3 p, const float outward)
{
    const float3 c = (p - (float3)(g.ox, g.oy, g.oz)) / g.voxel - 0.5f;
    const float3 hi = (float3)(g.nx - 1, g.ny - 1, g.nz - 1);
    const float3 cc = clamp(c, (float3)(0.0f), hi);
    const float3 fl = fmin(floor(cc), fmax(hi - 1.0f, (float3)(0.0f)));
    const int x = (int)fl.x, y = (int)fl.y, z = (int)fl.z;
    const float3 t = cc - fl;
    float v = 0.0f;
    float3 gr = (float3)(0.0f);
    for (int dx = 0; dx < 2; ++dx)
        for (int dy = 0; dy < 2; ++dy)
            for (int dz = 0; dz < 2; ++dz) {
                const size_t q = voxel_index(g, f, x + dx, y + dy, z + dz);
                const float s = hgrid ? vload_half(q, hgrid) : fgrid[q];
                const float wx = dx ? t.x : 1.0f - t.x, wy = dy ? t.y : 1.0f - t.y;
                const float wz = dz ? t.z : 1.0f - t.z;
                v += wx * wy * wz * s;
                gr += s * (float3)((dx ? 1.0f : -1.0f) * wy * wz, wx * (dy ? 1.0f : -1.0f) * wz,
                                   wx * wy * (dz ? 1.0f : -1.0f));
            }
    const float3 out = c - cc;
    const float beyond = length(out);
    gr /= g.voxel;
    if (beyond > 0.0f) {  /* past the grid: the boundary value plus outward * distance */
        v += outward * beyond * g.voxel;
        gr = select(gr, (float3)(0.0f), isnotequal(out, (float3)(0.0f)));
        gr += outward * out / beyond;
    }
    return (float4)(gr, v);
}

/* A tangent basis at unit d (a fixed function of d, so callers can rebuild it). */
inline void tangent_basis(const float3 d, float3 *e1, float3 *e2)
{
    const float3 a = fabs(d.z) < 0.9f ? (float3)(0.0f, 0.0f, 1.0f) : (float3)(1.0f, 0.0f, 0.0f);
    *e1 = normalize(cross(d, a));
    *e2 = cross(d, *e1);
}

typedef struct {
    float3 P, prev, o;
    float has_o;
    float rb2;      /* E_B^H's ramp start for this hair: P's w where set (growth.lift_depth), else RB2 */
#if FLOW_TERM
    float4 fr[3];   /* flow rows (R, t) of this frame */
#endif
} frame_in_t;

/* Residual rows of frame k and their Jacobian columns (see the table above). */
inline void linearize(const frame_in_t *in, const float3 *d, const float3 *e1, const float3 *e2,
                      const int k, const float wsmooth, const int curvature,
                      __global const half *ldg, __global const float *lhg, const grid_t g,
                      const int frame_of_k, float r[NROW], float J[NROW][4])
{
    for (int i = 0; i < NROW; ++i) { r[i] = 0.0f; J[i][0] = J[i][1] = J[i][2] = J[i][3] = 0.0f; }
    const float3 dk = d[k], a1 = e1[k], a2 = e2[k];
    if (in[k].has_o > 0.0f) {
        const float3 o = in[k].o;
#if DIST_PAPER
        r[0] = 1.0f - dot(dk, o);
        J[0][2] = -dot(a1, o); J[0][3] = -dot(a2, o);
#else
        r[0] = dk.x - o.x; r[1] = dk.y - o.y; r[2] = dk.z - o.z;
        J[0][2] = a1.x; J[1][2] = a1.y; J[2][2] = a1.z;
        J[0][3] = a2.x; J[1][3] = a2.y; J[2][3] = a2.z;
#endif
    }
    if (k > 0) {
        const float3 dm = d[k - 1], b1 = e1[k - 1], b2 = e2[k - 1];
        const float cs = sqrt((float)ALPHA1 * wsmooth);
#if DIST_PAPER
        r[3] = cs * (1.0f - dot(dk, dm));
        J[3][0] = -cs * dot(dk, b1); J[3][1] = -cs * dot(dk, b2);
        J[3][2] = -cs * dot(a1, dm); J[3][3] = -cs * dot(a2, dm);
#else
        const float3 ds = cs * (dk - dm);
        r[3] = ds.x; r[4] = ds.y; r[5] = ds.z;
        J[3][0] = -cs * b1.x; J[4][0] = -cs * b1.y; J[5][0] = -cs * b1.z;
        J[3][1] = -cs * b2.x; J[4][1] = -cs * b2.y; J[5][1] = -cs * b2.z;
        J[3][2] = cs * a1.x; J[4][2] = cs * a1.y; J[5][2] = cs * a1.z;
        J[3][3] = cs * a2.x; J[4][3] = cs * a2.y; J[5][3] = cs * a2.z;
#endif
        const float c2 = sqrt((float)ALPHA2);
        const float3 dd = c2 * ((dk - in[k].prev) - (dm - in[k - 1].prev));
        r[6] = dd.x; r[7] = dd.y; r[8] = dd.z;
        J[6][0] = -c2 * b1.x; J[7][0] = -c2 * b1.y; J[8][0] = -c2 * b1.z;
        J[6][1] = -c2 * b2.x; J[7][1] = -c2 * b2.y; J[8][1] = -c2 * b2.z;
        J[6][2] = c2 * a1.x; J[7][2] = c2 * a1.y; J[8][2] = c2 * a1.z;
        J[6][3] = c2 * a2.x; J[7][3] = c2 * a2.y; J[8][3] = c2 * a2.z;
    }
    if (curvature) {
        /* E_C as a vector: R = c theta^2 n, n the unit direction from p to d in p's
         * tangent plane, |R|^2 = c^2 theta^4. A scalar c theta^2 is cone-shaped on the
         * sphere and Gauss-Newton steps across it overshoot; R is nearly linear. */
        const float3 p = in[k].prev;
        const float3 w = dk - dot(dk, p) * p;
        const float sn = length(w);
        const float th = atan2(sn, dot(dk, p));
        const float cc = sqrt((float)ALPHA3) * ((float)R0 / (float)LS) * ((float)R0 / (float)LS);
        if (sn > 1e-7f) {
            const float3 nh = w / sn;
            const float3 R = cc * th * th * nh;
            r[9] = R.x; r[10] = R.y; r[11] = R.z;
            for (int c = 0; c < 2; ++c) {
                const float3 e = c ? a2 : a1;
                const float3 we = e - dot(e, p) * p;           /* dw along e */
                const float dth = -dot(e, p) / sn;              /* dtheta along e */
                const float3 dn = (we - nh * dot(nh, we)) / sn; /* dn along e */
                const float3 dR = cc * (2.0f * th * dth * nh + th * th * dn);
                J[9][2 + c] = dR.x; J[10][2 + c] = dR.y; J[11][2 + c] = dR.z;
            }
        }
    }
    const float cb = sqrt((float)ALPHA4);
    const float3 x = in[k].P + (float)LS * dk;
    const float4 fs = field_at(ldg, 0, g, frame_of_k, x, -1.0f);
    const float ts = ((float)RA2 - fs.w) / ((float)RA2 - (float)RA1);
    if (ts > 0.0f) {
        r[12] = cb * ts;
        const float s = -cb * (float)LS / ((float)RA2 - (float)RA1);
        J[12][2] = s * dot(fs.xyz, a1); J[12][3] = s * dot(fs.xyz, a2);
    }
#if DEPTH_TERM
    else if (fs.w > (float)RD1) {  /* E_B^D shares row 12: RD1 >= RA2, so never both */
        r[12] = cb * (fs.w - (float)RD1) / (float)RDR;
        const float s = cb * (float)LS / (float)RDR;
        J[12][2] = s * dot(fs.xyz, a1); J[12][3] = s * dot(fs.xyz, a2);
    }
#endif
    const float4 fh = field_at(0, lhg, g, 0, x, 1.0f);
    const float rb2 = in[k].rb2;
    const float th2 = (rb2 - fh.w) / (rb2 - (float)RB1);
    if (th2 > 0.0f) {
        const float ch = sqrt((float)ALPHA4H);   /* alpha4 * scalp_weight */
        r[13] = ch * th2;
        const float s = -ch * (float)LS / (rb2 - (float)RB1);
        J[13][2] = s * dot(fh.xyz, a1); J[13][3] = s * dot(fh.xyz, a2);
    }
#if FLOW_TERM
    if (k > 0) {
        const float cf = sqrt((float)ALPHA5);
        const float3 dm = d[k - 1], b1 = e1[k - 1], b2 = e2[k - 1];
        const float3 D = (in[k - 1].P - in[k].P) / (float)LS + (dm - dk);  /* (X_{k-1}-X_k)/Ls */
        for (int i = 0; i < 3; ++i) {
            const float4 q = in[k].fr[i];
            const float3 R = q.xyz;
            r[14 + i] = cf * (dot(R, D) - q.w / (float)LS);
            J[14 + i][0] = cf * dot(R, b1); J[14 + i][1] = cf * dot(R, b2);
            J[14 + i][2] = -cf * dot(R, a1); J[14 + i][3] = -cf * dot(R, a2);
        }
    }
#endif
}

inline float smooth_weight(const float grown)
{
    return (float)WMIN + (1.0f - (float)WMIN) * exp(-grown / (float)WSCALE);
}

inline void load_frames(__global const float4 *P, __global const float4 *prev,
                        __global const float4 *obs, __global const float4 *flow, const int h,
                        frame_in_t *in)
{
    for (int k = 0; k < NF; ++k) {
        const float4 o = obs[h * NF + k];
        in[k].P = P[h * NF + k].xyz;
        in[k].rb2 = P[h * NF + k].w > 0.0f ? P[h * NF + k].w : (float)RB2;
        in[k].prev = prev[h * NF + k].xyz;
        in[k].o = o.xyz;
        in[k].has_o = o.w;
#if FLOW_TERM
        for (int i = 0; i < 3; ++i) in[k].fr[i] = flow[(h * NF + k) * 3 + i];
#endif
    }
}

/* Residuals, Jacobians and tangent bases at the given directions (for checks). */
__kernel void grow_linearize(__global const float4 *P, __global const float4 *prev,
                             __global const float4 *obs, __global const float4 *flow,
                             __global const float4 *dirs,
                             __global const float *grown, __global const int *segment,
                             const int n, __global const half *ldg, __global const float *lhg,
                             const grid_t g, __global const int *frame_ids,
                             __global float *rows,     /* [n, NF, NROW, 5]: r, J */
                             __global float4 *basis)   /* [n, NF, 2]: e1, e2 */
{
    const int h = get_global_id(0);
    if (h >= n) return;
    frame_in_t in[NF];
    float3 d[NF], e1[NF], e2[NF];
    load_frames(P, prev, obs, flow, h, in);
    for (int k = 0; k < NF; ++k) {
        d[k] = normalize(dirs[h * NF + k].xyz);
        tangent_basis(d[k], &e1[k], &e2[k]);
        basis[(h * NF + k) * 2] = (float4)(e1[k], 0.0f);
        basis[(h * NF + k) * 2 + 1] = (float4)(e2[k], 0.0f);
    }
    const float ws = smooth_weight(grown[h]);
    for (int k = 0; k < NF; ++k) {
        float r[NROW], J[NROW][4];
        linearize(in, d, e1, e2, k, ws, segment[h] >= 2, ldg, lhg, g, frame_ids[k], r, J);
        __global float *o = rows + ((size_t)(h * NF + k) * NROW) * 5;
        for (int i = 0; i < NROW; ++i) {
            o[i * 5] = r[i];
            for (int c = 0; c < 4; ++c) o[i * 5 + 1 + c] = J[i][c];
        }
    }
}

inline float energy_of(const frame_in_t *in, const float3 *d, const float3 *e1, const float3 *e2,
                       const float ws, const int curv, __global const half *ldg,
                       __global const float *lhg, const grid_t g, __global const int *frame_ids)
{
    float E = 0.0f;
    for (int k = 0; k < NF; ++k) {
        float r[NROW], J[NROW][4];
        linearize(in, d, e1, e2, k, ws, curv, ldg, lhg, g, frame_ids[k], r, J);
        for (int i = 0; i < NROW; ++i) E += r[i] * r[i];
    }
    return E;
}

/* One Levenberg-Marquardt solve of a hair's new segment over all frames. The normal
 * equations are block tridiagonal (2x2 blocks: frame k couples only with k-1 and k+1),
 * solved in O(NF) by a block Thomas recursion; damping (Marquardt's diagonal scaling)
 * follows the gain ratio (Nielsen's rule). */
__kernel void grow_step(__global const float4 *P, __global const float4 *prev,
                        __global const float4 *obs, __global const float4 *flow,
                        __global const float4 *init,
                        __global const float *grown, __global const int *segment, const int n,
                        __global const half *ldg, __global const float *lhg, const grid_t g,
                        __global const int *frame_ids,
                        __global float4 *dirs_out,   /* [n, NF] new unit directions */
                        __global float *energy_out,  /* [n] final energy */
                        __global int *iters_out,     /* [n] LM iterations taken */
                        __global float *ld_out)      /* [n, NF] ld at the new tips */
{
    const int h = get_global_id(0);
    if (h >= n) return;
    frame_in_t in[NF];
    float3 d[NF], e1[NF], e2[NF], dn[NF], f1[NF], f2[NF];
    float D[NF][3], U[NF][4], G[NF][2], C[NF][3], Y[NF][2], X[NF][2];
    load_frames(P, prev, obs, flow, h, in);
    for (int k = 0; k < NF; ++k) {
        d[k] = normalize(init[h * NF + k].xyz);
        tangent_basis(d[k], &e1[k], &e2[k]);
    }
    const float ws = smooth_weight(grown[h]);
    const int curv = segment[h] >= 2;
    float E = energy_of(in, d, e1, e2, ws, curv, ldg, lhg, g, frame_ids);
    float lambda = (float)LAMBDA0, nu = 2.0f;
    int it = 0;
    while (it < MAXIT) {
        /* normal equations at d: D diagonal blocks (sym), U blocks (k-1, k), G gradient */
        for (int k = 0; k < NF; ++k) {
            D[k][0] = D[k][1] = D[k][2] = 0.0f;
            U[k][0] = U[k][1] = U[k][2] = U[k][3] = 0.0f;
            G[k][0] = G[k][1] = 0.0f;
        }
        for (int k = 0; k < NF; ++k) {
            float r[NROW], J[NROW][4];
            linearize(in, d, e1, e2, k, ws, curv, ldg, lhg, g, frame_ids[k], r, J);
            for (int i = 0; i < NROW; ++i) {
                D[k][0] += J[i][2] * J[i][2]; D[k][1] += J[i][2] * J[i][3];
                D[k][2] += J[i][3] * J[i][3];
                G[k][0] += J[i][2] * r[i]; G[k][1] += J[i][3] * r[i];
                if (k > 0) {
                    D[k - 1][0] += J[i][0] * J[i][0]; D[k - 1][1] += J[i][0] * J[i][1];
                    D[k - 1][2] += J[i][1] * J[i][1];
                    G[k - 1][0] += J[i][0] * r[i]; G[k - 1][1] += J[i][1] * r[i];
                    U[k][0] += J[i][0] * J[i][2]; U[k][1] += J[i][0] * J[i][3];
                    U[k][2] += J[i][1] * J[i][2]; U[k][3] += J[i][1] * J[i][3];
                }
            }
        }
        int accepted = 0;
        float Enew = E;
        while (!accepted && it < MAXIT) {
            ++it;
            /* forward: C_k = A_k - U_k^T C_{k-1}^-1 U_k, Y_k = -G_k - U_k^T C_{k-1}^-1 Y_{k-1},
               A_k = D_k with its diagonal scaled by (1 + lambda) */
            for (int k = 0; k < NF; ++k) {
                float c0 = D[k][0] * (1.0f + lambda) + 1e-12f, c1 = D[k][1];
                float c2 = D[k][2] * (1.0f + lambda) + 1e-12f;
                float y0 = -G[k][0], y1 = -G[k][1];
                if (k > 0) {
                    const float p0 = C[k - 1][0], p1 = C[k - 1][1], p2 = C[k - 1][2];
                    const float idet = 1.0f / (p0 * p2 - p1 * p1);
                    const float i0 = p2 * idet, i1 = -p1 * idet, i2 = p0 * idet;
                    /* U = [[u0, u1], [u2, u3]]: rows a_{k-1}, b_{k-1}; columns a_k, b_k */
                    const float u0 = U[k][0], u1 = U[k][1], u2 = U[k][2], u3 = U[k][3];
                    /* L = U^T Cinv */
                    const float l00 = u0 * i0 + u2 * i1, l01 = u0 * i1 + u2 * i2;
                    const float l10 = u1 * i0 + u3 * i1, l11 = u1 * i1 + u3 * i2;
                    c0 -= l00 * u0 + l01 * u2;
                    c1 -= l00 * u1 + l01 * u3;
                    c2 -= l10 * u1 + l11 * u3;
                    y0 -= l00 * Y[k - 1][0] + l01 * Y[k - 1][1];
                    y1 -= l10 * Y[k - 1][0] + l11 * Y[k - 1][1];
                }
                C[k][0] = c0; C[k][1] = c1; C[k][2] = c2;
                Y[k][0] = y0; Y[k][1] = y1;
            }
            /* back substitution: X_k = C_k^-1 (Y_k - U_{k+1} X_{k+1}) */
            for (int k = NF - 1; k >= 0; --k) {
                float y0 = Y[k][0], y1 = Y[k][1];
                if (k < NF - 1) {
                    y0 -= U[k + 1][0] * X[k + 1][0] + U[k + 1][1] * X[k + 1][1];
                    y1 -= U[k + 1][2] * X[k + 1][0] + U[k + 1][3] * X[k + 1][1];
                }
                const float idet = 1.0f / (C[k][0] * C[k][2] - C[k][1] * C[k][1]);
                X[k][0] = (C[k][2] * y0 - C[k][1] * y1) * idet;
                X[k][1] = (C[k][0] * y1 - C[k][1] * y0) * idet;
            }
            float pred = 0.0f;
            for (int k = 0; k < NF; ++k) {
                pred += -(G[k][0] * X[k][0] + G[k][1] * X[k][1])
                      + lambda * (D[k][0] * X[k][0] * X[k][0] + D[k][2] * X[k][1] * X[k][1]);
                dn[k] = normalize(d[k] + X[k][0] * e1[k] + X[k][1] * e2[k]);
                tangent_basis(dn[k], &f1[k], &f2[k]);
            }
            Enew = energy_of(in, dn, f1, f2, ws, curv, ldg, lhg, g, frame_ids);
            const float rho = pred > 0.0f ? (E - Enew) / pred : -1.0f;
            if (rho > 0.0f && Enew < E) {
                accepted = 1;
                const float t = 2.0f * rho - 1.0f;
                lambda *= fmax(1.0f / 3.0f, 1.0f - t * t * t);
                nu = 2.0f;
            } else {
                lambda *= nu;
                nu *= 2.0f;
            }
        }
        if (!accepted) break;
        const float dec = E - Enew;
        for (int k = 0; k < NF; ++k) { d[k] = dn[k]; e1[k] = f1[k]; e2[k] = f2[k]; }
        E = Enew;
        if (dec <= (float)TOL * fmax(E + dec, 1e-12f)) break;
    }
    for (int k = 0; k < NF; ++k) {
        dirs_out[h * NF + k] = (float4)(d[k], 0.0f);
        ld_out[h * NF + k] = field_at(ldg, 0, g, frame_ids[k], in[k].P + (float)LS * d[k], -1.0f).w;
    }
    energy_out[h] = E;
    iters_out[h] = it;
}
#endif
