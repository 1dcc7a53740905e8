"""`whugen plan`."""
from __future__ import annotations

import click

from .options import ensure_parent, flight_config, flight_options, load_scene, quiet_opt, say


@click.command()
@click.option("--scene", "scene_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="Scene folder (its bounds and ground height are the defaults).")
@flight_options
@click.option("-o", "--output", type=click.Path(dir_okay=False), required=True, help="Plan file (YAML).")
@click.option("--plot", type=click.Path(dir_okay=False), default=None,
              help="PNG of the footprints over the height map (default: beside the plan).")
@quiet_opt
def plan(scene_dir, output, plot, quiet, **kw):
    """Plan a flight: strips of named nadir cameras (SSS_N)."""
    from ..flight import plan_flight, plot_plan
    from ..render.ortho import height_map

    cfg = flight_config(kw)
    sc = load_scene(scene_dir) if scene_dir else None
    p = plan_flight(cfg, sc.area_xy if sc else None, sc.ground_z_m if sc else None)
    out = ensure_parent(output)
    p.save(out)
    plot = ensure_parent(plot) if plot else out.with_suffix(".png")
    hm, ext = height_map(sc, max(1.0, (sc.bounds_xy[2] - sc.bounds_xy[0]) / 600)) if sc else (None, None)
    plot_plan(p, plot, hm, ext)
    c = p.config
    say(f"wrote {out} and {plot}: {len(p.images)} images in {p.n_strips} strips, f = {c.f_px:g} px, "
        f"base {c.base_px:g} px ({c.base_m:g} m), strip spacing {c.spacing_px:g} px ({c.spacing_m:g} m)")
    from ..recipe import estimate_flight        # what the default steps would write of this flight
    from ..steps.crop import CropConfig
    from ..steps.render import RenderSettings
    from ..steps.stereo import StereoConfig
    settings = RenderSettings()
    if sc is not None:
        from ..render.lighting import default_lighting
        settings.lighting = default_lighting(sc.meta, settings.renderer)
    est = estimate_flight(p, settings, sc, CropConfig(), StereoConfig() if p.rig is None else None)
    say(f"rendered, cropped and paired with the default settings: {est.summary(out.parent)}")
    for ln in est.lines():
        say(ln)
