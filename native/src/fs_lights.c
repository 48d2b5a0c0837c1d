/* Light sources and the choice among them: lamps (point, spot, sun, area), fire lights
 * (each lit voxel of the fire as a light, Shin 2013 Section 3.3), their placement in the
 * voxel, and the light selection strategies (Section 3.3.2-3.3.3 and beyond the thesis:
 * power and importance), which together give the direct in-scattered light at a point
 * (fs_inscatter_direct). The importance mixture and the tables behind the selection (per
 * cell, by power, the emitting voxels for next-event estimation) are in fs_light_tables.c.
 * pbrt-v4's analogue: lights/ and the light samplers (Section 12.6).
 */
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

/* Thesis mode: a fire light for the sample at p, with its probability, from the importance
 * mixture (fs_light_tables.c); the power part picks among all lights by power. */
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
