"""Issue 16: a robot process's memory. What a robot imports before it joins the bus (every
module it loads stays resident for the whole mission), and the peak resident memory a robot
process reports of itself (`rss_bytes`, VmHWM) in a real mission over Zenoh."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import REPO

#: The target of issue 16: a robot process's peak resident memory, in bytes (RSS counts the
#: pages of Zenoh's and Python's shared libraries too: about 21 MB of it).
ROBOT_RSS_MAX = 40_000_000

#: Modules a robot without --store, --secure or a re-plan never uses, with what they cost it
#: resident when they were imported at start (issue 16; the planner and numpy load at the
#: first re-plan, `round_plan.round_routes`).
NOT_AT_START = {
    "numpy": "13 MB with the planner",
    "qlacs_kernel.planning": "the planner",
    "_hashlib": "OpenSSL's libcrypto, 3.6 MB (through secrets, hmac or hashlib)",
    "sqlite3": "1 MB, only for --store",
    "statistics": "fractions and decimal, 0.5 MB",
    "cryptography": "12 MB, only for --secure",
    "coordinator": "another component",
    "deploy": "another component",
    "rich": "only for help and tables",
}


def test_a_robot_loads_at_start_only_what_it_uses():
    """What `python -m robot_agent` imports before it opens its session."""
    code = ("import sys\nimport robot_agent.cli, robot_agent.agent\n"
            f"print(' '.join(m for m in {sorted(NOT_AT_START)!r} if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    loaded = done.stdout.split()
    assert not loaded, "; ".join(f"{m} imported at start: {NOT_AT_START[m]}" for m in loaded)


@pytest.mark.processes
def test_a_robot_process_stays_under_40_mb(qlacs):
    """A plain 2EE mission (3 robots, no faults): every robot's own peak RSS under the target.
    A mission that re-planned (a starved machine can make one) loads the planner: not this
    test's question, so it must not have happened."""
    run = qlacs.run("--robots", "3", "--time-scale", "0")
    assert run.code == 0, run.stderr
    report = run.report
    assert report["plan_epochs"] == 1, "a fault-free mission re-planned"
    launcher = report["launcher"]["pid"]
    for robot in report["robots"]:
        rss = robot["rss_bytes"]
        assert rss and robot["pid"] != launcher, robot
        assert rss <= ROBOT_RSS_MAX, (f"{robot['id']}: {rss / 1e6:.1f} MB peak RSS, target "
                                      f"{ROBOT_RSS_MAX / 1e6:.0f} MB (docs/BENCHMARKS.md, "
                                      "robot memory)")


_ARENAS = """
import ctypes, ctypes.util, os, re, sys, tempfile, threading
from qlacs_kernel.io.memory import one_malloc_arena
took = one_malloc_arena() if sys.argv[1] == "one" else None
def churn():
    keep = [bytearray(600) for _ in range(2000)]  # beyond pymalloc: glibc's malloc
    del keep
threads = [threading.Thread(target=churn) for _ in range(4)]
for t in threads:
    t.start()
for t in threads:
    t.join()
libc = ctypes.CDLL(ctypes.util.find_library("c"))
libc.fdopen.restype = ctypes.c_void_p
libc.malloc_info.argtypes = [ctypes.c_int, ctypes.c_void_p]
libc.fclose.argtypes = [ctypes.c_void_p]
with tempfile.TemporaryFile("w+") as f:
    libc.fflush(None)
    stream = libc.fdopen(os.dup(f.fileno()), b"w")
    libc.malloc_info(0, stream)
    libc.fclose(stream)
    f.seek(0)
    print(took, len(re.findall(r'<heap nr="', f.read())))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_a_robot_process_allocates_from_one_arena_whatever_its_threads():
    """`one_malloc_arena` (called before a client robot opens its session): threads that
    allocate share the main arena instead of each keeping its own high-water mark (64 client
    robots on 1,000 rooms: 54.2-55.7 MB median peak, 61.3-74.0 max, against 52.7-53.4 and
    54.2-54.8)."""
    def arenas(mode: str) -> list[str]:
        done = subprocess.run([sys.executable, "-c", _ARENAS, mode], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()

    took, one = arenas("one")
    if took == "False":
        pytest.skip("not glibc: no mallopt")
    assert one == "1"
    assert int(arenas("default")[1]) > 1  # the test can tell: by default, one per thread
