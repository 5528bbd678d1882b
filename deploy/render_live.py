"""The live view of `qlacs status`: one frame, built from what `deploy.monitor.Watch` knows
(`Watch.frame`). Every line fits the console's width: long lines are cut, tables fold."""

from __future__ import annotations

from typing import Any

from rich import box
from rich.console import Group
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from deploy.entry_view import STYLE, short
from deploy.render import _names, _num, verdict_text

LIVE_EVENTS = 8
#: A mine with more rooms than this is summed up in a few lines instead of a row per room.
LIVE_ROOMS_IN_FULL = 30
_PHASE_STYLE = {"running": "bold cyan", "finished": "bold green", "aborted": "bold red"}
_ROOM_STATE_STYLE = {"inspected": "green", "claimed": "cyan", "not inspected": "dim"}
_ALIVE_STYLE = {"yes": "green", "away": "yellow", "LOST": "bold red", "dead": "bold red",
                "back": "yellow", "-": "dim", "?": "dim"}


def clock(seconds: float | None) -> str:
    """Elapsed time as m:ss (h:mm:ss past an hour)."""
    if seconds is None:
        return "-"
    h, rest = divmod(int(max(0.0, seconds)), 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _line(*parts: Any) -> Text:
    """One line that is cut with an ellipsis rather than wrapped."""
    text = Text.assemble(*parts)
    text.no_wrap, text.overflow = True, "ellipsis"
    return text


class _Header:
    """The live view's header: as wide as a terminal (the clock at its right edge); off one,
    as wide as its text (on a 400-column console it filled every line with blanks)."""

    def __init__(self, f: dict[str, Any]) -> None:
        self.f = f

    def __rich_console__(self, console, options):
        yield _live_header(self.f, expand=options.is_terminal)


def _live_header(f: dict[str, Any], expand: bool = True) -> Table:
    head = Table.grid(expand=expand, padding=(0, 1))
    head.add_column(ratio=1, no_wrap=True, overflow="ellipsis")
    head.add_column(justify="right", no_wrap=True)
    phase = f.get("phase") or "?"
    head.add_row(_line(("mission ", "dim"), (str(f.get("mission")), "bold"), "  ",
                       (phase.upper(), _PHASE_STYLE.get(phase, "yellow"))),
                 Text(f"elapsed {clock(f.get('elapsed_s'))}"))
    plan = f"plan epoch {f['epoch']}" if f.get("epoch") else "no plan yet"
    if f.get("makespan") is not None:
        plan += f", makespan {_num(f['makespan'])}"
        # The bound is epoch 1's (every robot from its entrance): a re-plan is another
        # problem, and "makespan 5 (bound 7)" after a death read as a contradiction.
        if f.get("lower_bound") is not None and f.get("epoch") == 1:
            plan += f" (bound {_num(f['lower_bound'])})"
    head.add_row(_line(f"{f.get('mine') or '?'} / {f.get('planner') or '?'}, {plan}"),
                 Text(f"robots up {f.get('up', 0)}/{len(f.get('robots') or [])}"))
    return head


def _live_bar(f: dict[str, Any]) -> Table:
    rooms = f.get("rooms") or []
    done = sum(1 for r in rooms if r[1] == "inspected")
    claimed = sum(1 for r in rooms if r[1] == "claimed")
    bar = Table.grid(padding=(0, 1))
    bar.add_row(ProgressBar(total=max(1, len(rooms)), completed=done, width=36),
                _line(f"{done}/{len(rooms)} rooms inspected"
                      + (f", {claimed} claimed" if claimed else "")))
    return bar


def _live_robots(robots: list[dict[str, Any]]) -> Table:
    t = Table(title="Robots", box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False,
              show_edge=False, collapse_padding=True)
    # Minimum widths for what changes as the mission goes on, so that columns do not shift
    # from one frame to the next.
    t.add_column("robot", overflow="fold")
    t.add_column("alive", no_wrap=True, min_width=5)
    t.add_column("doing", no_wrap=True, min_width=9)
    t.add_column("room", overflow="fold", min_width=4)
    t.add_column("step", justify="right", no_wrap=True, min_width=5)
    t.add_column("insp", justify="right")
    t.add_column("cost", justify="right", min_width=5)
    t.add_column("Q n", justify="right", min_width=3)
    t.add_column("Q max", justify="right")
    t.add_column("Q last", justify="right")
    contact = any("contact" in r for r in robots)  # under visibility only
    if contact:
        t.add_column("contact", no_wrap=True)
    for r in robots:
        alive = r.get("alive") or "?"
        steps = f"{r.get('step', 0)}/{r['route_length']}" if r.get("route_length") else "-"
        t.add_row(r["id"], Text(alive, style=_ALIVE_STYLE.get(alive, "")),
                  Text(r.get("doing") or "-", style="green" if r.get("doing") == "shut down"
                       else ""),
                  r.get("room") or "-", steps, str(r.get("inspected", 0)), _num(r.get("cost")),
                  str(r["q_entries"]) if r.get("q_entries") is not None else "-",
                  _num(r.get("q_max")), _num(r.get("q_last")),
                  *([r.get("contact") or "-"] if contact else []))
    return t


def _live_rooms_table(rooms: list[tuple[str, str, str, str | None]]) -> Table:
    t = Table(title="Rooms", box=box.SIMPLE_HEAD, title_justify="left", pad_edge=False,
              show_edge=False)
    t.add_column("room", overflow="fold")
    t.add_column("state", overflow="fold", min_width=13)
    t.add_column("by", overflow="fold", min_width=3)
    t.add_column("verdict", overflow="fold", min_width=12)
    for room, state, by, verdict in rooms:
        t.add_row(room, Text(state, style=_ROOM_STATE_STYLE.get(state, "")), by or "-",
                  verdict_text(verdict) if verdict else Text("-", style="dim"))
    return t


def _live_rooms_summary(rooms: list[tuple[str, str, str, str | None]]) -> Group:
    """A big mine in a few lines: counts, the rooms not safe, the claims, the rooms left."""
    done = [r for r in rooms if r[1] == "inspected"]
    claimed = [r for r in rooms if r[1] == "claimed"]
    left = [r[0] for r in rooms if r[1] != "inspected"]
    counts = {v: sum(1 for r in done if r[3] == v) for v in ("safe", "warning", "unsafe",
                                                             "inconclusive")}
    shown = ", ".join(f"{n} {v.upper() if v == 'unsafe' else v}" for v, n in counts.items() if n)
    lines: list[Any] = [Text("Rooms", style="italic"),
                        _line(f"{len(done)} of {len(rooms)} inspected"
                              + (f" ({shown})" if shown else "")
                              + f"; {len(claimed)} claimed, {len(left) - len(claimed)} "
                              "not inspected")]
    bad = [r for r in done if r[3] != "safe"]
    if bad:
        lines.append(_line("not safe: ", *[
            part for i, (room, _, by, verdict) in enumerate(bad) for part in (
                (", " if i else ""), (room, ""), " ", verdict_text(verdict), f" ({by})")]))
    if claimed:
        lines.append(_line("claimed: " + ", ".join(f"{r[0]} by {r[2]}" for r in claimed)))
    if left:
        lines.append(Text(f"left ({len(left)}): {_names(left)}"))
    return Group(*lines)


def live_view(frame: dict[str, Any], rooms_full: bool = True, events: int = LIVE_EVENTS
              ) -> Group:
    """One frame of `qlacs status`: header, progress, robots, rooms, the last events.

    `frame` is what `deploy.monitor.Watch.frame` builds; `rooms_full` asks for a row per room
    (granted up to LIVE_ROOMS_IN_FULL rooms), `events` how many of the last events to show.
    Every line fits the console's width: long lines are cut, tables fold."""
    rooms = frame.get("rooms") or []
    parts: list[Any] = [_Header(frame), _live_bar(frame)]
    if frame.get("entry"):
        entry = frame["entry"]
        parts.append(_line(("entry ", "dim"), (short(entry), STYLE.get(entry["decision"], ""))))
    if frame.get("note"):
        parts.append(_line((frame["note"], "yellow")))
    parts += [_line((line, "red")) for line in frame.get("refused") or []]
    parts += [Text(""), _live_robots(frame.get("robots") or []), Text("")]
    if rooms_full and len(rooms) <= LIVE_ROOMS_IN_FULL:
        parts.append(_live_rooms_table(rooms))
    else:
        parts.append(_live_rooms_summary(rooms))
    parts.append(Text(""))
    if events > 0:
        parts.append(Text("Last events", style="italic"))
        shown = (frame.get("events") or [])[-events:]
        for stamp, text in shown:
            parts.append(_line((f"{stamp:>7} ", "dim"), text))
        if not shown:
            parts.append(Text("(none yet)", style="dim"))
    return Group(*parts)
