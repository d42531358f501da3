"""The explorer bounds glibc's heaps (arenas) for its threads: counted from glibc's own malloc_info report."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from conftest import REPO

# Threads that each allocate and keep large-ish blocks, then glibc's report of its heaps (one <heap nr=...> each).
PROBE = textwrap.dedent("""
    import ctypes, ctypes.util, os, sys, tempfile, threading
    from explorer.server import limit_malloc_arenas
    if sys.argv[1] == "limited":
        assert limit_malloc_arenas(2)
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype = ctypes.c_void_p
    start, hold = threading.Barrier(8), threading.Event()
    def work():
        start.wait()  # all alive at once, so glibc cannot hand one thread's arena to the next
        for _ in range(50):
            libc.malloc(64 * 1024)
        hold.wait()
    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads: t.start()
    import time; time.sleep(0.5)
    libc.fopen.restype = ctypes.c_void_p
    path = tempfile.mktemp()
    f = libc.fopen(path.encode(), b"w")
    libc.malloc_info(0, ctypes.c_void_p(f))
    libc.fclose(ctypes.c_void_p(f))
    hold.set()
    for t in threads: t.join()
    print(open(path).read().count("<heap nr="))
    os.unlink(path)
""")


def heaps(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc only")
def test_the_limit_bounds_the_heaps_of_busy_threads():
    assert heaps("limited") <= 2
    # Without it the same threads get heaps of their own: the probe can tell the difference.
    assert heaps("default") > 2
