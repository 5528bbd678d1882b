"""Tests of the generated mines (qlacs_kernel.mine_gen) and `qlacs mine generate`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from deploy.cli import app
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.keys import check_id
from qlacs_kernel.mine import Mine
from qlacs_kernel.mine_gen import (
    KINDS,
    farthest_room,
    generate,
    generate_mine,
    to_toml,
    write_mine,
)
from qlacs_kernel.mine_io import load_mine

REPO = Path(__file__).resolve().parents[1]
SIZES = [(1, 1), (2, 1), (2, 2), (10, 3), (10, 10), (100, 4), (2000, 7)]


def _written(tmp_path: Path, kind: str, rooms: int, exits: int, seed: int = 1,
             suffix: str = ".json") -> Path:
    path = tmp_path / f"{kind}-{rooms}-{exits}-{seed}{suffix}"
    write_mine(path, generate(kind, rooms, exits, seed))
    return path


def _inner(mine: Mine) -> list[tuple[str, str, float]]:
    """The doors between rooms (not those to the outside)."""
    return [e for e in mine.edges if mine.outside not in e[:2]]


def _length(mine: Mine, a: str, b: str) -> float:
    return math.dist(mine.coords[a], mine.coords[b])


def _same(a: Mine, b: Mine) -> None:
    assert (a.rooms, a.exits, a.edges, dict(a.coords)) == (b.rooms, b.exits, b.edges,
                                                            dict(b.coords))


@pytest.mark.parametrize("rooms, exits", SIZES)
@pytest.mark.parametrize("kind", KINDS)
def test_loads_back_with_every_room_and_exit(tmp_path, kind, rooms, exits):
    mine = load_mine(_written(tmp_path, kind, rooms, exits))
    assert len(mine.rooms) == rooms and len(mine.exits) == exits
    assert mine.unreachable == () and mine.outside == "H"
    assert set(mine.coords) == {*mine.rooms, mine.outside}
    assert all(check_id(room, "room") for room in mine.rooms)
    assert list(mine.rooms) == sorted(mine.rooms)  # names sort in the order rooms were made
    for _, b, cost in mine.edges:
        assert cost >= 0.1 and round(cost, 1) == cost
        if b == mine.outside:
            assert cost == 1.0


@pytest.mark.parametrize("kind", KINDS)
def test_toml_and_json_load_the_same_mine(tmp_path, kind):
    as_json = load_mine(_written(tmp_path, kind, 100, 3))
    as_toml = load_mine(_written(tmp_path, kind, 100, 3, suffix=".toml"))
    _same(as_json, as_toml)
    assert as_json.name == as_toml.name == f"{kind} mine (rooms=100, exits=3, seed=1)"


@pytest.mark.parametrize("kind", KINDS)
def test_generate_mine_is_the_file_mine(tmp_path, kind):
    built = generate_mine(kind, 100, 2, 5)
    _same(built, load_mine(_written(tmp_path, kind, 100, 2, seed=5)))
    assert built.source == f"builtin:generated {kind} rooms=100 exits=2 seed=5"


@pytest.mark.parametrize("kind", KINDS)
def test_deterministic(tmp_path, kind):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
    first, again = (_written(tmp_path / folder, kind, 100, 2) for folder in ("a", "b"))
    assert first.read_bytes() == again.read_bytes()
    assert to_toml(generate(kind, 100, 2, 1)) == to_toml(generate(kind, 100, 2, 1))
    other = generate(kind, 100, 2, 2)
    assert other["rooms"] != generate(kind, 100, 2, 1)["rooms"]


@pytest.mark.parametrize("kind", KINDS)
def test_exits_choose_rooms_but_keep_the_layout(kind):
    few, many = generate(kind, 100, 1, 3), generate(kind, 100, 20, 3)
    assert (few["rooms"], few["edges"]) == (many["rooms"], many["edges"])
    assert set(few["exits"]) < set(many["exits"])


def test_grid_is_room_and_pillar():
    mine = generate_mine("grid", 100, 4, 1)
    doors = _inner(mine)
    degree = Counter(room for a, b, _ in doors for room in (a, b))
    assert max(degree.values()) <= 4
    assert 0.8 * 2 * 10 * 9 <= len(doors) < 2 * 10 * 9  # a 10 x 10 lattice, a few blocked
    assert all(abs(mine.coords[room][1]) < 0.1 for room in mine.exits)  # on the portal side
    assert all(cost == round(_length(mine, a, b), 1) for a, b, cost in doors)
    assert mine.exits[0] == "g0001"  # a corner; the others spread along the side
    assert {"g0006", "g0010"} <= set(mine.exits)


def test_grid_exits_go_deeper_only_when_the_portal_side_is_full():
    mine = generate_mine("grid", 100, 12, 1)  # 10 rooms on the portal side
    rows = Counter(round(mine.coords[room][1] / 1.2) for room in mine.exits)
    assert rows == {0: 10, 1: 2}


def test_tunnel_is_a_long_drift_with_side_drifts():
    mine = generate_mine("tunnel", 2000, 2, 1)
    doors = _inner(mine)
    assert len(mine.rooms) - 1 <= len(doors) <= len(mine.rooms) - 1 + 2000 // 50  # few loops
    assert mine.exits == ("t0001", "t0600")  # the ends of the main drift (600 rooms)
    main = [f"t{k:04d}" for k in range(1, 601)]
    joined = {frozenset(door[:2]) for door in doors}
    assert all(frozenset(pair) in joined for pair in zip(main, main[1:]))
    span = math.dist(mine.coords["t0001"], mine.coords["t0600"])
    assert span > 400  # long: it does not curl back
    assert all(cost == max(0.1, round(_length(mine, a, b), 1)) for a, b, cost in doors)


def test_cave_is_irregular():
    mine = generate_mine("cave", 2000, 3, 1)
    doors = _inner(mine)
    degree = Counter(room for a, b, _ in doors for room in (a, b))
    assert len(set(degree.values())) >= 5  # no lattice
    assert all(cost >= round(_length(mine, a, b), 1) for a, b, cost in doors)
    assert len({round(cost / _length(mine, a, b), 1) for a, b, cost in doors}) > 5
    west = min(mine.rooms, key=lambda room: mine.coords[room][0])
    assert west in mine.exits


@pytest.mark.parametrize("args, expected", [
    (("cavern", 10, 1, 1), "unknown mine kind 'cavern'"),
    (("grid", 0, 1, 1), "number of rooms must be 1 to 10000, got 0"),
    (("grid", 10_001, 1, 1), "got 10001"),
    (("grid", 10, 0, 1), "number of exits must be 1 to 10"),
    (("grid", 10, 11, 1), "got 11"),
    (("grid", 10, 1, -1), "seed must be"),
    (("grid", 10.0, 1, 1), "number of rooms"),
    (("grid", True, 1, 1), "number of rooms"),
])
def test_bad_arguments(args, expected):
    with pytest.raises(ConfigError, match=expected):
        generate(*args)


@pytest.mark.parametrize("kind", KINDS)
def test_farthest_room_agrees_with_the_closure(kind):
    mine = generate_mine(kind, 100, 2, 1)
    closure = mine.closure()
    far, cost = farthest_room(mine)
    assert cost == pytest.approx(max(closure.cost(r, mine.outside) for r in mine.rooms))
    assert cost == pytest.approx(closure.cost(far, mine.outside))


@pytest.mark.parametrize("name, expected", [
    ("mine.yaml", "give a .json or .toml file name"),
    ("missing/mine.json", "no such directory"),
    ("folder.json", "is a directory"),
])
def test_write_mine_refuses(tmp_path, name, expected):
    (tmp_path / "folder.json").mkdir()
    with pytest.raises(ConfigError, match=expected):
        write_mine(tmp_path / name, generate("grid", 4, 1, 1))
    assert not (tmp_path / "missing").exists()


def test_2000_rooms_are_fast():
    for kind in KINDS:
        started = time.perf_counter()
        generate_mine(kind, 2000, 2, 1)
        assert time.perf_counter() - started < 1.0, kind


# ---- the command ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """`python -m deploy mine generate ...`, the real command in its own process: a mine
    written end to end and a bad argument, started together (each spends seconds importing).
    Returns the finished processes by case and the directory they ran in."""
    cwd = tmp_path_factory.mktemp("real")
    cases = {"write": ["--kind", "grid", "--rooms", "50", "--exits", "2", "--seed", "3",
                       "--out", "g.json"],
             "error": ["--rooms", "5", "--exits", "6", "--out", "m.json"]}
    procs = {case: subprocess.Popen(
        [sys.executable, "-m", "deploy", "mine", "generate", *args], cwd=cwd, text=True,
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for case, args in cases.items()}
    done = {}
    for case, proc in procs.items():
        out, err = proc.communicate(timeout=60)
        done[case] = (proc.returncode, out, err)
    return done, cwd


def _invoke(*args: str):
    """The same command in this process: the other cases, without the start-up of each."""
    return CliRunner().invoke(app, ["mine", "generate", *args])


def test_cli_writes_a_mine_end_to_end(real):
    (code, out, err), cwd = real[0]["write"], real[1]
    assert code == 0, err
    mine = load_mine(cwd / "g.json")
    far, cost = farthest_room(mine)
    assert out == (f"wrote g.json: 50 rooms, {len(mine.edges)} doors, 2 exits, outside H; "
                   f"farthest room from the outside: {far} (cost {cost:g})\n")
    assert (cwd / "g.json").read_bytes() == (
        json.dumps(generate("grid", 50, 2, 3), indent=2) + "\n").encode()


def test_cli_error_is_one_line_exit_2_end_to_end(real):
    (code, out, err), cwd = real[0]["error"], real[1]
    assert (code, out) == (2, "")
    assert err == "qlacs: error: number of exits must be 1 to 5 (the number of rooms), got 6\n"
    assert not (cwd / "m.json").exists()


def test_cli_writes_toml(tmp_path):
    result = _invoke("--kind", "cave", "--rooms", "30", "--out", str(tmp_path / "c.toml"))
    assert result.exit_code == 0, result.output
    assert "30 rooms" in result.stdout and "1 exits" in result.stdout
    _same(load_mine(tmp_path / "c.toml"), generate_mine("cave", 30, 1, 1))


def test_cli_prints_json_without_out():
    result = _invoke("--kind", "tunnel", "--rooms", "20", "--exits", "2", "--seed", "4")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == generate("tunnel", 20, 2, 4)


@pytest.mark.parametrize("args, expected", [
    (["--kind", "cavern"], "unknown mine kind 'cavern' (use grid, tunnel, cave)"),
    (["--rooms", "0"], "number of rooms must be 1 to 10000, got 0"),
    (["--exits", "0"], "number of exits must be 1 to 100 (the number of rooms), got 0"),
    (["--seed", "-1"], "seed must be a whole number, 0 or more, got -1"),
    (["--out", "{tmp}/nowhere/m.json"], "no such directory"),
    (["--out", "{tmp}/m.yaml"], "give a .json or .toml file name"),
])
def test_cli_errors_are_one_line_exit_2(tmp_path, args, expected):
    result = _invoke(*(a.format(tmp=tmp_path) for a in args))
    assert (result.exit_code, result.stdout) == (2, "")
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlacs: error: ") and expected in lines[0]
    assert list(tmp_path.iterdir()) == []
