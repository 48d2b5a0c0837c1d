/* Random numbers of the core: PCG32 streams keyed by (seed, pixel, sample), so every
 * camera sample's numbers are the same whatever the thread count or pass split. */
#ifndef FS_SAMPLE_H
#define FS_SAMPLE_H

#include <stdint.h>

#define FS_PI 3.14159265358979323846

typedef struct {
    uint64_t state;
    uint64_t inc;
} FsRng;

static inline uint32_t fs_hash32(uint32_t x) {
    /* lowbias32 (Chris Wellons): a fast, well-mixed 32-bit hash. */
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

static inline uint32_t fs_rng_u32(FsRng *r) {
    uint64_t old = r->state;
    r->state = old * 6364136223846793005ULL + r->inc;
    uint32_t xorshifted = (uint32_t)(((old >> 18u) ^ old) >> 27u);
    uint32_t rot = (uint32_t)(old >> 59u);
    return (xorshifted >> rot) | (xorshifted << ((-rot) & 31));
}

static inline void fs_rng_seed(FsRng *r, uint32_t seed, uint32_t pixel, uint32_t sample) {
    uint64_t a = fs_hash32(seed ^ fs_hash32(pixel + 0x9e3779b9u));
    uint64_t b = fs_hash32(sample ^ fs_hash32(a + 0x85ebca6bu));
    r->state = 0;
    r->inc = ((a << 32) | b) << 1u | 1u;
    fs_rng_u32(r);
    r->state += (b << 32) | a;
    fs_rng_u32(r);
}

/* Uniform in [0, 1): 24 random bits, so 1.0f is never returned. */
static inline float fs_rng_float(FsRng *r) { return (float)(fs_rng_u32(r) >> 8) * (1.0f / 16777216.0f); }

static inline float fs_u32_to_unit(uint32_t v) { return (float)(v >> 8) * (1.0f / 16777216.0f); }

/* Uniform in the unit ball by rejection (64 tries; 1 - (pi/6) of tries fail). */
void fs_ball_from(FsRng *rng, double out[3]);

#endif
