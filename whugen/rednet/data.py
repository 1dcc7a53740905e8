"""The WHU multi-view layout as PyTorch samples (docs/format.md, "The multi-view set").

``<root>/<split>/index.txt`` names the units, ``pair.txt`` the reference and source views,
``Images|Cams|Depths/<unit>/<view>/<RRRCCC>.*`` the tiles. One sample is one tile of one pair record:
the reference view first, then its first N - 1 sources. Images are float RGB in [0, 1] (standardise them
with :func:`standardise` after any augmentation); cameras are the photo-convention K at full resolution,
Rwc and C_world, as float64; depth is the reference's z-depth in metres (0 = none), and the depth planes
follow the reference camera file's DEPTH_MIN and interval under the plane-count rule of docs/rednet.md.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.camfile import read_camfile
from ..formats.images import read_depth_png, read_rgb_png
from ..formats.lists import read_index, read_pairs
from . import require_torch
from .geometry import plane_count

torch = require_torch()

LAYOUT_HINT = "the WHU multi-view layout: <root>/train|test/{index.txt,pair.txt,Images,Cams,Depths}"


def split_dirs(root, splits=("train", "test")) -> list[Path]:
    """The split folders of a multi-view set (or ``root`` itself when it is one); one-line errors otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise WhugenError(f"{root}: no such folder (expected {LAYOUT_HINT})")
    if (root / "index.txt").is_file():
        found = [root]
    else:
        found = [root / s for s in splits if (root / s / "index.txt").is_file()]
    if not found:
        raise WhugenError(f"{root}: not a multi-view set: no index.txt in {', '.join(splits)} (expected {LAYOUT_HINT})")
    for d in found:
        for need in ("pair.txt", "Images", "Cams"):
            if not (d / need).exists():
                raise WhugenError(f"{d}: missing {need} (expected {LAYOUT_HINT})")
    return found


@dataclass(frozen=True)
class SampleRef:
    split_dir: Path
    unit: str
    tile: str
    views: tuple[int, ...]      # reference first

    @property
    def name(self) -> str:
        return f"{self.unit}/{self.views[0]}/{self.tile}"


def camera_arrays(cf):
    """(K_photo, Rwc, C_world) of a camera file, float64, at full resolution."""
    c = cf.camera
    return c.K_photo, c.Rwc, c.C_world


def standardise(images):
    """Per image and channel: zero mean, unit standard deviation (images (..., 3, H, W))."""
    mean = images.mean(dim=(-2, -1), keepdim=True)
    std = images.std(dim=(-2, -1), keepdim=True)
    return (images - mean) / (std + 1e-5)


class MVSDataset(torch.utils.data.Dataset):
    """Samples of a multi-view set.

    ``n_views``: 3 or 5 (at most what the set holds); ``interval_scale``: multiplies the camera file's
    interval (the paper trains with 2); ``max_d``: the most planes (the interval is stretched past it);
    ``all_records``: every pair.txt record (every reference) or only the first.
    """

    def __init__(self, root, split: str | None = None, n_views: int = 3, interval_scale: float = 1.0,
                 max_d: int | None = None, all_records: bool = False, need_depth: bool = True,
                 plane_rule: str = "whugen"):
        dirs = split_dirs(root, (split,) if split else ("train", "test"))
        self.n_views, self.interval_scale, self.max_d, self.plane_rule = n_views, interval_scale, max_d, plane_rule
        self.need_depth = need_depth
        self.samples: list[SampleRef] = []
        for d in dirs:
            units = read_index(d / "index.txt")
            records = read_pairs(d / "pair.txt")
            if not all_records:
                records = records[:1]
            for ref, srcs in records:
                if len(srcs) < n_views - 1:
                    raise WhugenError(f"{d / 'pair.txt'}: reference {ref} has {len(srcs)} sources, "
                                      f"{n_views} views need {n_views - 1}")
            for unit in units:
                for ref, srcs in records:
                    tile_dir = d / "Images" / unit / str(ref)
                    if not tile_dir.is_dir():
                        raise WhugenError(f"{tile_dir}: missing view folder (expected {LAYOUT_HINT})")
                    for t in sorted(p.stem for p in tile_dir.glob("*.png")):
                        self.samples.append(SampleRef(d, unit, t, (ref, *srcs[:n_views - 1])))
        if not self.samples:
            raise WhugenError(f"{root}: the multi-view set holds no tiles")

    def __len__(self):
        return len(self.samples)

    def load(self, ref: SampleRef) -> dict:
        d = ref.split_dir
        imgs, Ks, Rs, Cs, cams = [], [], [], [], []
        for v in ref.views:
            img = read_rgb_png(d / "Images" / ref.unit / str(v) / f"{ref.tile}.png")
            cf = read_camfile(d / "Cams" / ref.unit / str(v) / f"{ref.tile}.txt")
            h, w = img.shape[:2]
            if h % 16 or w % 16:
                raise WhugenError(f"{d / 'Images' / ref.unit / str(v) / ref.tile}.png: tile size {w} x {h}: "
                                  "RED-Net needs width and height divisible by 16")
            if imgs and img.shape != imgs[0].shape:
                raise WhugenError(f"{ref.name}: view {v} is {w} x {h}, the reference {imgs[0].shape[1]} x "
                                  f"{imgs[0].shape[0]}")
            imgs.append(img)
            K, R, C = camera_arrays(cf)
            Ks.append(K), Rs.append(R), Cs.append(C), cams.append(cf)
        ref_cf = cams[0]
        interval, n_planes = plane_count(ref_cf.depth_min_m, ref_cf.depth_max_m, ref_cf.depth_interval_m,
                                         self.max_d, self.interval_scale, self.plane_rule)
        out = {
            "name": ref.name,
            "images": torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0,
            "K": torch.from_numpy(np.stack(Ks)), "Rwc": torch.from_numpy(np.stack(Rs)),
            "C": torch.from_numpy(np.stack(Cs)),
            "depth_min_m": torch.tensor(ref_cf.depth_min_m, dtype=torch.float64),
            "interval_m": torch.tensor(interval, dtype=torch.float64),
            "file_interval_m": float(ref_cf.depth_interval_m),
            "n_planes": n_planes, "plane_rule": self.plane_rule,
        }
        dp = d / "Depths" / ref.unit / str(ref.views[0]) / f"{ref.tile}.png"
        if dp.is_file():
            out["depth_m"] = torch.from_numpy(read_depth_png(dp))
        elif self.need_depth:
            raise WhugenError(f"{dp}: missing reference depth map")
        return out

    def __getitem__(self, i):
        return self.load(self.samples[i])


def valid_mask(depth_m, depth_min_m, interval_m, n_planes, rule: str = "whugen"):
    """Ground truth the loaders keep: DEPTH_MIN + interval < gt <= DEPTH_MIN + (D - 2) * interval; the
    authors' loader ("authors"): DEPTH_MIN <= gt <= DEPTH_MIN + D * interval."""
    if rule == "authors":
        return (depth_m >= depth_min_m) & (depth_m <= depth_min_m + n_planes * interval_m)
    lo = depth_min_m + interval_m
    hi = depth_min_m + (n_planes - 2) * interval_m
    return (depth_m > lo) & (depth_m <= hi)


OMVS_HINT = "the WHU-OMVS layout: <root>/train|test/index.txt and <area>/{images,cams,depths,masks}, <area>/info"


@dataclass(frozen=True)
class OmvsSampleRef:
    """One viewpair record of a WHU-OMVS area: the reference crop's name first, then its sources'."""

    split_dir: Path
    unit: str                   # the area
    names: tuple[str, ...]      # "<cam>/<stem>", reference first
    views: tuple[int, ...]      # their ids in image_path.txt

    @property
    def tile(self) -> str:
        return self.names[0].replace("/", "_")

    @property
    def name(self) -> str:
        return f"{self.unit}/{self.names[0]}"


def is_omvs(root) -> bool:
    root = Path(root)
    for s in ("train", "test", "val", ""):
        idx = root / s / "index.txt" if s else root / "index.txt"
        if idx.is_file():
            areas = idx.read_text().split()
            base = idx.parent
            return bool(areas) and (base / areas[0] / "info" / "viewpair.txt").is_file()
    return False


class OMVSDataset(torch.utils.data.Dataset):
    """Samples of a WHU-OMVS set (whugen's or the original): each viewpair record with at least
    ``n_views - 1`` sources gives a sample, its first sources in order. Cameras carry fx and fy, tilted
    rotations and per-crop principal points; depth is the reference's float32 EXR, masked by its mask."""

    def __init__(self, root, split: str | None = None, n_views: int = 3, interval_scale: float = 1.0,
                 max_d: int | None = None, all_records: bool = True, need_depth: bool = True,
                 plane_rule: str = "whugen"):
        from ..dataset.omvscheck import read_image_path, read_viewpair
        self.plane_rule = plane_rule
        root = Path(root)
        if (root / "index.txt").is_file():
            dirs = [root]
        else:
            dirs = [root / s for s in ((split,) if split else ("train", "test")) if (root / s / "index.txt").is_file()]
        if not dirs:
            raise WhugenError(f"{root}: not an OMVS set (expected {OMVS_HINT})")
        self.n_views, self.interval_scale, self.max_d, self.need_depth = n_views, interval_scale, max_d, need_depth
        self.samples: list[OmvsSampleRef] = []
        for d in dirs:
            for area in (d / "index.txt").read_text().split():
                info = d / area / "info"
                ids = read_image_path(info / "image_path.txt")
                for ref, srcs in read_viewpair(info / "viewpair.txt", ids):
                    if len(srcs) < n_views - 1:
                        continue
                    picked = [ref] + [j for j, _ in srcs[:n_views - 1]]
                    self.samples.append(OmvsSampleRef(d, area, tuple(ids[i][0] for i in picked), tuple(picked)))
        if not self.samples:
            raise WhugenError(f"{root}: no viewpair record has the {n_views - 1} sources {n_views} views need")

    def __len__(self):
        return len(self.samples)

    def load(self, ref: OmvsSampleRef) -> dict:
        from ..formats.exr import read_exr
        from ..formats.images import read_grey8_png
        from ..formats.omvscam import read_omvs_camfile
        base = ref.split_dir / ref.unit
        imgs, Ks, Rs, Cs, ocs = [], [], [], [], []
        for nm in ref.names:
            img = read_rgb_png(base / "images" / f"{nm}.png")
            oc = read_omvs_camfile(base / "cams" / f"{nm}.txt")
            h, w = img.shape[:2]
            if h % 16 or w % 16:
                raise WhugenError(f"{base / 'images' / nm}.png: crop size {w} x {h}: RED-Net needs width and "
                                  "height divisible by 16")
            if imgs and img.shape != imgs[0].shape:
                raise WhugenError(f"{ref.name}: {nm} is {w} x {h}, the reference {imgs[0].shape[1]} x {imgs[0].shape[0]}")
            imgs.append(img)
            c = oc.camera
            Ks.append(c.K_photo), Rs.append(c.Rwc), Cs.append(c.C_world), ocs.append(oc)
        r = ocs[0]
        interval, n_planes = plane_count(r.depth_min_m, r.depth_max_m, r.depth_interval_m, self.max_d,
                                         self.interval_scale, self.plane_rule)
        out = {"name": ref.name,
               "images": torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0,
               "K": torch.from_numpy(np.stack(Ks)), "Rwc": torch.from_numpy(np.stack(Rs)),
               "C": torch.from_numpy(np.stack(Cs)),
               "depth_min_m": torch.tensor(r.depth_min_m, dtype=torch.float64),
               "interval_m": torch.tensor(interval, dtype=torch.float64),
               "file_interval_m": float(r.depth_interval_m), "n_planes": n_planes, "plane_rule": self.plane_rule}
        dp = base / "depths" / f"{ref.names[0]}.exr"
        if dp.is_file():
            d = read_exr(dp).astype(np.float32)
            mp = base / "masks" / f"{ref.names[0]}.png"
            if mp.is_file():
                d[read_grey8_png(mp) / 255.0 < 0.5] = 0
            out["depth_m"] = torch.from_numpy(d)
        elif self.need_depth:
            raise WhugenError(f"{dp}: missing reference depth map")
        return out

    def __getitem__(self, i):
        return self.load(self.samples[i])


def open_dataset(root, split=None, n_views=3, **kw):
    """The WHU multi-view set or the WHU-OMVS set at ``root``, whichever it is."""
    if is_omvs(root):
        return OMVSDataset(root, split, n_views, **kw)
    return MVSDataset(root, split, n_views, **kw)
