"""Generated mines: room-and-pillar grids, long branching tunnels and caves, in our mine format.

Benchmarks time the planners against mine size (10 to 2,000 rooms) and tests need mines of any
size, so a mine is made from (kind, rooms, exits, seed) alone and the same arguments always give
the same file, byte for byte (on the same numpy). Every room has coordinates, and every door
costs its length rounded to 0.1 (caves more: crawls and climbs). Lengths are in pillar spacings,
so a door costs about 1, like the paper's obstacle counts and the default exit door (cost 1).

`generate` returns the description as a file holds it; `generate_mine` builds it with
`build_mine`, so a generated mine is validated exactly like a file. Room names are a kind letter
and a zero-padded number (``g0001``, ``t0001``, ``c0001``): valid key chunks, sorted the same
by text and by natural order, and never mistaken for robot ids (``R1``).
"""

from __future__ import annotations

import heapq
import json
import math
import numbers
import os
from pathlib import Path
from typing import Any

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.files import write_json
from qlacs_kernel.mine import Mine, build_mine

KINDS = ("grid", "tunnel", "cave")
#: The all-pairs tables every planner needs take 16 bytes per pair: 1.6 GB at this size.
MAX_ROOMS = 10_000
OUTSIDE = "H"
#: File kinds `write_mine` writes (and `load_mine` reads back).
SUFFIXES = (".json", ".toml")

_PREFIX = {"grid": "g", "tunnel": "t", "cave": "c"}


def generate(kind: str, rooms: int, exits: int, seed: int) -> dict[str, Any]:
    """A mine description in our file format (what `json.dumps` writes and `load_mine` reads).

    The shape depends on (kind, rooms, seed) only; `exits` picks which rooms get a door to the
    outside, so mines that differ only in exits are the same mine otherwise. Raises
    `ConfigError` for an unknown kind or a count out of range.
    """
    from qlacs_kernel import mine_shapes  # numpy: only when a mine is generated

    _check(kind, rooms, exits, seed)
    rooms, exits, seed = int(rooms), int(exits), int(seed)  # numpy integers too
    return mine_shapes.describe(kind, KINDS.index(kind), rooms, exits, seed,
                                f"{kind} mine (rooms={rooms}, exits={exits}, seed={seed})",
                                _names(kind, rooms), OUTSIDE)


def generate_mine(kind: str, rooms: int, exits: int, seed: int) -> Mine:
    """The generated mine, built and validated by `build_mine` like any file."""
    data = generate(kind, rooms, exits, seed)
    places = data["rooms"]
    return build_mine(
        name=data["name"], source=f"builtin:generated {kind} rooms={rooms} exits={exits} "
        f"seed={seed}", outside=data["outside"], exits=data["exits"], edges=data["edges"],
        rooms=[r for r in places if r != data["outside"]],
        coords={r: (p["x"], p["y"]) for r, p in places.items()},
    )


def write_mine(path: Path, data: dict[str, Any]) -> None:
    """Write a generated mine atomically as JSON or TOML, chosen by the file's extension.

    A missing directory is an error rather than created: a typo in --out should not leave a
    stray directory tree behind.
    """
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ConfigError(f"cannot write {path}: give a .json or .toml file name")
    if not path.parent.is_dir():
        raise ConfigError(f"cannot write {path}: no such directory {path.parent}")
    if path.is_dir():
        raise ConfigError(f"cannot write {path}: is a directory")
    try:
        if suffix == ".json":
            write_json(path, data)
        else:
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            tmp.write_text(to_toml(data))
            os.replace(tmp, path)
    except OSError as err:
        raise ConfigError(f"cannot write {path}: {err.strerror or err}") from None


def to_toml(data: dict[str, Any]) -> str:
    """The TOML spelling of a generated mine (Python ships a TOML reader but no writer).

    Enough for what `generate` makes: ASCII names and finite floats, whose JSON spelling is
    also valid TOML; one inline table per room keeps 2,000 rooms at 2,000 lines.
    """
    lines = [f"{key} = {json.dumps(data[key])}" for key in ("name", "outside", "exits")]
    lines += ["edges = [", *(f"    {json.dumps(edge)}," for edge in data["edges"]), "]", "",
              "[rooms]"]
    lines += [f"{json.dumps(room)} = {{ x = {json.dumps(p['x'])}, y = {json.dumps(p['y'])} }}"
              for room, p in data["rooms"].items()]
    return "\n".join(lines) + "\n"


def farthest_room(mine: Mine) -> tuple[str, float]:
    """The room farthest from the outside and its cost, as `qlacs mine check` reports it.

    One Dijkstra from the outside: `Mine.closure()` would compute all pairs (seconds at 2,000
    rooms) to answer the same. Ties go to the room listed first, as in `mine check`.
    """
    dist = {mine.outside: 0.0}
    heap = [(0.0, mine.outside)]
    done: set[str] = set()
    while heap:
        d, node = heapq.heappop(heap)
        if node in done:
            continue
        done.add(node)
        for nxt, cost in mine.neighbours(node):
            if d + cost < dist.get(nxt, math.inf):
                dist[nxt] = d + cost
                heapq.heappush(heap, (d + cost, nxt))
    far = max(mine.rooms, key=dist.__getitem__)
    return far, dist[far]


# ---- checks and names ----------------------------------------------------------


def _check(kind: object, rooms: object, exits: object, seed: object) -> None:
    if kind not in KINDS:
        raise ConfigError(f"unknown mine kind {kind!r} (use {', '.join(KINDS)})")
    if not _whole(rooms) or not 1 <= rooms <= MAX_ROOMS:
        raise ConfigError(f"number of rooms must be 1 to {MAX_ROOMS}, got {rooms!r}")
    if not _whole(exits) or not 1 <= exits <= rooms:
        raise ConfigError(f"number of exits must be 1 to {rooms} (the number of rooms), "
                          f"got {exits!r}")
    if not _whole(seed) or seed < 0:
        raise ConfigError(f"seed must be a whole number, 0 or more, got {seed!r}")


def _whole(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _names(kind: str, rooms: int) -> list[str]:
    width = max(4, len(str(rooms)))
    return [f"{_PREFIX[kind]}{k:0{width}d}" for k in range(1, rooms + 1)]
