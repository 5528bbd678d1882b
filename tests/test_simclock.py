"""The simulated clock: its core's rules in-process, then whole missions on it (the same seed
gives the same report, also while another process takes a CPU), and `qlacs replay`."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from qlacs_kernel import protocol as p
from qlacs_kernel.simclock import ClockCore


def _wait(robot: str, *, seen: int = 0, busy: bool = False, until: float | None = None,
          step: int = 0, heard: dict | None = None, gone: tuple = (),
          inspected: int = 0) -> p.ClockWait:
    return p.ClockWait(robot=robot, seen=seen, busy=busy, until=until, step=step,
                       heard=heard or {}, gone=list(gone), inspected=inspected)


def test_the_clock_waits_for_every_robot_of_the_plan_then_jumps_to_the_earliest_wait():
    core = ClockCore(["R1", "R2"])
    core.update(_wait("R1", until=0.0))
    assert not core.settled() and core.blocking() == ["R2 (not reported)"]
    core.update(_wait("R2", until=0.0))
    assert core.settled() and core.next_time() == 0.0
    tick = core.advance(0.0)
    assert (tick.now, tick.seq) == (0.0, 1)
    assert not core.settled()  # nobody has taken the tick in yet
    core.update(_wait("R1", seen=1, until=0.3, step=1, heard={"R2": 1}))
    core.update(_wait("R2", seen=1, until=0.1, step=1, heard={"R1": 1}))
    assert core.settled() and core.next_time() == 0.1
    assert core.next_time(timer=0.05) == 0.05  # a timed fault comes first


def test_a_busy_robot_or_an_unheard_decision_holds_the_clock():
    core = ClockCore(["R1", "R2"])
    core.update(_wait("R1", busy=True))
    core.update(_wait("R2", until=1.0))
    assert not core.settled() and core.blocking() == ["R1 (busy)"]
    core.update(_wait("R1", until=2.0, step=3))
    assert not core.settled()  # R2 has not heard R1's three decisions
    core.update(_wait("R2", until=1.0, heard={"R1": 3}))
    assert core.settled()


def test_a_dead_robot_never_blocks_the_clock_and_its_death_is_taken_in_first():
    core = ClockCore(["R1", "R2", "R3"])
    for r in ("R1", "R2", "R3"):
        core.update(_wait(r, until=0.5))
    core.expect_gone("R2")  # a fault killed it
    assert not core.settled() and "R2 (seen dead, not yet)" in core.blocking()
    core.lost("R2")
    assert not core.settled()  # R1 and R3 have not seen it yet
    core.update(_wait("R1", until=0.5, gone=("R2",)))
    core.update(_wait("R3", until=0.5, gone=("R2",)))
    assert core.settled() and core.live() == ["R1", "R3"]
    assert not core.update(_wait("R2", until=0.1))  # a dead robot's word no longer counts
    assert core.next_time() == 0.5


def test_only_idle_robots_left_means_no_time_to_move_to():
    core = ClockCore(["R1"])
    core.update(_wait("R1", until=None))
    assert core.settled() and core.next_time() is None and core.next_time(2.0) == 2.0


# -- whole missions ---------------------------------------------------------------------------

# What is measured on the machine and may differ between two runs of the same seed: wall-clock
# times and dates, process ids and memory, ports and paths.
_MEASURED = {"mission", "startup_s", "wall_time_s", "started_at", "finished_at",
             "planning_time_s", "coordinator_pid", "coordinator_rss_bytes", "store", "launcher",
             "results_at_base_s"}  # (the last from the store's wall times, as `at` below)
_ROBOT_MEASURED = {"pid", "rss_bytes", "died_at", "host"}
_FAILURE_TIMES = {"killed_at", "robots_detected_at", "detected_at", "detection_latency_s",
                  "replan_s", "replanned_at"}
_INSPECTION_TIMES = {"at"}  # when the coordinator stored it, by the wall clock (t: simulated)


def _stable(report: dict) -> dict:
    out = {k: v for k, v in report.items() if k not in _MEASURED}
    out["robots"] = [{k: v for k, v in r.items() if k not in _ROBOT_MEASURED}
                     for r in report["robots"]]
    out["failures"] = [{k: v for k, v in f.items() if k not in _FAILURE_TIMES}
                       for f in report["failures"]]
    out["rooms"] = {room: {**info, "inspections": [
        {k: v for k, v in i.items() if k not in _INSPECTION_TIMES} for i in info["inspections"]]}
        for room, info in report["rooms"].items()}
    return out


def _order(run_dir) -> list[tuple]:
    """The event log as (time, kind, robot, room): what happened when, in order."""
    lines = (run_dir / "events.jsonl").read_text().splitlines()
    return [(e["t"], e["kind"], e.get("robot") or e.get("target"), e.get("room"))
            for e in map(json.loads, lines) if e["kind"] not in ("joined", "finished")]


@pytest.mark.processes
def test_the_same_seed_gives_the_same_run_on_the_simulated_clock_even_under_load(qlacs):
    args = ("--robots", "3", "--clock", "sim", "--fault", "kill:R2:after=2", "--seed", "4")
    first = qlacs.run(*args)
    # Busy until this test's process is gone, even if the test itself is killed.
    burner = subprocess.Popen([sys.executable, "-c",
                               f"import os\nwhile os.getppid() == {os.getpid()}: pass"])
    try:
        second = qlacs.run(*args)
    finally:
        burner.kill()
        burner.wait()
    for run in (first, second):
        assert run.code == 0, run.stderr
        r = run.report
        assert r["complete"] and r["duplicates"] == [] and r["clock"] == "sim"
        assert [f["robot"] for f in r["failures"]] == ["R2"]
        assert r["robots"][1]["inspected"] == ["C", "B"]  # killed after its 2nd, every time
    a, b = _stable(first.report), _stable(second.report)
    for ra, rb in zip(a.pop("robots"), b.pop("robots")):  # robot by robot: readable diffs
        assert {k: v for k, v in ra.items() if rb.get(k) != v} == {
            k: v for k, v in rb.items() if ra.get(k) != v}, ra["id"]
    assert a == b
    assert first.report["sim_time_s"] == second.report["sim_time_s"] > 0
    assert _order(first.run_dir) == _order(second.run_dir)
    # The simulated time is the plan's: a robot's last inspection is at its cost x time scale.
    t = {(e[2], e[3]): e[0] for e in _order(first.run_dir) if e[1] == "inspected"}
    assert t[("R2", "C")] == 0.0 and t[("R2", "B")] == pytest.approx(0.1)


@pytest.mark.processes
def test_replay_rebuilds_the_same_report_and_the_plots_from_the_run_directory(qlacs):
    run = qlacs.run("--robots", "3", "--clock", "sim", "--fault", "kill:R2:after=1")
    assert run.code == 0, run.stderr
    out = run.run_dir / "again"
    proc = qlacs.call("replay", str(run.run_dir), "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    rebuilt = json.loads(proc.stdout)
    original = dict(run.report)
    original.pop("launcher")  # the launcher's own account, added after the coordinator's
    assert rebuilt == original
    for name in ("mission", "timeline"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in (out / f"{name}.svg").read_bytes()[:400]
    assert json.loads((out / "report.json").read_text()) == rebuilt


def test_replay_of_a_directory_without_a_mission_says_so(qlacs, tmp_path):
    proc = qlacs.call("replay", str(tmp_path))
    assert proc.returncode == 2
    assert proc.stderr.startswith("qlacs: error:") and "no mission store" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_faults_that_act_on_real_time_are_refused_on_the_simulated_clock(qlacs):
    proc = qlacs.call("run", "--clock", "sim", "--fault", "drop:R1:at=1,for=2")
    assert proc.returncode == 2 and "needs --clock wall" in proc.stderr
    assert "Traceback" not in proc.stderr
