"""A run that keeps only what it is asked to (a recipe's ``keep:``): the full-size set rendered block by
block, each block cut into units and pairs as soon as its frames allow, and the frames no later unit or
pair needs released, so the disk holds the kept sets and a few blocks of frames, never the whole set.

The sweep goes across the strips, one along-track position at a time (a block is one frame of every
strip): a five-view unit needs its strip neighbours and the nearest frame of the strips either side, a
stereo pair two neighbours of a strip, so a frame can go once the block after it is cut. What each step
still needs comes from the step itself (``partial`` cuts: :func:`whugen.steps.crop.crop`,
:func:`whugen.steps.stereo.stereo`), so a resume after a kill, or a damaged tile that must be cut again
from a frame already released, renders exactly the frames still wanted (a released frame rendered again
must give the bytes it was released with). The units and pairs are byte for byte those of a run that
keeps the full-size set; the set's own record (its render journal) keeps the size and SHA-256 of every
released file, so the cuts still name their source by content.
"""
from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..disk import DiskFull, folder_bytes
from ..dataset.fullset import FullSet
from ..formats.atomic import atomic_write_bytes
from ..formats.images import encode_rgb_png, read_rgb_png
from ..parallel import kept_workers
from .crop import crop
from .render import release_frames, released_frames, render_flight
from .stereo import stereo

LOG = logging.getLogger("whugen.stream")

#: what a recipe's ``keep:`` may name
KEEPABLE = ("fullsize", "mvs", "stereo", "layers")
#: the contact sheet's rows of frames released before the sheet is drawn
ROWS_DIR = ".contact_rows"


def block_workers(executor) -> int:
    """The tasks a step of ``executor`` runs at once (an external Dask cluster's are not known here: 1)."""
    if executor.uses_dask:
        return executor.dask_local or 1
    return executor.jobs


def sweep_blocks(plan, workers: int = 1) -> list[list[str]]:
    """The plan's frames in blocks, in the order a streaming run renders them: one frame of every strip at
    a time, sorted by the position along the strips (so frames that one unit or pair uses are near each
    other in the sweep whatever the strips' direction). A block holds as many frames as there are strips,
    rounded up to a multiple of ``workers``, so that no worker waits out a block's last round."""
    cams = {im.name: plan.camera(im) for im in plan.images}
    strips: dict[int, list] = {}
    for im in plan.images:
        strips.setdefault(im.strip, []).append(im)
    first = max(strips.values(), key=len)
    d = cams[first[-1].name].C_world[:2] - cams[first[0].name].C_world[:2]
    if not np.linalg.norm(d) > 0:
        d = np.array([1.0, 0.0])
    d = d / np.linalg.norm(d)
    order = sorted(plan.images, key=lambda im: (float(cams[im.name].C_world[:2] @ d), im.strip, im.index))
    workers = max(1, workers)
    n = -(-max(1, len(strips)) // workers) * workers
    return [[im.name for im in order[i:i + n]] for i in range(0, len(order), n)]


def peak_frames(plan, crop_cfg, stereo_cfg, layers=(), workers: int = 1) -> int:
    """The most full-size frames a streaming run of ``plan`` holds at once (what its estimate counts): two
    of the sweep's positions across the strips (the one being cut and the one before it, whose frames its
    pairs still read), one more for five-view units (their side views) and one for the visibility layer (a
    unit's every view at once), and what a block holds beyond one position (:func:`sweep_blocks`)."""
    strips = len({im.strip for im in plan.images})
    block = max(len(b) for b in sweep_blocks(plan, workers))
    n = 2 + (crop_cfg is not None) + ("visibility" in (layers or ()))
    return min(len(plan.images), n * strips + max(0, block - strips))


def run_streaming(scene_ref, plan, out: Path, settings, crop_cfg, stereo_cfg, *, executor, progress=None,
                  provenance=None, overwrite=False, scene_path=None, scene_zmin_m=None, loaded_scene=None,
                  contact=(), check_fullsize=True) -> dict:
    """Render ``plan`` into ``out/fullsize`` block by block, cut each block into ``out/mvs`` (``crop_cfg``)
    and ``out/stereo`` (``stereo_cfg``) as far as its frames allow, and release the frames no later task
    needs. Returns the render, crop and stereo totals and the full-size set's check report (before its last
    frames go); the frames named in ``contact`` get their contact sheet rows before they are released."""
    sweep = _Sweep(scene_ref, plan, Path(out), settings, crop_cfg, stereo_cfg, executor, progress, provenance,
                   overwrite, scene_path, scene_zmin_m, loaded_scene)
    with kept_workers():            # one set of processes (and one scene load each) for every block
        return sweep.run(tuple(contact), check_fullsize)


class _Sweep:
    """One streaming run: its steps called block after block with the same settings."""

    def __init__(self, scene_ref, plan, out, settings, crop_cfg, stereo_cfg, executor, progress, provenance,
                 overwrite, scene_path, scene_zmin_m, loaded_scene):
        self.plan, self.out, self.fsd = plan, out, out / "fullsize"
        self.settings, self.crop_cfg, self.stereo_cfg = settings, crop_cfg, stereo_cfg
        self.steps = dict(executor=executor, progress=progress, provenance=provenance)
        self.render_kw = dict(scene_zmin_m=scene_zmin_m, scene_path=scene_path, loaded_scene=loaded_scene)
        self.scene_ref, self.overwrite = scene_ref, overwrite
        self.totals = {"frames": len(plan.images), "rendered": 0, "seconds": 0.0}
        self.renders = self.cuts = 0
        self.crop = self.stereo = None
        self.made = {"crop": 0, "stereo": 0}        # units and pairs this run made, over its blocks

    def render(self, names, again=()):
        """The frames ``names`` not complete yet, and the released ones in ``again`` once more."""
        r = render_flight(self.scene_ref, self.plan, self.fsd, self.settings, **self.steps, **self.render_kw,
                          overwrite=self.overwrite and not self.renders, only=list(names), again=list(again))
        self.renders += 1
        self.totals["rendered"] += r["rendered"]
        self.totals["seconds"] += r["seconds"]

    def cut(self, verify=False) -> set:
        """Every crop and stereo task the frames on disk allow; the frames later tasks still need. The
        cuts' journals are verified (every file hashed) at the run's first block, and when asked: later
        blocks add only this run's own tasks to them."""
        first = not self.cuts
        self.cuts += 1
        kw = dict(**self.steps, overwrite=self.overwrite and first, partial=True, trusted=not (verify or first))
        pending = set()
        if self.crop_cfg is not None:
            self.crop = crop(self.fsd, self.out / "mvs", self.crop_cfg, **kw)
            self.made["crop"] += self.crop["cropped"]
            self.crop.update(cropped=self.made["crop"], skipped=max(0, self.crop["units"] - self.made["crop"]))
            pending |= self.crop["pending"]
        if self.stereo_cfg is not None:
            self.stereo = stereo(self.fsd, self.out / "stereo", self.stereo_cfg, **kw)
            self.made["stereo"] += self.stereo["made"]
            self.stereo.update(made=self.made["stereo"], skipped=max(0, self.stereo["pairs"] - self.made["stereo"]))
            pending |= self.stereo["pending"]
        return pending

    def cut_block(self) -> set:
        """:meth:`cut`, and where the cuts want frames released before (a damaged tile, a resume), those
        frames rendered again (to the bytes they had) and cut again."""
        pending = self.cut()
        for _ in range(3):
            again = sorted(set(pending) & set(released_frames(self.fsd)))
            if not again:
                return pending
            LOG.info(f"stream: {len(again)} released frames are needed again ({', '.join(again[:3])}"
                     f"{', ...' if len(again) > 3 else ''}): rendering them again")
            self.render(again, again)
            pending = self.cut(verify=True)     # the tasks found damaged are found again, and done again
        raise WhugenError(f"{self.fsd}: frames {', '.join(again[:3])} were rendered again but the cuts still want "
                          "them: run again with --overwrite")

    def run(self, contact, check_fullsize) -> dict:
        from ..dataset.check import check
        from ..report import contact_row, contact_sheet
        fsd, blocks = self.fsd, sweep_blocks(self.plan, block_workers(self.steps["executor"]))
        rows_dir = self.out / ROWS_DIR
        rows_dir.mkdir(parents=True, exist_ok=True)
        rep, peak = None, 0
        # the full-size set is checked at the end on its last block's frames, each against its first
        # source (viewpair.txt): those sources are held until then
        hold = _first_sources(self.plan, blocks[-1], self.settings.n_views) if check_fullsize else set()
        for i, block in enumerate(blocks):
            last = i == len(blocks) - 1
            try:
                self.render(block)
                pending = self.cut_block()
            except DiskFull as e:
                raise self._run_full(e, i, len(blocks)) from None
            if last and pending:
                raise WhugenError(f"{self.out}: every frame is rendered, but {len(pending)} frames are still wanted "
                                  f"by the cuts ({', '.join(sorted(pending)[:3])}): a bug; run again with --overwrite")
            if last and check_fullsize:     # the frames the check measures, rendered again where released
                back = sorted((set(block) | hold) & set(released_frames(fsd)))
                if back:
                    self.render(back, back)
            fs = FullSet.open(fsd, verify=False, planned=True)
            there = [n for n in fs.names if fs.present(n)]
            peak = max(peak, len(there))
            if last and check_fullsize:     # the set's check, on the frames still there
                rep = check(fsd)
            go = [n for n in there if n not in pending and (last or n not in hold)]
            for n in go:
                if n in contact and not (rows_dir / f"{n}.png").is_file():
                    atomic_write_bytes(rows_dir / f"{n}.png", encode_rgb_png(contact_row(fsd, n)))
            if go:
                freed = release_frames(fsd, go)
                LOG.info(f"stream: block {i + 1} of {len(blocks)}: {len(go)} frames released "
                         f"({freed / 1e6:.0f} MB), {len(there) - len(go)} kept for the next block")
        _rewrite_manifest(fsd)
        rows = {n: read_rgb_png(rows_dir / f"{n}.png") for n in contact if (rows_dir / f"{n}.png").is_file()}
        if contact and len(rows) == len(contact):
            contact_sheet(fsd, list(contact), self.out / "contact_sheet.png", rows=rows)
        shutil.rmtree(rows_dir, ignore_errors=True)
        return {"render": self.totals, "crop": self.crop, "stereo": self.stereo, "check": rep,
                "peak_frames": peak}


    def _run_full(self, e: DiskFull, block: int, blocks: int) -> DiskFull:
        """A full disk in a block, said for the whole run: the frames made of all the plan's, what the run
        wrote, and about how much more the rest needs (the kept sets' bytes so far a frame, for the frames
        still to make)."""
        fs = FullSet.open(self.fsd, verify=False, planned=True)
        made = [n for n in fs.names if fs.present(n)] + list(released_frames(self.fsd))
        done, total = len(set(made)), len(self.plan.images)
        kept = sum(folder_bytes(self.out / d) for d in ("mvs", "stereo"))
        per_frame = (kept + folder_bytes(self.fsd)) / done if done else None
        return DiskFull(f"stream (block {block + 1} of {blocks})", "frame", done, total, e.err, self.out, per_frame)


def _first_sources(plan, names, n_views: int = 5) -> set[str]:
    """The first source view (as viewpair.txt lists it) of each of the frames ``names``."""
    k = min(n_views, len(plan.images))
    out = set()
    for n in names:
        srcs = plan.view_selection(n, k - 1)
        if srcs:
            out.add(srcs[0][0])
    return out


def _rewrite_manifest(fsd: Path) -> None:
    """The full-size set's manifest once its frames are released: the files still there, and the released
    ones (size, SHA-256) under ``released``, so that `whugen check --manifest` knows what went and why."""
    import json

    from ..formats.atomic import atomic_write_text
    from ..manifest import MANIFEST, StepRecord
    p = fsd / MANIFEST
    if not p.is_file():
        return
    doc = json.loads(p.read_text())
    gone = {rel: {"size": v[0], "sha256": v[1]} for files in StepRecord(fsd, "render").released().values()
            for rel, v in files.items()}
    doc["files"] = {rel: e for rel, e in doc.get("files", {}).items() if (fsd / rel).is_file()}
    doc["released"] = dict(sorted(gone.items()))
    atomic_write_text(p, json.dumps(doc, indent=1, sort_keys=True) + "\n")


def parse_keep(value, source: str = "--keep") -> tuple[str, ...]:
    """``keep:`` (a list, or a comma-separated string) as a tuple of KEEPABLE names; one-line errors."""
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(v, str) for v in value):
        raise WhugenError(f"{source}: expected a list of {', '.join(KEEPABLE)}, got {value!r}")
    bad = [v for v in value if v not in KEEPABLE]
    if bad:
        raise WhugenError(f"{source}: {bad[0]!r} is not something a run keeps (one of {', '.join(KEEPABLE)})")
    return tuple(dict.fromkeys(value))


__all__ = ["KEEPABLE", "block_workers", "parse_keep", "peak_frames", "run_streaming", "sweep_blocks"]
