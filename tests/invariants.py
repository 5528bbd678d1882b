"""One reusable checker of a finished mission's report, for every test that runs one."""

from __future__ import annotations

from qlacs_kernel.mine import Mine


def check_complete_mission(report: dict, mine: Mine) -> None:
    """Every room inspected exactly once, every robot shut down outside through an exit, the
    figures consistent with the robots' own accounts."""
    assert report["schema"] == "qlacs.report/1"
    assert report["complete"] is True, report.get("missed")
    assert report["missed"] == [] and report["duplicates"] == []
    assert set(report["rooms"]) == set(mine.rooms)
    by_robot: dict[str, set[str]] = {}
    for room, info in report["rooms"].items():
        assert len(info["inspected_by"]) == 1, (room, info["inspected_by"])
        assert info["verdict"] in ("safe", "warning", "unsafe", "inconclusive")
        by_robot.setdefault(info["inspected_by"][0], set()).add(room)
    costs = []
    for robot in report["robots"]:
        assert robot["status"] == "shutdown", robot
        path = robot["path"]
        assert path[0] == robot["entrance"] and path[-1] == mine.outside
        assert robot["exit"] == path[-2] and robot["exit"] in mine.exits
        for a, b in zip(path, path[1:]):
            assert any({a, b} == {x, y} for x, y, _ in mine.edges), f"{a}-{b} is no door"
        assert set(robot["inspected"]) == by_robot.get(robot["id"], set())
        assert set(robot["inspected"]) <= set(path)
        costs.append(robot["cost"])
    assert report["makespan"] == max(costs)
    assert report["lower_bound"] <= report["makespan"] + 1e-9


def check_survived_mission(report: dict, mine: Mine, dead: set[str],
                           allow_duplicates: bool = False) -> None:
    """Robots in `dead` died; the survivors finished the mission: every room inspected (once,
    on a healthy network), the dead reported dead, the survivors outside through an exit along
    real doors, and every result a robot reported is in the report."""
    assert report["schema"] == "qlacs.report/1"
    assert report["missed"] == [], report["missed"]
    assert report["complete"] is True
    assert report["plan_disagreements"] == 0  # every survivor computed the same re-plans
    if not allow_duplicates:
        assert report["duplicates"] == [], report["duplicates"]
    assert set(report["rooms"]) == set(mine.rooms)
    for robot in report["robots"]:
        if robot["id"] in dead:
            assert robot["status"] == "dead", robot
            continue
        assert robot["status"] == "shutdown", robot
        path = robot["path"]
        assert path[0] == robot["entrance"] and path[-1] == mine.outside
        for a, b in zip(path, path[1:]):
            assert a == b or any({a, b} == {x, y} for x, y, _ in mine.edges), f"{a}-{b}"
        assert set(robot["inspected"]) <= set(path)
    for room, info in report["rooms"].items():
        assert info["inspected_by"], room
        for rid in info["inspected_by"]:
            entry = next(r for r in report["robots"] if r["id"] == rid)
            assert room in entry["inspected"], (room, rid)
