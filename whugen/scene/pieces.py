"""Cutting an imported source tile into store-tile pieces, each with its own texture atlas.

A source tile (one OSGB tile, one mesh file, one window of a DSM) is read into a Scene whose vertices are
float32 relative to the tile's own origin (``offset_world``, float64 CRS coordinates). Its faces go to the
square cells of a world grid (cell (i, j) covers ``[i tile_m, (i + 1) tile_m) x [j tile_m, (j + 1) tile_m)``
in CRS metres, by face centroid), so store tiles do not depend on the production's extent or on the order
the source tiles are read in. Each cell's faces become a *piece* carrying only the texels they use:

* per material, the texel rectangle a face's bilinear filter can touch (``floor(t n - 0.5)`` to one past
  it, for each of its corners, plus one texel of margin) is marked on a grid of ``CHART_CELL_PX`` texel
  cells; connected marks are charts, cut out at their exact texel bounds and shelf-packed into the piece's
  atlas at the source resolution. A chart is sampled clamped, which is what the source did inside it; only
  a face whose filter reached across a wrapped texture's border samples that border differently (a seam).
* a face of a repeating material whose texture coordinates span more than one repeat keeps the whole
  texture, repeating (e.g. a tiled façade).
* no atlas is larger than ``MAX_ATLAS_PX`` a side: a cell whose charts do not fit one atlas becomes several
  pieces (``name``, ``name.1``, ...), each face with its chart; a chart larger than an atlas is cut by
  halving its faces where they lie until each part fits.

Vertices are copied, not recomputed: a piece's float32 vertices are the source tile's, relative to the same
``offset_world``. A vertex used by faces of two charts is duplicated (its texture coordinates differ).
"""
from __future__ import annotations

import numpy as np

from .atlas import shelf_pack
from .core import Scene, cell_groups, face_cells

#: no texture image of a store is larger than this many pixels a side
MAX_ATLAS_PX = 8192
#: the grid (texels) on which the texel rectangles of faces are joined into charts
CHART_CELL_PX = 16


def cell_name(i: int, j: int) -> str:
    return f"{int(i)}_{int(j)}"


def _face_rects(scene: Scene, fidx: np.ndarray):
    """Per face: texel rectangle [x0, x1] x [y0, y1] (inclusive, in its material's texture), the whole-repeat
    shift (su, sv) that brings it into the first repeat, and whether it must keep the whole texture."""
    mats = scene.materials[scene.face_material[fidx]]
    w = mats[:, 2].astype(np.float64)
    h = mats[:, 3].astype(np.float64)
    wrap = mats[:, 5] == 1
    uv = scene.uvs[scene.faces[fidx]].astype(np.float64)          # (k, 3, 2)
    umin, umax = uv[:, :, 0].min(1), uv[:, :, 0].max(1)
    vmin, vmax = uv[:, :, 1].min(1), uv[:, :, 1].max(1)
    su = np.where(wrap, np.floor(umin), 0.0)
    sv = np.where(wrap, np.floor(vmin), 0.0)
    # a repeating face that reaches past its first repeat keeps the whole texture
    whole = wrap & ((umax - su > 1.0) | (vmax - sv > 1.0))
    su[whole] = 0.0
    sv[whole] = 0.0
    x0 = np.floor((umin - su) * w - 0.5) - 1
    x1 = np.floor((umax - su) * w - 0.5) + 2
    y0 = np.floor((vmin - sv) * h - 0.5) - 1
    y1 = np.floor((vmax - sv) * h - 0.5) + 2
    # a repeating texture's filter reaches across its border (texel -1 is texel w - 1): such charts take the
    # wrapped texels with them; a clamped one stops at its border
    pad = np.where(wrap, WRAP_PAD, 0)
    x0 = np.clip(x0, -pad, w - 1 + pad).astype(np.int64)
    x1 = np.clip(x1, -pad, w - 1 + pad).astype(np.int64)
    y0 = np.clip(y0, -pad, h - 1 + pad).astype(np.int64)
    y1 = np.clip(y1, -pad, h - 1 + pad).astype(np.int64)
    return x0, x1, y0, y1, su, sv, whole


#: texels beyond its border a chart of a repeating texture may take (wrapped round)
WRAP_PAD = 2


def _charts(x0, x1, y0, y1, w: int, h: int, pad: int):
    """Label of each rectangle's chart (rectangles joined where they share a grid cell), and the charts'
    exact texel bounds (cx0, cx1, cy0, cy1); coordinates from -pad to w - 1 + pad."""
    from scipy import ndimage
    c = CHART_CELL_PX
    gw, gh = -(-(w + 2 * pad) // c), -(-(h + 2 * pad) // c)
    a0, a1, b0, b1 = (x0 + pad) // c, (x1 + pad) // c, (y0 + pad) // c, (y1 + pad) // c
    diff = np.zeros((gh + 1, gw + 1), np.int32)
    np.add.at(diff, (b0, a0), 1)
    np.add.at(diff, (b0, a1 + 1), -1)
    np.add.at(diff, (b1 + 1, a0), -1)
    np.add.at(diff, (b1 + 1, a1 + 1), 1)
    cover = diff.cumsum(0).cumsum(1)[:gh, :gw] > 0
    lab, n = ndimage.label(cover)
    comp = lab[b0, a0].astype(np.int64) - 1
    cx0 = np.full(n, w + pad, np.int64)
    cy0 = np.full(n, h + pad, np.int64)
    cx1 = np.full(n, -pad - 1, np.int64)
    cy1 = np.full(n, -pad - 1, np.int64)
    np.minimum.at(cx0, comp, x0)
    np.maximum.at(cx1, comp, x1)
    np.minimum.at(cy0, comp, y0)
    np.maximum.at(cy1, comp, y1)
    return comp, cx0, cx1, cy0, cy1


#: the wrap flag of a chart cut from a repeating texture: sampled clamped, and a single chart for the area
#: filter (its pyramid mixes all its texels, as the repeating texture's did), not split by its faces
ONE_CHART = 2
#: charts of a repeating texture start and end on multiples of this many texels of it, so that the first
#: log2(CHART_ALIGN) levels of a chart's pyramid average the same texel blocks as the repeating texture's
#: pyramid: a store renders with the area filter as its source does. (An atlas's charts are not widened: the
#: source's pyramid keeps each chart to its own texels already, and padding them would store more texels.)
CHART_ALIGN = 8


def _aligned(c0, c1, n: int, wrap: bool):
    """Chart bounds [c0, c1] (inclusive texels) widened to whole CHART_ALIGN blocks, within the texture
    (a repeating one: within one block past either border, wrapped round)."""
    a = CHART_ALIGN
    lo, hi = (-a, n - 1 + a) if wrap else (0, n - 1)
    return np.maximum(c0 // a * a, lo), np.minimum((c1 // a + 1) * a - 1, hi)


def cut_pieces(scene: Scene, fidx: np.ndarray, max_px: int = MAX_ATLAS_PX) -> list[Scene]:
    """The faces ``fidx`` of ``scene`` as one or more Scenes with atlases of only the texels they use."""
    fidx = np.asarray(fidx, np.int64)
    x0, x1, y0, y1, su, sv, whole = _face_rects(scene, fidx)
    fm = scene.face_material[fidx]
    # chart of every face: (material, chart) pairs numbered in material order, whole textures last per material
    chart = np.empty(len(fidx), np.int64)
    charts = []         # (material, sx, sy, w, h, wrap)
    for m in np.unique(fm):
        _, _, mw, mh, _, mwrap = (int(v) for v in scene.materials[m])
        sel = np.flatnonzero((fm == m) & ~whole)
        if len(sel):
            comp, cx0, cx1, cy0, cy1 = _charts(x0[sel], x1[sel], y0[sel], y1[sel], mw, mh,
                                               WRAP_PAD if mwrap else 0)
            if mwrap:       # a repeating texture's chart: its pyramid's first levels as the source's
                cx0, cx1 = _aligned(cx0, cx1, mw, True)
                cy0, cy1 = _aligned(cy0, cy1, mh, True)
            chart[sel] = len(charts) + comp
            charts += [(m, int(a), int(b), int(c) - int(a) + 1, int(d) - int(b) + 1, 0)
                       for a, c, b, d in zip(cx0, cx1, cy0, cy1)]
        sel = np.flatnonzero((fm == m) & whole)
        if len(sel):
            chart[sel] = len(charts)
            charts.append((m, 0, 0, mw, mh, mwrap))
    if len(fidx) > 1 and any(c[3] > max_px or c[4] > max_px for c in charts):
        # a chart larger than an atlas (say a DSM window's orthophoto): halve the faces where they lie
        v = scene.vertices[scene.faces[fidx]].astype(np.float64).mean(axis=1)[:, :2]
        axis = int(np.ptp(v[:, 1]) > np.ptp(v[:, 0]))
        order = np.argsort(v[:, axis], kind="stable")
        half = len(order) // 2
        return (cut_pieces(scene, np.sort(fidx[order[:half]]), max_px)
                + cut_pieces(scene, np.sort(fidx[order[half:]]), max_px))
    place, dims = shelf_pack([(c[3], c[4]) for c in charts], max_px)
    atlas_of_chart = np.array([p[0] for p in place], np.int64)
    out = []
    for a, (aw, ah) in enumerate(dims):
        cids = np.flatnonzero(atlas_of_chart == a)
        img = np.zeros((max(ah, 1), max(aw, 1), 3), np.uint8)
        lab = None if scene.label_atlas is None else np.zeros(img.shape[:2], np.uint8)
        local = np.full(len(charts), -1, np.int64)
        rows = []
        for k, cid in enumerate(cids):
            m, sx, sy, w, h, wrap = charts[cid]
            _, px, py = place[cid]
            mx, my, mw, mh = (int(v) for v in scene.materials[m, :4])
            # the chart's texels, wrapped round the texture's border where it reaches past it
            ri = (my + np.arange(sy, sy + h) % mh)[:, None]
            ci = (mx + np.arange(sx, sx + w) % mw)[None, :]
            img[py:py + h, px:px + w] = scene.atlas[ri, ci]
            if lab is not None:
                lab[py:py + h, px:px + w] = scene.label_atlas[ri, ci]
            # a chart of a repeating texture is sampled clamped, but is one continuous image: one chart
            rows.append([px, py, w, h, int(scene.materials[m, 4]),
                         ONE_CHART if (not wrap and scene.materials[m, 5] == 1) else wrap])
            local[cid] = k
        fsel = np.flatnonzero(np.isin(chart, cids))
        out.append(_piece(scene, fidx[fsel], chart[fsel], local, charts, su[fsel], sv[fsel], img, lab,
                          np.array(rows, np.int32)))
    return out


def _piece(scene, faces_idx, face_chart, local, charts, su, sv, img, lab, mats) -> Scene:
    """One piece: vertices duplicated per (vertex, chart, repeat shift), texture coordinates re-expressed in
    the chart's rectangle."""
    F = scene.faces[faces_idx]                                   # (k, 3) source vertex ids
    keys = np.stack([F.ravel(), np.repeat(face_chart, 3), np.repeat(su, 3).astype(np.int64),
                     np.repeat(sv, 3).astype(np.int64)], 1)
    ukeys, inv = np.unique(keys, axis=0, return_inverse=True)
    vid, cid = ukeys[:, 0], ukeys[:, 1]
    ch = np.array([charts[c] for c in cid], np.float64).reshape(-1, 6)
    mw = scene.materials[ch[:, 0].astype(np.int64), 2].astype(np.float64)
    mh = scene.materials[ch[:, 0].astype(np.int64), 3].astype(np.float64)
    uv = scene.uvs[vid].astype(np.float64)
    u = uv[:, 0] - ukeys[:, 2]
    v = uv[:, 1] - ukeys[:, 3]
    whole = ch[:, 5] != 0
    u2 = np.where(whole, u, (u * mw - ch[:, 1]) / ch[:, 3])
    v2 = np.where(whole, v, (v * mh - ch[:, 2]) / ch[:, 4])
    return Scene(scene.vertices[vid], inv.reshape(-1, 3), np.column_stack([u2, v2]), local[face_chart],
                 scene.face_tint[faces_idx], img, mats, {}, face_class=scene.face_class[faces_idx],
                 face_instance=scene.face_instance[faces_idx], label_atlas=lab,
                 vertex_shade=None if scene.vertex_shade is None else scene.vertex_shade[vid])


def split_to_cells(scene: Scene, offset_world, tile_m: float, max_px: int = MAX_ATLAS_PX):
    """(piece name, Scene) for every world-grid cell the scene's faces fall in, in name order; a cell that
    needs more than one atlas gives ``name``, ``name.1``, ..."""
    if len(scene.faces) == 0:
        return []
    # cell (i, j) of a face: floor((centroid + offset) / tile_m), the centroid in the tile's own frame
    tx, ty = face_cells(scene, tile_m, (-float(offset_world[0]), -float(offset_world[1])))
    out = []
    for i, j, faces_idx in cell_groups(tx, ty):
        name = cell_name(i, j)
        for k, part in enumerate(cut_pieces(scene, faces_idx, max_px)):
            out.append((name + (f".{k}" if k else ""), part))
    return sorted(out, key=lambda p: p[0])
