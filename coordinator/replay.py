"""A mission rebuilt from its store: what a restarted coordinator recovers, and what
`qlacs replay` rebuilds the report from after the mission.

The store holds the plans, the robots, every result and the event log; the coordinator's last
event ("finished") holds what else the report says (counts of rejected messages, the robots'
last states, the end). The event log is also written as ``events.jsonl`` beside the report: one
JSON object per line, ``{"seq", "kind", "at" (unix s), "t" (s on the mission's clock), ...}``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from coordinator.mission import Mission
from coordinator.records import Inspection
from coordinator.routes import plan_from_message
from coordinator.store import STORE_FILE, MissionStore
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError, MineError, ProtocolError
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine, build_mine
from qlacs_kernel.mine_io import load_mine

EVENTS_FILE = "events.jsonl"
#: The fields of a robot the store's robots table keeps (beside its final account).
ROBOT_FIELDS = ("pid", "host", "entrance", "status", "died_at", "recalled", "step", "cost",
                "room")
#: A robot's account as the report gives it, kept whole in the "finished" event (states that
#: came after the store's last robot row, e.g. its last state after it shut down, count).
STATE_FIELDS = ROBOT_FIELDS + ("inspected", "ignored", "q_values", "activity")


def recover(store: MissionStore, m: Mission) -> bool:
    """Fill `m` from the store; False if the store holds no plan yet (a new mission)."""
    plans = store.plans()
    meta = store.meta()
    if not plans or meta is None:
        return False
    m.started = float(meta.get("started_at", m.started))
    msgs = [p.decode(payload, expect=p.Plan).msg for _, payload, _ in plans]
    m.plan = plan_from_message(msgs[0])
    m.plan_at = msgs[0].made_at or None
    for msg in msgs[1:]:
        m.on_plan(msg)
    m.plans = msgs
    for rid, f in store.robots().items():
        v = m.robot(rid)
        for name in ROBOT_FIELDS:
            if name in f:
                setattr(v, name, f[name])
        if f.get("final"):
            v.final = p.RobotShutdown(**f["final"])
    for room, rid, rec in store.results():
        m.add_result(room, Inspection(rid, rec["verdict"], rec["reasons"], rec["readings"],
                                      rec["cost"], rec["epoch"], rec["at"], rec.get("t"),
                                      rec.get("step", 0), rec.get("untrusted", []),
                                      rec.get("recheck", False), rec.get("inspected_at")))
    for kind, _, data in store.events():
        if kind == "lost" and data.get("t") is not None:
            m.death_t.setdefault(data["robot"], data["t"])
        if kind == "failure":
            m.failure(data["robot"]).update({k: v for k, v in data.items() if k != "t"})
        elif kind == "claim" and data["room"] not in m.claims.get(data["robot"], []):
            m.claims.setdefault(data["robot"], []).append(data["room"])
    return True


#: At one instant, the order things happen in: decisions, then the faults the clock fires
#: (it fires them once everyone has decided), the deaths they cause, the re-plans.
_RANK = {k: i for i, k in enumerate(("joined", "plan", "claim", "inspected", "ignored",
                                     "shutdown", "fault", "lost", "failure", "replan",
                                     "finished"))}


def _rank(e: dict[str, Any]) -> int:
    kind = "replan" if e["kind"] == "plan" and e.get("epoch", 1) > 1 else e["kind"]
    return _RANK.get(kind, len(_RANK))


def events(store: MissionStore) -> list[dict[str, Any]]:
    """The event log in the order things happened on the mission's clock: by time, then (for
    things at the same simulated instant, which the coordinator may hear in any order) by
    kind and robot; `seq` numbers them in that order."""
    # "failure" rows are the coordinator's running account of a death (for its recovery);
    # the report holds the final one, and the deaths themselves are "fault" and "lost".
    log = [{"kind": kind, "at": at, **data} for kind, at, data in store.events()
           if kind != "failure"]
    order = sorted(range(len(log)), key=lambda i: (
        -1.0 if log[i].get("t") is None else log[i]["t"],  # None: before the plan
        _rank(log[i]), natural_key(str(log[i].get("robot") or log[i].get("target") or "")),
        i))
    return [{"seq": n, **log[i]} for n, i in enumerate(order, 1)]


def write_events(log: list[dict[str, Any]], path: Path) -> None:
    """The event log as JSON lines (written whole, then renamed: never half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(json.dumps(e, separators=(",", ":")) + "\n" for e in log))
    tmp.replace(path)


def read_events(path: Path) -> list[dict[str, Any]] | None:
    """An event log written by `write_events`, or None if there is none; a line that is not
    an event (cut short by a crash) is skipped."""
    try:
        text = path.read_text()
    except OSError:
        return None
    log = []
    for line in text.splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if isinstance(event, dict):
            log.append(event)
    return log


def rebuild(run_dir: Path) -> tuple[dict[str, Any], list[dict[str, Any]], Mine]:
    """The report, the events and the mine of a finished mission, from its run directory.

    Raises ConfigError naming the problem (no store, not a finished mission, ...)."""
    path = run_dir / STORE_FILE
    if not path.is_file():
        raise ConfigError(f"{run_dir}: no mission store ({STORE_FILE}) here: is it the run "
                          "directory of a mission (qlacs-runs/MISSION)?")
    with MissionStore.open_read_only(path) as store:
        try:
            return _rebuild(store)
        except (KeyError, TypeError, ValueError, ProtocolError) as err:
            raise ConfigError(f"{path}: cannot rebuild mission {store.mission} from it ({err}): "
                              "the store is damaged or was written by another version") from None


def _rebuild(store: MissionStore) -> tuple[dict[str, Any], list[dict[str, Any]], Mine]:
    path, mission = store.path, store.mission
    meta = store.meta()
    plans = store.plans()
    if meta is None or not plans:
        raise ConfigError(f"{path}: mission {mission} was never planned: nothing to replay")
    log = events(store)
    end = next((e for e in reversed(log) if e["kind"] == "finished"), None)
    if end is None:
        raise ConfigError(f"{path}: mission {mission} did not finish (no 'finished' event: "
                          "interrupted or its coordinator killed at the end)")
    first = p.decode(plans[0][1], expect=p.Plan).msg
    mine = _mine(meta, first, end.get("unreachable", []))
    m = Mission(mission, mine, int(meta["robots"]), meta["planner"], int(meta["seed"]))
    recover(store, m)
    for rid, state in end.get("robot_states", {}).items():
        v = m.robot(rid)
        for name in STATE_FIELDS:
            if name in state:
                setattr(v, name, state[name])
    m.failures = end.get("failures", m.failures)
    m.phase, m.finished_at = end["phase"], end["finished_at"]
    m.abort_reason, m.disagreements = end["abort_reason"], end["disagreements"]
    report = m.report(end["rejected"], end["extra"], end.get("senders"))
    return report, log, mine


def _mine(meta: dict[str, Any], plan: p.Plan, unreachable: list[str]) -> Mine:
    """The mission's mine: its file again if it still describes the planned rooms (then the
    plots have its coordinates), else the map the plan carries."""
    source = str(meta.get("mine_source", ""))
    spec = source.removeprefix("builtin:")
    try:
        mine = load_mine(spec, skip_unreachable=bool(unreachable))
        if list(mine.rooms) == list(plan.rooms):
            return mine
    except (MineError, OSError):
        pass
    try:
        return build_mine(name=plan.mine, source=source or "builtin:plan", edges=plan.edges,
                          exits=plan.exits, outside=plan.outside, rooms=plan.rooms)
    except MineError as err:
        raise ConfigError(f"the mine of this mission cannot be rebuilt: {err}") from None
