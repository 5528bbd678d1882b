"""Hostile input, fuzzed (Hypothesis): whatever arrives, each reader raises its own clear error
and nothing else. The number of examples per fuzzer is bounded for CI (QLACS_FUZZ_EXAMPLES,
default 400); set it higher to fuzz longer, e.g. QLACS_FUZZ_EXAMPLES=20000."""

from __future__ import annotations

import contextlib
import json
import os

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_protocol import SAMPLES

from deploy.inventory import load_inventory
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError, MineError, ProtocolError
from qlacs_kernel.fault_specs import parse_fault
from qlacs_kernel.io.security import read_fleet
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.sensor_faults import parse_sensor_fault

EXAMPLES = int(os.environ.get("QLACS_FUZZ_EXAMPLES", "400"))
fuzz = settings(max_examples=EXAMPLES, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

_ENCODED = [p.Encoder("R1").encode(m) for m in SAMPLES]
_mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(1, 255)),
    st.tuples(st.just("cut"), st.integers(0, 10**6)),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.binary(min_size=1, max_size=8)),
)


def _mutate(raw: bytes, mutations) -> bytes:
    data = bytearray(raw)
    for m in mutations:
        if not data:
            break
        at = m[1] % len(data)
        if m[0] == "flip":
            data[at] ^= m[2]
        elif m[0] == "cut":
            del data[at:]
        else:
            data[at:at] = m[2]
    return bytes(data)


@fuzz
@given(st.sampled_from(range(len(_ENCODED))), st.lists(_mutation, min_size=1, max_size=6),
       st.sampled_from([None, "R1", "R2"]))
def test_the_decoder_refuses_mutated_messages_with_a_protocol_error(which, mutations, sender):
    """Real messages, bit-flipped, truncated, spliced: decoded, or refused by kind."""
    raw = _mutate(_ENCODED[which], mutations)
    try:
        env = p.decode(raw, sender=sender)
    except ProtocolError as err:
        assert err.kind in ("malformed", "version", "type", "shape", "oversized", "sender",
                            "value"), err.kind
        return
    assert isinstance(env.msg, p.Message)


_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text()
    | st.binary(max_size=16),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=25)


@fuzz
@given(st.sampled_from(range(len(SAMPLES))), st.data())
def test_the_decoder_refuses_wrong_fields_in_real_messages(which, data):
    """A real body with one field replaced by anything at all."""
    env = msgpack.unpackb(_ENCODED[which], raw=False)
    body = env["b"]
    field = data.draw(st.sampled_from(sorted(body) + ["extra"]))
    body[field] = data.draw(_values)
    try:
        p.decode(msgpack.packb(env, use_bin_type=True))
    except ProtocolError:
        pass


def test_payload_limits():
    """Oversized messages are refused before they are unpacked; Zenoh refuses still larger
    ones at the link (rx/max_message_size), so a hostile peer cannot make us hold a GB."""
    from qlacs_kernel.io.bus import MAX_MESSAGE_BYTES, BusSettings
    big = p.RoomInspected(robot="R1", room="A", epoch=1, step=0, cost=0.0, verdict="safe",
                          reasons=["x" * (p.MAX_PAYLOAD + 10)], readings={}, q=0.0)
    for raw, kind in ((p.Encoder("R1").encode(big), "oversized"),
                      (b"\x00" * (p.MAX_LARGE_PAYLOAD + 1), "oversized")):
        try:
            p.decode(raw)
        except ProtocolError as err:
            assert err.kind == kind
        else:
            raise AssertionError("an oversized message was accepted")
    conf = BusSettings().zenoh_config()
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == MAX_MESSAGE_BYTES
    assert p.MAX_LARGE_PAYLOAD < MAX_MESSAGE_BYTES < 1 << 30


_line = st.one_of(st.text(max_size=40), st.sampled_from([
    "[mine]", "[[edge]]", "edges = [[\"A\", \"B\", 1]]", "exits = [\"A\"]", "digraph {", "}",
    "graph mine {", "A -- B [cost=2];", "A -> B;", "outside = \"H\"", "{\"edges\": [", "]",
    "\"exits\": [\"A\"]}", "cost = -1", "rooms = [\"A\", \"B\"]", "A -- H [cost=nan];",
    "edges = [[\"A\", \"A\", 1e400]]", "\x00", "[rooms.A]", "kind = \"shaft\""]))


@fuzz
@given(st.lists(_line, max_size=12), st.sampled_from([".json", ".toml", ".dot"]))
def test_mine_files_of_any_text_give_a_mine_or_a_mine_error(tmp_path_factory, lines, suffix):
    path = tmp_path_factory.mktemp("mine") / f"fuzz{suffix}"
    path.write_bytes("\n".join(lines).encode(errors="replace"))
    try:
        mine = load_mine(path)
    except MineError as err:
        assert str(path) in str(err) or path.name in str(err), err
        return
    assert mine.rooms and mine.exits


@fuzz
@given(st.binary(max_size=300), st.sampled_from([".json", ".toml", ".dot", ".gv"]))
def test_mine_files_of_any_bytes_give_a_mine_error(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("mine") / f"fuzz{suffix}"
    path.write_bytes(data)
    try:
        load_mine(path)
    except MineError:
        pass


_inventory_line = st.one_of(st.text(max_size=30), st.sampled_from([
    "[mission]", "[ssh]", "[hosts.a]", "[hosts.b]", "[roles]", "[robots]", "[other]",
    "ssh = \"root@10.0.0.1\"", "address = \"10.0.0.1\"", "python = \"/usr/bin/python3\"",
    "rendezvous = \"a\"", "coordinator = \"a\"", "sensors = \"b\"", "R1 = \"a\"",
    "R2 = { host = \"b\", entrance = \"C\" }", "R3 = 7", "options = [\"-i\", \"k\"]",
    "options = 3", "time_scale = \"fast\"", "lease_ms = -5", "rendezvous_port = 99999",
    "planner = \"best\"", "secure = \"/x\"", "bad/id = \"a\"", "address = 5"]))


@fuzz
@given(st.lists(_inventory_line, max_size=16))
def test_inventories_of_any_text_load_or_give_a_config_error(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("inv") / "hosts.toml"
    path.write_bytes("\n".join(lines).encode(errors="replace"))
    try:
        inv = load_inventory(path)
    except ConfigError as err:
        assert str(err).startswith(f"inventory {path}") or "id" in str(err), err
        return
    assert inv.robots and set(inv.roles) == {"rendezvous", "coordinator", "sensors"}


@fuzz
@given(st.text(max_size=60))
def test_fault_specs_of_any_text_parse_or_give_a_config_error(text):
    for parse in (parse_fault, parse_sensor_fault):
        with contextlib.suppress(ConfigError):  # a clear error is an answer too
            parse(text)


@fuzz
@given(st.binary(max_size=200))
def test_a_fleet_list_of_any_bytes_reads_or_gives_a_config_error(tmp_path_factory, fleet):
    d = tmp_path_factory.mktemp("sec")
    (d / "fleet.json").write_bytes(fleet)
    with contextlib.suppress(ConfigError):
        read_fleet(d)
