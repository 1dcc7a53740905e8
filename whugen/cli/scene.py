"""`whugen scene synth|import|info`, `whugen dsm`."""
from __future__ import annotations

import json

import click

from .options import WholeRange, _parse_area, bars, executor, executor_options, load_scene, output_dir, overwrite_opt, quiet_opt, say


@click.group()
def scene():
    """Build or inspect scenes."""


@scene.command("synth")
@output_dir("Scene folder to write.")
@click.option("--preset", type=click.Choice(["demo", "whu"]), default=None,
              help="demo: 0.8 x 0.8 km; whu: the paper's 6.7 x 2.2 km, built region by region into 100 m tiles.")
@click.option("--size", "size_m", type=float, default=800.0, show_default=True, help="Town size (square), metres.")
@click.option("--size-x", type=float, default=None, help="Town size along X (overrides --size).")
@click.option("--size-y", type=float, default=None, help="Town size along Y (overrides --size).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--detail", type=click.FloatRange(0.05, 1.0), default=1.0, show_default=True,
              help="Share of buildings, trees and cars to place (1 = all).")
@click.option("--tile", "tile_m", type=float, default=None,
              help="Store the scene in square tiles of this size (m); renders then load only what a camera sees.")
@click.option("--look", type=click.Choice(["aerial", "flat"]), default="aerial", show_default=True,
              help="aerial: varied materials, crowns of several shapes and sizes (and the default sun when "
                   "rendered); flat: the town before the aerial look (repeating materials, one crown shape, "
                   "unlit).")
@click.option("--materials", type=click.Choice(["repeating", "varied"]), default=None,
              help="varied: every ground patch and building takes its material's tile turned and shifted at "
                   "random, so no texture repeats within tens of metres; default: the look's (aerial: varied, "
                   "flat: repeating).")
@overwrite_opt
@quiet_opt
def scene_synth(output, preset, size_m, size_x, size_y, seed, detail, tile_m, look, materials, overwrite, quiet):
    """Build the procedural WHU-like town (deterministic by seed).

    With --tile (or --preset whu) the town is written region by region into a tiled store and never sits in
    memory whole."""
    from ..scene.synth import PRESETS, SynthConfig, build_town

    if preset:
        p = PRESETS[preset]
        size_x, size_y, tile_m = p["size_x_m"], p["size_y_m"], tile_m or p["tile_m"]
    cfg = SynthConfig(size_x_m=size_x or size_m, size_y_m=size_y or size_m, seed=seed, detail=detail,
                      look=look, materials=materials)
    info = build_town(output, cfg, tile_m, overwrite)
    where = f"in {info['tiles']} tile pieces of {tile_m:g} m" if tile_m else f"bounds {info['bounds_xy']}"
    say(f"wrote {output}: {info['triangles']} triangles {where}, ground {info['ground_z_m']:.2f} m, seed {seed}")


@scene.command("import")
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True))
@output_dir("Scene folder to write.")
@click.option("--up", type=click.Choice(["z", "y"]), default=None,
              help="The model's up axis (default: z; glTF: y, as its spec states).")
@click.option("--scale", type=float, default=1.0, show_default=True, help="Metres per model unit.")
@click.option("--origin", type=(float, float, float), default=None, metavar="E N H",
              help="CRS coordinates of the local origin (default: the model's centre, rounded).")
@click.option("--crs", default=None, help="The model's CRS, e.g. EPSG:32650 (recorded in scene.json).")
@click.option("--ortho", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Orthophoto GeoTIFF texturing a DSM source.")
@click.option("--lod", type=WholeRange(0, 64), default=None,
              help="OSGB: take the files this many PagedLOD levels below each tile root; 3D Tiles: the tiles this "
                   "many levels below the root (default: the finest).")
@click.option("--max-error", "max_error", type=float, default=None, metavar="M",
              help="3D Tiles: take the coarsest tiles whose geometric error is at most M metres (match the GSD).")
@click.option("--region", callback=_parse_area, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
              help="3D Tiles: read only the tiles whose bounding volumes meet this box (the scene's CRS, metres).")
@click.option("--region-lonlat", "region_lonlat", callback=_parse_area, default=None, metavar="W,S,E,N",
              help="3D Tiles: the region as longitudes and latitudes (degrees, WGS 84).")
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="3D Tiles: the region a flight plan sees (its footprints, in the frame whose origin --origin "
                   "gives, plus --margin), at the level its GSD can show (unless --lod or --max-error).")
@click.option("--margin", "margin_m", type=float, default=None, metavar="M",
              help="Widen the region by M metres (default: 50 with --plan, 0 otherwise).")
@click.option("--tile", "tile_m", type=float, default=None,
              help="Store cell size, metres (default 100): pieces of a world grid, each with its own textures; "
                   "renders load only what a camera sees.")
@click.option("--classes", "class_table", type=click.Path(exists=True, dir_okay=False), default=None,
              help="YAML table of material names (or patterns) to classes, for the semantic layer.")
@executor_options
@overwrite_opt
@quiet_opt
def scene_import(sources, output, up, scale, origin, crs, ortho, lod, max_error, region, region_lonlat, plan_file,
                 margin_m, tile_m, class_table, jobs, scheduler, dask_local, overwrite, quiet):
    """Import an OSGB production (a folder with metadata.xml and Data/; or its tiled OBJ export), a Cesium 3D
    Tiles tileset (tileset.json), OBJ (with MTL and textures), PLY, GLB/glTF, OFF meshes (files or folders of
    tiles), or a DSM GeoTIFF (with --ortho).

    The source is read one source tile at a time (OSGB tile, mesh file, DSM window; in parallel with --jobs
    or on Dask) into a tiled store; a re-run after a crash reads only what is missing."""
    from ..steps.imports import import_scene

    res = import_scene(sources, output, up=up, scale=scale, origin=origin, crs=crs, ortho=ortho, lod=lod,
                       tile_m=tile_m, class_table=class_table, executor=executor(jobs, scheduler, dask_local),
                       overwrite=overwrite, progress=bars(quiet), max_error=max_error, region=region,
                       region_lonlat=region_lonlat, plan=plan_file, margin_m=margin_m)
    if res.get("region"):
        r = res["region"]
        say(f"region {', '.join(f'{v:.1f}' for v in r['box_xy'])}: read {r['contents']} content files "
            f"({r['bytes'] / 2**20:.1f} MiB); {r['pruned_tiles']} tiles outside it not walked (nor anything below them)")
    if res["failed_tiles"]:
        say(f"{len(res['failed_tiles'])} tiles skipped: " + "; ".join(res["failed_tiles"]))
    head = f"{output}: up to date" if res["up_to_date"] else f"wrote {output}"
    say(f"{head}: {res['triangles']} triangles from {res['tiles']} source tiles in {res['pieces']} store pieces, "
        f"origin {res['origin']}, bounds {res['bounds_xy']}")


@scene.command("export")
@click.argument("scene_dir", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True,
              help="The mesh to write: .glb (textured, vertex colours, classes), .obj (+ .mtl and PNGs) or .ply.")
@click.option("--frame", type=click.Choice(["local", "crs"]), default="local", show_default=True,
              help="local: the scene's metres, the origin and CRS recorded; crs: the CRS's coordinates.")
@click.option("--area", callback=_parse_area, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
              help="Only the faces whose centroids lie in this box (local metres).")
@click.option("--level", type=WholeRange(0, 12), default=0, show_default=True,
              help="Textures halved this many times (for stores too big to write whole).")
@overwrite_opt
@quiet_opt
def scene_export(scene_dir, output, frame, area, level, overwrite, quiet):
    """Export a scene (the built-in town or an imported store) as a textured mesh for other tools."""
    from ..steps.scene_export import export_scene
    res = export_scene(scene_dir, output, frame=frame, area_xy=area, level=level, overwrite=overwrite)
    say(f"wrote {res['out']}: {res['faces']:,} faces, {res['vertices']:,} vertices, {res['materials']} materials, "
        f"{res['bytes'] / 2**20:.1f} MiB in {len(res['files'])} files; {res['frame']} frame, origin {res['origin']} "
        f"({res['crs']})")


@scene.command("info")
@click.argument("scene_dir", type=click.Path(exists=True, file_okay=False))
def scene_info(scene_dir):
    """Print a scene's metadata as JSON."""
    sc = load_scene(scene_dir)
    meta = {k: v for k, v in sc.meta.items() if k != "materials"}
    meta.update(n_faces=sc.n_faces, bounds_local_m=sc.bounds.tolist())
    if hasattr(sc, "tiles"):
        meta.update(tiles=len(sc.tiles), tile_m=sc.tile_m)
    click.echo(json.dumps(meta, indent=1, sort_keys=True))


@click.command("dsm")
@click.argument("scene_dir", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="The DSM GeoTIFF (.tif).")
@click.option("--gsd", "gsd_m", type=float, required=True, help="Cell size, metres.")
@click.option("--ortho", type=click.Path(dir_okay=False), default=None,
              help="Also write the true orthophoto (RGBA GeoTIFF) here.")
@click.option("--area", callback=_parse_area, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
              help="Area in scene metres (default: the scene's bounds).")
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Cover this flight plan's ground footprint instead.")
@overwrite_opt
@quiet_opt
def dsm(scene_dir, output, gsd_m, ortho, area, plan_file, overwrite, quiet):
    """The scene's DSM (highest surface per cell) and true orthophoto as GeoTIFFs, in the scene's CRS."""
    from .. import WhugenError
    from ..flight import FlightPlan
    from ..steps.dsm import DsmSettings, make_dsm, plan_area
    from ..steps.render import scene_identity

    if area is not None and plan_file is not None:
        raise WhugenError("--area and --plan both say where: give one")
    sc = load_scene(scene_dir)
    if plan_file is not None:
        area = plan_area(FlightPlan.load(plan_file))
    res = make_dsm(sc, output, DsmSettings(gsd_m=gsd_m, area_xy=area), ortho, scene_id=scene_identity(sc),
                   overwrite=overwrite, progress=bars(quiet))
    if res.get("up_to_date"):
        say(f"{output}: up to date ({res['cols']} x {res['rows']} cells)")
    else:
        say(f"wrote {output}" + (f" and {ortho}" if ortho else "") + f": {res['cols']} x {res['rows']} cells of "
            f"{gsd_m:g} m, {res['valid_share']:.1%} with a surface, CRS {res['crs'] or 'none recorded'}")
