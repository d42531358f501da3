"""glibc malloc settings for training: transparent huge pages for the large blocks.

A training step allocates and frees tensors of hundreds of MB; glibc maps each
one fresh from the kernel, and touching it costs a page fault per 4 kB page.
With the tunable ``glibc.malloc.hugetlb=1`` (glibc 2.35+) malloc asks for
transparent huge pages on those mappings: a fault per 2 MB instead, about a
fifth less time per published-size training step on a 2-core machine, for the
same peak memory (``benchmarks/speed.py`` measures with and without).
The setting must be in the environment when the process starts, so
``iag-train`` starts itself again with it once; ``IAG_MALLOC=0`` leaves the
allocator alone. Other platforms and C libraries are left as they are.
"""

from __future__ import annotations

import os
import platform
import sys
from collections.abc import Mapping

TUNABLE = "glibc.malloc.hugetlb=1"
SWITCH = "IAG_MALLOC"  # "0": leave malloc alone; "1": set (by the restart)


def allocator_environment(environ: Mapping[str, str]) -> dict[str, str] | None:
    """The environment to start again with, or None when nothing should change."""
    if environ.get(SWITCH) in ("0", "1") or sys.platform != "linux" or platform.libc_ver()[0] != "glibc":
        return None
    tunables = environ.get("GLIBC_TUNABLES", "")
    if "glibc.malloc.hugetlb" in tunables:
        return None  # the user chose
    env = dict(environ)
    env["GLIBC_TUNABLES"] = f"{tunables}:{TUNABLE}" if tunables else TUNABLE
    env[SWITCH] = "1"
    return env


def restart_with_allocator_settings() -> None:
    """Replace this process by itself with :data:`TUNABLE` set, when :func:`allocator_environment` says so.

    Call it first thing in a command's entry point, before any heavy import.
    """
    env = allocator_environment(os.environ)
    if env is None or not getattr(sys, "orig_argv", None):
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
    except OSError:
        return  # carry on with the allocator as it is
