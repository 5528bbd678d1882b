"""Pictures of missions for `qlacs experiment` and `qlacs replay`: each robot's walk drawn on
the mine (in the spirit of the paper's Figures 10-12), how planners scale with the fleet, and a
timeline of faults and re-plans.

matplotlib is imported inside the functions because the `qlacs` command imports `deploy` at
start-up and must stay fast. Figures use the object-oriented `Figure` on an explicit Agg canvas,
never pyplot: no global figure registry to leak into, no display needed. Each figure is written
as PNG (to look at) and SVG (for papers); the SVG is byte-identical for the same input (no date,
a fixed id salt), so a figure can be kept under version control and diffed. Where rooms and
walks go on the map is `deploy.layout`; `layout` is re-exported here for callers of `plots.layout`.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import TYPE_CHECKING, Any

from deploy.layout import door_length, layout, offset
from qlacs_kernel.keys import natural_key

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from qlacs_kernel.mine import Mine

#: Verdict -> (marker, edge colour, legend text); None is a room nobody inspected.
_VERDICTS: dict[str | None, tuple[str, str, str]] = {
    "safe": ("o", "#1a1a1a", "safe"),
    "warning": ("D", "#e69f00", "warning"),
    "unsafe": ("X", "#d00000", "unsafe"),
    "inconclusive": ("s", "#8e44ad", "inconclusive"),
    None: ("o", "#9a9a9a", "not inspected"),
}
#: Room names are printed up to this many rooms; beyond, they would only be ink.
LABEL_ROOMS = 60
#: Arrowheads showing the direction of the walks, up to this many rooms.
ARROW_ROOMS = 150
_SALT = "qlacs-plots"
_METRICS = (("makespan", "makespan (cost units)"), ("wall_time_s", "wall time (s)"),
            ("memory_mb", "memory (MB)"))
_DEATH, _ALARM, _REPLAN = "#d00000", "#e69f00", "#1f77b4"


def _field(table: dict, key: str, kind: type, where: str) -> Any:
    if key not in table:
        raise ValueError(f"{where} has no {key!r} field")
    if not isinstance(table[key], kind):
        shape = {list: "list", dict: "table", str: "text"}[kind]
        raise ValueError(f"{where} field {key!r} must be a {shape}, "
                         f"got {type(table[key]).__name__}")
    return table[key]


def _names(value: Any, where: str) -> list[str]:
    if value is None:
        return []
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} must be a list of names")
    return value


def _walk(robot: dict, where: str) -> list[str]:
    """The rooms a robot stood in. A dead robot never sent its path, so it is rebuilt from the
    route it followed and how far along it got (else the room it was last seen in)."""
    path = _names(_field(robot, "path", list, where), f"{where} field 'path'")
    step, route = robot.get("step"), robot.get("planned_route")
    if path or robot.get("status") != "dead":
        return path
    if isinstance(step, int) and step > 0 and isinstance(route, list):
        return _names(route[:step], f"{where} field 'planned_route'")
    last = robot.get("room") or robot.get("entrance")
    return [last] if isinstance(last, str) else []


def _read_report(report: Any, mine: Mine, pos: dict) -> tuple[list[dict], dict[str, dict]]:
    """The robots (id, walk, dead, ...) and rooms of a report, in natural id order, or a
    ValueError naming the problem: the CLI shows it as one line, never a traceback."""
    if not isinstance(report, dict):
        raise ValueError(f"report must be a JSON object, got {type(report).__name__}")
    rooms = _field(report, "rooms", dict, "report")
    robots: dict[str, dict] = {}
    named = set(rooms)
    for k, robot in enumerate(_field(report, "robots", list, "report"), start=1):
        if not isinstance(robot, dict):
            raise ValueError(f"report robot {k} must be a table, got {type(robot).__name__}")
        rid = _field(robot, "id", str, f"report robot {k}")
        if rid in robots:
            raise ValueError(f"report lists robot {rid!r} twice")
        walk = _walk(robot, f"report robot {rid}")
        inspected = _names(robot.get("inspected"), f"report robot {rid} field 'inspected'")
        named.update(walk, inspected)
        robots[rid] = {"id": rid, "walk": walk, "dead": robot.get("status") == "dead",
                       "inspected": len(inspected), "cost": _number(robot.get("cost"))}
    for room, info in rooms.items():
        if not isinstance(info, dict):
            raise ValueError(f"report room {room!r} must be a table, got {type(info).__name__}")
        if info.get("verdict") not in _VERDICTS:
            raise ValueError(f"report room {room!r}: unknown verdict {info.get('verdict')!r}")
        _names(info.get("inspected_by"), f"report room {room!r} field 'inspected_by'")
    unknown = sorted(named - set(pos), key=lambda r: natural_key(str(r)))
    if unknown:
        more = f" and {len(unknown) - 10} more" if len(unknown) > 10 else ""
        raise ValueError(f"report names rooms that mine {mine.name!r} does not have: "
                         f"{', '.join(unknown[:10])}{more}")
    return [robots[r] for r in sorted(robots, key=natural_key)], rooms


def _colours(ids: Any) -> dict[str, tuple[float, ...]]:
    """One colour per robot by index of the naturally sorted id (R2 before R10). tab10 first,
    then tab20's light shades, tab20b and tab20c: R3 keeps its colour in fleets of 3 or 12."""
    from matplotlib import colormaps

    tab20 = colormaps["tab20"].colors
    palette = [*tab20[0::2], *tab20[1::2], *colormaps["tab20b"].colors,
               *colormaps["tab20c"].colors]
    return {rid: tuple(palette[k % len(palette)])
            for k, rid in enumerate(sorted(set(ids), key=natural_key))}


def _doors(walk: list[str], mine: Mine, adjacent: set[tuple[str, str]]) -> list[str]:
    """The walk door by door: between two rooms that share no door the robot passed through
    others, drawn along the mine's shortest path (the one robots follow) if it has one."""
    rooms = walk[:1]
    for a, b in zip(walk, walk[1:]):
        if a != b:
            if (a, b) not in adjacent and hasattr(mine, "closure"):
                rooms.extend(mine.closure().path(a, b)[1:-1])
            rooms.append(b)
    return rooms


def mission_figure(report: dict, mine: Mine, out: Path) -> list[Path]:
    """The mine with each robot's path in its own colour, inspected rooms marked by robot and
    verdict. Writes out.with_suffix('.png') and out.with_suffix('.svg'); returns both paths.

    Doors are grey, doors to the outside dark, exits ringed. A room's marker shape and edge
    colour give its verdict, its fill the robot that inspected it (white: nobody). Walks are
    offset per robot so shared drifts stay readable; a cross marks where a robot died. Sizes
    follow the mine: on big mines lines thin, markers shrink and room names go. Raises
    ValueError naming the field for a malformed report, or naming rooms the mine lacks.
    """
    import numpy as np
    from matplotlib.collections import LineCollection

    pos = layout(mine)
    robots, rooms = _read_report(report, mine, pos)
    n = len(mine.rooms)
    span = np.maximum(np.ptp(np.array(list(pos.values())), axis=0), 1e-9)
    door = door_length(pos, mine.edges)
    base = 7.0 if n <= LABEL_ROOMS else min(15.0, 7.0 + n / 125)  # inches, the long side
    w, h = np.clip(base * span / span.max(), 3.5, base)
    columns = math.ceil(len(robots) / 24)  # of the robots' legend, right of the map
    fig, ax = _figure(w + 0.4 + 2.0 * max(columns, 1), h + 1.2)
    per_door = 72 * base / max(span.max() / door, 1.0)  # points per door, about
    mark = min(max(0.22 * per_door, 3.0), 13.0)
    width = min(max(0.04 * per_door, 0.7), 2.4)
    for gate, colour in ((False, "#cccccc"), (True, "#555555")):
        ax.add_collection(LineCollection(
            [(pos[a], pos[b]) for a, b, _ in mine.edges if (mine.outside in (a, b)) == gate],
            colors=colour, linewidths=width * 1.8, zorder=1))
    colours = _colours([r["id"] for r in robots] + [
        b for info in rooms.values() for b in info.get("inspected_by") or ()])
    adjacent = {(a, b) for a, b, _ in mine.edges} | {(b, a) for a, b, _ in mine.edges}
    step = min(0.25 / max(len(robots), 1), 0.04) * door
    handles = []
    for k, robot in enumerate(robots):
        colour = colours[robot["id"]]
        line = offset(np.array([pos[r] for r in _doors(robot["walk"], mine, adjacent)])
                       .reshape(-1, 2), (k - (len(robots) - 1) / 2) * step)
        ax.plot(line[:, 0], line[:, 1], color=colour, lw=width, zorder=2, solid_joinstyle="round")
        if n <= ARROW_ROOMS and len(line) > 1:  # arrowheads mid-door: which way it went
            vec = np.diff(line, axis=0)
            vec *= 0.1 * door / np.maximum(np.hypot(vec[:, 0], vec[:, 1]), 1e-12)[:, None]
            mid = (line[1:] + line[:-1]) / 2
            ax.quiver(mid[:, 0], mid[:, 1], vec[:, 0], vec[:, 1], color=colour, angles="xy",
                      scale_units="xy", scale=1, pivot="mid", width=0.003, headwidth=5,
                      headlength=5, headaxislength=4.5, minlength=0, zorder=2)
        if robot["dead"] and len(line):
            ax.plot(*(line[-1] + 0.12 * door), marker="X", ms=mark * 1.4, color=colour,
                    mec="black", zorder=5)
        cost = "" if robot["cost"] is None else f", cost {robot['cost']:g}"
        rooms_done = f"{robot['inspected']} room{'' if robot['inspected'] == 1 else 's'}"
        handles.append(_key(f"{robot['id']}: {rooms_done}{cost}"
                            f"{' (died)' if robot['dead'] else ''}", ls="-", color=colour, lw=2.5))
    _draw_rooms(ax, mine, pos, rooms, colours, mark, width)
    if handles:
        fig.legend(handles=handles, loc="outside right upper", title="robots", frameon=False,
                   fontsize=8 if len(handles) <= 20 else 6, ncols=columns)
    keys = [_key(text, marker=m, ms=7, mfc="white" if v is None else "#e0e0e0", mec=e, mew=1.5)
            for v, (m, e, text) in _VERDICTS.items()]
    keys += [_key("exit", marker="o", ms=11, mfc="none", mec="#555555", mew=1.5),
             _key("outside", marker="*", ms=11, color="black"),
             _key("robot died", marker="X", ms=9, mfc="white", mec="black")]
    ax.legend(handles=keys, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncols=4,
              fontsize=8, frameon=False, title="shape = verdict, fill = robot that inspected it")
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.margins(0.06)
    makespan = _number(report.get("makespan"))
    state = {True: "complete", False: "incomplete"}.get(report.get("complete"), "")
    ax.set_title(f"{mine.name}   mission {report.get('mission') or '?'}\n{len(robots)} robots, "
                 f"makespan {'-' if makespan is None else f'{makespan:g}'} {state}".rstrip(),
                 fontsize=10)
    return _save(fig, out)


def _draw_rooms(ax: Axes, mine: Mine, pos: dict, rooms: dict, colours: dict, mark: float,
                width: float) -> None:
    """Exits ringed, rooms by verdict (one scatter per verdict: fast on 1,000+ rooms), the
    outside as a star, and room names on small mines."""
    import numpy as np

    ax.scatter(*np.array([pos[r] for r in mine.exits]).T, s=(mark * 1.9) ** 2, marker="o",
               facecolors="none", edgecolors="#555555", linewidths=width * 1.5, zorder=3)
    for verdict, (marker, edge, _) in _VERDICTS.items():
        group = [r for r in mine.rooms if (rooms.get(r) or {}).get("verdict") == verdict]
        if group:
            fills = [colours.get(((rooms.get(r) or {}).get("inspected_by") or [""])[0], "white")
                     for r in group]
            ax.scatter(*np.array([pos[r] for r in group]).T, s=mark ** 2, marker=marker,
                       c=fills, edgecolors=edge, linewidths=max(width, 1.0), zorder=4)
    ax.scatter(*pos[mine.outside], s=(mark * 2) ** 2, marker="*", c="black", zorder=4)
    ax.annotate(f"outside {mine.outside}", pos[mine.outside], xytext=(0, -mark * 1.4),
                textcoords="offset points", ha="center", va="top", fontsize=8)
    if len(mine.rooms) <= LABEL_ROOMS:
        for room in mine.rooms:
            ax.annotate(room, pos[room], xytext=(mark, mark * 0.8), textcoords="offset points",
                        fontsize=9, zorder=6)


def scaling_figure(rows: list[dict], out: Path) -> list[Path]:
    """makespan, wall time and memory against the number of robots, one line per planner.
    rows: one per run: {"robots": int, "planner": str, "makespan": float|None,
    "wall_time_s": float|None, "memory_mb": float|None}  (None values are skipped).
    Summarise per (planner, robots) as the median with min-max error bars.

    Repeated runs vary with the machine's load, hence the median and the whole range rather
    than a mean one slow run drags. Raises ValueError naming the row that is not a run.
    """
    if not isinstance(rows, list) or not rows:
        raise ValueError("no runs to plot: rows must be a non-empty list")
    runs: dict[tuple[str, int], dict[str, list[float]]] = {}
    for k, row in enumerate(rows, start=1):
        if not isinstance(row, dict):
            raise ValueError(f"row {k} must be a table, got {type(row).__name__}")
        robots, planner = row.get("robots"), row.get("planner")
        if not isinstance(robots, int) or isinstance(robots, bool) or robots < 1:
            raise ValueError(f"row {k}: 'robots' must be a positive whole number, got {robots!r}")
        if not isinstance(planner, str) or not planner:
            raise ValueError(f"row {k}: 'planner' must be a name, got {planner!r}")
        got = runs.setdefault((planner, robots), {m: [] for m, _ in _METRICS})
        for metric, _ in _METRICS:
            if row.get(metric) is not None:
                if _number(row[metric]) is None:
                    raise ValueError(f"row {k}: {metric!r} must be a number or null, "
                                     f"got {row[metric]!r}")
                got[metric].append(float(row[metric]))
    planners = sorted({p for p, _ in runs}, key=natural_key)
    counts = sorted({r for _, r in runs})
    gap = min((b - a for a, b in zip(counts, counts[1:])), default=1)
    fig, _ = _figure(13.0, 4.2, axes=False)
    handles: dict[str, Any] = {}
    for ax, (metric, label) in zip(fig.subplots(1, len(_METRICS)), _METRICS):
        for j, planner in enumerate(planners):
            points = [(r, v) for r in counts if (v := runs.get((planner, r), {}).get(metric))]
            if points:  # dodged sideways a little so the error bars of planners do not hide
                mid = [statistics.median(v) for _, v in points]
                handles[planner] = ax.errorbar(
                    [r + (j - (len(planners) - 1) / 2) * 0.08 * gap for r, _ in points], mid,
                    yerr=[[m - min(v) for m, (_, v) in zip(mid, points)],
                          [max(v) - m for m, (_, v) in zip(mid, points)]],
                    color=f"C{j % 10}", marker="osD^v<>p"[j % 8], capsize=3, label=planner)
        if not ax.has_data():
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", color="grey")
        ax.set_xticks(counts)
        ax.set(xlabel="robots", ylabel=label)
        ax.grid(alpha=0.3)
    fig.legend(handles=[handles[p] for p in planners if p in handles], loc="outside upper center",
               ncols=max(1, len(handles)), frameon=False, title="planner")
    return _save(fig, out)


def timeline_figure(events: list[dict], out: Path, *, title: str = "") -> list[Path]:
    """For fault experiments: a timeline of deaths, detections and re-plans (and each
    robot's inspections as small ticks on its own lane). Returns [] and writes nothing if the
    events hold no fault, death or re-plan.

    Events are the lines of events.jsonl. Entries that are not events or lack a time are
    skipped and unknown kinds ignored: a log cut short by a crash is what one replays most.
    A kill is drawn as the death and a later "lost" of that robot as its detection; a "lost"
    with no kill before it is both. Fault targets that are not robots get lanes of their own.
    """
    evs = sorted((e for e in events if isinstance(e, dict) and _number(e.get("t")) is not None),
                 key=lambda e: e["t"])
    if not any(e.get("kind") in ("fault", "lost", "failure")
               or e.get("kind") == "plan" and (_number(e.get("epoch")) or 0) > 1 for e in evs):
        return []
    robots = {e["robot"] for e in evs if isinstance(e.get("robot"), str)}
    robots |= {d for e in evs if e.get("kind") == "plan" and isinstance(e.get("dead"), list)
               for d in e["dead"] if isinstance(d, str)}
    others = {e["target"] for e in evs if e.get("kind") == "fault"
              and isinstance(e.get("target"), str)} - robots
    lanes = [*sorted(robots, key=natural_key), *sorted(others, key=natural_key)]
    row = {lane: -k for k, lane in enumerate(lanes)}
    colours = _colours(robots)
    fig, ax = _figure(10.0, min(2.0 + 0.32 * len(lanes), 18.0))
    seen: dict[str, list[float]] = {}
    killed: set[str] = set()
    labelled: dict[float, int] = {}  # re-plan labels at one time go side by side
    for e in evs:
        t, kind, who = float(e["t"]), e.get("kind"), e.get("robot") or e.get("target")
        y = row.get(who) if isinstance(who, str) else None
        if kind == "plan":
            epoch = _number(e.get("epoch")) or 0
            ax.axvline(t, color=_REPLAN if epoch > 1 else "#999999", ls="--" if epoch > 1
                       else ":", lw=1.2, zorder=1)
            if epoch > 1:  # the first plan is the axis' origin: no label to crowd the others
                k = labelled[t] = labelled.get(t, -1) + 1
                ax.annotate(f"plan {epoch:g}" + (f" by {e['by']}" if e.get("by") else ""),
                            (t, 1), xycoords=("data", "axes fraction"), xytext=(2 + 9 * k, -2),
                            fontsize=7, textcoords="offset points", rotation=90, va="top")
        if y is None:
            continue
        seen.setdefault(who, []).append(t)
        if kind == "inspected":
            ax.plot(t, y, marker="|", ms=9, mew=1.5, color=colours.get(who, "grey"), zorder=3)
        elif kind == "fault" and e.get("action") == "kill" or kind == "lost" and who not in killed:
            killed.add(who)
            ax.plot(t, y, marker="X", ms=11, color=_DEATH, mec="black", zorder=5)
        elif kind == "fault":
            ax.plot(t, y, marker="P", ms=9, color=_ALARM, mec="black", zorder=5)
        elif kind == "shutdown":
            ax.plot(t, y, marker="s", ms=5, color="black", zorder=5)
        if kind in ("lost", "failure"):
            ax.plot(t, y, marker="D" if kind == "lost" else "v", ms=7, mfc="white", mec=_DEATH,
                    mew=1.5, zorder=6)
        if kind == "failure" and (late := _number(e.get("detection_latency_s"))):
            ax.plot([t - late, t], [y, y], color=_DEATH, lw=3, alpha=0.5, zorder=4)
    for lane, times in seen.items():
        ax.plot([min(times), max(times)], [row[lane]] * 2, color="#dddddd", lw=4, zorder=0)
    ax.set_yticks([row[lane] for lane in lanes], lanes, fontsize=8 if len(lanes) <= 24 else 6)
    ax.set_ylim(-len(lanes) + 0.4, 1.2)
    ax.set_xlabel("seconds since the first plan")
    ax.grid(axis="x", alpha=0.3)
    keys = [_key("inspected a room", marker="|", ms=9, mew=1.5, color="grey"),
            _key("death (killed, or lost)", marker="X", ms=9, color=_DEATH, mec="black"),
            _key("lost (liveliness gone)", marker="D", mfc="white", mec=_DEATH),
            _key("other fault", marker="P", color=_ALARM, mec="black"),
            _key("shut down", marker="s", ms=5, color="black"),
            _key("re-plan", ls="--", color=_REPLAN)]
    if any(e.get("kind") == "failure" for e in evs):
        keys.insert(3, _key("failure detected (bar: latency)", marker="v", mfc="white",
                            mec=_DEATH))
    fig.legend(handles=keys, loc="outside lower center", ncols=4, fontsize=8, frameon=False)
    ax.set_title(title or "faults, detections and re-plans", fontsize=10)
    return _save(fig, out)


def _number(value: Any) -> float | None:
    """A finite real number as a float, else None (bools, text and NaN are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def _key(label: str, **style: Any) -> Any:
    """A legend entry: a marker (or, with ls, a line) that is drawn nowhere else."""
    from matplotlib.lines import Line2D

    return Line2D([], [], label=label, **{"ls": "none", **style})


def _figure(width: float, height: float, *, axes: bool = True) -> tuple[Figure, Any]:
    """A figure on its own Agg canvas (no pyplot), constrained layout, one axes if asked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, (fig.add_subplot() if axes else None)


def _save(fig: Figure, out: Path) -> list[Path]:
    """Write PNG and SVG side by side; the SVG has no date and a fixed id salt, so the same
    figure gives the same bytes."""
    import matplotlib

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    png, svg = out.with_suffix(".png"), out.with_suffix(".svg")
    with matplotlib.rc_context({"svg.hashsalt": _SALT, "svg.fonttype": "path"}):
        fig.savefig(png, format="png", dpi=120)
        fig.savefig(svg, format="svg", metadata={"Date": None})
    return [png, svg]
