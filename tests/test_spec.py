"""One mission spec for `qlacs run` and `qlacs launch`: the same options give every role the
same arguments, the same fleet the same lease, and a bad value is refused once, on one line,
by whichever command was given it. No process is started (the roles' own command lines parse
the arguments, to show each role takes them as meant)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import typer
from typer.main import get_command

from coordinator import cli as coordinator_cli
from deploy import launcher, remote
from deploy.cli_mission import run as run_command
from deploy.inventory import load_inventory
from deploy.spec import MissionSpec, Placement, SpecError, fleet_lease_ms, role_args
from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fault_specs import parse_fault
from robot_agent import cli as agent_cli
from sensor_sim import cli as sensors_cli

#: role -> its own command line (what `python -m PACKAGE` runs)
ROLE_COMMANDS = {"coordinator": coordinator_cli.command, "sensors": sensors_cli.command,
                 "robot": agent_cli.command}
#: Where a process runs, not what the mission is: these differ between run and launch.
PLACEMENT = {"connect", "listen", "report", "client"}


def parse(command, args: list[str]) -> dict:
    """The values a command's options take from `args` (nothing is run)."""
    app = typer.Typer()
    app.command()(command)
    with get_command(app).make_context("qlacs", list(args)) as ctx:
        return dict(ctx.params)


def mission_options(params: dict) -> dict:
    return {k: v for k, v in params.items() if k not in PLACEMENT}


def inventory(tmp_path: Path, mission: str = "", robots: str = 'R1 = "a"\nR2 = "a"\n',
              roles: str = 'rendezvous = "a"\ncoordinator = "a"\nsensors = "a"\n') -> Path:
    path = tmp_path / "hosts.toml"
    path.write_text(f'[mission]\n{mission}\n[hosts.a]\naddress = "10.0.0.1"\n'
                    f'[hosts.b]\naddress = "10.0.0.2"\n[roles]\n{roles}\n[robots]\n{robots}')
    return path


def run_procs(s: launcher.RunSettings, entrances: dict[str, str]) -> dict:
    s = s.with_mission()
    return launcher.commands(s, "tcp/127.0.0.1:7447", Path("report.json"), entrances)


def launch_procs(inv: remote.Inventory, **options) -> dict:
    return remote.commands(inv, replace(inv.spec, **options).with_mission())


OPTIONS = dict(mine="2ee", planner="paper", seed=7, time_scale=0.25, lease_ms=1500)


def test_run_and_launch_give_every_role_the_same_mission_arguments(tmp_path):
    inv = load_inventory(inventory(tmp_path, "\n".join(
        f"{k} = {v!r}".replace("'", '"') for k, v in OPTIONS.items()),
        robots='R1 = "a"\nR2 = { host = "b", entrance = "C" }\n'))
    ran = run_procs(launcher.RunSettings(robots=2, mission="m1", **OPTIONS),
                    {"R1": "F", "R2": "C"})
    launched = launch_procs(inv, mission="m1")
    assert [n for n in launched if n != "rendezvous"] == list(ran)
    for name, (module, args) in ran.items():
        host, role, l_module, l_args = launched[name]
        assert module == l_module
        here, there = parse(ROLE_COMMANDS[role], args), parse(ROLE_COMMANDS[role], l_args)
        if name == "R1":  # run gives every robot its room; launch only those the inventory names
            assert here.pop("entrance") == "F" and there.pop("entrance") is None
        assert mission_options(here) == mission_options(there), name
        assert list(there["listen"]) == [f"tcp/{inv.hosts[host].address}:0"]
        assert list(here["connect"]) == ["tcp/127.0.0.1:7447"]
        assert list(there["connect"]) == [inv.rendezvous()]
    coordinator = parse(coordinator_cli.command, ran["coordinator"][1])
    assert (coordinator["planner"], coordinator["seed"], coordinator["lease_ms"]) == (
        "paper", 7, 1500)
    robot = parse(agent_cli.command, ran["R2"][1])
    assert (robot["time_scale"], robot["entrance"], robot["robot"]) == (0.25, "C", "R2")


def test_every_mission_option_reaches_the_processes_of_a_run():
    s = launcher.RunSettings(
        mine="2ee", robots=3, planner="paper", seed=5, time_scale=0.5, mission="m2",
        skip_unreachable=True, lease_ms=1200, timeout_s=99.0, join_timeout_s=12.0,
        clock="sim", faults=(parse_fault("sensor:E:tg:nan"),), topology="routed")
    procs = run_procs(s, {"R1": "F", "R2": "C", "R3": "C"})
    c = parse(coordinator_cli.command, procs["coordinator"][1])
    assert {k: c[k] for k in ("mine", "robots", "planner", "seed", "skip_unreachable",
                              "lease_ms", "timeout", "join_timeout", "clock", "mission")} == {
        "mine": "2ee", "robots": 3, "planner": "paper", "seed": 5, "skip_unreachable": True,
        "lease_ms": 1200, "timeout": 99.0, "join_timeout": 12.0, "clock": "sim",
        "mission": "m2"}
    sensors = parse(sensors_cli.command, procs["sensors"][1])
    assert list(sensors["fault"]) == ["E:tg:nan"] and sensors["seed"] == 5
    r = parse(agent_cli.command, procs["R3"][1])
    assert (r["time_scale"], r["join_timeout"], r["client"], r["clock"]) == (0.5, 12.0, True,
                                                                             "sim")


def test_the_defaults_are_written_once():
    """The spec, `qlacs run` and every role's own command line default to the same values."""
    spec = MissionSpec()
    run = parse(run_command, [])
    assert (run["mine"], run["robots"], run["planner"], run["seed"], run["time_scale"],
            run["timeout"], run["clock"]) == (
        spec.mine, spec.robots, spec.planner, spec.seed, spec.time_scale, spec.timeout_s,
        spec.clock)
    robot = parse(agent_cli.command, ["--id", "R1", "--mission", "m"])
    assert (robot["time_scale"], robot["join_timeout"], robot["lease_ms"]) == (
        defaults.TIME_SCALE, defaults.JOIN_TIMEOUT_S, defaults.LEASE_MS)
    c = parse(coordinator_cli.command, ["--mission", "m"])
    assert (c["mine"], c["robots"], c["planner"], c["seed"], c["timeout"],
            c["join_timeout"]) == (spec.mine, spec.robots, spec.planner, spec.seed,
                                   spec.timeout_s, spec.join_timeout_s)
    assert parse(sensors_cli.command, ["--mission", "m"])["seed"] == spec.seed


def test_the_same_fleet_gets_the_same_lease_from_run_and_launch(tmp_path, monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 1)  # 4 robots per second of lease
    nine = "".join(f'R{i} = "a"\n' for i in range(1, 10))
    for robots, lease in (('R1 = "a"\n', 1000), (nine, 3000)):
        inv = load_inventory(inventory(tmp_path, robots=robots))
        n = len(inv.robots)
        ran = run_procs(launcher.RunSettings(robots=n, mission="m"),
                        {f"R{i}": "F" for i in range(1, n + 1)})
        launched = launch_procs(inv, mission="m")
        leases = {parse(ROLE_COMMANDS[role], args)["lease_ms"]
                  for host, role, module, args in launched.values() if role != "rendezvous"}
        leases |= {parse(ROLE_COMMANDS["robot" if name.startswith("R") else name],
                         args)["lease_ms"] for name, (module, args) in ran.items()}
        assert leases == {lease} == {fleet_lease_ms(n)}, robots
        rendezvous = launched["rendezvous"][3]
        assert rendezvous[rendezvous.index("--lease-ms") + 1] == str(lease)
    # The policy counts the robots of the busiest host: seven robots over two hosts (4 + 3)
    split = "".join(f'R{i} = "{"a" if i <= 4 else "b"}"\n' for i in range(1, 8))
    assert load_inventory(inventory(tmp_path, robots=split)).spec.lease() == 1000
    # and a lease given is every process's, in both
    inv = load_inventory(inventory(tmp_path, "lease_ms = 3000", robots=nine))
    assert inv.spec.lease() == launcher.RunSettings(robots=9, lease_ms=3000).lease() == 3000


BAD = [  # spec field, bad value, the `qlacs run` option, the inventory line, what is wrong
    ("time_scale", -1.0, ["--time-scale", "-1"], "time_scale = -1.0", "must be 0 or more"),
    ("planner", "best", ["--planner", "best"], 'planner = "best"', "use one of minmax, paper"),
    ("lease_ms", 5, ["--lease-ms", "5"], "lease_ms = 5", "use 100 to 600000 milliseconds"),
]


@pytest.mark.parametrize("field, value, option, line, why", BAD, ids=[b[0] for b in BAD])
def test_a_bad_value_is_refused_by_the_spec_for_run_and_launch(tmp_path, field, value,
                                                               option, line, why):
    for make in (MissionSpec, launcher.RunSettings):
        with pytest.raises(SpecError, match=why) as err:
            make(**{field: value})
        assert err.value.field == field
    with pytest.raises(ConfigError) as err:
        load_inventory(inventory(tmp_path, line))
    shown = repr(value) if isinstance(value, str) else str(value)
    assert str(err.value) == f"inventory {tmp_path / 'hosts.toml'}: {field} {shown}: {why}"


@pytest.mark.parametrize("field, value, option, line, why", BAD, ids=[b[0] for b in BAD])
@pytest.mark.parametrize("command", ["run", "launch"])
def test_a_bad_value_is_one_line_exit_2(tmp_path, command, field, value, option, line, why):
    args = option if command == "run" else ["--inventory", str(inventory(tmp_path, line))]
    out = subprocess.run([sys.executable, "-m", "deploy", command, *args],
                         capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stdout == "" and out.stderr.count("\n") == 1, out.stderr
    assert out.stderr.startswith("qlacs: error: ") and why in out.stderr, out.stderr
    label = option[0] if command == "run" else f"inventory {tmp_path / 'hosts.toml'}: {field}"
    assert label in out.stderr


def test_launch_refuses_what_run_refuses(tmp_path):
    """The checks of a launch's CLI options are the spec's too (a mission id, a timeout)."""
    inv = load_inventory(inventory(tmp_path))
    with pytest.raises(SpecError, match="--timeout 0.0: must be more than 0 seconds"):
        remote.launch(inv, print, None, mission="m", timeout_s=0.0)
    with pytest.raises(ConfigError, match="mission id 'a b' is not a valid id"):
        remote.launch(inv, print, None, mission="a b")


def test_role_args_name_every_role():
    spec = MissionSpec(mission="m")
    with pytest.raises(ValueError, match="role 'pilot'"):
        role_args(spec, "pilot", Placement(connect=()))
    with pytest.raises(ValueError, match="mission id"):
        role_args(MissionSpec(), "sensors", Placement(connect=()))
    module, args = role_args(spec, "rendezvous", Placement(connect=("tcp/a:1",),
                                                          listen="tcp/b:2"))
    assert module == "deploy" and args == ["router", "--listen", "tcp/b:2", "--lease-ms",
                                           "1000", "--connect", "tcp/a:1"]


def test_checks_that_need_the_mine_are_the_specs_too(tmp_path):
    """Faults on the simulated clock, a sensor fault's room and the entrances: refused by the
    spec, for `qlacs run` and for each run of `qlacs experiment`, before any process starts."""
    from deploy import experiment as exp
    from qlacs_kernel.mine_io import load_mine

    mine = load_mine("2ee")
    with pytest.raises(ConfigError, match="needs --clock wall"):
        launcher.RunSettings(clock="sim", faults=(parse_fault("drop:R1:for=1"),))
    with pytest.raises(ConfigError, match="room 'Z' is not in mine"):
        MissionSpec(faults=(parse_fault("sensor:Z:tg:nan"),)).check_mine(mine)
    with pytest.raises(ConfigError, match="1 room\\(s\\) for 2 robot\\(s\\)"):
        MissionSpec(entrances=("F",)).check_mine(mine)
    assert MissionSpec(robots=3, entrances=("F", "C", "C")).check_mine(mine) == {
        "R1": "F", "R2": "C", "R3": "C"}
    with pytest.raises(ConfigError, match="needs --clock wall"):
        exp.prepare(exp.Settings(out=tmp_path / "e", clock="sim", faults=("drop:R1:for=1",)))
    assert not (tmp_path / "e").exists()


def test_a_fleet_is_refused_when_it_does_not_fit_unless_forced():
    """More robots than rooms, or beyond the memory (41 MB a robot): refused, named by the
    option; `--force` starts it anyway. The busiest host's robots count."""
    spec = MissionSpec(robots=8)
    with pytest.raises(SpecError, match="more robots than the mine's 7 room"):
        spec.check_fleet(7, None)
    need = (100 * defaults.ROBOT_RSS_MB + defaults.MISSION_RSS_MB) * 1_000_000
    big = MissionSpec(robots=100)
    big.check_fleet(500, need)
    with pytest.raises(SpecError, match="at most 99 robots fit") as err:
        big.check_fleet(500, need - 1)
    assert str(err.value).startswith("--robots 100: needs about 4.3 GB")
    replace(big, force=True).check_fleet(7, 1)
    MissionSpec(robots=100, robots_per_host=10).check_fleet(500, need // 5)


def test_minus_vv_makes_every_process_log_at_debug():
    """`-vv` reaches every role's command line (each logs every event and put); `-v` and
    none leave their logs at INFO."""
    here = Placement(connect=("tcp/127.0.0.1:7447",), robot="R1")
    for verbose, extra in ((0, []), (1, []), (2, ["-vv"])):
        spec = MissionSpec(verbose=verbose).with_mission()
        for role in ("rendezvous", "coordinator", "sensors", "robot"):
            _, args = role_args(spec, role, here)
            assert [a for a in args if a.startswith("-v")] == extra, (role, args)


def test_a_secure_launch_gives_each_host_its_own_certificates(tmp_path):
    inv = load_inventory(inventory(tmp_path, 'secure = "/certs"',
                                   robots='R1 = "a"\nR2 = "b"\nR3 = "b"\n'))
    procs = launch_procs(inv, mission="m1")
    for name, (host, _role, _module, args) in procs.items():
        assert args[args.index("--secure") + 1] == f"certs-{host}", name
    assert remote.cert_names(procs) == {"a": ["rendezvous", "coordinator", "sensors", "R1"],
                                        "b": ["R2", "R3"]}


def test_help_says_where_the_logs_are():
    """In this process (help starts nothing; it was a process test of 3 commands, 25 s)."""
    from typer.testing import CliRunner

    from deploy.cli import app

    runner = CliRunner()
    for command in ("run", "launch"):
        out = runner.invoke(app, [command, "--help"])
        assert out.exit_code == 0 and "RUN_DIR/logs/" in out.stdout, out.stdout
        assert "-vv" in out.stdout
    out = runner.invoke(app, ["sensors", "--help"])
    assert "publishes its report" in " ".join(out.stdout.split())
