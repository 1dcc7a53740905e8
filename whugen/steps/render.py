"""Render a flight plan into the full-size set (docs/format.md, "The full-size set").

```
OUT/Images/<name>.png     8-bit RGB
OUT/Depths/<name>.png     16-bit round(depth_m * 64), 0 = no surface
OUT/Cams/<name>.txt       WHU camera file, location line "IMAGE_INDEX 0 0 0 0 W H"
OUT/DepthsFloat/<name>.exr  float32 z-depth in metres, 0 = no surface (``float_depth``: on by default for
                          flights that are not straight nadir strips, whose stereo pairs are rectified from it)
OUT/orientations.txt      name, Xs Ys Zs, phi omega kappa (degrees), the nine entries of Rwc
OUT/viewpair.txt          RED-Net predict layout: N refs, K views, per ref K "name score" pairs
OUT/plan.yaml             the flight plan that was rendered
OUT/render.json           scene, renderer and settings (a re-run with other settings is refused)
```
Every file is written atomically; a frame is complete when its camera file (written last) exists, so a
re-run renders only the frames that are missing.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .. import WhugenError, __version__
from ..buffers import release_freed_memory
from ..flight import FlightPlan, format_orientations, format_viewpair
from ..formats.atomic import (atomic_write_bytes, atomic_write_text, copy_task_context, step_folder,
                              sweep_temporaries)
from ..formats.camfile import INTERVAL_RANGE_M, CamFile, depth_range_m, stored_depth_range_m, write_camfile
from ..formats.images import DEPTH_MAX_M, encode_depth_png, encode_rgb_png
from ..formats.facelayer import FaceLayer, pack_instances
from ..formats.png import default_threads, png_level
from ..render import RENDERERS
from ..render.filtering import AREA_FILTER_VERSION, FILTERS, RADIOMETRY_VERSION
from ..render.layers import LAYER_FILES, layer_folders, parse_layers
from ..dataset.fullset import released_frames
from ..manifest import StepRecord, read_json_record, refuse_changed, step_meta
from ..parallel import ExecutorConfig, run_tasks
from ..disk import Estimate, Space, check_writable, folder_bytes
from ..settings import Flag, Int, Ints, Num, OneOf, check_fields, setting


LOG = logging.getLogger("whugen.render")
LENS_MODES = ("pinhole", "distorted")

#: bytes a frame pixel takes while it is rendered and written (the 16-bit linear light, RGB, depth, face
#: ids, z-buffer tiles, PNG buffers)
BYTES_PER_PIXEL = 34


@dataclass
class RenderSettings:
    renderer: str = setting("raster", OneOf(*RENDERERS), "the renderer")
    antialias: int = setting(1, Int(1, 8), "antialias")
    depth_interval_m: float = setting(0.1, Num(*INTERVAL_RANGE_M, unit="m"), "the depth interval")
    background_rgb: tuple[int, int, int] = setting((0, 0, 0), Ints(3, 0, 255), "the background")
    n_views: int = setting(5, Int(2, 64), "the views per reference of viewpair.txt")
    #: extra ground truth: semantic, instance, normals (written per frame) and visibility (made by crop and
    #: stereo); see whugen.render.layers
    layers: tuple[str, ...] = ()
    #: depths beyond this (m) are sky: invalid, background colour (None: no limit)
    far_m: float | None = setting(None, Num(0, None, lo_open=True, unit="m", none=True), "the far limit")
    #: a folder of the real photos of a camera source's cameras: the set's images, undistorted to its pinholes
    photos: str | None = None
    #: also write each frame's float32 depth (DepthsFloat/<name>.exr); None: on for flights that are not
    #: straight nadir strips (given cameras, turns, crab, noise), whose stereo pairs are rectified from it
    float_depth: bool | None = setting(None, Flag(none=True), "float depth")
    #: "pinhole": the WHU set's pinholes (distorted sources undistorted); "distorted": images, depth and layers
    #: in each source camera's own distorted pixel grid, its lens in Cams/<name>.lens.json
    lens: str = setting("pinhole", OneOf(*LENS_MODES), "the lens output")
    #: the camera's sensor (whugen.render.sensor.SensorConfig fields: exposure, vignetting, blur, noise, JPEG)
    #: and haze by distance (HazeConfig: beta_per_km, rgb); None: exact images
    sensor: dict | None = None
    haze: dict | None = None
    #: a sun, sky light and exact cast shadows (whugen.render.lighting.LightingConfig fields); None: unlit
    lighting: dict | None = None
    #: "area": textures integrated over each pixel's footprint and edge pixels mixed from their sub-pixel
    #: coverage (what a camera records); "point": one lookup at each pixel centre (whugen's images before
    #: filtering). The points renderer always point-samples; depth and layers are exact either way.
    texture_filter: str = setting("area", OneOf(*FILTERS), "the texture filter")
    #: the camera's response from linear light to the stored bytes: "srgb", "gamma:G" or a CSV table file of
    #: linear,encoded rows (whugen.radiometry.Response), and one exposure for the whole flight (stops)
    response: str = "srgb"
    exposure_stops: float = setting(0.0, Num(-10.0, 10.0, unit="(stops)"), "the exposure")

    def validate(self) -> None:
        self.layers = parse_layers(self.layers)
        if self.layers and self.renderer == "points":
            raise WhugenError("layers need a mesh renderer (--renderer raster or raycast): points carry no faces")
        check_fields(self)
        from ..radiometry import Response
        if not isinstance(self.response, str) or not self.response:
            raise WhugenError(f"the response must be srgb, gamma:G or a CSV table file, got {self.response!r}")
        if self.response != "srgb" and not self.response.startswith("gamma:"):
            self.response = str(Path(self.response).resolve())
        Response(self.response, self.exposure_stops)
        from ..render.sensor import HazeConfig, SensorConfig
        SensorConfig.of(self.sensor)
        HazeConfig.of(self.haze)
        if self.photos is not None and (self.sensor is not None or self.haze is not None):
            raise WhugenError("the sensor model and haze act on rendered images: not with --photos")
        if self.lighting is not None:
            from ..render.lighting import LightingConfig
            self.lighting = LightingConfig.of(self.lighting).to_dict()
            if self.renderer == "points" or self.photos is not None:
                raise WhugenError("lighting needs a mesh renderer and rendered images (not --renderer points or "
                                  "--photos)")


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), or None where it cannot be read."""
    try:
        for ln in Path("/proc/meminfo").read_text().splitlines():
            if ln.startswith("MemAvailable:"):
                return int(ln.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_frame_memory(width: int, height: int, antialias: int = 1, workers: int = 1) -> None:
    """Refuse, before any work, frames that would need more memory than this machine has free."""
    need = width * height * BYTES_PER_PIXEL * (1 + antialias * antialias) * workers
    have = available_memory_bytes()
    if have is not None and need > 0.8 * have:
        raise WhugenError(f"{width} x {height} px frames" + (f" with {antialias} x antialiasing" if antialias > 1 else "")
                          + (f" in {workers} workers" if workers > 1 else "")
                          + f" need about {need / 2**30:.1f} GiB, this machine has {have / 2**30:.1f} GiB free")




#: the float depth beside a nadir set's 16-bit depth PNGs
FLOAT_DEPTH_DIR = "DepthsFloat"


def frame_paths(out: Path, name: str, layers=(), rig: bool = False, float_depth: bool = False,
                lens: bool = False) -> dict[str, Path]:
    """A frame's files; a rig frame's depth is a float32 EXR (oblique depths pass the 16-bit PNG's 1024 m)."""
    p = {"image": out / "Images" / f"{name}.png", "depth": out / "Depths" / f"{name}{'.exr' if rig else '.png'}",
         "cam": out / "Cams" / f"{name}.txt"}
    if lens:
        p["lens"] = out / "Cams" / f"{name}.lens.json"
    if float_depth and not rig:
        p["depth_float"] = out / FLOAT_DEPTH_DIR / f"{name}.exr"
    for k in layers:
        if k in LAYER_FILES:
            sub, ext = LAYER_FILES[k]
            p[k] = out / sub / f"{name}{ext}"
    return p


def frame_complete(out: Path, name: str, layers=(), rig: bool = False, float_depth: bool = False,
                   lens: bool = False) -> bool:
    p = frame_paths(out, name, layers, rig, float_depth, lens)
    return all(q.is_file() for q in p.values())


def instance_rgb16(semantic: np.ndarray, instance: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The Instances/ PNG: 16-bit RGB of (class, instance id >> 16, instance id & 0xFFFF) (into ``out``, a
    buffer kept from frame to frame, when it has the shape), as a big-endian ('>u2') view: PNG's own byte
    order, which the encoder takes without a copy."""
    if out is None or out.shape != semantic.shape + (3,) or out.dtype != np.uint16:
        out = np.empty(semantic.shape + (3,), np.uint16)
    pack_instances(np.ascontiguousarray(semantic), np.ascontiguousarray(instance), out, True)
    return out.view(">u2")


#: parts a float map's EXR is cut into when it is written beside other files: small pieces of work that
#: let a pool of one encoder per core finish all the frame's files at about the same time
EXR_PARTS = 8


def _exr_work(array, path) -> tuple[list, object]:
    """(calls, join) of an EXR cut in :data:`EXR_PARTS` (see :func:`_encode_layers`)."""
    from functools import partial
    from ..formats.exr import ExrParts
    parts = ExrParts(array, str(path), EXR_PARTS)
    return [partial(parts.run, i) for i in range(len(parts.starts))], lambda _results: parts.join()


def _one_call(call) -> tuple[list, object]:
    return [call], lambda results: results[0]


def _encode_layers(fr, paths, bufs=None) -> dict:
    """(path -> (calls, join)) for a frame's layer files: the calls (each single-threaded, run in any
    threads) make the file's pieces, ``join(their results)`` its bytes (``bufs``: the task's FrameBuffers,
    taken in its own thread, for the packed instances)."""
    from ..formats.images import encode_png
    from ..formats.png import encode_instances_png
    work = {}
    if "normals" in fr.layers:      # first: the largest file, written while the others still encode
        work[paths["normals"]] = _exr_work(fr.layers["normals"], paths["normals"])
    if "instance" in fr.layers:
        sem = fr.layers.get("semantic")
        if sem is None:
            raise WhugenError("the instance layer is written with its class: render the semantic layer too")
        inst = fr.layers["instance"]
        if isinstance(inst, FaceLayer):     # the rasteriser's face ids: coded without a per-pixel image
            work[paths["instance"]] = _one_call(lambda: encode_instances_png(sem, inst, 1))
        else:
            keep = None if bufs is None else bufs.get("instances_rgb16", sem.shape + (3,), np.uint16)
            work[paths["instance"]] = _one_call(lambda: encode_png(instance_rgb16(sem, inst, keep),
                                                                   str(paths["instance"]), 1, "runs"))
    if "semantic" in fr.layers:
        work[paths["semantic"]] = _one_call(lambda: encode_png(fr.layers["semantic"], str(paths["semantic"]), 1, "runs"))
    return work


def _write_all(work: dict, threads: int | None = None) -> None:
    """Encode and write ``work`` (path -> (calls, join)): the calls on ``threads`` threads (default one per
    core) in the order given (the largest pieces first, the many small ones after: the threads end
    together); each file is written by the thread that finishes its last piece, while the others still
    encode (writing into the page cache is work of its own on a virtual machine)."""
    lock = threading.Lock()
    results = {p: [None] * len(cs) for p, (cs, _) in work.items()}
    left = {p: len(cs) for p, (cs, _) in work.items()}

    def run(path, i, call):
        got = call()
        with lock:
            results[path][i] = got
            left[path] -= 1
            last = left[path] == 0
        if last:
            path.parent.mkdir(exist_ok=True)
            atomic_write_bytes(path, work[path][1](results[path]))

    with ThreadPoolExecutor(threads or default_threads()) as ex:
        futs = [ex.submit(copy_task_context().run, run, p, i, c)
                for p, (cs, _) in work.items() for i, c in enumerate(cs)]
        for f in futs:
            f.result()


def check_depth_range(plan: FlightPlan, scene_zmin_m: float) -> None:
    """Refuse a flight whose depths cannot be stored in a 16-bit depth PNG, before any work."""
    top = max(im.C_world[2] for im in plan.images)
    deepest = top - scene_zmin_m
    if deepest > DEPTH_MAX_M:
        raise WhugenError(f"flying height gives depths up to {deepest:.1f} m, beyond the 16-bit depth PNG "
                          f"range ({DEPTH_MAX_M:.2f} m): fly lower than {plan.config.height_agl_m - (deepest - DEPTH_MAX_M):.0f} m")


# ------------------------------------------------------------------------------ workers
SCENE_META_KEYS = ("crs", "origin", "regions", "seed", "ground_z_m", "generator")


def _scene_meta(scene) -> dict:
    """What later steps need to know of the scene (CRS, origin, named regions for the split, seed)."""
    if isinstance(scene, (str, Path)):
        try:
            meta = json.loads((Path(scene) / "scene.json").read_text())
        except (OSError, ValueError):
            meta = {}
    else:
        meta = getattr(scene, "meta", {})
    return {k: meta[k] for k in SCENE_META_KEYS if k in meta}


def _load_scene(scene_ref):
    """A Scene, or a PointCloud for the points renderer, from an object or a folder."""
    from ..formats.points import PointCloud
    from ..scene.core import Scene, TiledScene, open_scene
    if isinstance(scene_ref, (Scene, PointCloud, TiledScene)):
        return scene_ref
    if (Path(scene_ref) / "points.json").exists():
        return PointCloud(scene_ref)
    return open_scene(scene_ref)


def _init(scene_ref, plan_dict, out, settings_dict):
    from ..render.lighting import ShadowMapCache
    from ..render.raster import FrameBuffers
    plan = FlightPlan.load_dict(plan_dict)
    return {"scene": _load_scene(scene_ref), "plan": plan, "out": Path(out),
            "settings": RenderSettings(**settings_dict), "buffers": FrameBuffers(),
            "shadow_maps": ShadowMapCache(keep=1)}


def _render_one(ctx, name):
    t0 = time.perf_counter()
    plan, out, st = ctx["plan"], ctx["out"], ctx["settings"]
    fr, cam, lens_cam = _draw(ctx, name)
    t1 = time.perf_counter()
    rig = plan.rig is not None
    paths = frame_paths(out, name, st.layers, rig, bool(st.float_depth), lens_cam is not None)
    _write_all(*_frame_work(fr, paths, st, rig, ctx.get("buffers")))
    # a rig's depth is stored as float32 as drawn; a nadir set's as the 16-bit PNG's round(depth * 64)
    dmin, dmax = (depth_range_m if rig else stored_depth_range_m)(fr.depth_m, st.depth_interval_m)
    if lens_cam is not None:        # the lens beside the camera file, which is written last
        from ..lens import lens_file_dict
        atomic_write_text(paths["lens"], json.dumps(lens_file_dict(lens_cam), indent=1) + "\n")
    if rig:
        from ..formats.omvscam import OmvsCam, write_omvs_camfile
        write_omvs_camfile(paths["cam"], OmvsCam(cam, dmin, dmax, st.depth_interval_m))
    else:
        write_camfile(paths["cam"], CamFile(cam, dmin, dmax, st.depth_interval_m, plan.image_index(name)))
    return {"name": name, "coverage": fr.stats["coverage"], "empty_share": fr.stats["empty_share"], "render_s": t1 - t0,
            "write_s": time.perf_counter() - t1, "depth_range_m": [dmin, dmax]}


def _draw(ctx, name, window: tuple[int, int, int, int] | None = None):
    """(frame, camera, lens camera or None) of image ``name`` drawn with the context's settings, its sensor,
    haze and photo applied: what its files hold. ``window`` (x, y, w, h): only that window of a pinhole
    frame, with the frame's own shadow map (the disk estimate's probe)."""
    from ..render import render_frame
    from ..scene.core import TiledScene

    plan, st = ctx["plan"], ctx["settings"]
    lens_cam = plan.lens_camera(name) if st.lens == "distorted" and window is None else None
    # the distorted grid: a larger pinhole rendered, then resampled through the lens
    cam = plan.camera(name) if lens_cam is None else lens_cam.render_frame_for_distorted()
    if window is not None:
        cam = cam.crop(*window)
    scene = ctx["scene"]
    if isinstance(scene, TiledScene):          # only the tiles this camera can see (and what can shade them)
        scene = scene.for_camera(cam, shadow_margin_m(scene, st.lighting))
    response = _response(ctx)
    fr = render_frame(scene, cam, st.renderer, st.antialias, st.background_rgb, out=ctx.get("buffers"),
                      layers=st.layers, lighting=st.lighting, face_layers=True,
                      shadow_map=None if window is not None else run_shadow_map(ctx, name),
                      texture_filter=st.texture_filter, want_face=lens_cam is not None, response=response)
    drawn, fr.drawn = fr.drawn, None
    if lens_cam is not None:
        to_distorted_grid(fr, lens_cam, cam, drawn)
        cam = lens_cam.camera
    del drawn
    if scene is not ctx["scene"]:   # a tiled store's merged geometry for this camera: freed before the encoders
        del scene
        release_freed_memory()
    if st.far_m is not None:
        _cut_far(fr, st.far_m, st.background_rgb)
    if st.haze is not None or st.sensor is not None:     # in light; the ground truth stays exact
        from ..render.sensor import HazeConfig, SensorConfig, apply_haze, apply_sensor, linear_frame
        lin = fr.linear if fr.light16 is not None else linear_frame(fr.rgb)
        if st.haze is not None:
            lin = apply_haze(lin, fr.depth_m, cam, HazeConfig.of(st.haze))
        if st.sensor is not None:
            fr.rgb = apply_sensor(lin, fr.depth_m, cam, name, SensorConfig.of(st.sensor), response)
        else:
            fr.rgb = response.encode8(lin)
    elif fr.light16 is not None and (lens_cam is not None or st.far_m is not None):
        fr.encode(response)         # the resampled or cut light, encoded again
    elif fr.light16 is None and not response.is_default and st.photos is None:
        from ..render.sensor import linear_frame        # a point-sampled frame's sRGB bytes, through the response
        fr.rgb = response.encode8(linear_frame(fr.rgb))
    if st.photos is not None and window is None:    # the real photo, undistorted to the pinhole the depth was
        from ..camsource import match_photos, read_photo, undistorted_photo        # rendered for
        photos = ctx.get("photos") or ctx.setdefault("photos", match_photos(plan, st.photos))
        fr.rgb = undistorted_photo(plan, name, photos[name]) if lens_cam is None else read_photo(photos[name])
    return fr, cam, lens_cam


def _response(ctx):
    """The camera's response of a render's settings (made once a context)."""
    r = ctx.get("response")
    if r is None:
        from ..radiometry import Response
        st = ctx["settings"]
        r = ctx["response"] = Response(st.response, st.exposure_stops)
    return r


def _frame_work(fr, paths, st, rig, bufs):
    """(work, threads) for :func:`_write_all`: every file of frame ``fr`` but its camera file and lens."""
    # the image and depth PNGs as their pieces (written one after the other: no joined copy of a 55 MB file)
    if rig:
        encode_depth = _encode_depth_exr
    else:
        def encode_depth(d, path, threads=None):
            return encode_depth_png(d, path, threads, joined=False)

    def encode_image(rgb, path, threads=None):
        return encode_rgb_png(rgb, path, threads, joined=False)
    if st.layers or "depth_float" in paths:   # several files: one encoder per core, each single-threaded
        work = {paths["image"]: _one_call(lambda: encode_image(fr.rgb, str(paths["image"]), 1)),
                paths["depth"]: (_exr_work(np.asarray(fr.depth_m, np.float32), paths["depth"]) if rig else
                                 _one_call(lambda: encode_depth(fr.depth_m, str(paths["depth"]), 1)))}
        work.update(_encode_layers(fr, paths, bufs))
        if "depth_float" in paths:
            work[paths["depth_float"]] = _exr_work(np.asarray(fr.depth_m, np.float32), paths["depth_float"])
        return work, None
    # two files: each encoder on every core (they release the GIL)
    return {paths["image"]: _one_call(lambda: encode_image(fr.rgb, str(paths["image"]))),
            paths["depth"]: _one_call(lambda: encode_depth(fr.depth_m, str(paths["depth"])))}, 2


#: the disk estimate's probe: windows of this many pixels a side (at most the frame), rendered and encoded as
#: the frames are, at the centre and the quarters' centres of the frames a quarter, a half and three quarters
#: into the flight (a rig's: every camera of its middle exposure). What a frame's files take varies over it:
#: a window of its depth from 0.06 to 0.44 bytes a pixel on the demo's frames, the frames from 0.09 to 0.18.
PROBE_PX = 384
#: bytes of a frame's camera file and its lines in the journal and log
FRAME_SMALL_BYTES = 1_500
#: frames measured on disk, where a folder already holds some, instead of a probe
MEASURED_FRAMES = 8


def frames_left(out, plan: FlightPlan, settings: RenderSettings, overwrite: bool = False,
                streamed: bool = False) -> list[str]:
    """The plan's frames, in its order, that ``out`` does not hold complete (every one with ``overwrite``, or
    where ``out`` is no folder yet). Frames a streaming run released count as complete for another
    ``streamed`` run, and as still to render for a run that keeps the set."""
    names = [im.name for im in plan.images]
    if overwrite or not Path(out).is_dir():
        return names
    rig, lens = plan.rig is not None, settings.lens == "distorted"
    gone = released_frames(out) if streamed else {}
    return [n for n in names if n not in gone and
            not frame_complete(Path(out), n, settings.layers, rig, bool(settings.float_depth), lens)]


def vouch_frame(out: Path, plan: FlightPlan, settings: RenderSettings, name: str) -> list | None:
    """The files of frame ``name`` as a journal line names them ((path, size, SHA-256)), where the frame,
    complete on disk but unknown to the journal, proves to be what this render writes: every PNG and EXR read
    whole with its checksums, and its camera file the very text the render writes for the plan's camera and
    the depth its PNG stores. None where it does not, and for frames whose camera file cannot be made again
    from the plan and the depth (a rig's, a distorted lens'): those are rendered again."""
    from ..formats.camfile import format_camfile
    from ..formats.images import read_u16_png, verify_image_file
    from ..manifest import file_digest
    if plan.rig is not None or settings.lens == "distorted":
        return None
    paths = frame_paths(out, name, settings.layers, False, bool(settings.float_depth), False)
    if any(q.suffix in (".png", ".exr") and verify_image_file(q) for q in paths.values()):
        return None
    try:
        dmin, dmax = depth_range_m(read_u16_png(paths["depth"]), settings.depth_interval_m)
        text = paths["cam"].read_text(encoding="utf-8")
    except (WhugenError, OSError, UnicodeDecodeError):
        return None
    want = format_camfile(CamFile(plan.camera(name), dmin, dmax, settings.depth_interval_m, plan.image_index(name)))
    if text != want:
        return None
    return [(str(q), *file_digest(q)) for q in paths.values()]


def release_frames(out, names) -> int:
    """Remove the pixels of the rendered frames ``names`` of ``out`` (images, depths, float depths, layers;
    the camera files stay), their sizes and SHA-256 kept in the render's journal: what a streaming run does
    with frames no later step needs. Returns the bytes freed."""
    out = Path(out)
    record = StepRecord(out, "render")
    done = record.entries()
    freed = 0
    try:
        for n in names:
            files = done.get(n)
            if files is None:
                raise WhugenError(f"{out}: frame {n} is not rendered; only rendered frames are released")
            freed += record.release(n, [r for r in files if not r.startswith("Cams/")])
    finally:
        record.close()
    return freed


def probe_bytes(scene, plan: FlightPlan, settings: RenderSettings, tile=(768, 384)) -> dict[str, float]:
    """Bytes per pixel of each file a frame of ``plan`` writes ("image", "depth", "depth_float" and
    "layer_<name>") and of the ``tile`` (w, h) tiles later steps cut from it ("tile_image", "tile_depth",
    "tile_disparity": :func:`whugen.disk.tile_bytes_per_px`), measured on windows rendered and encoded as
    the step renders and encodes its frames (the real photos of ``settings.photos`` excepted: rendered)."""
    ctx = _init(scene, plan.to_dict(), ".", asdict(settings))
    names = [im.name for im in plan.images]
    sums: dict[str, float] = {}
    px = 0
    picks = sorted({len(names) // 4, len(names) // 2, (3 * len(names)) // 4})
    if plan.rig is not None:            # every camera of the middle exposure: the obliques differ most
        mid = plan.images[len(names) // 2].exposure
        picks = [i for i, im in enumerate(plan.images) if im.exposure == mid]
    for i in picks:
        cam = plan.camera(names[i])
        w, h = min(PROBE_PX, cam.width), min(PROBE_PX, cam.height)
        spots = {(min(max(0, int(round(fx * cam.width - w / 2))), cam.width - w),
                  min(max(0, int(round(fy * cam.height - h / 2))), cam.height - h))
                 for fx, fy in ((0.5, 0.5), (0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75))}
        for x, y in sorted(spots):
            _probe_window(ctx, names[i], (x, y, w, h), tile, sums)
            px += w * h
    return {k: v / px for k, v in sums.items()}


def _probe_window(ctx, name, window, tile, sums) -> None:
    """Add the bytes of one probe window's files (and of its tiles) to ``sums``."""
    from ..disk import _nbytes, tile_bytes_per_px
    from ..formats.images import depth_m_to_u16
    st, plan = ctx["settings"], ctx["plan"]
    rig = plan.rig is not None
    fr, wcam, _ = _draw(ctx, name, window)
    paths = frame_paths(Path("probe"), name, st.layers, rig, bool(st.float_depth))
    kind_of = {v: k for k, v in paths.items()}
    work, _ = _frame_work(fr, paths, st, rig, ctx["buffers"])
    for path, (calls, join) in work.items():
        k = kind_of[path] if kind_of[path] in ("image", "depth", "depth_float") else f"layer_{kind_of[path]}"
        sums[k] = sums.get(k, 0.0) + _nbytes(join([c() for c in calls]))
    if not rig:
        n = window[2] * window[3]
        for k, v in tile_bytes_per_px(fr.rgb, depth_m_to_u16(fr.depth_m), wcam.f_px, plan.config.base_m,
                                      *tile).items():
            sums[k] = sums.get(k, 0.0) + v * n


def estimate_render(scene, plan: FlightPlan, settings: RenderSettings, out, left: list[str],
                    probe: dict | None = None, measure: bool = True):
    """(bytes the ``left`` frames will write, the probe, basis): measured on the frames of ``out`` already
    complete where there are some (and ``measure``), else on ``probe`` (:func:`probe_bytes`, made when not
    given)."""
    rig = plan.rig is not None
    lens = settings.lens == "distorted"
    px = {im.name: (c := plan.camera(im)).width * c.height for im in plan.images}
    skip = set(left)
    done = [n for n in px if n not in skip] if measure else []      # complete: what :func:`frames_left` left out
    sample = done[:: max(1, len(done) // MEASURED_FRAMES)][:MEASURED_FRAMES]
    measured = [n for n in sample if frame_complete(Path(out), n, settings.layers, rig, bool(settings.float_depth), lens)]
    if measured:
        per_px = sum(p.stat().st_size for n in measured for p in frame_paths(Path(out), n, settings.layers, rig,
                     bool(settings.float_depth), lens).values()) / sum(px[n] for n in measured)
        return per_px * sum(px[n] for n in left), probe, f"measured on {len(measured)} frames already there"
    probe = probe if probe is not None else probe_bytes(scene, plan, settings)
    per_px = sum(v for k, v in probe.items() if not k.startswith("tile_"))
    return (per_px * sum(px[n] for n in left) + FRAME_SMALL_BYTES * len(left), probe,
            f"{per_px:.2f} bytes a pixel, measured on {PROBE_PX} px windows of the flight's frames")


#: a block's shadow map no more than this many texels a side (fewer frames per run otherwise)
SHADOW_RUN_MAX_TEXELS = 6144


def shadow_runs(plan: FlightPlan) -> dict:
    """{name: run}: the blocks of frames that share one shadow map, round(1 / (1 - forward overlap)) frames
    along the strips by round(1 / (1 - side overlap)) strips (about two footprints each way), fewer where
    its map would have more than SHADOW_RUN_MAX_TEXELS a side; {} where each frame makes its own (a rig,
    cameras from a source)."""
    if plan.rig is not None or any(im.given is not None or im.camera_id is not None for im in plan.images):
        return {}
    from ..render.lighting import SHADOW_TEXEL_SHARE
    c = plan.config
    k = max(1, int(round(1.0 / (1.0 - c.forward_overlap))))
    j = max(1, int(round(1.0 / (1.0 - c.side_overlap))))

    def side(px, n, overlap):
        return px * (1.0 + (n - 1) * (1.0 - overlap)) / SHADOW_TEXEL_SHARE
    while k > 1 and side(c.width_px, k, c.forward_overlap) > SHADOW_RUN_MAX_TEXELS:
        k -= 1
    while j > 1 and side(c.height_px, j, c.side_overlap) > SHADOW_RUN_MAX_TEXELS:
        j -= 1
    return {im.name: ((im.strip - 1) // j, (im.index - 1) // k) for im in plan.images}


def shadow_run_order(plan: FlightPlan, names: list[str], lighting) -> list[str]:
    """``names`` ordered run by run (in the plan's order within each), where the frames share shadow maps:
    a process then makes each run's map once and keeps one at a time."""
    from ..render.lighting import LightingConfig
    runs = shadow_runs(plan) if lighting and LightingConfig.of(lighting).shadows else {}
    if not runs:
        return list(names)
    first: dict = {}
    for im in plan.images:
        first.setdefault(runs[im.name], len(first))
    pos = {im.name: i for i, im in enumerate(plan.images)}
    return sorted(names, key=lambda n: (first[runs[n]], pos[n]))


def run_shadow_map(ctx, name: str):
    """The shadow map the frame ``name`` shares with its block (:func:`shadow_runs`), made once per process;
    None where it makes its own: unlit or without shadows, a tiled store (each frame's geometry is its
    own), a distorted lens, or a run whose view is not bounded (:func:`whugen.render.lighting.flight_shadow_map`)."""
    from ..render.lighting import SHADOW_TEXEL_SHARE, LightingConfig, flight_shadow_map
    from ..scene.core import Scene
    st, plan, scene = ctx["settings"], ctx["plan"], ctx["scene"]
    if not st.lighting or st.lens == "distorted" or not isinstance(scene, Scene) or "shadow_maps" not in ctx:
        return None
    cfg = LightingConfig.of(st.lighting)
    if not cfg.shadows:
        return None
    runs = ctx.get("shadow_runs")
    if runs is None:
        runs = ctx["shadow_runs"] = shadow_runs(plan)
    key = runs.get(name)
    if key is None:
        return None

    def make():
        cams = [plan.camera(n) for n, k in runs.items() if k == key]
        heights = [float(c.C_world[2] - plan.ground_z_m) / c.f_px for c in cams]
        if min(heights) <= 0:
            return None
        return flight_shadow_map(scene, cams, cfg.sun_dir, SHADOW_TEXEL_SHARE * float(np.mean(heights)))
    return ctx["shadow_maps"].get(key, make)


def shadow_margin_m(scene, lighting) -> float:
    """How far beyond a camera's view a tiled store's tiles are loaded: 1 m, or with the sun the length of
    the longest shadow the scene's height range can cast (up to 2 km)."""
    if not lighting:
        return 1.0
    from ..render.lighting import LightingConfig
    el = math.radians(LightingConfig.of(lighting).sun_elevation_deg)
    relief = float(scene.bounds[1, 2] - scene.bounds[0, 2])
    return float(min(2000.0, max(1.0, relief / math.tan(el) + 1.0)))


def to_distorted_grid(fr, lens_cam, pinhole, drawn=None) -> None:
    """Resample a frame rendered for ``pinhole`` (:meth:`whugen.lens.LensCamera.render_frame_for_distorted`)
    into the photo's distorted pixel grid: bicubic for RGB; depth exact at each photo pixel's centre (its own
    ray against the faces the pinhole pixels around it saw, :func:`whugen.lens.exact_depth_resample`, with
    ``drawn`` the scene the frame's face ids number), the face ids of the faces it met; the other layers from
    the nearest pixel (without ``drawn`` or face ids, depth too)."""
    import cv2
    from ..lens import exact_depth_resample, nearest_resample
    mu, mv = lens_cam.from_pinhole_maps(pinhole)
    fr.rgb = cv2.remap(np.ascontiguousarray(fr.rgb), mu, mv, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    if fr.light16 is not None:      # the light too (the caller encodes it again)
        fr.light16 = cv2.remap(np.ascontiguousarray(fr.light16), mu, mv, cv2.INTER_CUBIC,
                               borderMode=cv2.BORDER_REPLICATE)
    face_d = None
    if drawn is not None and fr.face_id is not None:
        fr.depth_m, face_d = exact_depth_resample(fr.depth_m, fr.face_id, mu, mv, pinhole, drawn.vertices,
                                                  drawn.faces)
        fr.face_id = face_d
    else:
        fr.depth_m = nearest_resample(fr.depth_m, mu, mv)
    faces = {}                      # the FaceLayers' shared face ids, resampled once

    def resampled(a):
        if not isinstance(a, FaceLayer):
            return nearest_resample(a, mu, mv)
        if id(a.face_id) not in faces:
            faces[id(a.face_id)] = face_d if face_d is not None else nearest_resample(a.face_id, mu, mv)
        return a.resampled(faces[id(a.face_id)])
    fr.layers = {k: resampled(a) for k, a in fr.layers.items()}
    fr.stats["coverage"] = float((fr.depth_m > 0).mean())
    fr.stats["empty_share"] = 1.0 - fr.stats["coverage"]


def _encode_depth_exr(depth_m, path_for_errors="depth", threads=None) -> bytes:
    from ..formats.exr import encode_exr
    return encode_exr(np.asarray(depth_m, np.float32), path_for_errors, threads)


def _cut_far(fr, far_m: float, background_rgb) -> None:
    """Pixels whose surface is beyond ``far_m`` become sky: no depth, the background, no layers."""
    far = fr.depth_m > far_m
    if far.any():
        fr.depth_m[far] = 0.0
        fr.rgb[far] = np.asarray(background_rgb, np.uint8)
        if fr.light16 is not None:
            from ..render.raster import background_light16
            fr.light16[far] = background_light16(background_rgb)
        for a in fr.layers.values():
            if isinstance(a, FaceLayer):
                a.face_id[far] = -1
            else:
                a[far] = 0


def scene_identity(scene) -> str:
    """The fingerprint of a Scene, TiledScene, PointCloud or scene/point folder (see Scene.fingerprint)."""
    if isinstance(scene, (str, Path)):
        from ..formats.points import PointCloud
        from ..scene.core import store_fingerprint
        if (Path(scene) / "points.json").exists():
            return PointCloud(scene).fingerprint()
        return store_fingerprint(scene)
    return scene.fingerprint()


def resolve_settings(settings: RenderSettings, plan: FlightPlan, scene_meta: dict) -> None:
    """Fill in what the flight decides: a rig's normals (the OMVS layout has them), float depth where pairs
    will be rectified, the sun of a given moment over the scene; refuse a distorted lens without one."""
    c = plan.config
    if plan.rig is not None and "normals" not in settings.layers:     # the OMVS layout has normals
        settings.layers = parse_layers(tuple(settings.layers) + ("normals",))
    if settings.lens == "distorted" and any(im.given is None for im in plan.images):
        raise WhugenError("--lens distorted needs the cameras of a camera source (--cameras): a planned flight "
                          "has no lens")
    if settings.float_depth is None:        # rectified stereo pairs need it; a rig's depth is float already
        settings.float_depth = plan.rig is None and (c.perturbed or c.cameras is not None)
    if settings.lighting is not None and settings.lighting.get("datetime_utc"):    # the sun of that moment
        from ..render.lighting import resolve_sun
        settings.lighting = resolve_sun(settings.lighting, scene_meta)


def render_flight(scene, plan: FlightPlan, out, settings: RenderSettings | None = None, *, jobs: int = 1,
                  progress=None, overwrite: bool = False, scene_zmin_m: float | None = None,
                  scene_meta: dict | None = None, executor: ExecutorConfig | None = None,
                  provenance: dict | None = None, scene_id: str | None = None, scene_path=None,
                  force: bool = False, loaded_scene=None, probe: dict | None = None,
                  only: list[str] | None = None, again=()) -> dict:
    """Render every planned camera into the full-size set at ``out``; returns a summary.

    ``scene`` is a Scene or the path of a scene folder (needed for jobs > 1: workers load it themselves),
    or for the points renderer a PointCloud or point folder; ``scene_meta`` then gives the scene's CRS,
    origin and regions to record, and ``scene_id`` its fingerprint (default: computed from ``scene``).

    The folder remembers the settings, the flight and the scene it holds: a re-run with other ones is
    refused (``overwrite`` renders everything again and removes the frames of the old flight). One run at a
    time may write into a folder.

    Before any work the bytes the frames will write are estimated (:func:`estimate_render`; on
    ``loaded_scene`` where the caller has the scene open, or a ``probe`` it made) and a run that cannot fit
    the free space is refused unless ``force``; as the first frames land their bytes refine it
    (:class:`whugen.disk.Space`).

    ``only`` (a streaming run's block: :mod:`whugen.steps.stream`) renders just those of the plan's frames
    that are not complete, and the released frames in ``again`` (each must come out as the bytes it was
    released with); the estimate is then the caller's, and the manifest is written by the call that
    completes the set.
    """
    settings = settings or RenderSettings()
    settings.validate()
    if settings.photos is not None:         # every photo there and of its camera's size, before any work
        from ..camsource import check_photos
        check_photos(plan, settings.photos)
    executor = executor or ExecutorConfig(jobs=jobs)
    executor.validate()
    if executor.parallel and not isinstance(scene, (str, Path)):
        raise WhugenError("parallel rendering needs the scene as a folder path")
    c = plan.config
    check_frame_memory(c.width_px, c.height_px, settings.antialias, executor.jobs if not executor.uses_dask else 1)
    if scene_zmin_m is not None and plan.rig is None:     # rig depths are float EXR
        check_depth_range(plan, scene_zmin_m)
    resolve_settings(settings, plan, scene_meta if scene_meta is not None else
                     getattr(scene, "meta", None) or _scene_meta(scene))
    if only is not None:                        # a streaming block: the run estimated its peak
        from ..dataset.streamed import block_space
        space = block_space(Path(out), "render", overwrite)
    else:
        with png_level(executor.png_level):     # the probe encodes as the tasks will
            # the probe draws what the frames draw: for the points renderer the point folder, never the
            # mesh the caller has open beside it
            drawn = scene if loaded_scene is None or settings.renderer == "points" else loaded_scene
            space = _fits(drawn, plan, settings, Path(out), overwrite, force, probe)
    with step_folder(out, "render", "render", overwrite) as out:
        return _render_locked(scene, plan, out, settings, executor, overwrite, scene_meta, provenance,
                              scene_id or scene_identity(scene), progress, scene_path, space, only, again)


def _fits(scene, plan, settings, out: Path, overwrite: bool, force: bool, probe) -> Space:
    """The render's estimate, said and checked against the free space before anything is written."""
    from ..formats.atomic import check_folder_kind
    check_folder_kind(out, "render", overwrite)
    check_writable(out)
    left = frames_left(out, plan, settings, overwrite)
    if not left:
        return Space(out, None, force)
    nbytes, _, basis = estimate_render(scene, plan, settings, out, left, probe, measure=not overwrite)
    est = Estimate().add("render", nbytes, basis)
    LOG.info(f"render: {len(left)} frames to render, {est.summary(out)}")
    reclaim = folder_bytes(out) if overwrite and out.is_dir() else 0
    est.check_fits(out, force, f"rendering {len(left)} frames", reclaim)
    return Space(out, nbytes / len(left), force)


def _render_locked(scene, plan, out, settings, executor, overwrite, scene_meta, provenance, scene_id, progress,
                   scene_path=None, space=None, only=None, again=()):
    settings_d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(settings).items()}
    if settings_d.get("lens") == "pinhole":
        settings_d.pop("lens")
    for key in ("layers", "far_m", "float_depth", "sensor", "haze", "lighting", "exposure_stops"):     # unset: recorded as renders before these settings existed
        if not settings_d[key]:
            settings_d.pop(key)
    if settings_d["response"] == "srgb":
        settings_d.pop("response")
    elif not settings.response.startswith("gamma:"):     # a table: named by its content
        settings_d["response_sha256"] = hashlib.sha256(Path(settings.response).read_bytes()).hexdigest()
    if settings.texture_filter == "area" and settings.renderer != "points" and settings.antialias == 1:
        settings_d["area_filter"] = AREA_FILTER_VERSION         # the method its pixels were made by
    if settings.renderer != "points" and (settings.texture_filter == "area" or settings.antialias > 1):
        settings_d["radiometry"] = RADIOMETRY_VERSION           # made in linear light
    named = scene_path if scene_path is not None else scene if isinstance(scene, (str, Path)) else None
    info = {"whugen_version": __version__, "scene": str(named) if named is not None else "<memory>",
            "scene_meta": _scene_meta(scene) if scene_meta is None else
            {k: scene_meta[k] for k in SCENE_META_KEYS if k in scene_meta},
            "settings": settings_d, "plan_sha256": plan.sha256(), "scene_sha256": scene_id}
    if scene_path is not None or isinstance(scene, (str, Path)):     # where later steps (a GT DSM) find it
        info["scene_path"] = str(Path(scene_path if scene_path is not None else scene).resolve())
    info_path = out / "render.json"
    old = None if overwrite else read_json_record(info_path, "render")
    refuse_changed(out, old, info, {"settings": "settings", "plan_sha256": "flight", "scene_sha256": "scene"}, "render")
    names = [im.name for im in plan.images]
    extra = (FLOAT_DEPTH_DIR,) if settings.float_depth and plan.rig is None else ()
    for sub in ("Images", "Depths", "Cams") + layer_folders(settings.layers) + extra:
        (out / sub).mkdir(exist_ok=True)
    swept = sweep_temporaries(out)
    record = StepRecord(out, "render", step_meta(info["settings"], info["scene_meta"].get("seed"), provenance))
    if overwrite:           # frames of another flight must not stay beside the new ones
        keep = set(names)
        for sub in ("Images", "Depths", "Cams", FLOAT_DEPTH_DIR) + layer_folders(LAYER_FILES):
            if not (out / sub).is_dir():
                continue
            for p in (out / sub).iterdir():
                if p.is_file() and p.stem not in keep:
                    p.unlink()
        record.reset()
    plan.save(out / "plan.yaml")
    atomic_write_text(out / "orientations.txt", format_orientations(plan))
    atomic_write_text(out / "viewpair.txt", format_viewpair(plan, settings.n_views))
    atomic_write_text(info_path, json.dumps(info, indent=1, sort_keys=True) + "\n")
    damaged = set() if overwrite else record.damaged()
    left = set(frames_left(out, plan, settings, overwrite, streamed=only is not None))
    gone = {} if overwrite else released_frames(out)
    # complete on disk, but no journal line vouches for the files (a worker that finished just before or
    # after its run was killed, a line damaged or cut short): journalled where they prove whole and right
    # (:func:`vouch_frame`), else rendered again, in a streaming run's block too
    known = set() if overwrite else set(record.entries())
    unrecorded = {n for n in names if n not in left and n not in gone and n not in known}
    redo = set()
    for n in sorted(unrecorded):
        files = vouch_frame(out, plan, settings, n)
        if files is None:
            redo.add(n)
        else:
            record.done(n, files, "found complete, not journalled: every file verified")
    if redo:
        LOG.warning(f"{out}: {len(redo)} frames complete on disk without a readable journal line fail their "
                    f"verification ({', '.join(sorted(redo)[:4])}{' ...' if len(redo) > 4 else ''}): rendered again")
        record.log(f"rendering again, no readable journal line and not verified: {' '.join(sorted(redo))}")
        damaged |= redo
    todo = [n for n in names if n in left or n in damaged]
    if only is not None:
        want, back = set(only), set(again)
        todo = [n for n in names if n in want and (n in left or n in damaged) or n in back and n in gone
                or n in redo]
    todo = shadow_run_order(plan, todo, settings.lighting)
    # a released frame made again is written at the PNG level it was first written at (its journal line
    # says), whatever this run's --png-level: the units and pairs cut from it name its bytes
    lines = record.last_lines() if gone else {}
    level_of = {n: lines[n]["png_level"] if n in gone and "png_level" in lines.get(n, {}) else executor.png_level
                for n in todo}
    groups: dict = {}
    for n in todo:
        groups.setdefault(level_of[n], []).append(n)
    t0 = time.perf_counter()
    results = []
    scene_ref = str(scene) if isinstance(scene, (str, Path)) else scene
    try:
        for level, names_at in sorted(groups.items(), key=lambda g: g[0] != executor.png_level):
            record.line_extra = {"png_level": level}
            for _, r in run_tasks(_render_one, names_at, executor=replace(executor, png_level=level), init=_init,
                                  init_args=(scene_ref, plan.to_dict(), str(out), asdict(settings)),
                                  desc="render", unit="frame", progress=progress, record=record, space=space):
                results.append(r)
        restored = {n: gone[n] for n in todo if n in gone}
        if restored:                # released frames made again: the bytes the later steps were cut from
            made = record.entries()
            differ = [n for n, files in restored.items() if any(made.get(n, {}).get(r) != v for r, v in files.items())]
            if differ:
                raise WhugenError(f"{out}: frames {', '.join(differ[:3])} rendered again differ from the ones their "
                                  "units and pairs were cut from (another whugen or machine?): run again with "
                                  "--overwrite")
        redone = {r["name"] for r in results}
        if only is None or (not frames_left(out, plan, settings, streamed=True) and not damaged - redone):
            record.finalise()
    finally:
        record.close()
    elapsed = time.perf_counter() - t0
    empty = [r["name"] for r in results if r["coverage"] == 0]
    return {"out": str(out), "frames": len(names), "rendered": len(results), "skipped": len(names) - len(todo),
            "temporaries_swept": swept, "seconds": elapsed, "empty_frames": empty,
            "mean_coverage": float(np.mean([r["coverage"] for r in results])) if results else None,
            "mean_empty_share": float(np.mean([r["empty_share"] for r in results])) if results else None,
            "frames_detail": sorted(results, key=lambda r: names.index(r["name"]))}
