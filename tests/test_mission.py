"""Whole missions: real processes (rendezvous, coordinator, sensors, robots) over real Zenoh."""

from __future__ import annotations

import os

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


@pytest.mark.parametrize("robots", [2, 3, 4])
def test_2ee_every_room_once_makespan_7(qlacs, robots):
    run = qlacs.run("--robots", str(robots), "--time-scale", "0.02")
    assert run.code == 0, run.stderr
    report = run.report
    check_complete_mission(report, MINE_2EE)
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


def test_paper_planner_reproduces_table_5(qlacs):
    run = qlacs.run("--robots", "2", "--planner", "paper", "--time-scale", "0.02")
    assert run.code == 0, run.stderr
    check_complete_mission(run.report, MINE_2EE)
    r1, r2 = run.report["robots"]
    assert (r1["entrance"], r2["entrance"]) == ("F", "C")
    assert sorted(r1["inspected"]) == ["D", "E", "F", "G"]
    assert sorted(r2["inspected"]) == ["A", "B", "C"]
    assert run.report["makespan"] == 11


def test_planted_gas_pocket_is_unsafe_where_it_is(qlacs):
    # The README's example: 2EE with 2 % methane planted in E.
    path = REPO / "docs" / "examples" / "2ee-methane-in-E.json"
    run = qlacs.run("--mine", str(path), "--robots", "2", "--time-scale", "0")
    assert run.code == 0, run.stderr
    rooms = run.report["rooms"]
    assert rooms["E"]["verdict"] == "unsafe"
    assert any("methane" in reason for reason in rooms["E"]["reasons"])
    assert run.report["unsafe"] == ["E"]
    assert all(info["verdict"] == "safe" for room, info in rooms.items() if room != "E")


@needs_shared
def test_subt_tunnel_four_robots_every_tile_once(qlacs):
    mine = load_mine(str(SUBT / "tunnel_circuit_practice_01.dot"))
    run = qlacs.run("--mine", str(SUBT / "tunnel_circuit_practice_01.dot"), "--robots", "4",
                    "--time-scale", "0", timeout=300)
    assert run.code == 0, run.stderr
    check_complete_mission(run.report, mine)
    assert len(run.report["rooms"]) == len(mine.rooms) > 200
    _no_processes_left(run)


@needs_shared
def test_unreachable_rooms_are_listed_and_never_cleared(qlacs):
    dot = str(SUBT / "cave_circuit_practice_03.dot")
    refused = qlacs.run("--mine", dot, "--robots", "2")
    assert refused.code == 2 and refused.report is None
    assert "72" in refused.stderr and "--skip-unreachable" in refused.stderr
    run = qlacs.run("--mine", dot, "--robots", "3", "--time-scale", "0", "--skip-unreachable",
                    timeout=300)
    assert run.code == 1, run.stderr  # every reachable tile inspected, but not cleared
    assert run.report["unreachable"] == ["72"]
    assert run.report["complete"] is False and run.report["missed"] == []
    assert "72" not in run.report["rooms"]
