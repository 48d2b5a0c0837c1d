/* Light sources and light sampling: lamps (point, spot, sun, area), fire lights (each
 * lit voxel of the fire as a light, Shin 2013 Section 3.3), their placement in the voxel,
 * the light selection strategies (Section 3.3.2-3.3.3 and beyond the thesis: power and
 * importance), the importance mixture and its table, and the voxel cache (Section 4.1.1).
 * pbrt-v4's analogue: lights/ and the light samplers (Section 12.6).
 */
#include <stdio.h>

#include "fs_internal.h"

/* Light from lamps scattered at p towards -dir (without sigma_s), or reflected by a
 * surface with the normal `normal` (without the albedo; NULL in the medium). */
void fs_lamps_inscatter(const FsRenderer *r, const double p[3], const double dir[3], double out[3], double g,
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
        double tr = fs_transmittance(r, p, wi, dist);
        if (tr <= 0.0) continue;
        for (int a = 0; a < 3; ++a) out[a] += ph * tr * scale * lamp->rgb[a];
    }
}

/* The voxel of fire light l: 1 and *v (and its lattice ijk) when the light lies in the
 * grid (in one of its blocks). */
int fs_light_voxel(const FsRenderer *r, int l, size_t *v, int ijk[3]) {
    const float *L = r->lights + 7 * (size_t)l;
    double p[3] = {L[0], L[1], L[2]};
    for (int a = 0; a < 3; ++a)
        if (!(p[a] >= r->grid.lo[a] && p[a] <= r->grid.hi[a])) return 0;
    *v = fs_voxel_in_block(&r->grid, p, ijk);
    return *v != FS_NO_VOXEL;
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
        vlo[a] = r->grid.lo[a] + lijk[a] * r->grid.d[a];
        vhi[a] = vlo[a] + r->grid.d[a];
    }
    if (!box_hit(vlo, vhi, p, w, &ta, &tb)) return 0.0;
    if (ta < 0) ta = 0;
    if (!(tb > ta)) return 0.0;
    *pdf_point = (tb * tb * tb - ta * ta * ta) / 3.0 / (r->grid.d[0] * r->grid.d[1] * r->grid.d[2]);
    *chord = tb - ta;
    double t_surf = surface_distance(r, p, w, NULL);
    if (tb > t_surf) tb = t_surf; /* a surface cuts the chord, or hides it */
    if (!(tb > ta)) return 0.0;
    double T = ta > 0 ? fs_transmittance_grid(r, p, w, ta) : 1.0;
    return T * transmittance_integral(r->grid.sigma_t[lv], tb - ta);
}

/* p lies within one voxel of voxel lijk's box on every axis (the true distance: a
 * point outside the grid is not near an edge voxel however voxel_at clamps it). */
static inline int near_voxel(const FsRenderer *r, const int lijk[3], const double p[3]) {
    for (int a = 0; a < 3; ++a) {
        double lo = r->grid.lo[a] + lijk[a] * r->grid.d[a], hi = lo + r->grid.d[a];
        if (p[a] < lo - r->grid.d[a] || p[a] > hi + r->grid.d[a]) return 0;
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
        if (fs_light_voxel(r, index, &lv, lijk)) {
            voxel_at(&r->grid, p, here);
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
                            w[a] = r->grid.lo[a] + (lijk[a] + fs_rng_float(&sp->rng)) * r->grid.d[a] - p[a];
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
                double scale = weight * acc / (r->grid.d[0] * r->grid.d[1] * r->grid.d[2]);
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
                    double lo = r->grid.lo[a] + lijk[a] * r->grid.d[a], hi = lo + r->grid.d[a];
                    if (w[a] > 0) s = fmin(s, (hi - p[a]) / w[a]);
                    else if (w[a] < 0) s = fmin(s, (lo - p[a]) / w[a]);
                }
                if (!(s > 0 && s < INFINITY)) return;
                /* the voxel's light leaving it along w: Eq. M.3 per unit j with the voxel's
                 * own extinction. BIASED in trilinear mode: the fire light is its voxel
                 * (the thesis's light model), so its own extinction stays the cell's. */
                double line = transmittance_integral(r->grid.sigma_t[lv], s);
                double scale = weight * 4.0 * FS_PI * response(g, dir, normal, w) * line /
                               (r->grid.d[0] * r->grid.d[1] * r->grid.d[2]);
                for (int a = 0; a < 3; ++a) out[a] += scale * L[3 + a];
                return;
            }
            for (int a = 0; a < 3; ++a) y[a] = r->grid.lo[a] + (lijk[a] + fs_rng_float(&sp->rng)) * r->grid.d[a];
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
        for (int a = 0; a < 3; ++a) y[a] += r->placement[3 * m + a] * r->grid.d[a];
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
    double tr = fs_transmittance(r, p, wi, dist);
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

/* Thesis mode: a fire light for the sample at p, with its probability; the power part
 * picks among all lights by power. */
static int select_importance(const FsRenderer *r, const double p[3], float u, double *pmf_out) {
    FsMixture c;
    fs_mixture_begin(r, p, &c);
    int l;
    if (u < c.share_near + c.share_cell) {
        l = fs_mixture_pick_light(r, &c, u);
    } else {
        double v = (u - c.share_near - c.share_cell) / c.share_power;
        l = (int)cdf_search(r->light_cdf, (size_t)r->n_lights, v > 1.0 ? 1.0 : v);
    }
    double power_total = r->light_cdf[r->n_lights - 1];
    *pmf_out = c.share_power * (r->light_cdf[l] - (l ? r->light_cdf[l - 1] : 0.0)) / power_total +
               fs_mixture_light_pmf(&c, l);
    return l;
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

/* In-scattered light at p from fire lights and lamps, without sigma_s (Eq. 3.5's inner
 * integral), with phase asymmetry g. */
void fs_inscatter_direct(const FsRenderer *r, FsSampler *sp, size_t v, const double p[3], const double dir[3],
                             double g, int selection, const double *normal, double out[3]) {
    out[0] = out[1] = out[2] = 0.0;
    if (r->n_lights > 0) {
        double scale = r->s.light_scale;
        if (selection == FS_SELECT_ALL) {
            for (int l = 0; l < r->n_lights && !fs_cancelled(r); ++l) fire_light(r, sp, l, p, dir, out, scale, g, normal);
        } else if (selection == FS_SELECT_INDEX_GRID) {
            /* BIASED: one light per voxel (closest, Section 3.3.2, or strongest, Algorithm 6). */
            int l = r->light_index ? r->light_index[v] : -1;
            if (l >= 0 && l < r->n_lights) fire_light(r, sp, l, p, dir, out, scale, g, normal);
        } else if (selection == FS_SELECT_IMPORTANCE && r->light_of_voxel) {
            int k = r->s.lights_per_step > 0 ? r->s.lights_per_step : 1;
            for (int c = 0; c < k && !fs_cancelled(r); ++c) {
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
            for (int c = 0; c < k && !fs_cancelled(r); ++c) {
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
            for (int c = 0; c < k && !fs_cancelled(r); ++c) {
                int l = fs_select_light(sp->light_counter++, sp->light_rotation, r->n_lights);
                fire_light(r, sp, l, p, dir, out, w, g, normal);
            }
        }
    }
    if (r->n_lamps > 0) fs_lamps_inscatter(r, p, dir, out, g, normal);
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
    /* Emitting voxels for next-event estimation, chosen by luminance (Y of linear sRGB). */
    if (!r->grid.emission) return 0;
    {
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


