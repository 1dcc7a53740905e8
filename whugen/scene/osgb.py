"""ContextCapture / Smart3D OSGB productions through OpenSceneGraph's ``osgconv`` (Debian: openscenegraph).

A production is ``metadata.xml`` (``<SRS>`` EPSG:n or ENU:lat,lon, ``<SRSOrigin>`` x,y,z) and
``Data/Tile_*/Tile_*.osgb`` roots whose PagedLOD nodes name finer files (relative to the tile's folder).
whugen follows the PagedLOD file names down to the finest level (the leaves), or to ``lod`` levels below
the root, converts each of those files to OBJ with its textures (``-O OutputTextureFiles``, run inside the
output folder because osgconv writes textures relative to the working directory), and reads the OBJs as
meshes. Vertices are relative to SRSOrigin, which becomes part of the scene's origin. osgconv exits 0 even
when it writes nothing, so every output is checked. A tile that cannot be converted is skipped with a
warning naming the file; the summary lists them.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .. import WhugenError
from .mesh import load_meshes

SRS_RE = re.compile(r"^(EPSG:\d+|ENU:\s*-?\d+(\.\d+)?\s*,\s*-?\d+(\.\d+)?)$")


def osgconv_path() -> str:
    exe = shutil.which("osgconv")
    if exe is None:
        raise WhugenError("osgconv not found: install OpenSceneGraph (apt-get install openscenegraph)")
    return exe


def read_metadata(root: Path) -> tuple[str, np.ndarray]:
    """(SRS, SRSOrigin) from ``root/metadata.xml``."""
    p = root / "metadata.xml"
    if not p.is_file():
        raise WhugenError(f"{p}: missing (an OSGB production needs metadata.xml with <SRS> and <SRSOrigin>)")
    try:
        doc = ET.parse(p).getroot()
    except ET.ParseError as e:
        raise WhugenError(f"{p}: malformed XML ({e})") from None
    srs = doc.findtext("SRS")
    if srs is None or not srs.strip():
        raise WhugenError(f"{p}: no <SRS>")
    srs = srs.strip()
    if not SRS_RE.match(srs):
        raise WhugenError(f"{p}: unknown SRS {srs!r} (expected EPSG:<code> or ENU:<lat>,<lon>)")
    org = doc.findtext("SRSOrigin") or "0,0,0"
    try:
        origin = np.array([float(v) for v in org.replace(" ", "").split(",")], np.float64)
    except ValueError:
        raise WhugenError(f"{p}: <SRSOrigin> must be x,y,z numbers, got {org!r}") from None
    if origin.size == 2:
        origin = np.append(origin, 0.0)
    if origin.size != 3:
        raise WhugenError(f"{p}: <SRSOrigin> must be x,y,z, got {org!r}")
    return srs, origin


def _run(args, cwd) -> str:
    r = subprocess.run([osgconv_path(), *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    return (r.stdout + r.stderr).strip()


def paged_children(osgb: Path, work: Path) -> list[Path]:
    """The files a tile file's PagedLOD nodes name (via osgconv's text form); raises WhugenError if osgconv
    cannot read the file."""
    out = work / (osgb.stem + ".osgt")
    msg = _run([str(osgb.resolve()), str(out)], work)
    if not out.exists():
        raise WhugenError(f"{osgb}: osgconv cannot read it ({msg.splitlines()[-1] if msg else 'no output'})")
    text = out.read_text(errors="replace")
    out.unlink()
    names = []
    for block in re.finditer(r"RangeDataList\s+\d+\s*\{(.*?)\}", text, re.S):
        names += [n for n in re.findall(r'"([^"]*)"', block.group(1)) if n]
    return [osgb.parent / n for n in names]


def finest_files(root_file: Path, work: Path, lod: int | None = None) -> list[Path]:
    """The files below a tile root whose PagedLODs name no finer file (the finest level), or, with
    ``lod``, the files ``lod`` levels below the root (a branch that ends earlier gives its last file)."""
    out, frontier = [], [(root_file, 0)]
    while frontier:
        f, level = frontier.pop(0)
        kids = paged_children(f, work)
        missing = [k for k in kids if not k.is_file()]
        if missing:
            raise WhugenError(f"{f}: names a finer file that does not exist: {missing[0].name}")
        if not kids or (lod is not None and level >= lod):
            out.append(f)
        else:
            frontier += [(k, level + 1) for k in kids]
    return out


def convert_to_obj(osgb: Path, out_dir: Path) -> Path:
    """osgconv one file to OBJ with its textures into ``out_dir``; checks that something was written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    obj = out_dir / (osgb.stem + ".obj")
    msg = _run(["-O", "OutputTextureFiles", str(osgb.resolve()), obj.name], out_dir)
    if not obj.exists() or obj.stat().st_size == 0:
        raise WhugenError(f"{osgb}: osgconv wrote no OBJ ({msg.splitlines()[-1] if msg else 'no output'})")
    mtl = obj.with_suffix(".mtl")
    if mtl.exists():
        # a texture the .osgb only references (not embedded) comes out as an absolute path: bring it beside
        # the OBJ, where mesh readers look
        lines = []
        for ln in mtl.read_text().splitlines():
            key, _, val = ln.strip().partition(" ")
            if key.lower().startswith("map_") and val and Path(val.strip()).is_absolute():
                src = Path(val.strip())
                if not src.is_file():
                    raise WhugenError(f"{osgb}: texture {src} is missing")
                shutil.copyfile(src, out_dir / src.name)
                ln = f"{key} {src.name}"
            lines.append(ln)
        mtl.write_text("\n".join(lines) + "\n")
    return obj


def load_osgb(production, lod: int | None = None, warn=lambda m: None):
    """A Scene of an OSGB production, and the list of tiles that failed (each with its reason)."""
    root = Path(production)
    srs, srs_origin = read_metadata(root)
    tiles = sorted((root / "Data").glob("Tile_*/Tile_*.osgb"))
    tiles = [t for t in tiles if t.stem == t.parent.name]
    if not tiles:
        raise WhugenError(f"{root}: no Data/Tile_*/Tile_*.osgb tile roots")
    failed = []
    objs = []
    with tempfile.TemporaryDirectory(prefix="whugen-osgb-") as tmp:
        work = Path(tmp)
        for t in tiles:
            try:
                files = finest_files(t, work, lod)
                for i, f in enumerate(files):
                    objs.append(convert_to_obj(f, work / t.stem / f"{i:05d}"))
            except WhugenError as e:
                failed.append(str(e))
                warn(f"skipped tile {t.parent.name}: {e}")
        if not objs:
            raise WhugenError(f"{root}: no tile could be converted ({failed[0] if failed else 'nothing found'})")
        sc = load_meshes(objs)
    local = np.array(sc.meta["origin"], np.float64)
    sc.meta.update({"generator": "whugen.scene.osgb", "production": str(root), "crs": srs,
                    "srs_origin": srs_origin.tolist(), "origin": (srs_origin + local).tolist(),
                    "sources": [str(t) for t in tiles], "failed_tiles": failed, "lod": lod})
    return sc, failed
