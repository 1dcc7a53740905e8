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


def read_masked(ds, indexes) -> np.ma.MaskedArray:
    """Bands ``indexes`` as a masked array: GDAL's mask (the nodata value, an internal or sidecar mask, a Byte
    or UInt16 alpha band), and a zero alpha of an alpha band GDAL does not take as a mask (a float one)."""
    a = ds.read(indexes, masked=True)
    alpha = [i + 1 for i, c in enumerate(ds.colorinterp) if c.name == "alpha" and i + 1 not in indexes]
    if alpha:
        clear = ds.read(alpha[0]) == 0
        a.mask = np.ma.getmaskarray(a) | clear[None]
    return a


def ortho_to_rgb8(bands: np.ma.MaskedArray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB and the (H, W) void mask (any band masked) of a masked (3, H, W) read; wider
    types scaled by :data:`ORTHO_PERCENTILE` of the valid values, voids painted :data:`VOID_RGB`."""
    data = np.moveaxis(np.ma.getdata(bands), 0, -1)
    void = np.moveaxis(np.ma.getmaskarray(bands), 0, -1).any(axis=-1)
    if data.dtype != np.uint8:
        vals = data[~void].astype(np.float64)
        vals = vals[np.isfinite(vals)]
        top = float(np.percentile(vals, ORTHO_PERCENTILE)) if vals.size else 1.0
        scaled = np.nan_to_num(data.astype(np.float64), nan=0.0) * (255.0 / max(top, 1e-12))
        data = np.clip(np.rint(scaled), 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(data)
    img[void] = VOID_RGB
    return img, void


def load_dsm(dsm_path, ortho_path=None, origin=None) -> Scene:
    dsm_path = Path(dsm_path)
    with _open(dsm_path) as ds:
        T = _georef(ds, dsm_path)
        z = read_masked(ds, [1])[0]
        z = np.ma.filled(z.astype(np.float64), np.nan)
        crs = ds.crs.to_string()
    H, W = z.shape
    if H < 2 or W < 2:
        raise WhugenError(f"{dsm_path}: a DSM needs at least 2 x 2 pixels")
    valid = np.isfinite(z)
    if not valid.any():
        raise WhugenError(f"{dsm_path}: every DSM pixel is nodata")
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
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
        origin = np.array([np.round(V[:, 0].mean()), np.round(V[:, 1].mean()), np.floor(V[:, 2].min())])
    origin = np.asarray(origin, np.float64)
    if ortho_path is not None:
        ortho_path = Path(ortho_path)
        with _open(ortho_path) as o:
            To = _georef(o, ortho_path)
            if o.crs is not None and o.crs.to_string() != crs:
                raise WhugenError(f"{ortho_path}: CRS {o.crs.to_string()} differs from the DSM's {crs}")
            if o.count < 3:
                raise WhugenError(f"{ortho_path}: the orthophoto needs 3 bands (RGB), has {o.count}")
            bands = read_masked(o, [1, 2, 3])
        img, void = ortho_to_rgb8(bands)
        if void.all():
            raise WhugenError(f"{ortho_path}: every orthophoto pixel is masked (nodata)")
        oh, ow = img.shape[:2]
        # the vertex's position in ortho pixels (corner-based), over the image size: texel centres at (i+.5)/n
        u = (V[:, 0] - To.c) / To.a / ow
        v = (V[:, 1] - To.f) / To.e / oh
        atlas, UV = img, np.column_stack([u, v])
    else:
        atlas, UV = np.full((4, 4, 3), 180, np.uint8), np.zeros((len(V), 2))
    mats = np.array([[0, 0, atlas.shape[1], atlas.shape[0], 0, 0]], np.int32)
    meta = {"generator": "whugen.scene.dsm", "sources": [str(dsm_path)] + ([str(ortho_path)] if ortho_path else []),
            "crs": crs, "origin": origin.tolist(), "dsm_pixel_m": [abs(T.a), abs(T.e)]}
    return Scene((V - origin).astype(np.float32), F, UV, np.zeros(len(F), np.int32),
                 np.full((len(F), 3), 128, np.uint8), atlas, mats, meta)
