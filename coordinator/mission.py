"""The coordinator's bookkeeping of one mission, without any bus: who joined, what each robot
has done, every inspection result, completion, and the report.

Inspected sets only grow: a result, once stored, is never replaced (a second inspection of a room
is added beside the first: a re-inspection of a result that was not trusted, which decides the
room, or else a duplicate; `coordinator.verdicts`).

It reads no clock: `Mission.wall` is the unix time now as its driver (the coordinator core)
last set it, and stamps what happens (a result kept, a death noticed, the report's end).
"""

from __future__ import annotations

from typing import Any

from coordinator import verdicts
from coordinator.records import ACTIVE, DEAD, SHUTDOWN, Inspection, RobotView
from coordinator.report import mission_report
from coordinator.routes import MissionPlan
from qlacs_kernel import protocol as p
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine
from qlacs_kernel.trust import Trust

#: Seconds a robot resumed from an injected pause has for its token to come back (Zenoh: up
#: to 0.65 s after a heal) before a mission that waits only for it may end without it.
RETURN_GRACE_S = 2.0
#: The longest a paused robot is waited for if no resume is heard (its operator died with it).
PAUSE_WAIT_S = 60.0


class Mission:
    """What the coordinator knows; every update comes from a decoded message."""

    def __init__(self, mission: str, mine: Mine, expected: int, planner: str, seed: int,
                 started: float = 0.0) -> None:
        self.mission = mission
        self.mine = mine
        self.expected = expected
        self.planner = planner
        self.seed = seed
        self.robots: dict[str, RobotView] = {}
        self.results: dict[str, list[Inspection]] = {}
        self.trust = Trust()  # suspect sensors, rooms awaiting re-inspection
        self._stored: dict[str, set[str]] = {}  # robot -> rooms of its results kept (an index)
        self.plan: MissionPlan | None = None  # epoch 1: the robots of the mission
        self.plans: list[p.Plan] = []  # every epoch, in order
        self.failures: dict[str, dict[str, Any]] = {}  # robot -> detection, re-plan, kill time
        self.claims: dict[str, list[str]] = {}  # robot -> rooms it claimed
        self.refused: dict[str, set[str]] = {}  # dead robot -> results refused (`claims`)
        #: On the simulated clock: when each dead robot's death was taken in (simulated s).
        self.death_t: dict[str, float] = {}
        self.disagreements = 0  # re-plans survivors computed differently (must stay 0)
        self.phase = "joining"
        self.started = started  # unix s
        #: The unix time now, as the driver last set it (a Mission reads no clock).
        self.wall = started
        self.plan_at: float | None = None
        self.finished_at: float | None = None
        self.abort_reason: str | None = None
        #: Robots paused by an injected fault (`FaultNotice`): the wall time until which the
        #: mission waits for them to come back (PAUSE_WAIT_S while paused, RETURN_GRACE_S
        #: after the resume).
        self.returning: dict[str, float] = {}

    # -- updates ------------------------------------------------------------------------------

    def robot(self, rid: str) -> RobotView:
        if rid not in self.robots:
            self.robots[rid] = RobotView(rid)
        return self.robots[rid]

    def on_state(self, msg: p.RobotState) -> None:
        view = self.robot(msg.robot)
        if view.status == DEAD:
            return  # a dead robot is never revived under its id
        view.pid, view.entrance, view.host = msg.pid, msg.entrance, msg.host
        view.activity = msg.status
        if msg.step >= view.step:  # not older than what its decisions said (below)
            view.step, view.cost, view.room, view.q_values = msg.step, msg.cost, msg.room, msg.q
        view.inspected = _grow(view.inspected, msg.inspected)
        view.ignored = _grow(view.ignored, msg.ignored)

    def _decided(self, msg: p.RoomInspected | p.RoomIgnored, action: str) -> None:
        """A decision says where its robot was, as its next state will: states and decisions
        are separate subscriptions, and a robot killed in between sends no state after it."""
        view = self.robot(msg.robot)
        if msg.step + 1 > view.step:
            view.step, view.cost, view.room = msg.step + 1, msg.cost, msg.room
            view.q_values = {**view.q_values, msg.room: {
                **view.q_values.get(msg.room, {}), action: msg.q}}

    def on_inspected(self, msg: p.RoomInspected) -> bool:
        """Store a result; False if it was already stored (a re-send)."""
        self._decided(msg, "inspect")
        return self.add_result(msg.room, Inspection(
            msg.robot, msg.verdict, list(msg.reasons), dict(msg.readings), msg.cost, msg.epoch,
            self.wall, msg.t, msg.step, list(msg.untrusted), msg.recheck, msg.inspected_at))

    def add_result(self, room: str, rec: Inspection) -> bool:
        """Keep one robot's result for a room (also what a restart reads back from the
        store); False if that robot's result for the room is already kept."""
        rooms = self._stored.setdefault(rec.robot, set())
        if room in rooms:
            return False
        rooms.add(room)
        self.results.setdefault(room, []).append(rec)
        self.trust.add(room, verdicts.result_of(rec))
        view = self.robot(rec.robot)
        view.inspected = _grow(view.inspected, [room])
        return True

    def on_ignored(self, msg: p.RoomIgnored) -> None:
        """A room ignored; passing again through a room it inspected itself is not listed."""
        self._decided(msg, "ignore")
        view = self.robot(msg.robot)
        if msg.room not in view.inspected:
            view.ignored = _grow(view.ignored, [msg.room])

    def on_shutdown(self, msg: p.RobotShutdown) -> None:
        view = self.robot(msg.robot)
        if view.status == DEAD:
            # Declared dead but it came back: keep its account; it stays dead for the mission.
            view.final, view.recalled, view.activity = msg, True, "recalled"
            return
        view.final = msg
        view.status = SHUTDOWN
        view.activity = "shutdown"
        view.pid = msg.pid
        view.cost = msg.cost
        view.room = msg.path[-1] if msg.path else view.room
        # Every visit of its walk is decided (its last state, saying so, may come after this:
        # states and events are separate subscriptions).
        view.step = max(view.step, len(msg.path))

    def on_lost(self, rid: str, at: float | None = None) -> bool:
        """A robot's liveliness token vanished (or a plan left it out); True if that makes it
        dead."""
        view = self.robots.get(rid)
        if view is None or view.status != ACTIVE:
            return False
        view.status = DEAD
        view.died_at = at or self.wall
        self.failure(rid)["detected_at"] = view.died_at
        return True

    def failure(self, rid: str) -> dict[str, Any]:
        return self.failures.setdefault(rid, {"robot": rid})

    def on_commit(self, msg: p.ReplanCommit) -> None:
        """A survivor's re-plan commit: when it learnt of each death."""
        for rid, at in msg.detected.items():
            if rid in self.robots and self.robots[rid].status == SHUTDOWN:
                continue  # it shut down: its token's withdrawal was taken for a death
            f = self.failure(rid)
            if f.get("robots_detected_at") is None or at < f["robots_detected_at"]:
                f["robots_detected_at"] = at

    def on_plan(self, plan: p.Plan) -> bool:
        """A newer plan epoch (the survivors' re-plan); True if it is new."""
        if self.plans and plan.epoch <= self.plans[-1].epoch:
            return False
        self.plans.append(plan)
        for rid in plan.dead:
            self.on_lost(rid, plan.made_at or None)
            f = self.failure(rid)
            if f.get("replan_epoch") is None:
                f.update(replan_epoch=plan.epoch, replan_by=plan.by,
                         replan_s=round(plan.planning_time_s, 4), replanned_at=plan.made_at)
        return True

    def on_fault(self, msg: p.FaultNotice) -> None:
        if msg.action == "kill" and msg.target in self.robots:
            self.failure(msg.target).setdefault("killed_at", msg.at)
        elif msg.action == "pause" and msg.target in self.robots:
            self.failure(msg.target).setdefault("paused_at", msg.at)
            self.returning[msg.target] = self.wall + PAUSE_WAIT_S
        elif msg.action == "resume" and msg.target in self.returning:
            self.returning[msg.target] = self.wall + RETURN_GRACE_S

    def return_due(self) -> float | None:
        """The wall time the mission next stops waiting for a resumed robot (None: none)."""
        return min((t for t in self.returning.values() if t > self.wall), default=None)

    def on_claim(self, msg: p.RoomClaimed) -> None:
        rooms = self.claims.setdefault(msg.robot, [])
        if msg.room not in rooms:
            rooms.append(msg.room)

    def planned_walk(self, rid: str) -> list[tuple[str, float]] | None:
        """The robot's route in the newest plan that has one for it."""
        for plan in reversed(self.plans):
            if rid in plan.routes:
                return [(room, float(cost)) for room, cost in plan.routes[rid]]
        return self.plan.walks.get(rid) if self.plan else None

    def taken_over(self, rid: str) -> dict[str, str]:
        """Rooms left on a dead robot's route that others inspected after it died, and who."""
        view = self.robots[rid]
        walk = self.planned_walk(rid) or []
        f = self.failures.get(rid, {})
        since = min(x for x in (view.died_at, f.get("robots_detected_at"), float("inf"))
                    if x is not None)
        died_t = self.death_t.get(rid)
        out: dict[str, str] = {}
        for room, _ in walk[view.step:]:
            recs = self.results.get(room, [])
            if not (room in self.mine.rooms and recs and not any(r.robot == rid for r in recs)):
                continue
            # On the simulated clock "after it died" is decided by simulated time (arrival
            # order on the bus is not the order things happened in). Strictly after: a room
            # inspected at the very instant of the death was not taken over, it was planned so.
            after = (recs[0].t > died_t if died_t is not None and recs[0].t is not None
                     else recs[0].at > since)
            if after:
                out.setdefault(room, recs[0].robot)
        return out

    def stored_rooms(self, rid: str) -> list[str]:
        return sorted(self._stored.get(rid, ()), key=natural_key)

    # -- questions ----------------------------------------------------------------------------

    def joined(self) -> list[str]:
        return sorted((r for r, v in self.robots.items() if v.status == ACTIVE),
                      key=natural_key)

    def complete(self) -> bool:
        return all(self.results.get(room) for room in self.mine.rooms) and not self.mine.unreachable

    def finished(self, alive: set[str] = frozenset()) -> bool:  # type: ignore[assignment]
        """Every planned robot has shut down (and the store holds every result it reported)
        or died; one declared dead whose token is back (frozen, cut off) is waited for until
        it hands over what it holds, and so is one paused by an injected fault, until
        RETURN_GRACE_S after its resume (PAUSE_WAIT_S at most): its fate is `recalled`."""
        if self.plan is None:
            return False
        return all(self.settled(r, r in alive) for r in self.plan.robots)

    def settled(self, rid: str, alive: bool) -> bool:
        v = self.robots[rid]
        if v.status == ACTIVE:
            return False
        if v.final is None:
            return v.status == DEAD and not alive and self.returning.get(rid, 0.0) <= self.wall
        return set(v.final.inspected) <= self._stored.get(rid, set()) | self.refused.get(
            rid, set())

    def missed(self) -> list[str]:
        return [room for room in self.mine.rooms if not self.results.get(room)]

    def duplicates(self) -> list[str]:
        return verdicts.duplicates(self.trust, list(self.mine.rooms), self.results)

    def makespan(self) -> float | None:
        costs = [v.final.cost for v in self.robots.values() if v.final is not None]
        return max(costs) if costs else None

    # -- views --------------------------------------------------------------------------------

    def room_view(self, room: str) -> dict[str, Any]:
        return verdicts.room_view(self.trust, room, self.results.get(room, []))

    def robot_entry(self, rid: str) -> dict[str, Any]:
        v = self.robots[rid]
        f = v.final
        planned = self.planned_walk(rid)
        return {
            "id": rid,
            "pid": v.pid,
            "host": v.host,
            "entrance": (f.entrance if f else None) or v.entrance,
            "exit": f.exit if f else None,
            "path": f.path if f else [],
            "inspected": f.inspected if f else v.inspected,
            "ignored": f.ignored if f else v.ignored,
            "cost": f.cost if f else v.cost,
            "status": v.status,
            "room": v.room,
            "step": v.step,
            "route_length": len(planned) if planned else 0,
            "planned_route": [room for room, _ in planned] if planned else [],
            "planned_cost": self.plan.costs.get(rid) if self.plan else None,
            "q_values": f.q_values if f else v.q_values,
            "rss_bytes": f.rss_bytes if f else None,
            "learning_bytes": f.learning_bytes if f else None,
            "died_at": v.died_at,
            "recalled": v.recalled,
            "sensor_suspect": verdicts.suspect_entry(self.trust, rid),
            "taken_over": self.taken_over(rid) if v.status == DEAD else {},
            "claimed": self.claims.get(rid, []),
        }

    def snapshot(self) -> dict[str, Any]:
        """The live state, in the report's field names (what `qlacs status` shows).

        Rooms not safe also carry their readings and reasons (what the entry decision rests
        on). Beside them, for the live view: per robot the size and the largest value of its
        Q-table (`q_entries`, `q_max`); the rooms claimed by a live robot and not inspected
        yet (`claimed_rooms`, room -> robot); the newest plan epoch and its makespan; and the
        seconds since the mission started, by the coordinator's clock (`elapsed_s`)."""
        robots = sorted(self.robots, key=natural_key)
        entries = {r: self.robot_entry(r) for r in robots}

        def q_summary(q: dict[str, dict[str, float]]) -> dict[str, Any]:
            values = [v for acts in (q or {}).values() for v in acts.values()]
            return {"q_entries": len(values), "q_max": max(values) if values else None}

        latest = self.plans[-1] if self.plans else None
        return {
            "mission": self.mission,
            "phase": self.phase,
            "mine": self.mine.name,
            "planner": self.planner,
            "expected_robots": self.expected,
            "complete": self.complete(),
            "robots": [{k: entries[r][k] for k in (
                "id", "pid", "host", "status", "room", "step", "route_length", "inspected",
                "ignored", "cost", "entrance", "sensor_suspect")}
                | {"activity": self.robots[r].activity}
                | q_summary(entries[r]["q_values"]) for r in robots],
            "rooms": {room: _live_room(self.room_view(room)) for room in self.mine.rooms},
            "missed": self.missed(),
            "unreachable": list(self.mine.unreachable),
            "aborted": self.abort_reason,
            "makespan": self.makespan(),
            "lower_bound": self.plan.lower_bound if self.plan else None,
            "claimed_rooms": {room: rid for rid in robots if self.robots[rid].status == ACTIVE
                              for room in self.claims.get(rid, [])
                              if not self.results.get(room)},
            "plan_epoch": latest.epoch if latest else 0,
            "planned_makespan": latest.makespan if latest else None,
            "elapsed_s": round(self.wall - self.started, 3),
        }

    def failure_entries(self) -> list[dict[str, Any]]:
        """Per failure: when it happened (if injected), when it was noticed, the re-plan."""
        out = []
        for rid in sorted(self.failures, key=natural_key):
            f = dict(self.failures[rid])
            if f.get("detected_at") is None and f.get("robots_detected_at") is None:
                continue  # a kill notice for a robot that never died (or not yet)
            if rid in self.robots and self.robots[rid].status == SHUTDOWN:
                continue  # it shut down normally: survivors took its leaving for a death
            start = f.get("killed_at") or f.get("paused_at")
            first = min(x for x in (f.get("detected_at"), f.get("robots_detected_at"))
                        if x is not None)
            f["detection_latency_s"] = round(first - start, 4) if start else None
            f["taken_over"] = self.taken_over(rid) if rid in self.robots else {}
            out.append(f)
        return out

    def report(self, rejected: dict[str, int], extra: dict[str, Any] | None = None,
               senders: dict[str, dict[str, int]] | None = None) -> dict[str, Any]:
        """The mission report (`coordinator.report`), ending at `finished_at` (else now)."""
        return mission_report(self, rejected, extra, senders)


def _live_room(view: dict[str, Any]) -> dict[str, Any]:
    """A room in the snapshot: who inspected it, its verdict (whether it was re-inspected, and
    its dispute if it has one); for a room not safe, also what the entry decision rests on
    (readings, reasons), so `qlacs status` can decide live."""
    keep = ("inspected_by", "verdict", "reinspected", "disputed") + (
        () if view["verdict"] in (None, "safe") else ("readings", "reasons"))
    return {k: view[k] for k in keep if k in view and (k != "disputed" or view[k])}


def _grow(old: list[str], new: list[str]) -> list[str]:
    """Union that keeps first-seen order: an inspected set only grows."""
    seen = set(old)
    return old + [x for x in new if x not in seen and not seen.add(x)]  # type: ignore[func-returns-value]
