/* The lighting cache's finer cells near the fire (setting cache_refine, docs/theory.md
 * "Finer cells where the light changes fast"): each refined cell is cut into r x r x r
 * sub-cells, which the photons' deposits and the camera's march cross with this small
 * walker. In nearest mode the medium is one value over the cell, so the chords of the
 * sub-cells are exact pieces of the cell's; in trilinear mode they are pieces of the
 * walker's half cells (at R = 2 a sub-cell is a half cell). */
#ifndef FS_CACHE_SUB_H
#define FS_CACHE_SUB_H

#include <float.h>
#include <math.h>

#include "fs_grid.h"

/* per sub-cell while building: the luminance of phi single and multiple, and the odd photons'
 * two. BIASED: a sub-cell takes its cell's colour (the light's colour changes far slower
 * than its brightness inside a cell); half the deposits and memory of RGB sums. */
#define FS_SUB_SUMS 4

typedef struct {
    int s[3], step[3], r;
    double next[3], delta[3]; /* ray parameter of the next sub-cell face per axis, and between faces */
    double t, tb;
} FsSubWalk;

/* The lower corner (m) of the cell a walker segment lies in (in trilinear mode its walk
 * cell is a half cell). */
static inline void fs_seg_cell_lo(const FsGrid *g, const FsSeg *seg, double lo[3]) {
    const int half = g->interpolation == FS_INTERP_TRILINEAR;
    for (int a = 0; a < 3; ++a) lo[a] = seg->b->lo[a] + (half ? seg->c[a] >> 1 : seg->c[a]) * g->d[a];
}

/* The walk of [ta, tb] of the ray o + t dir inside the cell whose lower corner is lo (m),
 * of size d (m), cut r times per axis. */
static inline void fs_sub_begin(const double lo[3], const double d[3], int r, const double o[3], const double dir[3],
                                double ta, double tb, FsSubWalk *w) {
    w->r = r;
    w->t = ta;
    w->tb = tb;
    /* located just after ta, not at ta, which lies on a face of the cell */
    const double t_in = ta + 1e-7 * (tb - ta);
    for (int a = 0; a < 3; ++a) {
        const double h = d[a] / r;
        int s = (int)floor((o[a] + t_in * dir[a] - lo[a]) / h);
        s = s < 0 ? 0 : s > r - 1 ? r - 1 : s;
        w->s[a] = s;
        if (dir[a] > 0.0) {
            w->step[a] = 1;
            w->next[a] = (lo[a] + (s + 1) * h - o[a]) / dir[a];
            w->delta[a] = h / dir[a];
        } else if (dir[a] < 0.0) {
            w->step[a] = -1;
            w->next[a] = (lo[a] + s * h - o[a]) / dir[a];
            w->delta[a] = -h / dir[a];
        } else {
            w->step[a] = 0;
            w->next[a] = DBL_MAX;
            w->delta[a] = DBL_MAX;
        }
    }
}

/* The next piece [*sa, *sb] and its sub-cell (index (s0 r + s1) r + s2); 0 past tb. */
static inline int fs_sub_next(FsSubWalk *w, double *sa, double *sb, int *index) {
    if (w->t >= w->tb) return 0;
    const int a = w->next[0] < w->next[1] ? (w->next[0] < w->next[2] ? 0 : 2) : (w->next[1] < w->next[2] ? 1 : 2);
    double end = w->next[a] < w->tb ? w->next[a] : w->tb;
    if (end < w->t) end = w->t; /* round-off never steps backwards */
    *sa = w->t;
    *sb = end;
    *index = (w->s[0] * w->r + w->s[1]) * w->r + w->s[2];
    w->t = end;
    if (end < w->tb) {
        w->s[a] += w->step[a];
        w->next[a] += w->delta[a];
        if (w->s[a] < 0 || w->s[a] >= w->r) w->t = w->tb; /* round-off at the cell's far face: done */
    }
    return 1;
}

#endif
