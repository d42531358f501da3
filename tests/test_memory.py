"""What the explorer gives back (explorer.memory): glibc's heaps bounded (counted from glibc's own malloc_info
report), freed heap pages handed back, and the GPU libraries' pages released on a CPU (read from /proc)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from conftest import REPO

# Threads that each allocate and keep large-ish blocks, then glibc's report of its heaps (one <heap nr=...> each).
PROBE = textwrap.dedent("""
    import ctypes, ctypes.util, os, sys, tempfile, threading
    from explorer.memory import limit_malloc_arenas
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


# Blocks freed inside glibc's heap (below its mmap threshold), then the resident anonymous memory before and after
# the trimmer has had time to run (or, for "none", the same wait without it).
TRIM_PROBE = textwrap.dedent("""
    import ctypes, ctypes.util, sys, time
    from explorer.memory import HeapTrimmer
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype = ctypes.c_void_p
    libc.free.argtypes = (ctypes.c_void_p,)
    def anon_mb():
        line = next(l for l in open("/proc/self/status") if l.startswith("RssAnon:"))
        return int(line.split()[1]) / 1024
    blocks = [libc.malloc(64 * 1024) for _ in range(3000)]
    for b in blocks:
        ctypes.memset(b, 1, 64 * 1024)
    for b in blocks[:-1]:  # the last one stays: glibc's own trim of the heap's top cannot release the rest
        libc.free(b)
    before = anon_mb()
    trimmer = HeapTrimmer(every_s=0.1) if sys.argv[1] == "trim" else None
    time.sleep(0.6)
    print(before, anon_mb())
    if trimmer is not None:
        trimmer.stop()
""")


def anon_before_after(mode: str) -> tuple[float, float]:
    out = subprocess.run([sys.executable, "-c", TRIM_PROBE, mode], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    before, after = map(float, out.stdout.split())
    return before, after


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc only")
def test_the_trimmer_hands_freed_heap_pages_back():
    before, after = anon_before_after("trim")
    assert before > 150  # 3,000 blocks of 64 KB written, freed but kept by glibc
    assert before - after > 150
    before, after = anon_before_after("none")
    assert before - after < 20  # glibc alone keeps them: the trimmer is what gave them back


# A file of its own mapped and read whole, its resident MB (from /proc/self/smaps) before and after its pages are
# released, and whether it reads the same afterwards. (The GPU libraries cannot show it here: the test runner maps
# them too, and the kernel keeps pages that another process maps.)
PAGES_PROBE = textwrap.dedent("""
    import mmap, os, re, sys, tempfile
    from explorer.memory import release_mapped_pages
    data = os.urandom(1 << 20) * 48
    with tempfile.NamedTemporaryFile(suffix=".bin", delete=False) as f:
        f.write(data)
    handle = open(f.name, "rb")
    view = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    def resident_mb():
        total, name = 0, ""
        for line in open("/proc/self/smaps"):
            head = line.split()
            if head and re.fullmatch(r"[0-9a-f]+-[0-9a-f]+", head[0]):
                name = head[5] if len(head) > 5 else ""
            elif line.startswith("Rss:") and name == f.name:
                total += int(head[1])
        return total / 1024
    sum(view[k] for k in range(0, len(view), 4096))  # every page read
    before = resident_mb()
    released = release_mapped_pages(lambda path: path == f.name)
    after = resident_mb()
    same = view[:] == data
    view.close(); handle.close(); os.unlink(f.name)
    print(before, after, released, same)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and madvise: Linux only")
def test_released_pages_leave_the_mapping_readable():
    out = subprocess.run([sys.executable, "-c", PAGES_PROBE], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    before, after, released, same = out.stdout.split()
    if released == "None":
        pytest.skip("this kernel has no MADV_PAGEOUT (Linux 5.4 and later)")
    assert released == "1"
    assert float(before) > 40  # 48 MB read
    assert float(after) < 4
    assert same == "True"  # read again from the file, unchanged


# torch imported, its GPU libraries' pages released, then a product computed against numpy's.
GPU_PROBE = textwrap.dedent("""
    import numpy as np, torch
    from explorer.memory import release_gpu_library_pages
    released = release_gpu_library_pages()
    a, b = np.random.default_rng(0).normal(size=(2, 64, 64)).astype(np.float32)
    error = float(np.abs((torch.from_numpy(a) @ torch.from_numpy(b)).numpy() - a @ b).max())
    print(released, error)
""")


def test_gpu_libraries_are_recognised():
    from explorer.memory import is_gpu_library

    site = "/venv/lib/python3.11/site-packages"
    assert is_gpu_library(f"{site}/nvidia/cu13/lib/libcublasLt.so.13")
    assert is_gpu_library(f"{site}/torch/lib/libtorch_cuda.so")
    assert is_gpu_library(f"{site}/torch/lib/libc10_cuda.so")
    assert not is_gpu_library(f"{site}/torch/lib/libtorch_cpu.so")
    assert not is_gpu_library(f"{site}/torch/lib/libc10.so")
    assert not is_gpu_library("/usr/lib/x86_64-linux-gnu/libc.so.6")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and madvise: Linux only")
def test_torch_works_after_its_gpu_library_pages_are_released():
    import torch

    out = subprocess.run([sys.executable, "-c", GPU_PROBE], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    released, error = out.stdout.split()
    if released == "None":
        pytest.skip("this kernel has no MADV_PAGEOUT (Linux 5.4 and later)")
    assert int(released) > (10 if torch.version.cuda else -1)  # a CUDA build maps dozens of them
    assert float(error) < 1e-4  # torch computes as before
