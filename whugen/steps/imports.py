"""Bringing a model in: which reader a source needs, and the import into a scene store.

``import_scene(sources, out, ...)`` detects the kind of source (an OSGB production folder, a DSM GeoTIFF
with an optional orthophoto, or mesh files and folders of mesh tiles), reads it, and writes the scene store
at ``out`` (tiled with ``tile_m``). Warnings (a tile osgconv could not convert) go to the ``whugen.scene``
logger; the function returns a summary and raises :class:`whugen.WhugenError` for bad input.
"""
from __future__ import annotations

import logging
from pathlib import Path

from .. import WhugenError
from ..formats.atomic import step_folder

LOG = logging.getLogger("whugen.scene")
SOURCE_KINDS = ("osgb", "dsm", "mesh")


def source_kind(sources) -> str:
    """'osgb' (a folder with metadata.xml or Data/), 'dsm' (one GeoTIFF) or 'mesh' (files or folders)."""
    sources = [Path(s) for s in sources]
    if not sources:
        raise WhugenError("no source to import")
    if len(sources) == 1:
        s = sources[0]
        if s.is_dir() and ((s / "metadata.xml").exists() or (s / "Data").is_dir()):
            return "osgb"
        if s.suffix.lower() in (".tif", ".tiff"):
            return "dsm"
    return "mesh"


def import_scene(sources, out, *, up: str = "z", scale: float = 1.0, origin=None, crs: str | None = None,
                 ortho=None, lod: int | None = None, tile_m: float | None = None, class_table=None) -> dict:
    """Import ``sources`` into a scene store at ``out``; returns {kind, triangles, files, origin, bounds_xy,
    failed_tiles, out}. ``class_table``: a YAML file mapping material (or geometry, or file) names or glob
    patterns to classes (:mod:`whugen.scene.labels`), for mesh imports."""
    kind = source_kind(sources)
    if ortho is not None and kind != "dsm":
        raise WhugenError("--ortho goes with a DSM GeoTIFF source")
    table = None
    if class_table is not None:
        if kind != "mesh":
            raise WhugenError(f"{class_table}: a class table maps mesh materials; {kind} sources have none "
                              "(their faces are 'unknown')")
        from ..scene.labels import load_class_table
        table = load_class_table(class_table)
    failed = []
    if kind == "osgb":
        from ..scene.osgb import load_osgb
        sc, failed = load_osgb(sources[0], lod=lod, warn=LOG.warning)
    elif kind == "dsm":
        from ..scene.dsm import load_dsm
        sc = load_dsm(sources[0], ortho, origin)
    else:
        from ..scene.mesh import load_meshes
        sc = load_meshes(sources, up=up, scale=scale, origin=origin, crs=crs, class_table=table)
    with step_folder(out, "import") as out:
        sc.save(out, tile_m=tile_m)
    return {"kind": kind, "out": str(out), "triangles": sc.n_faces, "files": len(sc.meta.get("sources", [])),
            "origin": sc.meta.get("origin"), "bounds_xy": [round(v, 1) for v in sc.bounds_xy],
            "failed_tiles": failed}
