/* Triangles and their bounding-volume hierarchy: the opaque surfaces of a scene.
 *
 * Built once per renderer (binned SAH, Wald 2007 "On fast construction of SAH-based
 * bounding volume hierarchies"), read by every thread. Rays are tested against both
 * faces (Moller & Trumbore 1997, in double precision). Callers start secondary rays
 * from a point offset off the surface (fs_bvh_offset), so no hit distance epsilon is
 * needed here beyond t > 0.
 */
#ifndef FS_BVH_H
#define FS_BVH_H

#include <stddef.h>

typedef struct FsBvh FsBvh;

/* triangles: n * 9 floats (three vertices x y z, metres). Returns NULL on out of memory.
 * The triangles are copied. */
FsBvh *fs_bvh_build(const float *triangles, int n);
void fs_bvh_destroy(FsBvh *bvh);
/* Closest triangle hit by o + t dir with 0 < t < t_max: its number (and *t_hit), or -1. */
int fs_bvh_closest(const FsBvh *bvh, const double o[3], const double dir[3], double t_max, double *t_hit);
/* 1 if any triangle is hit with 0 < t < t_max (shadow rays). */
int fs_bvh_occluded(const FsBvh *bvh, const double o[3], const double dir[3], double t_max);
/* Unit geometric normal of triangle tri, turned to face against dir (double-sided). */
void fs_bvh_normal(const FsBvh *bvh, int tri, const double dir[3], double n[3]);
/* Distance to push a point on a surface along its normal before a secondary ray leaves
 * it: far above the round-off of the hit point, far below any feature of a room. */
double fs_bvh_offset(const double p[3]);

#endif
