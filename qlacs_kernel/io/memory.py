"""A process's own memory: its peak, and the one allocator setting a robot needs."""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

from qlacs_kernel.io.files import proc_kib

log = logging.getLogger(__name__)

#: glibc's mallopt parameter for the most arenas its allocator may create (malloc.h).
M_ARENA_MAX = -8


def peak_rss_bytes() -> int:
    """This process's peak resident memory. From /proc (VmHWM) where there is one: getrusage's
    ru_maxrss keeps, across fork and exec, the peak of the process that forked us, so every
    child of `qlacs run` reported the launcher's (59 MB) instead of its own (about 40 MB)."""
    found = proc_kib("/proc/self/status", "VmHWM")
    if found is not None:
        return found
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def one_malloc_arena() -> bool:
    """Make every thread of this process allocate from one glibc arena (what
    MALLOC_ARENA_MAX=1 does, for a process however it was started); call it before any
    thread starts. Returns whether it took (False off glibc: nothing to do there).

    A robot has one Python thread that works and a few that wait (Zenoh's, the inbox's): by
    default glibc gives each thread that allocates its own arena, and each arena keeps its
    own high-water mark, so a 64-robot fleet's robots held 8-10 MB arenas of freed memory
    (peak 55.7 MB median, 74.0 max, against 52.7-53.1 and 54.4-54.6 in one arena). The
    coordinator and the rendezvous keep the default: with one arena in every process, a
    64-robot mission did not get its robots a plan within the join timeout."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        mallopt = libc.mallopt if libc is not None else None
    except (OSError, AttributeError):
        return False
    if mallopt is None:
        return False
    return bool(mallopt(M_ARENA_MAX, 1))
