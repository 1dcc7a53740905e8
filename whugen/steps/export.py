"""`whugen export`: the same flight for other MVS tools.

``--format mvsnet`` (the BlendedMVS layout that MVSNet, CasMVSNet, TransMVSNet, MVSFormer read)::

    OUT/blended_images/<id:08d>.jpg          the images (JPEG, quality 95)
    OUT/cams/<id:08d>_cam.txt                world-to-camera 'extrinsic' 4x4 (OpenCV frame), 'intrinsic' 3x3,
                                             'DEPTH_MIN DEPTH_INTERVAL DEPTH_NUM DEPTH_MAX'
    OUT/cams/pair.txt                        N, then per view: its id, and '10 id score id score ...'
    OUT/rendered_depth_maps/<id:08d>.pfm     float32 z-depth in metres, 0 = none
    OUT/cams/names.txt                       id -> whugen image name

From a multi-view set, every (unit, tile) becomes such a folder, ``OUT/<unit>_<RRRCCC>/``.

``--format colmap`` (a COLMAP text model with the known poses)::

    OUT/sparse/cameras.txt   one PINHOLE camera per image: fx fy cx cy
    OUT/sparse/images.txt    IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME (world-to-camera, OpenCV frame)
    OUT/sparse/points3D.txt  empty: COLMAP triangulates with the poses fixed
    OUT/images/<name>.png

COLMAP puts the centre of the top-left pixel at (0.5, 0.5), whugen at (0, 0): cx = x0 + 0.5, cy = y0 + 0.5.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from .. import WhugenError
from ..camera import Camera
from ..formats.atomic import atomic_write_bytes, atomic_write_text
from ..formats.camfile import read_camfile
from ..formats.colmap import LOCAL_FRAME_MARK, rotation_to_quaternion
from ..formats.images import read_depth_png, read_rgb_png, write_pfm
from ..formats.lists import read_index, read_pairs

FORMATS = ("mvsnet", "colmap")


# ------------------------------------------------------------------------------------------ MVSNet cams
def format_mvsnet_cam(cam: Camera, depth_min_m: float, depth_interval_m: float, depth_max_m: float) -> str:
    K, R, t = cam.to_opencv()
    E = np.eye(4)
    E[:3, :3] = R
    E[:3, 3] = t
    num = int(round((depth_max_m - depth_min_m) / depth_interval_m)) + 1
    lines = ["extrinsic"] + [" ".join(repr(float(v)) for v in row) for row in E] + ["", "intrinsic"]
    lines += [" ".join(repr(float(v)) for v in row) for row in K]
    dmin, dint = float(depth_min_m), float(depth_interval_m)
    lines += ["", f"{dmin!r} {dint!r} {num} {round(dmin + (num - 1) * dint, 9)!r}"]
    return "\n".join(lines) + "\n"


def _link_or_copy(src: Path, dst: Path):
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _write_jpeg(path: Path, rgb: np.ndarray):
    ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise WhugenError(f"{path}: JPEG encoding failed")
    atomic_write_bytes(path, buf.tobytes())


def _mvsnet_scan(out: Path, views: list[tuple[str, object, np.ndarray, np.ndarray]], pairs: list[list[tuple[int, float]]]):
    """views: (name, CamFile, rgb, depth_m); pairs: per view [(source id, score), ...]."""
    for sub in ("blended_images", "cams", "rendered_depth_maps"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for i, (name, cf, rgb, depth) in enumerate(views):
        _write_jpeg(out / "blended_images" / f"{i:08d}.jpg", rgb)
        atomic_write_text(out / "cams" / f"{i:08d}_cam.txt",
                          format_mvsnet_cam(cf.camera, cf.depth_min_m, cf.depth_interval_m, cf.depth_max_m))
        write_pfm(out / "rendered_depth_maps" / f"{i:08d}.pfm", depth)
    lines = [str(len(views))]
    for i, srcs in enumerate(pairs):
        lines.append(str(i))
        lines.append(" ".join([str(len(srcs))] + [f"{j} {score:.4f}" for j, score in srcs]))
    atomic_write_text(out / "cams" / "pair.txt", "\n".join(lines) + "\n")
    atomic_write_text(out / "cams" / "names.txt", "".join(f"{i:08d} {v[0]}\n" for i, v in enumerate(views)))


def export_mvsnet(src: Path, out: Path, kind: str) -> dict:
    if kind == "fullsize":
        names = sorted(p.stem for p in (src / "Cams").glob("*.txt"))
        idx = {n: i for i, n in enumerate(names)}
        lines = (src / "viewpair.txt").read_text().splitlines()
        vp = {}
        for ln in lines[2:]:
            tok = ln.split()
            if tok:
                vp[tok[0]] = [(idx[tok[2 * j]], float(tok[2 * j + 1]) * 100) for j in range(1, len(tok) // 2)]
        views = [(n, read_camfile(src / "Cams" / f"{n}.txt"), read_rgb_png(src / "Images" / f"{n}.png"),
                  read_depth_png(src / "Depths" / f"{n}.png")) for n in names]
        _mvsnet_scan(out, views, [vp.get(n, []) for n in names])
        return {"scans": 1, "views": len(views)}
    scans = 0
    for split in ("train", "test"):
        base = src / split
        if not (base / "index.txt").exists():
            continue
        n_views = None
        for unit in read_index(base / "index.txt"):
            vdirs = sorted(int(p.name) for p in (base / "Images" / unit).iterdir() if p.name.isdigit())
            n_views = len(vdirs)
            for t in sorted(p.stem for p in (base / "Cams" / unit / "0").glob("*.txt")):
                views = []
                for v in vdirs:
                    cf = read_camfile(base / "Cams" / unit / str(v) / f"{t}.txt")
                    views.append((f"{split}/{unit}/{v}/{t}", cf, read_rgb_png(base / "Images" / unit / str(v) / f"{t}.png"),
                                  read_depth_png(base / "Depths" / unit / str(v) / f"{t}.png")))
                cs = [vw[1].camera.C_world for vw in views]
                pairs = [[(j, 1.0 / (1.0 + float(np.linalg.norm(cs[i] - cs[j])))) for j in
                          sorted((j for j in range(len(views)) if j != i), key=lambda j: np.linalg.norm(cs[i] - cs[j]))]
                         for i in range(len(views))]
                _mvsnet_scan(out / f"{unit}_{t}", views, pairs)
                scans += 1
        read_pairs(base / "pair.txt", n_views)
    return {"scans": scans}


# ------------------------------------------------------------------------------------------ COLMAP
def format_colmap(cams: list[Camera], origin=None) -> tuple[str, str]:
    """cameras.txt and images.txt of pinhole cameras (centres in the scene's local frame; ``origin``, the
    scene's origin in its CRS, is written in a comment atop images.txt so `whugen render --cameras` reads
    the model back exactly)."""
    c_lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
               f"# Number of cameras: {len(cams)}"]
    i_lines = ["# Image list with two lines of data per image:",
               "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)",
               f"# Number of images: {len(cams)}, mean observations per image: 0"]
    if origin is not None:
        i_lines.insert(0, LOCAL_FRAME_MARK + " " + " ".join(repr(float(v)) for v in origin))
    for k, cam in enumerate(cams, start=1):
        K, R, t = cam.to_opencv()
        params = [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5]
        c_lines.append(f"{k} PINHOLE {cam.width} {cam.height} " + " ".join(repr(v) for v in params))
        q = rotation_to_quaternion(R)
        i_lines.append(" ".join([str(k)] + [repr(float(v)) for v in q] + [repr(float(v)) for v in t]
                                + [str(k), f"{cam.name}.png"]))
        i_lines.append("")
    return "\n".join(c_lines) + "\n", "\n".join(i_lines) + "\n"


def export_colmap(src: Path, out: Path) -> dict:
    names = sorted(p.stem for p in (src / "Cams").glob("*.txt"))
    cams = [read_camfile(src / "Cams" / f"{n}.txt").camera for n in names]
    cams = [Camera(c.Rwc, c.C_world, c.f_px, c.x0_px, c.y0_px, c.width, c.height, n) for c, n in zip(cams, names)]
    (out / "sparse").mkdir(parents=True, exist_ok=True)
    (out / "images").mkdir(parents=True, exist_ok=True)
    try:
        origin = json.loads((src / "render.json").read_text()).get("scene_meta", {}).get("origin")
    except (OSError, ValueError, AttributeError):
        origin = None
    cam_txt, img_txt = format_colmap(cams, origin if isinstance(origin, list) and len(origin) == 3 else None)
    atomic_write_text(out / "sparse" / "cameras.txt", cam_txt)
    atomic_write_text(out / "sparse" / "images.txt", img_txt)
    atomic_write_text(out / "sparse" / "points3D.txt", "# 3D point list with one line of data per point:\n"
                      "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                      "# Number of points: 0, mean track length: 0\n")
    for n in names:
        _link_or_copy(src / "Images" / f"{n}.png", out / "images" / f"{n}.png")
    return {"images": len(names)}


def export(src, out, fmt: str) -> dict:
    from ..dataset.check import detect_layout
    from ..formats.atomic import ensure_writable_dir

    if fmt not in FORMATS:
        raise WhugenError(f"unknown export format {fmt!r} (choose from {', '.join(FORMATS)})")
    src = Path(src)
    if not src.is_dir():
        raise WhugenError(f"{src}: no such folder")
    try:
        kind = detect_layout(src)
    except WhugenError:
        raise WhugenError(f"{src}: not a whugen full-size or multi-view set") from None
    if kind not in ("fullsize", "mvs"):
        raise WhugenError(f"{src}: a {kind} set cannot be exported; give a full-size or multi-view set")
    out = ensure_writable_dir(out)
    if fmt == "colmap":
        if kind != "fullsize":
            raise WhugenError(f"{src}: the COLMAP export takes a full-size set")
        return export_colmap(src, out)
    return export_mvsnet(src, out, kind)
