"""The mine map: rooms, exits, the outside and weighted doors, and the checks that build it.

Every component plans and moves on the same `Mine`, so it is built in exactly one place,
`build_mine`, which validates everything a loader may hand it and reports the first problem as
one `MineError`. The map is pure data (no I/O); loaders live in `qlacs_kernel.mine_io`, the
shortest-path closure (`Mine.closure()`) in `qlacs_kernel.shortest_paths`.

Room names become Zenoh key chunks (``qlacs/<m>/claim/<room>``), hence the strict name rule.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from qlacs_kernel.errors import MineError
from qlacs_kernel.hazards import READINGS
from qlacs_kernel.keys import natural_key
from qlacs_kernel.shortest_paths import Closure, shortest_paths

#: The name rule, phrased to follow "room 'x': ".
NAME_RULE = (
    "names must be 1 to 64 printable characters with no whitespace, none of * $ ? # / \\ \" "
    "and must not start with @ or _"
)
_MAX_NAME = 64
_FORBIDDEN = frozenset('*$?#/\\"')

#: Largest accepted edge cost: keeps every path sum finite and exact enough in float64.
MAX_COST = 1e9

_EMPTY: Mapping[str, Any] = MappingProxyType({})


def validate_name(name: object, what: str) -> str | None:
    """Return the problem with a room (or outside) name, or None when it may be a key chunk."""
    if not isinstance(name, str):
        return f"{what} {name!r}: names must be strings, got {type(name).__name__}"
    bad = (not name or len(name) > _MAX_NAME or not name.isprintable() or name[0] in "@_"
           or any(ch.isspace() or ch in _FORBIDDEN for ch in name))
    return f"{what} {name!r}: {NAME_RULE}" if bad else None


@dataclass(frozen=True, slots=True)
class Mine:
    """A validated mine; build it with `build_mine` (or a loader), never directly."""

    name: str
    source: str
    rooms: tuple[str, ...]
    exits: tuple[str, ...]
    outside: str
    edges: tuple[tuple[str, str, float], ...]
    truth: Mapping[str, Mapping[str, float]]
    coords: Mapping[str, tuple[float, float]]
    kinds: Mapping[str, str]
    unreachable: tuple[str, ...] = ()
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __hash__(self) -> int:
        return hash((self.name, self.source, self.rooms, self.outside, self.edges))

    def __reduce__(self) -> tuple[Any, ...]:
        """Pickle through plain dicts: mapping proxies do not pickle."""
        return (_rebuild, (
            self.name, self.source, self.rooms, self.exits, self.outside, self.edges,
            {r: dict(t) for r, t in self.truth.items()}, dict(self.coords), dict(self.kinds),
            self.unreachable,
        ))

    def closure(self) -> Closure:
        """Shortest paths between every pair of nodes, computed on first use and kept."""
        found = self._cache.get("closure")
        if found is None:
            found = self._cache["closure"] = shortest_paths((*self.rooms, self.outside),
                                                             self.edges)
        return found

    def neighbours(self, room: str) -> list[tuple[str, float]]:
        """Rooms (or the outside) one door away from `room`, with the door's cost."""
        adjacency = self._cache.get("adjacency")
        if adjacency is None:
            adjacency = self._cache["adjacency"] = _adjacency(self)
        try:
            return list(adjacency[room])
        except KeyError:
            raise KeyError(f"unknown room {room!r}") from None


def _rebuild(name, source, rooms, exits, outside, edges, truth, coords, kinds, unreachable):
    return Mine(name, source, rooms, exits, outside, edges, _freeze_truth(truth),
                MappingProxyType(coords), MappingProxyType(kinds), unreachable)


def _freeze_truth(truth: Mapping[str, Mapping[str, float]]) -> Mapping[str, Mapping[str, float]]:
    return MappingProxyType({r: MappingProxyType(dict(t)) for r, t in truth.items()})


def _node_order(mine: Mine) -> dict[str, int]:
    order = {room: k for k, room in enumerate(mine.rooms)}
    order[mine.outside] = len(mine.rooms)
    return order


def _adjacency(mine: Mine) -> dict[str, tuple[tuple[str, float], ...]]:
    order = _node_order(mine)
    adjacency: dict[str, list[tuple[str, float]]] = {node: [] for node in order}
    for a, b, cost in mine.edges:
        adjacency[a].append((b, cost))
        adjacency[b].append((a, cost))
    return {node: tuple(sorted(links, key=lambda link: order[link[0]]))
            for node, links in adjacency.items()}


class _Problem(Exception):
    """One validation problem; `build_mine` turns it into a `MineError` naming the source."""


def build_mine(
    *, name: str, source: str, edges: Iterable[Any], exits: Iterable[Any] = (),
    outside: str = "H", rooms: Iterable[Any] = (), truth: Mapping[Any, Any] = _EMPTY,
    coords: Mapping[Any, Any] = _EMPTY, kinds: Mapping[Any, Any] = _EMPTY,
    exit_cost: float = 1.0, skip_unreachable: bool = False,
) -> Mine:
    """Validate a mine description and build the `Mine`; the one constructor for every loader.

    `source` is "builtin:NAME" or a file path as the user gave it; errors name it "NAME" or
    "file PATH". `exit_cost` is the cost of the door made for each listed exit that `edges`
    does not already join to the outside. Raises `MineError` with the first problem found.
    """
    arguments = dict(locals())  # exactly the keyword arguments above
    try:
        return _build(**arguments)
    except _Problem as problem:
        raise MineError(source_label(source), str(problem)) from None


def source_label(source: str) -> str:
    """How errors name a mine: "2ee" for "builtin:2ee", else "file PATH"."""
    if isinstance(source, str) and source.startswith("builtin:"):
        return source.removeprefix("builtin:")
    return f"file {source}"


def _build(*, name: Any, source: str, edges: Any, exits: Any, outside: Any, rooms: Any,
           truth: Any, coords: Any, kinds: Any, exit_cost: Any, skip_unreachable: bool) -> Mine:
    if not isinstance(name, str) or not name.strip():
        raise _Problem(f"name must be non-empty text, got {_show(name)}")
    _check_name(outside, "outside")
    doors = _doors(edges)
    # Rooms keep the order the mine declares them in (its rooms list, then first appearance in
    # the edges): planners break ties between equal-cost routes on that order, so the paper's
    # Table 4 order (F G E D A B C) is what decides them on 2EE.
    declared = [r for r in dict.fromkeys(
        [*_names(rooms, "rooms", outside), *(r for a, b, _ in doors.values() for r in (a, b))])
        if r != outside]
    known = set(declared)
    door_out = _cost(exit_cost, "exit_cost")
    for room in _names(exits, "exits", outside, known):
        doors.setdefault(_pair(room, outside), (room, outside, door_out))
    if not doors:
        raise _Problem("has no edges")
    truth = _truth(truth, known, outside)
    coords = _coords(coords, known | {outside})
    kinds = _kinds(kinds, known | {outside})
    if not any(outside in pair for pair in doors):
        raise _Problem(f"no exit: no room is joined to the outside {outside!r}")
    lost = _unreachable(doors, known, outside)
    if lost and not skip_unreachable:
        more = f" and {len(lost) - 10} more" if len(lost) > 10 else ""
        raise _Problem(f"rooms not reachable from the outside: {', '.join(lost[:10])}{more} "
                       "(use --skip-unreachable to leave them out)")
    gone = set(lost)
    kept = [r for r in declared if r not in gone]
    if not kept:
        raise _Problem("has no rooms")
    order = {room: k for k, room in enumerate(kept)}
    order[outside] = len(kept)
    links = sorted(
        ((a, b, cost) if order[a] < order[b] else (b, a, cost)
         for a, b, cost in doors.values() if a in order and b in order),
        key=lambda e: (order[e[0]], order[e[1]]),
    )
    return Mine(
        name=name, source=source, rooms=tuple(kept),
        exits=tuple(a for a, b, _ in links if b == outside), outside=outside, edges=tuple(links),
        truth=_freeze_truth({r: t for r, t in truth.items() if r in order}),
        coords=MappingProxyType({r: c for r, c in coords.items() if r in order}),
        kinds=MappingProxyType({r: k for r, k in kinds.items() if r in order}),
        unreachable=tuple(lost),
    )


def _show(value: object) -> str:
    try:
        text = repr(value)
    except ValueError:  # an int too long to print
        text = f"a {type(value).__name__} too long to show"
    return text if len(text) <= 40 else text[:37] + "..."


def _check_name(name: object, what: str) -> None:
    problem = validate_name(name, what)
    if problem:
        raise _Problem(problem)


def _pair(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a <= b else (b, a)


def _real(value: object) -> float | None:
    """The value as a float if it is a real number (bools are not), else None; +-inf if huge."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        try:
            return float(value)
        except OverflowError:
            return math.inf if value > 0 else -math.inf
        except (ValueError, TypeError):
            return None
    return None


def _cost(value: object, what: str) -> float:
    """A door cost: a real number in (0, MAX_COST]; bools, text, NaN and inf are refused."""
    number = _real(value)
    if number == math.inf and not isinstance(value, float):  # an int beyond float range
        raise _Problem(f"{what}: cost {_show(value)} is too large (at most {MAX_COST:g})")
    if number is None or not 0 < number < math.inf:
        raise _Problem(f"{what}: cost must be a positive number, got {_show(value)}")
    if number > MAX_COST:
        raise _Problem(f"{what}: cost {number:g} is too large (at most {MAX_COST:g})")
    return number


def _finite(value: object, what: str) -> float:
    number = _real(value)
    if number is None or not math.isfinite(number):
        raise _Problem(f"{what} must be a finite number, got {_show(value)}")
    return number


def _iterable(value: object, what: str, shape: str) -> Iterable[Any]:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Iterable):
        raise _Problem(f"{what} must be a list of {shape}, got {_show(value)}")
    return value


def _doors(edges: object) -> dict[tuple[str, str], tuple[str, str, float]]:
    """Edges keyed by unordered pair; the same door twice is fine only with the same cost."""
    doors: dict[tuple[str, str], tuple[str, str, float]] = {}
    for number, edge in enumerate(_iterable(edges, "edges", "(room, room, cost)"), start=1):
        if not isinstance(edge, (list, tuple)) or len(edge) != 3:
            raise _Problem(f"edge {number}: expected (room, room, cost), got {_show(edge)}")
        a, b, raw = edge
        _check_name(a, "room")
        _check_name(b, "room")
        if a == b:
            raise _Problem(f"edge {a}-{b} joins a room to itself")
        cost = _cost(raw, f"edge {a}-{b}")
        old = doors.setdefault(_pair(a, b), (a, b, cost))[2]
        if old != cost:
            raise _Problem(f"edge {a}-{b} is given twice (costs {old:g} and {cost:g})")
    return doors


def _names(value: object, what: str, outside: str, known: set[str] | None = None) -> list[str]:
    """Declared rooms or listed exits, in order: valid names, never the outside, known if
    `known`."""
    found: dict[str, None] = {}
    for room in _iterable(value, what, "room names"):
        _check_name(room, what.rstrip("s"))
        if room == outside:
            raise _Problem(f"{what}: {room!r} is the outside, not a room")
        if known is not None and room not in known:
            raise _Problem(f"{what}: unknown room {room!r}")
        found[room] = None
    return list(found)


def _per_room(table: object, what: str, allowed: set[str]) -> dict[Any, Any]:
    if not isinstance(table, Mapping):
        raise _Problem(f"{what} must be a table keyed by room, got {_show(table)}")
    for room in table:
        if room not in allowed:
            raise _Problem(f"{what}: unknown room {_show(room)}")
    return dict(table)


def _truth(truth: object, known: set[str], outside: str) -> dict[str, dict[str, float]]:
    """Planted readings: the hazard module's reading names only, within their plausible range."""
    checked: dict[str, dict[str, float]] = {}
    for room, readings in _per_room(truth, "truth", known | {outside}).items():
        if room == outside:
            raise _Problem(f"truth: {room!r} is the outside, not a room")
        what = f"room {room} truth"
        if not isinstance(readings, Mapping):
            raise _Problem(f"{what}: expected a table of readings, got {_show(readings)}")
        checked[room] = {}
        for key, value in readings.items():
            spec = READINGS.get(key) if isinstance(key, str) else None
            if spec is None:
                raise _Problem(f"{what}: unknown reading {_show(key)} "
                               f"(known: {', '.join(READINGS)})")
            number = _finite(value, f"{what}: {key}")
            if not spec.low <= number <= spec.high:
                raise _Problem(f"{what}: {key} must be within {spec.low:g}-{spec.high:g} "
                               f"{spec.unit}, got {number:g}")
            checked[room][key] = number
    return checked


def _coords(coords: object, allowed: set[str]) -> dict[str, tuple[float, float]]:
    checked = {}
    for room, xy in _per_room(coords, "coords", allowed).items():
        if not isinstance(xy, (list, tuple)) or len(xy) != 2:
            raise _Problem(f"coords: room {room}: expected (x, y), got {_show(xy)}")
        checked[room] = (_finite(xy[0], f"coords: room {room}: x"),
                         _finite(xy[1], f"coords: room {room}: y"))
    return checked


def _kinds(kinds: object, allowed: set[str]) -> dict[str, str]:
    checked = _per_room(kinds, "kinds", allowed)
    for room, kind in checked.items():
        if not isinstance(kind, str):
            raise _Problem(f"kinds: room {room}: expected text, got {_show(kind)}")
    return checked


def _unreachable(doors: Mapping[tuple[str, str], Any], known: set[str], outside: str) -> list[str]:
    """Rooms that no walk from the outside reaches, in natural order."""
    linked: dict[str, list[str]] = {}
    for a, b in doors:
        linked.setdefault(a, []).append(b)
        linked.setdefault(b, []).append(a)
    seen, todo = {outside}, [outside]
    while todo:
        for nxt in linked.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return sorted(known - seen, key=natural_key)
