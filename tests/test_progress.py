"""`qlacs run`'s progress lines, in-process: deliveries of different keys come in any order
(each subscription has its own thread into the inbox), and the lines still come in
mission-clock order, each after the lines it depends on; a robot that shut down is never
LOST."""

from __future__ import annotations

import re

import pytest

from deploy.lost import LOST_GRACE_S
from deploy.progress import HOLD_S, Lines
from qlacs_kernel import protocol as p
from qlacs_kernel.io.bus import Delivery
from qlacs_kernel.keys import Keys

KEYS = Keys("m1")
ROUTES = {"R1": [["F", 0], ["G", 1], ["F", 2], ["H", 3]],
          "R2": [["C", 0], ["B", 1], ["A", 3], ["D", 5], ["F", 7], ["H", 8]]}


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0


def _plan(epoch: int = 1, t: float | None = None) -> Delivery:
    routes = ROUTES if epoch == 1 else {"R1": ROUTES["R1"]}
    msg = p.Plan(epoch=epoch, planner="minmax", seed=1, mine="2ee", outside="H",
                 rooms=list("FGEDABC"), routes=routes, makespan=8, lower_bound=7,
                 planning_time_s=0.01, dead=[] if epoch == 1 else ["R2"],
                 by="coordinator" if epoch == 1 else "R1", t=t)
    return Delivery("plan", KEYS.plan, p.Encoder("coordinator").encode(msg), True)


def _inspected(rid: str, room: str, t: float | None = None, epoch: int = 1) -> Delivery:
    msg = p.RoomInspected(robot=rid, room=room, epoch=epoch, step=0, cost=1.0, verdict="safe",
                          reasons=[], readings={}, q=50.0, t=t)
    return Delivery("event", KEYS.robot_event(rid), p.Encoder(rid).encode(msg), True)


def _shutdown(rid: str, rooms: list[str], t: float | None = None) -> Delivery:
    msg = p.RobotShutdown(robot=rid, pid=1, entrance="C", exit="F", path=["C", "H"],
                          inspected=rooms, ignored=[], cost=8, q_values={}, rss_bytes=1,
                          learning_bytes=1, t=t)
    return Delivery("event", KEYS.robot_event(rid), p.Encoder(rid).encode(msg), True)


def _token(rid: str, up: bool) -> Delivery:
    return Delivery("alive", KEYS.alive("robot", rid), b"", up)


def _lines(sim: bool = False) -> tuple[Lines, list[str], _Clock]:
    out: list[str] = []
    lines = Lines(KEYS, out.append)
    clock = _Clock()
    if sim:
        lines.clock = clock
    return lines, out, clock


def _stamps(out: list[str]) -> list[float]:
    return [float(re.match(r"\[(?:t=)?\s*([0-9.]+)s?\]", line).group(1)) for line in out]


def _order(out: list[str], *needles: str) -> list[int]:
    return [next(i for i, line in enumerate(out) if needle in line) for needle in needles]


@pytest.mark.parametrize("sim", [False, True], ids=["wall", "sim"])
def test_the_plan_comes_before_the_inspections_and_a_shutdown_after_them(sim):
    """Delivered: two inspections, R2's shutdown, the plan, then R2's last inspection (as seen
    in issue 14). Shown: the plan, the inspections, then the shutdown."""
    lines, out, clock = _lines(sim)
    for at, d in ((0.1, _inspected("R2", "C", t=0.0)), (0.2, _inspected("R1", "F", t=0.0)),
                  (0.3, _shutdown("R2", ["C", "D"], t=5.0)), (0.4, _plan(t=0.0)),
                  (0.5, _inspected("R2", "D", t=5.0))):
        clock.now = at
        lines.take(d, at)
        lines.tick(at)
    plan, c, f, d, down = _order(out, "plan epoch 1", "inspected C", "inspected F",
                                 "inspected D", "R2 shut down")
    assert plan < c and plan < f and d < down, out
    stamps = _stamps(out)
    assert stamps == sorted(stamps), out


def test_a_re_plan_comes_before_the_inspections_made_under_it():
    lines, out, _ = _lines()
    lines.take(_plan(), 0.0)
    lines.take(_inspected("R1", "E", epoch=2), 1.0)
    lines.tick(1.0)
    assert not any("inspected E" in line for line in out)
    lines.take(_plan(epoch=2), 1.5)
    assert _order(out, "plan epoch 2", "R1 inspected E")[0] < _order(out, "inspected E")[0]
    assert out[-1].endswith("R1 inspected E at cost 1: safe")


def test_a_line_waits_at_most_hold_s():
    """A plan that never comes (a subscriber that joined late) holds nothing for ever."""
    lines, out, _ = _lines()
    lines.take(_inspected("R1", "F"), 0.0)
    lines.tick(HOLD_S - 0.1)
    assert out == []
    lines.tick(HOLD_S)
    assert out and "R1 inspected F" in out[0]


def test_a_robot_that_shut_down_is_never_lost_whatever_the_order():
    """Its token's withdrawal handled before its shutdown: within the grace, no LOST."""
    lines, out, _ = _lines()
    lines.take(_plan(), 0.0)
    lines.take(_token("R1", True), 0.0)
    lines.take(_token("R1", False), 1.0)
    lines.tick(1.0 + LOST_GRACE_S / 2)
    lines.take(_shutdown("R1", []), 1.0 + LOST_GRACE_S / 2)
    lines.tick(10.0)
    lines.close()
    assert not any("LOST" in line for line in out), out
    lines.take(_token("R2", True), 10.0)
    lines.take(_token("R2", False), 11.0)
    lines.tick(11.0 + LOST_GRACE_S)
    assert out[-1].endswith("R2 LOST (its liveliness token vanished)")


def test_robots_the_launcher_stopped_at_the_end_are_not_called_lost():
    """`close` comes after the launcher stopped every process: tokens vanishing then are not
    deaths (a mission whose coordinator refused to start ended with every robot LOST)."""
    lines, out, _ = _lines()
    for rid in ("R1", "R2"):
        lines.take(_token(rid, True), 0.0)
    lines.take(_inspected("R1", "F"), 0.5)  # held: no plan came
    for rid in ("R1", "R2"):
        lines.take(_token(rid, False), 1.0)
    lines.close()
    assert not any("LOST" in line for line in out), out
    assert "R1 inspected F" in out[-1]  # what was held is shown


def test_a_robot_a_re_plan_leaves_out_is_lost_before_the_re_plan_line():
    """Its token vanished, and within the grace a re-plan without it comes: LOST first."""
    lines, out, _ = _lines()
    lines.take(_plan(), 0.0)
    lines.take(_token("R2", True), 0.0)
    lines.take(_token("R2", False), 1.0)
    lines.take(_plan(epoch=2), 1.1)
    lines.tick(5.0)
    lost, replan = _order(out, "R2 LOST", "plan epoch 2")
    assert lost < replan and sum("LOST" in line for line in out) == 1, out


def test_a_robot_called_lost_that_shuts_down_later_is_recalled_as_in_the_report():
    """Frozen past the grace (LOST), back, and out without learning it had been declared dead
    (no re-plan): it says `shutdown`, the coordinator counted it dead, the report says
    recalled; the line says so too (it said "shut down outside")."""
    lines, out, _ = _lines()
    lines.take(_plan(), 0.0)
    lines.take(_token("R2", True), 0.0)
    lines.take(_token("R2", False), 1.0)
    lines.tick(1.0 + LOST_GRACE_S)
    lines.take(_token("R2", True), 3.0)
    lines.take(_inspected("R2", "C"), 3.1)
    lines.take(_shutdown("R2", ["C"]), 3.2)
    assert "R2 is reachable again" in out[-3]
    assert out[-1].endswith("R2 is back but was declared dead: recalled, its 1 result(s) kept")


def test_a_re_plan_whose_predecessor_never_came_is_shown_at_once():
    """Epoch 3 without epoch 2 (no robot served it any more): its lines, and the inspections
    under it, are not held."""
    lines, out, _ = _lines()
    lines.take(_plan(), 0.0)
    lines.take(_inspected("R1", "E", epoch=3), 1.0)
    lines.take(_plan(epoch=3), 1.1)
    assert any("plan epoch 3" in line for line in out) and "R1 inspected E" in out[-1]
