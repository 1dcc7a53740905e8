"""Reading a full-size set (what `whugen render` wrote): names, cameras, images, depths, regions."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.camfile import CamFile, read_camfile
from ..formats.images import depth_u16_to_m, read_png_window
from ..manifest import content_digests, digest_of

NAME_RE = re.compile(r"^(\d{3})_(\d+)$")


def _sort_key(name: str):
    m = NAME_RE.match(name)
    return (0, int(m.group(1)), int(m.group(2)), name) if m else (1, 0, 0, name)


def split_name(name: str) -> tuple[int, int]:
    m = NAME_RE.match(name)
    if not m:
        raise WhugenError(f"image name {name!r} is not SSS_N")
    return int(m.group(1)), int(m.group(2))


def is_rig_set(root) -> bool:
    """True for a full-size set rendered with a camera rig (its plan names one)."""
    p = Path(root) / "plan.yaml"
    if not p.is_file():
        return False
    from ..flight import FlightPlan
    try:
        return FlightPlan.load(p).rig is not None
    except WhugenError:
        return False


def released_frames(root) -> dict[str, dict]:
    """Frames of the full-size set at ``root`` whose pixels a streaming run removed once every later step
    had used them (whugen.steps.render.release_frames): name -> {relative path: [size, sha256]} of the
    removed files, from the render's journal. Their camera files stay; they count as rendered."""
    from ..manifest import JOURNAL, StepRecord
    root = Path(root)
    if not (root / JOURNAL).is_file():
        return {}
    return {k: v for k, v in StepRecord(root, "render").released().items() if (root / "Cams" / f"{k}.txt").is_file()}


@dataclass
class FullSet:
    root: Path
    names: list[str]
    info: dict = field(default_factory=dict)

    #: a set a streaming run renders block by block (:meth:`open` with ``planned``): every planned frame is
    #: named, rendered or not, and released ones are known by their record
    planned: bool = False

    @classmethod
    def open(cls, root, verify: bool = True, planned: bool = False) -> "FullSet":
        """Open a full-size set; with ``verify`` (the default) refuse, in one line, a set that is incomplete
        (a frame without its image, depth or camera file, or a planned frame not rendered) or whose images
        and depths do not have their camera files' sizes.

        ``planned``: the set of a streaming run (whugen.stream), which renders it block by block and
        releases the frames every later step has used. Its names are the plan's; a frame not rendered yet
        has its planned camera (as its camera file will give it); :meth:`present` says whose pixels are
        there, and only those are verified."""
        root = Path(root)
        if not (root / "Cams").is_dir() or not (root / "Images").is_dir() or not (root / "Depths").is_dir():
            raise WhugenError(f"{root}: not a full-size set (needs Images/, Depths/ and Cams/)")
        if is_rig_set(root):
            raise WhugenError(f"{root}: a camera rig's frames (float depths, tilted cameras): cut it with "
                              "`whugen crop --layout omvs`; WHU units and stereo pairs need a nadir flight")
        if any((root / "Cams").glob("*.lens.json")):
            raise WhugenError(f"{root}: its frames are in their cameras' distorted pixel grids (Cams/*.lens.json): "
                              "WHU units and stereo pairs need pinhole frames; render it without --lens distorted")
        stems = {sub: {p.stem for p in (root / sub).glob(f"*{ext}") if not p.name.startswith(".")}
                 for sub, ext in (("Cams", ".txt"), ("Images", ".png"), ("Depths", ".png"))}
        info = {}
        if (root / "render.json").is_file():
            try:
                info = json.loads((root / "render.json").read_text())
            except (OSError, ValueError) as e:
                raise WhugenError(f"{root / 'render.json'}: unreadable ({e}); render the set again") from None
            if not isinstance(info, dict):
                raise WhugenError(f"{root / 'render.json'}: not a whugen render record")
        names = sorted(set().union(*stems.values()), key=_sort_key)
        if planned:
            from ..flight import FlightPlan
            if not (root / "plan.yaml").is_file() or not info:
                raise WhugenError(f"{root}: not a set being rendered (no plan.yaml or render.json)")
            names = sorted(set(names) | {im.name for im in FlightPlan.load(root / "plan.yaml").images},
                           key=_sort_key)
        if not names:
            raise WhugenError(f"{root}: no camera files in Cams/")
        fs = cls(root, names, info, planned)
        if verify and planned:
            fs.verify_present()
        elif verify:
            fs.verify(stems)
        return fs

    # ---------------------------------------------------------------- a set being streamed
    @cached_property
    def _plan(self):
        from ..flight import FlightPlan
        return FlightPlan.load(self.root / "plan.yaml")

    @cached_property
    def released(self) -> dict[str, dict]:
        """Frames whose pixels a streaming run removed after use (:func:`released_frames`)."""
        return released_frames(self.root)

    def frame_files(self, name) -> list[Path]:
        """The files of frame ``name`` that later steps read: camera file, image, depth, and the float depth
        and layers where the render made them."""
        p = [self.root / "Cams" / f"{name}.txt", self.root / "Images" / f"{name}.png",
             self.root / "Depths" / f"{name}.png"]
        st = self.info.get("settings", {})
        if st.get("float_depth"):
            p.append(self.root / "DepthsFloat" / f"{name}.exr")
        from ..render.layers import LAYER_FILES
        for k in self.layers:
            if k in LAYER_FILES:
                sub, ext = LAYER_FILES[k]
                p.append(self.root / sub / f"{name}{ext}")
        return p

    def present(self, name) -> bool:
        """True when frame ``name``'s pixels are on disk, complete (rendered and not released)."""
        return name not in self.released and all(q.is_file() for q in self.frame_files(name))

    def verify_present(self) -> None:
        """:meth:`verify` for a set being streamed: the frames that are there have their camera files'
        sizes and formats."""
        self._verify_sizes([n for n in self.names if self.present(n)])

    def verify(self, stems=None) -> None:
        root = self.root
        for n in self.names:
            split_name(n)
        planned = []
        if (root / "plan.yaml").is_file():
            from ..flight import FlightPlan
            planned = [im.name for im in FlightPlan.load(root / "plan.yaml").images]
        missing = []
        for n in sorted(set(self.names) | set(planned), key=_sort_key):
            for sub, ext, what in (("Images", ".png", "image"), ("Depths", ".png", "depth"), ("Cams", ".txt", "camera file")):
                if n not in stems[sub] if stems else not (root / sub / f"{n}{ext}").is_file():
                    missing.append(f"{n} has no {what}")
        if missing:
            raise WhugenError(f"{root}: incomplete full-size set ({len(missing)} files missing: "
                              + ", ".join(missing[:4]) + (", ..." if len(missing) > 4 else "")
                              + "); finish it with `whugen render` (it resumes) before cutting it")
        self._verify_sizes(self.names)

    def _verify_sizes(self, names) -> None:
        root = self.root
        from ..formats.images import png_header
        for n in names:
            cam = self.camera(n)
            for sub, kind in (("Images", (8, 2)), ("Depths", (16, 0))):
                p = root / sub / f"{n}.png"
                w, h, bits, colour = png_header(p)
                if (w, h) != (cam.width, cam.height):
                    raise WhugenError(f"{p}: {w} x {h} px, but its camera file says {cam.width} x {cam.height}")
                if (bits, colour) != kind:
                    want = "8-bit RGB" if sub == "Images" else "16-bit grey"
                    raise WhugenError(f"{p}: not a {want} PNG (bit depth {bits}, colour type {colour})")

    def identity(self) -> str:
        """A digest of what the set holds (every file a cut reads, by content: :meth:`source_files`), so
        folders cut from it remember their source and refuse a set made again with other images."""
        return digest_of(self.source_files)

    @cached_property
    def source_files(self) -> dict[str, str]:
        """``rel -> sha256`` of every frame's camera file, image and depth, and of its float depth and
        layers where the set has them: from the render's journal and manifest where they still describe
        the files (:func:`whugen.manifest.content_digests`), hashed otherwise."""
        subs = [("Cams", ".txt"), ("Images", ".png"), ("Depths", ".png")]
        subs += [(d, ext) for d, ext in (("DepthsFloat", ".exr"), ("Semantic", ".png"), ("Instances", ".png"),
                                         ("Normals", ".exr")) if (self.root / d).is_dir()]
        gone = {rel for files in self.released.values() for rel in files} if self.planned else set()
        rels = [f"{d}/{n}{ext}" for n in self.names for d, ext in subs if (self.root / d / f"{n}{ext}").is_file()
                or d in ("Cams", "Images", "Depths") or f"{d}/{n}{ext}" in gone]
        return content_digests(self.root, rels)

    def camfile(self, name) -> CamFile:
        if self.planned:            # a frame rendered since the set was opened
            if name not in self._camfile_cache:
                self._camfile_cache[name] = read_camfile(self.root / "Cams" / f"{name}.txt")
            return self._camfile_cache[name]
        return self._camfiles[name]

    @cached_property
    def _camfile_cache(self) -> dict[str, CamFile]:
        return {}

    @cached_property
    def _camfiles(self) -> dict[str, CamFile]:
        return {n: read_camfile(self.root / "Cams" / f"{n}.txt") for n in self.names}

    def camera(self, name):
        if self.planned and name not in self._camfile_cache and not (self.root / "Cams" / f"{name}.txt").is_file():
            return self._planned_camera(name)
        return self.camfile(name).camera

    def _planned_camera(self, name):
        """A frame not rendered yet: its planned camera as its camera file will hold it (written and read
        back, so that it is the same floats the file will give)."""
        cache = self.__dict__.setdefault("_planned_cams", {})
        if name not in cache:
            from ..formats.camfile import format_camfile, parse_camfile
            st = self.info.get("settings", {})
            cf = CamFile(self._plan.camera(name), 1.0, 2.0, float(st.get("depth_interval_m", 0.1)),
                         self._plan.image_index(name))
            cache[name] = parse_camfile(format_camfile(cf), f"the plan's camera {name}", name).camera
        return cache[name]

    def image(self, name, rows=None, cols=None, out=None) -> np.ndarray:
        """The RGB image (H, W, 3), or its window rows [r0, r1) x columns [c0, c1) (read band by band);
        ``out``: an array of that shape to read into."""
        return read_png_window(self.root / "Images" / f"{name}.png", rows, cols, "rgb", out)

    def depth(self, name, rows=None, cols=None) -> np.ndarray:
        """The depth map in metres (0 = none), or a window of it as :meth:`image`."""
        return depth_u16_to_m(self.depth_u16(name, rows, cols))

    def depth_u16(self, name, rows=None, cols=None, out=None) -> np.ndarray:
        """The depth PNG's values, round(depth_m * 64) (0 = none), or a window of them (into ``out``)."""
        return read_png_window(self.root / "Depths" / f"{name}.png", rows, cols, "u16", out)

    @cached_property
    def has_float_depth(self) -> bool:
        """True when every frame has its float32 depth (DepthsFloat/<name>.exr, written by the render; of a
        set being streamed, when its render makes them)."""
        if self.planned:
            return bool(self.info.get("settings", {}).get("float_depth"))
        return all((self.root / "DepthsFloat" / f"{n}.exr").is_file() for n in self.names)

    def depth_float(self, name) -> np.ndarray:
        """The frame's float32 z-depth in metres (0 = none), as the render computed it."""
        from ..formats.exr import read_exr
        d = read_exr(self.root / "DepthsFloat" / f"{name}.exr")
        if d.ndim != 2 or d.shape != (self.camera(name).height, self.camera(name).width):
            raise WhugenError(f"{self.root / 'DepthsFloat' / (name + '.exr')}: {d.shape}, not its camera's size")
        return d.astype(np.float32, copy=False)

    @property
    def regions(self) -> list[dict]:
        return self.info.get("scene_meta", {}).get("regions", [])

    def by_strip(self) -> dict[int, dict[int, str]]:
        out: dict[int, dict[int, str]] = {}
        for n in self.names:
            s, i = split_name(n)
            out.setdefault(s, {})[i] = n
        return out

    @property
    def layers(self) -> tuple[str, ...]:
        """The layers the set was rendered with (render.json), e.g. ("semantic", "normals", "visibility")."""
        return tuple(self.info.get("settings", {}).get("layers", ()) or ())

    def semantic(self, name, rows=None, cols=None) -> np.ndarray:
        """The class map (uint16), or a window of it."""
        return read_png_window(self.root / "Semantic" / f"{name}.png", rows, cols, "u16")

    def instances(self, name, rows=None, cols=None) -> np.ndarray:
        """The Instances/ PNG: uint16 (H, W, 3) of (class, id >> 16, id & 0xFFFF), or a window of it."""
        from ..formats.images import read_rgb16_png
        return read_rgb16_png(self.root / "Instances" / f"{name}.png", rows, cols)

    def normals(self, name, rows=None, cols=None) -> np.ndarray:
        """The normal map (float16 (H, W, 3), camera frame), or a window of it."""
        from ..formats.exr import read_exr
        n = read_exr(self.root / "Normals" / f"{name}.exr")
        if rows is not None:
            n = n[rows[0]:rows[1]]
        if cols is not None:
            n = n[:, cols[0]:cols[1]]
        return n

    @property
    def ground_z_m(self) -> float:
        """The scene's ground height as render.json recorded it (0 when unknown)."""
        return float(self.info.get("scene_meta", {}).get("ground_z_m", 0.0) or 0.0)

    def split_of(self, name, split: dict | None = None) -> tuple[int | None, str]:
        """(region id, split) of image ``name``: the region its principal ray meets at the scene's ground
        height, and that region's split (``split`` maps split names to region ids; default: the regions'
        own split, the paper's; images outside every region go to train)."""
        return self.split_of_regions(self.regions, self.camera(name), self.ground_z_m, split)

    def region_of(self, name, ground_z_m: float) -> dict | None:
        """The region holding the nadir ground point of image ``name`` (its principal ray at ground height)."""
        return region_under(self.regions, self.camera(name), ground_z_m)

    @staticmethod
    def split_of_regions(regions, cam, ground_z_m: float, split: dict | None = None) -> tuple[int | None, str]:
        """:meth:`split_of` of a camera over a scene's ``regions`` (scene.json's), without a set."""
        reg = region_under(regions, cam, ground_z_m)
        rid = reg["id"] if reg else None
        if split:
            return rid, next((s for s, ids in split.items() if rid in ids), "train")
        return rid, (reg.get("split", "train") if reg else "train")


def region_under(regions, cam, ground_z_m: float) -> dict | None:
    """The region holding the nadir ground point of ``cam`` (its principal ray at ground height)."""
    X = cam.backproject(np.array([cam.x0_px]), np.array([cam.y0_px]), np.array([cam.C_world[2] - ground_z_m]))[0]
    for r in regions:
        x0, y0, x1, y1 = r["bounds_xy"]
        if x0 <= X[0] <= x1 and y0 <= X[1] <= y1:
            return r
    return None
