"""DSM + orthophoto rasters (GeoTIFF, through rasterio, an optional extra) -> a 2.5D textured Scene.

Every DSM pixel centre becomes a vertex at its height; every square of four valid neighbouring centres
becomes two triangles, so void pixels leave holes rather than spikes. Voids are what GDAL's mask says
(rasterio's masked read): the nodata value, an internal or sidecar mask, an alpha band, and NaN.
The orthophoto textures the surface: a vertex at world (x, y) samples the orthophoto at its own pixel
coordinates (from the ortho's geotransform), so the two rasters may differ in resolution and extent.
Coordinates stay float64 until recentred on ``origin`` (default: the DSM's centre, rounded). The
orthophoto's own voids (its mask) are painted neutral grey, and a 16-bit (or float) orthophoto is scaled to
8 bits by the 99.5th percentile of its valid values (one scale for the three bands), so a few saturated
pixels do not darken the rest.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import WhugenError
from .core import Scene


def _open(path: Path):
    try:
        import rasterio
    except ImportError:
        raise WhugenError("DSM import needs rasterio: pip install 'whugen[raster]'") from None
    try:
        return rasterio.open(path)
    except Exception as e:  # noqa: BLE001 - rasterio raises its own error types
        raise WhugenError(f"{path}: cannot read raster: {str(e).splitlines()[0]}") from None


def _georef(ds, path: Path):
    if ds.crs is None or ds.transform.is_identity:
        raise WhugenError(f"{path}: the raster has no georeferencing (CRS and geotransform)")
    if ds.transform.b != 0 or ds.transform.d != 0:
        raise WhugenError(f"{path}: rotated rasters are not supported")
    return ds.transform


#: a wider-than-8-bit orthophoto maps this percentile of its valid values to 255
ORTHO_PERCENTILE = 99.5
#: the colour of the orthophoto's voids
VOID_RGB = (128, 128, 128)


def read_masked(ds, indexes, window=None, out_shape=None) -> np.ma.MaskedArray:
    """Bands ``indexes`` as a masked array (of ``window``, resampled to ``out_shape`` by nearest when given):
    GDAL's mask (the nodata value, an internal or sidecar mask, a Byte or UInt16 alpha band), and a zero
    alpha of an alpha band GDAL does not take as a mask (a float one)."""
    kw = {"window": window}
    if out_shape is not None:
        kw["out_shape"] = (len(indexes),) + tuple(out_shape)
    a = ds.read(indexes, masked=True, **kw)
    alpha = [i + 1 for i, c in enumerate(ds.colorinterp) if c.name == "alpha" and i + 1 not in indexes]
    if alpha:
        if out_shape is not None:
            kw["out_shape"] = tuple(out_shape)
        clear = ds.read(alpha[0], **kw) == 0
        a.mask = np.ma.getmaskarray(a) | clear[None]
    return a


#: the orthophoto's scale for wider types is found on a nearest-neighbour overview of at most this many
#: pixels a side (the whole image when smaller), so it is one value for every window of it
SCALE_OVERVIEW_PX = 4096


def _rgb_and_void(bands: np.ma.MaskedArray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) data and (H, W) void mask (any band masked) of a masked (3, H, W) read."""
    return (np.moveaxis(np.ma.getdata(bands), 0, -1),
            np.moveaxis(np.ma.getmaskarray(bands), 0, -1).any(axis=-1))


def _scale_of(data: np.ndarray, void: np.ndarray) -> float:
    """255 / the :data:`ORTHO_PERCENTILE` of the finite values outside ``void``."""
    vals = data[~void].astype(np.float64)
    vals = vals[np.isfinite(vals)]
    top = float(np.percentile(vals, ORTHO_PERCENTILE)) if vals.size else 1.0
    return 255.0 / max(top, 1e-12)


def ortho_scale(ds) -> float | None:
    """255 / the :data:`ORTHO_PERCENTILE` of an orthophoto's valid values, or None for an 8-bit one."""
    if all(dt == "uint8" for dt in ds.dtypes[:3]):
        return None
    f = max(1, -(-max(ds.height, ds.width) // SCALE_OVERVIEW_PX))
    bands = read_masked(ds, [1, 2, 3], out_shape=(max(1, ds.height // f), max(1, ds.width // f)) if f > 1 else None)
    return _scale_of(*_rgb_and_void(bands))


def ortho_to_rgb8(bands: np.ma.MaskedArray, scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB and the (H, W) void mask (any band masked) of a masked (3, H, W) read; wider
    types scaled by ``scale`` (default: 255 over :data:`ORTHO_PERCENTILE` of these valid values), voids
    painted :data:`VOID_RGB`."""
    data, void = _rgb_and_void(bands)
    if data.dtype != np.uint8:
        if scale is None:
            scale = _scale_of(data, void)
        scaled = np.nan_to_num(data.astype(np.float64), nan=0.0) * scale
        data = np.clip(np.rint(scaled), 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(data)
    img[void] = VOID_RGB
    return img, void


#: DSM cells per side of the window one import task reads
WINDOW_PX = 2048


def dsm_windows(dsm_path) -> list[tuple[int, int, int, int]]:
    """(row0, col0, rows, cols) windows covering a DSM, each overlapping the next by one row or column so
    that every square of four neighbouring cell centres belongs to exactly one window."""
    dsm_path = Path(dsm_path)
    with _open(dsm_path) as ds:
        _georef(ds, dsm_path)
        H, W = ds.height, ds.width
    if H < 2 or W < 2:
        raise WhugenError(f"{dsm_path}: a DSM needs at least 2 x 2 pixels")
    return [(r, c, min(WINDOW_PX + 1, H - r), min(WINDOW_PX + 1, W - c))
            for r in range(0, H - 1, WINDOW_PX) for c in range(0, W - 1, WINDOW_PX)]


def check_ortho(ortho_path, crs: str) -> None:
    """One-line errors for an orthophoto that cannot texture a DSM of ``crs``."""
    ortho_path = Path(ortho_path)
    with _open(ortho_path) as o:
        _georef(o, ortho_path)
        if o.crs is not None and o.crs.to_string() != crs:
            raise WhugenError(f"{ortho_path}: CRS {o.crs.to_string()} differs from the DSM's {crs}")
        if o.count < 3:
            raise WhugenError(f"{ortho_path}: the orthophoto needs 3 bands (RGB), has {o.count}")


def dsm_crs(dsm_path) -> str:
    dsm_path = Path(dsm_path)
    with _open(dsm_path) as ds:
        _georef(ds, dsm_path)
        return ds.crs.to_string()


def load_dsm(dsm_path, ortho_path=None, origin=None, window=None, scale: float | None = None) -> Scene:
    """The DSM (or its ``window`` (row0, col0, rows, cols)) as a Scene textured by the orthophoto (the part of
    it under the window, read by a window too); ``scale``: the orthophoto's 8-bit scale (default: its own,
    :func:`ortho_scale`). An empty window gives a scene without faces."""
    from rasterio.windows import Window
    dsm_path = Path(dsm_path)
    with _open(dsm_path) as ds:
        T = _georef(ds, dsm_path)
        win = None if window is None else Window(window[1], window[0], window[3], window[2])
        z = read_masked(ds, [1], window=win)[0]
        z = np.ma.filled(z.astype(np.float64), np.nan)
        crs = ds.crs.to_string()
    r0, c0 = (0, 0) if window is None else window[:2]
    H, W = z.shape
    if H < 2 or W < 2:
        raise WhugenError(f"{dsm_path}: a DSM needs at least 2 x 2 pixels")
    valid = np.isfinite(z)
    if window is None and not valid.any():
        raise WhugenError(f"{dsm_path}: every DSM pixel is nodata")
    cols, rows = np.meshgrid(c0 + np.arange(W) + 0.5, r0 + np.arange(H) + 0.5)
    X = T.c + T.a * cols
    Y = T.f + T.e * rows
    # cells of four valid centres
    q = valid[:-1, :-1] & valid[:-1, 1:] & valid[1:, :-1] & valid[1:, 1:]
    r, c = np.nonzero(q)
    idx = lambda rr, cc: rr * W + cc  # noqa: E731
    a, b, cc_, d = idx(r, c), idx(r, c + 1), idx(r + 1, c + 1), idx(r + 1, c)
    F = np.concatenate([np.stack([a, b, cc_], 1), np.stack([a, cc_, d], 1)])
    used = np.unique(F)
    remap = np.full(H * W, -1, np.int64)
    remap[used] = np.arange(len(used))
    F = remap[F]
    V = np.column_stack([X.ravel()[used], Y.ravel()[used], z.ravel()[used]])
    if origin is None:
        origin = (np.array([np.round(V[:, 0].mean()), np.round(V[:, 1].mean()), np.floor(V[:, 2].min())])
                  if len(V) else np.array([T.c, T.f, 0.0]))
    origin = np.asarray(origin, np.float64)
    if ortho_path is not None and len(V):
        ortho_path = Path(ortho_path)
        check_ortho(ortho_path, crs)
        with _open(ortho_path) as o:
            To = o.transform
            # the vertices' positions in ortho pixels (corner-based), and the window of them (+1 px)
            px = (V[:, 0] - To.c) / To.a
            py = (V[:, 1] - To.f) / To.e
            ox0 = int(np.clip(np.floor(px.min()) - 1, 0, o.width - 1))
            ox1 = int(np.clip(np.ceil(px.max()) + 1, ox0 + 1, o.width))
            oy0 = int(np.clip(np.floor(py.min()) - 1, 0, o.height - 1))
            oy1 = int(np.clip(np.ceil(py.max()) + 1, oy0 + 1, o.height))
            if scale is None:
                scale = ortho_scale(o)
            bands = read_masked(o, [1, 2, 3], window=Window(ox0, oy0, ox1 - ox0, oy1 - oy0))
        img, void = ortho_to_rgb8(bands, scale)
        if window is None and void.all():
            raise WhugenError(f"{ortho_path}: every orthophoto pixel is masked (nodata)")
        oh, ow = img.shape[:2]
        # texel centres at (i + 0.5) / n of the window
        atlas, UV = img, np.column_stack([(px - ox0) / ow, (py - oy0) / oh])
    else:
        atlas, UV = np.full((4, 4, 3), 180, np.uint8), np.zeros((len(V), 2))
    mats = np.array([[0, 0, atlas.shape[1], atlas.shape[0], 0, 0]], np.int32)
    meta = {"generator": "whugen.scene.dsm", "sources": [str(dsm_path)] + ([str(ortho_path)] if ortho_path else []),
            "crs": crs, "origin": origin.tolist(), "dsm_pixel_m": [abs(T.a), abs(T.e)]}
    return Scene((V - origin).astype(np.float32), F.reshape(-1, 3), UV, np.zeros(len(F), np.int32),
                 np.full((len(F), 3), 128, np.uint8), atlas, mats, meta)
