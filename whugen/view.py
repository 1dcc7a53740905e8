"""`whugen view`: the scene, a flight's frustums and footprints, and a set's depth back-projected as point
clouds, in a pyvista (VTK) window, or off-screen into a screenshot.

The scene is drawn with one colour per face (its material's mean texel times its tint: the atlas wraps
materials in repeat units, which a single VTK texture cannot); a tiled store is drawn from the tiles near
the flight (or all, up to ``MAX_VIEW_FACES``). Each planned camera is a frustum: lines from its projection
centre to the ground corners of its view and the footprint between them. With a full-size set, the named
frames' depths are back-projected (every ``stride``-th pixel) and drawn as points, one colour a frame: where
two frames' clouds do not coincide, a camera or depth convention is wrong. With a multi-view set and a
unit, each view's tiles are back-projected the same way, one colour a view.

``--from NAME`` looks through planned camera NAME (its projection centre, axes and vertical field of view;
the principal point must be centred), so a screenshot can be compared pixel for pixel with whugen's own
projection (tests/test_view.py does).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import WhugenError
from .flight import ground_corners

MAX_VIEW_FACES = 4_000_000
#: colours of the frames' clouds, in order
VIEW_COLOURS = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
                (240, 50, 230), (210, 245, 60)]


def require_pyvista():
    try:
        import pyvista as pv
    except ImportError:
        raise WhugenError("whugen view needs pyvista: pip install 'whugen[view]'") from None
    return pv


def face_colours(scene) -> np.ndarray:
    """(M, 3) uint8: each face's material mean colour times its tint."""
    mean = np.zeros((len(scene.materials), 3))
    for k, (x, y, w, h, _, _) in enumerate(scene.materials):
        mean[k] = scene.atlas[y:y + h, x:x + w].reshape(-1, 3).mean(0)
    c = mean[scene.face_material] * (scene.face_tint.astype(np.float64) / 128.0)
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


def scene_mesh(pv, scene, plan=None):
    if hasattr(scene, "tiles"):             # a tiled store: the tiles near the flight (or all that fit)
        if plan is not None:
            xs = np.concatenate([plan.camera(im).footprint(plan.ground_z_m) for im in plan.images])
            x0, y0 = xs.min(0) - 50
            x1, y1 = xs.max(0) + 50
            tiles = [t for t in scene.tiles if t["bounds_local_m"][1][0] >= x0 and t["bounds_local_m"][0][0] <= x1
                     and t["bounds_local_m"][1][1] >= y0 and t["bounds_local_m"][0][1] <= y1]
        else:
            tiles = list(scene.tiles)
        from .scene.core import merge_scenes
        parts, n = [], 0
        for t in tiles:
            part = scene.tile_scene(t)
            if n + part.n_faces > MAX_VIEW_FACES:
                break
            parts.append(part)
            n += part.n_faces
        if not parts:
            raise WhugenError("no scene tile lies under the flight")
        scene = merge_scenes(parts, dict(scene.meta))
    faces = np.hstack([np.full((len(scene.faces), 1), 3, np.int64), scene.faces.astype(np.int64)]).ravel()
    mesh = pv.PolyData(scene.vertices.astype(np.float64), faces)
    mesh.cell_data["rgb"] = face_colours(scene)
    return mesh


def frustum_lines(plan, names=None) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), VTK line cells) of every (or the named) planned camera's frustum and footprint."""
    pts, cells = [], []
    for im in plan.images:
        if names and im.name not in names:
            continue
        cam = plan.camera(im)
        corners = ground_corners(cam, plan.ground_z_m)
        base = len(pts)
        pts += [cam.C_world] + list(corners)
        for k in range(4):
            cells += [2, base, base + 1 + k]                        # centre to corner
            cells += [2, base + 1 + k, base + 1 + (k + 1) % 4]      # footprint edge
    return np.array(pts, np.float64).reshape(-1, 3), np.array(cells, np.int64)


def frame_clouds(fullsize, names, stride: int = 8):
    """[(points (N, 3), colour)] of the frames' depths back-projected, every ``stride``-th pixel."""
    from .dataset.fullset import is_rig_set
    fullsize = Path(fullsize)
    rig = is_rig_set(fullsize)
    out = []
    for k, n in enumerate(names):
        if rig:
            from .formats.exr import read_exr
            from .formats.omvscam import read_omvs_camfile
            cam = read_omvs_camfile(fullsize / "Cams" / f"{n}.txt").camera
            d = read_exr(fullsize / "Depths" / f"{n}.exr")
        else:
            from .formats.camfile import read_camfile
            from .formats.images import read_depth_png
            cam = read_camfile(fullsize / "Cams" / f"{n}.txt").camera
            d = read_depth_png(fullsize / "Depths" / f"{n}.png")
        vv, uu = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
        dd = d[vv, uu]
        ok = dd > 0
        if not ok.any():
            raise WhugenError(f"{fullsize / 'Depths' / n}: no valid depth to show")
        out.append((cam.backproject(uu[ok], vv[ok], dd[ok]), VIEW_COLOURS[k % len(VIEW_COLOURS)]))
    return out


def unit_clouds(mvs, unit: str, stride: int = 8):
    """[(points, colour)] of a multi-view unit: each view's tiles back-projected, one colour a view."""
    from .formats.camfile import read_camfile
    from .formats.images import read_depth_png
    mvs = Path(mvs)
    split = next((mvs / s for s in ("train", "test", "") if (mvs / s / "Images" / unit).is_dir()), None)
    if split is None:
        raise WhugenError(f"{mvs}: no unit {unit!r} in train/ or test/")
    out = []
    views = sorted(int(p.name) for p in (split / "Images" / unit).iterdir() if p.name.isdigit())
    for k, v in enumerate(views):
        pts = []
        for cp in sorted((split / "Cams" / unit / str(v)).glob("*.txt")):
            cam = read_camfile(cp).camera
            d = read_depth_png(split / "Depths" / unit / str(v) / f"{cp.stem}.png")
            vv, uu = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
            dd = d[vv, uu]
            ok = dd > 0
            pts.append(cam.backproject(uu[ok], vv[ok], dd[ok]))
        if pts:
            out.append((np.concatenate(pts), VIEW_COLOURS[k % len(VIEW_COLOURS)]))
    if not out:
        raise WhugenError(f"{split}: unit {unit} has no depth to show")
    return out


def look_through(pv_camera, cam) -> None:
    """Point a VTK camera through a whugen camera (centred principal point; the vertical field of view
    spans the image's pixel edges, as VTK's viewport does)."""
    if abs(cam.x0_px - (cam.width - 1) / 2) > 1e-6 or abs(cam.y0_px - (cam.height - 1) / 2) > 1e-6:
        raise WhugenError(f"camera {cam.name}: --from needs a centred principal point")
    look = -cam.Rwc[:, 2]
    pv_camera.position = tuple(cam.C_world)
    pv_camera.focal_point = tuple(cam.C_world + 100.0 * look)
    pv_camera.up = tuple(cam.Rwc[:, 1])
    pv_camera.view_angle = math.degrees(2.0 * math.atan(cam.height / (2.0 * cam.fy_px)))


def build(scene=None, plan=None, fullsize=None, frames=(), window_size=(1280, 900), off_screen=False,
          from_camera=None, markers=None, show_scene=True, stride=8, mvs=None, unit=None):
    """The pyvista Plotter of a view (see the module docstring); ``markers``: (N, 3) world points drawn as
    large magenta dots without lighting (what the screenshot test finds)."""
    pv = require_pyvista()
    p = pv.Plotter(off_screen=off_screen, window_size=tuple(int(v) for v in window_size))
    p.set_background("white")
    if scene is not None and show_scene:
        p.add_mesh(scene_mesh(pv, scene, plan), scalars="rgb", rgb=True, lighting=False)
    if plan is not None:
        pts, cells = frustum_lines(plan)
        if len(pts):
            p.add_mesh(pv.PolyData(pts, lines=cells), color="black", line_width=1, lighting=False)
    if fullsize is not None and frames:
        for pts, col in frame_clouds(fullsize, frames, stride):
            p.add_points(pts, color=col, point_size=3, lighting=False)
    if mvs is not None and unit:
        for pts, col in unit_clouds(mvs, unit, stride):
            p.add_points(pts, color=col, point_size=3, lighting=False)
    if markers is not None:
        p.add_points(np.asarray(markers, np.float64).reshape(-1, 3), color=(255, 0, 255), point_size=14,
                     lighting=False, render_points_as_spheres=False)
    if from_camera is not None:
        look_through(p.camera, from_camera)
        p.camera.clipping_range = (0.1, 1e5)
    else:
        p.view_isometric()
    return p


def screenshot(path, **kw) -> Path:
    """Render a view off-screen into a PNG (no display needed)."""
    from .formats.images import write_rgb_png
    p = build(off_screen=True, **kw)
    img = p.screenshot(return_img=True)
    p.close()
    return write_rgb_png(path, np.ascontiguousarray(img[:, :, :3]))
