"""One `qlacs sim` mission: the same cores `qlacs run` starts as processes (the coordinator's,
the sensors', one robot's per robot), built from the same settings, in one `World`, with a
fault schedule applied as `qlacs run`'s injector applies it: at a time after the plan is
published, or right after a robot's N-th inspection."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coordinator.service import build_core
from coordinator.settings import CoordinatorSettings
from coordinator.store import MissionStore
from deploy.sim import memo
from deploy.sim.byzantine import Attacker
from deploy.sim.network import Profile
from deploy.sim.radio import Air
from deploy.sim.world import STOP_AFTER_S, World, decode
from qlacs_kernel import defaults, fading
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.comms import CommsSpec, Radios
from qlacs_kernel.entry import EXIT_USAGE, MISSION_CODES
from qlacs_kernel.fault_specs import FaultSpec
from qlacs_kernel.fleet import resolve_entrances, robot_ids
from qlacs_kernel.mine import Mine
from qlacs_kernel.sensor_faults import SensorFault
from robot_agent.core import RobotCore
from robot_agent.state import RobotSettings
from robot_agent.store import MemoryStore
from sensor_sim.core import SensorsCore

#: Unix seconds at virtual time 0: a fixed day, so that reports do not depend on when they ran.
WALL0 = 1_800_000_000.0
MISSION = "sim"


@dataclass(frozen=True)
class SimSpec:
    """What one simulated mission is: `qlacs run`'s mission options and the network."""

    mine: Mine
    mine_spec: str = defaults.MINE  # as the user named it (for the replay command)
    robots: int = defaults.ROBOTS
    entrances: tuple[str, ...] = ()
    planner: str = defaults.PLANNER
    seed: int = defaults.SEED  # the mission's (planner, sensors): as `qlacs run --seed`
    time_scale: float = defaults.TIME_SCALE  # virtual seconds per unit of cost
    time_budget_s: float | None = None
    sensor_timeout_s: float = defaults.SENSOR_TIMEOUT_S
    join_timeout_s: float = defaults.JOIN_TIMEOUT_S
    mission_timeout_s: float = defaults.MISSION_TIMEOUT_S
    profile: Profile = field(default_factory=Profile)
    comms: CommsSpec = CommsSpec()  # full, or SubT's visibility model (`deploy.sim.radio`)

    def __post_init__(self) -> None:
        if self.comms.fading:
            fading.check_mine(self.mine)  # a range needs coordinates: one line if none


class SimStore(MissionStore):
    """The mission store in memory (it outlives a coordinator restart, as a file would); the
    report the core hands over at the end is kept, not written."""

    reports: list[dict]

    @classmethod
    def new(cls) -> SimStore:
        store = cls.in_memory(MISSION)
        store.reports = []
        return store

    def write_report(self, report: dict[str, Any], path: Path | None) -> None:
        self.reports.append(report)

    @contextmanager
    def batch(self) -> Iterator[None]:
        """A batch without a transaction of its own: in memory there is nothing to sync, the
        world applies a batch's writes together between two events (a simulated crash falls
        between batches, never inside one), and a write that raises ends the simulated
        mission (`campaign._check`), so nothing reads what a rollback would have undone.
        (BEGIN and COMMIT were two of every five SQLite statements of a simulated mission.)"""
        yield


@dataclass
class Outcome:
    """What a simulated mission left: its report, exit codes, and what the observers saw."""

    seed: int
    faults: list[FaultSpec]
    report: dict | None
    codes: dict[str, int | None]
    end_s: float
    ended: bool  # everything stopped by itself before the time bound
    digest: str
    log: list[str]
    acked: set[tuple[str, str]]  # (robot, room) results the coordinator acknowledged
    adopted: dict[int, dict[str, dict]]  # epoch -> robot -> the routes it followed
    inspections: dict[str, list[str]]  # robot -> rooms it reported inspected, in order
    honest: dict[tuple[str, str], dict]  # (robot, room) -> readings the robot itself sent
    problems: list[str]
    plan_t: float | None
    logs: list[tuple[float, str, int, str]]
    comms: dict = field(default_factory=dict)  # under visibility: relays, time out of contact
    declared: dict[str, set[str]] = field(default_factory=dict)  # robot -> whom it named dead


def simulate(spec: SimSpec, faults: list[FaultSpec], *, seed: int, keep_log: bool = False,
             log_text: bool = False, bound_s: float | None = None,
             extra: Callable[[World], None] | None = None) -> Outcome:
    """Run one mission with `faults` on a network seeded with `seed`; `extra` may add nodes
    of its own to the world before it starts (an attacker, in tests)."""
    p.remember_decoded(True)  # every message reaches many cores here: decode it once
    mine = spec.mine
    robots = robot_ids(spec.robots)
    entrances = resolve_entrances(mine, robots, spec.entrances)
    world = World(MISSION, seed=seed, profile=spec.profile, keep_log=keep_log,
                  log_text=log_text)
    store = SimStore.new()
    world.stores["coordinator"] = store
    coord = CoordinatorSettings(
        mission=MISSION, bus=None, mine=mine, robots=spec.robots, planner=spec.planner,
        seed=spec.seed, join_timeout_s=spec.join_timeout_s,
        mission_timeout_s=spec.mission_timeout_s, time_budget_s=spec.time_budget_s,
        comms=spec.comms.label, time_scale=spec.time_scale,
        lease_ms=int(round(spec.profile.lease_s * 1000)))
    start_faults = tuple(SensorFault.from_params(f.params) for f in faults if f.at_start)
    lease_ms = coord.lease_ms
    world.add("coordinator", "coordinator", lambda auth: _coordinator(coord, store, auth))
    world.add("sensors", "sensors", lambda auth: _sensors(mine, spec.seed, start_faults, auth))
    for i, rid in enumerate(robots):
        rs = RobotSettings(robot=rid, mission=MISSION, entrance=entrances[rid],
                           time_scale=spec.time_scale, sensor_timeout_s=spec.sensor_timeout_s,
                           join_timeout_s=spec.join_timeout_s, lease_ms=lease_ms,
                           comms=spec.comms.label)
        world.stores[rid] = MemoryStore()  # it outlives a restart, as a file would
        world.add(rid, "robot", lambda auth, rs=rs, i=i: _robot(rs, 100 + i, auth,
                                                               world.stores[rs.robot].load()))
    if extra is not None:
        extra(world)
    if not spec.comms.full:
        world.air = Air(world, Radios(mine, spec.comms.max_cost), spec.comms.fading)
    watch = _Watch(world, faults)
    world.observers.append(watch.saw)
    world.on_exit = watch.exited
    world.at(0.0, world.start, "coordinator")
    world.at(0.0, world.start, "sensors")
    for i, rid in enumerate(robots):
        world.at(0.001 * (i + 1), world.start, rid)
    bound = bound_s if bound_s is not None else spec.join_timeout_s + spec.mission_timeout_s
    ended = world.run(bound)
    codes = {n.name: n.code for n in world.nodes.values() if n.role != "operator"}
    report = store.reports[-1] if store.reports else None
    for s in world.stores.values():
        s.close()
    return Outcome(seed=seed, faults=list(faults), report=report, codes=codes,
                   end_s=world.now, ended=ended, digest=world.digest, log=world.log,
                   acked=watch.acked, adopted=watch.adopted, inspections=watch.inspections,
                   honest=watch.honest, declared=watch.declared,
                   problems=world.problems, plan_t=watch.plan_t, logs=world.logs,
                   comms=world.air.finish() if world.air is not None else {})


def _coordinator(settings: CoordinatorSettings, store: SimStore, auth: Auth):
    core = build_core(settings, store, wall0=WALL0, pid=1, auth=auth)
    core.plan_with = memo.plan
    core.replan_with = memo.replan_memo
    return core


def _sensors(mine: Mine, seed: int, faults: tuple[SensorFault, ...], auth: Auth) -> SensorsCore:
    core = SensorsCore(MISSION, mine, seed=seed, faults=faults, wall_offset=WALL0, auth=auth)
    core.truth.noise = memo.noise
    return core


def _robot(settings: RobotSettings, pid: int, auth: Auth, stored: dict[str, bytes]
           ) -> RobotCore:
    core = RobotCore(settings, wall0=WALL0, pid=pid, host="sim", auth=auth, stored=stored)
    core.brain.replanner = memo.replan_memo
    return core


class _Watch:
    """Follows the mission from the outside, as `qlacs run` does: fires the faults, and keeps
    what the invariants need (acks, plans each robot followed, inspections)."""

    def __init__(self, world: World, faults: list[FaultSpec]) -> None:
        self.world = world
        self.keys = world.keys
        self.timed = [f for f in faults if not f.at_start and f.after is None]
        self.after = [f for f in faults if f.after is not None]
        self.plan_t: float | None = None
        self.acked: set[tuple[str, str]] = set()
        self.adopted: dict[int, dict[str, dict]] = {}
        self.inspections: dict[str, list[str]] = {}
        self.honest: dict[tuple[str, str], dict] = {}
        self.declared: dict[str, set[str]] = {}  # robot -> robots its own commits named dead
        self.enc = world.auth("operator", 1).encoder("operator")

    def saw(self, what: str, node: str, key: str, payload: bytes, now: float) -> None:
        k = self.keys
        if what == "serve" and key == k.robot_plan(node) and payload:
            msg = decode(payload)
            if isinstance(msg, p.Plan):
                self.adopted.setdefault(msg.epoch, {})[node] = msg.routes
            return
        if what != "put":
            return
        if key == k.plan and node == "coordinator" and self.plan_t is None:
            self.plan_t = now
            for f in self.timed:
                self.world.at(now + (f.at or 0.0), self.fire, f)
        elif key.startswith(k.prefix + "/ack/") and node == "coordinator":
            msg = decode(payload)
            if isinstance(msg, p.Ack):
                self.acked.update((msg.robot, room) for room in msg.rooms)
        elif key == k.robot_event(node):
            msg = decode(payload)
            if isinstance(msg, p.RoomInspected):
                self.honest[(node, msg.room)] = dict(msg.readings)  # the robot's own process
            elif isinstance(msg, p.ReplanCommit):
                self.declared.setdefault(node, set()).update(msg.dead)
            if isinstance(msg, p.RoomInspected) and msg.room not in self.inspections.get(
                    node, []):
                rooms = self.inspections.setdefault(node, [])
                rooms.append(msg.room)
                for f in self.after:
                    if f.target == node and f.after == len(rooms):
                        self.world.at(now, self.fire, f)

    def exited(self, node) -> None:
        """When the coordinator is done, every other process is stopped, as `qlacs run`
        stops its children."""
        if node.role == "coordinator" and node.code in (*MISSION_CODES, EXIT_USAGE):
            w = self.world
            w.stopping = True
            for other in w.nodes.values():
                if other.state == "frozen":
                    w.thaw(other.name, other.frozen_at)
                if other.state == "up":
                    w.at(w.now + STOP_AFTER_S, w.deliver, other.name, fx.Interrupt())

    def fire(self, f: FaultSpec) -> None:
        w = self.world
        w.record(f"fault {f.label}")
        if f.action == "kill":
            w.crash(f.target, restart=f.target in ("coordinator", "sensors"))
        elif f.action == "restart":
            w.crash(f.target, restart=True)  # back with its durable store (`_robot`)
        elif f.action == "hang":
            w.hang(f.target, f.duration)
        elif f.action == "pause":
            w.freeze(f.target, f.duration or 0.0)
            # As `qlacs run`'s injector does: the coordinator hears of the pause and of the
            # resume (when `qlacs run` would send SIGCONT), and waits for the robot to return.
            self._notice("pause", f.target)
            w.at(w.now + (f.duration or 0.0), self._notice, "resume", f.target)
        elif f.action == "cut":
            w.cut(frozenset(f.target.split("+")), f.duration or 0.0)
        elif f.action == "byzantine":
            name = f"{f.target}~stolen"  # a second process with the robot's identity
            if name not in w.nodes and not w.stopping:  # (not once the mission is over)
                walks = [by[f.target][f.target] for _, by in sorted(self.adopted.items())
                         if f.target in by and f.target in by[f.target]]
                node = w.add(name, "attacker",
                             lambda auth: Attacker(MISSION, f.target, w.seed, auth, walks))
                node.identity = f.target
                w.start(name)
        elif f.action == "loss":
            w.links.extra_loss = float(f.params.get("p", 1.0))
            if f.duration:
                w.at(w.now + f.duration, self._loss_over)
        else:  # drop, delay, a sensor fault: a message its target applies to itself
            target = "sensors" if f.action == "sensor" else f.target
            payload = self.enc.encode(p.Fault(action=f.action, target=target,
                                              params=dict(f.params)), ts=0.0,
                                      key=self.keys.fault(target))
            w.at(w.now + w.links.latency(), w.deliver, target,
                 fx.Received(self.keys.fault(target), payload))

    def _notice(self, action: str, target: str) -> None:
        w = self.world
        payload = self.enc.encode(p.FaultNotice(action=action, target=target, at=WALL0 + w.now,
                                                pid=0), ts=0.0, key=self.keys.fault_notice)
        w.at(w.now + w.links.latency(), w.deliver, "coordinator",
             fx.Received(self.keys.fault_notice, payload))

    def _loss_over(self) -> None:
        self.world.links.extra_loss = 0.0
