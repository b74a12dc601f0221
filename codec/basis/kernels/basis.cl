/* The VHM harmonic basis of a triangle cage, float64.
 *
 * Same closed forms and stable forms as vhm-basis.md and the numpy reference (vhma.basis):
 * relative vectors a = p - x, the log1p edge form with the E switch, the compact Biot-Savart
 * form, the atan2 solid angle. The host prepends "#define ORDER o" (0, 1 or 2) and includes this
 * body once per order, so one program holds the kernels of every order (names end in the order).
 *
 * Explicit SIMD: every element body evaluates one cage element (edge, face or vertex) for a block
 * of VW = 8 consecutive points held in double8 lanes (CPU OpenCL implementations such as PoCL do
 * not vectorize the math built-ins across work items, but do implement them on double8). atan2
 * and log1p are this file's own (atan2_closed, log1p_nonnegative): a few ulps, at a fraction of
 * the built-ins' cost.
 *
 *   edge_terms    I and 1/E (the log1p edge form with the E switch)          -> edge scratch ES
 *   face_terms    Omega, S, W_k and their derivatives, with grad I, K (Biot-Savart), Hess I of
 *                 the face's edges rebuilt from its corner vectors and 1/E; writes the face
 *                 columns of the output and the three corner terms of the face  -> corner scratch CB
 *   vertex_terms  sums the corner terms of each vertex (CSR of corner ids 3 t + k) and writes the
 *                 vertex columns (wide schedule; the blocked one accumulates per vertex as it goes).
 *                 No atomics: every output entry and accumulator has exactly one writer.
 *
 * Two schedules of the same bodies: `blocked<o>` (one work item per block of points loops over the
 * whole cage with private scratch: cache friendly, for CPUs) and `edges<o>`, `faces<o>`,
 * `vertices<o>` (three 2D passes over (element, block) sharing scratch: for GPUs).
 *
 * Layouts: X (3, C) (coordinates transposed so a block is one vload8); outputs row-major per point:
 * values (C, a), gradients (C, a, 3), Hessians (C, a, 6) with the symmetric entries xx, xy, xz, yy,
 * yz, zz.
 */

#ifndef VHMA_BASIS_COMMON
#define VHMA_BASIS_COMMON
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define INV_FOUR_PI 0.07957747154594767
#define VW 8
typedef double8 real;

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)

/* a 3-vector whose components are VW lanes */
typedef struct { real x, y, z; } v3;

inline v3 v3_make(real x, real y, real z) { v3 r; r.x = x; r.y = y; r.z = z; return r; }
/* broadcast a cage constant (3 doubles) */
inline v3 v3_const(__global const double *p) { return v3_make((real)(p[0]), (real)(p[1]), (real)(p[2])); }
/* cage point minus the block's points: the relative vector a = p - x */
inline v3 v3_rel(__global const double *p, v3 x) { return v3_make(p[0] - x.x, p[1] - x.y, p[2] - x.z); }
inline v3 v3_add(v3 a, v3 b) { return v3_make(a.x + b.x, a.y + b.y, a.z + b.z); }
inline v3 v3_sub(v3 a, v3 b) { return v3_make(a.x - b.x, a.y - b.y, a.z - b.z); }
inline v3 v3_scale(real s, v3 a) { return v3_make(s * a.x, s * a.y, s * a.z); }
inline v3 v3_scalec(double s, v3 a) { return v3_make(s * a.x, s * a.y, s * a.z); }
inline real v3_dot(v3 a, v3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline v3 v3_cross(v3 a, v3 b)
{
    return v3_make(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
/* c0 u + c1 v + c2 w with uniform coefficients */
inline v3 v3_comb(double c0, v3 u, double c1, v3 v, double c2, v3 w)
{
    return v3_make(c0 * u.x + c1 * v.x + c2 * w.x, c0 * u.y + c1 * v.y + c2 * w.y,
                   c0 * u.z + c1 * v.z + c2 * w.z);
}
inline v3 v3_load(__global const double *p, int stride)
{
    return v3_make(vload8(0, p), vload8(0, p + stride), vload8(0, p + 2 * stride));
}
inline void v3_store(__global double *p, int stride, v3 a)
{
    vstore8(a.x, 0, p);
    vstore8(a.y, 0, p + stride);
    vstore8(a.z, 0, p + 2 * stride);
}

/* The two transcendental functions of the closed forms, written out: the OpenCL library's atan2
 * and log1p are correctly rounded to within an ulp or so at many times the cost, and the forms
 * need only a few ulps (section 10.1's accuracy is 10^-10 of the basis's magnitude). */

/* atan t for |t| <= tan(pi/8): one angle halving (|u| <= tan(pi/16)), then the alternating series
 * sum_k (-1)^k u^(2k+1) / (2k+1) to k = 12 (the first term left out is below 2^-60 u) */
inline real atan_reduced(real t)
{
    const real u = t / (1.0 + sqrt(1.0 + t * t));
    const real w = u * u;
    real p = 1.0 / 25.0;
    p = fma(p, w, -1.0 / 23.0);
    p = fma(p, w, 1.0 / 21.0);
    p = fma(p, w, -1.0 / 19.0);
    p = fma(p, w, 1.0 / 17.0);
    p = fma(p, w, -1.0 / 15.0);
    p = fma(p, w, 1.0 / 13.0);
    p = fma(p, w, -1.0 / 11.0);
    p = fma(p, w, 1.0 / 9.0);
    p = fma(p, w, -1.0 / 7.0);
    p = fma(p, w, 1.0 / 5.0);
    p = fma(p, w, -1.0 / 3.0);
    p = fma(p, w, 1.0);
    return 2.0 * u * p;
}

/* atan2(y, x) with range (-pi, pi], the sign of a zero y kept (atan2(+-0, x < 0) = +-pi) */
inline real atan2_closed(real y, real x)
{
    const real ax = fabs(x), ay = fabs(y);
    const real hi = fmax(ax, ay);
    const real t = fmin(ax, ay) / hi; /* in [0, 1]; NaN where x = y = 0, replaced below */
    const long8 far = isgreater(t, (real)(0.41421356237309503)); /* beyond tan(pi/8) */
    real r = atan_reduced(select(t, (t - 1.0) / (t + 1.0), far)) + select((real)(0.0), (real)(M_PI_4), far);
    r = select(r, M_PI_2 - r, isgreater(ay, ax));
    r = select(r, M_PI - r, signbit(x));
    r = select(r, select((real)(0.0), (real)(M_PI), signbit(x)), hi == 0.0);
    return copysign(r, y);
}

/* log(1 + z) for z >= 0: u = 1 + z rounded and its rounding error restored to first order; log u
 * from its binary exponent and the series 2 atanh s = 2 sum_k s^(2k+1) / (2k+1) of its mantissa f in
 * [sqrt(1/2), sqrt 2), s = (f - 1) / (f + 1), to k = 11 (|s| <= 3 - 2 sqrt 2) */
inline real log1p_nonnegative(real z)
{
    const real u = 1.0 + z;
    const real lost = (z - (u - 1.0)) / u;
    int8 e;
    real f = frexp(u, &e); /* u = f 2^e, f in [1/2, 1) */
    const long8 low = isless(f, (real)(M_SQRT1_2));
    f = select(f, 2.0 * f, low);
    const real k = convert_double8(e) - select((real)(0.0), (real)(1.0), low);
    const real s = (f - 1.0) / (f + 1.0);
    const real w = s * s;
    real p = 1.0 / 23.0;
    p = fma(p, w, 1.0 / 21.0);
    p = fma(p, w, 1.0 / 19.0);
    p = fma(p, w, 1.0 / 17.0);
    p = fma(p, w, 1.0 / 15.0);
    p = fma(p, w, 1.0 / 13.0);
    p = fma(p, w, 1.0 / 11.0);
    p = fma(p, w, 1.0 / 9.0);
    p = fma(p, w, 1.0 / 7.0);
    p = fma(p, w, 1.0 / 5.0);
    p = fma(p, w, 1.0 / 3.0);
    p = fma(p, w, 1.0);
    return fma(k, M_LN2, 2.0 * s * p) + lost;
}

/* symmetric 3x3 as 6 entries: xx xy xz yy yz zz */
typedef struct { real xx, xy, xz, yy, yz, zz; } sym3;

inline sym3 sym_outer2(v3 u, v3 v) /* u v^T + v u^T */
{
    sym3 r;
    r.xx = 2.0 * u.x * v.x;
    r.xy = u.x * v.y + v.x * u.y;
    r.xz = u.x * v.z + v.x * u.z;
    r.yy = 2.0 * u.y * v.y;
    r.yz = u.y * v.z + v.y * u.z;
    r.zz = 2.0 * u.z * v.z;
    return r;
}
inline sym3 sym_axpy(real s, sym3 a, sym3 b) /* s a + b */
{
    sym3 r;
    r.xx = s * a.xx + b.xx;
    r.xy = s * a.xy + b.xy;
    r.xz = s * a.xz + b.xz;
    r.yy = s * a.yy + b.yy;
    r.yz = s * a.yz + b.yz;
    r.zz = s * a.zz + b.zz;
    return r;
}
inline sym3 sym_add(sym3 a, sym3 b) { return sym_axpy((real)(1.0), a, b); }
inline sym3 sym_sub(sym3 a, sym3 b) { return sym_axpy((real)(-1.0), b, a); }
inline sym3 sym_scale(real s, sym3 a)
{
    sym3 r;
    r.xx = s * a.xx;
    r.xy = s * a.xy;
    r.xz = s * a.xz;
    r.yy = s * a.yy;
    r.yz = s * a.yz;
    r.zz = s * a.zz;
    return r;
}
/* (L/E) [ -ia Id + (Pa + Pb) / 2 + se u u^T ] with Pa, Pb twice the corner outer products */
inline sym3 edge_hessian(real LE, real ia, real se, sym3 Pa, sym3 Pb, v3 u)
{
    sym3 r = sym_axpy(0.5 * se, sym_outer2(u, u), sym_scale(0.5, sym_add(Pa, Pb)));
    r.xx -= ia;
    r.yy -= ia;
    r.zz -= ia;
    return sym_scale(LE, r);
}

inline sym3 sym_load(__global const double *p, int stride)
{
    sym3 r;
    r.xx = vload8(0, p);
    r.xy = vload8(0, p + stride);
    r.xz = vload8(0, p + 2 * stride);
    r.yy = vload8(0, p + 3 * stride);
    r.yz = vload8(0, p + 4 * stride);
    r.zz = vload8(0, p + 5 * stride);
    return r;
}
inline void sym_store(__global double *p, int stride, sym3 h)
{
    vstore8(h.xx, 0, p);
    vstore8(h.xy, 0, p + stride);
    vstore8(h.xz, 0, p + 2 * stride);
    vstore8(h.yy, 0, p + 3 * stride);
    vstore8(h.yz, 0, p + 4 * stride);
    vstore8(h.zz, 0, p + 5 * stride);
}

/* store (accumulate = 0) or add (accumulate = 1) a lane vector, a 3-vector, a symmetric matrix */
inline void put8(__global double *p, int accumulate, real v)
{
    if (accumulate)
        v += vload8(0, p);
    vstore8(v, 0, p);
}
inline void v3_put(__global double *p, int stride, int accumulate, v3 a)
{
    put8(p, accumulate, a.x);
    put8(p + stride, accumulate, a.y);
    put8(p + 2 * stride, accumulate, a.z);
}
inline void sym_put(__global double *p, int stride, int accumulate, sym3 h)
{
    put8(p, accumulate, h.xx);
    put8(p + stride, accumulate, h.xy);
    put8(p + 2 * stride, accumulate, h.xz);
    put8(p + 3 * stride, accumulate, h.yy);
    put8(p + 4 * stride, accumulate, h.yz);
    put8(p + 5 * stride, accumulate, h.zz);
}

/* write the VW lanes of v to VW consecutive rows (row stride `stride` doubles) */
inline void store_rows(__global double *p, int stride, real v)
{
    p[0] = v.s0;
    p[stride] = v.s1;
    p[2 * stride] = v.s2;
    p[3 * stride] = v.s3;
    p[4 * stride] = v.s4;
    p[5 * stride] = v.s5;
    p[6 * stride] = v.s6;
    p[7 * stride] = v.s7;
}

inline v3 load_points(__global const double *X, int C, int blk)
{
    return v3_make(vload8(blk, X), vload8(blk, X + C), vload8(blk, X + 2 * C));
}
#endif /* VHMA_BASIS_COMMON */

/* components per edge in ES and per corner in CB */
#undef NEC
#undef NCC
#if ORDER == 0
#define NEC 1
#define NCC 1
#elif ORDER == 1
#define NEC 2
#define NCC 4
#else
#define NEC 2
#define NCC 10
#endif

/* ---------------------------------------------------------------------------------------------- */
/* Element bodies, shared by the two schedules. Scratch pointers address the element's first
 * component for the block's 8 lanes; `cs` is the stride between components (C in the wide
 * layout, VW in the blocked one). */

/* edge e for the points x: I and (orders 1, 2) 1 / E, the only edge terms the faces cannot form
 * from their own corner vectors */
inline void CAT(edge_terms, ORDER)(v3 x, int e, __global const double *V, __global const int *EV,
                                   __global const double *EL, __global double *out, int cs)
{
    const v3 a = v3_rel(V + 3 * EV[2 * e], x);
    const v3 b = v3_rel(V + 3 * EV[2 * e + 1], x);
    const real Ra = sqrt(v3_dot(a, a));
    const real Rb = sqrt(v3_dot(b, b));
    const real ab = v3_dot(a, b);
    const real P = Ra * Rb;
    const v3 axb = v3_cross(a, b);
    /* E = Ra Rb + a.b, in the cancellation-free form |a x b|^2 / (Ra Rb - a.b) when a.b < 0 */
    const real E = select(v3_dot(axb, axb) / (P - ab), P + ab, ab >= 0.0);
    const real s = Ra + Rb;
    const double L = EL[e];
    const real iE = 1.0 / E;
    const real LE = L * iE;
    vstore8(log1p_nonnegative(LE * (s + L)), 0, out);
#if ORDER >= 1
    vstore8(iE, 0, out + cs); /* the faces rebuild grad I, K, Hess I from 1/E and their corners */
#endif
}

/* face t for the points x: face columns of the output rows `row` (the block's first point,
 * entry nv + t), and the three corner terms stored at (accumulate = 0) or added to (1) k1, k2, k3,
 * whose components are kcs apart */
inline void CAT(face_terms, ORDER)(v3 x, int t, __global const double *V, __global const int *FV,
                                   __global const int *FE, __global const double *EL,
                                   __global const double *FN, __global const double *FM,
                                   __global const double *FG, __global const double *FC,
                                   __global const double *es, int cs, __global double *k1,
                                   __global double *k2, __global double *k3, int kcs, int accumulate,
                                   int na, int row, __global double *OV, __global double *OG,
                                   __global double *OH)
{
    const v3 a1 = v3_rel(V + 3 * FV[3 * t], x);
    const v3 a2 = v3_rel(V + 3 * FV[3 * t + 1], x);
    const v3 a3 = v3_rel(V + 3 * FV[3 * t + 2], x);
    const real R1 = sqrt(v3_dot(a1, a1));
    const real R2 = sqrt(v3_dot(a2, a2));
    const real R3 = sqrt(v3_dot(a3, a3));
    /* van Oosterom-Strackee solid angle with atan2 */
    const real num = v3_dot(a1, v3_cross(a2, a3));
    const real den = R1 * R2 * R3 + v3_dot(a1, a2) * R3 + v3_dot(a2, a3) * R1 + v3_dot(a3, a1) * R2;
    const real Omega = 2.0 * atan2_closed(num, den);
    const v3 n = v3_const(FN + 3 * t);
    const real h = -v3_dot(a1, n); /* n . (x - p1) */
    const v3 m1 = v3_const(FM + 9 * t), m2 = v3_const(FM + 9 * t + 3), m3 = v3_const(FM + 9 * t + 6);
    __global const double *e1 = es + FE[3 * t] * NEC * cs;
    __global const double *e2 = es + FE[3 * t + 1] * NEC * cs;
    __global const double *e3 = es + FE[3 * t + 2] * NEC * cs;
    const real I1 = vload8(0, e1), I2 = vload8(0, e2), I3 = vload8(0, e3);
    /* S = sum_e d_e I_e + h Omega, d_e = m_e . (p_e - x) */
    const real S = v3_dot(m1, a1) * I1 + v3_dot(m2, a2) * I2 + v3_dot(m3, a3) * I3 + h * Omega;
    store_rows(OV + row, na, -INV_FOUR_PI * S);

    __global const double *c = FC + 9 * t;
    const real cI1 = c[0] * I1 + c[1] * I2 + c[2] * I3;
    const real cI2 = c[3] * I1 + c[4] * I2 + c[5] * I3;
    const real cI3 = c[6] * I1 + c[7] * I2 + c[8] * I3;
    const v3 g1 = v3_const(FG + 9 * t), g2 = v3_const(FG + 9 * t + 3), g3 = v3_const(FG + 9 * t + 6);
    const real phi1 = 1.0 - v3_dot(g1, a1);
    const real phi2 = 1.0 - v3_dot(g2, a2);
    const real phi3 = 1.0 - v3_dot(g3, a3);
    /* W_k = phi_k Omega + h sum_e c_ke I_e */
    put8(k1, accumulate, phi1 * Omega + h * cI1);
    put8(k2, accumulate, phi2 * Omega + h * cI2);
    put8(k3, accumulate, phi3 * Omega + h * cI3);
#if ORDER >= 1
    /* Edge k runs from corner k to k+1 in the face's own direction, so with the corner vectors
     * (a_k, a_k+1) and the stored 1/E of the (undirected) edge:
     *   grad I_k = (L/E) u_k, u_k = ^a_k + ^a_k+1,   K_k = (a_k x a_k+1) s_k / (R_k R_k+1 E),
     * the Biot-Savart vector of the face's traversal (no sign flip needed). */
    const real i1 = 1.0 / R1, i2 = 1.0 / R2, i3 = 1.0 / R3;
    const v3 h1 = v3_scale(i1, a1), h2 = v3_scale(i2, a2), h3 = v3_scale(i3, a3);
    const v3 u1 = v3_add(h1, h2), u2 = v3_add(h2, h3), u3 = v3_add(h3, h1);
    const real iE1 = vload8(0, e1 + cs), iE2 = vload8(0, e2 + cs), iE3 = vload8(0, e3 + cs);
    const real LE1 = EL[FE[3 * t]] * iE1, LE2 = EL[FE[3 * t + 1]] * iE2, LE3 = EL[FE[3 * t + 2]] * iE3;
    const v3 gI1 = v3_scale(LE1, u1), gI2 = v3_scale(LE2, u2), gI3 = v3_scale(LE3, u3);
    const real s1 = R1 + R2, s2 = R2 + R3, s3 = R3 + R1;
    const v3 K1 = v3_scale(s1 * i1 * i2 * iE1, v3_cross(a1, a2));
    const v3 K2 = v3_scale(s2 * i2 * i3 * iE2, v3_cross(a2, a3));
    const v3 K3 = v3_scale(s3 * i3 * i1 * iE3, v3_cross(a3, a1));
    const v3 gO = v3_add(K1, v3_add(K2, K3));
    /* grad S = Omega n - sum_e I_e m_e */
    const v3 gS = v3_sub(v3_scale(Omega, n),
                         v3_add(v3_scale(I1, m1), v3_add(v3_scale(I2, m2), v3_scale(I3, m3))));
    store_rows(OG + 3 * row, 3 * na, -INV_FOUR_PI * gS.x);
    store_rows(OG + 3 * row + 1, 3 * na, -INV_FOUR_PI * gS.y);
    store_rows(OG + 3 * row + 2, 3 * na, -INV_FOUR_PI * gS.z);
    const v3 cg1 = v3_comb(c[0], gI1, c[1], gI2, c[2], gI3);
    const v3 cg2 = v3_comb(c[3], gI1, c[4], gI2, c[5], gI3);
    const v3 cg3 = v3_comb(c[6], gI1, c[7], gI2, c[8], gI3);
    /* grad W_k = Omega g_k + phi_k grad Omega + cI_k n + h sum_e c_ke grad I_e */
    const real O = Omega;
    v3_put(k1 + kcs, kcs, accumulate, v3_add(v3_add(v3_scale(O, g1), v3_scale(phi1, gO)),
                                             v3_add(v3_scale(cI1, n), v3_scale(h, cg1))));
    v3_put(k2 + kcs, kcs, accumulate, v3_add(v3_add(v3_scale(O, g2), v3_scale(phi2, gO)),
                                             v3_add(v3_scale(cI2, n), v3_scale(h, cg2))));
    v3_put(k3 + kcs, kcs, accumulate, v3_add(v3_add(v3_scale(O, g3), v3_scale(phi3, gO)),
                                             v3_add(v3_scale(cI3, n), v3_scale(h, cg3))));
#endif
#if ORDER >= 2
    /* dK_k = f_k [l_k]x + K_k q_k^T with q_k = grad f_k / f_k; the [l]x terms are antisymmetric and
     * drop out of Hess Omega = sym(sum_k dK_k) (sym_outer2 is twice sym):
     *   q_k = (s_k / E_k - 1 / s_k) u_k + ^a_k / R_k + ^a_k+1 / R_k+1 */
    const real se1 = s1 * iE1, se2 = s2 * iE2, se3 = s3 * iE3;
    const v3 w1 = v3_scale(i1, h1), w2 = v3_scale(i2, h2), w3 = v3_scale(i3, h3);
    const v3 q1 = v3_add(v3_scale(se1 - 1.0 / s1, u1), v3_add(w1, w2));
    const v3 q2 = v3_add(v3_scale(se2 - 1.0 / s2, u2), v3_add(w2, w3));
    const v3 q3 = v3_add(v3_scale(se3 - 1.0 / s3, u3), v3_add(w3, w1));
    const sym3 HO =
        sym_scale(0.5, sym_add(sym_outer2(K1, q1), sym_add(sym_outer2(K2, q2), sym_outer2(K3, q3))));
    /* Hess S = sym(n gO^T - sum_e m_e gI_e^T) */
    sym3 HS = sym_sub(sym_outer2(n, gO),
                      sym_add(sym_outer2(m1, gI1), sym_add(sym_outer2(m2, gI2), sym_outer2(m3, gI3))));
    HS = sym_scale(-0.5 * INV_FOUR_PI, HS);
    store_rows(OH + 6 * row, 6 * na, HS.xx);
    store_rows(OH + 6 * row + 1, 6 * na, HS.xy);
    store_rows(OH + 6 * row + 2, 6 * na, HS.xz);
    store_rows(OH + 6 * row + 3, 6 * na, HS.yy);
    store_rows(OH + 6 * row + 4, 6 * na, HS.yz);
    store_rows(OH + 6 * row + 5, 6 * na, HS.zz);
    /* Hess I_k = (L/E) [ -(1/R_k + 1/R_k+1) Id + ^a ^a^T / R_k + ^b ^b^T / R_k+1 + (s/E) u u^T ];
     * P_k = ^a_k ^a_k^T / R_k is shared by the two edges at corner k (sym_outer2 is twice it) */
    const sym3 P1 = sym_outer2(w1, h1), P2 = sym_outer2(w2, h2), P3 = sym_outer2(w3, h3);
    const sym3 HI1 = edge_hessian(LE1, i1 + i2, se1, P1, P2, u1);
    const sym3 HI2 = edge_hessian(LE2, i2 + i3, se2, P2, P3, u2);
    const sym3 HI3 = edge_hessian(LE3, i3 + i1, se3, P3, P1, u3);
    /* Hess W_k = sym2(g_k, gO) + phi_k HO + sym2(n, cg_k) + h sum_e c_ke HI_e */
    sym3 H1 = sym_axpy(phi1, HO, sym_add(sym_outer2(g1, gO), sym_outer2(n, cg1)));
    H1 = sym_axpy(h * c[0], HI1, sym_axpy(h * c[1], HI2, sym_axpy(h * c[2], HI3, H1)));
    sym_put(k1 + 4 * kcs, kcs, accumulate, H1);
    sym3 H2 = sym_axpy(phi2, HO, sym_add(sym_outer2(g2, gO), sym_outer2(n, cg2)));
    H2 = sym_axpy(h * c[3], HI1, sym_axpy(h * c[4], HI2, sym_axpy(h * c[5], HI3, H2)));
    sym_put(k2 + 4 * kcs, kcs, accumulate, H2);
    sym3 H3 = sym_axpy(phi3, HO, sym_add(sym_outer2(g3, gO), sym_outer2(n, cg3)));
    H3 = sym_axpy(h * c[6], HI1, sym_axpy(h * c[7], HI2, sym_axpy(h * c[8], HI3, H3)));
    sym_put(k3 + 4 * kcs, kcs, accumulate, H3);
#endif
}

/* vertex v: sum of its corner terms (corner c at cb + c * NCC * cs) into the output rows */
inline void CAT(vertex_terms, ORDER)(int v, __global const int *VP, __global const int *VC,
                                     __global const double *cb, int cs, int na, int row,
                                     __global double *OV, __global double *OG, __global double *OH)
{
    const int begin = VP[v], end = VP[v + 1];
    real acc[NCC];
    for (int k = 0; k < NCC; ++k)
        acc[k] = (real)(0.0);
    for (int r = begin; r < end; ++r) {
        __global const double *src = cb + VC[r] * NCC * cs;
        for (int k = 0; k < NCC; ++k)
            acc[k] += vload8(0, src + k * cs);
    }
    store_rows(OV + row, na, INV_FOUR_PI * acc[0]);
#if ORDER >= 1
    for (int k = 0; k < 3; ++k)
        store_rows(OG + 3 * row + k, 3 * na, INV_FOUR_PI * acc[1 + k]);
#endif
#if ORDER >= 2
    for (int k = 0; k < 6; ++k)
        store_rows(OH + 6 * row + k, 6 * na, INV_FOUR_PI * acc[4 + k]);
#endif
}

/* ---------------------------------------------------------------------------------------------- */
/* Blocked schedule (CPUs): one work item per block of 8 points does every edge, face and vertex in
 * turn, with its own scratch (ES block (ne, NEC, 8)) and its own vertex accumulators (VB block
 * (nv, NCC, 8)) that the faces add their corner terms to, so the working set of a block stays in
 * the core's cache and nothing is shared between work items. Range: (blocks,). */
__kernel void CAT(blocked, ORDER)(__global const double *X,    /* (3, C) points of the chunk */
                                  __global const double *V,    /* (nv, 3) cage vertices */
                                  __global const int *EV,      /* (ne, 2) undirected edges i < j */
                                  __global const double *EL,   /* (ne,) edge lengths */
                                  __global const int *FV,      /* (nf, 3) corners */
                                  __global const int *FE,      /* (nf, 3) edge of face edge k */
                                  __global const double *FN,   /* (nf, 3) outward unit normal */
                                  __global const double *FM,   /* (nf, 3, 3) edge normals m_e */
                                  __global const double *FG,   /* (nf, 3, 3) barycentric gradients */
                                  __global const double *FC,   /* (nf, 3, 3) c[k, e] = g_k . m_e */
                                  __global const int *VP,      /* (nv + 1,) CSR row pointers */
                                  __global const int *VC,      /* corner ids 3 t + k by vertex */
                                  const int C, const int nv, const int ne, const int nf,
                                  __global double *ES,         /* (blocks, ne, NEC, 8) */
                                  __global double *VB,         /* (blocks, nv, NCC, 8) */
                                  __global double *OV,         /* (C, na) */
                                  __global double *OG,         /* (C, na, 3) */
                                  __global double *OH)         /* (C, na, 6) */
{
    const int blk = get_global_id(0);
    const int na = nv + nf;
    const v3 x = load_points(X, C, blk);
    __global double *es = ES + (size_t)blk * ne * NEC * VW;
    __global double *vb = VB + (size_t)blk * nv * NCC * VW;
    const int row = VW * blk * na;
    for (int i = 0; i < nv * NCC; ++i)
        vstore8((real)(0.0), i, vb);
    for (int e = 0; e < ne; ++e)
        CAT(edge_terms, ORDER)(x, e, V, EV, EL, es + e * NEC * VW, VW);
    /* the corner terms go straight into the block's vertex accumulators */
    for (int t = 0; t < nf; ++t)
        CAT(face_terms, ORDER)(x, t, V, FV, FE, EL, FN, FM, FG, FC, es, VW,
                               vb + FV[3 * t] * NCC * VW, vb + FV[3 * t + 1] * NCC * VW,
                               vb + FV[3 * t + 2] * NCC * VW, VW, 1, na, row + nv + t, OV, OG, OH);
    for (int v = 0; v < nv; ++v) {
        __global const double *src = vb + v * NCC * VW;
        store_rows(OV + row + v, na, INV_FOUR_PI * vload8(0, src));
#if ORDER >= 1
        for (int k = 0; k < 3; ++k)
            store_rows(OG + 3 * (row + v) + k, 3 * na, INV_FOUR_PI * vload8(0, src + (1 + k) * VW));
#endif
#if ORDER >= 2
        for (int k = 0; k < 6; ++k)
            store_rows(OH + 6 * (row + v) + k, 6 * na, INV_FOUR_PI * vload8(0, src + (4 + k) * VW));
#endif
    }
}

/* ---------------------------------------------------------------------------------------------- */
/* Wide schedule (GPUs): three passes, each over (cage element, block of points), with scratch
 * shared by the chunk: ES (ne, NEC, C), CB (3 nf, NCC, C). Dimension 0 is padded to the
 * work-group size; `count` is the real number of elements. */
__kernel void CAT(edges, ORDER)(__global const double *X, __global const double *V,
                                __global const int *EV, __global const double *EL, const int C,
                                const int count, __global double *ES)
{
    const int e = get_global_id(0);
    const int blk = get_global_id(1);
    if (e >= count)
        return;
    CAT(edge_terms, ORDER)(load_points(X, C, blk), e, V, EV, EL, ES + e * NEC * C + VW * blk, C);
}

__kernel void CAT(faces, ORDER)(__global const double *X, __global const double *V,
                                __global const int *FV, __global const int *FE,
                                __global const double *EL, __global const double *FN,
                                __global const double *FM, __global const double *FG,
                                __global const double *FC, const int C, const int nv, const int na,
                                const int count, __global const double *ES, __global double *CB,
                                __global double *OV, __global double *OG, __global double *OH)
{
    const int t = get_global_id(0);
    const int blk = get_global_id(1);
    if (t >= count)
        return;
    __global double *k1 = CB + 3 * t * NCC * C + VW * blk;
    CAT(face_terms, ORDER)(load_points(X, C, blk), t, V, FV, FE, EL, FN, FM, FG, FC, ES + VW * blk, C,
                           k1, k1 + NCC * C, k1 + 2 * NCC * C, C, 0, na, VW * blk * na + nv + t, OV,
                           OG, OH);
}

__kernel void CAT(vertices, ORDER)(__global const int *VP, __global const int *VC, const int C,
                                   const int na, const int count, __global const double *CB,
                                   __global double *OV, __global double *OG, __global double *OH)
{
    const int v = get_global_id(0);
    const int blk = get_global_id(1);
    if (v >= count)
        return;
    CAT(vertex_terms, ORDER)(v, VP, VC, CB + VW * blk, C, na, VW * blk * na + v, OV, OG, OH);
}
