"""What the commands print, in-process: off a terminal nothing is wrapped (one line per line,
grep-able); on a big mine the tables stay readable (counts, not lists of room names; no table
header over no rows); `qlacs status --once` has the live view's columns."""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

from rich.console import Console

from deploy import consoles, status
from deploy.render import summary
from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.mine_gen import generate_mine

TUNNEL = generate_mine("tunnel", 40, 1, 1)


def _text(renderable, console: Console | None = None) -> str:
    console = console or consoles.console()
    console.file = io.StringIO()
    console.print(renderable)
    return console.file.getvalue()


def test_off_a_terminal_nothing_is_wrapped():
    c = consoles.console()  # pytest captures stdout: not a terminal
    assert not c.is_terminal and c.width >= 200
    line = "[  5.60s]   R1: " + "-".join(f"t{i:04d}" for i in range(30)) + " (cost 45.2)"
    assert _text(line, c).splitlines() == [line]


def test_a_big_mine_summary_counts_rooms_and_shows_no_empty_table():
    """A fault-free 12-robot run on a generated 40-room tunnel ended with "Rooms not safe
    (40 of 40 rooms safe)" above an empty table, and robots' rows 20 lines high."""
    out = simulate(SimSpec(mine=TUNNEL, robots=12, seed=1, time_scale=0.1), [], seed=1)
    report = out.report
    text = _text(summary(report))
    assert "Rooms: all 40 inspected and safe." in text and "Rooms not safe" not in text
    rows = [line for line in text.splitlines() if line.lstrip().startswith("R")
            and " shutdown " in line]
    assert len(rows) == 12  # one line per robot
    r1 = next(r for r in report["robots"] if r["id"] == "R1")
    assert str(len(r1["inspected"])) in rows[0].split() and "t0001," not in text
    assert "lost" not in text and "before the failures" not in text and report["failures"] == []


def test_status_once_shows_the_live_views_columns():
    snap = {"mission": "m1", "phase": "running", "mine": "2ee", "planner": "minmax",
            "complete": False, "robots": [{"id": "R1", "status": "active", "room": "F",
                                           "step": 1, "route_length": 4, "inspected": ["F"],
                                           "cost": 0.0, "activity": "moving"}],
            "rooms": {"F": {"inspected_by": ["R1"], "verdict": "safe"}}, "plan_epoch": 1,
            "planned_makespan": 3.0, "lower_bound": 3.0, "elapsed_s": 1.0}
    text = _text(status.view(snap))
    header = next(line for line in text.splitlines() if line.lstrip().startswith("robot"))
    assert header.split() == ["robot", "alive", "doing", "room", "step", "insp", "cost", "Q",
                              "n", "Q", "max", "Q", "last"]
    assert "Last events" not in text


def test_the_summary_names_who_the_caps_held_back_and_keeps_access_control_apart():
    out = simulate(SimSpec(mine=TUNNEL, robots=2, seed=1, time_scale=0.1), [], seed=1)
    report = dict(out.report, launcher={"secure": {"directory": "certs"}}, rejected_messages={
        "total": 12, "by_kind": {"capped over byte rate from R2": 9, "capped oversized from R2": 1,
                                 "shape": 2},
        "by_process": {"coordinator": {"capped over byte rate from R2": 9,
                                       "capped oversized from R2": 1, "shape": 2}}})
    text = _text(summary(report))
    assert ("Caps dropped 10 message(s) before reading them (from R2: over byte rate 9, "
            "oversized 1)") in text
    assert "Rejected 2 bad message(s) on the bus (shape 2)" in text
    assert "access control and signature checks refused nothing." in text  # caps are not


def test_the_summary_names_the_robot_whose_claims_the_coordinator_refused():
    """Issue 17: each refusal counted with its reason, and the summary names who sent it."""
    from test_claims import result
    from test_coordinator_core import planned
    d = planned(Path(tempfile.mkdtemp()))
    for step in range(3):
        d.send("R2", result("R2", "E", step))  # E is on R1's route: refused, on R2's key
    report = d.core.m.report(d.core.rejected, {}, d.core._tally.senders)
    assert report["rejected_messages"]["by_sender"] == {"R2": {"not-planned": 3}}
    assert "The coordinator rejected 3 message(s) from R2 (not-planned 3)." in _text(
        summary(report))
