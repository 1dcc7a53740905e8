"""`whugen render` and `whugen sample`."""
from __future__ import annotations

from pathlib import Path

import click

from .. import WhugenError
from .options import (WholeRange, FLIGHT_PARAMS, bars, executor, executor_options, explicit, flight_config, flight_options,
                      force_opt, load_scene, output_dir, overwrite_opt, quiet_opt, say)

DEFAULT_SCENE_HELP = ("Scene folder. Without it, the built-in town (0.8 x 0.8 km, seed 0, what `whugen demo` "
                      "renders) is built once into OUTPUT/scene and rendered.")


def builtin_scene(out: Path, overwrite: bool = False) -> Path:
    """OUT/scene: the built-in town, built there the first time (a complete store is reused). A folder that
    holds another kind of output, or a render of another scene, is refused before anything is built."""
    import json

    from .. import WhugenError
    from ..formats.atomic import FOLDER_KINDS, folder_kind, step_folder
    from ..scene.synth import SynthConfig, build_town

    folder = Path(out) / "scene"
    kind = folder_kind(out)
    if kind not in (None, "render"):
        if not overwrite:
            raise WhugenError(f"{out}: holds a {FOLDER_KINDS[kind][1]}, not a full-size set; choose another folder, "
                              "or --overwrite to replace what it holds")
        with step_folder(out, "render", "render", overwrite=True):      # emptied now: the town goes in after
            pass
    if kind == "render" and not overwrite:
        try:
            made_from = json.loads((Path(out) / "render.json").read_text()).get("scene_path")
        except (OSError, ValueError, AttributeError):
            made_from = None
        if made_from and Path(made_from) != folder.resolve():
            raise WhugenError(f"{out}: already holds a render of another scene ({made_from}); give --scene "
                              f"{made_from} to resume it, or --overwrite to render the built-in town in its place")
    if not (folder / "scene.json").is_file():
        say(f"building the built-in town into {folder}")
        build_town(folder, SynthConfig())
    return folder


def parse_settings(text: str | None, option: str) -> dict | None:
    """'k=v,k=v' -> {k: int or float}; a one-line error for anything else."""
    if text is None:
        return None
    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        k, eq, v = item.partition("=")
        if not eq or not k.strip():
            raise WhugenError(f"{option}: expected KEY=VALUE items separated by commas, got {item!r}")
        try:
            out[k.strip()] = int(v) if v.strip().lstrip("+-").isdigit() else float(v)
        except ValueError:
            raise WhugenError(f"{option}: {k.strip()} must be a number, got {v!r}") from None
    return out


@click.command()
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help=DEFAULT_SCENE_HELP)
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Flight plan from `whugen plan` (else the flight options plan one).")
@click.option("--cameras", "cameras_src", type=click.Path(exists=True), default=None,
              help="Render exactly these cameras: a COLMAP model folder, a BlocksExchange .xml, a folder of WHU "
                   "camera files or a whugen plan (in the scene's CRS; see docs/cameras.md).")
@click.option("--photos", "photos_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="The real photos of --cameras: the set's images become them, undistorted to its pinholes.")
@flight_options
@output_dir("Full-size set folder.")
@click.option("--renderer", type=click.Choice(["raster", "raycast", "points"]), default="raster", show_default=True,
              help="raster: z-buffer (default); raycast: Embree; points: the paper's point grid (needs --points).")
@click.option("--points", "points_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="Point folder from `whugen sample`, for --renderer points.")
@click.option("--antialias", type=WholeRange(1, 8), default=1, show_default=True,
              help="Brute-force RGB supersampling per axis, box-filtered: the reference for --filter area "
                   "(depth stays point-sampled).")
@click.option("--filter", "texture_filter", type=click.Choice(["area", "point"]), default="area", show_default=True,
              help="area: textures integrated over each pixel's footprint and edges mixed from their coverage, "
                   "as a camera records them; point: one texture lookup at each pixel centre (whugen's images "
                   "before filtering). Depth and layers are exact either way.")
@click.option("--response", "response", default="srgb", show_default=True, metavar="srgb | gamma:G | TABLE.csv",
              help="The camera's response from linear light to the stored bytes: sRGB, a gamma (encoded = "
                   "linear^(1/G)) or a CSV table of linear,encoded rows (docs/conventions.md, \"Light\").")
@click.option("--exposure", "exposure_stops", type=float, default=0.0, show_default=True, metavar="STOPS",
              help="One exposure for the whole flight, in stops (light times 2^STOPS before the response).")
@click.option("--interval", "depth_interval_m", type=float, default=0.1, show_default=True,
              help="DEPTH_INTERVAL written to camera files, metres.")
@click.option("--layers", default=None, metavar="LIST",
              help="More ground truth: semantic, instance, normals, visibility (comma-separated, or all); "
                   "visibility is made by crop and stereo.")
@click.option("--lens", "lens", type=click.Choice(["pinhole", "distorted"]), default="pinhole", show_default=True,
              help="With --cameras: pinhole writes the WHU pinholes (distorted sources undistorted); distorted "
                   "writes images and depth in each camera's own distorted pixel grid, its lens in "
                   "Cams/<name>.lens.json.")
@click.option("--sensor", "sensor", default=None, metavar="K=V,...",
              help="A sensor model, e.g. 'vignetting=0.3,psf_sigma_px=0.7,read_noise_dn=2,jpeg_quality=90' "
                   "(docs/conventions.md, \"Sensor and haze\"); the ground truth stays exact.")
@click.option("--haze", "haze_per_km", type=float, default=None, metavar="BETA",
              help="Haze by distance: extinction per km of slant range (colour 200 208 220).")
@click.option("--sun", "sun", default="auto", metavar="AZ,EL[,AMBIENT] | TIME | none | auto", show_default=True,
              help="Light the images: auto lights the built-in town's aerial look with the default sun (135, 45) "
                   "and leaves every other scene unlit; none: unlit; or a sun at azimuth AZ (degrees clockwise "
                   "from north) and elevation EL, or the "
                   "sun of an ISO 8601 TIME (e.g. 2026-06-21T04:00:00Z) over the scene, with exact cast shadows "
                   "and a sky term (AMBIENT, default 0.35); view-independent, so the ground truth stays exact "
                   "(docs/conventions.md, \"Lighting\").")
@click.option("--float-depth/--no-float-depth", "float_depth", default=None,
              help="Also write float32 depths (DepthsFloat/); default: on for flights that are not straight "
                   "nadir strips, whose stereo pairs are rectified from them.")
@click.option("--far", "far_m", type=float, default=None,
              help="Surfaces farther than this (m) are sky: no depth (for views towards the horizon).")
@executor_options
@overwrite_opt
@force_opt
@quiet_opt
@click.pass_context
def render(ctx, scene_dir, plan_file, cameras_src, photos_dir, output, renderer, points_dir, antialias, texture_filter,
           response, exposure_stops, depth_interval_m,
           layers, lens, sensor, haze_per_km, sun, float_depth, far_m, jobs, scheduler, dask_local, overwrite, force,
           quiet, **kw):
    """Render RGB, 16-bit depth and camera files for every planned image (resumes by default).

    `whugen render --strips 11 -o OUT` renders the paper's 11 strips over the built-in town."""
    from ..flight import FlightPlan, plan_flight
    from ..render.lighting import parse_sun
    from ..steps.render import RenderSettings, render_flight, scene_identity

    progress = bars(quiet)
    settings = RenderSettings(renderer, antialias, depth_interval_m, layers=layers or (), far_m=far_m,
                              photos=str(Path(photos_dir).resolve()) if photos_dir else None,
                              float_depth=float_depth, lens=lens, sensor=parse_settings(sensor, "--sensor"),
                              haze=None if haze_per_km is None else {"beta_per_km": haze_per_km},
                              lighting=None if sun == "auto" else parse_sun(sun), texture_filter=texture_filter,
                              response=response, exposure_stops=exposure_stops)
    settings.validate()
    if plan_file and cameras_src:
        raise WhugenError("--plan and --cameras both give the cameras: use one")
    fixed = plan_file or cameras_src
    if fixed:
        given = explicit(ctx, FLIGHT_PARAMS)
        if given:
            raise WhugenError(f"{', '.join(given)} cannot be combined with --{'plan' if plan_file else 'cameras'}: "
                              f"{fixed} fixes the flight; change it or leave the flight options out")
    if photos_dir and not cameras_src:
        raise WhugenError("--photos needs --cameras (the cameras that took them)")
    cfg = flight_config(kw)
    if not fixed:
        cfg.validate()
    if scene_dir is None:
        scene_dir = builtin_scene(output, overwrite)
    sc = load_scene(scene_dir)
    if sun != "auto" and settings.lighting is not None:     # a time the scene cannot place, said as --sun
        from ..render.lighting import check_sun_option
        check_sun_option(settings.lighting, sc.meta)
    if sun == "auto" and not photos_dir:    # the built-in town's aerial look is sunlit (real photos are not
        from ..render.lighting import default_lighting      # rendered); every other scene unlit
        settings.lighting = default_lighting(sc.meta, renderer)
        settings.validate()
    if cameras_src:
        import numpy as np

        from ..camsource import plan_from_cameras
        p = plan_from_cameras(cameras_src, sc.bounds_xy, sc.ground_z_m,
                              np.asarray(sc.meta.get("origin", [0.0, 0.0, 0.0]), np.float64))
    else:
        p = FlightPlan.load(plan_file) if plan_file else plan_flight(cfg, sc.area_xy, sc.ground_z_m)
    if renderer == "points" and points_dir is None:
        raise WhugenError("--renderer points needs --points FOLDER (made by `whugen sample`)")
    ex = executor(jobs, scheduler, dask_local)
    tiled = hasattr(sc, "tiles")
    source = points_dir if renderer == "points" else (scene_dir if ex.parallel or tiled else sc)
    res = render_flight(source, p, output, settings, executor=ex, progress=progress, overwrite=overwrite,
                        scene_zmin_m=float(sc.bounds[0, 2]), scene_meta=sc.meta,
                        scene_id=scene_identity(points_dir if renderer == "points" else scene_dir),
                        scene_path=scene_dir, force=force, loaded_scene=sc)
    empty = f", {res['mean_empty_share']:.3%} of pixels empty" if res["mean_empty_share"] is not None else ""
    say(f"{res['out']}: {res['rendered']} frames rendered, {res['skipped']} already complete, "
        f"{res['seconds']:.1f} s{empty}")
    if res["empty_frames"] and p.rig is not None:      # an oblique camera over the scene's edge sees sky:
        say(f"{len(res['empty_frames'])} frames see nothing of the scene (sky): "     # reported, cut into no crop
            + ", ".join(res["empty_frames"][:8]) + (" ..." if len(res["empty_frames"]) > 8 else ""))
    elif res["empty_frames"]:
        raise WhugenError(f"frames that see nothing of the scene: {', '.join(res['empty_frames'])}")


@click.command("sample")
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), required=True)
@click.option("--spacing", "spacing_m", type=float, default=0.06, show_default=True, help="Grid spacing, metres.")
@click.option("--tile", "tile_m", type=float, default=100.0, show_default=True, help="Scene tile size, metres.")
@click.option("--format", "fmt", type=click.Choice(["npy", "las", "ply", "pcd"]), default="npy", show_default=True,
              help="npy: fast binary (.npy per tile, with normals); las: LAS 1.2 (needs laspy); ply, pcd: "
                   "through Open3D, with normals and colours.")
@output_dir("Point folder.")
@executor_options
@quiet_opt
def sample(scene_dir, spacing_m, tile_m, fmt, output, jobs, scheduler, dask_local, quiet):
    """Sample the scene into the paper's coloured point grid (crossings of X, Y and Z grid lines)."""
    from ..steps.sample import sample_scene
    from ..scene.core import Scene

    info = sample_scene(Scene.load(scene_dir), output, spacing_m, tile_m, fmt, progress=bars(quiet),
                        executor=executor(jobs, scheduler, dask_local), scene_dir=scene_dir)
    say(f"{output}: {info['points']} points at {spacing_m:g} m in {len(info['tiles'])} tiles")
