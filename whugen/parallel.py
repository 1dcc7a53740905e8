"""Running many independent tasks: in this process, in local worker processes, or on a Dask cluster.

One executor serves every step (frames for render, units for crop, pairs for stereo, tiles for sample):

* ``jobs=1``: in this process; ``jobs=N``: N local worker processes started with ``spawn`` (numba's thread
  pools do not survive ``fork``); numba threads are split between the workers;
* ``scheduler="tcp://host:8786"``: a running Dask distributed cluster; ``dask_local=N``: a Dask
  LocalCluster of N single-threaded worker processes on this machine.

Every process runs the step's initializer once (to load the scene) and then tasks; a task writes its own
files (on a cluster the output folder must be on a file system every worker shares). The same task gives
the same bytes on every executor. A task that raises, or whose worker dies, is tried again up to
``attempts`` times in all; a task that still fails is reported and the run goes on with the rest, then
raises :class:`TaskFailures` with a summary. A :class:`whugen.WhugenError` (bad input) is not retried. A full
disk (:mod:`whugen.disk`) is no task's failure but the end of the run: nothing more is started, the tasks in
flight end (a local process's are let finish; a cluster's are cancelled) and :class:`whugen.disk.DiskFull`
says what was written and what more is needed. As the first tasks land, the bytes they wrote refine the
step's estimate: a run that will not fit the free space is stopped then (``space.force`` goes on).
Results come back in completion order. The library never prints: a ``progress`` callback, called as
``progress(desc, done, total, unit)`` when the step starts and after every task, lets the caller show a bar
(the CLI draws tqdm bars with rate and time left).
"""
from __future__ import annotations

import contextlib
import ctypes
import hashlib
import multiprocessing as mp
import os
import pickle
import signal
import threading
import time
import uuid
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterable

from . import WhugenError
from .disk import DiskFull, Space, disk_full
from .formats.atomic import copy_task_context, recording
from .formats.png import png_level
from .settings import Int, Text, check_fields, setting

_STATE: dict[str, Any] = {}


@dataclass
class ExecutorConfig:
    """Where tasks run: ``jobs`` local processes, or a Dask cluster (``scheduler`` or ``dask_local``)."""

    jobs: int = setting(1, Int(1), "jobs")
    #: the zlib level of every PNG the tasks write (1-9; None: the writers' fast defaults); see
    #: whugen.formats.png.png_level
    png_level: int | None = setting(None, Int(1, 9, none=True), "--png-level")
    scheduler: str | None = setting(None, Text(none=True, what="a Dask scheduler address"), "the scheduler")
    dask_local: int | None = setting(None, Int(1, none=True), "--dask-local")
    attempts: int = setting(3, Int(1), "attempts")

    def validate(self):
        check_fields(self)
        if self.scheduler and self.dask_local:
            raise WhugenError("give either a Dask scheduler address or --dask-local, not both")

    @property
    def uses_dask(self) -> bool:
        return bool(self.scheduler or self.dask_local)

    @property
    def parallel(self) -> bool:
        return self.uses_dask or self.jobs > 1


class TaskFailures(WhugenError):
    """Tasks that failed every attempt; the message is one line naming them and their errors."""

    def __init__(self, desc: str, unit: str, failures: list[tuple[str, str]], total: int):
        self.failures = failures
        shown = "; ".join(f"{k}: {e}" for k, e in failures[:3]) + ("; ..." if len(failures) > 3 else "")
        super().__init__(f"{desc}: {len(failures)} of {total} {unit}s failed ({shown}); "
                         f"the other {total - len(failures)} are complete: fix the cause and re-run to finish")


def _set_threads(threads: int | None):
    if not threads:
        return
    try:
        import numba
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    except Exception:  # noqa: BLE001 - numba is optional for non-render tasks
        pass


PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux; elsewhere a no-op), so
    a worker never goes on writing frames for a run that was killed."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() == 1:       # the parent died before we asked
        os._exit(1)


def _init_worker(threads: int, init: Callable | None, init_args: tuple):
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the parent handles Ctrl-C and stops the pool
    _set_threads(threads)
    _STATE.clear()
    if init is not None:
        _STATE["ctx"] = init(*init_args)


def _recorded(fn, ctx, task, level=None):
    """fn(ctx, task) with every atomic write it makes noted: (result, [(path, size, sha256)]), its PNGs
    written at zlib ``level`` (None: the writers' defaults).

    The record belongs to this call alone (a context variable), whatever else runs in other threads."""
    with recording() as rec, png_level(level):
        r = fn(ctx, task)
    return r, rec.files


def thread_map(fn: Callable, items: Iterable, threads: int = 2) -> list:
    """[fn(x) for x in items] in ``threads`` threads (for work that releases the GIL: PNG encoding, I/O),
    each call in a copy of the caller's context so that its atomic writes are recorded with the task's."""
    items = list(items)
    if threads <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(threads) as ex:
        futs = [ex.submit(copy_task_context().run, fn, x) for x in items]
        return [f.result() for f in futs]


def ordered_map(fn: Callable, items: Iterable, threads: int = 2, ahead: int = 2):
    """fn(x) for x in items, yielded in order, computed in ``threads`` threads with at most ``ahead`` x
    ``threads`` results waiting (memory stays bounded however many items there are)."""
    items = list(items)
    if threads <= 1:
        yield from (fn(x) for x in items)
        return
    from collections import deque
    with ThreadPoolExecutor(threads) as ex:
        pending: deque = deque()
        it = iter(items)
        for x in it:
            pending.append(ex.submit(copy_task_context().run, fn, x))
            if len(pending) >= ahead * threads:
                break
        while pending:
            yield pending.popleft().result()
            nxt = next(it, _END)
            if nxt is not _END:
                pending.append(ex.submit(copy_task_context().run, fn, nxt))


_END = object()


def _call(fn, task, level=None):
    return _recorded(fn, _STATE.get("ctx"), task, level)


_DASK_CTX: dict[str, Any] = {}
_DASK_LOCK = threading.Lock()


def _dask_call(token: str, fn, init, init_args, threads, task, level=None, keep: int = 1):
    """A task on a Dask worker; the step's context is built once per worker process (whatever its number
    of threads: the first thread builds it, the others wait) and kept for the step's later tasks."""
    _set_threads(threads)           # numba's thread count is per calling thread
    with _DASK_LOCK:                # ``keep``: 1, or a few for a streaming run, whose steps take turns
        ctx = _context(_DASK_CTX, token, init, init_args, keep)
    return _recorded(fn, ctx, task, level)


def _context(cache: dict, token: str, init, init_args, keep: int):
    """The step context ``token`` of this process: kept in ``cache`` (the most recent last), built on its
    first task here, the least recently used going once ``keep`` are held."""
    if token in cache:
        cache[token] = cache.pop(token)
    else:
        while len(cache) >= keep:
            cache.pop(next(iter(cache)))
        cache[token] = init(*init_args) if init is not None else None
    return cache[token]


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _interruption(e: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM (a KeyboardInterrupt: :class:`whugen.cli.Terminated`) in an exception's chain, or
    None. A signal's handler that raises while compiled code returns to Python turns into a SystemError
    ("returned a result with an exception set") whose cause is the interrupt: a stop asked for, not a failed
    task to retry."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _error_text(e: BaseException) -> str:
    if isinstance(e, OSError) and getattr(e, "filename", None) and e.strerror:
        return f"{e.filename}: {e.strerror}"
    msg = str(e).splitlines()[0] if str(e) else ""
    return msg if isinstance(e, WhugenError) else f"{type(e).__name__}: {msg}" if msg else type(e).__name__


#: progress(desc, done, total, unit): a step reports how far it is (see the module docstring)
Progress = Callable[[str, int, int, str], None]


def run_tasks(fn: Callable, tasks: Iterable, *, jobs: int = 1, executor: ExecutorConfig | None = None,
              init: Callable | None = None, init_args: tuple = (), desc: str = "tasks", unit: str = "task",
              progress: Progress | None = None, key: Callable = str, record=None, space: Space | None = None):
    """Run ``fn(ctx, task)`` for every task, where ctx = init(*init_args) once per process.

    Yields (task, result) pairs as they finish; with ``record`` (a :class:`whugen.manifest.StepRecord`)
    each finished task's files go to the folder's journal and log. Raises :class:`TaskFailures` at the end
    when some tasks failed every attempt, :class:`whugen.disk.DiskFull` when the disk filled. ``space`` (a
    :class:`whugen.disk.Space`; default: the record's folder) is the disk the tasks write to.
    """
    ex = executor or ExecutorConfig(jobs=jobs)
    ex.validate()
    tasks = list(tasks)
    n_done = 0
    if progress is not None:
        progress(desc, 0, len(tasks), unit)
    failures: list[tuple[str, str]] = []
    full: list[OSError] = []            # the full disk that stopped the run
    done_bytes = 0
    if space is None and record is not None:
        space = Space(record.out)
    t0 = time.perf_counter()
    if record is not None and tasks:
        where = (f"Dask {ex.scheduler}" if ex.scheduler else f"Dask LocalCluster of {ex.dask_local}"
                 if ex.dask_local else f"{ex.jobs} local process{'es' if ex.jobs > 1 else ''}")
        record.log(f"{len(tasks)} {unit}s on {where}")

    def finished(t, files):
        nonlocal n_done, done_bytes
        n_done += 1
        done_bytes += sum(f[1] for f in files)
        if progress is not None:
            progress(desc, n_done, len(tasks), unit)
        if record is not None:
            try:
                record.done(key(t), files)
            except OSError as e:        # the journal itself found the disk full
                no_room = disk_full(e)
                if no_room is None:
                    raise
                full.append(no_room)
                raise stop_error() from None
        if space is not None and not full:
            space.refined(desc, unit, n_done, len(tasks) - n_done - len(failures), done_bytes)

    def failed(t, e, attempt, final):
        """Note a failed attempt; True when the task is not to be tried again."""
        no_room = disk_full(e)
        if record is not None:
            record.log(f"{key(t)} failed (attempt {attempt} of {ex.attempts}): {_error_text(e)}")
        if no_room is not None:
            if not full:
                full.append(no_room)
            return True
        if final:
            failures.append((str(key(t)), _error_text(e)))
        return final

    def stop_error():
        per = done_bytes / n_done if n_done else (space.per_task_bytes if space is not None else None)
        return DiskFull(desc, unit, n_done, len(tasks), full[0], space.out if space is not None else None, per)

    def stopped() -> bool:
        return bool(full)

    try:
        if ex.uses_dask:
            yield from _run_dask(fn, tasks, ex, init, init_args, desc, finished, failed, stopped)
        elif ex.jobs <= 1 or (len(tasks) <= 1 and _KEPT_POOL is None):     # kept workers hold their contexts
            ctx = init(*init_args) if init is not None else None
            for t in tasks:
                if stopped():
                    break
                for attempt in range(1, ex.attempts + 1):
                    try:
                        r, files = _recorded(fn, ctx, t, ex.png_level)
                    except (KeyboardInterrupt, SystemExit):
                        raise
                    except Exception as e:  # noqa: BLE001 - reported, retried
                        stop = _interruption(e)
                        if stop is not None:        # SIGTERM or Ctrl-C inside a compiled call: stop
                            raise stop from None
                        if failed(t, e, attempt, isinstance(e, WhugenError) or attempt == ex.attempts):
                            break
                        continue
                    finished(t, files)
                    yield t, r
                    break
        else:
            yield from _run_local(fn, tasks, ex, init, init_args, finished, failed, stopped)
    finally:
        if record is not None and tasks:      # what was done, not what was asked: a stopped run says so
            left = len(tasks) - n_done - len(failures)
            record.log(f"{n_done} of {len(tasks)} {unit}s done in {time.perf_counter() - t0:.1f} s"
                       + (f", {len(failures)} failed" if failures else "")
                       + (f", {left} not run (stopped)" if left > 0 else ""))
    if full:
        raise stop_error()
    if failures:
        raise TaskFailures(desc, unit, failures, len(tasks))


#: the local worker processes kept from step to step inside :func:`kept_workers` (None outside it)
_KEPT_POOL: dict | None = None
#: a kept worker's step contexts: token -> ctx, the most recent last (a few steps take turns in a streaming
#: run: render, crop, stereo)
_KEPT_CTX: dict[str, Any] = {}
KEPT_CONTEXTS = 4


@contextlib.contextmanager
def kept_workers():
    """Inside it, local processes outlive the steps that start them: each later ``run_tasks`` with the same
    number of jobs reuses them, and a step's context (``init(*init_args)``: a loaded scene, an open set) is
    built once per process and kept for its later calls. A streaming run (whugen.steps.stream) calls each
    step once a block; without this every call would start its processes and load its scene again."""
    global _KEPT_POOL
    outer = _KEPT_POOL
    _KEPT_POOL = {"pool": None, "jobs": None, "dask": None}
    try:
        yield
    finally:
        if _KEPT_POOL["pool"] is not None:
            _KEPT_POOL["pool"].shutdown(wait=True)
        _close_kept_dask(_KEPT_POOL)
        _KEPT_POOL = outer


def _close_kept_dask(kept: dict) -> None:
    if kept.get("dask") is not None:
        client, cluster, _ = kept["dask"]
        kept["dask"] = None
        client.close()
        if cluster is not None:
            cluster.close()


def _context_token(init, init_args) -> str:
    """A step's context by content: the same init and arguments give the same token."""
    return hashlib.sha256(pickle.dumps((getattr(init, "__module__", ""), getattr(init, "__qualname__", ""),
                                        init_args))).hexdigest()


def _kept_call(token: str, fn, init, init_args, task, level=None):
    """A task on a kept worker: its step's context built on the first of its tasks this process runs."""
    return _recorded(fn, _context(_KEPT_CTX, token, init, init_args, KEPT_CONTEXTS), task, level)


def _run_local(fn, tasks, ex, init, init_args, finished, failed, stopped):
    """Local processes with at most ``jobs`` tasks in flight, so a dead worker costs only those an attempt;
    once ``stopped()`` (a full disk) nothing more is started and the tasks in flight are let end."""
    threads = max(1, cpu_count() // ex.jobs)
    pending = deque(tasks)
    attempts: dict[int, int] = {}
    kept = _KEPT_POOL
    if kept is not None and kept["jobs"] not in (None, ex.jobs):
        _stop_pool(kept["pool"])
        kept["pool"] = None
    token = _context_token(init, init_args) if kept is not None else None

    def pool():
        if kept is None:
            return ProcessPoolExecutor(max_workers=ex.jobs, mp_context=mp.get_context("spawn"),
                                       initializer=_init_worker, initargs=(threads, init, init_args))
        if kept["pool"] is None:
            kept["pool"] = ProcessPoolExecutor(max_workers=ex.jobs, mp_context=mp.get_context("spawn"),
                                               initializer=_init_worker, initargs=(threads, None, ()))
            kept["jobs"] = ex.jobs
        return kept["pool"]

    def submit(t):
        if kept is None:
            return p.submit(_call, fn, t, ex.png_level)
        return p.submit(_kept_call, token, fn, init, init_args, t, ex.png_level)

    def renew(old):
        _stop_pool(old)
        if kept is not None:
            kept["pool"] = None
        return pool()

    p = pool()
    inflight = {}
    try:
        while pending or inflight:
            broken = False
            while pending and len(inflight) < ex.jobs and not stopped():
                t = pending.popleft()
                try:
                    inflight[submit(t)] = t
                except BrokenProcessPool:     # a worker died since the last wait: not this task's fault
                    pending.appendleft(t)
                    broken = True
                    break
            done, _ = wait(inflight, return_when=FIRST_COMPLETED) if inflight else (set(), set())
            for fut in done:
                t = inflight.pop(fut)
                try:
                    r, files = fut.result()
                except Exception as e:  # noqa: BLE001 - reported, retried
                    broken |= isinstance(e, BrokenProcessPool)
                    n = attempts[id(t)] = attempts.get(id(t), 0) + 1
                    final = (isinstance(e, WhugenError) and not isinstance(e, BrokenProcessPool)) or n >= ex.attempts
                    if not failed(t, e, n, final):
                        pending.append(t)
                    continue
                finished(t, files)
                yield t, r
            if stopped():
                pending.clear()
            if broken:          # a worker died: every task in flight failed with it; start a fresh pool
                for fut, t in list(inflight.items()):
                    inflight.pop(fut)
                    n = attempts[id(t)] = attempts.get(id(t), 0) + 1
                    if not failed(t, BrokenProcessPool("a worker process died"), n, n >= ex.attempts):
                        pending.append(t)
                p = renew(p)
    except BaseException:
        for f in inflight:
            f.cancel()
        _stop_pool(p)
        if kept is not None:
            kept["pool"] = None
        raise
    if kept is None:
        p.shutdown(wait=True)


def _stop_pool(p: ProcessPoolExecutor) -> None:
    """Stop a pool now: its workers are terminated, not left to finish (and write) their tasks."""
    procs = list(getattr(p, "_processes", {}).values())
    for pr in procs:
        try:
            pr.terminate()
        except (OSError, AttributeError):
            pass
    p.shutdown(wait=False, cancel_futures=True)
    for pr in procs:
        try:
            pr.join(5)
        except (OSError, AssertionError, AttributeError):
            pass


def dask_client(ex: ExecutorConfig):
    """(client, cluster or None) for an executor config; one-line errors when Dask is missing or away."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise WhugenError("a Dask cluster needs dask[distributed]: pip install 'whugen[dask]'") from None
    import logging
    # a worker that dies this many times under one task gets it marked failed (KilledWorker)
    dask.config.set({"distributed.scheduler.allowed-failures": max(0, ex.attempts - 1)})
    if ex.scheduler:
        try:
            return Client(ex.scheduler, timeout=20), None
        except Exception as e:  # noqa: BLE001 - bad addresses raise ValueError, TypeError, OSError, ...
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise WhugenError(f"cannot reach the Dask scheduler at {ex.scheduler!r}: {msg} "
                              "(expected an address like tcp://host:8786)") from None
    # the scheduler's HTTP server on a free port (its default, 8787, may be another cluster's: distributed
    # then warns on stderr); whugen reports failed tasks itself
    cluster = LocalCluster(n_workers=ex.dask_local, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


def _run_dask(fn, tasks, ex, init, init_args, desc, finished, failed, stopped):
    kept = _KEPT_POOL
    owned = kept is None or not ex.dask_local
    if owned:
        client, cluster = dask_client(ex)
    else:                                       # inside kept_workers: one LocalCluster for every step
        if kept.get("dask") is None or kept["dask"][2] != ex.dask_local:
            _close_kept_dask(kept)
            kept["dask"] = (*dask_client(ex), ex.dask_local)
        client, cluster = kept["dask"][0], None
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})) or (ex.dask_local or 1))
        threads = max(1, cpu_count() // n_workers) if ex.dask_local else None
        run = uuid.uuid4().hex
        # a streaming run's steps come back block after block: their contexts are kept on the workers
        token = _context_token(init, init_args) if _KEPT_POOL is not None else run
        futs = {}

        def submit(i, t, attempt):
            f = client.submit(_dask_call, token, fn, init, init_args, threads, t, ex.png_level,
                              KEPT_CONTEXTS if _KEPT_POOL is not None else 1,
                              key=f"{desc}-{run}-{i}-{attempt}", pure=False)
            futs[f] = (i, t, attempt)
            return f

        for i, t in enumerate(tasks):
            submit(i, t, 1)
        try:
            yield from _collect_dask(futs, submit, finished, failed, ex, stopped)
            if stopped():
                client.cancel(list(futs), force=True)
        except BaseException:
            client.cancel(list(futs), force=True)     # nothing of this run goes on writing on the cluster
            raise
    finally:
        if owned:
            client.close()
            if cluster is not None:
                cluster.close()


def _collect_dask(futs, submit, finished, failed, ex, stopped):
    """Results as they come. A task that raised is submitted again until it has had ``attempts`` tries (a
    WhugenError and a full disk are not), and so is one whose result was lost with its worker after it
    finished; once ``stopped()`` (a full disk) the rest are left to the caller to cancel."""
    from distributed import as_completed

    queue = as_completed(list(futs))
    for fut in queue:
        if stopped():
            return
        i, t, attempt = futs.pop(fut)
        if fut.status == "error":
            e = fut.exception()         # KilledWorker: it took down workers as often as it may (allowed-failures)
            final = isinstance(e, WhugenError) or type(e).__name__ == "KilledWorker" or attempt >= ex.attempts
            if not failed(t, e, attempt, final):
                queue.add(submit(i, t, attempt + 1))
            continue
        try:
            r, files = fut.result()
        except Exception as e:  # noqa: BLE001 - lost with a worker, or cancelled
            if not failed(t, e, attempt, attempt >= ex.attempts):
                queue.add(submit(i, t, attempt + 1))
            continue
        finished(t, files)
        yield t, r
