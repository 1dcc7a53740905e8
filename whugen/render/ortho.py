"""Looking straight down: the scene's surface height (a DSM) on a grid of cell centres.

``height_map(scene, cell_m)`` gives the highest surface at every cell centre of the scene's XY bounds, north
up, NaN where there is nothing, for plots of a flight over its scene; a tiled store is read one tile at a
time, so memory follows one tile.
"""
from __future__ import annotations

import numpy as np

from .raycast import RayCaster


def _grid(bounds_xy, cell_m):
    x0, y0, x1, y1 = bounds_xy
    nx = max(1, int(np.ceil((x1 - x0) / cell_m)))
    ny = max(1, int(np.ceil((y1 - y0) / cell_m)))
    xs = x0 + (np.arange(nx) + 0.5) * cell_m
    ys = y1 - (np.arange(ny) + 0.5) * cell_m
    return xs, ys, (x0, x0 + nx * cell_m, y1 - ny * cell_m, y1)


def _cast_down(scene, xs, ys, top):
    gx, gy = np.meshgrid(xs, ys)
    org = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, top)])
    t, _ = RayCaster(scene).cast(org, np.tile([0.0, 0.0, -1.0], (gx.size, 1)))
    return np.where(np.isfinite(t), top - t, np.nan).reshape(len(ys), len(xs))


def height_map(scene, cell_m: float = 2.0):
    """(heights (rows, cols) north-up with NaN where empty, (xmin, xmax, ymin, ymax)) for matplotlib's imshow;
    ``scene`` is a Scene or a TiledScene."""
    xs, ys, extent = _grid(scene.bounds_xy, cell_m)
    top = float(scene.bounds[1, 2]) + 10.0
    if not hasattr(scene, "tiles"):
        return _cast_down(scene, xs, ys, top), extent
    h = np.full((len(ys), len(xs)), np.nan)
    for t in scene.tiles:
        b = t["bounds_local_m"]
        ix = np.flatnonzero((xs >= b[0][0]) & (xs <= b[1][0]))
        iy = np.flatnonzero((ys >= b[0][1]) & (ys <= b[1][1]))
        if len(ix) and len(iy):
            sub = _cast_down(scene.tile_scene(t), xs[ix], ys[iy], top)
            h[np.ix_(iy, ix)] = np.fmax(h[np.ix_(iy, ix)], sub)
    return h, extent
