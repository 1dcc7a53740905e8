"""Recipes: one YAML file names the scene, flight, renderer, crop, stereo, split and seed; `whugen run`
performs every step, resuming where it stopped.

```yaml
seed: 0
scene: {synth: {size_x_m: 800, size_y_m: 800}}     # or {path: SCENE_DIR}; tile_m: 100 stores it tiled
flight: {strips: 3, images_per_strip: 5}            # FlightConfig fields (defaults: the paper's)
render: {renderer: raster, texture_filter: area}   # RenderSettings fields
crop: {views: 5, tile_w: 768, tile_h: 384}          # CropConfig fields; null = no multi-view set
stereo: {tile_w: 768, tile_h: 384}                  # StereoConfig fields; null = no stereo set
split: {train: [1, 4, 5, 6], test: [2, 3]}          # region ids per split
rig: {name: oblique5, tilt_deg: 40}                 # a camera rig (whugen.rig); absent = one nadir camera
sensor: {vignetting: 0.3, read_noise_dn: 2}         # a sensor model (whugen.render.sensor); absent = exact
lighting: {sun_azimuth_deg: 135, sun_elevation_deg: 45}   # sun, sky, cast shadows; none (or absent) = unlit
check: true
png_level: 6                                        # zlib level of every PNG (1-9); absent = fast writers
keep: [mvs, stereo]                                 # what stays (fullsize, mvs, stereo, layers); absent = all
points: {spacing_m: 0.06, tile_m: 100}              # with render.renderer: points, the grid sampled into OUT/points
```
Without ``fullsize`` in ``keep`` the run streams (:mod:`whugen.steps.stream`): it renders the full-size set a
block at a time, cuts each block and removes the frames no later unit or pair needs.
Unknown keys and wrong types are refused with the key's path in the message.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
import types
import typing
from pathlib import Path

import yaml

from . import WhugenError
from .steps.crop import CropConfig
from .steps.stereo import StereoConfig
from .flight import FlightConfig
from .formats.atomic import read_text
from .steps.render import RenderSettings
from .scene.synth import SynthConfig, check_config
from .settings import known_keys
from .formats.png import png_level

PACKAGE_RECIPES = Path(__file__).parent / "recipes"
LOG = logging.getLogger("whugen.recipe")
TOP_KEYS = {"seed": int, "scene": dict, "flight": dict, "render": dict, "crop": (dict, type(None)),
            "stereo": (dict, type(None)), "split": (dict, type(None)), "check": bool, "jobs": int,
            "rig": (dict, str, type(None)), "sensor": (dict, type(None)), "lighting": (dict, str, type(None)),
            "png_level": (int, type(None)), "keep": (list, str, type(None)), "points": (dict, type(None))}


def _type_ok(value, hint) -> bool:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is typing.Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_type_ok(v, args[0]) for v in value)
        return len(value) == len(args) and all(_type_ok(v, a) for v, a in zip(value, args))
    if origin is dict or hint is dict:
        return isinstance(value, dict)
    if origin is list:
        return isinstance(value, list)
    return isinstance(value, hint)


def _hint_name(hint) -> str:
    return str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")


def build_dataclass(cls, data, where: str, source: str):
    """cls(**data) with every key and type checked; errors name ``source: where.key``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise WhugenError(f"{source}: {where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")}
    known_keys(data, where, names, source)
    kw = {}
    for k, v in data.items():
        if not _type_ok(v, hints[k]):
            raise WhugenError(f"{source}: {where}.{k}: expected {_hint_name(hints[k])}, got "
                              f"{type(v).__name__} {v!r}")
        kw[k] = tuple(v) if isinstance(v, list) and typing.get_origin(hints[k]) in (tuple, typing.Union) else v
    return cls(**kw)


@dataclasses.dataclass
class PointsConfig:
    """The point grid of a points-renderer run (``whugen sample``'s settings)."""
    spacing_m: float = 0.06
    tile_m: float = 100.0


@dataclasses.dataclass
class Recipe:
    seed: int = 0
    scene_path: str | None = None
    synth: SynthConfig | None = None
    #: store the built scene in square tiles of this size (m): renders load only what a camera sees
    scene_tile_m: float | None = None
    flight: FlightConfig = dataclasses.field(default_factory=FlightConfig)
    render: RenderSettings = dataclasses.field(default_factory=RenderSettings)
    crop: CropConfig | None = dataclasses.field(default_factory=CropConfig)
    stereo: StereoConfig | None = dataclasses.field(default_factory=StereoConfig)
    split: dict | None = None
    check: bool = True
    jobs: int = 1
    #: the zlib level of every PNG the run writes (1-9; None: whugen's fast writers)
    png_level: int | None = None
    #: what the run keeps (whugen.steps.stream.KEEPABLE); None: everything it makes
    keep: tuple[str, ...] | None = None
    #: the paper's point grid that ``render.renderer: points`` draws, sampled into OUT/points first
    points: PointsConfig = dataclasses.field(default_factory=PointsConfig)
    source: str = "<recipe>"
    #: the recipe as it was read (for manifests)
    data: dict = dataclasses.field(default_factory=dict)


def parse_recipe(data: dict, source: str = "<recipe>") -> Recipe:
    if not isinstance(data, dict):
        raise WhugenError(f"{source}: a recipe is a mapping of {', '.join(TOP_KEYS)}")
    known_keys(data, "", TOP_KEYS, source)
    for k, v in data.items():
        want = TOP_KEYS[k]
        if not isinstance(v, want) or (want is int and isinstance(v, bool)):
            names = " or ".join(t.__name__ for t in (want if isinstance(want, tuple) else (want,)))
            raise WhugenError(f"{source}: {k}: expected {names}, got {type(v).__name__} {v!r}")
    seed = data.get("seed", 0)
    # the provenance every manifest records: what the data are made from (what a run keeps changes no byte
    # of what it keeps, so a streamed set's manifests are a whole run's)
    r = Recipe(seed=seed, source=source, check=data.get("check", True), jobs=data.get("jobs", 1),
               png_level=data.get("png_level"),
               data=json.loads(json.dumps({k: v for k, v in data.items() if k != "keep"})))
    if r.png_level is not None and not 1 <= r.png_level <= 9:
        raise WhugenError(f"{source}: png_level must be 1 to 9 (zlib's levels), got {r.png_level!r}")
    scene = data.get("scene", {"synth": {}})
    known_keys(scene, "scene", ("synth", "path", "tile_m"), source)
    if "tile_m" in scene:
        tm = scene["tile_m"]
        if isinstance(tm, bool) or not isinstance(tm, (int, float)) or not tm > 0:
            raise WhugenError(f"{source}: scene.tile_m: expected a number > 0, got {tm!r}")
        r.scene_tile_m = float(tm)
    if ("synth" in scene) == ("path" in scene):
        raise WhugenError(f"{source}: scene: give exactly one of synth or path")
    if "path" in scene:
        if not isinstance(scene["path"], str):
            raise WhugenError(f"{source}: scene.path: expected str, got {type(scene['path']).__name__}")
        r.scene_path = scene["path"]
    else:
        syn = dict(scene["synth"] or {})
        if "seed" in syn:
            raise WhugenError(f"{source}: scene.synth.seed: the seed is the recipe's top-level 'seed'")
        r.synth = build_dataclass(SynthConfig, {**syn, "seed": seed}, "scene.synth", source)
        try:                                # sizes, detail, materials: refused before any work
            check_config(r.synth)
        except WhugenError as e:
            raise WhugenError(f"{source}: scene.synth: {e}") from None
    r.flight = build_dataclass(FlightConfig, data.get("flight"), "flight", source)
    if data.get("rig") is not None:         # the top-level rig block (or name) is the flight's rig
        if r.flight.rig is not None:
            raise WhugenError(f"{source}: rig: given both at the top level and in flight")
        from .rig import parse_rig
        parse_rig(data["rig"], f"{source}: rig")
        r.flight.rig = data["rig"]
    r.render = build_dataclass(RenderSettings, data.get("render"), "render", source)
    if data.get("sensor") is not None:      # the top-level sensor block, seeded by the recipe's seed
        if r.render.sensor is not None:
            raise WhugenError(f"{source}: sensor: given both at the top level and in render")
        r.render.sensor = {"seed": seed, **data["sensor"]}
    light = data.get("lighting")
    if isinstance(light, str) and light.strip().lower() != "none":
        raise WhugenError(f"{source}: lighting: a mapping of LightingConfig fields, or none; got {light!r}")
    if isinstance(light, dict):             # the top-level lighting block
        if r.render.lighting is not None:
            raise WhugenError(f"{source}: lighting: given both at the top level and in render")
        from .render.lighting import LightingConfig
        try:
            r.render.lighting = LightingConfig.of(light).to_dict()
        except WhugenError as e:
            raise WhugenError(f"{source}: {e}") from None
    split = data.get("split")
    if split is not None:
        for k, v in split.items():
            if not isinstance(v, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in v):
                raise WhugenError(f"{source}: split.{k}: expected a list of region ids, got {v!r}")
    r.split = split
    r.crop = None if "crop" in data and data["crop"] is None else \
        build_dataclass(CropConfig, {**(data.get("crop") or {}), **({"split": split} if split else {})}, "crop", source)
    r.stereo = None if "stereo" in data and data["stereo"] is None else \
        build_dataclass(StereoConfig, {**(data.get("stereo") or {}), **({"split": split} if split else {})},
                        "stereo", source)
    if data.get("points") is not None:
        if r.render.renderer != "points":
            raise WhugenError(f"{source}: points: a point grid is drawn only by render.renderer: points "
                              f"(this recipe renders with {r.render.renderer})")
        r.points = build_dataclass(PointsConfig, data["points"], "points", source)
        for k in ("spacing_m", "tile_m"):
            v = getattr(r.points, k)
            if not (math.isfinite(v) and v > 0):
                raise WhugenError(f"{source}: points.{k}: expected a number > 0, got {v!r}")
    if data.get("keep") is not None:
        apply_keep(r, data["keep"], f"{source}: keep")
    try:            # every setting's one-line error names the recipe it came from
        r.flight.validate()
        r.render.validate()
        if r.crop:
            r.crop.validate()
        if r.stereo:
            r.stereo.validate()
    except WhugenError as e:
        if str(e).startswith(str(source)):
            raise
        raise WhugenError(f"{source}: {e}") from None
    return r


def apply_keep(r: Recipe, value, source: str) -> None:
    """Set what ``r`` keeps (``keep:``, or ``whugen run --keep``), refused in one line where it names what
    the recipe does not make or leaves out what it must keep; a step whose output is not kept is not run."""
    from .steps.stream import parse_keep
    keep = parse_keep(value, source)
    made = {"fullsize": True, "mvs": r.crop is not None, "stereo": r.stereo is not None}
    for k in ("mvs", "stereo"):
        if k in keep and not made[k]:
            raise WhugenError(f"{source}: keeps {k}, but the recipe makes none ({'crop' if k == 'mvs' else k}: null)")
    if not any(k in keep for k in ("fullsize", "mvs", "stereo")):
        raise WhugenError(f"{source}: keeps none of the sets (fullsize, mvs, stereo): the run would keep nothing")
    if r.render.layers and "layers" not in keep:
        raise WhugenError(f"{source}: render.layers asks for {', '.join(r.render.layers)}, which keep leaves out: "
                          "add layers to keep, or drop render.layers")
    if "fullsize" not in keep and r.flight.rig is not None:
        raise WhugenError(f"{source}: a camera rig's run keeps its full-size set (streaming cuts WHU units and "
                          "stereo pairs of nadir strips); add fullsize to keep")
    if "mvs" not in keep:
        r.crop = None
    if "stereo" not in keep:
        r.stereo = None
    r.keep = keep


def load_recipe(path) -> Recipe:
    path = Path(path)
    if not path.exists() and (PACKAGE_RECIPES / path.name).exists() and path.parent == Path("."):
        path = PACKAGE_RECIPES / path.name
    text = read_text(path, "recipe")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise WhugenError(f"{path}: not valid YAML: {str(e).splitlines()[0]}") from None
    if data is None:
        raise WhugenError(f"{path}: the recipe is empty (to run the defaults, say so: `seed: 0`, or use "
                          "recipes/demo.yaml)")
    return parse_recipe(data, str(path))


#: bytes a km² of the built-in town's store takes (its mesh, atlas and labels; measured on the demo's town)
SCENE_BYTES_PER_KM2 = 47e6


def _town_reusable(recipe: Recipe, scene_dir: Path) -> bool:
    """True when ``scene_dir`` holds the town the recipe asks for (built by an earlier run)."""
    if not (scene_dir / "scene.json").exists():
        return False
    try:
        stored = json.loads((scene_dir / "scene.json").read_text())
    except (OSError, ValueError):
        return False
    cfg = stored.get("synth_config")
    if isinstance(cfg, dict):       # towns built before the materials option and the looks: flat
        cfg = {"look": "flat", "materials": "repeating", **cfg}
    return (cfg, stored.get("tile_m")) == (json.loads(json.dumps(dataclasses.asdict(recipe.synth))),
                                          recipe.scene_tile_m)


def estimate_recipe(recipe: Recipe, out, *, overwrite: bool = False, scene=None, plan=None,
                    workers: int | None = None):
    """What a run of ``recipe`` into ``out`` will still write, step by step (a :class:`whugen.disk.Estimate`):
    measured on a probe of ``scene`` (the open scene, or the recipe's scene folder where it exists) and
    ``plan``, or, before the built-in town is built, from the bytes its look typically takes. A resume
    counts only what is not there yet."""
    from .disk import Estimate
    from .flight import plan_flight
    from .scene.core import open_scene

    out = Path(out)
    est = Estimate()
    scene_dir = Path(recipe.scene_path) if recipe.scene_path else out / "scene"
    if scene is None and (recipe.scene_path or (not overwrite and _town_reusable(recipe, scene_dir))):
        scene = open_scene(scene_dir)
    if scene is None:               # the town is still to build
        sx, sy = recipe.synth.size_x_m, recipe.synth.size_y_m
        est.add("scene", SCENE_BYTES_PER_KM2 * sx * sy / 1e6, f"the built-in town, {sx * sy / 1e6:.2f} km2")
        bounds, ground = (-sx / 2, -sy / 2, sx / 2, sy / 2), 0.0
    else:
        bounds, ground = scene.area_xy, scene.ground_z_m
    plan = plan or plan_flight(recipe.flight, bounds, ground)
    if recipe.render.renderer == "points" and scene is not None:
        _estimate_points(recipe, out, scene, overwrite, est)
    return estimate_flight(plan, recipe.render, scene, recipe.crop, recipe.stereo, out, overwrite, est,
                           streamed=streams(recipe), workers=workers or recipe.jobs)


def _estimate_points(recipe: Recipe, out: Path, scene, overwrite: bool, est) -> None:
    """The point grid's bytes (``whugen sample``'s estimate), where OUT/points is not complete yet."""
    from .disk import folder_bytes
    from .steps.sample import DISK_BYTES_PER_POINT, check_spacing
    _, total = check_spacing(scene, recipe.points.spacing_m, recipe.points.tile_m)
    have = 0 if overwrite else folder_bytes(out / "points")
    est.add("points", max(0.0, total * DISK_BYTES_PER_POINT - have),
            f"about {total:.3g} points at {recipe.points.spacing_m:g} m")


def streams(recipe: Recipe) -> bool:
    """True when the run keeps no full-size set: it renders and cuts it block by block."""
    return recipe.keep is not None and "fullsize" not in recipe.keep


def estimate_flight(plan, render_settings, scene=None, crop_cfg=None, stereo_cfg=None, out=None,
                    overwrite: bool = False, est=None, streamed: bool = False, workers: int = 1):
    """What rendering ``plan`` with ``render_settings`` and cutting it with ``crop_cfg`` and ``stereo_cfg``
    (None: no such step) will write (a :class:`whugen.disk.Estimate`, added to ``est``): measured on a probe
    of ``scene``, or without one from the bytes the built-in town's look typically takes; with ``out`` (a
    recipe's folder) only what is not there yet."""
    from .disk import TYPICAL_BYTES_PER_PX, TYPICAL_RIG_BYTES_PER_PX, Estimate, folder_bytes
    from .flight import PlannedSet
    from .formats.points import PointCloud
    from .steps.crop import estimate_crop
    from .steps.render import check_depth_range, estimate_render, frames_left, probe_bytes, resolve_settings
    from .steps.stereo import estimate_stereo

    est = est if est is not None else Estimate()
    settings = dataclasses.replace(render_settings)
    resolve_settings(settings, plan, getattr(scene, "meta", {}) if scene is not None else {})
    tile = (crop_cfg.tile_w, crop_cfg.tile_h) if crop_cfg else (768, 384)
    if scene is not None:
        if plan.rig is None:        # what the render refuses, refused before the probe meets it
            check_depth_range(plan, float(scene.bounds[0, 2]))
        drawn = settings
        if settings.renderer == "points" and not isinstance(scene, PointCloud):
            # the point grid is still to sample: its frames' bytes measured on the mesh it is sampled from
            drawn = dataclasses.replace(settings, renderer="raster", texture_filter="point")
        bpp = est.probe = probe_bytes(scene, plan, drawn, tile)
        typical = ""
    else:
        bpp = dict(TYPICAL_RIG_BYTES_PER_PX if plan.rig is not None else TYPICAL_BYTES_PER_PX)
        typical = ", typical of the built-in town"
    rig = plan.rig is not None
    fsd = Path(out) / "fullsize" if out is not None else None
    left = frames_left(fsd, plan, settings, overwrite, streamed) if fsd is not None else [im.name for im in plan.images]
    nbytes, _, basis = estimate_render(scene, plan, settings, fsd or Path("."), left, bpp,
                                       measure=not overwrite and fsd is not None)
    if scene is None:
        basis = f"{sum(v for k, v in bpp.items() if not k.startswith('tile_')):.2f} bytes a pixel"
    if streamed and left:           # the frames on disk at once, not the whole set
        from .steps.stream import peak_frames
        at_once = min(len(left), peak_frames(plan, crop_cfg, stereo_cfg, settings.layers, workers))
        est.add("render", nbytes * at_once / len(left),
                f"at most {at_once} of {len(plan.images)} frames at once (keep: no fullsize), {basis}{typical}")
    else:
        est.add("render", nbytes, f"{len(left)} of {len(plan.images)} frames, {basis}{typical}")
    view = PlannedSet(plan)

    def later(step, folder, made):
        nbytes, basis = made
        have = 0 if overwrite or out is None else folder_bytes(Path(out) / folder)
        est.add(step, max(0.0, nbytes - have), basis + typical)

    if rig:
        if crop_cfg:
            from .steps.omvs import OmvsConfig, estimate_omvs
            oc = OmvsConfig(tile_w=crop_cfg.tile_w, tile_h=crop_cfg.tile_h)
            later("crop", "omvs", estimate_omvs(plan, oc, bpp))
    elif crop_cfg:
        later("crop", "mvs", estimate_crop(view, crop_cfg, bpp))
    if stereo_cfg and not rig:
        later("stereo", "stereo", estimate_stereo(view, stereo_cfg, bpp))
    return est


def run_recipe(recipe: Recipe, out, *, jobs: int | None = None, progress=None, executor=None,
               overwrite: bool = False, force: bool = False) -> dict:
    """Scene -> plan -> render -> crop -> stereo -> check into ``out``; each step resumes.

    ``executor`` (a :class:`whugen.parallel.ExecutorConfig`) says where the tasks of every step run;
    by default ``jobs`` (or the recipe's) local processes. ``overwrite`` makes every step again (a changed
    recipe into a finished folder is otherwise refused by the first step whose inputs changed). What the
    run will write is estimated before anything is (:func:`estimate_recipe`) and, once the scene is open,
    again on a probe of it: a run that cannot fit the free space is refused unless ``force``."""
    from .disk import folder_bytes
    from .formats.atomic import step_folder
    from .parallel import ExecutorConfig
    from .steps.stream import block_workers

    executor = executor or ExecutorConfig(jobs=jobs or recipe.jobs)
    if executor.png_level is None and recipe.png_level is not None:     # the command line's wins
        executor = dataclasses.replace(executor, png_level=recipe.png_level)
    executor.validate()
    from .formats.atomic import check_folder_kind
    check_folder_kind(out, "run", overwrite)
    if not recipe.scene_path and not (not overwrite and _town_reusable(recipe, Path(out) / "scene")):
        with png_level(executor.png_level):
            # nothing written yet
            est = estimate_recipe(recipe, out, overwrite=overwrite, workers=block_workers(executor))
        _say_estimate(est, out)
        est.check_fits(out, force, "this recipe", folder_bytes(out) if overwrite and Path(out).is_dir() else 0)
    from .manifest import recipe_naming
    with step_folder(out, "run", "run", overwrite) as out, recipe_naming():     # refusals name recipe keys
        return _run_locked(recipe, out, executor, progress, overwrite, force)


def _say_estimate(est, out) -> None:
    LOG.info(f"{out}: {est.summary(out)}")
    for ln in est.lines():
        LOG.info(ln)


def _run_locked(recipe: Recipe, out: Path, executor, progress, overwrite=False, force=False) -> dict:
    from .dataset.check import check
    from .steps.crop import crop
    from .steps.stereo import stereo
    from .flight import plan_flight, plot_plan
    from .steps.render import render_flight
    from .render.ortho import height_map
    from .report import contact_sheet
    from .scene.core import open_scene
    from .scene.synth import synth_town, synth_town_to_store
    from .steps.stream import block_workers

    log = LOG.info
    t0 = time.perf_counter()
    prov = {"recipe": recipe.data, "seed": recipe.seed}
    summary = {"out": str(out), "steps": {}}
    # scene
    if recipe.scene_path:
        scene_dir = Path(recipe.scene_path)
        sc = open_scene(scene_dir)
    else:
        scene_dir = out / "scene"
        if _town_reusable(recipe, scene_dir):
            log(f"scene: reusing {scene_dir}")
            sc = open_scene(scene_dir)
        else:
            log(f"scene: building the {recipe.synth.size_x_m:g} x {recipe.synth.size_y_m:g} m town (seed {recipe.seed})")
            if recipe.scene_tile_m:       # region by region into tiles: never in memory whole
                synth_town_to_store(scene_dir, recipe.synth, tile_m=recipe.scene_tile_m)
            else:
                synth_town(recipe.synth).save(scene_dir)
            sc = open_scene(scene_dir)
    summary["steps"]["scene"] = {"path": str(scene_dir), "triangles": sc.n_faces}
    # plan, and what the steps will write, measured on the scene
    plan = plan_flight(recipe.flight, sc.area_xy, sc.ground_z_m)
    from .disk import folder_bytes
    with png_level(executor.png_level):
        est = estimate_recipe(recipe, out, overwrite=overwrite, scene=sc, plan=plan,
                              workers=block_workers(executor))
    _say_estimate(est, out)
    reclaim = sum(folder_bytes(out / d) for d in ("fullsize", "mvs", "omvs", "stereo")) if overwrite else 0
    est.check_fits(out, force, "this recipe", reclaim)
    plan.save(out / "plan.yaml")
    hm, ext = height_map(sc, max(1.0, (sc.bounds_xy[2] - sc.bounds_xy[0]) / 600))
    plot_plan(plan, out / "plan.png", hm, ext)
    log(f"plan: {len(plan.images)} images in {plan.n_strips} strips")
    # render (the points renderer draws the paper's point grid, sampled from the scene first)
    tiled = hasattr(sc, "tiles")
    drawn = scene_dir if executor.parallel or tiled else sc
    if recipe.render.renderer == "points":
        drawn = _sample_points(recipe, out, sc, scene_dir, executor, progress, overwrite, summary)
    names = [im.name for im in plan.images]
    picks = [names[0], names[len(names) // 2], names[-1]]
    checks = {}
    if streams(recipe):             # block by block: render, cut, release
        return _run_streamed(recipe, out, sc, scene_dir, drawn, plan, executor, progress, prov, overwrite, picks,
                             summary, t0)
    res = render_flight(drawn, plan, out / "fullsize", recipe.render,
                        executor=executor, progress=progress, scene_zmin_m=float(sc.bounds[0, 2]), provenance=prov,
                        overwrite=overwrite, scene_path=scene_dir, force=force, loaded_scene=sc,
                        probe=est.probe)
    summary["steps"]["render"] = {k: res[k] for k in ("frames", "rendered", "skipped", "seconds")}
    del sc
    contact_sheet(out / "fullsize", picks, out / "contact_sheet.png")
    if plan.rig is not None:        # a rig's frames go to the WHU-OMVS layout; stereo pairs need nadir strips
        if recipe.crop:
            from .steps.omvs import OmvsConfig, crop_omvs
            oc = OmvsConfig(tile_w=recipe.crop.tile_w, tile_h=recipe.crop.tile_h, split=recipe.crop.split)
            cr = crop_omvs(out / "fullsize", out / "omvs", oc, executor=executor, progress=progress,
                           provenance=prov, overwrite=overwrite, force=force)
            summary["steps"]["crop"] = {"layout": "omvs", "splits": cr["splits"], "cropped": cr["cropped"]}
            log("crop: " + ", ".join(f"{s} {v['crops']} crops in {len(v['areas'])} areas" for s, v in cr["splits"].items()))
            if recipe.check:
                checks["omvs"] = check(out / "omvs")
        if recipe.stereo:
            log("stereo: skipped (a rig's frames are not epipolar strip pairs)")
    elif recipe.crop:
        cr = crop(out / "fullsize", out / "mvs", recipe.crop, executor=executor, progress=progress, provenance=prov,
                  overwrite=overwrite, force=force)
        summary["steps"]["crop"] = {k: cr[k] for k in ("units", "cropped", "skipped", "tiles")}
        log(f"crop: {cr['units']} units, {cr['tiles']} tiles: " +
            ", ".join(f"{s} {v['tiles']} tiles in {len(v['units'])} units" for s, v in cr["splits"].items()))
        if recipe.check:
            checks["mvs"] = check(out / "mvs")
    if recipe.stereo and plan.rig is None:
        st = stereo(out / "fullsize", out / "stereo", recipe.stereo, executor=executor, progress=progress,
                    provenance=prov, overwrite=overwrite, force=force)
        summary["steps"]["stereo"] = {k: st[k] for k in ("pairs", "made", "skipped", "tiles", "dropped_pixels")}
        log(f"stereo: {st['pairs']} pairs, {st['tiles']} tiles")
        if recipe.check:
            checks["stereo"] = check(out / "stereo")
    if recipe.check:
        checks["fullsize"] = check(out / "fullsize")
    return _summarise(out, summary, checks, t0)


def _summarise(out, summary, checks, t0) -> dict:
    from .dataset.check import format_report
    for rep in checks.values():
        LOG.info(format_report(rep))
    summary["checks"] = {k: rep.ok for k, rep in checks.items()}
    summary["ok"] = all(summary["checks"].values())
    summary["seconds"] = time.perf_counter() - t0
    from .formats.atomic import atomic_write_text
    atomic_write_text(out / "run_summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def _sample_points(recipe, out, sc, scene_dir, executor, progress, overwrite, summary) -> Path:
    """OUT/points: the scene sampled into the point grid the points renderer draws (resumes like a sample)."""
    from .steps.sample import sample_scene
    pc = recipe.points
    info = sample_scene(sc, out / "points", pc.spacing_m, pc.tile_m, "npy", progress=progress, executor=executor,
                        scene_dir=scene_dir, overwrite=overwrite)
    summary["steps"]["points"] = {"points": info["points"], "spacing_m": pc.spacing_m, "tiles": len(info["tiles"])}
    LOG.info(f"points: {info['points']} points at {pc.spacing_m:g} m in {len(info['tiles'])} tiles")
    return out / "points"


def _run_streamed(recipe, out, sc, scene_dir, drawn, plan, executor, progress, prov, overwrite, picks, summary, t0):
    """The render, crop and stereo steps of a run that keeps no full-size set (whugen.steps.stream)."""
    from .dataset.check import check
    from .steps.stream import run_streaming
    parallel = executor.parallel or hasattr(sc, "tiles")
    res = run_streaming(drawn, plan, out, recipe.render, recipe.crop, recipe.stereo,
                        executor=executor, progress=progress, provenance=prov, overwrite=overwrite,
                        scene_path=scene_dir, scene_zmin_m=float(sc.bounds[0, 2]),
                        loaded_scene=None if parallel else sc, contact=picks, check_fullsize=recipe.check)
    summary["steps"]["render"] = {**{k: res["render"][k] for k in ("frames", "rendered", "seconds")},
                                  "streamed": True, "peak_frames": res["peak_frames"]}
    cr, st = res["crop"], res["stereo"]
    checks = {}
    if cr is not None:
        summary["steps"]["crop"] = {k: cr[k] for k in ("units", "cropped", "skipped", "tiles")}
        LOG.info(f"crop: {cr['units']} units, {cr['tiles']} tiles")
        if recipe.check:
            checks["mvs"] = check(out / "mvs")
    if st is not None:
        summary["steps"]["stereo"] = {k: st[k] for k in ("pairs", "made", "skipped", "tiles", "dropped_pixels")}
        LOG.info(f"stereo: {st['pairs']} pairs, {st['tiles']} tiles")
        if recipe.check:
            checks["stereo"] = check(out / "stereo")
    if res["check"] is not None:
        checks["fullsize"] = res["check"]
    summary["keep"] = list(recipe.keep)
    return _summarise(out, summary, checks, t0)
