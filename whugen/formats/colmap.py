"""COLMAP sparse models (cameras and images; ``.txt`` or ``.bin``), read and written.

Conventions, from COLMAP's documentation ("Output Format", and ``src/colmap/scene/reconstruction_io.cc``):

* ``images``: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and a line of 2-D points (may be empty). The
  quaternion (Hamilton, w first) and translation map world to camera, ``X_cam = R X_world + t``, in OpenCV's
  camera frame (x right, y down, z forward); the projection centre is ``-R^T t``.
* ``cameras``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``. Pixel coordinates put the **corner** of the image at
  (0, 0), so the centre of the top-left pixel is (0.5, 0.5); whugen's x0 = cx - 0.5.
* Binary: little-endian. cameras.bin: uint64 count; per camera int32 id, int32 model id, uint64 width, uint64
  height, float64 params. images.bin: uint64 count; per image uint32 id, 4 float64 quaternion, 3 float64
  translation, uint32 camera id, the name NUL-terminated, uint64 point count, (float64 x, float64 y, int64
  point id) per point.

The models that reduce to OpenCV's Brown-Conrady lens (:mod:`whugen.lens`) are read; others are refused.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..camera import Camera
from ..lens import BrownLens, LensCamera
from .atomic import atomic_write_bytes, atomic_write_text, read_text

#: model name -> (COLMAP model id, parameter names)
MODELS = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy")),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k")),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
    "FULL_OPENCV": (6, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")),
}
#: the other COLMAP models (id -> name), named in the error that refuses them
OTHER_MODELS = {5: "OPENCV_FISHEYE", 7: "FOV", 8: "SIMPLE_RADIAL_FISHEYE", 9: "RADIAL_FISHEYE",
                10: "THIN_PRISM_FISHEYE", 11: "RAD_TAN_THIN_PRISM_FISHEYE"}
_BY_ID = {v[0]: k for k, v in MODELS.items()}


@dataclass
class ColmapCamera:
    camera_id: int
    model: str
    width: int
    height: int
    params: tuple


@dataclass
class ColmapImage:
    image_id: int
    qvec: tuple          # w, x, y, z
    tvec: tuple
    camera_id: int
    name: str


# ------------------------------------------------------------------------------------------ rotations
def quaternion_to_rotation(q) -> np.ndarray:
    """The rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(np.asarray(q, np.float64))
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z), w >= 0, of a rotation matrix (Hamilton convention, as COLMAP)."""
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


# ------------------------------------------------------------------------------------------ whugen cameras
def lens_camera(cam: ColmapCamera, img: ColmapImage, origin=(0.0, 0.0, 0.0), source: str = "") -> LensCamera:
    """The :class:`LensCamera` of an image, its centre in the scene's local frame (``origin`` subtracted)."""
    where = f"{source}: image {img.name!r} (camera {cam.camera_id}, {cam.model})"
    p = dict(zip(MODELS[cam.model][1], (float(v) for v in cam.params)))
    if cam.model == "FULL_OPENCV" and any(p[k] != 0.0 for k in ("k4", "k5", "k6")):
        raise WhugenError(f"{where}: k4, k5, k6 (the rational model) do not reduce to the Brown-Conrady lens")
    fx = p.get("fx", p.get("f"))
    fy = p.get("fy", p.get("f"))
    k1 = p.get("k1", p.get("k", 0.0))
    lens = BrownLens(k1, p.get("k2", 0.0), p.get("p1", 0.0), p.get("p2", 0.0), p.get("k3", 0.0))
    q = np.asarray(img.qvec, np.float64)
    if not (np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-6):
        raise WhugenError(f"{where}: the quaternion {tuple(q)} is not a unit quaternion (not a rotation)")
    K = np.array([[fx, 0.0, p["cx"] - 0.5], [0.0, fy, p["cy"] - 0.5], [0.0, 0.0, 1.0]])
    try:
        c = Camera.from_opencv(K, quaternion_to_rotation(q), np.asarray(img.tvec, np.float64), cam.width,
                               cam.height, img.name)
    except ValueError as e:
        raise WhugenError(f"{where}: {e}") from None
    C = c.C_world - np.asarray(origin, np.float64)
    return LensCamera(Camera(c.Rwc, C, c.f_px, c.x0_px, c.y0_px, c.width, c.height, img.name, fy_px=c.fy_px), lens)


def from_lens_camera(lc: LensCamera, camera_id: int, image_id: int, origin=(0.0, 0.0, 0.0),
                     name: str | None = None) -> tuple[ColmapCamera, ColmapImage]:
    """The COLMAP camera (PINHOLE, or OPENCV with a lens) and image of a LensCamera (world = local + origin)."""
    c = lc.camera
    world = Camera(c.Rwc, c.C_world + np.asarray(origin, np.float64), c.f_px, c.x0_px, c.y0_px, c.width, c.height,
                   c.name, fy_px=c.fy_px)
    K, R, t = world.to_opencv()
    base = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5)
    if lc.lens.is_identity:
        cam = ColmapCamera(camera_id, "PINHOLE", c.width, c.height, base)
    elif lc.lens.k3 == 0.0:
        L = lc.lens
        cam = ColmapCamera(camera_id, "OPENCV", c.width, c.height, base + (L.k1, L.k2, L.p1, L.p2))
    else:
        L = lc.lens
        cam = ColmapCamera(camera_id, "FULL_OPENCV", c.width, c.height,
                           base + (L.k1, L.k2, L.p1, L.p2, L.k3, 0.0, 0.0, 0.0))
    img = ColmapImage(image_id, tuple(float(v) for v in rotation_to_quaternion(R)), tuple(float(v) for v in t),
                      camera_id, name if name is not None else c.name)
    return cam, img


# ------------------------------------------------------------------------------------------ reading
def find_model(folder) -> tuple[Path, str]:
    """(folder, "bin" | "txt") of a COLMAP model in ``folder`` (or its sparse/ or sparse/0/)."""
    folder = Path(folder)
    for f in (folder, folder / "sparse", folder / "sparse" / "0"):
        for ext in ("bin", "txt"):
            if (f / f"cameras.{ext}").is_file() and (f / f"images.{ext}").is_file():
                return f, ext
    raise WhugenError(f"{folder}: no COLMAP model (cameras.txt and images.txt, or cameras.bin and images.bin)")


#: the comment whugen's COLMAP export writes atop images.txt: its centres are in the scene's local frame,
#: whose origin (in the scene's CRS) follows, so a re-import with ``--cameras`` puts them back exactly
LOCAL_FRAME_MARK = "# whugen local frame, scene origin in its CRS:"


def local_frame_origin(folder) -> np.ndarray | None:
    """The scene origin a whugen export of ``folder`` was written relative to (:data:`LOCAL_FRAME_MARK`), or
    None for a model in a CRS (every other writer's, and a binary model)."""
    f, ext = find_model(folder)
    if ext != "txt":
        return None
    with open(f / "images.txt", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if not line.startswith("#"):
                return None
            if line.startswith(LOCAL_FRAME_MARK):
                try:
                    o = np.array([float(t) for t in line[len(LOCAL_FRAME_MARK):].split()[:3]], np.float64)
                except ValueError:
                    return None
                return o if o.shape == (3,) and np.isfinite(o).all() else None
    return None


def read_model(folder) -> tuple[dict[int, ColmapCamera], list[ColmapImage], Path]:
    """(cameras by id, images in file order, the model's folder)."""
    f, ext = find_model(folder)
    if ext == "txt":
        cams = _read_cameras_txt(f / "cameras.txt")
        imgs = _read_images_txt(f / "images.txt")
    else:
        cams = _read_cameras_bin(f / "cameras.bin")
        imgs = _read_images_bin(f / "images.bin")
    for im in imgs:
        if im.camera_id not in cams:
            raise WhugenError(f"{f}: image {im.name!r} names camera {im.camera_id}, which cameras.{ext} lacks")
    return cams, imgs, f


def _model_of(name_or_id, path, cid):
    if isinstance(name_or_id, int):
        if name_or_id in _BY_ID:
            return _BY_ID[name_or_id]
        name_or_id = OTHER_MODELS.get(name_or_id, f"model id {name_or_id}")
    if name_or_id in MODELS:
        return name_or_id
    raise WhugenError(f"{path}: camera {cid}: unknown or unsupported camera model {name_or_id} (whugen reads "
                      f"{', '.join(MODELS)}: the ones that reduce to the Brown-Conrady lens)")


def _read_cameras_txt(path) -> dict[int, ColmapCamera]:
    cams = {}
    for ln_no, line in enumerate(read_text(path, "COLMAP cameras.txt").splitlines(), 1):
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        try:
            cid = int(tok[0])
            model = _model_of(tok[1], path, cid)
            n = len(MODELS[model][1])
            if len(tok) != 4 + n:
                raise WhugenError(f"{path}: line {ln_no}: {model} takes {n} parameters, found {len(tok) - 4}")
            params = tuple(float(v) for v in tok[4:])
            cams[cid] = _camera(cid, model, int(tok[2]), int(tok[3]), params, path)
        except (ValueError, IndexError) as e:
            raise WhugenError(f"{path}: line {ln_no}: not a camera line ({e})") from None
    return cams


def _camera(cid, model, w, h, params, path) -> ColmapCamera:
    if not (w > 0 and h > 0):
        raise WhugenError(f"{path}: camera {cid}: image size {w} x {h}")
    if not all(np.isfinite(params)):
        raise WhugenError(f"{path}: camera {cid}: parameters must be finite, got {params}")
    p = dict(zip(MODELS[model][1], params))
    if not all(p[k] > 0 for k in ("f", "fx", "fy") if k in p):
        raise WhugenError(f"{path}: camera {cid}: focal lengths must be > 0, got {params}")
    return ColmapCamera(cid, model, w, h, params)


def _read_images_txt(path) -> list[ColmapImage]:
    lines = [ln for ln in read_text(path, "COLMAP images.txt").splitlines() if not ln.startswith("#")]
    imgs = []
    k = 0
    while k < len(lines):
        tok = lines[k].split()
        if not tok:          # an empty pose line cannot occur; an empty points line is skipped with its pose
            k += 1
            continue
        try:
            if len(tok) < 10:
                raise ValueError(f"{len(tok)} fields, 10 needed")
            imgs.append(ColmapImage(int(tok[0]), tuple(float(v) for v in tok[1:5]), tuple(float(v) for v in tok[5:8]),
                                    int(tok[8]), " ".join(tok[9:])))
        except ValueError as e:
            raise WhugenError(f"{path}: not an image line: {lines[k][:60]!r} ({e})") from None
        k += 2                # the pose line and its points line
    return imgs


def _read_cameras_bin(path) -> dict[int, ColmapCamera]:
    data = Path(path).read_bytes()
    try:
        (n,), pos = struct.unpack_from("<Q", data, 0), 8
        cams = {}
        for _ in range(n):
            cid, mid, w, h = struct.unpack_from("<iiQQ", data, pos)
            pos += 24
            model = _model_of(mid, path, cid)
            k = len(MODELS[model][1])
            params = struct.unpack_from(f"<{k}d", data, pos)
            pos += 8 * k
            cams[cid] = _camera(cid, model, w, h, params, path)
    except struct.error:
        raise WhugenError(f"{path}: truncated COLMAP cameras file") from None
    return cams


def _read_images_bin(path) -> list[ColmapImage]:
    data = Path(path).read_bytes()
    try:
        (n,), pos = struct.unpack_from("<Q", data, 0), 8
        imgs = []
        for _ in range(n):
            iid, *rest = struct.unpack_from("<I7dI", data, pos)
            pos += 64
            end = data.index(b"\0", pos)
            name = data[pos:end].decode("utf-8")
            pos = end + 1
            (npts,) = struct.unpack_from("<Q", data, pos)
            pos += 8 + 24 * npts
            if pos > len(data):
                raise struct.error("points")
            imgs.append(ColmapImage(iid, tuple(rest[0:4]), tuple(rest[4:7]), rest[7], name))
    except (struct.error, ValueError, UnicodeDecodeError):
        raise WhugenError(f"{path}: truncated or damaged COLMAP images file") from None
    return imgs


# ------------------------------------------------------------------------------------------ writing
def write_model(folder, cams: list[ColmapCamera], imgs: list[ColmapImage], binary: bool = False) -> Path:
    """cameras, images and an empty points3D file (.txt or .bin) in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if binary:
        b = [struct.pack("<Q", len(cams))]
        for c in cams:
            b.append(struct.pack("<iiQQ", c.camera_id, MODELS[c.model][0], c.width, c.height))
            b.append(struct.pack(f"<{len(c.params)}d", *c.params))
        atomic_write_bytes(folder / "cameras.bin", b"".join(b))
        b = [struct.pack("<Q", len(imgs))]
        for im in imgs:
            b.append(struct.pack("<I7dI", im.image_id, *im.qvec, *im.tvec, im.camera_id))
            b.append(im.name.encode("utf-8") + b"\0" + struct.pack("<Q", 0))
        atomic_write_bytes(folder / "images.bin", b"".join(b))
        atomic_write_bytes(folder / "points3D.bin", struct.pack("<Q", 0))
        return folder
    c_lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
               f"# Number of cameras: {len(cams)}"]
    c_lines += [f"{c.camera_id} {c.model} {c.width} {c.height} " + " ".join(repr(float(v)) for v in c.params)
                for c in cams]
    i_lines = ["# Image list with two lines of data per image:",
               "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)",
               f"# Number of images: {len(imgs)}, mean observations per image: 0"]
    for im in imgs:
        i_lines.append(" ".join([str(im.image_id)] + [repr(float(v)) for v in (*im.qvec, *im.tvec)]
                                + [str(im.camera_id), im.name]))
        i_lines.append("")
    atomic_write_text(folder / "cameras.txt", "\n".join(c_lines) + "\n")
    atomic_write_text(folder / "images.txt", "\n".join(i_lines) + "\n")
    atomic_write_text(folder / "points3D.txt", "# 3D point list with one line of data per point:\n"
                      "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                      "# Number of points: 0, mean track length: 0\n")
    return folder
