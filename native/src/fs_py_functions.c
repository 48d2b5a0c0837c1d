/* The module's functions that need no renderer (the binding, see fs_py.h):
 * - the core's tables for Python, from fs_settings.c: settings(), layers(), layer_table(),
 *   light_fields(), lamp_fields(), and check_settings(), create()'s check of the settings
 *   alone; firesmoke_addon/core.py is their one reader;
 * - the walker's queries on a grid without a renderer: segments_blocked() (the planner's
 *   visibility test) and optical_depths() (the walker's tests);
 * - the samplers, for their chi-squared and sequence tests: sample_hg(), hg_pdf(),
 *   sequence(), sample_ball(), select_light().
 * fs_module.c adds them to the module (fs_py_function_table).
 */
#include <string.h>

#include "fs_py.h"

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
    unsigned int index, dim = 0, seed = 0;
    if (!PyArg_ParseTuple(args, "sI|II", &name, &index, &dim, &seed)) return NULL;
    if (strcmp(name, "sobol2") == 0) return PyLong_FromUnsignedLong(fs_sobol2(index));
    if (strcmp(name, "van_der_corput") == 0) return PyLong_FromUnsignedLong(fs_van_der_corput(index));
    if (strcmp(name, "sobol") == 0 || strcmp(name, "sobol_owen") == 0) {
        if (dim >= FS_SOBOL_DIMS) {
            PyErr_Format(PyExc_ValueError, "Sobol dimension %u: there are %d", dim, FS_SOBOL_DIMS);
            return NULL;
        }
        uint32_t v[FS_SOBOL_DIMS][32];
        fs_sobol_matrices(v);
        uint32_t x = fs_sobol(v[dim], index);
        return PyLong_FromUnsignedLong(name[5] ? fs_owen_scramble(x, seed) : x);
    }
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
    if (fs_py_parse_settings(arg, &settings)) return NULL;
    Py_RETURN_NONE;
}

static PyObject *py_segments_blocked(PyObject *self, PyObject *args, PyObject *kwargs) {
    (void)self;
    static char *kw[] = {"solid", "min_corner", "spacing", "origin", "points", NULL};
    PyObject *o_solid, *o_corner, *o_spacing, *o_origin, *o_points;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "OOOOO", kw, &o_solid, &o_corner, &o_spacing, &o_origin,
                                     &o_points))
        return NULL;
    FsPyBuf solid = {0}, points = {0};
    PyObject *result = NULL;
    float corner[3], spacing[3], origin[3];
    Py_ssize_t point_shape[2] = {-1, 3};
    if (fs_py_get_array(o_solid, "solid", 'f', 3, NULL, &solid, 0) ||
        fs_py_get_array(o_points, "points", 'f', 2, point_shape, &points, 0))
        goto done;
    if (!solid.held || !points.held) {
        PyErr_SetString(PyExc_TypeError, "solid and points are required");
        goto done;
    }
    if (fs_py_check_grid_shape(solid.view.shape, "solid") || fs_py_vec3_value(o_corner, "min_corner", corner) ||
        fs_py_vec3_value(o_spacing, "spacing", spacing) || fs_py_vec3_value(o_origin, "origin", origin))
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
    fs_py_buf_release(&solid);
    fs_py_buf_release(&points);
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
    FsPyBuf st = {0}, rays = {0}, solid = {0};
    PyObject *result = NULL;
    float corner[3], spacing[3];
    Py_ssize_t ray_shape[2] = {-1, 6};
    if (fs_py_get_array(o_st, "sigma_t", 'f', 3, NULL, &st, 0) ||
        fs_py_get_array(o_rays, "rays", 'f', 2, ray_shape, &rays, 0))
        goto done;
    if (!st.held || !rays.held) {
        PyErr_SetString(PyExc_TypeError, "sigma_t and rays are required");
        goto done;
    }
    if (fs_py_check_grid_shape(st.view.shape, "sigma_t")) goto done;
    Py_ssize_t shape[3] = {st.view.shape[0], st.view.shape[1], st.view.shape[2]};
    if (fs_py_get_array(o_solid, "solid", 'f', 3, shape, &solid, 0)) goto done;
    if (interpolation < 0 || interpolation > 1) {
        PyErr_Format(PyExc_ValueError, "interpolation = %d is outside [0, 1]", interpolation);
        goto done;
    }
    if (fs_py_vec3_value(o_corner, "min_corner", corner) || fs_py_vec3_value(o_spacing, "spacing", spacing)) goto done;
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
    fs_py_buf_release(&st);
    fs_py_buf_release(&rays);
    fs_py_buf_release(&solid);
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

PyMethodDef fs_py_function_table[] = {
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
    {"sample_hg", py_sample_hg, METH_VARARGS, "sample_hg(g, u, v) -> direction about +z (Eqs. 3.14-3.18)"},
    {"hg_pdf", py_hg_pdf, METH_VARARGS, "hg_pdf(g, cos_theta) -> pdf per steradian (Eq. 3.19 / 2 pi)"},
    {"sequence", py_sequence, METH_VARARGS, "sequence(name, index, dim=0, seed=0) -> uint32 ('sobol2', 'van_der_corput', 'sobol' in dimension dim, 'sobol_owen' scrambled by seed)"},
    {NULL, NULL, 0, NULL},
};
