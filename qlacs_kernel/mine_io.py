"""Loading mines: the built-in paper mine and JSON, TOML and Graphviz (DARPA SubT) files.

Each loader only turns its format into the arguments of `build_mine`, which owns validation,
so a mine means the same thing whatever file it came from. Every problem is a `MineError`
naming the file as the user typed it (`mine file maps/x.toml: ...`). The format is described in
docs/mine-format.md.
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from qlacs_kernel.errors import MineError
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine, build_mine

#: Built-in mines by name (matched case-insensitively), with a one-line description.
BUILTIN_MINES: dict[str, str] = {
    "2ee": "the paper's two-entrance mine (Table 4): rooms A-G, exits F and C, outside H",
}

#: Largest mine file accepted; the biggest SubT map is 30 kB.
MAX_FILE_BYTES = 16 * 1024 * 1024

_2EE_EDGES = (
    ("F", "G", 1), ("F", "E", 1), ("F", "D", 1), ("F", "H", 1), ("G", "E", 2), ("G", "C", 1),
    ("E", "D", 2), ("E", "B", 2), ("D", "A", 2), ("A", "B", 2), ("B", "C", 1), ("C", "H", 1),
)
# The layout of the paper's Figures 4 and 6 (x to the right, y upwards), for plots.
_2EE_COORDS = {
    "F": (0.0, 2.0), "G": (2.0, 2.0), "E": (1.0, 1.0), "D": (0.0, 1.0),
    "A": (0.0, 0.0), "B": (1.0, 0.0), "C": (2.0, 0.0), "H": (3.0, 1.0),
}

_TOP_KEYS = ("name", "outside", "exit_cost", "exits", "edges", "rooms")
_ROOM_KEYS = ("x", "y", "kind", "truth")


class _Bad(Exception):
    """One problem with a file; `load_mine` adds the file's name."""


def load_mine(spec: str | os.PathLike[str], *, skip_unreachable: bool = False) -> Mine:
    """Load a built-in mine by name ("2ee") or a mine file (.json, .toml, .dot or .gv).

    With `skip_unreachable`, rooms no walk from the outside reaches are dropped (and listed in
    `Mine.unreachable`) instead of being an error.
    """
    text = os.fspath(spec)
    if text.strip().casefold() in BUILTIN_MINES:
        return _paper_2ee(skip_unreachable)  # the only built-in so far
    try:
        parse, body = _read(Path(text))
        return parse(body, text, skip_unreachable)
    except _Bad as problem:
        raise MineError(f"file {text}", str(problem)) from None


def _paper_2ee(skip_unreachable: bool) -> Mine:
    """The paper's 2EE mine, hardcoded so that nothing outside the package is read."""
    return build_mine(
        name="paper 2EE (Table 4)", source="builtin:2ee", edges=_2EE_EDGES, exits=("F", "C"),
        rooms=("F", "G", "E", "D", "A", "B", "C"),  # Table 4's order
        coords=_2EE_COORDS, skip_unreachable=skip_unreachable,
    )


def _read(path: Path) -> tuple[Callable[[str, str, bool], Mine], str]:
    """The parser for the file's extension and its text, or the reason it cannot be read."""
    try:
        exists, is_dir, is_file = path.exists(), path.is_dir(), path.is_file()
    except (OSError, ValueError) as err:  # a path with a NUL byte, a denied directory
        raise _Bad(f"cannot be read: {getattr(err, 'strerror', None) or err}") from None
    if not exists:
        raise _Bad("no such file")
    if is_dir:
        raise _Bad("is a directory")
    if not is_file:  # a FIFO or a device would block or never end
        raise _Bad("is not a regular file")
    suffix = path.suffix.lower()
    parse = _PARSERS.get(suffix)
    if parse is None:
        shown = f"unknown format {suffix!r}" if suffix else "has no extension"
        raise _Bad(f"{shown} (use .json, .toml or .dot)")
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise _Bad(f"is too large (over {MAX_FILE_BYTES // 1024 // 1024} MiB)")
        raw = path.read_bytes()
    except OSError as err:
        raise _Bad(f"cannot be read: {err.strerror or err}") from None
    try:
        body = raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        bad = f"byte 0x{raw[err.start]:02x} at offset {err.start}"
        raise _Bad(f"is not UTF-8 text ({bad})") from None
    if not body.strip():
        raise _Bad("is empty")
    return parse, body


# ---- JSON and TOML: one schema ------------------------------------------------------------


def _parse_json(body: str, source: str, skip: bool) -> Mine:
    try:
        data = json.loads(body, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as err:
        raise _Bad(f"invalid JSON at line {err.lineno}, column {err.colno}: {err.msg}") from None
    except (ValueError, RecursionError) as err:  # e.g. an integer of 5,000 digits
        raise _Bad(f"invalid JSON: {err or 'nested too deeply'}") from None
    return _from_table(data, source, skip)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """JSON keeps the last of two equal keys; a typo'd copy must not silently win."""
    table: dict[str, Any] = {}
    for key, value in pairs:
        if key in table:
            raise _Bad(f"invalid JSON: key {key!r} is given twice")
        table[key] = value
    return table


def _parse_toml(body: str, source: str, skip: bool) -> Mine:
    try:
        data = tomllib.loads(body)
    except (ValueError, RecursionError) as err:  # TOMLDecodeError is a ValueError
        raise _Bad(f"invalid TOML: {err or 'nested too deeply'}") from None
    return _from_table(data, source, skip)


def _from_table(data: object, source: str, skip: bool) -> Mine:
    """The shared JSON/TOML schema -> `build_mine`; unknown keys are errors, not ignored."""
    if not isinstance(data, dict):
        raise _Bad(f"expected a table of mine fields at the top, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise _Bad(f"unknown key {', '.join(map(repr, unknown))} (known: {', '.join(_TOP_KEYS)})")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise _Bad(f"'name' must be text, got {_show(name)}")
    outside = data.get("outside", "H")
    if not isinstance(outside, str):
        raise _Bad(f"'outside' must be a room name (text), got {_show(outside)}")
    exits = data.get("exits", [])
    if not isinstance(exits, list):
        raise _Bad(f"'exits' must be a list of room names, got {_show(exits)}")
    rooms, truth, coords, kinds = _rooms(data.get("rooms", {}), outside)
    return build_mine(
        name=name, source=source, edges=_edges(data.get("edges", [])), exits=exits,
        outside=outside, rooms=rooms, truth=truth, coords=coords, kinds=kinds,
        exit_cost=data.get("exit_cost", 1.0), skip_unreachable=skip,
    )


def _edges(edges: object) -> list[tuple[Any, Any, Any]]:
    """Edges as [room, room, cost] lists or {from, to, cost} tables; values checked later."""
    if not isinstance(edges, list):
        raise _Bad(f"'edges' must be a list of [room, room, cost], got {_show(edges)}")
    out = []
    for number, edge in enumerate(edges, start=1):
        if isinstance(edge, dict):
            if set(edge) != {"from", "to", "cost"}:
                raise _Bad(f"edge {number}: expected keys from, to, cost, got {_show(edge)}")
            edge = [edge["from"], edge["to"], edge["cost"]]
        if not isinstance(edge, list) or len(edge) != 3:
            raise _Bad(f"edge {number}: expected [room, room, cost], got {_show(edge)}")
        out.append(tuple(edge))
    return out


def _rooms(rooms: object, outside: str) -> tuple[list[str], dict, dict, dict]:
    """Per-room tables: declare the room, and carry its x, y, kind and planted truth."""
    if isinstance(rooms, list):
        return list(rooms), {}, {}, {}
    if not isinstance(rooms, dict):
        raise _Bad(f"'rooms' must be a table of room tables, got {_show(rooms)}")
    declared, truth, coords, kinds = [], {}, {}, {}
    for room, info in rooms.items():
        if not isinstance(info, dict):
            raise _Bad(f"room {room!r}: expected a table of {', '.join(_ROOM_KEYS)}, "
                       f"got {_show(info)}")
        unknown = sorted(set(info) - set(_ROOM_KEYS))
        if unknown:
            raise _Bad(f"room {room!r}: unknown key {', '.join(map(repr, unknown))} "
                       f"(known: {', '.join(_ROOM_KEYS)})")
        if ("x" in info) != ("y" in info):
            raise _Bad(f"room {room!r}: give both x and y, or neither")
        if room != outside:
            declared.append(room)
        if "x" in info:
            coords[room] = (info["x"], info["y"])
        if "kind" in info:
            kinds[room] = info["kind"]
        if "truth" in info:
            truth[room] = info["truth"]
    return declared, truth, coords, kinds


def _show(value: object) -> str:
    text = json.dumps(value, default=repr) if isinstance(value, (list, dict)) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ---- Graphviz (DARPA SubT) ----------------------------------------------------------------

_TOKEN = re.compile(
    r"""(?P<space>[ \t\r\f\v]+) | (?P<newline>\n) | (?P<comment>/\*.*?\*/ | //[^\n]* | ^\#[^\n]*)
    | (?P<string>"(?:[^"\\]|\\.)*") | (?P<id>-?(?:\.\d+|\d+(?:\.\d*)?) | [^\W\d]\w*)
    | (?P<op>--|->|[{}\[\];,=:+])""",
    re.VERBOSE | re.DOTALL | re.MULTILINE,
)
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def _tokens(body: str) -> list[tuple[str, str, int]]:
    """(kind, text, line) for every DOT token; comments are dropped but keep line counts."""
    out, line, at = [], 1, 0
    while at < len(body):
        match = _TOKEN.match(body, at)
        if match is None:
            shown = body[at:at + 12].split("\n")[0]
            raise _Bad(f"line {line}: cannot read {shown!r} (unclosed comment or string?)")
        kind, text = match.lastgroup or "", match.group()
        if kind in ("id", "string", "op"):
            out.append((kind, text, line))
        line += text.count("\n")
        at = match.end()
    return out


class _Dot:
    """A recursive-descent reader for the `graph { ... }` subset that mine maps use."""

    def __init__(self, body: str) -> None:
        self.toks = _tokens(body)
        self.at = 0
        self.labels: dict[str, str] = {}
        self.seen: list[str] = []
        self.edges: list[tuple[str, str, float]] = []

    def peek(self) -> tuple[str, str, int]:
        last = self.toks[-1][2] if self.toks else 1
        return self.toks[self.at] if self.at < len(self.toks) else ("end", "", last)

    def take(self) -> tuple[str, str, int]:
        tok = self.peek()
        self.at += 1
        return tok

    def expect(self, text: str) -> None:
        kind, got, line = self.take()
        if got != text:
            raise _Bad(f"line {line}: expected {text!r}, got {got or 'the end of the file'!r}")

    def ident(self) -> str:
        kind, text, line = self.take()
        if kind == "string":
            return text[1:-1].replace('\\"', '"')
        if kind != "id":
            raise _Bad(f"line {line}: expected a name, got {text or 'the end of the file'!r}")
        return text

    def parse(self) -> None:
        kind, text, line = self.take()
        if text.lower() == "strict":
            kind, text, line = self.take()
        if text.lower() == "digraph":
            raise _Bad("is a directed graph (digraph); a mine map is an undirected 'graph { }'")
        if text.lower() != "graph":
            raise _Bad(f"is not a Graphviz 'graph {{ ... }}' file (line {line}: {text!r})")
        if self.peek()[1] != "{":
            self.ident()
        self.expect("{")
        while self.peek()[1] != "}":
            if self.peek()[0] == "end":
                raise _Bad(f"line {self.peek()[2]}: missing the closing '}}'")
            self.statement()
        self.take()
        if self.peek()[0] != "end":
            raise _Bad(f"line {self.peek()[2]}: unexpected {self.peek()[1]!r} after the graph")

    def statement(self) -> None:
        kind, text, line = self.peek()
        if text in (";", ","):
            self.take()
            return
        if text == "{" or text.lower() == "subgraph":
            raise _Bad(f"line {line}: subgraphs are not supported")
        if kind == "id" and text.lower() in ("graph", "node", "edge"):
            self.take()
            defaults = self.attributes()
            if text.lower() == "edge" and "label" in defaults:
                raise _Bad(f"line {line}: default edge labels are not supported; label each edge")
            return
        first = self.ident()
        if self.peek()[1] == "=":  # a graph attribute such as rankdir=LR
            self.take()
            self.ident()
            return
        chain = [first]
        while self.peek()[1] in ("--", "->"):
            if self.take()[1] == "->":
                raise _Bad(f"line {line}: '->' in an undirected graph (use '--')")
            chain.append(self.ident())
        attrs = self.attributes()
        self.seen.extend(chain)
        if len(chain) == 1:
            if "label" in attrs:
                self.labels[first] = attrs["label"]
            return
        cost = _dot_cost(attrs.get("label"), line, f"{chain[0]}-{chain[1]}")
        self.edges.extend((a, b, cost) for a, b in zip(chain, chain[1:]))

    def attributes(self) -> dict[str, str]:
        attrs: dict[str, str] = {}
        while self.peek()[1] == "[":
            self.take()
            while self.peek()[1] != "]":
                if self.peek()[1] in (";", ","):
                    self.take()
                    continue
                key = self.ident()
                self.expect("=")
                attrs[key] = self.ident()
            self.take()
        return attrs


def _dot_cost(label: str | None, line: int, edge: str) -> float:
    if label is None:
        raise _Bad(f"line {line}: edge {edge} has no label=COST")
    if not _NUMBER.fullmatch(label.strip()) or not 0 < float(label) < float("inf"):
        raise _Bad(f"line {line}: edge {edge}: cost must be a positive number, got {label!r}")
    return float(label)


def _tile_type(label: str) -> str:
    parts = label.split("::")
    return parts[1].strip() if len(parts) >= 2 else label.strip()


def _base_station(labels: Mapping[str, str]) -> str:
    """The staging area: type `base_station`, else a label saying BaseStation or Staging."""
    exact = [v for v, label in labels.items() if _tile_type(label).casefold() == "base_station"]
    loose = [
        v for v, label in labels.items()
        if "basestation" in label.casefold().replace("_", "") or "staging" in label.casefold()
    ]
    for found in (exact, loose):
        if len(found) > 1:
            raise _Bad(f"several base stations: vertices {', '.join(found)}")
        if found:
            return found[0]
    raise _Bad("no base station: no vertex labelled 'ID::base_station::NAME' (the outside)")


def _parse_dot(body: str, source: str, skip: bool) -> Mine:
    """A SubT graph: the base station becomes the outside H, every other vertex a room."""
    dot = _Dot(body)
    dot.parse()
    base = _base_station(dot.labels)
    rooms = (set(dot.seen) | set(dot.labels)) - {base}
    outside = next(n for n in ("H", *(f"H{k}" for k in range(len(rooms) + 1))) if n not in rooms)

    def rename(vertex: str) -> str:
        return outside if vertex == base else vertex

    return build_mine(
        name=Path(source).stem, source=source, outside=outside,
        edges=[(rename(a), rename(b), cost) for a, b, cost in dot.edges],
        rooms=sorted(rooms, key=natural_key),
        kinds={rename(v): _tile_type(label) for v, label in dot.labels.items()},
        skip_unreachable=skip,
    )


_PARSERS: dict[str, Callable[[str, str, bool], Mine]] = {
    ".json": _parse_json, ".toml": _parse_toml, ".dot": _parse_dot, ".gv": _parse_dot,
}
