"""Flight planning: an area, a flying height and overlaps -> strips of named nadir cameras.

Strips run along world X (east); strip 1 is the southernmost and images are numbered from west to east,
both from 1, so image ``SSS_N`` is the N-th image of strip SSS. The block is centred on the area.
With the paper's defaults (550 m above ground, 0.1 m GSD, 5376 x 5376, 90 % / 80 % overlap):
f = 5500 px, a forward base of 537.6 px (53.76 m) and a strip spacing of 1075.2 px (107.52 m).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from . import WhugenError
from .camera import Camera
from .formats.atomic import atomic_write_bytes, atomic_write_text, read_text
from .settings import Area, Flag, Int, Num, OneOf, check_fields, setting


# libyaml when it is there: a plan of thousands of images loads in a fraction of the pure-Python time
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

#: limits on what a flight may ask for, checked before any work (a plan or a frame beyond them would need
#: more memory or time than any machine whugen runs on has to give)
MAX_IMAGES = 100_000            # the paper's flight has 1,776
MAX_SIDE_PX = 32_768
MAX_FRAME_PX = 200_000_000      # 5376 x 5376 is 28.9 MP
GSD_RANGE_M = (1e-3, 100.0)
HEIGHT_RANGE_M = (1.0, 20_000.0)


@dataclass
class FlightConfig:
    """What to fly. Lengths in metres, image size in pixels, overlaps as fractions in (0, 1)."""

    height_agl_m: float = setting(550.0, Num(*HEIGHT_RANGE_M, unit="m"), "flying height")
    gsd_m: float = setting(0.1, Num(*GSD_RANGE_M, unit="m"), "GSD")
    width_px: int = setting(5376, Int(1, MAX_SIDE_PX))
    height_px: int = setting(5376, Int(1, MAX_SIDE_PX))
    forward_overlap: float = setting(0.9, Num(0, 1, lo_open=True, hi_open=True), "forward overlap")
    side_overlap: float = setting(0.8, Num(0, 1, lo_open=True, hi_open=True), "side overlap")
    strips: int | None = setting(None, Int(1, MAX_IMAGES, none=True))
    images_per_strip: int | None = setting(None, Int(1, MAX_IMAGES, none=True), "images per strip")
    #: area to cover (xmin, ymin, xmax, ymax) in scene metres; None = the scene's bounds
    area_xy: tuple[float, float, float, float] | None = setting(None, Area(none=True), "area")
    #: ground height the flying height is measured from; None = the scene's ground height
    ground_z_m: float | None = setting(None, Num(-1e5, 1e5, lo_open=True, hi_open=True, unit="m", none=True),
                                       "ground height")
    #: a camera rig (whugen.rig: a name such as "oblique5" or a rig block); None = one nadir camera
    rig: dict | str | None = None
    #: fly the strips in alternate directions (strip 1 east, strip 2 west, ...), as real surveys do; names and
    #: view pairs stay those of the straight flight. Return strips turn the camera by 180 degrees (kappa)
    #: unless ``turn_kappa`` is off
    serpentine: bool = setting(False, Flag())
    turn_kappa: bool = setting(True, Flag())
    #: crab angle (degrees, about the vertical, added to every image's kappa)
    crab_deg: float = setting(0.0, Num(-45.0, 45.0), "crab deg")
    #: seeded noise: the projection centres (m, per axis) and phi, omega, kappa (degrees), one sigma each
    position_noise_m: float = setting(0.0, Num(0.0, 100.0), "position noise m")
    attitude_noise_deg: float = setting(0.0, Num(0.0, 10.0), "attitude noise deg")
    noise_seed: int = setting(0, Int(), "noise seed")
    #: the camera source the images were read from (``whugen render --cameras``: "colmap", "blocks" or
    #: "whu"); None for a planned flight
    cameras: str | None = setting(None, OneOf("colmap", "blocks", "whu", none=True), "the camera source kind")

    def validate(self) -> None:
        def need(cond, msg):
            if not cond:
                raise WhugenError(msg)

        check_fields(self)
        need(self.width_px * self.height_px <= MAX_FRAME_PX,
             f"image size {self.width_px} x {self.height_px} is {self.width_px * self.height_px / 1e6:.0f} MP, more "
             f"than the {MAX_FRAME_PX / 1e6:.0f} MP a frame may have")
        self.rig_model        # parses (and refuses) the rig
        need(self.rig is None or self.cameras is None, "a camera source gives every camera: no rig with it")
        need(self.rig is None or not self.perturbed,
             "a rig flies straight strips without crab or noise (serpentine, crab and noise are for one camera)")

    @property
    def perturbed(self) -> bool:
        """True when images are not the ideal unrotated nadir cameras (serpentine turns, crab, noise)."""
        return bool((self.serpentine and self.turn_kappa) or self.crab_deg or self.position_noise_m
                    or self.attitude_noise_deg)

    @property
    def rig_model(self):
        from .rig import parse_rig
        return parse_rig(self.rig)

    @property
    def f_px(self) -> float:
        return self.height_agl_m / self.gsd_m

    @property
    def base_px(self) -> float:
        return (1.0 - self.forward_overlap) * self.width_px

    @property
    def spacing_px(self) -> float:
        return (1.0 - self.side_overlap) * self.height_px

    @property
    def base_m(self) -> float:
        return self.base_px * self.gsd_m

    @property
    def spacing_m(self) -> float:
        return self.spacing_px * self.gsd_m


@dataclass
class PlannedImage:
    name: str
    strip: int
    index: int
    C_world: tuple[float, float, float]
    #: the rig camera that takes this frame, and its exposure's name (None in a plain nadir flight)
    camera_id: int | None = None
    exposure: str | None = None
    #: (phi, omega, kappa) radians of a turned, crabbed or perturbed nadir image (None: the identity)
    angles_rad: tuple[float, float, float] | None = None
    #: a camera given by a camera source (``whugen render --cameras``): Rwc (9 numbers, row by row), f_px,
    #: fy_px, x0_px, y0_px, width, height, lens (OpenCV k1 k2 p1 p2 k3, or absent) and source (the photo's name)
    given: dict | None = None


@dataclass
class FlightPlan:
    config: FlightConfig
    area_xy: tuple[float, float, float, float]
    ground_z_m: float
    images: list[PlannedImage] = field(default_factory=list)

    @property
    def n_strips(self) -> int:
        return max(im.strip for im in self.images)

    @property
    def rig(self):
        """The flight's :class:`whugen.rig.Rig`, or None for one nadir camera."""
        if not hasattr(self, "_rig"):
            self._rig = self.config.rig_model
        return self._rig

    def lens_camera(self, name_or_image):
        """The :class:`whugen.lens.LensCamera` of a given camera (its own lens and intrinsics), or None for a
        planned one."""
        im = name_or_image if isinstance(name_or_image, PlannedImage) else self.by_name(name_or_image)
        if im.given is None:
            return None
        from .lens import BrownLens, LensCamera
        g = im.given
        return LensCamera(Camera(np.array(g["Rwc"], np.float64).reshape(3, 3), im.C_world, g["f_px"], g["x0_px"],
                                 g["y0_px"], g["width"], g["height"], im.name, fy_px=g["fy_px"]),
                          BrownLens.from_dict(g.get("lens")))

    def camera(self, name_or_image) -> Camera:
        im = name_or_image if isinstance(name_or_image, PlannedImage) else self.by_name(name_or_image)
        c = self.config
        if im.given is not None:        # the pinhole rendered for the source's camera (whugen.lens)
            cache = self.__dict__.setdefault("_pinholes", {})
            if im.name not in cache:
                cache[im.name] = self.lens_camera(im).pinhole()
            return cache[im.name]
        if im.camera_id is None and im.angles_rad is None:
            return Camera.nadir(im.C_world, c.f_px, c.width_px, c.height_px, im.name)
        if im.camera_id is None:
            return Camera.from_angles(*im.angles_rad, im.C_world, c.f_px, (c.width_px - 1) / 2.0,
                                      (c.height_px - 1) / 2.0, c.width_px, c.height_px, im.name)
        rc = self.rig.camera(im.camera_id)
        w, h = rc.width_px or c.width_px, rc.height_px or c.height_px
        f = rc.f_px or c.f_px
        return Camera(rc.Rwc, im.C_world, f, (w - 1) / 2.0 if rc.x0_px is None else rc.x0_px,
                      (h - 1) / 2.0 if rc.y0_px is None else rc.y0_px, w, h, im.name, fy_px=rc.fy_px or f)

    def cameras(self) -> list[Camera]:
        return [self.camera(im) for im in self.images]

    def by_name(self, name: str) -> PlannedImage:
        for im in self.images:
            if im.name == name:
                return im
        raise WhugenError(f"no image named {name!r} in the flight plan")

    def image_index(self, name: str) -> int:
        """The 0-based position of ``name`` in the plan (written as IMAGE_INDEX in camera files)."""
        for i, im in enumerate(self.images):
            if im.name == name:
                return i
        raise WhugenError(f"no image named {name!r} in the flight plan")

    # ------------------------------------------------------------------ neighbours / view selection
    def overlap_share(self, a: PlannedImage, b: PlannedImage) -> float:
        """The share of a's ground footprint (at ground height) that b's footprint covers (rig frames: of
        the same camera only, the footprints' offset against the nadir footprint's size)."""
        if a.camera_id != b.camera_id:
            return 0.0
        c = self.config
        wx, wy = c.width_px * c.gsd_m, c.height_px * c.gsd_m
        ox = max(0.0, wx - abs(a.C_world[0] - b.C_world[0]))
        oy = max(0.0, wy - abs(a.C_world[1] - b.C_world[1]))
        return (ox * oy) / (wx * wy)

    def view_selection(self, name: str, n_sources: int) -> list[tuple[str, float]]:
        """The n best source images for ``name``: highest footprint overlap first; among equal overlaps an
        image of another strip first (a baseline across the flight direction), then the nearest."""
        ref = self.by_name(name)
        cands = []
        for im in self.images:
            if im.name == ref.name:
                continue
            share = self.overlap_share(ref, im)
            if share <= 0:
                continue
            dist = math.dist(ref.C_world, im.C_world)
            cands.append((-round(share, 9), im.strip == ref.strip, dist, im.name, share))
        cands.sort()
        return [(c[3], c[4]) for c in cands[:n_sources]]

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        c = self.config
        cfg = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(c).items()}
        for k, default in (("rig", None), ("cameras", None), ("serpentine", False), ("turn_kappa", True), ("crab_deg", 0.0),
                           ("position_noise_m", 0.0), ("attitude_noise_deg", 0.0), ("noise_seed", 0)):
            if cfg[k] == default:
                cfg.pop(k)          # a plain nadir plan is written as before these options existed
        return {
            "whugen_flight_plan": 1,
            "config": cfg,
            "derived": {"f_px": c.f_px, "base_px": c.base_px, "base_m": c.base_m,
                        "strip_spacing_px": c.spacing_px, "strip_spacing_m": c.spacing_m,
                        "footprint_m": [c.width_px * c.gsd_m, c.height_px * c.gsd_m],
                        "n_strips": self.n_strips, "n_images": len(self.images)},
            "area_xy": list(self.area_xy),
            "ground_z_m": self.ground_z_m,
            "images": [self._image_dict(im) for im in self.images],
        }

    def _image_dict(self, im: PlannedImage) -> dict:
        d = {"name": im.name, "strip": im.strip, "index": im.index, "C_world": list(im.C_world),
             "phi_omega_kappa_rad": [0.0, 0.0, 0.0]}
        if im.given is not None:
            d["phi_omega_kappa_rad"] = [float(a) for a in self.camera(im).angles()]
            d["given"] = {k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, (list, tuple)) else v)
                          for k, v in im.given.items()}
        elif im.camera_id is not None:
            d.update(camera=im.camera_id, exposure=im.exposure,
                     phi_omega_kappa_rad=[float(a) for a in self.camera(im).angles()])
        elif im.angles_rad is not None:
            d["phi_omega_kappa_rad"] = [float(a) for a in im.angles_rad]
        return d

    def sha256(self) -> str:
        """A digest of the flight (config, area, ground, every camera): folders remember what they hold."""
        import hashlib
        import json
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def save(self, path) -> Path:
        text = "# whugen flight plan: nadir cameras, metres in the scene's local frame\n"
        text += yaml.dump(self.to_dict(), Dumper=_DUMPER, sort_keys=False, default_flow_style=None, width=120)
        return atomic_write_text(path, text)

    @classmethod
    def load(cls, path) -> "FlightPlan":
        path = Path(path)
        text = read_text(path, "flight plan")
        try:
            d = yaml.load(text, Loader=_LOADER)
        except yaml.YAMLError as e:
            raise WhugenError(f"{path}: cannot read flight plan: {str(e).splitlines()[0]}") from None
        try:
            return cls.load_dict(d)
        except WhugenError as e:
            raise WhugenError(f"{path}: not a valid whugen flight plan ({e})") from None
        except (KeyError, TypeError, ValueError) as e:
            raise WhugenError(f"{path}: not a valid whugen flight plan ({type(e).__name__}: {e})") from None

    @classmethod
    def load_dict(cls, d: dict) -> "FlightPlan":
        if not isinstance(d, dict) or d.get("whugen_flight_plan") != 1:
            raise ValueError("missing 'whugen_flight_plan: 1'")
        cfgd = dict(d["config"])
        if cfgd.get("area_xy") is not None:
            cfgd["area_xy"] = tuple(cfgd["area_xy"])
        cfg = FlightConfig(**cfgd)
        cfg.validate()
        images = [PlannedImage(str(im["name"]), int(im["strip"]), int(im["index"]),
                               tuple(float(x) for x in im["C_world"]),
                               int(im["camera"]) if im.get("camera") is not None else None,
                               str(im["exposure"]) if im.get("exposure") is not None else None,
                               _angles_of(im) if im.get("camera") is None and im.get("given") is None else None,
                               _given_of(im))
                  for im in d["images"]]
        if cfg.rig is None and any(im.camera_id is not None for im in images):
            raise ValueError("images name rig cameras but the plan has no rig")
        if not images:
            raise ValueError("the plan has no images")
        if len(images) > MAX_IMAGES:
            raise ValueError(f"{len(images)} images, more than {MAX_IMAGES}")
        for im in images:
            if len(im.C_world) != 3 or not all(math.isfinite(x) for x in im.C_world):
                raise ValueError(f"image {im.name}: C_world must be 3 finite numbers, got {im.C_world}")
        if len({im.name for im in images}) != len(images):
            raise ValueError("two images share a name")
        return cls(cfg, tuple(d["area_xy"]), float(d["ground_z_m"]), images)


#: what a given camera's record holds
GIVEN_KEYS = ("Rwc", "f_px", "fy_px", "x0_px", "y0_px", "width", "height", "lens", "source")


def given_record(lc, source: str) -> dict:
    """The plan's record of a camera source's camera (a :class:`whugen.lens.LensCamera`)."""
    c = lc.camera
    g = {"Rwc": [float(v) for v in c.Rwc.ravel()], "f_px": float(c.f_px), "fy_px": float(c.fy_px),
         "x0_px": float(c.x0_px), "y0_px": float(c.y0_px), "width": int(c.width), "height": int(c.height),
         "source": str(source)}
    if not lc.lens.is_identity:
        g["lens"] = lc.lens.to_dict()
    return g


def _given_of(im: dict):
    g = im.get("given")
    if g is None:
        return None
    if not isinstance(g, dict) or set(g) - set(GIVEN_KEYS) or not {"Rwc", "f_px", "width", "height"} <= set(g):
        raise ValueError(f"image {im.get('name')}: 'given' must hold {', '.join(GIVEN_KEYS)}")
    from .lens import BrownLens
    out = dict(g)
    out["fy_px"] = float(g.get("fy_px", g["f_px"]))
    out.setdefault("x0_px", (int(g["width"]) - 1) / 2.0)
    out.setdefault("y0_px", (int(g["height"]) - 1) / 2.0)
    if g.get("lens") is not None:
        BrownLens.from_dict(g["lens"])          # refuses unknown coefficients
    Camera(np.array(g["Rwc"], np.float64).reshape(3, 3), (0, 0, 0), out["f_px"], out["x0_px"], out["y0_px"],
           int(g["width"]), int(g["height"]), fy_px=out["fy_px"])      # refuses a pose that is not a rotation
    return out


def _angles_of(im: dict):
    """A plan entry's phi, omega, kappa (radians), or None for the identity."""
    a = im.get("phi_omega_kappa_rad") or [0.0, 0.0, 0.0]
    a = tuple(float(x) for x in a)
    if len(a) != 3 or not all(math.isfinite(x) for x in a):
        raise ValueError(f"image {im.get('name')}: phi_omega_kappa_rad must be 3 finite numbers")
    return None if a == (0.0, 0.0, 0.0) else a


class PlannedSet:
    """A flight plan seen as the full-size set it will become (names, strips, cameras, ground height): what
    the later steps' estimates (:func:`whugen.steps.crop.estimate_crop`, ...) lay their units out on
    before any frame exists."""

    def __init__(self, plan: "FlightPlan"):
        self.plan = plan
        self.names = [im.name for im in plan.images]
        self.ground_z_m = plan.ground_z_m
        self._cams: dict = {}

    def camera(self, name: str) -> Camera:
        if name not in self._cams:
            self._cams[name] = self.plan.camera(name)
        return self._cams[name]

    def by_strip(self) -> dict[int, dict[int, str]]:
        out: dict[int, dict[int, str]] = {}
        for im in self.plan.images:
            out.setdefault(im.strip, {})[im.index] = im.name
        return out


def strip_name(strip: int, index: int) -> str:
    return f"{strip:03d}_{index}"


def plan_flight(config: FlightConfig, scene_bounds_xy=None, scene_ground_z_m: float | None = None) -> FlightPlan:
    """Lay out strips of nadir cameras over ``config.area_xy`` (or the scene's bounds).

    Without ``strips`` / ``images_per_strip`` the block is sized so the footprints cover the area.
    Raises WhugenError when no image would see the scene.
    """
    config.validate()
    area = config.area_xy if config.area_xy is not None else scene_bounds_xy
    if area is None:
        raise WhugenError("no area to plan: give an area or a scene")
    area = tuple(float(a) for a in area)
    if not all(math.isfinite(a) for a in area):
        raise WhugenError(f"the area to plan is not finite: {area}")
    ground = config.ground_z_m if config.ground_z_m is not None else scene_ground_z_m
    if ground is None:
        raise WhugenError("no ground height: give --ground-z or a scene")
    fx, fy = config.width_px * config.gsd_m, config.height_px * config.gsd_m
    aw, ah = area[2] - area[0], area[3] - area[1]
    n_strips = config.strips or max(1, math.ceil((ah - fy) / config.spacing_m - 1e-9) + 1)
    n_img = config.images_per_strip or max(1, math.ceil((aw - fx) / config.base_m - 1e-9) + 1)
    if n_strips * n_img > MAX_IMAGES:
        raise WhugenError(f"the flight would have {n_strips} strips of {n_img} images ({n_strips * n_img:,}), more "
                          f"than the {MAX_IMAGES:,} a plan may hold: raise the GSD, lower the overlaps or plan a "
                          "smaller --area")
    cx, cy = (area[0] + area[2]) / 2.0, (area[1] + area[3]) / 2.0
    z = float(ground) + config.height_agl_m
    rig = config.rig_model
    rng = np.random.default_rng(config.noise_seed)
    images = []
    for s in range(1, n_strips + 1):
        y = cy + (s - 1 - (n_strips - 1) / 2.0) * config.spacing_m
        for j in range(1, n_img + 1):
            x = cx + (j - 1 - (n_img - 1) / 2.0) * config.base_m
            if rig is None:
                images.append(PlannedImage(strip_name(s, j), s, j, (x, y, z)))
                if config.perturbed:
                    _perturb(images[-1], config, s, rng)
            else:
                from .rig import frame_name
                for rc in rig.cameras:
                    images.append(PlannedImage(frame_name(strip_name(s, j), rc.id), s, j, (x, y, z), rc.id,
                                               strip_name(s, j)))
    if len(images) > MAX_IMAGES:
        raise WhugenError(f"the flight would have {len(images):,} frames, more than the {MAX_IMAGES:,} a plan "
                          "may hold")
    plan = FlightPlan(config, area, float(ground), images)
    if scene_bounds_xy is not None:
        sb = scene_bounds_xy
        blind = [im.name for im in images
                 if not (abs(im.C_world[0] - (sb[0] + sb[2]) / 2) < fx / 2 + (sb[2] - sb[0]) / 2
                         and abs(im.C_world[1] - (sb[1] + sb[3]) / 2) < fy / 2 + (sb[3] - sb[1]) / 2)]
        if len(blind) == len(images):
            raise WhugenError(f"the flight over area {area} sees none of the scene (bounds {tuple(sb)})")
        if blind:
            raise WhugenError(f"{len(blind)} of the {len(images)} planned images would see none of the scene "
                              f"(e.g. {', '.join(blind[:3])}): plan fewer strips or images, or a smaller --area")
    return plan


def _perturb(im: PlannedImage, config: FlightConfig, strip: int, rng) -> None:
    """Turn (return strips of a serpentine flight), crab and seeded noise, in the image's angles and centre."""
    kappa = math.radians(config.crab_deg)
    if config.serpentine and config.turn_kappa and strip % 2 == 0:
        kappa += math.pi
    ang = np.array([0.0, 0.0, kappa])
    if config.attitude_noise_deg:
        ang += np.radians(config.attitude_noise_deg) * rng.standard_normal(3)
    if config.position_noise_m:
        im.C_world = tuple(float(v) for v in np.asarray(im.C_world) + config.position_noise_m * rng.standard_normal(3))
    im.angles_rad = None if not ang.any() else tuple(float(a) for a in ang)


#: plan.png draws every footprint and name up to this many images, and strip swaths beyond
PLOT_MAX_FOOTPRINTS = 3000
PLOT_MAX_STRIP_LINES = 60


def ground_corners(cam: Camera, ground_z_m: float, far_m: float = 5000.0) -> np.ndarray:
    """(4, 3) world points where the corner rays (pixel edges) of a camera meet the ground plane; rays at or
    above the horizon end ``far_m`` out."""
    W, H = cam.width, cam.height
    d = cam.rays(np.array([-0.5, W - 0.5, W - 0.5, -0.5]), np.array([-0.5, -0.5, H - 0.5, H - 0.5]))
    dz = d[:, 2]
    t = np.where(dz < -1e-9, (ground_z_m - cam.C_world[2]) / np.where(dz < -1e-9, dz, -1.0), np.inf)
    far = far_m / np.linalg.norm(d, axis=1)
    return cam.C_world + d * np.minimum(t, far)[:, None]


def plot_plan(plan: FlightPlan, path, height_map=None, height_extent=None, label_every: int | None = None) -> Path:
    """A PNG of the image footprints (at ground height) over the scene's height map.

    Every strip is drawn in its own colour with its centre line; image names are written at their
    projection centres, every ``label_every``-th image (default: as dense as the names fit).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    c = plan.config
    fx, fy = c.width_px * c.gsd_m, c.height_px * c.gsd_m
    fig, ax = plt.subplots(figsize=(10, 8), dpi=110)
    if height_map is not None:
        im = ax.imshow(height_map, extent=height_extent, origin="upper", cmap="terrain", interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.8, label="height (m)")
    colours = plt.cm.tab10(np.linspace(0, 1, 10))
    detailed = len(plan.images) <= PLOT_MAX_FOOTPRINTS
    by_strip: dict[int, list] = {}
    for pim in plan.images:
        by_strip.setdefault(pim.strip, []).append(pim.C_world[:2])
    if detailed:
        from matplotlib.collections import PatchCollection
        if plan.rig is None:
            rects = [Rectangle((p.C_world[0] - fx / 2, p.C_world[1] - fy / 2), fx, fy) for p in plan.images]
        else:       # every camera's footprint on the ground: trapezoids for the obliques
            from matplotlib.patches import Polygon
            rects = [Polygon(ground_corners(plan.camera(p), plan.ground_z_m)[:, :2], closed=True)
                     for p in plan.images]
        cols = [colours[(p.strip - 1) % 10] for p in plan.images]
        ax.add_collection(PatchCollection(rects, facecolor="none", edgecolor=cols, lw=0.8, alpha=0.8))
    strips = sorted(by_strip)
    step = max(1, len(strips) // PLOT_MAX_STRIP_LINES)
    for s in strips[::step]:
        pts = np.array(by_strip[s])
        col = colours[(s - 1) % 10]
        ax.plot(pts[:, 0], pts[:, 1], "-", lw=1.2, color=col, label=f"strip {s:03d}")
        if detailed:
            ax.plot(pts[:, 0], pts[:, 1], "o", ms=3, color=col)
        else:       # the strip's swath instead of every footprint
            ax.add_patch(Rectangle((pts[:, 0].min() - fx / 2, pts[:, 1].min() - fy / 2),
                                   np.ptp(pts[:, 0]) + fx, np.ptp(pts[:, 1]) + fy, fill=False, lw=0.6, ec=col))
    a = plan.area_xy
    ax.add_patch(Rectangle((a[0], a[1]), a[2] - a[0], a[3] - a[1], fill=False, lw=1.5, ec="red", ls="--"))
    ax.set_aspect("equal")
    ax.set_xlabel("X east (m)")
    ax.set_ylabel("Y north (m)")
    ax.set_title(("" if detailed else "swaths of ") + f"{len(plan.images)} images in {plan.n_strips} strips, {c.height_agl_m:g} m above ground, "
                 f"GSD {c.gsd_m:g} m, overlap {c.forward_overlap:.0%}/{c.side_overlap:.0%}")
    if plan.n_strips <= 16:
        ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=7)
    ax.autoscale_view()
    fig.canvas.draw()   # settle the equal aspect, then space the names by the real scale
    if label_every is None:
        x_lo, x_hi = ax.get_xlim()
        px_per_m = ax.get_window_extent().width / max(x_hi - x_lo, 1e-9)
        label_every = max(1, math.ceil(42 / max(c.base_m * px_per_m, 1e-9)))
    last = {}
    for pim in plan.images:
        last[pim.strip] = max(last.get(pim.strip, 0), pim.index)
    for pim in plan.images if detailed else []:
        k = (pim.index - 1) % label_every
        if k == 0 or (pim.index == last[pim.strip] and 2 * k >= label_every):
            ax.annotate(pim.name, pim.C_world[:2], xytext=(2, 3), textcoords="offset points", fontsize=7,
                        color="k", bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.7))
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def format_orientations(plan: FlightPlan) -> str:
    """orientations.txt: a line per image: name, Xs Ys Zs (m), phi omega kappa (degrees), the nine entries of Rwc."""
    lines = ["# name Xs_m Ys_m Zs_m phi_deg omega_deg kappa_deg r11 r12 r13 r21 r22 r23 r31 r32 r33 "
             "(Rwc camera-to-world, XrightYup; R = R_Y(phi) R_X(omega) R_Z(kappa))"]
    for im in plan.images:
        cam = plan.camera(im)
        ang = [math.degrees(a) for a in cam.angles()]
        vals = list(cam.C_world) + ang + list(cam.Rwc.ravel())
        lines.append(im.name + " " + " ".join(repr(float(v)) for v in vals))
    return "\n".join(lines) + "\n"


def format_viewpair(plan: FlightPlan, n_views: int = 5) -> str:
    """N, K, then per reference K 'name score' pairs: the reference first with score 0, then sources."""
    k = min(n_views, len(plan.images))
    out = [str(len(plan.images)), str(k)]
    for im in plan.images:
        srcs = plan.view_selection(im.name, k - 1)
        while len(srcs) < k - 1:      # too few overlapping images: pad with the nearest ones
            rest = sorted((math.dist(im.C_world, o.C_world), o.name) for o in plan.images
                          if o.name != im.name and o.name not in {s for s, _ in srcs})
            srcs.append((rest[0][1], 0.0))
        out.append(" ".join([f"{im.name} 0"] + [f"{s} {sc:.4f}" for s, sc in srcs]))
    return "\n".join(out) + "\n"
