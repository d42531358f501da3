"""What the explorer's process gives back to the system: glibc's freed heap, and the pages that loading torch's
CUDA libraries touched on a machine that has no GPU.

No torch here: :func:`limit_malloc_arenas` must run before torch and viser start their threads.
``benchmarks/explorer_memory.py`` measures what each of these saves (``docs/benchmarks.md``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import re
import threading
from collections.abc import Callable
from pathlib import Path

__all__ = ["limit_malloc_arenas", "MALLOC_ARENAS", "HeapTrimmer", "TRIM_EVERY_S", "release_gpu_library_pages",
           "release_mapped_pages", "is_gpu_library"]

log = logging.getLogger(__name__)

MALLOC_ARENAS = 2  # glibc's heaps for the server's many threads (its default is 8 per core)
_M_ARENA_MAX = -8  # mallopt's parameter number for the arena limit (glibc's malloc.h)
TRIM_EVERY_S = 1.0  # how often HeapTrimmer hands glibc's free pages back
_MADV_PAGEOUT = 21  # madvise's advice number (Linux 5.4 and later): reclaim these pages now
# The shared libraries a CUDA build of torch loads that a CPU never runs: NVIDIA's (CUDA, cuBLAS, cuDNN, NCCL, ...,
# from the nvidia-* wheels) and torch's own CUDA parts.
_GPU_LIBRARY = re.compile(r"/nvidia/|/(libtorch_cuda|libc10_cuda|libtorch_nvshmem|libtriton)[^/]*\.so")


def _glibc() -> ctypes.CDLL | None:
    """The C library when it is glibc (it has ``mallopt`` and ``malloc_trim``), else None."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name, use_errno=True)
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") else None


def limit_malloc_arenas(arenas: int = MALLOC_ARENAS) -> bool:
    """Let glibc's malloc share at most ``arenas`` heaps among the threads started from now on.

    Every viser callback, tab and grounding runs on a thread of its own, and glibc gives threads new heaps
    (arenas) up to eight per core, each keeping what was freed in it: five tabs at work held about 120 MB
    more that way. Call it before those threads start. Returns False where the C library is not glibc
    (nothing changes).
    """
    libc = _glibc()
    return libc is not None and bool(libc.mallopt(_M_ARENA_MAX, int(arenas)))


class HeapTrimmer:
    """A daemon thread that asks glibc every ``every_s`` seconds to hand its heaps' free pages back
    (``malloc_trim(0)``, well under a millisecond when there is little to give back).

    glibc keeps what tensors freed inside its heaps: a grounding's temporaries, an evicted encoding, an upload
    read and dropped. Five tabs at work held about 110 MB more without it. Does nothing where the C library is
    not glibc.
    """

    def __init__(self, every_s: float = TRIM_EVERY_S):
        self._libc = _glibc()
        self._every_s = every_s
        self._stop = threading.Event()
        self._thread = None
        if self._libc is not None:
            self._thread = threading.Thread(target=self._run, name="heap-trimmer", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._every_s):
            self._libc.malloc_trim(0)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


def is_gpu_library(path: str) -> bool:
    """Whether the mapped file ``path`` is one of the GPU libraries :func:`release_gpu_library_pages` releases."""
    return bool(_GPU_LIBRARY.search(path))


def release_gpu_library_pages() -> int | None:
    """Hand back to the kernel the resident pages of the GPU libraries this process has mapped; call it only
    where no GPU will be used (torch's CUDA build loads them on a CPU too, and its start-up touches about
    270 MB of them). Returns the mappings released, or None where this cannot be done (not Linux 5.4+ / glibc).
    """
    return release_mapped_pages(is_gpu_library)


def release_mapped_pages(matches: Callable[[str], bool], maps: Path = Path("/proc/self/maps")) -> int | None:
    """Hand back to the kernel the resident pages of every mapped file whose path ``matches``.

    madvise ``MADV_PAGEOUT``: the kernel reclaims the pages that are clean copies of the file and that no other
    process maps, and keeps what was written (a library's relocated data) and what is shared, so nothing is
    lost: a page read again is read from the file. Returns the mappings released, or None where this cannot
    be done (not Linux 5.4+ / glibc).
    """
    libc = _glibc()
    if libc is None or not maps.exists():
        return None
    madvise = libc.madvise
    madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
    released = 0
    for line in maps.read_text().splitlines():
        fields = line.split(maxsplit=5)
        if len(fields) < 6 or not matches(fields[5]):
            continue
        start, end = (int(address, 16) for address in fields[0].split("-"))
        if madvise(start, end - start, _MADV_PAGEOUT) != 0:
            log.info("cannot release the pages of %s (madvise: errno %s)", fields[5], ctypes.get_errno())
            return None
        released += 1
    return released
