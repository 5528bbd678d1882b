"""Whole missions: real processes (rendezvous, coordinator, sensors, robots) over real Zenoh:
every robot its own process, all of them gone at the end. What the missions compute (plans,
makespans, inspectors, verdicts, the paper's planner, SubT maps, unreachable tiles) is checked
in the simulator, on the same cores: tests/test_sim_failures.py."""

from __future__ import annotations

import os
import re

import pytest
from conftest import REPO, SUBT, needs_shared, processes_mentioning
from invariants import check_complete_mission

from qlacs_kernel.mine_io import load_mine

pytestmark = pytest.mark.processes

MINE_2EE = load_mine("2ee")


def _no_processes_left(run) -> None:
    launcher = run.report["launcher"]
    for name, pid in launcher["processes"].items():
        assert not os.path.exists(f"/proc/{pid}") or _zombie(pid), f"{name} ({pid}) still runs"
    assert processes_mentioning(run.mission) == []


def _zombie(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1].startswith("Z")
    except OSError:
        return True


@pytest.mark.parametrize("robots", [4])  # 2 and 3: test_sim_failures.py
def test_2ee_every_room_once_makespan_7(qlacs, robots):
    run = qlacs.run("--robots", str(robots), "--time-scale", "0.02")
    assert run.code == 0, run.stderr
    report = run.report
    check_complete_mission(report, MINE_2EE)
    assert report["entry_decision"] == "clear"  # a plain 2EE run: clear, exit 0
    assert report["makespan"] == 7 and report["lower_bound"] == 7
    assert report["planner"] == "minmax"
    # Every robot its own OS process: distinct pids, none the launcher's, the ones it started.
    pids = [r["pid"] for r in report["robots"]]
    assert len(set(pids)) == robots
    launcher = report["launcher"]
    assert launcher["pid"] not in pids
    assert sorted(pids) == sorted(launcher["processes"][f"R{i + 1}"] for i in range(robots))
    # Default entrances: the exits in turn, F, C, F, C.
    assert [r["entrance"] for r in report["robots"]] == ["F", "C", "F", "C"][:robots]
    assert all(code == 0 for code in launcher["exit_codes"].values()), launcher["exit_codes"]
    _no_processes_left(run)
    _a_stream_that_does_not_contradict_itself(run.stderr, robots)


def _a_stream_that_does_not_contradict_itself(stderr: str, robots: int) -> None:
    """Issue 14: the progress lines' times never decrease, the plan line comes before the
    first inspection, each robot's shutdown after its inspections; no LOST in a run without
    faults; one line per line (stderr is not a terminal: nothing wrapped)."""
    lines = [line for line in stderr.splitlines() if re.match(r"\[\s*[0-9.]+s\] ", line)]
    stamps = [float(re.match(r"\[\s*([0-9.]+)s\]", line).group(1)) for line in lines]
    assert stamps == sorted(stamps), lines
    texts = [line.split("] ", 1)[1] for line in lines]
    plan = next(i for i, t in enumerate(texts) if t.startswith("plan epoch 1"))
    assert plan < min(i for i, t in enumerate(texts) if " inspected " in t), texts
    for rid in (f"R{i + 1}" for i in range(robots)):
        down = next(i for i, t in enumerate(texts) if t.startswith(f"{rid} shut down"))
        assert all(i < down for i, t in enumerate(texts) if t.startswith(f"{rid} inspected"))
    assert not any("LOST" in t for t in texts), texts
    first = stderr.splitlines()[0]  # over 80 columns, on one line
    assert first.startswith("mission ") and ", run directory " in first, first


METHANE_IN_E = REPO / "docs" / "examples" / "2ee-methane-in-E.json"


@pytest.mark.parametrize("args, code, decision", [
    (("--fault", "sensor:*:tg:nan"), 5, "not-cleared"),  # no gas reading can be trusted
    (("--mine", str(METHANE_IN_E)), 4, "do-not-enter"),  # methane planted in E
])
def test_the_exit_code_is_the_entry_decisions(qlacs, args, code, decision):
    # Issue 14's runs; the same missions in the simulator: tests/test_entry.py.
    run = qlacs.run("--robots", "3", "--time-scale", "0", *args)
    assert run.code == code, run.stderr
    report = run.report
    assert report["complete"] and report["entry_decision"] == decision
    assert report["launcher"]["exit_codes"]["coordinator"] == code
    if decision == "do-not-enter":
        assert list(report["entry"]["unsafe"]) == ["E"]
    else:  # every room named, each with why
        assert sorted(report["entry"]["inconclusive"]) == sorted(MINE_2EE.rooms)
        assert all(report["entry"]["inconclusive"].values())
    _no_processes_left(run)


@needs_shared
def test_a_mine_with_unreachable_rooms_is_refused_without_skip_unreachable(qlacs):
    # The mission with --skip-unreachable, and the SubT tunnel: test_sim_failures.py.
    dot = str(SUBT / "cave_circuit_practice_03.dot")
    refused = qlacs.run("--mine", dot, "--robots", "2")
    assert refused.code == 2 and refused.report is None
    assert "72" in refused.stderr and "--skip-unreachable" in refused.stderr
