"""The Embree ray caster: any camera, the reference the rasteriser is tested against.

Embree (float32) finds the first triangle along each ray; the hit is then recomputed in float64
(Moeller-Trumbore against that triangle) for the depth and the barycentric weights, so colour and depth
come from the same arithmetic as the rasteriser's. Rays are scaled so the ray parameter is z-depth.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .filtering import shade_footprint
from .shading import face_params_tab, shade, vertex_gain

RAYS_PER_CHUNK = 1 << 21


@nb.njit(parallel=True, cache=True)
def refine_hits(prim, org, dirs, vertices, faces, t_out, b_out):
    """float64 ray/triangle intersection for rays whose Embree hit is prim[i] (>= 0)."""
    n = prim.shape[0]
    for i in nb.prange(n):
        f = prim[i]
        if f < 0:
            t_out[i] = np.inf
            continue
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        e1x = np.float64(vertices[b, 0]) - vertices[a, 0]
        e1y = np.float64(vertices[b, 1]) - vertices[a, 1]
        e1z = np.float64(vertices[b, 2]) - vertices[a, 2]
        e2x = np.float64(vertices[c, 0]) - vertices[a, 0]
        e2y = np.float64(vertices[c, 1]) - vertices[a, 1]
        e2z = np.float64(vertices[c, 2]) - vertices[a, 2]
        dx = dirs[i, 0]
        dy = dirs[i, 1]
        dz = dirs[i, 2]
        px = dy * e2z - dz * e2y
        py = dz * e2x - dx * e2z
        pz = dx * e2y - dy * e2x
        det = e1x * px + e1y * py + e1z * pz
        if det == 0.0:
            t_out[i] = np.inf
            continue
        inv = 1.0 / det
        sx = org[i, 0] - vertices[a, 0]
        sy = org[i, 1] - vertices[a, 1]
        sz = org[i, 2] - vertices[a, 2]
        u = (sx * px + sy * py + sz * pz) * inv
        qx = sy * e1z - sz * e1y
        qy = sz * e1x - sx * e1z
        qz = sx * e1y - sy * e1x
        v = (dx * qx + dy * qy + dz * qz) * inv
        t_out[i] = (e2x * qx + e2y * qy + e2z * qz) * inv
        # Embree's float32 hit may sit a hair outside in float64: keep the weights on the triangle
        u = min(max(u, 0.0), 1.0)
        v = min(max(v, 0.0), 1.0)
        if u + v > 1.0:
            s = u + v
            u /= s
            v /= s
        b_out[i, 0] = 1.0 - u - v
        b_out[i, 1] = u
        b_out[i, 2] = v


@nb.njit(parallel=True, cache=True)
def shade_hits(prim, bary, vgain, faces, uvs, face_material, face_tint, atlas, materials, bg, rgb_out):
    for i in nb.prange(prim.shape[0]):
        f = prim[i]
        if f < 0:
            rgb_out[i, 0] = bg[0]
            rgb_out[i, 1] = bg[1]
            rgb_out[i, 2] = bg[2]
        else:
            shade(f, bary[i, 0], bary[i, 1], bary[i, 2], vgain, faces, uvs, face_material, face_tint,
                  atlas, materials, rgb_out, i)


@nb.njit(parallel=True, cache=True, error_model="numpy")
def shade_hits_footprint(prim, bary, t, r0, W, ftab, itab, face_material, G, FP, Rwc, f, fy, x0, y0, ptex, pchart,
                         prect, pnlev, pmulti, pface_chart, bg, rgb_out):
    """:func:`shade_hits` with each texture integrated over the pixel's footprint (ray differentials: the
    rays through the neighbouring pixels met on the hit face's plane, :func:`whugen.render.filtering.uv_jacobian`),
    for the hits of rows r0.. of a W-wide image, in row order."""
    for i in nb.prange(prim.shape[0]):
        fc = prim[i]
        if fc < 0:
            rgb_out[i, 0] = bg[0]
            rgb_out[i, 1] = bg[1]
            rgb_out[i, 2] = bg[2]
            continue
        m = face_material[fc]
        shade_footprint(face_params_tab(fc, ftab, itab), bary[i, 0], bary[i, 1], bary[i, 2], FP, fc, G, Rwc, f, fy,
                        x0, y0, np.float64(i % W), np.float64(r0 + i // W), np.float64(np.float32(t[i])), m,
                        pface_chart[fc] if pmulti[m] else -1, ptex, pchart, prect, pnlev, rgb_out, i)


#: one BVH is built (and committed) at a time in a process
_BUILD_LOCK = __import__("threading").Lock()
#: Embree (through embreex) crashes a process that holds more than about a thousand scenes at once (one is
#: made per cached scene or store tile): past this many, the oldest caster is dropped from its scene's cache
#: (it is built again if that scene is cast against again)
MAX_LIVE_CASTERS = 256
_LIVE = None          # OrderedDict: id(caster) -> weakref to its scene, oldest first


def _register(scene, caster) -> None:
    """Note a new caster; drop the oldest ones beyond MAX_LIVE_CASTERS (called under _BUILD_LOCK)."""
    global _LIVE
    import collections
    import weakref
    if _LIVE is None:
        _LIVE = collections.OrderedDict()
    _LIVE[id(caster)] = weakref.ref(scene)
    weakref.finalize(caster, _LIVE.pop, id(caster), None)
    while len(_LIVE) > MAX_LIVE_CASTERS:
        _, ref = _LIVE.popitem(last=False)
        old = ref()
        if old is not None:
            old._cache.pop("raycaster", None)


class RayCaster:
    """Embree BVH over a scene; built once per scene and process (cached on the scene)."""

    def __new__(cls, scene):
        with _BUILD_LOCK:
            cached = scene._cache.get("raycaster")
            if cached is not None:
                return cached
            self = super().__new__(cls)
            from embreex import mesh_construction, rtcore_scene

            import weakref
            self._scene = weakref.ref(scene)       # no cycle: the caster goes with its scene's cache entry
            self._embree = rtcore_scene.EmbreeScene()
            self._v = np.ascontiguousarray(scene.vertices, np.float32)     # kept alive with the BVH
            self._f = np.ascontiguousarray(scene.faces, np.int32)
            self._mesh = mesh_construction.TriangleMesh(self._embree, self._v, self._f)
            # commit the BVH now, inside the lock (embreex commits on the first run): a scene built while
            # another thread casts against another one crashed Embree (signal 11) in a threaded DSM
            self._embree.run(np.zeros((1, 3), np.float32), np.array([[0.0, 0.0, -1.0]], np.float32), output=1)
            scene._cache["raycaster"] = self
            _register(scene, self)
            return self

    @property
    def scene(self):
        sc = self._scene()
        if sc is None:
            raise RuntimeError("the scene of this ray caster is gone")
        return sc

    def __init__(self, scene):
        pass

    def cast(self, origins, directions):
        """First hits of rays: (t float64 with inf for a miss, barycentrics (N,3)), and prim ids via .last_prim."""
        t, bary, self.last_prim = self.cast_prims(origins, directions)
        return t, bary

    def cast_prims(self, origins, directions):
        """(t, barycentrics, prim ids) of first hits: :meth:`cast` without the ``last_prim`` attribute, so
        threads can share one caster."""
        org = np.ascontiguousarray(origins, np.float64)
        dirs = np.ascontiguousarray(directions, np.float64)
        n = len(org)
        t = np.empty(n)
        bary = np.zeros((n, 3))
        prim = np.empty(n, np.int32)
        for s in range(0, n, RAYS_PER_CHUNK):
            e = min(n, s + RAYS_PER_CHUNK)
            res = self._embree.run(org[s:e].astype(np.float32), dirs[s:e].astype(np.float32), output=1)
            p = np.where(res["geomID"] >= 0, res["primID"], -1).astype(np.int32)
            prim[s:e] = p
            refine_hits(p, org[s:e], dirs[s:e], self._v, self._f, t[s:e], bary[s:e])
        prim[~np.isfinite(t)] = -1
        return t, bary, prim

    def render(self, camera, background_rgb=(0, 0, 0), texture_filter: str = "point", footprints=None):
        """(rgb uint8 (H, W, 3), depth float32 m (0 = nothing), face id int32 (-1 = nothing)); with
        ``texture_filter="area"`` each texture integrated over its pixel's footprint (``footprints``: the
        frame's :func:`whugen.render.filtering.face_footprints`, None: made here) and rgb uint16 linear
        light (whugen.radiometry.LIGHT16_SCALE), as the rasteriser makes it."""
        W, H = camera.width, camera.height
        depth = np.zeros((H, W), np.float32)
        face = np.full((H, W), -1, np.int32)
        area = texture_filter == "area"
        dt = np.uint16 if area else np.uint8
        rgb = np.empty((H, W, 3), dt)
        self.last_bary = np.zeros((H, W, 3))
        rows = max(1, RAYS_PER_CHUNK // W)
        sc = self.scene
        if area:
            from .raster import background_light16
            bg = background_light16(background_rgb)
        else:
            bg = np.asarray(background_rgb, np.uint8)
        us = np.arange(W, dtype=np.float64)
        if texture_filter == "area":
            from .filtering import face_footprints, face_uv_gradients, scene_pyramid
            from .shading import face_tables
            pyr = scene_pyramid(sc)
            ftab, itab = face_tables(sc, linear=True)
            G = face_uv_gradients(sc)
            FP = face_footprints(sc, camera) if footprints is None else footprints
        for r0 in range(0, H, rows):
            r1 = min(H, r0 + rows)
            uu, vv = np.meshgrid(us, np.arange(r0, r1, dtype=np.float64))
            d = camera.rays(uu.ravel(), vv.ravel())
            o = np.broadcast_to(camera.C_world, d.shape)
            t, bary = self.cast(o, d)
            prim = self.last_prim
            hit = prim >= 0
            depth[r0:r1] = np.where(hit, t, 0.0).reshape(r1 - r0, W)
            face[r0:r1] = prim.reshape(r1 - r0, W)
            self.last_bary[r0:r1] = bary.reshape(r1 - r0, W, 3)
            out = np.empty((len(prim), 3), dt)
            if texture_filter == "area":
                shade_hits_footprint(prim, bary, t, r0, W, ftab, itab, sc.face_material, G, FP,
                                     np.ascontiguousarray(camera.Rwc), camera.f_px, camera.fy_px, camera.x0_px,
                                     camera.y0_px, pyr.kernel_tex(sc.atlas), pyr.chart, pyr.rect, pyr.nlev, pyr.multi,
                                     pyr.face_chart, bg, out)
            else:
                shade_hits(prim, bary, vertex_gain(sc), sc.faces, sc.uvs, sc.face_material, sc.face_tint,
                           sc.atlas, sc.materials, bg, out)
            rgb[r0:r1] = out.reshape(r1 - r0, W, 3)
        return rgb, depth, face
