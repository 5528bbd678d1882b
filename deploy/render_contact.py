"""What the summary and the live view say about radio contact under ``--comms visibility``
(issue 15): per robot in contact, out of contact since when, overdue or dead, and its time out
of contact in all; the results that reached base late and how late; the relays dropped and
where. Plain strings, from the report's (or the snapshot's) `contact` section, which
`coordinator.contact` fills; a report without one (``--comms full``, or older) says nothing.
"""

from __future__ import annotations

from typing import Any


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f} s"


def state_text(c: dict[str, Any]) -> str:
    """One robot's contact in a few words: "in contact", "out of contact since 12.3 s",
    "overdue", "dead", "shut down"."""
    state = c.get("state") or "?"
    if state == "out of contact" and c.get("since_s") is not None:
        return f"out of contact since {_s(c['since_s'])}"
    return state


def contact_cell(c: dict[str, Any] | None, relays: list[dict[str, Any]] = ()
                 ) -> str | None:  # type: ignore[assignment]
    """The live view's `contact` cell: "ok", "away 12s" (out of contact since, seconds
    after the plan), "overdue", "dead", "out" (shut down), then the relays it dropped
    ("ok, relay 12"); None without contact (full)."""
    if not c:
        return None
    state = c.get("state")
    if state == "out of contact":
        text = f"away {c['since_s']:.0f}s" if c.get("since_s") is not None else "away"
    else:
        text = {"in contact": "ok", "shut down": "out"}.get(state or "", state or "?")
    rooms = [x["room"] for x in relays]
    return text + (f", relay{'s' if len(rooms) > 1 else ''} {','.join(rooms)}" if rooms else "")


def contact_lines(report: dict[str, Any]) -> list[str]:
    """The summary's lines on contact: the model, one line per robot, late results,
    relays. Nothing for a report without `contact`."""
    c = report.get("contact")
    if not c:
        return []
    late = c.get("late") or {}
    by_late = late.get("by_robot") or {}
    relays = c.get("relays") or []
    out = [f"Radio {c.get('comms')}: contact as base saw it (times after the plan)."]
    for rid, r in (c.get("robots") or {}).items():
        text = f"  {rid}: {state_text(r)}, out of contact {_s(r.get('out_of_contact_s'))} in all"
        lr = by_late.get(rid)
        if lr:
            text += (f"; {lr['count']} result(s) late (median {_s(lr['median_s'])}, max "
                     f"{_s(lr['max_s'])})")
        mine = [x for x in relays if x.get("robot") == rid]
        if mine:
            text += "; relays dropped in " + ", ".join(
                f"{x['room']} at {_s(x.get('t_s'))}" for x in mine)
        out.append(text)
    if late.get("count"):
        out.append(f"Late results: {late['count']} reached base more than "
                   f"{late.get('threshold_s', 0):g} s after their inspection (median "
                   f"{_s(late['median_s'])}, max {_s(late['max_s'])}).")
    else:
        out.append("Late results: none (every result reached base within "
                   f"{late.get('threshold_s', 0):g} s of its inspection).")
    at_base = report.get("results_at_base_s")
    out.append(f"Relays dropped: {len(relays)}; every room's result at base "
               + (f"{_s(at_base)} after the plan." if at_base is not None else "never."))
    return out
