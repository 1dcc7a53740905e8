"""ContextCapture / iTwin Capture BlocksExchange XML (the photogroups and photos of an aerotriangulated block).

Tags, from Bentley's format specification (ContextCapture User Guide, "BlocksExchange XML/XMLZ format"; the
same in "CC Orientations" of the Reality Modeling API)::

    BlocksExchange / SpatialReferenceSystems / SRS (Id, Definition)
    BlocksExchange / Block (SRSId) / Photogroups / Photogroup
        ImageDimensions (Width, Height)          pixels
        FocalLengthPixels, or FocalLength (mm) with SensorSize (mm, the image's larger side)
        PrincipalPoint (x, y)                    pixels
        AspectRatio (fy / fx, default 1), Skew (0)
        Distortion (K1, K2, K3, P1, P2)
        CameraOrientation                        XRightYDown (the default; others are refused)
        Photo (Id, ImagePath, Pose / Rotation (M_00 ... M_22), Pose / Center (x, y, z))

How whugen reads them (the specification leaves these open; docs/cameras.md):

* ``Rotation`` is the world-to-camera matrix of the XRightYDown camera frame (rows: the camera's x right, y
  down and z forward axes in the block's SRS), ``Center`` the projection centre in that SRS.
* ``PrincipalPoint`` has its origin at the image's top-left **corner** (the top-left pixel's centre is at
  (0.5, 0.5)), as COLMAP's: whugen's x0 = x - 0.5.
* The distortion is OpenCV's Brown-Conrady model with (P1, P2) in OpenCV's (p1, p2) order.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..camera import FLIP_YZ, Camera
from ..lens import BrownLens, LensCamera
from .atomic import atomic_write_text


def _num(el, tag, path, where, default=None, positive: bool = False, integer: bool = False):
    """The number in ``el``'s ``<tag>`` (``default`` when it is absent), finite; with ``positive`` > 0, with
    ``integer`` a whole number (an image size)."""
    v = _number(el, tag, path, where, default)
    if integer and not float(v).is_integer():
        raise WhugenError(f"{path}: {where}: <{tag}> must be a whole number of pixels, got {v:g}")
    if positive and not v > 0:
        raise WhugenError(f"{path}: {where}: <{tag}> must be > 0, got {v:g}")
    return v


def _number(el, tag, path, where, default=None):
    node = el.find(tag)
    if node is None or node.text is None or not node.text.strip():
        if default is not None:
            return default
        raise WhugenError(f"{path}: {where}: no <{tag}>")
    try:
        v = float(node.text)
    except ValueError:
        raise WhugenError(f"{path}: {where}: <{tag}> is not a number: {node.text.strip()!r}") from None
    if not np.isfinite(v):
        raise WhugenError(f"{path}: {where}: <{tag}> is {v}")
    return v


def read_blocks(path, origin=(0.0, 0.0, 0.0)) -> tuple[list[LensCamera], list[str], str | None]:
    """(cameras in file order, their image paths as written, the block's SRS definition or None). Centres are
    in the scene's local frame (``origin``, in the block's SRS, subtracted in float64). Only the file's first
    block is read."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise WhugenError(f"{path}: not a readable BlocksExchange XML file ({e})") from None
    if root.tag != "BlocksExchange":
        raise WhugenError(f"{path}: the root element is <{root.tag}>, not <BlocksExchange>")
    block = root.find("Block")
    if block is None:
        raise WhugenError(f"{path}: no <Block>")
    srs = None
    sid = block.findtext("SRSId")
    if sid is not None:
        for s in root.iter("SRS"):
            if (s.findtext("Id") or "").strip() == sid.strip():
                srs = (s.findtext("Definition") or "").strip() or None
    cams, paths = [], []
    origin = np.asarray(origin, np.float64)
    for gi, g in enumerate(block.iter("Photogroup")):
        gname = (g.findtext("Name") or f"#{gi}").strip()
        where = f"photogroup {gname}"
        w = int(_num(g, "ImageDimensions/Width", path, where, positive=True, integer=True))
        h = int(_num(g, "ImageDimensions/Height", path, where, positive=True, integer=True))
        if not (w > 0 and h > 0):
            raise WhugenError(f"{path}: {where}: image size {w} x {h}")
        if g.find("FocalLengthPixels") is not None:
            f = _num(g, "FocalLengthPixels", path, where)
        else:
            f_mm = _num(g, "FocalLength", path, where, positive=True)
            sensor = _num(g, "SensorSize", path, where, positive=True)
            f = f_mm / (sensor / max(w, h))
        if not f > 0:
            raise WhugenError(f"{path}: {where}: the focal length must be > 0, got {f}")
        model = (g.findtext("CameraModelType") or "Perspective").strip()
        if model != "Perspective":
            raise WhugenError(f"{path}: {where}: camera model {model!r} (whugen reads Perspective cameras)")
        orient = (g.findtext("CameraOrientation") or "XRightYDown").strip()
        if orient != "XRightYDown":
            raise WhugenError(f"{path}: {where}: CameraOrientation {orient} (whugen reads XRightYDown, the default)")
        if abs(_num(g, "Skew", path, where, 0.0)) > 1e-12:
            raise WhugenError(f"{path}: {where}: a skewed pixel grid (Skew != 0) is not supported")
        aspect = _num(g, "AspectRatio", path, where, 1.0, positive=True)
        if g.find("PrincipalPoint") is not None:
            x0 = _num(g, "PrincipalPoint/x", path, where) - 0.5
            y0 = _num(g, "PrincipalPoint/y", path, where) - 0.5
        else:
            x0, y0 = (w - 1) / 2.0, (h - 1) / 2.0
        lens = BrownLens(*(_num(g, f"Distortion/{k}", path, where, 0.0) for k in ("K1", "K2", "P1", "P2", "K3")))
        for p in g.iter("Photo"):
            img = (p.findtext("ImagePath") or "").strip()
            pw = f"{where}, photo {img or p.findtext('Id')}"
            if p.find("Pose/Rotation") is None or p.find("Pose/Center") is None:
                raise WhugenError(f"{path}: {pw}: no pose (Pose/Rotation and Pose/Center)")
            if p.find("Pose/Rotation/M_00") is None:
                raise WhugenError(f"{path}: {pw}: the rotation must be given as a matrix (M_00 ... M_22)")
            R = np.array([[_num(p, f"Pose/Rotation/M_{i}{j}", path, pw) for j in range(3)] for i in range(3)])
            C = np.array([_num(p, f"Pose/Center/{k}", path, pw) for k in "xyz"])
            if not (np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0):
                raise WhugenError(f"{path}: {pw}: the pose's rotation is not a rotation matrix")
            Rwc = R.T @ FLIP_YZ        # XRightYDown -> whugen's XrightYup camera axes, camera to world
            name = Path(img.replace("\\", "/")).name if img else f"photo_{p.findtext('Id')}"
            cams.append(LensCamera(Camera(Rwc, C - origin, f, x0, y0, w, h, name, fy_px=f * aspect), lens))
            paths.append(img)
    if not cams:
        raise WhugenError(f"{path}: the block has no photos")
    return cams, paths, srs


def write_blocks(path, cams: list[LensCamera], origin=(0.0, 0.0, 0.0), srs: str | None = None,
                 group_name: str = "whugen") -> Path:
    """A BlocksExchange file of cameras (one photogroup per distinct intrinsics and lens), world = local + origin."""
    root = ET.Element("BlocksExchange", version="2.1")
    if srs:
        s = ET.SubElement(ET.SubElement(root, "SpatialReferenceSystems"), "SRS")
        ET.SubElement(s, "Id").text = "0"
        ET.SubElement(s, "Name").text = srs
        ET.SubElement(s, "Definition").text = srs
    block = ET.SubElement(root, "Block")
    ET.SubElement(block, "Name").text = group_name
    if srs:
        ET.SubElement(block, "SRSId").text = "0"
    groups = ET.SubElement(block, "Photogroups")
    by_key: dict = {}
    origin = np.asarray(origin, np.float64)
    for k, lc in enumerate(cams):
        c = lc.camera
        key = (c.width, c.height, c.f_px, c.fy_px, c.x0_px, c.y0_px, tuple(lc.lens.coeffs()))
        g = by_key.get(key)
        if g is None:
            g = by_key[key] = ET.SubElement(groups, "Photogroup")
            ET.SubElement(g, "Name").text = f"{group_name} {len(by_key)}"
            dim = ET.SubElement(g, "ImageDimensions")
            ET.SubElement(dim, "Width").text = str(c.width)
            ET.SubElement(dim, "Height").text = str(c.height)
            ET.SubElement(g, "CameraModelType").text = "Perspective"
            ET.SubElement(g, "FocalLengthPixels").text = repr(c.f_px)
            ET.SubElement(g, "CameraOrientation").text = "XRightYDown"
            pp = ET.SubElement(g, "PrincipalPoint")
            ET.SubElement(pp, "x").text = repr(c.x0_px + 0.5)
            ET.SubElement(pp, "y").text = repr(c.y0_px + 0.5)
            ET.SubElement(g, "AspectRatio").text = repr(c.fy_px / c.f_px)
            ET.SubElement(g, "Skew").text = "0"
            d = ET.SubElement(g, "Distortion")
            for tag, v in zip(("K1", "K2", "K3", "P1", "P2"),
                              (lc.lens.k1, lc.lens.k2, lc.lens.k3, lc.lens.p1, lc.lens.p2)):
                ET.SubElement(d, tag).text = repr(float(v))
        p = ET.SubElement(g, "Photo")
        ET.SubElement(p, "Id").text = str(k)
        ET.SubElement(p, "ImagePath").text = c.name
        pose = ET.SubElement(p, "Pose")
        rot = ET.SubElement(pose, "Rotation")
        R = (c.Rwc @ FLIP_YZ).T
        for i in range(3):
            for j in range(3):
                ET.SubElement(rot, f"M_{i}{j}").text = repr(float(R[i, j]))
        cen = ET.SubElement(pose, "Center")
        for ax, v in zip("xyz", c.C_world + origin):
            ET.SubElement(cen, ax).text = repr(float(v))
    ET.indent(root)
    return atomic_write_text(path, '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, "unicode") + "\n")
