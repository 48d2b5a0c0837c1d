/* The reference estimator: an unbiased solution of the radiative transfer equation in the
 * same medium (docs/theory.md, "The reference estimator", Eqs. R.1-R.7), a volumetric path
 * tracer after pbrt-v4's VolPathIntegrator (Pharr, Jakob & Humphreys, PBR 4th ed., Section
 * 14.2) in three parts:
 * - collision sampling (sample_collision, pbrt's SampleT_maj): one walk of the grid's
 *   walker along a path segment gives the emission reaching its start (Eq. R.2), the
 *   next-event pdf of its direction for MIS (Eq. R.6), and where the path collides: free
 *   flight (Eq. R.3) mixed with a guided density (Eq. R.4), weighted by Eq. R.5;
 * - light sampling (sample_light, pbrt's SampleLd): next-event estimation towards the
 *   lamps and the emitting cells, weighted by the power heuristic (Eqs. R.6, R.7);
 * - the path (fs_trace_reference): vertices in the medium (phase-function continuation),
 *   on surfaces (Lambertian, Eq. S.5), Russian roulette on weak paths;
 * - in mode "cache_unbiased", the lighting cache as a control variate (Eq. C.4): each
 *   segment adds the cache's in-scattering integrated along it and subtracts the cache's
 *   value where the segment collides, which has mean zero, so the mean stays the
 *   reference's while the scattered light's noise is only the cache's error's.
 * In trilinear mode every part stays unbiased: the optical depth is exact (Eq. M.2), free
 * flight is sampled by inverting it exactly, and emission along a segment by one sample of
 * Eq. M.3.
 */
#include "fs_internal.h"

/* Mode "cache_unbiased": the share of paths that go on correcting the cache past their
 * second collision (their weight 1 / share). Less: cheaper samples with more noise. */
#define FS_CV_CONTINUE 0.5

/* The random number trilinear mode's emission estimate uses (none in nearest mode, whose
 * integral is exact, so its random streams stay those of before). */
static inline double emission_u(const FsGrid *g, FsSampler *sp) {
    return g->interpolation == FS_INTERP_TRILINEAR ? fs_rng_float(&sp->rng) : 0.0;
}

/* Emission seen from o along dir without further scattering (Eq. R.2 along the whole ray,
 * unbiased), and the solid-angle pdf with which next-event estimation picks dir (Eq. R.6):
 * for emitting cells crossed at distances [ta, tb], the sum of pdf_volume(v) (tb^3 - ta^3) / 3
 * (a point uniform in a cell chosen by power, seen from o). Emission stops at a solid or a
 * surface; the pdf runs on to the grid's edge. */
FS_ALWAYS_INLINE void emission_line_k(const FsRenderer *r, FsSampler *sp, const FsMixture *c, const double o[3],
                                      const double dir[3], double e[3], double *pdf,
                                      const int sh, const int skip) {
    const FsGrid *g = &r->grid;
    e[0] = e[1] = e[2] = 0.0;
    *pdf = 0.0;
    double t0, t1;
    if (!box_hit(g->lo, g->hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 <= t0) return;
    const double t_surf = r->bvh ? surface_distance(r, o, dir, NULL) : DBL_MAX;
    const double volume = g->d[0] * g->d[1] * g->d[2];
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    double T = 1.0;
    int blocked = t_surf <= t0;
    while (fs_walk_next_k(g, o, dir, &w, &seg, sh, skip)) {
        const size_t v = seg.v;
        const double ta = seg.ta, tb = seg.tb;
        if (v != FS_NO_VOXEL) {
            if (fs_cell_solid(g, seg.v)) blocked = 1;
            if (r->emit_pdf[v] > 0) *pdf += fs_nee_pmf(r, c, v) / volume * (tb * tb * tb - ta * ta * ta) / 3.0;
            const double tau = blocked ? 0.0 : fs_segment_tau(g, &seg, o, dir, ta, tb - ta);
            if (!blocked && g->emits[v]) {
                double tb_seen = tb < t_surf ? tb : t_surf; /* up to the surface */
                double es[3];
                fs_segment_emission(g, &seg, o, dir, ta, tb_seen - ta,
                                    tb_seen < tb ? fs_segment_tau(g, &seg, o, dir, ta, tb_seen - ta) : tau,
                                    emission_u(g, sp), T, es);
                for (int a = 0; a < 3; ++a) e[a] += es[a];
            }
            if (!blocked) T *= exp(-tau);
        }
        if (tb >= t_surf) blocked = 1;
    }
}

FS_GRID_CASES(emission_line, (const FsRenderer *r, FsSampler *sp, const FsMixture *c, const double o[3],
                          const double dir[3], double e[3], double *pdf), (r, sp, c, o, dir, e, pdf))

static void emission_line(const FsRenderer *r, FsSampler *sp, const FsMixture *c, const double o[3],
                          const double dir[3], double e[3], double *pdf) {
    FS_GRID_CALL(&r->grid, emission_line, (r, sp, c, o, dir, e, pdf));
}

/* ---------------------------------------------------------------- collision sampling */
/* What one path segment's walk gives (sample_collision). */
typedef struct {
    double e[3];            /* emission reaching the segment's start, before the MIS weight */
    double nee_pdf;         /* next-event pdf of the segment's direction (when MIS is on) */
    double T;               /* transmittance to the end of the walk (0 past a solid or surface) */
    double T_surf;          /* transmittance to the surface, once reached (< 0: not reached in the grid) */
    int blocked;            /* a solid or the surface ends the segment */
    int collided;           /* the path collides in the medium at tc ... */
    double tc;
    size_t vc;               /* the cell of the collision */
    double collision_weight; /* ... with weight T sigma_s / pdf (Eq. R.5) */
    double escape_share;     /* share of the guided sampling, which never escapes */
    double light_mean;       /* the table's light where the segment scatters, averaged over
                              * where it scatters (sigma_s T; 0 without a table) */
} FsFlight;

/* Where within recorded segment g the optical depth from its start reaches x (0 <= x <=
 * g->tau): x / sigma_t in nearest mode; in trilinear mode the root of the cubic
 * tau(s) = x by Newton's method kept inside a shrinking bracket (tau is increasing, its
 * derivative sigma_t >= 0), to round-off. */
static double invert_tau(const FsGrid *g, const FsSegment *sg, const double o[3], const double dir[3], double x) {
    if (g->interpolation != FS_INTERP_TRILINEAR) return x / sg->st;
    double lo = 0.0, hi = sg->len, s = sg->st > 0 ? x / sg->st : 0.5 * sg->len;
    for (int it = 0; it < 60; ++it) {
        if (!(s > lo && s < hi)) s = 0.5 * (lo + hi);
        double f = fs_segment_tau(g, &sg->seg, o, dir, sg->ta, s) - x;
        if (f > 0) hi = s;
        else lo = s;
        if (hi - lo <= 1e-12 * sg->len) break;
        double df = fs_seg_value(g, g->sigma_t, 1, 0, &sg->seg, o, dir, sg->ta + s);
        s = df > 0 ? s - f / df : 0.5 * (lo + hi);
    }
    return 0.5 * (lo + hi);
}

/* One walk along o + t dir up to the first surface at t_surf: the emission reaching o,
 * and a collision (or none), Eqs. R.2-R.5. */
FS_ALWAYS_INLINE void sample_collision_k(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3],
                                         double t_surf, int mis, const FsMixture *origin_nee, FsFlight *f,
                                         const int sh, const int skip) {
    const FsGrid *g = &r->grid;
    const FsSettings *s = &r->s;
    memset(f, 0, sizeof(*f));
    f->T = 1.0;
    f->T_surf = -1.0;
    double t0, t1;
    if (!(box_hit(g->lo, g->hi, o, dir, &t0, &t1) && t1 > (t0 > 0 ? t0 : 0))) return;
    if (t0 < 0) t0 = 0;
    const double volume = g->d[0] * g->d[1] * g->d[2];
    const int nearest = g->interpolation != FS_INTERP_TRILINEAR;
    const double t_hide = t_surf - 1e-6 * (t1 - t0); /* fs_walk_begin's end guard, at the surface */
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    double T = 1.0, guided_total = 0.0, scatter_total = 0.0;
    size_t n_seg = 0;
    int blocked = 0, overflow = 0;
    while (fs_walk_next_k(g, o, dir, &w, &seg, sh, skip)) {
        const size_t v = seg.v;
        const double ta = seg.ta, tb = seg.tb;
        if (mis && v != FS_NO_VOXEL && r->emit_pdf[v] > 0)
            f->nee_pdf += fs_nee_pmf(r, origin_nee, v) / volume * (tb * tb * tb - ta * ta * ta) / 3.0;
        if (!blocked && v != FS_NO_VOXEL && fs_cell_solid(g, v)) {
            /* A solid entered at the surface (within the walker's end guard: a surface on
             * the solid's face) is behind it: the path reaches the surface. */
            if (ta >= t_hide) f->T_surf = T;
            blocked = 1;
            if (!mis) break;
            T = 0.0;
            continue;
        }
        double len = tb - ta;
        /* The segment reaches the surface: the medium up to it only (the NEE pdf above
         * runs on, as that sampling does not know about occluders). */
        const int reaches_surface = !blocked && tb >= t_surf;
        if (reaches_surface) len = t_surf > ta ? t_surf - ta : 0.0;
        if (T > 0.0 && v != FS_NO_VOXEL) {
            const double tau = fs_segment_tau(g, &seg, o, dir, ta, len);
            if (s->emission && g->emission && g->emits[v]) {
                /* Eq. R.2: the integral of T j over the segment (exact, or one sample of it) */
                double es[3];
                fs_segment_emission(g, &seg, o, dir, ta, len, tau, emission_u(g, sp), T, es);
                for (int a = 0; a < 3; ++a) f->e[a] += es[a];
            }
            if (tau > 0 && !(reaches_surface && len <= 0.0)) { /* nothing to collide with past it */
                if (n_seg < sp->max_segments) {
                    FsSegment *sg = &sp->segments[n_seg++];
                    sg->ta = ta;
                    sg->len = len;
                    sg->seg = seg;
                    sg->tau = tau;
                    sg->st = nearest ? (double)g->sigma_t[v] : tau / len; /* the mean in trilinear mode */
                    double ss = nearest ? g->sigma_s[v]
                                        : fs_seg_value(g, g->sigma_s, 1, 0, &seg, o, dir, ta + 0.5 * len);
                    sg->ss = ss > 0 ? ss : 0.0;
                    sg->T_in = T;
                    sg->light = 0.0;
                    if (r->imp_cdf && sg->ss > 0) {
                        int ijk[3];
                        const FsBlock *b = fs_cell_coords(g, v, ijk);
                        sg->light = importance_row_in(r, b, ijk)[r->n_lights - 1];
                    }
                    /* (no table, no light: the guided part has nothing to go by) */
                    const double T_integral = r->imp_cdf ? transmittance_integral(sg->st, len) : 0.0;
                    sg->weight = sg->light > 0 ? sg->light * sg->ss * T * T_integral : 0.0;
                    guided_total += sg->weight;
                    scatter_total += sg->ss * T * T_integral;
                } else {
                    overflow = 1;
                }
            }
            T *= exp(-tau);
            if (T < FS_T_MIN) T = 0.0; /* the optical-depth cut-off, FS_TAU_MAX */
        }
        if (reaches_surface) {
            f->T_surf = T;
            blocked = 1; /* what lies behind the surface is hidden */
            T = 0.0;
            if (!mis) break;
        }
        if (T == 0.0 && !mis) break; /* no collision or emission can follow */
    }
    f->T = T;
    f->blocked = blocked;
    /* Where the path scatters next. Beyond plain free flight (density sigma_t T, Eq. R.3), a
     * guided part samples sigma_s T L~ (Eq. R.4), with L~ the importance table's estimate
     * of the light arriving in each cell, so collisions go where light is scattered
     * towards the camera: behind thick smoke next to a flame free flight almost never
     * lands, and the rare path that did carried the whole flame's light. Half the paths
     * each way; the mixture's density sets the weight (Eq. R.5). */
    f->light_mean = scatter_total > 0 ? guided_total / scatter_total : 0.0;
    if (overflow) guided_total = 0.0;
    const double share_guided = guided_total > 0 ? 0.5 : 0.0;
    f->escape_share = share_guided;
    double u = fs_rng_float(&sp->rng);
    const int guided = u < share_guided;
    size_t k = 0;
    double t_local = 0.0;
    if (guided) {
        /* Eq. R.4: a segment by its share of the guided integral, then t by exp(-st s) within it
         * (the segment's own extinction, or its mean in trilinear mode) */
        double target = fs_rng_float(&sp->rng) * guided_total, acc = 0.0;
        for (k = 0; k + 1 < n_seg; ++k) {
            acc += sp->segments[k].weight;
            if (acc > target) break;
        }
        const FsSegment *sg = &sp->segments[k];
        double x = fs_rng_float(&sp->rng), tau = sg->st * sg->len;
        t_local = -log1p(-x * -expm1(-tau)) / sg->st;
        if (t_local > sg->len) t_local = sg->len;
        f->collided = sg->light * sg->ss > 0;
    } else {
        /* Eq. R.3, free flight: the optical depth -log(1 - u) along the recorded segments */
        double tau_target = -log(1.0 - (double)fs_rng_float(&sp->rng));
        for (k = 0; k < n_seg; ++k) {
            double tau = sp->segments[k].tau;
            if (tau >= tau_target) {
                t_local = invert_tau(g, &sp->segments[k], o, dir, tau_target);
                f->collided = 1;
                break;
            }
            tau_target -= tau;
        }
    }
    if (f->collided) {
        const FsSegment *sg = &sp->segments[k];
        double Tc, st_c, ss_c, T_guide;
        if (nearest) {
            Tc = T_guide = sg->T_in * exp(-sg->st * t_local);
            st_c = sg->st;
            ss_c = sg->ss;
        } else {
            Tc = sg->T_in * exp(-fs_segment_tau(g, &sg->seg, o, dir, sg->ta, t_local));
            T_guide = sg->T_in * exp(-sg->st * t_local);
            st_c = fs_seg_value(g, g->sigma_t, 1, 0, &sg->seg, o, dir, sg->ta + t_local);
            ss_c = fs_seg_value(g, g->sigma_s, 1, 0, &sg->seg, o, dir, sg->ta + t_local);
        }
        double pdf = (1.0 - share_guided) * st_c * Tc;
        if (share_guided > 0) pdf += share_guided * sg->light * sg->ss * T_guide / guided_total;
        f->collision_weight = pdf > 0 ? Tc * ss_c / pdf : 0.0; /* Eq. R.5 */
        f->tc = sg->ta + t_local;
        f->vc = sg->seg.v;
    }
}

FS_GRID_CASES(sample_collision, (const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3],
                             double t_surf, int mis, const FsMixture *origin_nee, FsFlight *f),
              (r, sp, o, dir, t_surf, mis, origin_nee, f))

static void sample_collision(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3],
                             double t_surf, int mis, const FsMixture *origin_nee, FsFlight *f) {
    FS_GRID_CALL(&r->grid, sample_collision, (r, sp, o, dir, t_surf, mis, origin_nee, f));
}

/* ---------------------------------------------------------------- light sampling */
/* Next-event estimation at a path vertex p (the light arriving there that the path sends
 * on towards -dir): the lamps with their shadow rays, and one emitting cell picked from
 * the mixture, a point uniform in it and the emission along that direction, weighted by
 * the power heuristic against the continuation (Eqs. R.6, R.7). In the medium (normal
 * NULL) the response is the phase function; on a surface the Lambertian cos / pi times
 * the albedo rho. Adds beta x tint x the estimate to next; *mix becomes p's mixture. */
static void sample_light(const FsRenderer *r, FsSampler *sp, const double p[3], const double dir[3],
                         const double *normal, const float *rho, double beta, const double tint[3], int nee,
                         FsMixture *mix, double next[3]) {
    const FsGrid *g = &r->grid;
    const double gph = normal ? 0.0 : r->s.g;
    if (r->n_lamps > 0) {
        /* Next-event estimation towards the lamps (delta lights cannot be hit). */
        double ll[3] = {0, 0, 0};
        fs_lamps_inscatter(r, p, dir, ll, gph, normal);
        for (int a = 0; a < 3; ++a) next[a] += normal ? beta * tint[a] * rho[a] * ll[a] : beta * ll[a] * tint[a];
    }
    if (!nee) return;
    fs_mixture_begin(r, p, mix);
    size_t ev = fs_nee_pick(r, mix, fs_rng_float(&sp->rng));
    /* A pick of a light outside the grid or of a cell that does not emit adds nothing; the
     * directions' pdf counts emitting cells only, so it stays exact. */
    if (ev == (size_t)-1 || !(r->emit_pdf[ev] > 0)) return;
    int ijk[3];
    fs_cell_coords(g, ev, ijk);
    double wi[3];
    for (int a = 0; a < 3; ++a) {
        double y = g->lo[a] + (ijk[a] + fs_rng_float(&sp->rng)) * g->d[a];
        wi[a] = y - p[a];
    }
    double dist = sqrt(dot3(wi, wi));
    if (!(dist > 1e-9)) return;
    for (int a = 0; a < 3; ++a) wi[a] /= dist;
    double f = response(gph, dir, normal, wi); /* phase function, or cos / pi */
    if (!(f > 0.0)) return;
    double le[3], pdf;
    emission_line(r, sp, mix, p, wi, le, &pdf);
    if (!(pdf > 0)) return;
    double wgt = beta * f * power_heuristic(pdf, f) / pdf; /* Eq. R.7, the next-event side */
    for (int a = 0; a < 3; ++a) next[a] += normal ? wgt * tint[a] * rho[a] * le[a] : wgt * le[a] * tint[a];
}

/* ---------------------------------------------------------------- the path */
/* The importance table's estimate of the fire's light arriving in the cell holding p (its
 * row's total: power x transmittance / distance^2 from the cell's centre; 0 without a table). */
static double light_estimate_at(const FsRenderer *r, const double p[3]) {
    if (!r->imp_cdf) return 0.0;
    int ijk[3];
    const FsBlock *b;
    fs_voxel_at(&r->grid, p, ijk, &b);
    return importance_row_in(r, b, ijk)[r->n_lights - 1];
}

/* Russian roulette on a weak path at p (unbiased: a survivor's weight is divided by its
 * chance). A path is weak when its weight is below FS_RR_BETA, and it survives with beta /
 * FS_RR_BETA, unless the table says its weight times the light at p, against the light where the
 * camera ray scattered (light_camera), is worth more: then it survives with that ratio over
 * FS_RR_LIGHT (surely from FS_RR_LIGHT up). So a path from a camera in thick smoke that
 * reaches the flame's bright neighbourhood is not killed there, where the rare survivor
 * carried the light of many and made the view's fireflies (after Vorba & Krivanek 2016,
 * adjoint-driven roulette, with the table as the estimate of the adjoint). Returns 0 when
 * the path ends; a path the light does not raise keeps the plain rule's random numbers. */
static int roulette_survives(const FsRenderer *r, FsSampler *sp, const double p[3], double *beta,
                             double light_camera) {
    if (*beta >= FS_RR_BETA) return 1;
    const double by_light =
        light_camera > 0.0 ? *beta * light_estimate_at(r, p) / (FS_RR_LIGHT * light_camera) : 0.0;
    if (by_light > *beta / FS_RR_BETA) {
        if (by_light >= 1.0) return 1;
        if (fs_rng_float(&sp->rng) >= by_light) return 0;
        *beta /= by_light;
        return 1;
    }
    if (fs_rng_float(&sp->rng) * FS_RR_BETA >= *beta) return 0;
    *beta = FS_RR_BETA;
    return 1;
}

/* Eq. R.1, one path from the camera: each segment's emission, then a collision (light
 * sampling there and a phase-sampled continuation), a surface vertex, or escape. */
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
    const int cv = s->mode == FS_MODE_CACHE_UNBIASED && r->cache_lin != NULL;
    double light_camera = 0.0; /* the table's light where the camera ray scattered (roulette_survives) */
    FsMixture origin_nee; /* the NEE mixture at this segment's origin (the last scattering point) */
    memset(&origin_nee, 0, sizeof(origin_nee));
    for (int depth = 0; !fs_cancelled(r); ++depth) {
        double *layer = depth == 0 ? out->emission : surface_path ? out->surface : depth == 1 ? out->single
                                                                                            : out->multiple;
        /* The first surface along the segment: the medium counts only up to it. */
        int tri = -1;
        const double t_surf = r->bvh ? surface_distance(r, o, dir, &tri) : DBL_MAX;
        /* Emission along a scattered segment is one of two ways of reaching the emitters;
         * next-event estimation is the other, so this one is weighted by MIS and needs the
         * NEE pdf of its direction, summed over the whole ray (Eq. R.7). */
        const int mis = nee && phase_pdf >= 0.0;
        FsFlight f;
        sample_collision(r, sp, o, dir, t_surf, mis, &origin_nee, &f);
        double weight = mis ? power_heuristic(phase_pdf, f.nee_pdf) : 1.0;
        for (int a = 0; a < 3; ++a) layer[a] += beta * weight * f.e[a] * tint[a];
        /* The orders the in-scattered light along this segment belongs to: at the camera
         * ray single (the cache's first order) and multiple, further on multiple. */
        double *scatter_once = surface_path ? out->surface : depth == 0 ? out->single : out->multiple;
        double *scatter_more = surface_path ? out->surface : out->multiple;
        if (cv && depth + 1 < s->max_depth) {
            /* Eq. C.4, the control variate's known part: the cache's in-scattering along the
             * segment up to the surface, exactly against the transmittance (Eq. C.3). */
            FsMarch mc;
            fs_march_cached(r, o, dir, t_surf, 0, &mc);
            for (int a = 0; a < 3; ++a) {
                scatter_once[a] += beta * tint[a] * mc.single[a];
                scatter_more[a] += beta * tint[a] * mc.multiple[a];
            }
        }
        double T_surf = f.T_surf;
        int blocked = f.blocked;
        if (tri >= 0 && T_surf < 0.0) T_surf = blocked ? 0.0 : f.T; /* the surface lies beyond the grid */
        if (tri >= 0 && T_surf > 0.0) blocked = 1;
        if (depth == 0) {
            out->transmittance = blocked ? 0.0 : f.T;
            out->blocked = blocked;
        }
        if (!f.collided && tri >= 0 && T_surf > 0.0) {
            /* A surface vertex (Eq. S.5): the path reached the surface, with probability
             * (1 - share) T_surf and throughput T_surf (guided collisions never pass it). */
            double p[3], n[3];
            surface_point(r, o, dir, t_surf, tri, p, n);
            if (depth == 0) {
                surface_path = 1;
                out->surface_hit = 1;
                out->depth_m = t_surf;
            }
            beta /= 1.0 - f.escape_share;
            if (depth + 1 >= s->max_depth) break;
            const float *rho = r->albedo + 3 * (size_t)tri;
            sample_light(r, sp, p, dir, n, rho, beta, tint, nee, &origin_nee,
                         surface_path ? out->surface : out->multiple);
            /* Continuation: a cosine-sampled direction, weight f cos / pdf = rho. */
            double rho_max = fmax(rho[0], fmax(rho[1], rho[2]));
            if (!(rho_max > 0.0)) break;
            beta *= rho_max;
            for (int a = 0; a < 3; ++a) tint[a] *= rho[a] / rho_max;
            if (depth == 0) light_camera = f.light_mean > 0 ? f.light_mean : light_estimate_at(r, p);
            if (!roulette_survives(r, sp, p, &beta, light_camera)) break;
            double nd[3];
            sample_cosine(sp, n, nd);
            phase_pdf = response(0.0, dir, n, nd);
            if (!(phase_pdf > 0.0)) break;
            for (int a = 0; a < 3; ++a) { o[a] = p[a]; dir[a] = nd[a]; }
            continue;
        }
        if (!f.collided) {
            /* Escaped: only free flight escapes, with probability (1 - share) T, so the
             * background is weighted by 1 / (1 - share). The camera ray's background is
             * added by the caller, with its transmittance. */
            if (!blocked && depth > 0)
                for (int a = 0; a < 3; ++a) layer[a] += beta * s->background[a] / (1.0 - f.escape_share) * tint[a];
            break;
        }
        double p[3] = {o[0] + f.tc * dir[0], o[1] + f.tc * dir[1], o[2] + f.tc * dir[2]};
        beta *= f.collision_weight;
        if (beta <= 0.0 || depth + 1 >= s->max_depth) break;
        if (cv) {
            /* Past the camera ray's collision what follows is a correction to the cache's
             * prediction, small on average: roulette (unbiased) keeps a share of it. */
            if (depth >= 1) {
                if (fs_rng_float(&sp->rng) >= FS_CV_CONTINUE) break;
                beta /= FS_CV_CONTINUE;
            }
            /* Eq. C.4, the control variate's sampled part: the cache's value where the
             * segment collided, with the collision's weight; what the path estimates next
             * (light sampling and the continuation) is the true value it replaces. */
            double p1[3], p2[3];
            fs_cache_phi_at(r, f.vc, p, p1, p2);
            for (int a = 0; a < 3; ++a) {
                scatter_once[a] -= beta * tint[a] * p1[a];
                scatter_more[a] -= beta * tint[a] * p2[a];
            }
        }
        sample_light(r, sp, p, dir, NULL, NULL, beta, tint, nee, &origin_nee,
                     surface_path ? out->surface : depth == 0 ? out->single : out->multiple);
        if (depth == 0) light_camera = f.light_mean;
        if (!roulette_survives(r, sp, p, &beta, light_camera)) break;
        double nd[3];
        sample_direction(r, sp, dir, nd);
        phase_pdf = hg_phase(s->g, dot3(nd, dir));
        for (int a = 0; a < 3; ++a) { o[a] = p[a]; dir[a] = nd[a]; }
    }
}
