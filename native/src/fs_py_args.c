/* Python values into plain C for the core (the binding's half that reads arguments; see
 * fs_py.h): buffers checked for their format (float32 / int32), dimensions, shape, C
 * contiguity, finiteness and magnitude (fs_py_get_array); numbers and vec3s from dicts and
 * sequences; grid shapes that fit in memory; the settings, each by its row of fs_settings.c's
 * table (name, kind, range, enum items: fs_py_parse_settings); the camera. Each check names
 * the argument and what was expected in its exception.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fs_py.h"

/* ------------------------------------------------------------------ buffers */
void fs_py_buf_release(FsPyBuf *b) {
    if (b->held) PyBuffer_Release(&b->view);
    b->held = 0;
}

static int is_format(const char *fmt, char code) {
    if (!fmt) return code == 'B';
    if (fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@') fmt++;
    return fmt[0] == code && fmt[1] == '\0';
}

/* Gets a C-contiguous buffer of float32 ('f') or int32 ('i') with `ndim` dimensions;
 * shape entries < 0 are free, others must match. Checks that float data is finite and
 * within FS_PY_INPUT_LIMIT. */
int fs_py_get_array(PyObject *obj, const char *name, char code, int ndim, const Py_ssize_t *shape, FsPyBuf *out,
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
        fs_py_buf_release(out);
        return -1;
    }
    if (v->ndim != ndim) {
        PyErr_Format(PyExc_ValueError, "%s must have %d dimensions, got %d", name, ndim, v->ndim);
        fs_py_buf_release(out);
        return -1;
    }
    for (int a = 0; a < ndim; ++a) {
        if (shape && shape[a] >= 0 && v->shape[a] != shape[a]) {
            PyErr_Format(PyExc_ValueError, "%s has size %zd on axis %d, expected %zd", name, v->shape[a], a,
                         shape[a]);
            fs_py_buf_release(out);
            return -1;
        }
    }
    if (code == 'f' && !writable) {
        const float *f = (const float *)v->buf;
        Py_ssize_t n = v->len / 4;
        for (Py_ssize_t i = 0; i < n; ++i) {
            if (!isfinite(f[i])) {
                PyErr_Format(PyExc_ValueError, "%s holds a non-finite value (NaN or Inf) at flat index %zd", name, i);
                fs_py_buf_release(out);
                return -1;
            }
            if (fabsf(f[i]) > (float)FS_PY_INPUT_LIMIT) {
                char value[32];
                snprintf(value, sizeof(value), "%.3g", (double)f[i]);
                PyErr_Format(PyExc_ValueError, "%s holds %s at flat index %zd, beyond the core's limit of 1e20 in "
                             "magnitude (larger values overflow the image's arithmetic)", name, value, i);
                fs_py_buf_release(out);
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

/* Three finite numbers (magnitude at most FS_PY_INPUT_LIMIT) from the sequence v, named key in
 * the error. */
int fs_py_vec3_value(PyObject *v, const char *key, float out[3]) {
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
        if ((x == -1.0 && PyErr_Occurred()) || !isfinite(x) || fabs(x) > FS_PY_INPUT_LIMIT) {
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

/* A 3D grid of at least one cell per axis and at most FS_PY_MAX_VOXELS cells, named in the error. */
int fs_py_check_grid_shape(const Py_ssize_t *shape, const char *name) {
    if (shape[0] < 1 || shape[1] < 1 || shape[2] < 1 || shape[0] * shape[1] > FS_PY_MAX_VOXELS / shape[2]) {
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
    return fs_py_vec3_value(v, key, out);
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
int fs_py_parse_settings(PyObject *d, FsSettings *s) {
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

int fs_py_parse_camera(PyObject *d, FsCamera *c) {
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
    if ((Py_ssize_t)c->width * c->height > FS_PY_MAX_PIXELS) {
        PyErr_Format(PyExc_MemoryError, "image of %d x %d pixels is larger than %zd pixels", c->width, c->height,
                     FS_PY_MAX_PIXELS);
        return -1;
    }
    return 0;
}
