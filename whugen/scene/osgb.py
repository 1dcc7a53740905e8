"""ContextCapture / Smart3D OSGB productions through OpenSceneGraph's ``osgconv`` (Debian: openscenegraph).

A production is ``metadata.xml`` (``<SRS>`` in any form :mod:`whugen.scene.srs` reads: EPSG codes, compound
codes, WKT, PROJ strings, a .prj file, ENU:lat,lon; ``<SRSOrigin>`` x,y,z) and
``Data/Tile_*/Tile_*.osgb`` roots whose PagedLOD nodes name finer files (relative to the file's folder, or
to the node's DatabasePath when it sets one). whugen follows every PagedLOD node on its own, down to the
finest level (or ``lod`` levels below the root): a file's geometry outside the nodes that name a finer file
is kept (a file may hold the finest geometry of some parts and links to finer files for others), the
coarse geometry of a node with a finer file is replaced by that file, and a file named by two parents is
converted once. Each file is converted to OBJ with its textures (``-O OutputTextureFiles``, run inside the
output folder because osgconv writes textures relative to the working directory; a file whose linked
nodes were cut goes through its text form with those nodes' children removed), and the OBJs are read as
meshes. Vertices are relative to SRSOrigin, which becomes part of the scene's origin. osgconv exits 0 even
when it writes nothing, so every output is checked. A tile that cannot be converted (osgconv fails, crashes
or runs past ``OSGCONV_TIMEOUT_S``) is skipped with a warning naming the file; the summary lists them.

An ``ENU:lat,lon`` production is kept in its local east-north-up frame (metres from the tangent point,
not georeferenced): scene.json says so (``frame``).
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
from .srs import Srs, parse_srs, srs_text



def osgconv_path() -> str:
    exe = shutil.which("osgconv")
    if exe is None:
        raise WhugenError("osgconv not found: install OpenSceneGraph (apt-get install openscenegraph)")
    return exe


def read_metadata(root: Path) -> tuple[Srs, np.ndarray]:
    """(SRS, SRSOrigin) from ``root/metadata.xml``."""
    p = root / "metadata.xml"
    if not p.is_file():
        raise WhugenError(f"{p}: missing (an OSGB production needs metadata.xml with <SRS> and <SRSOrigin>)")
    try:
        doc = ET.parse(p).getroot()
    except ET.ParseError as e:
        raise WhugenError(f"{p}: malformed XML ({e})") from None
    text = srs_text(doc.find("SRS"), p)
    if text is None:
        raise WhugenError(f"{p}: no <SRS>")
    srs = parse_srs(text, p, root)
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


#: seconds one osgconv call may take before its file (and tile) is skipped
OSGCONV_TIMEOUT_S = 600


def _run(args, cwd, what: Path | None = None) -> str:
    """osgconv ``args`` in ``cwd``; its output. A timeout or a crash (a signal) is a WhugenError naming
    ``what``."""
    name = what if what is not None else args[-2] if len(args) >= 2 else "osgconv"
    try:
        r = subprocess.run([osgconv_path(), *args], cwd=cwd, capture_output=True, text=True,
                           timeout=OSGCONV_TIMEOUT_S, errors="replace")
    except subprocess.TimeoutExpired:
        raise WhugenError(f"{name}: osgconv ran past {OSGCONV_TIMEOUT_S} s") from None
    if r.returncode < 0:
        raise WhugenError(f"{name}: osgconv crashed (signal {-r.returncode})")
    return (r.stdout + r.stderr).strip()


_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[{}]')


def _block_end(text: str, open_at: int) -> int:
    """The index just past the brace that closes the one at ``open_at`` (quoted strings skipped)."""
    depth = 0
    for m in _TOKENS.finditer(text, open_at):
        tok = m.group()
        if tok == "{":
            depth += 1
        elif tok == "}":
            depth -= 1
            if depth == 0:
                return m.end()
    raise ValueError("unbalanced braces")


def _direct(text: str, start: int, end: int, prop: str):
    """(start, brace, end) of property ``prop`` directly inside the block text[start:end] (depth 1)."""
    depth = 0
    pat = re.compile(r"\b" + prop + r"\b[^{}\n]*\{")
    pos = start
    for m in _TOKENS.finditer(text, start, end):
        tok = m.group()
        if tok == "{":
            if depth == 1:
                hit = pat.search(text, pos, m.end())
                if hit and hit.end() == m.end():
                    return hit.start(), m.start(), _block_end(text, m.start())
            depth += 1
        elif tok == "}":
            depth -= 1
        pos = m.end()
    return None


def parse_paged(text: str, folder: Path) -> tuple[list[Path], str, int]:
    """The files a file's PagedLOD nodes name (in the osgt text form), the text with the children of those
    nodes removed (the coarse geometry their files replace), and how many geometries the cut text keeps."""
    kids, cuts = [], []
    for m in re.finditer(r"osg::PagedLOD\s*\{", text):
        start, brace = m.start(), m.end() - 1
        if any(a <= start < b for a, b in cuts):
            continue            # inside a node already cut
        end = _block_end(text, brace)
        rd = _direct(text, start, end, "RangeDataList")
        names = [n for n in re.findall(r'"([^"]*)"', text[rd[1]:rd[2]]) if n] if rd else []
        if not names:
            continue            # a node without finer files: its geometry is the finest there is
        base = folder
        dbp = re.search(r'\bDatabasePath\s+TRUE\s+"([^"]*)"', text[start:end])
        if dbp and dbp.group(1):
            p = Path(dbp.group(1))
            base = p if p.is_absolute() else folder / p
        kids += [base / n for n in names]
        ch = _direct(text, start, end, "Children")
        if ch:
            cuts.append((ch[0], ch[2]))
    cut = text
    for a, b in sorted(cuts, reverse=True):
        cut = cut[:a] + cut[b:]
    return kids, cut, len(re.findall(r"osg::Geometry\s*\{", cut))


def _read_paged(osgb: Path, work: Path):
    """:func:`parse_paged` of a file, read through osgconv's text form; WhugenError if osgconv cannot read it."""
    out = work / (osgb.stem + ".osgt")
    msg = _run([str(osgb.resolve()), str(out)], work, osgb)
    if not out.exists():
        raise WhugenError(f"{osgb}: osgconv cannot read it ({msg.splitlines()[-1] if msg else 'no output'})")
    text = out.read_text(errors="replace")
    out.unlink()
    try:
        return parse_paged(text, osgb.parent)
    except ValueError as e:
        raise WhugenError(f"{osgb}: osgconv's text form does not parse ({e})") from None


def finest_files(root_file: Path, work: Path, lod: int | None = None) -> list[Path]:
    """The files below a tile root whose PagedLODs name no finer file (the finest level), or, with
    ``lod``, the files ``lod`` levels below the root (a branch that ends earlier gives its last file)."""
    return [f for f, _ in finest_parts(root_file, work, lod)]


def finest_parts(root_file: Path, work: Path, lod: int | None = None) -> list[tuple[Path, str | None]]:
    """(file, None) for each file to convert whole, and (file, cut text) for each file whose geometry outside
    its linked PagedLOD nodes must be kept; every file once, however many parents name it."""
    out, frontier, seen = [], [(root_file, 0)], {root_file.resolve()}
    while frontier:
        f, level = frontier.pop(0)
        kids, cut, kept = _read_paged(f, work)
        missing = [k for k in kids if not k.is_file()]
        if missing:
            raise WhugenError(f"{f}: names a finer file that does not exist: {missing[0].name}")
        if not kids or (lod is not None and level >= lod):
            out.append((f, None))
            continue
        if kept:                # geometry of nodes without a finer file
            out.append((f, cut))
        for k in kids:
            if k.resolve() not in seen:
                seen.add(k.resolve())
                frontier.append((k, level + 1))
    return out


def convert_to_obj(osgb: Path, out_dir: Path, text: str | None = None) -> Path:
    """osgconv one file to OBJ with its textures into ``out_dir`` (``text``: convert this osgt form of it
    instead, its linked nodes cut); checks that something was written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    obj = out_dir / (osgb.stem + ".obj")
    src = osgb.resolve()
    if text is not None:
        src = out_dir / (osgb.stem + ".cut.osgt")
        src.write_text(text)
    msg = _run(["-O", "OutputTextureFiles", str(src), obj.name], out_dir, osgb)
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


def obj_tiles(root: Path) -> list[Path]:
    """The tiles of an OBJ production (Metashape, DJI Terra and ContextCapture export them beside the same
    metadata.xml): ``Data/Tile_X/Tile_X.obj``, in name order (empty for an OSGB production)."""
    return [t for t in sorted((root / "Data").glob("Tile_*/Tile_*.obj")) if t.stem == t.parent.name]


def tile_roots(root: Path) -> list[Path]:
    """The production's tile roots, ``Data/Tile_X/Tile_X.osgb``, in name order."""
    tiles = sorted((root / "Data").glob("Tile_*/Tile_*.osgb"))
    tiles = [t for t in tiles if t.stem == t.parent.name]
    if not tiles:
        raise WhugenError(f"{root}: no Data/Tile_*/Tile_*.osgb tile roots")
    return tiles


def convert_tile(tile_root: Path, work: Path, lod: int | None = None) -> list[Path]:
    """The OBJs (with their textures, under ``work``) of one tile's finest level (or level ``lod``)."""
    return [convert_to_obj(f, work / tile_root.stem / f"{i:05d}", cut)
            for i, (f, cut) in enumerate(finest_parts(tile_root, work, lod))]


def production_meta(root: Path, srs: Srs, srs_origin, origin, tiles, failed, lod, generator="whugen.scene.osgb") -> dict:
    """What scene.json says of an imported production (OSGB, or with ``generator`` another kind of tiles)."""
    meta = {"generator": generator, "production": str(root), **srs.meta(),
            "srs_origin": list(map(float, srs_origin)), "origin": list(map(float, origin)),
            "sources": [str(t) for t in tiles], "failed_tiles": failed, "lod": lod}
    if srs.enu is not None:
        meta["frame"] = (f"local east-north-up metres about the tangent point {srs.crs[4:].strip()} (lat, lon), "
                         "shifted by SRSOrigin; not georeferenced")
    return meta


def load_osgb(production, lod: int | None = None, warn=lambda m: None):
    """A Scene of an OSGB production held in memory whole, and the list of tiles that failed (each with its
    reason). ``whugen scene import`` streams productions into tiled stores instead
    (:mod:`whugen.steps.imports`); this is the reference it is tested against."""
    root = Path(production)
    srs, srs_origin = read_metadata(root)
    tiles = tile_roots(root)
    failed = []
    objs = []
    with tempfile.TemporaryDirectory(prefix="whugen-osgb-") as tmp:
        work = Path(tmp)
        for t in tiles:
            try:
                objs += convert_tile(t, work, lod)
            except WhugenError as e:
                failed.append(str(e))
                warn(f"skipped tile {t.parent.name}: {e}")
        if not objs:
            raise WhugenError(f"{root}: no tile could be converted ({failed[0] if failed else 'nothing found'})")
        sc = load_meshes(objs)
    local = np.array(sc.meta["origin"], np.float64)
    sc.meta.update(production_meta(root, srs, srs_origin, srs_origin + local, tiles, failed, lod))
    return sc, failed
