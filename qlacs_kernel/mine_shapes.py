"""The shapes of generated mines: where rooms lie and which doors join them (numpy).

`qlacs_kernel.mine_gen` is the interface (kinds, checks, names, files); this module draws
the layouts and is imported only when a mine is generated, so that `qlacs` and the robots
start without numpy.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any

import numpy as np

# Grid: entries run up the y axis from the portal (y = 0), crosscuts across them.
_ENTRY_GAP = 1.0  # between neighbouring entries
_CROSSCUT_GAP = 1.2  # between neighbouring crosscuts: pillars a little longer than wide
_SURVEY_JITTER = 0.05  # no two pillars are cut exactly alike
_STOPPINGS = 0.1  # share of the doors blocked (stoppings, falls of ground)

# Tunnel: a main drift from the portal, side drifts off it on alternate sides.
_MAIN_SHARE = 0.3  # of the rooms on the main drift
_SIDE_MEAN = 8  # rooms per side drift, on average
_STEP = (0.9, 1.2)  # spacing of rooms along a drift
_WANDER = 0.05  # radians a drift turns per room, standard deviation ...
_TURN = 0.6  # ... but never more than this from where it set out: drifts do not curl back
_SPUR_MIN = 6  # side drifts this long fork into a spur half of the time
_HOLING = 1.2  # drifts passing this close are holed through: the few loops

# Cave: rooms accrete one by one next to an earlier room, never closer than _GAP to any.
_GAP = 0.8
_REACH = (1.0, 1.6)  # distance of a new room from the room it grows from
_PASSAGE = 0.6  # chance a room extends one of the latest few (a passage), else any (a chamber)
_LATEST = 3
_NEIGHBOURS = 3  # doors to the nearest rooms ...
_DOOR_REACH = 1.8  # ... that are at most this far
_DETOUR = 0.6  # a cave door costs up to 60% more than its straight length


@dataclass(frozen=True)
class _Layout:
    """A mine's shape before naming: room positions, doors as index pairs (i < j, sorted) with
    a cost factor each, exit candidates tier by tier, and where the outside is drawn."""

    coords: np.ndarray
    pairs: np.ndarray
    detour: np.ndarray
    tiers: list[np.ndarray]
    outside: tuple[float, float]


def describe(kind: str, code: int, rooms: int, exits: int, seed: int, name: str,
             names: list[str], outside: str) -> dict[str, Any]:
    """The mine of (kind, rooms, seed) in our file form, with `exits` exits: `code` (the
    kind's index) is part of the generator's seed, `names` name the rooms in order."""
    layout = _SHAPES[kind](rooms, np.random.default_rng([seed, code, rooms]))
    return _file_form(name, names, layout, _pick_exits(layout, exits), outside)


def _file_form(name: str, names: list[str], layout: _Layout, exits: list[int],
               outside: str) -> dict[str, Any]:
    """The file form. Costs come from the rounded coordinates, so the file is consistent with
    itself; rooms keep the generation order, which planners use to break ties."""
    xy = np.round(layout.coords, 2) + 0.0  # + 0.0 turns -0.0 into 0.0
    a, b = layout.pairs.T
    length = np.hypot(*(xy[a] - xy[b]).T)
    costs = np.maximum(0.1, np.round(length * layout.detour, 1))
    places = {room: {"x": x, "y": y} for room, (x, y) in zip(names, xy.tolist())}
    out_x, out_y = (round(v, 2) + 0.0 for v in layout.outside)
    return {
        "name": name, "outside": outside, "exits": [names[k] for k in sorted(exits)],
        "rooms": {**places, outside: {"x": out_x, "y": out_y}},
        "edges": [[names[i], names[j], c] for i, j, c in zip(a.tolist(), b.tolist(),
                                                              costs.tolist())],
    }


def _pick_exits(layout: _Layout, count: int) -> list[int]:
    """Farthest-point picks, tier by tier: exits spread out along the portal side (the first
    tier) instead of bunching, and go deeper only when that tier is used up."""
    xy = layout.coords
    gap = np.full(len(xy), np.inf)
    picked: list[int] = []
    for tier in layout.tiers:
        for _ in range(min(count - len(picked), len(tier))):
            room = int(tier[np.argmax(gap[tier])])
            picked.append(room)
            gap = np.minimum(gap, np.hypot(*(xy - xy[room]).T))
            gap[room] = -1.0
    return picked


def _doors(pairs: np.ndarray) -> np.ndarray:
    """Index pairs as (low, high), each once, sorted."""
    if not len(pairs):
        return np.empty((0, 2), dtype=np.int64)
    return np.unique(np.sort(pairs, axis=1), axis=0)


def _near_pairs(xy: np.ndarray, k: int, reach: float) -> np.ndarray:
    """Each room paired with its k nearest rooms no farther than `reach` (ties to the lower
    index). Rooms are bucketed in cells of side `reach` and only the 3 x 3 cells around a room
    are searched, so the time grows with the rooms, not with their square."""
    cell = np.floor(xy / reach).astype(np.int64)
    cell -= cell.min(axis=0) - 1  # a margin of one empty cell all round: no wrapping
    width = int(cell[:, 1].max()) + 2
    key = cell[:, 0] * width + cell[:, 1]
    order = np.argsort(key, kind="stable")
    ranked = key[order]
    found = []
    for step in (dx * width + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)):
        lo = np.searchsorted(ranked, key + step, "left")
        count = np.searchsorted(ranked, key + step, "right") - lo
        offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        found.append(np.column_stack([np.repeat(np.arange(len(xy)), count),
                                      order[np.repeat(lo, count) + offset]]))
    i, j = np.concatenate(found).T
    dist = np.hypot(*(xy[i] - xy[j]).T)
    near = (i != j) & (dist <= reach)
    i, j, dist = i[near], j[near], dist[near]
    by_room = np.lexsort((j, dist, i))
    i, j = i[by_room], j[by_room]
    rank = np.arange(len(i)) - np.searchsorted(i, i, "left")
    return np.column_stack([i[rank < k], j[rank < k]])


# ---- grid: room and pillar -------------------------------------------------------------------


def _grid(rooms: int, rng: np.random.Generator) -> _Layout:
    """Rooms where entries cross crosscuts on a near-square lattice, doors to the four
    neighbours, a few blocked; the portal side is y = 0, the last row may be short."""
    cols = math.ceil(math.sqrt(rooms))
    index = np.arange(rooms)
    row, col = np.divmod(index, cols)
    coords = (np.column_stack([col * _ENTRY_GAP, row * _CROSSCUT_GAP])
              + rng.uniform(-_SURVEY_JITTER, _SURVEY_JITTER, (rooms, 2)))
    along = index[(col + 1 < cols) & (index + 1 < rooms)]
    across = index[index + cols < rooms]
    pairs = np.concatenate([np.column_stack([along, along + 1]),
                            np.column_stack([across, across + cols])])
    doors = _doors(_block(pairs, rooms, _STOPPINGS, rng))
    portal = index[row == 0]
    centre = len(portal) // 2
    tiers = [np.roll(portal, -centre), *(index[row == r] for r in range(1, int(row[-1]) + 1))]
    return _Layout(coords, doors, np.ones(len(doors)), tiers,
                   (centre * _ENTRY_GAP, -_CROSSCUT_GAP))


def _block(pairs: np.ndarray, rooms: int, share: float, rng: np.random.Generator) -> np.ndarray:
    """Drop `share` of the doors at random, but never one of a random spanning tree, so every
    room stays reachable."""
    parent = list(range(rooms))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    spare = []
    for k in rng.permutation(len(pairs)).tolist():
        a, b = (root(v) for v in pairs[k].tolist())
        if a == b:
            spare.append(k)
        else:
            parent[a] = b
    keep = np.ones(len(pairs), dtype=bool)
    keep[spare[:round(share * len(pairs))]] = False
    return pairs[keep]


# ---- tunnel: a main drift with side drifts ---------------------------------------------------


class _Drifts:
    """Drifts laid one after another: each room a step on from the one before it, with a door
    to it. Remembers each room's place, heading and drift, and each drift's last room (its
    face)."""

    def __init__(self, rooms: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.xy = np.empty((rooms, 2))
        self.heading = np.empty(rooms)
        self.drift = np.empty(rooms, dtype=np.int64)
        self.pairs: list[tuple[int, int]] = []
        self.faces: list[int] = []
        self.size = 0

    def lay(self, root: int | None, heading: float, length: int) -> range:
        """`length` rooms along `heading` from the root room (from the portal at 0, 0 if none)."""
        steps = self.rng.uniform(*_STEP, length)
        turns = heading + np.clip(np.cumsum(self.rng.normal(0.0, _WANDER, length)),
                                  -_TURN, _TURN)
        start = np.zeros(2) if root is None else self.xy[root]
        made = range(self.size, self.size + length)
        self.xy[made.start:made.stop] = start + np.cumsum(
            np.column_stack([steps * np.cos(turns), steps * np.sin(turns)]), axis=0)
        self.heading[made.start:made.stop] = turns
        self.drift[made.start:made.stop] = len(self.faces)
        self.pairs += [(k - 1, k) for k in made[1:]]
        if root is not None:
            self.pairs.append((root, made[0]))
        self.faces.append(made[-1])
        self.size += length
        return made


def _tunnel(rooms: int, rng: np.random.Generator) -> _Layout:
    """A long main drift east from the portal with side drifts off it, alternately north and
    south, some forking into a spur; a tree, except where two drifts pass close enough to be
    holed through."""
    main = rooms if rooms <= 3 else max(3, round(rooms * _MAIN_SHARE))
    drifts = _Drifts(rooms, rng)
    trunk = drifts.lay(None, 0.0, main)
    _side_drifts(drifts, trunk, rooms - main, rng)
    pairs = np.array(drifts.pairs, dtype=np.int64).reshape(-1, 2)
    doors = _doors(np.concatenate([pairs, _holings(drifts.xy, drifts.drift, pairs)]))
    ends = np.unique([trunk[0], trunk[-1]])
    faces = np.setdiff1d(drifts.faces, ends)
    rest = np.setdiff1d(np.arange(rooms), np.concatenate([ends, faces]))
    return _Layout(drifts.xy, doors, np.ones(len(doors)), [ends, faces, rest], (0.0, 0.0))


def _side_drifts(drifts: _Drifts, trunk: range, side: int, rng: np.random.Generator) -> None:
    """`side` rooms in side drifts of random lengths (`_SIDE_MEAN` on average), evenly along the
    main drift `trunk` and alternately to the north and the south."""
    count = math.ceil(side / _SIDE_MEAN)
    if not count:
        return
    lengths = 1 + rng.multinomial(side - count, rng.dirichlet(np.ones(count)))
    roots = np.linspace(trunk[1], trunk[-1], count).round().astype(int)
    for k, (root, length) in enumerate(zip(roots.tolist(), lengths.tolist())):
        north = math.pi / 2 if k % 2 == 0 else -math.pi / 2
        _side_drift(drifts, root, drifts.heading[root] + north, length, rng)


def _side_drift(drifts: _Drifts, root: int, heading: float, length: int,
                rng: np.random.Generator) -> None:
    """A side drift from `root`; a long one forks into a spur at 45 degrees half of the time."""
    spur = length // 3 if length >= _SPUR_MIN and rng.random() < 0.5 else 0
    made = drifts.lay(root, heading + rng.normal(0.0, 0.15), length - spur)
    if spur:
        fork = made[int(rng.integers(1, len(made)))]
        turn = math.pi / 4 if rng.random() < 0.5 else -math.pi / 4
        drifts.lay(fork, drifts.heading[fork] + turn, spur)


def _holings(xy: np.ndarray, drift: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Doors between rooms of different drifts that pass within `_HOLING`, except next to a
    junction, where drifts always meet and a door would only cut its corner."""
    cross = pairs[drift[pairs[:, 0]] != drift[pairs[:, 1]]]
    junction = np.zeros(len(xy), dtype=bool)
    junction[cross.ravel()] = True
    for _ in range(2):  # and the rooms up to two doors from one
        junction[pairs[junction[pairs].any(axis=1)].ravel()] = True
    near = _near_pairs(xy, 4, _HOLING)
    a, b = near.T
    apart = drift[a] != drift[b]
    return near[apart & ~junction[a] & ~junction[b]]


# ---- cave: irregular chambers and passages ---------------------------------------------------


def _cave(rooms: int, rng: np.random.Generator) -> _Layout:
    """Rooms grown one at a time beside an earlier one (winding passages, and chambers where
    growth fills in), never closer than `_GAP`: random but evenly spaced, like a Poisson disc.
    Doors join near neighbours; each room's door to the room it grew from keeps it connected.
    The main entrance is the westernmost room."""
    places, grew_from = _accrete(rooms, random.Random(int(rng.integers(2**63))))
    xy = np.array(places)
    tree = np.column_stack([np.array(grew_from[1:], dtype=np.int64), np.arange(1, rooms)])
    doors = _doors(np.concatenate([tree, _near_pairs(xy, _NEIGHBOURS, _DOOR_REACH)]))
    west = int(np.argmin(xy[:, 0]))
    order = np.concatenate([[west], np.delete(np.arange(rooms), west)])
    return _Layout(xy, doors, 1 + rng.uniform(0.0, _DETOUR, len(doors)), [order],
                   (float(xy[west, 0]) - 1.0, float(xy[west, 1])))


def _accrete(rooms: int, rnd: random.Random) -> tuple[list[tuple[float, float]], list[int]]:
    """Room places and the room each grew from. One room at a time, so plain floats and a
    `random.Random` (drawn from the mine's generator) beat numpy here; `cells`, a grid of
    `_GAP` squares, finds the rooms that might be too close without looking at all."""
    places = [(0.0, 0.0)]
    grew_from = [0]
    cells: dict[tuple[int, int], list[int]] = {(0, 0): [0]}
    while len(places) < rooms:
        count = len(places)
        if rnd.random() < _PASSAGE:
            parent = count - 1 - rnd.randrange(min(count, _LATEST))
        else:
            parent = rnd.randrange(count)
        angle, reach = rnd.uniform(0.0, 2 * math.pi), rnd.uniform(*_REACH)
        x = places[parent][0] + reach * math.cos(angle)
        y = places[parent][1] + reach * math.sin(angle)
        cx, cy = math.floor(x / _GAP), math.floor(y / _GAP)
        nearby = (k for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                  for k in cells.get((cx + dx, cy + dy), ()))
        if all(math.dist((x, y), places[k]) >= _GAP for k in nearby):
            cells.setdefault((cx, cy), []).append(count)
            places.append((x, y))
            grew_from.append(parent)
    return places, grew_from


_SHAPES = {"grid": _grid, "tunnel": _tunnel, "cave": _cave}
