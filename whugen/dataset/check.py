"""`whugen check PATH`: validate a full-size set, a multi-view set or a stereo set against docs/format.md, and
measure its ground truth.

Every file is checked (formats, sizes, the ten-line camera file, depth ranges, pair.txt in both grammars,
index.txt, list files). The ground truth is measured, not trusted:

* **reprojection agreement**: each reference depth back-projected into every source view lands on a
  source pixel whose depth agrees within two depth intervals. Points the source sees something nearer in
  front of are occluded and left out; the agreement is over the points visible in both.
* **photometric check**: the source image warped into the reference with the ground truth matches the
  reference far better than a control warped 3 px off (the ratio of the two mean errors is reported).
* **stereo**: the right tile warped into the left by the stored disparity, against the same 3 px control.

The report is printed, written as JSON and drawn as a PNG of a few tiles; any failed check fails the run.
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from .. import WhugenError, depthgeom
from . import layercheck as lc, omvscheck
from .fullset import released_frames
from .measures import (CONTROL_SHIFT_PX, PHOTO_RATIO_MAX, PHOTO_RATIO_MAX_TURNED, GeometryTally, Report, judge,
                       photometric, reproject, reproject_lens)
from ..formats.atomic import atomic_write_bytes, atomic_write_text
from ..formats.camfile import loader_window_m, outside_share, read_camfile
from ..formats.images import (depth_u16_to_m, encode_rgb_png, png_header, read_png_stored, read_u16_png,
                              verify_image_file, verify_png)
from ..formats.lists import read_index, read_pairs, read_viewpair
from ..lens import nearest_resample
from ..formats.png import default_threads
from ..parallel import thread_map

#: every (unit, reference, source) pair on its own, so one broken view cannot hide in the totals
PAIR_AGREEMENT_MIN = 0.90
PAIR_PHOTO_RATIO_MAX = 0.6


def detect_layout(path: Path) -> str:
    kind = omvscheck.detect(path)
    if kind is not None:
        return kind
    if (path / "Cams").is_dir() and (path / "Images").is_dir() and (path / "Depths").is_dir() \
            and (path / "viewpair.txt").exists():
        return "fullsize"
    if (path / "index.txt").exists() and (path / "pair.txt").exists():
        return "mvs-split"
    if any((path / s / "index.txt").exists() for s in ("train", "test")):
        return "mvs"
    if (path / "stereo.json").exists() or list(path.glob("*_list.txt")):
        return "stereo"
    raise WhugenError(f"{path}: not a whugen dataset (no full-size, multi-view or stereo layout found)")


# ------------------------------------------------------------------------------------------- files
def _check_rgb(rep, p, size=None):
    try:
        img = read_png_stored(p)
    except WhugenError as e:
        return rep.add("image readable", False, str(e)), None
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        kind = "grey" if img.ndim == 2 else f"{img.shape[2]}-channel"
        return rep.add("image is 8-bit RGB", False, f"{p}: {kind} {img.dtype}"), None
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        return rep.add("image size", False, f"{p}: {img.shape[1]} x {img.shape[0]}, expected {size[0]} x {size[1]}"), None
    return True, img


def _check_depth(rep, p, cf, size=None):
    try:
        raw = read_png_stored(p)
    except WhugenError as e:
        return rep.add("depth is a single-channel 16-bit PNG", False, str(e)), None
    if raw.dtype != np.uint16 or raw.ndim != 2:
        return rep.add("depth is a single-channel 16-bit PNG", False, f"{p}: {raw.dtype} {raw.shape}"), None
    if size is not None and (raw.shape[1], raw.shape[0]) != tuple(size):
        return rep.add("depth size", False, f"{p}: {raw.shape[1]} x {raw.shape[0]}, expected {size}"), None
    d = depth_u16_to_m(raw)
    valid = d > 0
    if cf is not None and valid.any():
        outside = outside_share(raw, cf.depth_min_m, cf.depth_max_m, cf.depth_interval_m)
        if outside > 0:
            lo, hi = loader_window_m(cf.depth_min_m, cf.depth_max_m, cf.depth_interval_m)
            dv = d[valid]
            return rep.add("depth range brackets the ground truth", False,
                           f"{p}: {outside:.1%} of valid depths ({dv.min():.2f}-{dv.max():.2f} m) are outside the "
                           f"camera file's range ({lo:g}, {hi:g}] m"), d
    return True, d


def _read_cam(rep, p):
    try:
        return read_camfile(p)
    except WhugenError as e:
        rep.add("camera file", False, str(e))
        return None


def _judge_pairs(rep, label, per_pair):
    """Fail on the worst (unit, reference, source) pair when it is far off, whatever the totals say."""
    bad_a, bad_p = [], []
    for (unit, ref, src), t in sorted(per_pair.items()):
        sm = t.summary()
        if sm["agreement"] is not None and sm["agreement"] < PAIR_AGREEMENT_MIN:
            bad_a.append(f"{unit} view {ref}->{src} {sm['agreement']:.1%}")
        if sm["photometric_ratio"] is not None and sm["photometric_ratio"] > PAIR_PHOTO_RATIO_MAX:
            bad_p.append(f"{unit} view {ref}->{src} ratio {sm['photometric_ratio']:.2f}")
    rep.add(f"{label}: reprojection agreement >= {PAIR_AGREEMENT_MIN:.0%} for every view pair", not bad_a,
            ", ".join(bad_a[:6]) + (f" and {len(bad_a) - 6} more" if len(bad_a) > 6 else ""))
    rep.add(f"{label}: photometric error below the control for every view pair (ratio <= {PAIR_PHOTO_RATIO_MAX})",
            not bad_p, ", ".join(bad_p[:6]) + (f" and {len(bad_p) - 6} more" if len(bad_p) > 6 else ""))


def _status_rgb(status):
    pal = np.array([[40, 40, 40], [60, 200, 60], [230, 40, 40], [90, 90, 200]], np.uint8)
    return pal[status]


# ------------------------------------------------------------------------------------------- layouts
#: the multi-view check measures the geometry of every fourth pixel of every tile (each row and column):
#: millions of points per set, at a quarter of the cost of every second pixel
MVS_STRIDE = 4
#: ... and the photometry on every fourth tile of each unit (tiles 0, 4, 8, ...), which it decodes; the RGB
#: files of the other tiles are verified without decoding (header, size, every chunk's CRC)
PHOTO_EVERY = 4


def check_mvs_split(path: Path, rep: Report, label: str, max_figs=3, stride=MVS_STRIDE):
    units = read_index(path / "index.txt")
    if not units:
        rep.add(f"{label}: index.txt lists units", False, f"{path / 'index.txt'} is empty")
        return
    views = sorted(int(p.name) for p in (path / "Images" / units[0]).iterdir() if p.name.isdigit()) \
        if (path / "Images" / units[0]).is_dir() else []
    n_views = len(views)
    try:
        records = read_pairs(path / "pair.txt", n_views)
        rep.add(f"{label}: pair.txt (both grammars)", True)
    except WhugenError as e:
        rep.add(f"{label}: pair.txt (both grammars)", False, str(e))
        records = []
    if views != list(range(n_views)) or n_views not in (3, 5):
        rep.add(f"{label}: view folders", False, f"{path / 'Images' / units[0]}: views {views}, expected 0..2 or 0..4")
        return
    tally = GeometryTally()
    per_pair: dict[tuple, GeometryTally] = {}
    n_tiles = 0
    layers = lc.present_layers(path)
    vis = (path / "Visibility").is_dir()
    ltally = lc.LayerTally()
    for unit in units:
        names = None
        for sub, ext in (("Images", ".png"), ("Cams", ".txt"), ("Depths", ".png")):
            for v in range(n_views):
                d = path / sub / unit / str(v)
                got = sorted(p.stem for p in d.glob("*" + ext)) if d.is_dir() else []
                if names is None:
                    names = got
                if got != names or not got:
                    rep.add(f"{label}: the same tiles in every view", False,
                            f"{d}: {len(got)} tiles, view 0 of Images has {len(names)}")
                    return
        def tile(t, unit=unit):
            """Read one tile's views and measure every pair record on it (in a thread): the geometry always, the
            photometry on every PHOTO_EVERY-th tile. A failed file check stops it (the report says why)."""
            photo = names.index(t) % PHOTO_EVERY == 0
            cams, imgs, deps = [], [], []
            for v in range(n_views):
                cf = _read_cam(rep, path / "Cams" / unit / str(v) / f"{t}.txt")
                if cf is None:
                    return None
                size = (cf.camera.width, cf.camera.height)
                ip = path / "Images" / unit / str(v) / f"{t}.png"
                if photo:
                    ok_i, img = _check_rgb(rep, ip, size)
                else:
                    bad = verify_png(ip, size[0], size[1], 8, 2, inflate=True)
                    ok_i, img = (rep.add("image readable, 8-bit RGB, of its camera file's size", False, bad)
                                 if bad else True), None
                ok_d, dep = _check_depth(rep, path / "Depths" / unit / str(v) / f"{t}.png", cf, size)
                if not (ok_i and ok_d):
                    return None
                cams.append(cf)
                imgs.append(img)
                deps.append(dep)
            out = []
            lays = _tile_layers(unit, t, n_views) if photo and (layers or vis) else None
            for ref, srcs in records:
                for s in srcs:
                    res = reproject(cams[ref].camera, deps[ref], cams[s].camera, deps[s], cams[ref].depth_interval_m,
                                    stride)
                    ph = photometric(imgs[ref], imgs[s], res[4], res[5], res[6], stride) if photo else (None, None)
                    out.append((ref, s, srcs[0], res, ph))
                    if lays is not None:
                        _tile_layer_tests(ltally, lays, ref, s, res, stride)
                if lays is not None and "normals" in lays:
                    ltally.add("normals", lc.normal_agreement(cams[ref].camera, deps[ref], lays["normals"][ref]))
                if lays is not None and "visibility" in lays:
                    ltally.add("visibility", _mask_bits_agree(lays["visibility"].get(ref), ref, srcs, deps[ref],
                                                              [r for r in out if r[0] == ref], stride))
            return t, imgs, deps, out

        def _tile_layers(unit, t, n_views):
            """The tile's layers in every view (and its visibility masks), or None after a failed file check."""
            got = {}
            try:
                for k in layers:
                    d, ext = lc.LAYER_DIRS[k]
                    got[k] = [lc.read_layer(path / d / unit / str(v) / f"{t}{ext}", k) for v in range(n_views)]
                if vis:
                    got["visibility"] = {ref: lc.read_layer(path / "Visibility" / unit / str(ref) / f"{t}.png", "mask")
                                         for ref, _ in records}
            except WhugenError as e:
                ltally.problems.append(str(e))
                return None
            return got

        for got in thread_map(tile, names, default_threads()):
            if got is None:
                return
            t, imgs, deps, results = got
            n_tiles += 1
            for ref, s, first, res, ph in results:
                tally.add(res, ph)
                per_pair.setdefault((unit, ref, s), GeometryTally()).add(res, ph)
                if len(rep.figures) < max_figs and s == first and imgs[ref] is not None:
                    rep.figures.append((f"{label}/{unit}/{t} ref {ref}", imgs[ref][::stride, ::stride],
                                        deps[ref][::stride, ::stride], res[6]))
    summ = tally.summary()
    rep.metrics[label] = {"units": len(units), "views": n_views, "tiles": n_tiles, **summ}
    rep.add(f"{label}: files of {len(units)} units, {n_tiles} tiles x {n_views} views", True)
    judge(rep, label, summ)
    _judge_pairs(rep, label, per_pair)
    ltally.judge(rep, label)


def _tile_layer_tests(ltally, lays, ref, s, res, stride):
    """Labels of a reference tile against a source tile, through the reprojection ``res``."""
    for k in ("semantic", "instance"):
        if k in lays:
            ltally.add(k, lc.label_agreement(lays[k][ref], lays[k][s], res[4], res[5], res[6], stride))


def _mask_bits_agree(mask, ref, srcs, ref_depth, results, stride) -> tuple[int, int]:
    """(pixels whose every bit equals the recomputed test, pixels) of a Visibility/ mask at ``stride``."""
    if mask is None:
        return 0, 0
    m = mask[::stride, ::stride]
    good = ((m >> ref) & 1) == (ref_depth[::stride, ::stride] > 0)
    for _, s, _, res, _ in results:
        good &= ((m >> s) & 1).astype(bool) == (res[6] == depthgeom.AGREE)
    return int(good.sum()), int(good.size)


def _lens_cameras(rep, path: Path, cams: dict) -> dict | None:
    """name -> LensCamera of a distorted set's frames (Cams/<name>.lens.json; every frame or none), {} for a
    pinhole set, None (with the failure added) when a lens file is missing or bad."""
    from ..lens import lens_file_path, read_lens_file
    have = {n for n in cams if lens_file_path(path / "Cams" / f"{n}.txt").is_file()}
    if not have:
        return {}
    out, bad = {}, [f"{path / 'Cams' / n}.lens.json is missing" for n in sorted(set(cams) - have)]
    for n in sorted(have):
        try:
            out[n] = read_lens_file(lens_file_path(path / "Cams" / f"{n}.txt"), cams[n].camera)
            out[n].validate_lens()
        except WhugenError as e:
            bad.append(str(e))
    rep.add("every distorted frame has a sound lens file", not bad, "; ".join(bad[:3]))
    return None if bad else out


def _check_float_depths(rep, path: Path, names, max_frames: int = 4) -> None:
    """DepthsFloat/ (when the set has it): a file per frame, and on a few frames the 16-bit map is exactly the
    float depth rounded (round(depth * 64)), so stereo's rectified disparities and the PNGs agree."""
    d = path / "DepthsFloat"
    if not d.is_dir():
        return
    from ..formats.exr import read_exr
    from ..formats.images import depth_m_to_u16
    missing = [n for n in names if not (d / f"{n}.exr").is_file()]
    bad = []
    for n in [n for n in names if n not in missing][:max_frames]:
        try:
            f = read_exr(d / f"{n}.exr")
            png = read_png_stored(path / "Depths" / f"{n}.png")
            if f.shape != png.shape:
                bad.append(f"{d / n}.exr: {f.shape[1]} x {f.shape[0]}, its depth map {png.shape[1]} x {png.shape[0]}")
                continue
            differ = int((depth_m_to_u16(f) != png).sum())
            if differ:
                bad.append(f"{d / n}.exr: {differ} pixels differ from Depths/{n}.png rounded")
        except WhugenError as e:
            bad.append(str(e))
    rep.add("float depths (DepthsFloat/) for every frame, equal to the 16-bit maps once rounded",
            not missing and not bad,
            "; ".join(([f"{len(missing)} missing ({', '.join(missing[:3])})"] if missing else []) + bad[:3]))


#: orientations.txt against the camera files: the projection centre (m) and the rotation's entries
ORIENTATION_TOL_M = 1e-3
ORIENTATION_TOL_R = 1e-6


def _check_sources(rep, path: Path, pairs: dict, k: int) -> None:
    """viewpair.txt's source lists against the flight plan's view selection (what the render wrote): a line
    deleted, a source swapped or another order all fail. A set without its plan (not rendered by whugen)
    is judged on its names alone."""
    if not (path / "plan.yaml").is_file():
        return
    from ..flight import FlightPlan, format_viewpair
    try:
        plan = FlightPlan.load(path / "plan.yaml")
    except WhugenError as e:
        rep.add("viewpair.txt: the sources are the plan's view selection", False, str(e))
        return
    want = {}
    for ln in format_viewpair(plan, k).split("\n")[2:]:
        tok = ln.split()
        if tok:
            want[tok[0]] = [tok[2 * j] for j in range(1, len(tok) // 2)]
    bad = [f"{r}: {pairs.get(r)} (the plan's: {srcs})" for r, srcs in want.items() if pairs.get(r) != srcs]
    bad += [f"{r}: not a planned image" for r in pairs if r not in want]
    rep.add("viewpair.txt: the sources are the plan's view selection", not bad,
            f"{len(want)} references" if not bad else "; ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else ""))


def _check_orientations(rep, path: Path, cams: dict) -> None:
    """orientations.txt (name, Xs Ys Zs, phi omega kappa in degrees, the nine entries of Rwc) against the
    camera files, line by line: every frame once, its centre and rotation the camera file's, its angles its
    rotation's."""
    from ..camera import rotation_from_angles
    p = path / "orientations.txt"
    label = "orientations.txt agrees with the camera files"
    try:
        lines = [ln for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip() and not ln.startswith("#")]
    except FileNotFoundError:
        rep.add(label, False, f"{p} is missing")
        return
    except (OSError, UnicodeDecodeError) as e:
        rep.add(label, False, f"{p}: unreadable ({e})")
        return
    bad, seen = [], set()
    for i, ln in enumerate(lines, 1):
        tok = ln.split()
        try:
            name, vals = tok[0], np.array([float(t) for t in tok[1:]])
            if vals.shape != (15,) or not np.isfinite(vals).all():
                raise ValueError
        except (ValueError, IndexError):
            bad.append(f"line {i}: not 'name' and 15 numbers")
            continue
        if name in seen or name not in cams:
            bad.append(f"{name}: " + ("listed twice" if name in seen else "no camera file"))
            continue
        seen.add(name)
        cam = cams[name].camera
        C, ang, R = vals[:3], np.radians(vals[3:6]), vals[6:].reshape(3, 3)
        if np.abs(C - cam.C_world).max() > ORIENTATION_TOL_M:
            bad.append(f"{name}: centre {np.round(C, 3).tolist()} m, the camera file's "
                       f"{np.round(cam.C_world, 3).tolist()}")
        elif np.abs(R - cam.Rwc).max() > ORIENTATION_TOL_R:
            bad.append(f"{name}: its rotation is not the camera file's")
        elif np.abs(rotation_from_angles(*ang) - R).max() > ORIENTATION_TOL_R:
            bad.append(f"{name}: phi omega kappa do not give its rotation")
    bad += [f"{n}: no line" for n in sorted(set(cams) - seen)]
    rep.add(label, not bad, f"{len(seen)} frames" if not bad else
            f"{p}: " + "; ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else ""))


def check_fullsize(path: Path, rep: Report, stride=8, max_pairs=6):
    stems = {sub: {p.stem for p in (path / sub).glob(f"*{ext}") if not p.name.startswith(".")}
             for sub, ext in (("Cams", ".txt"), ("Images", ".png"), ("Depths", ".png"))}
    # frames a streaming run released after use (their camera files stay, their pixels are known by the
    # render's record): counted as there, measured only where their pixels are
    gone = set(released_frames(path))
    if gone:
        stems["Images"] |= gone
        stems["Depths"] |= gone
        rep.metrics["released_frames"] = len(gone)
    names = sorted(set().union(*stems.values()))
    missing = [f"{n} has no {what}" for n in names
               for sub, what in (("Images", "image"), ("Depths", "depth"), ("Cams", "camera file"))
               if n not in stems[sub]]
    rep.add("every frame has its image, depth and camera file", not missing,
            ", ".join(missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
            or (f"{len(gone)} frames' pixels released after use, known by the render's record" if gone else ""))
    cams = {}
    for n in sorted(stems["Cams"]):
        p = path / "Cams" / f"{n}.txt"
        cf = _read_cam(rep, p)
        if cf is None:
            return
        if (cf.xoff_px, cf.yoff_px, cf.row, cf.col) != (0, 0, 0, 0):
            rep.add("full-image location line 'IMAGE_INDEX 0 0 0 0 W H'", False, f"{p}")
            return
        cams[n] = cf
    bad_size = []
    for n, cf in cams.items():
        for sub, kind in (("Images", (8, 2)), ("Depths", (16, 0))):
            p = path / sub / f"{n}.png"
            if n not in stems[sub] or n in gone:
                continue
            try:
                w, h, bits, colour = png_header(p)
            except WhugenError as e:
                bad_size.append(str(e))
                continue
            if (w, h) != (cf.camera.width, cf.camera.height) or (bits, colour) != kind:
                bad_size.append(f"{p}: {w} x {h} px, {bits}-bit colour type {colour}; its camera file says "
                                f"{cf.camera.width} x {cf.camera.height}"
                                + (", 8-bit RGB" if sub == "Images" else ", 16-bit grey"))
    rep.add("every image and depth map has its camera file's size and format", not bad_size,
            "; ".join(bad_size[:4]) + (f" and {len(bad_size) - 4} more" if len(bad_size) > 4 else ""))
    if not (path / "viewpair.txt").is_file():
        rep.add("viewpair.txt", False, f"{path / 'viewpair.txt'} is missing")
        return
    try:
        k, pairs = read_viewpair(path / "viewpair.txt")
    except WhugenError as e:
        rep.add("viewpair.txt", False, str(e))
        return
    unknown = sorted({m for r, srcs in pairs.items() for m in [r, *srcs]} - set(cams))
    rep.add("viewpair.txt", not unknown, f"{len(pairs)} references, {k} views"
            + (f"; names without a camera file: {', '.join(unknown[:5])}" if unknown else ""))
    _check_sources(rep, path, pairs, k)
    _check_orientations(rep, path, cams)
    tally = GeometryTally()
    imgs, deps = {}, {}
    lenses = _lens_cameras(rep, path, cams)
    if lenses is None:
        return
    def load(nm):
        if nm not in cams or nm in gone:
            return False
        if nm not in imgs:
            size = (cams[nm].camera.width, cams[nm].camera.height)
            _, imgs[nm] = _check_rgb(rep, path / "Images" / f"{nm}.png", size)
            _, deps[nm] = _check_depth(rep, path / "Depths" / f"{nm}.png", cams[nm], size)
        return imgs[nm] is not None and deps[nm] is not None

    layers = lc.present_layers(path)
    ltally = lc.LayerTally()
    lay: dict = {}
    missing_layers = [f"{path / lc.LAYER_DIRS[k][0] / (n + lc.LAYER_DIRS[k][1])}" for k in layers for n in cams
                      if n not in gone and not (path / lc.LAYER_DIRS[k][0] / (n + lc.LAYER_DIRS[k][1])).is_file()]
    if layers:
        rep.add(f"every frame has its layers ({', '.join(layers)})", not missing_layers,
                "; ".join(missing_layers[:3]) + (" missing" if missing_layers else ""))

    def load_layers(nm):
        if nm not in lay:
            try:
                lay[nm] = {k: lc.read_layer(path / lc.LAYER_DIRS[k][0] / (nm + lc.LAYER_DIRS[k][1]), k)
                           for k in layers}
            except WhugenError as e:
                ltally.problems.append(str(e))
                lay[nm] = None
        return lay[nm]

    done = 0
    refs = list(pairs)[:max_pairs] if not gone else \
        [r for r in pairs if r not in gone and pairs[r] and pairs[r][0] not in gone][:max_pairs]
    for ref in refs:
        src = pairs[ref][0] if pairs[ref] else None
        if src is None or not (load(ref) and load(src)):
            continue
        if lenses:          # a distorted set: each frame in its own grid, the rays through the lenses
            res = reproject_lens(lenses[ref], deps[ref], lenses[src], deps[src], cams[ref].depth_interval_m, stride)
        else:
            res = reproject(cams[ref].camera, deps[ref], cams[src].camera, deps[src], cams[ref].depth_interval_m,
                            stride)
        ph = photometric(imgs[ref], imgs[src], res[4], res[5], res[6], stride)
        tally.add(res, ph)
        if layers and done < 2 and not missing_layers and load_layers(ref) and load_layers(src):
            for k in ("semantic", "instance"):
                if k in layers:
                    ltally.add(k, lc.label_agreement(lay[ref][k], lay[src][k], res[4], res[5], res[6], stride))
            if "normals" in layers:     # a window at the centre (a whole frame's float64 geometry is GBs)
                cam, dep, nrm = cams[ref].camera, deps[ref], lay[ref]["normals"]
                if ref in lenses:       # the depth's own normals need a pinhole: both resampled onto it
                    cam = lenses[ref].pinhole()
                    mu, mv = lenses[ref].to_pinhole_maps(cam)
                    dep, nrm = nearest_resample(dep, mu, mv), nearest_resample(nrm, mu, mv)
                w, h = min(1024, cam.width), min(1024, cam.height)
                x, y = (cam.width - w) // 2, (cam.height - h) // 2
                ltally.add("normals", lc.normal_agreement(cam.crop(x, y, w, h), dep[y:y + h, x:x + w],
                                                          nrm[y:y + h, x:x + w]))
        if len(rep.figures) < 2:
            rep.figures.append((f"{ref} -> {src}", imgs[ref][::stride, ::stride], deps[ref][::stride, ::stride], res[6]))
        done += 1
        for nm in list(imgs):
            if nm not in (ref, src):
                imgs.pop(nm)
                deps.pop(nm)
                lay.pop(nm, None)
    if gone and not done:       # nothing left to measure: say why, not "too few pixels"
        rep.add("frames on disk to measure", False, f"the pixels of {len(gone)} of {len(cams)} frames were released by "
                "a run that kept no full-size set (keep:), and no pair of the rest is measurable; `whugen render` "
                "brings them back (the same bytes)")
        return
    summ = tally.summary()
    rep.metrics["fullsize"] = {"images": len(cams), "pairs_measured": done, **summ}
    turned = any(not np.allclose(cf.camera.Rwc, np.eye(3), atol=1e-12) for cf in cams.values())
    judge(rep, "fullsize", summ, photo_max=PHOTO_RATIO_MAX_TURNED if turned else None)
    ltally.judge(rep, "fullsize")
    _check_float_depths(rep, path, sorted(cams))


def check_stereo(path: Path, rep: Report, max_tiles_per_pair=12):
    lists = sorted(path.glob("*_list.txt"))
    rep.add("list files", bool(lists), f"{len(lists)} comma-style lists")
    photo, control, n_tiles, bad_range = [], [], 0, 0
    grids: dict = {}
    ltally = lc.LayerTally()
    for lst in lists:
        split = lst.name[:-len("_list.txt")]
        entries = [ln.split(",") for ln in lst.read_text().splitlines() if ln.strip()]
        space = path / f"{split}_files.txt"
        if not space.exists() or len(space.read_text().splitlines()) != len(entries):
            rep.add("space-separated list matches the comma list", False, str(space))
        by_unit = {}
        for e in entries:
            if len(e) != 3 or not all(x.startswith("/") for x in e):
                rep.add("comma list entries", False, f"{lst}: {','.join(e)}")
                return
            by_unit.setdefault(e[0].split("/")[2], []).append(e)
        for unit, es in by_unit.items():
            shifts = {}
            sfile = path / split / unit / "shifts.txt"
            if sfile.exists():
                for ln in sfile.read_text().splitlines():
                    if ln and not ln.startswith("#"):
                        tok = ln.split()
                        try:
                            shifts[tok[0]] = int(tok[1])
                        except (IndexError, ValueError):
                            rep.add("shift files", False, f"{sfile}: bad line {ln!r}")
                            return
            names = [Path(e[0]).stem for e in es]
            if set(names) - set(shifts):
                rep.add("shift file lists every tile", False, f"{sfile}")
            for e in es[:max_tiles_per_pair]:
                ok_l, left = _check_rgb(rep, path / e[0][1:])
                ok_r, right = _check_rgb(rep, path / e[1][1:])
                try:
                    disp = read_u16_png(path / e[2][1:]).astype(np.float32) / 256.0
                except WhugenError as err:
                    rep.add("disparity is a single-channel 16-bit PNG", False, str(err))
                    return
                if not (ok_l and ok_r):
                    return
                _stereo_layer_tests(ltally, path / split / unit, Path(e[0]).stem, disp)
                valid = disp > 0
                bad_range += int(((disp[valid] <= 0) | (disp[valid] >= 256)).sum())
                H, W = disp.shape
                if (H, W) not in grids:         # one pixel grid per tile size, not one per tile
                    grids[H, W] = tuple(g.astype(np.float32) for g in np.mgrid[0:H, 0:W])
                vv, uu = grids[H, W]
                errs = []
                for du in (0.0, CONTROL_SHIFT_PX):
                    xs = uu - disp
                    xs += du
                    warped = cv2.remap(right, xs, vv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                    m = valid & (xs >= 0) & (xs <= W - 1)
                    # the mean |warped - left| over the masked pixels' channels (each channel has the same count)
                    errs.append(float(np.mean(cv2.mean(cv2.absdiff(warped, left), mask=m.view(np.uint8))[:3]))
                                if np.count_nonzero(m) > 50 else None)
                if errs[0] is not None and errs[1] is not None:
                    photo.append(errs[0])
                    control.append(errs[1])
                if len(rep.figures) < 3:
                    st = np.where(valid, 1, 0).astype(np.uint8)
                    rep.figures.append((f"{split}/{unit}/{Path(e[0]).stem}", left, disp, st))
                n_tiles += 1
    ltally.judge(rep, "stereo")
    rep.add("every stored disparity is in (0, 256)", bad_range == 0, f"{bad_range} outside")
    ratio = float(np.mean(photo) / max(np.mean(control), 1e-6)) if photo else None
    rep.metrics["stereo"] = {"tiles_measured": n_tiles, "photometric_error": float(np.mean(photo)) if photo else None,
                             "control_error": float(np.mean(control)) if control else None, "photometric_ratio": ratio}
    # rectified pairs come from turned cameras, resampled: the full-size bar for turned cameras holds
    photo_max = PHOTO_RATIO_MAX_TURNED if any((path / "rectified").glob("*.json")) else PHOTO_RATIO_MAX
    rep.add(f"stereo: right warped into left far below a {CONTROL_SHIFT_PX:g} px control",
            ratio is not None and ratio <= photo_max,
            f"error {np.mean(photo):.2f} vs control {np.mean(control):.2f} (ratio {ratio:.2f})" if photo else
            "no tile to compare", ratio=ratio)


def _stereo_layer_tests(ltally, unit_dir: Path, tile: str, disp) -> None:
    """A stereo tile's occlusion mask against the left-right consistency of its two disparity maps; its other
    layer files are read (a stereo set has no camera files to test normals against)."""
    occ, rdisp = unit_dir / "Occlusion" / f"{tile}.png", unit_dir / "RightDisparity" / f"{tile}.png"
    try:
        for k, (d, ext) in lc.LAYER_DIRS.items():
            if (unit_dir / d).is_dir():
                lc.read_layer(unit_dir / d / f"{tile}{ext}", k)
        if (unit_dir / "Occlusion").is_dir() or (unit_dir / "RightDisparity").is_dir():
            seen = lc.read_layer(occ, "mask") > 0
            right = lc.read_layer(rdisp, "u16")
            stored = np.rint(disp * 256.0).astype(np.uint16)
            cons = lc.lr_consistent(stored, right) & (stored > 0)
            seen &= stored > 0
            ltally.add("occlusion_seen", (int((seen & cons).sum()), int(seen.sum())))
            ltally.add("occlusion_consistent", (int((seen & cons).sum()), int(cons.sum())))
    except WhugenError as e:
        ltally.problems.append(str(e))


def draw(rep: Report, path) -> Path | None:
    from ..report import colour_depth

    if not rep.figures:
        return None
    rows = []
    for title, img, dep, status in rep.figures:
        h = 240
        s = h / img.shape[0]
        size = (max(1, round(img.shape[1] * s)), h)
        a = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        b = cv2.resize(colour_depth(dep), size, interpolation=cv2.INTER_NEAREST)
        c = cv2.resize(_status_rgb(status), size, interpolation=cv2.INTER_NEAREST)
        row = np.concatenate([a, np.full((h, 4, 3), 255, np.uint8), b, np.full((h, 4, 3), 255, np.uint8), c], 1)
        cv2.putText(row, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    return atomic_write_bytes(path, encode_rgb_png(np.concatenate(rows, 0)))


def check(path, report_json=None, report_png=None) -> Report:
    """Check the dataset at ``path``; writes the JSON report and the PNG (default: inside ``path``)."""
    path = Path(path)
    if not path.is_dir():
        raise WhugenError(f"{path}: no such dataset folder")
    kind = detect_layout(path)
    rep = Report(kind, str(path))
    if kind in ("rig-fullsize", "omvs", "omvs-predict"):
        {"rig-fullsize": omvscheck.check_rig_fullsize, "omvs": omvscheck.check_omvs,
         "omvs-predict": omvscheck.check_omvs_predict}[kind](path, rep)
    elif kind == "fullsize":
        check_fullsize(path, rep)
    elif kind == "mvs-split":
        check_mvs_split(path, rep, path.name)
    elif kind == "mvs":
        for split in ("train", "test"):
            if (path / split / "index.txt").exists():
                check_mvs_split(path / split, rep, split)
    else:
        check_stereo(path, rep)
    jp = Path(report_json) if report_json else path / "check_report.json"
    pp = Path(report_png) if report_png else path / "check.png"
    verify_every_file(rep, path, skip=(pp, path / "check.png"))
    try:
        atomic_write_text(jp, json.dumps(rep.to_dict(), indent=1) + "\n")
        draw(rep, pp)
    except (OSError, WhugenError) as e:
        if report_json or report_png:       # asked for by name: not writing it is the error
            raise
        why = getattr(e, "strerror", None) or str(e)
        rep.note = (f"the report was not written into {path} ({why}): give --report FILE and --png FILE "
                    "elsewhere to keep it")
    return rep


def verify_every_file(rep: Report, path: Path, skip=()) -> None:
    """Every PNG and EXR under ``path`` (not the report's own picture, nor temporaries) read whole and its
    checksums verified, whatever the sampling of the layout's checks decoded."""
    skip = {Path(s).resolve() for s in skip}
    files = sorted(p for ext in ("*.png", "*.exr") for p in path.rglob(ext)
                   if not p.name.startswith(".") and p.resolve() not in skip and p.is_file())
    bad = [b for b in thread_map(verify_image_file, files, default_threads()) if b]
    rep.add("every file reads whole and its checksums hold (PNG CRC-32 and Adler-32, EXR CRC-32)", not bad,
            "; ".join(bad[:4]) + (f" and {len(bad) - 4} more" if len(bad) > 4 else "") if bad else
            f"{len(files)} files")


def format_report(rep: Report) -> str:
    lines = [f"{rep.kind} set {rep.path}: {'PASS' if rep.ok else 'FAIL'}"]
    for c in rep.checks:
        lines.append(f"  [{'ok' if c['ok'] else 'FAIL'}] {c['check']}" + (f": {c['detail']}" if c["detail"] else ""))
    if rep.note:
        lines.append(f"  note: {rep.note}")
    return "\n".join(lines)
