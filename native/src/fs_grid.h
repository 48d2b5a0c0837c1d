/* The voxel walkers of the core (inline: the hot loops of every estimator). */
#ifndef FS_GRID_H
#define FS_GRID_H

#include "fs_internal.h"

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

static inline void dda_begin(const FsRenderer *r, const double o[3], const double dir[3], double t0, double t1, FsDda *w) {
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

#endif
