/* firesmoke native core: a volumetric ray marcher for FDS fire and smoke.
 *
 * Plain data in, plain data out: dense float32 grids in C order indexed [i][j][k]
 * (x slowest, z fastest), values at cell centres, on a regular grid given by its
 * minimum corner and per-axis spacing (metres); or several such grids, disjoint blocks of
 * one lattice (FsBlockDesc), so that empty space between them costs nothing. No Python,
 * no Blender here; the CPython binding (fs_module.c and fs_py_*.c) validates every input before it
 * reaches this API.
 *
 * Integrators (docs/theory.md):
 *   FS_MODE_THESIS     ray marching with fixed steps, fire voxels as point lights:
 *                      single scattering (Shin 2013, Eq. 3.5), multiple scattering
 *                      (Eq. 3.6) with HG directions (Eqs. 3.14-3.19), light selection
 *                      and placement (Section 3.3).
 *   FS_MODE_REFERENCE  unbiased solution of the radiative transfer equation for the
 *                      same medium and volumetric emission: exact free-flight sampling
 *                      through the piecewise-constant grid, analytic emission along
 *                      every path segment, scattering to any depth.
 *   FS_MODE_CACHE      the scattered light from a per-frame lighting cache of photons,
 *                      read by camera rays: no scattering noise, biased by the voxels.
 *   FS_MODE_CACHE_UNBIASED  the reference estimator with the cache as a control variate:
 *                      the reference's mean, less of its noise.
 */
#ifndef FIRESMOKE_H
#define FIRESMOKE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum { FS_MODE_THESIS = 0, FS_MODE_REFERENCE = 1, FS_MODE_CACHE = 2, FS_MODE_CACHE_UNBIASED = 3 };
enum { FS_SELECT_MONTE_CARLO = 0, FS_SELECT_INDEX_GRID = 1, FS_SELECT_ALL = 2, FS_SELECT_POWER = 3,
       FS_SELECT_IMPORTANCE = 4 };
enum { FS_PLACE_POINT = 0, FS_PLACE_SPHERE = 1, FS_PLACE_VOXEL = 2, FS_PLACE_VOLUME = 3 };
enum { FS_FALLOFF_INVERSE_SQUARE = 0, FS_FALLOFF_THESIS = 1 };
enum { FS_COMBINE_UNBIASED = 0, FS_COMBINE_THESIS = 1 };
/* How the medium varies between cell centres: piecewise constant (each FDS cell its own
 * value) or trilinear between the centres (docs/theory.md, "Interpolation"). */
enum { FS_INTERP_NEAREST = 0, FS_INTERP_TRILINEAR = 1 };
/* FS_LAMP_AREA: a one-sided emitter at `position` facing `direction`, radiant intensity
 * rgb x max(0, cos theta) about it (Lambertian); a Blender area light of power P has
 * rgb = P / pi. BIASED: a point at the lamp's centre, exact far from the lamp. */
enum { FS_LAMP_POINT = 0, FS_LAMP_SPOT = 1, FS_LAMP_SUN = 2, FS_LAMP_AREA = 3 };

/* Output layers, each width*height*4 floats (RGBA, or value in all of RGB). */
enum {
    FS_LAYER_COMBINED = 0,       /* linear RGB radiance, alpha = 1 - mean transmittance */
    FS_LAYER_TRANSMITTANCE = 1,  /* transmittance of the camera ray to the far side */
    FS_LAYER_EMISSION = 2,       /* emission seen directly along the camera ray */
    FS_LAYER_SINGLE = 3,         /* single-scattered light */
    FS_LAYER_MULTIPLE = 4,       /* light scattered more than once */
    FS_LAYER_SURFACE = 5,        /* light reflected by surfaces (triangles) towards the camera */
    FS_LAYER_DEPTH = 6,          /* metres along the camera ray to the first surface: the mean over the
                                  * samples that hit one, 1e10 where none did; alpha = share that hit */
    FS_LAYER_COUNT = 7
};
/* The layer's name ("combined", ..., "depth"), or NULL outside 0..FS_LAYER_COUNT-1. */
const char *fs_layer_name(int layer);
/* The layer's name, unit and description (fs_settings.c), or NULL outside 0..FS_LAYER_COUNT-1. */
typedef struct FsLayerSpec {
    const char *name, *unit, *description;
} FsLayerSpec;
const FsLayerSpec *fs_layer(int layer);

typedef struct FsLamp {
    int type;                 /* FS_LAMP_* */
    float position[3];        /* m (point, spot, area) */
    float direction[3];       /* unit, the way the light travels (spot axis, sun, area normal) */
    float rgb[3];             /* point/spot: intensity W/sr; area: on-axis intensity W/sr; sun: irradiance W/m2 */
    float cos_outer, cos_inner; /* spot cone */
} FsLamp;

/* Defaults, ranges, units and descriptions of every field: the settings table in
 * fs_settings.c (a field without its row there fails tests/test_settings_table.py). */
typedef struct FsSettings {
    int mode;
    float step_m;             /* ray-marching step (thesis mode) */
    int emission;             /* add the emission term j along camera rays */
    int single_scattering;    /* in-scattering from fire lights and lamps */
    int light_selection;      /* FS_SELECT_* */
    int lights_per_step;      /* Monte-Carlo lights sampled per step */
    float light_scale;        /* multiplier on fire-light contributions (thesis normalisation) */
    int placement;            /* FS_PLACE_* */
    int falloff;              /* FS_FALLOFF_* */
    int ms_directions;        /* multiple scattering directions per point, 0 = single only */
    int ms_depth;             /* scattering depth limit (thesis: 2) */
    float g;                  /* Henyey-Greenstein asymmetry of the medium */
    float direction_g;        /* HG parameter of the sampled directions (thesis Eq. 3.14) */
    int gradient_rotation;    /* Section 3.4 method 1 */
    int gradient_adaptive;    /* Section 3.4 method 2: one more direction per adaptive_kw_m3 */
    float adaptive_kw_m3;
    int adaptive_max;
    int combine;              /* FS_COMBINE_* (Eq. 3.20 or unbiased phase/pdf weights) */
    int max_depth;            /* reference mode path depth */
    float background[3];      /* radiance of the environment (W/(m2 sr)) */
    int voxel_cache;          /* Section 4.1.1: reuse single scattering per voxel */
    int cache_photons;        /* FS_MODE_CACHE: photons traced to build the lighting cache */
    float cache_noise;        /* FS_MODE_CACHE: the cache's noise in the image it allows before more photons */
    int cache_refine;         /* FS_MODE_CACHE: sub-cells per axis of the cache's cells in and beside the fire */
    uint32_t seed;
    int threads;
    int interpolation;        /* FS_INTERP_* */
} FsSettings;

typedef struct FsCamera {
    float position[3];
    float forward[3], up[3];  /* orthonormalised by the core */
    float fov_y;              /* vertical field of view, radians */
    int width, height;
} FsCamera;

/* One block of a scene's cells (FsSceneDesc.blocks): a dense box of n[0] x n[1] x n[2]
 * cells whose cell (0, 0, 0) is the lattice's cell `offset` (its corner at min_corner +
 * offset * spacing), with its per-cell arrays in C order as FsSceneDesc's (any may be NULL;
 * blocks without emission or solid have none there). Blocks must not share cells. */
typedef struct FsBlockDesc {
    int offset[3];
    int n[3];
    const float *sigma_t, *sigma_s, *emission, *solid, *gradient;
    const int32_t *light_index;
} FsBlockDesc;

typedef struct FsSceneDesc {
    int nx, ny, nz;
    float min_corner[3], spacing[3];
    /* The cells as blocks on the lattice (min_corner, spacing): n_blocks > 0 and the per-cell
     * arrays below NULL; or n_blocks 0 and one grid of nx x ny x nz cells at min_corner. */
    const FsBlockDesc *blocks;
    int n_blocks;
    const float *sigma_t;     /* extinction, 1/m */
    const float *sigma_s;     /* scattering, 1/m (negative values clamped to 0, counted) */
    const float *emission;    /* j, W/(m3 sr), RGB interleaved: nx*ny*nz*3, or NULL */
    const float *solid;       /* >= 0.5 opaque, or NULL */
    const float *gradient;    /* HRRPUV gradient (kW/m3 per voxel), xyz interleaved, or NULL */
    const int32_t *light_index; /* per-voxel light for FS_SELECT_INDEX_GRID (-1 none), or NULL */
    const float *lights;      /* n_lights * FS_LIGHT_FLOATS: x y z (m), r g b intensity (W/sr), voxel radius (m) */
    int n_lights;
    const float *placement;   /* n_placement * 3 offsets in voxel units [-0.5, 0.5], or NULL */
    int n_placement;
    const FsLamp *lamps;
    int n_lamps;
    /* Opaque surfaces, anywhere in the world (not only in the grid): n_triangles x 3
     * vertices x (x y z) metres, and per triangle the linear-RGB diffuse reflectance in
     * [0, 1] (Lambertian, both faces). NULL / 0: none. */
    const float *triangles;
    const float *triangle_albedo;
    int n_triangles;
} FsSceneDesc;

typedef struct FsRenderer FsRenderer;

typedef struct FsStats {
    uint64_t samples;              /* camera samples per pixel so far (the fewest any pixel has) */
    double samples_mean;           /* and their mean over the pixels (adaptive passes differ) */
    uint64_t negative_sigma_s;     /* voxels whose scattering coefficient was clamped */
    uint64_t empty_bricks;         /* majorant bricks with nothing in them */
    uint64_t total_bricks;
    uint64_t cache_lookups;        /* voxel cache: in-scattering requests, and those served */
    uint64_t cache_hits;
    double cache_build_seconds;    /* cache mode: the lighting cache's build (0 until built) */
    uint64_t cache_photons;        /* cache mode: the photons it was built from (cache_photons, or more to meet
                                    * cache_noise) */
    double cache_noise;            /* cache mode: its own noise in the image, relative (measured: see cache_noise) */
    uint64_t grid_blocks;          /* the blocks the cells are held in (1: one dense grid) */
    uint64_t grid_cells;           /* cells held (the blocks'), and the bytes the core holds for them: */
    uint64_t grid_bytes;           /* the medium, its brick tables and every per-cell table of the lights and
                                    * caches allocated so far (the lighting cache's build adds 48 a cell while
                                    * it runs) */
} FsStats;

/* Returns NULL and writes a message into err (err_len bytes) on failure. The scene's
 * arrays are copied: the caller may free them afterwards. */
FsRenderer *fs_renderer_create(const FsSceneDesc *scene, const FsCamera *camera,
                               const FsSettings *settings, char *err, size_t err_len);
void fs_renderer_destroy(FsRenderer *r);
/* A new camera for the same scene: the image starts again from no samples, and what does
 * not depend on the camera is kept (the lighting cache, the light tables, the BVH), so
 * an orbiting viewport or a moving camera over one frame builds them once. 0, or -1 with
 * err written (the renderer is unchanged). Not while a pass runs. */
int fs_renderer_set_camera(FsRenderer *r, const FsCamera *camera, char *err, size_t err_len);
/* Adds `samples` camera samples to every pixel. Thread-safe to call from any one thread.
 * Returns 1 if a cancel request stopped it (the pixels not reached keep what they had;
 * each pixel gets all of its samples or none), else 0. */
int fs_renderer_pass(FsRenderer *r, int samples);
/* Adds samples_per_pixel[p] (>= 0) camera samples to pixel p (rows top to bottom): adaptive
 * sampling, with each pixel's sequence continuing where it stopped. */
int fs_renderer_pass_pixels(FsRenderer *r, const int32_t *samples_per_pixel);
/* Sets (1) or clears (0) the cancel request, from any thread: while it is set, a pass
 * stops after the pixels its threads are on. The caller clears it before a pass. */
void fs_renderer_cancel(FsRenderer *r, int cancel);
/* Copies the mean of a layer so far into out (width*height*4 floats, rows top to bottom). */
void fs_renderer_read(const FsRenderer *r, int layer, float *out);
/* Wall seconds spent on each pixel so far (width*height floats): where the time goes. */
void fs_renderer_read_seconds(const FsRenderer *r, float *out);
/* The variance of one camera sample's combined luminance in each pixel (width*height floats;
 * 0 below two samples): where adaptive sampling places its samples. */
void fs_renderer_read_variance(const FsRenderer *r, float *out);
FsStats fs_renderer_stats(const FsRenderer *r);
#define FS_CACHE_GROWTH 16 /* cache mode: the photons may grow to 16 x cache_photons to meet cache_noise */
/* Cache mode: the rays of the cache's noise measurement (Eq. C.6; at most FS_PROBE_SIDE a
 * side, through pixel centres of the camera it was built for), FS_PROBE_FLOATS floats each,
 * rows top to bottom: one draw of the cached light's noise along the ray (the luminance
 * marched through the halves' difference, W/(m2 sr); its spread is the cache's noise), then
 * the ray's light (linear RGB, W/(m2 sr)). NULL before a build; *nx and *ny the lattice. */
#define FS_PROBE_SIDE 32
#define FS_PROBE_FLOATS 4
const float *fs_renderer_cache_probes(const FsRenderer *r, int *nx, int *ny);
/* Cache mode: the cached in-scattered radiance per unit scattering coefficient, phi / (4 pi)
 * (W/(m2 sr), linear RGB, the single then the multiple order), at n points (m): what camera
 * rays integrate against sigma_s T and the control variate reads at a collision (0 outside
 * the grid and in solid cells). out: 6 n floats. 0, or -1 before a cache is built. */
int fs_renderer_cache_light_at(const FsRenderer *r, const float *points, size_t n, float *out);

/* ---------------------------------------------------------------- the settings table
 * Every field of FsSettings declared once (fs_settings.c): kind, default, range, unit,
 * description and enum items. The binding parses and checks settings by it and exports
 * it as _core.settings(); the Python library and Blender derive theirs from that. */
typedef enum { FS_SETTING_INT = 0, FS_SETTING_FLOAT = 1, FS_SETTING_BOOL = 2, FS_SETTING_ENUM = 3,
               FS_SETTING_VEC3 = 4 } FsSettingKind;

typedef struct FsSettingItem {
    const char *name;         /* identifier, e.g. "importance" */
    int value;                /* the FS_* constant stored (several names may share one) */
    const char *description;
} FsSettingItem;

typedef struct FsSettingSpec {
    const char *name;         /* the FsSettings field, as Python passes it */
    size_t offset;            /* offsetof(FsSettings, field): an int, a float, or 3 floats (vec3) */
    FsSettingKind kind;
    double default_value[3];  /* [0] for scalars (an enum's: its item's value), all 3 for vec3 */
    double min, max;          /* accepted, inclusive (vec3: each component); unused for enums */
    const char *unit;         /* "m", "kW/m3", ... or "" */
    const char *description;  /* what it does, for the user (Blender's tooltip) */
    const FsSettingItem *items; /* enums: the items, ended by a NULL name; else NULL */
} FsSettingSpec;

/* The table in its fixed order; *count (if not NULL) gets its length. */
const FsSettingSpec *fs_settings_table(int *count);
/* The setting of that name, or NULL. */
const FsSettingSpec *fs_setting_find(const char *name);
/* The enum item of that name, or NULL. */
const FsSettingItem *fs_setting_item(const FsSettingSpec *spec, const char *name);
/* Stores a value (an enum's: an item's value; component: 0-2 for vec3, else 0): 0, or -1
 * with a message naming the setting and its range in err when it is outside. */
int fs_setting_set(FsSettings *s, const FsSettingSpec *spec, int component, double value, char *err,
                   size_t err_len);
/* Every setting at its default. */
void fs_settings_default(FsSettings *s);

/* The rows the binding reads for fire lights (n x FS_LIGHT_FLOATS floats) and lamps
 * (n x FS_LAMP_FLOATS), field by field; _core.light_fields() and _core.lamp_fields(). */
enum { FS_LIGHT_POSITION = 0, FS_LIGHT_RGB = 3, FS_LIGHT_RADIUS = 6, FS_LIGHT_FLOATS = 7 };
enum { FS_LAMP_TYPE = 0, FS_LAMP_POSITION = 1, FS_LAMP_DIRECTION = 4, FS_LAMP_RGB = 7, FS_LAMP_COS_OUTER = 10,
       FS_LAMP_COS_INNER = 11, FS_LAMP_FLOATS = 12 };

typedef struct FsRowField {
    const char *name;
    int offset, width;        /* floats from the row's start, floats in the field */
    const char *unit;
    const char *description;
    const FsSettingItem *items; /* a field holding an enum's value (the lamp's type): its items */
} FsRowField;

const FsRowField *fs_light_fields(int *count);
const FsRowField *fs_lamp_fields(int *count);
/* The planner's visibility test through the core's grid walker: for each of n_points
 * points (x y z, m), blocked[i] = 1 if the segment from origin to it crosses a solid cell
 * (solid: nx*ny*nz floats in C order, >= 0.5 solid) other than the cell the point lies in,
 * else 0. Returns 0, or -1 with err written (bad grid, out of memory). */
int fs_segments_blocked(int nx, int ny, int nz, const float min_corner[3], const float spacing[3], const float *solid,
                        const float origin[3], const float *points, size_t n_points, uint8_t *blocked, char *err,
                        size_t err_len);

/* The optical depth through the grid walker (what shadow rays see, without the cut-off):
 * for each of n rays (origin x y z, unit direction x y z: 6 floats each, m), the integral of
 * sigma_t (nx*ny*nz floats, values at cell centres) along the whole ray in the given
 * interpolation (FS_INTERP_*), INFINITY if it meets a solid (>= 0.5, or solid NULL). Returns
 * 0, or -1 with err written. For tests of the walker and the interpolation. */
int fs_optical_depths(int nx, int ny, int nz, const float min_corner[3], const float spacing[3], const float *sigma_t,
                      const float *solid, int interpolation, const float *rays, size_t n_rays, double *tau, char *err,
                      size_t err_len);

/* Samplers, exposed for their statistical tests. */
void fs_sample_hg(float g, float u, float v, float out[3]);
float fs_hg_pdf(float g, float cos_theta);
uint32_t fs_sobol2(uint32_t index);          /* second Sobol dimension, unscrambled */
uint32_t fs_van_der_corput(uint32_t index);  /* first Sobol dimension (bit reversal) */
/* Sobol' points in FS_SOBOL_DIMS dimensions: the direction numbers of each (v[d][k], bit k
 * of the index), a point's coordinate in one dimension, and Owen scrambling by a seed. */
#define FS_SOBOL_DIMS 16
void fs_sobol_matrices(uint32_t v[FS_SOBOL_DIMS][32]);
uint32_t fs_sobol(const uint32_t v[32], uint32_t index);
uint32_t fs_owen_scramble(uint32_t x, uint32_t seed);
/* Spherical placement (Section 3.3.3): a uniform point in the unit ball, by rejection,
 * from the stream (seed, stream, index). */
void fs_sample_ball(uint32_t seed, uint32_t stream, uint32_t index, float out[3]);
/* Monte-Carlo light selection: light number for the counter-th pick of a sequence
 * rotated by `rotation` in [0, 1), among n lights. */
int fs_select_light(uint32_t counter, float rotation, int n);

#ifdef __cplusplus
}
#endif
#endif
