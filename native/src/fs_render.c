/* The integrators of firesmoke (docs/theory.md has the equations this file cites).
 *
 * One physical model: the radiative transfer equation in a grey medium with extinction
 * sigma_t, scattering sigma_s (albedo sigma_s/sigma_t), a Henyey-Greenstein phase
 * function with asymmetry g, and an emission source j (W/(m3 sr), RGB) per voxel.
 *
 *   dL/ds = -sigma_t L + sigma_s \int p(w.w') L(w') dw' + j
 *
 * Two ways of solving it:
 * - FS_MODE_THESIS (Shin 2013): fixed-step ray marching. Each lit voxel is a point light
 *   of intensity j V (W/sr); single scattering sums light from them (Eq. 3.5) with the
 *   shadow transmittance of Algorithm 5; multiple scattering shoots N directions per
 *   step (Eq. 3.6) up to a depth limit. Each approximation is marked BIASED below.
 * - FS_MODE_REFERENCE: an unbiased estimator of the same equation. Free-flight distances
 *   are sampled exactly through the piecewise-constant grid (the optical depth is summed
 *   voxel by voxel, so no majorant and no null collisions are needed), emission is
 *   integrated analytically along every path segment, scattering continues to any depth
 *   (Russian roulette on weak paths), lamps by next-event estimation.
 *
 * Surfaces (docs/theory.md, "Surfaces and the world light"): triangles in a BVH
 * (fs_bvh.c), opaque, Lambertian and double-sided. Camera rays integrate the medium up to
 * the first surface and add its reflected light times the transmittance (Eq. S.1); every
 * shadow ray and reference path segment stops at them. Without triangles no code path
 * below changes: the images are bit for bit those of the volume-only core.
 *
 * Grids are C-order [i][j][k] (x slowest), values at cell centres, piecewise constant
 * within a cell. Empty-space skipping: 8^3-voxel bricks that hold nothing (no
 * extinction, no emission, no solid) are stepped over in one jump by the marcher.
 */
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "firesmoke.h"
#include "fs_bvh.h"
#include "fs_platform.h"
#include "fs_sample.h"

#define FS_BRICK_LOG2 3
#define FS_BRICK (1 << FS_BRICK_LOG2)
#define FS_TAU_MAX 16.118 /* BIASED: rays stop once transmittance is below e^-16.118 = 1e-7 */
/* In-scattering behind a transmittance below this plays Russian roulette (unbiased). At
 * 0.1 it removes a third of the shadow rays on room_fire: samples behind that much smoke
 * carry at most a tenth of the weight of the first ones. Not within FS_NEAR_FIRE voxels
 * of a fire light: the light there is so strong that the roulette's survivors, weighted
 * up by 1 / survival, were nearly all of the image's fireflies (16x the noise on
 * room_fire_small for half the time). */
#define FS_RR_T 0.1
#define FS_NEAR_FIRE 2
#define FS_SIGMA_SOLID 1e30f /* extinction stored in solid voxels */
/* Reference paths whose weight falls below this play Russian roulette. With soot's albedo
 * (0.25) a path is below it after two or three collisions, whose light is a few per cent
 * of the image: measured on room_fire_small at 100x100, noise^2 x time was 1.5x lower
 * than at 1e-3 (plateau 2e-2 to 5e-2; at 1e-1 the survivors' fireflies win). */
#define FS_RR_BETA 3e-2

struct FsRenderer {
    FsSettings s;
    FsCamera cam;
    int n[3];
    size_t n_voxels;
    double lo[3], d[3], hi[3], inv_d[3];
    float *sigma_t, *sigma_s, *emission, *gradient;
    uint8_t *emits; /* 1 where the emission is nonzero: one byte to test, not three floats */
    uint8_t *solid;
    int32_t *light_index;
    float *lights;
    int n_lights;
    double *light_cdf; /* cumulative luminance of the lights, for FS_SELECT_POWER */
    int32_t *light_of_voxel; /* FS_SELECT_IMPORTANCE: the light in each voxel, -1 none */
    float *imp_cdf;          /* FS_SELECT_IMPORTANCE: per cell of FS_IMP^3 voxels, cumulative importance */
    int ni[3];               /* importance cells per axis (0: no table, too big) */
    uint8_t *near_fire;      /* 1 within FS_NEAR_FIRE voxels of a fire light: no Russian roulette there */
    float *placement;
    int n_placement;
    FsLamp *lamps;
    int n_lamps;
    FsBvh *bvh;           /* the surfaces, or NULL */
    float *albedo;        /* per triangle, linear RGB diffuse reflectance */
    int world;            /* the background radiance is nonzero: it lights smoke and surfaces */
    int any_scattering;   /* some voxel has sigma_s > 0 */
    int nb[3];
    uint8_t *brick_active;
    float *emit_pdf;      /* per voxel: NEE pdf per volume, power / (total power x voxel volume) */
    size_t *emit_voxel;   /* emitting voxels, and their cumulative power */
    double *emit_cdf;
    size_t n_emit;
    volatile long *cache_state;  /* voxel cache: 0 empty, 1 being written, 2 ready */
    float *cache_value;
    volatile long long cache_lookups, cache_hits;
    double right[3], up[3], fwd[3], tan_half;
    double *accum[FS_LAYER_COUNT];
    uint32_t *pixel_samples; /* camera samples so far, per pixel (adaptive passes differ) */
    double *pixel_seconds;   /* wall time spent on each pixel's samples */
    uint64_t samples;        /* the fewest of them */
    FsStats stats;
    volatile long cancel;    /* fs_renderer_cancel: while set, a pass's threads stop at the next pixel */
    float *cache_single, *cache_multiple; /* cache mode: phi / (4 pi) per voxel, W/(m2 sr) RGB, by order */
    float *cache_lin;        /* cache mode: S and its slopes per voxel (cache_linearise) */
};

typedef struct {
    FsRng rng;
    uint32_t light_counter; /* van der Corput index for light selection (Section 3.3.3) */
    uint32_t place_counter; /* van der Corput index for voxel placement (Section 3.3.3) */
    float light_rotation;   /* Cranley-Patterson rotation of that sequence, per sample */
    uint64_t cache_lookups, cache_hits;
    struct FsSegment *segments; /* reference mode: scratch for one ray's voxel segments */
    size_t max_segments;
} FsSampler;

/* One voxel crossed by a reference-mode ray, for guided collision sampling. */
typedef struct FsSegment {
    double ta, len, st, ss, T_in;
    double light;  /* the cell's estimate of the light arriving there */
    double weight; /* the segment's share of the guided density: light sigma_s \int T */
} FsSegment;

/* ---------------------------------------------------------------- vector helpers */
/* Cancel is asked inside the loops whose count a setting can make huge (directions,
 * lights per step, path vertices, samples per pixel), so any pass stops within a few
 * shadow rays of work; the pixel being rendered then keeps what it had. */
static inline int cancelled(const FsRenderer *r) { return fs_atomic_load(&r->cancel) != 0; }

static inline double dot3(const double a[3], const double b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static inline void normalize3(double a[3]) {
    double l = sqrt(dot3(a, a));
    if (l > 0) { a[0] /= l; a[1] /= l; a[2] /= l; }
}
static inline void cross3(const double a[3], const double b[3], double out[3]) {
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}
static inline float frac1(float x) { return x - floorf(x); }

/* Orthonormal basis with b3 = pivot (Section 3.4: basis1 = p x a, basis2 = basis1 x p). */
static void basis_from(const double p[3], double b1[3], double b2[3]) {
    double a[3] = {1, 0, 0};
    if (fabs(p[0]) > 0.9) { a[0] = 0; a[1] = 1; }
    cross3(p, a, b1);
    normalize3(b1);
    cross3(b1, p, b2);
}

static void to_world(const float local[3], const double pivot[3], double out[3]) {
    double b1[3], b2[3];
    basis_from(pivot, b1, b2);
    for (int a = 0; a < 3; ++a) out[a] = local[0] * b1[a] + local[1] * b2[a] + local[2] * pivot[a];
    normalize3(out);
}

static inline double hg_phase(double g, double cos_theta) { return fs_hg_pdf((float)g, (float)cos_theta); }

/* First index whose cumulative weight exceeds u times the total (n >= 1). */
static size_t cdf_search(const double *cdf, size_t n, double u) {
    size_t lo = 0, hi = n - 1;
    double target = u * cdf[n - 1];
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (cdf[mid] > target) hi = mid;
        else lo = mid + 1;
    }
    return lo;
}

/* Integral of exp(-sigma_t s) for s in [0, len]: the emission weight of a homogeneous
 * segment (its series for tiny optical depths, where 1 - e^-x loses digits). */
static inline double transmittance_integral(double st, double len) {
    double tau = st * len;
    return tau > 1e-4 ? -expm1(-tau) / st : len * (1.0 - 0.5 * tau);
}

/* ---------------------------------------------------------------- grid access */
static inline size_t vindex(const FsRenderer *r, int i, int j, int k) {
    return ((size_t)i * (size_t)r->n[1] + (size_t)j) * (size_t)r->n[2] + (size_t)k;
}

/* Voxel containing p, clamped to the grid (callers stay inside the box). */
static inline size_t voxel_at(const FsRenderer *r, const double p[3], int ijk[3]) {
    for (int a = 0; a < 3; ++a) {
        int c = (int)floor((p[a] - r->lo[a]) * r->inv_d[a]);
        if (c < 0) c = 0;
        if (c >= r->n[a]) c = r->n[a] - 1;
        ijk[a] = c;
    }
    return vindex(r, ijk[0], ijk[1], ijk[2]);
}

/* Ray against an axis-aligned box; safe for direction components of 0 and -0.0. */
static int box_hit(const double lo[3], const double hi[3], const double o[3], const double dir[3], double *t0,
                   double *t1) {
    double a = 0.0, b = DBL_MAX;
    for (int k = 0; k < 3; ++k) {
        if (dir[k] == 0.0) {
            if (o[k] < lo[k] || o[k] > hi[k]) return 0;
            continue;
        }
        double inv = 1.0 / dir[k];
        double ta = (lo[k] - o[k]) * inv, tb = (hi[k] - o[k]) * inv;
        if (ta > tb) { double t = ta; ta = tb; tb = t; }
        if (ta > a) a = ta;
        if (tb < b) b = tb;
        if (a > b) return 0;
    }
    *t0 = a;
    *t1 = b;
    return 1;
}

/* 3D-DDA over the voxels a ray crosses between t0 and t1 (Amanatides & Woo): the one
 * walker that turns a ray into voxel segments for the marcher and the reference. */
typedef struct {
    int ijk[3], step[3];
    long stride[3];
    size_t idx;
    double tnext[3], tdelta[3];
    double t, tend;
    int done;
} FsDda;

static void dda_begin(const FsRenderer *r, const double o[3], const double dir[3], double t0, double t1, FsDda *w) {
    double tmid = t0 + 1e-9 * (t1 - t0); /* guard: start just inside, off the cell boundary */
    double p[3] = {o[0] + tmid * dir[0], o[1] + tmid * dir[1], o[2] + tmid * dir[2]};
    w->idx = voxel_at(r, p, w->ijk);
    w->stride[0] = (long)r->n[1] * r->n[2];
    w->stride[1] = r->n[2];
    w->stride[2] = 1;
    for (int a = 0; a < 3; ++a) {
        if (dir[a] != 0.0) {
            double inv = 1.0 / dir[a];
            w->step[a] = dir[a] > 0 ? 1 : -1;
            w->tdelta[a] = r->d[a] * fabs(inv);
            w->tnext[a] = (r->lo[a] + (w->ijk[a] + (dir[a] > 0)) * r->d[a] - o[a]) * inv;
        } else {
            w->step[a] = 0;
            w->tdelta[a] = DBL_MAX;
            w->tnext[a] = DBL_MAX;
        }
    }
    w->t = t0;
    w->tend = t1;
    w->done = t0 >= t1;
}

/* Next segment [*ta, *tb] in voxel *v (index triple in cur); 0 when the ray has left
 * [t0, t1] or the grid. */
static inline int dda_next(const FsRenderer *r, FsDda *w, size_t *v, double *ta, double *tb, int cur[3]) {
    if (w->done) return 0;
    /* Constant indices in each branch (not tnext[axis]) let the compiler keep the walker
     * in registers. */
    double tn;
    int axis;
    if (w->tnext[0] < w->tnext[1]) {
        if (w->tnext[0] < w->tnext[2]) { tn = w->tnext[0]; axis = 0; }
        else { tn = w->tnext[2]; axis = 2; }
    } else if (w->tnext[1] < w->tnext[2]) {
        tn = w->tnext[1]; axis = 1;
    } else {
        tn = w->tnext[2]; axis = 2;
    }
    double exit = tn < w->tend ? tn : w->tend;
    if (exit < w->t) exit = w->t; /* round-off at cell boundaries never steps backwards */
    *v = w->idx;
    *ta = w->t;
    *tb = exit;
    if (cur) { cur[0] = w->ijk[0]; cur[1] = w->ijk[1]; cur[2] = w->ijk[2]; }
    w->t = exit;
    if (exit >= w->tend) {
        w->done = 1;
        return 1;
    }
#define FS_DDA_STEP(A)                                                                  \
    do {                                                                                \
        w->ijk[A] += w->step[A];                                                        \
        if (w->ijk[A] < 0 || w->ijk[A] >= r->n[A]) w->done = 1;                         \
        else w->idx = (size_t)((long)w->idx + w->step[A] * w->stride[A]);               \
        w->tnext[A] += w->tdelta[A];                                                    \
    } while (0)
    if (axis == 0) FS_DDA_STEP(0);
    else if (axis == 1) FS_DDA_STEP(1);
    else FS_DDA_STEP(2);
#undef FS_DDA_STEP
    return 1;
}

/* The single-precision 3D-DDA of the hot loops (shadow rays, emission-absorption camera
 * rays): per-axis state in scalars, not arrays indexed by the axis, so it stays in
 * registers (an array indexed by the chosen axis costs a store-to-load round trip per
 * voxel). Single precision is enough: these rays span at most the grid. */
typedef struct {
    float tx, ty, tz, dx, dy, dz; /* next boundary and spacing along each axis (ray parameter) */
    long sx, sy, sz;              /* signed index strides, 0 along axes the ray does not move on */
    int stx, sty, stz, ix, iy, iz;
    unsigned nx, ny, nz;
    size_t idx;
} FsWalk;

/* Start in the voxel of p = o + t dir (t the parameter where the walk begins). */
static inline void walk_begin(const FsRenderer *r, const double o[3], const double dir[3], const double p[3],
                              FsWalk *w) {
    int ijk[3];
    w->idx = voxel_at(r, p, ijk);
    /* Each axis spelled out (no arrays of pointers into w), so w stays in registers. */
#define FS_WALK_AXIS(A, TN, DT, ST, STEP, STRIDE)                                        \
    do {                                                                              \
        if (dir[A] != 0.0) {                                                          \
            double inv = 1.0 / dir[A];                                                \
            w->STEP = dir[A] > 0 ? 1 : -1;                                            \
            w->ST = w->STEP * (long)(STRIDE);                                         \
            w->DT = (float)(r->d[A] * fabs(inv));                                     \
            w->TN = (float)((r->lo[A] + (ijk[A] + (dir[A] > 0)) * r->d[A] - o[A]) * inv); \
        } else {                                                                      \
            w->STEP = 0;                                                              \
            w->ST = 0;                                                                \
            w->DT = w->TN = FLT_MAX;                                                  \
        }                                                                             \
    } while (0)
    FS_WALK_AXIS(0, tx, dx, sx, stx, (long)r->n[1] * r->n[2]);
    FS_WALK_AXIS(1, ty, dy, sy, sty, r->n[2]);
    FS_WALK_AXIS(2, tz, dz, sz, stz, 1);
#undef FS_WALK_AXIS
    w->ix = ijk[0];
    w->iy = ijk[1];
    w->iz = ijk[2];
    w->nx = (unsigned)r->n[0];
    w->ny = (unsigned)r->n[1];
    w->nz = (unsigned)r->n[2];
}

/* Where the walk leaves the current voxel, and across which axis. Ties go as in
 * dda_next (y before x when tx == ty, z before y when ty == tz), so the walkers visit
 * the same voxels. */
static inline float walk_exit(const FsWalk *w, int *axis) {
    if (w->tx < w->ty) {
        if (w->tx < w->tz) { *axis = 0; return w->tx; }
        *axis = 2;
        return w->tz;
    }
    if (w->ty < w->tz) { *axis = 1; return w->ty; }
    *axis = 2;
    return w->tz;
}

/* Into the next voxel across axis; 0 when that leaves the grid. */
static inline int walk_step(FsWalk *w, int axis) {
    if (axis == 0) {
        w->ix += w->stx;
        if ((unsigned)w->ix >= w->nx) return 0;
        w->idx = (size_t)((long)w->idx + w->sx);
        w->tx += w->dx;
    } else if (axis == 1) {
        w->iy += w->sty;
        if ((unsigned)w->iy >= w->ny) return 0;
        w->idx = (size_t)((long)w->idx + w->sy);
        w->ty += w->dy;
    } else {
        w->iz += w->stz;
        if ((unsigned)w->iz >= w->nz) return 0;
        w->idx = (size_t)((long)w->idx + w->sz);
        w->tz += w->dz;
    }
    return 1;
}

/* Transmittance from o along dir over distance dist (Algorithm 5 line 3, exact for the
 * piecewise-constant grid); 0 if a solid voxel is in the way. The hot loop of every
 * shadow ray, so it is a tight 3D-DDA of its own rather than dda_next. */
static double transmittance_grid(const FsRenderer *r, const double o_in[3], const double dir[3], double dist);

/* The same, and 0 if a surface is in the way (tested after the grid, which is cheaper to
 * walk than the BVH and often already gives 0). */
static double transmittance(const FsRenderer *r, const double o_in[3], const double dir[3], double dist) {
    double T = transmittance_grid(r, o_in, dir, dist);
    if (T > 0.0 && r->bvh && fs_bvh_occluded(r->bvh, o_in, dir, dist)) return 0.0;
    return T;
}

static double transmittance_grid(const FsRenderer *r, const double o_in[3], const double dir[3], double dist) {
    double o[3] = {o_in[0], o_in[1], o_in[2]};
    double t = 0.0;
    int inside = 1;
    for (int a = 0; a < 3; ++a) inside &= o[a] >= r->lo[a] && o[a] <= r->hi[a];
    if (!inside) {
        double t0, t1;
        if (!box_hit(r->lo, r->hi, o, dir, &t0, &t1) || t0 >= dist) return 1.0;
        t = t0;
    }
    double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
    FsWalk w;
    walk_begin(r, o, dir, p, &w);
    /* Solid voxels carry FS_SIGMA_SOLID in sigma_t (set at creation), so one load per
     * voxel serves both the optical depth and the occlusion test. */
    const float *sigma_t = r->sigma_t;
    const float fdist = (float)dist;
    float ft = (float)t, tau = 0.0f;
    for (;;) {
        const float st = sigma_t[w.idx];
        if (st >= FS_SIGMA_SOLID) return 0.0;
        int axis;
        float te = walk_exit(&w, &axis);
        if (te >= fdist) {
            if (fdist > ft) tau += st * (fdist - ft);
            break;
        }
        if (te > ft) tau += st * (te - ft);
        if (tau > 80.0f) break;
        ft = te;
        if (!walk_step(&w, axis)) break;
    }
    return tau > 80.0f ? 0.0 : (double)expf(-tau);
}

/* ---------------------------------------------------------------- light sources */
/* Distance along o + t dir to the first surface (DBL_MAX if none), and its triangle (-1). */
static inline double surface_distance(const FsRenderer *r, const double o[3], const double dir[3], int *tri) {
    double t = DBL_MAX;
    int hit = r->bvh ? fs_bvh_closest(r->bvh, o, dir, DBL_MAX, &t) : -1;
    if (tri) *tri = hit;
    return hit >= 0 ? t : DBL_MAX;
}

/* A direction about n with density cos / pi (Malley's method: a uniform point in the
 * unit disc lifted to the hemisphere). */
static void sample_cosine(FsSampler *sp, const double n[3], double out[3]) {
    double u = fs_rng_float(&sp->rng), phi = 2.0 * FS_PI * fs_rng_float(&sp->rng), rad = sqrt(u);
    float local[3] = {(float)(rad * cos(phi)), (float)(rad * sin(phi)), (float)sqrt(1.0 - u)};
    to_world(local, n, out);
}

/* What a point does with light arriving from wi (pointing to the light): in the medium
 * the phase function towards -dir; on a surface with the normal n (facing the viewer)
 * the Lambertian cosine lobe max(0, n.wi) / pi, which times the albedo is f cos (Eq. S.2). */
static inline double response(double g, const double dir[3], const double *normal, const double wi[3]) {
    if (normal) {
        double c = dot3(normal, wi);
        return c > 0.0 ? c / FS_PI : 0.0;
    }
    return hg_phase(g, dot3(wi, dir)); /* light travels -wi, scatters to -dir */
}

/* Light from lamps scattered at p towards -dir (without sigma_s), or reflected by a
 * surface with the normal `normal` (without the albedo; NULL in the medium). */
static void lamps_inscatter(const FsRenderer *r, const double p[3], const double dir[3], double out[3], double g,
                            const double *normal) {
    for (int l = 0; l < r->n_lamps; ++l) {
        const FsLamp *lamp = &r->lamps[l];
        double wi[3], dist, scale;
        if (lamp->type == FS_LAMP_SUN) {
            for (int a = 0; a < 3; ++a) wi[a] = -lamp->direction[a];
            normalize3(wi);
            dist = DBL_MAX;
            scale = 1.0;
        } else {
            for (int a = 0; a < 3; ++a) wi[a] = lamp->position[a] - p[a];
            double d2 = dot3(wi, wi);
            if (d2 < 1e-12) continue;
            dist = sqrt(d2);
            for (int a = 0; a < 3; ++a) wi[a] /= dist;
            scale = 1.0 / d2;
            if (lamp->type == FS_LAMP_SPOT) {
                double axis[3] = {lamp->direction[0], lamp->direction[1], lamp->direction[2]};
                normalize3(axis);
                double c = -dot3(wi, axis);
                if (c <= lamp->cos_outer) continue;
                if (c < lamp->cos_inner && lamp->cos_inner > lamp->cos_outer) {
                    double x = (c - lamp->cos_outer) / (lamp->cos_inner - lamp->cos_outer);
                    scale *= x * x * (3.0 - 2.0 * x); /* smoothstep blend, as Blender's spot */
                }
            } else if (lamp->type == FS_LAMP_AREA) {
                /* BIASED: an area light as a point at its centre with I0 max(0, cos theta),
                 * the far field of a Lambertian emitter; near the lamp its size is ignored. */
                double axis[3] = {lamp->direction[0], lamp->direction[1], lamp->direction[2]};
                normalize3(axis);
                double c = -dot3(wi, axis);
                if (c <= 0.0) continue;
                scale *= c;
            }
        }
        double ph = response(g, dir, normal, wi);
        if (!(ph > 0.0)) continue;
        double tr = transmittance(r, p, wi, dist);
        if (tr <= 0.0) continue;
        for (int a = 0; a < 3; ++a) out[a] += ph * tr * scale * lamp->rgb[a];
    }
}

/* The voxel of fire light l: 1 and *v (and ijk) when the light lies in the grid. */
static int light_voxel(const FsRenderer *r, int l, size_t *v, int ijk[3]) {
    const float *L = r->lights + 7 * (size_t)l;
    double p[3] = {L[0], L[1], L[2]};
    for (int a = 0; a < 3; ++a)
        if (!(p[a] >= r->lo[a] && p[a] <= r->hi[a])) return 0;
    *v = voxel_at(r, p, ijk);
    return 1;
}

static inline double power_heuristic(double pa, double pb) {
    double a = pa * pa, b = pb * pb;
    return a + b > 0 ? a / (a + b) : 0.0;
}

/* Along p + t w through voxel lijk (index lv): the emission integral over its chord per
 * unit emission j, T(p, t_a) (1 - e^{-sigma_t l}) / sigma_t, up to the first surface (0
 * if one hides the chord); and *pdf_point, the solid-angle density with which a point
 * uniform in the voxel gives w, (t_b^3 - t_a^3) / (3 V). *chord: the chord's length. */
static double voxel_chord(const FsRenderer *r, const int lijk[3], size_t lv, const double p[3], const double w[3],
                          double *chord, double *pdf_point) {
    double vlo[3], vhi[3], ta, tb;
    *chord = 0.0;
    *pdf_point = 0.0;
    for (int a = 0; a < 3; ++a) {
        vlo[a] = r->lo[a] + lijk[a] * r->d[a];
        vhi[a] = vlo[a] + r->d[a];
    }
    if (!box_hit(vlo, vhi, p, w, &ta, &tb)) return 0.0;
    if (ta < 0) ta = 0;
    if (!(tb > ta)) return 0.0;
    *pdf_point = (tb * tb * tb - ta * ta * ta) / 3.0 / (r->d[0] * r->d[1] * r->d[2]);
    *chord = tb - ta;
    double t_surf = surface_distance(r, p, w, NULL);
    if (tb > t_surf) tb = t_surf; /* a surface cuts the chord, or hides it */
    if (!(tb > ta)) return 0.0;
    double T = ta > 0 ? transmittance_grid(r, p, w, ta) : 1.0;
    return T * transmittance_integral(r->sigma_t[lv], tb - ta);
}

/* p lies within one voxel of voxel lijk's box on every axis (the true distance: a
 * point outside the grid is not near an edge voxel however voxel_at clamps it). */
static inline int near_voxel(const FsRenderer *r, const int lijk[3], const double p[3]) {
    for (int a = 0; a < 3; ++a) {
        double lo = r->lo[a] + lijk[a] * r->d[a], hi = lo + r->d[a];
        if (p[a] < lo - r->d[a] || p[a] > hi + r->d[a]) return 0;
    }
    return 1;
}

/* One fire light's contribution at p (Algorithm 5), without sigma_s. */
static void fire_light(const FsRenderer *r, FsSampler *sp, int index, const double p[3], const double dir[3],
                       double out[3], double weight, double g, const double *normal) {
    const float *L = r->lights + 7 * (size_t)index;
    double y[3] = {L[0], L[1], L[2]};
    double radius = L[6];
    if (r->s.placement == FS_PLACE_VOLUME) {
        /* Beyond the thesis: the light stands for its voxel's emission j = I / V spread
         * through the voxel, as in the transfer equation. A point uniform in the voxel,
         * so the shadow ray's transmittance is averaged over the voxel: the centre alone
         * underestimates what leaves an optically thick flame voxel (Jensen's inequality;
         * single scattering came to 74% on the sample case). In the shading point's own
         * voxel, the exact integral over directions instead: with w uniform on the
         * sphere and s the distance to the voxel's boundary along w, the voxel's light at
         * p is 4 pi p(w) j (1 - e^{-sigma_t s}) / sigma_t, bounded, where a point sample
         * would have the 1/d^2 spike. */
        size_t lv;
        int lijk[3], here[3];
        if (light_voxel(r, index, &lv, lijk)) {
            voxel_at(r, p, here);
            if (normal && near_voxel(r, lijk, p)) {
                /* Eq. S.6: a surface beside its light. A point in the voxel alone would
                 * bring a 1/d^2 of unbounded variance (the fireflies on a couch's arm
                 * beside the flame), a cosine-sampled direction alone would mostly miss
                 * a small voxel: one of each, combined by the power heuristic. */
                double acc = 0.0;
                for (int technique = 0; technique < 2; ++technique) {
                    double w[3];
                    if (technique == 0) {
                        for (int a = 0; a < 3; ++a)
                            w[a] = r->lo[a] + (lijk[a] + fs_rng_float(&sp->rng)) * r->d[a] - p[a];
                        normalize3(w);
                    } else {
                        sample_cosine(sp, normal, w);
                    }
                    double cos_pdf = response(0.0, dir, normal, w); /* cos / pi */
                    double chord, pdf_point;
                    double G = voxel_chord(r, lijk, lv, p, w, &chord, &pdf_point); /* per unit j */
                    if (!(G > 0.0) || !(cos_pdf > 0.0)) continue;
                    double mis = technique == 0 ? power_heuristic(pdf_point, cos_pdf)
                                                : power_heuristic(cos_pdf, pdf_point);
                    acc += mis * cos_pdf * G / (technique == 0 ? pdf_point : cos_pdf);
                }
                /* j = I / V: the light's intensity spread through its voxel */
                double scale = weight * acc / (r->d[0] * r->d[1] * r->d[2]);
                for (int a = 0; a < 3; ++a) out[a] += scale * L[3 + a];
                return;
            }
            /* (a surface point is never here: near_voxel above covers its own voxel, and
             * outside the grid voxel_at's clamped voxel is not where the point is) */
            if (!normal && here[0] == lijk[0] && here[1] == lijk[1] && here[2] == lijk[2]) {
                double w[3], z = 1.0 - 2.0 * fs_rng_float(&sp->rng), phi = 2.0 * FS_PI * fs_rng_float(&sp->rng);
                double sxy = sqrt(fmax(0.0, 1.0 - z * z));
                w[0] = sxy * cos(phi), w[1] = sxy * sin(phi), w[2] = z;
                double s = INFINITY;
                for (int a = 0; a < 3; ++a) {
                    double lo = r->lo[a] + lijk[a] * r->d[a], hi = lo + r->d[a];
                    if (w[a] > 0) s = fmin(s, (hi - p[a]) / w[a]);
                    else if (w[a] < 0) s = fmin(s, (lo - p[a]) / w[a]);
                }
                if (!(s > 0 && s < INFINITY)) return;
                double st = r->sigma_t[lv];
                double line = st * s > 1e-6 ? -expm1(-st * s) / st : s;
                double scale = weight * 4.0 * FS_PI * response(g, dir, normal, w) * line /
                               (r->d[0] * r->d[1] * r->d[2]);
                for (int a = 0; a < 3; ++a) out[a] += scale * L[3 + a];
                return;
            }
            for (int a = 0; a < 3; ++a) y[a] = r->lo[a] + (lijk[a] + fs_rng_float(&sp->rng)) * r->d[a];
        }
    } else if (r->s.placement == FS_PLACE_SPHERE && radius > 0) {
        /* Spherical sampling: a uniform point in the voxel's sphere, by rejection. */
        double q[3];
        fs_ball_from(&sp->rng, q);
        for (int a = 0; a < 3; ++a) y[a] += radius * q[a];
    } else if (r->s.placement == FS_PLACE_VOXEL && r->n_placement > 0) {
        /* Voxel sampling: one of the stratified, half-jittered mini-voxel points, chosen
         * by the van der Corput sequence. */
        float u = frac1(fs_u32_to_unit(fs_van_der_corput(sp->place_counter++)) + sp->light_rotation);
        int m = (int)(u * r->n_placement);
        if (m >= r->n_placement) m = r->n_placement - 1;
        for (int a = 0; a < 3; ++a) y[a] += r->placement[3 * m + a] * r->d[a];
    }
    double wi[3] = {y[0] - p[0], y[1] - p[1], y[2] - p[2]};
    double d2 = dot3(wi, wi);
    /* BIASED: a point light stands for a voxel-sized emitter; closer than R/sqrt(3) its
     * 1/d^2 is capped at the fluence at the centre of a uniform sphere of radius R. */
    double d2_min = radius > 0 ? radius * radius / 3.0 : 1e-12;
    double dist = sqrt(d2);
    double dcap2 = d2 > d2_min ? d2 : d2_min;
    if (dist > 0) for (int a = 0; a < 3; ++a) wi[a] /= dist;
    else { wi[0] = dir[0]; wi[1] = dir[1]; wi[2] = dir[2]; }
    double ph = response(g, dir, normal, wi);
    if (!(ph > 0.0)) return; /* behind a surface: no shadow ray */
    double tr = transmittance(r, p, wi, dist);
    if (tr <= 0.0) return;
    double falloff;
    if (r->s.falloff == FS_FALLOFF_THESIS)
        falloff = tr / sqrt(dcap2); /* Algorithm 5: tau = e^{-T} / distance */
    else
        falloff = tr / dcap2;       /* physical inverse square */
    for (int a = 0; a < 3; ++a) out[a] += weight * ph * falloff * L[3 + a];
}

/* ---------------------------------------------------------------- importance light selection
 * Beyond the thesis: which fire light a sample at p uses, picked in proportion to an
 * estimate of what each light gives there, from a mixture of three unbiased parts:
 * - near (FS_IMP_NEAR of the picks, when p has lit voxels among its 27 neighbours): the
 *   neighbours' lights by power / distance^2 at p itself (capped as in fire_light), which
 *   tames the spike of a light beside the sample, the largest source of fireflies;
 * - cell (the rest): a table per cell of FS_IMP^3 voxels, by power x transmittance from
 *   the cell's centre / (distance^2 + cell half-diagonal^2), so lights hidden behind
 *   thick smoke or walls are rarely picked;
 * - power (FS_IMP_POWER): by power alone, so every light keeps a nonzero chance and the
 *   estimate stays unbiased where the table's one point of view is wrong.
 * The returned pmf is the mixture's, so the 1 / pmf weight is exact. */
#define FS_IMP_LOG2 2
#define FS_IMP (1 << FS_IMP_LOG2)
#define FS_IMP_NEAR 0.5
#define FS_IMP_POWER 0.05
#define FS_IMP_MAX_ENTRIES ((size_t)1 << 25) /* cells x lights in the table: at most 128 MiB */

static inline double luminance(const float *L) { return 0.2126 * L[3] + 0.7152 * L[4] + 0.0722 * L[5]; }

/* The importance table's row (cumulative over the lights) of the cell holding voxel ijk. */
static inline const float *importance_row(const FsRenderer *r, const int ijk[3]) {
    size_t cell = ((size_t)((ijk[0] >> FS_IMP_LOG2) * r->ni[1] + (ijk[1] >> FS_IMP_LOG2)) * r->ni[2] +
                   (ijk[2] >> FS_IMP_LOG2));
    return r->imp_cdf + cell * (size_t)r->n_lights;
}

/* The mixture at one point: its near lights, its cell's table row, and the shares. */
typedef struct {
    int ijk[3];
    int n_near, near_id[27];
    double near_w[27], near_total;
    const float *cdf;
    double cell_total, share_near, share_cell, share_power;
} FsMixture;

static void mixture_begin(const FsRenderer *r, const double p[3], FsMixture *c) {
    voxel_at(r, p, c->ijk);
    c->n_near = 0;
    c->near_total = 0.0;
    c->cdf = NULL;
    c->cell_total = 0.0;
    if (r->light_of_voxel) {
        /* near part: lights in the 3^3 voxels around p, by power / capped distance^2 */
        for (int di = -1; di <= 1; ++di)
            for (int dj = -1; dj <= 1; ++dj)
                for (int dk = -1; dk <= 1; ++dk) {
                    int i = c->ijk[0] + di, j = c->ijk[1] + dj, k = c->ijk[2] + dk;
                    if (i < 0 || j < 0 || k < 0 || i >= r->n[0] || j >= r->n[1] || k >= r->n[2]) continue;
                    int l = r->light_of_voxel[vindex(r, i, j, k)];
                    if (l < 0) continue;
                    const float *L = r->lights + 7 * (size_t)l;
                    double w[3] = {L[0] - p[0], L[1] - p[1], L[2] - p[2]};
                    double d2 = dot3(w, w), d2_min = L[6] > 0 ? (double)L[6] * L[6] / 3.0 : 1e-12;
                    double wt = luminance(L) / (d2 > d2_min ? d2 : d2_min);
                    if (!(wt > 0)) continue;
                    c->near_id[c->n_near] = l;
                    c->near_w[c->n_near++] = wt;
                    c->near_total += wt;
                }
    }
    if (r->imp_cdf) {
        c->cdf = importance_row(r, c->ijk);
        c->cell_total = c->cdf[r->n_lights - 1];
    }
    c->share_near = c->near_total > 0 ? FS_IMP_NEAR : 0.0;
    c->share_cell = c->cell_total > 0 ? 1.0 - FS_IMP_POWER - c->share_near : 0.0;
    c->share_power = 1.0 - c->share_near - c->share_cell;
}

/* A light from the near or the cell part (u in [0, share_near + share_cell)). */
static int mixture_pick_light(const FsRenderer *r, const FsMixture *c, double u) {
    if (u < c->share_near) {
        double target = u / c->share_near * c->near_total, acc = 0.0;
        for (int m = 0; m < c->n_near; ++m) {
            acc += c->near_w[m];
            if (acc > target) return c->near_id[m];
        }
        return c->near_id[c->n_near - 1];
    }
    double x = (u - c->share_near) / c->share_cell * c->cell_total;
    size_t lo = 0, hi = (size_t)r->n_lights - 1;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (c->cdf[mid] > x) hi = mid;
        else lo = mid + 1;
    }
    return (int)lo;
}

/* The near and cell parts' probability of light l (the power part is the caller's). */
static double mixture_light_pmf(const FsMixture *c, int l) {
    double pmf = 0.0;
    if (c->share_cell > 0)
        pmf += c->share_cell * ((double)c->cdf[l] - (l ? (double)c->cdf[l - 1] : 0.0)) / c->cell_total;
    for (int m = 0; m < c->n_near; ++m)
        if (c->near_id[m] == l) pmf += c->share_near * c->near_w[m] / c->near_total;
    return pmf;
}

/* Thesis mode: a fire light for the sample at p, with its probability; the power part
 * picks among all lights by power. */
static int select_importance(const FsRenderer *r, const double p[3], float u, double *pmf_out) {
    FsMixture c;
    mixture_begin(r, p, &c);
    int l;
    if (u < c.share_near + c.share_cell) {
        l = mixture_pick_light(r, &c, u);
    } else {
        double v = (u - c.share_near - c.share_cell) / c.share_power;
        l = (int)cdf_search(r->light_cdf, (size_t)r->n_lights, v > 1.0 ? 1.0 : v);
    }
    double power_total = r->light_cdf[r->n_lights - 1];
    *pmf_out = c.share_power * (r->light_cdf[l] - (l ? r->light_cdf[l - 1] : 0.0)) / power_total +
               mixture_light_pmf(&c, l);
    return l;
}

typedef struct { FsRenderer *r; } FsImpJob;

/* One cell's row of the importance table (the cell part above). */
static void importance_cell(void *context, int cell, int thread) {
    (void)thread;
    FsRenderer *r = ((FsImpJob *)context)->r;
    int ci = cell / (r->ni[1] * r->ni[2]), cj = (cell / r->ni[2]) % r->ni[1], ck = cell % r->ni[2];
    int c0[3] = {ci * FS_IMP, cj * FS_IMP, ck * FS_IMP};
    double centre[3], h2 = 0.0;
    for (int a = 0; a < 3; ++a) {
        int c1 = c0[a] + FS_IMP < r->n[a] ? c0[a] + FS_IMP : r->n[a];
        centre[a] = r->lo[a] + 0.5 * (c0[a] + c1) * r->d[a];
        double half = 0.5 * (c1 - c0[a]) * r->d[a];
        h2 += half * half;
    }
    float *cdf = r->imp_cdf + (size_t)cell * (size_t)r->n_lights;
    double total = 0.0;
    for (int l = 0; l < r->n_lights; ++l) {
        const float *L = r->lights + 7 * (size_t)l;
        double w[3] = {L[0] - centre[0], L[1] - centre[1], L[2] - centre[2]};
        double d2 = dot3(w, w), dist = sqrt(d2);
        double tr = 1.0;
        if (dist > 0) {
            for (int a = 0; a < 3; ++a) w[a] /= dist;
            tr = transmittance(r, centre, w, dist);
        }
        total += luminance(L) * tr / (d2 + h2);
        cdf[l] = (float)total;
    }
}

/* near_fire: the voxels within FS_NEAR_FIRE (per axis) of a fire light's voxel. */
static int build_near_fire(FsRenderer *r) {
    if (!(r->near_fire = (uint8_t *)calloc(r->n_voxels, 1))) return -1;
    for (int l = 0; l < r->n_lights; ++l) {
        size_t v;
        int ijk[3];
        if (!light_voxel(r, l, &v, ijk)) continue;
        for (int i = ijk[0] - FS_NEAR_FIRE; i <= ijk[0] + FS_NEAR_FIRE; ++i)
            for (int j = ijk[1] - FS_NEAR_FIRE; j <= ijk[1] + FS_NEAR_FIRE; ++j)
                for (int k = ijk[2] - FS_NEAR_FIRE; k <= ijk[2] + FS_NEAR_FIRE; ++k)
                    if (i >= 0 && j >= 0 && k >= 0 && i < r->n[0] && j < r->n[1] && k < r->n[2])
                        r->near_fire[vindex(r, i, j, k)] = 1;
    }
    return 0;
}

static int build_importance(FsRenderer *r, char *err, size_t err_len) {
    size_t n = r->n_voxels;
    if (!(r->light_of_voxel = (int32_t *)malloc(n * sizeof(int32_t)))) {
        snprintf(err, err_len, "out of memory for the light importance map");
        return -1;
    }
    for (size_t v = 0; v < n; ++v) r->light_of_voxel[v] = -1;
    for (int l = 0; l < r->n_lights; ++l) {
        size_t v;
        int ijk[3];
        if (light_voxel(r, l, &v, ijk)) r->light_of_voxel[v] = l;
    }
    size_t cells = 1;
    for (int a = 0; a < 3; ++a) {
        r->ni[a] = (r->n[a] + FS_IMP - 1) / FS_IMP;
        cells *= (size_t)r->ni[a];
    }
    /* BIASED: none; a table too big to keep is left out (the near and power parts remain). */
    if (cells * (size_t)r->n_lights > FS_IMP_MAX_ENTRIES) return 0;
    if (!(r->imp_cdf = (float *)malloc(cells * (size_t)r->n_lights * sizeof(float)))) return 0;
    FsImpJob job = {r};
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    fs_parallel_for((int)cells, threads, importance_cell, &job);
    return 0;
}

/* In-scattered light at p from fire lights and lamps, without sigma_s (Eq. 3.5's inner
 * integral), with phase asymmetry g. */
static void inscatter_direct(const FsRenderer *r, FsSampler *sp, size_t v, const double p[3], const double dir[3],
                             double g, int selection, const double *normal, double out[3]) {
    out[0] = out[1] = out[2] = 0.0;
    if (r->n_lights > 0) {
        double scale = r->s.light_scale;
        if (selection == FS_SELECT_ALL) {
            for (int l = 0; l < r->n_lights && !cancelled(r); ++l) fire_light(r, sp, l, p, dir, out, scale, g, normal);
        } else if (selection == FS_SELECT_INDEX_GRID) {
            /* BIASED: one light per voxel (closest, Section 3.3.2, or strongest, Algorithm 6). */
            int l = r->light_index ? r->light_index[v] : -1;
            if (l >= 0 && l < r->n_lights) fire_light(r, sp, l, p, dir, out, scale, g, normal);
        } else if (selection == FS_SELECT_IMPORTANCE && r->light_of_voxel) {
            int k = r->s.lights_per_step > 0 ? r->s.lights_per_step : 1;
            for (int c = 0; c < k && !cancelled(r); ++c) {
                float u = frac1(fs_u32_to_unit(fs_van_der_corput(sp->light_counter++)) + sp->light_rotation);
                double pmf;
                int l = select_importance(r, p, u, &pmf);
                if (l >= 0 && pmf > 0) fire_light(r, sp, l, p, dir, out, scale / (k * pmf), g, normal);
            }
        } else if (selection == FS_SELECT_POWER) {
            /* Beyond the thesis: lights picked in proportion to their power (luminance)
             * by the same rotated van der Corput numbers, weighted by 1 / pmf. Unbiased,
             * and far less noisy than uniform picks when a few lights dominate. */
            int k = r->s.lights_per_step > 0 ? r->s.lights_per_step : 1;
            double total = r->light_cdf[r->n_lights - 1];
            for (int c = 0; c < k && !cancelled(r); ++c) {
                float u = frac1(fs_u32_to_unit(fs_van_der_corput(sp->light_counter++)) + sp->light_rotation);
                size_t l = cdf_search(r->light_cdf, (size_t)r->n_lights, u);
                double pmf = (r->light_cdf[l] - (l ? r->light_cdf[l - 1] : 0.0)) / total;
                if (pmf > 0) fire_light(r, sp, (int)l, p, dir, out, scale / (k * pmf), g, normal);
            }
        } else {
            /* Monte-Carlo light selection: index from a van der Corput sequence, weighted
             * by n_lights / lights_per_step so the sum over all lights is unbiased. */
            int k = r->s.lights_per_step > 0 ? r->s.lights_per_step : 1;
            double w = scale * (double)r->n_lights / k;
            for (int c = 0; c < k && !cancelled(r); ++c) {
                int l = fs_select_light(sp->light_counter++, sp->light_rotation, r->n_lights);
                fire_light(r, sp, l, p, dir, out, w, g, normal);
            }
        }
    }
    if (r->n_lamps > 0) lamps_inscatter(r, p, dir, out, g, normal);
}

/* Section 4.1.1 voxelization: the in-scattered light of a voxel, computed once at its
 * centre and reused. Computed from every fire light (with Monte-Carlo selection) or the
 * voxel's light (index grid), so the cost is paid once per voxel and the stored value
 * has no noise. BIASED: constant over the voxel and, for g != 0, the phase function's
 * dependence on the view direction is dropped (the cache holds the isotropic average). The value is computed from a sampler keyed by the voxel, so it is
 * the same whichever thread computes it first: images stay deterministic. */
static void inscatter_cached(const FsRenderer *r, FsSampler *sp, size_t v, double out[3]) {
    sp->cache_lookups++;
    if (fs_atomic_load(&r->cache_state[v]) == 2) {
        sp->cache_hits++;
        for (int a = 0; a < 3; ++a) out[a] = r->cache_value[3 * v + a];
        return;
    }
    FsSampler local;
    local.segments = NULL;
    local.max_segments = 0;
    fs_rng_seed(&local.rng, r->s.seed ^ 0x5bd1e995u, (uint32_t)v, 0u);
    local.light_counter = local.place_counter = 0;
    local.light_rotation = fs_rng_float(&local.rng);
    local.cache_lookups = local.cache_hits = 0;
    int ijk[3] = {(int)(v / ((size_t)r->n[1] * r->n[2])), (int)((v / r->n[2]) % r->n[1]), (int)(v % r->n[2])};
    double centre[3], any_dir[3] = {0, 0, 1};
    for (int a = 0; a < 3; ++a) centre[a] = r->lo[a] + (ijk[a] + 0.5) * r->d[a];
    int selection = r->s.light_selection == FS_SELECT_INDEX_GRID ? FS_SELECT_INDEX_GRID : FS_SELECT_ALL;
    inscatter_direct(r, &local, v, centre, any_dir, 0.0, selection, NULL, out);
    if (fs_atomic_cas(&r->cache_state[v], 0, 1)) {
        for (int a = 0; a < 3; ++a) r->cache_value[3 * v + a] = (float)out[a];
        fs_atomic_store(&r->cache_state[v], 2);
    }
}

static void inscatter(const FsRenderer *r, FsSampler *sp, size_t v, const double p[3], const double dir[3],
                      double out[3]) {
    if (r->s.voxel_cache) inscatter_cached(r, sp, v, out);
    else inscatter_direct(r, sp, v, p, dir, r->s.g, r->s.light_selection, NULL, out);
}

/* ---------------------------------------------------------------- thesis marcher */
/* A direction wi with density p(wi . dir), the phase function of the medium. */
static void sample_direction(const FsRenderer *r, FsSampler *sp, const double dir[3], double out[3]) {
    float local[3];
    fs_sample_hg(r->s.g, fs_rng_float(&sp->rng), fs_rng_float(&sp->rng), local);
    to_world(local, dir, out);
}

typedef struct {
    double emission[3], single[3], multiple[3];
    double surface[3];    /* light reflected by the first surface hit, times the transmittance to it */
    double transmittance;
    int blocked;
    int surface_hit;      /* the ray ended on a surface (at depth_m metres) */
    double depth_m;
} FsMarch;

static void march_thesis(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3], int depth,
                         double t_max, FsMarch *out);

/* The hit point o + t dir of a ray on triangle tri, pushed off the surface to the side
 * the ray came from, and the normal on that side. */
static void surface_point(const FsRenderer *r, const double o[3], const double dir[3], double t, int tri, double p[3],
                          double n[3]) {
    fs_bvh_normal(r->bvh, tri, dir, n);
    for (int a = 0; a < 3; ++a) p[a] = o[a] + t * dir[a];
    double eps = fs_bvh_offset(p);
    for (int a = 0; a < 3; ++a) p[a] += eps * n[a];
}

/* Thesis mode: the radiance a Lambertian surface reflects towards -dir at p (already off
 * the surface, normal n on the viewer's side), Eq. S.1: the fire lights (the volume's
 * light selection and placement) and the lamps with their shadow rays, and the world by
 * one cosine-sampled direction (Eq. S.3). */
static void shade_surface_thesis(const FsRenderer *r, FsSampler *sp, const double p[3], const double n[3],
                                 const double dir[3], int tri, double out[3]) {
    int ijk[3];
    size_t v = voxel_at(r, p, ijk); /* the nearest voxel, for the index-grid selection */
    double e[3];
    inscatter_direct(r, sp, v, p, dir, 0.0, r->s.light_selection, n, e);
    const float *rho = r->albedo + 3 * (size_t)tri;
    for (int a = 0; a < 3; ++a) out[a] = rho[a] * e[a];
    if (r->world) {
        double wi[3];
        sample_cosine(sp, n, wi);
        double T = transmittance(r, p, wi, DBL_MAX);
        for (int a = 0; a < 3; ++a) out[a] += rho[a] * T * r->s.background[a];
    }
}

/* Eq. 3.6, second term: N directions around a pivot, each traced for the light it brings. */
static void multiple_scatter(const FsRenderer *r, FsSampler *sp, size_t v, const double p[3], const double dir[3],
                             int depth, double out[3]) {
    const FsSettings *s = &r->s;
    int n = s->ms_directions;
    double pivot[3] = {dir[0], dir[1], dir[2]};
    if (r->gradient && (s->gradient_rotation || s->gradient_adaptive)) {
        double gvec[3] = {r->gradient[3 * v], r->gradient[3 * v + 1], r->gradient[3 * v + 2]};
        double mag = sqrt(dot3(gvec, gvec));
        if (s->gradient_adaptive && s->adaptive_kw_m3 > 0) {
            /* Section 3.4 method 2: one more direction per adaptive_kw_m3 of gradient. */
            int extra = (int)fmin(mag / s->adaptive_kw_m3, 1e6);
            n += extra;
            if (n > s->adaptive_max) n = s->adaptive_max;
        }
        if (s->gradient_rotation && mag > 0) {
            /* Section 3.4 method 1: the direction set turned towards rising HRRPUV (Eq. 3.13). */
            for (int a = 0; a < 3; ++a) pivot[a] = gvec[a] / mag;
        }
    }
    out[0] = out[1] = out[2] = 0.0;
    if (n <= 0) return;
    float ru = fs_rng_float(&sp->rng), rv = fs_rng_float(&sp->rng);
    double acc[3] = {0, 0, 0}, pdf_sum = 0.0;
    for (int i = 0; i < n && !cancelled(r); ++i) {
        /* 2D Sobol points (rotated per scattering point) through the inverse HG, Eqs. 3.14-3.18. */
        float u = frac1(fs_u32_to_unit(fs_van_der_corput((uint32_t)i)) + ru);
        float w2 = frac1(fs_u32_to_unit(fs_sobol2((uint32_t)i)) + rv);
        float local[3];
        fs_sample_hg(s->direction_g, u, w2, local);
        double wdir[3];
        to_world(local, pivot, wdir);
        double pdf = fs_hg_pdf(s->direction_g, local[2]); /* Eq. 3.19 per solid angle */
        double ph = hg_phase(s->g, dot3(wdir, dir));
        FsMarch sub;
        int tri = -1;
        const double t_surf = r->bvh ? surface_distance(r, p, wdir, &tri) : DBL_MAX;
        march_thesis(r, sp, p, wdir, depth + 1, t_surf, &sub);
        double li[3];
        for (int a = 0; a < 3; ++a) li[a] = sub.single[a] + sub.multiple[a];
        if (tri >= 0 && !sub.blocked && sub.transmittance > 0.0) {
            /* The direction ends on a surface: its direct light (Eq. S.1) lights the smoke
             * here too, one bounce off the room. */
            double q[3], nq[3], ls[3];
            surface_point(r, p, wdir, t_surf, tri, q, nq);
            shade_surface_thesis(r, sp, q, nq, wdir, tri, ls);
            for (int a = 0; a < 3; ++a) li[a] += sub.transmittance * ls[a];
        }
        if (s->combine == FS_COMBINE_THESIS) {
            /* Eq. 3.20: BIASED unless every pdf is equal (then it is Eq. 3.6's 4 pi / N). */
            for (int a = 0; a < 3; ++a) acc[a] += ph * li[a] * pdf;
            pdf_sum += pdf;
        } else {
            for (int a = 0; a < 3; ++a) acc[a] += ph / pdf * li[a];
        }
    }
    double norm = s->combine == FS_COMBINE_THESIS ? (pdf_sum > 0 ? 4.0 * FS_PI / pdf_sum : 0.0) : 1.0 / n;
    for (int a = 0; a < 3; ++a) out[a] = acc[a] * norm;
}

/* Brick containing voxel ijk is empty: return the ray parameter where the ray leaves it. */
static inline int empty_brick_exit(const FsRenderer *r, const int ijk[3], const double o[3], const double dir[3],
                                   double *t_exit) {
    int b = ((ijk[0] >> FS_BRICK_LOG2) * r->nb[1] + (ijk[1] >> FS_BRICK_LOG2)) * r->nb[2] + (ijk[2] >> FS_BRICK_LOG2);
    if (r->brick_active[b]) return 0;
    double blo[3], bhi[3], e0, e1;
    for (int a = 0; a < 3; ++a) {
        int c = (ijk[a] / FS_BRICK) * FS_BRICK;
        blo[a] = r->lo[a] + c * r->d[a];
        bhi[a] = r->lo[a] + (c + FS_BRICK < r->n[a] ? c + FS_BRICK : r->n[a]) * r->d[a];
    }
    if (!box_hit(blo, bhi, o, dir, &e0, &e1)) return 0;
    *t_exit = e1;
    return 1;
}

/* Ray marching along one ray (Algorithm 4), voxel by voxel.
 *
 * Beyond the thesis's fixed steps: the ray walks the voxels it crosses (3D-DDA), so the
 * transmittance and the emission integral are exact for the piecewise-constant grid,
 * whatever the step. The step only sets where in-scattering is sampled: at the
 * stratified points t0 + (k + u) step (one jitter u per ray), each weighted by the
 * transmittance at that point times the step, which is an unbiased estimate of the
 * in-scattering integral; a smaller step only lowers its noise. Empty 8^3 bricks are
 * crossed in one jump.
 *
 * Secondary rays (depth > 0) carry only scattered light: fire light reaches a
 * scattering point through the point lights, so emission along a secondary ray is not
 * counted a second time. */
/* Emission and absorption alone along a camera ray (nothing scatters): the same exact
 * integral as march_thesis, in the single-precision walker (FsWalk), which is what such a
 * ray spends its time on. Used where few bricks are empty (it does
 * not skip them). */
static void march_emission_absorption(const FsRenderer *r, const double o[3], const double dir[3], double t0,
                                      double t1, FsMarch *out) {
    double tmid = t0 + 1e-9 * (t1 - t0); /* guard: start just inside, off the cell boundary */
    double p[3] = {o[0] + tmid * dir[0], o[1] + tmid * dir[1], o[2] + tmid * dir[2]};
    FsWalk w;
    walk_begin(r, o, dir, p, &w);
    const float *sigma_t = r->sigma_t, *emission = r->s.emission ? r->emission : NULL;
    const float fend = (float)t1;
    float ft = (float)t0, tau = 0.0f;
    float e0 = 0.0f, e1 = 0.0f, e2 = 0.0f;
    for (;;) {
        const float st = sigma_t[w.idx];
        if (st >= FS_SIGMA_SOLID) {
            out->blocked = 1;
            tau = INFINITY;
            break;
        }
        int axis;
        float te = walk_exit(&w, &axis);
        const int last = te >= fend;
        if (last) te = fend;
        const float len = te > ft ? te - ft : 0.0f;
        if (emission && r->emits[w.idx]) {
            /* Eq. 3.5, L_e: the emission source j along the camera ray, integrated exactly. */
            const float *j = emission + 3 * w.idx;
            const float seg_tau = st * len;
            const float T = expf(-tau);
            const float seg = seg_tau > 1e-4f ? -expm1f(-seg_tau) / st : len * (1.0f - 0.5f * seg_tau);
            e0 += T * seg * j[0];
            e1 += T * seg * j[1];
            e2 += T * seg * j[2];
        }
        tau += st * len;
        if (last || tau > FS_TAU_MAX) break;
        ft = te;
        if (!walk_step(&w, axis)) break;
    }
    out->emission[0] = e0;
    out->emission[1] = e1;
    out->emission[2] = e2;
    out->transmittance = tau > FS_TAU_MAX ? 0.0 : exp(-(double)tau);
}

/* The medium is integrated over [0, t_max] of the ray (t_max: the first surface, or DBL_MAX). */
static void march_thesis(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3], int depth,
                         double t_max, FsMarch *out) {
    memset(out, 0, sizeof(*out));
    out->transmittance = 1.0;
    double t0, t1;
    if (!box_hit(r->lo, r->hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 > t_max) t1 = t_max;
    if (t1 <= t0) return;
    const FsSettings *s = &r->s;
    const double step = s->step_m;
    const double offset = fs_rng_float(&sp->rng); /* one jitter per ray: stratified samples */
    const int want_ms = s->ms_directions > 0 && depth + 1 < s->ms_depth;
    const int world = r->world && r->any_scattering;
    const int want_ss = s->single_scattering && (r->n_lights > 0 || r->n_lamps > 0 || world);
    if (depth == 0 && !want_ms && !want_ss && 4 * r->stats.empty_bricks < (uint64_t)r->nb[0] * r->nb[1] * r->nb[2]) {
        march_emission_absorption(r, o, dir, t0, t1, out);
        return;
    }
    long k_next = 0; /* next in-scattering sample: t0 + (k_next + offset) step */
    /* The optical depth so far; the transmittance exp(-tau_acc) is only formed where it
     * is used (emitting voxels, in-scattering samples), which keeps exp off the path
     * through plain smoke. */
    double tau_acc = 0.0;
    FsDda w;
    dda_begin(r, o, dir, t0, t1, &w);
    size_t v;
    double ta, tb;
    int here[3];
    while (dda_next(r, &w, &v, &ta, &tb, here)) {
        double skip_to;
        if (r->stats.empty_bricks && empty_brick_exit(r, here, o, dir, &skip_to) && skip_to > tb + 1e-12 * (t1 - t0)) {
            if (skip_to >= t1) break;
            dda_begin(r, o, dir, skip_to, t1, &w);
            continue;
        }
        if (r->solid && r->solid[v]) {
            out->blocked = 1;
            tau_acc = INFINITY;
            break;
        }
        const double st = r->sigma_t[v], ss = r->sigma_s[v], len = tb - ta;
        const double tau = st * len;
        if (depth == 0 && s->emission && r->emission) {
            /* Eq. 3.5, L_e: the emission source j along the camera ray, integrated exactly. */
            const float *j = r->emission + 3 * v;
            if (r->emits[v]) {
                double T = (double)expf((float)-tau_acc);
                double seg = tau > 1e-4 ? -(double)expm1f((float)-tau) / st : len * (1.0 - 0.5 * tau);
                for (int a = 0; a < 3; ++a) out->emission[a] += T * seg * j[a];
            }
        }
        if (ss > 0 && (want_ss || want_ms)) {
            long k = (long)ceil((ta - t0) / step - offset);
            if (k < k_next) k = k_next;
            for (;; ++k) {
                double t = t0 + (k + offset) * step;
                if (t >= tb || cancelled(r)) break;
                if (t < ta) continue;
                k_next = k + 1;
                double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
                double t_here = (double)expf((float)-(tau_acc + st * (t - ta)));
                if (t_here < FS_RR_T && !(r->near_fire && r->near_fire[v])) {
                    /* Russian roulette on in-scattering behind thick smoke (unbiased): the
                     * shadow rays are evaluated with probability t_here / FS_RR_T. */
                    if (fs_rng_float(&sp->rng) * FS_RR_T >= t_here) continue;
                    t_here = FS_RR_T;
                }
                double weight = t_here * ss * step;
                if (want_ss) {
                    double ls[3];
                    inscatter(r, sp, v, p, dir, ls); /* Eq. 3.6, first term (Eq. 3.5 for one bounce) */
                    if (world) {
                        /* Eq. S.4: the world's light, one phase-sampled direction (phase / pdf = 1). */
                        double wi[3];
                        sample_direction(r, sp, dir, wi);
                        double T = transmittance(r, p, wi, DBL_MAX);
                        for (int a = 0; a < 3; ++a) ls[a] += T * s->background[a];
                    }
                    double *dst = depth == 0 ? out->single : out->multiple;
                    for (int a = 0; a < 3; ++a) dst[a] += weight * ls[a];
                }
                if (want_ms) {
                    double lm[3];
                    multiple_scatter(r, sp, v, p, dir, depth, lm);
                    for (int a = 0; a < 3; ++a) out->multiple[a] += weight * lm[a];
                }
            }
        }
        tau_acc += tau; /* Eq. 3.6, third term: attenuation of what lies behind */
        if (tau_acc > FS_TAU_MAX) break;
    }
    out->transmittance = tau_acc > FS_TAU_MAX ? 0.0 : exp(-tau_acc);
}

/* ---------------------------------------------------------------- reference estimator */

/* Next-event estimation towards the emitting voxels picks a voxel from the same mixture
 * as the importance light selection (thesis mode): near lights by power / d^2 at the
 * shading point, the cell table, and a share by power over all emitting voxels, which
 * keeps every emitter reachable (also those without a fire light). Without fire lights
 * (no table) it is the power part alone. A point uniform in the voxel follows. */

/* The mixture's probability of emitting voxel v (whose power share is emit_pdf[v] x V). */
static double nee_pmf(const FsRenderer *r, const FsMixture *c, size_t v) {
    const double volume = r->d[0] * r->d[1] * r->d[2];
    double pmf = c->share_power * (double)r->emit_pdf[v] * volume;
    if ((c->share_near > 0 || c->share_cell > 0) && r->light_of_voxel[v] >= 0)
        pmf += mixture_light_pmf(c, r->light_of_voxel[v]);
    return pmf;
}

/* Pick an emitting voxel from the mixture; returns (size_t)-1 if the pick has no voxel. */
static size_t nee_pick(const FsRenderer *r, const FsMixture *c, double u) {
    if (u >= c->share_near + c->share_cell) {
        double x = (u - c->share_near - c->share_cell) / c->share_power;
        return r->emit_voxel[cdf_search(r->emit_cdf, r->n_emit, x > 1.0 ? 1.0 : x)];
    }
    size_t v;
    int ijk[3];
    return light_voxel(r, mixture_pick_light(r, c, u), &v, ijk) ? v : (size_t)-1;
}

/* Emission seen from o along dir without further scattering, and the solid-angle pdf
 * with which next-event estimation picks dir: for emitting voxels crossed at distances
 * [ta, tb], sum of pdf_volume(v) (tb^3 - ta^3) / 3 (a point uniform in a voxel chosen by
 * power, seen from o). Emission stops at a solid or a surface; the pdf runs on to the
 * grid's edge. */
static void emission_line(const FsRenderer *r, const FsMixture *c, const double o[3], const double dir[3], double e[3],
                          double *pdf) {
    e[0] = e[1] = e[2] = 0.0;
    *pdf = 0.0;
    double t0, t1;
    if (!box_hit(r->lo, r->hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 <= t0) return;
    const double t_surf = r->bvh ? surface_distance(r, o, dir, NULL) : DBL_MAX;
    FsDda w;
    dda_begin(r, o, dir, t0, t1, &w);
    size_t v;
    double ta, tb, T = 1.0;
    int blocked = t_surf <= t0;
    while (dda_next(r, &w, &v, &ta, &tb, NULL)) {
        if (r->solid && r->solid[v]) blocked = 1;
        if (r->emit_pdf[v] > 0) {
            double density = nee_pmf(r, c, v) / (r->d[0] * r->d[1] * r->d[2]);
            *pdf += density * (tb * tb * tb - ta * ta * ta) / 3.0;
            if (!blocked) {
                double tb_seen = tb < t_surf ? tb : t_surf; /* up to the surface */
                double st = r->sigma_t[v], len = tb_seen - ta;
                double seg = transmittance_integral(st, len);
                for (int a = 0; a < 3; ++a) e[a] += T * seg * r->emission[3 * v + a];
            }
        }
        if (!blocked) T *= exp(-r->sigma_t[v] * (tb - ta));
        if (tb >= t_surf) blocked = 1;
    }
}


static void trace_reference(const FsRenderer *r, FsSampler *sp, const double o_in[3], const double d_in[3],
                            FsMarch *out) {
    memset(out, 0, sizeof(*out));
    double o[3] = {o_in[0], o_in[1], o_in[2]}, dir[3] = {d_in[0], d_in[1], d_in[2]};
    double beta = 1.0;
    /* The colour of the path's throughput, max component 1, when surfaces have tinted it:
     * the scalar beta keeps the magnitude (its roulette and the tests on it are those of
     * a grey path), and multiplying by 1.0 leaves a path without surfaces bit for bit. */
    double tint[3] = {1.0, 1.0, 1.0};
    int surface_path = 0;    /* the camera ray ended on a surface: all its light is "surface" */
    double phase_pdf = -1.0; /* pdf of the direction of this segment (< 0: the camera ray) */
    const FsSettings *s = &r->s;
    const int nee = s->emission && r->n_emit > 0;
    FsMixture origin_nee; /* the NEE mixture at this segment's origin (the last scattering point) */
    memset(&origin_nee, 0, sizeof(origin_nee));
    for (int depth = 0; !cancelled(r); ++depth) {
        double *layer = depth == 0 ? out->emission : surface_path ? out->surface : depth == 1 ? out->single
                                                                                            : out->multiple;
        double t0, t1;
        int collided = 0, blocked = 0;
        /* The first surface along the segment: the medium counts only up to it. */
        int tri = -1;
        const double t_surf = r->bvh ? surface_distance(r, o, dir, &tri) : DBL_MAX;
        double T_surf = -1.0; /* transmittance to the surface, once reached */
        double tc = 0.0;
        double T = 1.0;
        /* Emission along a scattered segment is one of two ways of reaching the emitters;
         * next-event estimation is the other, so this one is weighted by MIS and needs the
         * NEE pdf of its direction, summed over the whole ray. */
        const int mis = nee && phase_pdf >= 0.0;
        double collision_weight = 0.0; /* T sigma_s / pdf at the collision */
        double escape_share = 0.0;     /* share of the guided sampling, which never escapes */
        if (box_hit(r->lo, r->hi, o, dir, &t0, &t1) && t1 > (t0 > 0 ? t0 : 0)) {
            if (t0 < 0) t0 = 0;
            FsDda w;
            dda_begin(r, o, dir, t0, t1, &w);
            size_t v;
            double ta, tb, e[3] = {0, 0, 0}, nee_pdf = 0.0, guided_total = 0.0;
            size_t n_seg = 0;
            int overflow = 0;
            while (dda_next(r, &w, &v, &ta, &tb, NULL)) {
                if (!blocked && r->solid && r->solid[v]) {
                    blocked = 1;
                    if (!mis) break;
                    T = 0.0;
                }
                double st = r->sigma_t[v], len = tb - ta;
                if (mis && r->emit_pdf[v] > 0)
                    nee_pdf += nee_pmf(r, &origin_nee, v) / (r->d[0] * r->d[1] * r->d[2]) *
                               (tb * tb * tb - ta * ta * ta) / 3.0;
                /* The segment reaches the surface: the medium up to it only (the NEE pdf
                 * above runs on, as that sampling does not know about occluders). */
                const int reaches_surface = !blocked && tb >= t_surf;
                if (reaches_surface) len = t_surf > ta ? t_surf - ta : 0.0;
                if (T > 0.0) {
                    if (s->emission && r->emission) {
                        /* Emission: analytic integral of T j over the segment (expected value). */
                        const float *j = r->emission + 3 * v;
                        if (r->emits[v]) {
                            double seg = transmittance_integral(st, len);
                            for (int a = 0; a < 3; ++a) e[a] += T * seg * j[a];
                        }
                    }
                    if (st > 0 && !(reaches_surface && len <= 0.0)) { /* nothing to collide with past it */
                        if (n_seg < sp->max_segments) {
                            FsSegment *g = &sp->segments[n_seg++];
                            g->ta = ta;
                            g->len = len;
                            g->st = st;
                            g->ss = r->sigma_s[v] > 0 ? r->sigma_s[v] : 0.0;
                            g->T_in = T;
                            g->light = 0.0;
                            if (r->imp_cdf && g->ss > 0) {
                                int ijk[3] = {(int)(v / ((size_t)r->n[1] * r->n[2])), (int)((v / r->n[2]) % r->n[1]),
                                              (int)(v % r->n[2])};
                                g->light = importance_row(r, ijk)[r->n_lights - 1];
                            }
                            g->weight = g->light * g->ss * T * transmittance_integral(st, len);
                            guided_total += g->weight;
                        } else {
                            overflow = 1;
                        }
                    }
                    T *= exp(-st * len);
                    if (T < 1e-12) T = 0.0; /* BIASED: below 1e-12 of the emission is dropped */
                }
                if (reaches_surface) {
                    T_surf = T;
                    blocked = 1; /* what lies behind the surface is hidden */
                    T = 0.0;
                    if (!mis) break;
                }
                if (T == 0.0 && !mis) break; /* no collision or emission can follow */
            }
            double weight = mis ? power_heuristic(phase_pdf, nee_pdf) : 1.0;
            for (int a = 0; a < 3; ++a) layer[a] += beta * weight * e[a] * tint[a];
            /* Where the path scatters next. Beyond plain free flight (density sigma_t T), a
             * guided part samples sigma_s T L~, with L~ the importance table's estimate of
             * the light arriving in each cell, so collisions go where light is scattered
             * towards the camera: behind thick smoke next to a flame free flight almost
             * never lands, and the rare path that did carried the whole flame's light.
             * Half the paths each way; the mixture's density sets the weight. */
            if (overflow) guided_total = 0.0;
            const double share_guided = guided_total > 0 ? 0.5 : 0.0;
            escape_share = share_guided;
            double u = fs_rng_float(&sp->rng);
            const int guided = u < share_guided;
            size_t k = 0;
            double t_local = 0.0;
            if (guided) {
                /* a segment by its share of the guided integral, then t by T within it */
                double target = fs_rng_float(&sp->rng) * guided_total, acc = 0.0;
                for (k = 0; k + 1 < n_seg; ++k) {
                    acc += sp->segments[k].weight;
                    if (acc > target) break;
                }
                const FsSegment *g = &sp->segments[k];
                double x = fs_rng_float(&sp->rng), tau = g->st * g->len;
                t_local = -log1p(-x * -expm1(-tau)) / g->st;
                if (t_local > g->len) t_local = g->len;
                collided = g->light * g->ss > 0;
            } else {
                /* free flight: the optical depth -log(1 - u) along the recorded segments */
                double tau_target = -log(1.0 - (double)fs_rng_float(&sp->rng));
                for (k = 0; k < n_seg; ++k) {
                    double tau = sp->segments[k].st * sp->segments[k].len;
                    if (tau >= tau_target) {
                        t_local = tau_target / sp->segments[k].st;
                        collided = 1;
                        break;
                    }
                    tau_target -= tau;
                }
            }
            if (collided) {
                const FsSegment *g = &sp->segments[k];
                double Tc = g->T_in * exp(-g->st * t_local);
                double pdf = (1.0 - share_guided) * g->st * Tc;
                if (share_guided > 0) pdf += share_guided * g->light * g->ss * Tc / guided_total;
                collision_weight = pdf > 0 ? Tc * g->ss / pdf : 0.0;
                tc = g->ta + t_local;
            }
        }
        if (tri >= 0 && T_surf < 0.0) T_surf = blocked ? 0.0 : T; /* the surface lies beyond the grid */
        if (tri >= 0 && T_surf > 0.0) blocked = 1;
        if (depth == 0) {
            out->transmittance = blocked ? 0.0 : T;
            out->blocked = blocked;
        }
        if (!collided && tri >= 0 && T_surf > 0.0) {
            /* A surface vertex (Eq. S.5): the path reached the surface, with probability
             * (1 - share) T_surf and throughput T_surf (guided collisions never pass it). */
            double p[3], n[3];
            surface_point(r, o, dir, t_surf, tri, p, n);
            if (depth == 0) {
                surface_path = 1;
                out->surface_hit = 1;
                out->depth_m = t_surf;
            }
            beta /= 1.0 - escape_share;
            if (depth + 1 >= s->max_depth) break;
            const float *rho = r->albedo + 3 * (size_t)tri;
            double *next = surface_path ? out->surface : out->multiple;
            if (r->n_lamps > 0) {
                /* Next-event estimation towards the lamps: f cos = rho x response. */
                double ll[3] = {0, 0, 0};
                lamps_inscatter(r, p, dir, ll, 0.0, n);
                for (int a = 0; a < 3; ++a) next[a] += beta * tint[a] * rho[a] * ll[a];
            }
            if (nee) {
                /* Next-event estimation towards the emitting voxels, as at a volume vertex,
                 * with MIS against the cosine-sampled continuation (power heuristic). */
                mixture_begin(r, p, &origin_nee);
                size_t ev = nee_pick(r, &origin_nee, fs_rng_float(&sp->rng));
                if (ev != (size_t)-1 && r->emit_pdf[ev] > 0) {
                    int ijk[3] = {(int)(ev / ((size_t)r->n[1] * r->n[2])), (int)((ev / r->n[2]) % r->n[1]),
                                  (int)(ev % r->n[2])};
                    double wi[3];
                    for (int a = 0; a < 3; ++a) wi[a] = r->lo[a] + (ijk[a] + fs_rng_float(&sp->rng)) * r->d[a] - p[a];
                    double dist = sqrt(dot3(wi, wi));
                    if (dist > 1e-9) {
                        for (int a = 0; a < 3; ++a) wi[a] /= dist;
                        double cos_pdf = response(0.0, dir, n, wi); /* cos / pi */
                        double le[3], pdf;
                        if (cos_pdf > 0.0) {
                            emission_line(r, &origin_nee, p, wi, le, &pdf);
                            if (pdf > 0) {
                                double wgt = beta * cos_pdf * power_heuristic(pdf, cos_pdf) / pdf;
                                for (int a = 0; a < 3; ++a) next[a] += wgt * tint[a] * rho[a] * le[a];
                            }
                        }
                    }
                }
            }
            /* Continuation: a cosine-sampled direction, weight f cos / pdf = rho. */
            double rho_max = fmax(rho[0], fmax(rho[1], rho[2]));
            if (!(rho_max > 0.0)) break;
            beta *= rho_max;
            for (int a = 0; a < 3; ++a) tint[a] *= rho[a] / rho_max;
            if (beta < FS_RR_BETA) {
                if (fs_rng_float(&sp->rng) * FS_RR_BETA >= beta) break;
                beta = FS_RR_BETA;
            }
            double nd[3];
            sample_cosine(sp, n, nd);
            phase_pdf = response(0.0, dir, n, nd);
            if (!(phase_pdf > 0.0)) break;
            for (int a = 0; a < 3; ++a) { o[a] = p[a]; dir[a] = nd[a]; }
            continue;
        }
        if (!collided) {
            /* Escaped: only free flight escapes, with probability (1 - share) T, so the
             * background is weighted by 1 / (1 - share). The camera ray's background is
             * added by the caller, with its transmittance. */
            if (!blocked && depth > 0)
                for (int a = 0; a < 3; ++a) layer[a] += beta * s->background[a] / (1.0 - escape_share) * tint[a];
            break;
        }
        double p[3] = {o[0] + tc * dir[0], o[1] + tc * dir[1], o[2] + tc * dir[2]};
        beta *= collision_weight;
        if (beta <= 0.0 || depth + 1 >= s->max_depth) break;
        double *next = surface_path ? out->surface : depth == 0 ? out->single : out->multiple;
        if (r->n_lamps > 0) {
            /* Next-event estimation towards the lamps (delta lights cannot be hit). */
            double ll[3] = {0, 0, 0};
            lamps_inscatter(r, p, dir, ll, s->g, NULL);
            for (int a = 0; a < 3; ++a) next[a] += beta * ll[a] * tint[a];
        }
        if (nee) {
            /* Next-event estimation towards the emitting voxels: a voxel by power, a point
             * uniform in it, and the emission along that direction, weighted by MIS
             * against the phase-function direction (power heuristic). */
            mixture_begin(r, p, &origin_nee);
            size_t ev = nee_pick(r, &origin_nee, fs_rng_float(&sp->rng));
            /* A pick of a light outside the grid or of a voxel that does not emit adds
             * nothing; the directions' pdf counts emitting voxels only, so it stays exact. */
            if (ev != (size_t)-1 && r->emit_pdf[ev] > 0) {
                int ijk[3] = {(int)(ev / ((size_t)r->n[1] * r->n[2])), (int)((ev / r->n[2]) % r->n[1]),
                              (int)(ev % r->n[2])};
                double y[3], wi[3];
                for (int a = 0; a < 3; ++a) {
                    y[a] = r->lo[a] + (ijk[a] + fs_rng_float(&sp->rng)) * r->d[a];
                    wi[a] = y[a] - p[a];
                }
                double dist = sqrt(dot3(wi, wi));
                if (dist > 1e-9) {
                    for (int a = 0; a < 3; ++a) wi[a] /= dist;
                    double le[3], pdf;
                    emission_line(r, &origin_nee, p, wi, le, &pdf);
                    double ph = hg_phase(s->g, dot3(wi, dir));
                    if (pdf > 0) {
                        double wgt = beta * ph * power_heuristic(pdf, ph) / pdf;
                        for (int a = 0; a < 3; ++a) next[a] += wgt * le[a] * tint[a];
                    }
                }
            }
        }
        if (beta < FS_RR_BETA) {
            /* Russian roulette on the path weight (unbiased): survivors carry FS_RR_BETA,
             * which is not lower because deep paths cost more time than their light is worth,
             * and not higher because a weak path can still pass through a bright flame. */
            if (fs_rng_float(&sp->rng) * FS_RR_BETA >= beta) break;
            beta = FS_RR_BETA;
        }
        double nd[3];
        sample_direction(r, sp, dir, nd);
        phase_pdf = hg_phase(s->g, dot3(nd, dir));
        for (int a = 0; a < 3; ++a) { o[a] = p[a]; dir[a] = nd[a]; }
    }
}

/* ---------------------------------------------------------------- camera and passes */
/* ---------------------------------------------------------------- lighting cache */
/* The scattered light as a per-frame quantity (docs/theory.md, "Lighting cache"): light
 * tracing from every emitter (the emitting voxels by power, the lamps, the world) with an
 * expected track-length estimate of the fluence in each voxel, every scattering order at
 * once. Each flight deposits w T_in (1 - e^{-tau}) / sigma_t in every voxel it crosses
 * (Eq. C.2: the expected track length, exact for the piecewise-constant voxel), then
 * ends, collides (probability 1 - T along the flight, at a point drawn from sigma_t T) or
 * reaches a surface; at a collision the weight takes the albedo sigma_s / sigma_t and a
 * direction from the phase function, at a surface the triangle's albedo and a cosine
 * direction. Camera rays then integrate j + S with S = sigma_s phi / (4 pi) (Eq. C.1, the
 * in-scattered radiance of an isotropic phase function) exactly as emission alone: no
 * Monte-Carlo noise from scattering on the camera's side.
 *
 * Deposits are added atomically as 64-bit fixed point (a quantum far below any deposit
 * that matters), and integer sums do not depend on the order the threads add in: the
 * cache is the same bits for any thread count. Photon i draws from its own stream (seed, i).
 *
 * BIASED: phi is each voxel's mean, so S is constant over a voxel (the light's variation
 * inside a voxel is lost, as in the thesis's voxel cache); with g != 0 the phase function's
 * dependence on the view direction is dropped (the isotropic average); noise of the
 * photons stays in the cache (a frozen pattern, not a per-pixel grain). */

#define FS_CACHE_BATCH 1024   /* photons per work item */
#define FS_CACHE_BITS 40      /* fixed point: the largest possible deposit is at most 2^40 quanta */
#define FS_CACHE_RR 0.1       /* Russian roulette below this share of the photon's first weight */

typedef struct {
    size_t v;
    double t_in, len, tau_in, tau;
} FsCacheSeg;

typedef struct {
    FsRenderer *r;
    volatile long long *acc;  /* 6 per voxel (single RGB, multiple RGB) in quanta, added atomically */
    FsCacheSeg **segs;        /* per thread: one flight's voxels */
    size_t max_segs;
    double quantum;           /* W m per quantum */
    double *source_cdf;       /* fire, lamps..., world: cumulative luminance power */
    double *source_rgb;       /* their RGB power (W; the sun's per unit of its irradiance's area) */
    int n_sources;
    double radius, centre[3]; /* the grid's bounding sphere, for the sun and the world */
    uint64_t photons;
} FsCacheJob;

static inline double lum3(const double c[3]) { return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]; }

/* A cosine-distributed direction about the unit normal n. */
static void cosine_direction(FsRng *rng, const double n[3], double out[3]) {
    double u = fs_rng_float(rng), phi = 2.0 * FS_PI * fs_rng_float(rng), rad = sqrt(u);
    float local[3] = {(float)(rad * cos(phi)), (float)(rad * sin(phi)), (float)sqrt(1.0 - u)};
    to_world(local, n, out);
}

static void sample_sphere(FsRng *rng, double w[3]) {
    double z = 1.0 - 2.0 * fs_rng_float(rng), phi = 2.0 * FS_PI * fs_rng_float(rng);
    double s = sqrt(fmax(0.0, 1.0 - z * z));
    w[0] = s * cos(phi), w[1] = s * sin(phi), w[2] = z;
}

/* A uniform point on the disc of radius R perpendicular to w through c. */
static void sample_disc(FsRng *rng, const double c[3], const double w[3], double R, double out[3]) {
    double b1[3], b2[3];
    basis_from(w, b1, b2);
    double rad = R * sqrt(fs_rng_float(rng)), phi = 2.0 * FS_PI * fs_rng_float(rng);
    for (int a = 0; a < 3; ++a) out[a] = c[a] + rad * (cos(phi) * b1[a] + sin(phi) * b2[a]);
}

/* Luminance power (W) of source s: the fire (s = 0), lamp s - 1, the world (last). The
 * share of photons each gets; the photon's weight corrects for it, so any positive
 * share is unbiased and these only set the noise. */
static double cache_source_power(const FsCacheJob *job, int s, double rgb_out[3]) {
    const FsRenderer *r = job->r;
    double volume = r->d[0] * r->d[1] * r->d[2];
    rgb_out[0] = rgb_out[1] = rgb_out[2] = 0.0;
    if (s == 0) {
        /* 4 pi j V per voxel; emit_cdf sums each voxel's luminance of j */
        if (r->n_emit == 0) return 0.0;
        for (size_t e = 0; e < r->n_emit; ++e)
            for (int a = 0; a < 3; ++a) rgb_out[a] += 4.0 * FS_PI * volume * r->emission[3 * r->emit_voxel[e] + a];
        return 4.0 * FS_PI * volume * r->emit_cdf[r->n_emit - 1];
    }
    if (s <= r->n_lamps) {
        const FsLamp *lamp = &r->lamps[s - 1];
        double solid_angle = 4.0 * FS_PI;
        if (lamp->type == FS_LAMP_SPOT) solid_angle = 2.0 * FS_PI * (1.0 - lamp->cos_outer);
        else if (lamp->type == FS_LAMP_AREA) solid_angle = FS_PI; /* integral of cos over the hemisphere */
        else if (lamp->type == FS_LAMP_SUN) solid_angle = FS_PI * job->radius * job->radius; /* an area */
        for (int a = 0; a < 3; ++a) rgb_out[a] = solid_angle * lamp->rgb[a];
        return lum3(rgb_out);
    }
    if (r->world) {
        /* every direction through the disc of the bounding sphere: 4 pi x pi R^2 x L */
        double k = 4.0 * FS_PI * FS_PI * job->radius * job->radius;
        for (int a = 0; a < 3; ++a) rgb_out[a] = k * r->s.background[a];
        return lum3(rgb_out);
    }
    return 0.0;
}

/* Integer additions commute, so the threads' atomic adds give the same sum in any order. */
static inline void cache_deposit(volatile long long *acc, size_t v, int order, const double w[3], double track,
                                 double quantum) {
    volatile long long *cell = acc + 6 * v + (order ? 3 : 0);
    for (int a = 0; a < 3; ++a) {
        long long q = llround(w[a] * track / quantum);
        if (q) fs_atomic_add64(cell + a, q);
    }
}

/* One photon: its source, then flights until it leaves, is absorbed or dies by roulette. */
static void cache_photon(const FsCacheJob *job, uint64_t index, volatile long long *acc, FsCacheSeg *segs) {
    const FsRenderer *r = job->r;
    FsRng rng;
    fs_rng_seed(&rng, r->s.seed ^ 0xcace5eedu, (uint32_t)index, (uint32_t)(index >> 32));
    /* the source, by luminance power */
    double total = job->source_cdf[job->n_sources - 1], u = fs_rng_float(&rng) * total;
    int s = 0;
    while (s < job->n_sources - 1 && job->source_cdf[s] <= u) ++s;
    double pmf = (job->source_cdf[s] - (s ? job->source_cdf[s - 1] : 0.0)) / total;
    double o[3], dir[3], w[3];
    const double *power = job->source_rgb + 3 * s;
    const double per_photon = 1.0 / ((double)job->photons * pmf);
    if (s == 0) {
        /* an emitting voxel by luminance, a uniform point in it, a uniform direction */
        double ue = fs_rng_float(&rng) * r->emit_cdf[r->n_emit - 1];
        size_t e = cdf_search(r->emit_cdf, r->n_emit, ue / r->emit_cdf[r->n_emit - 1]);
        size_t v = r->emit_voxel[e];
        double y = r->emit_cdf[e] - (e ? r->emit_cdf[e - 1] : 0.0);
        int k = (int)(v % (size_t)r->n[2]), j = (int)((v / (size_t)r->n[2]) % (size_t)r->n[1]),
            i = (int)(v / ((size_t)r->n[1] * r->n[2]));
        int ijk[3] = {i, j, k};
        for (int a = 0; a < 3; ++a) o[a] = r->lo[a] + (ijk[a] + fs_rng_float(&rng)) * r->d[a];
        sample_sphere(&rng, dir);
        /* weight: this voxel's 4 pi j V over (photons x pmf of the fire x pmf of the voxel) */
        double fire_lum = r->emit_cdf[r->n_emit - 1];
        const double volume = r->d[0] * r->d[1] * r->d[2];
        for (int a = 0; a < 3; ++a) w[a] = 4.0 * FS_PI * volume * r->emission[3 * v + a] * fire_lum / y * per_photon;
    } else if (s <= r->n_lamps) {
        const FsLamp *lamp = &r->lamps[s - 1];
        double axis[3] = {lamp->direction[0], lamp->direction[1], lamp->direction[2]};
        normalize3(axis);
        double falloff = 1.0;
        if (lamp->type == FS_LAMP_SUN) {
            sample_disc(&rng, job->centre, axis, job->radius, o);
            for (int a = 0; a < 3; ++a) { o[a] -= 1.01 * job->radius * axis[a]; dir[a] = axis[a]; }
        } else {
            for (int a = 0; a < 3; ++a) o[a] = lamp->position[a];
            if (lamp->type == FS_LAMP_POINT) {
                sample_sphere(&rng, dir);
            } else if (lamp->type == FS_LAMP_SPOT) {
                /* uniform in the cone, the blend as a weight (as lamps_inscatter) */
                double c = 1.0 - fs_rng_float(&rng) * (1.0 - lamp->cos_outer);
                double sn = sqrt(fmax(0.0, 1.0 - c * c)), phi = 2.0 * FS_PI * fs_rng_float(&rng);
                double b1[3], b2[3];
                basis_from(axis, b1, b2);
                for (int a = 0; a < 3; ++a) dir[a] = c * axis[a] + sn * (cos(phi) * b1[a] + sin(phi) * b2[a]);
                if (c < lamp->cos_inner && lamp->cos_inner > lamp->cos_outer) {
                    double x = (c - lamp->cos_outer) / (lamp->cos_inner - lamp->cos_outer);
                    falloff = x * x * (3.0 - 2.0 * x);
                }
            } else {
                cosine_direction(&rng, axis, dir); /* area: I0 cos theta, so weight pi I0 */
            }
        }
        for (int a = 0; a < 3; ++a) w[a] = falloff * power[a] * per_photon;
    } else {
        /* the world: a direction, and a point on the bounding sphere's disc across it */
        sample_sphere(&rng, dir);
        sample_disc(&rng, job->centre, dir, job->radius, o);
        for (int a = 0; a < 3; ++a) { o[a] -= 1.01 * job->radius * dir[a]; w[a] = power[a] * per_photon; }
    }
    const double w_first = lum3(w) > 0 ? lum3(w) : 1.0;
    for (int order = 0; order < r->s.max_depth && !cancelled(r); ++order) {
        double t0, t1;
        int tri = -1;
        double t_surf = DBL_MAX;
        if (r->bvh) {
            double th;
            tri = fs_bvh_closest(r->bvh, o, dir, DBL_MAX, &th);
            if (tri >= 0) t_surf = th;
        }
        size_t n_seg = 0;
        double tau = 0.0;
        int absorbed = 0;
        if (box_hit(r->lo, r->hi, o, dir, &t0, &t1) && t1 > (t0 > 0 ? t0 : 0)) {
            if (t0 < 0) t0 = 0;
            if (t1 > t_surf) t1 = t_surf;
            FsDda walk;
            if (t1 > t0) {
                dda_begin(r, o, dir, t0, t1, &walk);
                size_t v;
                double ta, tb;
                while (n_seg < job->max_segs && dda_next(r, &walk, &v, &ta, &tb, NULL)) {
                    if (r->solid && r->solid[v]) { absorbed = 1; break; }
                    double st = r->sigma_t[v], len = tb - ta;
                    /* Eq. C.2: the expected track length in this voxel (also where nothing
                     * scatters: the fluence is smooth there and camera rays interpolate it) */
                    cache_deposit(acc, v, order > 0, w, exp(-tau) * transmittance_integral(st, len), job->quantum);
                    if (st > 0) {
                        segs[n_seg++] = (FsCacheSeg){v, ta, len, tau, st * len};
                        tau += st * len;
                        if (tau > FS_TAU_MAX) break;
                    }
                }
            }
        }
        double T = tau > FS_TAU_MAX ? 0.0 : exp(-tau);
        /* the event at the end of this flight: a collision, the surface, or gone */
        double uc = fs_rng_float(&rng);
        if (uc < 1.0 - T && n_seg > 0) {
            /* a collision at the optical depth -ln(1 - uc) (uc < 1 - T: inside the flight) */
            double tau_c = -log1p(-uc);
            size_t k = 0;
            while (k + 1 < n_seg && segs[k].tau_in + segs[k].tau < tau_c) ++k;
            const FsCacheSeg *sg = &segs[k];
            double st = r->sigma_t[sg->v];
            double t = sg->t_in + fmin(fmax((tau_c - sg->tau_in) / st, 0.0), sg->len);
            double albedo = st > 0 ? r->sigma_s[sg->v] / st : 0.0;
            if (!(albedo > 0)) return;
            for (int a = 0; a < 3; ++a) { o[a] += t * dir[a]; w[a] *= albedo; }
            float local[3];
            fs_sample_hg(r->s.g, fs_rng_float(&rng), fs_rng_float(&rng), local);
            double nd[3];
            to_world(local, dir, nd);
            for (int a = 0; a < 3; ++a) dir[a] = nd[a];
        } else if (!absorbed && tri >= 0 && t_surf < DBL_MAX) {
            double p[3], n[3];
            surface_point(r, o, dir, t_surf, tri, p, n);
            const float *rho = r->albedo + 3 * (size_t)tri;
            for (int a = 0; a < 3; ++a) { o[a] = p[a]; w[a] *= rho[a]; }
            /* Lambertian: a cosine direction about the normal facing the photon, weight x albedo */
            cosine_direction(&rng, n, dir);
        } else {
            return;
        }
        /* Russian roulette on the weight (unbiased: survivors carry 1 / q) */
        double l = lum3(w);
        if (!(l > 0)) return;
        if (l < FS_CACHE_RR * w_first) {
            double q = l / (FS_CACHE_RR * w_first);
            if (fs_rng_float(&rng) >= q) return;
            for (int a = 0; a < 3; ++a) w[a] /= q;
        }
    }
}

static void cache_batch(void *context, int batch, int thread) {
    FsCacheJob *job = (FsCacheJob *)context;
    uint64_t first = (uint64_t)batch * FS_CACHE_BATCH, last = first + FS_CACHE_BATCH;
    if (last > job->photons) last = job->photons;
    for (uint64_t i = first; i < last && !cancelled(job->r); ++i) cache_photon(job, i, job->acc, job->segs[thread]);
}

/* Builds r->cache_single and r->cache_multiple (W/(m3 sr) per voxel, RGB). 0: built,
 * 1: cancelled (nothing kept), -1: out of memory. */
static int build_cache(FsRenderer *r) {
    const size_t n = r->n_voxels;
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    FsCacheJob job;
    memset(&job, 0, sizeof(job));
    job.r = r;
    job.photons = (uint64_t)r->s.cache_photons;
    job.max_segs = (size_t)r->n[0] + r->n[1] + r->n[2] + 4;
    job.n_sources = r->n_lamps + 2;
    double diag2 = 0.0;
    for (int a = 0; a < 3; ++a) {
        job.centre[a] = 0.5 * (r->lo[a] + r->hi[a]);
        diag2 += (r->hi[a] - r->lo[a]) * (r->hi[a] - r->lo[a]);
    }
    job.radius = 0.5 * sqrt(diag2);
    int status = -1;
    job.source_cdf = (double *)malloc((size_t)job.n_sources * sizeof(double));
    job.source_rgb = (double *)malloc(3 * (size_t)job.n_sources * sizeof(double));
    job.acc = (volatile long long *)calloc(6 * n, sizeof(long long));
    job.segs = (FsCacheSeg **)calloc((size_t)threads, sizeof(FsCacheSeg *));
    float *single = (float *)calloc(3 * n, sizeof(float)), *multiple = (float *)calloc(3 * n, sizeof(float));
    if (!job.source_cdf || !job.source_rgb || !job.acc || !job.segs || !single || !multiple) goto done;
    double total = 0.0, largest = 0.0, rgb[3];
    for (int s = 0; s < job.n_sources; ++s) {
        double p = cache_source_power(&job, s, rgb);
        for (int a = 0; a < 3; ++a) job.source_rgb[3 * s + a] = rgb[a];
        total += p > 0 ? p : 0.0;
        job.source_cdf[s] = total;
        for (int a = 0; a < 3; ++a) largest = fmax(largest, rgb[a]);
    }
    if (!(total > 0)) { /* nothing shines: nothing scatters */
        status = 0;
        goto keep;
    }
    /* The largest deposit: a photon's weight (at most about the brightest source's power,
     * times the share roulette leaves it, over its pmf) times the longest chord of a voxel. */
    double chord = sqrt(r->d[0] * r->d[0] + r->d[1] * r->d[1] + r->d[2] * r->d[2]);
    double w_max = 0.0;
    for (int s = 0; s < job.n_sources; ++s) {
        double p = job.source_cdf[s] - (s ? job.source_cdf[s - 1] : 0.0);
        if (p > 0) w_max = fmax(w_max, largest / (p / total) / (double)job.photons);
    }
    /* a fire voxel's colour can exceed its luminance share: bound by the reddest voxel */
    double ratio = 1.0;
    for (size_t e = 0; e < r->n_emit; ++e) {
        size_t v = r->emit_voxel[e];
        double y = r->emit_cdf[e] - (e ? r->emit_cdf[e - 1] : 0.0);
        for (int a = 0; a < 3; ++a) if (y > 0) ratio = fmax(ratio, r->emission[3 * v + a] / y);
    }
    /* 2^bits quanta for the largest deposit, and room in 63 bits for 16 such deposits per
     * photon in one voxel: fewer bits when the photons are many. */
    int bits = 59 - (int)ceil(log2((double)job.photons + 1.0));
    if (bits > FS_CACHE_BITS) bits = FS_CACHE_BITS;
    job.quantum = w_max * ratio * 4.0 * chord / ldexp(1.0, bits);
    for (int t = 0; t < threads; ++t)
        if (!(job.segs[t] = (FsCacheSeg *)malloc(job.max_segs * sizeof(FsCacheSeg)))) goto done;
    int batches = (int)((job.photons + FS_CACHE_BATCH - 1) / FS_CACHE_BATCH);
    fs_parallel_for(batches, threads, cache_batch, &job);
    if (cancelled(r)) { status = 1; goto done; }
    /* phi / (4 pi) per voxel, phi = the deposits / V; S = sigma_s phi / (4 pi) (Eq. C.1) is
     * formed along the camera ray, where phi is interpolated */
    const double volume = r->d[0] * r->d[1] * r->d[2];
    const double k = job.quantum / (4.0 * FS_PI * volume);
    for (size_t v = 0; v < n; ++v) {
        for (int a = 0; a < 6; ++a) {
            float value = (float)(k * (double)job.acc[6 * v + a]);
            if (a < 3) single[3 * v + a] = value; else multiple[3 * v + a - 3] = value;
        }
    }
keep:
    r->cache_single = single;
    r->cache_multiple = multiple;
    single = multiple = NULL;
    status = 0;
done:
    free(single);
    free(multiple);
    for (int t = 0; t < threads && job.segs; ++t) free(job.segs[t]);
    free((void *)job.acc);
    free(job.segs);
    free(job.source_cdf);
    free(job.source_rgb);
    return status;
}

static inline double minmod(double a, double b) { return a * b <= 0 ? 0.0 : fabs(a) < fabs(b) ? a : b; }
static inline double lumf(const float *c) { return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]; }

/* After the build: per voxel that scatters, for the single and the multiple orders, S =
 * sigma_s phi / (4 pi) (RGB) at the centre and the relative slope of its luminance per
 * metre, the minmod of the one-sided differences: a limited, mean-preserving linear
 * reconstruction, flat at a peak or a trough, so never below zero inside the voxel
 * (|slope| <= 2 / h). BIASED: the colour is constant over a voxel. 12 floats per voxel;
 * the camera rays read nothing else. */
static int cache_linearise(FsRenderer *r) {
    const size_t n = r->n_voxels;
    float *lin = (float *)calloc(12 * n, sizeof(float));
    if (!lin) return -1;
    const long stride[3] = {(long)r->n[1] * r->n[2], r->n[2], 1};
    for (int i = 0; i < r->n[0]; ++i)
        for (int j = 0; j < r->n[1]; ++j)
            for (int k = 0; k < r->n[2]; ++k) {
                size_t v = vindex(r, i, j, k);
                const double ss = r->sigma_s[v];
                if (!(ss > 0)) continue;
                int ijk[3] = {i, j, k};
                const float *fields[2] = {r->cache_single, r->cache_multiple};
                for (int f = 0; f < 2; ++f) {
                    const float *phi = fields[f];
                    float *row = lin + 12 * v + 6 * f;
                    double here = lumf(phi + 3 * v);
                    for (int c = 0; c < 3; ++c) row[c] = (float)(ss * phi[3 * v + c]);
                    for (int a = 0; a < 3; ++a) {
                        double slope = 0.0;
                        if (here > 0 && ijk[a] > 0 && ijk[a] < r->n[a] - 1) {
                            double up = lumf(phi + 3 * (v + stride[a])), down = lumf(phi + 3 * (v - stride[a]));
                            slope = minmod(up - here, here - down) * r->inv_d[a] / here;
                        }
                        row[3 + a] = (float)slope;
                    }
                }
            }
    r->cache_lin = lin;
    return 0;
}

/* A camera ray in cache mode: the emission j and the cached in-scattering S (single and
 * multiple orders) integrated exactly voxel by voxel against the transmittance (Eq. C.3),
 * in the emission-absorption walker. S is linear in each voxel about its mean (limited
 * slopes): from the entry point S(s) = A + B s, and \int_0^len e^{-st s} (A + B s) ds =
 * A I0 + B I1 with I0 = (1 - e^{-x}) / st, I1 = (1 - e^{-x} (1 + x)) / st^2, x = st len. */
static void march_cached(const FsRenderer *r, const double o[3], const double dir[3], double t_max, FsMarch *out) {
    memset(out, 0, sizeof(*out));
    out->transmittance = 1.0;
    double t0, t1;
    if (!box_hit(r->lo, r->hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 > t_max) t1 = t_max;
    if (t1 <= t0) return;
    double tmid = t0 + 1e-9 * (t1 - t0); /* guard: start just inside, off the cell boundary */
    double p[3] = {o[0] + tmid * dir[0], o[1] + tmid * dir[1], o[2] + tmid * dir[2]};
    FsWalk w;
    walk_begin(r, o, dir, p, &w);
    const float *sigma_t = r->sigma_t, *sigma_s = r->sigma_s, *emission = r->s.emission ? r->emission : NULL;
    const float *lin = r->cache_lin;
    const float fend = (float)t1, dx = (float)dir[0], dy = (float)dir[1], dz = (float)dir[2];
    /* the ray's origin relative to the grid's corner voxel centre, so the entry point
     * relative to voxel (i, j, k)'s centre is o_rel + t dir - (i, j, k) d */
    const float ox = (float)(o[0] - r->lo[0] - 0.5 * r->d[0]), oy = (float)(o[1] - r->lo[1] - 0.5 * r->d[1]),
                oz = (float)(o[2] - r->lo[2] - 0.5 * r->d[2]);
    const float hx = (float)r->d[0], hy = (float)r->d[1], hz = (float)r->d[2];
    float ft = (float)t0, tau = 0.0f, T = 1.0f;
    float e[3] = {0, 0, 0}, s1[3] = {0, 0, 0}, s2[3] = {0, 0, 0};
    for (;;) {
        const float st = sigma_t[w.idx];
        if (st >= FS_SIGMA_SOLID) {
            out->blocked = 1;
            tau = INFINITY;
            break;
        }
        int axis;
        float te = walk_exit(&w, &axis);
        const int last = te >= fend;
        if (last) te = fend;
        const float len = te > ft ? te - ft : 0.0f;
        const float x = st * len, ex = expf(-x);
        const float I0 = x > 1e-3f ? (1.0f - ex) / st : len * (1.0f - 0.5f * x);
        if (emission && r->emits[w.idx]) {
            const float *j = emission + 3 * w.idx;
            for (int a = 0; a < 3; ++a) e[a] += T * I0 * j[a];
        }
        if (lin && sigma_s[w.idx] > 0.0f) {
            const float I1 = x > 1e-2f ? (1.0f - ex * (1.0f + x)) / (st * st) : len * len * (0.5f - x / 3.0f);
            const float rx = ox + ft * dx - w.ix * hx, ry = oy + ft * dy - w.iy * hy, rz = oz + ft * dz - w.iz * hz;
            const float *row = lin + 12 * w.idx;
            /* S(s) = S (1 + g.(rel + s dir)): A = S (1 + g.rel), B = S g.dir */
            float a1 = T * (I0 * (1.0f + row[3] * rx + row[4] * ry + row[5] * rz) +
                            I1 * (row[3] * dx + row[4] * dy + row[5] * dz));
            float a2 = T * (I0 * (1.0f + row[9] * rx + row[10] * ry + row[11] * rz) +
                            I1 * (row[9] * dx + row[10] * dy + row[11] * dz));
            for (int c = 0; c < 3; ++c) {
                s1[c] += a1 * row[c];
                s2[c] += a2 * row[6 + c];
            }
        }
        tau += x;
        T *= ex;
        if (last || tau > FS_TAU_MAX) break;
        ft = te;
        if (!walk_step(&w, axis)) break;
    }
    for (int a = 0; a < 3; ++a) {
        out->emission[a] = e[a];
        out->single[a] = s1[a];
        out->multiple[a] = s2[a];
    }
    out->transmittance = tau > FS_TAU_MAX ? 0.0 : exp(-(double)tau);
}

typedef struct {
    FsRenderer *r;
    int samples;              /* per pixel, unless per_pixel is given */
    const int32_t *per_pixel; /* or NULL */
} FsPassJob;

static void render_row(void *context, int row, int thread) {
    (void)thread;
    FsPassJob *job = (FsPassJob *)context;
    FsRenderer *r = job->r;
    const FsCamera *c = &r->cam;
    double aspect = (double)c->width / c->height;
    uint64_t lookups = 0, hits = 0;
    /* A ray crosses at most nx + ny + nz voxels (plus round-off at the ends). */
    size_t max_segments = (size_t)r->n[0] + r->n[1] + r->n[2] + 4;
    FsSegment *segments = r->s.mode == FS_MODE_REFERENCE ? (FsSegment *)malloc(max_segments * sizeof(FsSegment))
                                                        : NULL;
    for (int x = 0; x < c->width; ++x) {
        if (cancelled(r)) break; /* cancelled: this pixel and the rest keep what they had */
        uint32_t pixel = (uint32_t)(row * c->width + x);
        const int count = job->per_pixel ? job->per_pixel[pixel] : job->samples;
        const uint32_t first = r->pixel_samples[pixel];
        const double started = count > 0 ? fs_seconds() : 0.0;
        uint32_t scramble_x = fs_hash32(r->s.seed * 0x68bc21ebu ^ fs_hash32(pixel * 2u + 1u));
        uint32_t scramble_y = fs_hash32(r->s.seed * 0x02e5be93u ^ fs_hash32(pixel * 2u + 2u));
        double sum[FS_LAYER_COUNT][4];
        memset(sum, 0, sizeof(sum));
        for (int si = 0; si < count && !cancelled(r); ++si) {
            uint32_t sample = first + (uint32_t)si;
            FsSampler sp;
            sp.segments = segments;
            sp.max_segments = segments ? max_segments : 0;
            fs_rng_seed(&sp.rng, r->s.seed, pixel, sample);
            /* Each camera sample walks the sequences from index 0, decorrelated by a
             * random rotation, so the lights picked along one ray stay stratified. */
            sp.light_counter = 0;
            sp.place_counter = 0;
            sp.light_rotation = fs_rng_float(&sp.rng);
            sp.cache_lookups = sp.cache_hits = 0;
            /* Pixel position: the (0,2)-sequence (first two Sobol dimensions) with a
             * random digital shift per pixel: stratified in every elementary interval. */
            float jx = fs_u32_to_unit(fs_van_der_corput(sample) ^ scramble_x);
            float jy = fs_u32_to_unit(fs_sobol2(sample) ^ scramble_y);
            double sx = (2.0 * (x + jx) / c->width - 1.0) * r->tan_half * aspect;
            double sy = (1.0 - 2.0 * (row + jy) / c->height) * r->tan_half;
            double dir[3], o[3] = {c->position[0], c->position[1], c->position[2]};
            for (int a = 0; a < 3; ++a) dir[a] = r->fwd[a] + sx * r->right[a] + sy * r->up[a];
            normalize3(dir);
            FsMarch m;
            if (r->s.mode == FS_MODE_REFERENCE) {
                trace_reference(r, &sp, o, dir, &m);
            } else {
                int tri = -1;
                const double t_surf = r->bvh ? surface_distance(r, o, dir, &tri) : DBL_MAX;
                if (r->s.mode == FS_MODE_CACHE)
                    march_cached(r, o, dir, t_surf, &m);
                else
                    march_thesis(r, &sp, o, dir, 0, t_surf, &m);
                if (tri >= 0 && !m.blocked) {
                    /* Eq. S.1: the medium up to the surface, then its light times the
                     * transmittance to it; behind it nothing (transmittance 0, alpha 1). */
                    m.surface_hit = 1;
                    m.depth_m = t_surf;
                    if (m.transmittance > 0.0) {
                        double p[3], n[3], ls[3];
                        surface_point(r, o, dir, t_surf, tri, p, n);
                        shade_surface_thesis(r, &sp, p, n, dir, tri, ls);
                        for (int a = 0; a < 3; ++a) m.surface[a] = m.transmittance * ls[a];
                    }
                    m.blocked = 1;
                    m.transmittance = 0.0;
                }
            }
            double bg = m.blocked ? 0.0 : m.transmittance;
            for (int a = 0; a < 3; ++a) {
                double total = m.emission[a] + m.single[a] + m.multiple[a] + bg * r->s.background[a];
                if (r->bvh) total += m.surface[a]; /* without surfaces, the sum's bits as before */
                sum[FS_LAYER_COMBINED][a] += total;
                sum[FS_LAYER_TRANSMITTANCE][a] += m.transmittance;
                sum[FS_LAYER_EMISSION][a] += m.emission[a];
                sum[FS_LAYER_SINGLE][a] += m.single[a];
                sum[FS_LAYER_MULTIPLE][a] += m.multiple[a];
                sum[FS_LAYER_SURFACE][a] += m.surface[a];
            }
            lookups += sp.cache_lookups;
            hits += sp.cache_hits;
            sum[FS_LAYER_COMBINED][3] += 1.0 - m.transmittance; /* 1 on a surface: transmittance 0 there */
            for (int l = 1; l < FS_LAYER_COUNT; ++l)
                if (l != FS_LAYER_DEPTH) sum[l][3] += 1.0;
            if (m.surface_hit) {
                /* depth: the distance summed over the samples that hit, and their count */
                for (int a = 0; a < 3; ++a) sum[FS_LAYER_DEPTH][a] += m.depth_m;
                sum[FS_LAYER_DEPTH][3] += 1.0;
            }
        }
        if (cancelled(r)) break; /* cut off inside this pixel: it keeps what it had */
        size_t base = 4 * (size_t)pixel;
        for (int l = 0; l < FS_LAYER_COUNT; ++l)
            for (int a = 0; a < 4; ++a) r->accum[l][base + a] += sum[l][a];
        r->pixel_samples[pixel] = first + (uint32_t)count;
        if (count > 0) r->pixel_seconds[pixel] += fs_seconds() - started;
    }
    free(segments);
    if (lookups) {
        fs_atomic_add64(&r->cache_lookups, (long long)lookups);
        fs_atomic_add64(&r->cache_hits, (long long)hits);
    }
}

static int renderer_pass(FsRenderer *r, int samples, const int32_t *per_pixel) {
    if (r->s.mode == FS_MODE_CACHE && r->s.single_scattering && !r->cache_single) {
        /* the first pass builds the lighting cache (cancel leaves it unbuilt) */
        double started = fs_seconds();
        int status = build_cache(r);
        if (status == 0 && cache_linearise(r)) status = -1;
        r->stats.cache_build_seconds = fs_seconds() - started;
        if (status != 0) return 1;
    }
    FsPassJob job = {r, samples, per_pixel};
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    fs_parallel_for(r->cam.height, threads, render_row, &job);
    size_t n = (size_t)r->cam.width * r->cam.height;
    uint32_t fewest = r->pixel_samples[0];
    for (size_t i = 1; i < n; ++i)
        if (r->pixel_samples[i] < fewest) fewest = r->pixel_samples[i];
    r->samples = fewest;
    r->stats.samples = r->samples;
    r->stats.cache_lookups = (uint64_t)r->cache_lookups;
    r->stats.cache_hits = (uint64_t)r->cache_hits;
    return fs_atomic_load(&r->cancel) ? 1 : 0;
}

void fs_renderer_cancel(FsRenderer *r, int cancel) { fs_atomic_store(&r->cancel, cancel ? 1 : 0); }

int fs_renderer_pass(FsRenderer *r, int samples) { return samples > 0 ? renderer_pass(r, samples, NULL) : 0; }

int fs_renderer_pass_pixels(FsRenderer *r, const int32_t *samples_per_pixel) {
    return renderer_pass(r, 0, samples_per_pixel);
}

#define FS_DEPTH_NONE 1e10 /* depth where no sample hit a surface, as Blender's Z of the background */

/* Each pixel's mean over its own samples (a pixel without samples reads 0). Depth: the
 * mean over the samples that hit a surface, and the share of samples that did. */
void fs_renderer_read(const FsRenderer *r, int layer, float *out) {
    size_t n = (size_t)r->cam.width * r->cam.height;
    if (layer == FS_LAYER_DEPTH) {
        for (size_t p = 0; p < n; ++p) {
            const double *acc = r->accum[layer] + 4 * p;
            double depth = acc[3] > 0 ? acc[0] / acc[3] : FS_DEPTH_NONE;
            for (int a = 0; a < 3; ++a) out[4 * p + a] = (float)depth;
            out[4 * p + 3] = r->pixel_samples[p] ? (float)(acc[3] / r->pixel_samples[p]) : 0.0f;
        }
        return;
    }
    for (size_t p = 0; p < n; ++p) {
        double inv = r->pixel_samples[p] ? 1.0 / (double)r->pixel_samples[p] : 0.0;
        for (int a = 0; a < 4; ++a) out[4 * p + a] = (float)(r->accum[layer][4 * p + a] * inv);
    }
}

void fs_renderer_read_seconds(const FsRenderer *r, float *out) {
    size_t n = (size_t)r->cam.width * r->cam.height;
    for (size_t p = 0; p < n; ++p) out[p] = (float)r->pixel_seconds[p];
}

FsStats fs_renderer_stats(const FsRenderer *r) { return r->stats; }

/* ---------------------------------------------------------------- creation */
static void *copy_array(const void *src, size_t bytes) {
    if (!src || !bytes) return NULL;
    void *dst = malloc(bytes);
    if (dst) memcpy(dst, src, bytes);
    return dst;
}

void fs_renderer_destroy(FsRenderer *r) {
    if (!r) return;
    free(r->sigma_t);
    free(r->sigma_s);
    free(r->emission);
    free(r->emits);
    free(r->gradient);
    free(r->solid);
    free(r->light_index);
    free(r->lights);
    free(r->light_cdf);
    free(r->light_of_voxel);
    free(r->imp_cdf);
    free(r->near_fire);
    free(r->placement);
    free(r->lamps);
    fs_bvh_destroy(r->bvh);
    free(r->albedo);
    free(r->brick_active);
    free(r->emit_pdf);
    free(r->emit_voxel);
    free(r->emit_cdf);
    free((void *)r->cache_state);
    free(r->cache_value);
    free(r->cache_single);
    free(r->cache_multiple);
    free(r->cache_lin);
    for (int l = 0; l < FS_LAYER_COUNT; ++l) free(r->accum[l]);
    free(r->pixel_samples);
    free(r->pixel_seconds);
    free(r);
}

#define FAIL(...) do { snprintf(err, err_len, __VA_ARGS__); fs_renderer_destroy(r); return NULL; } while (0)

FsRenderer *fs_renderer_create(const FsSceneDesc *sc, const FsCamera *cam, const FsSettings *set, char *err,
                               size_t err_len) {
    FsRenderer *r = (FsRenderer *)calloc(1, sizeof(FsRenderer));
    if (!r) { snprintf(err, err_len, "out of memory"); return NULL; }
    r->s = *set;
    r->cam = *cam;
    int dims[3] = {sc->nx, sc->ny, sc->nz};
    for (int a = 0; a < 3; ++a) {
        if (dims[a] < 1) FAIL("grid dimension %d is %d, must be >= 1", a, dims[a]);
        if (!(sc->spacing[a] > 0) || !isfinite(sc->spacing[a]) || !isfinite(sc->min_corner[a]))
            FAIL("grid spacing and corner must be finite, spacing > 0");
        r->n[a] = dims[a];
        r->lo[a] = sc->min_corner[a];
        r->d[a] = sc->spacing[a];
        r->hi[a] = r->lo[a] + r->d[a] * r->n[a];
        r->inv_d[a] = 1.0 / r->d[a];
    }
    if (!(set->step_m > 0) || !isfinite(set->step_m)) FAIL("step_m must be > 0");
    if (cam->width < 1 || cam->height < 1) FAIL("image size must be at least 1x1");
    if (!(cam->fov_y > 0 && cam->fov_y < 3.1)) FAIL("fov_y must be in (0, 3.1) radians");
    size_t n = (size_t)r->n[0] * r->n[1] * r->n[2];
    r->n_voxels = n;
    r->sigma_t = (float *)copy_array(sc->sigma_t, n * sizeof(float));
    r->sigma_s = (float *)malloc(n * sizeof(float));
    if (!r->sigma_t || !r->sigma_s) FAIL("out of memory for %zu voxels", n);
    for (size_t v = 0; v < n; ++v) {
        float st = r->sigma_t[v] > 0 ? r->sigma_t[v] : 0.0f;
        float ss = sc->sigma_s ? sc->sigma_s[v] : 0.0f;
        if (ss < 0) { ss = 0; r->stats.negative_sigma_s++; } /* FDS extinction < absorption */
        if (ss > st) ss = st; /* albedo at most 1 */
        r->sigma_t[v] = st;
        r->sigma_s[v] = ss;
        r->any_scattering |= ss > 0;
    }
    if (sc->emission) {
        r->emission = (float *)copy_array(sc->emission, 3 * n * sizeof(float));
        if (!r->emission) FAIL("out of memory");
        for (size_t v = 0; v < 3 * n; ++v) if (r->emission[v] < 0) r->emission[v] = 0; /* FDS small negatives */
        if (!(r->emits = (uint8_t *)malloc(n))) FAIL("out of memory");
        for (size_t v = 0; v < n; ++v)
            r->emits[v] = r->emission[3 * v] > 0 || r->emission[3 * v + 1] > 0 || r->emission[3 * v + 2] > 0;
    }
    if (sc->gradient && !(r->gradient = (float *)copy_array(sc->gradient, 3 * n * sizeof(float)))) FAIL("out of memory");
    if (sc->solid) {
        r->solid = (uint8_t *)malloc(n);
        if (!r->solid) FAIL("out of memory");
        for (size_t v = 0; v < n; ++v) {
            r->solid[v] = sc->solid[v] >= 0.5f;
            if (r->solid[v]) {
                r->sigma_t[v] = FS_SIGMA_SOLID; /* opaque for shadow rays; every other walk tests solid first */
                r->sigma_s[v] = 0.0f;
            }
        }
    }
    if (sc->light_index && !(r->light_index = (int32_t *)copy_array(sc->light_index, n * sizeof(int32_t))))
        FAIL("out of memory");
    r->n_lights = sc->n_lights;
    if (sc->n_lights > 0 && !(r->lights = (float *)copy_array(sc->lights, 7 * (size_t)sc->n_lights * sizeof(float))))
        FAIL("out of memory for %d lights", sc->n_lights);
    if (r->n_lights > 0) {
        r->light_cdf = (double *)malloc((size_t)r->n_lights * sizeof(double));
        if (!r->light_cdf) FAIL("out of memory for %d lights", r->n_lights);
        double total = 0.0;
        for (int l = 0; l < r->n_lights; ++l) {
            const float *L = r->lights + 7 * (size_t)l;
            total += 0.2126 * L[3] + 0.7152 * L[4] + 0.0722 * L[5];
            r->light_cdf[l] = total;
        }
        if ((set->light_selection == FS_SELECT_POWER || set->light_selection == FS_SELECT_IMPORTANCE) &&
            !(total > 0))
            FAIL("power-weighted and importance light selection need lights with power > 0");
    }
    r->n_placement = sc->n_placement;
    if (sc->n_placement > 0 &&
        !(r->placement = (float *)copy_array(sc->placement, 3 * (size_t)sc->n_placement * sizeof(float))))
        FAIL("out of memory");
    r->n_lamps = sc->n_lamps;
    if (sc->n_lamps > 0 && !(r->lamps = (FsLamp *)copy_array(sc->lamps, (size_t)sc->n_lamps * sizeof(FsLamp))))
        FAIL("out of memory");
    if (sc->n_triangles < 0 || (sc->n_triangles > 0 && (!sc->triangles || !sc->triangle_albedo)))
        FAIL("triangles need their vertices and albedo");
    if (sc->n_triangles > 0) {
        /* Built before the importance table, whose shadow rays it blocks. */
        for (size_t t = 0; t < 9 * (size_t)sc->n_triangles; ++t)
            if (!isfinite(sc->triangles[t])) FAIL("triangle %zu has a non-finite vertex", t / 9);
        for (size_t t = 0; t < 3 * (size_t)sc->n_triangles; ++t)
            if (!(sc->triangle_albedo[t] >= 0.0f && sc->triangle_albedo[t] <= 1.0f))
                FAIL("triangle %zu has an albedo outside [0, 1]", t / 3);
        r->albedo = (float *)copy_array(sc->triangle_albedo, 3 * (size_t)sc->n_triangles * sizeof(float));
        r->bvh = fs_bvh_build(sc->triangles, sc->n_triangles);
        if (!r->albedo || !r->bvh) FAIL("out of memory for %d triangles", sc->n_triangles);
    }
    r->world = set->background[0] > 0 || set->background[1] > 0 || set->background[2] > 0;
    /* Bricks that hold nothing are skipped by the marcher. */
    for (int a = 0; a < 3; ++a) r->nb[a] = (r->n[a] + FS_BRICK - 1) / FS_BRICK;
    size_t nbricks = (size_t)r->nb[0] * r->nb[1] * r->nb[2];
    r->brick_active = (uint8_t *)calloc(nbricks, 1);
    if (!r->brick_active) FAIL("out of memory");
    for (int i = 0; i < r->n[0]; ++i)
        for (int j = 0; j < r->n[1]; ++j)
            for (int k = 0; k < r->n[2]; ++k) {
                size_t v = vindex(r, i, j, k);
                int active = r->sigma_t[v] > 0 || (r->solid && r->solid[v]);
                if (r->emits) active |= r->emits[v];
                if (active) r->brick_active[((i / FS_BRICK) * r->nb[1] + j / FS_BRICK) * r->nb[2] + k / FS_BRICK] = 1;
            }
    r->stats.total_bricks = nbricks;
    if (set->voxel_cache) {
        r->cache_state = (volatile long *)calloc(n, sizeof(long));
        r->cache_value = (float *)calloc(3 * n, sizeof(float));
        if (!r->cache_state || !r->cache_value) FAIL("out of memory for the voxel cache");
    }
    /* Emitting voxels for next-event estimation, chosen by luminance (Y of linear sRGB). */
    if (r->emission) {
        size_t count = 0;
        for (size_t v = 0; v < n; ++v)
            count += r->emits[v];
        r->emit_pdf = (float *)calloc(n, sizeof(float));
        r->emit_voxel = (size_t *)malloc((count ? count : 1) * sizeof(size_t));
        r->emit_cdf = (double *)malloc((count ? count : 1) * sizeof(double));
        if (!r->emit_pdf || !r->emit_voxel || !r->emit_cdf) FAIL("out of memory");
        double total = 0.0;
        for (size_t v = 0; v < n; ++v) {
            double y = 0.2126 * r->emission[3 * v] + 0.7152 * r->emission[3 * v + 1] + 0.0722 * r->emission[3 * v + 2];
            if (y <= 0) y = r->emission[3 * v] + r->emission[3 * v + 1] + r->emission[3 * v + 2];
            if (y <= 0) continue;
            total += y;
            r->emit_voxel[r->n_emit] = v;
            r->emit_cdf[r->n_emit++] = total;
        }
        double volume = r->d[0] * r->d[1] * r->d[2];
        for (size_t e = 0; e < r->n_emit; ++e) {
            size_t v = r->emit_voxel[e];
            double y = r->emit_cdf[e] - (e ? r->emit_cdf[e - 1] : 0.0);
            r->emit_pdf[v] = (float)(y / (total * volume));
        }
    }
    for (size_t b = 0; b < nbricks; ++b) r->stats.empty_bricks += !r->brick_active[b];
    /* Camera basis: forward, right = forward x up, up = right x forward. */
    for (int a = 0; a < 3; ++a) { r->fwd[a] = cam->forward[a]; r->up[a] = cam->up[a]; }
    normalize3(r->fwd);
    if (dot3(r->fwd, r->fwd) < 0.5) FAIL("camera forward vector is zero");
    cross3(r->fwd, r->up, r->right);
    if (dot3(r->right, r->right) < 1e-12) FAIL("camera up vector is parallel to forward");
    normalize3(r->right);
    cross3(r->right, r->fwd, r->up);
    r->tan_half = tan(0.5 * cam->fov_y);
    size_t npix = 4 * (size_t)cam->width * cam->height;
    for (int l = 0; l < FS_LAYER_COUNT; ++l) {
        if (!(r->accum[l] = (double *)malloc(npix * sizeof(double)))) FAIL("out of memory for the image");
        /* Written here rather than left to calloc's lazy zero pages: the first pass would
         * otherwise pay a page fault (and, with threads, a TLB shootdown) per 4 KiB. */
        memset(r->accum[l], 0, npix * sizeof(double));
    }
    r->pixel_samples = (uint32_t *)calloc(npix / 4, sizeof(uint32_t));
    r->pixel_seconds = (double *)calloc(npix / 4, sizeof(double));
    if (!r->pixel_samples || !r->pixel_seconds) FAIL("out of memory for the image");
    /* Tables the in-scattering samples use: none when nothing scatters light. */
    /* Surfaces are lit by the fire lights whatever the medium settings. */
    const int scatters = r->n_lights > 0 && (r->s.single_scattering || r->s.ms_directions > 0 || r->bvh);
    if (scatters && build_near_fire(r)) FAIL("out of memory for the fire-light neighbourhood map");
    /* The reference mode uses the importance table's per-cell light for its collisions. */
    const int wants_table = (scatters && r->s.light_selection == FS_SELECT_IMPORTANCE) ||
                            (r->s.mode == FS_MODE_REFERENCE && r->n_lights > 0);
    if (wants_table && build_importance(r, err, err_len)) {
        fs_renderer_destroy(r);
        return NULL;
    }
    return r;
}
