"""One robot's row of the live view (`deploy.monitor.Watch.frame`): the coordinator's last
snapshot of it, brought up to date by what the bus said of it since.

The snapshot is asked for twice a second and lags the bus; a row never shows less than the
last message heard from that robot (before, a row stayed on the snapshot's room and step
after the robot had reported the next room, and after a death)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from deploy.render_contact import contact_cell
from deploy.render_sensors import suspect_text

if TYPE_CHECKING:
    from deploy.monitor import Watch


def q_summary(robot: dict[str, Any]) -> tuple[int | None, float | None]:
    if "q_entries" in robot:
        return robot.get("q_entries"), robot.get("q_max")
    q = robot.get("q_values")
    if not isinstance(q, dict):
        return None, None
    values = [v for acts in q.values() if isinstance(acts, dict) for v in acts.values()]
    return len(values), (max(values) if values else None)


def robot_row(w: Watch, rid: str, r: dict[str, Any], snap: dict[str, Any]) -> dict[str, Any]:
    status, token = r.get("status"), w.alive.get(rid)
    # Under visibility, base's view of its contact (`coordinator.contact`): a robot out of
    # contact is away, not LOST.
    contact = ((snap.get("contact") or {}).get("robots") or {}).get(rid)
    # Declared dead, came back, handed over: `dead` (recalled) as in the report, not "shut
    # down" (status said so once it left, while the report said dead, recalled: true).
    recalled = rid in w.recalled or bool(r.get("recalled"))
    if w._out(rid) and not recalled and status != "dead":
        alive, doing = "-", "shut down"
    elif status == "dead" or rid in w.dead or recalled:
        alive = "back" if token else "dead"
        doing = "recalled" if recalled or token else "-"
    elif token is False and contact and contact.get("state") == "out of contact":
        alive, doing = "away", r.get("activity") or "-"
    elif token is False and w.lost.pending(rid):
        alive, doing = "?", r.get("activity") or "-"  # gone, or shutting down: not known yet
    elif token is False:
        alive, doing = "LOST", "-"
    elif token or status == "active":
        alive, doing = "yes", r.get("activity") or "joining"
    else:
        alive, doing = "?", "-"
    route = r.get("route_length") or 0
    if w.epoch > (snap.get("plan_epoch") or 0) and rid in w.routes:
        route = w.routes[rid]
    room, step, cost = r.get("room"), r.get("step", 0), r.get("cost")
    heard = w.last_heard.get(rid)
    if heard is not None and heard[0] >= step:  # the bus is ahead of the snapshot
        step, room, cost = heard
    entries, qmax = q_summary(r)
    suspect = set(r.get("sensor_suspect") or ()) | w.suspect.get(rid, set())
    if suspect:
        doing += f" ({suspect_text(dict.fromkeys(suspect))})"
    return {"id": rid, "alive": alive, "doing": doing, "room": room, "step": step,
            "route_length": route,
            "inspected": len(set(r.get("inspected") or []) | w.heard.get(rid, set())),
            "cost": cost, "q_entries": entries, "q_max": qmax, "q_last": w.last_q.get(rid)
            } | ({"contact": contact_cell(contact, [x for x in snap["contact"].get("relays") or []
                                                    if x.get("robot") == rid])}
                 if snap.get("contact") else {})
