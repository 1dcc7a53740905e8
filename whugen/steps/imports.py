"""Bringing a model in: ``whugen scene import`` streams a source into a tiled scene store.

The source is cut into *source tiles*, read one at a time, each a task of the step's executor (``--jobs``,
``--dask-local``, ``--scheduler``): an OSGB production's tile roots (``Data/Tile_X/Tile_X.osgb`` and the
finer files below it, through osgconv), the files of a mesh import (a folder of OBJ/PLY/GLB tiles is one
task per file), or windows of ``WINDOW_PX`` cells of a DSM (and the part of the orthophoto under each).
A task reads its source tile, cuts its faces into the cells of a world grid of ``tile_m`` metres
(:mod:`whugen.scene.pieces`) and writes one store piece per cell: geometry (float32, relative to the source
tile's own origin) and an atlas of only the texels those faces use, at the source resolution, no image
larger than 8192 px a side. Memory follows the largest source tile, never the production.

Resume and provenance follow the other steps (:mod:`whugen.manifest`): every finished task is journalled with
its files' SHA-256 under the source tile's name and identity (the size and modification time of its files),
so a re-run after kill -9 reads only the source tiles that are missing, damaged or changed; ``import.json``
holds the settings (a re-run with others is refused unless ``overwrite``); ``units/<tile>.json`` lists each
source tile's pieces; ``scene.json`` is written last, then ``manifest.json`` (``whugen check --manifest``).
A source tile that cannot be read (osgconv fails, crashes or times out; a broken mesh file among good ones)
is skipped with a warning naming it, and listed in scene.json's ``failed_tiles``; a re-run tries it again.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.atomic import atomic_write_text, step_folder
from ..manifest import MANIFEST, JOURNAL, StepRecord, read_json_record, refuse_changed, step_meta
from ..parallel import ExecutorConfig, TaskFailures, run_tasks

LOG = logging.getLogger("whugen.scene")
#: osgb: a ContextCapture production of OSGB tiles; objtiles: the same layout with OBJ tiles (Metashape, DJI
#: Terra, ContextCapture's OBJ export); dsm: a GeoTIFF; mesh: mesh files or folders of them
SOURCE_KINDS = ("osgb", "objtiles", "3dtiles", "dsm", "mesh")
#: the kinds that are productions: metadata.xml's SRS and SRSOrigin, Data/Tile_X/ tiles
PRODUCTIONS = ("osgb", "objtiles")
#: store cell size (metres) when ``--tile`` is not given
DEFAULT_TILE_M = 100.0
#: smaller cells would make a piece (files, an atlas) of every few faces
MIN_TILE_M = 1.0
#: what an import writes in its folder (removed by ``overwrite``)
STORE_ENTRIES = ("tiles", "units", "mesh", "atlas.png", "labels.png", "scene.json", "import.json", MANIFEST,
                 JOURNAL)


def source_kind(sources) -> str:
    """'osgb' (a folder with metadata.xml or Data/ of OSGB tiles), 'objtiles' (the same with OBJ tiles),
    'dsm' (one GeoTIFF) or 'mesh' (files or folders)."""
    sources = [Path(s) for s in sources]
    if not sources:
        raise WhugenError("no source to import")
    if len(sources) == 1:
        s = sources[0]
        if s.is_dir() and ((s / "metadata.xml").exists() or (s / "Data").is_dir()):
            from ..scene.osgb import obj_tiles
            if obj_tiles(s) and not list((s / "Data").glob("Tile_*/Tile_*.osgb")):
                return "objtiles"
            return "osgb"
        if s.suffix.lower() in (".tif", ".tiff"):
            return "dsm"
        if s.is_file() and s.suffix.lower() == ".json":
            return "3dtiles"
    return "mesh"


# ---------------------------------------------------------------------------------------------- source tiles
def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+=-]", "_", name)


def _identity(files, extra="") -> str:
    """A digest of files' names, sizes and modification times (what tells a changed source tile)."""
    h = hashlib.sha256(extra.encode())
    for f in files:
        try:
            st = os.stat(f)
            h.update(f"{Path(f).resolve()}:{st.st_size}:{st.st_mtime_ns}\n".encode())
        except OSError:
            h.update(f"{f}:missing\n".encode())
    return h.hexdigest()[:16]


def source_tiles(kind: str, sources, ortho=None, lod=None, max_error=None, region=None) -> list[dict]:
    """The tasks of an import: {key, files, window, ident} (and a 3D Tiles content's composed transform),
    in a fixed order."""
    if kind in PRODUCTIONS:         # a tile's root file; what tells it changed: everything in its folder
        from ..scene.osgb import obj_tiles, tile_roots
        return [{"key": _safe(t.parent.name), "files": [str(t)], "window": None,
                 "ident": _identity(sorted(str(p) for p in t.parent.rglob("*") if p.is_file()))}
                for t in (tile_roots if kind == "osgb" else obj_tiles)(Path(sources[0]))]
    if kind == "3dtiles":
        from ..scene.tiles3d import check_contents_required, select_contents
        contents = select_contents(sources[0], lod, max_error, region)
        check_contents_required([c["path"] for c in contents])
        return [{"key": c["key"], "files": [c["path"]], "window": None, "transform": c["transform"],
                 "ident": _identity([c["path"]], json.dumps(c["transform"]))} for c in contents]
    if kind == "dsm":
        from ..scene.dsm import dsm_windows
        files = [str(sources[0])] + ([str(ortho)] if ortho else [])
        return [{"key": f"w{r:06d}_{c:06d}", "files": files, "window": [r, c, h, w],
                 "ident": _identity(files, f"{r},{c},{h},{w}")} for r, c, h, w in dsm_windows(sources[0])]
    from ..scene.mesh import mesh_files
    files = mesh_files(sources)
    out, seen = [], set()
    for f in files:
        key = _safe(f.name)
        k, n = key, 1
        while k in seen:
            n += 1
            k = f"{key}.{n}"
        seen.add(k)
        side = [str(f)] + [str(p) for p in sorted(f.parent.glob(f.stem + ".*")) if p != f]
        out.append({"key": k, "files": [str(f)], "window": None, "ident": _identity(side)})
    return out


def _read_tile(ctx, tile) -> tuple:
    """(Scene with float32 vertices relative to the tile's origin, that origin in CRS metres (float64))."""
    from ..scene.mesh import load_meshes
    kind = ctx["kind"]
    if kind == "osgb":
        from ..scene.osgb import convert_tile
        with tempfile.TemporaryDirectory(prefix="whugen-osgb-") as tmp:
            objs = convert_tile(Path(tile["files"][0]), Path(tmp), ctx["lod"])
            sc = load_meshes(objs)
        return sc, np.asarray(ctx["srs_origin"], np.float64) + sc.meta["origin"]
    if kind == "3dtiles":
        return _read_3dtiles_content(ctx, tile)
    if kind == "objtiles":          # vertices relative to SRSOrigin, z up, metres
        sc = load_meshes([tile["files"][0]], class_table=ctx["class_table"])
        return sc, np.asarray(ctx["srs_origin"], np.float64) + sc.meta["origin"]
    if kind == "dsm":
        from ..scene.dsm import load_dsm
        sc = load_dsm(ctx["sources"][0], ctx["ortho"], window=tile["window"], scale=ctx["ortho_scale"])
        return sc, np.asarray(sc.meta["origin"], np.float64)
    sc = load_meshes([tile["files"][0]], up=ctx["up"], scale=ctx["scale"], class_table=ctx["class_table"])
    return sc, np.asarray(sc.meta["origin"], np.float64)


def _read_3dtiles_content(ctx, tile) -> tuple:
    """A 3D Tiles content in the scene's CRS: its glTF's triangles through the tile's composed transform, from
    ECEF to the CRS in float64, about their rounded centre (:func:`whugen.scene.tiles3d.scene_of`)."""
    from ..scene.mesh import MAX_COORD_M
    from ..scene.tiles3d import ecef_transformer, read_content, scene_of, to_crs
    T = np.asarray(tile["transform"], np.float64).reshape(4, 4)
    if ctx.get("ecef") and "_to_crs" not in ctx:
        ctx["_to_crs"] = ecef_transformer(ctx["srs"].wkt)
    flip = np.linalg.det(T[:3, :3]) < 0
    prims = [p._replace(V=to_crs(p.V @ T[:3, :3].T + T[:3, 3], ctx.get("_to_crs")), F=p.F[:, ::-1] if flip else p.F)
             for p in read_content(tile["files"][0])]
    allV = np.concatenate([p.V for p in prims])
    if not np.isfinite(allV).all() or np.abs(allV).max() > MAX_COORD_M:
        raise WhugenError(f"{tile['files'][0]}: its vertices reach {np.abs(allV).max():.3g} m in the scene's CRS, more "
                          f"than any coordinate system holds ({MAX_COORD_M:.0e} m): a damaged tile or transform")
    offset = np.round(allV.mean(axis=0))
    sc = scene_of([p._replace(V=p.V - offset) for p in prims], np.zeros(3),
                  {"generator": "whugen.scene.tiles3d", "sources": [tile["files"][0]]},
                  [Path(tile["files"][0]).stem], ctx["class_table"])
    return sc, offset


def _init(ctx):
    return ctx


#: quantiles of each source tile's vertex heights kept to estimate the scene's ground height
Z_QUANTILES = 101


def _import_tile(ctx, tile) -> dict:
    """Read one source tile and write its store pieces; returns (and writes) its record."""
    from ..formats.images import write_grey8_png, write_rgb_png
    from ..scene.core import _write_arrays, store_arrays
    from ..scene.pieces import split_to_cells
    out = Path(ctx["out"])
    sc, offset = _read_tile(ctx, tile)
    pieces = []
    for cell, part in split_to_cells(sc, offset, ctx["tile_m"]):
        name = f"{cell}-{tile['key']}"
        folder = out / "tiles" / name
        _write_arrays(folder, store_arrays(part))
        write_rgb_png(folder / "atlas.png", part.atlas)
        if part.label_atlas is not None:
            write_grey8_png(folder / "labels.png", part.label_atlas)
        b = part.bounds + offset
        pieces.append({"name": name, "n_faces": part.n_faces, "n_vertices": int(len(part.vertices)),
                       "bounds_world": b.tolist(), "offset_world": offset.tolist(),
                       "atlas_px": [int(part.atlas.shape[1]), int(part.atlas.shape[0])]})
    z = sc.vertices[:, 2].astype(np.float64) + offset[2]
    rec = {"tile": tile["key"], "ident": tile["ident"], "pieces": pieces, "n_faces": sc.n_faces,
           "n_vertices": int(len(sc.vertices)),
           "z_quantiles": np.quantile(z, np.linspace(0, 1, Z_QUANTILES)).tolist() if len(z) else [],
           "meta": {k: sc.meta[k] for k in ("crs", "dsm_pixel_m") if k in sc.meta}}
    (out / "units").mkdir(exist_ok=True)
    atomic_write_text(out / "units" / f"{tile['key']}.json", json.dumps(rec, indent=1, sort_keys=True) + "\n")
    return rec


def _box_of(value, what: str) -> tuple:
    try:
        box = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise WhugenError(f"{what} must be four numbers, got {value!r}") from None
    if len(box) != 4 or not all(math.isfinite(v) for v in box) or not (box[0] < box[2] and box[1] < box[3]):
        raise WhugenError(f"{what} must be four finite numbers with min < max, got {', '.join(map(str, value))}")
    return box


def _region_of(ctx, region, region_lonlat, plan, origin, margin_m):
    """The :class:`whugen.scene.tiles3d.Region` of a tileset import, in the scene's CRS."""
    from pyproj import CRS, Transformer

    from ..scene.tiles3d import Region, ecef_transformer
    target = CRS.from_wkt(ctx["srs"].wkt)
    if margin_m is not None and not (math.isfinite(margin_m) and 0 <= margin_m <= 1e6):
        raise WhugenError(f"--margin must be 0 to 1e6 metres, got {margin_m}")
    if plan is not None:
        from .dsm import plan_area
        x0, y0, x1, y1 = plan_area(plan)
        box = (x0 + origin[0], y0 + origin[1], x1 + origin[0], y1 + origin[1])
        margin = 50.0 if margin_m is None else margin_m
    elif region_lonlat is not None:
        w, s_, e, n = _box_of(region_lonlat, "--region-lonlat")
        if not (-180 <= w and e <= 180 and -90 <= s_ and n <= 90):
            raise WhugenError(f"--region-lonlat takes degrees (west, south, east, north), got {w}, {s_}, {e}, {n}")
        lon, lat = np.meshgrid(np.linspace(w, e, 9), np.linspace(s_, n, 9))
        x, y = Transformer.from_crs("EPSG:4326", target, always_xy=True).transform(lon.ravel(), lat.ravel())
        box = (float(np.min(x)), float(np.min(y)), float(np.max(x)), float(np.max(y)))
        margin = margin_m or 0.0
    else:
        box = _box_of(region, "--region")
        margin = margin_m or 0.0
    box = (box[0] - margin, box[1] - margin, box[2] + margin, box[3] + margin)
    to_crs = ecef_transformer(ctx["srs"].wkt) if ctx["ecef"] else None
    t3d = target if target.is_compound else target.to_3d()
    return Region(box, to_crs, Transformer.from_crs("EPSG:4979", t3d, always_xy=True))


# ---------------------------------------------------------------------------------------------- the step
def import_scene(sources, out, *, up: str | None = None, scale: float = 1.0, origin=None, crs: str | None = None,
                 ortho=None, lod: int | None = None, tile_m: float | None = None, class_table=None,
                 executor: ExecutorConfig | None = None, overwrite: bool = False, progress=None,
                 max_error: float | None = None, region=None, region_lonlat=None, plan=None,
                 margin_m: float | None = None) -> dict:
    """Import ``sources`` into a tiled scene store at ``out``; returns {kind, triangles, files, tiles, pieces,
    origin, bounds_xy, failed_tiles, out, up_to_date}. ``class_table``: a YAML file mapping material (or
    geometry, or file) names or glob patterns to classes (:mod:`whugen.scene.labels`), for mesh imports.

    A tileset's region of interest (only the tiles whose bounding volumes meet it are read): ``region``
    (xmin, ymin, xmax, ymax in the scene's CRS), ``region_lonlat`` (west, south, east, north degrees) or
    ``plan`` (a flight plan file: its footprints in the frame whose origin is ``origin``, which it then
    needs; its GSD picks the level unless ``lod`` or ``max_error`` does), widened by ``margin_m`` (default:
    50 m for a plan, 0 for a box)."""
    sources = [Path(s) for s in sources]
    kind = source_kind(sources)
    asked = [n for n, v in (("--region", region), ("--region-lonlat", region_lonlat), ("--plan", plan)) if v is not None]
    if asked and kind != "3dtiles":
        raise WhugenError(f"{asked[0]} picks the tiles of a 3D Tiles tileset, not of {kind} sources")
    if len(asked) > 1:
        raise WhugenError(f"{asked[0]} and {asked[1]} both name a region of interest: give one")
    if margin_m is not None and not asked:
        raise WhugenError("--margin widens a region of interest (--region, --region-lonlat or --plan)")
    if plan is not None:
        if origin is None:
            raise WhugenError(f"--plan {plan}: a plan's cameras are in a local frame; give --origin E N H, the CRS "
                              "coordinates of its origin (the store then keeps that origin, so the plan flies it)")
        from ..flight import FlightPlan
        plan = FlightPlan.load(plan)
        if lod is None and max_error is None:
            max_error = float(plan.config.gsd_m)           # the detail its pixels can show
    if ortho is not None and kind != "dsm":
        raise WhugenError("--ortho goes with a DSM GeoTIFF source")
    from ..scene.mesh import check_mesh_options
    check_mesh_options(up, scale)
    tile = DEFAULT_TILE_M if tile_m is None else float(tile_m)
    if not (math.isfinite(tile) and tile >= MIN_TILE_M):
        raise WhugenError(f"--tile must be a cell size of at least {MIN_TILE_M:g} m, got {tile_m}")
    if origin is not None:
        origin = [float(v) for v in origin]
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise WhugenError(f"--origin must be three finite numbers, got {origin}")
    table = None
    if lod is not None and kind not in ("osgb", "3dtiles"):
        raise WhugenError(f"--lod picks a level of an OSGB production's or a tileset's tree; {kind} sources have "
                          "one level")
    if max_error is not None and (kind != "3dtiles" or not (math.isfinite(max_error) and max_error >= 0)):
        raise WhugenError("--max-error takes a geometric error of 0 m or more, for a 3D Tiles tileset"
                          if kind == "3dtiles" else f"--max-error picks a level of a 3D Tiles tileset, not of {kind} sources")
    if class_table is not None:
        if kind not in ("mesh", "objtiles", "3dtiles"):
            raise WhugenError(f"{class_table}: a class table maps mesh materials; {kind} sources have none "
                              "(their faces are 'unknown')")
        from ..scene.labels import load_class_table
        table = load_class_table(class_table)
    if kind == "mesh":
        from ..scene.mesh import mesh_files, recorded_up
        files = mesh_files(sources)
        up = recorded_up(files, up)
        if len(files) == 1:
            from ..scene.mesh import export_info
            info = export_info(files[0])            # a whugen export: its origin and CRS unless given
            if info is not None:
                origin = origin if origin is not None else [float(v) for v in info["origin"]]
                crs = crs if crs is not None else info.get("crs")
    else:
        up = up or "z"
    ctx = {"kind": kind, "sources": [str(s.resolve()) for s in sources], "up": up, "scale": float(scale),
           "lod": lod, "tile_m": tile, "class_table": table, "ortho": str(Path(ortho).resolve()) if ortho else None,
           "ortho_scale": None, "srs_origin": [0.0, 0.0, 0.0]}
    given = None
    if crs is not None:
        from ..scene.srs import parse_srs
        given = parse_srs(crs, "--crs", Path.cwd())
        if kind == "dsm":
            raise WhugenError("--crs: a DSM GeoTIFF carries its own CRS")
    ctx["srs"] = given
    if kind in PRODUCTIONS:
        from ..scene.osgb import read_metadata
        srs, srs_origin = read_metadata(sources[0])
        if given is not None and not given.same_as(srs):
            LOG.warning(f"--crs {crs} differs from the SRS of {sources[0] / 'metadata.xml'} "
                        f"({srs.crs if len(srs.crs) <= 60 else srs.crs[:57] + '...'}): the scene takes --crs")
        ctx.update(srs=given or srs, srs_origin=srs_origin.tolist())
    elif kind == "3dtiles":
        from ..scene.srs import parse_srs
        from ..scene.tiles3d import is_ecef, tileset_centre, utm_of
        centre = tileset_centre(sources[0])
        ctx["ecef"] = is_ecef(centre)
        if ctx["ecef"] and given is not None and given.enu is not None:
            raise WhugenError("--crs: an ENU frame cannot take a tileset's ECEF coordinates; name a projected CRS")
        if not ctx["ecef"] and given is None:
            raise WhugenError(f"{sources[0]}: its coordinates are not ECEF (the root tile's centre lies "
                              f"{np.linalg.norm(centre) / 1e3:.0f} km from the Earth's centre): give --crs for the "
                              "system they are in")
        ctx["srs"] = given or parse_srs(utm_of(centre), f"{sources[0]}: the UTM zone of its centre")
        if asked:
            ctx["region"] = _region_of(ctx, region, region_lonlat, plan, origin, margin_m)
    elif kind == "dsm":
        from ..scene.dsm import _open, check_ortho, dsm_crs, ortho_scale
        ctx["dsm_crs"] = dsm_crs(sources[0])
        if ortho is not None:
            check_ortho(ortho, ctx["dsm_crs"])
            with _open(Path(ortho)) as o:
                ctx["ortho_scale"] = ortho_scale(o)
    roi = ctx.pop("region", None)
    tiles = source_tiles(kind, sources, ortho, lod, max_error, roi)
    if not tiles and roi is not None:
        raise WhugenError(f"{sources[0]}: no tile at this level meets the region "
                          f"{', '.join(f'{v:.1f}' for v in roi.box)} (xmin, ymin, xmax, ymax in {ctx['srs'].crs})")
    if not tiles:
        raise WhugenError(f"{sources[0]}: no content to import at this level")
    if roi is not None:
        ctx["region_report"] = {"box_xy": [round(v, 3) for v in roi.box], "contents": len(tiles),
                                "bytes": int(sum(os.path.getsize(t["files"][0]) for t in tiles)),
                                "pruned_tiles": roi.pruned}
    settings = {k: ctx[k] for k in ("kind", "sources", "up", "scale", "lod", "tile_m", "ortho")}
    if max_error is not None:
        settings["max_error"] = float(max_error)
    if roi is not None:
        settings["region_xy"] = [round(v, 6) for v in roi.box]
    settings.update(origin=origin, crs=crs, class_table=[list(r) for r in table] if table else None)
    out = Path(out)
    existed = out.exists()
    try:
        with step_folder(out, "import", "import", overwrite) as out:
            ctx["out"] = str(out)
            return _import_locked(out, ctx, tiles, settings, executor, overwrite, progress)
    except WhugenError:
        if not existed and out.exists() and not (out / "units").exists():
            shutil.rmtree(out, ignore_errors=True)          # nothing of use was made: leave nothing behind
        raise


def _import_locked(out: Path, ctx, tiles, settings, executor, overwrite, progress) -> dict:
    old = read_json_record(out / "import.json", "import")
    if old is None and (out / "scene.json").exists() and not overwrite:
        raise WhugenError(f"{out}: already holds a scene that no import of this version wrote; use --overwrite to "
                          "replace it, or another folder")
    if overwrite:
        for nm in STORE_ENTRIES:
            p = out / nm
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
        old = None
    refuse_changed(out, old, {"settings": settings}, {"settings": "source or settings"}, "scene import")
    if old is None:
        atomic_write_text(out / "import.json", json.dumps({"settings": settings}, indent=1, sort_keys=True) + "\n")
    record = StepRecord(out, "import", step_meta(settings, None))
    try:
        return _run_import(out, ctx, tiles, settings, executor, record, progress)
    finally:
        record.close()


def _task_key(t) -> str:
    return f"{t['key']} {t['ident']}"


def _run_import(out, ctx, tiles, settings, executor, record, progress) -> dict:
    entries = record.entries()
    damaged = record.damaged()
    recs, todo = {}, []
    for t in tiles:
        rec = None
        if _task_key(t) in entries and _task_key(t) not in damaged:
            rec = read_json_record(out / "units" / f"{t['key']}.json", "source tile")
        if rec is not None and rec.get("ident") == t["ident"]:
            recs[t["key"]] = rec
        else:
            todo.append(t)
    made = None            # the store as a finished run left it, when nothing is to be done
    if not todo and (out / MANIFEST).exists():
        made = read_json_record(out / "scene.json", "scene")
        if made is not None and made.get("source_tiles") != [t["key"] for t in tiles]:
            made = None
    failures = []           # (source tile, error) of the tiles that could not be read
    if todo:
        try:
            for t, r in run_tasks(_import_tile, todo, executor=executor, init=_init, init_args=(ctx,),
                                  desc="import", unit="tile", progress=progress if len(todo) > 1 else None,
                                  key=_task_key, record=record):
                recs[t["key"]] = r
        except TaskFailures as e:
            by_key = {_task_key(t): t["key"] for t in todo}
            failures = [(by_key.get(k, k), msg) for k, msg in e.failures]
    failed = [f"{k}: {msg}" for k, msg in failures]
    if not recs or not any(r["n_faces"] for r in recs.values()):
        if failures and len(tiles) == 1:
            raise WhugenError(failures[0][1])          # the one source tile's own error
        raise WhugenError(f"{ctx['sources'][0]}: no tile could be imported "
                          f"({failed[0] if failed else 'no surface in the source'})")
    for f in failed:
        LOG.warning("skipped tile %s", f)
    info = made
    if info is None:
        info = _close(out, ctx, tiles, settings, recs, failed)
        record.finalise()
    return {"kind": ctx["kind"], "out": str(out), "triangles": info["n_faces"], "files": len(info["sources"]),
            "tiles": len(recs), "pieces": len(info["tiles"]), "origin": info["origin"],
            "bounds_xy": [round(v, 1) for v in (info["bounds_local_m"][0][:2] + info["bounds_local_m"][1][:2])],
            "failed_tiles": info.get("failed_tiles", []), "up_to_date": made is not None,
            "region": ctx.get("region_report")}


def _ground_z(recs) -> float:
    """The 10th percentile of all vertex heights, from each source tile's quantiles weighted by its vertices."""
    z, w = [], []
    for r in recs:
        q = r.get("z_quantiles") or []
        if q:
            z += q
            w += [r["n_vertices"] / len(q)] * len(q)
    z, w = np.asarray(z), np.asarray(w)
    order = np.argsort(z, kind="stable")
    cw = np.cumsum(w[order])
    return float(z[order][np.searchsorted(cw, 0.1 * cw[-1])])


def _close(out: Path, ctx, tiles, settings, recs: dict, failed: list) -> dict:
    """scene.json of the store (the origin, bounds and ground height of all pieces), written last; pieces and
    records of source tiles no longer in the source removed."""
    order = [t["key"] for t in tiles if t["key"] in recs]
    pieces = [p for k in order for p in recs[k]["pieces"]]
    lo = np.min([p["bounds_world"][0] for p in pieces], axis=0)
    hi = np.max([p["bounds_world"][1] for p in pieces], axis=0)
    if settings["origin"] is not None:
        origin = np.asarray(settings["origin"], np.float64)
    else:
        origin = np.array([np.round((lo[0] + hi[0]) / 2), np.round((lo[1] + hi[1]) / 2), np.floor(lo[2])])
    entries = []
    for p in pieces:
        b = np.asarray(p["bounds_world"]) - origin
        entries.append({"name": p["name"], "n_faces": p["n_faces"], "bounds_local_m": b.tolist(),
                        "offset_world": p["offset_world"]})
    # what an earlier run of another source left
    keep = {p["name"] for p in pieces}
    for d in sorted((out / "tiles").iterdir()) if (out / "tiles").is_dir() else []:
        if d.name not in keep:
            shutil.rmtree(d)
    for f in sorted((out / "units").glob("*.json")):
        if f.stem not in recs:
            f.unlink()
    kind = ctx["kind"]
    if kind in PRODUCTIONS:
        from ..scene.osgb import production_meta
        meta = production_meta(Path(ctx["sources"][0]), ctx["srs"], ctx["srs_origin"], origin,
                               [t["files"][0] for t in tiles], failed, ctx["lod"],
                               "whugen.scene.osgb" if kind == "osgb" else "whugen.scene.objtiles")
    elif kind == "3dtiles":
        meta = {"generator": "whugen.scene.tiles3d", "tileset": ctx["sources"][0], **ctx["srs"].meta(),
                "sources": [t["files"][0] for t in tiles], "lod": ctx["lod"], "max_error": settings.get("max_error"),
                "ecef": bool(ctx["ecef"])}
    elif kind == "dsm":
        meta = {"generator": "whugen.scene.dsm", "sources": ctx["sources"] + ([ctx["ortho"]] if ctx["ortho"] else []),
                "crs": ctx["dsm_crs"], "dsm_pixel_m": recs[order[0]]["meta"].get("dsm_pixel_m")}
    else:
        meta = {"generator": "whugen.scene.mesh", "sources": [t["files"][0] for t in tiles],
                **(ctx["srs"].meta() if ctx["srs"] is not None else {"crs": None}),
                "up": settings["up"], "scale": settings["scale"]}
        if settings["class_table"]:
            meta["class_table"] = settings["class_table"]
    if failed and kind not in PRODUCTIONS:
        meta["failed_tiles"] = failed
    # the ground the planner measures flying heights from is a local height, like every height it plans
    meta.update(origin=origin.tolist(), ground_z_m=_ground_z([recs[k] for k in order]) - float(origin[2]),
                ground_z_frame="local", whugen_scene=1,
                n_faces=int(sum(p["n_faces"] for p in pieces)),
                n_vertices=int(sum(p["n_vertices"] for p in pieces)),
                bounds_local_m=[(lo - origin).tolist(), (hi - origin).tolist()], tile_m=ctx["tile_m"],
                tiles=sorted(entries, key=lambda e: e["name"]), import_grid="world",
                source_tiles=[t["key"] for t in tiles])
    atomic_write_text(out / "scene.json", json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return meta
