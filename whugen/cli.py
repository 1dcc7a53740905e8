"""The whugen command line: each command is a few lines over a library call.

Errors are one line on stderr (``whugen: error: ...``) with exit code 2 for bad input; the library never
prints or exits.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from . import WhugenError, __version__


def _parse_area(ctx, param, value):
    if value is None:
        return None
    try:
        parts = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected xmin,ymin,xmax,ymax in metres, got {value!r}") from None
    if len(parts) != 4:
        raise click.BadParameter(f"expected 4 numbers xmin,ymin,xmax,ymax, got {len(parts)}")
    return parts


def flight_options(fn):
    """The flight options shared by `plan` and `render` (named the same everywhere)."""
    opts = [
        click.option("--height", "height_agl_m", type=float, default=550.0, show_default=True,
                     help="Flying height above ground, metres."),
        click.option("--gsd", "gsd_m", type=float, default=0.1, show_default=True, help="Ground sample distance, metres."),
        click.option("--image-size", "image_size", type=(int, int), default=(5376, 5376), show_default=True,
                     metavar="W H", help="Image size in pixels."),
        click.option("--forward-overlap", type=float, default=0.9, show_default=True),
        click.option("--side-overlap", type=float, default=0.8, show_default=True),
        click.option("--strips", type=int, default=None, help="Number of strips (default: cover the area)."),
        click.option("--images-per-strip", type=int, default=None, help="Images per strip (default: cover the area)."),
        click.option("--area", callback=_parse_area, default=None, metavar="XMIN,YMIN,XMAX,YMAX",
                     help="Area to cover in scene metres (default: the scene's bounds)."),
        click.option("--ground-z", "ground_z_m", type=float, default=None,
                     help="Ground height the flying height is measured from (default: the scene's)."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def executor_options(fn):
    """--jobs, --scheduler and --dask-local: where a step's tasks run (named the same everywhere)."""
    opts = [
        click.option("--jobs", type=click.IntRange(1, 256), default=None,
                     help="Local worker processes (default 1, or the recipe's)."),
        click.option("--scheduler", default=None, metavar="ADDRESS",
                     help="Run the tasks on this Dask scheduler (tcp://host:8786); the output folder must be "
                          "on a file system every worker shares."),
        click.option("--dask-local", type=click.IntRange(1, 256), default=None, metavar="N",
                     help="Start a Dask LocalCluster of N worker processes and run the tasks there."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def _executor(jobs, scheduler, dask_local, default_jobs: int = 1):
    from .parallel import ExecutorConfig

    ex = ExecutorConfig(jobs=jobs or default_jobs, scheduler=scheduler, dask_local=dask_local)
    ex.validate()
    return ex


def _flight_config(kw):
    from .flight import FlightConfig

    w, h = kw.pop("image_size")
    return FlightConfig(height_agl_m=kw.pop("height_agl_m"), gsd_m=kw.pop("gsd_m"), width_px=w, height_px=h,
                        forward_overlap=kw.pop("forward_overlap"), side_overlap=kw.pop("side_overlap"),
                        strips=kw.pop("strips"), images_per_strip=kw.pop("images_per_strip"),
                        area_xy=kw.pop("area"), ground_z_m=kw.pop("ground_z_m"))


def _load_scene(path):
    """A Scene, or for a tiled store a TiledScene (metadata now, geometry per camera)."""
    from .scene.core import open_scene
    return open_scene(path)


def _echo(quiet, msg):
    if not quiet:
        click.echo(msg, err=True)


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="whugen")
def cli():
    """whugen: WHU-style synthetic aerial MVS and stereo datasets from textured 3D city models.

    Steps: scene -> plan -> render -> (crop, stereo, check). `whugen demo` runs them on the built-in town.
    """


# --------------------------------------------------------------------------------------------- scene
@cli.group()
def scene():
    """Build or inspect scenes."""


@scene.command("synth")
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Scene folder to write.")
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
@click.option("--quiet", is_flag=True)
def scene_synth(output, preset, size_m, size_x, size_y, seed, detail, tile_m, quiet):
    """Build the procedural WHU-like town (deterministic by seed).

    With --tile (or --preset whu) the town is written region by region into a tiled store and never sits in
    memory whole."""
    from .renderset import ensure_writable_dir
    from .scene.synth import SynthConfig, synth_town, synth_town_to_store

    if preset == "whu":
        size_x, size_y, tile_m = 6700.0, 2200.0, tile_m or 100.0
    elif preset == "demo":
        size_x = size_y = 800.0
    out = ensure_writable_dir(output)
    cfg = SynthConfig(size_x_m=size_x or size_m, size_y_m=size_y or size_m, seed=seed, detail=detail)
    if tile_m is not None:
        info = synth_town_to_store(out, cfg, tile_m=tile_m)
        _echo(quiet, f"wrote {out}: {info['n_faces']} triangles in {len(info['tiles'])} tile pieces of {tile_m:g} m, "
                     f"ground {info['ground_z_m']:.2f} m, seed {seed}")
        return
    sc = synth_town(cfg)
    sc.save(out)
    _echo(quiet, f"wrote {out}: {sc.n_faces} triangles, bounds {[round(v, 1) for v in sc.bounds_xy]}, "
                 f"ground {sc.ground_z_m:.2f} m, seed {seed}")


@scene.command("import")
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Scene folder to write.")
@click.option("--up", type=click.Choice(["z", "y"]), default="z", show_default=True, help="The model's up axis.")
@click.option("--scale", type=float, default=1.0, show_default=True, help="Metres per model unit.")
@click.option("--origin", type=(float, float, float), default=None, metavar="E N H",
              help="CRS coordinates of the local origin (default: the model's centre, rounded).")
@click.option("--crs", default=None, help="The model's CRS, e.g. EPSG:32650 (recorded in scene.json).")
@click.option("--ortho", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Orthophoto GeoTIFF texturing a DSM source.")
@click.option("--lod", type=click.IntRange(0, 64), default=None,
              help="OSGB: take the files this many PagedLOD levels below each tile root (default: the finest).")
@click.option("--tile", "tile_m", type=float, default=None,
              help="Store the scene in square tiles of this size (m); renders then load only what a camera sees.")
@click.option("--quiet", is_flag=True)
def scene_import(sources, output, up, scale, origin, crs, ortho, lod, tile_m, quiet):
    """Import an OSGB production (a folder with metadata.xml and Data/), OBJ (with MTL and textures), PLY,
    GLB/glTF, OFF meshes (files or folders of tiles), or a DSM GeoTIFF (with --ortho)."""
    from .renderset import ensure_writable_dir
    from .scene.mesh import load_meshes

    if len(sources) == 1 and (Path(sources[0]) / "metadata.xml").exists() or \
            (len(sources) == 1 and (Path(sources[0]) / "Data").is_dir()):
        from .scene.osgb import load_osgb
        sc, failed = load_osgb(sources[0], lod=lod, warn=lambda m: _echo(quiet, f"warning: {m}"))
        if failed:
            _echo(quiet, f"{len(failed)} tiles skipped: " + "; ".join(failed))
    elif len(sources) == 1 and Path(sources[0]).suffix.lower() in (".tif", ".tiff"):
        from .scene.dsm import load_dsm
        sc = load_dsm(sources[0], ortho, origin)
    elif ortho:
        raise WhugenError("--ortho goes with a DSM GeoTIFF source")
    else:
        sc = load_meshes(sources, up=up, scale=scale, origin=origin, crs=crs)
    sc.save(ensure_writable_dir(output), tile_m=tile_m)
    _echo(quiet, f"wrote {output}: {sc.n_faces} triangles from {len(sc.meta['sources'])} files, origin "
                 f"{sc.meta['origin']}, bounds {[round(v, 1) for v in sc.bounds_xy]}")


@scene.command("info")
@click.argument("scene_dir", type=click.Path(exists=True, file_okay=False))
def scene_info(scene_dir):
    """Print a scene's metadata as JSON."""
    sc = _load_scene(scene_dir)
    meta = {k: v for k, v in sc.meta.items() if k != "materials"}
    meta.update(n_faces=sc.n_faces, bounds_local_m=sc.bounds.tolist())
    if hasattr(sc, "tiles"):
        meta.update(tiles=len(sc.tiles), tile_m=sc.tile_m)
    click.echo(json.dumps(meta, indent=1, sort_keys=True))


# --------------------------------------------------------------------------------------------- plan
@cli.command()
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="Scene folder (its bounds and ground height are the defaults).")
@flight_options
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="Plan file (YAML).")
@click.option("--plot", type=click.Path(dir_okay=False), default=None,
              help="PNG of the footprints over the height map (default: beside the plan).")
@click.option("--quiet", is_flag=True)
def plan(scene_dir, output, plot, quiet, **kw):
    """Plan a flight: strips of named nadir cameras (SSS_N)."""
    from .flight import plan_flight, plot_plan

    cfg = _flight_config(kw)
    sc = _load_scene(scene_dir) if scene_dir else None
    p = plan_flight(cfg, sc.bounds_xy if sc else None, sc.ground_z_m if sc else None)
    out = Path(output)
    _ensure_parent(out)
    p.save(out)
    plot = Path(plot) if plot else out.with_suffix(".png")
    hm, ext = sc.height_map(max(1.0, (sc.bounds_xy[2] - sc.bounds_xy[0]) / 600)) if sc else (None, None)
    plot_plan(p, plot, hm, ext)
    c = p.config
    _echo(quiet, f"wrote {out} and {plot}: {len(p.images)} images in {p.n_strips} strips, f = {c.f_px:g} px, "
                 f"base {c.base_px:g} px ({c.base_m:g} m), strip spacing {c.spacing_px:g} px ({c.spacing_m:g} m)")


def _ensure_parent(path: Path):
    from .renderset import ensure_writable_dir
    ensure_writable_dir(path.parent if str(path.parent) else Path("."))


# --------------------------------------------------------------------------------------------- render
@cli.command()
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), required=True)
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Flight plan from `whugen plan` (else the flight options plan one).")
@flight_options
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Full-size set folder.")
@click.option("--renderer", type=click.Choice(["raster", "raycast", "points"]), default="raster", show_default=True,
              help="raster: z-buffer (default); raycast: Embree; points: the paper's point grid (needs --points).")
@click.option("--points", "points_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="Point folder from `whugen sample`, for --renderer points.")
@click.option("--antialias", type=click.IntRange(1, 8), default=1, show_default=True,
              help="RGB supersampling per axis (depth stays point-sampled).")
@click.option("--interval", "depth_interval_m", type=float, default=0.1, show_default=True,
              help="DEPTH_INTERVAL written to camera files, metres.")
@executor_options
@click.option("--overwrite", is_flag=True, help="Render every frame again.")
@click.option("--quiet", is_flag=True)
def render(scene_dir, plan_file, output, renderer, points_dir, antialias, depth_interval_m, jobs, scheduler,
           dask_local, overwrite, quiet, **kw):
    """Render RGB, 16-bit depth and camera files for every planned image (resumes by default)."""
    from .flight import FlightPlan, plan_flight
    from .renderset import RenderSettings, render_flight

    if depth_interval_m <= 0:
        raise WhugenError(f"--interval must be > 0, got {depth_interval_m}")
    sc = _load_scene(scene_dir)
    cfg = _flight_config(kw)
    p = FlightPlan.load(plan_file) if plan_file else plan_flight(cfg, sc.bounds_xy, sc.ground_z_m)
    if renderer == "points" and points_dir is None:
        raise WhugenError("--renderer points needs --points FOLDER (made by `whugen sample`)")
    ex = _executor(jobs, scheduler, dask_local)
    tiled = hasattr(sc, "tiles")
    source = points_dir if renderer == "points" else (scene_dir if ex.parallel or tiled else sc)
    res = render_flight(source, p, output, RenderSettings(renderer, antialias, depth_interval_m), executor=ex,
                        quiet=quiet, overwrite=overwrite, scene_zmin_m=float(sc.bounds[0, 2]), scene_meta=sc.meta)
    empty = f", {res['mean_empty_share']:.3%} of pixels empty" if res["mean_empty_share"] is not None else ""
    _echo(quiet, f"{res['out']}: {res['rendered']} frames rendered, {res['skipped']} already complete, "
                 f"{res['seconds']:.1f} s{empty}")
    if res["empty_frames"]:
        raise WhugenError(f"frames that see nothing of the scene: {', '.join(res['empty_frames'])}")


@cli.command("sample")
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), required=True)
@click.option("--spacing", "spacing_m", type=float, default=0.06, show_default=True, help="Grid spacing, metres.")
@click.option("--tile", "tile_m", type=float, default=100.0, show_default=True, help="Scene tile size, metres.")
@click.option("--format", "fmt", type=click.Choice(["npy", "las"]), default="npy", show_default=True,
              help="npy: fast binary (.npy per tile, with normals); las: LAS 1.2 (needs laspy).")
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Point folder.")
@executor_options
@click.option("--quiet", is_flag=True)
def sample_cmd(scene_dir, spacing_m, tile_m, fmt, output, jobs, scheduler, dask_local, quiet):
    """Sample the scene into the paper's coloured point grid (crossings of X, Y and Z grid lines)."""
    from .render.points import sample_scene

    from .scene.core import Scene
    info = sample_scene(Scene.load(scene_dir), output, spacing_m, tile_m, fmt, quiet=quiet,
                        executor=_executor(jobs, scheduler, dask_local), scene_dir=scene_dir)
    _echo(quiet, f"{output}: {info['points']} points at {spacing_m:g} m in {len(info['tiles'])} tiles")


# --------------------------------------------------------------------------------------------- datasets
def _split_option(value):
    if value is None:
        return None
    try:
        out = {}
        for part in value.split(";"):
            name, ids = part.split("=")
            out[name.strip()] = [int(i) for i in ids.split(",") if i.strip()]
        return out
    except ValueError:
        raise WhugenError(f"--split must look like 'train=1,4,5,6;test=2,3', got {value!r}") from None


@cli.command("crop")
@click.argument("fullsize", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Multi-view set folder.")
@click.option("--views", type=click.Choice(["3", "5"]), default="5", show_default=True)
@click.option("--tile-size", type=(int, int), default=(768, 384), show_default=True, metavar="W H")
@click.option("--stride", type=(int, int), default=None, metavar="SX SY", help="Tile step (default: the tile size).")
@click.option("--pairs", type=click.Choice(["default", "all"]), default="default", show_default=True,
              help="pair.txt: one record with reference 1, or every view as a reference.")
@click.option("--depth-range", type=click.Choice(["tile", "unit", "fixed"]), default="tile", show_default=True)
@click.option("--fixed-range", type=(float, float), default=None, metavar="MIN MAX", help="For --depth-range fixed (m).")
@click.option("--interval", "depth_interval_m", type=float, default=0.1, show_default=True)
@click.option("--split", "split", default=None, help="Region ids per split, e.g. 'train=1,4,5,6;test=2,3' "
              "(default: the scene's regions, the paper's split).")
@executor_options
@click.option("--overwrite", is_flag=True)
@click.option("--quiet", is_flag=True)
def crop_cmd(fullsize, output, views, tile_size, stride, pairs, depth_range, fixed_range, depth_interval_m, split,
             jobs, scheduler, dask_local, overwrite, quiet):
    """Cut a full-size set into five-view or three-view MVS units of tiles."""
    from .dataset.crop import CropConfig, crop

    cfg = CropConfig(views=int(views), tile_w=tile_size[0], tile_h=tile_size[1],
                     stride_x=stride[0] if stride else None, stride_y=stride[1] if stride else None,
                     pairs=pairs, depth_range=depth_range, fixed_range_m=fixed_range,
                     depth_interval_m=depth_interval_m, split=_split_option(split))
    res = crop(fullsize, output, cfg, executor=_executor(jobs, scheduler, dask_local), quiet=quiet,
               overwrite=overwrite)
    for name, u in res["per_unit"].items():
        _echo(quiet, f"  {name}: {u['split']:5s} region {u['region']}, {u['tiles']} tiles, valid depth "
                     f"{u['valid_depth_share']:.1%}, depth {u['depth_range_m']} m")
    _echo(quiet, f"{output}: {res['units']} units, {res['tiles']} tiles ("
                 + ", ".join(f"{s}: {len(v['units'])} units, {v['tiles']} tiles" for s, v in res["splits"].items())
                 + f"); {res['skipped']} units already complete")


@cli.command("stereo")
@click.argument("fullsize", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Stereo set folder.")
@click.option("--tile-size", type=(int, int), default=(768, 384), show_default=True, metavar="W H")
@click.option("--stride", type=(int, int), default=None, metavar="SX SY")
@click.option("--split", "split", default=None, help="Region ids per split, e.g. 'train=1,4,5,6;test=2,3'.")
@executor_options
@click.option("--overwrite", is_flag=True)
@click.option("--quiet", is_flag=True)
def stereo_cmd(fullsize, output, tile_size, stride, split, jobs, scheduler, dask_local, overwrite, quiet):
    """Make full-size disparity maps and the stereo set from adjacent images of each strip."""
    from .dataset.stereo import StereoConfig, stereo

    cfg = StereoConfig(tile_w=tile_size[0], tile_h=tile_size[1], stride_x=stride[0] if stride else None,
                       stride_y=stride[1] if stride else None, split=_split_option(split))
    res = stereo(fullsize, output, cfg, executor=_executor(jobs, scheduler, dask_local), quiet=quiet,
                 overwrite=overwrite)
    _echo(quiet, f"{output}: {res['pairs']} pairs, {res['tiles']} tiles, {res['dropped_pixels']} pixels outside "
                 f"(0, 256) dropped; {res['skipped']} pairs already complete")


@cli.command("check")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--report", type=click.Path(dir_okay=False), default=None, help="JSON report (default: PATH/check_report.json).")
@click.option("--png", type=click.Path(dir_okay=False), default=None, help="Picture of a few tiles (default: PATH/check.png).")
@click.option("--manifest", "manifest_only", is_flag=True,
              help="Only verify PATH against its manifest.json (every file's size and SHA-256).")
@click.option("--quiet", is_flag=True, help="Print failures only.")
def check_cmd(path, report, png, manifest_only, quiet):
    """Check a full-size, multi-view or stereo set against the spec and measure its ground truth.

    Exits 1 when a check fails."""
    from .dataset.check import check, format_report

    if manifest_only:
        from .manifest import format_verification, verify_manifest
        v = verify_manifest(path)
        if not quiet or not v["ok"]:
            click.echo(format_verification(v))
        if not v["ok"]:
            sys.exit(1)
        return

    rep = check(path, report, png)
    if not quiet or not rep.ok:
        click.echo(format_report(rep))
    if not rep.ok:
        sys.exit(1)


@cli.command("export")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--format", "fmt", type=click.Choice(["mvsnet", "colmap"]), required=True,
              help="mvsnet: the BlendedMVS layout; colmap: a COLMAP text model with the known poses.")
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True)
@click.option("--quiet", is_flag=True)
def export_cmd(path, fmt, output, quiet):
    """Export a full-size set (or, for mvsnet, a multi-view set) for other MVS tools."""
    from .dataset.export import export

    res = export(path, output, fmt)
    _echo(quiet, f"{output}: {fmt} export, " + ", ".join(f"{k} {v}" for k, v in res.items()))


@cli.command("preview")
@click.argument("path", type=click.Path(exists=True))
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="The scene, for a plan file (or a full-size set rendered from memory).")
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Draw this flight's frustums over a scene.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="PNG to write.")
@click.option("--quiet", is_flag=True)
def preview_cmd(path, scene_dir, plan_file, output, quiet):
    """Pictures of a scene (with a flight's camera frustums), a plan, or a dataset, as PNGs."""
    from .preview import preview
    from .renderset import ensure_writable_dir

    ensure_writable_dir(Path(output).parent if str(Path(output).parent) else Path("."))
    for p in preview(path, output, scene_dir, plan_file):
        _echo(quiet, f"wrote {p}")


@cli.command("run")
@click.argument("recipe", type=click.Path(dir_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True)
@executor_options
@click.option("--quiet", is_flag=True)
def run_cmd(recipe, output, jobs, scheduler, dask_local, quiet):
    """Run every step of a YAML recipe (scene, plan, render, crop, stereo, check), resuming.

    Recipes shipped with whugen (demo.yaml, whu.yaml) can be named without a path."""
    from .recipe import load_recipe, run_recipe

    rc = load_recipe(recipe)
    res = run_recipe(rc, output, executor=_executor(jobs, scheduler, dask_local, rc.jobs), quiet=quiet,
                     log=lambda m: _echo(quiet, m))
    _echo(quiet, f"{output}: done in {res['seconds']:.0f} s; checks " +
          ", ".join(f"{k} {'pass' if v else 'FAIL'}" for k, v in res["checks"].items()))
    if not res["ok"]:
        sys.exit(1)


# --------------------------------------------------------------------------------------------- rednet
@cli.group()
def rednet():
    """RED-Net (PyTorch, optional extra): train on a multi-view set, predict, evaluate."""


def inference_options(fn):
    """Options shared by `rednet predict`, `rednet eval` and `validate`."""
    opts = [
        click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
                     help="Checkpoint (default: the bundled one, trained on whugen's town)."),
        click.option("--split", type=click.Choice(["train", "test"]), default=None, help="Only this split."),
        click.option("--views", "n_views", type=click.IntRange(2, 5), default=3, show_default=True),
        click.option("--interval-scale", type=float, default=2.0, show_default=True,
                     help="Plane spacing as a multiple of the camera file's interval."),
        click.option("--max-d", type=click.IntRange(8, 100000), default=256, show_default=True,
                     help="Most depth planes; the interval is stretched past it."),
        click.option("--max-tiles", type=click.IntRange(1, None), default=None,
                     help="Only this many tiles, spread evenly over the set."),
        click.option("--device", default=None, help="torch device (default: cuda when there is one)."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def _progress(quiet, total, desc):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, unit="tile", disable=quiet, leave=False, dynamic_ncols=True)


@rednet.command("train")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True, help="Run folder (last.pt, history.json).")
@click.option("--steps", type=click.IntRange(1, None), default=150_000, show_default=True)
@click.option("--lr", type=float, default=1e-3, show_default=True)
@click.option("--decay-steps", type=click.IntRange(1, None), default=5000, show_default=True,
              help="The learning rate decays by 0.9 every this many steps (smoothly).")
@click.option("--planes", "n_planes", type=click.IntRange(8, None), default=128, show_default=True,
              help="Depth planes per training sample.")
@click.option("--interval-scale", type=float, default=2.0, show_default=True)
@click.option("--placement", type=click.Choice(["camfile", "window"]), default="camfile", show_default=True,
              help="camfile: planes from DEPTH_MIN (the paper); window: around the ground truth.")
@click.option("--crop", type=(int, int), default=None, metavar="H W", help="Train on random windows of this size.")
@click.option("--views", "n_views", type=click.IntRange(2, 5), default=3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--no-jitter", is_flag=True, help="No colour jitter.")
@click.option("--save-every", type=click.IntRange(1, None), default=200, show_default=True)
@click.option("--export", "export_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the weights alone here when done (a checkpoint to bundle).")
@click.option("--device", default=None)
@click.option("--quiet", is_flag=True)
def rednet_train(data, output, steps, lr, decay_steps, n_planes, interval_scale, placement, crop, n_views, seed,
                 no_jitter, save_every, export_path, device, quiet):
    """Train RED-Net on the train split of a multi-view set; resumes from OUTPUT/last.pt."""
    from tqdm import tqdm

    from .rednet.train import TrainConfig, export_weights, train

    cfg = TrainConfig(data=str(data), n_views=n_views, steps=steps, lr=lr, decay_steps=decay_steps,
                      n_planes=n_planes, interval_scale=interval_scale, crop=tuple(crop) if crop else None,
                      planes=placement, jitter=not no_jitter, seed=seed, save_every=save_every)
    with tqdm(total=steps, desc="train", unit="step", disable=quiet, dynamic_ncols=True) as bar:
        res = train(cfg, output, device=device, progress=bar.update, log=lambda m: bar.set_postfix_str(m),
                    start=lambda step: bar.update(step))
    if export_path:
        export_weights(res["checkpoint"], export_path)
    last = res["history"][-1]["loss"] if res["history"] else float("nan")
    _echo(quiet, f"{output}: {res['steps']} steps on {res['device']}, last loss {last:.4f}")


@rednet.command("predict")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", type=click.Path(file_okay=False), required=True)
@inference_options
@click.option("--quiet", is_flag=True)
def rednet_predict(data, output, checkpoint, split, n_views, interval_scale, max_d, max_tiles, device, quiet):
    """Depth and probability maps (PFM, and a colour PNG) for every tile's reference view."""
    from .rednet.infer import run

    n = 0
    with _progress(quiet, None, "predict") as bar:
        for _ in run(data, checkpoint=checkpoint, split=split, n_views=n_views, interval_scale=interval_scale,
                     max_d=max_d, max_tiles=max_tiles, output=output, device=device, progress=bar.update,
                     need_depth=False):
            n += 1
    _echo(quiet, f"{output}: {n} depth and probability maps")


@rednet.command("eval")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@inference_options
@click.option("--report", type=click.Path(dir_okay=False), default=None, help="Write the metrics as JSON here.")
@click.option("--quiet", is_flag=True)
def rednet_eval(data, checkpoint, split, n_views, interval_scale, max_d, max_tiles, device, report, quiet):
    """MAE (100-interval cut), < 0.6 m, < 3 intervals and completeness, per unit and overall."""
    from .formats.atomic import atomic_write_text
    from .rednet.infer import evaluate
    from .rednet.metrics import format_table

    with _progress(quiet, None, "eval") as bar:
        res = evaluate(data, checkpoint=checkpoint, split=split, n_views=n_views, interval_scale=interval_scale,
                       max_d=max_d, max_tiles=max_tiles, device=device, progress=bar.update)
    click.echo(format_table(res["rows"], f"RED-Net on {data}"))
    if report:
        atomic_write_text(report, json.dumps({"rows": res["rows"], "tiles": res["tiles"]}, indent=1))


@cli.command("validate")
@click.argument("data", type=click.Path(exists=True, file_okay=False))
@inference_options
@click.option("--quiet", is_flag=True, help="Print the verdict only.")
def validate_cmd(data, checkpoint, split, n_views, interval_scale, max_d, max_tiles, device, quiet):
    """Run the bundled RED-Net on a multi-view set; exits 1 when its numbers say the set is broken.

    Writes DATA/validate_report.json and DATA/validate_errors.png (the worst tiles' error maps)."""
    from .rednet.infer import validate

    with _progress(quiet, None, "validate") as bar:
        res = validate(data, checkpoint=checkpoint, split=split, n_views=n_views, interval_scale=interval_scale,
                       max_d=max_d, max_tiles=max_tiles or 6, device=device, progress=bar.update)
    if not quiet:
        click.echo(res["table"])
        click.echo(f"error maps: {res['error_map_png']}")
    a = res["rows"]["all"]
    if res["ok"]:
        click.echo(f"validate: pass ({100 * a['acc_0.6m']:.1f} % below 0.6 m, MAE {a['mae_m']:.3f} m)")
    else:
        click.echo(f"validate: FAIL: the dataset looks broken ({100 * a['acc_0.6m']:.1f} % below 0.6 m, "
                   f"MAE {a['mae_m']:.3f} m; a sound set gives > {100 * res['thresholds']['acc_0.6m_min']:.0f} %)")
        sys.exit(1)


# --------------------------------------------------------------------------------------------- demo
@cli.command()
@click.option("-o", "--output", type=click.Path(file_okay=False), default="whugen-demo", show_default=True)
@click.option("--seed", type=int, default=None, help="Town seed (default: the recipe's, 0).")
@executor_options
@click.option("--no-validate", is_flag=True, help="Skip the closing `whugen validate` (RED-Net).")
@click.option("--quiet", is_flag=True)
def demo(output, seed, jobs, scheduler, dask_local, no_validate, quiet):
    """Run recipes/demo.yaml: the default town, 3 strips of 5 full-size images, crop, stereo and check."""
    from .demo import run_demo

    res = run_demo(output, seed=seed, executor=_executor(jobs, scheduler, dask_local), quiet=quiet,
                   validate=not no_validate, log=lambda m: _echo(quiet, m))
    _echo(quiet, f"demo done in {res['seconds']:.0f} s: {output}/mvs, {output}/stereo, {res['contact_sheet']}")
    if not res["ok"]:
        sys.exit(1)


def main(argv=None):
    try:
        rv = cli.main(args=argv, prog_name="whugen", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("whugen: aborted", err=True)
        sys.exit(130)
    except click.UsageError as e:
        hint = f" (see 'whugen {e.ctx.command_path.split(' ', 1)[1]} --help')" if e.ctx and " " in e.ctx.command_path else ""
        click.echo(f"whugen: error: {e.format_message()}{hint}", err=True)
        sys.exit(2)
    except click.ClickException as e:
        click.echo(f"whugen: error: {e.format_message()}", err=True)
        sys.exit(e.exit_code)
    except WhugenError as e:
        click.echo(f"whugen: error: {e}", err=True)
        sys.exit(2)
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        click.echo(f"whugen: error: {where}{e.strerror or e}", err=True)
        sys.exit(2)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
