/* The thesis estimators (Shin 2013, Chapter 3): ray marching along camera rays
 * (Algorithm 4) with single scattering from the fire lights (Eq. 3.5, Algorithm 5),
 * multiple scattering by N directions per sample (Eq. 3.6, directions by Eqs. 3.14-3.19,
 * gradient methods of Section 3.4, combined as Eq. 3.20 or unbiasedly), emission along the
 * camera ray, and surfaces lit directly (docs/theory.md, Eq. S.1). Each approximation is
 * marked BIASED.
 */
#include "fs_internal.h"

/* ---------------------------------------------------------------- the voxel cache */
/* Section 4.1.1 voxelization: the in-scattered light of a voxel, computed once at its
 * centre and reused. Computed from every fire light (with Monte-Carlo selection) or the
 * voxel's light (index grid), so the cost is paid once per voxel and the stored value
 * has no noise. BIASED: constant over the voxel and, for g != 0, the phase function's
 * dependence on the view direction is dropped (the cache holds the isotropic average). The
 * value is computed from a sampler keyed by the voxel, so it is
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
    int ijk[3];
    fs_cell_coords(&r->grid, v, ijk);
    double centre[3], any_dir[3] = {0, 0, 1};
    for (int a = 0; a < 3; ++a) centre[a] = r->grid.lo[a] + (ijk[a] + 0.5) * r->grid.d[a];
    int selection = r->s.light_selection == FS_SELECT_INDEX_GRID ? FS_SELECT_INDEX_GRID : FS_SELECT_ALL;
    fs_inscatter_direct(r, &local, v, centre, any_dir, 0.0, selection, NULL, out);
    if (fs_atomic_cas(&r->cache_state[v], 0, 1)) {
        for (int a = 0; a < 3; ++a) r->cache_value[3 * v + a] = (float)out[a];
        fs_atomic_store(&r->cache_state[v], 2);
    }
}

/* In-scattered light at p (Eq. 3.5's inner integral): from the voxel cache, or directly. */
static void inscatter(const FsRenderer *r, FsSampler *sp, size_t v, const double p[3], const double dir[3],
                      double out[3]) {
    if (r->s.voxel_cache) inscatter_cached(r, sp, v, out);
    else fs_inscatter_direct(r, sp, v, p, dir, r->s.g, r->s.light_selection, NULL, out);
}

/* ---------------------------------------------------------------- the marcher */
/* Thesis mode: the radiance a Lambertian surface reflects towards -dir at p (already off
 * the surface, normal n on the viewer's side), Eq. S.1: the fire lights (the volume's
 * light selection and placement) and the lamps with their shadow rays, and the world by
 * one cosine-sampled direction (Eq. S.3). */
void fs_shade_surface_thesis(const FsRenderer *r, FsSampler *sp, const double p[3], const double n[3],
                                 const double dir[3], int tri, double out[3]) {
    int ijk[3];
    size_t v = voxel_at(&r->grid, p, ijk); /* the nearest voxel, for the index-grid selection */
    double e[3];
    fs_inscatter_direct(r, sp, v, p, dir, 0.0, r->s.light_selection, n, e);
    const float *rho = r->albedo + 3 * (size_t)tri;
    for (int a = 0; a < 3; ++a) out[a] = rho[a] * e[a];
    if (r->world) {
        double wi[3];
        sample_cosine(sp, n, wi);
        double T = fs_transmittance(r, p, wi, DBL_MAX);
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
    for (int i = 0; i < n && !fs_cancelled(r); ++i) {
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
        fs_march_thesis(r, sp, p, wdir, depth + 1, t_surf, &sub);
        double li[3];
        for (int a = 0; a < 3; ++a) li[a] = sub.single[a] + sub.multiple[a];
        if (tri >= 0 && !sub.blocked && sub.transmittance > 0.0) {
            /* The direction ends on a surface: its direct light (Eq. S.1) lights the smoke
             * here too, one bounce off the room. */
            double q[3], nq[3], ls[3];
            surface_point(r, p, wdir, t_surf, tri, q, nq);
            fs_shade_surface_thesis(r, sp, q, nq, wdir, tri, ls);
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

/* Emission and absorption alone along a camera ray (nothing scatters): the loop of
 * fs_march_thesis without its in-scattering, in a function of its own so that the walker
 * keeps its registers (inside the full marcher it spills them: 1.3x slower), specialised for
 * each interpolation (sh). */
FS_ALWAYS_INLINE int march_emission_absorption_k(const FsGrid *g, const double o[3], const double dir[3], double t0,
                                                 double t1, double u, int emit, FsMarch *out, const int sh,
                                                 const int skip) {
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    double tau_acc = 0.0, e0 = 0.0, e1 = 0.0, e2 = 0.0;
    while (fs_walk_next_k(g, o, dir, &w, &seg, sh, skip)) {
        if (seg.v == FS_NO_VOXEL) continue;
        if (fs_cell_solid_sh(g, seg.v, sh)) {
            out->blocked = 1;
            tau_acc = INFINITY;
            break;
        }
        const double len = seg.tb - seg.ta, tau = fs_segment_tau_sh(g, &seg, o, dir, seg.ta, len, sh, skip);
        if (emit && g->emits[seg.v]) {
            /* Eq. 3.5, L_e: the emission source j along the camera ray (Eq. M.3). */
            double e[3];
            fs_segment_emission_sh(g, &seg, o, dir, seg.ta, len, tau, u, (double)expf((float)-tau_acc), e, sh, skip);
            e0 += e[0];
            e1 += e[1];
            e2 += e[2];
        }
        tau_acc += tau;
        if (tau_acc > FS_TAU_MAX) break;
    }
    out->emission[0] = e0;
    out->emission[1] = e1;
    out->emission[2] = e2;
    out->transmittance = tau_acc > FS_TAU_MAX ? 0.0 : exp(-tau_acc);
    return 0;
}

/* One copy for each case of the grid, each out of line (a function of its own keeps its
 * registers). */
#define FS_EA_CASE(SH, SKIP)                                                                              \
    FS_NOINLINE int march_emission_absorption_##SH##SKIP(const FsGrid *g, const double o[3], const double dir[3], \
                                                       double t0, double t1, double u, int emit, FsMarch *out) { \
        return march_emission_absorption_k(g, o, dir, t0, t1, u, emit, out, SH, SKIP);                    \
    }
FS_EA_CASE(0, 0)
FS_EA_CASE(0, 1)
FS_EA_CASE(1, 0)
FS_EA_CASE(1, 1)
#undef FS_EA_CASE
#define FS_EA_CALL(g, o, dir, t0, t1, u, emit, out, SH, SKIP) \
    march_emission_absorption_##SH##SKIP(g, o, dir, t0, t1, u, emit, out)

/* Ray marching along one ray (Algorithm 4), segment by segment of the grid's walker.
 *
 * Beyond the thesis's fixed steps: the ray walks the cells it crosses, so the
 * transmittance is exact (Eq. M.2) and the emission integral exact in nearest mode,
 * unbiased in trilinear mode (Eq. M.3), whatever the step. The step only sets where
 * in-scattering is sampled: at the stratified points t0 + (k + u) step (one jitter u per
 * ray), each weighted by the transmittance at that point times the step, which is an
 * unbiased estimate of the in-scattering integral; a smaller step only lowers its noise.
 * Empty 8^3 bricks are one segment each. Emission and absorption alone (nothing scatters)
 * take the same loop, which then does nothing else.
 *
 * Secondary rays (depth > 0) carry only scattered light: fire light reaches a
 * scattering point through the point lights, so emission along a secondary ray is not
 * counted a second time. The medium is integrated over [0, t_max] of the ray (t_max: the
 * first surface, or DBL_MAX). */
FS_ALWAYS_INLINE void fs_march_thesis_k(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3],
                                        int depth, double t_max, FsMarch *out,
                                        const int sh, const int skip) {
    memset(out, 0, sizeof(*out));
    out->transmittance = 1.0;
    const FsGrid *g = &r->grid;
    double t0, t1;
    if (!box_hit(g->lo, g->hi, o, dir, &t0, &t1)) return;
    if (t0 < 0) t0 = 0;
    if (t1 > t_max) t1 = t_max;
    if (t1 <= t0) return;
    const FsSettings *s = &r->s;
    const double step = s->step_m;
    const double offset = fs_rng_float(&sp->rng); /* one jitter per ray: stratified samples */
    const int want_ms = s->ms_directions > 0 && depth + 1 < s->ms_depth;
    const int world = r->world && r->any_scattering;
    const int want_ss = s->single_scattering && (r->n_lights > 0 || r->n_lamps > 0 || world);
    const int scatter = want_ss || want_ms;
    const int emit = depth == 0 && s->emission && g->emission;
    if (!scatter) {
        FS_GRID_DISPATCH(g, FS_EA_CALL, g, o, dir, t0, t1, offset, emit, out);
        return;
    }
    long k_next = 0; /* next in-scattering sample: t0 + (k_next + offset) step */
    /* The optical depth so far; the transmittance exp(-tau_acc) is only formed where it
     * is used (emitting cells, in-scattering samples), which keeps exp off the path
     * through plain smoke. */
    double tau_acc = 0.0;
    FsWalk w;
    FsSeg seg;
    fs_walk_begin(g, o, dir, t0, t1, &w);
    while (fs_walk_next_k(g, o, dir, &w, &seg, sh, skip)) {
        if (seg.v == FS_NO_VOXEL) continue; /* empty space: nothing emits, absorbs or scatters */
        if (fs_cell_solid(g, seg.v)) {
            out->blocked = 1;
            tau_acc = INFINITY;
            break;
        }
        const size_t v = seg.v;
        const double ta = seg.ta, tb = seg.tb;
        const double len = tb - ta, tau = fs_segment_tau(g, &seg, o, dir, ta, len);
        if (emit && g->emits[v]) {
            /* Eq. 3.5, L_e: the emission source j along the camera ray (Eq. M.3). */
            double e[3];
            fs_segment_emission(g, &seg, o, dir, ta, len, tau, offset, (double)expf((float)-tau_acc), e);
            for (int a = 0; a < 3; ++a) out->emission[a] += e[a];
        }
        /* something may scatter here: the cell's sigma_s, or in trilinear mode any extinction */
        if (scatter && (g->interpolation == FS_INTERP_TRILINEAR ? tau > 0 : g->sigma_s[v] > 0)) {
            long k = (long)ceil((ta - t0) / step - offset);
            if (k < k_next) k = k_next;
            for (;; ++k) {
                double t = t0 + (k + offset) * step;
                if (t >= tb || fs_cancelled(r)) break;
                if (t < ta) continue;
                k_next = k + 1;
                double p[3] = {o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]};
                const double ss = fs_seg_value(g, g->sigma_s, 1, 0, &seg, o, dir, t);
                if (!(ss > 0)) continue;
                double t_here = (double)expf((float)-(tau_acc + fs_segment_tau(g, &seg, o, dir, ta, t - ta)));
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
                        double T = fs_transmittance(r, p, wi, DBL_MAX);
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

FS_GRID_CASES(fs_march_thesis, (const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3], int depth,
                     double t_max, FsMarch *out), (r, sp, o, dir, depth, t_max, out))

void fs_march_thesis(const FsRenderer *r, FsSampler *sp, const double o[3], const double dir[3], int depth,
                     double t_max, FsMarch *out) {
    FS_GRID_CALL(&r->grid, fs_march_thesis, (r, sp, o, dir, depth, t_max, out));
}

