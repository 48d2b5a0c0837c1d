/* A bounding-volume hierarchy over triangles (fs_bvh.h).
 *
 * Construction: top-down, binned surface area heuristic over the triangles' centroids
 * (FS_BVH_BINS bins on the axis of largest centroid extent, Wald 2007), a leaf when the
 * SAH says splitting costs more than intersecting; the split falls back to the median
 * by index when the centroids coincide (SAH cannot separate them) or the tree is deeper
 * than FS_BVH_SAH_DEPTH, so the depth stays below FS_BVH_STACK whatever the input.
 * Traversal: a stack, nearer child first, slab tests in double precision.
 */
#include "fs_bvh.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define FS_BVH_BINS 16
#define FS_BVH_LEAF 4          /* at most this many triangles per leaf... */
#define FS_BVH_SAH_DEPTH 48    /* ...and median splits below this depth: log2(2^31) more at most */
#define FS_BVH_STACK 96

typedef struct {
    float lo[3], hi[3];
    int32_t first; /* interior: index of the left child (right = first + 1); leaf: first triangle */
    int32_t count; /* 0 for interior nodes */
} FsBvhNode;

typedef struct {
    double v0[3], e1[3], e2[3];
} FsTri;

struct FsBvh {
    FsTri *tris;       /* in leaf order */
    int32_t *original; /* triangle number in the caller's array, per leaf-order slot */
    double *normal;    /* unit geometric normal per triangle number, 3 doubles (0 if degenerate) */
    FsBvhNode *nodes;
    int n_tris, n_nodes;
};

typedef struct {
    float lo[3], hi[3];
} FsBox;

static inline void box_empty(FsBox *b) {
    for (int a = 0; a < 3; ++a) { b->lo[a] = FLT_MAX; b->hi[a] = -FLT_MAX; }
}
static inline void box_grow(FsBox *b, const float p[3]) {
    for (int a = 0; a < 3; ++a) {
        if (p[a] < b->lo[a]) b->lo[a] = p[a];
        if (p[a] > b->hi[a]) b->hi[a] = p[a];
    }
}
static inline void box_merge(FsBox *b, const FsBox *c) {
    for (int a = 0; a < 3; ++a) {
        if (c->lo[a] < b->lo[a]) b->lo[a] = c->lo[a];
        if (c->hi[a] > b->hi[a]) b->hi[a] = c->hi[a];
    }
}
static inline double box_area(const FsBox *b) {
    double d[3];
    for (int a = 0; a < 3; ++a) d[a] = b->hi[a] > b->lo[a] ? (double)b->hi[a] - b->lo[a] : 0.0;
    return d[0] * d[1] + d[1] * d[2] + d[2] * d[0];
}

typedef struct {
    FsBox *bounds;   /* per input triangle */
    float *centroid; /* per input triangle, 3 floats */
    int32_t *order;  /* permutation of the input triangles */
} FsBuild;

typedef struct { int node, begin, end, depth; } FsBuildTask;

/* Partition order[begin, end) by centroid on axis below/above `split`; returns the middle. */
static int partition(FsBuild *b, int begin, int end, int axis, float split) {
    int i = begin, j = end - 1;
    while (i <= j) {
        if (b->centroid[3 * b->order[i] + axis] < split) ++i;
        else { int32_t t = b->order[i]; b->order[i] = b->order[j]; b->order[j] = t; --j; }
    }
    return i;
}

/* Median by index on axis (nth_element by quickselect on the centroid). */
static int median_split(FsBuild *b, int begin, int end, int axis) {
    int k = begin + (end - begin) / 2, lo = begin, hi = end - 1;
    while (lo < hi) {
        float pivot = b->centroid[3 * b->order[(lo + hi) / 2] + axis];
        int i = lo, j = hi;
        while (i <= j) {
            while (b->centroid[3 * b->order[i] + axis] < pivot) ++i;
            while (b->centroid[3 * b->order[j] + axis] > pivot) --j;
            if (i <= j) { int32_t t = b->order[i]; b->order[i] = b->order[j]; b->order[j] = t; ++i; --j; }
        }
        if (k <= j) hi = j;
        else if (k >= i) lo = i;
        else break;
    }
    return k;
}

FsBvh *fs_bvh_build(const float *triangles, int n) {
    FsBvh *bvh = (FsBvh *)calloc(1, sizeof(FsBvh));
    if (!bvh) return NULL;
    FsBuild b = {0};
    FsBuildTask *stack = NULL;
    if (n < 1) goto fail;
    FsBox scene;
    box_empty(&scene);
    for (size_t t = 0; t < 3 * (size_t)n; ++t) box_grow(&scene, triangles + 3 * t);
    double scene_extent = 0.0;
    for (int a = 0; a < 3; ++a) scene_extent = fmax(scene_extent, fmax(fabs(scene.lo[a]), fabs(scene.hi[a])));
    /* Node boxes grow by this on every side: 100 times the float round-off of a slab test
     * anywhere in the scene (2^-23 relative to its largest coordinate). */
    const float pad = (float)(1e-5 * (1.0 + scene_extent));
    bvh->n_tris = n;
    bvh->tris = (FsTri *)malloc((size_t)n * sizeof(FsTri));
    bvh->original = (int32_t *)malloc((size_t)n * sizeof(int32_t));
    bvh->normal = (double *)malloc((size_t)n * 3 * sizeof(double));
    bvh->nodes = (FsBvhNode *)malloc((size_t)(2 * n) * sizeof(FsBvhNode)); /* a binary tree has < 2n nodes */
    b.bounds = (FsBox *)malloc((size_t)n * sizeof(FsBox));
    b.centroid = (float *)malloc((size_t)n * 3 * sizeof(float));
    b.order = (int32_t *)malloc((size_t)n * sizeof(int32_t));
    stack = (FsBuildTask *)malloc((size_t)(FS_BVH_STACK + 2) * 2 * sizeof(FsBuildTask));
    if (!bvh->tris || !bvh->original || !bvh->normal || !bvh->nodes || !b.bounds || !b.centroid || !b.order || !stack) goto fail;
    for (int t = 0; t < n; ++t) {
        const float *v = triangles + 9 * (size_t)t;
        box_empty(&b.bounds[t]);
        for (int k = 0; k < 3; ++k) box_grow(&b.bounds[t], v + 3 * k);
        for (int a = 0; a < 3; ++a) b.centroid[3 * t + a] = (v[a] + v[3 + a] + v[6 + a]) / 3.0f;
        b.order[t] = t;
    }
    int top = 0;
    bvh->n_nodes = 1;
    stack[top++] = (FsBuildTask){0, 0, n, 0};
    while (top > 0) {
        FsBuildTask task = stack[--top];
        FsBvhNode *node = &bvh->nodes[task.node];
        FsBox box, cbox;
        box_empty(&box);
        box_empty(&cbox);
        for (int i = task.begin; i < task.end; ++i) {
            box_merge(&box, &b.bounds[b.order[i]]);
            box_grow(&cbox, &b.centroid[3 * b.order[i]]);
        }
        for (int a = 0; a < 3; ++a) {
            node->lo[a] = box.lo[a] - pad;
            node->hi[a] = box.hi[a] + pad;
        }
        int count = task.end - task.begin;
        int axis = 0;
        for (int a = 1; a < 3; ++a)
            if (cbox.hi[a] - cbox.lo[a] > cbox.hi[axis] - cbox.lo[axis]) axis = a;
        float extent = cbox.hi[axis] - cbox.lo[axis];
        int mid = -1;
        if (count <= FS_BVH_LEAF && extent <= 0.0f) mid = -1;
        else if (count <= 1) mid = -1;
        else if (!(extent > 0.0f) || task.depth >= FS_BVH_SAH_DEPTH) {
            mid = count <= FS_BVH_LEAF ? -1 : median_split(&b, task.begin, task.end, axis);
        } else {
            /* Binned SAH: cost of each of the FS_BVH_BINS - 1 planes, in units of one
             * triangle test, with a node traversal costing one as well. */
            FsBox bin_box[FS_BVH_BINS];
            int bin_count[FS_BVH_BINS] = {0};
            for (int k = 0; k < FS_BVH_BINS; ++k) box_empty(&bin_box[k]);
            double scale = FS_BVH_BINS / (double)extent;
            for (int i = task.begin; i < task.end; ++i) {
                int k = (int)((b.centroid[3 * b.order[i] + axis] - cbox.lo[axis]) * scale);
                if (k >= FS_BVH_BINS) k = FS_BVH_BINS - 1;
                if (k < 0) k = 0;
                bin_count[k]++;
                box_merge(&bin_box[k], &b.bounds[b.order[i]]);
            }
            double right_area[FS_BVH_BINS];
            int right_count[FS_BVH_BINS];
            FsBox acc;
            box_empty(&acc);
            int c = 0;
            for (int k = FS_BVH_BINS - 1; k > 0; --k) {
                box_merge(&acc, &bin_box[k]);
                c += bin_count[k];
                right_area[k] = box_area(&acc);
                right_count[k] = c;
            }
            box_empty(&acc);
            c = 0;
            double best = DBL_MAX;
            int best_k = -1;
            for (int k = 1; k < FS_BVH_BINS; ++k) {
                box_merge(&acc, &bin_box[k - 1]);
                c += bin_count[k - 1];
                if (c == 0 || right_count[k] == 0) continue;
                double cost = box_area(&acc) * c + right_area[k] * right_count[k];
                if (cost < best) { best = cost; best_k = k; }
            }
            double area = box_area(&box);
            double leaf_cost = (double)count * area, split_cost = area + best;
            if (best_k > 0 && (split_cost < leaf_cost || count > FS_BVH_LEAF)) {
                float plane = (float)(cbox.lo[axis] + best_k / scale);
                mid = partition(&b, task.begin, task.end, axis, plane);
                if (mid == task.begin || mid == task.end) mid = median_split(&b, task.begin, task.end, axis);
            } else if (count > FS_BVH_LEAF) {
                mid = median_split(&b, task.begin, task.end, axis);
            }
        }
        if (mid < 0) {
            node->first = task.begin;
            node->count = count;
            continue;
        }
        int left = bvh->n_nodes;
        bvh->n_nodes += 2;
        node->first = left;
        node->count = 0;
        stack[top++] = (FsBuildTask){left + 1, mid, task.end, task.depth + 1};
        stack[top++] = (FsBuildTask){left, task.begin, mid, task.depth + 1};
    }
    for (int i = 0; i < n; ++i) {
        const float *v = triangles + 9 * (size_t)b.order[i];
        bvh->original[i] = b.order[i];
        for (int a = 0; a < 3; ++a) {
            bvh->tris[i].v0[a] = v[a];
            bvh->tris[i].e1[a] = (double)v[3 + a] - v[a];
            bvh->tris[i].e2[a] = (double)v[6 + a] - v[a];
        }
    }
    for (int t = 0; t < n; ++t) {
        const float *v = triangles + 9 * (size_t)t;
        double e1[3], e2[3];
        for (int a = 0; a < 3; ++a) {
            e1[a] = (double)v[3 + a] - v[a];
            e2[a] = (double)v[6 + a] - v[a];
        }
        double c[3] = {e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]};
        double len = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        for (int a = 0; a < 3; ++a) bvh->normal[3 * (size_t)t + a] = len > 0 ? c[a] / len : 0.0;
    }
    free(b.bounds);
    free(b.centroid);
    free(b.order);
    free(stack);
    return bvh;
fail:
    free(b.bounds);
    free(b.centroid);
    free(b.order);
    free(stack);
    fs_bvh_destroy(bvh);
    return NULL;
}

void fs_bvh_destroy(FsBvh *bvh) {
    if (!bvh) return;
    free(bvh->tris);
    free(bvh->original);
    free(bvh->normal);
    free(bvh->nodes);
    free(bvh);
}

/* The slab tests run in single precision, as the boxes are stored (no conversions); the
 * node boxes are padded at build time by far more than its round-off (see fs_bvh_build),
 * so a box is never culled wrongly, and the triangle tests stay in double. */
typedef struct {
    float o[3], inv[3];
} FsRay;

static inline void ray_init(FsRay *ray, const double o[3], const double dir[3]) {
    for (int a = 0; a < 3; ++a) {
        ray->o[a] = (float)o[a];
        /* A zero component becomes a huge finite one: no 0 x inf = NaN in the slab test. */
        float d = dir[a] != 0.0 && fabs(dir[a]) > 1e-30 ? (float)dir[a] : 1e-30f;
        ray->inv[a] = 1.0f / d;
    }
}

#define FS_NO_ENTRY FLT_MAX

/* Entry distance of the ray into the node's box, or FS_NO_ENTRY if it misses within (0, t_max). */
static inline float node_entry(const FsBvhNode *node, const FsRay *ray, float t_max) {
    float a = 0.0f, b = t_max;
    for (int k = 0; k < 3; ++k) {
        float ta = (node->lo[k] - ray->o[k]) * ray->inv[k], tb = (node->hi[k] - ray->o[k]) * ray->inv[k];
        if (ta > tb) { float t = ta; ta = tb; tb = t; }
        if (ta > a) a = ta;
        if (tb < b) b = tb;
    }
    return a <= b ? a : FS_NO_ENTRY;
}

/* Moller-Trumbore, both faces: the hit distance in (0, t_max), or 0. */
static inline double tri_hit(const FsTri *tri, const double o[3], const double dir[3], double t_max) {
    double p[3] = {dir[1] * tri->e2[2] - dir[2] * tri->e2[1], dir[2] * tri->e2[0] - dir[0] * tri->e2[2],
                   dir[0] * tri->e2[1] - dir[1] * tri->e2[0]};
    double det = tri->e1[0] * p[0] + tri->e1[1] * p[1] + tri->e1[2] * p[2];
    if (det == 0.0 || !isfinite(det)) return 0.0; /* parallel, or a degenerate triangle */
    double inv = 1.0 / det;
    double s[3] = {o[0] - tri->v0[0], o[1] - tri->v0[1], o[2] - tri->v0[2]};
    double u = (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]) * inv;
    if (u < 0.0 || u > 1.0) return 0.0;
    double q[3] = {s[1] * tri->e1[2] - s[2] * tri->e1[1], s[2] * tri->e1[0] - s[0] * tri->e1[2],
                   s[0] * tri->e1[1] - s[1] * tri->e1[0]};
    double v = (dir[0] * q[0] + dir[1] * q[1] + dir[2] * q[2]) * inv;
    if (v < 0.0 || u + v > 1.0) return 0.0;
    double t = (tri->e2[0] * q[0] + tri->e2[1] * q[1] + tri->e2[2] * q[2]) * inv;
    return t > 0.0 && t < t_max ? t : 0.0;
}

/* One traversal for both queries: any_hit stops at the first triangle found. */
static int traverse(const FsBvh *bvh, const double o[3], const double dir[3], double t_max, int any_hit,
                    double *t_hit) {
    if (!bvh || !(t_max > 0.0)) return -1;
    FsRay ray;
    ray_init(&ray, o, dir);
    int stack[FS_BVH_STACK];
    int top = 0, best = -1;
    double best_t = t_max;
    /* the box cull's limit: best_t rounded up, so a box at exactly best_t is still visited */
#define FS_CULL_T(t) ((t) < 1e37 ? (float)(t) * 1.000001f : FLT_MAX)
    float cull_t = FS_CULL_T(best_t);
    if (node_entry(&bvh->nodes[0], &ray, cull_t) == FS_NO_ENTRY) return -1;
    stack[top++] = 0;
    while (top > 0) {
        const FsBvhNode *node = &bvh->nodes[stack[--top]];
        if (node->count > 0) {
            for (int i = node->first; i < node->first + node->count; ++i) {
                double t = tri_hit(&bvh->tris[i], o, dir, best_t);
                if (t > 0.0) {
                    best_t = t;
                    cull_t = FS_CULL_T(best_t);
                    best = i;
                    if (any_hit) goto found;
                }
            }
            continue;
        }
        int l = node->first, rgt = node->first + 1;
        float tl = node_entry(&bvh->nodes[l], &ray, cull_t), tr = node_entry(&bvh->nodes[rgt], &ray, cull_t);
        /* Push the farther child first, so the nearer is visited next. */
        if (tl > tr) { int t = l; l = rgt; rgt = t; float x = tl; tl = tr; tr = x; }
        if (tr != FS_NO_ENTRY && top < FS_BVH_STACK) stack[top++] = rgt;
        if (tl != FS_NO_ENTRY && top < FS_BVH_STACK) stack[top++] = l;
    }
#undef FS_CULL_T
found:
    if (best < 0) return -1;
    if (t_hit) *t_hit = best_t;
    return bvh->original[best];
}

int fs_bvh_closest(const FsBvh *bvh, const double o[3], const double dir[3], double t_max, double *t_hit) {
    return traverse(bvh, o, dir, t_max, 0, t_hit);
}

int fs_bvh_occluded(const FsBvh *bvh, const double o[3], const double dir[3], double t_max) {
    return traverse(bvh, o, dir, t_max, 1, NULL) >= 0;
}

void fs_bvh_normal(const FsBvh *bvh, int tri, const double dir[3], double n[3]) {
    const double *g = bvh->normal + 3 * (size_t)tri;
    double side = g[0] * dir[0] + g[1] * dir[1] + g[2] * dir[2] > 0.0 ? -1.0 : 1.0;
    for (int a = 0; a < 3; ++a) n[a] = side * g[a];
}

double fs_bvh_offset(const double p[3]) {
    double m = fabs(p[0]);
    if (fabs(p[1]) > m) m = fabs(p[1]);
    if (fabs(p[2]) > m) m = fabs(p[2]);
    return 1e-5 * (1.0 + m);
}
