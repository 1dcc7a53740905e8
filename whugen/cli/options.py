"""Options and helpers shared by the commands (named the same everywhere, as in rasterio's `rio`)."""
from __future__ import annotations

import logging
from pathlib import Path

import click

from .. import WhugenError

LOG = logging.getLogger("whugen")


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


def output_dir(help_text: str, required: bool = True):
    return click.option("-o", "--output", type=click.Path(file_okay=False), required=required, help=help_text)


def _quiet(ctx, param, value):
    if value:
        logging.getLogger("whugen").setLevel(logging.WARNING)
    return value


quiet_opt = click.option("-q", "--quiet", is_flag=True, callback=_quiet,
                         help="No progress bars and no messages but errors.")
overwrite_opt = click.option("--overwrite", is_flag=True,
                             help="Make the output again from these inputs, replacing what the folder holds.")

force_opt = click.option("--force", is_flag=True,
                         help="Start even where the estimate of what will be written exceeds the free space.")

FLIGHT_PARAMS = ("height_agl_m", "gsd_m", "image_size", "forward_overlap", "side_overlap", "strips",
                 "images_per_strip", "area", "ground_z_m", "rig", "serpentine", "crab_deg", "position_noise_m",
                 "attitude_noise_deg", "noise_seed")


def _parse_rig(ctx, param, value):
    """--rig NAME, or --rig FILE.yaml holding a rig block (see whugen.rig)."""
    if value is None:
        return None
    if value.lower().endswith((".yaml", ".yml")):
        import yaml
        try:
            doc = yaml.safe_load(Path(value).read_text())
        except (OSError, yaml.YAMLError) as e:
            raise click.BadParameter(f"{value}: cannot read the rig block ({str(e).splitlines()[0]})") from None
        doc = doc.get("rig", doc) if isinstance(doc, dict) else doc
        from ..rig import parse_rig
        parse_rig(doc, value)
        return doc
    return value


def flight_options(fn):
    """The flight options shared by `plan` and `render`."""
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
        click.option("--rig", callback=_parse_rig, default=None, metavar="NAME|FILE",
                     help="A camera rig: oblique5 (the WHU-OMVS five cameras), or a YAML file with a rig block."),
        click.option("--serpentine", is_flag=True, help="Fly the strips in alternate directions (return strips "
                     "turned 180 degrees), as real surveys do."),
        click.option("--crab", "crab_deg", type=float, default=0.0, help="Crab angle, degrees (added to kappa)."),
        click.option("--position-noise", "position_noise_m", type=float, default=0.0,
                     help="Seeded noise on the projection centres, metres (one sigma per axis)."),
        click.option("--attitude-noise", "attitude_noise_deg", type=float, default=0.0,
                     help="Seeded noise on phi, omega, kappa, degrees (one sigma)."),
        click.option("--noise-seed", type=int, default=0, help="Seed of the position and attitude noise."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def explicit(ctx: click.Context, names) -> list[str]:
    """The options among ``names`` the user gave on the command line (not defaults), as --flag names."""
    got = []
    for nm in names:
        src = ctx.get_parameter_source(nm)
        if src is not None and src.name not in ("DEFAULT", "DEFAULT_MAP"):
            opt = next((p for p in ctx.command.params if p.name == nm), None)
            got.append(opt.opts[0] if opt is not None else nm)
    return got


def flight_config(kw):
    from ..flight import FlightConfig

    w, h = kw.pop("image_size")
    return FlightConfig(height_agl_m=kw.pop("height_agl_m"), gsd_m=kw.pop("gsd_m"), width_px=w, height_px=h,
                        forward_overlap=kw.pop("forward_overlap"), side_overlap=kw.pop("side_overlap"),
                        strips=kw.pop("strips"), images_per_strip=kw.pop("images_per_strip"),
                        area_xy=kw.pop("area"), ground_z_m=kw.pop("ground_z_m"), rig=kw.pop("rig", None),
                        serpentine=kw.pop("serpentine", False), crab_deg=kw.pop("crab_deg", 0.0),
                        position_noise_m=kw.pop("position_noise_m", 0.0),
                        attitude_noise_deg=kw.pop("attitude_noise_deg", 0.0), noise_seed=kw.pop("noise_seed", 0))


class WholeRange(click.IntRange):
    """click's IntRange, whose refusal of a word says it is not a whole number (click says "not a valid
    integer range", which reads as if a range were asked for)."""

    def convert(self, value, param, ctx):
        if isinstance(value, str):
            try:
                int(value.strip())
            except ValueError:
                self.fail(f"{value!r} is not a whole number", param, ctx)
        return super().convert(value, param, ctx)


def _remember_png_level(ctx, param, value):
    ctx.meta["whugen_png_level"] = value
    return value


def executor_options(fn):
    """--jobs, --scheduler and --dask-local: where a step's tasks run; --png-level: how they write PNGs."""
    opts = [
        click.option("--jobs", type=WholeRange(1, 256), default=None,
                     help="Local worker processes (default 1, or the recipe's)."),
        click.option("--scheduler", default=None, metavar="ADDRESS",
                     help="Run the tasks on this Dask scheduler (tcp://host:8786); the output folder must be "
                          "on a file system every worker shares."),
        click.option("--dask-local", type=WholeRange(1, 256), default=None, metavar="N",
                     help="Start a Dask LocalCluster of N worker processes and run the tasks there."),
        click.option("--png-level", type=WholeRange(1, 9), default=None, expose_value=False,
                     callback=_remember_png_level, metavar="1-9",
                     help="zlib level of the PNGs written (9: the smallest files, slowest); default: whugen's "
                          "fast writers (docs/performance.md, \"PNG levels\")."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def executor(jobs, scheduler, dask_local, default_jobs: int = 1):
    from ..parallel import ExecutorConfig

    ctx = click.get_current_context(silent=True)
    level = ctx.meta.get("whugen_png_level") if ctx is not None else None
    ex = ExecutorConfig(jobs=jobs or default_jobs, scheduler=scheduler, dask_local=dask_local, png_level=level)
    ex.validate()
    return ex


def split_option(value):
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


def load_scene(path):
    """A Scene, or for a tiled store a TiledScene (metadata now, geometry per camera)."""
    from ..scene.core import open_scene
    return open_scene(path)


def ensure_parent(path) -> Path:
    from ..formats.atomic import ensure_writable_dir
    path = Path(path)
    ensure_writable_dir(path.parent if str(path.parent) else Path("."))
    return path


def say(msg: str) -> None:
    """A message for the user (stderr, unless --quiet / -q)."""
    LOG.info(msg)


OPEN_BARS: list = []


def close_bars() -> None:
    """End every bar (with its newline), so that a message after it starts on a line of its own."""
    while OPEN_BARS:
        OPEN_BARS.pop().close()


class Bars:
    """The CLI's side of the library's progress callback: one tqdm bar (stderr, with rate and time left)
    per step description, closed when the step is done."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.bars = {}
        OPEN_BARS.append(self)

    def __call__(self, desc: str, done: int, total: int, unit: str) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm

        bar = self.bars.get(desc)
        if bar is None or (done == 0 and bar.n > 0):
            if bar is not None:
                bar.close()
            if done >= total and total == 0:
                return
            bar = self.bars[desc] = tqdm(total=total or None, desc=desc, unit=unit, dynamic_ncols=True,
                                         mininterval=0.5, leave=True)
        bar.n = done
        bar.refresh()
        if total and done >= total:
            bar.close()
            self.bars.pop(desc, None)

    def close(self):
        for b in self.bars.values():
            b.close()
        self.bars.clear()


def bars(quiet: bool) -> Bars:
    """Progress bars, unless --quiet (or -q) asked for errors only."""
    return Bars(enabled=not quiet and logging.getLogger("whugen").getEffectiveLevel() <= logging.INFO)
