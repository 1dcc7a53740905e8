"""Edge antialiasing: a pixel where the surface changes gets the mix of what it covers, as a camera records it.

After a renderer has found each pixel centre's face (exact, point-sampled: depth and the layers keep it),
:func:`antialias_edges` finds the pixels whose 4-neighbours show a real change of surface: another face with
another material or tint, another plane, a step in depth, the background, or (lit) another light factor. Faces
of one surface that merely meet (a terrain's triangles, a mesh's creases) are no edge, nor is one face under
two light factors (a shadow's outline across a surface is mixed before, by the lighting pass's sub-pixel sun
tests: :func:`whugen.render.lighting.apply_lighting` with ``soft``). A pixel whose centre face holds its whole square keeps its colour. For each other it takes
the faces its
neighbourhood shows as the candidates, counts which of them is nearest at each of EDGE_SAMPLES x EDGE_SAMPLES
sub-pixel positions (exact edge functions and 1/z in the image plane), and sets the pixel's colour to the
coverage-weighted mean of each covering face's colour, shaded once at the centroid of its samples (with the
texture integrated over that face's footprint) and times its light factor; uncovered samples are the
background. Both renderers call it with the same face map and the same arithmetic, so they agree.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .filtering import footprint_colour, to_light16
from .shading import face_params_tab, pixel_ray

#: sub-pixel samples a side of an edge pixel (coverage in steps of 1 / EDGE_SAMPLES^2)
EDGE_SAMPLES = 8
#: two faces of one material and tint that meet are one surface where the neighbour's depth is on this
#: face's plane to this share of the depth (plus 1 cm): a crease (a terrain's) is no edge of colour, unlit
SAME_PLANE_DEPTH = 2e-4
#: two candidates' 1/z within this share of each other at a corner are one plane (rounding), not one in
#: front of the other
COPLANAR_IZ = 1e-9


@nb.njit(cache=True, inline="always", error_model="numpy")
def _plane_depth(G, g, Rwc, C, f, fy, x0, y0, px, py):
    """z-depth at pixel (px, py) of face g's plane (inf where the ray runs along it)."""
    rx, ry, rz = pixel_ray(Rwc, f, fy, x0, y0, px, py)
    nr = G[g, 6] * rx + G[g, 7] * ry + G[g, 8] * rz
    h = G[g, 9] - (G[g, 6] * C[0] + G[g, 7] * C[1] + G[g, 8] * C[2])
    if nr == 0.0:
        return np.inf
    return h / nr


@nb.njit(cache=True, inline="always", error_model="numpy")
def _on_plane(g, G, dq, Rwc, C, f, fy, x0, y0, px, py):
    """Whether depth ``dq`` at pixel (px, py) lies on face g's plane."""
    dg = _plane_depth(G, g, Rwc, C, f, fy, x0, y0, px, py)
    return abs(dg - dq) <= SAME_PLANE_DEPTH * dq + 0.01


@nb.njit(cache=True, inline="always", error_model="numpy")
def _shares_edge(faces, g, q):
    """Whether faces g and q have two vertices in common: one mesh, the texture coordinates continuous."""
    k = 0
    for a in range(3):
        for b in range(3):
            if faces[g, a] == faces[q, b]:
                k += 1
    return k >= 2


@nb.njit(cache=True, inline="always", error_model="numpy")
def _differs(face, depth, faces, G, face_material, face_tint, kpix, lit, Rwc, C, f, fy, x0, y0, v, u, vv, uu):
    """Whether pixels (v, u) and (vv, uu) show different surfaces (symmetric in the two): another face with
    another material or tint, the background, another light factor, or two faces that neither share an edge
    (a crease of one mesh, a crown's facets) nor lie on one plane (a terrain's triangles). One face under two
    light factors is not an edge: its samples all take the pixel's own (see the module docstring)."""
    g = face[v, u]
    q = face[vv, uu]
    if q == g:          # one face: its samples would all take this pixel's light factor, so no mix to make
        return False
    if lit and kpix[vv, uu] != kpix[v, u]:
        return True
    if q < 0 or g < 0:
        return True
    if face_material[g] != face_material[q]:
        return True
    for c in range(3):
        if face_tint[g, c] != face_tint[q, c]:
            return True
    if _shares_edge(faces, g, q):
        return False
    return not (_on_plane(g, G, np.float64(depth[vv, uu]), Rwc, C, f, fy, x0, y0, np.float64(uu), np.float64(vv))
                and _on_plane(q, G, np.float64(depth[v, u]), Rwc, C, f, fy, x0, y0, np.float64(u), np.float64(v)))


@nb.njit(parallel=True, cache=True, error_model="numpy")
def edge_pixels(face, depth, faces, G, face_material, face_tint, kpix, lit, Rwc, C, f, fy, x0, y0, out):
    """out[v, u] = 1 where a 4-neighbour of the pixel shows another surface (see the module docstring);
    ``kpix`` (H, W) int32: each pixel's light factor where ``lit`` (else not read)."""
    H, W = face.shape
    for v in nb.prange(H):
        for u in range(W):
            e = 0
            for k in range(4):      # left, right, up, down: one call site (compiled once, not four times)
                vv = v + (k == 3) - (k == 2)
                uu = u + (k == 1) - (k == 0)
                if 0 <= vv < H and 0 <= uu < W and _differs(face, depth, faces, G, face_material, face_tint, kpix,
                                                            lit, Rwc, C, f, fy, x0, y0, v, u, vv, uu):
                    e = 1
                    break
            out[v, u] = e


@nb.njit(cache=True, inline="always", error_model="numpy")
def _covers_square(E, cand, nc, g0, ns):
    """Whether candidate ``g0`` (the pixel centre's face) holds the pixel's four corner samples and is nearer
    than every other candidate's plane at each of them: then every sample is its (the edge functions and 1/z
    are linear over the square) and the pixel's colour is the centre's (one side of a boundary that passes
    beside it, not through it)."""
    k0 = -1
    for k in range(nc):
        if cand[k] == g0:
            k0 = k
    if k0 < 0:
        return False
    lo = 0.0           # the corner samples: the edge functions and 1/z being linear, what holds at
    hi = ns - 1.0      # the four holds at every sample between them
    for corner in range(4):
        a = lo if corner & 1 == 0 else hi
        b = lo if corner & 2 == 0 else hi
        if not (E[k0, 0] + a * E[k0, 2] + b * E[k0, 1] >= 0.0 and E[k0, 3] + a * E[k0, 5] + b * E[k0, 4] >= 0.0
                and E[k0, 6] + a * E[k0, 8] + b * E[k0, 7] >= 0.0):
            return False
        # a face on the same plane (1/z equal to rounding) does not overlap it: only a nearer one competes
        iz0 = (E[k0, 9] + a * E[k0, 11] + b * E[k0, 10]) * (1.0 + COPLANAR_IZ)
        for k in range(nc):
            if k != k0 and E[k, 9] + a * E[k, 11] + b * E[k, 10] > iz0:
                return False
    return True


@nb.njit(cache=True, inline="always", error_model="numpy")
def _coverage(E, nc, ns, mask, cnt, sa, sb):
    """Which candidate owns each of the ns x ns samples (ns <= 8): the one whose triangle holds it, the
    nearest (largest 1/z, the first of equals) where several do. Fills each candidate's sample count and the
    sums of its samples' row and column indices; returns the samples no candidate holds. Each candidate's
    samples are found first as a bit mask; 1/z is compared only where two masks meet."""
    seen = np.uint64(0)
    overlap = np.uint64(0)
    for k in range(nc):
        m = np.uint64(0)
        c = 0
        ra = 0.0
        rb = 0.0
        for a in range(ns):
            e0 = E[k, 0] + a * E[k, 2]
            e1 = E[k, 3] + a * E[k, 5]
            e2 = E[k, 6] + a * E[k, 8]
            for b in range(ns):
                if e0 + b * E[k, 1] >= 0.0 and e1 + b * E[k, 4] >= 0.0 and e2 + b * E[k, 7] >= 0.0:
                    m |= np.uint64(1) << np.uint64(a * ns + b)
                    c += 1
                    ra += a
                    rb += b
        mask[k] = m
        cnt[k] = c
        sa[k] = ra
        sb[k] = rb
        overlap |= seen & m
        seen |= m
    if overlap != np.uint64(0):        # samples two candidates hold: the nearest keeps them, the rest give
        for s in range(ns * ns):       # them back
            bit = np.uint64(1) << np.uint64(s)
            if (overlap & bit) == np.uint64(0):
                continue
            a = s // ns
            b = s - a * ns
            best = -1
            best_iz = -np.inf
            for k in range(nc):
                if (mask[k] & bit) != np.uint64(0):
                    iz = E[k, 9] + a * E[k, 11] + b * E[k, 10]
                    if iz > best_iz:
                        best_iz = iz
                        best = k
            for k in range(nc):
                if k != best and (mask[k] & bit) != np.uint64(0):
                    cnt[k] -= 1
                    sa[k] -= a
                    sb[k] -= b
    n = 0
    for s in range(ns * ns):
        if (seen & (np.uint64(1) << np.uint64(s))) == np.uint64(0):
            n += 1
    return n


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _resolve(eu, ev, face, kpix, lit, faces, su, sv, sz, ftab, itab, face_material, G, FP, Rwc, f, fy, x0, y0,
             ptex, pchart, prect, pnlev, pmulti, pface_chart, bg, ns, rgb):
    """Recolour the edge pixels (eu[i], ev[i]) of ``rgb`` (uint16 linear light, whugen.radiometry.LIGHT16_SCALE)
    from their sub-pixel coverage, the background being ``bg`` (linear, 0-1)."""
    H, W = face.shape
    n = eu.shape[0]
    nchunk = min(n, 64)
    for c in nb.prange(nchunk):
        # the scratch arrays once a chunk of pixels, not once a pixel
        cand = np.empty(9, np.int64)
        kc = np.empty(9, np.int64)
        # per candidate: the three edge functions at the first sample and their steps along x and y, 1/z the
        # same way (all linear in the image plane), each oriented so that inside is >= 0, and the factors that
        # turn the edge values into 1/z terms (edge value / (area z_i))
        E = np.empty((9, 15))
        cnt = np.empty(9, np.int64)
        sa = np.empty(9)
        sb = np.empty(9)
        mask = np.empty(9, np.uint64)
        for i in range(c * n // nchunk, (c + 1) * n // nchunk):
            u = eu[i]
            v = ev[i]
            nc = 0
            g0 = face[v, u]
            for dv in range(-1, 2):
                vv = v + dv
                if vv < 0 or vv >= H:
                    continue
                for du in range(-1, 2):
                    uu = u + du
                    if uu < 0 or uu >= W:
                        continue
                    q = face[vv, uu]
                    if q < 0:
                        continue
                    dup = False
                    for k in range(nc):
                        if cand[k] == q:
                            dup = True
                    if dup:
                        continue
                    i0 = faces[q, 0]
                    i1 = faces[q, 1]
                    i2 = faces[q, 2]
                    if sz[i0] <= 0.0 or sz[i1] <= 0.0 or sz[i2] <= 0.0:
                        continue
                    ax = su[i0]
                    ay = sv[i0]
                    bx = su[i1]
                    by = sv[i1]
                    cx = su[i2]
                    cy = sv[i2]
                    area = (ax - cx) * (by - cy) - (ay - cy) * (bx - cx)
                    if area == 0.0 or not np.isfinite(area):
                        continue
                    sg = 1.0 if area > 0.0 else -1.0
                    px = u - 0.5 + 0.5 / ns
                    py = v - 0.5 + 0.5 / ns
                    st = 1.0 / ns
                    # e(p) = (xi - px)(yj - py) - (yi - py)(xj - px): d/dpx = yi - yj, d/dpy = xj - xi
                    E[nc, 0] = sg * ((bx - px) * (cy - py) - (by - py) * (cx - px))
                    E[nc, 1] = sg * (by - cy) * st
                    E[nc, 2] = sg * (cx - bx) * st
                    E[nc, 3] = sg * ((cx - px) * (ay - py) - (cy - py) * (ax - px))
                    E[nc, 4] = sg * (cy - ay) * st
                    E[nc, 5] = sg * (ax - cx) * st
                    E[nc, 6] = sg * ((ax - px) * (by - py) - (ay - py) * (bx - px))
                    E[nc, 7] = sg * (ay - by) * st
                    E[nc, 8] = sg * (bx - ax) * st
                    ia = sg / (area * sz[i0])
                    ib = sg / (area * sz[i1])
                    ic = sg / (area * sz[i2])
                    E[nc, 9] = E[nc, 0] * ia + E[nc, 3] * ib + E[nc, 6] * ic
                    E[nc, 10] = E[nc, 1] * ia + E[nc, 4] * ib + E[nc, 7] * ic
                    E[nc, 11] = E[nc, 2] * ia + E[nc, 5] * ib + E[nc, 8] * ic
                    E[nc, 12] = ia
                    E[nc, 13] = ib
                    E[nc, 14] = ic
                    cand[nc] = q
                    kc[nc] = (kpix[v, u] if q == g0 else kpix[vv, uu]) if lit else 256
                    nc += 1
            if _covers_square(E, cand, nc, g0, ns):
                continue        # the centre's face covers the whole pixel: its colour stays as rendered
            n_bg = _coverage(E, nc, ns, mask, cnt, sa, sb)
            tot = np.float64(ns * ns)
            r = n_bg * np.float64(bg[0])
            g_ = n_bg * np.float64(bg[1])
            b_ = n_bg * np.float64(bg[2])
            for k in range(nc):
                if cnt[k] == 0:
                    continue
                fc = cand[k]
                # the centroid of the face's samples (in sample steps, then pixels): its perspective-correct
                # barycentrics and depth from the same linear coefficients as the samples'
                ca = sa[k] / cnt[k]
                cb = sb[k] / cnt[k]
                w0 = (E[k, 0] + ca * E[k, 2] + cb * E[k, 1]) * E[k, 12]
                w1 = (E[k, 3] + ca * E[k, 5] + cb * E[k, 4]) * E[k, 13]
                w2 = (E[k, 6] + ca * E[k, 8] + cb * E[k, 7]) * E[k, 14]
                iz = w0 + w1 + w2
                m = face_material[fc]
                col = footprint_colour(face_params_tab(fc, ftab, itab), w0 / iz, w1 / iz, w2 / iz, FP, fc, G, Rwc, f,
                                       fy, x0, y0, u - 0.5 + (cb + 0.5) / ns, v - 0.5 + (ca + 0.5) / ns, 1.0 / iz, m,
                                       pface_chart[fc] if pmulti[m] else -1, ptex, pchart, prect, pnlev)
                wk = cnt[k] * (kc[k] * (1.0 / 256.0))
                r += wk * col[0]
                g_ += wk * col[1]
                b_ += wk * col[2]
            rgb[v, u, 0] = to_light16(r / tot)
            rgb[v, u, 1] = to_light16(g_ / tot)
            rgb[v, u, 2] = to_light16(b_ / tot)


def antialias_edges(scene, camera, rgb, depth_m, face_id, background_rgb=(0, 0, 0), kpix=None,
                    samples: int = EDGE_SAMPLES, footprints=None) -> int:
    """Recolour, in place, the pixels of ``rgb`` (uint16 linear light, as the area filter renders it) on
    edges (module docstring); returns how many there were.
    ``kpix``: the light factor (1/256 steps) of each pixel's face where the frame is lit (None: unlit);
    ``footprints``: the frame's :func:`whugen.render.filtering.face_footprints` (None: made here)."""
    from .filtering import face_footprints, face_uv_gradients, scene_pyramid
    from .raster import background_linear, project_vertices
    from .shading import face_tables
    if scene.n_faces == 0:
        return 0
    H, W = face_id.shape
    G = face_uv_gradients(scene)
    lit = kpix is not None
    if not lit:
        kpix = np.zeros((1, 1), np.int32)
    Rwc = np.ascontiguousarray(camera.Rwc)
    mask = np.empty((H, W), np.uint8)
    edge_pixels(face_id, depth_m, scene.faces, G, scene.face_material, scene.face_tint, kpix, lit, Rwc, camera.C_world,
                camera.f_px, camera.fy_px, camera.x0_px, camera.y0_px, mask)
    ev, eu = np.nonzero(mask)
    if len(eu) == 0:
        return 0
    su, sv, sz = project_vertices(scene.vertices, np.ascontiguousarray(Rwc.T), camera.C_world, camera.f_px,
                                  camera.x0_px, camera.y0_px, camera.fy_px)
    ftab, itab = face_tables(scene, linear=True)
    p = scene_pyramid(scene)
    FP = face_footprints(scene, camera) if footprints is None else footprints
    if not 1 <= samples <= 8:
        raise ValueError(f"edge samples a side must be in [1, 8] (a 64-bit mask a pixel), got {samples}")
    _resolve(eu.astype(np.int64), ev.astype(np.int64), face_id, kpix, lit, scene.faces, su, sv, sz, ftab, itab,
             scene.face_material, G, FP, Rwc, camera.f_px, camera.fy_px, camera.x0_px, camera.y0_px,
             p.kernel_tex(scene.atlas), p.chart, p.rect, p.nlev, p.multi, p.face_chart, background_linear(background_rgb),
             int(samples), rgb)
    return len(eu)

