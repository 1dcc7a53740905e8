"""What the steps that cut a full-size set (crop, stereo) record of their source, also while a streaming run
(whugen.steps.stream) renders that set block by block and releases the frames every cut has used.

A finished cut names every frame it was made from by content (``source_sha256`` and ``source_files``),
the same whether the set was rendered whole or streamed. While the set is still being rendered, the cut
names it by its render record instead (``streaming_from``: the digest of render.json, which names the
scene, the flight and the settings by content), and each frame it reads is verified as it is decoded.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from ..disk import Space, check_writable
from ..manifest import refuse_changed


def render_identity(fs) -> str:
    """The digest of the full-size set's render record (render.json): what determines every frame."""
    return hashlib.sha256((Path(fs.root) / "render.json").read_bytes()).hexdigest()


def complete(fs) -> bool:
    """True when every frame of ``fs`` is rendered (on disk, or released after use)."""
    return all(fs.present(n) or n in fs.released for n in fs.names)


def source_record(fs, settings: dict, old: dict | None, step: str, out, partial: bool) -> dict:
    """The record (crop.json, stereo.json) a cut of ``fs`` with ``settings`` writes, checked against the
    folder's ``old`` one: a cut of another set or with other settings is refused in one line. A cut of a
    set being streamed (``partial``) names the set by its render record until every frame is rendered."""
    final = not partial or complete(fs)
    doc = {"fullsize": str(fs.root), "settings": settings}
    if final:
        doc.update(source_sha256=fs.identity(), source_files=fs.source_files)
    if partial:
        stream_id = render_identity(fs)
        if old is not None and "streaming_from" in old:         # cut so far from a set being rendered
            refuse_changed(out, old, {**doc, "streaming_from": stream_id},
                           {"settings": "settings", "streaming_from": "full-size set"}, step)
            old = None
        if not final:
            doc["streaming_from"] = stream_id
    refuse_changed(out, old, doc, {"settings": "settings", "source_sha256": "full-size set"}, step)
    return doc


def cut_space(step: str, out, fs, cfg, estimate, executor, overwrite: bool, force: bool, partial: bool) -> Space:
    """The disk of a cut of ``fs`` into ``out`` (crop, stereo): ``estimate(fs, cfg, bytes a pixel)`` said and
    checked against the free space (:func:`whugen.disk.step_space`), the tiles measured as the tasks will
    write them; a streaming block's (``partial``) has no estimate of its own (:func:`block_space`)."""
    if partial:
        return block_space(out, step, overwrite)
    from ..disk import set_bytes_per_px, step_space
    from ..formats.png import png_level
    with png_level(executor.png_level):
        nbytes, basis = estimate(fs, cfg, set_bytes_per_px(fs, cfg.tile_w, cfg.tile_h))
    return step_space(step, out, nbytes, basis, overwrite, force, step)


def block_space(out, kind: str, overwrite: bool) -> Space:
    """A streaming block's disk for a step writing into ``out``: the folder's kind checked, and no estimate
    of its own (the run estimated its peak before it started)."""
    from ..formats.atomic import check_folder_kind
    check_folder_kind(out, kind, overwrite)
    check_writable(out)
    return Space(Path(out), None, True)

