/* The CPython binding's own header (stable ABI, limited API 3.11): what its files share.
 *
 * The binding is four files, the only ones that include Python.h:
 *   fs_module.c       the module: the renderer handle and its functions (create, passes,
 *                     reads, stats), the module's definition and init
 *   fs_py_functions.c the functions without a renderer: the core's tables for Python, the
 *                     walker's queries for the planner and tests, the samplers' test hooks
 *   fs_py_args.c      Python values into plain C: arrays (checked float32 / int32 buffers),
 *                     numbers, vec3s, grid shapes, the settings (by fs_settings.c's table)
 *                     and the camera, with their error messages
 *   fs_py_scene.c     create()'s arguments into the core's scene (FsSceneDesc): the cells as
 *                     one grid or blocks, fire lights, lamps, surfaces, and their checks
 * Every input is checked before the core sees it; a bad one is a Python exception
 * (TypeError, ValueError, KeyError, MemoryError) naming the argument, never a crash of the
 * host (Blender).
 */
#ifndef FS_PY_H
#define FS_PY_H

#ifndef Py_LIMITED_API
#define Py_LIMITED_API 0x030B0000
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "firesmoke.h"

#define FS_PY_MAX_VOXELS ((Py_ssize_t)1 << 31)
#define FS_PY_MAX_LIGHTS 50000000
#define FS_PY_MAX_PIXELS ((Py_ssize_t)1 << 26)    /* 8192 x 8192 */
#define FS_PY_MAX_TRIANGLES ((Py_ssize_t)1 << 24) /* 16.7 million: 1.3 GB of BVH, far beyond a room */
/* The largest magnitude of any float input (radiance, coefficient, coordinate). Products of
 * a few such inputs (a light's intensity times 1 / distance^2, a path's throughput) must stay
 * finite in the image's float32; FDS data and Blender lights sit many orders below it. */
#define FS_PY_INPUT_LIMIT 1e20

/* ------------------------------------------------------------------ fs_py_args.c */
/* A buffer held from a Python object (held 0: none, nothing to release). */
typedef struct {
    Py_buffer view;
    int held;
} FsPyBuf;

void fs_py_buf_release(FsPyBuf *b);
/* Each 0, or -1 with the Python error set (their checks are described where they are defined). */
int fs_py_get_array(PyObject *obj, const char *name, char code, int ndim, const Py_ssize_t *shape, FsPyBuf *out,
                    int writable);
int fs_py_vec3_value(PyObject *v, const char *key, float out[3]);
int fs_py_check_grid_shape(const Py_ssize_t *shape, const char *name);
int fs_py_parse_settings(PyObject *d, FsSettings *s);
int fs_py_parse_camera(PyObject *d, FsCamera *c);

/* ------------------------------------------------------------------ fs_py_scene.c */
/* The per-cell keywords of create(), in its order. */
enum {
    FS_PY_CELL_SIGMA_T,
    FS_PY_CELL_SIGMA_S,
    FS_PY_CELL_EMISSION,
    FS_PY_CELL_SOLID,
    FS_PY_CELL_GRADIENT,
    FS_PY_CELL_LIGHT_INDEX,
    FS_PY_CELL_FIELDS
};

/* create()'s arguments as given (NULL: not given). */
typedef struct {
    PyObject *cells[FS_PY_CELL_FIELDS];
    PyObject *lights, *placement, *lamps, *min_corner, *spacing, *camera, *settings, *triangles, *triangle_albedo,
        *block_offsets;
} FsPyCreateObjects;

/* The scene's cells: one grid (each keyword an array), or blocks (each keyword a list with
 * an array, or None, per block); either way the core gets them as blocks. */
typedef struct {
    int listed;          /* the cells came as blocks */
    int n_blocks;
    FsPyBuf *bufs;       /* n_blocks x FS_PY_CELL_FIELDS */
    FsBlockDesc *blocks; /* n_blocks */
} FsPyCells;

/* create()'s arguments checked and converted: the scene, settings and camera for
 * fs_renderer_create, and the buffers and lamps the scene points into. */
typedef struct {
    FsSceneDesc scene;
    FsSettings settings;
    FsCamera camera;
    FsPyCells cells;
    FsPyBuf lights, placement, lamps, triangles, albedo;
    FsLamp *lamp_array;
} FsPyCreateArgs;

/* 0, or -1 with the Python error set; fs_py_create_args_release afterwards either way. */
int fs_py_create_args(const FsPyCreateObjects *o, FsPyCreateArgs *a);
void fs_py_create_args_release(FsPyCreateArgs *a);

/* ------------------------------------------------------------------ fs_py_functions.c */
/* The module's functions that need no renderer (fs_module.c adds them to the module). */
extern PyMethodDef fs_py_function_table[];

#endif
