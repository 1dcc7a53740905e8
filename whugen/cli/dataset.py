"""`whugen crop`, `whugen stereo`, `whugen check`, `whugen export`, `whugen preview`."""
from __future__ import annotations

import sys

import click

from .. import WhugenError

from .options import (WholeRange, bars, ensure_parent, executor, executor_options, force_opt, output_dir, overwrite_opt, quiet_opt, say,
                      split_option)


@click.command("crop")
@click.argument("fullsize", type=click.Path(exists=True, file_okay=False))
@output_dir("Multi-view set folder.")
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
@click.option("--layout", type=click.Choice(["whu", "omvs", "omvs-predict"]), default="whu", show_default=True,
              help="whu: WHU-MVS units (nadir flights); omvs: WHU-OMVS crops of a rig's frames with view pairs; "
                   "omvs-predict: a rig's whole frames in the OMVS predict layout.")
@click.option("--sources", "n_sources", type=WholeRange(1, 64), default=8, show_default=True,
              help="omvs: the most sources viewpair.txt lists per reference.")
@click.option("--min-share", type=click.FloatRange(0, 1), default=0.25, show_default=True,
              help="omvs: the share of a reference crop a source must see.")
@executor_options
@overwrite_opt
@force_opt
@quiet_opt
@click.pass_context
def crop(ctx, fullsize, output, views, tile_size, stride, pairs, depth_range, fixed_range, depth_interval_m, split,
         layout, n_sources, min_share, jobs, scheduler, dask_local, overwrite, force, quiet):
    """Cut a full-size set into five-view or three-view MVS units of tiles (or, from a rig's set, the
    WHU-OMVS layout)."""
    from ..steps.crop import CropConfig, crop as run_crop

    if layout != "whu":
        from .options import explicit
        given = explicit(ctx, ("views", "stride", "pairs", "depth_range", "fixed_range", "depth_interval_m"))
        if given:
            raise WhugenError(f"{', '.join(given)}: WHU-MVS options; --layout {layout} takes --tile-size, --sources, "
                              "--min-share and --split")
        from ..steps.omvs import OmvsConfig, crop_omvs
        cfg = OmvsConfig(tile_w=tile_size[0], tile_h=tile_size[1], n_sources=n_sources, min_share=min_share,
                         split=split_option(split), predict=layout == "omvs-predict")
        res = crop_omvs(fullsize, output, cfg, executor=executor(jobs, scheduler, dask_local), progress=bars(quiet),
                        overwrite=overwrite, force=force)
        if layout == "omvs":
            say(f"{output}: " + "; ".join(f"{s}: {len(v['areas'])} areas, {v['crops']} crops"
                                          for s, v in res["splits"].items())
                + (f"; {len(res['skipped_crops'])} crops without enough depth not written" if res["skipped_crops"]
                   else "")
                + (f"; {len(res['areas_without_pairs'])} areas without view pairs left out of index.txt "
                   f"({', '.join(res['areas_without_pairs'][:4])})" if res.get("areas_without_pairs") else ""))
        else:
            say(f"{output}: {res['frames']} frames in the predict layout" + (f", DSM {res['dsm']}" if res["dsm"] else ""))
        return

    cfg = CropConfig(views=int(views), tile_w=tile_size[0], tile_h=tile_size[1],
                     stride_x=stride[0] if stride else None, stride_y=stride[1] if stride else None,
                     pairs=pairs, depth_range=depth_range, fixed_range_m=fixed_range,
                     depth_interval_m=depth_interval_m, split=split_option(split))
    res = run_crop(fullsize, output, cfg, executor=executor(jobs, scheduler, dask_local), progress=bars(quiet),
                   overwrite=overwrite, force=force)
    for name, u in res["per_unit"].items():
        say(f"  {name}: {u['split']:5s} region {u['region']}, {u['tiles']} tiles, valid depth "
            f"{u['valid_depth_share']:.1%}, depth {u['depth_range_m']} m")
    say(f"{output}: {res['units']} units, {res['tiles']} tiles ("
        + ", ".join(f"{s}: {len(v['units'])} units, {v['tiles']} tiles" for s, v in res["splits"].items())
        + f"); {res['skipped']} units already complete")


@click.command("stereo")
@click.argument("fullsize", type=click.Path(exists=True, file_okay=False))
@output_dir("Stereo set folder.")
@click.option("--tile-size", type=(int, int), default=(768, 384), show_default=True, metavar="W H")
@click.option("--stride", type=(int, int), default=None, metavar="SX SY")
@click.option("--split", "split", default=None, help="Region ids per split, e.g. 'train=1,4,5,6;test=2,3'.")
@click.option("--pairs", type=click.Choice(["strip", "overlap"]), default="strip", show_default=True,
              help="strip: adjacent images of each strip; overlap: every pair that overlaps by --min-overlap.")
@click.option("--min-overlap", type=float, default=0.3, show_default=True,
              help="The least share of the left image the right one sees; smaller pairs are reported, not made.")
@executor_options
@overwrite_opt
@force_opt
@quiet_opt
def stereo(fullsize, output, tile_size, stride, split, pairs, min_overlap, jobs, scheduler, dask_local, overwrite,
           force, quiet):
    """Make full-size disparity maps and the stereo set from adjacent images of each strip (pairs that are not
    epipolar are rectified)."""
    from ..steps.stereo import StereoConfig, stereo as run_stereo

    cfg = StereoConfig(tile_w=tile_size[0], tile_h=tile_size[1], stride_x=stride[0] if stride else None,
                       stride_y=stride[1] if stride else None, split=split_option(split), pairs=pairs,
                       min_overlap=min_overlap)
    res = run_stereo(fullsize, output, cfg, executor=executor(jobs, scheduler, dask_local), progress=bars(quiet),
                     overwrite=overwrite, force=force)
    say(f"{output}: {res['pairs']} pairs, {res['tiles']} tiles, {res['dropped_pixels']} pixels outside "
        f"(0, 256) dropped; {res['skipped']} pairs already complete"
        + (f"; {len(res['too_little_overlap'])} pairs overlap too little (stereo_report.json)"
           if res.get("too_little_overlap") else "")
        + (f"; {len(res['pairs_without_tiles'])} pairs gave no tile ({', '.join(res['pairs_without_tiles'][:4])})"
           if res.get("pairs_without_tiles") else ""))


@click.command("check")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--report", type=click.Path(dir_okay=False), default=None, help="JSON report (default: PATH/check_report.json).")
@click.option("--png", type=click.Path(dir_okay=False), default=None, help="Picture of a few tiles (default: PATH/check.png).")
@click.option("--manifest", "manifest_only", is_flag=True,
              help="Only verify PATH against its manifest.json (every file's size and SHA-256).")
@click.option("--quiet", is_flag=True, help="Print failures only.")
def check(path, report, png, manifest_only, quiet):
    """Check a full-size, multi-view or stereo set against the WHU format and measure its ground truth.

    Exits 1 when a check fails."""
    from ..dataset.check import check as run_check, format_report

    if manifest_only:
        from ..manifest import format_verification, verify_manifest
        v = verify_manifest(path)
        if not quiet or not v["ok"]:
            click.echo(format_verification(v))
        if not v["ok"]:
            sys.exit(1)
        return
    rep = run_check(path, report, png)
    if not quiet or not rep.ok:
        click.echo(format_report(rep))
    if not rep.ok:
        sys.exit(1)


@click.command("export")
@click.argument("path", type=click.Path(exists=True, file_okay=False))
@click.option("--format", "fmt", type=click.Choice(["mvsnet", "colmap"]), required=True,
              help="mvsnet: the BlendedMVS layout; colmap: a COLMAP text model with the known poses.")
@output_dir("Export folder.")
@quiet_opt
def export(path, fmt, output, quiet):
    """Export a full-size set (or, for mvsnet, a multi-view set) for other MVS tools."""
    from ..steps.export import export as run_export

    res = run_export(path, output, fmt)
    say(f"{output}: {fmt} export, " + ", ".join(f"{k} {v}" for k, v in res.items()))


@click.command("preview")
@click.argument("path", type=click.Path(exists=True))
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="The scene, for a plan file (or a full-size set rendered from memory).")
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Draw this flight's frustums over a scene.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="PNG to write.")
@quiet_opt
def preview(path, scene_dir, plan_file, output, quiet):
    """Pictures of a scene (with a flight's camera frustums), a plan, or a dataset, as PNGs."""
    from ..preview import preview as run_preview

    ensure_parent(output)
    for p in run_preview(path, output, scene_dir, plan_file):
        say(f"wrote {p}")


@click.command("fuse")
@click.argument("set_path", type=click.Path(exists=True, file_okay=False))
@output_dir("Folder for points.ply (and dsm.tif).")
@click.option("--depths", type=click.Path(exists=True, file_okay=False), default=None,
              help="Fuse these predicted depths (the folder of `whugen rednet predict`) instead of the ground truth.")
@click.option("--dsm-gsd", type=float, default=None, help="Also write the fused DSM (dsm.tif) with cells of this size (m).")
@click.option("--min-views", type=WholeRange(1, 64), default=2, show_default=True,
              help="Views (the reference among them) a point must be consistent in.")
@click.option("--stride", type=WholeRange(1, 64), default=2, show_default=True, help="Use every STRIDE-th pixel.")
@quiet_opt
def fuse(set_path, output, depths, dsm_gsd, min_views, stride, quiet):
    """Fuse a set's depth maps into a point cloud (consistent across views) and a DSM GeoTIFF."""
    from ..steps.fuse import fuse as run_fuse

    res = run_fuse(set_path, output, depths=depths, dsm_gsd=dsm_gsd, min_views=min_views, stride=stride,
                   progress=bars(quiet))
    say(f"{output}: {res['points']:,} points from {res['references']} references ({res['kept_share']:.1%} of their "
        "pixels consistent)" + (f", DSM {res['dsm']} ({res['dsm_valid_share']:.1%} of cells filled)"
                                if "dsm" in res else ""))
