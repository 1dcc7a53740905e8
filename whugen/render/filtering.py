"""Texture filtering over the pixel footprint: what a camera integrates, not a point sample.

A pixel sees a small parallelogram of its surface. Its texture-coordinate footprint is the Jacobian of
(u, v) with respect to the pixel's (x, y), exact for a planar face under a pinhole (:func:`uv_jacobian`: the
hit of the rays through neighbouring image positions moves as d (r_x - (n.r_x / n.r) r), ``d`` the z-depth,
``r`` the ray scaled to z-depth 1, ``n`` the face normal; (u, v) is affine on the face). It is taken once per
face and frame at the face's centroid (:func:`face_footprints`), or pixel by pixel for a face whose corners'
levels of detail spread more than FACE_LOD_SPREAD; both renderers read the same table, so they agree.

Everything here is linear light (docs/conventions.md, "Light"): the texture's sRGB texels are decoded through a
table at each read, the pyramid's boxes average light and keep it in 16 bits.

A small footprint whose sides run along the texel axes (:func:`aligned_box`) is integrated exactly over the
texture itself (:func:`_box_exact`: each texel weighs its bilinear tent's integral over the box), which keeps
texel-scale detail as the pixel's box does. Any other footprint is integrated over the scene's
:class:`TexturePyramid` (made once per scene and cached on it):
each material's texture, then for every mip level the 2 x 2 box of that level at its own resolution. One
bilinear read of a box is 2 x 2 bilinear taps of its level, so a tap integrates a box, not a wider tent. The
colour is the mean of ``n`` taps along the footprint's long axis (``n`` its length over its width, at most
MAX_ANISO): anisotropic filtering as a GPU does it. What the reference (``--antialias``) integrates is the
pixel's parallelogram over the bilinear texture, a kernel of covariance (a a^T + b b^T) / 12 + I / 6 (a and b
the footprint's sides in texels). The taps match it (:func:`footprint_plan`): the comb of ``n`` points along
a gives its share, each tap reads the coarsest pyramid index whose own kernel (:func:`_level_var`) is not
wider than what is left along its narrowest direction, at four points +-p +-q whose spread makes up the rest
(p and q along the rest's principal axes). One index, no blend between two: a trilinear tap is blurrier than
the box by up to half a level, which cost 1-6 dB against the box integral (docs/performance.md).

Charts: an imported atlas holds many charts side by side. At a coarse level a texel would mix the texels of
charts that meet inside it, so every texel of the pyramid records the chart its average was taken over
(``chart``: the chart that holds most of its level-0 texels, and only that chart's texels averaged), and a tap
reads only texels of its face's chart, falling back to finer levels where none of the four is: a chart's
neighbours never bleed into it, at any level. A material with one chart (a wrapped tile of the built-in town)
skips the test. Chart ids are numbered within each material (a tap reads only its own material's texels), so
the chart map takes 16 bits a texel, and a store's pieces keep them as they are when their pyramids are
stacked into a view's.

Depth, labels, normals and visibility stay point-sampled at the pixel centre: filtering acts on colour only.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..radiometry import LIGHT16_SCALE
from ..settings import OneOf
from .shading import pixel_ray

#: filter names: "area" (footprint-filtered texture, antialiased edges: the default), "point" (one bilinear
#: lookup at the pixel centre: the bytes of whugen before filtering)
FILTERS = ("area", "point")
DEFAULT_FILTER = "area"
#: the method of ``--filter area``, recorded with a render (render.json's settings, ``area_filter``): raised
#: whenever its bytes change, so that a folder rendered by another one is refused, not mixed. 2: taps that
#: match the pixel box's covariance, shadow outlines mixed over the pixel; 3: in linear light, 16-bit levels
#: (1: trilinear taps, unrecorded)
AREA_FILTER_VERSION = 3
#: the radiometry of a render made in light (the area filter, ``--antialias``), recorded with it (render.json's
#: settings, ``radiometry``): 1, textures decoded from sRGB and integrated, lit, mixed and filtered in linear
#: light, then the camera's response (unrecorded: encoded values throughout). A folder made otherwise is
#: refused, not mixed.
RADIOMETRY_VERSION = 1
#: the most taps along the footprint's long axis (a GPU's 16x anisotropic filtering)
MAX_ANISO = 16
#: levels a material's pyramid holds at most (level 0 is the texture itself)
MAX_LEVELS = 16


def check_filter(name) -> str:
    return OneOf(*FILTERS)(name, "the texture filter")


# ----------------------------------------------------------------------------------------- the pyramid
class TexturePyramid:
    """Every material's mip levels, in linear light.

    Index 0 of a material is its texture itself, read from the scene's atlas (sRGB bytes, decoded through
    :data:`whugen.radiometry.SRGB8_TO_LINEAR` at each read: exact, and no second copy of the texels); the
    boxes above it are ``tex`` (Hp, Wp, 3) uint16, linear light in steps of 1/65535 (rounded to nearest: a
    bias below 0.01 DN). ``rect`` (K, MAX_LEVELS, 4) int32: index l of material k is (x, y, w, h) = rect[k, l]
    of the atlas (l = 0) or of ``tex`` (levels past a material's last repeat its 1 x 1 one); ``crect``
    (K, MAX_LEVELS, 2) int32: where the same index's chart ids start in ``chart`` (Hc, Wc) int16
    (:data:`CHART_DTYPE`; int32 where a material holds more charts): the chart a texel's average is over,
    numbered within its material (-1: no chart's); ``nlev`` (K,) int32: the level count; ``multi`` (K,)
    uint8: 1 where the material holds several charts (taps test ``chart``); ``face_chart`` (F,) int32: each
    face's chart, numbered within its material. :meth:`kernel_tex` is what the kernels read.
    """

    def __init__(self, tex, rect, nlev, chart, multi, face_chart, crect):
        self.tex, self.rect, self.nlev, self.chart, self.multi, self.face_chart = tex, rect, nlev, chart, multi, face_chart
        self.crect = crect

    def kernel_tex(self, atlas: np.ndarray):
        """The texel sources the kernels take as ``tex``: (levels, the scene's atlas, its decoding table,
        the charts' origins)."""
        from ..radiometry import SRGB8_TO_LINEAR
        return (self.tex, np.ascontiguousarray(atlas), SRGB8_TO_LINEAR, self.crect)


def _level_sizes(w: int, h: int) -> list[tuple[int, int]]:
    sizes = [(w, h)]
    while (w > 1 or h > 1) and len(sizes) < MAX_LEVELS:
        w, h = max(1, (w + 1) // 2), max(1, (h + 1) // 2)
        sizes.append((w, h))
    return sizes


@nb.njit(cache=True, inline="always", error_model="numpy")
def _texel(img, lut, i, j, c):
    """Channel c of texel (i, j) of a level as light in 1/65535 steps: ``img`` itself, or where ``lut`` has
    entries, ``img``'s sRGB bytes through it."""
    if lut.shape[0]:
        return np.float64(lut[img[i, j, c]])
    return np.float64(img[i, j, c])


@nb.njit(cache=True, inline="always", error_model="numpy")
def _count(cnt, i, j):
    """The level-0 texels texel (i, j) stands for: ``cnt``'s, or 1 where ``cnt`` is empty (level 0 itself)."""
    if cnt.shape[0]:
        return cnt[i, j]
    return 1.0


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _box2_kernel(img, lut, cid, cnt, wrap, out, oid, ocnt):
    """The 2 x 2 box of every texel of a level ``img`` (h, w, 3; uint16 linear light in 1/65535 steps, or
    with a ``lut`` (256,) of such light, the texture's own sRGB bytes, decoded through it as they are read)
    and its right and lower neighbours (they wrap round, or the edge repeats and stands for no texels), over
    the texels of the box's main chart only (the chart holding most level-0 texels; ties: the lowest id),
    weighted by the level-0 texels each stands for (``cnt``; empty: one each), ``cid`` being each texel's
    chart (-1: none). Writes the box rounded to uint16 into ``out``, its chart into ``oid`` and its count
    into ``ocnt``: texel (i, j) is centred on the corner its four texels share. Where none of the four is a
    chart's texel, the plain mean."""
    h, w = cid.shape
    for i in nb.prange(h):
        ys = np.empty(4, np.int64)
        xs = np.empty(4, np.int64)
        ids = np.empty(4, np.int64)
        cn = np.empty(4)
        ok = np.empty(4, np.bool_)
        i1 = i + 1
        pad_row = i1 >= h
        if pad_row:
            i1 = 0 if wrap else h - 1
        for j in range(w):
            j1 = j + 1
            pad_col = j1 >= w
            if pad_col:
                j1 = 0 if wrap else w - 1
            # the common case, inside a chart: all four of one chart and standing for texels (the same sums,
            # in the same order, as the general case below makes of them)
            q0 = cid[i, j]
            n0 = _count(cnt, i, j)
            n1 = _count(cnt, i, j1)
            n2 = _count(cnt, i1, j)
            n3 = _count(cnt, i1, j1)
            if (q0 >= 0 and cid[i, j1] == q0 and cid[i1, j] == q0 and cid[i1, j1] == q0 and n0 > 0 and n1 > 0
                    and n2 > 0 and n3 > 0 and (wrap or not (pad_row or pad_col))):
                tot = n0 + n1 + n2 + n3
                for c in range(3):
                    acc = (_texel(img, lut, i, j, c) * n0 + _texel(img, lut, i, j1, c) * n1
                           + _texel(img, lut, i1, j, c) * n2 + _texel(img, lut, i1, j1, c) * n3)
                    out[i, j, c] = np.uint16(min(max(np.rint(acc / tot), 0.0), 65535.0))
                oid[i, j] = q0
                ocnt[i, j] = tot
                continue
            ys[0] = i
            xs[0] = j
            ys[1] = i
            xs[1] = j1
            ys[2] = i1
            xs[2] = j
            ys[3] = i1
            xs[3] = j1
            any_ok = False
            for k in range(4):
                ids[k] = cid[ys[k], xs[k]]
                c = _count(cnt, ys[k], xs[k])
                if not wrap and ((pad_row and k >= 2) or (pad_col and (k == 1 or k == 3))):
                    c = 0.0         # the repeated edge stands for no texels
                cn[k] = c
                ok[k] = ids[k] >= 0 and c > 0
                any_ok = any_ok or ok[k]
            best = -1
            if any_ok:
                best_key = -np.inf
                for k in range(4):
                    if ok[k]:
                        sc = 0.0
                        for q in range(4):
                            if ok[q] and ids[q] == ids[k]:
                                sc += cn[q]
                        key = sc * 4.0e9 - np.float64(ids[k])
                    else:
                        key = -4.0e9
                    if key > best_key:
                        best_key = key
                        best = ids[k]
            tot = 0.0
            for k in range(4):
                if ok[k] and ids[k] == best:
                    tot += cn[k]
            for c in range(3):
                acc = 0.0
                if tot > 0.0:
                    for k in range(4):
                        if ok[k] and ids[k] == best:
                            acc += _texel(img, lut, ys[k], xs[k], c) * cn[k]
                    v = acc / tot
                else:           # no chart's texel: the plain mean
                    for k in range(4):
                        acc += _texel(img, lut, ys[k], xs[k], c)
                    v = acc / 4.0
                out[i, j, c] = np.uint16(min(max(np.rint(v), 0.0), 65535.0))
            oid[i, j] = best
            ocnt[i, j] = tot


#: the chart map's type: chart ids are numbered within each material (0, 1, ... in the order of the faces
#: that first hold them), so a material of fewer than 32,767 charts fits 16 bits; int32 only where one
#: holds more
CHART_DTYPE = np.int16


def chart_dtype(n_max: int):
    """The chart map's type for local chart ids up to ``n_max``."""
    return CHART_DTYPE if n_max < np.iinfo(CHART_DTYPE).max else np.int32


def pyramid_layout(materials: np.ndarray):
    """(rect, crect, nlev, blocks, height, width, chart_width): where :func:`build_pyramid` puts each
    material's levels (see there), made from the materials' sizes alone, so that a pyramid can be made
    straight into a window of a larger one. ``blocks``: per material (k, x, y, w, h, levels, its first row);
    ``width``: the levels' (``tex``), ``chart_width``: the charts' (index 0's beside them)."""
    K = len(materials)
    rect = np.zeros((K, MAX_LEVELS, 4), np.int32)
    crect = np.zeros((K, MAX_LEVELS, 2), np.int32)
    nlev = np.zeros(K, np.int32)
    blocks = []
    y_cur = 0
    width = cwidth = 1
    for k in range(K):
        x, y, w, h = (int(v) for v in materials[k, :4])
        w, h = max(w, 1), max(h, 1)
        sizes = _level_sizes(w, h)[:MAX_LEVELS - 1]
        rect[k, 0] = (x, y, w, h)
        crect[k, 0] = (0, y_cur)
        rect[k, 1] = (0, y_cur, w, h)
        crect[k, 1] = (w, y_cur)
        col_y = y_cur
        for lvl, (lw, lh) in enumerate(sizes[1:], start=2):
            rect[k, lvl] = (w, col_y, lw, lh)
            crect[k, lvl] = (2 * w, col_y)
            col_y += lh
        n = len(sizes) + 1
        nlev[k] = n
        rect[k, n:] = rect[k, n - 1]
        crect[k, n:] = crect[k, n - 1]
        blocks.append((k, x, y, w, h, n, y_cur))
        y_cur += max(h, col_y - y_cur)
        side = sizes[1][0] if len(sizes) > 1 else 0
        width = max(width, w + side)
        cwidth = max(cwidth, 2 * w + side)
    return rect, crect, nlev, blocks, max(y_cur, 1), width, cwidth


def build_pyramid(atlas: np.ndarray, materials: np.ndarray, chart_map: np.ndarray | None = None,
                  face_chart: np.ndarray | None = None, multi: np.ndarray | None = None,
                  out: tuple[np.ndarray, np.ndarray] | None = None) -> TexturePyramid:
    """The pyramid of every material of ``atlas`` (materials rows: x, y, w, h, noise, wrap), in linear light:
    index 0 the texture itself (read from the atlas), index l + 1 the 2 x 2 box of mip level l
    (:func:`_box2_kernel`, level l + 1 being every other texel of it), down to 1 x 1; level 0 is decoded from
    sRGB once, here. ``chart_map`` (atlas-sized, -1 = no chart): the chart of each level-0 texel, numbered
    within its material (:func:`face_charts`), None: one chart per material. Materials are stacked top to
    bottom, each with its level 0 box and the coarser boxes in a column to its right (:func:`pyramid_layout`;
    the charts hold index 0's ids to the left of those). ``out``: (texels, charts) arrays of the layout's
    sizes to make it in (windows of a larger pyramid), instead of new ones."""
    from ..radiometry import SRGB8_TO_LINEAR
    rect, crect, nlev, blocks, height, width, cwidth = pyramid_layout(materials)
    K = len(materials)
    cdt = CHART_DTYPE if chart_map is None else chart_map.dtype
    if out is None:
        tex = np.zeros((height, width, 3), np.uint16)
        chart = np.full((height, cwidth), -1, cdt)
    else:
        tex, chart = out
        tex[:] = 0
        chart[:] = -1
    lut = SRGB8_TO_LINEAR * np.float32(65535.0)         # linear light, in the levels' 1/65535 steps
    no_lut = np.zeros(0, np.float32)
    unit = np.zeros((0, 0))
    mflag = np.zeros(K, np.uint8) if multi is None else np.asarray(multi, np.uint8)
    for k, x, y, w, h, n, y0 in blocks:
        img = atlas[y:y + h, x:x + w]           # level 0: the sRGB bytes, decoded (not rounded) as they are read
        lev_lut = lut
        cid = (np.zeros((h, w), cdt) if chart_map is None else chart_map[y:y + h, x:x + w])
        chart[y0:y0 + h, 0:w] = cid
        cid = np.ascontiguousarray(cid)
        cnt = unit                              # each level-0 texel stands for itself
        wrap = materials[k, 5] == 1          # (2: clamped, one chart: a piece of a repeating texture)
        for idx in range(1, n):
            rx, ry, rw, rh = rect[k, idx]
            cx, cy = crect[k, idx]
            q = np.empty((rh, rw, 3), np.uint16)
            bid = np.empty((rh, rw), cdt)
            bcnt = np.empty((rh, rw))
            _box2_kernel(img, lev_lut, cid, cnt, wrap, q, bid, bcnt)
            tex[ry:ry + rh, rx:rx + rw] = q
            chart[cy:cy + rh, cx:cx + rw] = bid
            # the next mip level: every other texel of the box (its stored, rounded value)
            img = np.ascontiguousarray(q[0::2, 0::2])
            lev_lut = no_lut
            cid = np.ascontiguousarray(bid[0::2, 0::2])
            cnt = np.ascontiguousarray(bcnt[0::2, 0::2])
    fc = np.zeros(0, np.int32) if face_chart is None else np.asarray(face_chart, np.int32)
    return TexturePyramid(tex, rect, nlev, chart, mflag, fc, crect)


def _charts(scene):
    """:func:`face_charts` of a scene whose materials hold charts (some do not wrap), else None: one chart a
    material."""
    mats = np.asarray(scene.materials)
    if len(mats) and (mats[:, 5] == 0).any() and scene.n_faces:
        return face_charts(scene)
    return None


def _build(scene, charts, out=None) -> TexturePyramid:
    """:func:`build_pyramid` of ``scene`` with its charts (:func:`_charts`), into ``out`` where given."""
    if charts is None:
        return build_pyramid(scene.atlas, np.asarray(scene.materials), None, np.zeros(scene.n_faces, np.int32),
                             None, out=out)
    fchart, cmap, multi = charts
    return build_pyramid(scene.atlas, np.asarray(scene.materials), cmap, fchart, multi, out=out)


def scene_pyramid(scene) -> TexturePyramid:
    """The scene's pyramid (cached on it). Materials that do not wrap (imported textures, which hold charts)
    get their charts from the faces' texture coordinates (:func:`face_charts`). A store's merged view
    (``pyramid_parts`` in its cache) stacks its pieces' pyramids (:func:`stack_parts`)."""
    p = scene._cache.get("texture_pyramid")
    if p is None and scene._cache.get("pyramid_parts") is not None:
        p = stack_parts(scene._cache["pyramid_parts"], scene.materials)
        scene._cache["texture_pyramid"] = p
    if p is None:
        p = _build(scene, _charts(scene))
        scene._cache["texture_pyramid"] = p
    return p


def stack_parts(parts, materials=None) -> TexturePyramid:
    """The pyramid of scenes merged with their atlases stacked (:func:`whugen.scene.core._merged`): their
    materials and faces in order, each part's levels stacked below the last (chart ids are numbered within
    each material, so they stand as they are), index 0 in the merged atlas at ``materials`` (the merged
    scene's; None: the parts' own places). The same texels and choices as the merged scene's own pyramid,
    made without redoing any part's: a part's pyramid is made once, straight into its window of the stack,
    and from then on is that window (its cached pyramid points there, so the next stack copies it from here
    and no part keeps a second copy of its texels)."""
    lays, charts = [], []
    for q in parts:
        have = q._cache.get("texture_pyramid")
        ch = None if have is not None else _charts(q)
        cdt = have.chart.dtype if have is not None else CHART_DTYPE if ch is None else ch[1].dtype
        _, _, _, _, h, w, cw = pyramid_layout(np.asarray(q.materials))
        lays.append((h, w, cw, cdt))
        charts.append(ch)
    width = max(x[1] for x in lays)
    cwidth = max(x[2] for x in lays)
    height = sum(x[0] for x in lays)
    # every texel is written once: each window by its part (made there, or copied), the rest of its rows here
    tex = np.empty((height, width, 3), np.uint16)
    chart = np.empty((height, cwidth), np.result_type(*[x[3] for x in lays]))
    rects, crects, fcs, nlevs, multis = [], [], [], [], []
    y = 0
    for q, (h, w, cw, _), ch in zip(parts, lays, charts):
        wt, wc = tex[y:y + h, :w], chart[y:y + h, :cw]
        tex[y:y + h, w:] = 0
        chart[y:y + h, cw:] = -1
        have = q._cache.get("texture_pyramid")
        if have is not None:
            wt[:] = have.tex
            wc[:] = have.chart
            have.tex, have.chart = wt, wc
            own = have
        else:
            own = _build(q, ch, out=(wt, wc))
            q._cache["texture_pyramid"] = own
        r = own.rect.copy()
        r[:, 1:, 1] += y
        cr = own.crect.copy()
        cr[..., 1] += y
        rects.append(r)
        crects.append(cr)
        fcs.append(own.face_chart)
        nlevs.append(own.nlev)
        multis.append(own.multi)
        y += h
    rect = np.concatenate(rects)
    if materials is not None:           # index 0: where the parts' textures are in the merged atlas
        m = np.asarray(materials)
        rect[:, 0, :2] = m[:, :2]
    return TexturePyramid(tex, rect, np.concatenate(nlevs), chart, np.concatenate(multis),
                          np.concatenate(fcs).astype(np.int32), np.concatenate(crects))


def face_charts(scene):
    """(face chart ids (F,), the atlas's chart map (-1 where no chart), per-material multi-chart flags).
    Chart ids are numbered within each material (0, 1, ...), of type :func:`chart_dtype`.

    A chart is a set of faces of one material joined through shared vertices (a mesh's texture seams split
    its vertices, so faces that share a vertex share its texture coordinate). Every texel whose centre lies in
    one of a chart's faces takes the chart's id (its gutter none: a read near a chart's border renormalises
    over the chart's own texels); a wrapped material is one chart."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    F = scene.faces.astype(np.int64)
    nF = len(F)
    fm = np.asarray(scene.face_material, np.int64)
    mats = np.asarray(scene.materials)
    # face -> vertex incidence; faces joined through a vertex (and of one material)
    rows = np.repeat(np.arange(nF), 3)
    cols = F.ravel()
    key = cols * (len(mats) + 1) + np.repeat(fm, 3)        # a vertex shared by two materials joins nothing
    _, vkey = np.unique(key, return_inverse=True)
    g = coo_matrix((np.ones(len(rows)), (rows, nF + vkey)), shape=(nF + vkey.max() + 1,) * 2)
    _, lab = connected_components(g, directed=False)
    fl = lab[:nF]
    wrap = mats[fm, 5] != 0
    # a wrapped material is one chart: its faces take the material's first face's component
    _, chart = np.unique(np.where(wrap, -1 - fm, fl), return_inverse=True)
    # numbered within each material, in the same order (a tap reads only its own material's texels)
    n_ids = int(chart.max(initial=0)) + 1
    uk, rank = np.unique(fm * n_ids + chart, return_inverse=True)
    first = np.searchsorted(uk, fm * n_ids)
    local = rank - first
    cdt = chart_dtype(int(local.max(initial=0)))
    chart = local.astype(cdt)
    cmap = np.full(scene.atlas.shape[:2], -1, cdt)
    uv = np.asarray(scene.uvs, np.float64)
    # the texels whose centres are inside a face are the chart's; those whose squares reach into one (its rim:
    # texels a tiler paints with the face's colours, which a bilinear read inside the face takes in) are marked
    # as its rim, -2 - id: read at the texture itself, never averaged into a box. A gutter texel beyond them,
    # which an atlas may paint any colour, is no chart's and never read with one
    _paint_charts(F, uv, fm, mats, chart, wrap, cmap, False)
    _paint_charts(F, uv, fm, mats, chart, wrap, cmap, True)
    multi = np.zeros(len(mats), np.uint8)
    if nF:              # several charts: the material's faces' lowest and highest chart ids differ
        lo = np.full(len(mats), np.iinfo(np.int64).max)
        hi = np.full(len(mats), -1)
        np.minimum.at(lo, fm, chart)
        np.maximum.at(hi, fm, chart)
        multi[:] = hi > lo
    for k in range(len(mats)):          # a wrapped material: the whole rectangle is its chart
        if mats[k, 5] != 0:
            x, y, w, h = (int(v) for v in mats[k, :4])
            faces_k = np.flatnonzero(fm == k)
            if len(faces_k):
                cmap[y:y + h, x:x + w] = chart[faces_k[0]]
    return chart, cmap, multi


@nb.njit(cache=True)
def _paint_charts(F, uv, fm, mats, chart, wrap, cmap, rim):
    for f in range(F.shape[0]):
        if wrap[f]:
            continue
        m = fm[f]
        x0 = mats[m, 0]
        y0 = mats[m, 1]
        w = mats[m, 2]
        h = mats[m, 3]
        # the triangle in texel coordinates of the material (texel centres at i + 0.5)
        ax = uv[F[f, 0], 0] * w
        ay = uv[F[f, 0], 1] * h
        bx = uv[F[f, 1], 0] * w
        by = uv[F[f, 1], 1] * h
        cx = uv[F[f, 2], 0] * w
        cy = uv[F[f, 2], 1] * h
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        i0 = max(int(math.floor(min(ax, bx, cx) - 1.5)), 0)
        i1 = min(int(math.ceil(max(ax, bx, cx) + 0.5)), w - 1)
        j0 = max(int(math.floor(min(ay, by, cy) - 1.5)), 0)
        j1 = min(int(math.ceil(max(ay, by, cy) + 0.5)), h - 1)
        if not math.isfinite(area):
            continue
        s = 1.0 if area >= 0 else -1.0
        # how far outside an edge's line a texel's centre may lie while its square still reaches the line (the
        # square's half-width across the edge, times the edge's length: the edge values are not normalised)
        ea = 0.5 * (abs(bx - ax) + abs(by - ay))
        eb = 0.5 * (abs(cx - bx) + abs(cy - by))
        ec = 0.5 * (abs(ax - cx) + abs(ay - cy))
        umin = min(ax, bx, cx)
        umax = max(ax, bx, cx)
        vmin = min(ay, by, cy)
        vmax = max(ay, by, cy)
        for j in range(j0, j1 + 1):
            py = j + 0.5
            for i in range(i0, i1 + 1):
                px = i + 0.5
                d0 = s * ((bx - ax) * (py - ay) - (by - ay) * (px - ax))
                d1 = s * ((cx - bx) * (py - by) - (cy - by) * (px - bx))
                d2 = s * ((ax - cx) * (py - cy) - (ay - cy) * (px - cx))
                if rim:         # its square overlaps the face (no separating axis: the edges' normals and the
                    # texel axes, the face's box), and no chart's yet
                    if (d0 > -ea and d1 > -eb and d2 > -ec and i + 1.0 > umin and i < umax and j + 1.0 > vmin
                            and j < vmax and cmap[y0 + j, x0 + i] == -1):
                        cmap[y0 + j, x0 + i] = -2 - chart[f]
                elif d0 >= 0.0 and d1 >= 0.0 and d2 >= 0.0 and cmap[y0 + j, x0 + i] < 0:
                    cmap[y0 + j, x0 + i] = chart[f]


# ------------------------------------------------------------------------------------------- footprints
def face_uv_gradients(scene) -> np.ndarray:
    """(F, 10) float64, cached on the scene: per face the world-space gradients of u and v on its plane
    (uv units per metre, in the plane), its unit normal n and n . (its first vertex). A degenerate face gets
    zeros."""
    g = scene._cache.get("face_uv_gradients")
    if g is None:
        V = scene.vertices.astype(np.float64)
        F = scene.faces
        UV = scene.uvs.astype(np.float64)
        g = np.zeros((len(F), 10))
        if len(F):
            v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
            e1, e2 = v1 - v0, v2 - v0
            a11 = (e1 * e1).sum(1)
            a12 = (e1 * e2).sum(1)
            a22 = (e2 * e2).sum(1)
            det = a11 * a22 - a12 * a12
            ok = det > 1e-18 * np.maximum(a11 * a22, 1e-300)
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            n = np.cross(e1, e2)
            nn = np.linalg.norm(n, axis=1)
            n = n / np.where(nn > 0, nn, 1.0)[:, None]
            for c in range(2):
                d1 = UV[F[:, 1], c] - UV[F[:, 0], c]
                d2 = UV[F[:, 2], c] - UV[F[:, 0], c]
                al = (a22 * d1 - a12 * d2) * inv
                be = (a11 * d2 - a12 * d1) * inv
                g[:, 3 * c:3 * c + 3] = al[:, None] * e1 + be[:, None] * e2
            g[:, 6:9] = n
            g[:, 9] = (n * v0).sum(1)
            g[~ok] = 0.0
        scene._cache["face_uv_gradients"] = g
    return g


@nb.njit(cache=True, inline="always", error_model="numpy")
def uv_jacobian(G, face, Rwc, f, fy, x0, y0, px, py, depth):
    """(du/dx, dv/dx, du/dy, dv/dy) in uv units per pixel at pixel (px, py) of a pinhole camera whose ray
    there hits ``face`` at z-depth ``depth``."""
    rx, ry, rz = pixel_ray(Rwc, f, fy, x0, y0, px, py)
    # the rays' steps per pixel along x and y
    xx = Rwc[0, 0] / f
    xy = Rwc[1, 0] / f
    xz = Rwc[2, 0] / f
    yx = -Rwc[0, 1] / fy
    yy = -Rwc[1, 1] / fy
    yz = -Rwc[2, 1] / fy
    nx = G[face, 6]
    ny = G[face, 7]
    nz = G[face, 8]
    nr = nx * rx + ny * ry + nz * rz
    if abs(nr) < 1e-9:          # a grazing face: its footprint is as long as the image is wide
        nr = 1e-9 if nr >= 0 else -1e-9
    kx = (nx * xx + ny * xy + nz * xz) / nr
    ky = (nx * yx + ny * yy + nz * yz) / nr
    # dX/dx = depth (r_x - kx r), dX/dy = depth (r_y - ky r)
    dxx = depth * (xx - kx * rx)
    dxy = depth * (xy - kx * ry)
    dxz = depth * (xz - kx * rz)
    dyx = depth * (yx - ky * rx)
    dyy = depth * (yy - ky * ry)
    dyz = depth * (yz - ky * rz)
    return (G[face, 0] * dxx + G[face, 1] * dxy + G[face, 2] * dxz,
            G[face, 3] * dxx + G[face, 4] * dxy + G[face, 5] * dxz,
            G[face, 0] * dyx + G[face, 1] * dyy + G[face, 2] * dyz,
            G[face, 3] * dyx + G[face, 4] * dyy + G[face, 5] * dyz)


# ------------------------------------------------------------------------------------------- lookups
@nb.njit(cache=True, inline="always", error_model="numpy")
def _axis(t, n, wrap):
    """Texel indices (i0, i1) in [0, n) around coordinate t (texel units, centres at i + 0.5) and the
    weight of i1."""
    p = t - 0.5
    fp = np.floor(p)
    w = p - fp
    i0 = np.int64(fp)
    if wrap:
        if i0 < 0 or i0 >= n:
            i0 = i0 % n
        i1 = i0 + 1
        if i1 >= n:
            i1 = 0
    else:
        i1 = min(max(i0 + 1, 0), n - 1)
        i0 = min(max(i0, 0), n - 1)
    return i0, i1, w


@nb.njit(cache=True, inline="always", error_model="numpy")
def _corners(rect, m, lvl, s, t, wrap):
    """(i0, i1, j0, j1, w00, w10, w01, w11): the four texels (indices within pyramid index ``lvl`` of material
    ``m``) a bilinear read at (s, t) takes, in that index's own texel units, and their weights."""
    i0, i1, wx = _axis(s, rect[m, lvl, 2], wrap)
    j0, j1, wy = _axis(t, rect[m, lvl, 3], wrap)
    return (i0, i1, j0, j1, (1.0 - wx) * (1.0 - wy), wx * (1.0 - wy), (1.0 - wx) * wy, wx * wy)


#: a 16-bit level's step of linear light
INV_65535 = 1.0 / 65535.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def _mix(tex, rect, m, lvl, i0, i1, j0, j1, w00, w10, w01, w11):
    """(r, g, b) linear light (0-1): the weighted sum of four texels of pyramid index ``lvl`` of material
    ``m``: index 0 the atlas's sRGB bytes through their decoding table, the boxes their 16-bit values
    (``tex``: :meth:`TexturePyramid.kernel_tex`)."""
    x = rect[m, lvl, 0]
    y = rect[m, lvl, 1]
    x0 = x + i0
    x1 = x + i1
    y0 = y + j0
    y1 = y + j1
    if lvl == 0:
        a = tex[1]
        lut = tex[2]
        r = (w00 * lut[a[y0, x0, 0]] + w10 * lut[a[y0, x1, 0]] + w01 * lut[a[y1, x0, 0]] + w11 * lut[a[y1, x1, 0]])
        g = (w00 * lut[a[y0, x0, 1]] + w10 * lut[a[y0, x1, 1]] + w01 * lut[a[y1, x0, 1]] + w11 * lut[a[y1, x1, 1]])
        b = (w00 * lut[a[y0, x0, 2]] + w10 * lut[a[y0, x1, 2]] + w01 * lut[a[y1, x0, 2]] + w11 * lut[a[y1, x1, 2]])
        return r, g, b
    q = tex[0]
    r = (w00 * q[y0, x0, 0] + w10 * q[y0, x1, 0] + w01 * q[y1, x0, 0] + w11 * q[y1, x1, 0])
    g = (w00 * q[y0, x0, 1] + w10 * q[y0, x1, 1] + w01 * q[y1, x0, 1] + w11 * q[y1, x1, 1])
    b = (w00 * q[y0, x0, 2] + w10 * q[y0, x1, 2] + w01 * q[y1, x0, 2] + w11 * q[y1, x1, 2])
    return r * INV_65535, g * INV_65535, b * INV_65535


@nb.njit(cache=True, error_model="numpy")
def _bilinear(tex, chart, rect, m, lvl, s, t, wrap, want):
    """(r, g, b, ok): the bilinear value (linear light) at (s, t) (level-0 texel units) of level ``lvl`` of
    material ``m``; with ``want`` >= 0 only texels of chart ``want`` count (renormalised; at level 0 its rim
    too, as a bilinear read inside the chart's faces takes it in), ok = False where none of the four is of it."""
    if lvl > 0:             # a box level: its texel i is centred on its level's coordinate i + 1
        s = s * (rect[m, lvl, 2] / rect[m, 0, 2]) - 0.5
        t = t * (rect[m, lvl, 3] / rect[m, 0, 3]) - 0.5
    i0, i1, j0, j1, w00, w10, w01, w11 = _corners(rect, m, lvl, s, t, wrap)
    if want >= 0:
        crect = tex[3]
        cx = crect[m, lvl, 0]
        cy = crect[m, lvl, 1]
        rim = -2 - want if lvl == 0 else want        # the texture itself: the chart's rim counts too
        c = chart[cy + j0, cx + i0]
        if c != want and c != rim:
            w00 = 0.0
        c = chart[cy + j0, cx + i1]
        if c != want and c != rim:
            w10 = 0.0
        c = chart[cy + j1, cx + i0]
        if c != want and c != rim:
            w01 = 0.0
        c = chart[cy + j1, cx + i1]
        if c != want and c != rim:
            w11 = 0.0
        tot = w00 + w10 + w01 + w11
        if tot <= 0.0:
            return 0.0, 0.0, 0.0, False
        k = 1.0 / tot
        w00 *= k
        w10 *= k
        w01 *= k
        w11 *= k
    r, g, b = _mix(tex, rect, m, lvl, i0, i1, j0, j1, w00, w10, w01, w11)
    return r, g, b, True


@nb.njit(cache=True, inline="always", error_model="numpy")
def _level_var(i):
    """The variance (level-0 texels squared, along each axis) of a bilinear read of pyramid index ``i``: the
    tent of the texels (1/6) at index 0; the box of 2^i texels and the tent of its level's spacing above."""
    if i == 0:
        return 1.0 / 6.0
    q = 4.0 ** i
    return q / 8.0 - 1.0 / 12.0


#: a tap whose 2 x 2 spread would add less than this fraction of its read's own variance takes one read
SPREAD_MIN = 0.25


@nb.njit(cache=True, error_model="numpy")
def _chart_read(tex, chart, rect, nlev, m, lvl, s, t, wrap, want):
    """(r, g, b, ok): the bilinear value of index ``lvl`` at (s, t) (level-0 texels); a level where the chart
    has no texel among the four falls back to the next finer one; ok = False where not even level 0 has one
    (the tap lies off its chart: a grazing footprint reaching past its face)."""
    r, g, b, ok = _bilinear(tex, chart, rect, m, lvl, s, t, wrap, want)
    while not ok and lvl > 0:
        lvl -= 1
        r, g, b, ok = _bilinear(tex, chart, rect, m, lvl, s, t, wrap, want)
    return r, g, b, ok


@nb.njit(cache=True, error_model="numpy")
def footprint_plan(w0, h0, jux, jvx, juy, jvy, top):
    """(lod, lvl, n, ax, ay, px, py, qx, qy): how a footprint with Jacobian (jux, jvx, juy, jvy) (uv units per
    pixel) on a material of w0 x h0 texels (last pyramid index ``top``) is read. ``n`` taps along its long axis
    (ax, ay) (level-0 texels), each of pyramid index ``lvl`` at the four points +-(px, py) +-(qx, qy) about
    the tap's centre (one point where p and q are 0): together a kernel with the covariance of the pixel's
    box over the bilinear texture, (a a^T + b b^T) / 12 + I / 6 for the footprint's sides a and b.
    ``lod``: log2 of the width each tap covers (0 inside a texel), for the per-face test."""
    ax = jux * w0
    ay = jvx * h0
    bx = juy * w0
    by = jvy * h0
    la = ax * ax + ay * ay
    lb = bx * bx + by * by
    if lb > la:
        ax, bx = bx, ax
        ay, by = by, ay
        la, lb = lb, la
    if not (la < np.inf and lb < np.inf):       # no footprint to speak of (NaN, inf): the material's mean
        return 0.0, np.int64(top), np.int64(1), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if la <= 1.0:               # the footprint inside a texel: one bilinear read of the texture
        return 0.0, np.int64(0), np.int64(1), ax, ay, 0.0, 0.0, 0.0, 0.0
    lmaj = np.sqrt(la)
    lmin = abs(ax * by - ay * bx) / lmaj        # the footprint's width across its long axis
    if lmin * MAX_ANISO < lmaj:
        n = np.int64(MAX_ANISO)
    else:           # the nearest whole ratio: a footprint 1.4 times as long as wide takes one tap
        n = max(np.int64(lmaj / lmin + 0.5), np.int64(1))
    width = max(lmin, lmaj / n)
    lod = np.log2(width) if width > 1.0 else 0.0
    # what the taps' kernel must add to the comb of n points along a
    c = (1.0 - 1.0 / (n * n)) / 12.0
    r11 = (ax * ax + bx * bx) / 12.0 + 1.0 / 6.0 - c * ax * ax
    r12 = (ax * ay + bx * by) / 12.0 - c * ax * ay
    r22 = (ay * ay + by * by) / 12.0 + 1.0 / 6.0 - c * ay * ay
    half = 0.5 * (r11 + r22)
    disc = np.sqrt(max(half * half - (r11 * r22 - r12 * r12), 0.0))
    l1 = half + disc
    l2 = half - disc
    lvl = min(np.int64(max(lod, 0.0)) + 1, np.int64(top))
    while lvl > 0 and _level_var(lvl) > l2:
        lvl -= 1
    k = _level_var(lvl)
    m1 = max(l1 - k, 0.0)
    m2 = max(l2 - k, 0.0)
    if m1 + m2 <= SPREAD_MIN * k:
        return lod, lvl, n, ax, ay, 0.0, 0.0, 0.0, 0.0
    if abs(r12) > 1e-12 * (r11 + r22):
        ex = l1 - r22
        ey = r12
        el = np.sqrt(ex * ex + ey * ey)
        ex /= el
        ey /= el
    elif r11 >= r22:
        ex = 1.0
        ey = 0.0
    else:
        ex = 0.0
        ey = 1.0
    s1 = np.sqrt(m1)
    s2 = np.sqrt(m2)
    return lod, lvl, n, ax, ay, s1 * ex, s1 * ey, -s2 * ey, s2 * ex


@nb.njit(cache=True, inline="always", error_model="numpy")
def _tap_points(px, py, qx, qy):
    """(points, weight): how many points each tap of spread (p, q) reads (4, or 1 without a spread) and the
    weight of each."""
    if px != 0.0 or py != 0.0 or qx != 0.0 or qy != 0.0:
        return 4, 0.25
    return 1, 1.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def _tap_point(s, t, k, j, inv, ax, ay, px, py, qx, qy, npts):
    """(s, t) of point j of tap k of a plan (:func:`footprint_plan`) centred on (s, t), in level-0 texels:
    the tap at offset ((k + 0.5) / n - 0.5) a along the long axis, the point at +-p +-q about it."""
    o = (k + 0.5) * inv - 0.5
    sk = s + o * ax
    tk = t + o * ay
    if npts == 1:
        return sk, tk
    a1 = 1.0 if (j & 1) else -1.0
    a2 = 1.0 if (j & 2) else -1.0
    return sk + a1 * px + a2 * qx, tk + a1 * py + a2 * qy


@nb.njit(cache=True, error_model="numpy")
def footprint_taps(tex, chart, rect, nlev, m, wrap, want, u, v, lvl, n, ax, ay, px, py, qx, qy):
    """(r, g, b) (linear light): the mean of the taps of :func:`footprint_plan` centred on (u, v), each read
    chart-aware (:func:`_chart_read`), over the taps that reach the chart."""
    s = u * rect[m, 0, 2]
    t = v * rect[m, 0, 3]
    inv = 1.0 / n
    npts, w = _tap_points(px, py, qx, qy)
    r = 0.0
    g = 0.0
    b = 0.0
    got = 0.0
    for k in range(n):
        for j in range(npts):
            sj, tj = _tap_point(s, t, k, j, inv, ax, ay, px, py, qx, qy, npts)
            r1, g1, b1, ok = _chart_read(tex, chart, rect, nlev, m, lvl, sj, tj, wrap, want)
            if ok:              # a tap off its chart is left out: the others stand for the footprint
                r += w * r1
                g += w * g1
                b += w * b1
                got += w
    if got > 0.0:
        return r / got, g / got, b / got
    # no tap on the chart: the centre's own read, of the finest level whose four texels hold some of its chart
    # (coarser texels reach farther), and only where none does the four texels of level 0 as they are
    for q in range(nlev[m]):
        r1, g1, b1, ok = _bilinear(tex, chart, rect, m, q, s, t, wrap, want)
        if ok:
            return r1, g1, b1
    r1, g1, b1, ok = _bilinear(tex, chart, rect, m, 0, s, t, wrap, -1)
    return r1, g1, b1


#: a footprint whose sides run along the texel axes (each side's cross-axis part at most this share of its
#: length) and whose box is at most EXACT_MAX_TEXELS a side is integrated exactly (:func:`_box_exact`)
ALIGN_TOL = 0.01
EXACT_MAX_TEXELS = 6.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def aligned_box(w0, h0, jux, jvx, juy, jvy):
    """(ok, a, b): whether the footprint with Jacobian (jux, jvx, juy, jvy) on a w0 x h0 texture is a box along
    the texel axes of at most EXACT_MAX_TEXELS a side, and its sides along s and t (level-0 texels)."""
    a1 = abs(jux * w0)
    a2 = abs(jvx * h0)
    b1 = abs(juy * w0)
    b2 = abs(jvy * h0)
    if not (a1 + a2 + b1 + b2 < np.inf):
        return False, 0.0, 0.0
    if a2 <= ALIGN_TOL * a1 and b1 <= ALIGN_TOL * b2:          # x along s, y along t
        sa = a1 + b1
        sb = a2 + b2
    elif a1 <= ALIGN_TOL * a2 and b2 <= ALIGN_TOL * b1:        # x along t, y along s
        sa = a1 + b1
        sb = a2 + b2
    else:
        return False, 0.0, 0.0
    if sa > EXACT_MAX_TEXELS or sb > EXACT_MAX_TEXELS:
        return False, 0.0, 0.0
    return True, max(sa, 1e-9), max(sb, 1e-9)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _hat_cdf(x):
    """The integral of the unit tent (1 - |x| on [-1, 1]) from -inf to x."""
    if x <= -1.0:
        return 0.0
    if x < 0.0:
        return 0.5 * (x + 1.0) * (x + 1.0)
    if x < 1.0:
        return 1.0 - 0.5 * (1.0 - x) * (1.0 - x)
    return 1.0


@nb.njit(cache=True, inline="always", error_model="numpy")
def _tent_over(i, x0, x1):
    """The integral over [x0, x1] (texels) of texel i's bilinear tent (centred on i + 0.5)."""
    return _hat_cdf(x1 - (i + 0.5)) - _hat_cdf(x0 - (i + 0.5))


@nb.njit(cache=True, inline="always", error_model="numpy")
def _texel_index(i, n, wrap):
    """Texel i of a row (or column) of n: wrapped round, or the edge repeated (as a bilinear read takes them)."""
    return i % n if wrap else min(max(i, 0), n - 1)


@nb.njit(cache=True, inline="always", error_model="numpy")
def _row_integral(tex, chart, rect, m, jj, x0, x1, wrap, want):
    """(r, g, b, weight): the integral along s from x0 to x1 (level-0 texels) of row ``jj`` of material ``m``'s
    texture, in light: each texel weighs its tent's integral over the run; with ``want`` >= 0 only that
    chart's texels and its rim count (the weight is what counted)."""
    w = rect[m, 0, 2]
    X = rect[m, 0, 0]
    Y = rect[m, 0, 1]
    a_ = tex[1]
    lut = tex[2]
    cx = tex[3][m, 0, 0]
    cy = tex[3][m, 0, 1]
    r = g = b = tot = 0.0
    for i in range(np.int64(np.floor(x0 - 0.5)), np.int64(np.floor(x1 + 0.5)) + 1):
        wx = _tent_over(i, x0, x1)
        if wx <= 0.0:
            continue
        ii = _texel_index(i, w, wrap)
        if want >= 0:
            q = chart[cy + jj, cx + ii]
            if q != want and q != -2 - want:
                continue
        r += wx * lut[a_[Y + jj, X + ii, 0]]
        g += wx * lut[a_[Y + jj, X + ii, 1]]
        b += wx * lut[a_[Y + jj, X + ii, 2]]
        tot += wx
    return r, g, b, tot


@nb.njit(cache=True, error_model="numpy")
def _box_exact(tex, chart, rect, m, s, t, a, b, wrap, want):
    """(r, g, b, ok): the mean, exactly, of the texture itself (index 0: the bilinear interpolant of its texels,
    in light) over the box of a x b level-0 texels centred on (s, t): each texel weighs its tent's integral
    over the box, a product of one such integral along each axis (edges clamped or wrapped as a bilinear read
    takes them). With ``want`` >= 0 only that chart's texels and its rim count (renormalised); ok = False where
    none does.
    It keeps texel-scale detail as the pixel's box keeps it (one-texel stripes' beat), which no sum of box
    levels does."""
    h = rect[m, 0, 3]
    x0 = s - 0.5 * a
    x1 = s + 0.5 * a
    y0 = t - 0.5 * b
    y1 = t + 0.5 * b
    r = 0.0
    g = 0.0
    bb = 0.0
    tot = 0.0
    for j in range(np.int64(np.floor(y0 - 0.5)), np.int64(np.floor(y1 + 0.5)) + 1):
        wy = _tent_over(j, y0, y1)
        if wy > 0.0:
            r1, g1, b1, w1 = _row_integral(tex, chart, rect, m, _texel_index(j, h, wrap), x0, x1, wrap, want)
            r, g, bb, tot = r + wy * r1, g + wy * g1, bb + wy * b1, tot + wy * w1
    if tot <= 0.0:
        return 0.0, 0.0, 0.0, False
    return r / tot, g / tot, bb / tot, True


@nb.njit(cache=True, error_model="numpy")
def footprint_rgb(tex, chart, rect, nlev, m, wrap, want, u, v, jux, jvx, juy, jvy):
    """(r, g, b) (linear light): the mean colour over the pixel footprint centred on (u, v) with Jacobian
    (jux, jvx, juy, jvy) (uv units per pixel) on material ``m``: a small box along the texel axes exactly
    (:func:`_box_exact`), any other footprint by its taps."""
    w0 = rect[m, 0, 2]
    h0 = rect[m, 0, 3]
    ok, a, b = aligned_box(w0, h0, jux, jvx, juy, jvy)
    if ok:
        r, g, bb, got = _box_exact(tex, chart, rect, m, u * w0, v * h0, a, b, wrap, want)
        if got:
            return r, g, bb
    lod, lvl, n, ax, ay, px, py, qx, qy = footprint_plan(w0, h0, jux, jvx, juy, jvy, nlev[m] - 1)
    return footprint_taps(tex, chart, rect, nlev, m, wrap, want, u, v, lvl, n, ax, ay, px, py, qx, qy)


#: a face whose corners' levels of detail differ from its centre's by more than this is filtered pixel by
#: pixel; every other face with the footprint of its centre (the same in both renderers)
FACE_LOD_SPREAD = 0.25


#: columns of the face footprint table (:func:`face_footprints`): the plan of :func:`footprint_plan` (pyramid
#: index, n, ax, ay), the per-pixel flag, the spread (px, py, qx, qy), the index's scales from level-0 texel
#: units (x, y), the level of detail, and the exact box's flag and sides (:func:`aligned_box`: 1, a, b)
FP_COLS = 15


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _face_footprints(faces, V, G, face_material, rect, nlev, R_cw, Rwc, C, f, fy, x0, y0, drawn, out):
    for fc in nb.prange(faces.shape[0]):
        out[fc, 4] = 1.0
        if not drawn[fc]:
            continue
        m = face_material[fc]
        w0 = rect[m, 0, 2]
        h0 = rect[m, 0, 3]
        lod_c = 0.0
        spread = 0.0
        ok = True
        for k in range(4):      # the centroid, then the corners
            if k == 0:
                X = (np.float64(V[faces[fc, 0], 0]) + V[faces[fc, 1], 0] + V[faces[fc, 2], 0]) / 3.0
                Y = (np.float64(V[faces[fc, 0], 1]) + V[faces[fc, 1], 1] + V[faces[fc, 2], 1]) / 3.0
                Z = (np.float64(V[faces[fc, 0], 2]) + V[faces[fc, 1], 2] + V[faces[fc, 2], 2]) / 3.0
            else:
                X = np.float64(V[faces[fc, k - 1], 0])
                Y = np.float64(V[faces[fc, k - 1], 1])
                Z = np.float64(V[faces[fc, k - 1], 2])
            dx = X - C[0]
            dy = Y - C[1]
            dz = Z - C[2]
            xc = R_cw[0, 0] * dx + R_cw[0, 1] * dy + R_cw[0, 2] * dz
            yc = R_cw[1, 0] * dx + R_cw[1, 1] * dy + R_cw[1, 2] * dz
            d = -(R_cw[2, 0] * dx + R_cw[2, 1] * dy + R_cw[2, 2] * dz)
            if not d > 0.0:
                ok = False
                break
            j = uv_jacobian(G, fc, Rwc, f, fy, x0, y0, x0 + f * xc / d, y0 - fy * yc / d, d)
            lod, lvl, n, ax, ay, px, py, qx, qy = footprint_plan(w0, h0, j[0], j[1], j[2], j[3], nlev[m] - 1)
            if k == 0:
                lod_c = lod
                out[fc, 0] = lvl
                out[fc, 1] = n
                out[fc, 2] = ax
                out[fc, 3] = ay
                out[fc, 5] = px
                out[fc, 6] = py
                out[fc, 7] = qx
                out[fc, 8] = qy
                out[fc, 9] = rect[m, lvl, 2] / w0
                out[fc, 10] = rect[m, lvl, 3] / h0
                out[fc, 11] = lod
                ex, ea, eb = aligned_box(w0, h0, j[0], j[1], j[2], j[3])
                out[fc, 12] = 1.0 if ex else 0.0
                out[fc, 13] = ea
                out[fc, 14] = eb
            else:
                spread = max(spread, abs(lod - lod_c))
        if ok and spread <= FACE_LOD_SPREAD:
            out[fc, 4] = 0.0


def face_footprints(scene, camera, drawn=None) -> np.ndarray:
    """(F, FP_COLS) float64: per face the plan of its taps (the columns at FP_COLS) for this camera
    (:func:`footprint_plan` at the face's centroid; flag 1 where the face is filtered pixel by pixel: its
    corners' levels of detail spread by more than FACE_LOD_SPREAD, a corner is behind the camera, or it is not
    ``drawn``)."""
    p = scene_pyramid(scene)
    F = scene.n_faces
    out = np.empty((F, FP_COLS))
    if drawn is None:
        drawn = np.ones(F, np.bool_)
    Rwc = np.ascontiguousarray(camera.Rwc)
    _face_footprints(scene.faces, scene.vertices, face_uv_gradients(scene), scene.face_material, p.rect, p.nlev,
                     np.ascontiguousarray(Rwc.T), Rwc, camera.C_world, camera.f_px, camera.fy_px, camera.x0_px,
                     camera.y0_px, drawn, out)
    return out


def point_footprints(n_faces: int) -> np.ndarray:
    """A footprint table (:func:`face_footprints`'s columns) of one bilinear read of level 0 at each pixel
    centre for every face: point sampling, in linear light (what ``--antialias N`` samples N x N times a
    pixel); a material of several charts reads only its face's chart's texels."""
    out = np.zeros((max(n_faces, 1), FP_COLS))
    out[:, 1] = 1.0
    out[:, 9] = 1.0
    out[:, 10] = 1.0
    return out


@nb.njit(cache=True, inline="always", error_model="numpy")
def _level_read(tex, rect, m, lvl, s, t, wrap):
    """(r, g, b): the bilinear value of pyramid index ``lvl`` of material ``m`` at (s, t) in that index's own
    texel units (centres at i + 0.5), all four texels counted: :func:`_bilinear` without a chart."""
    i0, i1, j0, j1, w00, w10, w01, w11 = _corners(rect, m, lvl, s, t, wrap)
    return _mix(tex, rect, m, lvl, i0, i1, j0, j1, w00, w10, w01, w11)


@nb.njit(cache=True, error_model="numpy")
def _face_taps(tex, rect, FP, fc, m, wrap, u, v):
    """(r, g, b): :func:`footprint_taps` of face ``fc``'s own footprint at (u, v) on a material of one chart,
    from the plan :func:`face_footprints` made for the face (the same taps, without redoing the plan), or its
    exact box (:func:`_box_exact`)."""
    s = u * rect[m, 0, 2]
    t = v * rect[m, 0, 3]
    if FP[fc, 12] == 1.0:
        # (one chart: no chart map is read, the charts' origins stand in for it)
        r, g, b, ok = _box_exact(tex, tex[3][0], rect, m, s, t, FP[fc, 13], FP[fc, 14], wrap, -1)
        return r, g, b
    la = np.int64(FP[fc, 0])
    n = np.int64(FP[fc, 1])
    ax = FP[fc, 2]
    ay = FP[fc, 3]
    px = FP[fc, 5]
    py = FP[fc, 6]
    qx = FP[fc, 7]
    qy = FP[fc, 8]
    sx = FP[fc, 9]
    sy = FP[fc, 10]
    oa = 0.5 if la > 0 else 0.0
    npts, w = _tap_points(px, py, qx, qy)
    inv = 1.0 / n
    r = 0.0
    g = 0.0
    b = 0.0
    for k in range(n):
        for j in range(npts):
            sj, tj = _tap_point(s, t, k, j, inv, ax, ay, px, py, qx, qy, npts)
            r1, g1, b1 = _level_read(tex, rect, m, la, sj * sx - oa, tj * sy - oa, wrap)
            r += w * r1
            g += w * g1
            b += w * b1
    return r * inv, g * inv, b * inv


@nb.njit(cache=True, error_model="numpy")
def pixel_rgb(FP, fc, G, Rwc, f, fy, x0, y0, px, py, depth, tex, chart, rect, nlev, m, wrap, want, u, v):
    """The filtered colour of face ``fc`` at (u, v) seen from pixel (px, py) at ``depth``: with the face's
    footprint from ``FP`` (:func:`face_footprints`), or the pixel's own where the face is flagged."""
    if FP[fc, 4] == 0.0:
        if FP[fc, 12] == 1.0:
            r, g, b, ok = _box_exact(tex, chart, rect, m, u * rect[m, 0, 2], v * rect[m, 0, 3], FP[fc, 13], FP[fc, 14],
                                     wrap, want)
            if ok:
                return r, g, b
        return footprint_taps(tex, chart, rect, nlev, m, wrap, want, u, v, np.int64(FP[fc, 0]), np.int64(FP[fc, 1]),
                              FP[fc, 2], FP[fc, 3], FP[fc, 5], FP[fc, 6], FP[fc, 7], FP[fc, 8])
    j = uv_jacobian(G, fc, Rwc, f, fy, x0, y0, px, py, depth)
    return footprint_rgb(tex, chart, rect, nlev, m, wrap, want, u, v, j[0], j[1], j[2], j[3])


@nb.njit(cache=True, inline="always", error_model="numpy")
def footprint_colour(P, b0, b1, b2, FP, fc, G, Rwc, f, fy, x0, y0, px, py, depth, mat, want, tex, chart, rect, nlev):
    """(r, g, b) linear light: the colour of face ``fc`` (its params ``P`` from the scene's linear face table,
    :func:`whugen.render.shading.face_tables` with ``linear``) at barycentrics (b0, b1, b2), with the texture
    integrated over the footprint seen from pixel (px, py) at ``depth`` (:func:`pixel_rgb`): the decoded
    texture times the face's tint and the vertices' gain, each in light (the factors the point renderer applies
    to encoded values, decoded: :func:`whugen.render.shading.factor_in_light`). Not clipped: the camera's
    response clips at the end."""
    u = b0 * P[0] + b1 * P[1] + b2 * P[2]
    v = b0 * P[3] + b1 * P[4] + b2 * P[5]
    wrap = P[13]
    if wrap:
        u = u - np.floor(u)
        v = v - np.floor(v)
    if want < 0 and FP[fc, 4] == 0.0:      # the common case: one chart, the face's own plan
        acc = _face_taps(tex, rect, FP, fc, mat, wrap, u, v)
    else:
        acc = pixel_rgb(FP, fc, G, Rwc, f, fy, x0, y0, px, py, depth, tex, chart, rect, nlev, mat, wrap, want, u, v)
    gain = b0 * P[6] + b1 * P[7] + b2 * P[8]
    return acc[0] * (P[14] * gain), acc[1] * (P[15] * gain), acc[2] * (P[16] * gain)


@nb.njit(cache=True, inline="always", error_model="numpy")
def shade_footprint(P, b0, b1, b2, FP, fc, G, Rwc, f, fy, x0, y0, px, py, depth, mat, want, tex, chart, rect, nlev,
                    out, o):
    """Write :func:`footprint_colour` into out[o, 0:3] (uint16 light, :func:`to_light16`)."""
    col = footprint_colour(P, b0, b1, b2, FP, fc, G, Rwc, f, fy, x0, y0, px, py, depth, mat, want, tex, chart,
                           rect, nlev)
    for c in range(3):
        out[o, c] = to_light16(col[c])




@nb.njit(cache=True, inline="always", error_model="numpy")
def to_light16(x):
    """uint16 light of linear light x (:func:`whugen.radiometry.light16` in a kernel): x * LIGHT16_SCALE rounded
    to nearest, clipped to 0-65535."""
    return np.uint16(min(max(x * LIGHT16_SCALE + 0.5, 0.0), 65535.0))
