"""What every layout's check measures, below the checks themselves (:mod:`.check` for the WHU layouts,
:mod:`.omvscheck` for a rig's): the report they fill, the reprojection of a reference depth into a source
view, the photometric error of a warp against a control 3 px off, their tallies and the judgement of a
tally against the bars.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numba as nb
import numpy as np

from .. import depthgeom

AGREEMENT_MIN = 0.95
PHOTO_RATIO_MAX = 0.5
CONTROL_SHIFT_PX = 3.0


@dataclass
class Report:
    kind: str
    path: str
    checks: list[dict] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    figures: list = field(default_factory=list, repr=False)
    #: something the reader should know that is no check (a report that could not be written)
    note: str = ""

    def add(self, name, ok, detail="", **metrics):
        self.checks.append({"check": name, "ok": bool(ok), "detail": detail, **metrics})
        return ok

    @property
    def ok(self) -> bool:
        return all(c["ok"] for c in self.checks)

    def failures(self):
        return [c for c in self.checks if not c["ok"]]

    def to_dict(self):
        return {"kind": self.kind, "path": self.path, "ok": self.ok, "metrics": self.metrics,
                "failures": self.failures(), "checks": self.checks}


def reproject(ref_cam, ref_depth, src_cam, src_depth, interval_m, stride=1):
    """The reference depth seen by the source, within two depth intervals (:func:`whugen.depthgeom.reproject`):
    (agree, disagree, occluded, landed counts, source pixel coordinates, the reference's status map)."""
    return depthgeom.reproject(ref_cam, ref_depth, src_cam, src_depth, 2 * interval_m, stride)


def reproject_lens(ref_lens_cam, ref_depth, src_lens_cam, src_depth, interval_m, stride=1):
    """:func:`reproject` of two frames in their lenses' distorted grids (:func:`whugen.depthgeom.reproject_lens`):
    the source pixel coordinates are the source photo's own."""
    return depthgeom.reproject_lens(ref_lens_cam, ref_depth, src_lens_cam, src_depth, 2 * interval_m, stride)


@nb.njit(cache=True, nogil=True)
def _abs_error(ref_img, stride, warped, umap, vmap, status, du, w_src, h_src):
    """(sum of |ref - warped| over the channels of the agreeing pixels whose warped position lies in the
    source, count of such pixels)."""
    total = 0.0
    n = 0
    for i in range(status.shape[0]):
        for j in range(status.shape[1]):
            if status[i, j] != 1:
                continue
            u = umap[i, j] + du
            v = vmap[i, j]
            if not (u >= 0 and u <= w_src - 1 and v >= 0 and v <= h_src - 1):
                continue
            n += 1
            for c in range(3):
                total += abs(np.float32(warped[i, j, c]) - np.float32(ref_img[i * stride, j * stride, c]))
    return total, n


def photometric(ref_img, src_img, umap, vmap, status, stride=1):
    """Mean |ref - warped source| over the agreeing pixels, with the ground truth and with the control
    (the same warp 3 px off). The warp is OpenCV's bilinear remap."""
    if int((status == 1).sum()) < 50:
        return None, None
    errs = []
    h, w = src_img.shape[:2]
    for du in (0.0, CONTROL_SHIFT_PX):
        warped = cv2.remap(src_img, umap + np.float32(du), vmap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=0)
        total, n = _abs_error(ref_img, stride, warped, umap, vmap, status, np.float32(du), w, h)
        errs.append(total / (3 * n) if n > 50 else None)
    return errs[0], errs[1]


class GeometryTally:
    def __init__(self):
        self.agree = self.dis = self.occl = self.landed = 0
        self.photo = []
        self.control = []

    def add(self, res, photo):
        a, d, o, landed = res[:4]
        self.agree += a
        self.dis += d
        self.occl += o
        self.landed += landed
        if photo[0] is not None and photo[1] is not None:
            self.photo.append(photo[0])
            self.control.append(photo[1])

    def summary(self):
        vis = self.agree + self.dis
        return {"agreement": self.agree / vis if vis else None, "visible_points": vis,
                "occluded_share": self.occl / self.landed if self.landed else None,
                "photometric_error": float(np.mean(self.photo)) if self.photo else None,
                "control_error": float(np.mean(self.control)) if self.control else None,
                "photometric_ratio": float(np.mean(self.photo) / max(np.mean(self.control), 1e-6))
                if self.photo else None}


#: the photometric bar for full-size sets whose cameras are turned or tilted (serpentine return strips,
#: crab, attitude noise): their pixel grids do not line up, so the texture's aliasing differs between views
#: (at 0.1 deg of attitude noise the ratio is 0.61 without antialiasing and 0.35 with --antialias 3, where
#: an ideal nadir flight gives 0.46 and 0.23); the depth agreement bar is unchanged
PHOTO_RATIO_MAX_TURNED = 0.7


def judge(rep, label, summ, agreement_min=AGREEMENT_MIN, photo_max=None):
    photo_max = PHOTO_RATIO_MAX if photo_max is None else photo_max
    ok_a = summ["agreement"] is not None and summ["agreement"] >= agreement_min
    rep.add(f"{label}: reprojection agreement >= {agreement_min:.0%}", ok_a,
            f"{summ['agreement']:.1%} of {summ['visible_points']} points visible in both" if summ["agreement"] is not None
            else "no point lands in a source view", agreement=summ["agreement"])
    ratio = summ["photometric_ratio"]
    ok_p = ratio is not None and ratio <= photo_max
    rep.add(f"{label}: photometric error far below a {CONTROL_SHIFT_PX:g} px control", ok_p,
            f"error {summ['photometric_error']:.2f} vs control {summ['control_error']:.2f} (ratio {ratio:.2f}, "
            f"max {photo_max})" if ratio is not None else "too few pixels to compare", ratio=ratio)
