"""The live monitor's picture of a mission, kept up to date from what the bus delivers.

`Watch` holds what `qlacs status` live knows: the coordinator's last snapshot (or its final
report), brought up to date by the robots' decisions, their liveliness tokens, plans, faults and
aborts heard since. It does no I/O (`deploy.status.live` feeds it), so it can be driven in tests
with hand-made deliveries and a fake clock.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rich.text import Text

from deploy.entry_view import live_entry
from deploy.lost import LostRule
from deploy.monitor_rows import robot_row
from deploy.render import verdict_text
from deploy.render_live import LIVE_EVENTS, clock
from deploy.render_sensors import inspectors
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth, refusal_lines
from qlacs_kernel.entry import entry_of
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.io.bus import Delivery
from qlacs_kernel.keys import Keys, natural_key

log = logging.getLogger(__name__)

_EVENT_TYPES = (p.RoomInspected, p.RoomIgnored, p.RobotShutdown, p.RoomClaimed,
                p.ReplanCommit, p.ResultRelay, p.RelayDropped)


def from_report(report: dict[str, Any]) -> dict[str, Any]:
    """A final snapshot built from the coordinator's report.

    Here rather than in `deploy.status` (which re-exports it) because `Watch.on_report` needs
    it, and `deploy.status` imports `Watch`."""
    return {"mission": report["mission"], "mine": report["mine"], "planner": report["planner"],
            "phase": "aborted" if report.get("aborted") else "finished",
            "robots": report["robots"], "rooms": report["rooms"],
            "complete": report["complete"], "missed": report["missed"],
            "elapsed_s": (report.get("startup_s") or 0) + (report.get("wall_time_s") or 0),
            "plan_epoch": report.get("plan_epochs") or 0, "aborted": report.get("aborted"),
            "planned_makespan": report.get("makespan"), "lower_bound": report.get("lower_bound"),
            "entry": entry_of(report),
            "rejected": (report.get("rejected_messages") or {}).get("by_kind") or {},
            "contact": report.get("contact")}  # under visibility (None: full, or older)


@dataclass(frozen=True, slots=True)
class Event:
    """One line of the event list: when status heard it (unix seconds) and what."""

    at: float
    text: Text
    kind: str = ""
    names: tuple[str, ...] = ()


class Watch:
    """What the live view knows: the coordinator's last snapshot (or its final report), brought
    up to date by what the bus said since. No I/O: `deploy.status.live` feeds it; `frame` is
    what to draw.

    A snapshot lags the bus by up to a poll; what the bus said only adds to it (a room heard
    inspected stays inspected). A robot whose token vanished is LOST by the rule progress
    lines follow (`deploy.lost.LostRule`: no shutdown within the grace; before, status said
    LOST at once for robots that had shut down normally): `tick` applies it as time passes."""

    def __init__(self, keys: Keys, now: Callable[[], float] = time.time) -> None:
        self.keys, self.auth = keys, Auth(keys.mission)  # secure: checks every signature
        self.now = now
        self.started = now()
        self.snap: dict[str, Any] | None = None
        self.final: dict[str, Any] | None = None
        self.mission_start: float | None = None  # by our clock
        self.events: deque[Event] = deque(maxlen=LIVE_EVENTS)
        self.alive: dict[str, bool] = {}  # robot -> its token is there (robots seen)
        self.processes: dict[str, bool] = {}  # coordinator / sensors -> token there
        self.inspected: dict[str, tuple[str, str]] = {}  # room -> (robot, verdict), heard
        self.results: dict[str, dict[str, Any]] = {}  # room -> verdict, readings, reasons
        self.heard: dict[str, set[str]] = {}  # robot -> rooms heard it inspected
        self.claims: dict[str, str] = {}  # room -> robot, heard claimed and not inspected
        self.last_q: dict[str, float] = {}  # robot -> Q of its last decision
        self.suspect: dict[str, set[str]] = {}  # robot -> sensor kinds heard not trusted
        #: robot -> (step, room, cost) of the last decision or shutdown heard from it
        self.last_heard: dict[str, tuple[int, str, float]] = {}
        self.shutdown: set[str] = set()
        self.recalled: set[str] = set()  # came back after it was declared dead
        self.dead: set[str] = set()  # left out of a plan, or in a re-plan commit
        self.routes: dict[str, int] = {}  # robot -> visits of its route in plan `epoch`
        self.epoch = 0  # newest plan heard on the bus
        self.makespan: float | None = None  # its makespan
        self.aborted: str | None = None
        self.note: str | None = None
        self.changed = True
        self._seen: set[tuple[Any, ...]] = set()
        self.lost = LostRule()

    # -- feeding ------------------------------------------------------------------------------

    def on_snapshot(self, snap: dict[str, Any]) -> None:
        if self.final is not None or not isinstance(snap, dict):
            return
        if self.mission_start is None and isinstance(snap.get("elapsed_s"), int | float):
            self.mission_start = self.now() - snap["elapsed_s"]
        old = {k: v for k, v in (self.snap or {}).items() if k != "elapsed_s"}
        if old != {k: v for k, v in snap.items() if k != "elapsed_s"}:
            self.changed = True
        self.snap = snap

    def on_report(self, report: dict[str, Any]) -> None:
        final = from_report(report)
        self.final = final
        self.claims.clear()
        self._say(f"report: mission {final['phase']}, "
                  f"{'complete' if final['complete'] else 'NOT complete'}",
                  "bold green" if final["complete"] else "bold red")

    def on_delivery(self, d: Delivery) -> None:
        """Take one delivery; anything that does not decode, or is not what its key says, is
        ignored (the coordinator counts rejections: a monitor only looks)."""
        try:
            self._take(d)
        except (ProtocolError, KeyError, TypeError, ValueError, AttributeError) as err:
            log.debug("ignored a delivery on %s: %s", d.key, err)

    def set_note(self, note: str | None) -> None:
        if note != self.note:
            self.note, self.changed = note, True

    def _take(self, d: Delivery) -> None:
        chunks = self.keys.chunks(d.key)
        if d.channel == "alive" and len(chunks) == 3:
            if chunks[1] == "robot":
                self._robot_token(chunks[2], d.put)
            else:
                self._process_token(chunks[1], d.put)
        elif d.channel == "event" and len(chunks) == 3:
            self._robot_event(self._open(d, _EVENT_TYPES, chunks[1]))
        elif d.channel == "plan":
            self._plan(self._open(d, p.Plan))
        elif d.channel == "control":
            reason = self._open(d, p.Abort).reason
            if self.aborted is None:
                self.aborted = reason
                self._say(f"ABORT: {reason}", "bold red")
        elif d.channel == "fault":
            self._fault(self._open(d, (p.Fault, p.FaultNotice)))
        elif d.channel == "report" and self.final is None:
            self.on_report(self._open(d, p.Report).report)

    def _open(self, d: Delivery, expect, sender: str | None = None) -> p.Message:
        return self.auth.open(d.key, d.payload, expect=expect, sender=sender, fresh=False).msg

    def _say(self, text: str | Text, style: str = "", kind: str = "",
             names: tuple[str, ...] = ()) -> None:
        line = text if isinstance(text, Text) else Text(text, style=style)
        self.events.append(Event(self.now(), line, kind, names))
        self.changed = True

    def _once(self, *key: Any) -> bool:
        """True the first time `key` is seen: robots re-send results until they are stored."""
        if key in self._seen:
            return False
        self._seen.add(key)
        return True

    def _robot_token(self, rid: str, up: bool) -> None:
        before = self.alive.get(rid)
        self.alive[rid] = up
        self.changed = True
        if up and before is None:
            last = self.events[-1] if self.events else None
            names = tuple(sorted((*last.names, rid), key=natural_key)) if (
                last is not None and last.kind == "up") else (rid,)
            if last is not None and last.kind == "up":
                self.events.pop()
            text = f"{names[0]} is up" if len(names) == 1 else (
                f"{len(names)} robots are up: {', '.join(names)}")
            self._say(text, "", "up", names)
        elif up and before is False:
            if self.lost.back(rid):
                self._say(f"{rid} is reachable again", "yellow")
        elif not up and before and not self._out(rid):
            self.lost.vanished(rid, self.now())

    def tick(self) -> None:
        """Time passes: robots whose token vanished and that did not shut down meanwhile are
        LOST now."""
        for rid in self.lost.due(self.now()):
            if self._out(rid):
                continue
            self._drop_claims(rid)
            self._say(f"{rid} LOST (its liveliness token vanished)", "bold red")

    def _process_token(self, role: str, up: bool) -> None:
        before = self.processes.get(role)
        self.processes[role] = up
        if not up and before and not self.over():
            self._say(f"the {role} process is gone (its liveliness token vanished)", "bold red")
        elif up and before is False:
            self._say(f"the {role} process is back", "yellow")

    def _robot_event(self, msg: p.Message) -> None:
        if isinstance(msg, p.RoomClaimed):
            if msg.room not in self.inspected and self.claims.get(msg.room) != msg.robot:
                self.claims[msg.room] = msg.robot
                self.changed = True
        elif isinstance(msg, p.RoomInspected):
            if not self._once("inspected", msg.robot, msg.room):
                return
            self.inspected.setdefault(msg.room, (msg.robot, msg.verdict))
            self.results.setdefault(msg.room, {"verdict": msg.verdict,
                                               "readings": dict(msg.readings),
                                               "reasons": list(msg.reasons)})
            self.heard.setdefault(msg.robot, set()).add(msg.room)
            self.claims.pop(msg.room, None)
            self.last_q[msg.robot] = msg.q
            self._heard_at(msg.robot, msg.step, msg.room, msg.cost)
            why = f" - {msg.reasons[0]}" if msg.reasons and msg.verdict != "safe" else ""
            again = " (re-inspection)" if msg.recheck else ""
            self._say(Text.assemble(f"{msg.robot} inspected {msg.room}{again}: ",
                                    verdict_text(msg.verdict), f" (Q {msg.q:g}){why}"))
            for kind in msg.untrusted:
                if self._once("suspect", msg.robot, kind):
                    self.suspect.setdefault(msg.robot, set()).add(kind)
                    self._say(f"{msg.robot} sensor_suspect for {kind}: its {kind} readings in "
                              f"{msg.room} are not trusted", "yellow")
        elif isinstance(msg, p.RoomIgnored):
            self.last_q[msg.robot] = msg.q
            self._heard_at(msg.robot, msg.step, msg.room, msg.cost)
            self.changed = True
            if self._once("ignored", msg.robot, msg.room, msg.step):
                by = self._inspector(msg.room)
                self._say(f"{msg.robot} ignored {msg.room}: inspected "
                          f"{f'by {by}' if by else 'already'} (Q {msg.q:g})", "dim")
        elif isinstance(msg, p.RobotShutdown):
            if not self._once("shutdown", msg.robot):
                return
            self.shutdown.add(msg.robot)
            if msg.status == "recalled" or msg.robot in self.lost.called:
                self.recalled.add(msg.robot)  # as the report will say (`deploy.lost`)
            self.lost.shut_down(msg.robot)
            self._heard_at(msg.robot, len(msg.path), msg.path[-1] if msg.path else "", msg.cost)
            if msg.robot in self.recalled:
                self._say(f"{msg.robot} is back but was declared dead: recalled, its "
                          f"{len(msg.inspected)} result(s) kept", "yellow")
            else:
                self._say(f"{msg.robot} shut down outside via {msg.exit} (cost {msg.cost:g})",
                          "green")
        elif isinstance(msg, p.ReplanCommit):
            if msg.dead and self._once("commit", msg.base_epoch, tuple(sorted(msg.dead))):
                for rid in msg.dead:
                    self.dead.add(rid)
                    self._drop_claims(rid)
                self._say(f"{msg.robot} starts a re-plan without {', '.join(msg.dead)}",
                          "yellow")
        elif isinstance(msg, p.ResultRelay):
            if self._once("relay", msg.robot, msg.of, len(msg.results)):
                self._say(f"{msg.robot} relays {len(msg.results)} result(s) of {msg.of}",
                          "yellow")
            for payload in msg.results:
                try:  # shown only if its own robot signed it
                    inner = p.decode(payload, expect=p.RoomInspected, sender=msg.of)
                    self.auth.check(self.keys.robot_event(msg.of), inner)
                    self._robot_event(inner.msg)
                except ProtocolError:
                    continue

    def _heard_at(self, rid: str, step: int, room: str, cost: float) -> None:
        if step >= self.last_heard.get(rid, (-1,))[0]:
            self.last_heard[rid] = (step, room, cost)

    def _plan(self, plan: p.Plan) -> None:
        if plan.epoch <= self.epoch:
            return
        self.epoch = plan.epoch
        self.routes = {rid: len(walk) for rid, walk in plan.routes.items()}
        self.makespan = plan.makespan
        for rid in plan.dead:
            self.dead.add(rid)
            self._drop_claims(rid)
            if self.lost.confirm(rid):  # the death before the re-plan it caused
                self._say(f"{rid} LOST (its liveliness token vanished)", "bold red")
        if plan.epoch == 1:
            self._say(f"plan epoch 1 ({plan.planner}): makespan {plan.makespan:g}, lower "
                      f"bound {plan.lower_bound:g}")
        else:
            self._say(f"plan epoch {plan.epoch}, re-planned by {plan.by} in "
                      f"{plan.planning_time_s:.3f} s without {', '.join(plan.dead) or '-'}: "
                      f"makespan {plan.makespan:g}", "yellow")

    def _fault(self, msg: p.Message) -> None:
        if isinstance(msg, p.FaultNotice):
            if self._once("notice", msg.action, msg.target, msg.at):
                self._say(f"fault: {msg.action} {msg.target}"
                          + (f" (pid {msg.pid})" if msg.pid else ""), "yellow")
        elif isinstance(msg, p.Fault):
            params = ", ".join(f"{k}={v}" for k, v in sorted(msg.params.items()))
            self._say(f"fault: {msg.action} {msg.target}" + (f" ({params})" if params else ""),
                      "yellow")

    def _drop_claims(self, rid: str) -> None:
        """A robot that died before reporting a room does not hold it: it goes back to the
        pool."""
        for room in [r for r, who in self.claims.items() if who == rid]:
            del self.claims[room]

    # -- questions ----------------------------------------------------------------------------

    def _robots(self) -> dict[str, dict[str, Any]]:
        snap = self.final or self.snap or {}
        return {r["id"]: r for r in snap.get("robots") or []
                if isinstance(r, dict) and isinstance(r.get("id"), str)}

    def _inspector(self, room: str) -> str | None:
        if room in self.inspected:
            return self.inspected[room][0]
        info = ((self.final or self.snap or {}).get("rooms") or {}).get(room) or {}
        return ",".join(info.get("inspected_by") or []) or None

    def _out(self, rid: str) -> bool:
        return rid in self.shutdown or self._robots().get(rid, {}).get("status") == "shutdown"

    def _gone(self, rid: str) -> bool:
        return (rid in self.dead or self.alive.get(rid) is False
                or self._robots().get(rid, {}).get("status") == "dead")

    def phase(self) -> str:
        snap = self.final or self.snap or {}
        return snap.get("phase") or "joining"

    def over(self) -> bool:
        return self.final is not None or self.phase() in ("finished", "aborted")

    def robots_alive(self) -> bool:
        return any(self.alive.values())

    def seen_mission(self) -> bool:
        """Some process of the mission is on the bus (it may still be starting)."""
        return any(self.alive.values()) or any(self.processes.values())

    def elapsed(self) -> float | None:
        snap = self.final or self.snap or {}
        if self.final is not None or self.phase() in ("finished", "aborted"):
            return snap.get("elapsed_s")
        start = self.mission_start if self.mission_start is not None else self.started
        return self.now() - start

    def clock_text(self) -> str:
        return clock(self.elapsed())

    def frame(self) -> dict[str, Any]:
        """What to draw, for `deploy.render_live.live_view`."""
        snap = self.final or self.snap or {}
        robots = self._robots()
        ids = list(robots) + sorted((r for r in self.alive if r not in robots), key=natural_key)
        rows = [robot_row(self, rid, robots.get(rid, {"id": rid}), snap) for rid in ids]
        claimed = {room: rid for room, rid in (snap.get("claimed_rooms") or {}).items()
                   if not self._gone(rid)} if self.final is None else {}
        claimed.update({room: rid for room, rid in self.claims.items() if not self._gone(rid)})
        rooms = []
        for room, info in (snap.get("rooms") or {}).items():
            by, verdict = list(info.get("inspected_by") or []), info.get("verdict")
            if not by and room in self.inspected:
                by, verdict = [self.inspected[room][0]], self.inspected[room][1]
            if by:
                rooms.append((room, "inspected", inspectors(info, by), verdict))
            elif room in claimed:
                rooms.append((room, "claimed", claimed[room], None))
            else:
                rooms.append((room, "not inspected", "", None))
        start = self.mission_start if self.mission_start is not None else self.started
        return {
            "mission": snap.get("mission") or self.keys.mission,
            "phase": self.phase(),
            "mine": snap.get("mine"),
            "planner": snap.get("planner"),
            "elapsed_s": self.elapsed(),
            "epoch": max(self.epoch, snap.get("plan_epoch") or 0),
            "makespan": (self.makespan if self.final is None and self.epoch > (
                snap.get("plan_epoch") or 0) else snap.get("planned_makespan")),
            "lower_bound": snap.get("lower_bound"),
            "up": sum(1 for r in rows if r["alive"] == "yes"),
            "robots": rows,
            "rooms": rooms,
            "complete": snap.get("complete"),
            "entry": live_entry({**snap, "phase": self.phase()}, self.results),
            "events": [(clock(e.at - start), e.text) for e in self.events],
            "note": self.note,
            "refused": refusal_lines(snap.get("rejected") or {}),  # what the summary says
        }
