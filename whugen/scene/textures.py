"""Procedural, tileable material textures for the built-in town (deterministic from a seed).

Every material is a 256 x 256 RGB tile that repeats seamlessly (noise is made periodic by filtering
white noise in the Fourier domain). Textures carry structure (windows, roof tiles, crop rows, road
markings, paving joints) plus noise at several scales, so no region is flat colour.
"""
from __future__ import annotations

import numpy as np

TILE = 256

#: name -> (repeat size along u in metres, along v in metres); the renderer's uv are metres / these
MATERIALS: dict[str, tuple[float, float]] = {}
_GENERATORS = {}


def material(name, size_u_m, size_v_m):
    def deco(fn):
        MATERIALS[name] = (size_u_m, size_v_m)
        _GENERATORS[name] = fn
        return fn
    return deco


def periodic_noise(rng, n=TILE, beta=2.0, cutoff=1.0):
    """Tileable fractal noise in [0, 1]: white noise with a 1/f^beta spectrum (periodic by construction)."""
    w = rng.standard_normal((n, n))
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.sqrt(fx ** 2 + fy ** 2)
    f[0, 0] = 1.0
    amp = f ** (-beta / 2.0)
    amp[f > 0.5 * cutoff] *= 0.0
    amp[0, 0] = 0.0
    out = np.fft.irfft2(np.fft.rfft2(w) * amp, s=(n, n))
    out -= out.min()
    return out / max(out.max(), 1e-12)


def _mix(a, b, t):
    t = t[..., None] if np.ndim(t) == 2 else t
    return a * (1 - t) + b * t


def _rgb(c):
    return np.asarray(c, dtype=np.float64).reshape(1, 1, 3)


def _grid(n=TILE):
    y, x = np.mgrid[0:n, 0:n].astype(np.float64)
    return (x + 0.5) / n, (y + 0.5) / n


def _finish(img):
    return np.clip(img, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------- ground
@material("grass", 12.8, 12.8)
def _grass(rng):
    n1, n2, n3 = periodic_noise(rng, beta=2.6), periodic_noise(rng, beta=1.2), periodic_noise(rng, beta=0.4)
    base = _mix(_rgb([70, 105, 45]), _rgb([120, 140, 70]), n1)
    img = base * (0.8 + 0.35 * n2[..., None]) + 25 * (n3[..., None] - 0.5)
    return _finish(img)


@material("asphalt", 12.8, 12.8)
def _asphalt(rng):
    n1, n2 = periodic_noise(rng, beta=2.2), periodic_noise(rng, beta=0.3)
    g = 70 + 30 * n1 + 30 * (n2 - 0.5)
    img = np.repeat(g[..., None], 3, axis=2) * _rgb([1.0, 1.0, 1.04])
    cracks = periodic_noise(rng, beta=3.0)
    img[np.abs(cracks - 0.5) < 0.006] *= 0.6
    return _finish(img)


@material("road", 12.0, 1.0)
def _road(rng):
    """Along u (12 m: a 6 m dash and a 6 m gap); across v the whole road width."""
    img = _asphalt(rng).astype(np.float64)
    u, v = _grid()
    edge = (np.abs(v - 0.06) < 0.012) | (np.abs(v - 0.94) < 0.012)
    dash = (np.abs(v - 0.5) < 0.01) & (u < 0.5)
    wear = periodic_noise(rng, beta=1.0)[..., None]
    paint = _rgb([225, 225, 215]) * (0.85 + 0.15 * wear)
    img = np.where((edge | dash)[..., None], paint, img)
    return _finish(img)


@material("pavement", 6.4, 6.4)
def _pavement(rng):
    u, v = _grid()
    n = periodic_noise(rng, beta=1.5)
    tone = periodic_noise(rng, beta=0.2)
    img = _rgb([175, 168, 158]) * (0.85 + 0.25 * n[..., None]) + 18 * (tone[..., None] - 0.5)
    joints = (np.abs(((u * 12.8) % 1.0) - 0.5) > 0.46) | (np.abs(((v * 12.8) % 1.0) - 0.5) > 0.46)
    img[joints] *= 0.72
    return _finish(img)


@material("concrete", 12.8, 12.8)
def _concrete(rng):
    u, v = _grid()
    n1, n2, n3 = periodic_noise(rng, beta=2.8), periodic_noise(rng, beta=1.0), periodic_noise(rng, beta=0.2)
    img = _rgb([182, 180, 172]) * (0.75 + 0.3 * n1[..., None]) * (0.9 + 0.15 * n2[..., None])
    img += 20 * (n3[..., None] - 0.5)
    joints = (np.abs(((u * 2.5) % 1.0) - 0.5) > 0.49) | (np.abs(((v * 2.5) % 1.0) - 0.5) > 0.49)
    img[joints] *= 0.65
    return _finish(img)


@material("soil", 12.8, 12.8)
def _soil(rng):
    n1, n2 = periodic_noise(rng, beta=2.4), periodic_noise(rng, beta=0.6)
    img = _mix(_rgb([120, 92, 62]), _rgb([160, 130, 90]), n1) + 30 * (n2[..., None] - 0.5)
    return _finish(img)


def _field(rng, c0, c1, period):
    u, v = _grid()
    n1, n2 = periodic_noise(rng, beta=2.5), periodic_noise(rng, beta=0.5)
    rows = 0.5 + 0.5 * np.cos(2 * np.pi * v * period)
    img = _mix(_rgb(c0), _rgb(c1), 0.6 * rows + 0.4 * n1) + 28 * (n2[..., None] - 0.5)
    return _finish(img)


@material("field_green", 12.8, 12.8)
def _field_green(rng):
    return _field(rng, [60, 95, 40], [125, 150, 70], 16)


@material("field_yellow", 12.8, 12.8)
def _field_yellow(rng):
    return _field(rng, [150, 130, 70], [205, 185, 110], 20)


@material("field_brown", 12.8, 12.8)
def _field_brown(rng):
    return _field(rng, [105, 80, 50], [150, 125, 80], 12)


@material("forest_floor", 12.8, 12.8)
def _forest_floor(rng):
    n1, n2 = periodic_noise(rng, beta=2.0), periodic_noise(rng, beta=0.5)
    img = _mix(_rgb([45, 60, 30]), _rgb([95, 85, 50]), n1) + 30 * (n2[..., None] - 0.5)
    return _finish(img)


def _crown(rng, c0, c1):
    n1, n2, n3 = periodic_noise(rng, beta=1.8), periodic_noise(rng, beta=0.8), periodic_noise(rng, beta=0.2)
    clumps = np.clip((n2 - 0.35) * 3.0, 0, 1)
    img = _mix(_rgb(c0), _rgb(c1), 0.5 * n1 + 0.5 * clumps) * (0.75 + 0.4 * n3[..., None])
    return _finish(img)


@material("crown_a", 6.4, 6.4)
def _crown_a(rng):
    return _crown(rng, [25, 55, 20], [85, 130, 50])


@material("crown_b", 6.4, 6.4)
def _crown_b(rng):
    return _crown(rng, [40, 60, 30], [120, 140, 60])


@material("bark", 2.0, 4.0)
def _bark(rng):
    n = periodic_noise(rng, beta=1.2)
    return _finish(_rgb([85, 65, 45]) * (0.7 + 0.5 * n[..., None]))


# ---------------------------------------------------------------------------------------- façades
def _facade(rng, wall, glass, frame, n_win, win_w, win_h, sill, storeys=4):
    """4 storeys (12 m) x n_win windows per 12 m; v grows downwards, the bottom row is the ground floor."""
    u, v = _grid()
    n1, n2 = periodic_noise(rng, beta=2.2), periodic_noise(rng, beta=0.5)
    img = _rgb(wall) * (0.82 + 0.3 * n1[..., None]) + 16 * (n2[..., None] - 0.5)
    fu = (u * n_win) % 1.0
    fv = (v * storeys) % 1.0           # 0 at the top of a storey
    win = (np.abs(fu - 0.5) < win_w / 2) & (fv > 1 - sill - win_h) & (fv < 1 - sill)
    rim = (np.abs(fu - 0.5) < win_w / 2 + 0.03) & (fv > 1 - sill - win_h - 0.03) & (fv < 1 - sill + 0.03)
    gl = periodic_noise(rng, beta=1.0)
    cell = (np.floor(u * n_win) * 7 + np.floor(v * storeys) * 3) % 5 / 5.0   # per-window variation
    glass_col = _rgb(glass) * (0.7 + 0.35 * gl[..., None] + 0.25 * cell[..., None])
    img = np.where(rim[..., None], _rgb(frame), img)
    img = np.where(win[..., None], glass_col, img)
    ledge = np.abs(fv - 0.0) < 0.02
    img[ledge] *= 0.7
    return _finish(img)


@material("facade_plaster", 12.0, 12.0)
def _facade_plaster(rng):
    return _facade(rng, [215, 200, 175], [60, 75, 95], [240, 240, 235], 4, 0.42, 0.45, 0.22)


@material("facade_brick", 12.0, 12.0)
def _facade_brick(rng):
    img = _facade(rng, [150, 80, 60], [50, 60, 75], [220, 215, 205], 5, 0.45, 0.5, 0.2).astype(np.float64)
    u, v = _grid()
    mortar = (((v * 160) % 1.0) < 0.18)
    img[mortar & (img[..., 0] > 110) & (img[..., 2] < 110)] *= 0.8
    return _finish(img)


@material("facade_office", 12.0, 12.0)
def _facade_office(rng):
    return _facade(rng, [120, 130, 140], [45, 70, 90], [80, 85, 90], 6, 0.8, 0.7, 0.12)


@material("facade_tiles", 12.0, 12.0)
def _facade_tiles(rng):
    return _facade(rng, [225, 225, 220], [70, 90, 110], [170, 170, 170], 4, 0.5, 0.5, 0.22)


@material("facade_industrial", 12.0, 12.0)
def _facade_industrial(rng):
    u, v = _grid()
    n = periodic_noise(rng, beta=1.6)
    ribs = 0.5 + 0.5 * np.cos(2 * np.pi * u * 48)
    img = _rgb([170, 175, 180]) * (0.8 + 0.12 * ribs[..., None] + 0.2 * n[..., None])
    band = (np.abs(v - 0.35) < 0.05)
    img[band] = img[band] * 0.5 + np.array([40, 60, 80]) * 0.5
    return _finish(img)


# ---------------------------------------------------------------------------------------- roofs
def _tiles(rng, c0, c1):
    u, v = _grid()
    n1, n2 = periodic_noise(rng, beta=2.0), periodic_noise(rng, beta=0.4)
    row = (v * 24) % 1.0
    col = (u * 32 + 0.5 * (np.floor(v * 24) % 2)) % 1.0
    shade = 0.7 + 0.3 * row + 0.1 * (np.abs(col - 0.5) < 0.45)
    img = _mix(_rgb(c0), _rgb(c1), n1) * shade[..., None] + 22 * (n2[..., None] - 0.5)
    return _finish(img)


@material("roof_red", 6.4, 6.4)
def _roof_red(rng):
    return _tiles(rng, [130, 50, 35], [185, 85, 55])


@material("roof_grey", 6.4, 6.4)
def _roof_grey(rng):
    return _tiles(rng, [70, 72, 78], [125, 128, 135])


@material("roof_flat", 12.8, 12.8)
def _roof_flat(rng):
    n1, n2, n3 = periodic_noise(rng, beta=2.6), periodic_noise(rng, beta=1.0), periodic_noise(rng, beta=0.1)
    img = _rgb([165, 162, 155]) * (0.7 + 0.35 * n1[..., None]) * (0.9 + 0.15 * n2[..., None])
    img += 30 * (n3[..., None] - 0.5)
    return _finish(img)


@material("roof_metal", 12.8, 12.8)
def _roof_metal(rng):
    u, v = _grid()
    n = periodic_noise(rng, beta=2.0)
    fine = periodic_noise(rng, beta=0.3)
    ribs = 0.5 + 0.5 * np.cos(2 * np.pi * u * 48)
    seams = ((v * 4) % 1.0) < 0.02
    img = _rgb([150, 160, 175]) * (0.75 + 0.2 * ribs[..., None] + 0.2 * n[..., None]) + 14 * (fine[..., None] - 0.5)
    img[seams] *= 0.7
    return _finish(img)


@material("metal", 3.2, 3.2)
def _metal(rng):
    n, f = periodic_noise(rng, beta=1.5), periodic_noise(rng, beta=0.2)
    return _finish(_rgb([140, 142, 145]) * (0.7 + 0.4 * n[..., None]) + 20 * (f[..., None] - 0.5))


@material("car_paint", 4.8, 1.8)
def _car(rng):
    u, v = _grid()
    img = np.full((TILE, TILE, 3), 200.0)
    glass = ((u > 0.28) & (u < 0.42)) | ((u > 0.7) & (u < 0.8))
    img[glass & (v > 0.12) & (v < 0.88)] = [40, 45, 55]
    n = periodic_noise(rng, beta=1.0)
    return _finish(img * (0.85 + 0.25 * n[..., None]))


def _road_markings():
    """Where the road material paints its lines (the geometry of :func:`_road`): a texel mask."""
    u, v = _grid()
    edge = (np.abs(v - 0.06) < 0.012) | (np.abs(v - 0.94) < 0.012)
    dash = (np.abs(v - 0.5) < 0.01) & (u < 0.5)
    return edge | dash


def build_atlas(seed: int, cols: int = 6):
    """(atlas RGB, {name: material index}, materials table (K, 6) for the Scene, label atlas: the class of
    each texel where a material paints one of its own, 0 elsewhere)."""
    from .labels import class_id
    names = list(MATERIALS)
    rows = (len(names) + cols - 1) // cols
    atlas = np.zeros((rows * TILE, cols * TILE, 3), np.uint8)
    labels = np.zeros(atlas.shape[:2], np.uint8)
    table = []
    index = {}
    for k, nm in enumerate(names):
        rng = np.random.default_rng([seed, k, 77])
        r, c = divmod(k, cols)
        atlas[r * TILE:(r + 1) * TILE, c * TILE:(c + 1) * TILE] = _GENERATORS[nm](rng)
        noise = 0 if nm in ("car_paint", "road") else 18
        table.append([c * TILE, r * TILE, TILE, TILE, noise, 1])
        index[nm] = k
        if nm == "road":
            labels[r * TILE:(r + 1) * TILE, c * TILE:(c + 1) * TILE][_road_markings()] = class_id("road marking")
    return atlas, index, np.array(table, np.int32), labels
