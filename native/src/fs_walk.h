/* The one walker of the medium (FsWalk, fs_walk_begin / fs_walk_next).
 *
 * It turns a ray into segments over which
 * the medium is known in closed form, as pbrt-v4's majorant iterators hand out segments
 * with a bound (Section 11.4): an 8^3 brick with nothing in it is one segment of majorant 0
 * (empty space skipped hierarchically, bricks then cells), every other cell one segment
 * whose sigma_t is its bound and its value at once in nearest mode. In trilinear mode the
 * cells walked are half cells (the cells and the interpolation cells between the centres
 * cut each other there), so over every segment the field is one trilinear polynomial:
 * cubic along the ray, its optical depth integrated exactly by Simpson's rule (Eq. M.2 of
 * docs/theory.md). The estimators therefore need no null collisions: transmittance and
 * free flight are exact in both modes (a majorant, the largest of a segment's eight
 * centres, would only be needed for delta tracking). Camera rays, shadow rays, the
 * reference estimator's free flight and the planner's visibility test all use this walker.
 * With several blocks it walks them in the order the ray enters them, and the space
 * before and between them is one segment without a cell each (as an empty brick), so the
 * segments still cover the ray from its start to the last block.
 * 3D-DDA after Amanatides & Woo (1987); the boundary guard (start a hair inside, end a hair
 * short, never step backwards) after NanoVDB's HDDA.
 *
 * Everything here is inline (the step always so: left to the compiler it is split and half
 * called), and the loops that walk are specialised for each case of the grid
 * (FS_GRID_CASES, FS_GRID_DISPATCH), so one dense block without empty bricks walks with
 * nothing of the blocks or bricks compiled in.
 */
#ifndef FS_WALK_H
#define FS_WALK_H

#include "fs_grid.h"

/* ---------------------------------------------------------------- the walker */
/* Per-axis state in scalars, not arrays indexed by the axis, so it stays in registers (an
 * array indexed by the chosen axis costs a store-to-load round trip per cell). Cells are
 * walk cells of the block being walked: its cells, or half cells in trilinear mode
 * (shift 1). */
typedef struct {
    double tx, ty, tz, dx, dy, dz; /* next boundary and spacing along each axis (ray parameter) */
    long sx, sy, sz;               /* signed storage-index strides, 0 along axes the ray does not move on */
    int stx, sty, stz, ix, iy, iz; /* step (+-1, 0) and walk cell */
    unsigned nx, ny, nz;           /* walk cells per axis */
    int shift;                     /* log2 of walk cells per grid cell */
    size_t idx;                    /* storage index of the walk cell's grid cell */
    int in_empty;                  /* the walk cell's brick is empty */
    double t, tend, tlast;         /* where the walk is, where it ends in this block, tend less the end's guard (m) */
    int done;                      /* this block's walk is over */
    const FsBlock *blk;            /* the block walked */
    int block;                     /* its number (-1 before the first), and where the ray entered it: */
    double block_t;                /* the blocks are walked in the order of (block_t, block) */
    double t_first, t_last;        /* the whole walk's span (m) */
} FsWalk;

static inline int fs_brick_empty(const FsBlock *b, int bi, int bj, int bk) {
    return b->empty_bricks && !b->brick_active[((size_t)bi * (size_t)b->nb[1] + (size_t)bj) * (size_t)b->nb[2] +
                                               (size_t)bk];
}

FS_ALWAYS_INLINE void fs_walk_locate(const FsGrid *g, const double o[3], const double dir[3], const int cell[3],
                                     double t_from, FsWalk *w) {
    const FsBlock *b = w->blk;
    const double cell_scale = w->shift ? 0.5 : 1.0; /* walk cell / grid cell, exact */
    /* Each axis spelled out (no arrays of pointers into w), so w stays in registers. */
#define FS_WALK_AXIS(A, TN, DT, IC, STEP)                                                              \
    do {                                                                                               \
        w->IC = cell[A];                                                                               \
        if (w->STEP != 0) {                                                                            \
            double inv = 1.0 / dir[A], dw = g->d[A] * cell_scale;                                      \
            w->DT = dw * fabs(inv);                                                                    \
            w->TN = (b->lo[A] + (cell[A] + (dir[A] > 0)) * dw - o[A]) * inv;                           \
            if (w->TN < t_from) w->TN = t_from; /* round-off: the boundary is never behind the walk */ \
        } else {                                                                                       \
            w->DT = w->TN = DBL_MAX;                                                                   \
        }                                                                                              \
    } while (0)
    FS_WALK_AXIS(0, tx, dx, ix, stx);
    FS_WALK_AXIS(1, ty, dy, iy, sty);
    FS_WALK_AXIS(2, tz, dz, iz, stz);
#undef FS_WALK_AXIS
    const int sh = w->shift;
    w->idx = fs_block_index(b, cell[0] >> sh, cell[1] >> sh, cell[2] >> sh);
    const int bs = FS_BRICK_LOG2 + sh;
    w->in_empty = fs_brick_empty(b, cell[0] >> bs, cell[1] >> bs, cell[2] >> bs);
}

/* The walk of o + t dir through block b over [t0, t1] (inside the block's box, t0 < t1 or
 * nothing). The boundary guard, a hair at either end: the first cell is the one 1e-9 of
 * the span past t0, so a ray starting on a cell face starts in the cell it enters; and a
 * cell entered within 1e-6 of the span of t1 is not entered (the last segment runs on to
 * t1), so a ray that ends on a cell face ends in the cell it leaves. The end's hair is
 * wider: the faces it meets there are those of surfaces on solid cells (obstructions),
 * whose float32 corners are 1e-8 relative off the cell faces computed in double. */
FS_ALWAYS_INLINE void fs_walk_begin_block(const FsGrid *g, const FsBlock *b, const double o[3], const double dir[3],
                                          double t0, double t1, FsWalk *w) {
    w->shift = g->interpolation == FS_INTERP_TRILINEAR ? 1 : 0;
    w->blk = b;
    const int scale = 1 << w->shift;
    w->tlast = t1 - 1e-6 * (t1 - t0);
    double tmid = t0 + 1e-9 * (t1 - t0);
    int cell[3];
    for (int a = 0; a < 3; ++a) {
        int c = (int)floor((o[a] + tmid * dir[a] - b->lo[a]) * g->inv_d[a] * scale);
        int nw = b->n[a] * scale;
        cell[a] = c < 0 ? 0 : c >= nw ? nw - 1 : c;
    }
    w->stx = dir[0] > 0 ? 1 : dir[0] < 0 ? -1 : 0;
    w->sty = dir[1] > 0 ? 1 : dir[1] < 0 ? -1 : 0;
    w->stz = dir[2] > 0 ? 1 : dir[2] < 0 ? -1 : 0;
    w->sx = w->stx * (long)b->n[1] * b->n[2];
    w->sy = w->sty * (long)b->n[2];
    w->sz = w->stz;
    w->nx = (unsigned)(b->n[0] * scale);
    w->ny = (unsigned)(b->n[1] * scale);
    w->nz = (unsigned)(b->n[2] * scale);
    fs_walk_locate(g, o, dir, cell, t0, w);
    w->t = t0;
    w->tend = t1;
    w->done = !(t0 < t1);
}

/* The next block along the ray after block `after` entered at after_t (-1: before the
 * first), in the order of (entry, number) within [t_first, t_last]: its number (-1: none)
 * and its span. Out of line: it runs once per block a ray meets. */
typedef struct {
    int block;
    double ta, tb;
} FsBlockHit;

FS_NOINLINE FsBlockHit fs_next_block(const FsGrid *g, const double o[3], const double dir[3], int after,
                                     double after_t, double t_first, double t_last) {
    FsBlockHit best = {-1, DBL_MAX, DBL_MAX};
    for (int k = 0; k < g->n_blocks; ++k) {
        double ta, tb;
        if (!box_hit(g->blocks[k].lo, g->blocks[k].hi, o, dir, &ta, &tb)) continue;
        if (ta < t_first) ta = t_first;
        if (tb > t_last) tb = t_last;
        if (!(tb > ta)) continue;
        if (ta < after_t || (ta == after_t && k <= after)) continue; /* walked already */
        if (ta < best.ta) best = (FsBlockHit){k, ta, tb};
    }
    return best;
}

/* The walk of o + t dir over [t0, t1] (inside the grid's box, t0 < t1 or nothing): one
 * block's walk, or, with several, the first block's walk is started by fs_walk_next. The
 * first block's walk is begun either way (with several, only to be replaced): one path for
 * the compiler, so the loops specialised for one block keep their state in registers
 * (with a branch here their trilinear walk took 4% more instructions). */
static inline void fs_walk_begin(const FsGrid *g, const double o[3], const double dir[3], double t0, double t1,
                                 FsWalk *w) {
    w->t_first = t0;
    w->t_last = t1;
    w->block = 0;
    w->block_t = t0;
    fs_walk_begin_block(g, &g->blocks[0], o, dir, t0, t1, w);
    if (g->n_blocks > 1) { /* the next call finds the first block the ray enters */
        w->block = -1;
        w->block_t = -DBL_MAX;
        w->t = t0;
        w->in_empty = 0;
        w->done = 1;
    }
}

/* The walk of the next block the ray enters after block `after` (entered at after_t), from
 * where the walk is (t_now) on: *found 0 when none is left, else *start where the ray
 * enters it. Out of line and by value, so the loops that inline the walker carry only a
 * call for it (their walk stays in registers: its address is never taken). */
FS_NOINLINE FsWalk fs_walk_of_next_block(const FsGrid *g, const double o[3], const double dir[3], int after,
                                         double after_t, double t_now, double t_first, double t_last, double *start,
                                         int *found) {
    FsWalk w;
    memset(&w, 0, sizeof(w));
    FsBlockHit h = fs_next_block(g, o, dir, after, after_t, t_first, t_last);
    *found = h.block >= 0;
    if (!*found) return w;
    *start = h.ta > t_now ? h.ta : t_now; /* never backwards */
    w.t_first = t_first;
    w.t_last = t_last;
    w.block = h.block;
    w.block_t = h.ta;
    fs_walk_begin_block(g, &g->blocks[h.block], o, dir, *start, h.tb, &w);
    return w;
}

/* Past the end of a block's walk, with several blocks: the segment without a cell from
 * where the walk is to where the ray enters the next block (none left: 0), and that
 * block's walk begun. The walk cell is then that of the segment after it, as within a
 * block, so a caller may read it before asking for the segment. */
FS_ALWAYS_INLINE int fs_walk_to_next_block(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w,
                                           FsSeg *s) {
    double start = 0.0;
    int found = 0;
    FsWalk next = fs_walk_of_next_block(g, o, dir, w->block, w->block_t, w->t, w->t_first, w->t_last, &start, &found);
    if (!found) return 0;
    s->ta = w->t;
    s->tb = start;
    s->v = FS_NO_VOXEL;
    *w = next;
    return 1;
}

/* Past an empty brick: the segment [t, exit of the brick] with no cell, and the walk moved
 * to the first cell beyond it (the exit axis's cell is set, not looked up, so round-off
 * can never land the walk back in the brick). */
FS_ALWAYS_INLINE void fs_walk_skip_brick(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w,
                                      FsSeg *s) {
    const FsBlock *blk = w->blk;
    const int sh = w->shift, bs = FS_BRICK_LOG2 + sh;
    int cell[3] = {w->ix, w->iy, w->iz}, stp[3] = {w->stx, w->sty, w->stz};
    unsigned nw[3] = {w->nx, w->ny, w->nz};
    double te[3];
    for (int a = 0; a < 3; ++a) {
        if (stp[a] == 0) { te[a] = DBL_MAX; continue; }
        int b = cell[a] >> bs;
        int edge = stp[a] > 0 ? (b + 1) << bs : b << bs; /* walk-cell boundary index */
        if (edge > (int)nw[a]) edge = (int)nw[a];
        te[a] = (blk->lo[a] + edge * (g->d[a] / (1 << sh)) - o[a]) / dir[a];
    }
    int axis = te[0] < te[1] ? (te[0] < te[2] ? 0 : 2) : (te[1] < te[2] ? 1 : 2);
    double exit = te[axis] < w->tlast ? te[axis] : w->tend;
    if (exit < w->t) exit = w->t; /* round-off never steps backwards */
    s->ta = w->t;
    s->tb = exit;
    s->v = FS_NO_VOXEL;
    w->t = exit;
    if (exit >= w->tend) { w->done = 1; return; }
    int b = cell[axis] >> bs;
    int next = stp[axis] > 0 ? (b + 1) << bs : (b << bs) - 1;
    if (next < 0 || next >= (int)nw[axis]) { w->done = 1; return; }
    for (int a = 0; a < 3; ++a) {
        if (a == axis) { cell[a] = next; continue; }
        /* the other axes: where the ray is, kept within the brick it leaves (round-off) */
        int c = (int)floor((o[a] + exit * dir[a] - blk->lo[a]) * g->inv_d[a] * (1 << sh));
        int b0 = (cell[a] >> bs) << bs, b1 = b0 + (1 << bs) - 1;
        if (b1 >= (int)nw[a]) b1 = (int)nw[a] - 1;
        cell[a] = c < b0 ? b0 : c > b1 ? b1 : c;
    }
    fs_walk_locate(g, o, dir, cell, exit, w);
}

/* The next segment, 0 when the ray has left [t0, t1] or the grid. sh is w->shift and skip
 * whether a walk may meet empty space (g->skip_empty: empty bricks, or several blocks):
 * constants where the hot loops are specialised for each case (fs_walk_next below asks),
 * so that what does not apply folds away (one dense block without empty bricks walks as
 * the dense grid always did). */
FS_ALWAYS_INLINE int fs_walk_next_k(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w, FsSeg *s,
                                    const int sh, const int skip) {
    if (w->done) return skip && g->n_blocks > 1 && fs_walk_to_next_block(g, o, dir, w, s);
    if (skip && w->in_empty) {
        fs_walk_skip_brick(g, o, dir, w, s);
        return 1;
    }
    /* Ties go y before x when tx == ty, z before y when ty == tz, as they always did. */
    double tn;
    int axis;
    if (w->tx < w->ty) {
        if (w->tx < w->tz) { tn = w->tx; axis = 0; }
        else { tn = w->tz; axis = 2; }
    } else if (w->ty < w->tz) {
        tn = w->ty; axis = 1;
    } else {
        tn = w->tz; axis = 2;
    }
    /* Never backwards: each axis's next boundary only grows and the walk starts with them
     * at or past its start (fs_walk_locate), so their least, and exit, never fall below t. */
    double exit = tn < w->tlast ? tn : w->tend;
    s->ta = w->t;
    s->tb = exit;
    s->v = w->idx;
    s->c[0] = w->ix;
    s->c[1] = w->iy;
    s->c[2] = w->iz;
    s->b = w->blk;
    w->t = exit;
    if (exit >= w->tend) {
        w->done = 1;
        return 1;
    }
    /* Into the next cell: the grid cell and the brick change only when the walk cell's
     * index crosses theirs. */
    const int bs = FS_BRICK_LOG2 + sh;
#define FS_WALK_STEP(IC, STEP, N, TN, DT, S)                                                   \
    do {                                                                                       \
        int c0 = w->IC, c1 = c0 + w->STEP;                                                     \
        if ((unsigned)c1 >= w->N) { w->done = 1; break; }                                      \
        w->IC = c1;                                                                            \
        if ((c0 >> sh) != (c1 >> sh)) w->idx = (size_t)((long)w->idx + w->S);                 \
        if (skip && (c0 >> bs) != (c1 >> bs)) w->in_empty = fs_brick_empty(w->blk, w->ix >> bs, w->iy >> bs, w->iz >> bs); \
        w->TN += w->DT;                                                                        \
    } while (0)
    if (axis == 0) FS_WALK_STEP(ix, stx, nx, tx, dx, sx);
    else if (axis == 1) FS_WALK_STEP(iy, sty, ny, ty, dy, sy);
    else FS_WALK_STEP(iz, stz, nz, tz, dz, sz);
#undef FS_WALK_STEP
    return 1;
}

FS_ALWAYS_INLINE int fs_walk_next(const FsGrid *g, const double o[3], const double dir[3], FsWalk *w, FsSeg *s) {
    return w->shift ? fs_walk_next_k(g, o, dir, w, s, 1, 1) : fs_walk_next_k(g, o, dir, w, s, 0, 1);
}

/* Four out-of-line copies NAME_00 .. NAME_11 of the inline void function NAME_k, one for each
 * case of the grid (sh, skip: skip_empty, empty bricks or several blocks), and the call of
 * the right one. */
#define FS_UNPAREN(...) __VA_ARGS__
#define FS_GRID_CASES(NAME, PARAMS, ARGS)                                               \
    FS_NOINLINE void NAME##_00 PARAMS { NAME##_k(FS_UNPAREN ARGS, 0, 0); }              \
    FS_NOINLINE void NAME##_01 PARAMS { NAME##_k(FS_UNPAREN ARGS, 0, 1); }              \
    FS_NOINLINE void NAME##_10 PARAMS { NAME##_k(FS_UNPAREN ARGS, 1, 0); }              \
    FS_NOINLINE void NAME##_11 PARAMS { NAME##_k(FS_UNPAREN ARGS, 1, 1); }
#define FS_GRID_CALL(g, NAME, ARGS)                                                     \
    ((g)->interpolation == FS_INTERP_TRILINEAR ? ((g)->skip_empty ? NAME##_11 ARGS : NAME##_10 ARGS) \
                                               : ((g)->skip_empty ? NAME##_01 ARGS : NAME##_00 ARGS))

/* Calls F(..., sh, skip) with both as constants, for the grid's case. */
#define FS_GRID_DISPATCH(g, F, ...)                                                          \
    ((g)->interpolation == FS_INTERP_TRILINEAR ? ((g)->skip_empty ? F(__VA_ARGS__, 1, 1) : F(__VA_ARGS__, 1, 0)) \
                                               : ((g)->skip_empty ? F(__VA_ARGS__, 0, 1) : F(__VA_ARGS__, 0, 0)))
#endif
