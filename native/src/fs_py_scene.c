/* create()'s arguments into the core's scene (FsSceneDesc; the binding's half that builds
 * it, see fs_py.h): the cells, as one grid (each per-cell keyword an array) or as blocks
 * (each a list with an array, or None, per block, and block_offsets their places on the
 * lattice), every array checked against sigma_t's shape; the fire lights and their
 * light_index, the voxel placement offsets, the lamps (their rows of fs_settings.c's lamp
 * fields into FsLamp), the surfaces (triangles and their albedo); the settings and the
 * camera (fs_py_args.c), in that order, so the first bad argument is the one reported. The
 * core checks what needs the whole scene (blocks that overlap) and reports it as a
 * ValueError from create().
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fs_py.h"

/* The lamp type field's items (fs_settings.c). */
static const FsSettingItem *lamp_types(void) {
    int n;
    const FsRowField *fields = fs_lamp_fields(&n);
    for (int f = 0; f < n; ++f)
        if (fields[f].offset == FS_LAMP_TYPE) return fields[f].items;
    return NULL; /* not reached: the table has the type */
}

/* ------------------------------------------------------------------ the cells */
/* The scene's per-cell arrays: one grid (each keyword an array), or blocks (each keyword a
 * list with an array, or None, per block, and block_offsets the blocks' places on the
 * lattice). */
static const char *const CELL_NAMES[FS_PY_CELL_FIELDS] = {"sigma_t", "sigma_s",  "emission",
                                                          "solid",   "gradient", "light_index"};
/* Each field's dtype ('f' float32, 'i' int32) and dimensions: a value a cell, or 3 for
 * emission (RGB) and gradient (xyz). */
static const char CELL_DTYPES[FS_PY_CELL_FIELDS] = {'f', 'f', 'f', 'f', 'f', 'i'};
static const int CELL_NDIMS[FS_PY_CELL_FIELDS] = {3, 3, 4, 3, 4, 3};

static void cells_release(FsPyCells *c) {
    for (int i = 0; c->bufs && i < c->n_blocks * FS_PY_CELL_FIELDS; ++i) fs_py_buf_release(&c->bufs[i]);
    PyMem_Free(c->bufs);
    PyMem_Free(c->blocks);
    c->bufs = NULL;
    c->blocks = NULL;
}

/* Block k's (or the grid's) arrays: sigma_t first (its shape sets the others'), then each
 * other field of the shape, with 3 values a cell for emission and gradient. */
static int get_block(PyObject *const objs[FS_PY_CELL_FIELDS], int k, int listed, FsPyBuf *bufs, FsBlockDesc *d) {
    char name[FS_PY_CELL_FIELDS][48];
    for (int f = 0; f < FS_PY_CELL_FIELDS; ++f) {
        if (listed) snprintf(name[f], sizeof(name[f]), "%s[%d]", CELL_NAMES[f], k);
        else snprintf(name[f], sizeof(name[f]), "%s", CELL_NAMES[f]);
    }
    const int st = FS_PY_CELL_SIGMA_T;
    if (!objs[st] || objs[st] == Py_None) {
        PyErr_Format(PyExc_TypeError, "%s is required", name[st]);
        return -1;
    }
    if (fs_py_get_array(objs[st], name[st], 'f', 3, NULL, &bufs[st], 0)) return -1;
    const Py_ssize_t *sh = bufs[st].view.shape;
    Py_ssize_t shape[4] = {sh[0], sh[1], sh[2], 3};
    if (fs_py_check_grid_shape(shape, name[st])) return -1;
    for (int f = st + 1; f < FS_PY_CELL_FIELDS; ++f)
        if (fs_py_get_array(objs[f], name[f], CELL_DTYPES[f], CELL_NDIMS[f], shape, &bufs[f], 0)) return -1;
    for (int a = 0; a < 3; ++a) d->n[a] = (int)shape[a];
#define FS_CELLS(F) (bufs[F].held ? bufs[F].view.buf : NULL)
    d->sigma_t = (const float *)FS_CELLS(FS_PY_CELL_SIGMA_T);
    d->sigma_s = (const float *)FS_CELLS(FS_PY_CELL_SIGMA_S);
    d->emission = (const float *)FS_CELLS(FS_PY_CELL_EMISSION);
    d->solid = (const float *)FS_CELLS(FS_PY_CELL_SOLID);
    d->gradient = (const float *)FS_CELLS(FS_PY_CELL_GRADIENT);
    d->light_index = (const int32_t *)FS_CELLS(FS_PY_CELL_LIGHT_INDEX);
#undef FS_CELLS
    return 0;
}

/* The blocks' offsets: n triples of integers >= 0 (their cell (0, 0, 0) on the lattice). */
static int get_offsets(PyObject *o_offsets, FsPyCells *c) {
    int ok = o_offsets && o_offsets != Py_None && PySequence_Check(o_offsets) &&
             PySequence_Size(o_offsets) == c->n_blocks;
    if (!ok) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "block_offsets must be a sequence of %d (i, j, k) lattice cells, one per block",
                     c->n_blocks);
        return -1;
    }
    for (int k = 0; k < c->n_blocks; ++k) {
        PyObject *row = PySequence_GetItem(o_offsets, k);
        ok = row && PySequence_Check(row) && PySequence_Size(row) == 3;
        for (int a = 0; ok && a < 3; ++a) {
            PyObject *item = PySequence_GetItem(row, a);
            long x = item ? PyLong_AsLong(item) : -1;
            Py_XDECREF(item);
            ok = !(x == -1 && PyErr_Occurred()) && x >= 0 && x <= INT32_MAX;
            if (ok) c->blocks[k].offset[a] = (int)x;
        }
        Py_XDECREF(row);
        if (!ok) {
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "block_offsets[%d] must be three integers >= 0 (a lattice cell)", k);
            return -1;
        }
    }
    return 0;
}

/* The scene's cells into c (and sc): the arrays checked, and with blocks their offsets;
 * the core checks that the blocks do not overlap. */
static int get_cells(PyObject *const objs[FS_PY_CELL_FIELDS], PyObject *o_offsets, FsPyCells *c, FsSceneDesc *sc) {
    memset(c, 0, sizeof(*c));
    PyObject *sigma_t = objs[FS_PY_CELL_SIGMA_T];
    c->listed = sigma_t && (PyList_Check(sigma_t) || PyTuple_Check(sigma_t));
    Py_ssize_t n = c->listed ? PySequence_Size(sigma_t) : 1;
    if (n < 1 || n > 1 << 20) {
        PyErr_Format(PyExc_ValueError, "sigma_t holds %zd blocks, expected 1 to %d", n, 1 << 20);
        return -1;
    }
    if (!c->listed && o_offsets && o_offsets != Py_None) {
        PyErr_SetString(PyExc_ValueError, "block_offsets needs the cells as blocks (sigma_t a list of arrays)");
        return -1;
    }
    c->n_blocks = (int)n;
    c->bufs = (FsPyBuf *)PyMem_Calloc((size_t)n * FS_PY_CELL_FIELDS, sizeof(FsPyBuf));
    c->blocks = (FsBlockDesc *)PyMem_Calloc((size_t)n, sizeof(FsBlockDesc));
    if (!c->bufs || !c->blocks) { PyErr_NoMemory(); return -1; }
    if (!c->listed) {
        /* One grid: handed to the core as one block at offset 0, which it holds as the grid
         * (fs_grid_build; the core's own one-grid form of FsSceneDesc is for C callers). */
        if (get_block(objs, 0, 0, c->bufs, &c->blocks[0])) return -1;
        sc->blocks = c->blocks;
        sc->n_blocks = 1;
        return 0;
    }
    for (int f = 1; f < FS_PY_CELL_FIELDS; ++f) {
        PyObject *o = objs[f];
        if (o && o != Py_None && (!(PyList_Check(o) || PyTuple_Check(o)) || PySequence_Size(o) != n)) {
            PyErr_Format(PyExc_ValueError, "with the cells as blocks, %s must be None or a list of %zd arrays (or "
                         "None), one per block", CELL_NAMES[f], n);
            return -1;
        }
    }
    Py_ssize_t total = 0;
    for (int k = 0; k < c->n_blocks; ++k) {
        PyObject *items[FS_PY_CELL_FIELDS];
        for (int f = 0; f < FS_PY_CELL_FIELDS; ++f)
            items[f] = objs[f] && objs[f] != Py_None ? PySequence_GetItem(objs[f], k) : NULL;
        int status = get_block(items, k, 1, c->bufs + (size_t)k * FS_PY_CELL_FIELDS, &c->blocks[k]);
        for (int f = 0; f < FS_PY_CELL_FIELDS; ++f) Py_XDECREF(items[f]);
        if (status) return -1;
        Py_ssize_t cells = (Py_ssize_t)c->blocks[k].n[0] * c->blocks[k].n[1] * c->blocks[k].n[2];
        if (cells > FS_PY_MAX_VOXELS - total) {
            PyErr_SetString(PyExc_ValueError, "the blocks hold more than 2^31 voxels");
            return -1;
        }
        total += cells;
    }
    if (get_offsets(o_offsets, c)) return -1;
    sc->blocks = c->blocks;
    sc->n_blocks = c->n_blocks;
    return 0;
}

/* Every light_index entry is -1 or a light's number. */
static int check_light_index(const FsPyCells *c, Py_ssize_t n_lights) {
    for (int k = 0; k < c->n_blocks; ++k) {
        const FsPyBuf *b = &c->bufs[(size_t)k * FS_PY_CELL_FIELDS + FS_PY_CELL_LIGHT_INDEX];
        if (!b->held) continue;
        const int32_t *idx = (const int32_t *)b->view.buf;
        for (Py_ssize_t i = 0; i < b->view.len / 4; ++i)
            if (idx[i] < -1 || idx[i] >= n_lights) {
                if (c->listed)
                    PyErr_Format(PyExc_ValueError, "light_index[%d][%zd] = %d is not -1 or a light number below %zd", k,
                                 i, (int)idx[i], n_lights);
                else
                    PyErr_Format(PyExc_ValueError, "light_index[%zd] = %d is not -1 or a light number below %zd", i,
                                 (int)idx[i], n_lights);
                return -1;
            }
    }
    return 0;
}

int fs_py_create_args(const FsPyCreateObjects *o, FsPyCreateArgs *args) {
    memset(args, 0, sizeof(*args));
    if (get_cells(o->cells, o->block_offsets, &args->cells, &args->scene)) return -1;
    Py_ssize_t light_shape[2] = {-1, FS_LIGHT_FLOATS}, place_shape[2] = {-1, 3}, lamp_shape[2] = {-1, FS_LAMP_FLOATS};
    if (fs_py_get_array(o->lights, "lights", 'f', 2, light_shape, &args->lights, 0) ||
        fs_py_get_array(o->placement, "placement", 'f', 2, place_shape, &args->placement, 0) ||
        fs_py_get_array(o->lamps, "lamps", 'f', 2, lamp_shape, &args->lamps, 0))
        return -1;
    /* Surfaces: (n, 3, 3) vertices in metres and (n, 3) albedo, both or neither. */
    Py_ssize_t tri_shape[3] = {-1, 3, 3};
    if (fs_py_get_array(o->triangles, "triangles", 'f', 3, tri_shape, &args->triangles, 0)) return -1;
    Py_ssize_t n_tris = args->triangles.held ? args->triangles.view.shape[0] : 0;
    Py_ssize_t albedo_shape[2] = {n_tris, 3};
    if ((o->triangle_albedo && o->triangle_albedo != Py_None) != args->triangles.held) {
        PyErr_SetString(PyExc_ValueError, args->triangles.held
                                              ? "triangles need triangle_albedo, an (n, 3) float32 array"
                                              : "triangle_albedo was given without triangles");
        return -1;
    }
    if (fs_py_get_array(o->triangle_albedo, "triangle_albedo", 'f', 2, albedo_shape, &args->albedo, 0)) return -1;
    if (n_tris > FS_PY_MAX_TRIANGLES) {
        PyErr_Format(PyExc_ValueError, "triangles holds %zd triangles, more than %zd", n_tris, FS_PY_MAX_TRIANGLES);
        return -1;
    }
    if (args->albedo.held) {
        const float *rho = (const float *)args->albedo.view.buf;
        for (Py_ssize_t i = 0; i < 3 * n_tris; ++i)
            if (!(rho[i] >= 0.0f && rho[i] <= 1.0f)) {
                char msg[160];
                snprintf(msg, sizeof(msg), "triangle_albedo[%zd, %zd] = %g is outside [0, 1]", i / 3, i % 3,
                         (double)rho[i]);
                PyErr_SetString(PyExc_ValueError, msg);
                return -1;
            }
    }
    if (fs_py_parse_settings(o->settings, &args->settings) || fs_py_parse_camera(o->camera, &args->camera)) return -1;
    float one[3] = {1, 1, 1};
    memcpy(args->scene.spacing, one, sizeof(one));
    if ((o->min_corner && fs_py_vec3_value(o->min_corner, "min_corner", args->scene.min_corner)) ||
        (o->spacing && fs_py_vec3_value(o->spacing, "spacing", args->scene.spacing)))
        return -1;
    for (int a = 0; a < 3; ++a)
        if (!(args->scene.spacing[a] > 0)) {
            PyErr_SetString(PyExc_ValueError, "spacing must be > 0 on every axis");
            return -1;
        }
    Py_ssize_t n_lights = args->lights.held ? args->lights.view.shape[0] : 0;
    if (n_lights > FS_PY_MAX_LIGHTS) {
        PyErr_Format(PyExc_ValueError, "%zd lights is more than %d", n_lights, FS_PY_MAX_LIGHTS);
        return -1;
    }
    if (check_light_index(&args->cells, n_lights)) return -1;
    if (args->lights.held) {
        const float *L = (const float *)args->lights.view.buf;
        for (Py_ssize_t i = 0; i < n_lights; ++i) {
            const float *row = L + FS_LIGHT_FLOATS * i;
            if (row[FS_LIGHT_RGB] < 0 || row[FS_LIGHT_RGB + 1] < 0 || row[FS_LIGHT_RGB + 2] < 0 ||
                row[FS_LIGHT_RADIUS] < 0) {
                PyErr_Format(PyExc_ValueError, "light %zd has a negative intensity or radius", i);
                return -1;
            }
        }
    }
    Py_ssize_t n_lamps = args->lamps.held ? args->lamps.view.shape[0] : 0;
    if (n_lamps > 0) {
        args->lamp_array = (FsLamp *)PyMem_Calloc((size_t)n_lamps, sizeof(FsLamp));
        if (!args->lamp_array) { PyErr_NoMemory(); return -1; }
        const float *L = (const float *)args->lamps.view.buf;
        const FsSettingItem *types = lamp_types();
        for (Py_ssize_t i = 0; i < n_lamps; ++i) {
            const float *row = L + FS_LAMP_FLOATS * i;
            const FsSettingItem *type = types;
            while (type->name && (float)type->value != row[FS_LAMP_TYPE]) ++type;
            if (!type->name) {
                char msg[256], names[160] = "";
                for (const FsSettingItem *t = types; t->name; ++t) {
                    size_t used = strlen(names);
                    snprintf(names + used, sizeof(names) - used, "%s%d (%s)", used ? (t[1].name ? ", " : " or ") : "",
                             t->value, t->name);
                }
                snprintf(msg, sizeof(msg), "lamp %d type %g is not %s", (int)i, row[FS_LAMP_TYPE], names);
                PyErr_SetString(PyExc_ValueError, msg);
                return -1;
            }
            FsLamp *lp = &args->lamp_array[i];
            lp->type = type->value;
            for (int a = 0; a < 3; ++a) {
                lp->position[a] = row[FS_LAMP_POSITION + a];
                lp->direction[a] = row[FS_LAMP_DIRECTION + a];
                lp->rgb[a] = row[FS_LAMP_RGB + a];
                if (row[FS_LAMP_RGB + a] < 0) {
                    PyErr_Format(PyExc_ValueError, "lamp %zd has a negative colour", i);
                    return -1;
                }
            }
            lp->cos_outer = row[FS_LAMP_COS_OUTER];
            lp->cos_inner = row[FS_LAMP_COS_INNER];
            const float *dir = row + FS_LAMP_DIRECTION;
            double dl = (double)dir[0] * dir[0] + (double)dir[1] * dir[1] + (double)dir[2] * dir[2];
            if (lp->type != FS_LAMP_POINT && dl < 1e-12) {
                PyErr_Format(PyExc_ValueError, "lamp %zd (spot, sun or area) needs a direction", i);
                return -1;
            }
        }
    }
    args->scene.lights = args->lights.held ? (const float *)args->lights.view.buf : NULL;
    args->scene.n_lights = (int)n_lights;
    args->scene.placement = args->placement.held ? (const float *)args->placement.view.buf : NULL;
    args->scene.n_placement = args->placement.held ? (int)args->placement.view.shape[0] : 0;
    args->scene.lamps = args->lamp_array;
    args->scene.n_lamps = (int)n_lamps;
    args->scene.triangles = args->triangles.held ? (const float *)args->triangles.view.buf : NULL;
    args->scene.triangle_albedo = args->albedo.held ? (const float *)args->albedo.view.buf : NULL;
    args->scene.n_triangles = (int)n_tris;
    return 0;
}

void fs_py_create_args_release(FsPyCreateArgs *args) {
    cells_release(&args->cells);
    fs_py_buf_release(&args->lights);
    fs_py_buf_release(&args->placement);
    fs_py_buf_release(&args->lamps);
    fs_py_buf_release(&args->triangles);
    fs_py_buf_release(&args->albedo);
    PyMem_Free(args->lamp_array);
    args->lamp_array = NULL;
}
