/* The baseline of bench_speed.py: the plainest single-scattering marcher that does the
 * same work as firesmoke's default, to measure the engine against in the same run.
 * Fixed steps, nearest-voxel lookups, one shadow ray (fixed steps too) to a random lit
 * voxel per step, isotropic phase, inverse-square falloff, no empty-space skipping.
 * Built by bench_speed.py with the system C compiler; not part of firesmoke. */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>

typedef struct {
    const float *st, *ss, *em, *lights;
    int nx, ny, nz, n_lights, w, h, spp, emission_only;
    float lo[3], d[3], cam[3], fwd[3], right[3], up[3], tan_half, step;
    float *out;
    int next_row;
    pthread_mutex_t lock;
} Job;

static float lookup(const Job *j, const float *g, const float p[3], int *inside) {
    int i = (int)floorf((p[0] - j->lo[0]) / j->d[0]), k = (int)floorf((p[1] - j->lo[1]) / j->d[1]),
        l = (int)floorf((p[2] - j->lo[2]) / j->d[2]);
    *inside = i >= 0 && k >= 0 && l >= 0 && i < j->nx && k < j->ny && l < j->nz;
    return *inside ? g[((size_t)i * j->ny + k) * j->nz + l] : 0.0f;
}

static uint32_t rnd(uint32_t *s) { *s ^= *s << 13; *s ^= *s >> 17; *s ^= *s << 5; return *s; }

static void *worker(void *arg) {
    Job *j = (Job *)arg;
    for (;;) {
        pthread_mutex_lock(&j->lock);
        int y = j->next_row++;
        pthread_mutex_unlock(&j->lock);
        if (y >= j->h) return NULL;
        for (int x = 0; x < j->w; ++x) {
            uint32_t seed = (uint32_t)(y * j->w + x) * 2654435761u + 1u;
            float acc[3] = {0, 0, 0};
            for (int s = 0; s < j->spp; ++s) {
                float sx = (2.0f * (x + (rnd(&seed) & 0xffff) / 65536.0f) / j->w - 1.0f) * j->tan_half;
                float sy = (1.0f - 2.0f * (y + (rnd(&seed) & 0xffff) / 65536.0f) / j->h) * j->tan_half;
                float dir[3], len = 0;
                for (int a = 0; a < 3; ++a) { dir[a] = j->fwd[a] + sx * j->right[a] + sy * j->up[a]; len += dir[a] * dir[a]; }
                len = sqrtf(len);
                for (int a = 0; a < 3; ++a) dir[a] /= len;
                float T = 1.0f;
                for (float t = 0.5f * j->step; t < 20.0f && T > 1e-4f; t += j->step) {
                    float p[3] = {j->cam[0] + t * dir[0], j->cam[1] + t * dir[1], j->cam[2] + t * dir[2]};
                    int in;
                    float st = lookup(j, j->st, p, &in);
                    if (!in) { if (t > 1.0f) break; else continue; }
                    float ss = lookup(j, j->ss, p, &in);
                    size_t v = ((size_t)(int)floorf((p[0] - j->lo[0]) / j->d[0]) * j->ny +
                                (int)floorf((p[1] - j->lo[1]) / j->d[1])) * j->nz + (int)floorf((p[2] - j->lo[2]) / j->d[2]);
                    for (int a = 0; a < 3; ++a) acc[a] += T * j->em[3 * v + a] * j->step;
                    if (!j->emission_only && ss > 0 && j->n_lights > 0) {
                        const float *L = j->lights + 7 * (rnd(&seed) % (uint32_t)j->n_lights);
                        float wi[3] = {L[0] - p[0], L[1] - p[1], L[2] - p[2]};
                        float dist = sqrtf(wi[0] * wi[0] + wi[1] * wi[1] + wi[2] * wi[2]) + 1e-6f, tau = 0;
                        for (float u = 0.5f * j->step; u < dist; u += j->step) {
                            float q[3] = {p[0] + wi[0] * u / dist, p[1] + wi[1] * u / dist, p[2] + wi[2] * u / dist};
                            tau += lookup(j, j->st, q, &in) * j->step;
                        }
                        float f = T * ss * j->step * expf(-tau) / (dist * dist) * (1.0f / (4.0f * 3.14159265f)) * j->n_lights;
                        for (int a = 0; a < 3; ++a) acc[a] += f * L[3 + a];
                    }
                    T *= expf(-st * j->step);
                }
            }
            for (int a = 0; a < 3; ++a) j->out[3 * ((size_t)y * j->w + x) + a] = acc[a] / j->spp;
        }
    }
}

void baseline_render(Job *j, int threads) {
    pthread_t t[64];
    pthread_mutex_init(&j->lock, NULL);
    j->next_row = 0;
    for (int i = 0; i < threads; ++i) pthread_create(&t[i], NULL, worker, j);
    for (int i = 0; i < threads; ++i) pthread_join(t[i], NULL);
    pthread_mutex_destroy(&j->lock);
}
