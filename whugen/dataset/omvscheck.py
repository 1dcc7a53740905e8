"""`whugen check` on a rig's sets: the full-size set of a rig (EXR depths, OMVS camera files), the WHU-OMVS
training layout and its predict layout.

What it measures (each against the depth and the cameras, not against what wrote them):

* files: the split's index.txt lists areas that exist; image_path.txt and viewpair.txt parse token by token as
  the public readers take them (ids in range, no blank tokens); every crop has its image, camera file, depth,
  mask and normals; the camera file's words stand where the readers look (Twc at 2..17 with a last row of
  0 0 0 1, K at 18..26, the depth range at 27..29), its size is the image's, its range brackets the depth;
* masks equal ``depth > 0`` pixel for pixel; normals (decoded from (n + 1) / 2) are unit length and agree with
  the depth's own normals (as for the layers);
* crops against their frames: when the full-size set is at hand, a sample of crops equals its window of the
  frame (image and depth, exactly);
* cross-view agreement: each reference's depth reprojected into its first source (as for WHU sets:
  agreement within two depth intervals of the points both see, and the photometric error against a 3 px
  control).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.exr import read_exr
from ..formats.images import read_grey8_png, read_png_window
from ..formats.lists import read_viewpair as read_full_viewpair
from ..formats.omvscam import read_omvs_camfile
from . import layercheck as lc
from .measures import GeometryTally, judge, photometric, reproject

#: crops (per area) whose cross-view agreement, normals and frame windows are measured
MAX_REFS_PER_AREA = 48
#: oblique views meet the ground at grazing angles, where the nearest source pixel's depth can be more than
#: two intervals off: the agreement bar for them
OMVS_AGREEMENT_MIN = 0.90


def detect(path: Path) -> str | None:
    """'rig-fullsize', 'omvs', 'omvs-predict' or None."""
    from .fullset import is_rig_set
    if (path / "Cams").is_dir() and (path / "Depths").is_dir() and is_rig_set(path):
        return "rig-fullsize"
    if (path / "source" / "image_path.txt").is_file() and (path / "source" / "camera_info.txt").is_file():
        return "omvs-predict"
    for s in ("train", "test", "val"):
        idx = path / s / "index.txt"
        if idx.is_file():
            areas = idx.read_text().split()
            if areas and (path / s / areas[0] / "info" / "viewpair.txt").is_file():
                return "omvs"
    return None


def read_image_path(p: Path) -> dict[int, tuple[str, str]]:
    """id -> (name, path) of an image_path.txt, token by token as the readers take it."""
    tok = p.read_text().split()
    try:
        n = int(tok[0])
        out = {int(tok[1 + 3 * i]): (tok[2 + 3 * i], tok[3 + 3 * i]) for i in range(n)}
    except (IndexError, ValueError):
        raise WhugenError(f"{p}: not N then N triples 'id name path'") from None
    if len(tok) != 1 + 3 * n:
        raise WhugenError(f"{p}: {len(tok) - 1} tokens after N = {n}, expected {3 * n}")
    return out


def read_viewpair(p: Path, ids) -> list[tuple[int, list[tuple[int, float]]]]:
    lines = p.read_text().split("\n")
    try:
        n = int(lines[0])
        recs = []
        for k in range(n):
            ref = int(lines[1 + 2 * k])
            t = lines[2 + 2 * k].split()
            m = int(t[0])
            if len(t) != 1 + 2 * m:
                raise ValueError(f"record {k}: {len(t)} tokens for {m} sources")
            srcs = [(int(t[1 + 2 * j]), float(t[2 + 2 * j])) for j in range(m)]
            recs.append((ref, srcs))
    except (IndexError, ValueError) as e:
        raise WhugenError(f"{p}: not the MVSNet pair format ({e})") from None
    bad = [r for r, s in recs for i in [r] + [j for j, _ in s] if i not in ids]
    if bad:
        raise WhugenError(f"{p}: ids not in image_path.txt: {bad[:5]}")
    return recs


def _check_cam(rep, oc, path, shape, depth):
    cam = oc.camera
    if (cam.height, cam.width) != shape:
        return rep.add("camera files: size", False, f"{path}: {cam.width} x {cam.height}, the image is "
                                                      f"{shape[1]} x {shape[0]}")
    v = depth[depth > 0]
    if len(v) and not (oc.depth_min_m <= v.min() and v.max() <= oc.depth_max_m):
        return rep.add("camera files: the depth range brackets the depth", False,
                       f"{path}: depths {v.min():.2f}-{v.max():.2f} m, range {oc.depth_min_m}-{oc.depth_max_m}")
    return True


def check_omvs(path: Path, rep) -> None:
    fullsize = None
    if (path / "crop.json").is_file():
        fs_path = Path(json.loads((path / "crop.json").read_text()).get("fullsize", ""))
        if (fs_path / "plan.yaml").is_file():
            fullsize = fs_path
    for split in ("train", "test", "val"):
        idx = path / split / "index.txt"
        if not idx.is_file():
            continue
        areas = idx.read_text().split()
        missing = [a for a in areas if not (path / split / a / "info").is_dir()]
        if not rep.add(f"{split}: index.txt lists areas that exist", bool(areas) and not missing,
                       f"{len(areas)} areas" + (f"; missing {', '.join(missing[:3])}" if missing else "")):
            continue
        tally = GeometryTally()
        ltally = lc.LayerTally()
        n_crops = n_files_bad = n_window = n_window_bad = mask_good = mask_n = 0
        problems = []
        for a in areas:
            base = path / split / a
            try:
                ids = read_image_path(base / "info" / "image_path.txt")
                recs = read_viewpair(base / "info" / "viewpair.txt", ids)
            except WhugenError as e:
                rep.add(f"{split}: info files", False, str(e))
                return
            n_crops += len(ids)
            for i, (name, _) in ids.items():
                for sub, ext in (("images", ".png"), ("cams", ".txt"), ("depths", ".exr"), ("masks", ".png"),
                                 ("normals", ".exr")):
                    if not (base / sub / f"{name}{ext}").is_file():
                        n_files_bad += 1
                        problems.append(f"{base / sub / name}{ext} missing")
            cache = {}

            def load(i):
                if i not in cache:
                    name = ids[i][0]
                    oc = read_omvs_camfile(base / "cams" / f"{name}.txt")
                    img = read_png_window(base / "images" / f"{name}.png", None, None, "rgb")
                    dep = read_exr(base / "depths" / f"{name}.exr")
                    mask = read_grey8_png(base / "masks" / f"{name}.png")
                    cache[i] = (oc, img, dep, mask)
                return cache[i]

            for i, (name, _) in ids.items():        # every crop's mask against its depth
                try:
                    dep = read_exr(base / "depths" / f"{name}.exr")
                    mask = read_grey8_png(base / "masks" / f"{name}.png")
                except WhugenError as e:
                    problems.append(str(e))
                    continue
                if mask.shape != dep.shape:
                    problems.append(f"{base / 'masks' / name}.png: {mask.shape}, its depth is {dep.shape}")
                    continue
                mask_good += int((np.where(dep > 0, 255, 0) == mask).sum())
                mask_n += int(mask.size)
            step = max(1, len(recs) // MAX_REFS_PER_AREA)
            for ref, srcs in recs[::step]:
                try:
                    oc, img, dep, mask = load(ref)
                except WhugenError as e:
                    problems.append(str(e))
                    continue
                name = ids[ref][0]
                if dep.dtype != np.float32 or dep.ndim != 2:
                    problems.append(f"{base / 'depths' / name}.exr: {dep.dtype} {dep.shape}, expected float32 (H, W)")
                    continue
                if not _check_cam(rep, oc, base / "cams" / f"{name}.txt", img.shape[:2], dep):
                    return
                nrm = read_exr(base / "normals" / f"{name}.exr").astype(np.float64) * 2.0 - 1.0
                ltally.add("normals", lc.normal_agreement(oc.camera, dep, nrm))
                if fullsize is not None:
                    n_window += 1
                    frame = f"{name.split('/')[1].rsplit('_', 1)[0]}-{name.split('/')[0]}"
                    x, y = oc.xoff_px, oc.yoff_px
                    h, w = dep.shape
                    fd = read_exr(fullsize / "Depths" / f"{frame}.exr")[y:y + h, x:x + w]
                    fi = read_png_window(fullsize / "Images" / f"{frame}.png", (y, y + h), (x, x + w), "rgb")
                    if not (np.array_equal(fd, dep) and np.array_equal(fi, img)):
                        n_window_bad += 1
                if not srcs:
                    continue
                s = srcs[0][0]
                try:
                    so, simg, sdep, _ = load(s)
                except WhugenError as e:
                    problems.append(str(e))
                    continue
                res = reproject(oc.camera, dep, so.camera, sdep, oc.depth_interval_m)
                ph = photometric(img, simg, res[4], res[5], res[6])
                tally.add(res, ph)
                for k in list(cache):
                    if len(cache) > 64:
                        cache.pop(k)
        rep.add(f"{split}: every crop has its image, camera file, depth, mask and normals", n_files_bad == 0,
                f"{n_crops} crops" + (f"; {problems[0]}" if n_files_bad else ""))
        if problems and n_files_bad == 0:
            rep.add(f"{split}: files readable", False, problems[0])
        rep.add(f"{split}: masks are 255 exactly where the depth is valid (0 elsewhere)",
                mask_n > 0 and mask_good == mask_n, f"{mask_good} of {mask_n} pixels")
        if fullsize is not None:
            rep.add(f"{split}: crops equal their windows of the frames", n_window_bad == 0,
                    f"{n_window - n_window_bad} of {n_window} crops")
        summ = tally.summary()
        rep.metrics[split] = {"areas": len(areas), "crops": n_crops, **summ}
        _judge_omvs(rep, split, summ)
        ltally.judge(rep, split)


def _judge_omvs(rep, label, summ):
    """The WHU judgement, with the oblique agreement bar."""
    judge(rep, label, summ, OMVS_AGREEMENT_MIN)


def check_rig_fullsize(path: Path, rep) -> None:
    """A rig's full-size set: every frame's files, camera files against sizes and depth, normals against the
    depth, and each frame's depth reprojected into the first view of its viewpair line."""
    from ..flight import FlightPlan
    plan = FlightPlan.load(path / "plan.yaml")
    names = [im.name for im in plan.images]
    missing = [f"{sub}/{n}{ext}" for n in names for sub, ext in
               (("Images", ".png"), ("Depths", ".exr"), ("Cams", ".txt"), ("Normals", ".exr"))
               if not (path / sub / f"{n}{ext}").is_file()]
    if not rep.add("every planned frame has its image, EXR depth, camera file and normals", not missing,
                   f"{len(names)} frames" + (f"; missing {', '.join(missing[:4])}" if missing else "")):
        return
    tally = GeometryTally()
    ltally = lc.LayerTally()
    try:
        _, pairs = read_full_viewpair(path / "viewpair.txt")
    except WhugenError as e:
        rep.add("viewpair.txt", False, str(e))
        return
    first = {ref: srcs[0] for ref, srcs in pairs.items() if srcs}
    for n in names[: 4 * len(plan.rig.cameras)]:
        oc = read_omvs_camfile(path / "Cams" / f"{n}.txt")
        if oc.camera != plan.camera(n):
            rep.add("camera files are the plan's cameras", False, f"{path / 'Cams' / n}.txt")
            return
        dep = read_exr(path / "Depths" / f"{n}.exr")
        img = read_png_window(path / "Images" / f"{n}.png", None, None, "rgb")
        if not _check_cam(rep, oc, path / "Cams" / f"{n}.txt", img.shape[:2], dep):
            return
        cam = oc.camera
        w, h = min(512, cam.width), min(512, cam.height)
        x, y = (cam.width - w) // 2, (cam.height - h) // 2
        nrm = read_exr(path / "Normals" / f"{n}.exr")[y:y + h, x:x + w]
        ltally.add("normals", lc.normal_agreement(cam.crop(x, y, w, h), dep[y:y + h, x:x + w], nrm))
        s = first.get(n)
        if s:
            sc = read_omvs_camfile(path / "Cams" / f"{s}.txt").camera
            sd = read_exr(path / "Depths" / f"{s}.exr")
            si = read_png_window(path / "Images" / f"{s}.png", None, None, "rgb")
            res = reproject(cam, dep, sc, sd, oc.depth_interval_m, 4)
            tally.add(res, photometric(img, si, res[4], res[5], res[6], 4))
    summ = tally.summary()
    rep.metrics["rig-fullsize"] = {"frames": len(names), **summ}
    _judge_omvs(rep, "rig full-size", summ)
    ltally.judge(rep, "rig full-size")


def check_omvs_predict(path: Path, rep) -> None:
    src = path / "source"
    try:
        ids = read_image_path(src / "image_path.txt")
        recs = read_viewpair(src / "viewpair.txt", ids)
    except WhugenError as e:
        rep.add("predict: source files", False, str(e))
        return
    missing = [p for _, p in ids.values() if not Path(p).is_file()]
    rep.add("predict: every image path opens as written", not missing,
            f"{len(ids)} images" + (f"; missing {missing[0]}" if missing else ""))
    rows = [ln.split() for ln in (src / "image_info.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    cams = [ln.split() for ln in (src / "camera_info.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    rep.add("predict: image_info.txt has 17 tokens a row, one row an image", len(rows) == len(ids)
            and all(len(r) == 17 for r in rows), f"{len(rows)} rows")
    rep.add("predict: camera_info.txt has 13 tokens a row", bool(cams) and all(len(c) == 13 for c in cams),
            f"{len(cams)} cameras")
    gt = [n for n, _ in ids.values() if not (path / "GT" / "GT_Depths" / f"{n}.exr").is_file()]
    rep.add("predict: every image has its GT depth", not gt, f"missing {gt[0]}" if gt else f"{len(ids)} depths")
    rep.add("predict: viewpair.txt has a record per image", len(recs) == len(ids), f"{len(recs)} records")
