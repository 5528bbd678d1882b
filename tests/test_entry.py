"""The entry decision (issue 14): the pure function and its exit codes, table-driven; the
report field; the three missions of the issue in the simulator (the same cores `qlacs run`
runs; their process twins are in tests/test_mission.py); and every view that shows it."""

from __future__ import annotations

import json

import pytest
from conftest import REPO
from rich.console import Console

from deploy import history, status
from deploy.entry_view import live_entry, short
from deploy.render import live_view, summary
from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.schedule import parse
from qlacs_kernel import entry as e
from qlacs_kernel.hazards import PROFILES
from qlacs_kernel.mine_io import load_mine

SAFE = {"verdict": "safe", "readings": {"ch4": 0.2, "o2": 20.8}, "reasons": []}
WARN = {"verdict": "warning", "readings": {"ch4": 1.2, "o2": 20.8},
        "reasons": ["methane CH4 1.2 % >= 1 % (warning)"]}
UNSAFE = {"verdict": "unsafe", "readings": {"ch4": 2.0, "o2": 20.8},
          "reasons": ["methane CH4 2 % >= 1.5 % (unsafe)"]}
LOW_O2 = {"verdict": "unsafe", "readings": {"ch4": 0.1, "o2": 18.0},
          "reasons": ["oxygen O2 18 % < 19.5 % (unsafe)"]}
DOUBT = {"verdict": "inconclusive", "readings": {"ch4": None, "o2": None},
         "reasons": ["methane CH4: sample missing or not a number (inconclusive)"]}
NONE = {"verdict": None, "readings": {}, "reasons": []}


@pytest.mark.parametrize("rooms, missing, aborted, decision, code", [
    ({"A": SAFE, "B": SAFE}, {}, None, "clear", 0),
    ({"A": SAFE, "B": WARN}, {}, None, "clear", 0),
    ({"A": UNSAFE, "B": SAFE}, {}, None, "do-not-enter", 4),
    ({"A": LOW_O2}, {}, None, "do-not-enter", 4),
    ({"A": DOUBT, "B": SAFE}, {}, None, "not-cleared", 5),
    ({"A": NONE, "B": SAFE}, {}, None, "not-cleared", 1),
    ({"A": SAFE}, {"U": "not reachable"}, None, "not-cleared", 1),  # unreachable, left out
    # First match wins: 4 before everything (the hazard is known), then 3, 1, 5.
    ({"A": UNSAFE, "B": NONE, "C": DOUBT}, {}, None, "do-not-enter", 4),
    ({"A": UNSAFE, "B": NONE}, {}, "stopped by a signal", "do-not-enter", 4),
    ({"A": SAFE, "B": NONE}, {}, "mission not finished within 1 s", "not-cleared", 3),
    ({"A": SAFE, "B": SAFE}, {}, "stopped by a signal", "not-cleared", 3),  # never clear
    ({"A": DOUBT, "B": NONE}, {}, None, "not-cleared", 1),
    ({"A": DOUBT, "B": WARN}, {}, None, "not-cleared", 5),
    ({}, {}, None, "clear", 0),
])
def test_the_decision_and_its_exit_code(rooms, missing, aborted, decision, code):
    got = e.decide(rooms, missing, aborted=aborted)
    assert got.decision == decision
    assert e.exit_code(got.as_dict()) == code
    if decision == "do-not-enter":
        assert set(got.unsafe) == {r for r, i in rooms.items() if i["verdict"] == "unsafe"}
    if decision == "not-cleared":
        assert set(got.not_inspected) == set(missing) | {
            r for r, i in rooms.items() if not i["verdict"]}
        assert set(got.inconclusive) == {r for r, i in rooms.items()
                                         if i["verdict"] == "inconclusive"}


def test_details_name_the_reading_its_value_the_limit_and_what_to_do():
    got = e.decide({"E": UNSAFE, "O": LOW_O2, "G": WARN}, {})
    (ch4,) = got.unsafe["E"]
    assert (ch4["reading"], ch4["value"], ch4["limit"]) == ("ch4", 2.0, 1.5)
    assert ch4["text"] == "methane CH4 2 % >= 1.5 % (us-coal unsafe limit)"
    (o2,) = got.unsafe["O"]
    assert o2["below"] and o2["text"] == "oxygen O2 18 % < 19.5 % (us-coal unsafe limit)"
    (warn,) = got.warnings["G"]
    assert warn["limit"] == 1.0 and warn["action"] == PROFILES["us-coal"].actions["ch4"]
    # Another profile, other limits: 1.2 % CH4 is below NSW's warning level.
    assert e.decide({"G": {**WARN, "verdict": "safe"}}, {}, PROFILES["nsw"]).warnings == {}
    # Unsafe for a reason without a reading behind it: the reason is kept, never dropped.
    odd = e.decide({"X": {"verdict": "unsafe", "readings": {}, "reasons": ["r (unsafe)"]}}, {})
    assert odd.unsafe == {"X": [{"text": "r (unsafe)"}]}


def test_why_a_room_was_not_inspected():
    robots = [{"id": "R1", "status": "shutdown", "planned_route": ["F", "G"]},
              {"id": "R2", "status": "dead", "planned_route": ["C", "B"]}]
    why = e.why_missed(["B", "G"], ["U"], robots)
    assert why["U"].startswith("not reachable")
    assert why["B"] == "on the route of R2, which died; no survivor inspected it"
    assert why["G"] == "no robot inspected it"
    assert e.why_missed(["B"], [], robots, aborted="x")["B"] == "the mission was aborted first (x)"
    assert e.why_missed(["B"], [], robots[1:])["B"] == "every robot died (R2)"
    assert e.why_missed(["B"], [], robots, running=True)["B"] == e.NOT_YET


def _mission(faults: list[str], mine: str = "2ee"):
    m = load_mine(mine)
    out = simulate(SimSpec(mine=m, robots=3, time_scale=0.1), [parse(f) for f in faults],
                   seed=1)
    assert invariants.check(out, m, 1) == []  # among them: exit code == the report's decision
    return out


METHANE = str(REPO / "docs" / "examples" / "2ee-methane-in-E.json")


@pytest.mark.parametrize("faults, mine, decision, code", [
    ([], "2ee", "clear", 0),
    ([], METHANE, "do-not-enter", 4),
    (["sensor:*:tg:nan"], "2ee", "not-cleared", 5),
    (["sensor:*:tg:nan"], METHANE, "not-cleared", 5),  # E's methane is not seen: not safe
    (["sensor:A:tg:nan"], METHANE, "do-not-enter", 4),  # an inconclusive A does not hide E
])
def test_the_issues_missions_decide_and_exit_alike(faults, mine, decision, code):
    out = _mission(faults, mine)
    r = out.report
    assert r["entry_decision"] == r["entry"]["decision"] == decision
    assert out.codes["coordinator"] == code
    assert r["complete"]  # coverage is one thing, the decision another
    if decision == "do-not-enter":
        assert list(r["entry"]["unsafe"]) == ["E"]
        assert r["entry"]["unsafe"]["E"][0]["reading"] == "ch4"
    if code == 5:  # every gas sample NaN: no room can be cleared, and each is named
        assert sorted(r["entry"]["inconclusive"]) == sorted(r["rooms"])
    first = _first_line(r)
    assert first.startswith(f"ENTRY: {short(r['entry']).split(':')[0]}")
    assert "COMPLETE" not in first


def _first_line(report: dict) -> str:
    console = Console(width=80, record=True)
    console.print(summary(report))
    return console.export_text().splitlines()[0]


def test_an_old_report_gets_the_same_decision_from_the_same_function(tmp_path):
    r = _mission([], METHANE).report
    old = {k: v for k, v in r.items() if k not in ("entry", "entry_decision")}
    assert e.entry_of(old) == r["entry"]
    assert _first_line(old) == _first_line(r)
    # qlacs history reads it from the report beside the store.
    from coordinator.store import STORE_FILE, MissionStore
    run = tmp_path / "run"
    run.mkdir()
    store = MissionStore.open(run / STORE_FILE, r["mission"])
    store.close()
    (run / "report.json").write_text(json.dumps(old))
    (listed,) = history.find(tmp_path)
    assert listed["entry_decision"] == "do-not-enter"
    console = Console(width=80, record=True)
    console.print(history.table([listed]))
    assert "DO NOT ENTER" in console.export_text()
    # A report too damaged to decide from is listed, without a decision.
    (run / "report.json").write_text(json.dumps({**old, "rooms": ["E"]}))
    assert history.find(tmp_path)[0]["entry_decision"] is None


def test_status_decides_live_with_the_same_function():
    r = _mission([], METHANE).report
    running = {"phase": "running", "rooms": {room: {"inspected_by": [], "verdict": None}
                                             for room in r["rooms"]}, "robots": []}
    assert short(live_entry(running)) == "NOT CLEARED: 7 rooms to inspect yet"
    # E heard unsafe on the bus before the next snapshot: do-not-enter at once.
    heard = {"E": {k: r["rooms"]["E"][k] for k in ("verdict", "readings", "reasons")}}
    now = live_entry(running, heard)
    assert now["decision"] == "do-not-enter" and now["unsafe"] == r["entry"]["unsafe"]
    # Every room heard safe while robots are still out: not cleared until the mission ends.
    safe = {room: {"inspected_by": ["R1"], "verdict": "safe"} for room in r["rooms"]}
    assert short(live_entry({**running, "rooms": safe})) == (
        "NOT CLEARED: every room inspected, the mission has not ended")
    assert live_entry({**running, "rooms": safe, "phase": "finished"})["decision"] == "clear"
    console = Console(width=80, record=True)
    console.print(live_view({"rooms": [], "robots": [], "entry": now}))
    assert "entry DO NOT ENTER: 1 room unsafe (E)" in console.export_text()


def test_status_once_shows_the_decision():
    r = _mission([], METHANE).report
    snap = {"mission": "m", "phase": "running", "mine": r["mine"], "planner": "minmax",
            "robots": [], "rooms": {room: {k: info[k] for k in ("inspected_by", "verdict",
                                                                 "readings", "reasons")}
                                    for room, info in r["rooms"].items()}}
    console = Console(width=80, record=True)
    console.print(status.view(snap))
    assert "entry DO NOT ENTER: 1 room unsafe (E)" in console.export_text()
