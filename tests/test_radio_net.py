"""`qlacs run --comms visibility` with real processes (issue 15, "Where it runs"): the pure
rules of the radio network (`deploy.radio_net`: which bridge port pairs are cut for given
robot positions), its refusals, and the must-show mission in network namespaces."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from conftest import SUBT, needs_shared, stop_group
from netns import available

from deploy import radio_ns
from deploy.radio_net import (
    ContactClock,
    components,
    cut_ports,
    dropped_relay,
    fade_losses,
    parts,
    plan_net,
    unreachable,
)
from deploy.radio_run import ZENOH, RadioRun, radio_line
from deploy.spec import MissionSpec, Placement, role_args
from qlacs_kernel import defaults
from qlacs_kernel.comms import BASE, Radios
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fading import Fading
from qlacs_kernel.mine_gen import generate, generate_mine
from qlacs_kernel.mine_io import load_mine
from robot_agent.store import RobotStore

MINE = load_mine("2ee")  # from H: F, C 1; B, D, E, G 2; A 4 (A hears B and D within 2)
ROBOTS = ["R1", "R2", "R3"]


def _plan():
    return plan_net("ab12", (150, 7), ROBOTS, "/tmp/qlacs-radio-x")


def test_layout_names_every_namespace_port_address_and_who_dials_whom():
    plan = _plan()
    assert plan.switch == "qab12sw"
    assert [(r.name, r.netns, r.port, r.address) for r in plan.radios] == [
        (BASE, "qab12b", "qab12pb", "10.150.7.1"), ("R1", "qab121", "qab12p1", "10.150.7.2"),
        ("R2", "qab122", "qab12p2", "10.150.7.3"), ("R3", "qab123", "qab12p3", "10.150.7.4")]
    assert plan.robots["R2"].endpoint == "tcp/10.150.7.3:7447"
    assert plan.robots["R2"].local == "unixsock-stream//tmp/qlacs-radio-x/R2.sock"
    # Each pair dialled once, by the later robot; everyone dials the base station.
    assert plan.connects("R1") == ("tcp/10.150.7.1:7447",)
    assert plan.connects("R3") == ("tcp/10.150.7.1:7447", "tcp/10.150.7.2:7447",
                                   "tcp/10.150.7.3:7447")


def test_relays_each_have_a_namespace_port_and_address_and_dial_everyone_before_them():
    plan = plan_net("ab12", (150, 7), ["R1", "R2"], "/tmp/qlacs-radio-x", relays=2)
    assert [(r.name, r.netns, r.port, r.address) for r in plan.radios][3:] == [
        ("R1.relay1", "qab121r1", "qab12p1r1", "10.150.7.4"),
        ("R1.relay2", "qab121r2", "qab12p1r2", "10.150.7.5"),
        ("R2.relay1", "qab122r1", "qab12p2r1", "10.150.7.6"),
        ("R2.relay2", "qab122r2", "qab12p2r2", "10.150.7.7")]
    assert len({r.address for r in plan.radios}) == 7
    assert plan.relays_of("R2") == ["R2.relay1", "R2.relay2"]
    # A relay dials base, every robot and the relays before it; robots never dial a relay.
    assert plan.relay_connects("R1.relay2") == ("tcp/10.150.7.1:7447", "tcp/10.150.7.2:7447",
                                                "tcp/10.150.7.3:7447", "tcp/10.150.7.4:7447")
    assert plan.connects("R2") == ("tcp/10.150.7.1:7447", "tcp/10.150.7.2:7447")
    # A robot's first drop leaves it K - 1: its first relay; then its second.
    assert dropped_relay(plan, "R2", 1) == "R2.relay1"
    assert dropped_relay(plan, "R2", 0) == "R2.relay2"
    assert dropped_relay(plan, "R2", 2) is None and dropped_relay(plan, "R9", 0) is None
    with pytest.raises(ConfigError, match="at most 250 robots and relays"):
        plan_net("ab12", (150, 7), [f"R{i}" for i in range(1, 64)], "/tmp/x", relays=3)


def test_a_dropped_relay_joins_the_mesh_and_bridges_a_robot_beyond_base_range():
    plan = plan_net("ab12", (150, 7), ROBOTS, "/tmp/qlacs-radio-x", relays=1)
    radios = Radios(MINE, 2.0)
    alone = components(radios, {"R1": "F", "R2": "A", "R3": "F"})
    assert parts(alone) == "R2 | base+R1+R3"
    # R2's relay in B (2 from H, B-A 2): R2 in A is back in base's component; the relays not
    # dropped are off the air, cut from nobody.
    labels = components(radios, {"R1": "F", "R2": "A", "R3": "F", "R2.relay1": "B"})
    assert parts(labels) == "base+R1+R2+R2.relay1+R3"
    assert cut_ports(plan, labels) == frozenset()
    labels = components(radios, {"R1": "F", "R2": "A", "R3": "F", "R1.relay1": "C"})
    assert ("qab12p1r1", "qab12p2") in cut_ports(plan, labels)
    assert not any("p3r1" in a or "p3r1" in b for a, b in cut_ports(plan, labels))


@pytest.mark.parametrize("at, cut, line", [
    # All at the exits: everyone hears everyone (F and C cost 1 from H, 2 apart).
    ({"R1": "F", "R2": "C", "R3": "F"}, set(), "base+R1+R2+R3"),
    # R2 in A: 4 from H, 3 from F; nobody within 2 of it.
    ({"R1": "F", "R2": "A", "R3": "F"}, {("pb", "p2"), ("p1", "p2"), ("p3", "p2")},
     "R2 | base+R1+R3"),
    # R3 in B (2 from H) bridges base and R2 in A (B-A 2): a chain of robots in range.
    ({"R1": "F", "R2": "A", "R3": "B"}, set(), "base+R1+R2+R3"),
    # R1 in G (2 from H) and R2 in E (G-F-E 2): together in range of base; R3 in A alone.
    ({"R1": "G", "R2": "E", "R3": "A"}, {("pb", "p3"), ("p1", "p3"), ("p2", "p3")},
     "R3 | base+R1+R2"),
])
def test_cut_port_pairs_follow_the_components_of_the_robots_rooms(at, cut, line):
    plan, radios = _plan(), Radios(MINE, 2.0)
    labels = components(radios, at)
    both = {(f"qab12{a}", f"qab12{b}") for a, b in cut} | {
        (f"qab12{b}", f"qab12{a}") for a, b in cut}
    assert cut_ports(plan, labels) == both
    assert parts(labels) == line
    reach = unreachable(plan, labels)
    for a, b in cut:  # each end of a cut resets TCP towards the other, and nothing else
        ns = {r.port: r for r in plan.radios}
        assert ns[f"qab12{b}"].address in reach[ns[f"qab12{a}"].netns]
    assert sum(len(x) for x in reach.values()) == len(both)


def test_a_robot_off_the_air_is_cut_from_nobody():
    plan, radios = _plan(), Radios(MINE, 2.0)
    labels = components(radios, {"R1": "F", "R3": "A"})  # R2 exited
    assert ("qab12p2", "qab12pb") not in cut_ports(plan, labels)
    assert cut_ports(plan, labels) == {("qab12p3", "qab12pb"), ("qab12pb", "qab12p3"),
                                      ("qab12p1", "qab12p3"), ("qab12p3", "qab12p1")}
    assert unreachable(plan, labels)["qab122"] == frozenset()


def test_contact_clock_counts_each_robots_time_apart_from_base():
    radios, clock = Radios(MINE, 2.0), ContactClock()
    clock.update(components(radios, {"R1": "F", "R2": "F"}), 0.0)
    clock.update(components(radios, {"R1": "A", "R2": "F"}), 1.0)
    assert clock.away() == ["R1"]
    clock.update(components(radios, {"R1": "B", "R2": "F"}), 3.5)
    clock.update(components(radios, {"R1": "A", "R2": "F"}), 4.0)
    assert clock.finish(["R1", "R2"], 5.0) == {"R1": 3.5, "R2": 0.0}


def test_bad_layouts_are_one_line_errors():
    with pytest.raises(ConfigError, match="at most 250 robots"):
        plan_net("ab12", (150, 7), [f"R{i}" for i in range(251)], "/tmp/x")
    with pytest.raises(ConfigError, match="too long for a unix socket"):
        plan_net("ab12", (150, 7), ROBOTS, "/tmp/" + "d" * 120)
    with pytest.raises(ConfigError, match="radio tag"):
        plan_net("a-b", (150, 7), ROBOTS, "/tmp/x")


def test_without_root_it_says_in_one_line_what_it_needs(monkeypatch):
    monkeypatch.setattr(radio_ns.os, "geteuid", lambda: 1000)
    spec = MissionSpec(comms="visibility:max=10", robots=3).with_mission()
    with pytest.raises(ConfigError) as err:
        RadioRun(spec, MINE, {"R1": "F", "R2": "C", "R3": "F"})
    assert str(err.value) == ("--comms visibility:max=10 with real processes needs root (it "
                              "makes network namespaces and a bridge filter)")
    monkeypatch.setattr(radio_ns.os, "geteuid", lambda: 0)
    monkeypatch.setattr(radio_ns.shutil, "which", lambda tool: None if tool == "nft" else "/x")
    assert radio_ns.missing() == "the nft command (apt-get install nftables)"


def test_the_processes_args_under_visibility_and_unchanged_under_full():
    vis = MissionSpec(comms="visibility:max=10", robots=2, time_scale=0.5).with_mission()
    _, robot = role_args(vis, "robot", Placement(connect=("tcp/10.1.1.1:7447",), router=True,
                                                 robot="R1", entrance="F"))
    assert "--router" in robot and robot[robot.index("--comms") + 1] == "visibility:max=10"
    _, coord = role_args(vis, "coordinator", Placement(connect=("x",), client=True))
    assert "--client" in coord and coord[coord.index("--time-scale") + 1] == "0.5"
    _, sensors = role_args(vis, "sensors", Placement(connect=("x",), client=True, serves="R1"))
    assert sensors[-3:] == ["--client", "--robot", "R1"]
    full = MissionSpec(robots=2).with_mission()
    for role, where in (("robot", Placement(connect=("x",), robot="R1")),
                        ("coordinator", Placement(connect=("x",))),
                        ("sensors", Placement(connect=("x",)))):
        _, args = role_args(full, role, where)
        assert not {"--comms", "--router", "--client", "--robot"} & set(args)
        assert role != "coordinator" or "--time-scale" not in args


def test_the_radio_file_sets_how_long_a_blocked_put_waits_and_wins(tmp_path):
    from qlacs_kernel.io.bus import BLOCK_WAIT, BusSettings

    cfg = tmp_path / "zenoh.json5"
    cfg.write_text(json.dumps(ZENOH))
    assert json.loads(BusSettings(lease_ms=1000).zenoh_config().get_json(BLOCK_WAIT)) == 1_000_000
    radio = BusSettings(lease_ms=1000, config_file=str(cfg)).zenoh_config()
    assert json.loads(radio.get_json(BLOCK_WAIT)) == 20_000
    assert json.loads(radio.get_json("scouting/gossip/enabled")) is False


def _namespaces() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


@pytest.mark.processes
@needs_shared
@pytest.mark.skipif((why := available() or radio_ns.missing()) is not None,
                    reason=str(why))
def test_subt_tunnel_in_namespaces_max10_four_robots_completes_with_nobody_dead(qlacs):
    """The must-show: the SubT tunnel, 4 robots, radios of range 10 (a robot hears base only
    in the first rooms), each robot's process in its own namespace, links breaking and
    healing under the bridge filter as the robots move."""
    before = _namespaces()
    run = qlacs.run("--comms", "visibility:max=10", "--robots", "4", "--time-scale", "0.05",
                    "--mine", str(SUBT / "tunnel_circuit_practice_01.dot"), listen=False,
                    timeout=180)
    assert run.report is not None, run.stderr[-2000:]
    r = run.report
    assert run.code == 0, run.stderr[-2000:]
    assert r["complete"] and not r["missed"] and not r["duplicates"]
    # Every room's result is at base: the coordinator's store has each, by one robot.
    assert all(len(room["inspected_by"]) == 1 for room in r["rooms"].values())
    assert len(r["rooms"]) == 252
    assert [x["status"] for x in r["robots"]] == ["shutdown"] * 4
    assert not r["failures"] and not any(x["recalled"] for x in r["robots"])
    radio = r["radio"]
    assert radio["link_changes"] > 0
    assert set(radio["out_of_contact_s"]) == {"R1", "R2", "R3", "R4"}
    assert all(t > 0 for t in radio["out_of_contact_s"].values())  # the plan goes far
    # Base's own view (the coordinator's): each robot out of contact a while, none overdue.
    contact = r["contact"]["robots"]
    assert all(contact[x]["out_of_contact_s"] > 0 for x in ("R1", "R2", "R3", "R4"))
    assert {contact[x]["state"] for x in contact} == {"shut down"}
    assert r["launcher"]["exit_codes"] == {name: 0 for name in r["launcher"]["exit_codes"]}
    # Each robot kept what it held in its durable store, a file beside the report: its plan
    # and progress, and none of its own results unacknowledged (every one is at base).
    for rid in ("R1", "R2", "R3", "R4"):
        kept = RobotStore.open(run.run_dir / f"{rid}.store.db").load()
        assert {"plan", "progress"} <= set(kept), rid
        assert not [k for k in kept if k.startswith("own/")], rid
    # Nothing of it is left: every namespace it made is gone.
    assert not set(radio["namespaces"]) & _namespaces()
    assert _namespaces() <= before


@pytest.mark.skipif((why := available() or radio_ns.missing()) is not None,
                    reason=str(why))
def test_relays_the_robots_drop_go_on_the_air_as_routers_in_their_rooms(qlacs):
    """`relays=1` with real processes: each relay a robot announces is put on the air by the
    launcher in the room the robot said (a router in the relay's own namespace, reaped with
    the rest); the launcher's view of the drops and the coordinator's agree."""
    run = qlacs.run("--comms", "visibility:max=2,relays=1", "--robots", "2", "--time-scale",
                    "0.2", "--mine", "2ee", listen=False, timeout=120)
    assert run.report is not None and run.code == 0, run.stderr[-2000:]
    r = run.report
    assert r["complete"] and not r["duplicates"] and len(r["rooms"]) == 7
    said = [(x["robot"], x["room"]) for x in r["contact"]["relays"]]
    assert said == [("R2", "B")]  # as the simulator has it: `qlacs sim` of this mission
    assert [(x["relay"].split(".")[0], x["room"]) for x in r["radio"]["relays"]] == said
    assert "radio: R2 dropped relay R2.relay1 in B" in run.stderr + run.stdout
    assert radio_line(r["radio"]).endswith("; relays on the air: R2.relay1 in B.")
    codes = r["launcher"]["exit_codes"]
    assert codes["R2.relay1"] == 0 and "R1.relay1" not in codes  # R1 dropped none
    assert not set(r["radio"]["namespaces"]) & _namespaces()  # every namespace it made


@pytest.mark.skipif((why := available() or radio_ns.missing()) is not None,
                    reason=str(why))
def test_a_mission_under_fading_completes_and_the_bridge_says_what_it_dropped(qlacs, tmp_path):
    """`fading=on` with real processes: the bridge loses each pair's frames by SubT's model as
    the robots move (a generated tunnel: rooms have coordinates); Zenoh's transport sends
    them again, and the mission completes, every room once."""
    mine = tmp_path / "t30.json"
    mine.write_text(json.dumps(generate("tunnel", 30, 1, 3)))
    run = qlacs.run("--comms", "visibility:max=10,fading=on", "--robots", "3", "--time-scale",
                    "0.1", "--mine", str(mine), listen=False, timeout=120)
    assert run.report is not None and run.code == 0, run.stderr[-2000:]
    r = run.report
    assert r["complete"] and not r["missed"] and not r["duplicates"]
    assert r["radio"]["mode"] == "visibility:max=10,relays=0,fading=on"
    assert r["radio"]["faded_frames"] > 0  # this walk takes the robots where links fade
    assert not set(r["radio"]["namespaces"]) & _namespaces()


_TOKEN = """
import sys, time, zenoh, json
c = zenoh.Config.from_file(sys.argv[1])
for k, v in (("mode", "client"), ("connect/endpoints", [sys.argv[2]]),
             ("scouting/multicast/enabled", False)):
    c.insert_json5(k, json.dumps(v))
with zenoh.open(c) as s:
    if sys.argv[3] == "declare":
        token = s.liveliness().declare_token("qlacs/hop/alive/robot/R2")
        time.sleep(120)
    else:
        sub = s.liveliness().declare_subscriber("qlacs/hop/alive/**", history=True)
        for sample in sub:
            print(str(sample.kind).split(".")[-1], flush=True)
"""


@pytest.mark.processes
@pytest.mark.skipif((why := available() or radio_ns.missing()) is not None,
                    reason=str(why))
@pytest.mark.parametrize("hop", ["robot", "relay"])
def test_a_robot_out_of_base_range_is_heard_through_a_radio_in_range_of_both(tmp_path, hop):
    """Messages hop over robots and relays: the real filter and the real Zenoh configuration,
    three routers (base, the hop, R2) as a mission runs them. R2 out of base's range but in
    the hop's: its token is at base; the hop out of R2's range too: it vanishes at base;
    healed: it is back. The hop is robot R1's router, or R2's relay's (`RadioRun.relay_router`:
    it dials the others, nobody dials it)."""
    plan = plan_net(uuid.uuid4().hex[:6], (151, 9), ["R1", "R2"] if hop == "robot" else ["R2"],
                    str(tmp_path), relays=0 if hop == "robot" else 1)
    cfg = tmp_path / "zenoh.json5"
    cfg.write_text(json.dumps(ZENOH))
    ns = radio_ns.RadioNamespaces(plan)
    procs: list[subprocess.Popen] = []
    lines: queue.Queue[str] = queue.Queue()

    def start(netns: str | None, *argv: str, watch: bool = False) -> None:
        prefix = ns.prefix(netns) if netns else []
        with open(tmp_path / f"{len(procs)}.log", "wb") as log:
            proc = subprocess.Popen([*prefix, sys.executable, *argv], stdin=subprocess.DEVNULL,
                                    stdout=subprocess.PIPE if watch else log, stderr=log,
                                    text=True, start_new_session=True)
        procs.append(proc)
        if watch:
            threading.Thread(target=lambda: [lines.put(x.strip()) for x in proc.stdout],
                             daemon=True).start()

    def expect(kind: str, within: float) -> float:
        t0 = time.monotonic()
        while True:
            left = within - (time.monotonic() - t0)
            assert left > 0, f"no {kind} at base within {within} s"
            try:
                if lines.get(timeout=left) == kind:
                    return time.monotonic() - t0
            except queue.Empty:
                pass

    def apply(labels: dict[str, str]) -> None:
        ns.apply(cut_ports(plan, labels), unreachable(plan, labels))

    try:
        ns.build()
        base, r2 = plan.base, plan.robots["R2"]
        r1 = plan.robots["R1"] if hop == "robot" else plan.relays["R2.relay1"]
        for radio, connect in ((base, ()), (r2, plan.connects("R2"))):
            start(radio.netns, "-m", "deploy", "router", "--listen", radio.endpoint,
                  "--listen", radio.local, *(x for c in connect for x in ("--connect", c)),
                  "--zenoh-config", str(cfg))
        if hop == "robot":
            start(r1.netns, "-m", "deploy", "router", "--listen", r1.endpoint, "--listen",
                  r1.local, *(x for c in plan.connects("R1") for x in ("--connect", c)),
                  "--zenoh-config", str(cfg))
        else:
            run = RadioRun.__new__(RadioRun)  # its relay_router only: the spec, plan, file
            run.spec, run.plan, run.config = MissionSpec().with_mission(), plan, cfg
            module, args = run.relay_router(r1.name)
            assert args[args.index("--listen") + 1] == r1.endpoint
            start(r1.netns, "-m", module, *args)
        # Base's radio hears the hop's, the hop's hears R2's, base's does not hear R2's.
        apply({BASE: "a", r1.name: "a", "R2": "a"})
        for radio in (base, r2):
            deadline = time.monotonic() + 20
            while not Path(radio.socket).exists():
                assert time.monotonic() < deadline, f"{radio.name} router did not listen"
                time.sleep(0.05)
        start(r2.netns, "-c", _TOKEN, str(cfg), r2.local, "declare")
        start(None, "-c", _TOKEN, str(cfg), base.local, "watch", watch=True)
        expect("PUT", 20)
        # Only a chain: base -x- R2, both in range of R1 (the bridge drops base<->R2 frames).
        ns.apply({(base.port, r2.port), (r2.port, base.port)}, {})
        time.sleep(3)  # three leases: what must not happen (the token going) has had time
        assert lines.empty(), f"R2's token vanished at base although {r1.name} was in range"
        apply({BASE: "a", r1.name: "a", "R2": "b"})  # R2 alone now
        vanished = expect("DELETE", 5)
        apply({BASE: "a", r1.name: "a", "R2": "a"})
        back = expect("PUT", 10)
        assert vanished < 2.0 and back < 5.0, (vanished, back)
    finally:
        for proc in procs:
            stop_group(proc, grace_s=3)
            if proc.stdout is not None:
                proc.stdout.close()
        ns.close()
    assert not {plan.switch, *(r.netns for r in plan.radios)} & _namespaces()


def test_fading_on_the_bridge_is_the_simulators_chance_per_pair_of_radios(dot_mine):
    """`fade_losses`: per ordered port pair in one component, `Fading.drop` of a small and a
    full frame (the simulator's per-message rule over the same route); none across a cut."""
    mine = generate_mine("tunnel", 30, 1, 3)
    radios = Radios(mine, 10.0)
    fading = Fading(radios, defaults.FADING_METRES)
    plan = plan_net("ab12", (150, 7), ROBOTS, "/tmp/qlacs-radio-x")
    at = {"R1": "t0004", "R2": "t0012", "R3": "t0005"}
    labels = components(radios, at, fading)
    losses = fade_losses(plan, fading, at, labels, 128, 1514)
    rooms = {BASE: radios.base_room, **at}
    ports = {r.name: r.port for r in plan.radios}
    assert losses, "some pair of these radios fades"
    for (a, b), (small, full) in losses.items():
        x, y = (n for port in (a, b) for n, q in ports.items() if q == port)
        assert labels[x] == labels[y]
        assert (small, full) == (fading.drop(rooms, x, y, 128), fading.drop(rooms, x, y, 1514))
        assert 0 < small < full <= 1 and losses[(b, a)] == (small, full)
    assert not [k for k in cut_ports(plan, labels) if k in losses]
    # A mine without coordinates (a SubT .dot map) cannot fade: one line.
    with pytest.raises(ConfigError, match="no coordinates"):
        Fading(Radios(load_mine(dot_mine), 10.0), 1.0)


_UDP = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
if sys.argv[1] == "recv":
    # Room for every datagram (as root: SO_RCVBUFFORCE), so only the bridge loses any even
    # when this process is slow to read them.
    s.setsockopt(socket.SOL_SOCKET, 33, 1 << 23)
    s.bind((sys.argv[2], 9999)); s.settimeout(60.0); got = {"s": 0, "l": 0, "e": 0}
    print("ready", flush=True)
    try:  # until the sender's end marks (a loaded sender may pause long), then 1 s quiet
        while True:
            got[s.recv(2000)[:1].decode()] += 1
            if got["e"]:
                s.settimeout(1.0)
    except socket.timeout:
        print(got["s"], got["l"], got["e"], flush=True)
else:
    for i in range(int(sys.argv[3])):
        s.sendto(b"s" * 64, (sys.argv[2], 9999)); s.sendto(b"l" * 1200, (sys.argv[2], 9999))
        time.sleep(0.001)
    for i in range(20):  # end marks, small frames: some fade too
        s.sendto(b"e" * 64, (sys.argv[2], 9999))
"""


@pytest.mark.processes
@pytest.mark.skipif((why := available() or radio_ns.missing()) is not None,
                    reason=str(why))
def test_the_bridge_drops_each_pairs_frames_by_their_size_and_its_chance(tmp_path):
    """The fading chain in the bridge's namespace: UDP from base to a robot's radio loses
    about the share set for small frames and for full ones, none once it is cleared, and its
    counters say how many it dropped."""
    plan = plan_net(uuid.uuid4().hex[:6], (152, 3), ["R1"], str(tmp_path))
    ns = radio_ns.RadioNamespaces(plan)
    base, r1 = plan.base, plan.robots["R1"]

    def send_and_count(n: int) -> tuple[int, int]:
        recv = subprocess.Popen([*ns.prefix(r1.netns), sys.executable, "-c", _UDP, "recv",
                                 r1.address], stdout=subprocess.PIPE, text=True,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            assert recv.stdout.readline().strip() == "ready"
            subprocess.run([*ns.prefix(base.netns), sys.executable, "-c", _UDP, "send",
                            r1.address, str(n)], check=True, timeout=60)
            small, full, marks = map(int, recv.stdout.readline().split())
        finally:
            stop_group(recv, grace_s=3)
            recv.stdout.close()
        return small, full, 20 - marks

    try:
        ns.build()
        # Unfaded first, which also resolves R1's address: a faded ARP exchange would hold
        # every frame for the 1 s ARP retry, and the kernel keeps only the last few queued.
        assert send_and_count(200) == (200, 200, 0)
        ns.fade({(base.port, r1.port): (0.2, 0.8)})
        small, full, marks_lost = send_and_count(500)
        assert 330 <= small <= 470 and 50 <= full <= 150, (small, full)  # 400 and 100 expected
        lost = 1000 - small - full + marks_lost  # and a few ARP frames, which fade too
        assert lost <= ns.faded() <= lost + 20, (lost, ns.faded())
        ns.fade({})
        assert send_and_count(200) == (200, 200, 0)
    finally:
        ns.close()
    assert not {plan.switch, *(r.netns for r in plan.radios)} & _namespaces()
