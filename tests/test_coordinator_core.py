"""The coordinator's sans-IO core driven by hand, event by event, without a process or a bus:
it plans once the robots and a sensors process are in, acks a result only after its store
write, marks a robot whose token vanished dead, fetches and republishes the survivors'
re-plan, finishes when every robot is out, aborts when the robots do not come, and a
restarted core recovers the mission from its store."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from conftest import REPO

from coordinator.core import LINGER_S, CoordinatorCore, CoordinatorSettings
from coordinator.plans import FETCH_PERIOD_S
from coordinator.service import RunStore, build_core
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.io.bus import BusSettings
from qlacs_kernel.io.shell import Shell
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.round_plan import round_plan

MINE = load_mine("2ee")
K = Keys("m1")
WALL0 = 1_700_000_000.0
#: The plan the core makes for R1 at F and R2 at C (seed 1): the rooms each inspects.
ROUTES = {"R1": ["F", "G", "E"], "R2": ["C", "B", "A", "D"]}


def _settings(tmp_path: Path, **kw) -> CoordinatorSettings:
    return CoordinatorSettings(mission="m1", bus=BusSettings(), mine=MINE, robots=2,
                               report=tmp_path / "report.json", join_timeout_s=10.0, **kw)


class Driver:
    """Feeds one core, keeps what it asked for, and applies its store writes (if a store
    is given) as the shell would: every Persist of a batch before anything else."""

    def __init__(self, core: CoordinatorCore, store=None) -> None:
        self.core, self.store, self.now = core, store, 0.0
        self.encoders: dict[str, p.Encoder] = {}
        self.actions = self._apply(core.start(self.now))

    def _apply(self, actions: list) -> list:
        if self.store is not None:
            with self.store.batch():
                for a in actions:
                    if isinstance(a, fx.Persist):
                        getattr(self.store, a.op)(*a.args)
        return actions

    def feed(self, event, at: float | None = None) -> list:
        self.now = self.now if at is None else at
        self.actions = self._apply(self.core.handle(event, self.now))
        return self.actions

    def send(self, rid: str, msg: p.Message, state: bool = False, at: float | None = None
             ) -> list:
        enc = self.encoders.setdefault(rid, p.Encoder(rid))
        key = K.robot_state(rid) if state else K.robot_event(rid)
        return self.feed(fx.Received(key, enc.encode(msg, 0.0)), at)

    def state(self, rid: str, entrance: str, epoch: int = 0, **kw) -> list:
        return self.send(rid, p.RobotState(
            robot=rid, pid=100, entrance=entrance, status=kw.pop("status", "waiting"),
            epoch=epoch, room=entrance, step=kw.pop("step", 0), cost=0.0, inspected=[],
            ignored=[], q={}, **kw), state=True)

    def at_end(self, rid: str) -> list:
        """The state a robot publishes as it shuts down: at the end of its walk (a shutdown
        is believed once its robot's states say so)."""
        walk = self.core.m.plans[-1].routes[rid] if self.core.m.plans else []
        return self.state(rid, "H", epoch=1, status="shutdown", step=len(walk))

    def alive(self, rid: str, up: bool = True, role: str = "robot", at: float | None = None
              ) -> list:
        return self.feed(fx.Liveliness(K.alive(role, rid), up), at)

    def inspected(self, rid: str, room: str, epoch: int = 1) -> list:
        # At the visit its plan gives it: a result for another step is refused (issue 17).
        walk = [x[0] for x in self.core.m.plans[-1].routes[rid]] if self.core.m.plans else []
        step = walk.index(room) if room in walk else 0
        return self.send(rid, p.RoomInspected(robot=rid, room=room, epoch=epoch, step=step,
                                              cost=1.0, verdict="safe", reasons=[],
                                              readings={"ch4": 0.1}, q=50.0))

    def shutdown(self, rid: str, entrance: str) -> list:
        self.at_end(rid)
        return self.send(rid, p.RobotShutdown(
            robot=rid, pid=100, entrance=entrance, exit=entrance, path=[entrance, "H"],
            inspected=ROUTES[rid], ignored=[], cost=5.0, q_values={}, rss_bytes=1,
            learning_bytes=1))


def of(kind: type, actions: list) -> list:
    return [a for a in actions if isinstance(a, kind)]


def persists(actions: list, op: str) -> list[tuple]:
    return [a.args for a in of(fx.Persist, actions) if a.op == op]


def puts(actions: list, key: str) -> list[p.Message]:
    return [p.decode(a.payload).msg for a in of(fx.Put, actions) if a.key == key]


def planned(tmp_path: Path, store=None, **kw) -> Driver:
    """A core that has planned: both robots and a sensors process are in."""
    d = Driver(CoordinatorCore(_settings(tmp_path, **kw), wall0=WALL0, pid=42), store)
    for rid, entrance in (("R1", "F"), ("R2", "C")):
        d.alive(rid)
        d.state(rid, entrance)
    d.alive("main", role="sensors")
    assert d.core.m.phase == "planning" and d.core.wake_at == d.now
    d.feed(fx.Wake())
    assert puts(d.actions, K.plan), "no plan published"
    return d


# -- tests -----------------------------------------------------------------------------------


def test_it_declares_its_token_and_offers_the_plan_and_the_snapshot(tmp_path):
    d = Driver(CoordinatorCore(_settings(tmp_path), wall0=WALL0))
    assert fx.Declare(K.alive("coordinator", "main")) in d.actions
    assert fx.Offer(K.plan, fixed=True) in d.actions and fx.Offer(K.snapshot) in d.actions
    assert {a.key for a in of(fx.Subscribe, d.actions)} >= {K.robot_states, K.robot_events}
    assert persists(d.actions, "save_meta")[0][0]["started_at"] == WALL0
    answer = of(fx.Answer, d.feed(fx.Asked(7, K.snapshot)))
    assert answer and answer[0].qid == 7
    assert p.decode(answer[0].payload, expect=p.Snapshot).msg.phase == "joining"


def test_it_plans_once_every_robot_and_a_sensors_process_are_in(tmp_path):
    d = Driver(CoordinatorCore(_settings(tmp_path), wall0=WALL0))
    d.state("R1", "F")
    assert not puts(d.actions, K.plan)
    d.state("R2", "C")
    assert not puts(d.actions, K.plan), "planned without a sensors process"
    d.alive("main", role="sensors", at=1.0)
    assert not puts(d.actions, K.plan) and d.core.m.phase == "planning"
    assert d.core.wake_at == 1.0  # planned: published with what comes next, or at once
    (plan,) = puts(d.feed(fx.Wake(), at=1.25), K.plan)  # the planner took 0.25 s
    assert plan.epoch == 1 and sorted(plan.routes) == ["R1", "R2"]
    assert [room for room, _ in plan.routes["R1"]][1:-1] == ROUTES["R1"][1:] + ["F"]
    assert plan.made_at == WALL0 + 1.25 and d.core.m.plan_at == plan.made_at
    (saved,) = persists(d.actions, "save_plan")
    assert saved[0] == 1 and fx.Serve(K.plan, saved[1]) in d.actions
    assert d.core.m.phase == "running"
    assert d.core.wake_at == pytest.approx(d.core.mission_deadline)


def test_a_result_is_acked_after_its_store_write_and_a_resend_is_stored_once(tmp_path):
    d = planned(tmp_path)
    acts = d.inspected("R1", "F")
    kinds = [type(a) for a in acts]
    write = next(i for i, a in enumerate(acts) if isinstance(a, fx.Persist)
                 and a.op == "add_result")
    ack = next(i for i, a in enumerate(acts) if isinstance(a, fx.Put) and a.key == K.ack("R1"))
    assert write < ack, kinds
    assert persists(acts, "add_result")[0][:2] == ("F", "R1")
    assert puts(acts, K.ack("R1")) == [p.Ack(robot="R1", rooms=["F"], final=False)]
    again = d.inspected("R1", "F")  # a re-send: acked again, stored once
    assert not persists(again, "add_result")
    assert puts(again, K.ack("R1"))[0].rooms == ["F"]
    # An ack says all it acknowledges, and unacknowledged results are sent again: it may be
    # dropped by a congested link (`fx.Put.latest`), and never holds up the bus (issue 16).
    assert acts[ack].latest and all(a.latest for a in again if isinstance(a, fx.Put)
                                    and a.key == K.ack("R1"))


class _Recorder:
    """A session and a store that write into one log, to see the order the shell keeps."""

    def __init__(self) -> None:
        self.log: list[str] = []

    def put(self, key: str, payload: bytes, **kw) -> None:
        self.log.append(f"put {key}")

    def batch(self):
        rec = self

        class Batch:
            def __enter__(self):
                rec.log.append("begin")

            def __exit__(self, *exc):
                rec.log.append("commit")

        return Batch()

    def __getattr__(self, op: str):
        return lambda *args: self.log.append(op)


def test_the_shell_commits_the_result_before_the_ack_leaves(tmp_path):
    d = planned(tmp_path)
    rec = _Recorder()
    shell = Shell(rec, _NoStop(), store=rec)  # type: ignore[arg-type]
    shell.execute(d.inspected("R1", "F"))
    shell._sender.close(5.0)  # puts leave from the shell's sender thread: let them
    assert rec.log.index("commit") < rec.log.index(f"put {K.ack('R1')}")
    assert rec.log.index("add_result") < rec.log.index("commit")


class _NoStop:
    def on_set(self, waker) -> None:
        pass


def test_a_vanished_token_marks_the_robot_dead_and_logs_it_lost(tmp_path):
    d = planned(tmp_path)
    acts = d.alive("R2", up=False)
    assert d.core.m.robots["R2"].status == "dead"
    lost = [args for args in persists(acts, "add_event") if args[0] == "lost"]
    assert lost and lost[0][2]["robot"] == "R2"
    assert [args[1]["status"] for args in persists(acts, "save_robot")] == ["dead"]
    assert any(isinstance(a, fx.Log) and "R2 lost" in a.text for a in acts)
    assert not persists(d.alive("R2", up=False), "add_event")  # once


def commit(rid: str, base: p.Plan, dead: list[str], step: int = 0, inspected=()) -> bytes:
    """`rid`'s re-plan commit on `base`, standing at `step` of its route, as it sends it."""
    room, cost = base.routes[rid][step]
    return p.Encoder(rid).encode(p.ReplanCommit(
        robot=rid, base_epoch=base.epoch, dead=dead, step=step, room=room, cost=cost,
        inspected=list(inspected), detected={r: WALL0 + 1 for r in dead}), WALL0)


def replan_of(d: Driver, by: str, dead: list[str], base: p.Plan | None = None) -> p.Plan:
    """The plan survivors compute on `base` (the core's newest) after `dead` died."""
    base = base or d.core.m.plans[-1]
    live = [r for r in base.routes if r not in dead]
    return round_plan(base, [commit(r, base, [x for x in dead if x in base.routes])
                             for r in live], MINE, by=by, made_at=WALL0 + base.epoch + 2)


def test_a_replan_is_fetched_from_the_robots_and_republished(tmp_path):
    d = planned(tmp_path)
    d.alive("R2", up=False)
    acts = d.state("R1", "F", epoch=2, status="moving")
    (query,) = of(fx.Query, acts)
    assert query.key == K.robot_plans
    replan = replan_of(d, "R1", ["R2"])
    payload = p.Encoder("R1").encode(replan, WALL0 + 3)
    assert not puts(d.feed(fx.Reply(query.tag, K.robot_plan("R1"), payload)), K.plan)
    assert not of(fx.Exit, d.actions)
    acts = d.feed(fx.QueryDone(query.tag))
    (published,) = of(fx.Put, [a for a in acts if getattr(a, "key", "") == K.plan])
    env = p.decode(published.payload, expect=p.Plan)
    assert env.sender == "coordinator" and env.msg.epoch == 2 and env.msg.by == "R1"
    assert env.msg.commits == replan.commits  # every receiver can check it again
    assert fx.Serve(K.plan, published.payload) in acts
    assert persists(acts, "save_plan")[0][:2] == (2, payload)
    assert d.core.m.plans[-1].epoch == 2


def test_every_newer_epoch_a_fetch_brings_is_recorded_in_order(tmp_path):
    """One robot still serves epoch 2 while another follows 3: both are recorded and
    published, 2 then 3 (the report said 1 -> 3: only the newest was kept)."""
    d = planned(tmp_path)
    d.alive("R2", up=False)
    (query,) = of(fx.Query, d.state("R1", "F", epoch=3, status="moving"))
    two = replan_of(d, "R1", ["R2"])
    three = replan_of(d, "R1", [], base=two)
    for plan in (three, two):
        d.feed(fx.Reply(query.tag, K.robot_plan("R1"), p.Encoder("R1").encode(plan, WALL0)))
    acts = d.feed(fx.QueryDone(query.tag))
    assert [args[0] for args in persists(acts, "save_plan")] == [2, 3]
    assert [m.epoch for m in puts(acts, K.plan)] == [2, 3]
    assert [plan.epoch for plan in d.core.m.plans] == [1, 2, 3]


def test_no_reply_to_a_fetch_means_asking_again_later(tmp_path):
    d = planned(tmp_path)
    (query,) = of(fx.Query, d.state("R1", "F", epoch=2, status="moving"))
    assert not of(fx.Query, d.state("R1", "F", epoch=2, status="moving"))  # one at a time
    d.feed(fx.QueryDone(query.tag), at=0.1)
    assert d.core.wake_at == pytest.approx(FETCH_PERIOD_S)
    (again,) = of(fx.Query, d.feed(fx.Wake(), at=FETCH_PERIOD_S))
    assert again.tag != query.tag


def _everything_inspected(d: Driver) -> None:
    for rid, rooms in ROUTES.items():
        for room in rooms:
            d.inspected(rid, room)
    d.shutdown("R1", "F")
    d.shutdown("R2", "C")


def test_it_finishes_with_exit_0_once_every_robot_is_out(tmp_path):
    d = planned(tmp_path)
    _everything_inspected(d)
    acts = d.actions
    assert puts(acts, K.ack("R2"))[-1].final
    (report,) = puts(acts, K.report)
    assert report.report["complete"] and report.report["coordinator_pid"] == 42
    assert persists(acts, "write_report") == [(report.report, tmp_path / "report.json")]
    assert [args[0] for args in persists(acts, "add_event")][-1] == "finished"
    # Both robots are still up: it stays until they have left, or for LINGER_S.
    assert not of(fx.Exit, acts) and d.core.wake_at == pytest.approx(d.now + LINGER_S)
    assert not of(fx.Exit, d.alive("R1", up=False))
    assert d.core.m.robots["R1"].status == "shutdown"  # a robot out is not lost
    assert of(fx.Exit, d.alive("R2", up=False)) == [fx.Exit(0)]
    assert d.feed(fx.Wake()) == []


def test_lingering_ends_after_its_time_even_if_a_robot_stays(tmp_path):
    d = planned(tmp_path)
    _everything_inspected(d)
    end = d.now + LINGER_S
    assert not of(fx.Exit, d.feed(fx.Wake(), at=end - 0.1))
    assert of(fx.Exit, d.feed(fx.Wake(), at=end)) == [fx.Exit(0)]


def test_it_aborts_when_the_robots_do_not_join_in_time(tmp_path):
    d = Driver(CoordinatorCore(_settings(tmp_path), wall0=WALL0))
    d.state("R1", "F")
    d.alive("main", role="sensors")
    assert d.core.wake_at == 10.0
    assert not of(fx.Exit, d.feed(fx.Wake(), at=9.9))
    acts = d.feed(fx.Wake(), at=10.0)
    (abort,) = puts(acts, K.control)
    assert "only 1 of 2 robot(s) joined within 10 s (R1)" in abort.reason
    assert of(fx.Exit, acts) == [fx.Exit(3)]
    (report,) = puts(acts, K.report)
    assert report.report["aborted"] == abort.reason and not report.report["complete"]
    assert report.report["finished_at"] == "2023-11-14T22:13:30Z"  # WALL0 + 10 s


def test_a_stop_aborts_at_once_and_a_kill_fault_crashes(tmp_path):
    d = planned(tmp_path)
    acts = d.feed(fx.Interrupt())
    assert "stopped by a signal" in puts(acts, K.control)[0].reason
    assert of(fx.Exit, acts) == [fx.Exit(3)]
    d = planned(tmp_path)
    kill = p.Encoder("launcher").encode(p.Fault(action="kill", target="coordinator",
                                                params={}), 0.0)
    assert d.feed(fx.Received(K.fault("coordinator"), kill)) == [fx.Crash()]
    assert d.inspected("R1", "F") == []


def test_a_bad_message_is_counted_and_logged_once(tmp_path):
    d = planned(tmp_path)
    for _ in range(2):
        acts = d.feed(fx.Received(K.robot_event("R1"), b"garbage"))
    assert not of(fx.Log, acts) and sum(d.core.rejected.values()) == 2


def test_a_restarted_core_recovers_the_mission_from_its_store(tmp_path):
    s = _settings(tmp_path)
    with RunStore.open(tmp_path / "mission.db", "m1") as store:
        d = planned(tmp_path, store)
        d.inspected("R1", "F")
        d.inspected("R2", "C")
    with RunStore.open(tmp_path / "mission.db", "m1") as store:
        core = build_core(s, store, wall0=WALL0 + 100)
        d = Driver(core, store)
        serve = d.actions.index(fx.Serve(K.plan, store.plans()[0][1]))
        assert serve < d.actions.index(fx.Offer(K.plan, fixed=True))
        assert any("recovered mission m1" in a.text for a in of(fx.Log, d.actions))
        assert core.m.stored_rooms("R1") == ["F"] and core.m.phase == "running"
        assert of(fx.Query, d.actions) or d.core.wake_at is not None
        d.alive("R1")  # R2 does not come back within the grace
        acts = d.feed(fx.Wake(), at=s.recover_grace_s)
        assert core.m.robots["R2"].status == "dead" and core.m.robots["R1"].status == "active"
        assert [args[1]["status"] for args in persists(acts, "save_robot")] == ["dead"]


def test_the_files_of_the_run_are_written_once_the_finish_is_committed(tmp_path):
    with RunStore.open(tmp_path / "mission.db", "m1") as store:
        d = planned(tmp_path, store)
        _everything_inspected(d)
    assert (tmp_path / "report.json").is_file()
    lines = (tmp_path / "events.jsonl").read_text().splitlines()
    assert '"kind":"finished"' in lines[-1]


_CORE = ("core.py", "intake.py", "plans.py", "mission.py", "report.py", "settings.py", "claims.py")
_IO = {"time", "os", "threading", "signal", "resource", "socket", "subprocess", "zenoh",
       "sqlite3", "qlacs_kernel.io.bus", "qlacs_kernel.io.shell", "coordinator.service"}


@pytest.mark.parametrize("name", _CORE)
def test_the_core_imports_nothing_that_does_io(name):
    tree = ast.parse((REPO / "coordinator" / name).read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module
                 and not _type_only(tree, node)}
    assert not imported & _IO


def _type_only(tree: ast.Module, node: ast.ImportFrom) -> bool:
    """An import under ``if TYPE_CHECKING:``."""
    return any(isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING"
               and node in n.body for n in ast.walk(tree))
