"""What the user sees of radio contact (issue 15): per robot in contact / out of contact since /
overdue / dead and its time out of contact; results delivered late and how late; relays
dropped and where. In the report (`contact`, `results_at_base_s`), the summary, `qlacs
replay` and `qlacs status`; nothing of it under ``--comms full``."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from coordinator import replay
from coordinator.contact import ContactLog, late_results
from coordinator.records import Inspection
from deploy import monitor
from deploy.render import summary
from deploy.render_live import live_view
from deploy.sim.mission import SimSpec, SimStore, simulate
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.fault_specs import parse_fault
from qlacs_kernel.io.bus import Delivery
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_gen import generate_mine

TUNNEL = generate_mine(kind="tunnel", rooms=30, exits=1, seed=3)  # 15.8 deep from the outside


def _run(comms: str, faults=(), extra=None):
    spec = SimSpec(mine=TUNNEL, robots=4, comms=parse_comms(comms), time_scale=1.0)
    return simulate(spec, list(faults), seed=1, keep_log=True, extra=extra)


def _text(renderable) -> str:
    console = Console(width=100, file=io.StringIO(), record=True, color_system=None)
    console.print(renderable)
    return console.export_text()


def test_the_contact_log_counts_spells_and_names_states():
    log = ContactLog()
    log.gone("R1", 110.0)
    log.back("R1", 115.0)
    log.gone("R1", 120.0)
    log.gone("R1", 121.0)  # still away: the spell began at 120
    assert log.entry("R1", "active", 100.0, 130.0) == {
        "state": "out of contact", "since_s": 20.0, "out_of_contact_s": 15.0}
    log.back("R1", 125.0)
    assert log.entry("R1", "active", 100.0, 130.0)["state"] == "in contact"
    assert log.entry("R1", "shutdown", 100.0, 130.0)["out_of_contact_s"] == 10.0
    log.overdue.add("R2")
    assert log.entry("R2", "dead", 100.0, 130.0)["state"] == "overdue"
    assert log.entry("R3", "dead", 100.0, 130.0)["state"] == "dead"


def test_late_results_are_those_stored_well_after_their_inspection():
    def rec(robot: str, at: float, inspected_at: float | None) -> Inspection:
        return Inspection(robot, "safe", [], {}, 0.0, 1, at, inspected_at=inspected_at)

    late = late_results({"A": [rec("R1", 20.0, 10.0)], "B": [rec("R1", 20.0, 16.0)],
                         "C": [rec("R2", 5.0, 4.5)], "D": [rec("R2", 9.0, None)]})
    assert (late["count"], late["median_s"], late["max_s"]) == (2, 7.0, 10.0)
    assert late["by_robot"] == {"R1": {"count": 2, "median_s": 7.0, "max_s": 10.0}}
    assert late_results({})["count"] == 0


def test_the_report_says_how_contact_went_and_full_says_nothing():
    out = _run("visibility:max=5")
    r, c = out.report, out.report["contact"]
    assert c["comms"] == "visibility:max=5,relays=0"
    radio = out.comms["out_of_contact_s"]  # the radio's own account
    for rid, entry in c["robots"].items():
        assert entry["state"] == "shut down"
        # Base sees a token go a lease after the cut and come back after a relink.
        assert abs(entry["out_of_contact_s"] - radio.get(rid, 0.0)) < 1.5
    assert max(x["out_of_contact_s"] for x in c["robots"].values()) > 10.0
    late = c["late"]
    assert late["count"] > 0 and 1.0 < late["median_s"] <= late["max_s"]
    assert set(late["by_robot"]) <= {rid for rid, t in radio.items() if t > 1.0}
    assert r["results_at_base_s"] > 0
    text = _text(summary(r))
    assert "Radio visibility:max=5,relays=0" in text and "result(s) late" in text
    full = _run("full").report
    assert "contact" not in full and full["results_at_base_s"] is not None
    assert "Radio" not in _text(summary(full)) and "late" not in _text(summary(full))


def test_a_robot_killed_out_of_contact_is_overdue_in_the_report():
    out = _run("visibility:max=5", faults=[parse_fault("kill:R3:after=3")])
    states = {rid: e["state"] for rid, e in out.report["contact"]["robots"].items()}
    assert states["R3"] == "overdue" and set(states.values()) == {"overdue", "shut down"}
    recall = _run("visibility:max=5,policy=recall").report["contact"]["robots"]
    assert "dead" in {e["state"] for e in recall.values()}


def test_relays_dropped_are_the_robots_word_in_report_and_radio():
    out = _run("visibility:max=5,relays=2")
    relays = out.report["contact"]["relays"]
    assert relays and [(x["robot"], x["room"]) for x in relays] == [
        (rid, room) for rid, room, _ in out.comms["relays"]]
    assert all(x["left"] in (0, 1) and x["t_s"] >= 0 for x in relays)
    logs = [text for _, name, _, text in out.logs]
    assert sum("dropped a relay in" in t for t in logs) >= 2 * len(relays)  # robot, base
    assert "relays dropped in" in _text(summary(out.report))


def test_replay_rebuilds_the_same_contact(monkeypatch):
    """`qlacs replay` rebuilds the report from the store: contact comes back the same."""
    stores: list[SimStore] = []
    monkeypatch.setattr(SimStore, "close", lambda self: stores.append(self))
    out = _run("visibility:max=5,relays=2")
    again, _, _ = replay._rebuild(stores[-1])
    assert again["contact"] == out.report["contact"]
    assert again["results_at_base_s"] == out.report["results_at_base_s"]


def test_status_shows_contact_while_the_mission_runs():
    """The coordinator's snapshot carries contact mid-mission; the live view shows a robot
    whose token vanished while out of contact as away (not LOST), with its relays."""
    seen: list[dict] = []

    def spy(world):
        world.at(12.0, lambda: seen.append(world.nodes["coordinator"].core.contact_extra()))

    _run("visibility:max=5", extra=spy)
    away = {rid: e for rid, e in seen[0]["contact"]["robots"].items()
            if e["state"] == "out of contact"}
    assert away and all(e["since_s"] is not None for e in away.values())

    keys = Keys("m1")
    w = monitor.Watch(keys)
    w.on_snapshot({"robots": [{"id": "R1", "status": "active", "activity": "moving"},
                              {"id": "R2", "status": "active", "activity": "deciding"}],
                   "rooms": {}, "contact": {
                       "robots": {"R1": {"state": "out of contact", "since_s": 12.0,
                                         "out_of_contact_s": 3.0},
                                  "R2": {"state": "in contact", "since_s": None,
                                         "out_of_contact_s": 0.0}},
                       "relays": [{"robot": "R1", "room": "t0005", "left": 0, "t_s": 4.0}]}})
    for rid, up in (("R1", True), ("R2", True), ("R1", False)):
        w.on_delivery(Delivery("alive", keys.alive("robot", rid), b"", up))
    rows = {r["id"]: r for r in w.frame()["robots"]}
    assert rows["R1"]["alive"] == "away" and rows["R1"]["contact"] == "away 12s, relay t0005"
    assert rows["R2"]["contact"] == "ok"
    assert "contact" in _text(live_view(w.frame()))


@pytest.mark.parametrize("snap", [{"robots": [{"id": "R1", "status": "active"}], "rooms": {}},
                                  {"robots": [{"id": "R1", "status": "active"}], "rooms": {},
                                   "contact": None}])
def test_status_without_contact_has_no_contact_column(snap):
    w = monitor.Watch(Keys("m1"))
    w.on_snapshot(snap)
    assert "contact" not in w.frame()["robots"][0]
    assert "contact" not in _text(live_view(w.frame()))
