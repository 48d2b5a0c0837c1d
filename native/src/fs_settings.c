/* The settings table: every field of FsSettings declared once, with its kind, default,
 * accepted range, unit, one-line description and (for enums) its named items, each with
 * a description of its own. Everything else is derived from it: fs_settings_default
 * here, the binding's parsing and checking (fs_py_args.c), and through _core.settings()
 * the Python library's defaults (firesmoke_addon/core.py), the Blender properties and
 * their tooltips, the headless command's --set and the table in docs/settings.md.
 *
 * The rows of fire lights and lamps that the binding reads are declared here the same
 * way (fs_light_fields, fs_lamp_fields), so Python builds them by field name.
 *
 * Ranges are the core's: what the integrators compute correctly (Python's interface and
 * Blender's properties take them from here; Blender's sliders have soft limits of their
 * own). Float settings are checked as the float32 the core stores, so a value Blender
 * stores at a limit (in float32) is accepted.
 */
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#include "firesmoke.h"

_Static_assert(sizeof(int) == sizeof(uint32_t), "seed is written as an int");

static const FsSettingItem MODE_ITEMS[] = {
    {"thesis", FS_MODE_THESIS, "Ray marching with fire voxels as point lights (Shin 2013): fast, slightly biased"},
    {"reference", FS_MODE_REFERENCE, "Unbiased solution of the same transfer equation: slow, converges to the truth"},
    {"cache", FS_MODE_CACHE,
     "Scattered light traced once per frame from the emitters into a lighting cache that every camera ray reads: "
     "no scattering noise, biased by the voxel size"},
    {"cache_unbiased", FS_MODE_CACHE_UNBIASED,
     "The reference estimator corrected against the lighting cache (a control variate): the reference's mean, "
     "converging faster"},
    {NULL, 0, NULL},
};

/* "closest" and "strongest" are both FS_SELECT_INDEX_GRID: the caller builds the per-voxel
 * light index by the named rule (firesmoke_addon/optics/fire.py light_index_grid). */
static const FsSettingItem SELECTION_ITEMS[] = {
    {"monte_carlo", FS_SELECT_MONTE_CARLO, "One fire light picked uniformly at random per in-scattering sample"},
    {"closest", FS_SELECT_INDEX_GRID, "The light in the nearest lit voxel (thesis Section 3.3.2; biased)"},
    {"strongest", FS_SELECT_INDEX_GRID,
     "The light giving the most at each voxel, luminance / distance squared (thesis Algorithm 6; biased)"},
    {"all", FS_SELECT_ALL, "Every fire light at every sample: no selection noise, slowest"},
    {"power", FS_SELECT_POWER, "A pick in proportion to each light's power"},
    {"importance", FS_SELECT_IMPORTANCE, "A pick in proportion to what each light gives at the sample: least noise"},
    {NULL, 0, NULL},
};

static const FsSettingItem PLACEMENT_ITEMS[] = {
    {"point", FS_PLACE_POINT, "The voxel's centre (the thesis's first placement)"},
    {"sphere", FS_PLACE_SPHERE, "A random point in the sphere inscribed in the voxel"},
    {"voxel", FS_PLACE_VOXEL, "One of 1000 stratified points in the voxel"},
    {"volume", FS_PLACE_VOLUME, "Spread through the voxel as the transfer equation has it"},
    {NULL, 0, NULL},
};

static const FsSettingItem FALLOFF_ITEMS[] = {
    {"inverse_square", FS_FALLOFF_INVERSE_SQUARE, "Physical inverse-square falloff with distance"},
    {"thesis", FS_FALLOFF_THESIS, "The thesis's exp(-T) / distance"},
    {NULL, 0, NULL},
};

static const FsSettingItem INTERPOLATION_ITEMS[] = {
    {"nearest", FS_INTERP_NEAREST, "Each FDS cell's value, constant over the cell (the simulation's own cells)"},
    {"trilinear", FS_INTERP_TRILINEAR,
     "Interpolated between the cell centres: smooth smoke, as Cycles, Mitsuba and PBRT"},
    {NULL, 0, NULL},
};

static const FsSettingItem COMBINE_ITEMS[] = {
    {"unbiased", FS_COMBINE_UNBIASED, "Multiple-scattering directions weighted by unbiased importance weights"},
    {"thesis", FS_COMBINE_THESIS, "The thesis's Eq. 3.20"},
    {NULL, 0, NULL},
};

#define FIELD(name) #name, offsetof(FsSettings, name)

/* Defaults resolved in issue 15: light selection `importance` and placement `volume`
 * (what every user of the library and Blender had; the core alone said Monte-Carlo and
 * point). */
static const FsSettingSpec SETTINGS[] = {
    {FIELD(mode), FS_SETTING_ENUM, {FS_MODE_CACHE}, 0, 0, "",
     "Thesis: ray marching with fire voxels as point lights (fast). Reference: unbiased solution of the same "
     "transfer equation (slow, converges to the truth). Cache: the scattered light traced once per frame, read by "
     "every camera ray (fast, no scattering noise)",
     MODE_ITEMS},
    {FIELD(step_m), FS_SETTING_FLOAT, {0.05}, 1e-6, 1e6, "m",
     "Distance between in-scattering samples along a ray (m); smaller is less noisy and slower", NULL},
    {FIELD(emission), FS_SETTING_BOOL, {1}, 0, 1, "",
     "Show the fire's own light along camera rays (the thesis leaves it out for most images)", NULL},
    {FIELD(single_scattering), FS_SETTING_BOOL, {1}, 0, 1, "",
     "Light from the fire and lamps scattered once by the smoke towards the camera", NULL},
    {FIELD(light_selection), FS_SETTING_ENUM, {FS_SELECT_IMPORTANCE}, 0, 0, "",
     "Which fire lights each sample uses: a Monte-Carlo pick, the closest lit voxel, the strongest light per "
     "voxel, all of them, a pick in proportion to power, or a pick in proportion to what each light gives at the "
     "sample (importance: least noise)",
     SELECTION_ITEMS},
    {FIELD(lights_per_step), FS_SETTING_INT, {1}, 1, 1 << 20, "",
     "Fire lights sampled at each in-scattering sample (Monte-Carlo and power selection)", NULL},
    {FIELD(light_scale), FS_SETTING_FLOAT, {1.0}, 0.0, 1e30, "",
     "Multiplier on the light of the fire lights (the thesis normalises closest-light images)", NULL},
    {FIELD(placement), FS_SETTING_ENUM, {FS_PLACE_VOLUME}, 0, 0, "",
     "Where a fire light sits in its voxel: the centre, a random point in the inscribed sphere, one of 1000 "
     "stratified points (the thesis's three), or spread through the voxel as the transfer equation has it "
     "(volume; the centre underestimates the light of thick flames)",
     PLACEMENT_ITEMS},
    {FIELD(falloff), FS_SETTING_ENUM, {FS_FALLOFF_INVERSE_SQUARE}, 0, 0, "",
     "Light falloff: physical inverse square, or the thesis's exp(-T)/distance", FALLOFF_ITEMS},
    {FIELD(ms_directions), FS_SETTING_INT, {0}, 0, 4096, "",
     "Multiple scattering: directions traced per in-scattering sample (0 = single scattering only; the thesis "
     "uses 5, 10 and 15)",
     NULL},
    {FIELD(ms_depth), FS_SETTING_INT, {2}, 1, 16, "",
     "Scattering depth limit of the thesis's multiple scattering (it uses 2)", NULL},
    {FIELD(g), FS_SETTING_FLOAT, {0.0}, -0.999, 0.999, "",
     "Henyey-Greenstein asymmetry of the smoke's phase function (0 isotropic, > 0 forward)", NULL},
    {FIELD(direction_g), FS_SETTING_FLOAT, {0.0}, -0.999, 0.999, "",
     "Henyey-Greenstein parameter of the sampled multiple-scattering directions (thesis Eq. 3.14)", NULL},
    {FIELD(gradient_rotation), FS_SETTING_BOOL, {0}, 0, 1, "",
     "Turn the multiple-scattering directions towards rising heat release (thesis 3.4)", NULL},
    {FIELD(gradient_adaptive), FS_SETTING_BOOL, {0}, 0, 1, "",
     "More multiple-scattering directions where the heat release changes fast (thesis 3.4)", NULL},
    {FIELD(adaptive_kw_m3), FS_SETTING_FLOAT, {100.0}, 1e-6, 1e12, "kW/m3",
     "One more direction per this much heat-release gradient (kW/m3)", NULL},
    {FIELD(adaptive_max), FS_SETTING_INT, {10}, 1, 4096, "",
     "Most multiple-scattering directions per sample with adaptive directions", NULL},
    {FIELD(combine), FS_SETTING_ENUM, {FS_COMBINE_UNBIASED}, 0, 0, "",
     "How multiple-scattering directions are combined: unbiased importance weights, or the thesis's Eq. 3.20",
     COMBINE_ITEMS},
    {FIELD(max_depth), FS_SETTING_INT, {64}, 1, 100000, "",
     "Reference and cache modes: the longest light path in segments, the camera's included (Mitsuba's max_depth): "
     "1 emission and absorption alone, 2 single scattering, 3 two scatterings or bounces",
     NULL},
    {FIELD(cache_photons), FS_SETTING_INT, {1 << 16}, 1, 1 << 30, "",
     "Cache mode: photons traced from the fire, lamps and world to build the lighting cache (more: less noise in "
     "the cache, a longer build)",
     NULL},
    {FIELD(cache_noise), FS_SETTING_FLOAT, {0.01}, 0.0, 1.0, "",
     "Cache modes: the photons' noise allowed in the image (relative to it, measured after the build from two "
     "halves of the photons); above it the cache is built again from up to 16 x Cache Photons. 0: never",
     NULL},
    {FIELD(cache_refine), FS_SETTING_INT, {1}, 1, 8, "",
     "Cache modes: the cache's cells in and beside the fire cut this many times per axis, "
     "where the light changes within a cell (1: the grid's cells; the sub-cells at most as many as the cells)",
     NULL},
    {FIELD(background), FS_SETTING_VEC3, {0.0, 0.0, 0.0}, 0.0, 1e20, "W/(m2 sr)",
     "Radiance of the world behind the smoke (W/(m2 sr))", NULL},
    {FIELD(voxel_cache), FS_SETTING_BOOL, {0}, 0, 1, "",
     "Compute in-scattering once per voxel and reuse it (thesis 4.1.1): much faster with multiple scattering, "
     "but blocky",
     NULL},
    {FIELD(seed), FS_SETTING_INT, {1}, 0, 0x7fffffff, "", "Random seed; the same seed gives the same image", NULL},
    {FIELD(threads), FS_SETTING_INT, {0}, 0, 1024, "", "Render threads (0 = one per CPU)", NULL},
    {FIELD(interpolation), FS_SETTING_ENUM, {FS_INTERP_NEAREST}, 0, 0, "",
     "How smoke and fire vary inside an FDS cell: each cell's own value (nearest: the simulation's cells as they "
     "are, 10 cm cubes in the image) or interpolated between cell centres (trilinear, as Cycles, Mitsuba and PBRT "
     "do)",
     INTERPOLATION_ITEMS},
};

#define N_SETTINGS ((int)(sizeof(SETTINGS) / sizeof(SETTINGS[0])))

const FsSettingSpec *fs_settings_table(int *count) {
    if (count) *count = N_SETTINGS;
    return SETTINGS;
}

const FsSettingSpec *fs_setting_find(const char *name) {
    for (int i = 0; name && i < N_SETTINGS; ++i)
        if (strcmp(SETTINGS[i].name, name) == 0) return &SETTINGS[i];
    return NULL;
}

const FsSettingItem *fs_setting_item(const FsSettingSpec *spec, const char *name) {
    for (const FsSettingItem *it = spec->items; it && it->name && name; ++it)
        if (strcmp(it->name, name) == 0) return it;
    return NULL;
}

static void *field(FsSettings *s, const FsSettingSpec *spec) { return (char *)s + spec->offset; }

static void write_int(FsSettings *s, const FsSettingSpec *spec, int v) { memcpy(field(s, spec), &v, sizeof(v)); }

int fs_setting_set(FsSettings *s, const FsSettingSpec *spec, int component, double value, char *err,
                   size_t err_len) {
    if (spec->kind == FS_SETTING_FLOAT || spec->kind == FS_SETTING_VEC3) {
        /* Compared as the float32 stored (NaN fails both tests). */
        float x = (float)value;
        if (!(x >= (float)spec->min && x <= (float)spec->max)) {
            snprintf(err, err_len, "setting %s = %g is outside [%g, %g]", spec->name, value, spec->min, spec->max);
            return -1;
        }
        float *f = (float *)field(s, spec);
        f[spec->kind == FS_SETTING_VEC3 ? component : 0] = x;
        return 0;
    }
    if (spec->kind == FS_SETTING_ENUM) {
        /* An enum's values are its items' (its min and max are not used). */
        const FsSettingItem *it = spec->items;
        while (it->name && (double)it->value != value) ++it;
        if (!it->name) {
            int used = snprintf(err, err_len, "setting %s = %.17g is not one of", spec->name, value);
            for (it = spec->items; it->name && used >= 0 && (size_t)used < err_len; ++it)
                used += snprintf(err + used, err_len - (size_t)used, "%s %d (%s)",
                                 it == spec->items ? "" : it[1].name ? "," : " or", it->value, it->name);
            return -1;
        }
        write_int(s, spec, it->value);
        return 0;
    }
    if (!(value >= spec->min && value <= spec->max) || value != (double)(long long)value) {
        snprintf(err, err_len, "setting %s = %.17g is outside [%.0f, %.0f]", spec->name, value, spec->min, spec->max);
        return -1;
    }
    write_int(s, spec, (int)value);
    return 0;
}

void fs_settings_default(FsSettings *s) {
    memset(s, 0, sizeof(*s));
    char err[160];
    for (int i = 0; i < N_SETTINGS; ++i) {
        const int components = SETTINGS[i].kind == FS_SETTING_VEC3 ? 3 : 1;
        for (int a = 0; a < components; ++a) fs_setting_set(s, &SETTINGS[i], a, SETTINGS[i].default_value[a], err,
                                                            sizeof(err));
    }
}

/* ---------------------------------------------------------------- the output layers */
static const FsLayerSpec LAYERS[FS_LAYER_COUNT] = {
    [FS_LAYER_COMBINED] = {"combined", "W/(m2 sr)", "Linear RGB radiance; alpha = 1 - mean transmittance"},
    [FS_LAYER_TRANSMITTANCE] = {"transmittance", "", "Transmittance of the camera ray to the far side (0 on a surface)"},
    [FS_LAYER_EMISSION] = {"emission", "W/(m2 sr)", "Emission seen directly along the camera ray"},
    [FS_LAYER_SINGLE] = {"single", "W/(m2 sr)", "Single-scattered light"},
    [FS_LAYER_MULTIPLE] = {"multiple", "W/(m2 sr)", "Light scattered more than once"},
    [FS_LAYER_SURFACE] = {"surface", "W/(m2 sr)", "Light reflected by surfaces (triangles) towards the camera"},
    [FS_LAYER_DEPTH] = {"depth", "m",
                        "Distance along the camera ray to the first surface: the mean over the samples that hit "
                        "one, 1e10 where none did; alpha = the share that hit"},
};

const FsLayerSpec *fs_layer(int layer) { return layer >= 0 && layer < FS_LAYER_COUNT ? &LAYERS[layer] : NULL; }

const char *fs_layer_name(int layer) { return layer >= 0 && layer < FS_LAYER_COUNT ? LAYERS[layer].name : NULL; }

/* ---------------------------------------------------------------- the rows of lights and lamps */
static const FsRowField LIGHT_FIELDS[] = {
    {"position", FS_LIGHT_POSITION, 3, "m", "Centre of the lit voxel (x, y, z)", NULL},
    {"rgb", FS_LIGHT_RGB, 3, "W/sr", "Radiant intensity j V of the voxel, linear RGB", NULL},
    {"radius", FS_LIGHT_RADIUS, 1, "m", "Radius of the sphere inscribed in the voxel (spherical placement)", NULL},
};

static const FsSettingItem LAMP_TYPES[] = {
    {"point", FS_LAMP_POINT, "Point lamp: rgb is its intensity (W/sr)"},
    {"spot", FS_LAMP_SPOT, "Spot lamp: a point lamp inside a cone about direction"},
    {"sun", FS_LAMP_SUN, "Sun: parallel light along direction, rgb is its irradiance (W/m2)"},
    {"area", FS_LAMP_AREA, "Area lamp: a one-sided Lambertian emitter facing direction (BIASED: a point)"},
    {NULL, 0, NULL},
};

static const FsRowField LAMP_FIELDS[] = {
    {"type", FS_LAMP_TYPE, 1, "", "Which lamp, by the value of its type", LAMP_TYPES},
    {"position", FS_LAMP_POSITION, 3, "m", "Where it is (point, spot, area)", NULL},
    {"direction", FS_LAMP_DIRECTION, 3, "", "The way the light travels: spot axis, sun rays, area normal", NULL},
    {"rgb", FS_LAMP_RGB, 3, "W/sr or W/m2",
     "Point, spot: intensity (W/sr); area: on-axis intensity (W/sr); sun: irradiance (W/m2)", NULL},
    {"cos_outer", FS_LAMP_COS_OUTER, 1, "", "Spot: cosine of the half-angle of the cone's edge", NULL},
    {"cos_inner", FS_LAMP_COS_INNER, 1, "", "Spot: cosine of the half-angle where the blend to the edge starts",
     NULL},
};

const FsRowField *fs_light_fields(int *count) {
    if (count) *count = (int)(sizeof(LIGHT_FIELDS) / sizeof(LIGHT_FIELDS[0]));
    return LIGHT_FIELDS;
}

const FsRowField *fs_lamp_fields(int *count) {
    if (count) *count = (int)(sizeof(LAMP_FIELDS) / sizeof(LAMP_FIELDS[0]));
    return LAMP_FIELDS;
}
