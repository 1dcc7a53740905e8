"""Running many independent tasks: in this process (jobs=1) or in local worker processes.

Each worker process is started with ``spawn`` (numba's thread pools do not survive ``fork``), runs an
initializer once (to load the scene) and then tasks. numba threads are split between the workers.
Results come back in completion order; a progress bar (tqdm, on stderr) shows tasks done, rate and time
left unless ``quiet``.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterable

from tqdm import tqdm

_STATE: dict[str, Any] = {}


def _init_worker(threads: int, init: Callable | None, init_args: tuple):
    try:
        import numba
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    except Exception:  # noqa: BLE001 - numba is optional for non-render tasks
        pass
    _STATE.clear()
    if init is not None:
        _STATE["ctx"] = init(*init_args)


def _call(fn, task):
    return fn(_STATE.get("ctx"), task)


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_tasks(fn: Callable, tasks: Iterable, *, jobs: int = 1, init: Callable | None = None,
              init_args: tuple = (), desc: str = "tasks", unit: str = "task", quiet: bool = False):
    """Run ``fn(ctx, task)`` for every task, where ctx = init(*init_args) once per process.

    Yields (task, result) pairs as they finish. Exceptions propagate (the pool is shut down).
    """
    tasks = list(tasks)
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=quiet or not tasks, dynamic_ncols=True,
               mininterval=0.5)
    try:
        if jobs <= 1 or len(tasks) <= 1:
            ctx = init(*init_args) if init is not None else None
            for t in tasks:
                r = fn(ctx, t)
                bar.update(1)
                yield t, r
            return
        threads = max(1, cpu_count() // jobs)
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(threads, init, init_args)) as pool:
            futs = {pool.submit(_call, fn, t): t for t in tasks}
            try:
                for fut in as_completed(futs):
                    r = fut.result()
                    bar.update(1)
                    yield futs[fut], r
            except BaseException:
                for f in futs:
                    f.cancel()
                raise
    finally:
        bar.close()
