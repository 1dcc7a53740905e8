"""Arrays kept from one frame to the next, one set per thread.

On the virtual machines whugen runs on, the first touch of a fresh large array costs a page fault and a
zeroed page per 4 KiB (a 5376 x 5376 frame's 200 MB took up to 0.3 s): the render's output arrays, the
crop's and stereo's decoded frames and the PNG decoder's inflated bands therefore go into arrays kept and
reused. Each thread has its own, so a worker running two tasks at once in two threads (a Dask worker with
``--nthreads 2``) never shares an array between them; a kept array lives as long as its thread.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import threading

import numpy as np



def libc_function(name: str):
    """The C library's function ``name`` (ctypes), or None where there is no such library or function."""
    try:
        return getattr(ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), name)
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return None


_MALLOC_TRIM = libc_function("malloc_trim")


def release_freed_memory() -> None:
    """Hand the C heap's free pages back to the system (glibc's ``malloc_trim``; nothing elsewhere).

    Arrays of a few MB come from the heap, and the heap keeps what they free: a tiled store's piece atlases
    (about 1 MB each, a hundred of them a camera), once copied into the camera's atlas, would stay in the
    process's resident memory, beside what the frame needs next."""
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


class FrameBuffers:
    """``get(key, shape, dtype)``: this thread's array under ``key``, made anew only when the shape or dtype
    changes (its contents are whatever the last user left: the caller writes every element it reads)."""

    def __init__(self):
        self._local = threading.local()

    def _arrays(self) -> dict:
        arrays = getattr(self._local, "arrays", None)
        if arrays is None:
            arrays = self._local.arrays = {}
        return arrays

    def get(self, key, shape, dtype) -> np.ndarray:
        arrays = self._arrays()
        a = arrays.get(key)
        if a is None or a.shape != tuple(shape) or a.dtype != dtype:
            a = arrays[key] = np.empty(shape, dtype)
        return a

    def scratch(self, key, nbytes: int) -> np.ndarray:
        """At least ``nbytes`` uint8 of this thread's scratch under ``key`` (grown, never shrunk; a view of
        exactly ``nbytes`` is returned)."""
        arrays = self._arrays()
        a = arrays.get(key)
        if a is None or a.size < nbytes:
            a = arrays[key] = np.empty(max(nbytes, 2 * a.size if a is not None else nbytes), np.uint8)
        return a[:nbytes]

    def window(self, key, shape, dtype) -> np.ndarray:
        """An array of ``shape`` and ``dtype`` in this thread's scratch under ``key``: for windows whose size
        changes from one frame to the next (one kept allocation, grown to the largest)."""
        dtype = np.dtype(dtype)
        n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        return self.scratch(key, n).view(dtype).reshape(shape)
