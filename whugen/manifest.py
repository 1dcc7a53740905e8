"""Manifests, journals and logs of output folders: what was written, with its size and SHA-256.

Every step (import, render, crop, stereo, sample) keeps three things in its output folder:

* ``.journal.jsonl``: one line per finished task (its key and the files it wrote, with size and SHA-256),
  appended as tasks finish, so a run killed part-way knows exactly what is complete;
* ``manifest.json``: at the end of a step, every file in the folder with its size and SHA-256, the step,
  its settings, the recipe, the seed and the whugen version (no times: the same recipe and seed give the
  same manifest);
* ``whugen.log``: a timestamped line per task and event (appended; times live only here).

A re-run checks the journal's files against the disk (size and SHA-256) and redoes any task whose files
are missing or changed; ``whugen check --manifest`` verifies a folder against its manifest.
"""
from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import os
import time
from pathlib import Path

from . import WhugenError, __version__
from .formats.atomic import LOCK_NAME, TMP_MARK, atomic_write_text, sweep_temporaries

MANIFEST = "manifest.json"
JOURNAL = ".journal.jsonl"
LOG = "whugen.log"
#: files a folder's manifest never lists: itself, the journal, the log, and what `whugen check` and
#: `whugen validate` add afterwards
UNLISTED = {MANIFEST, JOURNAL, LOG, LOCK_NAME, "check_report.json", "check.png", "validate_report.json",
            "validate_errors.png"}


def _is_entry(v) -> bool:
    """A journal file entry: [size, sha256 hex]."""
    return (isinstance(v, list) and len(v) == 2 and isinstance(v[0], int) and not isinstance(v[0], bool)
            and isinstance(v[1], str) and len(v[1]) == 64)


def file_digest(path, chunk: int = 1 << 22) -> tuple[int, str]:
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
            n += len(b)
    return n, h.hexdigest()


def listed_files(root: Path) -> list[str]:
    """Every file under ``root`` a manifest lists, as sorted POSIX paths relative to ``root``."""
    out = []
    top = os.fspath(root)
    for dirpath, dirnames, filenames in os.walk(top):
        dirnames.sort()
        rel = os.path.relpath(dirpath, top)
        prefix = "" if rel == "." else rel.replace(os.sep, "/") + "/"
        for fn in filenames:
            if TMP_MARK in fn or (not prefix and fn in UNLISTED):
                continue
            out.append(prefix + fn)
    return sorted(out)


def step_meta(settings, seed, provenance: dict | None = None) -> dict:
    """What a manifest records besides its files: the step's settings, the scene's seed and the caller's
    provenance (the recipe, its seed); no times and no paths of this run."""
    return {"settings": settings, "seed": seed, **(provenance or {})}


class StepRecord:
    """The journal, log and manifest of one step writing into ``out``."""

    def __init__(self, out, step: str, meta: dict | None = None):
        self.out = Path(out)
        self.step = step
        self.meta = dict(meta or {})
        self.journal_path = self.out / JOURNAL
        self.log_path = self.out / LOG
        self._journal = None
        self._logf = None
        #: more fields for the lines :meth:`done` writes (the render's PNG level: a released frame made
        #: again must come out as the bytes it was released with)
        self.line_extra: dict = {}

    # ------------------------------------------------------------------ journal
    def _lines(self):
        """The journal's lines as dicts with a task key (a line cut short by a crash, or damaged, is left
        out: its task is simply redone)."""
        try:
            lines = self.journal_path.read_text(encoding="utf-8", errors="replace").splitlines()
        except FileNotFoundError:
            return
        for ln in lines:
            try:
                e = json.loads(ln)
            except ValueError:
                continue
            if isinstance(e, dict) and "task" in e:
                yield e

    def entries(self) -> dict[str, dict]:
        """task key -> {relative path: [size, sha256]} of the journal (the last line of a key wins; a line
        cut short by a crash is ignored)."""
        found = {}
        for e in self._lines():
            files = e.get("files")
            if not isinstance(files, dict) or not all(_is_entry(v) for v in files.values()):
                continue            # not a line this version wrote: its task is simply redone
            found[str(e["task"])] = files
        return found

    def last_lines(self) -> dict[str, dict]:
        """task key -> the last readable journal line of that key, as it was written."""
        return {str(e["task"]): e for e in self._lines()}

    def released(self) -> dict[str, dict]:
        """task key -> {relative path: [size, sha256]} of the files :meth:`release` removed from a task that
        stays done (the last line of a key wins: a task done again after its release holds its files)."""
        found: dict[str, dict] = {}
        for e in self._lines():
            gone = e.get("released")
            if isinstance(gone, dict) and all(_is_entry(v) for v in gone.values()):
                found[str(e["task"])] = gone
            else:
                found.pop(str(e["task"]), None)
        return found

    def release(self, key, rels) -> int:
        """Remove the files ``rels`` of the done task ``key`` to free their disk, the task staying done: the
        journal keeps their sizes and SHA-256 (so what was made from them still names them by content) and
        the task's other files. The journal line comes first, then the files go (a kill between the two
        leaves files that a later release removes). Returns the bytes freed."""
        files = self.entries().get(str(key))
        if files is None:
            raise WhugenError(f"{self.out}: task {key} is not done; only a done task's files can be released")
        rels = [r for r in rels if r in files]
        gone = {**self.released().get(str(key), {}), **{r: files[r] for r in rels}}
        left = {r: v for r, v in files.items() if r not in gone}
        kept = {k: v for k, v in self.last_lines().get(str(key), {}).items() if k not in ("task", "files", "released")}
        if self._journal is None:
            self._journal = open(self.journal_path, "a", encoding="utf-8")
        self._journal.write(json.dumps({**kept, "task": str(key), "files": left, "released": gone}, sort_keys=True)
                            + "\n")
        self._journal.flush()
        os.fsync(self._journal.fileno())
        freed = 0
        for r in rels:
            try:
                freed += os.stat(self.out / r).st_size
                os.unlink(self.out / r)
            except FileNotFoundError:
                pass
        self.log(f"{key} released ({len(rels)} files)")
        return freed

    def damaged(self) -> set[str]:
        """Keys of journaled tasks whose files are missing or differ (size, then SHA-256) from the journal."""
        bad = set()
        for key, files in self.entries().items():
            for rel, (size, sha) in files.items():
                p = self.out / rel
                try:
                    if p.stat().st_size != size or file_digest(p)[1] != sha:
                        bad.add(key)
                        break
                except FileNotFoundError:
                    bad.add(key)
                    break
        return bad

    def reset(self) -> None:
        """Forget every task of the journal (the step is being made again from scratch)."""
        if self._journal is not None:
            self._journal.close()
            self._journal = None
        atomic_write_text(self.journal_path, "")

    def done(self, key, files, info: str = "") -> None:
        """Note a finished task: ``files`` are (absolute path, size, sha256) as atomic writes recorded them."""
        rel = {}
        top = os.path.join(os.path.abspath(self.out), "")
        for path, size, sha in files:
            path = os.path.abspath(path)
            if path.startswith(top):          # files written outside this folder are not its own
                rel[path[len(top):].replace(os.sep, "/")] = [size, sha]
        if self._journal is None:
            self._journal = open(self.journal_path, "a", encoding="utf-8")
        self._journal.write(json.dumps({**self.line_extra, "task": str(key), "files": rel}, sort_keys=True) + "\n")
        self._journal.flush()
        os.fsync(self._journal.fileno())
        self.log(f"{key} done" + (f" ({info})" if info else ""))

    # ------------------------------------------------------------------ log
    def log(self, msg: str) -> None:
        if self._logf is None:
            self.out.mkdir(parents=True, exist_ok=True)
            self._logf = open(self.log_path, "a", encoding="utf-8")
        self._logf.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {self.step}: {msg}\n")
        self._logf.flush()

    def close(self) -> None:
        for f in (self._journal, self._logf):
            if f is not None:
                f.close()
        self._journal = self._logf = None

    # ------------------------------------------------------------------ manifest
    def finalise(self) -> Path:
        """Write ``manifest.json``: every file in the folder, hashed where the journal does not already
        know it (same size). Call it when every task of the step is done: it first removes the temporary
        files of workers that died mid-write."""
        # every task is done: what a worker killed mid-write left behind is garbage
        swept = sweep_temporaries(self.out)
        if swept:
            self.log(f"removed {swept} temporary files left by killed workers")
        known = {}
        for files in self.entries().values():
            known.update(files)
        files = {}
        top = os.fspath(self.out)
        for rel in listed_files(self.out):
            p = os.path.join(top, rel)
            size = os.stat(p).st_size
            k = known.get(rel)
            files[rel] = {"size": size, "sha256": k[1] if k and k[0] == size else file_digest(p)[1]}
        doc = {"whugen_manifest": 1, "whugen_version": __version__, "step": self.step, **self.meta,
               "files": files}
        path = atomic_write_text(self.out / MANIFEST, json.dumps(doc, indent=1, sort_keys=True) + "\n")
        self.log(f"manifest: {len(files)} files")
        return path


def content_digests(folder, rels) -> dict[str, str]:
    """``rel -> sha256`` of files of ``folder`` (the step that wrote it knows them): from its journal, and
    its manifest, where they still describe the file on disk (the same size, and not written after the
    record was: a file changed by hand since is caught by its time), hashed from the file otherwise. A
    re-render journals every frame it makes again, so a frame remade since the manifest is known by its
    new content; a file the journal released (:meth:`StepRecord.release`) by the content it had; any
    other missing file is a one-line error naming it."""
    folder = Path(folder)
    known: dict[str, tuple[int, str, int]] = {}      # rel -> (size, sha256, the record's mtime_ns)
    mp = folder / MANIFEST
    try:
        doc = json.loads(mp.read_text())
        t = mp.stat().st_mtime_ns
        for rel, e in doc.get("files", {}).items():
            if isinstance(e, dict) and isinstance(e.get("size"), int) and isinstance(e.get("sha256"), str):
                known[rel] = (e["size"], e["sha256"], t)
    except (OSError, ValueError, AttributeError):
        pass
    jp = folder / JOURNAL
    gone: dict[str, str] = {}
    if jp.is_file():
        t = jp.stat().st_mtime_ns
        record = StepRecord(folder, "")
        for files in record.entries().values():
            for rel, (size, sha) in files.items():
                known[rel] = (size, sha, t)
        for files in record.released().values():
            gone.update({rel: sha for rel, (_, sha) in files.items()})
    out = {}
    for rel in rels:
        p = folder / rel
        try:
            st = p.stat()
        except OSError:
            if rel in gone:         # released after use (a streaming run): known by the content it had
                out[rel] = gone[rel]
                continue
            raise WhugenError(f"{p}: missing (the set is incomplete)") from None
        k = known.get(rel)
        out[rel] = k[1] if k and k[0] == st.st_size and st.st_mtime_ns <= k[2] else file_digest(p)[1]
    return out


def digest_of(files: dict[str, str]) -> str:
    """One SHA-256 of a ``rel -> sha256`` map (the order of its keys does not matter)."""
    h = hashlib.sha256()
    for rel in sorted(files):
        h.update(f"{rel}\0{files[rel]}\n".encode())
    return h.hexdigest()


def read_manifest(folder) -> dict:
    p = Path(folder) / MANIFEST
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise WhugenError(f"{p}: no manifest (written when an import, render, crop, stereo or sample step finishes)") from None
    except ValueError as e:
        raise WhugenError(f"{p}: not a JSON manifest: {e}") from None
    if not isinstance(doc, dict) or "files" not in doc:
        raise WhugenError(f"{p}: not a whugen manifest (no 'files')")
    files = doc["files"]
    if not isinstance(files, dict) or not all(
            isinstance(e, dict) and isinstance(e.get("size"), int) and isinstance(e.get("sha256"), str)
            for e in files.values()):
        raise WhugenError(f"{p}: not a whugen manifest ('files' must map each path to its size and sha256)")
    return doc


def verify_manifest(folder) -> dict:
    """Every listed file present with its size and SHA-256; files the manifest does not list are named."""
    folder = Path(folder)
    doc = read_manifest(folder)
    missing, changed = [], []
    for rel, e in sorted(doc["files"].items()):
        p = folder / rel
        if not p.is_file():
            missing.append(rel)
            continue
        size, sha = file_digest(p)
        if size != e["size"] or sha != e["sha256"]:
            changed.append(rel)
    extra = [r for r in listed_files(folder) if r not in doc["files"]]
    temporaries = [str(p.relative_to(folder)) for p in folder.rglob(f".*{TMP_MARK}*")]
    gone = doc.get("released") if isinstance(doc.get("released"), dict) else {}
    return {"folder": str(folder), "step": doc.get("step"), "files": len(doc["files"]), "missing": missing,
            "changed": changed, "extra": extra, "temporaries": temporaries, "released": len(gone),
            "ok": not missing and not changed and not temporaries}


def format_verification(v: dict) -> str:
    head = (f"{v['folder']}: manifest of {v['step']}: {v['files']} files, {len(v['missing'])} missing, "
            f"{len(v['changed'])} changed, {len(v['extra'])} not listed, {len(v['temporaries'])} temporary: "
            + ("ok" if v["ok"] else "FAIL"))
    if v.get("released"):       # a streaming run's full-size set: the pixels it removed once used
        head += (f" ({v['released']} files released after use by a run that kept no full-size set; the record "
                 "keeps their sizes and SHA-256)")
    lines = [head]
    for k in ("missing", "changed", "temporaries"):
        for rel in v[k][:10]:
            lines.append(f"  {k}: {rel}")
    return "\n".join(lines)


# ------------------------------------------------------------------ what a folder holds
def read_json_record(path: Path, what: str) -> dict | None:
    """A step's JSON record of a folder (render.json, crop.json, ...), None when absent; one-line errors
    for a damaged one."""
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise WhugenError(f"{path}: unreadable {what} record ({str(e).splitlines()[0]}); use --overwrite to "
                          "make the folder again, or another folder") from None
    if not isinstance(doc, dict):
        raise WhugenError(f"{path}: not a whugen {what} record; use --overwrite or another folder")
    return doc


def kept_report(out: Path, kind: str, key: str, name: str, damaged: set, overwrite: bool) -> dict | None:
    """``out/reports/<kind>/<name>.json``, the report a finished task wrote last, or None when the task must
    run (again): ``overwrite``, its journal key ``"<key> <name>"`` among the damaged, or no readable report."""
    p = Path(out) / "reports" / kind / f"{name}.json"
    if overwrite or f"{key} {name}" in damaged or not p.exists():
        return None
    try:
        return json.loads(p.read_text())
    except ValueError:
        return None


#: the option that sets a recorded setting, where its name differs (a refusal names what the user typed)
OPTION_OF = {"lighting": "--sun", "haze": "--haze", "sensor": "--sensor", "texture_filter": "--filter",
             "antialias": "--antialias", "layers": "--layers", "depth_interval_m": "--interval",
             "renderer": "--renderer", "far_m": "--far", "float_depth": "--float-depth", "lens": "--lens",
             "background_rgb": "--background", "n_views": "--views", "views": "--views", "tile_w": "--tile-size",
             "tile_h": "--tile-size", "stride_x": "--stride", "stride_y": "--stride", "pairs": "--pairs",
             "depth_range": "--depth-range", "fixed_range_m": "--fixed-range", "split": "--split",
             "margin_intervals": "--margin", "min_overlap": "--min-overlap", "min_share": "--min-share",
             "n_sources": "--n-sources", "photos": "--photos",
             "area_filter": "--filter area's method, from another whugen version",
             "radiometry": "the radiometry (linear light), from another whugen version",
             "response": "--response", "response_sha256": "--response (the table's content)",
             "exposure_stops": "--exposure"}
#: recorded methods, not options: news only where nothing else changed
_METHOD_KEYS = ("area_filter", "radiometry")


#: set while a recipe runs (:func:`recipe_naming`): a refusal then names the recipe's keys the user edited
#: (render.antialias, crop.tile_w), not the command line's options
_RECIPE_NAMING: contextvars.ContextVar = contextvars.ContextVar("whugen_recipe_naming", default=False)
#: a recipe's section for the steps whose section is not named after them, and the recipe's top-level
#: blocks among a render's settings
_RECIPE_SECTION = {"point sampling": "points", "omvs": "crop"}
_RECIPE_TOP = {"lighting": "lighting", "sensor": "sensor"}


@contextlib.contextmanager
def recipe_naming():
    """Refusals inside the block name recipe keys (``render.antialias``), as `whugen run` reads them."""
    token = _RECIPE_NAMING.set(True)
    try:
        yield
    finally:
        _RECIPE_NAMING.reset(token)


def _setting_name(key: str, step: str) -> str:
    """What the user changed to change the recorded setting ``key`` of ``step``: an option, or a recipe key."""
    if key in _METHOD_KEYS or not _RECIPE_NAMING.get():
        return OPTION_OF.get(key, key)
    if step == "render" and key in _RECIPE_TOP:
        return _RECIPE_TOP[key]
    return f"{_RECIPE_SECTION.get(step, step)}.{key}"


def refuse_changed(out: Path, old: dict | None, new: dict, fields: dict[str, str], step: str) -> None:
    """Refuse a re-run into ``out`` whose inputs differ from what the folder holds (``fields``: record key ->
    what it is, e.g. "plan_sha256" -> "flight")."""
    if old is None:
        return
    changed = [what for key, what in fields.items() if old.get(key) != new.get(key)]
    if changed:
        named = []
        for key in fields:
            a, b = old.get(key), new.get(key)
            if isinstance(a, dict) and isinstance(b, dict) and a != b:
                diff = [k for k in sorted(set(a) | set(b), key=str) if a.get(k) != b.get(k)]
                # the area filter's method is news only where nothing else changed: it is recorded or not by
                # the filter, the antialiasing and the renderer, which the user changed instead
                if any(k not in _METHOD_KEYS for k in diff):
                    diff = [k for k in diff if k not in _METHOD_KEYS]
                named += [_setting_name(k, step) for k in diff]
        named = list(dict.fromkeys(named))
        said = {"settings": "made with other settings", "source or settings": "made from another source or with "
                "other settings"}
        changed = [said[what] + (f" ({', '.join(named)})" if named else "") if what in said else f"of another {what}"
                   for what in changed]
        detail = ""
        a, b = old.get("source_files"), new.get("source_files")
        if isinstance(a, dict) and isinstance(b, dict) and a != b:
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            detail = (f" (changed since: {', '.join(diff[:3])}" + (f" and {len(diff) - 3} more" if len(diff) > 3 else "")
                      + ")")
        raise WhugenError(f"{out}: already holds a {step} {' and '.join(changed)}{detail}; use --overwrite "
                          "to make it again from these inputs, or another output folder")
