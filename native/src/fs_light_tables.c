/* The tables behind light sampling, and the importance mixture that reads them:
 * - the importance mixture (fs_mixture_begin / _pick_light / _light_pmf) and its table per
 *   cell of FS_IMP^3 voxels (fs_build_importance), with which thesis mode picks fire lights
 *   (fs_lights.c, FS_SELECT_IMPORTANCE) and the reference estimator its emitting voxels;
 * - FS_SELECT_POWER's table of the lights' cumulative luminance (fs_build_light_cdf);
 * - the emitting voxels for next-event estimation (fs_build_emitters, fs_nee_pmf,
 *   fs_nee_pick; fs_reference.c);
 * - the voxels near a fire light, where the thesis marcher plays no Russian roulette
 *   (fs_build_near_fire; fs_thesis.c).
 * Built once per renderer (fs_render.c), read-only while it renders.
 * pbrt-v4's analogue: the light samplers (Section 12.6).
 */
#include <stdio.h>

#include "fs_internal.h"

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

void fs_mixture_begin(const FsRenderer *r, const double p[3], FsMixture *c) {
    const FsBlock *b; /* the point's block: its neighbours there without a search */
    fs_voxel_at(&r->grid, p, c->ijk, &b);
    c->n_near = 0;
    c->near_total = 0.0;
    c->cdf = NULL;
    c->cell_total = 0.0;
    if (r->light_of_voxel) {
        /* near part: lights in the 3^3 voxels around p, by power / capped distance^2 (the
         * block's sizes in locals: c's stores below could otherwise alias them) */
        const int n0 = b->n[0], n1 = b->n[1], n2 = b->n[2];
        const int ci = c->ijk[0] - b->offset[0], cj = c->ijk[1] - b->offset[1], ck = c->ijk[2] - b->offset[2];
        const size_t base = b->base;
        int n_near = 0;
        double near_total = 0.0;
        for (int di = -1; di <= 1; ++di)
            for (int dj = -1; dj <= 1; ++dj) {
                const int i = ci + di, j = cj + dj;
                const int in_ij = (unsigned)i < (unsigned)n0 && (unsigned)j < (unsigned)n1;
                const size_t row = in_ij ? base + ((size_t)i * (size_t)n1 + (size_t)j) * (size_t)n2 : 0;
                for (int dk = -1; dk <= 1; ++dk) {
                    const int k = ck + dk;
                    size_t nv;
                    if (in_ij && (unsigned)k < (unsigned)n2) {
                        nv = row + (size_t)k;
                    } else {
                        /* beyond the point's block: another block's cell, or none */
                        int nijk[3] = {c->ijk[0] + di, c->ijk[1] + dj, c->ijk[2] + dk};
                        if (r->grid.n_blocks == 1 || (nv = fs_cell_index(&r->grid, nijk)) == FS_NO_VOXEL) continue;
                    }
                    int l = r->light_of_voxel[nv];
                    if (l < 0) continue;
                    const float *L = r->lights + 7 * (size_t)l;
                    double w[3] = {L[0] - p[0], L[1] - p[1], L[2] - p[2]};
                    double d2 = dot3(w, w), d2_min = L[6] > 0 ? (double)L[6] * L[6] / 3.0 : 1e-12;
                    double wt = fs_luminance(L + 3) / (d2 > d2_min ? d2 : d2_min);
                    if (!(wt > 0)) continue;
                    c->near_id[n_near] = l;
                    c->near_w[n_near++] = wt;
                    near_total += wt;
                }
            }
        c->n_near = n_near;
        c->near_total = near_total;
    }
    if (r->imp_cdf) {
        c->cdf = importance_row_in(r, b, c->ijk);
        c->cell_total = c->cdf[r->n_lights - 1];
    }
    c->share_near = c->near_total > 0 ? FS_IMP_NEAR : 0.0;
    c->share_cell = c->cell_total > 0 ? 1.0 - FS_IMP_POWER - c->share_near : 0.0;
    c->share_power = 1.0 - c->share_near - c->share_cell;
}

/* A light from the near or the cell part (u in [0, share_near + share_cell)). */
int fs_mixture_pick_light(const FsRenderer *r, const FsMixture *c, double u) {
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
double fs_mixture_light_pmf(const FsMixture *c, int l) {
    double pmf = 0.0;
    if (c->share_cell > 0)
        pmf += c->share_cell * ((double)c->cdf[l] - (l ? (double)c->cdf[l - 1] : 0.0)) / c->cell_total;
    for (int m = 0; m < c->n_near; ++m)
        if (c->near_id[m] == l) pmf += c->share_near * c->near_w[m] / c->near_total;
    return pmf;
}

typedef struct { FsRenderer *r; } FsImpJob;

/* One cell's row of the importance table (the cell part above). */
static void importance_cell(void *context, int cell, int thread) {
    (void)thread;
    FsRenderer *r = ((FsImpJob *)context)->r;
    const FsBlock *b = r->grid.blocks; /* the block holding the cell: the last that starts at or before it */
    while (b + 1 < r->grid.blocks + r->grid.n_blocks && b[1].imp_base <= (size_t)cell) ++b;
    const int local = (int)((size_t)cell - b->imp_base);
    int ci = local / (b->ni[1] * b->ni[2]), cj = (local / b->ni[2]) % b->ni[1], ck = local % b->ni[2];
    int c0[3] = {ci * FS_IMP, cj * FS_IMP, ck * FS_IMP};
    double centre[3], h2 = 0.0;
    for (int a = 0; a < 3; ++a) {
        int c1 = c0[a] + FS_IMP < b->n[a] ? c0[a] + FS_IMP : b->n[a];
        centre[a] = b->lo[a] + 0.5 * (c0[a] + c1) * r->grid.d[a];
        double half = 0.5 * (c1 - c0[a]) * r->grid.d[a];
        h2 += half * half;
    }
    float *cdf = r->imp_cdf + (size_t)cell * (size_t)r->n_lights;
    /* A centre in (or on the low faces of) a solid cell has no view that holds for the
     * cell's gas (its lights on the open side are hidden from the cells behind the solid):
     * its row stays empty, which leaves the near and power parts. */
    int ijk[3];
    size_t cv = voxel_at(&r->grid, centre, ijk);
    if (r->grid.solid && r->grid.solid[cv]) {
        memset(cdf, 0, (size_t)r->n_lights * sizeof(float));
        return;
    }
    double total = 0.0;
    for (int l = 0; l < r->n_lights; ++l) {
        const float *L = r->lights + 7 * (size_t)l;
        double w[3] = {L[0] - centre[0], L[1] - centre[1], L[2] - centre[2]};
        double d2 = dot3(w, w), dist = sqrt(d2);
        double tr = 1.0;
        if (dist > 0) {
            for (int a = 0; a < 3; ++a) w[a] /= dist;
            tr = fs_transmittance(r, centre, w, dist);
        }
        total += fs_luminance(L + 3) * tr / (d2 + h2);
        cdf[l] = (float)total;
    }
}

/* near_fire: the voxels within FS_NEAR_FIRE lattice cells (per axis) of a fire light's voxel. */
int fs_build_near_fire(FsRenderer *r) {
    if (!(r->near_fire = (uint8_t *)calloc(r->grid.n_voxels, 1))) return -1;
    for (int l = 0; l < r->n_lights; ++l) {
        size_t v;
        int ijk[3];
        if (!fs_light_voxel(r, l, &v, ijk)) continue;
        for (int i = ijk[0] - FS_NEAR_FIRE; i <= ijk[0] + FS_NEAR_FIRE; ++i)
            for (int j = ijk[1] - FS_NEAR_FIRE; j <= ijk[1] + FS_NEAR_FIRE; ++j)
                for (int k = ijk[2] - FS_NEAR_FIRE; k <= ijk[2] + FS_NEAR_FIRE; ++k) {
                    int nijk[3] = {i, j, k};
                    size_t nv = fs_cell_index(&r->grid, nijk);
                    if (nv != FS_NO_VOXEL) r->near_fire[nv] = 1;
                }
    }
    return 0;
}

int fs_build_importance(FsRenderer *r, char *err, size_t err_len) {
    size_t n = r->grid.n_voxels;
    if (!(r->light_of_voxel = (int32_t *)malloc(n * sizeof(int32_t)))) {
        snprintf(err, err_len, "out of memory for the light importance map");
        return -1;
    }
    for (size_t v = 0; v < n; ++v) r->light_of_voxel[v] = -1;
    for (int l = 0; l < r->n_lights; ++l) {
        size_t v;
        int ijk[3];
        if (fs_light_voxel(r, l, &v, ijk)) r->light_of_voxel[v] = l;
    }
    size_t cells = 0; /* each block's own cells of FS_IMP^3 voxels, one block after the other */
    for (int k = 0; k < r->grid.n_blocks; ++k) {
        FsBlock *b = &r->grid.blocks[k];
        b->imp_base = cells;
        size_t block_cells = 1;
        for (int a = 0; a < 3; ++a) {
            b->ni[a] = (b->n[a] + FS_IMP - 1) / FS_IMP;
            block_cells *= (size_t)b->ni[a];
        }
        cells += block_cells;
    }
    /* BIASED: none; a table too big to keep is left out (the near and power parts remain). */
    if (cells * (size_t)r->n_lights > FS_IMP_MAX_ENTRIES) return 0;
    if (!(r->imp_cdf = (float *)malloc(cells * (size_t)r->n_lights * sizeof(float)))) return 0;
    FsImpJob job = {r};
    int threads = r->s.threads > 0 ? r->s.threads : fs_cpu_count();
    fs_parallel_for((int)cells, threads, importance_cell, &job);
    return 0;
}

/* ---------------------------------------------------------------- light tables */
/* FS_SELECT_POWER's table: the lights' cumulative luminance. */
int fs_build_light_cdf(FsRenderer *r) {
    if (!(r->light_cdf = (double *)malloc((size_t)r->n_lights * sizeof(double)))) return -1;
    double total = 0.0;
    for (int l = 0; l < r->n_lights; ++l) {
        total += fs_luminance(r->lights + 7 * (size_t)l + 3);
        r->light_cdf[l] = total;
    }
    return 0;
}

/* The emitting voxels for next-event estimation (fs_reference.c), by luminance (Y of
 * linear sRGB; the plain sum where Y is not positive): their list, cumulative power, and
 * per voxel the pdf per volume, power / (total power x voxel volume). */
int fs_build_emitters(FsRenderer *r) {
    const size_t n = r->grid.n_voxels;
    if (!r->grid.emission) return 0;
    size_t count = 0;
    for (size_t v = 0; v < n; ++v)
        count += r->grid.emission[3 * v] > 0 || r->grid.emission[3 * v + 1] > 0 || r->grid.emission[3 * v + 2] > 0;
    r->emit_pdf = (float *)calloc(n, sizeof(float));
    r->emit_voxel = (size_t *)malloc((count ? count : 1) * sizeof(size_t));
    r->emit_cdf = (double *)malloc((count ? count : 1) * sizeof(double));
    if (!r->emit_pdf || !r->emit_voxel || !r->emit_cdf) return -1;
    double total = 0.0;
    for (size_t v = 0; v < n; ++v) {
        double y = fs_luminance(r->grid.emission + 3 * v);
        if (y <= 0) y = r->grid.emission[3 * v] + r->grid.emission[3 * v + 1] + r->grid.emission[3 * v + 2];
        if (y <= 0) continue;
        total += y;
        r->emit_voxel[r->n_emit] = v;
        r->emit_cdf[r->n_emit++] = total;
    }
    double volume = r->grid.d[0] * r->grid.d[1] * r->grid.d[2];
    for (size_t e = 0; e < r->n_emit; ++e) {
        size_t v = r->emit_voxel[e];
        double y = r->emit_cdf[e] - (e ? r->emit_cdf[e - 1] : 0.0);
        r->emit_pdf[v] = (float)(y / (total * volume));
    }
    return 0;
}

/* Next-event estimation towards the emitting voxels picks a voxel from the same mixture
 * as the importance light selection (thesis mode): near lights by power / d^2 at the
 * shading point, the cell table, and a share by power over all emitting voxels, which
 * keeps every emitter reachable (also those without a fire light). Without fire lights
 * (no table) it is the power part alone. A point uniform in the voxel follows. */

/* The mixture's probability of emitting voxel v (whose power share is emit_pdf[v] x V). */
double fs_nee_pmf(const FsRenderer *r, const FsMixture *c, size_t v) {
    const double volume = r->grid.d[0] * r->grid.d[1] * r->grid.d[2];
    double pmf = c->share_power * (double)r->emit_pdf[v] * volume;
    if ((c->share_near > 0 || c->share_cell > 0) && r->light_of_voxel[v] >= 0)
        pmf += fs_mixture_light_pmf(c, r->light_of_voxel[v]);
    return pmf;
}

/* Pick an emitting voxel from the mixture; returns (size_t)-1 if the pick has no voxel. */
size_t fs_nee_pick(const FsRenderer *r, const FsMixture *c, double u) {
    if (u >= c->share_near + c->share_cell) {
        double x = (u - c->share_near - c->share_cell) / c->share_power;
        return r->emit_voxel[cdf_search(r->emit_cdf, r->n_emit, x > 1.0 ? 1.0 : x)];
    }
    size_t v;
    int ijk[3];
    return fs_light_voxel(r, fs_mixture_pick_light(r, c, u), &v, ijk) ? v : (size_t)-1;
}
