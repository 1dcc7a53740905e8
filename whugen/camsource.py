"""Camera sources for `whugen render --cameras SOURCE`: the cameras of a real survey as a flight plan.

SOURCE is one of

* a COLMAP model: a folder with cameras/images as .txt or .bin (or its sparse/ or sparse/0/);
* a ContextCapture / iTwin Capture BlocksExchange XML file;
* a folder of WHU camera files (a set's ``Cams/``, or the set itself): their names are kept;
* a whugen flight plan (``plan.yaml``): rendered as planned.

Camera centres are in the scene's CRS: the scene's ``origin`` is subtracted in float64. Photos are ordered by
name (COLMAP) or as the file lists them (BlocksExchange) and cut into strips where the flight turns (the
direction between consecutive centres changes by more than 60 degrees, or a step is more than three times the
median): frames are named ``SSS_N`` like planned ones, and the plan records each one's photo name.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import WhugenError
from .flight import FlightConfig, FlightPlan, PlannedImage, given_record, ground_corners, strip_name
from .lens import LensCamera

TURN_DEG = 60.0
GAP_FACTOR = 3.0


def source_kind(source) -> str:
    p = Path(source)
    if p.is_file() and p.suffix.lower() == ".xml":
        return "blocks"
    if p.is_file() and p.suffix.lower() in (".yaml", ".yml"):
        return "plan"
    if p.is_dir():
        for f in (p, p / "sparse", p / "sparse" / "0"):
            if any((f / f"cameras.{e}").is_file() for e in ("txt", "bin")):
                return "colmap"
        if (p / "Cams").is_dir() or any(p.glob("*.txt")):
            return "whu"
    if not p.exists():
        raise WhugenError(f"{p}: no such camera source")
    raise WhugenError(f"{p}: not a camera source (a COLMAP model folder, a BlocksExchange .xml, a folder of WHU "
                      "camera files or a whugen plan .yaml)")


def read_cameras(source, origin=(0.0, 0.0, 0.0)) -> tuple[str, list[LensCamera], list[str]]:
    """(kind, cameras, photo names) of a camera source, centres in the scene's local frame."""
    kind = source_kind(source)
    if kind == "colmap":
        from .formats.colmap import lens_camera, local_frame_origin, read_model
        cams, imgs, folder = read_model(source)
        imgs = sorted(imgs, key=lambda im: im.name)
        written = local_frame_origin(folder)
        if written is not None:     # whugen's own export: local to the origin it names, not in the CRS
            origin = np.asarray(origin, np.float64) - written
        return kind, [lens_camera(cams[im.camera_id], im, origin, str(folder)) for im in imgs], [im.name for im in imgs]
    if kind == "blocks":
        from .formats.blocks import read_blocks
        lcs, paths, _srs = read_blocks(source, origin)
        return kind, lcs, [lc.name for lc in lcs]
    if kind == "whu":
        from dataclasses import replace

        from .formats.camfile import read_camfile
        folder = Path(source) / "Cams" if (Path(source) / "Cams").is_dir() else Path(source)
        files = sorted(f for f in folder.glob("*.txt") if not f.name.startswith("."))
        if not files:
            raise WhugenError(f"{folder}: no WHU camera files (*.txt)")
        return kind, [LensCamera(replace(read_camfile(f).camera, name=f.stem)) for f in files], [f.stem for f in files]
    raise AssertionError(kind)


def split_strips(centres: np.ndarray) -> list[int]:
    """Strip numbers (1, 2, ...) of cameras in acquisition order (module docstring)."""
    n = len(centres)
    if n < 3:
        return [1] * n
    steps = np.diff(centres[:, :2], axis=0)
    lengths = np.hypot(steps[:, 0], steps[:, 1])
    med = float(np.median(lengths[lengths > 0])) if np.any(lengths > 0) else 0.0
    strips = [1]
    prev = None             # the last step inside the current strip (the step into a new strip is not one)
    for k in range(1, n):
        step, length = steps[k - 1], lengths[k - 1]
        new = med > 0 and length > GAP_FACTOR * med
        if not new and prev is not None and length > 0:
            new = float(prev @ step) / (np.hypot(*prev) * length) < math.cos(math.radians(TURN_DEG))
        strips.append(strips[-1] + 1 if new else strips[-1])
        prev = None if new else (step if length > 0 else prev)
    return strips


def plan_from_cameras(source, scene_bounds_xy, ground_z_m: float, origin=(0.0, 0.0, 0.0)) -> FlightPlan:
    """The flight plan of a camera source (a whugen plan is loaded as it is)."""
    kind = source_kind(source)
    if kind == "plan":
        return FlightPlan.load(source)
    kind, lcs, photos = read_cameras(source, origin)
    if not lcs:
        raise WhugenError(f"{source}: no cameras in it (an empty {kind} camera source)")
    if len({p for p in photos}) != len(photos):
        raise WhugenError(f"{source}: two cameras have the same photo name")
    for lc, photo in zip(lcs, photos):
        c = lc.camera
        if c.width * c.height > 64_000_000 or max(c.width, c.height) > 16384:
            raise WhugenError(f"{source}: camera {photo}: {c.width} x {c.height} px is larger than a frame may be")
        if not lc.lens.is_identity:         # a lens no frame can be rendered through: said once, before any work
            try:
                lc.validate_lens()
                lc.render_frame_for_distorted()
            except WhugenError as e:
                raise WhugenError(f"{source}: {e}") from None
        centre = ", ".join(f"{v:.3f}" for v in c.C_world)
        if not np.all(np.isfinite(c.C_world)) or np.abs(c.C_world).max() > 1e6:
            raise WhugenError(f"{source}: camera {photo}: centre ({centre}) m is not in the scene's frame "
                              "(more than 1000 km from its origin): is the source in the scene's CRS?")
        fp = ground_corners(c, float(ground_z_m), 20_000.0)[:, :2]
        xmin, ymin, xmax, ymax = (float(v) for v in scene_bounds_xy)
        if fp[:, 0].max() < xmin or fp[:, 0].min() > xmax or fp[:, 1].max() < ymin or fp[:, 1].min() > ymax:
            raise WhugenError(f"{source}: camera {photo} sees nothing of the scene (centre ({centre}) m in the "
                              f"scene's frame, its footprint outside the scene's {xmax - xmin:.0f} x "
                              f"{ymax - ymin:.0f} m): is the source in the scene's CRS?")
    from .dataset.fullset import NAME_RE
    if kind == "whu" and all(NAME_RE.match(p) for p in photos):     # WHU camera files keep their names
        names = photos
        strips = [int(p.split("_")[0]) for p in photos]
        index = [int(p.split("_")[1]) for p in photos]
    else:
        strips = split_strips(np.array([lc.camera.C_world for lc in lcs]))
        index, count = [], {}
        for s in strips:
            count[s] = count.get(s, 0) + 1
            index.append(count[s])
        names = [strip_name(s, i) for s, i in zip(strips, index)]
    images = [PlannedImage(nm, s, i, tuple(float(v) for v in lc.camera.C_world), given=given_record(lc, photo))
              for nm, s, i, lc, photo in zip(names, strips, index, lcs, photos)]
    w = max(lc.camera.width for lc in lcs)
    h = max(lc.camera.height for lc in lcs)
    zs = [lc.camera.C_world[2] for lc in lcs]
    agl = float(np.median(zs)) - float(ground_z_m)
    cfg = FlightConfig(height_agl_m=min(max(agl, 1.0), 20000.0), width_px=w, height_px=h, cameras=kind,
                       gsd_m=min(max(agl / float(np.median([lc.camera.f_px for lc in lcs])), 1e-3), 10.0))
    cfg.validate()
    area = tuple(float(v) for v in scene_bounds_xy)
    plan = FlightPlan(cfg, area, float(ground_z_m), images)
    for im in images:       # every camera's pinhole now: a lens that cannot be rendered is refused up front
        try:
            plan.camera(im)
        except WhugenError as e:
            raise WhugenError(f"{source}: {e}") from None
    return plan


#: the photo files --photos reads
PHOTO_EXTS = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


def match_photos(plan: FlightPlan, photos_dir) -> dict[str, Path]:
    """frame name -> photo file for every camera of a camera-source plan: the file in ``photos_dir`` named as
    the source names the photo (its path relative to the folder, or its file name). Missing or extra photos
    are refused in one line that lists them."""
    folder = Path(photos_dir)
    if not folder.is_dir():
        raise WhugenError(f"{folder}: no such photo folder")
    if any(im.given is None for im in plan.images):
        raise WhugenError("--photos needs the cameras of a camera source (--cameras): a planned flight has no photos")
    files = {p.relative_to(folder).as_posix(): p for p in folder.rglob("*")
             if p.is_file() and p.suffix.lower() in PHOTO_EXTS and not p.name.startswith(".")}
    by_name: dict[str, list] = {}
    for rel, p in files.items():
        by_name.setdefault(p.name, []).append(rel)
    out, missing, used = {}, [], set()
    for im in plan.images:
        src = str(im.given.get("source", im.name)).replace("\\", "/")
        rel = src if src in files else (by_name[Path(src).name][0] if len(by_name.get(Path(src).name, [])) == 1
                                        else None)
        if rel is None:
            missing.append(src)
        else:
            out[im.name] = files[rel]
            used.add(rel)
    extra = sorted(set(files) - used)
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"{len(missing)} photos missing ({', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''})")
        if extra:
            parts.append(f"{len(extra)} photos that no camera takes ({', '.join(extra[:5])}{', ...' if len(extra) > 5 else ''})")
        raise WhugenError(f"{folder}: " + "; ".join(parts))
    return out


def read_photo(path) -> np.ndarray:
    """A photo as RGB uint8 (16-bit photos scaled by 1/257)."""
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH)
    if img is None:
        raise WhugenError(f"{path}: not a readable image")
    if img.dtype == np.uint16:
        img = (img.astype(np.uint32) * 255 + 32767) // 65535
    return np.ascontiguousarray(img[:, :, ::-1]).astype(np.uint8)


def undistorted_photo(plan: FlightPlan, name: str, path) -> np.ndarray:
    """The photo of frame ``name`` resampled onto its pinhole (bicubic, the same mapping as the camera's rays),
    refused in one line if its size is not its camera's."""
    import cv2
    lc = plan.lens_camera(name)
    img = read_photo(path)
    c = lc.camera
    if img.shape[:2] != (c.height, c.width):
        raise WhugenError(f"{path}: {img.shape[1]} x {img.shape[0]} px, but camera {name} "
                          f"({plan.by_name(name).given.get('source')}) is {c.width} x {c.height}")
    pin = plan.camera(name)
    if lc.lens.is_identity and pin.f_px == c.f_px and pin.fy_px == c.fy_px:
        return img
    mu, mv = lc.to_pinhole_maps(pin)
    return cv2.remap(img, mu, mv, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


def check_photos(plan: FlightPlan, photos_dir) -> dict[str, Path]:
    """match_photos, and each photo's size (from its header) against its camera's; one line for the first wrong."""
    from PIL import Image, UnidentifiedImageError
    photos = match_photos(plan, photos_dir)
    for name, path in photos.items():
        g = plan.by_name(name).given
        try:
            with Image.open(path) as im:
                size = im.size
        except (OSError, UnidentifiedImageError) as e:
            raise WhugenError(f"{path}: not a readable image ({e})") from None
        if size != (g["width"], g["height"]):
            raise WhugenError(f"{path}: {size[0]} x {size[1]} px, but its camera ({g.get('source')}, frame {name}) "
                              f"is {g['width']} x {g['height']}")
    return photos
