"""`whugen sample`: the scene sampled into the paper's 3D grid of coloured points (a step of its own).

Sampling (``sample_scene``): the points are the surface's crossings with the grid lines of spacing s along
X, Y and Z: the lines parallel to Z through (i s, j s), parallel to Y through (i s, k s) and parallel to X
through (j s, k s). Finding the crossings of one family is rasterising every triangle, projected along the
lines, onto the integer lattice, with exactly antisymmetric edge functions and a top-left rule, so a lattice
line through a shared edge yields one point, never two or none. Roofs are sampled by the Z lines, façades
by the X or Y lines, sloped surfaces by several families: every surface gets points at most s apart in its
plane. Each point takes the texture colour at its place (the renderers' own shading function).

Points are written per scene tile (square cells of ``tile_m`` of the XY plane, by triangle centroid), so
memory follows one tile, not the scene: ``POINTS/points.json`` and ``POINTS/tiles/<tx>_<ty>.xyz.npy``
(float32 local metres) + ``.rgb.npy`` (uint8) + ``.nrm.npy`` (the surface normal, int8 x 127), or ``.las``
with ``--format las`` (laspy; no normals).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numba as nb
import numpy as np

from .. import WhugenError
from ..formats.atomic import atomic_write_text
from ..formats.points import POINT_FORMATS, require_open3d, tile_file, write_tile
from ..render.raster import _ccw, _inside
from ..render.shading import shade, vertex_gain

#: refuse to sample when one scene tile would need more than this many bytes of points in memory
TILE_BYTES_MAX = 3 * 1024 ** 3
#: bytes a point takes while its tile is sampled: float64 position and barycentrics, int64 face, colour,
#: normal, and the float32 copy written to disk
BYTES_PER_POINT = 24 + 24 + 8 + 3 + 3 + 12
#: bytes a point takes in a .npy tile on disk: float32 position, uint8 colour, int8 normal
DISK_BYTES_PER_POINT = 12 + 3 + 3


@nb.njit(cache=True)
def _lattice_pass(vertices, faces, face_ids, axis, inv_s, count_only, out_xyz, out_bary, out_face, start):
    """Crossings of the grid lines parallel to ``axis`` with the triangles ``face_ids``.

    The triangle is projected onto the two other axes (p, q) in lattice units; the lattice points (i, j)
    inside it, by the rasteriser's exact edge test, are the crossings. Returns the count (and, unless
    count_only, writes the points from index ``start``).
    """
    pa = 1 if axis == 0 else 0
    qa = 1 if axis == 2 else 2
    n = start
    for f in face_ids:
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        ax = np.float64(vertices[i0, pa]) * inv_s
        ay = np.float64(vertices[i0, qa]) * inv_s
        bx = np.float64(vertices[i1, pa]) * inv_s
        by = np.float64(vertices[i1, qa]) * inv_s
        cx = np.float64(vertices[i2, pa]) * inv_s
        cy = np.float64(vertices[i2, qa]) * inv_s
        swapped, bx, by, cx, cy, area2, tl12, tl20, tl01 = _ccw(ax, ay, bx, by, cx, cy)
        if area2 == 0.0:
            continue
        x0 = np.int64(np.ceil(min(ax, bx, cx)))
        x1 = np.int64(np.floor(max(ax, bx, cx)))
        y0 = np.int64(np.ceil(min(ay, by, cy)))
        y1 = np.int64(np.floor(max(ay, by, cy)))
        inv_area = 1.0 / area2
        for jy in range(y0, y1 + 1):
            fy = np.float64(jy)
            for jx in range(x0, x1 + 1):
                fx = np.float64(jx)
                ok, e0, e1, e2 = _inside(ax, ay, bx, by, cx, cy, tl12, tl20, tl01, fx, fy)
                if not ok:
                    continue
                if not count_only:
                    w0 = e0 * inv_area
                    w1 = e1 * inv_area
                    w2 = e2 * inv_area
                    if swapped:
                        w1, w2 = w2, w1
                    for k in range(3):
                        if k == axis:
                            out_xyz[n, k] = (w0 * vertices[i0, k] + w1 * vertices[i1, k] + w2 * vertices[i2, k])
                        elif k == pa:
                            out_xyz[n, k] = fx / inv_s
                        else:
                            out_xyz[n, k] = fy / inv_s
                    out_bary[n, 0] = w0
                    out_bary[n, 1] = w1
                    out_bary[n, 2] = w2
                    out_face[n] = f
                n += 1
    return n - start


@nb.njit(parallel=True, cache=True)
def _shade_points(face, bary, vgain, faces, uvs, face_material, face_tint, atlas, materials, rgb):
    for i in nb.prange(face.shape[0]):
        shade(face[i], bary[i, 0], bary[i, 1], bary[i, 2], vgain, faces, uvs, face_material, face_tint, atlas,
              materials, rgb, i)


def face_normals_i8(scene, face) -> np.ndarray:
    """Unit normals of the faces, as int8 x 127."""
    v = scene.vertices.astype(np.float64)
    f = scene.faces[face]
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return np.round(n * 127).astype(np.int8)


def sample_faces(scene, face_ids, spacing_m: float):
    """(xyz float64 (N, 3), rgb uint8 (N, 3), normal int8 (N, 3)) of the grid crossings of the faces."""
    face_ids = np.ascontiguousarray(face_ids, np.int64)
    inv = 1.0 / spacing_m
    dummy3 = np.empty((0, 3))
    dummy1 = np.empty(0, np.int64)
    counts = [_lattice_pass(scene.vertices, scene.faces, face_ids, a, inv, True, dummy3, dummy3, dummy1, 0)
              for a in range(3)]
    n = sum(counts)
    xyz = np.empty((n, 3))
    bary = np.empty((n, 3))
    face = np.empty(n, np.int64)
    start = 0
    for a in range(3):
        start += _lattice_pass(scene.vertices, scene.faces, face_ids, a, inv, False, xyz, bary, face, start)
    rgb = np.empty((n, 3), np.uint8)
    if n:
        _shade_points(face, bary, vertex_gain(scene), scene.faces, scene.uvs, scene.face_material, scene.face_tint,
                      scene.atlas, scene.materials, rgb)
    return xyz, rgb, face_normals_i8(scene, face)


def _face_tiles(scene, tile_m):
    v = scene.vertices
    cen = (v[scene.faces[:, 0], :2].astype(np.float64) + v[scene.faces[:, 1], :2] + v[scene.faces[:, 2], :2]) / 3
    b = scene.bounds
    tx = np.floor((cen[:, 0] - b[0, 0]) / tile_m).astype(np.int64)
    ty = np.floor((cen[:, 1] - b[0, 1]) / tile_m).astype(np.int64)
    return tx, ty


def estimate_points(scene, spacing_m: float, tile_m: float):
    """Expected crossings per scene tile: sum over faces of |n_x| + |n_y| + |n_z| times area / s^2."""
    v = scene.vertices.astype(np.float64)
    f = scene.faces
    nrm = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]) / 2.0       # |nrm| = area
    per_face = np.abs(nrm).sum(axis=1) / spacing_m ** 2
    tx, ty = _face_tiles(scene, tile_m)
    keys = tx * 100003 + ty
    uniq, inv = np.unique(keys, return_inverse=True)
    est = np.bincount(inv, weights=per_face)
    return {(int(k // 100003), int(k % 100003)): float(e) for k, e in zip(uniq, est)}, float(per_face.sum())


def check_spacing(scene, spacing_m: float, tile_m: float):
    if not (spacing_m > 0) or not math.isfinite(spacing_m):
        raise WhugenError(f"point spacing must be > 0 m, got {spacing_m}")
    per_tile, total = estimate_points(scene, spacing_m, tile_m)
    worst = max(per_tile.values()) if per_tile else 0.0
    if worst * BYTES_PER_POINT > TILE_BYTES_MAX:
        raise WhugenError(f"a {spacing_m:g} m spacing gives about {total:.3g} points, {worst:.3g} in one "
                          f"{tile_m:g} m scene tile ({worst * BYTES_PER_POINT / 2 ** 30:.1f} GiB): more than a tile "
                          f"may hold ({TILE_BYTES_MAX / 2 ** 30:.0f} GiB); use a larger spacing or smaller tiles")
    return per_tile, total


def _sample_init(scene_ref, out, spacing_m, fmt):
    from ..scene.core import open_scene
    scene = scene_ref if not isinstance(scene_ref, (str, Path)) else open_scene(scene_ref)
    return {"scene": scene, "out": Path(out), "spacing_m": spacing_m, "fmt": fmt}


def _sample_tile(ctx, item):
    name, faces = item
    scene, out, fmt = ctx["scene"], ctx["out"], ctx["fmt"]
    xyz, rgb, nrm = sample_faces(scene, faces, ctx["spacing_m"])
    write_tile(out / "tiles", name, xyz, rgb, nrm, fmt, scene)
    meta = {"name": name, "points": int(len(xyz)), "file": tile_file(name, fmt),
            "bounds": (np.concatenate([xyz.min(0), xyz.max(0)]).tolist() if len(xyz) else None)}
    atomic_write_text(out / "tiles" / f"{name}.json", json.dumps(meta) + "\n")
    return meta


def sample_scene(scene, out, spacing_m: float = 0.06, tile_m: float = 100.0, fmt: str = "npy",
                 progress=None, executor=None, scene_dir=None, overwrite: bool = False) -> dict:
    """Sample the scene into per-tile point files under ``out``; resumes (finished tiles are kept). The folder
    remembers the settings and the scene (another is refused unless ``overwrite``).

    With a parallel ``executor`` (local processes or Dask), ``scene_dir`` names the scene's folder, which
    every worker loads."""
    from ..formats.atomic import step_folder
    from ..parallel import ExecutorConfig

    executor = executor or ExecutorConfig()
    executor.validate()
    if executor.parallel and scene_dir is None:
        raise WhugenError("parallel sampling needs the scene as a folder path")

    if fmt not in POINT_FORMATS:
        raise WhugenError(f"unknown point format {fmt!r} (choose {', '.join(POINT_FORMATS)})")
    if fmt in ("ply", "pcd"):
        require_open3d(fmt)
    if fmt == "las":
        try:
            import laspy  # noqa: F401
        except ImportError:
            raise WhugenError("--format las needs laspy: pip install 'whugen[las]'") from None
    if not (isinstance(tile_m, (int, float)) and math.isfinite(tile_m) and tile_m > 0):
        raise WhugenError(f"tile size must be a number > 0 m, got {tile_m}")
    per_tile, total = check_spacing(scene, spacing_m, tile_m)
    with step_folder(out, "sample", "sample", overwrite) as out:
        return _sample_locked(scene, out, spacing_m, tile_m, fmt, total, executor, scene_dir, progress, overwrite)


def _sample_locked(scene, out, spacing_m, tile_m, fmt, total, executor, scene_dir, progress, overwrite=False):
    from ..manifest import StepRecord, read_json_record, refuse_changed, step_meta
    from ..parallel import run_tasks

    doc = {"settings": {"spacing_m": spacing_m, "tile_m": tile_m, "format": fmt},
           "scene_sha256": scene.fingerprint()}
    old = None if overwrite else read_json_record(out / "sample.json", "sample")
    refuse_changed(out, old, doc, {"settings": "settings", "scene_sha256": "scene"}, "point sampling")
    atomic_write_text(out / "sample.json", json.dumps(doc, indent=1) + "\n")
    (out / "tiles").mkdir(exist_ok=True)
    tx, ty = _face_tiles(scene, tile_m)
    order = np.lexsort((tx, ty))
    keys = list(zip(tx[order].tolist(), ty[order].tolist()))
    groups = {}
    start = 0
    for i in range(1, len(keys) + 1):
        if i == len(keys) or keys[i] != keys[start]:
            groups[keys[start]] = order[start:i]
            start = i
    tiles_meta = []
    todo = []
    record = StepRecord(out, "sample", step_meta({"spacing_m": spacing_m, "tile_m": tile_m, "format": fmt},
                                                 scene.meta.get("seed")))
    if overwrite:
        record.reset()
    damaged = record.damaged()
    for key in sorted(groups):
        name = f"{key[0]:03d}_{key[1]:03d}"
        meta_file = out / "tiles" / f"{name}.json"
        if meta_file.exists() and name not in damaged and not overwrite:
            tiles_meta.append(json.loads(meta_file.read_text()))
        else:
            todo.append((name, groups[key]))
    scene_ref = str(scene_dir) if executor.parallel else scene
    try:
        for _, meta in run_tasks(_sample_tile, todo, executor=executor, init=_sample_init,
                                 init_args=(scene_ref, str(out), spacing_m, fmt), desc="sample", unit="tile",
                                 progress=progress, key=lambda it: it[0], record=record):
            tiles_meta.append(meta)
        tiles_meta.sort(key=lambda m: m["name"])
        info = {"whugen_points": 1, "spacing_m": spacing_m, "tile_m": tile_m, "format": fmt,
                "points": sum(m["points"] for m in tiles_meta), "estimated_points": total, "tiles": tiles_meta,
                "crs": scene.meta.get("crs"), "origin": scene.meta.get("origin"),
                "scene_bounds_local_m": scene.bounds.tolist()}
        atomic_write_text(out / "points.json", json.dumps(info, indent=1) + "\n")
        record.finalise()
    finally:
        record.close()
    return info


