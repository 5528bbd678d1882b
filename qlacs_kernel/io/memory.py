"""A process's own memory: its peak, and the one allocator setting a robot needs."""

from __future__ import annotations

from qlacs_kernel.io.files import proc_kib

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

    For a robot that is a Zenoh client (one link: `qlacs run` makes them so from 24 robots):
    by default glibc gives each thread that allocates its own arena, each keeping its own
    high-water mark, and 64 client robots on 1,000 rooms peaked at 54.2-55.7 MB median,
    61.3-74.0 max; in one arena, 52.7-53.4 and 54.4-54.8 (32 on 500 rooms: 43.6 / 46.5-49.2
    against 41.1-41.6 / 43.2-44.6). Not for a peer of a mesh, with a link to every process:
    16 peer robots peaked higher in one arena (max 53.5-66.7 MB against 49.4-50.4). Nor for
    the coordinator and the rendezvous: with one arena in every process, a 64-robot mission
    did not get its robots a plan within the join timeout."""
    import ctypes
    import ctypes.util

    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c")).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(M_ARENA_MAX, 1))
