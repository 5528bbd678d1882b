"""Fault injection: the spec grammar and its errors, seeded scenarios, and the injector acting on
real child processes (kill, pause, resume) and publishing the bus faults."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, wait_for

from deploy.injector import FaultInjector, sensor_args
from deploy.launcher import free_port
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fault_specs import FaultSpec, collect, load_scenario, parse_fault, resolve
from qlacs_kernel.keys import Keys

ROBOTS = ["R1", "R2", "R3"]
KEYS = Keys("t-faults")

# ---------------------------------------------------------------------------------------------
# Text form

PARSED = [
    ("kill:R2:after=1", dict(action="kill", target="R2", after=1, at=None)),
    ("kill:R2:at=1.5", dict(action="kill", target="R2", at=1.5, after=None)),
    ("kill:R2", dict(action="kill", target="R2", at=None, after=None)),
    ("pause:R3:at=1,for=2", dict(action="pause", target="R3", at=1.0, duration=2.0)),
    ("kill:coordinator:at=1", dict(action="kill", target="coordinator", at=1.0)),
    ("kill:sensors:at=0.5", dict(action="kill", target="sensors", at=0.5)),
    ("drop:R2:at=1,for=2", dict(action="drop", target="R2", at=1.0, duration=2.0,
                                params={"for": 2.0})),
    ("delay:R2:by=0.3,at=0,for=5", dict(action="delay", target="R2", at=0.0, duration=5.0,
                                        params={"by": 0.3, "for": 5.0})),
    ("sensor:E:tg:nan", dict(action="sensor", target="sensors", at=None,
                             params={"room": "E", "kind": "tg", "mode": "nan"})),
    ("sensor:*:rc:drift:rate=0.5,at=2", dict(
        action="sensor", target="sensors", at=2.0,
        params={"room": "*", "kind": "rc", "mode": "drift", "rate": 0.5})),
    ("kill:any-robot:after=2", dict(action="kill", target="any-robot", after=2)),
    ("robot-sensor:R2:tg:low:factor=0.1", dict(
        action="sensor", target="sensors", at=None,
        params={"robot": "R2", "kind": "tg", "mode": "low", "factor": 0.1})),
    ("robot-sensor:R2:*:nan:at=2", dict(action="sensor", target="sensors", at=2.0,
                                        params={"robot": "R2", "kind": "*", "mode": "nan"})),
]


@pytest.mark.parametrize("text, fields", PARSED, ids=[t for t, _ in PARSED])
def test_parse_every_action(text, fields):
    spec = parse_fault(text)
    assert {k: getattr(spec, k) for k in fields} == fields
    assert spec.label == text


BAD = [
    ("bogus", "unknown action 'bogus'"),
    ("kill", "no target"),
    ("kill:R2:at=soon", "at='soon': not a number"),
    ("kill:R2:at=-1", "0 or more"),
    ("kill:R2:after=0", "1 or more"),
    ("kill:R2:after=1.5", "whole number"),
    ("kill:R2:at=1,after=1", "not both"),
    ("kill:R2:for=2", "kill takes no setting 'for'"),
    ("kill:R2:at", "write key=value"),
    ("kill:R2:at=1,at=2", "given twice"),
    ("kill:R2:at=1:for=2", "comma-separated"),
    ("kill:coordinator:after=1", "the target must be a robot"),
    ("pause:R3", "pause needs for="),
    ("pause:R3:for=0", "more than 0"),
    ("pause:sensors:for=1", "applies to a robot"),
    ("drop:R2:at=1", "drop needs for="),
    ("delay:R2:for=5", "delay needs by="),
    ("sensor:E:tg", "ROOM:KIND:MODE"),
    ("sensor:E:tg:bogus", "unknown mode 'bogus'"),
    ("sensor:E:xx:nan", "unknown sensor kind 'xx'"),
    ("sensor:E:tg:nan:after=1", "unknown parameter 'after'"),
    ("robot-sensor:R2", "robot-sensor:ROBOT:KIND:MODE"),
    ("robot-sensor:R2:tg", "robot-sensor:ROBOT:KIND:MODE"),
    ("robot-sensor:R2:tg:low:factor=2", "factor must be more than 0 and below 1"),
    ("robot-sensor:R2:xx:nan", "unknown sensor kind 'xx'"),
]


@pytest.mark.parametrize("text, expected", BAD, ids=[t for t, _ in BAD])
def test_parse_errors_are_one_clear_line(text, expected):
    with pytest.raises(ConfigError) as err:
        parse_fault(text)
    message = str(err.value)
    assert message.startswith(f"fault {text!r}: ") and expected in message, message
    assert "\n" not in message


def test_resolve_names_unknown_robot_and_lists_the_valid_ones():
    with pytest.raises(ConfigError, match=r"fault 'kill:R9:at=1': unknown robot 'R9': use one "
                                          r"of R1, R2, R3"):
        resolve([parse_fault("kill:R9:at=1")], ROBOTS, seed=1)


def test_resolve_keeps_concrete_specs_and_draws_any_robot_with_the_seed():
    specs = [parse_fault("kill:coordinator:at=1"), parse_fault("pause:any-robot:for=1")]
    first = resolve(specs, ROBOTS, seed=3)
    assert first == resolve(specs, ROBOTS, seed=3)
    assert first[0] == specs[0] and first[1].target in ROBOTS
    assert {resolve(specs, ROBOTS, seed=s)[1].target for s in range(40)} == set(ROBOTS)


# ---------------------------------------------------------------------------------------------
# Scenario files

SCENARIO = """
seed = 7

[[fault]]
action = "kill"
target = "any-robot"
at = [1.0, 3.0]

[[fault]]
action = "pause"
target = "R2"
after = 2
for = 1.5

[[fault]]
action = "delay"
target = "R3"
by = 0.2
for = 4
at = 0.5

[[fault]]
action = "sensor"
room = "*"
kind = "rc"
mode = "drift"
rate = 0.5
at = 2

[[fault]]
action = "sensor"
room = "E"
kind = "tg"
mode = "nan"
"""


def write(tmp_path: Path, text: str, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_scenario_loads_with_its_seed(tmp_path):
    seed, specs = load_scenario(write(tmp_path, SCENARIO))
    assert seed == 7
    assert [s.action for s in specs] == ["kill", "pause", "delay", "sensor", "sensor"]
    assert specs[0].at_range == (1.0, 3.0) and specs[0].target == "any-robot"
    assert (specs[1].after, specs[1].duration) == (2, 1.5)
    assert specs[2].params == {"by": 0.2, "for": 4.0} and specs[2].at == 0.5
    assert specs[3].params == {"room": "*", "kind": "rc", "mode": "drift", "rate": 0.5}
    assert specs[3].at == 2.0 and specs[4].at_start


def test_scenario_resolution_is_deterministic_and_respects_ranges(tmp_path):
    path = write(tmp_path, SCENARIO)
    runs = [collect([], path, ROBOTS, seed=1) for _ in range(3)]
    assert runs[0] == runs[1] == runs[2]
    kill = runs[0][0]
    assert kill.target in ROBOTS and 1.0 <= kill.at <= 3.0 and kill.at_range is None
    draws = set()
    for seed in range(30):
        seeded = write(tmp_path, SCENARIO.replace("seed = 7", f"seed = {seed}"), "s.toml")
        kill = collect([], seeded, ROBOTS, seed=1)[0]
        assert 1.0 <= kill.at <= 3.0
        draws.add((kill.target, kill.at))
    assert len({target for target, _ in draws}) == 3 and len(draws) == 30


def test_collect_puts_the_scenario_first_then_the_fault_options(tmp_path):
    faults = collect(["drop:R1:for=1"], write(tmp_path, SCENARIO), ROBOTS, seed=1)
    assert len(faults) == 6 and faults[-1].action == "drop"
    assert faults[:5] == collect([], write(tmp_path, SCENARIO), ROBOTS, seed=99)


BAD_SCENARIOS = [
    ("seed = [", "not valid TOML"),
    ("seed = 1\n", "no faults"),
    ("seed = 1\nspeed = 2\n[[fault]]\naction = 'kill'\ntarget = 'R1'\n", "unknown key 'speed'"),
    ("seed = 'x'\n[[fault]]\naction = 'kill'\ntarget = 'R1'\n", "seed = 'x'"),
    ("[[fault]]\naction = 'explode'\ntarget = 'R1'\n", "fault #1': action = 'explode'"),
    ("[[fault]]\naction = 'kill'\n", "no target"),
    ("[[fault]]\naction = 'kill'\ntarget = 'R1'\nat = [3, 1]\n", "lo is above hi"),
    ("[[fault]]\naction = 'pause'\ntarget = 'R1'\n", "pause needs for="),
    ("[[fault]]\naction = 'sensor'\nroom = 'E'\nkind = 'tg'\nmode = 'slow'\ndelay = 'x'\n",
     "delay must be a number"),
]


@pytest.mark.parametrize("text, expected", BAD_SCENARIOS, ids=[e for _, e in BAD_SCENARIOS])
def test_bad_scenarios_name_the_file(tmp_path, text, expected):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and expected in str(err.value), str(err.value)


def test_scenario_with_an_unknown_robot_fails_on_resolution(tmp_path):
    path = write(tmp_path, "[[fault]]\naction = 'kill'\ntarget = 'R7'\nat = 1\n")
    with pytest.raises(ConfigError, match=r"fault #1': unknown robot 'R7': use one of R1, R2"):
        collect([], path, ["R1", "R2"], seed=1)


def test_missing_scenario_file(tmp_path):
    with pytest.raises(ConfigError, match="No such file"):
        load_scenario(tmp_path / "nowhere.toml")


def test_sensor_args_take_the_sensor_faults_active_from_the_start():
    specs = [parse_fault("sensor:E:tg:nan"), parse_fault("sensor:*:rc:drift:rate=0.5,at=2"),
             parse_fault("kill:R1:at=1"), parse_fault("sensor:A:tg:slow:delay=3")]
    assert sensor_args(specs) == ["--fault", "E:tg:nan", "--fault", "A:tg:slow:delay=3"]


# ---------------------------------------------------------------------------------------------
# The injector, on real child processes

class Rig:
    """Children to break (`sleep 30`), a fake bus and a clock the test moves."""

    def __init__(self) -> None:
        self.children: dict[str, subprocess.Popen] = {}
        self.sent: list[tuple[str, p.Envelope]] = []
        self.lines: list[str] = []
        self.now = 100.0

    def spawn(self, *names: str) -> None:
        for name in names:
            self.children[name] = subprocess.Popen(["sleep", "30"])

    def pid_of(self, name: str) -> int | None:
        child = self.children.get(name)
        return child.pid if child and child.poll() is None else None

    def injector(self, *texts: str) -> FaultInjector:
        return FaultInjector(resolve([parse_fault(t) for t in texts], ROBOTS, seed=1),
                             pid_of=self.pid_of, publish=self.publish, keys=KEYS,
                             emit=self.lines.append, clock=lambda: self.now)

    def publish(self, key: str, payload: bytes) -> None:
        self.sent.append((key, p.decode(payload)))

    def notices(self) -> list[tuple[str, str, int]]:
        return [(e.msg.action, e.msg.target, e.msg.pid) for k, e in self.sent
                if k == KEYS.fault_notice]

    def state(self, name: str) -> str:
        return Path(f"/proc/{self.children[name].pid}/stat").read_text().rsplit(") ", 1)[1][0]

    def reap(self) -> None:
        for child in self.children.values():
            child.kill()
            child.wait(timeout=10)


@pytest.fixture
def rig():
    r = Rig()
    try:
        yield r
    finally:
        r.reap()


def test_kill_at_a_time(rig):
    rig.spawn("R2", "coordinator")
    inj = rig.injector("kill:R2:at=1.5", "kill:coordinator:at=3")
    inj.tick(rig.now)  # before the plan: nothing counts yet
    inj.start(rig.now)
    inj.tick(rig.now + 1.4)
    assert rig.children["R2"].poll() is None
    inj.tick(rig.now + 1.6)
    assert rig.children["R2"].wait(timeout=5) == -9
    assert rig.children["coordinator"].poll() is None
    inj.tick(rig.now + 3.0)
    assert rig.children["coordinator"].wait(timeout=5) == -9
    pid2, pidc = rig.children["R2"].pid, rig.children["coordinator"].pid
    assert rig.notices() == [("kill", "R2", pid2), ("kill", "coordinator", pidc)]
    assert rig.lines[0] == f"fault: killed R2 (pid {pid2}) at 1.5 s"
    assert [(f["action"], f["target"], f["pid"]) for f in inj.fired] == rig.notices()
    assert all(isinstance(f["at"], float) for f in inj.fired)


def test_kill_after_n_inspections(rig):
    rig.spawn("R1", "R2")
    inj = rig.injector("kill:R2:after=2")
    inj.start(rig.now)
    inj.inspected("R1")
    inj.inspected("R1")
    inj.inspected("R2")
    inj.tick(rig.now + 100)
    assert rig.children["R2"].poll() is None
    inj.inspected("R2")
    assert rig.children["R2"].wait(timeout=5) == -9 and rig.children["R1"].poll() is None
    assert rig.lines == [f"fault: killed R2 (pid {rig.children['R2'].pid}) after its 2nd "
                         "inspection"]


def test_pause_then_resume(rig):
    rig.spawn("R3")
    inj = rig.injector("pause:R3:at=1,for=2")
    inj.start(rig.now)
    inj.tick(rig.now + 1)
    wait_for(lambda: rig.state("R3") == "T", 5, "R3 stopped")
    inj.tick(rig.now + 2.9)
    assert rig.state("R3") == "T"  # paused at +1, so it resumes at +3
    inj.tick(rig.now + 3)
    wait_for(lambda: rig.state("R3") in "SR", 5, "R3 running again")
    pid = rig.children["R3"].pid
    assert rig.notices() == [("pause", "R3", pid), ("resume", "R3", pid)]
    assert [f["action"] for f in inj.fired] == ["pause", "resume"]


def test_close_resumes_what_is_still_paused(rig):
    rig.spawn("R1", "R2")
    inj = rig.injector("pause:R1:for=60", "pause:R2:after=1,for=60")
    inj.start(rig.now)
    inj.tick(rig.now)
    inj.inspected("R2")
    wait_for(lambda: rig.state("R1") == rig.state("R2") == "T", 5, "both stopped")
    inj.close()
    wait_for(lambda: rig.state("R1") in "SR" and rig.state("R2") in "SR", 5, "both resumed")
    assert [a for a, _, _ in rig.notices()] == ["pause", "pause", "resume", "resume"]


def test_a_target_that_is_not_running_is_skipped(rig):
    inj = rig.injector("kill:R1:at=0")
    inj.start(rig.now)
    inj.tick(rig.now)
    assert inj.fired == [] and rig.sent == []
    assert rig.lines == ["fault: kill R1 at 0 s skipped: it is not running"]


def test_bus_faults_are_published_as_fault_messages(rig):
    inj = rig.injector("sensor:*:rc:drift:rate=0.5,at=2", "drop:R2:at=1,for=2",
                       "delay:R3:by=0.3,at=0,for=5", "sensor:E:tg:nan")
    inj.start(rig.now)
    inj.tick(rig.now + 1)
    inj.tick(rig.now + 2)
    got = [(k, e.sender, e.msg) for k, e in rig.sent]
    assert got == [
        (KEYS.fault("R3"), "injector", p.Fault(action="delay", target="R3",
                                               params={"by": 0.3, "for": 5.0})),
        (KEYS.fault("R2"), "injector", p.Fault(action="drop", target="R2",
                                               params={"for": 2.0})),
        (KEYS.fault("sensors"), "injector", p.Fault(
            action="sensor", target="sensors",
            params={"room": "*", "kind": "rc", "mode": "drift", "rate": 0.5})),
    ]  # the sensor fault without at= goes on the sensors' command line instead
    assert rig.lines == ["fault: sent delay by=0.3 s, for=5 s to R3 at 0 s",
                         "fault: sent drop for=2 s to R2 at 1 s",
                         "fault: sent sensor fault *:rc:drift:rate=0.5 to sensors at 2 s"]
    assert [f["pid"] for f in inj.fired] == [None, None, None]


def test_fault_spec_equality_ignores_the_label():
    assert parse_fault("kill:R1:at=1") == FaultSpec("kill", "R1", at=1.0)


# ---------------------------------------------------------------------------------------------
# The commands

def qlacs(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("args, expected", [
    (["--fault", "bogus"], "fault 'bogus': unknown action 'bogus'"),
    (["--fault", "kill:R3:at=1"], "unknown robot 'R3': use one of R1, R2"),
    (["--scenario", "nowhere.toml"], "scenario nowhere.toml"),
    (["--fault", "sensor:Z:tg:nan"], "room 'Z' is not in mine"),
])
def test_run_with_a_bad_fault_exits_2_on_one_line(args, expected):
    out = qlacs("run", "--robots", "2", *args)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlacs: error: "), out.stderr
    assert expected in lines[0] and out.stdout == ""


@pytest.mark.processes
def test_fault_command_without_a_mission_exits_2_on_one_line():
    out = qlacs("fault", "kill:R1", "--mission", "t-nobody", "--connect",
                f"tcp/127.0.0.1:{free_port()}")
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "Traceback" not in out.stderr


def proc_state(pid: int) -> str:
    """The state letter of `pid` (T: stopped, Z: zombie), or "" once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1][0]
    except OSError:
        return ""


@pytest.mark.processes
def test_fault_command_pauses_and_kills_robots_of_a_running_mission(qlacs):
    run, mission, endpoint, _ = qlacs.spawn_run("--robots", "3", "--time-scale", "2",
                                                "--quiet")
    where = ["--mission", mission, "--connect", endpoint]
    try:
        def pids():
            out = qlacs.call("status", *where, "--once", "--json", timeout=30)
            snap = json.loads(out.stdout) if out.returncode == 0 else {"robots": []}
            robots = {r["id"]: r["pid"] for r in snap["robots"] if r["status"] == "active"}
            return robots if len(robots) == 3 and all(robots.values()) else None

        pid = wait_for(pids, 30, "three robots with pids", every=0.2)
        pause = subprocess.Popen(qlacs.cmd("fault", "pause:R1:for=1.5", *where), text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        wait_for(lambda: proc_state(pid["R1"]) == "T", 15, "R1 stopped")
        out, err = pause.communicate(timeout=30)
        assert pause.returncode == 0, err
        assert f"paused R1 (pid {pid['R1']}) for 1.5 s" in out and "resumed R1" in out
        # Resumed: it runs again, or (recalled after its freeze) has already ended.
        assert proc_state(pid["R1"]) != "T"
        kill = qlacs.call("fault", "kill:R2", *where)
        assert kill.returncode == 0 and f"killed R2 (pid {pid['R2']})" in kill.stdout
        wait_for(lambda: proc_state(pid["R2"]) in ("", "Z"), 10, "R2 gone")
        again = qlacs.call("fault", "kill:R2", *where)
        assert again.returncode == 2 and "is not running on this host" in again.stderr
    finally:
        run.send_signal(signal.SIGINT)
        run.wait(timeout=60)


def test_a_robot_sensor_fault_names_a_robot_of_the_mission_or_any_robot():
    (spec,) = collect(["robot-sensor:any-robot:tg:low"], None, ROBOTS, seed=3)
    assert spec.params["robot"] in ROBOTS and spec.params["factor"] == 0.5
    assert sensor_args([spec]) == ["--fault", f"robot-sensor:{spec.params['robot']}:tg:low:"
                                   "factor=0.5"]
    with pytest.raises(ConfigError, match="unknown robot 'R9': use one of R1, R2, R3"):
        collect(["robot-sensor:R9:tg:nan"], None, ROBOTS, seed=1)
