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
