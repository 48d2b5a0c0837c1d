"""An independent check of the reference estimator: the same scene in Mitsuba 3.

Mitsuba 3.9's media do not emit, so this is a small integrator of its own on Mitsuba's
camera, film, sampler and ray tracing, through the same voxel grids (nearest-voxel
lookups, as the native core's nearest mode, or Mitsuba's gridvolume with its trilinear
filter, as its trilinear mode), with a majorant sigma_bar = max sigma_t:
- emission: along each path segment, tentative collisions at rate sigma_bar; at each one
  the source j / sigma_bar times the ratio-tracking transmittance (the running product of
  1 - sigma_t / sigma_bar over the earlier ones), an unbiased estimate of the integral
  of T j (Novak et al. 2014), walked to the segment's end. Plain delta tracking that adds
  j / sigma_bar only until the first real collision is unbiased too, and so is Russian
  roulette on the product, but behind the sample case's thick smoke both turn the flame
  into a field of fireflies (tried);
- scattering: the next real collision by delta tracking (Woodcock), then scattering with
  probability sigma_s / sigma_t, the new direction from the phase function.
It shares no code and no strategy with firesmoke's reference estimator: no next-event
estimation, no guiding, no light table. Obstructions are Mitsuba triangles (every solid
voxel face next to a non-solid cell), black: a path that reaches one ends there, as in
the core.

Needs `pip install mitsuba==3.9.1` (drjit 1.5) and, on Debian 12, LLVM 19 for the JIT:
`apt-get install libllvm19`; this module points DRJIT_LIBLLVM_PATH at it (drjit 1.5
crashes with Debian's default LLVM 15). `available()` says whether it can run.

    img = render(scene, camera, spp=256, seed=0)  # float32 (height, width, 3), linear
"""

from __future__ import annotations

import glob
import os
import time

import numpy as np

LLVM_CANDIDATES = ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so", "/usr/lib/llvm-19/lib/libLLVM.so",
                   "/usr/lib/aarch64-linux-gnu/libLLVM-19.so")
VARIANT = "llvm_ad_rgb"
_mi = None


def _llvm() -> str | None:
    for path in (os.environ.get("DRJIT_LIBLLVM_PATH"), *LLVM_CANDIDATES, *glob.glob("/usr/lib/*/libLLVM-19.so")):
        if path and os.path.exists(path):
            return path
    return None


def available() -> str | None:
    """None if Mitsuba can render here, else why not."""
    try:
        import importlib.util

        if importlib.util.find_spec("mitsuba") is None:
            return "mitsuba is not installed (pip install mitsuba==3.9.1)"
    except ImportError:
        return "mitsuba is not installed"
    if _llvm() is None:
        return "LLVM 19 is not installed (apt-get install libllvm19)"
    return None


def _mitsuba():
    global _mi
    if _mi is None:
        reason = available()
        if reason:
            raise RuntimeError(reason)
        os.environ["DRJIT_LIBLLVM_PATH"] = _llvm()
        import mitsuba as mi

        mi.set_variant(VARIANT)
        _register(mi)
        _mi = mi
    return _mi


def _register(mitsuba) -> None:
    # dr.syntax rewrites sample() and looks its names up in this module's globals
    global mi, dr
    import drjit

    mi, dr = mitsuba, drjit

    class DeltaTrackingEmission(mi.SamplingIntegrator):
        """Ratio-tracked emission, delta-tracked collisions (see the module docstring)."""

        def __init__(self, props):
            super().__init__(props)
            self.max_depth = props.get("max_depth", 256)

        def setup(self, grids: dict) -> None:
            self.lo = mi.ScalarPoint3f(grids["lo"])
            self.hi = mi.ScalarPoint3f(grids["hi"])
            self.inv_d = mi.ScalarVector3f(1.0 / np.asarray(grids["spacing"]))
            self.n = [int(v) for v in grids["shape"]]
            self.sigma_t = mi.Float(grids["sigma_t"].ravel())
            self.sigma_s = mi.Float(grids["sigma_s"].ravel())
            self.emission = [mi.Float(np.ascontiguousarray(grids["emission"][..., a]).ravel()) for a in range(3)]
            self.majorant = float(max(grids["sigma_t"].max(), 1e-6))
            self.g = float(grids["g"])
            self.trilinear = grids.get("interpolation", "nearest") == "trilinear"
            if self.trilinear:
                # Mitsuba's own trilinear grid filter (gridvolume: values at the cell
                # centres, clamped to the edge values beyond the outer ones), one volume per
                # field; its data is indexed [z][y][x], ours [x][y][z].
                box = mi.ScalarTransform4f().translate(list(map(float, grids["lo"]))).scale(
                    list(map(float, np.asarray(grids["hi"]) - np.asarray(grids["lo"]))))

                def volume(field):
                    data = np.ascontiguousarray(np.transpose(field, (2, 1, 0)), np.float32)[..., None]
                    return mi.load_dict({"type": "gridvolume", "grid": mi.VolumeGrid(data), "filter_type": "trilinear",
                                         "to_world": box})

                self.volumes = [volume(grids["sigma_t"]), volume(grids["sigma_s"])] + [
                    volume(grids["emission"][..., a]) for a in range(3)]

        def voxel(self, p):
            """The flat C-order [i, j, k] index of p's voxel (nearest, as the native core)."""
            q = (p - self.lo) * self.inv_d
            i = dr.clip(mi.Int32(dr.floor(q.x)), 0, self.n[0] - 1)
            j = dr.clip(mi.Int32(dr.floor(q.y)), 0, self.n[1] - 1)
            k = dr.clip(mi.Int32(dr.floor(q.z)), 0, self.n[2] - 1)
            return mi.UInt32((i * self.n[1] + j) * self.n[2] + k)

        def fields(self, p, which, active):
            """The fields named in `which` ("t", "s", "e") at p: the voxel's values, or
            Mitsuba's trilinear interpolation of them."""
            out = []
            if self.trilinear:
                it = dr.zeros(mi.Interaction3f)
                it.p = p
                for name in which:
                    if name == "e":
                        out.append(mi.Color3f(*(self.volumes[2 + a].eval_1(it, active) for a in range(3))))
                    else:
                        out.append(self.volumes[0 if name == "t" else 1].eval_1(it, active))
                return out
            v = self.voxel(p)
            for name in which:
                if name == "e":
                    out.append(mi.Color3f(*(dr.gather(mi.Float, self.emission[a], v, active) for a in range(3))))
                else:
                    out.append(dr.gather(mi.Float, self.sigma_t if name == "t" else self.sigma_s, v, active))
            return out

        def segment_end(self, scene, ray, active):
            """Where the medium ends along ray: the grid's far face or the first solid."""
            bbox = mi.BoundingBox3f(self.lo, self.hi)
            hit, _, t_far = bbox.ray_intersect(ray)
            t_end = dr.select(hit, dr.maximum(t_far, 0.0), 0.0)
            si = scene.ray_intersect(ray, active)
            return dr.select(si.is_valid(), dr.minimum(si.t, t_end), t_end)

        @dr.syntax
        def sample(self, scene, sampler, ray_, medium=None, active=True):
            ray = mi.Ray3f(ray_)
            active = mi.Bool(active)
            L = mi.Color3f(0.0)
            # The camera may sit outside the grid: start at its near face.
            bbox = mi.BoundingBox3f(self.lo, self.hi)
            hit, t_near, _ = bbox.ray_intersect(ray)
            active &= hit
            t = dr.select(hit, dr.maximum(t_near, 0.0), 0.0)
            t_end = self.segment_end(scene, ray, active)
            depth = mi.UInt32(0)
            while active:
                # Emission along the segment by ratio tracking: at every tentative collision
                # j / sigma_bar times the running product of (1 - sigma_t / sigma_bar), an
                # unbiased estimate of T there.
                tr = mi.Float(1.0)
                s = mi.Float(t)
                tracking = mi.Bool(active)
                while tracking:
                    s += -dr.log(1.0 - sampler.next_1d(tracking)) / self.majorant
                    tracking &= s < t_end
                    e, st = self.fields(ray(s), "et", tracking)
                    L[tracking] += tr * e / self.majorant
                    tr[tracking] *= 1.0 - st / self.majorant
                    tracking &= tr > 0.0
                # The next real collision by delta tracking (fresh random numbers).
                s = mi.Float(t)
                searching = mi.Bool(active)
                collided = mi.Bool(False)
                while searching:
                    s += -dr.log(1.0 - sampler.next_1d(searching)) / self.majorant
                    searching &= s < t_end
                    st = self.fields(ray(s), "t", searching)[0]
                    real = searching & (sampler.next_1d(searching) * self.majorant < st)
                    collided |= real
                    searching &= ~real
                active &= collided
                # Scatter with probability sigma_s / sigma_t (analog), else absorbed.
                p = ray(s)
                st, ss = self.fields(p, "ts", active)
                active &= sampler.next_1d(active) * st < ss
                depth[active] += 1
                active &= depth < self.max_depth
                wo = sample_hg(self.g, sampler.next_2d(active), ray.d)
                ray[active] = mi.Ray3f(p, wo)
                t[active] = 0.0
                t_end[active] = self.segment_end(scene, mi.Ray3f(p, wo), active)
            return L, mi.Bool(True), []

    mi.register_integrator("firesmoke_delta_emission", lambda props: DeltaTrackingEmission(props))


def sample_hg(g: float, u, d):
    """A direction from the Henyey-Greenstein phase function around d (g = 0: uniform)."""
    if abs(g) < 1e-3:
        cos_t = 1.0 - 2.0 * u.x
    else:
        s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u.x)
        cos_t = (1.0 + g * g - s * s) / (2.0 * g)
    sin_t = dr.safe_sqrt(1.0 - cos_t * cos_t)
    phi = 2.0 * dr.pi * u.y
    frame = mi.Frame3f(d)
    return frame.to_world(mi.Vector3f(sin_t * dr.cos(phi), sin_t * dr.sin(phi), cos_t))


def solid_mesh(solid: np.ndarray, lo, spacing) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of every solid voxel face whose neighbour is not solid (or off the grid):
    vertices (n, 3) float32 in metres and faces (m, 3) uint32."""
    s = np.pad(solid > 0, 1)
    verts, faces = [], []
    lo, spacing = np.asarray(lo, float), np.asarray(spacing, float)
    for axis in range(3):
        for side in (0, 1):
            shift = np.roll(s, -1 if side else 1, axis=axis)
            ijk = np.argwhere(s & ~shift) - 1  # padded index back to grid index
            if not len(ijk):
                continue
            a, b = [x for x in range(3) if x != axis]
            corner = ijk.astype(float)
            corner[:, axis] += side
            quad = np.repeat(corner[:, None, :], 4, axis=1)
            quad[:, 1, a] += 1
            quad[:, 2, a] += 1
            quad[:, 2, b] += 1
            quad[:, 3, b] += 1
            base = sum(len(v) for v in verts)
            verts.append((lo + quad.reshape(-1, 3) * spacing).astype(np.float32))
            idx = base + 4 * np.arange(len(ijk))[:, None]
            faces.append(np.concatenate([idx + [0, 1, 2], idx + [0, 2, 3]]).astype(np.uint32))
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.concatenate(verts), np.concatenate(faces)


def render(scene, camera, spp: int, seed: int = 0, g: float = 0.0, max_depth: int = 256,
           interpolation: str = "nearest") -> np.ndarray:
    """Linear radiance (height, width, 3) of a firesmoke RenderScene through a
    firesmoke Camera, in Mitsuba with the delta-tracking integrator above; `interpolation`
    "nearest" (each voxel's value, as the core's nearest mode) or "trilinear" (Mitsuba's
    gridvolume with its trilinear filter; solid voxels hold nothing, as in the core)."""
    mi = _mitsuba()
    if scene.lamps:
        raise ValueError("the Mitsuba check has no lamps; it renders the fire's own light")
    grid = scene.grid
    lo = np.asarray(grid.min_corner_m, float)
    spacing = np.asarray(grid.spacing_m, float)
    shape = np.asarray(scene.sigma_t.shape)
    emission = scene.emission if scene.emission is not None else np.zeros((*shape, 3), np.float32)
    objects = {"type": "scene",
               "integrator": {"type": "firesmoke_delta_emission", "max_depth": max_depth},
               "sensor": {"type": "perspective", "fov": camera.fov_y_deg, "fov_axis": "y",
                          # rays start at the near plane: at Mitsuba's default 1 cm they skip
                          # the smoke at the lens (the sample case's camera sits in it: -17%)
                          "near_clip": 1e-6,
                          "to_world": mi.ScalarTransform4f().look_at(origin=camera.position, target=camera.look_at,
                                                                     up=camera.up),
                          "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
                          "film": {"type": "hdrfilm", "width": camera.width, "height": camera.height,
                                   "rfilter": {"type": "box"}, "pixel_format": "rgb"}}}
    if scene.solid is not None and scene.solid.any():
        verts, faces = solid_mesh(scene.solid, lo, spacing)
        mesh = mi.Mesh("solids", len(verts), len(faces))
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(verts.ravel())
        params["faces"] = mi.UInt32(faces.ravel())
        params.update()
        objects["solids"] = mesh
    mscene = mi.load_dict(objects)
    integrator = mscene.integrator()
    sigma_t = np.maximum(scene.sigma_t, 0).astype(np.float32)
    sigma_s = np.clip(scene.sigma_s, 0, sigma_t).astype(np.float32)
    emission = np.maximum(emission, 0).astype(np.float32)
    if interpolation == "trilinear" and scene.solid is not None:
        # the core's trilinear medium: nothing in a solid voxel, whose faces are the mesh
        inside = scene.solid >= 0.5
        sigma_t, sigma_s, emission = (np.where(inside[..., None] if a.ndim == 4 else inside, 0, a).astype(np.float32)
                                      for a in (sigma_t, sigma_s, emission))
    integrator.setup({"lo": lo, "hi": lo + shape * spacing, "spacing": spacing, "shape": shape, "sigma_t": sigma_t,
                      "sigma_s": sigma_s, "emission": emission, "g": g, "interpolation": interpolation})
    img = mi.render(mscene, spp=spp, seed=seed)
    return np.asarray(img, np.float32)[..., :3]


def compare(scene, camera, ours_spp: int, mitsuba_spp: int, max_depth: int = 64, interpolation: str = "nearest") -> dict:
    """firesmoke's reference estimator and Mitsuba on the same scene, each as two
    independent halves: their means (linear RGB), the noise of each mean (half the
    halves' relative L2 difference) and the seconds each took."""
    from firesmoke_addon.render import images
    from firesmoke_addon.render.marcher import render_halves

    t = time.perf_counter()
    o = [h[..., :3] for h in render_halves(scene, camera, ours_spp, mode="reference", max_depth=max_depth,
                                           samples_per_pass=256, interpolation=interpolation)]
    ours_s = time.perf_counter() - t
    t = time.perf_counter()
    m = [render(scene, camera, mitsuba_spp // 2, seed=seed, max_depth=max_depth, interpolation=interpolation)
         for seed in (1, 2)]
    mitsuba_s = time.perf_counter() - t
    return {"ours": 0.5 * (o[0] + o[1]), "ours_noise": 0.5 * images.relative_l2(o[0], o[1]), "ours_seconds": ours_s,
            "mitsuba": 0.5 * (m[0] + m[1]), "mitsuba_noise": 0.5 * images.relative_l2(m[0], m[1]),
            "mitsuba_seconds": mitsuba_s}
