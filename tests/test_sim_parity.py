"""Same code, same answers: `qlacs run --clock sim` (real processes over Zenoh) and `qlacs sim`
(the same cores in one process) give the same plans, the same inspector for every room and the
same makespan, on the paper's mine and on a generated one."""

from __future__ import annotations

import json

import pytest

from qlacs_kernel.mine_gen import generate, write_mine

pytestmark = pytest.mark.processes


def _answers(report: dict) -> dict:
    return {
        "routes": {r["id"]: r["planned_route"] for r in report["robots"]},
        "inspectors": {room: info["inspected_by"] for room, info in report["rooms"].items()},
        "verdicts": {room: info["verdict"] for room, info in report["rooms"].items()},
        "makespan": report["makespan"],
        "complete": report["complete"],
        "entry": report["entry"],  # the same decision, with what it rests on
    }


@pytest.mark.parametrize("mine, robots, seed", [("2ee", 3, 5), ("grid", 4, 11)])
def test_processes_and_the_simulator_give_the_same_mission(qlacs, tmp_path, mine, robots, seed):
    if mine == "grid":
        path = tmp_path / "grid.json"
        write_mine(path, generate("grid", 14, 2, 3))
        mine = str(path)
    args = ("--mine", mine, "--robots", str(robots), "--seed", str(seed), "--time-scale", "0.1")
    real = qlacs.run(*args, "--clock", "sim")
    assert real.code == 0, real.stderr
    out = tmp_path / "sim-report.json"
    sim = qlacs.call("sim", *args, "--faults", "none", "--runs", "1", "--report", str(out))
    assert sim.returncode == 0, sim.stdout + sim.stderr
    simulated = json.loads(out.read_text())
    assert simulated["schema"] == real.report["schema"] == "qlacs.report/1"
    assert _answers(simulated) == _answers(real.report)
    assert f"run {seed}: complete, entry clear," in sim.stdout
