"""The simulator (`qlacs sim`): the real cores under seeded fault schedules, deterministic to
the byte, every invariant held over thousands of schedules, planted bugs found and replayed."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import subprocess
import sys

import pytest
from conftest import REPO, wait_for

from deploy.sim import campaign as camp
from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.network import LOADED, Profile
from deploy.sim.schedule import parse, random_schedule
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine
from robot_agent.brain import Brain

MINE = load_mine("2ee")
#: Seeded schedules in CI, over the paper's mine (3 and 4 robots) and a generated one (issue 7
#: asks for at least 2,000 a run, in all); spread over the machine's cores.
CAMPAIGN_RUNS = int(os.environ.get("QLACS_SIM_RUNS", "2000"))
#: Beside the process tests (pytest -n 2), one core is theirs.
WORKERS = 1 if os.environ.get("PYTEST_XDIST_WORKER") else min(4, os.cpu_count() or 1)


def _sim(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy", "sim", *args], capture_output=True,
                          text=True, timeout=600, cwd=REPO, stdin=subprocess.DEVNULL,
                          env={**os.environ, **(env or {})})


def test_a_healthy_mission_holds_every_invariant_and_matches_the_optimum():
    out = simulate(SimSpec(mine=MINE, robots=3), [], seed=1)
    assert invariants.check(out, MINE, 1) == []
    r = out.report
    assert r["complete"] and r["makespan"] == 7.0 and r["duplicates"] == []
    assert set(out.codes.values()) == {0}


def test_the_same_seed_gives_the_same_event_log_in_another_process():
    """Byte for byte: the hashes do not depend on the process (its hash seed) or the run."""
    args = ("--robots", "4", "--runs", "30", "--seed", "7", "--json")
    a = _sim(*args, env={"PYTHONHASHSEED": "1"})
    b = _sim(*args, env={"PYTHONHASHSEED": "2"})
    assert a.returncode == 0, a.stdout + a.stderr
    sa, sb = json.loads(a.stdout), json.loads(b.stdout)
    assert sa["runs"] == 30 and sa["violations"] == 0
    assert len(set(sa["hashes"])) == 30  # each run its own schedule
    assert sa["hashes"] == sb["hashes"] and sa["campaign_hash"] == sb["campaign_hash"]


def test_a_random_schedule_depends_on_its_seed_alone():
    robots, rooms = ["R1", "R2", "R3"], list(MINE.rooms)
    assert random_schedule(5, robots, rooms, 3.0) == random_schedule(5, robots, rooms, 3.0)
    schedules = [random_schedule(s, robots, rooms, 3.0) for s in range(200)]
    assert len({repr(x) for x in schedules}) > 150
    for s in schedules:  # never every robot
        hit = {f.target for f in s if f.action in ("kill", "pause") and f.target in robots}
        assert len(hit) < len(robots)
        for f in s:
            assert parse(f.label) == f  # each fault replays from its text


def _part(runs: int, part: int) -> tuple[int, int]:
    """(first run, runs) of one of PARTS slices of a campaign of `runs`: run i keeps its seed
    whichever slice it is in, and the slices spread over the test workers evenly (one long
    campaign test, late, was the suite's tail)."""
    size = -(-runs // PARTS)
    return part * size, max(0, min(size, runs - part * size))


PARTS = 4


@pytest.mark.parametrize("part", range(PARTS))
@pytest.mark.parametrize("robots", [3, 4])
def test_seeded_schedules_on_the_paper_mine_break_no_invariant(robots, part):
    first, runs = _part(CAMPAIGN_RUNS * 2 // 5, part)
    c = camp.Campaign(spec=SimSpec(mine=MINE, robots=robots), runs=runs,
                      seed=1000 * robots + first, horizon_s=3.0, workers=WORKERS)
    bad = [r for r in camp.run(c) if r.violations]
    assert not bad, [(r.seed, r.violations, r.shrunk, camp.replay_command(c, r)) for r in bad]


@pytest.mark.parametrize("part", range(PARTS))
def test_seeded_schedules_on_a_generated_mine_break_no_invariant(part):
    # On a loaded host's network (`LOADED`), where deaths and last results race.
    mine = generate_mine("grid", 30, 2, 7)
    first, runs = _part(CAMPAIGN_RUNS // 5, part)
    c = camp.Campaign(spec=SimSpec(mine=mine, robots=4, profile=LOADED), runs=runs,
                      seed=1 + first, horizon_s=5.0, workers=WORKERS)
    bad = [r for r in camp.run(c) if r.violations]
    assert not bad, [(r.seed, r.violations, r.shrunk) for r in bad]


def test_the_slices_cover_every_run_once():
    for runs in (1, 7, CAMPAIGN_RUNS // 5, CAMPAIGN_RUNS * 2 // 5):
        covered: list[int] = []
        for part in range(PARTS):
            first, n = _part(runs, part)
            covered += range(first, first + n)
        assert covered == list(range(runs))


def test_a_planted_bug_is_found_within_200_seeds_and_replays(monkeypatch):
    """Flip one rule of the core: a robot no longer waits for a robot with an earlier visit
    of the room it stands in. The simulator finds the duplicate and replays it exactly."""
    monkeypatch.setattr(Brain, "blockers", lambda self, step: [])
    c = camp.Campaign(spec=SimSpec(mine=MINE, robots=3), runs=200, seed=1, horizon_s=3.0)
    found = next((r for r in camp.run(c) if r.violations), None)
    assert found is not None, "the planted bug went unnoticed"
    assert any(v.startswith("no duplicate") for v in found.violations)
    command = camp.replay_command(c, found)
    argv = shlex.split(command)
    assert argv[:4] == ["qlacs", "sim", "--replay", str(found.seed)]
    # The replay, in this process (the planted bug lives here), breaks the same invariant.
    replayed = [parse(x) for x in found.shrunk]
    out = simulate(c.spec, replayed, seed=found.seed)
    assert any(v.invariant == "no duplicate" for v in invariants.check(out, MINE, c.spec.seed))
    assert out.digest == simulate(c.spec, replayed, seed=found.seed).digest


def test_a_replay_command_carries_every_option_of_its_campaign():
    """Run through the command line, it replays the run to the byte: the network, the
    entrances and the planner too (it left out --net, and did not replay on a slow one)."""
    spec = SimSpec(mine=MINE, mine_spec="2ee", robots=3, entrances=("C", "F", "C"),
                   planner="paper", time_scale=0.3, time_budget_s=5.0,
                   profile=Profile.parse("latency=1.5,jitter=2,loss=0.01,lease=800"))
    c = camp.Campaign(spec=spec, runs=1, seed=4, faults="given",
                      given=(parse("kill:R2:after=1"),))
    (r,) = camp.run(c)
    command = shlex.split(camp.replay_command(c, r))
    assert Profile.parse(command[command.index("--net") + 1]) == spec.profile
    out = _sim(*command[2:])
    assert f"hash {r.digest}" in out.stdout, (command, out.stdout, out.stderr)


@pytest.mark.parametrize("args, says", [
    (("--fault", "kill:R9:at=1"), "'R9' is not a process of this mission"),
    (("--fault", "sensor:Z:tg:nan"), "room 'Z' is not in the mine"),
    (("--fault", "bogus:R1"), "unknown action 'bogus'"),
    (("--net", "loss=2"), "loss 2 is out of range"),
    (("--faults", "no-such-file.txt"), "cannot be read"),
    (("--engine", "dask"), "--engine dask needs --scheduler ADDRESS"),
])
def test_bad_input_is_one_line_naming_it(args, says):
    out = _sim("--robots", "2", *args)
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], out.stderr


@pytest.mark.parametrize("engine, scheduler, says", [
    ("ray", None, "--engine 'ray': use one of local, dask"),
    ("dask", None, "--engine dask needs --scheduler ADDRESS"),
    ("local", "tcp://127.0.0.1:1", "--scheduler is for --engine dask"),
])
def test_a_bad_engine_choice_is_refused_before_anything_runs(engine, scheduler, says):
    from deploy.sim import engines
    from qlacs_kernel.errors import ConfigError

    with pytest.raises(ConfigError, match=re.escape(says)):
        engines.check(engine, scheduler)


def test_the_dask_engine_gives_every_run_the_hash_it_has_here(monkeypatch):
    """A run's result does not depend on where it ran: the same campaign over a Dask cluster
    (in-process here) and in this process. Skipped without the `cluster` extra, which CI
    does not install (see pyproject.toml): run it with `pip install -e '.[test,cluster]'`."""
    distributed = pytest.importorskip("distributed")
    from deploy.sim import engines

    monkeypatch.setattr(engines, "DASK_CHUNK", 4)  # three tasks over two workers
    spec = SimSpec(mine=MINE, robots=3)
    here = list(camp.run(camp.Campaign(spec=spec, runs=12, seed=11)))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        there = list(camp.run(camp.Campaign(spec=spec, runs=12, seed=11, engine="dask",
                                            scheduler=cluster.scheduler_address)))
    assert [r.seed for r in there] == list(range(11, 23))
    assert [r.digest for r in there] == [r.digest for r in here]
    assert not any(r.violations for r in there)


def test_an_unreachable_dask_scheduler_is_an_error_naming_it(monkeypatch):
    pytest.importorskip("distributed")
    from deploy.sim import engines
    from qlacs_kernel.errors import ConfigError

    monkeypatch.setattr(engines, "CONNECT_TIMEOUT_S", 1)
    c = camp.Campaign(spec=SimSpec(mine=MINE, robots=2), engine="dask",
                      scheduler="tcp://127.0.0.1:9")
    with pytest.raises(ConfigError, match="tcp://127.0.0.1:9: no Dask scheduler reached"):
        list(camp.run(c))


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError), \
                    open(f"/proc/{entry}/stat") as f:
                if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry))
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            return f.read()
    except OSError:
        return ""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's parent-death signal")
def test_a_campaign_sent_sigterm_leaves_no_worker_running():
    """Killed or sent SIGTERM, a campaign's process runs no clean-up: its local workers went on
    with their chunks (hundreds of runs) under init. They die with it now."""
    import signal

    proc = subprocess.Popen([sys.executable, "-m", "deploy", "sim", "--runs", "2000",
                             "--workers", "2", "--robots", "3"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers = wait_for(  # (the deadlines are hang guards)
            lambda: (w := [c for c in _children(proc.pid) if "spawn_main" in _cmdline(c)])
            and len(w) == 2 and w, 60, "the campaign's two workers to start", every=0.2)
        # (At any point: one not yet past its initializer finds its parent gone there.)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)

        def left() -> list[int]:
            return [w for w in workers if os.path.exists(f"/proc/{w}")]

        wait_for(lambda: not left(), 30, lambda: f"workers {left()} to end with their campaign",
                 every=0.1)
    finally:
        proc.kill()
        proc.wait()
        for w in workers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(w, signal.SIGKILL)
