"""Sun and sky light with exact cast shadows, view-independent (opt-in; ``none`` keeps today's images).

A surface point's colour is its texture colour (as every renderer shades it) times a lighting factor that
depends only on the point and the world, never on the camera, so every view of a point has the same colour
and the multi-view ground truth stays exact:

    factor = (ambient + (1 - ambient) * |n . s| * lit) / (ambient + (1 - ambient) * sin(elevation))

``s`` is the unit vector toward the sun (azimuth clockwise from north = +Y, elevation above the horizon),
``n`` the face's unit normal (two-sided: a face lit from behind is a face whose other side the sun sees;
closed buildings shadow their own far walls), ``ambient`` the sky's share (a constant sky term), and
``lit`` 0 where the ray from the point toward the sun hits another face, else 1. The divisor makes a lit
horizontal surface keep its texture colour. The factor is taken in steps of 1/256 (per face, lit or in
shadow) and colours are rounded and clamped to 0-255.

Shadows are computed exactly, by ray, with a shadow map only to find candidates: the scene is rasterised
(face ids and depths) from far along the sun direction over the frame's visible points (or once for a block
of frames: :func:`flight_shadow_map`), its texels two pixels square on the ground whatever the
sun's azimuth and elevation (its image plane is horizontal, its rows along the scene's X); for each pixel the
faces of the 3 x 3 texels around the point's own that are nearer the sun than the point are tested with an
exact ray-triangle intersection (float64, plane first, then Moller-Trumbore) from the point toward the sun,
ignoring hits closer than ``SHADOW_EPS_M`` (the point's own surface). Where a face's plane is crossed in
front of the point just outside the face (a near miss), the faces round its corners are tested too: the
occluder may be a thin wedge of a face, at a silhouette vertex, that no texel showed. A pixel whose texel
shows its own face, among faces that cannot shade that face (each on the far side of its plane from the
sun, as a flat ground's or a roof's neighbours are), needs no test: that is decided once per texel, exactly
as the tests would decide it. There is no depth
bias, so no acne and no peter-panning; what can be missed is an occluder narrower than a texel that is not
next to one the texels show. The sun's position may also come from a date and time over the scene
(:func:`resolve_sun`, NOAA's solar position equations, the scene's latitude through pyproj).
"""
from __future__ import annotations

import calendar
import math
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np

from .. import WhugenError
from ..settings import Flag, Num, Text, check_fields, known_keys, setting
from .shading import pixel_ray

#: hits this close to the point (metres along the ray) are its own surface
SHADOW_EPS_M = 0.01
#: the shadow map's texel as a share of the frame's ground sampling distance (candidates only: the faces of
#: the 3 x 3 texels around a point are tested exactly, so every occluder a texel wide is found)
SHADOW_TEXEL_SHARE = 2.0
#: the shadow map's camera distance (m): far enough for its rays to spread by less than 1e-5 rad a metre
SHADOW_CAMERA_DISTANCE_M = 1.0e5
#: no shadow map side above this many texels (the texel grows instead)
MAX_SHADOW_PX = 8192


@dataclass
class LightingConfig:
    """A sun by azimuth (degrees clockwise from north) and elevation (degrees above the horizon), the sky's
    share of the light, and cast shadows on or off."""

    sun_azimuth_deg: float = setting(135.0, Num(-360.0, 360.0, unit="(degrees clockwise from north)"))
    sun_elevation_deg: float = setting(45.0, Num(0.0, 90.0, lo_open=True, unit="(degrees above the horizon)"))
    ambient: float = setting(0.35, Num(0.0, 1.0))
    shadows: bool = setting(True, Flag())
    #: the sun of this moment (ISO 8601 with a zone, e.g. 2026-06-21T04:00:00Z) over the scene's latitude and
    #: longitude instead of the azimuth and elevation (resolved once per render: :func:`resolve_sun`)
    datetime_utc: str | None = setting(None, Text(none=True, what="an ISO 8601 time"))
    #: where the sun is seen from (degrees); None: the scene's origin, from its CRS (pyproj)
    lat_deg: float | None = setting(None, Num(-90.0, 90.0, none=True))
    lon_deg: float | None = setting(None, Num(-180.0, 180.0, none=True))

    def validate(self) -> "LightingConfig":
        check_fields(self, "lighting.")
        if self.datetime_utc is not None:
            _parse_time(self.datetime_utc)
        return self

    @classmethod
    def of(cls, d) -> "LightingConfig":
        if isinstance(d, LightingConfig):
            return d.validate()
        return cls(**known_keys(d, "lighting", cls.__dataclass_fields__)).validate()

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def sun_dir(self) -> np.ndarray:
        """Unit vector toward the sun in the scene frame (X east, Y north, Z up)."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def _parse_time(text: str):
    import datetime as dt
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except (TypeError, ValueError):
        raise WhugenError(f"lighting.datetime_utc must be an ISO 8601 time with its zone, e.g. "
                          f"2026-06-21T04:00:00Z, got {text!r}") from None
    if t.tzinfo is None:
        raise WhugenError(f"lighting.datetime_utc {text!r} has no time zone: add Z (UTC) or an offset")
    return t.astimezone(dt.timezone.utc)


def solar_position(when_utc, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(azimuth clockwise from north, elevation) in degrees of the sun at ``when_utc`` (aware datetime) seen
    from (lat, lon): NOAA's general solar position equations (fractional-year series for the equation of
    time and the declination; about 0.1 degree), without refraction."""
    t = when_utc
    doy = t.timetuple().tm_yday
    hour = t.hour + t.minute / 60.0 + t.second / 3600.0
    days = 366 if calendar.isleap(t.year) else 365
    g = 2.0 * math.pi / days * (doy - 1 + (hour - 12.0) / 24.0)
    eqtime = 229.18 * (0.000075 + 0.001868 * math.cos(g) - 0.032077 * math.sin(g) - 0.014615 * math.cos(2 * g)
                       - 0.040849 * math.sin(2 * g))
    decl = (0.006918 - 0.399912 * math.cos(g) + 0.070257 * math.sin(g) - 0.006758 * math.cos(2 * g)
            + 0.000907 * math.sin(2 * g) - 0.002697 * math.cos(3 * g) + 0.00148 * math.sin(3 * g))
    tst = hour * 60.0 + eqtime + 4.0 * lon_deg            # true solar time, minutes
    ha = math.radians(tst / 4.0 - 180.0)
    lat = math.radians(lat_deg)
    cz = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    el = math.degrees(math.asin(max(-1.0, min(1.0, cz))))
    az = math.degrees(math.atan2(math.sin(ha), math.cos(ha) * math.sin(lat) - math.tan(decl) * math.cos(lat)))
    return (az + 180.0) % 360.0, el


def scene_lat_lon(meta: dict) -> tuple[float, float]:
    """The latitude and longitude (degrees) of a scene's origin: from an ENU production's tangent point, or
    the CRS through pyproj."""
    crs, origin = meta.get("crs"), meta.get("origin") or [0.0, 0.0, 0.0]
    if not crs:
        raise WhugenError("lighting.datetime_utc needs the scene's latitude and longitude: the scene has no CRS, "
                          "give lighting.lat_deg and lighting.lon_deg")
    if str(crs).upper().startswith("ENU"):
        lat, lon = (float(v) for v in str(crs)[4:].split(","))
        return lat, lon
    try:
        from pyproj import Transformer
    except ImportError:
        raise WhugenError("the sun by date needs pyproj for the scene's latitude: pip install pyproj, or give "
                          "lighting.lat_deg and lighting.lon_deg") from None
    try:
        lon, lat = Transformer.from_crs(crs, "EPSG:4326", always_xy=True).transform(origin[0], origin[1])
    except Exception as e:  # noqa: BLE001 - pyproj raises its own kinds
        raise WhugenError(f"cannot place the scene's CRS {crs} on the globe: {str(e).splitlines()[0]}") from None
    return float(lat), float(lon)


def resolve_sun(lighting, scene_meta: dict) -> dict | None:
    """The lighting mapping with a ``datetime_utc`` turned into the sun's azimuth and elevation over the
    scene (or the given lat/lon); a sun below the horizon then is refused in one line."""
    if lighting is None:
        return None
    cfg = LightingConfig.of(dict(lighting))
    if cfg.datetime_utc is None:
        return cfg.to_dict()
    when = _parse_time(cfg.datetime_utc)
    if cfg.lat_deg is not None and cfg.lon_deg is not None:
        lat, lon = cfg.lat_deg, cfg.lon_deg
    else:
        lat, lon = scene_lat_lon(scene_meta)
    az, el = solar_position(when, lat, lon)
    if el <= 0.0:
        raise WhugenError(f"lighting: at {cfg.datetime_utc} the sun is {abs(el):.1f} degrees below the horizon at "
                          f"latitude {lat:.3f}, longitude {lon:.3f}")
    d = cfg.to_dict()
    d.update(sun_azimuth_deg=round(az, 6), sun_elevation_deg=round(el, 6), lat_deg=lat, lon_deg=lon)
    return d


#: the sun of the built-in town's aerial look (`whugen render`'s --sun auto, recipes/demo.yaml, whu.yaml):
#: LightingConfig's defaults
DEFAULT_SUN = {k: getattr(LightingConfig, k) for k in ("sun_azimuth_deg", "sun_elevation_deg", "ambient", "shadows")}


def default_lighting(meta: dict, renderer: str = "raster") -> dict | None:
    """What `--sun auto` lights a scene with: the default sun for the built-in town's aerial look (on a mesh
    renderer), None (unlit) for the flat look and every other scene."""
    from ..scene.synth import look_of
    if look_of(meta) != "aerial" or renderer == "points":
        return None
    return LightingConfig.of(DEFAULT_SUN).to_dict()


#: a lighting error's recipe keys, as the --sun option says them
_SUN_WORDS = (("lighting.sun_azimuth_deg", "--sun's azimuth"), ("lighting.sun_elevation_deg", "--sun's elevation"),
              ("lighting.ambient", "--sun's ambient share"), ("give lighting.lat_deg and lighting.lon_deg",
              "give --sun AZIMUTH,ELEVATION instead"), ("lighting.datetime_utc", "--sun's time"), ("lighting:", "--sun:"))


def sun_option_error(e: WhugenError) -> WhugenError:
    """A lighting error said in the words of the ``--sun`` option the user typed, not the recipe's keys."""
    msg = str(e)
    for key, words in _SUN_WORDS:
        msg = msg.replace(key, words)
    return WhugenError(msg)


def check_sun_option(lighting, scene_meta: dict) -> None:
    """Resolve ``--sun``'s lighting over the scene once, so that a time the scene cannot place or a sun
    below the horizon is refused in the option's words (the render resolves it again, to the same sun)."""
    try:
        resolve_sun(lighting, scene_meta)
    except WhugenError as e:
        raise sun_option_error(e) from None


def parse_sun(text: str) -> dict:
    """``--sun AZ,EL[,AMBIENT]`` (degrees, degrees, share), or ``--sun 2026-06-21T04:00:00Z`` (the sun of
    that moment over the scene), as a lighting mapping; ``none`` as None."""
    if text is None or text.strip().lower() == "none":
        return None
    if "T" in text and ":" in text:
        d = {"datetime_utc": text.strip()}
    else:
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            raise WhugenError(f"--sun must be AZIMUTH,ELEVATION[,AMBIENT] in degrees, got {text!r}") from None
        if len(vals) not in (2, 3):
            raise WhugenError(f"--sun must be AZIMUTH,ELEVATION[,AMBIENT] in degrees, got {text!r}")
        d = {"sun_azimuth_deg": vals[0], "sun_elevation_deg": vals[1]}
        if len(vals) == 3:
            d["ambient"] = vals[2]
    try:
        LightingConfig.of(d)
    except WhugenError as e:
        raise sun_option_error(e) from None
    return d


def face_unit_normals(scene) -> np.ndarray:
    """(F, 3) float64 unit normals of the scene's faces (from :func:`face_edges`' cross products; cached)."""
    n = scene._cache.get("face_unit_normals")
    if n is None:
        n = face_edges(scene)[:, 9:12]
        ln = np.linalg.norm(n, axis=1)
        n = scene._cache["face_unit_normals"] = n / np.where(ln > 0, ln, 1.0)[:, None]
    return n


def shadow_camera(points_world: np.ndarray, sun: np.ndarray, texel_m: float):
    """A pinhole far out along the sun direction (its rays spread by < 1e-5 rad a metre), covering every
    point, with a horizontal image plane (a nadir rotation, its principal point far off the image): its
    texels are ``texel_m`` x ``texel_m`` on the ground at the points' mean height whatever the sun's azimuth
    and elevation, and its columns and rows run along the scene's X and Y, so that a view's or a strip's
    footprint fills the map (a low sun's long shadows are resolved as finely as a high sun's). Its z-depth
    is the height of the eye above a point, which orders the points along each of its rays as the distance
    from the sun does."""
    from ..camera import Camera
    c = points_world.mean(axis=0)
    # far out, and at least 1 km above the highest point however low the sun
    dist = max(SHADOW_CAMERA_DISTANCE_M, (float(points_world[:, 2].max() - c[2]) + 1000.0) / float(sun[2]))
    eye = c + sun * dist
    for _ in range(2):                  # a wide view: coarser texels rather than a huge map
        f = float(eye[2] - c[2]) / texel_m
        u, v, _ = Camera(np.eye(3), eye, f, 0.0, 0.0, 1, 1).project(points_world)
        w, h = float(u.max() - u.min()) + 5.0, float(v.max() - v.min()) + 5.0
        big = max(w, h) / MAX_SHADOW_PX
        if big <= 1.0:
            break
        texel_m *= big * (1.0 + 1e-9)
    return Camera(np.eye(3), eye, f, 2.0 - float(u.min()), 2.0 - float(v.min()), max(int(math.ceil(w)), 3),
                  max(int(math.ceil(h)), 3))


@dataclass
class ShadowMap:
    """The scene seen from the sun over a set of points (a view's, or a strip's: :func:`flight_shadow_map`),
    to find each point's shadow candidates: the faces (int32, -1 none) and z-depths (float32, m) of the
    sun's pinhole (:func:`shadow_camera`), per texel ``flags`` (bit 0: its 3 x 3 show one face or none;
    bit 1: no face its 3 x 3 show can shade a point of its own face) and ``nearest`` (the least depth of
    the faces its 3 x 3 show)."""

    camera: object
    face: np.ndarray
    depth: np.ndarray
    flags: np.ndarray
    nearest: np.ndarray
    sun: tuple

    def covers(self, points_world: np.ndarray) -> bool:
        """Whether every point falls on the map one texel in from its border (its 3 x 3 inside)."""
        u, v, d = self.camera.project(points_world)
        h, w = self.face.shape
        return bool(((d > 0) & (u >= 0.5) & (u < w - 1.5) & (v >= 0.5) & (v < h - 1.5)).all())


def make_shadow_map(scene, points_world: np.ndarray, sun: np.ndarray, texel_m: float, out=None) -> ShadowMap:
    """The :class:`ShadowMap` over ``points_world`` (texels ``texel_m`` on the ground), its arrays from
    ``out`` (a FrameBuffers; None: its own)."""
    from .raster import FrameBuffers, rasterize
    scam = shadow_camera(points_world, sun, texel_m)
    out = out if out is not None else FrameBuffers()
    _, smd, sm, _, _ = rasterize(scene, scam, shade_rgb=False, want_face_id=True, out=out)
    flags = out.get("shadow_flags", sm.shape, np.uint8)
    nearest = out.get("shadow_nearest", sm.shape, np.float32)
    _neighbourhoods(sm, smd, face_edges(scene), face_unit_normals(scene), np.asarray(sun, np.float64),
                    SHADOW_EPS_M, flags, nearest)
    return ShadowMap(scam, sm, smd, flags, nearest, tuple(float(x) for x in sun))


class ShadowMapCache:
    """Shadow maps by key (a block of frames), each made once and shared by the threads of a process
    (a thread that wants a map another is making waits for it); the ``keep`` most recently used are kept."""

    def __init__(self, keep: int = 2):
        import threading
        from collections import OrderedDict
        self.keep = keep
        self._lock = threading.Lock()
        self._maps: OrderedDict = OrderedDict()
        self._making: dict = {}

    def get(self, key, make):
        """The map under ``key``, made by ``make()`` (which may return None: nothing kept) where missing."""
        import threading
        while True:
            with self._lock:
                if key in self._maps:
                    self._maps.move_to_end(key)
                    return self._maps[key]
                ev = self._making.get(key)
                if ev is None:
                    ev = self._making[key] = threading.Event()
                    break
            ev.wait()           # another thread is making it: then it is here (or that thread failed: make it)
        try:
            m = make()
            with self._lock:
                self._maps[key] = m
                while len(self._maps) > self.keep:
                    self._maps.popitem(last=False)
            return m
        finally:
            with self._lock:
                del self._making[key]
            ev.set()


def view_points(camera, depth_m: np.ndarray, face_id: np.ndarray):
    """A rendered view's points on a coarse grid (and its border), and their median z-depth (None, None
    where it sees nothing): a view's shadow map's extent and texel."""
    H, W = depth_m.shape
    step = max(1, int(math.sqrt(depth_m.size / 40000)))
    rr = np.r_[np.arange(0, H, step), H - 1]
    cc = np.r_[np.arange(0, W, step), W - 1]
    d = depth_m[np.ix_(rr, cc)].astype(np.float64)
    ok = face_id[np.ix_(rr, cc)] >= 0
    if not ok.any():
        return None, None
    vv, uu = np.nonzero(ok)
    return camera.backproject(cc[uu].astype(np.float64), rr[vv].astype(np.float64), d[vv, uu]), float(
        np.median(d[ok]))


def footprint_points(cameras, z_lo: float, z_hi: float):
    """The points where the corner rays (pixel edges) of every camera meet the heights ``z_lo`` and
    ``z_hi``: every point between those heights that one of the cameras sees lies in their convex hull.
    None where a camera is not above ``z_hi`` or a corner ray does not look down by at least 5 degrees."""
    out = []
    for cam in cameras:
        W, H = cam.width, cam.height
        d = cam.rays(np.array([-0.5, W - 0.5, W - 0.5, -0.5]), np.array([-0.5, -0.5, H - 0.5, H - 0.5]))
        down = -d[:, 2] / np.linalg.norm(d, axis=1)
        if not cam.C_world[2] > z_hi or not (down > math.sin(math.radians(5.0))).all():
            return None
        for z in (z_lo, z_hi):
            out.append(cam.C_world + d * ((z - cam.C_world[2]) / d[:, 2])[:, None])
    return np.concatenate(out)


def flight_shadow_map(scene, cameras, sun: np.ndarray, texel_m: float) -> ShadowMap | None:
    """One :class:`ShadowMap` for several views (a block of frames, made once and lit from
    frame after frame): over everything those cameras can see between the scene's lowest and highest
    points; None where a camera looks too far sideways for that to be bounded."""
    if scene.n_faces == 0:
        return None
    pts = footprint_points(cameras, float(scene.bounds[0, 2]), float(scene.bounds[1, 2]))
    return None if pts is None else make_shadow_map(scene, pts, sun, texel_m)


@nb.njit(cache=True, inline="always")
def _hits(P, s, E, PL, q, eps):
    """Whether the ray P + t s, t > eps, crosses face q, given as E[q] = (v0, v1 - v0, v2 - v0) and
    PL[q] = (n, n . v0) / (n . s) (float64, n = e1 x e2): the plane's t first, from PL's compact rows (most
    candidates are neighbours of the point's own surface, whose plane the ray meets at t ~ 0), then the
    barycentric test (Moller-Trumbore). Returns 1 for a hit, 2 for a near miss (the plane more than
    NEAR_MISS_T_M in front, the crossing within a quarter of the face's size of it), 0 otherwise."""
    t = PL[q, 3] - (PL[q, 0] * P[0] + PL[q, 1] * P[1] + PL[q, 2] * P[2])
    if not t > eps:
        return 0
    e1x, e1y, e1z = E[q, 3], E[q, 4], E[q, 5]
    e2x, e2y, e2z = E[q, 6], E[q, 7], E[q, 8]
    px = s[1] * e2z - s[2] * e2y
    py = s[2] * e2x - s[0] * e2z
    pz = s[0] * e2y - s[1] * e2x
    det = e1x * px + e1y * py + e1z * pz
    if abs(det) < 1e-14:
        return 0
    inv = 1.0 / det
    tx, ty, tz = P[0] - E[q, 0], P[1] - E[q, 1], P[2] - E[q, 2]
    u = (tx * px + ty * py + tz * pz) * inv
    qx = ty * e1z - tz * e1y
    qy = tz * e1x - tx * e1z
    qz = tx * e1y - ty * e1x
    v = (s[0] * qx + s[1] * qy + s[2] * qz) * inv
    if u >= 0.0 and v >= 0.0 and u + v <= 1.0:
        return 1
    return 2 if t > NEAR_MISS_T_M and u > -0.25 and v > -0.25 and u + v < 1.25 else 0


@nb.njit(cache=True, inline="always")
def _candidates(sm, smd, iu, iv, g, lim, cand):
    """The faces of the 3 x 3 texels around (iv, iu) nearer the sun than ``lim``, but ``g``, each once, the
    centre texel's first; their number."""
    n_c = 0
    q0 = sm[iv, iu]
    if q0 >= 0 and q0 != g and smd[iv, iu] < lim:
        cand[0] = q0
        n_c = 1
    for j in range(iv - 1, iv + 2):
        for i in range(iu - 1, iu + 2):
            q = sm[j, i]
            if q < 0 or q == g or smd[j, i] >= lim:
                continue
            n_c = _add_once(cand, n_c, q)
    return n_c


@nb.njit(cache=True, inline="always")
def _add_once(buf, n, q):
    """``q`` appended to the ``n`` entries of ``buf`` unless it is among them; their new number."""
    for m in range(n):
        if buf[m] == q:
            return n
    buf[n] = q
    return n + 1


@nb.njit(cache=True, inline="always")
def _reaches(P, g, iu, iv, lim, sm, smd, flags, nearest, E, PL, nb_ptr, nbrs, s, eps, cand):
    """Whether the sun reaches point P of face g, whose shadow-map texel is (iv, iu) (one in from the border)
    and whose sun depth less the tolerance is ``lim`` (see :func:`_light`)."""
    q0 = sm[iv, iu]
    fl = flags[iv, iu]
    if q0 == g and fl & 2:      # no face the 3 x 3 shows can shade the texel's own face
        return True
    if fl & 1:                  # the 3 x 3 shows one face (or none): one read decides
        n_c = 0
        if q0 >= 0 and q0 != g and nearest[iv, iu] < lim:
            cand[0] = q0
            n_c = 1
    else:
        # the texel's own face first (the first candidate): where it shades the point, the others need not
        # be gathered
        if q0 >= 0 and q0 != g and smd[iv, iu] < lim and _hits(P, s, E, PL, q0, eps) == 1:
            return False
        n_c = _candidates(sm, smd, iu, iv, g, lim, cand)
    n_near = 0
    for m in range(n_c):
        h = _hits(P, s, E, PL, cand[m], eps)
        if h == 1:
            return False
        if h == 2:          # kept at the front of cand for the search below
            cand[n_near] = cand[m]
            n_near += 1
    # a near miss: the occluder may be a sliver of a face the texels did not show (a thin wedge at a vertex):
    # the faces round the near-missed faces' corners
    for m in range(n_near):
        q = cand[m]
        for r_ in range(nb_ptr[q], nb_ptr[q + 1]):
            if nbrs[r_] != g and _hits(P, s, E, PL, nbrs[r_], eps) == 1:
                return False
    return True


@nb.njit(cache=True, inline="always")
def _map_place(px, py, pz, sC, sf, sfy, sx0, sy0, sw, sh):
    """(iu, iv, sd): the shadow-map texel of world point (px, py, pz), one in from the border so that the 3 x 3
    around it is inside, and its depth below the sun's pinhole (which has the identity rotation,
    :func:`shadow_camera`)."""
    sd = sC[2] - pz
    r = 1.0 / sd
    fu = np.floor(sx0 + sf * (px - sC[0]) * r + 0.5)
    fv = np.floor(sy0 - sfy * (py - sC[1]) * r + 0.5)
    return np.int32(min(max(fu, 1.0), sw - 2.0)), np.int32(min(max(fv, 1.0), sh - 2.0)), sd


@nb.njit(cache=True, inline="always")
def _times_factor(c, k):
    """A uint8 colour ``c`` times the light factor k / 256, rounded, at most 255."""
    return np.uint8(min((np.int32(c) * k + 128) >> 8, 255))


@nb.njit(parallel=True, cache=True)
def _neighbourhoods(sm, smd, E, N, s, eps, flags, nearest):
    """Per texel (j, i): flags bit 0 where its 3 x 3 show one face (or none); bit 1 where no face its 3 x 3
    show can shade a point of its own face c: each lies on the far side of c's plane from the sun, or
    within half of ``eps`` |n . s| in front of it (a ray from a point of c toward the sun is then that far
    above the plane only after ``eps``, whose hits are the point's own surface), and c faces the sun by
    at least |n . s| > 0.1 (so that a point a depth map's rounding puts off c's plane still gets no hit
    there); nearest: the least sun depth among its 3 x 3 showing a face (border texels: 0, never read)."""
    h, w = sm.shape
    flags[0, :] = 0
    flags[h - 1, :] = 0
    nearest[0, :] = 0.0
    nearest[h - 1, :] = 0.0
    for j in nb.prange(1, h - 1):
        # each column's three texels: their face where they show one (-2 where they differ), least depth
        colface = np.empty(w, np.int64)
        colmin = np.empty(w, np.float32)
        for i in range(w):
            a0, a1, a2 = sm[j - 1, i], sm[j, i], sm[j + 1, i]
            colface[i] = a1 if a0 == a1 and a1 == a2 else -2
            m = np.float32(np.inf)
            for a in range(j - 1, j + 2):
                if sm[a, i] >= 0 and smd[a, i] < m:
                    m = smd[a, i]
            colmin[i] = m
        flags[j, 0] = 0
        flags[j, w - 1] = 0
        nearest[j, 0] = 0.0
        nearest[j, w - 1] = 0.0
        pc = -1                 # the last pair of faces tested, and its answer
        pq = -1
        pok = False
        for i in range(1, w - 1):
            c = sm[j, i]
            same = colface[i - 1] == c and colface[i] == c and colface[i + 1] == c
            nearest[j, i] = min(colmin[i - 1], colmin[i], colmin[i + 1])
            fl = 1 if same else 0
            if c >= 0:
                ns = N[c, 0] * s[0] + N[c, 1] * s[1] + N[c, 2] * s[2]
                clear = same or abs(ns) > 0.1
                if not same and clear:
                    sg = 1.0 if ns > 0 else -1.0
                    lim = 0.5 * eps * abs(ns)
                    off = N[c, 0] * E[c, 0] + N[c, 1] * E[c, 1] + N[c, 2] * E[c, 2]
                    for b in range(i - 1, i + 2):
                        if not clear:
                            break
                        for a in range(j - 1, j + 2):
                            q = sm[a, b]
                            if q < 0 or q == c:
                                continue
                            if q == pq and c == pc:
                                ok = pok
                            else:
                                h0 = N[c, 0] * E[q, 0] + N[c, 1] * E[q, 1] + N[c, 2] * E[q, 2] - off
                                h1 = h0 + N[c, 0] * E[q, 3] + N[c, 1] * E[q, 4] + N[c, 2] * E[q, 5]
                                h2 = h0 + N[c, 0] * E[q, 6] + N[c, 1] * E[q, 7] + N[c, 2] * E[q, 8]
                                ok = sg * h0 <= lim and sg * h1 <= lim and sg * h2 <= lim
                                pc, pq, pok = c, q, ok
                            if not ok:
                                clear = False
                                break
                if clear:
                    fl |= 2
            flags[j, i] = fl


@nb.njit(parallel=True, cache=True)
def _light(rgb, depth, face, Rwc, C, f, fy, x0, y0, sm, smd, flags, nearest, sC, sf, sfy, sx0, sy0, E, PL, nb_ptr,
           nbrs, k_lit, k_dark, s, shadows, eps, tol, lit_out, k_out):
    """Multiply every covered pixel's colour by its face's lighting factor (k / 256: lit or in shadow);
    lit_out[v, u] = 1 where the sun reaches the point, 0 in shadow, 2 where nothing is. The point is tested
    exactly against the faces of the shadow-map texels around it that are nearer the sun than it (by more
    than ``tol``; a face is never in front of a point on itself), its own texel's face first; none where
    the texel shows the point's own face and no face around it can shade that face (``flags`` bit 1).

    The frame is walked in blocks of BLOCK_PX x BLOCK_PX pixels (one thread each), so that the shadow-map
    texels a block reads stay in cache; each block row in two passes: the points and their shadow-map places
    in a loop without branches (it vectorises), then the candidates and tests."""
    H, W = depth.shape
    sh, sw = sm.shape
    inv_f = 1.0 / f
    inv_fy = 1.0 / fy
    nbx = (W + BLOCK_PX - 1) // BLOCK_PX
    nby = (H + BLOCK_PX - 1) // BLOCK_PX
    for blk in nb.prange(nbx * nby):
        by_ = blk // nbx
        bx_ = blk - by_ * nbx
        u0 = bx_ * BLOCK_PX
        u1 = min(u0 + BLOCK_PX, W)
        n = u1 - u0
        PX = np.empty(n)
        PY = np.empty(n)
        PZ = np.empty(n)
        SD = np.empty(n)
        IU = np.empty(n, np.int32)
        IV = np.empty(n, np.int32)
        K = np.empty(n, np.int32)
        P = np.empty(3)
        cand = np.empty(9, np.int64)
        for v in range(by_ * BLOCK_PX, min(by_ * BLOCK_PX + BLOCK_PX, H)):
            b = -(v - y0) * inv_fy
            # the pixel's ray (z-depth 1) is base + u step: the point is C + d (base + u step)
            bx = Rwc[0, 1] * b - Rwc[0, 2] - Rwc[0, 0] * x0 * inv_f
            by = Rwc[1, 1] * b - Rwc[1, 2] - Rwc[1, 0] * x0 * inv_f
            bz = Rwc[2, 1] * b - Rwc[2, 2] - Rwc[2, 0] * x0 * inv_f
            tx = Rwc[0, 0] * inv_f
            ty = Rwc[1, 0] * inv_f
            tz = Rwc[2, 0] * inv_f
            if shadows:
                for uu in range(u1 - u0):
                    u = u0 + uu
                    d = np.float64(depth[v, u])
                    px = C[0] + d * (bx + u * tx)
                    py = C[1] + d * (by + u * ty)
                    pz = C[2] + d * (bz + u * tz)
                    IU[uu], IV[uu], sd = _map_place(px, py, pz, sC, sf, sfy, sx0, sy0, sw, sh)
                    PX[uu] = px
                    PY[uu] = py
                    PZ[uu] = pz
                    SD[uu] = sd
            for u in range(u0, u1):
                g = face[v, u]
                if g < 0 or depth[v, u] <= 0:
                    lit_out[v, u] = 2
                    K[u - u0] = 256     # the background keeps its colour
                    continue
                lit = True
                if shadows and sh >= 3 and sw >= 3:
                    P[0] = PX[u - u0]
                    P[1] = PY[u - u0]
                    P[2] = PZ[u - u0]
                    lit = _reaches(P, g, IU[u - u0], IV[u - u0], SD[u - u0] - tol, sm, smd, flags, nearest, E, PL,
                                   nb_ptr, nbrs, s, eps, cand)
                K[u - u0] = k_lit[g] if lit else k_dark[g]
                lit_out[v, u] = 1 if lit else 0
            if k_out.shape[0] == H:     # the factors kept, for the soft shadow edges, and applied after them
                for uu in range(n):
                    k_out[v, u0 + uu] = K[uu]
                continue
            for uu in range(n):         # the colours, in a loop without branches but the clamp (it vectorises)
                k = K[uu]
                for c in range(3):
                    rgb[v, u0 + uu, c] = _times_factor(rgb[v, u0 + uu, c], k)


@nb.njit(parallel=True, cache=True)
def _soft_edges(k_out, lit, face, Rwc, C, f, fy, x0, y0, sm, smd, flags, nearest, sC, sf, sfy, sx0, sy0, E, PL,
                nb_ptr, nbrs, N, k_lit, k_dark, s, eps, tol, ns):
    """Where a shadow's outline passes between a pixel's centre and a 4-neighbour's on its own surface (the
    two lit states differ, the faces' normals within SOFT_SAME_NORMAL), the pixel's factor becomes the share
    of ``ns`` sub-pixel points (SOFT_STRIDE's lattice) on its face's plane that the sun reaches:
    k_dark + share (k_lit - k_dark)."""
    H, W = face.shape
    sh, sw = sm.shape
    for v in nb.prange(H):
        P = np.empty(3)
        cand = np.empty(9, np.int64)
        for u in range(W):
            a = lit[v, u]
            if a > 1:
                continue
            g = face[v, u]
            soft = False
            for k in range(4):
                vv = v + (1 if k == 0 else (-1 if k == 1 else 0))
                uu = u + (1 if k == 2 else (-1 if k == 3 else 0))
                if vv < 0 or vv >= H or uu < 0 or uu >= W:
                    continue
                b = lit[vv, uu]
                if b > 1 or b == a:
                    continue
                q = face[vv, uu]
                if q == g or N[q, 0] * N[g, 0] + N[q, 1] * N[g, 1] + N[q, 2] * N[g, 2] >= SOFT_SAME_NORMAL:
                    soft = True
                    break
            if not soft:
                continue
            # the face's plane n . X = n . v0 (n = e1 x e2)
            nx = E[g, 4] * E[g, 8] - E[g, 5] * E[g, 7]
            ny = E[g, 5] * E[g, 6] - E[g, 3] * E[g, 8]
            nz = E[g, 3] * E[g, 7] - E[g, 4] * E[g, 6]
            h = nx * (E[g, 0] - C[0]) + ny * (E[g, 1] - C[1]) + nz * (E[g, 2] - C[2])
            n_lit = 0
            for j in range(ns):         # sample j of a rank-1 lattice: every row and column of ns holds one
                rx, ry, rz = pixel_ray(Rwc, f, fy, x0, y0, u - 0.5 + (j + 0.5) / ns,
                                       v - 0.5 + (((j * SOFT_STRIDE) % ns) + 0.5) / ns)
                nr = nx * rx + ny * ry + nz * rz
                d = h / nr if nr != 0.0 else 0.0
                if not d > 0.0:         # the plane runs along the ray: the centre's state
                    n_lit += a
                    continue
                P[0] = C[0] + d * rx
                P[1] = C[1] + d * ry
                P[2] = C[2] + d * rz
                iu, iv, sd = _map_place(P[0], P[1], P[2], sC, sf, sfy, sx0, sy0, sw, sh)
                if _reaches(P, g, iu, iv, sd - tol, sm, smd, flags, nearest, E, PL, nb_ptr, nbrs, s, eps, cand):
                    n_lit += 1
            k_out[v, u] = k_dark[g] + np.int32(np.rint((k_lit[g] - k_dark[g]) * (n_lit / np.float64(ns))))


@nb.njit(parallel=True, cache=True)
def _apply_factors(rgb, k_out):
    """rgb *= k_out / 256, rounded, as :func:`_light` applies them."""
    H, W = k_out.shape
    for v in nb.prange(H):
        for u in range(W):
            k = k_out[v, u]
            for c in range(3):
                rgb[v, u, c] = _times_factor(rgb[v, u, c], k)


@nb.njit(parallel=True, cache=True)
def _apply_factors_linear(rgb, k_out):
    """rgb *= k_out / 256 on a uint16 frame of linear light (whugen.radiometry.LIGHT16_SCALE), rounded to
    nearest, at most 65535 (4x full scale; the camera's response clips at full scale)."""
    H, W = k_out.shape
    for v in nb.prange(H):
        for u in range(W):
            k = np.int64(k_out[v, u])
            for c in range(3):
                rgb[v, u, c] = np.uint16(min((np.int64(rgb[v, u, c]) * k + 128) >> 8, 65535))


#: sub-pixel points where a shadow's outline crosses a pixel (``apply_lighting(soft=True)``): a rank-1 lattice,
#: point j at ((j + 0.5) / n, ((j SOFT_STRIDE mod n) + 0.5) / n) (the Fibonacci lattice of 8 points: an outline
#: along the rows or the columns is resolved to 1/8, as at any other angle)
SOFT_SAMPLES = 8
SOFT_STRIDE = 3
#: two faces are one surface for the soft shadow edges where their unit normals' dot product is at least this
#: (a terrain's triangles; not a roof and its wall)
SOFT_SAME_NORMAL = 0.99


#: pixels a side of the blocks the lighting pass walks the frame in
BLOCK_PX = 64


def face_edges(scene) -> np.ndarray:
    """(F, 13) float64: each face's first vertex, its two edges from it, their cross product n and n . v0
    (cached on the scene)."""
    e = scene._cache.get("face_edges")
    if e is None:
        v = scene.vertices.astype(np.float64)
        f = scene.faces
        v0 = v[f[:, 0]]
        e1, e2 = v[f[:, 1]] - v0, v[f[:, 2]] - v0
        n = np.cross(e1, e2)
        e = scene._cache["face_edges"] = np.ascontiguousarray(
            np.hstack([v0, e1, e2, n, np.einsum("ij,ij->i", n, v0)[:, None]]))
    return e


def face_planes(scene, s) -> np.ndarray:
    """(F, 4) float64: (n, n . v0) / (n . s) of every face (n = e1 x e2), so that the ray P + t s meets its
    plane at t = PL[3] - PL[:3] . P; a face parallel to the sun's rays gets t = -inf (cached for the last
    sun)."""
    key = ("face_planes", tuple(float(x) for x in s))
    PL = scene._cache.get(key)
    if PL is not None:
        return PL
    for k in [k for k in scene._cache if isinstance(k, tuple) and k[0] == "face_planes"]:
        del scene._cache[k]             # another sun's
    E = face_edges(scene)
    ns = E[:, 9:12] @ s
    ok = np.abs(ns) > 1e-14
    PL = np.zeros((len(E), 4))
    PL[ok, :3] = E[ok, 9:12] / ns[ok, None]
    PL[ok, 3] = E[ok, 12] / ns[ok]
    PL[~ok, 3] = -np.inf
    scene._cache[key] = PL
    return PL


def face_rings(scene):
    """(FW (F, 3) welded corner ids, ptr, faces): the faces around every corner, corners welded by position
    (to 0.1 mm, so a mesh whose faces have vertices of their own still has neighbours); cached."""
    r = scene._cache.get("face_rings")
    if r is None:
        key = np.round(scene.vertices.astype(np.float64) / 1e-4).astype(np.int64)
        # the rows' ranks among the distinct rows in lexicographic order (np.unique(axis=0)'s inverse)
        order = np.lexsort(key.T[::-1])
        ks = key[order]
        step = np.ones(len(ks), bool)
        step[1:] = (ks[1:] != ks[:-1]).any(axis=1)
        wid = np.empty(len(ks), np.int64)
        wid[order] = np.cumsum(step) - 1
        FW = np.ascontiguousarray(wid[scene.faces], np.int64)
        flat = FW.ravel()
        order = np.argsort(flat, kind="stable")
        ptr = np.zeros(int(wid.max()) + 2 if len(wid) else 1, np.int64)
        np.add.at(ptr, flat + 1, 1)
        r = scene._cache["face_rings"] = (FW, np.cumsum(ptr), (order // 3).astype(np.int64))
    return r


@nb.njit(cache=True)
def _unique_neighbours(FW, ptr, ring, scratch, out_ptr, out):
    """The faces that share a corner with each face, each once, but the face itself: counted into out_ptr
    (out empty) or written into out."""
    F = FW.shape[0]
    fill = out.shape[0] > 0
    pos = 0
    for f in range(F):
        n = 0
        for k in range(3):
            w = FW[f, k]
            for r in range(ptr[w], ptr[w + 1]):
                q = ring[r]
                if q == f:
                    continue
                if n <= 48:
                    n = _add_once(scratch, n, q)
                else:               # sorted out below
                    scratch[n] = q
                    n += 1
        if n > 48:              # a crowded corner: sorted, then each once
            srt = np.sort(scratch[:n])
            m = 0
            for i in range(n):
                if i == 0 or srt[i] != srt[i - 1]:
                    scratch[m] = srt[i]
                    m += 1
            n = m
        if fill:
            for m in range(n):
                out[pos + m] = scratch[m]
        pos += n
        out_ptr[f + 1] = pos


def face_neighbours(scene):
    """(ptr, faces) int64: the faces sharing a corner with each face (corners welded as in
    :func:`face_rings`), each once, the face itself left out; cached."""
    r = scene._cache.get("face_neighbours")
    if r is None:
        FW, ptr, ring = face_rings(scene)
        sizes = np.diff(ptr)
        scratch = np.empty(int(sizes[FW].sum(axis=1).max()) if len(FW) else 1, np.int64)
        out_ptr = np.zeros(len(FW) + 1, np.int64)
        _unique_neighbours(FW, ptr, ring, scratch, out_ptr, np.empty(0, np.int64))
        out = np.empty(int(out_ptr[-1]), np.int64)
        _unique_neighbours(FW, ptr, ring, scratch, out_ptr, out)
        r = scene._cache["face_neighbours"] = (out_ptr, out)
    return r


def face_factors(scene, cfg: "LightingConfig") -> tuple[np.ndarray, np.ndarray]:
    """Each face's lighting factor in 1/256 steps, lit and in shadow (int32)."""
    s = cfg.sun_dir
    ndots = np.abs(face_unit_normals(scene) @ s)
    norm = cfg.ambient + (1.0 - cfg.ambient) * math.sin(math.radians(cfg.sun_elevation_deg))
    # 65535 or more brightens every non-zero channel to 255 alike: kept at that (the kernel's int32 products)
    k_lit = np.minimum(np.rint((cfg.ambient + (1.0 - cfg.ambient) * ndots) / norm * 256.0), 65535).astype(np.int32)
    k_dark = np.full(len(ndots), min(int(round(cfg.ambient / norm * 256.0)), 65535), np.int32)
    return k_lit, k_dark


#: a face whose plane the ray crosses this far (m) in front of the point, just outside the face, makes the
#: faces around it candidates too (nearer ones are the point's own surface's neighbours, as on a terrain)
NEAR_MISS_T_M = 0.1
#: a shadow-map texel is a candidate only when nearer the sun than the point by this much (m along the ray):
#: the map's depths are heights below its eye (a length along the ray times sin(elevation)), float32, in
#: steps of at most 8 mm times sin(elevation)
SHADOW_TOL_M = 0.03


#: the shadow maps' arrays, kept from frame to frame (one set per thread)
_SHADOW_BUFS = None


def _shadow_bufs():
    global _SHADOW_BUFS
    if _SHADOW_BUFS is None:
        from .raster import FrameBuffers
        _SHADOW_BUFS = FrameBuffers()
    return _SHADOW_BUFS


def apply_lighting(scene, camera, rgb, depth_m, face_id, cfg: LightingConfig, texel_m: float | None = None,
                   shadow: ShadowMap | None = None, soft: bool = False):
    """Light a rendered frame in place (``rgb`` uint8 sRGB bytes, or uint16 linear light
    (whugen.radiometry.LIGHT16_SCALE), the factor multiplying it; ``depth_m`` z-depth, ``face_id`` the faces of
    ``scene`` each pixel sees); returns the (H, W) uint8 map of lit (1), shadowed (0) and empty (2) pixels.
    ``shadow``: a :class:`ShadowMap` of ``scene`` for this sun that covers the view (a strip's,
    :func:`flight_shadow_map`); None, or one that does not cover it: the view's own, its texels
    ``texel_m`` (None: SHADOW_TEXEL_SHARE times the view's median ground sampling distance). ``soft``: a pixel
    a shadow's outline crosses takes the share of its area the sun reaches (SOFT_SAMPLES points), and the
    function returns (lit, k) with k (H, W) int32 each pixel's factor in 1/256 steps."""
    cfg = LightingConfig.of(cfg)
    s = cfg.sun_dir
    lit = np.empty(depth_m.shape, np.uint8)
    sm_ = None
    if cfg.shadows:
        pts, d_med = view_points(camera, depth_m, face_id)
        if pts is not None:
            if shadow is not None and np.allclose(shadow.sun, s, rtol=0, atol=1e-12) and shadow.covers(pts):
                sm_ = shadow
            else:
                if texel_m is None:
                    texel_m = SHADOW_TEXEL_SHARE * d_med / camera.f_px
                sm_ = make_shadow_map(scene, pts, s, texel_m, _shadow_bufs())
    if sm_ is None:             # no shadow map: placeholders the kernel does not read
        from ..camera import Camera
        scam = Camera.nadir(np.zeros(3), 1.0, 1, 1)
        sm = np.full((1, 1), -1, np.int32)
        smd = nearest = np.zeros((1, 1), np.float32)
        flags = np.zeros((1, 1), np.uint8)
    else:
        scam, sm, smd, flags, nearest = sm_.camera, sm_.face, sm_.depth, sm_.flags, sm_.nearest
        assert np.array_equal(scam.Rwc, np.eye(3))          # as the kernel takes it
    k_lit, k_dark = face_factors(scene, cfg)
    linear = rgb.dtype == np.uint16         # a frame in light: the factors multiply the light
    k_out = np.empty(depth_m.shape if soft or linear else (1, 1), np.int32)
    E, PL, nbr = face_edges(scene), face_planes(scene, s), face_neighbours(scene)
    tol = SHADOW_TOL_M * float(s[2])
    _light(rgb, depth_m, face_id, camera.Rwc, camera.C_world, camera.f_px, camera.fy_px, camera.x0_px,
           camera.y0_px, sm, smd, flags, nearest, scam.C_world, scam.f_px,
           scam.fy_px, scam.x0_px, scam.y0_px, E, PL, *nbr, k_lit, k_dark, s, sm_ is not None, SHADOW_EPS_M, tol,
           lit, k_out)
    if not soft:
        if linear:
            _apply_factors_linear(rgb, k_out)
        return lit
    if sm_ is not None and sm.shape[0] >= 3 and sm.shape[1] >= 3:
        _soft_edges(k_out, lit, face_id, np.ascontiguousarray(camera.Rwc), camera.C_world, camera.f_px,
                    camera.fy_px, camera.x0_px, camera.y0_px, sm, smd, flags, nearest, scam.C_world, scam.f_px,
                    scam.fy_px, scam.x0_px, scam.y0_px, E, PL, *nbr, face_unit_normals(scene), k_lit, k_dark, s,
                    SHADOW_EPS_M, tol, SOFT_SAMPLES)
    (_apply_factors_linear if linear else _apply_factors)(rgb, k_out)
    return lit, k_out
