/* The medium along one segment of the walker (fs_walk.h): a field's value at a point of
 * the segment (the cell's own in nearest mode, the trilinear interpolation of the eight
 * centres around it otherwise: fs_seg_value, fs_seg_trilinear), the segment's optical
 * depth (Eq. M.2 of docs/theory.md: sigma_t len, or Simpson's rule, exact for the cubic
 * that the trilinear field is along a ray within one interpolation cell) and the emission
 * it sends to its start (Eq. M.3). Within a half cell of the walk every value is a blend
 * of the same eight centres (fs_seg_corners), so nothing is searched for.
 * The estimators (fs_thesis.c, fs_reference.c, fs_cache_read.c) and the shadow rays
 * (fs_grid.c) all integrate segments with these; the hot ones are specialised by the
 * grid's case as the walker is.
 */
#ifndef FS_SEGMENT_H
#define FS_SEGMENT_H

#include "fs_grid.h"

/* Integral of exp(-sigma_t s) for s in [0, len]: the emission weight of a homogeneous
 * segment (its series for tiny optical depths, where 1 - e^-x loses digits). */
static inline double transmittance_integral(double st, double len) {
    double tau = st * len;
    return tau > 1e-4 ? -expm1(-tau) / st : len * (1.0 - 0.5 * tau);
}

/* The same integral over a segment of optical depth tau = st len whose em = expm1(-tau)
 * is already formed (a walk that carries the transmittance on as 1 + em: one expm1 a
 * segment for both). */
static inline double transmittance_integral_em(double tau, double len, double em) {
    return tau > 1e-4 ? -em * len / tau : len * (1.0 - 0.5 * tau);
}

/* ---------------------------------------------------------------- values along a segment */
/* The trilinear blend of the eight values v[4i + 2j + k] (i, j, k the corners along x, y, z)
 * with weights w. */
static inline double fs_trilerp(const double v[8], const double w[3]) {
    double c00 = v[0] + (v[1] - v[0]) * w[2], c01 = v[2] + (v[3] - v[2]) * w[2];
    double c10 = v[4] + (v[5] - v[4]) * w[2], c11 = v[6] + (v[7] - v[6]) * w[2];
    double c0 = c00 + (c01 - c00) * w[1], c1 = c10 + (c11 - c10) * w[1];
    return c0 + (c1 - c0) * w[0];
}

/* Trilinear interpolation of a per-cell field f (stride floats per cell, component comp) at
 * p within segment s: the segment's half cell lies in one interpolation cell, between the
 * centres c0 and c0 + 1 on each axis with c0 = (c + 1) / 2 - 1 for half cell c (clamped to
 * the segment's block: beyond its outer centres the edge value), so no search is needed. */
static inline double fs_seg_trilinear(const FsGrid *g, const float *f, int stride, int comp, const FsSeg *s,
                                      const double p[3]) {
    const FsCells b = fs_seg_cells(g, s, g->n_blocks > 1);
    int i0[3], i1[3];
    double w[3];
    for (int a = 0; a < 3; ++a) {
        int c0 = (s->c[a] + 1) / 2 - 1;
        double x = (p[a] - b.lo[a]) * g->inv_d[a] - 0.5 - c0;
        w[a] = x < 0.0 ? 0.0 : x > 1.0 ? 1.0 : x;
        i0[a] = c0 < 0 ? 0 : c0;
        i1[a] = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
    }
#define FS_AT(I, J, K)                                                                                              \
    ((double)f[(b.base + ((size_t)I[0] * (size_t)b.n[1] + (size_t)J[1]) * (size_t)b.n[2] + (size_t)K[2]) *            \
                   (size_t)stride +                                                                                  \
               (size_t)comp])
    double c00 = FS_AT(i0, i0, i0) * (1 - w[2]) + FS_AT(i0, i0, i1) * w[2];
    double c01 = FS_AT(i0, i1, i0) * (1 - w[2]) + FS_AT(i0, i1, i1) * w[2];
    double c10 = FS_AT(i1, i0, i0) * (1 - w[2]) + FS_AT(i1, i0, i1) * w[2];
    double c11 = FS_AT(i1, i1, i0) * (1 - w[2]) + FS_AT(i1, i1, i1) * w[2];
#undef FS_AT
    double c0 = c00 * (1 - w[1]) + c01 * w[1], c1 = c10 * (1 - w[1]) + c11 * w[1];
    return c0 * (1 - w[0]) + c1 * w[0];
}

/* The same for an RGB field (three floats per cell), the weights found once. */
static inline void fs_seg_trilinear_rgb_k(const FsGrid *g, const float *f, const FsSeg *s, const double p[3],
                                          double out[3], const int blocks) {
    const FsCells b = fs_seg_cells(g, s, blocks);
    double w[3];
    size_t base = b.base;
    long off[3];
    for (int a = 0; a < 3; ++a) {
        int c0 = (s->c[a] + 1) / 2 - 1;
        double x = (p[a] - b.lo[a]) * g->inv_d[a] - 0.5 - c0;
        w[a] = x < 0.0 ? 0.0 : x > 1.0 ? 1.0 : x;
        int i0 = c0 < 0 ? 0 : c0, i1 = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
        long stride = a == 0 ? (long)b.n[1] * b.n[2] : a == 1 ? (long)b.n[2] : 1;
        base += (size_t)i0 * (size_t)stride;
        off[a] = (long)(i1 - i0) * stride;
    }
    for (int comp = 0; comp < 3; ++comp) {
        double v[8];
        for (int c = 0; c < 8; ++c)
            v[c] = f[3 * (size_t)((long)base + ((c >> 2) & 1) * off[0] + ((c >> 1) & 1) * off[1] + (c & 1) * off[2]) +
                     (size_t)comp];
        out[comp] = fs_trilerp(v, w);
    }
}

/* A field's value at o + t dir within segment s: the cell's own (nearest) or interpolated. */
static inline double fs_seg_value(const FsGrid *g, const float *f, int stride, int comp, const FsSeg *s,
                                  const double o[3], const double dir[3], double t) {
    if (g->interpolation != FS_INTERP_TRILINEAR) return (double)f[s->v * (size_t)stride + (size_t)comp];
    double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
    return fs_seg_trilinear(g, f, stride, comp, s, p);
}

/* The eight centres of the interpolation cell of half-cell segment s, corner c (c = 4i + 2j
 * + k, as fs_trilerp) at storage index fs_corner_index(k, c), and the trilinear weights wa,
 * wb at o + ta dir and o + (ta + len) dir, and wm at their middle (wm may be NULL): within a
 * half cell the weights are linear in t (the clamped region beyond the outer centres
 * included), so every value along the segment is a blend of these eight with weights
 * wa + (wb - wa) s / len. */
typedef struct {
    size_t base;   /* corner 0 */
    long off[3];   /* what a corner adds on each axis whose bit it has */
} FsCorners;

FS_ALWAYS_INLINE void fs_seg_corners(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                     double ta, double len, const int blocks, FsCorners *k, double wa[3], double wb[3],
                                     double wm[3]) {
    const FsCells b = fs_seg_cells(g, s, blocks);
    k->base = b.base;
    const double tb = ta + len;
    for (int a = 0; a < 3; ++a) {
        int c0 = (s->c[a] + 1) / 2 - 1;
        int i0 = c0 < 0 ? 0 : c0, i1 = c0 + 1 >= b.n[a] ? b.n[a] - 1 : c0 + 1;
        long stride = a == 0 ? (long)b.n[1] * b.n[2] : a == 1 ? (long)b.n[2] : 1;
        k->base += (size_t)i0 * (size_t)stride;
        k->off[a] = (long)(i1 - i0) * stride;
        double x0 = b.lo[a] + (c0 + 0.5) * g->d[a];
        double xa = (o[a] + ta * dir[a] - x0) * g->inv_d[a], xb = (o[a] + tb * dir[a] - x0) * g->inv_d[a];
        wa[a] = xa < 0.0 ? 0.0 : xa > 1.0 ? 1.0 : xa;
        wb[a] = xb < 0.0 ? 0.0 : xb > 1.0 ? 1.0 : xb;
        if (wm) wm[a] = 0.5 * (wa[a] + wb[a]);
    }
}

static inline size_t fs_corner_index(const FsCorners *k, int c) {
    return (size_t)((long)k->base + ((c >> 2) & 1) * k->off[0] + ((c >> 1) & 1) * k->off[1] + (c & 1) * k->off[2]);
}

/* Eq. M.2: the optical depth of sigma_t over [ta, ta + len] within segment s: sigma_t len
 * in nearest mode; in trilinear mode Simpson's rule, exact for the cubic that the
 * trilinear field is along a ray within one interpolation cell. */
/* The trilinear optical depth: the eight centres loaded once, the weights at both ends
 * (linear in t, so the middle's are their mean). */
static inline double fs_segment_tau_trilinear(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                              double ta, double len, const int blocks) {
    double v[8], wa[3], wb[3], wm[3];
    FsCorners k;
    fs_seg_corners(g, s, o, dir, ta, len, blocks, &k, wa, wb, wm);
    for (int c = 0; c < 8; ++c) v[c] = g->sigma_t[fs_corner_index(&k, c)];
    return len * (fs_trilerp(v, wa) + 4.0 * fs_trilerp(v, wm) + fs_trilerp(v, wb)) / 6.0;
}

/* trilinear and blocks (whether the grid may hold several blocks: the walk's skip) as
 * constants where the hot loops are specialised. */
FS_ALWAYS_INLINE double fs_segment_tau_sh(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                          double ta, double len, const int trilinear, const int blocks) {
    if (!trilinear) return (double)g->sigma_t[s->v] * len;
    return fs_segment_tau_trilinear(g, s, o, dir, ta, len, blocks);
}

static inline double fs_segment_tau(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3], double ta,
                                    double len) {
    return fs_segment_tau_sh(g, s, o, dir, ta, len, g->interpolation == FS_INTERP_TRILINEAR, g->n_blocks > 1);
}

/* Eq. M.3: the emission a segment sends to its start, \int T(ta, t) j(t) dt over [ta, ta + len]
 * with T(ta, t) = exp(-tau(ta, t)) and tau = the segment's optical depth, times T_in, the
 * transmittance up to ta. Nearest mode: exact,
 * j (1 - e^{-tau}) / sigma_t. Trilinear mode: one point t drawn from the exponential of
 * the segment's mean extinction tau / len with u in [0, 1) (inversion), weighted by
 * T(ta, t) j(t) / pdf(t): unbiased for u uniform, and exact whatever u when sigma_t and j
 * are constant on the segment. */
static inline void fs_segment_emission_trilinear(const FsGrid *g, const FsSeg *sg, const double o[3],
                                                 const double dir[3], double ta, double len, double tau, double u,
                                                 double T_in, double out[3], const int blocks) {
    out[0] = out[1] = out[2] = 0.0;
    if (!(len > 0.0)) return;
    double s, pdf; /* distance from ta, and its density */
    if (tau > 1e-6) {
        /* s = -log(1 - u q) / mean with q = 1 - e^{-tau}, so e^{-mean s} = 1 - u q */
        double mean = tau / len, q = -expm1(-tau), e_s = 1.0 - u * q;
        s = -log1p(-u * q) / mean;
        if (s > len) s = len;
        pdf = mean * e_s / q;
    } else {
        s = u * len;
        pdf = 1.0 / len;
    }
    double t = ta + s, j[3];
    double T = exp(-fs_segment_tau_sh(g, sg, o, dir, ta, s, 1, blocks));
    double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
    fs_seg_trilinear_rgb_k(g, g->emission, sg, p, j, blocks);
    const double w = T_in * T / pdf;
    for (int a = 0; a < 3; ++a) out[a] = w * j[a];
}

/* The nearest case inline at every caller, the trilinear one where the compiler sees fit. */
FS_ALWAYS_INLINE void fs_segment_emission_sh(const FsGrid *g, const FsSeg *sg, const double o[3], const double dir[3],
                                             double ta, double len, double tau, double u, double T_in, double out[3],
                                             const int trilinear, const int blocks) {
    if (!trilinear) {
        const float *j = g->emission + 3 * sg->v;
        double w = transmittance_integral(g->sigma_t[sg->v], len);
        for (int a = 0; a < 3; ++a) out[a] = T_in * w * j[a];
        return;
    }
    fs_segment_emission_trilinear(g, sg, o, dir, ta, len, tau, u, T_in, out, blocks);
}

FS_ALWAYS_INLINE void fs_segment_emission(const FsGrid *g, const FsSeg *s, const double o[3], const double dir[3],
                                       double ta, double len, double tau, double u, double T_in, double out[3]) {
    fs_segment_emission_sh(g, s, o, dir, ta, len, tau, u, T_in, out, g->interpolation == FS_INTERP_TRILINEAR,
                           g->n_blocks > 1);
}

#endif
