"""`whugen view`."""
from __future__ import annotations

import click

from .options import WholeRange, load_scene, say


#: the largest window or screenshot side (VTK's off-screen buffers beyond it fail inside the library)
MAX_WINDOW_PX = 8192


@click.command("view")
@click.argument("scene_dir", type=click.Path(exists=True, file_okay=False), required=False)
@click.option("--plan", "plan_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Draw this flight's frustums and footprints.")
@click.option("--set", "fullsize", type=click.Path(exists=True, file_okay=False), default=None,
              help="A full-size set: its plan, and the --frames' depths as point clouds.")
@click.option("--frames", default=None, metavar="A,B,...", help="Frames of --set to back-project (default: the "
              "first reference of viewpair.txt and its first two sources).")
@click.option("--mvs", type=click.Path(exists=True, file_okay=False), default=None,
              help="A multi-view set: with --unit, that unit's views back-projected, a colour each.")
@click.option("--unit", default=None, metavar="NAME", help="The unit of --mvs to show.")
@click.option("--stride", type=WholeRange(1, 256), default=8, show_default=True,
              help="Back-project every STRIDE-th pixel.")
@click.option("--from", "from_name", default=None, metavar="NAME", help="Look through planned camera NAME.")
@click.option("--screenshot", type=click.Path(dir_okay=False), default=None,
              help="Render off-screen into this PNG instead of opening a window (no display needed).")
@click.option("--size", "window_size", type=(int, int), default=(1280, 900), show_default=True, metavar="W H",
              help=f"Window or screenshot size, pixels (16 to {MAX_WINDOW_PX} a side).")
def view(scene_dir, plan_file, fullsize, mvs, unit, frames, stride, from_name, screenshot, window_size):
    """Look at a scene, a flight and a set's depths in 3D (pyvista: pip install 'whugen[view]')."""
    from pathlib import Path

    from .. import WhugenError
    from ..flight import FlightPlan
    from ..view import build, require_pyvista, screenshot as shoot

    from ..settings import Int
    for side in window_size:                # VTK aborts the process on a window it cannot allocate
        Int(16, MAX_WINDOW_PX)(side, "--size")
    require_pyvista()
    if scene_dir is None and fullsize is None and mvs is None:
        raise WhugenError("whugen view needs a scene folder, --set FULLSIZE or --mvs MVS --unit NAME")
    if (mvs is None) != (unit is None):
        raise WhugenError("--mvs and --unit go together")
    plan = None
    if plan_file:
        plan = FlightPlan.load(plan_file)
    elif fullsize and (Path(fullsize) / "plan.yaml").is_file():
        plan = FlightPlan.load(Path(fullsize) / "plan.yaml")
    names = [f.strip() for f in frames.split(",") if f.strip()] if frames else []
    if fullsize and not names:
        lines = (Path(fullsize) / "viewpair.txt").read_text().split("\n")
        tok = lines[2].split() if len(lines) > 2 else []
        names = tok[0:6:2]
    cam = plan.camera(from_name) if (from_name and plan) else None
    if from_name and plan is None:
        raise WhugenError("--from names a planned camera: give --plan or --set")
    sc = load_scene(scene_dir) if scene_dir else None
    kw = dict(scene=sc, plan=plan, fullsize=fullsize, frames=names, window_size=window_size, from_camera=cam,
              stride=stride, mvs=mvs, unit=unit)
    if screenshot:
        shoot(screenshot, **kw)
        say(f"wrote {screenshot}")
    else:
        import os
        import sys
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise WhugenError("no display to open a window on (DISPLAY is not set): use --screenshot FILE")
        build(**kw).show()
