"""The z-buffer rasteriser (the default renderer): exact, point-sampled, perspective-correct.

* Every pixel is sampled once at its centre (integer coordinates): depth is the z-depth of the nearest
  surface there, never a blend, so building edges have no flying pixels.
* Coverage uses edge functions that are exactly antisymmetric in floating point plus a top-left tie
  rule, so a mesh without cracks is rendered without cracks or double hits.
* Depth is interpolated as 1/z (linear in screen space): exact for planar triangles. The z-buffer holds
  1/z (larger is nearer), so a fragment costs no division.
* The image is cut into square screen tiles; triangles are binned to tiles and each tile is rasterised by
  one thread with its own z-buffer, in triangle order, so the result is deterministic with any number of
  threads (ties in depth keep the first triangle).
* Triangles with a vertex at or behind the near plane (depth <= 1 mm) are skipped: the rasteriser is for
  cameras that look at the scene from outside it (aerial ones); the ray caster takes any camera.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..buffers import FrameBuffers  # noqa: F401 - the render's callers import it from here
from .layers import FaceLayer, LayerInputs, materialized
from .filtering import CHART_DTYPE, face_footprints, face_uv_gradients, point_footprints, scene_pyramid, shade_footprint
from .shading import face_params_tab, face_tables, shade_params, texel_label

TILE_PX = 64
NEAR_M = 1e-3


@nb.njit(cache=True, inline="always", error_model="numpy")
def world_to_camera(R_cw, C, x, y, z):
    """Xc = R_cw (X - C) in float64 (R_cw = Rwc^T): the photogrammetric camera coordinates of a point."""
    dx = np.float64(x) - C[0]
    dy = np.float64(y) - C[1]
    dz = np.float64(z) - C[2]
    return (R_cw[0, 0] * dx + R_cw[0, 1] * dy + R_cw[0, 2] * dz,
            R_cw[1, 0] * dx + R_cw[1, 1] * dy + R_cw[1, 2] * dz,
            R_cw[2, 0] * dx + R_cw[2, 1] * dy + R_cw[2, 2] * dz)


@nb.njit(parallel=True, cache=True, error_model="numpy")
def project_vertices(vertices, R_cw, C, f, x0, y0, fy):
    """Screen u, v (pixels) and z-depth (m) of every vertex, in float64 (focal lengths f along u, fy along v)."""
    n = vertices.shape[0]
    su = np.empty(n)
    sv = np.empty(n)
    sz = np.empty(n)
    for i in nb.prange(n):
        xc, yc, zc = world_to_camera(R_cw, C, vertices[i, 0], vertices[i, 1], vertices[i, 2])
        d = -zc
        sz[i] = d
        if d > 0:
            su[i] = x0 + f * xc / d
            sv[i] = y0 - fy * yc / d
        else:
            su[i] = np.nan
            sv[i] = np.nan
    return su, sv, sz


@nb.njit(cache=True, inline="always", error_model="numpy")
def _edge(xi, yi, xj, yj, px, py):
    # exactly antisymmetric in (i, j): E_ji == -E_ij bit for bit
    return (xi - px) * (yj - py) - (yi - py) * (xj - px)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _top_left(xi, yi, xj, yj):
    # for a direction d and its reverse -d exactly one is true
    dy = yj - yi
    return dy < 0.0 or (dy == 0.0 and xj - xi > 0.0)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _ccw(ax, ay, bx, by, cx, cy):
    """The triangle made counter-clockwise (edge functions positive inside) and its top-left flags:
    (swapped, bx, by, cx, cy, area2, tl12, tl20, tl01); ``swapped`` says vertices 1 and 2 traded places."""
    area2 = _edge(ax, ay, bx, by, cx, cy)
    swapped = area2 < 0.0
    if swapped:
        bx, cx = cx, bx
        by, cy = cy, by
        area2 = -area2
    return (swapped, bx, by, cx, cy, area2, _top_left(bx, by, cx, cy), _top_left(cx, cy, ax, ay),
            _top_left(ax, ay, bx, by))


@nb.njit(cache=True, inline="always", error_model="numpy")
def _inside(ax, ay, bx, by, cx, cy, tl12, tl20, tl01, fx, fy):
    """Whether (fx, fy) is covered by the CCW triangle under the top-left rule, and the edge values
    (e0 opposite vertex 0, e1, e2) there."""
    e0 = _edge(bx, by, cx, cy, fx, fy)
    if e0 < 0.0 or (e0 == 0.0 and not tl12):
        return False, e0, 0.0, 0.0
    e1 = _edge(cx, cy, ax, ay, fx, fy)
    if e1 < 0.0 or (e1 == 0.0 and not tl20):
        return False, e0, e1, 0.0
    e2 = _edge(ax, ay, bx, by, fx, fy)
    if e2 < 0.0 or (e2 == 0.0 and not tl01):
        return False, e0, e1, e2
    return True, e0, e1, e2


@nb.njit(cache=True, inline="always", error_model="numpy")
def _edge_slope(xi, yi, xj, yj):
    """dx/dy of edge i -> j (0 for a horizontal edge)."""
    dy = yj - yi
    return (xj - xi) / dy if dy != 0.0 else 0.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def _edge_bound(xi, yi, xj, yj, slope, fy, lo, hi):
    """Narrow [lo, hi] to where the row y = fy is on the inner side (E_ij >= 0) of edge i -> j.

    E_ij(x) = a + (yi - yj) x: a lower bound where yi > yj, an upper bound where yi < yj; the crossing is
    xi + (fy - yi) * slope. Only a bracket: the pixels in it are still tested exactly.
    """
    if yi > yj:
        lo = max(lo, xi + (fy - yi) * slope)
    elif yi < yj:
        hi = min(hi, xi + (fy - yi) * slope)
    elif (yi - fy) * (xi - xj) < 0.0:
        hi = -np.inf
    return lo, hi


@nb.njit(cache=True, error_model="numpy")
def bin_triangles(faces, su, sv, sz, width, height, tile):
    """Screen bounding boxes of the drawable triangles and their lists per screen tile."""
    m = faces.shape[0]
    ntx = (width + tile - 1) // tile
    nty = (height + tile - 1) // tile
    bbox = np.empty((m, 4), np.int32)
    counts = np.zeros(ntx * nty + 1, np.int64)
    skipped_near = 0
    for f in range(m):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        bbox[f, 0] = 1
        bbox[f, 1] = 0
        if sz[a] <= NEAR_M or sz[b] <= NEAR_M or sz[c] <= NEAR_M:
            if sz[a] > NEAR_M or sz[b] > NEAR_M or sz[c] > NEAR_M:
                skipped_near += 1
            continue
        umin = min(su[a], su[b], su[c])
        umax = max(su[a], su[b], su[c])
        vmin = min(sv[a], sv[b], sv[c])
        vmax = max(sv[a], sv[b], sv[c])
        if umax < 0.0 or vmax < 0.0 or umin > width - 1.0 or vmin > height - 1.0:
            continue
        x0 = max(np.int64(np.ceil(umin)), 0)
        x1 = min(np.int64(np.floor(umax)), width - 1)
        y0 = max(np.int64(np.ceil(vmin)), 0)
        y1 = min(np.int64(np.floor(vmax)), height - 1)
        if x0 > x1 or y0 > y1:
            continue
        area2 = _edge(su[a], sv[a], su[b], sv[b], su[c], sv[c])
        if area2 == 0.0 or not np.isfinite(area2):
            continue
        bbox[f, 0] = x0
        bbox[f, 1] = x1
        bbox[f, 2] = y0
        bbox[f, 3] = y1
        for ty in range(y0 // tile, y1 // tile + 1):
            for tx in range(x0 // tile, x1 // tile + 1):
                counts[ty * ntx + tx + 1] += 1
    offsets = np.cumsum(counts)
    fill = offsets[:-1].copy()
    items = np.empty(offsets[-1], np.int32)
    for f in range(m):
        if bbox[f, 0] > bbox[f, 1]:
            continue
        for ty in range(bbox[f, 2] // tile, bbox[f, 3] // tile + 1):
            for tx in range(bbox[f, 0] // tile, bbox[f, 1] // tile + 1):
                t = ty * ntx + tx
                items[fill[t]] = f
                fill[t] += 1
    return bbox, offsets, items, skipped_near


@nb.njit(parallel=True, cache=True, error_model="numpy")
def raster_tiles(faces, su, sv, sz, bbox, offsets, items, width, height, tile, depth_out, face_out, want_face,
                 covered, shade_rgb, ftab, itab, face_material, atlas, bg, rgb_flat,
                 want_layers, face_class, label_atlas, mat_labelled, sem_out,
                 filt, G, FP, Rwc, cam_f, cam_fy, cam_x0, cam_y0, ptex, pchart, prect, pnlev, pmulti, pface_chart):
    """Rasterise every screen tile (one thread each) and, if ``shade_rgb``, colour its pixels at once
    while the tile's triangles are hot in cache. ``rgb_flat`` is the (H * W, 3) view of the RGB image.

    With ``want_layers`` it also writes each pixel's class (the face's, or its material's texel label); the
    layers that are constant over a face come from the face ids (``want_face``, :class:`FaceLayer`).

    With ``filt`` the colour is the texture integrated over the pixel footprint (:mod:`.filtering`: the
    face's uv gradients ``G``, the camera, the scene's pyramid); otherwise one bilinear lookup."""
    ntx = (width + tile - 1) // tile
    nty = (height + tile - 1) // tile
    for t in nb.prange(ntx * nty):
        ty = t // ntx
        tx = t - ty * ntx
        X0 = tx * tile
        Y0 = ty * tile
        X1 = min(X0 + tile, width) - 1
        Y1 = min(Y0 + tile, height) - 1
        zb = np.zeros((tile, tile))          # 1 / depth: larger is nearer, 0 = nothing yet
        fb = np.full((tile, tile), -1, np.int32)
        # the winner's perspective weights (edge value / vertex depth) of its vertices 1 and 2, as stored
        wb1 = np.empty((tile, tile))
        wb2 = np.empty((tile, tile))
        zd = np.empty((tile, tile))
        for k in range(offsets[t], offsets[t + 1]):
            f = items[k]
            i0 = faces[f, 0]
            i1 = faces[f, 1]
            i2 = faces[f, 2]
            ax = su[i0]
            ay = sv[i0]
            bx = su[i1]
            by = sv[i1]
            cx = su[i2]
            cy = sv[i2]
            za = sz[i0]
            zb_ = sz[i1]
            zc = sz[i2]
            swapped, bx, by, cx, cy, area2, tl12, tl20, tl01 = _ccw(ax, ay, bx, by, cx, cy)
            if swapped:
                zb_, zc = zc, zb_
            ia = 1.0 / za
            ib = 1.0 / zb_
            ic = 1.0 / zc
            inv_area = 1.0 / area2
            bx0 = max(bbox[f, 0], X0)
            bx1 = min(bbox[f, 1], X1)
            wide = bx1 - bx0 > 6
            s12 = _edge_slope(bx, by, cx, cy)
            s20 = _edge_slope(cx, cy, ax, ay)
            s01 = _edge_slope(ax, ay, bx, by)
            for py in range(max(bbox[f, 2], Y0), min(bbox[f, 3], Y1) + 1):
                fy = np.float64(py)
                x_lo = bx0
                x_hi = bx1
                if wide:   # the row's span from the three edge lines, widened by a pixel: exact tests below
                    lo, hi = _edge_bound(bx, by, cx, cy, s12, fy, -np.inf, np.inf)
                    lo, hi = _edge_bound(cx, cy, ax, ay, s20, fy, lo, hi)
                    lo, hi = _edge_bound(ax, ay, bx, by, s01, fy, lo, hi)
                    if hi < x_lo - 1.0 or lo > x_hi + 1.0:
                        continue
                    if lo > x_lo + 1.0:
                        x_lo = np.int64(np.ceil(lo)) - 1
                    if hi < x_hi - 1.0:
                        x_hi = np.int64(np.floor(hi)) + 1
                for px in range(x_lo, x_hi + 1):
                    ok, e0, e1, e2 = _inside(ax, ay, bx, by, cx, cy, tl12, tl20, tl01, np.float64(px), fy)
                    if not ok:
                        continue
                    w1 = e1 * ib
                    w2 = e2 * ic
                    iz = (e0 * ia + w1 + w2) * inv_area
                    if iz > zb[py - Y0, px - X0]:
                        zb[py - Y0, px - X0] = iz
                        fb[py - Y0, px - X0] = f
                        if swapped:
                            w1, w2 = w2, w1
                        wb1[py - Y0, px - X0] = w1 * inv_area
                        wb2[py - Y0, px - X0] = w2 * inv_area
        # the divisions first, in a loop over the tile that vectorises (IEEE division gives the same bits
        # either way): 1 / depth, and the perspective-correct barycentrics, the weights over their sum
        th = Y1 - Y0 + 1
        tw = X1 - X0 + 1
        for i in range(th):
            for j in range(tw):
                z = zb[i, j] if fb[i, j] >= 0 else 1.0
                zd[i, j] = 1.0 / z
                wb1[i, j] = wb1[i, j] / z
                wb2[i, j] = wb2[i, j] / z
        last = -1
        n_cov = 0
        P = face_params_tab(0, ftab, itab)
        # the winner face's class, gathered when the face changes (every dozen pixels or so)
        f_cls = np.uint16(0)
        f_lab = False
        f_mat = 0
        f_want = -1
        for py in range(Y0, Y1 + 1):
            for px in range(X0, X1 + 1):
                f = fb[py - Y0, px - X0]
                if want_face:
                    face_out[py, px] = f
                if f < 0:
                    depth_out[py, px] = 0.0
                    if want_layers:
                        sem_out[py, px] = 0
                    if shade_rgb:
                        o = py * width + px
                        rgb_flat[o, 0] = bg[0]
                        rgb_flat[o, 1] = bg[1]
                        rgb_flat[o, 2] = bg[2]
                    continue
                depth_out[py, px] = zd[py - Y0, px - X0]
                n_cov += 1
                if f != last:
                    P = face_params_tab(f, ftab, itab)
                    last = f
                    if filt:
                        f_mat = face_material[f]
                        f_want = pface_chart[f] if pmulti[f_mat] else -1
                    if want_layers:
                        f_cls = face_class[f]
                        f_lab = mat_labelled[face_material[f]] != 0
                b1 = wb1[py - Y0, px - X0]
                b2 = wb2[py - Y0, px - X0]
                if want_layers:
                    cls = f_cls
                    if f_lab:
                        lab = texel_label(P, 1.0 - b1 - b2, b1, b2, label_atlas)
                        if lab > 0:
                            cls = lab
                    sem_out[py, px] = cls
                if shade_rgb:
                    if filt:
                        shade_footprint(P, 1.0 - b1 - b2, b1, b2, FP, f, G, Rwc, cam_f, cam_fy, cam_x0, cam_y0,
                                        np.float64(px), np.float64(py), np.float64(zd[py - Y0, px - X0]), f_mat,
                                        f_want, ptex, pchart, prect, pnlev, rgb_flat, py * width + px)
                    else:
                        shade_params(P, 1.0 - b1 - b2, b1, b2, atlas, rgb_flat, py * width + px)
        covered[t] = n_cov


def _filter_args(scene, filt: bool, camera, bbox, point: bool = False):
    """(uv gradients, face footprints, pyramid texel sources, charts, rects, level counts, multi-chart flags,
    face charts) for the kernels, or small placeholders of the same types that they do not read. ``point``:
    the footprints of one bilinear read of level 0 (:func:`point_footprints`)."""
    if filt:
        p = scene_pyramid(scene)
        fp = point_footprints(scene.n_faces) if point else face_footprints(scene, camera, bbox[:, 0] <= bbox[:, 1])
        return (face_uv_gradients(scene), fp,
                p.kernel_tex(scene.atlas), p.chart, p.rect, p.nlev, p.multi, p.face_chart)
    from ..radiometry import SRGB8_TO_LINEAR
    from .filtering import MAX_LEVELS
    tex = (np.zeros((1, 1, 3), np.uint16), np.zeros((1, 1, 3), np.uint8), SRGB8_TO_LINEAR,
           np.zeros((1, MAX_LEVELS, 2), np.int32))
    return (np.zeros((1, 10)), np.zeros((1, 5)), tex, np.zeros((1, 1), CHART_DTYPE),
            np.zeros((1, MAX_LEVELS, 4), np.int32), np.ones(1, np.int32), np.zeros(1, np.uint8), np.zeros(1, np.int32))


def background_linear(background_rgb) -> np.ndarray:
    """The background colour (sRGB bytes) as the linear light a renderer in light fills empty pixels with."""
    from ..radiometry import SRGB8_TO_LINEAR
    return SRGB8_TO_LINEAR[np.asarray(background_rgb, np.uint8)].astype(np.float64)


def background_light16(background_rgb) -> np.ndarray:
    """:func:`background_linear` as the uint16 light of a frame (whugen.radiometry.LIGHT16_SCALE)."""
    from ..radiometry import light16
    return light16(background_linear(background_rgb))


#: where triangles that reach behind the camera are cut (m of z-depth): well in front of NEAR_M, and close
#: enough that no aerial view sees a surface nearer
CLIP_NEAR_M = 0.05


@nb.njit(cache=True)
def _any_crossing(faces, sz, near):
    """Whether some triangle has vertices on both sides of the plane z-depth = ``near``."""
    for f in range(faces.shape[0]):
        a = sz[faces[f, 0]] > near
        if a != (sz[faces[f, 1]] > near) or a != (sz[faces[f, 2]] > near):
            return True
    return False


def clip_near(scene, sz):
    """``scene`` with every triangle that crosses the plane z-depth = CLIP_NEAR_M (``sz``: its vertices'
    z-depths) replaced by the one or two triangles of its part in front (new vertices on its edges, their
    texture coordinates interpolated along the edge, which is exact: both are affine on the triangle), or
    ``scene`` itself when no triangle crosses. Tilted views of large triangles (a ground plane, a DSM's
    facets) need it; the nadir views of a town never do."""
    if (sz > CLIP_NEAR_M).all() or not _any_crossing(scene.faces, sz, CLIP_NEAR_M):
        return scene            # (the usual case: a vertex test, or one pass over the faces)
    dv = sz[scene.faces]
    front = dv > CLIP_NEAR_M
    cross = front.any(axis=1) & ~front.all(axis=1)
    from ..scene.core import Scene
    V = scene.vertices.astype(np.float64)
    UV = scene.uvs.astype(np.float64)
    S = getattr(scene, "vertex_shade", None)
    newV, newUV, newS, newF, src = [], [], [], [], []
    nv = len(V)
    for f in np.flatnonzero(cross):
        idx = scene.faces[f]
        poly = []           # Sutherland-Hodgman against depth >= CLIP_NEAR_M, keeping the winding
        for k in range(3):
            i, j = idx[k], idx[(k + 1) % 3]
            di, dj = sz[i], sz[j]
            if di > CLIP_NEAR_M:
                poly.append(("v", i))
            if (di > CLIP_NEAR_M) != (dj > CLIP_NEAR_M):
                t = (CLIP_NEAR_M - di) / (dj - di)
                newV.append(V[i] + t * (V[j] - V[i]))
                newUV.append(UV[i] + t * (UV[j] - UV[i]))
                if S is not None:
                    newS.append(S[i] + t * (S[j] - S[i]))
                poly.append(("v", nv))
                nv += 1
        ids = [p[1] for p in poly]
        for k in range(1, len(ids) - 1):
            newF.append((ids[0], ids[k], ids[k + 1]))
            src.append(f)
    keep = np.flatnonzero(~cross)
    src = np.array(src, np.int64)
    order = np.concatenate([keep, src])

    def per_face(a):
        return None if a is None else a[order]

    return Scene(np.concatenate([scene.vertices, np.array(newV, np.float32).reshape(-1, 3)]),
                 np.concatenate([scene.faces[keep], np.array(newF, scene.faces.dtype).reshape(-1, 3)]),
                 np.concatenate([scene.uvs, np.array(newUV, scene.uvs.dtype).reshape(-1, 2)]),
                 per_face(scene.face_material), per_face(scene.face_tint), scene.atlas, scene.materials,
                 scene.meta, face_class=per_face(scene.face_class), face_instance=per_face(scene.face_instance),
                 label_atlas=scene.label_atlas,
                 vertex_shade=None if S is None else np.concatenate([S, np.array(newS, np.float32)]))


def rasterize(scene, camera, shade_rgb: bool = True, background_rgb=(0, 0, 0), tile: int = TILE_PX,
              want_face_id: bool = False, out=None, layers=(), face_layers: bool = False, texture_filter: str = "point"):
    """Render one camera: (rgb uint8 (H, W, 3), or with ``texture_filter`` "area" or "point_linear" uint16
    linear light (:data:`whugen.radiometry.LIGHT16_SCALE`), or None, depth float32 m (0 = nothing),
    face id int32 (-1 = nothing; None unless ``want_face_id``), stats with the covered share, the requested
    ``layers`` as a dict (see :mod:`whugen.render.layers`): arrays, or with ``face_layers`` the instance
    and normal layers as :class:`FaceLayer` s of the frame's face ids (the face ids of ``scene``, or of the
    near-clipped copy the camera needed: the FaceLayer's table is that scene's).

    ``out``: a :class:`FrameBuffers` whose arrays are filled instead of new ones (every pixel is written),
    for a caller that renders frame after frame and is done with each before the next."""
    R_cw = np.ascontiguousarray(camera.Rwc.T)
    su, sv, sz = project_vertices(scene.vertices, R_cw, camera.C_world, camera.f_px, camera.x0_px, camera.y0_px,
                                  camera.fy_px)
    clipped = clip_near(scene, sz)
    if clipped is not scene:        # triangles reaching behind the camera: cut at the near plane, exactly
        scene = clipped
        su, sv, sz = project_vertices(scene.vertices, R_cw, camera.C_world, camera.f_px, camera.x0_px,
                                      camera.y0_px, camera.fy_px)
    W, H = camera.width, camera.height
    bbox, offsets, items, skipped = bin_triangles(scene.faces, su, sv, sz, W, H, tile)
    bufs = out if out is not None else FrameBuffers()
    depth = bufs.get("depth", (H, W), np.float32)
    want_layers = bool(layers)
    want_face = want_face_id or want_layers
    face_id = bufs.get("face", (H, W) if want_face else (1, 1), np.int32)
    filt = shade_rgb and texture_filter in ("area", "point_linear")
    # filtered: the frame in linear light (uint16, whugen.radiometry.LIGHT16_SCALE), which the lighting and
    # edge passes work on before the camera's response encodes it; point-sampled: sRGB bytes, as whugen has
    # always made them
    rgb = (bufs.get("light", (H, W, 3), np.uint16) if filt else
           bufs.get("rgb", (H, W, 3) if shade_rgb else (1, 1, 3), np.uint8))
    bg = background_light16(background_rgb) if filt else np.asarray(background_rgb, np.uint8)
    sem = bufs.get("semantic", (H, W) if want_layers else (1, 1), np.uint16)
    li = LayerInputs.of(scene, camera) if want_layers else LayerInputs.none(scene)
    if scene.n_faces == 0:      # nothing to draw (face_params needs a face to exist)
        depth[:] = 0
        face_id[:] = -1
        rgb[:] = bg
        sem[:] = 0
        stats = {"skipped_near_triangles": 0, "coverage": 0.0}
    else:
        ntiles = ((W + tile - 1) // tile) * ((H + tile - 1) // tile)
        covered = np.zeros(ntiles, np.int64)
        ftab, itab = face_tables(scene, linear=filt)
        pa = _filter_args(scene, filt, camera, bbox, texture_filter == "point_linear")
        raster_tiles(scene.faces, su, sv, sz, bbox, offsets, items, W, H, tile, depth, face_id, want_face,
                     covered, shade_rgb, ftab, itab, scene.face_material, scene.atlas, bg, rgb.reshape(-1, 3),
                     want_layers, li.face_class, li.label_atlas, li.mat_labelled, sem,
                     filt, pa[0], pa[1], np.ascontiguousarray(camera.Rwc), camera.f_px, camera.fy_px, camera.x0_px,
                     camera.y0_px, *pa[2:])
        stats = {"skipped_near_triangles": int(skipped), "coverage": float(covered.sum()) / (W * H)}
    stats["scene"] = scene          # the scene the face ids index (the near-clipped copy where one was needed)
    if filt and scene.n_faces:
        stats["footprints"] = pa[1]     # its faces' footprints, for the edge pass
    got = {"semantic": sem, "instance": FaceLayer(face_id, li.face_instance),
           "normals": FaceLayer(face_id, li.face_normal16.view(np.float16))}
    lay = {k: got[k] for k in layers}
    return (rgb if shade_rgb else None), depth, (face_id if want_face_id else None), stats, (lay if face_layers else materialized(lay))
