"""OSGB productions built with the real osgconv, as ContextCapture lays them out: ``metadata.xml`` and
``Data/Tile_X/Tile_X.osgb`` roots whose PagedLOD names a coarser level file whose PagedLOD names the finest
files; textures embedded. Each finest file is a textured height field (a smooth terrain with steps, so
depth differences show) with a texture of its own. Shared by the tests and ``bench/import.py``."""
from __future__ import annotations

import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

EMBED = ("-O", "noRotation WriteImageHint=IncludeFile")
SRS = "EPSG:32650"
SRS_ORIGIN = (500000.0, 3300000.0, 10.0)


def osgconv(src, dst, cwd, *opts):
    subprocess.run(["osgconv", *opts, str(src), str(dst)], cwd=cwd, check=True, capture_output=True)
    if not Path(dst).exists():
        raise RuntimeError(f"osgconv wrote no {dst}")


def height(x, y):
    """The production's surface (metres above SRSOrigin's height): waves and a few 6 m blocks."""
    z = 2.0 * np.sin(x / 37.0) * np.cos(y / 23.0) + 0.01 * x
    blocks = (np.mod(np.floor(x / 30.0) + np.floor(y / 30.0), 3) == 0) & (np.mod(x, 30.0) > 8) & (np.mod(y, 30.0) > 8)
    return z + 6.0 * blocks


def texture(seed: int, px: int):
    """A texture with detail at every scale (noise, stripes, blobs), deterministic from its seed."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(rng.integers(0, 256, (px // 16, px // 16, 3), dtype=np.uint8), (px, px),
                      interpolation=cv2.INTER_LINEAR)
    fine = rng.integers(-40, 40, (px, px, 3))
    return np.clip(base.astype(int) + fine, 0, 255).astype(np.uint8)


def write_height_field_obj(path: Path, x0, y0, size_m, n, tex_seed, tex_px, image_ext=".jpg"):
    """A textured height field of n x n quads over [x0, x0 + size] x [y0, y0 + size] (OBJ + MTL + image)."""
    stem = path.stem
    img = path.with_suffix(image_ext)
    cv2.imwrite(str(img), texture(tex_seed, tex_px), [cv2.IMWRITE_JPEG_QUALITY, 90])
    path.with_suffix(".mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {img.name}\n")
    g = np.linspace(0.0, 1.0, n + 1)
    gx, gy = np.meshgrid(x0 + g * size_m, y0 + g * size_m)
    gz = height(gx, gy)
    gu, gv = np.meshgrid(g, g)
    lines = [f"mtllib {stem}.mtl", "usemtl m"]
    lines += [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in zip(gx.ravel(), gy.ravel(), gz.ravel())]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in zip(gu.ravel(), gv.ravel())]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + 1
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    lines += [f"f {p}/{p} {q}/{q} {r}/{r}" for p, q, r in zip(a, b, c)]
    lines += [f"f {p}/{p} {q}/{q} {r}/{r}" for p, q, r in zip(a, c, d)]
    path.write_text("\n".join(lines) + "\n")


def paged_lod_text(children) -> str:
    n = len(children)
    return ("#Ascii Scene\n#Version 161\n#Generator OpenSceneGraph 3.6.5\n\nosg::PagedLOD {\n  UniqueID 1\n"
            "  CenterMode USER_DEFINED_CENTER\n  UserCenter 0 0 0 100\n  RangeMode PIXEL_SIZE_ON_SCREEN\n"
            f"  RangeList {n} {{\n" + "".join("    0 1e+30\n" for _ in children) + "  }\n  DatabasePath FALSE\n"
            f"  RangeDataList {n} {{\n" + "".join(f'    "{c}"\n' for c in children) + "  }\n"
            f"  PriorityList {n} {{\n" + "".join("    0 1\n" for _ in children) + "  }\n}\n")


def build_tile(prod: Path, src: Path, i: int, j: int, tile_m: float, quads: int, tex_px: int, x_off=0.0, y_off=0.0):
    """Tile (i, j): root -> L16 -> 2 x 2 finest files (each quads x quads quads, its own texture)."""
    name = f"Tile_{i:+04d}_{j:+04d}"
    d = prod / "Data" / name
    d.mkdir(parents=True, exist_ok=True)
    s = src / name
    s.mkdir(parents=True, exist_ok=True)
    kids = []
    half = tile_m / 2
    for a in (0, 1):
        for b in (0, 1):
            obj = s / f"f{a}{b}.obj"
            write_height_field_obj(obj, x_off + i * tile_m + a * half, y_off + j * tile_m + b * half, half, quads,
                                   (i * 1000 + j) * 4 + 2 * a + b, tex_px)
            kid = f"{name}_L17_{a}{b}.osgb"
            osgconv(obj, d / kid, s, *EMBED)
            kids.append(kid)
    (d / "l16.osgt").write_text(paged_lod_text(kids))
    osgconv(d / "l16.osgt", d / f"{name}_L16_0.osgb", d)
    (d / "root.osgt").write_text(paged_lod_text([f"{name}_L16_0.osgb"]))
    osgconv(d / "root.osgt", d / f"{name}.osgb", d)
    for p in d.glob("*.osgt"):
        p.unlink()
    return [s / f"f{a}{b}.obj" for a in (0, 1) for b in (0, 1)]


def build_production(prod: Path, src: Path, nx: int, ny: int, tile_m: float = 120.0, quads: int = 24,
                     tex_px: int = 256, x_off: float = -7.0, y_off: float = 3.0, threads: int = 2) -> list[Path]:
    """An nx x ny production of tiles ``tile_m`` wide (offset from SRSOrigin so tiles and store cells do not
    line up); returns the source OBJs (the production held in one piece)."""
    prod.mkdir(parents=True, exist_ok=True)
    (prod / "metadata.xml").write_text(
        "<?xml version='1.0' encoding='utf-8'?>\n<ModelMetadata version='1'>"
        f"<SRS>{SRS}</SRS><SRSOrigin>{','.join(f'{v:g}' for v in SRS_ORIGIN)}</SRSOrigin></ModelMetadata>\n")
    jobs = [(i, j) for j in range(ny) for i in range(nx)]
    with ThreadPoolExecutor(threads) as ex:
        parts = list(ex.map(lambda ij: build_tile(prod, src, ij[0], ij[1], tile_m, quads, tex_px, x_off, y_off), jobs))
    return [p for ps in parts for p in ps]
