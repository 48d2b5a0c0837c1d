/* CPython binding of the firesmoke core, on the stable ABI (limited API 3.11): one
 * abi3 build serves Python 3.11 (Blender 4.2-5.0) and 3.13 (Blender 5.1+).
 *
 * This file is the module _core: the renderer handle (a capsule holding an FsRenderer) and
 * its functions, create(), render_pass(), render_pixels(), set_camera(), read(),
 * read_seconds(), read_variance(), stats(), cache_probes() and cache_light_at(), the module's definition and its init, which also adds the
 * functions without a renderer (fs_py_functions.c). create()'s arguments are checked and
 * converted by fs_py_scene.c and fs_py_args.c before the core sees them (fs_py.h): a bad
 * input is a Python exception (TypeError, ValueError, MemoryError), never a crash of the
 * host (Blender). render_pass releases the GIL and returns after each pass, so the caller
 * can show progress and cancel between passes.
 */
#include <math.h>
#include <string.h>

#include "fs_platform.h"
#include "fs_py.h"

/* ------------------------------------------------------------------ the renderer handle */
/* What create() returns inside a capsule: the renderer, its image's size (the shapes that
 * render_pixels and the reads expect) and whether a pass is running on it. */
typedef struct {
    FsRenderer *renderer;
    int width, height;
    int busy;
} Handle;

static const char *CAPSULE = "firesmoke_native.Renderer";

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

/* ------------------------------------------------------------------ the renderer's functions */
static PyObject *py_create(PyObject *self, PyObject *args, PyObject *kwargs) {
    (void)self;
    static char *kw[] = {"sigma_t", "sigma_s", "emission", "solid", "gradient", "light_index", "lights",
                         "placement", "lamps", "min_corner", "spacing", "camera", "settings", "triangles",
                         "triangle_albedo", "block_offsets", NULL};
    FsPyCreateObjects o;
    memset(&o, 0, sizeof(o));
    PyObject **cells = o.cells;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "O|OOOOOOOOOOOOOOO", kw, &cells[FS_PY_CELL_SIGMA_T],
                                     &cells[FS_PY_CELL_SIGMA_S], &cells[FS_PY_CELL_EMISSION], &cells[FS_PY_CELL_SOLID],
                                     &cells[FS_PY_CELL_GRADIENT], &cells[FS_PY_CELL_LIGHT_INDEX], &o.lights,
                                     &o.placement, &o.lamps, &o.min_corner, &o.spacing, &o.camera, &o.settings,
                                     &o.triangles, &o.triangle_albedo, &o.block_offsets))
        return NULL;
    FsPyCreateArgs in;
    PyObject *result = NULL;
    if (fs_py_create_args(&o, &in)) goto done;
    char err[256] = {0};
    FsRenderer *r;
    Py_BEGIN_ALLOW_THREADS
    r = fs_renderer_create(&in.scene, &in.camera, &in.settings, err, sizeof(err));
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
    h->width = in.camera.width;
    h->height = in.camera.height;
    result = PyCapsule_New(h, CAPSULE, handle_free);
    if (!result) {
        fs_renderer_destroy(r);
        PyMem_Free(h);
    }
done:
    fs_py_create_args_release(&in);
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

/* The handle, or NULL with the error set where it is not one or a pass is rendering (the
 * RuntimeError says `refusal`). */
static Handle *idle_handle(PyObject *cap, const char *refusal) {
    Handle *h = get_handle(cap);
    if (h && h->busy) {
        PyErr_SetString(PyExc_RuntimeError, refusal);
        return NULL;
    }
    return h;
}

static PyObject *py_set_camera(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *o_cam;
    if (!PyArg_ParseTuple(args, "OO", &cap, &o_cam)) return NULL;
    Handle *h = idle_handle(cap, "this renderer is rendering a pass in another thread");
    if (!h) return NULL;
    FsCamera camera;
    if (fs_py_parse_camera(o_cam, &camera)) return NULL;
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
    FsPyBuf b;
    if (fs_py_get_array(counts, "samples_per_pixel", 'i', 2, shape, &b, 0)) return NULL;
    if (!b.held) {
        PyErr_SetString(PyExc_TypeError, "samples_per_pixel must be a C-contiguous int32 array, not None");
        return NULL;
    }
    const int32_t *c = (const int32_t *)b.view.buf;
    for (Py_ssize_t i = 0; i < (Py_ssize_t)h->width * h->height; ++i) {
        if (c[i] < 0 || c[i] > 1 << 20) {
            PyErr_Format(PyExc_ValueError, "samples_per_pixel[%zd, %zd] = %d must be in 0..%d", i / h->width,
                         i % h->width, c[i], 1 << 20);
            fs_py_buf_release(&b);
            return NULL;
        }
    }
    PyObject *result = run_pass(h, 0, c, cancel);
    fs_py_buf_release(&b);
    return result;
}

/* The handle and a writable float32 `out` of the given shape, ready to be filled: NULL
 * (with the error set, nothing held) if either is wrong or a pass is rendering. */
static Handle *begin_read(PyObject *cap, PyObject *out, int ndim, const Py_ssize_t *tail, FsPyBuf *b) {
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    Py_ssize_t shape[3] = {h->height, h->width, ndim > 2 ? tail[0] : 0};
    if (fs_py_get_array(out, "out", 'f', ndim, shape, b, 1)) return NULL;
    if (!b->held) { /* None: fs_py_get_array's "not given", which a read cannot do without */
        PyErr_SetString(PyExc_TypeError, "out must be a C-contiguous float32 array (writable), not None");
        return NULL;
    }
    if (h->busy) {
        fs_py_buf_release(b);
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
    FsPyBuf b;
    Handle *h = begin_read(cap, out, 3, &channels, &b);
    if (!h) return NULL;
    fs_renderer_read(h->renderer, layer, (float *)b.view.buf);
    /* Inputs are bounded, but a setting such as light_scale multiplies them: a mean beyond
     * float32 is an error, never an Inf pixel handed to the caller. */
    const float *px = (const float *)b.view.buf;
    Py_ssize_t n = b.view.len / 4, bad = -1;
    for (Py_ssize_t i = 0; i < n && bad < 0; ++i)
        if (!isfinite(px[i])) bad = i;
    fs_py_buf_release(&b);
    if (bad >= 0) {
        PyErr_Format(PyExc_OverflowError, "the %s layer overflowed float32 at pixel (row %zd, column %zd): the "
                     "lights, lamps, world or light scale are too bright to represent; lower them",
                     fs_layer_name(layer), bad / 4 / h->width, bad / 4 % h->width);
        return NULL;
    }
    Py_RETURN_NONE;
}

/* read_seconds and read_variance: one float per pixel into out (H, W) float32. */
static PyObject *read_per_pixel(PyObject *args, void (*read)(const FsRenderer *, float *)) {
    PyObject *cap, *out;
    if (!PyArg_ParseTuple(args, "OO", &cap, &out)) return NULL;
    FsPyBuf b;
    Handle *h = begin_read(cap, out, 2, NULL, &b);
    if (!h) return NULL;
    read(h->renderer, (float *)b.view.buf);
    fs_py_buf_release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_read_seconds(PyObject *self, PyObject *args) {
    (void)self;
    return read_per_pixel(args, fs_renderer_read_seconds);
}

static PyObject *py_read_variance(PyObject *self, PyObject *args) {
    (void)self;
    return read_per_pixel(args, fs_renderer_read_variance);
}

static PyObject *py_stats(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    Handle *h = get_handle(cap);
    if (!h) return NULL;
    FsStats s = fs_renderer_stats(h->renderer);
    return Py_BuildValue("{s:K,s:d,s:K,s:K,s:K,s:K,s:K,s:d,s:K,s:d,s:K,s:K,s:K}", "samples",
                         (unsigned long long)s.samples, "samples_mean", s.samples_mean,
                         "negative_sigma_s", (unsigned long long)s.negative_sigma_s, "empty_bricks",
                         (unsigned long long)s.empty_bricks, "total_bricks", (unsigned long long)s.total_bricks,
                         "cache_lookups", (unsigned long long)s.cache_lookups, "cache_hits",
                         (unsigned long long)s.cache_hits, "cache_build_seconds", s.cache_build_seconds,
                         "cache_photons", (unsigned long long)s.cache_photons, "cache_noise", s.cache_noise,
                         "grid_blocks", (unsigned long long)s.grid_blocks, "grid_cells",
                         (unsigned long long)s.grid_cells, "grid_bytes", (unsigned long long)s.grid_bytes);
}

static PyObject *py_cache_probes(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    Handle *h = idle_handle(cap, "cannot read while a pass is rendering");
    if (!h) return NULL;
    int nx = 0, ny = 0;
    const float *probes = fs_renderer_cache_probes(h->renderer, &nx, &ny);
    if (!probes) Py_RETURN_NONE;
    return Py_BuildValue("(iiy#)", ny, nx, (const char *)probes,
                         (Py_ssize_t)((size_t)nx * ny * FS_PROBE_FLOATS * sizeof(float)));
}

static PyObject *py_cache_light_at(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *cap, *o_points;
    if (!PyArg_ParseTuple(args, "OO", &cap, &o_points)) return NULL;
    Handle *h = idle_handle(cap, "cannot read while a pass is rendering");
    if (!h) return NULL;
    FsPyBuf points = {0};
    Py_ssize_t shape[2] = {-1, 3};
    if (fs_py_get_array(o_points, "points", 'f', 2, shape, &points, 0)) return NULL;
    if (!points.held) {
        PyErr_SetString(PyExc_TypeError, "points must be an (n, 3) float32 array");
        return NULL;
    }
    const size_t n = (size_t)points.view.shape[0];
    PyObject *result = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)(6 * n * sizeof(float)));
    if (result && fs_renderer_cache_light_at(h->renderer, (const float *)points.view.buf, n,
                                             (float *)PyBytes_AsString(result))) {
        Py_DECREF(result);
        result = Py_None;
        Py_INCREF(result);
    }
    fs_py_buf_release(&points);
    return result;
}

static PyMethodDef METHODS[] = {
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
    {"read_variance", py_read_variance, METH_VARARGS,
     "read_variance(handle, out) copies the variance of one sample's combined luminance in each pixel into out "
     "(H, W) float32 (0 below two samples)"},
    {"stats", py_stats, METH_VARARGS, "stats(handle) -> dict"},
    {"cache_light_at", py_cache_light_at, METH_VARARGS,
     "cache_light_at(handle, points (n, 3) float32 m) -> None before a lighting cache is built, else bytes of "
     "(n, 2, 3) float32: phi / 4pi (W/(m2 sr)) of the single and the multiple order at each point, what camera rays "
     "integrate against sigma_s T"},
    {"cache_probes", py_cache_probes, METH_VARARGS,
     "cache_probes(handle) -> None before a lighting cache is built, else (ny, nx, bytes): per ray of the cache's "
     "noise measurement (rows top to bottom) 4 float32, one draw of the cached light's noise along it (luminance) "
     "and the ray's light (linear RGB)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef MODULE = {PyModuleDef_HEAD_INIT, "_core", "firesmoke native core", -1, METHODS,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__core(void) {
    PyObject *m = PyModule_Create(&MODULE);
    if (!m) return NULL;
    if (PyModule_AddFunctions(m, fs_py_function_table) || PyModule_AddIntConstant(m, "LAYER_COUNT", FS_LAYER_COUNT) ||
        PyModule_AddIntConstant(m, "LIGHT_FLOATS", FS_LIGHT_FLOATS) ||
        PyModule_AddIntConstant(m, "LAMP_FLOATS", FS_LAMP_FLOATS) ||
        PyModule_AddIntConstant(m, "CACHE_GROWTH", FS_CACHE_GROWTH)) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
