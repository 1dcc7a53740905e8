"""`whugen preview`: pictures of a scene, a flight or a dataset, as PNGs, with no window.

* a scene (or a flight over it): an oblique 3D view rendered by whugen's own rasteriser from the south-west,
  with the camera frustums of the flight drawn in magenta (apex dot, edges to the image corners on the
  ground, footprint);
* a full-size set: the same view of its scene with its flight, beside a contact sheet of frames;
* a multi-view set: a contact sheet of units (all views side by side, the reference's colour-mapped depth
  and its valid mask) and a histogram of depths;
* a stereo set: left, right, colour-mapped disparity and valid mask per tile, and a histogram of disparities.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from . import WhugenError
from .camera import Camera
from .formats.atomic import atomic_write_bytes
from .formats.images import encode_rgb_png, read_depth_png, read_rgb_png, read_u16_png
from .report import colour_depth, label

FRUSTUM_RGB = (255, 0, 255)


def overview_camera(scene, width=1280, height=960, elevation_deg=45.0, azimuth_deg=225.0, extra_points=None) -> Camera:
    """An oblique camera from ``azimuth`` (degrees from north, clockwise; 225 = south-west) that frames the
    scene's bounds and ``extra_points`` (the flight's projection centres)."""
    b = scene.bounds
    if extra_points is not None and len(extra_points):
        pts = np.vstack([b, np.asarray(extra_points, np.float64)])
        b = np.array([pts.min(0), pts.max(0)])
    centre = (b[0] + b[1]) / 2.0
    radius = float(np.linalg.norm(b[1] - b[0])) / 2.0
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    direction = np.array([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)])
    f = width / 2.0 / np.tan(np.radians(25.0))
    dist = radius / np.sin(np.radians(25.0)) * 1.05
    return Camera.look_at(centre + direction * dist, centre, f, width, height)


def draw_frustums(img: np.ndarray, view: Camera, cameras: list[Camera], ground_z_m: float,
                  colour=FRUSTUM_RGB) -> list[tuple[float, float]]:
    """Draw each camera's frustum into ``img`` (RGB, in place); returns the apexes' pixel positions."""
    apexes = []
    for cam in cameras:
        corners = np.column_stack([cam.footprint(ground_z_m), np.full(4, ground_z_m)])
        pts = np.vstack([cam.C_world[None], corners])
        u, v, d = view.project(pts)
        if (d <= 0).any():
            continue
        p = [(int(round(a * 16)), int(round(b * 16))) for a, b in zip(u, v)]   # 4 bits of sub-pixel
        for k in range(4):
            cv2.line(img, p[0], p[1 + k], colour, 1, cv2.LINE_8, shift=4)
            cv2.line(img, p[1 + k], p[1 + (k + 1) % 4], colour, 1, cv2.LINE_8, shift=4)
        cv2.circle(img, p[0], 4 * 16, colour, -1, cv2.LINE_8, shift=4)
        apexes.append((float(u[0]), float(v[0])))
    return apexes


def scene_view(scene, plan=None, width=1280, height=960) -> tuple[np.ndarray, list]:
    from .render import render_frame

    view = overview_camera(scene, width, height,
                           extra_points=[c.C_world for c in plan.cameras()] if plan is not None else None)
    fr = render_frame(scene, view, "raster", antialias=2, background_rgb=(235, 238, 242))
    img = fr.rgb.copy()
    apexes = draw_frustums(img, view, plan.cameras(), plan.ground_z_m) if plan is not None else []
    return img, apexes


def _label(img, text):
    return label(img, text, 0.5)


def _stack(rows, gap=4):
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, gap), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    return np.concatenate(rows, 0)


def _hstack(cells, gap=4):
    h = max(c.shape[0] for c in cells)
    out = []
    for c in cells:
        out += [np.pad(c, ((0, h - c.shape[0]), (0, 0), (0, 0)), constant_values=255),
                np.full((h, gap, 3), 255, np.uint8)]
    return np.concatenate(out[:-1], 1)


def _thumb(img, h=160):
    s = h / img.shape[0]
    return cv2.resize(img, (max(1, round(img.shape[1] * s)), h), interpolation=cv2.INTER_AREA)


def _mask_rgb(valid):
    return np.where(valid[..., None], np.uint8(230), np.uint8(30)).repeat(3, axis=2).astype(np.uint8)


def histogram_png(values, xlabel, title, path):
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
    ax.hist(values, bins=80, color="#4477aa")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("pixels")
    ax.set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def mvs_sheet(root: Path, max_units=4):
    rows, depths = [], []
    for split in ("train", "test"):
        idx = root / split / "index.txt"
        if not idx.exists():
            continue
        for unit in idx.read_text().split()[:max_units]:
            views = sorted(int(p.name) for p in (root / split / "Images" / unit).iterdir() if p.name.isdigit())
            tiles = sorted(p.stem for p in (root / split / "Images" / unit / "0").glob("*.png"))
            t = tiles[len(tiles) // 2]
            cells = [_label(_thumb(read_rgb_png(root / split / "Images" / unit / str(v) / f"{t}.png")),
                            f"{split}/{unit}/{v}/{t}") for v in views]
            ref = 1 if len(views) > 1 else 0
            d = read_depth_png(root / split / "Depths" / unit / str(ref) / f"{t}.png")
            depths.append(d[d > 0][::7])
            cells += [_label(_thumb(colour_depth(d)), "depth, view 1"), _label(_thumb(_mask_rgb(d > 0)), "valid")]
            rows.append(_hstack(cells))
    if not rows:
        raise WhugenError(f"{root}: no units to show")
    return _stack(rows), np.concatenate(depths)


def stereo_sheet(root: Path, max_tiles=4):
    rows, disps = [], []
    for lst in sorted(root.glob("*_list.txt")):
        for ln in lst.read_text().splitlines()[:max_tiles]:
            left, right, disp = (root / p[1:] for p in ln.split(","))
            d = read_u16_png(disp).astype(np.float32) / 256.0
            disps.append(d[d > 0][::7])
            rows.append(_hstack([_label(_thumb(read_rgb_png(left)), str(left.relative_to(root))),
                                 _label(_thumb(read_rgb_png(right)), "right"),
                                 _label(_thumb(colour_depth(np.where(d > 0, 1000.0 - d, 0.0))), "disparity"),
                                 _label(_thumb(_mask_rgb(d > 0)), "valid")]))
    if not rows:
        raise WhugenError(f"{root}: no stereo tiles to show")
    return _stack(rows), np.concatenate(disps)


def preview(path, out, scene_dir=None, plan_file=None) -> list[Path]:
    """Write the pictures for ``path`` (scene folder, plan file, full-size, multi-view or stereo set)."""
    from .dataset.check import detect_layout
    from .flight import FlightPlan
    from .scene.core import Scene

    path = Path(path)
    out = Path(out)
    stem = out.with_suffix("")
    written = []
    if path.is_file():                       # a flight plan
        if scene_dir is None:
            raise WhugenError(f"{path}: previewing a flight plan needs --scene")
        img, _ = scene_view(Scene.load(scene_dir), FlightPlan.load(path))
        return [atomic_write_bytes(out, encode_rgb_png(img, str(out)))]
    if not path.is_dir():
        raise WhugenError(f"{path}: no such scene, plan or dataset")
    if (path / "scene.json").exists():
        plan = FlightPlan.load(plan_file) if plan_file else None
        img, _ = scene_view(Scene.load(path), plan)
        return [atomic_write_bytes(out, encode_rgb_png(img, str(out)))]
    try:
        kind = detect_layout(path)
    except WhugenError:
        raise WhugenError(f"{path}: not a whugen scene, plan or dataset") from None
    if kind == "fullsize":
        from .report import contact_sheet
        info = json.loads((path / "render.json").read_text()) if (path / "render.json").exists() else {}
        sdir = scene_dir or info.get("scene")
        if sdir and sdir != "<memory>" and (Path(sdir) / "scene.json").exists():
            img, _ = scene_view(Scene.load(sdir), FlightPlan.load(path / "plan.yaml"))
            written.append(atomic_write_bytes(out, encode_rgb_png(img, str(out))))
        names = sorted(p.stem for p in (path / "Images").glob("*.png"))
        picks = [names[0], names[len(names) // 2], names[-1]]
        written.append(contact_sheet(path, picks, Path(f"{stem}_frames.png")))
        return written
    if kind in ("mvs", "mvs-split"):
        root = path if kind == "mvs" else path.parent
        sheet, values = mvs_sheet(root)
        written.append(atomic_write_bytes(out, encode_rgb_png(sheet, str(out))))
        written.append(histogram_png(values, "depth (m)", f"depths of {root.name}", Path(f"{stem}_depth_hist.png")))
        return written
    sheet, values = stereo_sheet(path)
    written.append(atomic_write_bytes(out, encode_rgb_png(sheet, str(out))))
    written.append(histogram_png(values, "stored disparity d - s (px)", f"disparities of {path.name}",
                                 Path(f"{stem}_disparity_hist.png")))
    return written
