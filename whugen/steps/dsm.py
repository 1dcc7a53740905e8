"""``whugen dsm``: the scene's DSM (the highest surface of every cell) and its true orthophoto, as GeoTIFFs.

Each cell's value is the height of the first surface a vertical ray meets at the cell's centre, coming down
from above the scene (Embree, :class:`whugen.render.raycast.RayCaster`), so it is the highest surface there;
the orthophoto is that surface's colour, shaded as every renderer shades it. Cells where nothing is are
nodata (``NODATA_M`` in the DSM; alpha 0 in the orthophoto's RGBA).

The rasters are in the scene's CRS: a cell's world coordinate is its local coordinate plus the scene's
``origin``, north up, cell (0, 0) at the top-left of the area (``--area`` in scene metres, a flight plan's
ground footprint, or the scene's bounds), snapped to whole cells. They are written in blocks of
``BLOCK_PX`` x ``BLOCK_PX`` cells (memory follows one block and the store tiles under it), as tiled,
DEFLATE-compressed (BigTIFF when needed) GeoTIFFs, under a temporary name renamed into place when complete.
A finished raster remembers its settings (GeoTIFF tags): the same command again does nothing, a different one
is refused unless ``overwrite``.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import threading
from dataclasses import MISSING, dataclass
from pathlib import Path

import numpy as np

from .. import WhugenError, __version__
from ..formats.atomic import ensure_writable_dir, sweep_dead_temporaries_of, temp_name as tmp_name
from ..parallel import ordered_map
from ..settings import Area, Flag, Num, check_fields, setting

#: the DSM's nodata value (metres): far below any surface
NODATA_M = -9999.0
#: cells per block side (one block of rays and colours in memory at a time)
BLOCK_PX = 1024
#: threads casting blocks side by side (the kernels release the GIL; BVHs are built one at a time, and at
#: most MAX_LIVE_CASTERS of them are kept: over the WHU-sized store's 1,695 tiles a process holding a
#: thousand Embree scenes crashed). GDAL's own compression threads (NUM_THREADS) are not used.
BLOCK_THREADS = 2
#: GeoTIFF internal tile side
TIFF_TILE_PX = 512
#: no raster side may exceed this many cells (GeoTIFF allows 2^32 - 1; this keeps a typo from asking for one)
MAX_SIDE_PX = 1 << 20
#: a GSD range that can mean something for a city model (metres)
GSD_RANGE_M = (0.001, 1000.0)


@dataclass
class DsmSettings:
    gsd_m: float = setting(MISSING, Num(*GSD_RANGE_M, noun="a number of metres"), "--gsd")
    #: (xmin, ymin, xmax, ymax) in scene metres, or None for the scene's bounds
    area_xy: tuple[float, float, float, float] | None = setting(None, Area(none=True), "--area")
    ortho: bool = setting(False, Flag(), "--ortho")

    def validate(self) -> None:
        check_fields(self)
        if self.area_xy is not None:
            self.area_xy = tuple(float(v) for v in self.area_xy)


def plan_area(plan) -> tuple[float, float, float, float]:
    """The XY bounds of a flight plan's image footprints on its ground plane (scene metres)."""
    pts = np.concatenate([plan.camera(im).footprint(plan.ground_z_m)[:, :2] for im in plan.images])
    return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))


def grid_of(area_xy, gsd_m) -> tuple[float, float, int, int]:
    """(x0, y1, cols, rows): the top-left corner and size of the cell grid covering ``area_xy`` (corner snapped
    down/up to whole cells of the GSD, so two rasters of one GSD share their cell edges)."""
    xmin, ymin, xmax, ymax = area_xy
    x0 = np.floor(xmin / gsd_m) * gsd_m
    y1 = np.ceil(ymax / gsd_m) * gsd_m
    cols = int(np.ceil((xmax - x0) / gsd_m - 1e-9))
    rows = int(np.ceil((y1 - ymin) / gsd_m - 1e-9))
    return float(x0), float(y1), max(cols, 1), max(rows, 1)


def _check_size(out: Path, cols: int, rows: int, ortho: bool, gsd_m: float) -> None:
    if cols > MAX_SIDE_PX or rows > MAX_SIDE_PX:
        raise WhugenError(f"--gsd {gsd_m:g} m makes a {cols:,} x {rows:,} cell raster: more than {MAX_SIDE_PX:,} "
                          "cells a side; choose a larger GSD or a smaller --area")
    need = cols * rows * (4 + (4 if ortho else 0))
    free = shutil.disk_usage(out.parent).free
    if need > free:         # uncompressed size: a bound, DEFLATE usually does better
        raise WhugenError(f"--gsd {gsd_m:g} m makes a {cols:,} x {rows:,} cell raster of up to {need / 2**30:.1f} "
                          f"GiB; {out.parent} has {free / 2**30:.1f} GiB free")


def _profile(cols, rows, count, dtype, crs, transform, nodata=None) -> dict:
    p = {"driver": "GTiff", "width": cols, "height": rows, "count": count, "dtype": dtype, "crs": crs,
         "transform": transform, "tiled": True, "blockxsize": min(TIFF_TILE_PX, _pow2_at_least(cols)),
         "blockysize": min(TIFF_TILE_PX, _pow2_at_least(rows)), "compress": "deflate", "BIGTIFF": "IF_SAFER"}
    if nodata is not None:
        p["nodata"] = nodata
    if count == 4:
        p["photometric"] = "RGB"
        p["alpha"] = "YES"
    return p


def _pow2_at_least(n) -> int:
    return max(16, 1 << (int(n) - 1).bit_length())


#: the tile cache of a store and the ray casters built on its tiles are shared by the block threads
_LOAD_LOCK = threading.Lock()


def _tiles_over(scene, x0, x1, y0, y1):
    """(scene, its ray caster) to cast against for cells in [x0, x1] x [y0, y1] (local metres)."""
    from ..render.raycast import RayCaster
    with _LOAD_LOCK:
        if not hasattr(scene, "tiles"):
            return [(scene, RayCaster(scene))] if len(scene.faces) else []
        out = []
        for t in scene.tiles:
            (bx0, by0, _), (bx1, by1, _) = t["bounds_local_m"]
            if bx0 <= x1 and bx1 >= x0 and by0 <= y1 and by1 >= y0:
                sc = scene.tile_scene(t)
                if len(sc.faces):
                    out.append((sc, RayCaster(sc)))
        return out


def cast_block(scene, xs, ys, top_z, ortho: bool):
    """(height (rows, cols) float32 with NaN where nothing, rgb (rows, cols, 3) uint8 or None) of the cells
    centred at xs (columns) x ys (rows), the highest surface of all the scene (or store tiles) under them."""
    from ..render.raycast import shade_hits
    from ..render.shading import vertex_gain
    gx, gy = np.meshgrid(xs, ys)
    n = gx.size
    org = np.column_stack([gx.ravel(), gy.ravel(), np.full(n, top_z)])
    down = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
    h = np.full(n, np.nan)
    rgb = np.zeros((n, 3), np.uint8) if ortho else None
    for sc, rc in _tiles_over(scene, xs[0], xs[-1], ys[-1], ys[0]):
        t, bary, prim = rc.cast_prims(org, down)
        z = np.where(prim >= 0, top_z - t, np.nan)
        better = np.isfinite(z) & ~(z <= h)          # higher than what other tiles gave (NaN: nothing yet)
        if not better.any():
            continue
        h[better] = z[better]
        if ortho:
            idx = np.flatnonzero(better)
            col = np.empty((len(idx), 3), np.uint8)
            shade_hits(prim[idx], bary[idx], vertex_gain(sc), sc.faces, sc.uvs, sc.face_material, sc.face_tint,
                       sc.atlas, sc.materials, np.zeros(3, np.uint8), col)
            rgb[idx] = col
    shape = (len(ys), len(xs))
    return h.reshape(shape).astype(np.float32), (rgb.reshape(shape + (3,)) if ortho else None)


def make_dsm(scene, out, settings: DsmSettings, ortho_out=None, *, scene_id: str = "", overwrite: bool = False,
             progress=None) -> dict:
    """Write the DSM (and, with ``ortho_out``, the true orthophoto) of ``scene`` (a Scene or TiledScene);
    returns a summary (size, transform, valid share, paths). ``progress(desc, done, total, unit)``."""
    import rasterio
    from affine import Affine

    settings.ortho = ortho_out is not None
    settings.validate()
    out = Path(out)
    ortho_out = Path(ortho_out) if ortho_out is not None else None
    for p in (out, ortho_out):
        if p is not None:
            if p.suffix.lower() not in (".tif", ".tiff"):
                raise WhugenError(f"{p}: a DSM or orthophoto is a GeoTIFF (.tif)")
            ensure_writable_dir(p.parent)
    if ortho_out is not None and ortho_out.resolve() == out.resolve():
        raise WhugenError(f"{out}: the DSM and the orthophoto need two files")
    area = settings.area_xy or tuple(float(v) for v in scene.bounds_xy)
    x0, y1, cols, rows = grid_of(area, settings.gsd_m)
    _check_size(out, cols, rows, settings.ortho, settings.gsd_m)
    origin = np.asarray(scene.meta.get("origin", [0.0, 0.0, 0.0]), np.float64)
    crs = scene.meta.get("crs")
    record = {"whugen_version": __version__, "scene": scene_id,       # what the cells' values depend on
              "settings": {"gsd_m": settings.gsd_m, "area_xy": list(area)}}
    done = _finished(out, record, overwrite) and (ortho_out is None or _finished(ortho_out, record, overwrite))
    summary = {"dsm": str(out), "ortho": str(ortho_out) if ortho_out else None, "cols": cols, "rows": rows,
               "gsd_m": settings.gsd_m, "x0_world": x0 + origin[0], "y1_world": y1 + origin[1], "crs": crs}
    if done:
        summary["up_to_date"] = True
        return summary
    transform = Affine(settings.gsd_m, 0.0, x0 + origin[0], 0.0, -settings.gsd_m, y1 + origin[1])
    top = float(scene.bounds[1, 2]) + 10.0
    z0 = float(origin[2])
    g = settings.gsd_m
    for p in (out, ortho_out):           # what a killed run left
        if p is not None:
            sweep_dead_temporaries_of(p)
    tmp_d, tmp_o = tmp_name(out), tmp_name(ortho_out) if ortho_out else None
    blocks = [(r, c) for r in range(0, rows, BLOCK_PX) for c in range(0, cols, BLOCK_PX)]
    valid = 0
    tags = {"WHUGEN": json.dumps(record, sort_keys=True)}
    try:
        with rasterio.open(tmp_d, "w", **_profile(cols, rows, 1, "float32", crs, transform, NODATA_M)) as dd, \
                (rasterio.open(tmp_o, "w", **_profile(cols, rows, 4, "uint8", crs, transform))
                 if ortho_out else contextlib.nullcontext()) as do:
            dd.update_tags(**tags)
            if ortho_out:
                do.update_tags(**tags)
            def block(rc):
                r, c = rc
                nr, nc = min(BLOCK_PX, rows - r), min(BLOCK_PX, cols - c)
                xs = x0 + (c + np.arange(nc) + 0.5) * g
                ys = y1 - (r + np.arange(nr) + 0.5) * g
                return (r, c, nr, nc) + cast_block(scene, xs, ys, top, settings.ortho)

            for k, (r, c, nr, nc, h, rgb) in enumerate(ordered_map(block, blocks, BLOCK_THREADS)):
                ok = np.isfinite(h)
                valid += int(ok.sum())
                win = rasterio.windows.Window(c, r, nc, nr)
                dd.write(np.where(ok, h + np.float32(z0), np.float32(NODATA_M)).astype(np.float32), 1, window=win)
                if ortho_out:
                    rgba = np.concatenate([rgb, np.where(ok, 255, 0).astype(np.uint8)[..., None]], axis=2)
                    do.write(np.moveaxis(rgba, 2, 0), window=win)
                if progress:
                    progress("dsm", k + 1, len(blocks), "block")
        for t in (tmp_d, tmp_o):
            if t is not None:
                with open(t, "rb") as f:
                    os.fsync(f.fileno())
        os.replace(tmp_d, out)
        if tmp_o is not None:
            os.replace(tmp_o, ortho_out)
    finally:
        for t in (tmp_d, tmp_o):
            if t is not None and os.path.exists(t):
                os.unlink(t)
    summary["valid_share"] = valid / (cols * rows)
    return summary


def _finished(path: Path, record: dict, overwrite: bool) -> bool:
    """True when ``path`` is a raster this step finished with the same settings; a one-line refusal when it
    was made with others (or is not ours) and ``overwrite`` is off."""
    if overwrite or not path.exists():
        return False
    import rasterio
    try:
        with rasterio.open(path) as ds:
            old = ds.tags().get("WHUGEN")
    except rasterio.errors.RasterioError:
        old = None
    if old is None:
        raise WhugenError(f"{path}: exists and was not written by whugen dsm; choose another name or --overwrite")
    old = json.loads(old)
    if old.get("settings") != record["settings"] or old.get("scene") != record["scene"]:
        raise WhugenError(f"{path}: was made with other settings or another scene ({json.dumps(old.get('settings'))}); "
                          "use --overwrite to make it again")
    return True
