/* CPython binding of the firesmoke core, on the stable ABI (limited API 3.11): one
 * abi3 build serves Python 3.11 (Blender 4.2-5.0) and 3.13 (Blender 5.1+).
 *
 * The only file that includes Python.h. Every input is checked here before the core
 * sees it: buffer format (float32 / int32), dimensions, C contiguity, finiteness,
 * settings (by the table in fs_settings.c: name, kind, range, enum items) and sizes that
 * fit in memory. A bad input is a Python exception
 * (TypeError, ValueError, MemoryError), never a crash of the host (Blender).
 * render_pass releases the GIL and returns after each pass, so the caller can show
 * progress and cancel between passes.
 */
#ifndef Py_LIMITED_API
#define Py_LIMITED_API 0x030B0000
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "firesmoke.h"
#include "fs_platform.h"

#define MAX_VOXELS ((Py_ssize_t)1 << 31)
#define MAX_LIGHTS 50000000
#define MAX_PIXELS ((Py_ssize_t)1 << 26) /* 8192 x 8192 */
#define MAX_TRIANGLES ((Py_ssize_t)1 << 24) /* 16.7 million: 1.3 GB of BVH, far beyond a room */

typedef struct {
    FsRenderer *renderer;
    int width, height;
    int busy;
} Handle;

static const char *CAPSULE = "firesmoke_native.Renderer";

/* ------------------------------------------------------------------ buffers */
typedef struct {
    Py_buffer view;
    int held;
} Buf;

static void buf_release(Buf *b) {
    if (b->held) PyBuffer_Release(&b->view);
    b->held = 0;
}

static int is_format(const char *fmt, char code) {
    if (!fmt) return code == 'B';
    if (fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@') fmt++;
    return fmt[0] == code && fmt[1] == '\0';
}

/* The largest magnitude of any float input (radiance, coefficient, coordinate). Products of
 * a few such inputs (a light's intensity times 1 / distance^2, a path's throughput) must stay
 * finite in the image's float32; FDS data and Blender lights sit many orders below it. */
#define INPUT_LIMIT 1e20

/* Gets a C-contiguous buffer of float32 ('f') or int32 ('i') with `ndim` dimensions;
 * shape entries < 0 are free, others must match. Checks that float data is finite and
 * within INPUT_LIMIT. */
static int get_array(PyObject *obj, const char *name, char code, int ndim, const Py_ssize_t *shape, Buf *out,
                     int writable) {
    out->held = 0;
    if (obj == NULL || obj == Py_None) return 0;
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &out->view, flags) != 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous %s array%s", name,
                     code == 'f' ? "float32" : "int32", writable ? " (writable)" : "");
        return -1;
    }
    out->held = 1;
    Py_buffer *v = &out->view;
    int ok_format = (code == 'f' && is_format(v->format, 'f')) ||
                    (code == 'i' && (is_format(v->format, 'i') || is_format(v->format, 'l')) && v->itemsize == 4);
    if (!ok_format || v->itemsize != 4) {
        PyErr_Format(PyExc_TypeError, "%s must have dtype %s, got format '%s'", name,
                     code == 'f' ? "float32" : "int32", v->format ? v->format : "B");
        buf_release(out);
        return -1;
    }
    if (v->ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s must have %d dimensions, got %d", name, ndim, v->ndim);
        buf_release(out);
        return -1;
    }
    for (int a = 0; a < ndim; ++a) {
        if (shape && shape[a] >= 0 && v->shape[a] != shape[a]) {
            PyErr_Format(PyExc_ValueError, "%s has size %zd on axis %d, expected %zd", name, v->shape[a], a,
                         shape[a]);
            buf_release(out);
            return -1;
        }
    }
    if (code == 'f' && !writable) {
        const float *f = (const float *)v->buf;
        Py_ssize_t n = v->len / 4;
        for (Py_ssize_t i = 0; i < n; ++i) {
            if (!isfinite(f[i])) {
                PyErr_Format(PyExc_ValueError, "%s holds a non-finite value (NaN or Inf) at flat index %zd", name, i);
                buf_release(out);
                return -1;
            }
            if (fabsf(f[i]) > (float)INPUT_LIMIT) {
                char value[32];
                snprintf(value, sizeof(value), "%.3g", (double)f[i]);
                PyErr_Format(PyExc_ValueError, "%s holds %s at flat index %zd, beyond the core's limit of 1e20 in "
                             "magnitude (larger values overflow the image's arithmetic)", name, value, i);
                buf_release(out);
                return -1;
            }
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ dict helpers */
static int dict_float(PyObject *d, const char *key, float *out, double lo, double hi) {
    PyObject *v = d ? PyDict_GetItemString(d, key) : NULL;
    if (!v) return 0;
    double x = PyFloat_AsDouble(v);
    if (x == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "setting %s must be a number", key);
        return -1;
    }
    if (!(x >= lo && x <= hi)) {
        char msg[256];
        snprintf(msg, sizeof(msg), "setting %s = %g is outside [%g, %g]", key, x, lo, hi);
        PyErr_SetString(PyExc_ValueError, msg);
        return -1;
    }
    *out = (float)x;
    return 0;
}

static int dict_int(PyObject *d, const char *key, int *out, long lo, long hi) {
    PyObject *v = d ? PyDict_GetItemString(d, key) : NULL;
    if (!v) return 0;
    long x = PyLong_AsLong(v);
    if (x == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "setting %s must be an integer", key);
        return -1;
    }
    if (x < lo || x > hi) {
        PyErr_Format(PyExc_ValueError, "setting %s = %ld is outside [%ld, %ld]", key, x, lo, hi);
        return -1;
    }
    *out = (int)x;
    return 0;
}

/* Three finite numbers (magnitude at most INPUT_LIMIT) from the sequence v, named key in
 * the error. */
static int vec3_value(PyObject *v, const char *key, float out[3]) {
    PyObject *seq = PySequence_Fast(v, "");
    if (!seq) {
        PyErr_Clear();
        PyErr_Format(PyExc_TypeError, "%s must be a sequence of 3 numbers", key);
        return -1;
    }
    int status = 0;
    if (PySequence_Size(seq) != 3) {
        PyErr_Format(PyExc_ValueError, "%s must have 3 numbers", key);
        status = -1;
    }
    for (Py_ssize_t a = 0; status == 0 && a < 3; ++a) {
        PyObject *item = PySequence_GetItem(seq, a);
        double x = item ? PyFloat_AsDouble(item) : -1.0;
        Py_XDECREF(item);
        if ((x == -1.0 && PyErr_Occurred()) || !isfinite(x) || fabs(x) > INPUT_LIMIT) {
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "%s must hold 3 finite numbers of magnitude at most 1e20", key);
            status = -1;
        } else {
            out[a] = (float)x;
        }
    }
    Py_DECREF(seq);
    return status;
}

/* A 3D grid of at least one cell per axis and at most MAX_VOXELS cells, named in the error. */
static int check_grid_shape(const Py_ssize_t *shape, const char *name) {
    if (shape[0] < 1 || shape[1] < 1 || shape[2] < 1 || shape[0] * shape[1] > MAX_VOXELS / shape[2]) {
        PyErr_Format(PyExc_ValueError, "%s shape (%zd, %zd, %zd) must be >= 1 and hold at most 2^31 voxels", name,
                     shape[0], shape[1], shape[2]);
        return -1;
    }
    return 0;
}

static int dict_vec3(PyObject *d, const char *key, float out[3], int required) {
    PyObject *v = d ? PyDict_GetItemString(d, key) : NULL;
    if (!v) {
        if (required) PyErr_Format(PyExc_KeyError, "%s is required", key);
        return required ? -1 : 0;
    }
    return vec3_value(v, key, out);
}

/* ------------------------------------------------------------------ settings (fs_settings.c's table) */
/* "a, b or c": an enum's item names, for messages. */
static void item_names(const FsSettingSpec *spec, char *out, size_t len) {
    out[0] = '\0';
    for (const FsSettingItem *it = spec->items; it && it->name; ++it) {
        size_t used = strlen(out);
        snprintf(out + used, len - used, "%s%s", used ? (it[1].name ? ", " : " or ") : "", it->name);
    }
}

static int store(FsSettings *s, const FsSettingSpec *spec, int component, double value) {
    char err[256];
    if (fs_setting_set(s, spec, component, value, err, sizeof(err)) == 0) return 0;
    PyErr_SetString(PyExc_ValueError, err);
    return -1;
}

/* One setting from Python, by its kind: a number (bool and int settings take integers,
 * float settings any real number), an enum's item name (or its value), a vec3's three
 * numbers; the range and the items are the table's. */
static int parse_setting(const FsSettingSpec *spec, PyObject *v, FsSettings *s) {
    if (spec->kind == FS_SETTING_ENUM && PyUnicode_Check(v)) {
        const char *name = PyUnicode_AsUTF8AndSize(v, NULL);
        const FsSettingItem *item = name ? fs_setting_item(spec, name) : NULL;
        if (!item) {
            char names[512];
            item_names(spec, names, sizeof(names));
            PyErr_Clear();
            PyErr_Format(PyExc_ValueError, "setting %s = %R is not one of %s", spec->name, v, names);
            return -1;
        }
        return store(s, spec, 0, item->value);
    }
    if (spec->kind == FS_SETTING_VEC3) {
        PyObject *seq = PyUnicode_Check(v) ? NULL : PySequence_Fast(v, "");
        if (!seq || PySequence_Size(seq) != 3) {
            PyErr_Clear();
            Py_XDECREF(seq);
            PyErr_Format(PyExc_TypeError, "setting %s must be a sequence of 3 numbers", spec->name);
            return -1;
        }
        int status = 0;
        for (Py_ssize_t a = 0; status == 0 && a < 3; ++a) {
            PyObject *item = PySequence_GetItem(seq, a);
            double x = item ? PyFloat_AsDouble(item) : -1.0;
            Py_XDECREF(item);
            if (x == -1.0 && PyErr_Occurred()) {
                PyErr_Clear();
                PyErr_Format(PyExc_TypeError, "setting %s must be a sequence of 3 numbers", spec->name);
                status = -1;
            } else {
                status = store(s, spec, (int)a, x);
            }
        }
        Py_DECREF(seq);
        return status;
    }
    if (spec->kind == FS_SETTING_FLOAT) {
        double x = PyFloat_AsDouble(v);
        if (x == -1.0 && PyErr_Occurred()) {
            PyErr_Clear();
            PyErr_Format(PyExc_TypeError, "setting %s must be a number", spec->name);
            return -1;
        }
        return store(s, spec, 0, x);
    }
    /* int, bool, or an enum by its value: anything with __index__ (numpy's integers too);
     * a bool setting also takes what converts to 0.0 or 1.0 (numpy's bool_). */
    if (spec->kind == FS_SETTING_BOOL && !PyLong_Check(v) && !PyUnicode_Check(v)) {
        double b = PyFloat_AsDouble(v); /* not __index__: numpy deprecates it for bool_ */
        if (!(b == -1.0 && PyErr_Occurred())) return store(s, spec, 0, b);
        PyErr_Clear();
    }
    PyObject *index = PyNumber_Index(v);
    double x = index ? PyLong_AsDouble(index) : -1.0; /* exact for every integer in range */
    Py_XDECREF(index);
    if (index && x == -1.0 && PyErr_Occurred()) { /* beyond a double: far outside any range */
        PyErr_Clear();
        x = HUGE_VAL;
    }
    if (!index) {
        PyErr_Clear();
        if (spec->kind == FS_SETTING_ENUM) {
            char names[512];
            item_names(spec, names, sizeof(names));
            PyErr_Format(PyExc_TypeError, "setting %s must be one of %s", spec->name, names);
        } else {
            PyErr_Format(PyExc_TypeError, "setting %s must be %s", spec->name,
                         spec->kind == FS_SETTING_BOOL ? "true or false" : "an integer");
        }
        return -1;
    }
    return store(s, spec, 0, x);
}

/* The settings dict onto the table's defaults: every key a setting of the table. */
static int parse_settings(PyObject *d, FsSettings *s) {
    fs_settings_default(s);
    if (!d || d == Py_None) return 0;
    if (!PyDict_Check(d)) {
        PyErr_SetString(PyExc_TypeError, "settings must be a dict");
        return -1;
    }
    PyObject *key, *value;
    Py_ssize_t pos = 0;
    while (PyDict_Next(d, &pos, &key, &value)) {
        const char *k = PyUnicode_Check(key) ? PyUnicode_AsUTF8AndSize(key, NULL) : NULL;
        const FsSettingSpec *spec = k ? fs_setting_find(k) : NULL;
        if (!spec) {
            PyErr_Clear();
            PyErr_Format(PyExc_KeyError, "unknown setting %R", key);
            return -1;
        }
        if (parse_setting(spec, value, s)) return -1;
    }
    return 0;
}

/* The lamp type field's items (fs_settings.c). */
static const FsSettingItem *lamp_types(void) {
    int n;
    const FsRowField *fields = fs_lamp_fields(&n);
    for (int f = 0; f < n; ++f)
        if (fields[f].offset == FS_LAMP_TYPE) return fields[f].items;
    return NULL; /* not reached: the table has the type */
}

static int parse_camera(PyObject *d, FsCamera *c) {
    if (!d || !PyDict_Check(d)) {
        PyErr_SetString(PyExc_TypeError, "camera must be a dict with position, forward, up, fov_y, width, height");
        return -1;
    }
    memset(c, 0, sizeof(*c));
    c->width = c->height = -1;
    c->fov_y = -1.0f;
    if (dict_vec3(d, "position", c->position, 1) || dict_vec3(d, "forward", c->forward, 1) ||
        dict_vec3(d, "up", c->up, 1) || dict_float(d, "fov_y", &c->fov_y, 1e-4, 3.1) ||
        dict_int(d, "width", &c->width, 1, 16384) || dict_int(d, "height", &c->height, 1, 16384))
        return -1;
    if (c->width < 0 || c->height < 0 || c->fov_y < 0) {
        PyErr_SetString(PyExc_KeyError, "camera needs width, height and fov_y");
        return -1;
    }
    if ((Py_ssize_t)c->width * c->height > MAX_PIXELS) {
        PyErr_Format(PyExc_MemoryError, "image of %d x %d pixels is larger than %zd pixels", c->width, c->height,
                     MAX_PIXELS);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ module functions */
static void handle_free(PyObject *capsule) {
    Handle *h = (Handle *)PyCapsule_GetPointer(capsule, CAPSULE);
    if (h) {
        fs_renderer_destroy(h->renderer);
        PyMem_Free(h);
    }
}

static Handle *get_handle(PyObject *obj) {
    Handle *h = (Handle *)PyCapsule_GetPointer(obj, CAPSULE);
    if (!h) {
        PyErr_Clear();
        PyErr_SetString(PyExc_TypeError, "expected a renderer handle from create()");
    }
    return h;
}

/* ------------------------------------------------------------------ the cells */
/* The scene's per-cell arrays: one grid (each keyword an array), or blocks (each keyword a
 * list with an array, or None, per block, and block_offsets the blocks' places on the
 * lattice). */
enum { CELL_SIGMA_T, CELL_SIGMA_S, CELL_EMISSION, CELL_SOLID, CELL_GRADIENT, CELL_LIGHT_INDEX, CELL_FIELDS };
static const char *const CELL_NAMES[CELL_FIELDS] = {"sigma_t", "sigma_s", "emission", "solid", "gradient",
                                                    "light_index"};

typedef struct {
    int listed;          /* the cells came as blocks */
    int n_blocks;
    Buf *bufs;           /* n_blocks x CELL_FIELDS */
    FsBlockDesc *blocks; /* n_blocks */
    Py_ssize_t shape[3]; /* one grid: its shape */
} Cells;

static void cells_release(Cells *c) {
    for (int i = 0; c->bufs && i < c->n_blocks * CELL_FIELDS; ++i) buf_release(&c->bufs[i]);
    PyMem_Free(c->bufs);
    PyMem_Free(c->blocks);
    c->bufs = NULL;
    c->blocks = NULL;
}

/* Block k's (or the grid's) arrays: sigma_t first (its shape sets the others'), then each
 * other field of the shape, with 3 values a cell for emission and gradient. */
static int get_block(PyObject *const objs[CELL_FIELDS], int k, int listed, Buf *bufs, FsBlockDesc *d) {
    char name[CELL_FIELDS][48];
    for (int f = 0; f < CELL_FIELDS; ++f) {
        if (listed) snprintf(name[f], sizeof(name[f]), "%s[%d]", CELL_NAMES[f], k);
        else snprintf(name[f], sizeof(name[f]), "%s", CELL_NAMES[f]);
    }
    if (!objs[CELL_SIGMA_T] || objs[CELL_SIGMA_T] == Py_None) {
        PyErr_Format(PyExc_TypeError, "%s is required", name[CELL_SIGMA_T]);
        return -1;
    }
    if (get_array(objs[CELL_SIGMA_T], name[CELL_SIGMA_T], 'f', 3, NULL, &bufs[CELL_SIGMA_T], 0)) return -1;
    const Py_ssize_t *sh = bufs[CELL_SIGMA_T].view.shape;
    Py_ssize_t shape[4] = {sh[0], sh[1], sh[2], 3};
    if (check_grid_shape(shape, name[CELL_SIGMA_T])) return -1;
    if (get_array(objs[CELL_SIGMA_S], name[CELL_SIGMA_S], 'f', 3, shape, &bufs[CELL_SIGMA_S], 0) ||
        get_array(objs[CELL_EMISSION], name[CELL_EMISSION], 'f', 4, shape, &bufs[CELL_EMISSION], 0) ||
        get_array(objs[CELL_SOLID], name[CELL_SOLID], 'f', 3, shape, &bufs[CELL_SOLID], 0) ||
        get_array(objs[CELL_GRADIENT], name[CELL_GRADIENT], 'f', 4, shape, &bufs[CELL_GRADIENT], 0) ||
        get_array(objs[CELL_LIGHT_INDEX], name[CELL_LIGHT_INDEX], 'i', 3, shape, &bufs[CELL_LIGHT_INDEX], 0))
        return -1;
    for (int a = 0; a < 3; ++a) d->n[a] = (int)shape[a];
#define FS_CELLS(F) (bufs[F].held ? bufs[F].view.buf : NULL)
    d->sigma_t = (const float *)FS_CELLS(CELL_SIGMA_T);
    d->sigma_s = (const float *)FS_CELLS(CELL_SIGMA_S);
    d->emission = (const float *)FS_CELLS(CELL_EMISSION);
    d->solid = (const float *)FS_CELLS(CELL_SOLID);
    d->gradient = (const float *)FS_CELLS(CELL_GRADIENT);
    d->light_index = (const int32_t *)FS_CELLS(CELL_LIGHT_INDEX);
#undef FS_CELLS
    return 0;
}

/* The blocks' offsets: n triples of integers >= 0 (their cell (0, 0, 0) on the lattice). */
static int get_offsets(PyObject *o_offsets, Cells *c) {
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
static int get_cells(PyObject *const objs[CELL_FIELDS], PyObject *o_offsets, Cells *c, FsSceneDesc *sc) {
    memset(c, 0, sizeof(*c));
    c->listed = objs[CELL_SIGMA_T] && (PyList_Check(objs[CELL_SIGMA_T]) || PyTuple_Check(objs[CELL_SIGMA_T]));
    Py_ssize_t n = c->listed ? PySequence_Size(objs[CELL_SIGMA_T]) : 1;
    if (n < 1 || n > 1 << 20) {
        PyErr_Format(PyExc_ValueError, "sigma_t holds %zd blocks, expected 1 to %d", n, 1 << 20);
        return -1;
    }
    if (!c->listed && o_offsets && o_offsets != Py_None) {
        PyErr_SetString(PyExc_ValueError, "block_offsets needs the cells as blocks (sigma_t a list of arrays)");
        return -1;
    }
    c->n_blocks = (int)n;
    c->bufs = (Buf *)PyMem_Calloc((size_t)n * CELL_FIELDS, sizeof(Buf));
    c->blocks = (FsBlockDesc *)PyMem_Calloc((size_t)n, sizeof(FsBlockDesc));
    if (!c->bufs || !c->blocks) { PyErr_NoMemory(); return -1; }
    if (!c->listed) {
        if (get_block(objs, 0, 0, c->bufs, &c->blocks[0])) return -1;
        const FsBlockDesc *d = &c->blocks[0];
        for (int a = 0; a < 3; ++a) c->shape[a] = d->n[a];
        sc->nx = d->n[0];
        sc->ny = d->n[1];
        sc->nz = d->n[2];
        sc->sigma_t = d->sigma_t;
        sc->sigma_s = d->sigma_s;
        sc->emission = d->emission;
        sc->solid = d->solid;
        sc->gradient = d->gradient;
        sc->light_index = d->light_index;
        return 0;
    }
    for (int f = 1; f < CELL_FIELDS; ++f) {
        PyObject *o = objs[f];
        if (o && o != Py_None && (!(PyList_Check(o) || PyTuple_Check(o)) || PySequence_Size(o) != n)) {
            PyErr_Format(PyExc_ValueError, "with the cells as blocks, %s must be None or a list of %zd arrays (or "
                         "None), one per block", CELL_NAMES[f], n);
            return -1;
        }
    }
    Py_ssize_t total = 0;
    for (int k = 0; k < c->n_blocks; ++k) {
        PyObject *items[CELL_FIELDS];
        for (int f = 0; f < CELL_FIELDS; ++f)
            items[f] = objs[f] && objs[f] != Py_None ? PySequence_GetItem(objs[f], k) : NULL;
        int status = get_block(items, k, 1, c->bufs + (size_t)k * CELL_FIELDS, &c->blocks[k]);
        for (int f = 0; f < CELL_FIELDS; ++f) Py_XDECREF(items[f]);
        if (status) return -1;
        Py_ssize_t cells = (Py_ssize_t)c->blocks[k].n[0] * c->blocks[k].n[1] * c->blocks[k].n[2];
        if (cells > MAX_VOXELS - total) {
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
static int check_light_index(const Cells *c, Py_ssize_t n_lights) {
    for (int k = 0; k < c->n_blocks; ++k) {
        const Buf *b = &c->bufs[(size_t)k * CELL_FIELDS + CELL_LIGHT_INDEX];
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

static PyObject *py_create(PyObject *self, PyObject *args, PyObject *kwargs) {
    (void)self;
    static char *kw[] = {"sigma_t", "sigma_s", "emission", "solid", "gradient", "light_index", "lights",
                         "placement", "lamps", "min_corner", "spacing", "camera", "settings", "triangles",
                         "triangle_albedo", "block_offsets", NULL};
    PyObject *o_st, *o_ss = NULL, *o_em = NULL, *o_solid = NULL, *o_grad = NULL, *o_li = NULL, *o_lights = NULL,
                    *o_place = NULL, *o_lamps = NULL, *o_corner = NULL, *o_spacing = NULL, *o_cam = NULL,
                    *o_set = NULL, *o_tris = NULL, *o_albedo = NULL, *o_offsets = NULL;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "O|OOOOOOOOOOOOOOO", kw, &o_st, &o_ss, &o_em, &o_solid, &o_grad,
                                     &o_li, &o_lights, &o_place, &o_lamps, &o_corner, &o_spacing, &o_cam, &o_set,
                                     &o_tris, &o_albedo, &o_offsets))
        return NULL;
    Buf lights = {0}, place = {0}, lamps = {0}, tris = {0}, albedo = {0};
    Cells cells;
    memset(&cells, 0, sizeof(cells));
    FsLamp *lamp_array = NULL;
    PyObject *result = NULL;
    FsSettings settings;
    FsCamera camera;
    FsSceneDesc scene;
    memset(&scene, 0, sizeof(scene));
    PyObject *const cell_objs[CELL_FIELDS] = {o_st, o_ss, o_em, o_solid, o_grad, o_li};
    if (get_cells(cell_objs, o_offsets, &cells, &scene)) goto done;
    Py_ssize_t light_shape[2] = {-1, FS_LIGHT_FLOATS}, place_shape[2] = {-1, 3}, lamp_shape[2] = {-1, FS_LAMP_FLOATS};
    if (get_array(o_lights, "lights", 'f', 2, light_shape, &lights, 0) ||
        get_array(o_place, "placement", 'f', 2, place_shape, &place, 0) ||
        get_array(o_lamps, "lamps", 'f', 2, lamp_shape, &lamps, 0))
        goto done;
    /* Surfaces: (n, 3, 3) vertices in metres and (n, 3) albedo, both or neither. */
    Py_ssize_t tri_shape[3] = {-1, 3, 3};
    if (get_array(o_tris, "triangles", 'f', 3, tri_shape, &tris, 0)) goto done;
    Py_ssize_t n_tris = tris.held ? tris.view.shape[0] : 0;
    Py_ssize_t albedo_shape[2] = {n_tris, 3};
    if ((o_albedo && o_albedo != Py_None) != tris.held) {
        PyErr_SetString(PyExc_ValueError, tris.held ? "triangles need triangle_albedo, an (n, 3) float32 array"
                                                    : "triangle_albedo was given without triangles");
        goto done;
    }
    if (get_array(o_albedo, "triangle_albedo", 'f', 2, albedo_shape, &albedo, 0)) goto done;
    if (n_tris > MAX_TRIANGLES) {
        PyErr_Format(PyExc_ValueError, "triangles holds %zd triangles, more than %zd", n_tris, MAX_TRIANGLES);
        goto done;
    }
    if (albedo.held) {
        const float *rho = (const float *)albedo.view.buf;
        for (Py_ssize_t i = 0; i < 3 * n_tris; ++i)
            if (!(rho[i] >= 0.0f && rho[i] <= 1.0f)) {
                char msg[160];
                snprintf(msg, sizeof(msg), "triangle_albedo[%zd, %zd] = %g is outside [0, 1]", i / 3, i % 3,
                         (double)rho[i]);
                PyErr_SetString(PyExc_ValueError, msg);
                goto done;
            }
    }
    if (parse_settings(o_set, &settings) || parse_camera(o_cam, &camera)) goto done;
    float one[3] = {1, 1, 1};
    memcpy(scene.spacing, one, sizeof(one));
    if ((o_corner && vec3_value(o_corner, "min_corner", scene.min_corner)) ||
        (o_spacing && vec3_value(o_spacing, "spacing", scene.spacing)))
        goto done;
    for (int a = 0; a < 3; ++a)
        if (!(scene.spacing[a] > 0)) {
            PyErr_SetString(PyExc_ValueError, "spacing must be > 0 on every axis");
            goto done;
        }
    Py_ssize_t n_lights = lights.held ? lights.view.shape[0] : 0;
    if (n_lights > MAX_LIGHTS) {
        PyErr_Format(PyExc_ValueError, "%zd lights is more than %d", n_lights, MAX_LIGHTS);
        goto done;
    }
    if (check_light_index(&cells, n_lights)) goto done;
    if (lights.held) {
        const float *L = (const float *)lights.view.buf;
        for (Py_ssize_t i = 0; i < n_lights; ++i) {
            const float *row = L + FS_LIGHT_FLOATS * i;
            if (row[FS_LIGHT_RGB] < 0 || row[FS_LIGHT_RGB + 1] < 0 || row[FS_LIGHT_RGB + 2] < 0 ||
                row[FS_LIGHT_RADIUS] < 0) {
                PyErr_Format(PyExc_ValueError, "light %zd has a negative intensity or radius", i);
                goto done;
            }
        }
    }
    Py_ssize_t n_lamps = lamps.held ? lamps.view.shape[0] : 0;
    if (n_lamps > 0) {
        lamp_array = (FsLamp *)PyMem_Calloc((size_t)n_lamps, sizeof(FsLamp));
        if (!lamp_array) { PyErr_NoMemory(); goto done; }
        const float *L = (const float *)lamps.view.buf;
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
                goto done;
            }
            FsLamp *lp = &lamp_array[i];
            lp->type = type->value;
            for (int a = 0; a < 3; ++a) {
                lp->position[a] = row[FS_LAMP_POSITION + a];
                lp->direction[a] = row[FS_LAMP_DIRECTION + a];
                lp->rgb[a] = row[FS_LAMP_RGB + a];
                if (row[FS_LAMP_RGB + a] < 0) {
                    PyErr_Format(PyExc_ValueError, "lamp %zd has a negative colour", i);
                    goto done;
                }
            }
            lp->cos_outer = row[FS_LAMP_COS_OUTER];
            lp->cos_inner = row[FS_LAMP_COS_INNER];
            const float *dir = row + FS_LAMP_DIRECTION;
            double dl = (double)dir[0] * dir[0] + (double)dir[1] * dir[1] + (double)dir[2] * dir[2];
            if (lp->type != FS_LAMP_POINT && dl < 1e-12) {
                PyErr_Format(PyExc_ValueError, "lamp %zd (spot, sun or area) needs a direction", i);
                goto done;
            }
        }
    }
    scene.lights = lights.held ? (const float *)lights.view.buf : NULL;
    scene.n_lights = (int)n_lights;
    scene.placement = place.held ? (const float *)place.view.buf : NULL;
    scene.n_placement = place.held ? (int)place.view.shape[0] : 0;
    scene.lamps = lamp_array;
    scene.n_lamps = (int)n_lamps;
    scene.triangles = tris.held ? (const float *)tris.view.buf : NULL;
    scene.triangle_albedo = albedo.held ? (const float *)albedo.view.buf : NULL;
    scene.n_triangles = (int)n_tris;
    char err[256] = {0};
    FsRenderer *r;
    Py_BEGIN_ALLOW_THREADS
    r = fs_renderer_create(&scene, &camera, &settings, err, sizeof(err));
    Py_END_ALLOW_THREADS
    if (!r) {
        if (strstr(err, "out of memory")) PyErr_Format(PyExc_MemoryError, "%s", err);
        else PyErr_Format(PyExc_ValueError, "%s", err);
        goto done;
    }
    Handle *h = (Handle *)PyMem_Calloc(1, sizeof(Handle));
    if (!h) {
        fs_renderer_destroy(r);
        PyErr_NoMemory();
        goto done;
    }
    h->renderer = r;
    h->width = camera.width;
    h->height = camera.height;
    result = PyCapsule_New(h, CAPSULE, handle_free);
    if (!result) {
        fs_renderer_destroy(r);
        PyMem_Free(h);
    }
done:
    cells_release(&cells);
    buf_release(&lights); buf_release(&place); buf_release(&lamps);
    buf_release(&tris); buf_release(&albedo);
    PyMem_Free(lamp_array);
    return result;
}

typedef struct {
    FsRenderer *renderer;
    int samples;
    const int32_t *per_pixel;
} PassArgs;

static void pass_main(void *context, int item, int thread) {
    (void)item;
    (void)thread;
    PassArgs *a = (PassArgs *)context;
    if (a->per_pixel)
        fs_renderer_pass_pixels(a->renderer, a->per_pixel);
    else
        fs_renderer_pass(a->renderer, a->samples);
}

#define CANCEL_POLL_S 0.05 /* how often a running pass asks Python's cancel callback */

/* One pass, uniform (per_pixel NULL: `samples` each) or adaptive, with the GIL released;
 * refused while another thread renders on this handle. With a cancel callback the pass
 * runs on a thread of its own while this one calls cancel() every CANCEL_POLL_S seconds;
 * a true answer (or an exception, raised once the pass has stopped) stops the pass after
 * the pixels its threads are on. Returns the fewest samples any pixel has. */
static PyObject *run_pass(Handle *h, int samples, const int32_t *per_pixel, PyObject *cancel) {
    if (h->busy) {
        PyErr_SetString(PyExc_RuntimeError, "this renderer is already rendering a pass in another thread");
        return NULL;
    }
    if (cancel == Py_None) cancel = NULL;
    if (cancel && !PyCallable_Check(cancel)) {
        PyErr_SetString(PyExc_TypeError, "cancel must be a callable returning true to stop the pass, or None");
        return NULL;
    }
    h->busy = 1;
    PassArgs args = {h->renderer, samples, per_pixel};
    fs_renderer_cancel(h->renderer, 0);
    FsTask *task = NULL;
    if (cancel) {
        Py_BEGIN_ALLOW_THREADS
        task = fs_task_start(pass_main, &args);
        Py_END_ALLOW_THREADS
    }
    int failed = 0;
    if (!task) {
        /* No callback (or no thread could be started): the pass on this thread. */
        Py_BEGIN_ALLOW_THREADS
        pass_main(&args, 0, 0);
        Py_END_ALLOW_THREADS
    } else {
        for (;;) {
            int done;
            Py_BEGIN_ALLOW_THREADS
            done = fs_task_wait(task, CANCEL_POLL_S);
            Py_END_ALLOW_THREADS
            if (done) break;
            if (failed) continue; /* cancelled already: wait for the pass to stop */
            PyObject *answer = PyObject_CallNoArgs(cancel);
            int stop = answer ? PyObject_IsTrue(answer) : -1;
            Py_XDECREF(answer);
            if (stop < 0) failed = 1; /* the exception stays set; the pass must stop first */
            if (stop != 0) fs_renderer_cancel(h->renderer, 1);
        }
    }
    fs_renderer_cancel(h->renderer, 0);
    h->busy = 0;
    if (failed) return NULL;
    return PyLong_FromUnsignedLongLong(fs_renderer_stats(h->renderer).samples);
}

static PyObject *py_render_pass(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *cancel = NULL;
    int samples;
    if (!PyArg_ParseTuple(args, "Oi|O", &cap, &samples, &cancel)) return NULL;
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    if (samples < 1 || samples > 1 << 20) {
        PyErr_Format(PyExc_ValueError, "samples per pass %d must be in 1..%d", samples, 1 << 20);
        return NULL;
    }
    return run_pass(h, samples, NULL, cancel);
}

static PyObject *py_set_camera(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *o_cam;
    if (!PyArg_ParseTuple(args, "OO", &cap, &o_cam)) return NULL;
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    if (h->busy) {
        PyErr_SetString(PyExc_RuntimeError, "this renderer is rendering a pass in another thread");
        return NULL;
    }
    FsCamera camera;
    if (parse_camera(o_cam, &camera)) return NULL;
    char err[256] = "";
    if (fs_renderer_set_camera(h->renderer, &camera, err, sizeof(err))) {
        PyErr_SetString(strstr(err, "out of memory") ? PyExc_MemoryError : PyExc_ValueError, err);
        return NULL;
    }
    h->width = camera.width;
    h->height = camera.height;
    Py_RETURN_NONE;
}

static PyObject *py_render_pixels(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *counts, *cancel = NULL;
    if (!PyArg_ParseTuple(args, "OO|O", &cap, &counts, &cancel)) return NULL;
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    Py_ssize_t shape[2] = {h->height, h->width};
    Buf b;
    if (get_array(counts, "samples_per_pixel", 'i', 2, shape, &b, 0)) return NULL;
    const int32_t *c = (const int32_t *)b.view.buf;
    for (Py_ssize_t i = 0; i < (Py_ssize_t)h->width * h->height; ++i) {
        if (c[i] < 0 || c[i] > 1 << 20) {
            PyErr_Format(PyExc_ValueError, "samples_per_pixel[%zd, %zd] = %d must be in 0..%d", i / h->width,
                         i % h->width, c[i], 1 << 20);
            buf_release(&b);
            return NULL;
        }
    }
    PyObject *result = run_pass(h, 0, c, cancel);
    buf_release(&b);
    return result;
}

/* The handle and a writable float32 `out` of the given shape, ready to be filled: NULL
 * (with the error set, nothing held) if either is wrong or a pass is rendering. */
static Handle *begin_read(PyObject *cap, PyObject *out, int ndim, const Py_ssize_t *tail, Buf *b) {
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    Py_ssize_t shape[3] = {h->height, h->width, ndim > 2 ? tail[0] : 0};
    if (get_array(out, "out", 'f', ndim, shape, b, 1)) return NULL;
    if (h->busy) {
        buf_release(b);
        PyErr_SetString(PyExc_RuntimeError, "cannot read while a pass is rendering");
        return NULL;
    }
    return h;
}

static PyObject *py_read(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *out;
    int layer;
    if (!PyArg_ParseTuple(args, "OiO", &cap, &layer, &out)) return NULL;
    if (!get_handle(cap)) return NULL;
    if (layer < 0 || layer >= FS_LAYER_COUNT) {
        PyErr_Format(PyExc_ValueError, "layer %d outside 0..%d", layer, FS_LAYER_COUNT - 1);
        return NULL;
    }
    const Py_ssize_t channels = 4;
    Buf b;
    Handle *h = begin_read(cap, out, 3, &channels, &b);
    if (!h) return NULL;
    fs_renderer_read(h->renderer, layer, (float *)b.view.buf);
    /* Inputs are bounded, but a setting such as light_scale multiplies them: a mean beyond
     * float32 is an error, never an Inf pixel handed to the caller. */
    const float *px = (const float *)b.view.buf;
    Py_ssize_t n = b.view.len / 4, bad = -1;
    for (Py_ssize_t i = 0; i < n && bad < 0; ++i)
        if (!isfinite(px[i])) bad = i;
    buf_release(&b);
    if (bad >= 0) {
        PyErr_Format(PyExc_OverflowError, "the %s layer overflowed float32 at pixel (row %zd, column %zd): the "
                     "lights, lamps, world or light scale are too bright to represent; lower them",
                     fs_layer_name(layer), bad / 4 / h->width, bad / 4 % h->width);
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyObject *py_read_seconds(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *out;
    if (!PyArg_ParseTuple(args, "OO", &cap, &out)) return NULL;
    Buf b;
    Handle *h = begin_read(cap, out, 2, NULL, &b);
    if (!h) return NULL;
    fs_renderer_read_seconds(h->renderer, (float *)b.view.buf);
    buf_release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_stats(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    FsStats s = fs_renderer_stats(h->renderer);
    return Py_BuildValue("{s:K,s:K,s:K,s:K,s:K,s:K,s:d,s:K,s:d,s:K,s:K,s:K}", "samples", (unsigned long long)s.samples,
                         "negative_sigma_s", (unsigned long long)s.negative_sigma_s, "empty_bricks",
                         (unsigned long long)s.empty_bricks, "total_bricks", (unsigned long long)s.total_bricks,
                         "cache_lookups", (unsigned long long)s.cache_lookups, "cache_hits",
                         (unsigned long long)s.cache_hits, "cache_build_seconds", s.cache_build_seconds,
                         "cache_photons", (unsigned long long)s.cache_photons, "cache_noise", s.cache_noise,
                         "grid_blocks", (unsigned long long)s.grid_blocks, "grid_cells",
                         (unsigned long long)s.grid_cells, "grid_bytes", (unsigned long long)s.grid_bytes);
}

static PyObject *py_sample_hg(PyObject *self, PyObject *args) {
    (void)self;
    float g, u, v, out[3];
    if (!PyArg_ParseTuple(args, "fff", &g, &u, &v)) return NULL;
    if (!(g > -1.0f && g < 1.0f) || !(u >= 0 && u <= 1) || !(v >= 0 && v <= 1)) {
        PyErr_SetString(PyExc_ValueError, "need -1 < g < 1 and u, v in [0, 1]");
        return NULL;
    }
    fs_sample_hg(g, u, v, out);
    return Py_BuildValue("(fff)", out[0], out[1], out[2]);
}

static PyObject *py_hg_pdf(PyObject *self, PyObject *args) {
    (void)self;
    float g, mu;
    if (!PyArg_ParseTuple(args, "ff", &g, &mu)) return NULL;
    return PyFloat_FromDouble(fs_hg_pdf(g, mu));
}

static PyObject *py_sequence(PyObject *self, PyObject *args) {
    (void)self;
    const char *name;
    unsigned int index;
    if (!PyArg_ParseTuple(args, "sI", &name, &index)) return NULL;
    if (strcmp(name, "sobol2") == 0) return PyLong_FromUnsignedLong(fs_sobol2(index));
    if (strcmp(name, "van_der_corput") == 0) return PyLong_FromUnsignedLong(fs_van_der_corput(index));
    PyErr_Format(PyExc_ValueError, "unknown sequence %s", name);
    return NULL;
}

static PyObject *py_sample_ball(PyObject *self, PyObject *args) {
    (void)self;
    unsigned int seed, stream, index;
    if (!PyArg_ParseTuple(args, "III", &seed, &stream, &index)) return NULL;
    float out[3];
    fs_sample_ball(seed, stream, index, out);
    return Py_BuildValue("(fff)", out[0], out[1], out[2]);
}

static PyObject *py_select_light(PyObject *self, PyObject *args) {
    (void)self;
    unsigned int counter;
    float rotation;
    int n;
    if (!PyArg_ParseTuple(args, "Ifi", &counter, &rotation, &n)) return NULL;
    if (n < 1 || !(rotation >= 0 && rotation < 1)) {
        PyErr_SetString(PyExc_ValueError, "need n >= 1 and 0 <= rotation < 1");
        return NULL;
    }
    return PyLong_FromLong(fs_select_light(counter, rotation, n));
}

/* ------------------------------------------------------------------ the tables, for Python */
/* d[key] = value, stealing value; -1 if value is NULL or the store fails. */
static int put(PyObject *d, const char *key, PyObject *value) {
    if (!value) return -1;
    int status = PyDict_SetItemString(d, key, value);
    Py_DECREF(value);
    return status;
}

static PyObject *items_tuple(const FsSettingItem *items) {
    Py_ssize_t n = 0;
    while (items && items[n].name) ++n;
    PyObject *out = PyTuple_New(n);
    for (Py_ssize_t i = 0; out && i < n; ++i) {
        PyObject *item = Py_BuildValue("{s:s,s:i,s:s}", "name", items[i].name, "value", items[i].value,
                                       "description", items[i].description);
        if (!item) {
            Py_CLEAR(out);
            break;
        }
        PyTuple_SetItem(out, i, item);
    }
    return out;
}

static PyObject *setting_dict(const FsSettingSpec *spec) {
    static const char *KINDS[] = {"int", "float", "bool", "enum", "vec3"};
    PyObject *d = PyDict_New();
    if (!d) return NULL;
    PyObject *def, *lo = Py_None, *hi = Py_None;
    const double *v = spec->default_value;
    int bounded = 1;
    switch (spec->kind) {
    case FS_SETTING_INT:
        def = PyLong_FromLong((long)v[0]);
        lo = PyLong_FromLong((long)spec->min);
        hi = PyLong_FromLong((long)spec->max);
        break;
    case FS_SETTING_FLOAT:
        def = PyFloat_FromDouble(v[0]);
        lo = PyFloat_FromDouble(spec->min);
        hi = PyFloat_FromDouble(spec->max);
        break;
    case FS_SETTING_BOOL:
        def = PyBool_FromLong(v[0] != 0);
        bounded = 0;
        break;
    case FS_SETTING_ENUM: {
        const FsSettingItem *it = spec->items;
        while (it->name && it->value != (int)v[0]) ++it; /* the first item of the default's value */
        def = PyUnicode_FromString(it->name ? it->name : "");
        bounded = 0;
        break;
    }
    default: /* FS_SETTING_VEC3 */
        def = Py_BuildValue("(ddd)", v[0], v[1], v[2]);
        lo = PyFloat_FromDouble(spec->min);
        hi = PyFloat_FromDouble(spec->max);
        break;
    }
    if (!bounded) {
        Py_INCREF(Py_None);
        Py_INCREF(Py_None);
    }
    if (put(d, "name", PyUnicode_FromString(spec->name)) || put(d, "kind", PyUnicode_FromString(KINDS[spec->kind])) ||
        put(d, "default", def) || put(d, "min", lo) || put(d, "max", hi) ||
        put(d, "unit", PyUnicode_FromString(spec->unit)) ||
        put(d, "description", PyUnicode_FromString(spec->description)) || put(d, "items", items_tuple(spec->items))) {
        Py_DECREF(d);
        return NULL;
    }
    return d;
}

static PyObject *py_settings(PyObject *self, PyObject *args) {
    (void)self;
    (void)args;
    int n;
    const FsSettingSpec *table = fs_settings_table(&n);
    PyObject *out = PyTuple_New(n);
    for (int i = 0; out && i < n; ++i) {
        PyObject *d = setting_dict(&table[i]);
        if (!d) {
            Py_CLEAR(out);
            break;
        }
        PyTuple_SetItem(out, i, d);
    }
    return out;
}

static PyObject *fields_tuple(const FsRowField *fields, int n) {
    PyObject *out = PyTuple_New(n);
    for (int i = 0; out && i < n; ++i) {
        PyObject *d = Py_BuildValue("{s:s,s:i,s:i,s:s,s:s}", "name", fields[i].name, "offset", fields[i].offset,
                                    "width", fields[i].width, "unit", fields[i].unit, "description",
                                    fields[i].description);
        if (!d || put(d, "items", items_tuple(fields[i].items))) {
            Py_XDECREF(d);
            Py_CLEAR(out);
            break;
        }
        PyTuple_SetItem(out, i, d);
    }
    return out;
}

static PyObject *py_light_fields(PyObject *self, PyObject *args) {
    (void)self;
    (void)args;
    int n;
    const FsRowField *fields = fs_light_fields(&n);
    return fields_tuple(fields, n);
}

static PyObject *py_lamp_fields(PyObject *self, PyObject *args) {
    (void)self;
    (void)args;
    int n;
    const FsRowField *fields = fs_lamp_fields(&n);
    return fields_tuple(fields, n);
}

static PyObject *py_layer_table(PyObject *self, PyObject *args) {
    (void)self;
    (void)args;
    PyObject *out = PyTuple_New(FS_LAYER_COUNT);
    for (int l = 0; out && l < FS_LAYER_COUNT; ++l) {
        const FsLayerSpec *spec = fs_layer(l);
        if (!spec->name) { /* a layer added to the enum without its row in fs_settings.c */
            PyErr_Format(PyExc_RuntimeError, "layer %d has no row in the core's layer table", l);
            Py_CLEAR(out);
            break;
        }
        PyObject *d = Py_BuildValue("{s:s,s:s,s:s}", "name", spec->name, "unit", spec->unit, "description",
                                    spec->description);
        if (!d) {
            Py_CLEAR(out);
            break;
        }
        PyTuple_SetItem(out, l, d);
    }
    return out;
}

static PyObject *py_check_settings(PyObject *self, PyObject *arg) {
    (void)self;
    FsSettings settings;
    if (parse_settings(arg, &settings)) return NULL;
    Py_RETURN_NONE;
}

static PyObject *py_segments_blocked(PyObject *self, PyObject *args, PyObject *kwargs) {
    (void)self;
    static char *kw[] = {"solid", "min_corner", "spacing", "origin", "points", NULL};
    PyObject *o_solid, *o_corner, *o_spacing, *o_origin, *o_points;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOO", kw, &o_solid, &o_corner, &o_spacing, &o_origin,
                                     &o_points))
        return NULL;
    Buf solid = {0}, points = {0};
    PyObject *result = NULL;
    float corner[3], spacing[3], origin[3];
    Py_ssize_t point_shape[2] = {-1, 3};
    if (get_array(o_solid, "solid", 'f', 3, NULL, &solid, 0) ||
        get_array(o_points, "points", 'f', 2, point_shape, &points, 0))
        goto done;
    if (!solid.held || !points.held) {
        PyErr_SetString(PyExc_TypeError, "solid and points are required");
        goto done;
    }
    if (check_grid_shape(solid.view.shape, "solid") || vec3_value(o_corner, "min_corner", corner) ||
        vec3_value(o_spacing, "spacing", spacing) || vec3_value(o_origin, "origin", origin))
        goto done;
    Py_ssize_t n = points.view.shape[0];
    if (!(result = PyBytes_FromStringAndSize(NULL, n))) goto done;
    char err[256] = "";
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = fs_segments_blocked((int)solid.view.shape[0], (int)solid.view.shape[1], (int)solid.view.shape[2], corner,
                                 spacing, (const float *)solid.view.buf, origin, (const float *)points.view.buf,
                                 (size_t)n, (uint8_t *)PyBytes_AsString(result), err, sizeof(err));
    Py_END_ALLOW_THREADS
    if (status) {
        PyErr_SetString(PyExc_ValueError, err);
        Py_CLEAR(result);
    }
done:
    buf_release(&solid);
    buf_release(&points);
    return result;
}

static PyObject *py_optical_depths(PyObject *self, PyObject *args, PyObject *kwargs) {
    (void)self;
    static char *kw[] = {"sigma_t", "min_corner", "spacing", "rays", "interpolation", "solid", NULL};
    PyObject *o_st, *o_corner, *o_spacing, *o_rays, *o_solid = NULL;
    int interpolation = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOO|iO", kw, &o_st, &o_corner, &o_spacing, &o_rays, &interpolation,
                                     &o_solid))
        return NULL;
    Buf st = {0}, rays = {0}, solid = {0};
    PyObject *result = NULL;
    float corner[3], spacing[3];
    Py_ssize_t ray_shape[2] = {-1, 6};
    if (get_array(o_st, "sigma_t", 'f', 3, NULL, &st, 0) || get_array(o_rays, "rays", 'f', 2, ray_shape, &rays, 0))
        goto done;
    if (!st.held || !rays.held) {
        PyErr_SetString(PyExc_TypeError, "sigma_t and rays are required");
        goto done;
    }
    if (check_grid_shape(st.view.shape, "sigma_t")) goto done;
    Py_ssize_t shape[3] = {st.view.shape[0], st.view.shape[1], st.view.shape[2]};
    if (get_array(o_solid, "solid", 'f', 3, shape, &solid, 0)) goto done;
    if (interpolation < 0 || interpolation > 1) {
        PyErr_Format(PyExc_ValueError, "interpolation = %d is outside [0, 1]", interpolation);
        goto done;
    }
    if (vec3_value(o_corner, "min_corner", corner) || vec3_value(o_spacing, "spacing", spacing)) goto done;
    Py_ssize_t n = rays.view.shape[0];
    if (!(result = PyBytes_FromStringAndSize(NULL, n * (Py_ssize_t)sizeof(double)))) goto done;
    char err[256] = "";
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = fs_optical_depths((int)shape[0], (int)shape[1], (int)shape[2], corner, spacing,
                               (const float *)st.view.buf, solid.held ? (const float *)solid.view.buf : NULL,
                               interpolation, (const float *)rays.view.buf, (size_t)n,
                               (double *)(void *)PyBytes_AsString(result), err, sizeof(err));
    Py_END_ALLOW_THREADS
    if (status) {
        PyErr_SetString(PyExc_ValueError, err);
        Py_CLEAR(result);
    }
done:
    buf_release(&st);
    buf_release(&rays);
    buf_release(&solid);
    return result;
}

static PyObject *py_layers(PyObject *self, PyObject *args) {
    (void)self;
    (void)args;
    PyObject *names = PyTuple_New(FS_LAYER_COUNT);
    if (!names) return NULL;
    for (int l = 0; l < FS_LAYER_COUNT; ++l) {
        const char *text = fs_layer_name(l);
        PyObject *name = text ? PyUnicode_FromString(text) : NULL;
        if (!text) PyErr_Format(PyExc_RuntimeError, "layer %d has no row in the core's layer table", l);
        if (!name) {
            Py_DECREF(names);
            return NULL;
        }
        PyTuple_SetItem(names, l, name);
    }
    return names;
}

static PyMethodDef METHODS[] = {
    {"layers", py_layers, METH_NOARGS, "layers() -> the output layers' names, in the order read() numbers them"},
    {"layer_table", py_layer_table, METH_NOARGS,
     "layer_table() -> one dict per output layer, in read()'s order: name, unit, description"},
    {"settings", py_settings, METH_NOARGS,
     "settings() -> the settings table: one dict per setting (name, kind 'int'/'float'/'bool'/'enum'/'vec3', "
     "default, min, max (None for bool and enum), unit, description, items: ({name, value, description}, ...))"},
    {"check_settings", py_check_settings, METH_O,
     "check_settings(dict) -> None, or the error create() would raise for these settings"},
    {"light_fields", py_light_fields, METH_NOARGS,
     "light_fields() -> the fields of a fire-light row: ({name, offset, width, unit, description, items}, ...)"},
    {"lamp_fields", py_lamp_fields, METH_NOARGS,
     "lamp_fields() -> the fields of a lamp row: ({name, offset, width, unit, description, items}, ...)"},
    {"optical_depths", (PyCFunction)(void (*)(void))py_optical_depths, METH_VARARGS | METH_KEYWORDS,
     "optical_depths(sigma_t, min_corner, spacing, rays, interpolation=0, solid=None) -> bytes of float64: per ray "
     "(n, 6) float32 (origin, unit direction), the optical depth along it through the grid walker"},
    {"segments_blocked", (PyCFunction)(void (*)(void))py_segments_blocked, METH_VARARGS | METH_KEYWORDS,
     "segments_blocked(solid, min_corner, spacing, origin, points) -> bytes: per point (n, 3) float32, 1 if the "
     "segment from origin to it crosses a solid cell other than its own (the grid walker)"},
    {"sample_ball", py_sample_ball, METH_VARARGS, "sample_ball(seed, stream, index) -> point in the unit ball"},
    {"select_light", py_select_light, METH_VARARGS, "select_light(counter, rotation, n) -> light number"},
    {"create", (PyCFunction)(void (*)(void))py_create, METH_VARARGS | METH_KEYWORDS,
     "create(sigma_t, sigma_s=None, emission=None, solid=None, gradient=None, light_index=None, lights=None, "
     "placement=None, lamps=None, min_corner=(0,0,0), spacing=(1,1,1), camera={...}, settings={...}, "
     "triangles=None (n, 3, 3) float32 m, triangle_albedo=None (n, 3) float32 in [0, 1], block_offsets=None) -> "
     "handle. The cells as blocks: sigma_t a list of 3-D arrays and each other per-cell keyword None or a list "
     "(an array or None per block), block_offsets each block's cell (0, 0, 0) on the lattice at min_corner"},
    {"render_pass", py_render_pass, METH_VARARGS,
     "render_pass(handle, samples, cancel=None) -> the fewest samples any pixel has; cancel() is asked every "
     "0.05 s while the pass runs and a true answer stops it (each pixel keeps all its samples or none)"},
    {"set_camera", py_set_camera, METH_VARARGS,
     "set_camera(handle, camera) starts the image again from a new camera, keeping the lighting cache and tables"},
    {"render_pixels", py_render_pixels, METH_VARARGS,
     "render_pixels(handle, samples_per_pixel (H, W) int32, cancel=None) -> the fewest samples any pixel has"},
    {"read", py_read, METH_VARARGS, "read(handle, layer, out) copies a layer's mean into out (H, W, 4) float32"},
    {"read_seconds", py_read_seconds, METH_VARARGS,
     "read_seconds(handle, out) copies the wall seconds spent on each pixel into out (H, W) float32"},
    {"stats", py_stats, METH_VARARGS, "stats(handle) -> dict"},
    {"sample_hg", py_sample_hg, METH_VARARGS, "sample_hg(g, u, v) -> direction about +z (Eqs. 3.14-3.18)"},
    {"hg_pdf", py_hg_pdf, METH_VARARGS, "hg_pdf(g, cos_theta) -> pdf per steradian (Eq. 3.19 / 2 pi)"},
    {"sequence", py_sequence, METH_VARARGS, "sequence(name, index) -> uint32 ('sobol2' or 'van_der_corput')"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef MODULE = {PyModuleDef_HEAD_INIT, "_core", "firesmoke native core", -1, METHODS,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__core(void) {
    PyObject *m = PyModule_Create(&MODULE);
    if (!m) return NULL;
    PyModule_AddIntConstant(m, "LAYER_COUNT", FS_LAYER_COUNT);
    PyModule_AddIntConstant(m, "LIGHT_FLOATS", FS_LIGHT_FLOATS);
    PyModule_AddIntConstant(m, "LAMP_FLOATS", FS_LAMP_FLOATS);
    return m;
}
