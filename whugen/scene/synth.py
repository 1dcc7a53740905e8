"""The built-in WHU-like town: a procedural, textured, georeferenced city mesh, deterministic by seed.

The town is laid out as 3 x 2 named regions with the paper's six kinds of area (Liu & Ji 2020):

  ===========  =====================  =====================  =====================
  north row    4 dense centre A       5 dense centre B       6 mountains, fields
               (perimeter blocks,     (old town: small       and forest
               stepped towers)        lots, tile roofs)
  south row    1 flat suburb with     2 trees, roads,        3 residential mix of
               large low factories    buildings, open space  low and high buildings
  ===========  =====================  =====================  =====================

Main roads (16 m) run along the internal region borders; each town region has its own street grid.
Ground cells are 2 m; buildings have storeyed façades and flat (parapets, roof furniture), gabled or
hipped roofs; trees are lumpy crowns on trunks; cars stand on the roads.

The default look is "aerial" (:data:`LOOKS`): varied materials, crowns of several shapes and sizes, and
hip roofs textured along their own slopes; recipes and `whugen render` light it with a default sun. "flat"
is the town as it was before (repeating materials, one crown shape, unlit).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..settings import Int, Num, OneOf, check_fields, setting
from .core import Scene, TiledStoreWriter, merge_scenes
from .labels import class_id, instance_id
from .textures import MATERIALS, build_atlas

REGION_KINDS = {
    1: "flat suburb with large low factory buildings",
    2: "trees, roads, buildings and open space",
    3: "residential mix of low and high buildings",
    4: "dense town centre with complex roofs (variant A)",
    5: "dense town centre with complex roofs (variant B)",
    6: "mountainous area of fields and forest",
}
PAPER_SPLIT = {"train": [1, 4, 5, 6], "test": [2, 3]}


#: the town's sides may be chosen in this range (metres): the WHU-sized town is 6.7 x 2.2 km
TOWN_SIZE_RANGE_M = (120.0, 50_000.0)
MATERIAL_MODES = ("repeating", "varied")
LOOKS = ("aerial", "flat")


@dataclass
class SynthConfig:
    size_x_m: float = setting(800.0, Num(*TOWN_SIZE_RANGE_M, unit="m"), "the town's side along X")
    size_y_m: float = setting(800.0, Num(*TOWN_SIZE_RANGE_M, unit="m"), "the town's side along Y")
    seed: int = setting(0, Int(), "the seed")
    cell_m: float = 2.0
    crs: str = "EPSG:32648"
    origin: tuple[float, float, float] = (450000.0, 3075000.0, 600.0)
    tree_density: float = setting(1.0, Num(0.0, 10.0), "tree density")
    #: 1.0 = full detail; smaller values thin out buildings, trees and cars (for quick tests)
    detail: float = setting(1.0, Num(0.05, 1.0), "detail")
    #: "aerial" (the default): what an aerial photograph shows: varied materials, crowns of several shapes
    #: and sizes (round, conical, spreading), hip roofs textured along their own slopes, and (in the
    #: recipes and `whugen render`) a sun with cast shadows; "flat": the town before the aerial look
    #: (repeating materials, one crown shape: the images the first bundled RED-Net was trained on)
    look: str = setting("aerial", OneOf(*LOOKS), "the look")
    #: "repeating": every material tile laid out on one grid; "varied": each patch of ground (6 m) and each
    #: building's walls and roof take the tile turned and shifted at random, so no texture window repeats
    #: within a matcher's search distances (see docs/scene.md); None: the look's ("varied" for aerial)
    materials: str | None = setting(None, OneOf(*MATERIAL_MODES), "the materials")

    def __post_init__(self):
        if self.materials is None:
            self.materials = "repeating" if self.look == "flat" else "varied"


def _tint(rng, lum, hue):
    """A face tint around 128 (= unchanged): a brightness change of up to +-lum and a hue shift of +-hue."""
    return np.clip(128 + rng.integers(-lum, lum + 1) + rng.integers(-hue, hue + 1, 3), 40, 230).astype(np.uint8)


def _snap(x, step=4.0):
    return float(np.round(x / step) * step)


# ============================================================================ mesh building
#: "varied" materials: ground patches of this many cells a side share one turn and shift of their tile
VARY_PATCH = 3
#: the ground materials whose tiles may be turned and shifted (no direction of their own)
VARIED_GROUND = ("grass", "asphalt", "pavement", "concrete", "soil", "forest_floor")
#: the values of SynthConfig.materials
#: the values of SynthConfig.look
#: the crown shapes of the aerial look: (share, crown radius range m, height over radius range, trunk
#: height range m, how the radius follows the height: 0 an ellipsoid, 1 a cone)
CROWN_KINDS = {"round": (0.5, (2.0, 5.5), (0.75, 1.2), (1.5, 4.0), 0.0),
               "conifer": (0.25, (1.3, 2.8), (2.0, 3.2), (0.8, 2.0), 1.0),
               "spreading": (0.25, (3.5, 7.0), (0.45, 0.65), (2.5, 4.5), 0.0)}

#: the class of the ground materials (everything the town builds outside an object)
GROUND_CLASS = {"grass": "low vegetation", "forest_floor": "low vegetation", "asphalt": "road", "road": "road",
                "pavement": "pavement", "concrete": "ground", "soil": "ground", "field_green": "field",
                "field_yellow": "field", "field_brown": "field"}


class MeshBuilder:
    """Geometry, materials, tints, and each face's class and instance id. Faces take the class of the
    object being built (``obj``: "building", "tree" or "car" with its id) or, outside one, their ground
    material's class; a building's facade and roof materials give facade and roof."""

    def __init__(self, mat_index):
        self.mi = mat_index
        self.names = {i: n for n, i in mat_index.items()}
        self.V, self.UV, self.F, self.M, self.T, self.C, self.I = [], [], [], [], [], [], []
        self.nv = 0
        self.obj = (None, 0)
        ground = np.zeros(max(mat_index.values()) + 1, np.uint8)
        for name, k in mat_index.items():
            ground[k] = class_id(GROUND_CLASS.get(name, "unknown"))
        self.ground_class = ground

    def _class(self, m, cls):
        kind, _ = self.obj
        if cls is not None:
            return np.broadcast_to(np.uint8(class_id(cls)), m.shape)
        if kind == "building":
            names = [self.names[int(x)] for x in np.unique(m)]
            if len(names) == 1:
                c = "building roof" if names[0].startswith("roof") else "facade"
                return np.broadcast_to(np.uint8(class_id(c)), m.shape)
        if kind == "tree":
            return np.broadcast_to(np.uint8(class_id("tree")), m.shape)
        if kind == "car":
            return np.broadcast_to(np.uint8(class_id("car")), m.shape)
        return self.ground_class[m]

    def add(self, verts, uvs, faces, mat, tint, cls=None, inst=None):
        """Add faces; ``cls`` overrides the class (a name), ``inst`` the instance ids (one, or one a face)."""
        verts = np.asarray(verts, np.float64).reshape(-1, 3)
        faces = np.asarray(faces, np.int64).reshape(-1, 3)
        self.V.append(verts)
        self.UV.append(np.asarray(uvs, np.float64).reshape(-1, 2))
        self.F.append(faces + self.nv)
        m = self.mi[mat] if isinstance(mat, str) else mat
        m = np.broadcast_to(np.asarray(m, np.int32), (len(faces),))
        self.M.append(m)
        self.T.append(np.broadcast_to(np.asarray(tint, np.uint8).reshape(-1, 3), (len(faces), 3)))
        self.C.append(self._class(m, cls))
        self.I.append(np.broadcast_to(np.asarray(self.obj[1] if inst is None else inst, np.uint32), (len(faces),)))
        self.nv += len(verts)

    def quad(self, p, uv, mat, tint, cls=None):
        self.add(p, uv, [[0, 1, 2], [0, 2, 3]], mat, tint, cls)

    def tri(self, p, uv, mat, tint, cls=None):
        self.add(p, uv, [[0, 1, 2]], mat, tint, cls)

    def arrays(self):
        return (np.concatenate(self.V).astype(np.float32), np.concatenate(self.F).astype(np.int32),
                np.concatenate(self.UV).astype(np.float32), np.concatenate(self.M).astype(np.int32),
                np.concatenate(self.T).astype(np.uint8), np.concatenate(self.C).astype(np.uint8),
                np.concatenate(self.I).astype(np.uint32))


def _uv_scale(mat):
    su, sv = MATERIALS[mat]
    return su, sv


# ============================================================================ the town
class TownBuilder:
    def __init__(self, cfg: SynthConfig):
        self.cfg = cfg
        self.rng = np.random.default_rng([cfg.seed, 1])
        #: draws for "varied" materials only, so the repeating town stays as it was
        self.vrng = np.random.default_rng([cfg.seed, 9]) if cfg.materials == "varied" else None
        self.trng = None
        self.atlas, self.mi, self.materials, self.label_atlas = build_atlas(cfg.seed)
        self.mb = None
        self.footprints = []
        sx, sy = _snap(cfg.size_x_m), _snap(cfg.size_y_m)
        self.x0, self.x1, self.y0, self.y1 = -sx / 2, sx / 2, -sy / 2, sy / 2
        self.xe = [self.x0, _snap(self.x0 + sx / 3), _snap(self.x0 + 2 * sx / 3), self.x1]
        self.ye = [self.y0, _snap(0.0), self.y1]
        tr = np.random.default_rng([cfg.seed, 2])
        self._waves = [(tr.uniform(0, 2 * np.pi), tr.uniform(0, 2 * np.pi), tr.uniform(250, 600), a)
                       for a in (1.8, 1.2, 0.8)]
        self._hills = [(tr.uniform(0, 2 * np.pi), tr.uniform(0, 2 * np.pi), tr.uniform(90, 260), a)
                       for a in (22.0, 14.0, 9.0, 5.0)]
        self.regions = {}
        for row in range(2):
            for col in range(3):
                rid = row * 3 + col + 1
                self.regions[rid] = (self.xe[col], self.ye[row], self.xe[col + 1], self.ye[row + 1])

    # ------------------------------------------------------------------ terrain
    def _mountain_mask(self, x, y):
        rx0, ry0, rx1, ry1 = self.regions[6]
        d = np.minimum(x - rx0, y - ry0)          # distance into the region from its W and S borders
        t = np.clip((d - 12.0) / 90.0, 0.0, 1.0)
        return t * t * (3 - 2 * t)

    def height(self, x, y):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        h = np.zeros(np.broadcast(x, y).shape)
        for ang, ph, lam, amp in self._waves:
            h += amp * np.sin((x * np.cos(ang) + y * np.sin(ang)) * 2 * np.pi / lam + ph)
        hill = np.zeros_like(h)
        for ang, ph, lam, amp in self._hills:
            hill += amp * (1 + np.sin((x * np.cos(ang) + y * np.sin(ang)) * 2 * np.pi / lam + ph))
        return h + self._mountain_mask(x, y) * hill

    # ------------------------------------------------------------------ roads
    def _region_cuts(self, rid):
        """Street centre lines (centre, width) across x and y of a town region, borders included."""
        kind_spacing = {1: (130, 12), 2: (140, 8), 3: (72, 8), 4: (64, 12), 5: (44, 8)}
        rx0, ry0, rx1, ry1 = self.regions[rid]
        cuts = []
        for lo, hi, scene_lo, scene_hi in ((rx0, rx1, self.x0, self.x1), (ry0, ry1, self.y0, self.y1)):
            edge_lo = (lo, 0.0) if lo == scene_lo else (lo, 16.0)
            edge_hi = (hi, 0.0) if hi == scene_hi else (hi, 16.0)
            if rid == 6:
                cuts.append([edge_lo, edge_hi])
                continue
            spacing, width = kind_spacing[rid]
            n = max(0, int(round((hi - lo) / spacing)) - 1)
            inner = [(_snap(lo + (k + 1) * (hi - lo) / (n + 1) + self.rng.uniform(-6, 6)), float(width))
                     for k in range(n)]
            cuts.append([edge_lo] + inner + [edge_hi])
        return cuts

    def layout_roads(self):
        self.roads = []     # (x0, y0, x1, y1, axis, centre, width)
        self.cuts = {}
        for rid in range(1, 7):
            self.cuts[rid] = self._region_cuts(rid)
        self.road_region = []
        for rid, (xc, yc) in self.cuts.items():
            rx0, ry0, rx1, ry1 = self.regions[rid]
            for c, w in xc:
                if w > 0:
                    self.roads.append((c - w / 2, ry0, c + w / 2, ry1, "y", c, w))
                    self.road_region.append(rid)
            for c, w in yc:
                if w > 0:
                    self.roads.append((rx0, c - w / 2, rx1, c + w / 2, "x", c, w))
                    self.road_region.append(rid)

    def blocks(self, rid, sidewalk):
        xc, yc = self.cuts[rid]
        out = []
        for (a, wa), (b, wb) in zip(xc[:-1], xc[1:]):
            for (c, wc), (d, wd) in zip(yc[:-1], yc[1:]):
                bx0 = a + wa / 2 + (sidewalk if wa else 0)
                bx1 = b - wb / 2 - (sidewalk if wb else 0)
                by0 = c + wc / 2 + (sidewalk if wc else 0)
                by1 = d - wd / 2 - (sidewalk if wd else 0)
                if bx1 - bx0 > 10 and by1 - by0 > 10:
                    out.append((bx0, by0, bx1, by1))
        return out

    # ------------------------------------------------------------------ ground
    def build_ground(self):
        cm = self.cfg.cell_m
        nx = int(round((self.x1 - self.x0) / cm))
        ny = int(round((self.y1 - self.y0) / cm))
        self.gx = self.x0 + np.arange(nx + 1) * cm
        self.gy = self.y0 + np.arange(ny + 1) * cm
        self.gh = self.height(self.gx[None, :], self.gy[:, None])     # (ny+1, nx+1)
        cx = self.x0 + (np.arange(nx) + 0.5) * cm
        cy = self.y0 + (np.arange(ny) + 0.5) * cm
        CX, CY = np.meshgrid(cx, cy)
        mat = np.full((ny, nx), self.mi["grass"], np.int32)
        # uv = (a x + b y + c, d x + e y + g) per cell
        coef = np.zeros((ny, nx, 6))
        coef[..., 0] = 1 / 12.8
        coef[..., 4] = -1 / 12.8
        tint = np.full((ny, nx, 3), 128, np.uint8)
        rng = self.rng = np.random.default_rng([self.cfg.seed, 3])

        def cells(x0, y0, x1, y1):
            i0 = max(0, int(np.ceil((x0 - self.x0) / cm - 0.5)))
            i1 = min(nx, int(np.ceil((x1 - self.x0) / cm - 0.5)))
            j0 = max(0, int(np.ceil((y0 - self.y0) / cm - 0.5)))
            j1 = min(ny, int(np.ceil((y1 - self.y0) / cm - 0.5)))
            return slice(j0, j1), slice(i0, i1)

        def paint(box, name, angle=0.0, tint_rgb=None):
            sl = cells(*box)
            su, sv = _uv_scale(name)
            ca, sa = math.cos(angle), math.sin(angle)
            mat[sl] = self.mi[name]
            coef[sl] = [ca / su, sa / su, 0.0, sa / sv, -ca / sv, 0.0]
            if tint_rgb is not None:
                tint[sl] = tint_rgb

        def jitter_tint(spread=14):
            return _tint(rng, spread, 4)

        # region base grounds
        base = {1: "concrete", 2: "grass", 3: "grass", 4: "pavement", 5: "pavement", 6: "grass"}
        for rid, box in self.regions.items():
            paint(box, base[rid])
        # blocks: per-block ground
        self.block_list = {}
        for rid in range(1, 6):
            sw = {1: 2.0, 2: 2.0, 3: 4.0, 4: 4.0, 5: 2.0}[rid]
            bl = self.blocks(rid, sw)
            self.block_list[rid] = bl
            for b in bl:
                choice = {1: ["concrete", "concrete", "asphalt", "soil"], 2: ["grass", "grass", "grass", "soil"],
                          3: ["grass", "pavement", "grass"], 4: ["concrete", "pavement"],
                          5: ["pavement", "concrete", "soil"]}[rid]
                paint(b, choice[rng.integers(len(choice))], tint_rgb=jitter_tint())
        # region 6: parcels of fields and forest
        self.forest_parcels = []
        rx0, ry0, rx1, ry1 = self.regions[6]
        x = rx0 + 10
        while x < rx1 - 5:
            w = min(rng.uniform(35, 75), rx1 - x)
            y = ry0 + 10
            while y < ry1 - 5:
                h = min(rng.uniform(30, 70), ry1 - y)
                box = (x, y, x + w, y + h)
                hcen = float(self.height(x + w / 2, y + h / 2))
                if hcen > 45 or rng.random() < 0.35:
                    paint(box, "forest_floor", tint_rgb=jitter_tint(10))
                    self.forest_parcels.append(box)
                else:
                    name = ["field_green", "field_yellow", "field_brown", "soil"][rng.integers(4)]
                    paint(box, name, angle=rng.uniform(0, np.pi), tint_rgb=jitter_tint(16))
                y += h
            x += w
        # sidewalks along roads (town regions), then roads on top
        for (x0, y0, x1, y1, axis, c, w) in self.roads:
            pad = 3.0
            if axis == "x":
                paint((x0, y0 - pad, x1, y0), "pavement")
                paint((x0, y1, x1, y1 + pad), "pavement")
            else:
                paint((x0 - pad, y0, x0, y1), "pavement")
                paint((x1, y0, x1 + pad, y1), "pavement")
        road_axis = np.zeros((ny, nx), np.int8)
        for (x0, y0, x1, y1, axis, c, w) in self.roads:
            sl = cells(x0, y0, x1, y1)
            mat[sl] = self.mi["road"]
            road_axis[sl] |= 1 if axis == "x" else 2
            if axis == "x":   # u along x (12 m dashes), v across: 0 at the road's north edge
                coef[sl] = [1 / 12.0, 0.0, 0.0, 0.0, -1.0 / w, (c + w / 2) / w]
            else:
                coef[sl] = [0.0, 1 / 12.0, 0.0, 1.0 / w, 0.0, -(c - w / 2) / w]
            tint[sl] = 128
        inter = road_axis == 3
        mat[inter] = self.mi["asphalt"]
        coef[inter] = [1 / 12.8, 0, 0, 0, -1 / 12.8, 0]
        if self.vrng is not None:
            self._vary_ground(mat, coef)
        self.road_axis = road_axis
        self.g_mat, self.g_coef, self.g_tint = mat, coef, tint

    def _vary_ground(self, mat, coef):
        """"varied" materials: each patch of VARY_PATCH x VARY_PATCH cells of an isotropic ground material
        takes its tile turned by a random quarter turn and shifted by a random fraction of it (road
        markings and field rows keep their layout)."""
        ny, nx = mat.shape
        pj, pi = -(-ny // VARY_PATCH), -(-nx // VARY_PATCH)
        turn = self.vrng.integers(0, 4, (pj, pi))
        shift = self.vrng.random((pj, pi, 2))
        J, I = np.indices((ny, nx))
        k = turn[J // VARY_PATCH, I // VARY_PATCH]
        u, v = coef[..., 0:3], coef[..., 3:6]
        # (u, v) turned by k quarter turns: (u, v), (-v, u), (-u, -v), (v, -u); then shifted
        cu = np.stack([u, -v, -u, v])[k, J, I]
        cv = np.stack([v, u, -v, -u])[k, J, I]
        cu[..., 2] += shift[J // VARY_PATCH, I // VARY_PATCH, 0]
        cv[..., 2] += shift[J // VARY_PATCH, I // VARY_PATCH, 1]
        ok = np.isin(mat, [self.mi[m] for m in VARIED_GROUND])
        coef[ok] = np.concatenate([cu, cv], axis=-1)[ok]

    def hidden_cells(self, i0, i1, j0, j1):
        """Cells [j0:j1, i0:i1] whose four corners lie inside a building footprint: walls reach below the
        terrain all round, so no camera outside the building can see them."""
        hidden = np.zeros((j1 - j0, i1 - i0), bool)
        for fp in self.footprints:
            lo, hi = fp.min(0), fp.max(0)
            a0 = max(i0, int(np.floor((lo[0] - self.x0) / self.cfg.cell_m)))
            a1 = min(i1, int(np.ceil((hi[0] - self.x0) / self.cfg.cell_m)))
            b0 = max(j0, int(np.floor((lo[1] - self.y0) / self.cfg.cell_m)))
            b1 = min(j1, int(np.ceil((hi[1] - self.y0) / self.cfg.cell_m)))
            if a1 <= a0 or b1 <= b0:
                continue
            gx, gy = np.meshgrid(self.gx[a0:a1 + 1], self.gy[b0:b1 + 1])
            inside = np.ones(gx.shape, bool)
            for k in range(4):      # the footprint is convex and counter-clockwise
                (x1_, y1_), (x2_, y2_) = fp[k], fp[(k + 1) % 4]
                inside &= (x2_ - x1_) * (gy - y1_) - (y2_ - y1_) * (gx - x1_) > 0
            cell_in = inside[:-1, :-1] & inside[:-1, 1:] & inside[1:, :-1] & inside[1:, 1:]
            hidden[b0 - j0:b1 - j0, a0 - i0:a1 - i0] |= cell_in
        return hidden

    def ground_cells(self, i0, i1, j0, j1, keep=None):
        """Add the ground cells [j0:j1, i0:i1] (4 vertices each: materials and uvs differ between cells),
        those where ``keep`` (a mask of that shape) is true."""
        mat = self.g_mat[j0:j1, i0:i1]
        coef = self.g_coef[j0:j1, i0:i1]
        tint = self.g_tint[j0:j1, i0:i1]
        ny, nx = mat.shape
        if nx == 0 or ny == 0:
            return
        J, I = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1), indexing="ij")
        corners = [(0, 0), (1, 0), (1, 1), (0, 1)]   # (di, dj) counter-clockwise seen from above
        V = np.empty((ny, nx, 4, 3))
        for k, (di, dj) in enumerate(corners):
            V[:, :, k, 0] = self.gx[I + di]
            V[:, :, k, 1] = self.gy[J + dj]
            V[:, :, k, 2] = self.gh[J + dj, I + di]
        UV = np.empty((ny, nx, 4, 2))
        for k in range(4):
            xx, yy = V[:, :, k, 0], V[:, :, k, 1]
            UV[:, :, k, 0] = coef[..., 0] * xx + coef[..., 1] * yy + coef[..., 2]
            UV[:, :, k, 1] = coef[..., 3] * xx + coef[..., 4] * yy + coef[..., 5]
        sel = np.ones(ny * nx, bool) if keep is None else keep.ravel()
        n = int(sel.sum())
        base_idx = (np.arange(n) * 4)[:, None]
        faces = np.concatenate([base_idx + [0, 1, 2], base_idx + [0, 2, 3]], axis=1).reshape(-1, 3)
        self.mb.add(V.reshape(-1, 4, 3)[sel].reshape(-1, 3), UV.reshape(-1, 4, 2)[sel].reshape(-1, 2), faces,
                    np.repeat(mat.ravel()[sel], 2), np.repeat(tint.reshape(-1, 3)[sel], 2, axis=0))

    # ------------------------------------------------------------------ buildings
    def _place(self, pts_xy, cx, cy, ang):
        ca, sa = math.cos(ang), math.sin(ang)
        p = np.asarray(pts_xy, np.float64)
        x = cx + ca * p[..., 0] - sa * p[..., 1]
        y = cy + sa * p[..., 0] + ca * p[..., 1]
        return x, y

    def building(self, cx, cy, sx, sy, height, roof="flat", facade="facade_plaster", roof_mat="roof_flat",
                 ang=0.0, parapet=0.0, furniture=0, pitch=0.5, base_z=None, tint=None):
        """A box building centred at (cx, cy), size (sx, sy) in its own axes rotated by ``ang``; one instance
        with its parapets and roof furniture."""
        outer = self.mb.obj
        if outer[0] != "building":
            self.mb.obj = ("building", self._next_id("building"))
        try:
            return self._building(cx, cy, sx, sy, height, roof, facade, roof_mat, ang, parapet, furniture, pitch,
                                  base_z, tint)
        finally:
            self.mb.obj = outer

    def _next_id(self, kind):
        self.counts[kind] = self.counts.get(kind, 0) + 1
        return instance_id(self.region, self.counts[kind])

    def _building(self, cx, cy, sx, sy, height, roof, facade, roof_mat, ang, parapet, furniture, pitch, base_z,
                  tint):
        rng = self.rng
        mb = self.mb
        tint = tint if tint is not None else _tint(rng, 22, 5)
        hx, hy = sx / 2, sy / 2
        loc = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        X, Y = self._place(loc, cx, cy, ang)
        hg = self.height(X, Y)
        z_ground = float(hg.max()) if base_z is None else base_z
        z_bot = float(hg.min()) - 1.0 if base_z is None else base_z - 0.5
        z_eave = z_ground + height
        if base_z is None:
            self.footprints.append(np.column_stack([X, Y]))
        su, sv = _uv_scale(facade)
        # walls (up to the parapet top); "varied" materials start the facade's tile at a random phase
        z_wall_top = z_eave + parapet
        s = 0.0 if self.vrng is None else float(self.vrng.uniform(0.0, su))
        roof_shift = (0.0, 0.0) if self.vrng is None else tuple(self.vrng.random(2))
        for k in range(4):
            a, b = k, (k + 1) % 4
            L = math.hypot(X[b] - X[a], Y[b] - Y[a])
            p = [[X[a], Y[a], z_bot], [X[b], Y[b], z_bot], [X[b], Y[b], z_wall_top], [X[a], Y[a], z_wall_top]]
            uv = [[s / su, -(z_bot - z_ground) / sv], [(s + L) / su, -(z_bot - z_ground) / sv],
                  [(s + L) / su, -(z_wall_top - z_ground) / sv], [s / su, -(z_wall_top - z_ground) / sv]]
            mb.quad(p, uv, facade, tint)
            s += L
        rtint = _tint(rng, 26, 6)
        if roof == "flat":
            t = min(0.4, hx / 4, hy / 4)
            inner = loc * [(hx - t) / hx, (hy - t) / hy] if parapet > 0 else loc
            IX, IY = self._place(inner, cx, cy, ang)
            ru, rv = _uv_scale(roof_mat)
            p = [[IX[k], IY[k], z_eave] for k in range(4)]
            uv = [[inner[k, 0] / ru + roof_shift[0], -inner[k, 1] / rv + roof_shift[1]] for k in range(4)]
            mb.quad(p, uv, roof_mat, rtint)
            if parapet > 0:
                for k in range(4):
                    a, b = k, (k + 1) % 4
                    L = math.hypot(IX[b] - IX[a], IY[b] - IY[a])
                    mb.quad([[IX[a], IY[a], z_eave], [IX[b], IY[b], z_eave], [IX[b], IY[b], z_wall_top],
                             [IX[a], IY[a], z_wall_top]],
                            [[0, 0], [L / 3.2, 0], [L / 3.2, parapet / 3.2], [0, parapet / 3.2]], "metal", tint,
                            cls="facade")
                    mb.quad([[X[a], Y[a], z_wall_top], [X[b], Y[b], z_wall_top], [IX[b], IY[b], z_wall_top],
                             [IX[a], IY[a], z_wall_top]],
                            [[0, 0], [L / 3.2, 0], [L / 3.2, 0.1], [0, 0.1]], "concrete", tint, cls="building roof")
            for _ in range(furniture):
                fw, fd, fh = rng.uniform(1.2, 4.5), rng.uniform(1.0, 3.5), rng.uniform(0.8, 3.0)
                if fw > sx - 2 * t - 1 or fd > sy - 2 * t - 1:
                    continue
                fx = rng.uniform(-hx + t + fw / 2 + 0.3, hx - t - fw / 2 - 0.3)
                fy = rng.uniform(-hy + t + fd / 2 + 0.3, hy - t - fd / 2 - 0.3)
                wx, wy = self._place(np.array([fx, fy]), cx, cy, ang)
                self.box(float(wx), float(wy), fw, fd, z_eave - 0.2, z_eave + fh, ang,
                         ["metal", "concrete", "roof_metal"][rng.integers(3)])
        elif roof in ("gable", "hip"):
            along_x = sx >= sy
            L2, W2 = (hx, hy) if along_x else (hy, hx)
            rise = pitch * W2
            o = 0.4
            ridge = 0.0 if roof == "gable" else max(0.0, L2 - W2)
            eL = L2 + (o if roof == "gable" else o)
            # local frame: a = along the ridge, b = across
            pts = {
                "s0": (-eL, -W2 - o, z_eave - pitch * o), "s1": (eL, -W2 - o, z_eave - pitch * o),
                "n1": (eL, W2 + o, z_eave - pitch * o), "n0": (-eL, W2 + o, z_eave - pitch * o),
                "r0": (-(eL if roof == "gable" else ridge), 0.0, z_eave + rise),
                "r1": ((eL if roof == "gable" else ridge), 0.0, z_eave + rise),
            }

            def world(key):
                a, b, z = pts[key]
                lx, ly = (a, b) if along_x else (-b, a)
                wx, wy = self._place(np.array([lx, ly]), cx, cy, ang)
                return [float(wx), float(wy), z], (a, b)

            ru, rv = _uv_scale(roof_mat)
            slope = math.hypot(W2 + o, rise + pitch * o)

            def face(keys, vs, across=False):
                """A roof face; u along the ridge (``across``: across it, for a hip end), v up its slope."""
                P, UV = [], []
                for k, vv in zip(keys, vs):
                    w, (a, b) = world(k)
                    P.append(w)
                    UV.append([(b if across else a) / ru + roof_shift[0], vv / rv + roof_shift[1]])
                if len(P) == 4:
                    mb.quad(P, UV, roof_mat, rtint)
                else:
                    mb.tri(P, UV, roof_mat, rtint)

            face(["s0", "s1", "r1", "r0"], [slope, slope, 0, 0])
            face(["n1", "n0", "r0", "r1"], [slope, slope, 0, 0])
            if roof == "hip" and self.cfg.look == "flat":     # the flat look's ends, as they were
                face(["s1", "n1", "r1"], [slope, slope, 0])
                face(["n0", "s0", "r0"], [slope, slope, 0])
            elif roof == "hip":     # each end textured in its own plane: across it, and up its slope
                end_slope = math.hypot(eL - ridge, rise + pitch * o)
                face(["s1", "n1", "r1"], [end_slope, end_slope, 0], across=True)
                face(["n0", "s0", "r0"], [end_slope, end_slope, 0], across=True)
            else:   # gable triangles in the façade material, at the wall planes
                for sgn in (-1, 1):
                    tri_loc = [(sgn * L2, -W2, z_eave), (sgn * L2, W2, z_eave), (sgn * L2, 0.0, z_eave + rise)]
                    P, UV = [], []
                    for a, b, z in tri_loc:
                        lx, ly = (a, b) if along_x else (-b, a)
                        wx, wy = self._place(np.array([lx, ly]), cx, cy, ang)
                        P.append([float(wx), float(wy), z])
                        UV.append([b / su, -(z - z_ground) / sv])
                    mb.tri(P, UV, facade, tint)
        return z_eave

    def box(self, cx, cy, sx, sy, z0, z1, ang, mat, tint=None):
        """A closed box (walls + top) for roof furniture, cars and sheds."""
        tint = tint if tint is not None else _tint(self.rng, 20, 4)
        hx, hy = sx / 2, sy / 2
        loc = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        X, Y = self._place(loc, cx, cy, ang)
        su, sv = _uv_scale(mat)
        in_building = self.mb.obj[0] == "building"
        walls, top = ("facade", "building roof") if in_building else (None, None)
        s = 0.0
        for k in range(4):
            a, b = k, (k + 1) % 4
            L = math.hypot(X[b] - X[a], Y[b] - Y[a])
            self.mb.quad([[X[a], Y[a], z0], [X[b], Y[b], z0], [X[b], Y[b], z1], [X[a], Y[a], z1]],
                         [[s / su, 0], [(s + L) / su, 0], [(s + L) / su, (z1 - z0) / sv], [s / su, (z1 - z0) / sv]],
                         mat, tint, cls=walls)
            s += L
        self.mb.quad([[X[k], Y[k], z1] for k in range(4)],
                     [[(loc[k, 0] + hx) / su, (hy - loc[k, 1]) / sv] for k in range(4)], mat, tint, cls=top)

    # ------------------------------------------------------------------ vegetation and cars
    def trees(self, xy, size_range=(2.5, 5.0), mats=("crown_a", "crown_b")):
        """Lumpy ellipsoid crowns on trunks at the given (N, 2) positions (vectorised)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if len(xy) == 0:
            return
        rng = self.rng
        n = len(xy)
        segs, rings = 8, 5
        th = np.linspace(0, np.pi, rings + 1)                   # polar angle from the top
        ph = np.linspace(0, 2 * np.pi, segs, endpoint=False)
        # template vertices: top pole, rings-1 rings of segs, bottom pole
        ring_pts = [(np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)) for t in th[1:-1] for p in ph]
        tmpl = np.array([(0, 0, 1.0)] + ring_pts + [(0, 0, -1.0)])
        nvt = len(tmpl)
        tf = []
        for s_ in range(segs):
            tf.append([0, 1 + s_, 1 + (s_ + 1) % segs])
        for r in range(rings - 2):
            for s_ in range(segs):
                a = 1 + r * segs + s_
                b = 1 + r * segs + (s_ + 1) % segs
                c = 1 + (r + 1) * segs + s_
                d = 1 + (r + 1) * segs + (s_ + 1) % segs
                tf += [[a, c, d], [a, d, b]]
        last = 1 + (rings - 2) * segs
        for s_ in range(segs):
            tf.append([nvt - 1, last + (s_ + 1) % segs, last + s_])
        tf = np.array(tf)
        r_xy = rng.uniform(*size_range, n)
        r_z = r_xy * rng.uniform(0.7, 1.2, n)
        trunk_h = rng.uniform(1.5, 4.0, n)
        gz = self.height(xy[:, 0], xy[:, 1])
        lump = rng.uniform(0.8, 1.15, (n, nvt))
        cone = np.zeros(n)
        if self.cfg.look == "aerial":       # crowns of several shapes and sizes, from their own draws
            r_xy, r_z, trunk_h, lump, cone = self._crowns(n, nvt)
        V = tmpl[None] * lump[..., None]
        if cone.any():      # a cone narrows to its top: each ring's radius 1.05 - its height share
            up = (tmpl[:, 2] + 1.0) / 2.0
            ring = np.hypot(tmpl[:, 0], tmpl[:, 1])
            to_cone = np.where(ring > 1e-9, (1.05 - up) / np.maximum(ring, 1e-9), 1.0)
            V[..., 0:2] *= np.where(cone[:, None] > 0, to_cone[None], 1.0)[..., None]
        V = V * np.stack([r_xy, r_xy, r_z], 1)[:, None, :]
        V[..., 0] += xy[:, 0:1]
        V[..., 1] += xy[:, 1:2]
        V[..., 2] += (gz + trunk_h + r_z)[:, None]
        ru, rv = _uv_scale(mats[0])
        UV = np.stack([V[..., 0] / ru, -(V[..., 1] + 0.6 * V[..., 2]) / rv], -1)
        F = (tf[None] + (np.arange(n) * nvt)[:, None, None]).reshape(-1, 3)
        which = rng.integers(0, len(mats), n)
        mat = np.repeat(np.array([self.mi[m] for m in mats])[which], len(tf))
        tint = np.clip(128 + rng.integers(-22, 23, (n, 1)) + rng.integers(-10, 11, (n, 3)), 70, 190)
        ids = np.array([self._next_id("tree") for _ in range(n)], np.uint32)
        self.mb.add(V.reshape(-1, 3), UV.reshape(-1, 2), F, mat, np.repeat(tint, len(tf), axis=0), cls="tree",
                    inst=np.repeat(ids, len(tf)))
        # trunks: square prisms, 4 quads each
        r = 0.22
        corners = np.array([[-r, -r], [r, -r], [r, r], [-r, r]])
        P = np.zeros((n, 4, 2, 3))
        for k in range(4):
            P[:, k, :, 0] = xy[:, 0:1] + corners[k, 0]
            P[:, k, :, 1] = xy[:, 1:2] + corners[k, 1]
            P[:, k, 0, 2] = gz - 0.5
            P[:, k, 1, 2] = gz + trunk_h + 0.6 * r_z
        Vt = P.reshape(n, 8, 3)                 # index k*2 + (0 bottom, 1 top)
        ft = []
        for k in range(4):
            a, b = k, (k + 1) % 4
            ft += [[2 * a, 2 * b, 2 * b + 1], [2 * a, 2 * b + 1, 2 * a + 1]]
        ft = np.array(ft)
        Ft = (ft[None] + (np.arange(n) * 8)[:, None, None]).reshape(-1, 3)
        UVt = np.stack([Vt[..., 0] + Vt[..., 1], Vt[..., 2] / 4.0], -1)
        self.mb.add(Vt.reshape(-1, 3), UVt.reshape(-1, 2), Ft, "bark", [128, 128, 128], cls="tree",
                    inst=np.repeat(ids, len(ft)))

    def _crowns(self, n, nvt):
        """The aerial look's crowns: (radius, height, trunk height, lumps, cone flag), each tree's kind drawn
        by CROWN_KINDS' shares, from the region's own tree stream."""
        rng = self.trng
        kinds = list(CROWN_KINDS.values())
        which = rng.choice(len(kinds), n, p=[k[0] for k in kinds])
        r_xy = np.empty(n)
        r_z = np.empty(n)
        trunk_h = np.empty(n)
        cone = np.empty(n)
        for i, (_, rr, hr, tr, cn) in enumerate(kinds):
            sel = which == i
            k = int(sel.sum())
            r_xy[sel] = rng.uniform(*rr, k)
            r_z[sel] = r_xy[sel] * rng.uniform(*hr, k)
            trunk_h[sel] = rng.uniform(*tr, k)
            cone[sel] = cn
        # lumpier crowns than the flat look's
        lump = rng.uniform(0.72, 1.22, (n, nvt))
        return r_xy, r_z, trunk_h, lump, cone

    def car(self, x, y, ang):
        rng = self.rng
        colours = [[235, 235, 235], [40, 40, 45], [170, 30, 30], [30, 60, 150], [150, 150, 155], [200, 190, 160]]
        col = np.array(colours[rng.integers(len(colours))]) * (128 / 200.0)
        tint = np.clip(col + rng.integers(-8, 9, 3), 5, 255).astype(np.uint8)
        z = float(self.height(x, y))
        outer = self.mb.obj
        self.mb.obj = ("car", self._next_id("car"))
        try:
            self.box(x, y, 4.5, 1.8, z - 0.2, z + 1.45, ang, "car_paint", tint)
        finally:
            self.mb.obj = outer

    # ------------------------------------------------------------------ regions
    def _trees_in(self, box, count):
        x0, y0, x1, y1 = box
        if count <= 0 or x1 - x0 < 4 or y1 - y0 < 4:
            return np.zeros((0, 2))
        return np.column_stack([self.rng.uniform(x0 + 2, x1 - 2, count), self.rng.uniform(y0 + 2, y1 - 2, count)])

    def _detail(self, n):
        return int(round(n * self.cfg.detail))

    def region_factories(self, blocks):
        rng = self.rng
        for (x0, y0, x1, y1) in blocks:
            w, h = x1 - x0, y1 - y0
            n = 1 if max(w, h) < 90 else 2
            along_x = w >= h
            for k in range(n):
                if rng.random() > self.cfg.detail:
                    continue
                if along_x:
                    px0, px1, py0, py1 = x0 + k * w / n, x0 + (k + 1) * w / n, y0, y1
                else:
                    px0, px1, py0, py1 = x0, x1, y0 + k * h / n, y0 + (k + 1) * h / n
                pw, ph = px1 - px0, py1 - py0
                sx, sy = pw * rng.uniform(0.55, 0.8), ph * rng.uniform(0.5, 0.75)
                cx = px0 + 6 + sx / 2 + rng.uniform(0, max(0.0, pw - sx - 12))
                cy = py0 + 6 + sy / 2 + rng.uniform(0, max(0.0, ph - sy - 12))
                hgt = rng.uniform(7, 14)
                r = rng.random()
                if r < 0.45:
                    self.building(cx, cy, sx, sy, hgt, "flat", "facade_industrial", "roof_metal",
                                  furniture=self._detail(int(sx * sy / 250)))
                elif r < 0.8:
                    self.building(cx, cy, sx, sy, hgt, "gable", "facade_industrial", "roof_metal", pitch=0.15)
                else:
                    self.building(cx, cy, sx, sy, hgt, "flat", "facade_industrial", "roof_flat", parapet=1.0,
                                  furniture=self._detail(int(sx * sy / 300)))
                # a small office annexe
                ox, oy = cx - sx / 2 + 6, cy + sy / 2 + 5
                if oy + 5 < py1 - 1:
                    self.building(ox, oy, 12, 9, rng.uniform(6, 10), "flat", "facade_office", "roof_flat",
                                  parapet=0.8, furniture=2)
                self.trees(np.column_stack([np.linspace(px0 + 3, px1 - 3, 6), np.full(6, py0 + 2.5)]), (2, 3.5))

    def region_open(self, blocks):
        rng = self.rng
        for (x0, y0, x1, y1) in blocks:
            placed = []
            for _ in range(self._detail(rng.integers(3, 8))):
                for _try in range(20):
                    sx, sy = rng.uniform(16, 40), rng.uniform(12, 30)
                    if x1 - x0 <= sx + 8 or y1 - y0 <= sy + 8:
                        continue
                    cx, cy = rng.uniform(x0 + sx / 2 + 4, x1 - sx / 2 - 4), rng.uniform(y0 + sy / 2 + 4, y1 - sy / 2 - 4)
                    r = max(sx, sy) / 2 * 1.5
                    if all(math.hypot(cx - a, cy - b) > r + rb + 4 for a, b, rb in placed):
                        ang = rng.uniform(-0.5, 0.5)
                        if rng.random() < 0.6:
                            self.building(cx, cy, sx, sy, rng.uniform(10, 26), "flat",
                                          ["facade_office", "facade_tiles"][rng.integers(2)], "roof_flat",
                                          ang=ang, parapet=1.0, furniture=self._detail(4))
                        else:
                            self.building(cx, cy, sx, sy, rng.uniform(8, 16), "hip", "facade_plaster",
                                          ["roof_red", "roof_grey"][rng.integers(2)], ang=ang, pitch=0.45)
                        placed.append((cx, cy, r))
                        break
            # tree clusters away from buildings
            pts = []
            for _ in range(rng.integers(2, 5)):
                c = np.array([rng.uniform(x0 + 8, x1 - 8), rng.uniform(y0 + 8, y1 - 8)])
                k = self._detail(int(rng.integers(8, 30) * self.cfg.tree_density))
                pts.append(c + rng.normal(0, 9, (k, 2)))
            pts = np.concatenate(pts) if pts else np.zeros((0, 2))
            keep = [(x0 + 2 < p[0] < x1 - 2 and y0 + 2 < p[1] < y1 - 2
                     and all(math.hypot(p[0] - a, p[1] - b) > rb + 3 for a, b, rb in placed)) for p in pts]
            self.trees(pts[np.array(keep, bool)] if len(pts) else pts, (2.5, 5.5))

    def region_residential(self, blocks):
        rng = self.rng
        for (x0, y0, x1, y1) in blocks:
            w, h = x1 - x0, y1 - y0
            if rng.random() < 0.3 and w > 30 and h > 30:
                n_t = 1 if min(w, h) < 55 else 2
                for k in range(n_t):
                    sx, sy = rng.uniform(18, 26), rng.uniform(18, 30)
                    sx, sy = min(sx, w / n_t - 6), min(sy, h - 8)
                    cx = x0 + (k + 0.5) * w / n_t
                    cy = (y0 + y1) / 2
                    self.building(cx, cy, sx, sy, rng.uniform(35, 85), "flat",
                                  ["facade_tiles", "facade_office"][rng.integers(2)], "roof_flat", parapet=1.2,
                                  furniture=self._detail(6))
                self.trees(self._trees_in((x0, y0, x1, y1), self._detail(6)), (2, 4))
                continue
            # rows of houses along the long block sides
            along_x = w >= h
            L, D = (w, h) if along_x else (h, w)
            depth = min(rng.uniform(9, 13), D / 2 - 3)
            if depth < 6:
                continue
            for side in (0, 1):
                s = 1.0
                while s < L - 8:
                    lw = rng.uniform(9, 14)
                    if s + lw > L - 1:
                        break
                    if rng.random() < self.cfg.detail:
                        a = s + lw / 2
                        b = 2.0 + depth / 2 if side == 0 else D - 2.0 - depth / 2
                        cx, cy = (x0 + a, y0 + b) if along_x else (x0 + b, y0 + a)
                        bsx, bsy = (lw - 1.2, depth) if along_x else (depth, lw - 1.2)
                        roof = "gable" if rng.random() < 0.6 else "hip"
                        self.building(cx, cy, bsx, bsy, rng.uniform(5.5, 11), roof,
                                      ["facade_plaster", "facade_brick"][rng.integers(2)],
                                      ["roof_red", "roof_grey"][rng.integers(2)], pitch=rng.uniform(0.35, 0.7))
                    s += lw
            mid = (x0 + 2, y0 + depth + 4, x1 - 2, y1 - depth - 4) if along_x else \
                  (x0 + depth + 4, y0 + 2, x1 - depth - 4, y1 - 2)
            self.trees(self._trees_in(mid, self._detail(int(rng.integers(3, 10) * self.cfg.tree_density))), (2, 4))

    def region_centre_a(self, blocks):
        rng = self.rng
        for (x0, y0, x1, y1) in blocks:
            w, h = x1 - x0, y1 - y0
            depth = min(rng.uniform(12, 18), min(w, h) / 2 - 1)
            # perimeter lots: south and north rows full width, west and east rows between them
            rows = [("x", x0, x1, y0, y0 + depth), ("x", x0, x1, y1 - depth, y1),
                    ("y", y0 + depth, y1 - depth, x0, x0 + depth), ("y", y0 + depth, y1 - depth, x1 - depth, x1)]
            for axis, a0, a1, b0, b1 in rows:
                s = a0
                while s < a1 - 6:
                    lw = min(rng.uniform(10, 26), a1 - s)
                    if rng.random() < self.cfg.detail:
                        a = s + lw / 2
                        b = (b0 + b1) / 2
                        cx, cy = (a, b) if axis == "x" else (b, a)
                        bsx, bsy = (lw - 0.4, b1 - b0) if axis == "x" else (b1 - b0, lw - 0.4)
                        hgt = rng.uniform(12, 40)
                        fac = ["facade_office", "facade_tiles", "facade_plaster"][rng.integers(3)]
                        r = rng.random()
                        if r < 0.3 and hgt > 18 and min(bsx, bsy) > 10:   # stepped: podium + tower
                            self.building(cx, cy, bsx, bsy, rng.uniform(6, 9), "flat", fac, "roof_flat",
                                          parapet=0.9, furniture=self._detail(2))
                            self.building(cx, cy, bsx * 0.6, bsy * 0.6, hgt, "flat", fac, "roof_flat",
                                          parapet=1.1, furniture=self._detail(3))
                        elif r < 0.45:
                            self.building(cx, cy, bsx, bsy, hgt * 0.5, "gable", fac, "roof_grey", pitch=0.5)
                        else:
                            self.building(cx, cy, bsx, bsy, hgt, "flat", fac, "roof_flat", parapet=1.0,
                                          furniture=self._detail(4))
                    s += lw
            # an L-shaped inner wing in some courtyards
            cw, ch = w - 2 * depth, h - 2 * depth
            if cw > 20 and ch > 20 and rng.random() < 0.4:
                self.building(x0 + depth + cw * 0.35, y0 + depth + ch / 2, cw * 0.3, ch * 0.8,
                              rng.uniform(8, 20), "flat", "facade_plaster", "roof_flat", parapet=0.8, furniture=2)
            else:
                self.trees(self._trees_in((x0 + depth, y0 + depth, x1 - depth, y1 - depth), self._detail(3)), (2, 3.5))

    def region_centre_b(self, blocks):
        rng = self.rng
        for (x0, y0, x1, y1) in blocks:
            x = x0
            while x < x1 - 6:
                lw = min(rng.uniform(8, 14), x1 - x)
                y = y0
                while y < y1 - 6:
                    lh = min(rng.uniform(8, 14), y1 - y)
                    if rng.random() < 0.88 * self.cfg.detail:
                        bx, by = lw * rng.uniform(0.82, 0.95), lh * rng.uniform(0.82, 0.95)
                        r = rng.random()
                        roof = "hip" if r < 0.45 else ("gable" if r < 0.85 else "flat")
                        self.building(x + lw / 2, y + lh / 2, bx, by, rng.uniform(6, 18), roof,
                                      ["facade_plaster", "facade_brick", "facade_tiles"][rng.integers(3)],
                                      ["roof_red", "roof_grey"][rng.integers(2)] if roof != "flat" else "roof_flat",
                                      pitch=rng.uniform(0.4, 0.8), parapet=0.6 if roof == "flat" else 0.0,
                                      furniture=1 if roof == "flat" else 0)
                    y += lh
                x += lw

    def region_mountain(self):
        rng = self.rng
        for box in self.forest_parcels:
            x0, y0, x1, y1 = box
            k = self._detail(int((x1 - x0) * (y1 - y0) / 28.0 * self.cfg.tree_density))
            self.trees(self._trees_in(box, k), (2.5, 5.0))
        # hedgerows along some field edges
        rx0, ry0, rx1, ry1 = self.regions[6]
        for _ in range(self._detail(6)):
            y = rng.uniform(ry0 + 20, ry1 - 20)
            xs = np.arange(rx0 + 20, rx1 - 20, 7.0)
            self.trees(np.column_stack([xs, np.full(len(xs), y) + rng.normal(0, 1, len(xs))]), (2, 3))

    def place_cars(self, rid):
        rng = self.rng
        for (x0, y0, x1, y1, axis, c, w), owner in zip(self.roads, self.road_region):
            if owner != rid:
                continue
            L = (x1 - x0) if axis == "x" else (y1 - y0)
            n = self._detail(int(L / 30))
            for _ in range(n):
                s = rng.uniform(4, L - 4)
                lane = c + (w / 4 if rng.random() < 0.5 else -w / 4)
                if axis == "x":
                    x, y, ang = x0 + s, lane, 0.0
                else:
                    x, y, ang = lane, y0 + s, math.pi / 2
                ci = int((x - self.x0) / self.cfg.cell_m)
                cj = int((y - self.y0) / self.cfg.cell_m)
                if 0 <= cj < self.road_axis.shape[0] and 0 <= ci < self.road_axis.shape[1] \
                        and self.road_axis[cj, ci] != 3:
                    self.car(x, y, ang)

    def prepare(self):
        """Everything the regions share: roads, the ground's classification and height field."""
        self.layout_roads()
        self.build_ground()

    def part(self, rid: int) -> Scene:
        """Region ``rid``: its ground cells, buildings, trees and cars, from the region's own random stream
        (so regions can be made one at a time, in any order, with the same result)."""
        self.mb = MeshBuilder(self.mi)
        self.rng = np.random.default_rng([self.cfg.seed, 100 + rid])
        #: the aerial look's own draws (crowns), so the flat town's stream stays as it was
        self.trng = np.random.default_rng([self.cfg.seed, 200 + rid])
        self.footprints = []
        self.region, self.counts = rid, {}
        rx0, ry0, rx1, ry1 = self.regions[rid]
        cm = self.cfg.cell_m
        makers = {1: lambda: self.region_factories(self.block_list[1]), 2: lambda: self.region_open(self.block_list[2]),
                  3: lambda: self.region_residential(self.block_list[3]),
                  4: lambda: self.region_centre_a(self.block_list[4]),
                  5: lambda: self.region_centre_b(self.block_list[5]), 6: self.region_mountain}
        makers[rid]()
        self.place_cars(rid)
        cells = (int(round((rx0 - self.x0) / cm)), int(round((rx1 - self.x0) / cm)),
                 int(round((ry0 - self.y0) / cm)), int(round((ry1 - self.y0) / cm)))
        self.ground_cells(*cells, keep=~self.hidden_cells(*cells))
        V, F, UV, M, T, C, I = self.mb.arrays()
        self.mb = None
        return Scene(V, F, UV, M, T, self.atlas, self.materials, {}, face_class=C, face_instance=I,
                     label_atlas=self.label_atlas)

    def meta(self) -> dict:
        town = [self.regions[r] for r in range(1, 6)]
        gz = float(np.median(np.concatenate([self.height(np.linspace(b[0], b[2], 20)[:, None],
                                                         np.linspace(b[1], b[3], 20)[None, :]).ravel()
                                             for b in town])))
        cfg = self.cfg
        return {
            "generator": "whugen.scene.synth", "seed": int(cfg.seed), "synth_config": _jsonable(asdict(cfg)),
            "crs": cfg.crs, "origin": [float(v) for v in cfg.origin],
            "ground_z_m": round(gz, 3),
            "regions": [{"id": rid, "kind": REGION_KINDS[rid], "bounds_xy": list(self.regions[rid]),
                         "split": "train" if rid in PAPER_SPLIT["train"] else "test"} for rid in range(1, 7)],
            "materials": list(self.mi),
        }

    def build(self) -> Scene:
        self.prepare()
        return merge_scenes([self.part(rid) for rid in range(1, 7)], self.meta())

    def build_to_store(self, folder, tile_m: float) -> dict:
        """Write the town as a tiled store one region at a time: it never sits in memory whole."""
        self.prepare()
        store = TiledStoreWriter(folder, self.atlas, self.materials, (self.x0, self.y0), tile_m, self.label_atlas)
        for rid in range(1, 7):
            store.add(self.part(rid), suffix=f"r{rid}")
        return store.close(self.meta())


#: named towns: ``whugen scene synth --preset NAME`` (sizes in metres; whu is stored in 100 m tiles)
PRESETS = {
    "demo": {"size_x_m": 800.0, "size_y_m": 800.0, "tile_m": None},
    "whu": {"size_x_m": 6700.0, "size_y_m": 2200.0, "tile_m": 100.0},
}


def build_town(out, config: SynthConfig, tile_m: float | None = None, overwrite: bool = False) -> dict:
    """Build the town into a scene store at ``out`` (region by region into tiles with ``tile_m``, so it
    never sits in memory whole); returns {triangles, tiles, ground_z_m, bounds_xy}. A folder that holds
    another kind of output, or a town of another config or tiling, is refused unless ``overwrite`` (which
    empties it first)."""
    from ..formats.atomic import empty_folder, step_folder

    check_config(config)
    if tile_m is not None and not (math.isfinite(tile_m) and tile_m > 0):
        from .. import WhugenError
        raise WhugenError(f"scene tile size must be a number > 0 m, got {tile_m}")
    with step_folder(out, "scene", "scene", overwrite) as out:
        other = _other_town(out, config, tile_m)
        if other and not overwrite:
            from .. import WhugenError
            raise WhugenError(f"{out}: already holds a town of another {other}; use --overwrite to build this one "
                              "in its place, or another folder")
        if other:
            empty_folder(out)
        if tile_m is not None:
            info = synth_town_to_store(out, config, tile_m=tile_m)
            return {"triangles": info["n_faces"], "tiles": len(info["tiles"]), "ground_z_m": info["ground_z_m"],
                    "bounds_xy": None}
        sc = synth_town(config)
        sc.save(out)
        return {"triangles": sc.n_faces, "tiles": None, "ground_z_m": sc.ground_z_m,
                "bounds_xy": [round(v, 1) for v in sc.bounds_xy]}


def _other_town(out, config: SynthConfig, tile_m) -> str | None:
    """What differs (``seed 7, not 9``) between the town stored at ``out`` and the one asked for; None when
    there is none, or the same town."""
    import json
    p = Path(out) / "scene.json"
    if not p.is_file():
        return None
    try:
        meta = json.loads(p.read_text())
    except (OSError, ValueError):
        return "kind (its scene.json is unreadable)"
    old = meta.get("synth_config") if isinstance(meta, dict) else None
    new = _jsonable(asdict(config))
    if not isinstance(old, dict):
        return "kind (a scene that is not the built-in town)"
    for k in new:
        if old.get(k) != new[k]:
            return f"{k.replace('_', ' ')} ({old.get(k)!r}, not {new[k]!r})"
    if meta.get("tile_m") != tile_m:
        return f"tiling ({meta.get('tile_m')!r} m tiles, not {tile_m!r})"
    return None


def _jsonable(d):
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def synth_town_to_store(folder, config: SynthConfig | None = None, tile_m: float = 100.0, **kw) -> dict:
    """Build the town straight into a tiled store at ``folder``, region by region (bounded memory)."""
    cfg = config or SynthConfig(**kw)
    check_config(cfg)
    return TownBuilder(cfg).build_to_store(folder, tile_m)




def check_config(cfg):
    """Refuse (one line) a town that cannot be built: sides, detail, tree density, look, materials."""
    check_fields(cfg)


def look_of(meta: dict) -> str | None:
    """The look of a scene from its scene.json: "aerial" or "flat" for the built-in town (towns built before
    the looks are "flat"), None for any other scene (imported: its own textures, unlit unless asked)."""
    if not isinstance(meta, dict) or meta.get("generator") != "whugen.scene.synth":
        return None
    cfg = meta.get("synth_config")
    look = cfg.get("look", "flat") if isinstance(cfg, dict) else "flat"
    return look if look in LOOKS else "flat"


def synth_town(config: SynthConfig | None = None, **kw) -> Scene:
    """Build the procedural town (see the module docstring). Same config and seed -> identical arrays."""
    cfg = config or SynthConfig(**kw)
    check_config(cfg)
    return TownBuilder(cfg).build()
