"""Tests of the experiment plots (deploy.plots): valid, deterministic files from reports shaped
like the ones `qlacs run` writes, layouts with and without the mine's coordinates, and one-line
errors for bad input. In-process and fast: no Zenoh, no runs."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import SUBT, needs_shared

from deploy.plots import layout, mission_figure, scaling_figure, timeline_figure
from qlacs_kernel.mine import Mine, build_mine
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine

REPO = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _robot(rid: str, path: list[str], inspected: list[str], *, dead: bool = False,
           route: list[str] | None = None, step: int = 0) -> dict:
    """A robot entry with the fields of a real report (qlacs.report/1)."""
    return {
        "id": rid, "pid": 1000 + int(rid[1:]), "host": "vm", "entrance": (path or route)[0],
        "exit": None if dead else path[-2], "path": [] if dead else path,
        "inspected": inspected, "ignored": [], "cost": 0.0 if dead else float(len(path) - 1),
        "status": "dead" if dead else "shutdown", "room": (route or path)[max(step - 1, 0)],
        "step": step or len(path), "route_length": len(route or path),
        "planned_route": route or path, "died_at": 1797291010.39 if dead else None,
        "recalled": False, "taken_over": {}, "claimed": inspected,
    }


def _report_2ee() -> dict:
    """2EE with R2 killed after its first room (like `--fault kill:R2:after=1`): R3 takes
    over B, A and D; one warning, one unsafe room, G missed."""
    verdicts = {"F": ("R1", "safe"), "E": ("R3", "safe"), "D": ("R3", "warning"),
                "A": ("R3", "unsafe"), "B": ("R3", "inconclusive"), "C": ("R2", "safe")}
    rooms = {room: {"inspected_by": [rid], "verdict": verdict, "readings": {}, "reasons": [],
                    "cost": 1.0} for room, (rid, verdict) in verdicts.items()}
    rooms["G"] = {"inspected_by": [], "verdict": None, "readings": None, "reasons": []}
    return {
        "schema": "qlacs.report/1", "mission": "m-test-2ee", "mine": "paper 2EE (Table 4)",
        "planner": "minmax", "complete": False, "makespan": 9.0, "lower_bound": 7.0,
        "robots": [
            _robot("R1", ["F", "G", "F", "H"], ["F"]),
            _robot("R2", [], ["C"], dead=True, route=["C", "B", "A", "D", "F", "H"], step=1),
            _robot("R3", ["F", "E", "B", "A", "D", "F", "H"], ["E", "B", "A", "D"]),
        ],
        "rooms": rooms, "missed": ["G"], "duplicates": [],
    }


def _without_coords(mine: Mine) -> Mine:
    return build_mine(name=f"{mine.name} (no coordinates)", source="builtin:test",
                      edges=mine.edges, exits=mine.exits, rooms=mine.rooms)


def _check_files(paths: list[Path], out: Path) -> None:
    assert paths == [out.with_suffix(".png"), out.with_suffix(".svg")]
    png, svg = paths
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    import matplotlib.image

    pixels = matplotlib.image.imread(png)
    assert pixels.shape[0] > 0 and pixels.shape[1] > 0
    assert ET.parse(svg).getroot().tag.endswith("svg")


def test_mission_figure_writes_valid_png_and_svg(tmp_path: Path) -> None:
    out = tmp_path / "figs" / "mission"  # a directory that does not exist yet
    _check_files(mission_figure(_report_2ee(), load_mine("2ee"), out), out)


def test_mission_figure_svg_is_byte_identical_for_the_same_input(tmp_path: Path) -> None:
    first = mission_figure(_report_2ee(), load_mine("2ee"), tmp_path / "a" / "m")[1]
    second = mission_figure(_report_2ee(), load_mine("2ee"), tmp_path / "b" / "m")[1]
    assert first.read_bytes() == second.read_bytes()


def test_mission_figure_on_a_mine_without_coordinates(tmp_path: Path) -> None:
    mine = _without_coords(load_mine("2ee"))
    _check_files(mission_figure(_report_2ee(), mine, tmp_path / "m"), tmp_path / "m")


def test_mission_figure_draws_walks_through_rooms_it_did_not_stop_in(tmp_path: Path) -> None:
    mine = generate_mine("grid", 120, 2, 7)  # past the label and arrow thresholds
    far = max(mine.rooms, key=lambda r: mine.closure().cost(mine.exits[0], r))
    report = {"robots": [{"id": "R1", "path": [mine.exits[0], far, mine.exits[0], mine.outside],
                          "inspected": [far], "status": "shutdown"}],
              "rooms": {far: {"inspected_by": ["R1"], "verdict": "safe"}}}
    _check_files(mission_figure(report, mine, tmp_path / "grid"), tmp_path / "grid")


@pytest.mark.parametrize(("change", "named"), [
    (lambda r: r.pop("robots"), "'robots'"),
    (lambda r: r.pop("rooms"), "'rooms'"),
    (lambda r: r.update(robots={"R1": {}}), "'robots' must be a list"),
    (lambda r: r["robots"][0].pop("id"), "'id'"),
    (lambda r: r["robots"][0].pop("path"), "robot R1 has no 'path'"),
    (lambda r: r["robots"][0].update(path="FGH"), "'path' must be a list"),
    (lambda r: r["robots"].append(copy.deepcopy(r["robots"][0])), "robot 'R1' twice"),
    (lambda r: r["rooms"]["A"].update(verdict="fine"), "unknown verdict 'fine'"),
    (lambda r: r["robots"][2]["path"].insert(1, "Z9"), "does not have: Z9"),
    (lambda r: r["rooms"].update(Q={"verdict": None}, P={"verdict": None}),
     "does not have: P, Q"),
])
def test_a_bad_report_is_a_value_error_naming_the_problem(tmp_path: Path, change, named) -> None:
    report = _report_2ee()
    change(report)
    with pytest.raises(ValueError, match=named.replace("(", r"\(")):
        mission_figure(report, load_mine("2ee"), tmp_path / "m")
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_a_report_that_is_not_an_object_is_a_value_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="JSON object"):
        mission_figure(["robots"], load_mine("2ee"), tmp_path / "m")  # type: ignore[arg-type]


def test_layout_uses_the_mines_own_coordinates() -> None:
    for mine in (load_mine("2ee"), generate_mine("grid", 50, 1, 7)):
        pos = layout(mine)
        assert set(pos) == {*mine.rooms, mine.outside}
        assert all(pos[r] == mine.coords[r] for r in mine.coords)


def test_layout_puts_an_outside_without_coordinates_beyond_the_exits() -> None:
    mine = load_mine("2ee")
    rooms_only = build_mine(name="2ee", source="builtin:test", edges=mine.edges, exits=mine.exits,
                            rooms=mine.rooms, coords={r: mine.coords[r] for r in mine.rooms})
    pos = layout(rooms_only)
    assert all(pos[r] == mine.coords[r] for r in mine.rooms)
    assert all(math.isfinite(v) for v in pos["H"]) and list(pos.values()).count(pos["H"]) == 1


def test_layout_without_coordinates_is_deterministic_and_finite() -> None:
    mine = _without_coords(load_mine("2ee"))
    pos = layout(mine)
    assert set(pos) == {*mine.rooms, mine.outside}
    assert all(math.isfinite(v) for xy in pos.values() for v in xy)
    assert len(set(pos.values())) == len(pos)  # no two rooms on the same spot
    assert layout(_without_coords(load_mine("2ee"))) == pos


@pytest.mark.parametrize(("kind", "rooms"), [("cave", 300), ("tunnel", 1200)])
def test_layout_of_large_mines_without_coordinates_is_quick(kind: str, rooms: int) -> None:
    mine = _without_coords(generate_mine(kind, rooms, 2, 1))
    started = time.perf_counter()
    pos = layout(mine)
    assert time.perf_counter() - started < 1.0
    assert len(pos) == rooms + 1 and all(math.isfinite(v) for xy in pos.values() for v in xy)
    assert layout(mine) == pos


@needs_shared
def test_subt_maps_have_no_coordinates_and_get_a_readable_layout(tmp_path: Path) -> None:
    mine = load_mine(SUBT / "tunnel_circuit_practice_03.dot", skip_unreachable=True)
    assert not mine.coords and len(mine.rooms) > 200
    pos = layout(mine)
    assert len(set(pos.values())) == len(pos)
    door = sorted(math.dist(pos[a], pos[b]) for a, b, _ in mine.edges)[len(mine.edges) // 2]
    closest = min(math.dist(p, q) for p in pos.values() for q in pos.values() if p != q)
    assert closest > door / 10  # spring-refined: rooms do not pile up
    report = {"robots": [{"id": "R1", "path": [mine.exits[0], mine.outside]}], "rooms": {}}
    _check_files(mission_figure(report, mine, tmp_path / "subt"), tmp_path / "subt")


def _scaling_rows() -> list[dict]:
    rows = []
    for planner, base in (("minmax", 7.0), ("paper", 11.0)):
        for robots in (2, 3, 4):
            for repeat in range(3):
                rows.append({"robots": robots, "planner": planner,
                             "makespan": base - robots + repeat / 2,
                             "wall_time_s": 1.0 + robots / 3 + repeat / 10,
                             "memory_mb": None if planner == "paper" else 40.0 + robots})
    return rows


def test_scaling_figure_with_two_planners(tmp_path: Path) -> None:
    out = tmp_path / "scaling"
    _check_files(scaling_figure(_scaling_rows(), out), out)
    again = scaling_figure(_scaling_rows(), tmp_path / "again")[1]
    assert again.read_bytes() == out.with_suffix(".svg").read_bytes()


@pytest.mark.parametrize(("rows", "named"), [
    ([], "no runs"),
    ([{"planner": "minmax", "makespan": 7}], "row 1: 'robots'"),
    ([{"robots": 2, "planner": "", "makespan": 7}], "row 1: 'planner'"),
    ([{"robots": 2, "planner": "minmax", "makespan": "7"}], "row 1: 'makespan'"),
    ([{"robots": 2, "planner": "minmax"}, "x"], "row 2"),
])
def test_bad_scaling_rows_are_value_errors(tmp_path: Path, rows: list, named: str) -> None:
    with pytest.raises(ValueError, match=named):
        scaling_figure(rows, tmp_path / "s")


def _events(*, faults: bool) -> list[dict]:
    events: list = [
        {"kind": "plan", "t": 0.0, "epoch": 1, "by": "coordinator", "dead": [], "makespan": 7},
        {"kind": "inspected", "t": 0.01, "robot": "R2", "room": "C", "verdict": "safe", "cost": 0},
        {"kind": "inspected", "t": 0.02, "robot": "R1", "room": "F", "verdict": "safe", "cost": 0},
        {"kind": "inspected", "t": 0.08, "robot": "R3", "room": "E", "verdict": "safe", "cost": 1},
        {"kind": "shutdown", "t": 0.2, "robot": "R1", "status": "shutdown"},
        {"kind": "someday", "t": 0.3}, {"kind": "inspected", "robot": "R3"}, "not an event",
    ]
    if faults:
        events += [
            {"kind": "fault", "t": 0.06, "action": "kill", "target": "R2", "detail": "after=1"},
            {"kind": "lost", "t": 0.067, "robot": "R2"},
            {"kind": "failure", "t": 0.069, "robot": "R2", "detection_latency_s": 0.0072},
            {"kind": "plan", "t": 0.16, "epoch": 2, "by": "R1", "dead": ["R2"], "makespan": 9},
            {"kind": "fault", "t": 0.2, "action": "pause", "target": "sensors"},
            {"kind": "inspected", "t": 0.26, "robot": "R3", "room": "B", "verdict": "safe"},
            {"kind": "shutdown", "t": 0.56, "robot": "R3", "status": "shutdown"},
        ]
    return events


def test_timeline_without_faults_writes_nothing(tmp_path: Path) -> None:
    assert timeline_figure(_events(faults=False), tmp_path / "t") == []
    assert timeline_figure([], tmp_path / "t") == []
    assert not list(tmp_path.iterdir())


def test_timeline_with_a_kill_a_loss_and_a_replan(tmp_path: Path) -> None:
    out = tmp_path / "timeline"
    _check_files(timeline_figure(_events(faults=True), out, title="kill R2"), out)
    again = timeline_figure(_events(faults=True), tmp_path / "again", title="kill R2")[1]
    assert again.read_bytes() == out.with_suffix(".svg").read_bytes()


def test_a_replan_alone_or_a_lost_robot_alone_is_worth_a_timeline(tmp_path: Path) -> None:
    replan = [{"kind": "plan", "t": 1.0, "epoch": 2, "by": "R1", "dead": ["R2"]}]
    lost = [{"kind": "lost", "t": 1.0, "robot": "R2"}]
    assert len(timeline_figure(replan, tmp_path / "replan")) == 2
    assert len(timeline_figure(lost, tmp_path / "lost")) == 2


def test_importing_plots_is_cheap_and_drawing_never_touches_pyplot(tmp_path: Path) -> None:
    """The CLI imports deploy modules at start-up: matplotlib must wait until a plot is drawn,
    and drawing must not go through pyplot (global figures, a GUI backend)."""
    code = (
        "import sys\nimport deploy.plots as p\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported at start-up'\n"
        f"p.scaling_figure([{{'robots': 2, 'planner': 'minmax', 'makespan': 7}}], "
        f"__import__('pathlib').Path({str(tmp_path / 's')!r}))\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "s.png").is_file()
