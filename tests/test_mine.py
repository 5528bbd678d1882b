"""Tests of the mine map, its shortest-path closure and the mine loaders."""

from __future__ import annotations

import json
import math
import pickle
import random
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qlacs_kernel.errors import MineError
from qlacs_kernel.mine import NAME_RULE, Mine, build_mine, natural_key, validate_name
from qlacs_kernel.mine_io import BUILTIN_MINES, load_mine

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(__file__).resolve().parents[2] / "shared"
SUBT = SHARED / "maps" / "subt"
GROUND_TRUTH = SHARED / "data" / "2ee_ground_truth.json"
NEEDS_SKIP = {"cave_circuit_practice_03.dot": "72", "tunnel_circuit_practice_03.dot": "178"}

needs_shared = pytest.mark.skipif(
    not SUBT.is_dir() or not GROUND_TRUTH.is_file(),
    reason=f"the shared data directory {SHARED} (SubT maps, 2EE ground truth) is not present",
)


def _subt_files() -> list[Path]:
    return sorted(SUBT.glob("*.dot")) if SUBT.is_dir() else []


def _doc_examples() -> dict[str, str]:
    """The example files embedded in docs/mine-format.md, so the documentation cannot rot."""
    text = (REPO / "docs" / "mine-format.md").read_text(encoding="utf-8")
    return dict(re.findall(r"<!-- example: (\S+) -->\n```\w+\n(.*?)```", text, re.S))


def _assert_walk(mine: Mine, a: str, b: str) -> None:
    """path(a, b) is a real walk over doors whose cost is the closure's distance."""
    closure = mine.closure()
    walk = closure.path(a, b)
    assert walk[0] == a and walk[-1] == b
    door = {frozenset((x, y)): c for x, y, c in mine.edges}
    total = sum(door[frozenset(step)] for step in zip(walk, walk[1:]))
    assert total == pytest.approx(closure.cost(a, b), rel=1e-12)
    assert len(set(walk)) == len(walk)


# ---- the built-in paper mine ---------------------------------------------------------------


def test_builtin_2ee_shape() -> None:
    mine = load_mine("2EE")
    assert "2ee" in BUILTIN_MINES
    assert mine.name == "paper 2EE (Table 4)" and mine.source == "builtin:2ee"
    assert mine.rooms == tuple("FGEDABC")  # Table 4's order: it breaks planners' ties
    assert mine.exits == ("F", "C") and mine.outside == "H"
    assert len(mine.edges) == 12 and mine.unreachable == ()
    assert set(mine.coords) == set("ABCDEFGH")
    assert mine.coords["F"][1] > mine.coords["A"][1]  # F upper, A lower
    assert mine.coords["H"][0] > max(x for x, _ in mine.coords.values() if x != mine.coords["H"][0])


@needs_shared
def test_2ee_edges_and_distances_match_ground_truth() -> None:
    truth = json.loads(GROUND_TRUTH.read_text())
    mine = load_mine("2ee")
    assert {frozenset(e[:2]): e[2] for e in mine.edges} == {
        frozenset(e[:2]): e[2] for e in truth["edges"]
    }
    closure = mine.closure()
    order = truth["shortest_path_order"]
    got = [[closure.cost(a, b) for b in order] for a in order]
    assert got == truth["shortest_path"]
    assert tuple(closure.nodes) == (*mine.rooms, "H")


def test_2ee_paths_are_shortest_walks_and_ties_pick_lower_index() -> None:
    mine = load_mine("2ee")
    nodes = mine.closure().nodes
    for a in nodes:
        for b in nodes:
            _assert_walk(mine, a, b)
    # F to C costs 2 through G and through H: G has the lower index.
    assert mine.closure().path("F", "C") == ["F", "G", "C"]
    # G to E costs 2 by their own door and through F: the direct door wins (fewest doors).
    assert mine.closure().path("G", "E") == ["G", "E"]
    assert mine.closure().path("E", "D") == ["E", "D"]
    assert mine.closure().path("A", "A") == ["A"]


def test_closure_matrix_properties_and_cache() -> None:
    mine = load_mine("2ee")
    closure = mine.closure()
    assert mine.closure() is closure
    n = len(closure.nodes)
    assert closure.dist.shape == (n, n) and closure.dist.dtype == np.float64
    assert np.array_equal(closure.dist, closure.dist.T)
    assert np.all(np.diag(closure.dist) == 0)
    assert np.array_equal(np.diag(closure.next_hop), np.arange(n))
    assert [closure.index[node] for node in closure.nodes] == list(range(n))
    with pytest.raises(ValueError):
        closure.dist[0, 1] = 5.0
    with pytest.raises(KeyError):
        closure.cost("A", "Z")


def test_neighbours_sorted_with_outside_last() -> None:
    mine = load_mine("2ee")
    # Neighbours come in room order (declared order; Table 4's for 2EE), the outside last.
    assert mine.neighbours("F") == [("G", 1.0), ("E", 1.0), ("D", 1.0), ("H", 1.0)]
    assert mine.neighbours("H") == [("F", 1.0), ("C", 1.0)]
    with pytest.raises(KeyError):
        mine.neighbours("Z")


def test_mine_is_frozen_hashable_and_picklable() -> None:
    mine = load_mine("2ee")
    with pytest.raises(AttributeError):
        mine.name = "x"  # type: ignore[misc]
    with pytest.raises(TypeError):
        mine.coords["A"] = (9.0, 9.0)  # type: ignore[index]
    again = pickle.loads(pickle.dumps(mine))
    assert again == mine and hash(again) == hash(mine)
    assert again.closure().path("A", "H") == mine.closure().path("A", "H")


# ---- build_mine ------------------------------------------------------------------------


def test_declared_order_and_duplicate_doors() -> None:
    # Rooms keep the order of first appearance: the rooms list, then the edges.
    mine = build_mine(
        name="n", source="x.json",
        edges=[("10", "2", 1), ("2", "1", 1), ("1", "H", 1), ("1", "2", 1)],
    )
    assert mine.rooms == ("10", "2", "1")
    assert mine.edges == (("10", "2", 1.0), ("2", "1", 1.0), ("1", "H", 1.0))
    listed = build_mine(name="n", source="x.json", rooms=["1", "2", "10"],
                        edges=[("10", "2", 1), ("2", "1", 1), ("1", "H", 1)])
    assert listed.rooms == ("1", "2", "10")
    assert sorted(["b", "A", "a10", "a9"], key=natural_key) == ["A", "a9", "a10", "b"]


def test_exits_make_doors_with_exit_cost_unless_present() -> None:
    mine = build_mine(name="n", source="x.json", edges=[("A", "B", 1), ("B", "H", 5)],
                      exits=["A", "B"], exit_cost=3)
    assert mine.exits == ("A", "B")
    assert ("A", "H", 3.0) in mine.edges and ("B", "H", 5.0) in mine.edges


@pytest.mark.parametrize("name, ok", [
    ("A", True), ("211", True), ("tile-4.b", True), ("x" * 64, True), ("Ω", True),
    ("", False), ("a b", False), ("x" * 65, False), ("a*", False), ("$x", False), ("a?", False),
    ("a#b", False), ("a/b", False), ("a\\b", False), ('a"b', False), ("@a", False),
    ("_a", False), ("a\tb", False), ("a\x00", False), (3, False),
])
def test_validate_name(name: object, ok: bool) -> None:
    problem = validate_name(name, "room")
    assert (problem is None) == ok
    if not ok:
        assert problem.startswith("room ")
        assert isinstance(name, int) or NAME_RULE in problem


def test_skip_unreachable_drops_rooms_and_their_data() -> None:
    args = dict(name="n", source="x.toml", edges=[("A", "H", 1), ("B", "C", 1)],
                rooms=["D"], truth={"B": {"ch4": 1.0}}, coords={"C": (0, 0), "A": (1, 2)})
    with pytest.raises(MineError, match=r"not reachable from the outside: B, C, D \(use --skip"):
        build_mine(**args)
    mine = build_mine(**args, skip_unreachable=True)
    assert mine.rooms == ("A",) and mine.unreachable == ("B", "C", "D")
    assert mine.edges == (("A", "H", 1.0),)
    assert dict(mine.truth) == {} and dict(mine.coords) == {"A": (1.0, 2.0)}


def test_builtin_source_is_named_without_file() -> None:
    with pytest.raises(MineError) as err:
        build_mine(name="n", source="builtin:2ee", edges=[])
    assert str(err.value) == "mine 2ee: has no edges"


# ---- loading files -------------------------------------------------------------------------

_OK_EDGES = '["G", "H", 1]'
MALFORMED = [
    ('{"edges": [["F", "G", "abc"], %s]}' % _OK_EDGES, ".json",
     "edge F-G: cost must be a positive number, got 'abc'"),
    ('{"edges": [["F", "G", NaN], %s]}' % _OK_EDGES, ".json", "cost must be a positive number"),
    ('{"edges": [["F", "G", Infinity], %s]}' % _OK_EDGES, ".json", "positive number, got inf"),
    ('{"edges": [["F", "G", 0], %s]}' % _OK_EDGES, ".json", "positive number, got 0"),
    ('{"edges": [["F", "G", -2], %s]}' % _OK_EDGES, ".json", "positive number, got -2"),
    ('{"edges": [["F", "G", true], %s]}' % _OK_EDGES, ".json", "positive number, got True"),
    ('{"edges": [["F", "F", 1], %s]}' % _OK_EDGES, ".json", "edge F-F joins a room to itself"),
    ('{"edges": [["F", "G", 1], ["G", "F", 2], %s]}' % _OK_EDGES, ".json",
     "edge G-F is given twice (costs 1 and 2)"),
    ('{"edges": [["F", "G", 1]]}', ".json", "no exit: no room is joined to the outside 'H'"),
    ('{"edges": [["F", "G", 1]], "exits": ["Z"]}', ".json", "exits: unknown room 'Z'"),
    ('{"edges": [["a b", "G", 1], %s]}' % _OK_EDGES, ".json", f"room 'a b': {NAME_RULE}"),
    ('{"edges": [[1, "G", 1], %s]}' % _OK_EDGES, ".json", "room 1: names must be strings"),
    ('{"edges": [%s], "rooms": {"Z": {}}}' % _OK_EDGES, ".json",
     "rooms not reachable from the outside: Z (use --skip-unreachable to leave them out)"),
    ('{"edges": [%s], "rooms": {"E": {"truth": {"xyz": 1}}}}' % _OK_EDGES, ".json",
     "room E truth: unknown reading 'xyz' (known: rc_mm, ch4"),
    ('{"edges": [%s], "rooms": {"G": {"truth": {"ch4": "lots"}}}}' % _OK_EDGES, ".json",
     "room G truth: ch4 must be a finite number, got 'lots'"),
    ('{"edges": [%s], "rooms": {"G": {"truth": {"o2": 120}}}}' % _OK_EDGES, ".json",
     "room G truth: o2 must be within 0-100 %, got 120"),
    ('{"edges": [%s], "rooms": {"H": {"truth": {"o2": 20}}}}' % _OK_EDGES, ".json",
     "truth: 'H' is the outside, not a room"),
    ('{"edges": [%s], "rooms": {"G": {"x": 1}}}' % _OK_EDGES, ".json", "give both x and y"),
    ('{"edges": [%s], "rooms": {"G": {"z": 1}}}' % _OK_EDGES, ".json", "room 'G': unknown key 'z'"),
    ('{"edges": [%s], "rooms": {"G": {"x": 1, "y": "n"}}}' % _OK_EDGES, ".json",
     "coords: room G: y must be a finite number, got 'n'"),
    ('{"edges": [%s], "exit_cost": "one"}' % _OK_EDGES, ".json",
     "exit_cost: cost must be a positive number, got 'one'"),
    ('{"edges": [%s], "edgse": []}' % _OK_EDGES, ".json", "unknown key 'edgse' (known: name"),
    ('{"edges": [%s], "name": 3}' % _OK_EDGES, ".json", "'name' must be text"),
    ('{"edges": {"F": "G"}}', ".json", "'edges' must be a list of [room, room, cost]"),
    ('{"edges": [%s, ["F", "G"]]}' % _OK_EDGES, ".json",
     'edge 2: expected [room, room, cost], got ["F", "G"]'),
    ('{"edges": [{"from": "F", "to": "H"}]}', ".json", "edge 1: expected keys from, to, cost"),
    ('{"edges": [], "edges": [%s]}' % _OK_EDGES, ".json", "key 'edges' is given twice"),
    ("[1, 2]", ".json", "expected a table of mine fields at the top, got list"),
    ('{"edges": []}', ".json", "has no edges"),
    ('{"edges": [["F", "H", 1%s]]}' % ("0" * 5000), ".json", "invalid JSON"),
    ('edges = [["F", "H", 1%s]]' % ("0" * 5000), ".toml", "invalid TOML"),
    ('{"edges": [["F", "H", %s]]}' % ("9" * 400), ".json", "is too large (at most 1e+09)"),
    ("{}", ".json", "has no edges"),
    ('{\n  "edges": [\n    ["F", "G", 1]\n    ["G", "H", 1]\n  ]\n}', ".json",
     "invalid JSON at line 4"),
    ('edges = [["F", "G", 1],\n  ["G", "H", 1]\nexits = ["F"]\n', ".toml", "at line 3"),
    ('edges = [["F", "G", 1]]\nname = "a"\nname = "b"\n', ".toml", "invalid TOML"),
    ('edges = [["F", "G", "x"], ["G", "H", 1]]\n', ".toml",
     "edge F-G: cost must be a positive number, got 'x'"),
    ('outside = "H"\nedges = [["F", "G", 1]]\n[rooms.Q]\nkind = 4\n', ".toml",
     "kinds: room Q: expected text, got 4"),
    ('outside = "P"\nedges = [["F", "H", 1]]\n', ".toml",
     "no exit: no room is joined to the outside 'P'"),
    ("   \n\n", ".toml", "is empty"),
    ("", ".json", "is empty"),
    ("edges: []", ".yaml", "unknown format '.yaml' (use .json, .toml or .dot)"),
    (b"\xff\xfe{}", ".json", "is not UTF-8 text"),
    ("digraph { 0 -> 1 }", ".dot", "is a directed graph"),
    ("strict nonsense { }", ".dot", "is not a Graphviz 'graph { ... }' file"),
    ('graph {\n  0 [label="0::base_station::B"];\n  0 -- 1;\n}\n', ".dot",
     "line 3: edge 0-1 has no label=COST"),
    ('graph {\n  0 [label="0::base_station::B"];\n  0 -- 1 [label=abc];\n}\n', ".gv",
     "line 3: edge 0-1: cost must be a positive number, got 'abc'"),
    ('graph {\n  0 [label="0::tile::B"];\n  0 -- 1 [label=1];\n}\n', ".dot", "no base station"),
    ('graph {\n  0 [label="0::base_station::B"];\n  1 [label="1::base_station::C"];\n'
     '  0 -- 1 [label=1];\n}\n', ".dot", "several base stations: vertices 0, 1"),
    ('graph {\n  0 [label="0::base_station::B"];\n  0 -> 1 [label=1];\n}\n', ".dot",
     "line 3: '->' in an undirected graph"),
    ('graph {\n  0 [label="0::base_station::B"];\n  0 -- 1 [label=1];\n', ".dot",
     "missing the closing '}'"),
    ('graph {\n  /* never closed\n  0 -- 1 [label=1];\n}\n', ".dot", "line 2: cannot read"),
    ('graph {\n  0 [label="0::base_station::B"];\n  0 -- 1 [label=1];\n  2 [label="2::t::x"];\n}',
     ".dot", "rooms not reachable from the outside: 2"),
]


@pytest.mark.parametrize(
    "content, ext, expected", MALFORMED,
    ids=[f"{n:02d}{ext}" for n, (_, ext, _) in enumerate(MALFORMED)],
)
def test_malformed_file_names_file_and_problem(
    tmp_path: Path, content: str | bytes, ext: str, expected: str
) -> None:
    path = tmp_path / f"mine{ext}"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    with pytest.raises(MineError) as err:
        load_mine(str(path))
    assert str(err.value).startswith(f"mine file {path}: ")
    assert expected in str(err.value)


def test_missing_directory_and_no_extension(tmp_path: Path) -> None:
    cases = {
        str(tmp_path / "nope.json"): "no such file",
        str(tmp_path): "is a directory",
        str(tmp_path / "plain"): "has no extension (use .json, .toml or .dot)",
    }
    (tmp_path / "plain").write_text("{}")
    for spec, problem in cases.items():
        with pytest.raises(MineError) as err:
            load_mine(spec)
        assert str(err.value) == f"mine file {spec}: {problem}"


@pytest.mark.parametrize("example", ["2ee.toml", "2ee.json"])
def test_documented_2ee_files_equal_builtin(tmp_path: Path, example: str) -> None:
    path = tmp_path / example
    path.write_text(_doc_examples()[example], encoding="utf-8")
    mine, builtin = load_mine(str(path)), load_mine("2ee")
    assert mine.edges == builtin.edges and mine.exits == builtin.exits
    assert mine.rooms == builtin.rooms and dict(mine.coords) == dict(builtin.coords)
    assert mine.name == builtin.name and mine.source == str(path)


def test_documented_small_examples_agree(tmp_path: Path) -> None:
    mines = []
    for example in ("small.toml", "small.json"):
        (tmp_path / example).write_text(_doc_examples()[example], encoding="utf-8")
        mines.append(load_mine(str(tmp_path / example)))
    toml_mine, json_mine = mines
    assert toml_mine.edges == json_mine.edges and toml_mine.truth == json_mine.truth
    assert toml_mine.outside == "portal" and set(toml_mine.exits) == {"A1", "A10"}
    assert ("A1", "portal", 2.0) in toml_mine.edges
    assert toml_mine.truth["A10"]["h2s"] == 25.0 and toml_mine.kinds["A2"] == "crosscut"


def test_file_stem_is_default_name(tmp_path: Path) -> None:
    path = tmp_path / "east.toml"
    path.write_text('edges = [["A", "H", 2]]\n')
    assert load_mine(str(path)).name == "east"


def test_dot_details(tmp_path: Path) -> None:
    path = tmp_path / "odd.dot"
    path.write_text(
        "// a comment\n# a preprocessor line\ngraph odd {\n  rankdir = LR;\n  node [shape=box];\n"
        '  0 [label="0::Edgar Mine Staging::edgar_staging"];  /* the outside */\n'
        '  H [label="H::tile::h"];\n'
        '  0 -- H [label="2.5"]; H -- 7 -- 0 [label=3, color=red]\n}\n'
    )
    mine = load_mine(str(path))
    assert mine.outside == "H0" and mine.rooms == ("7", "H")
    assert mine.exits == ("7", "H") and mine.kinds["H0"] == "Edgar Mine Staging"
    assert set(mine.edges) == {("7", "H", 3.0), ("7", "H0", 3.0), ("H", "H0", 2.5)}


# ---- the DARPA SubT maps -------------------------------------------------------------------


@needs_shared
@pytest.mark.parametrize("path", _subt_files(), ids=lambda p: p.name)
def test_every_subt_map_loads(path: Path) -> None:
    try:
        mine = load_mine(str(path))
        assert path.name not in NEEDS_SKIP
    except MineError as err:
        assert path.name in NEEDS_SKIP, str(err)
        assert f"not reachable from the outside: {NEEDS_SKIP[path.name]} " in str(err)
        mine = load_mine(str(path), skip_unreachable=True)
        assert mine.unreachable == (NEEDS_SKIP[path.name],)
    assert mine.outside == "H" and mine.exits and mine.name == path.stem
    assert mine.kinds["H"] == "base_station" or "Staging" in mine.kinds["H"]
    closure = mine.closure()
    assert np.isfinite(closure.dist).all()
    rng = random.Random(path.name)
    for _ in range(20):
        _assert_walk(mine, rng.choice(closure.nodes), rng.choice(closure.nodes))


@needs_shared
def test_tunnel_circuit_practice_01_tile_count() -> None:
    path = SUBT / "tunnel_circuit_practice_01.dot"
    text = path.read_text()
    vertices = set(re.findall(r"^\s*(\d+)\s*\[label=", text, re.M))
    edge_lines = re.findall(r"^\s*(\d+)\s*--\s*(\d+)", text, re.M)
    vertices |= {v for pair in edge_lines for v in pair}
    mine = load_mine(str(path))
    assert len(mine.rooms) == len(vertices) - 1  # all but the base station
    assert len(mine.edges) == len({frozenset(pair) for pair in edge_lines})
    assert "0" not in mine.rooms


@needs_shared
def test_base_station_not_vertex_zero_and_staging() -> None:
    qual = load_mine(str(SUBT / "tunnel_qual_ign.dot"))
    assert "4" not in qual.rooms and "0" in qual.rooms and qual.exits == ("60",)
    stix = load_mine(str(SUBT / "virtual_stix.dot"))
    assert "0" not in stix.rooms and stix.exits == ("1",) and len(stix.rooms) == 10


@needs_shared
def test_cave_circuit_practice_03_isolated_tile() -> None:
    path = str(SUBT / "cave_circuit_practice_03.dot")
    with pytest.raises(MineError) as err:
        load_mine(path)
    assert str(err.value) == (
        f"mine file {path}: rooms not reachable from the outside: 72 "
        "(use --skip-unreachable to leave them out)"
    )
    mine = load_mine(path, skip_unreachable=True)
    assert mine.unreachable == ("72",) and "72" not in mine.rooms and "72" not in mine.kinds
    assert all("72" not in edge[:2] for edge in mine.edges)


# ---- properties ----------------------------------------------------------------------------

_names = st.one_of(
    st.sampled_from(["A", "B", "C", "H", "2", "10", "a b", "_x", ""]),
    st.text(max_size=70), st.integers(), st.none(), st.floats(),
)
_costs = st.one_of(
    st.integers(-3, 10**10), st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
    st.text(max_size=4), st.none(), st.just(10**400), st.just(np.float64(2.0)),
)
_garbage = st.one_of(_names, _costs, st.lists(_names, max_size=3))
_edge = st.one_of(
    st.tuples(*[st.sampled_from(["A", "B", "C", "H"])] * 2, st.integers(1, 3)),
    st.tuples(_names, _names, _costs), st.lists(st.one_of(_names, _costs), max_size=4), _garbage,
)
_tables = st.one_of(
    st.dictionaries(_names, st.one_of(
        st.dictionaries(st.one_of(st.sampled_from(["ch4", "o2", "co", "x"]), _names), _costs,
                        max_size=3),
        st.tuples(_costs, _costs), _garbage), max_size=3),
    _garbage,
)


@settings(max_examples=300, deadline=None)
@given(edges=st.one_of(st.lists(_edge, max_size=10), _garbage), exits=st.one_of(
    st.lists(_names, max_size=3), _garbage), rooms=st.one_of(st.lists(_names, max_size=3),
    _garbage), truth=_tables, coords=_tables, kinds=_tables, exit_cost=_costs,
    outside=st.one_of(st.just("H"), _names), skip=st.booleans())
def test_build_mine_raises_only_mine_error(edges, exits, rooms, truth, coords, kinds,
                                           exit_cost, outside, skip) -> None:
    try:
        mine = build_mine(name="fuzz", source="fuzz.json", edges=edges, exits=exits,
                          outside=outside, rooms=rooms, truth=truth, coords=coords,
                          kinds=kinds, exit_cost=exit_cost, skip_unreachable=skip)
    except MineError as err:
        assert str(err).startswith("mine file fuzz.json: ")
        return
    assert mine.rooms and mine.exits
    closure = mine.closure()
    assert np.isfinite(closure.dist).all()
    for room in mine.rooms:
        _assert_walk(mine, room, mine.outside)


@st.composite
def _connected_mines(draw):
    """Random connected mines with small integer costs, so equal-cost ties are common."""
    n = draw(st.integers(1, 9))
    names = ["H", *(f"R{k}" for k in range(1, n + 1))]
    edges = {}
    for k in range(1, n + 1):
        edges[frozenset((names[k], names[draw(st.integers(0, k - 1))]))] = draw(st.integers(1, 3))
    for _ in range(draw(st.integers(0, 2 * n))):
        a, b = draw(st.sampled_from(names)), draw(st.sampled_from(names))
        if a != b:
            edges.setdefault(frozenset((a, b)), draw(st.integers(1, 3)))
    return [(*sorted(pair), cost) for pair, cost in edges.items()]


@settings(max_examples=150, deadline=None)
@given(edges=_connected_mines(), seed=st.integers(0, 2**32 - 1))
def test_closure_matches_reference_and_is_deterministic(edges, seed) -> None:
    mine = build_mine(name="r", source="r.json", edges=edges)
    closure = mine.closure()
    nodes, n = closure.nodes, len(closure.nodes)
    ref = [[0.0 if i == j else math.inf for j in range(n)] for i in range(n)]
    for a, b, cost in mine.edges:
        i, j = closure.index[a], closure.index[b]
        ref[i][j] = ref[j][i] = cost
    for k in range(n):
        for i in range(n):
            for j in range(n):
                ref[i][j] = min(ref[i][j], ref[i][k] + ref[k][j])
    assert closure.dist.tolist() == ref
    door = {(closure.index[a], closure.index[b]): c for a, b, c in mine.edges}
    door |= {(j, i): c for (i, j), c in door.items()}
    # fewest doors among the shortest paths (Bellman-Ford on (cost, doors) pairs)
    hop = [[0 if i == j else math.inf for j in range(n)] for i in range(n)]
    for _ in range(n):
        for (x, k), c in door.items():
            for j in range(n):
                if c + ref[k][j] == ref[x][j] and x != j:
                    hop[x][j] = min(hop[x][j], 1 + hop[k][j])
    for i in range(n):
        for j in range(n):
            if i != j:  # the lowest-index neighbour on a shortest path with fewest doors
                best = min(k for (x, k), c in door.items()
                           if x == i and c + ref[k][j] == ref[i][j] and 1 + hop[k][j] == hop[i][j])
                assert closure.next_hop[i, j] == best
            _assert_walk(mine, nodes[i], nodes[j])
    # The same edges in another order, with the room order declared: the same closure.
    shuffled = list(edges)
    random.Random(seed).shuffle(shuffled)
    again = build_mine(name="r", source="r.json", rooms=list(mine.rooms),
                       edges=[(b, a, c) for a, b, c in shuffled])
    assert again.edges == mine.edges
    assert np.array_equal(again.closure().next_hop, closure.next_hop)


def test_readme_mine_example_loads(tmp_path):
    """The TOML example in the README is a real mine."""
    import re
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"```toml\n(.*?)```", readme, re.S).group(1)
    (tmp_path / "north.toml").write_text(block)
    mine = load_mine(str(tmp_path / "north.toml"))
    assert mine.outside == "portal" and set(mine.exits) == {"A1", "A10"}
    assert mine.truth["A2"]["ch4"] == 1.2
