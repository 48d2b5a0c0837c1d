/* The reference estimator: an unbiased solution of the radiative transfer equation in the
 * same medium (docs/theory.md, "The reference estimator"): a volumetric path tracer with
 * free-flight and guided collision sampling, next-event estimation towards the lamps and
 * the emitting voxels with multiple importance sampling, surfaces as Lambertian vertices,
 * Russian roulette. pbrt-v4's VolPathIntegrator (Section 14.2) is its model.
 */
#include "fs_grid.h"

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
        pmf += fs_mixture_light_pmf(c, r->light_of_voxel[v]);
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
    return fs_light_voxel(r, fs_mixture_pick_light(r, c, u), &v, ijk) ? v : (size_t)-1;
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


void fs_trace_reference(const FsRenderer *r, FsSampler *sp, const double o_in[3], const double d_in[3],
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
    for (int depth = 0;; ++depth) {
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
                fs_lamps_inscatter(r, p, dir, ll, 0.0, n);
                for (int a = 0; a < 3; ++a) next[a] += beta * tint[a] * rho[a] * ll[a];
            }
            if (nee) {
                /* Next-event estimation towards the emitting voxels, as at a volume vertex,
                 * with MIS against the cosine-sampled continuation (power heuristic). */
                fs_mixture_begin(r, p, &origin_nee);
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
            fs_lamps_inscatter(r, p, dir, ll, s->g, NULL);
            for (int a = 0; a < 3; ++a) next[a] += beta * ll[a] * tint[a];
        }
        if (nee) {
            /* Next-event estimation towards the emitting voxels: a voxel by power, a point
             * uniform in it, and the emission along that direction, weighted by MIS
             * against the phase-function direction (power heuristic). */
            fs_mixture_begin(r, p, &origin_nee);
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

