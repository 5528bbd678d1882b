"""The mission store: every table round-trips and survives a reopen, re-sends are stored once,
a batch is one transaction, a file that is not this mission's store is refused with a clear
message, and a store SIGKILLed mid-write keeps every batch it had committed."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO

from coordinator.store import MissionStore
from qlacs_kernel.errors import ConfigError

RECORD = {"verdict": "unsafe", "reasons": ["ch4 1.6 >= 1.5"], "epoch": 1, "step": 3,
          "readings": {"ch4": 1.6, "co": None}, "cost": 4.5, "at": 1700000000.25}


def _open(tmp_path: Path, mission: str = "m1", **kw) -> MissionStore:
    return MissionStore.open(tmp_path / "run" / "mission.sqlite", mission, **kw)


def test_every_table_round_trips_and_survives_a_reopen(tmp_path):
    meta = {"mission": "m1", "mine": "2ee", "planner": "minmax", "seed": 1, "expected": 2,
            "started_at": 1700000000.0}
    with _open(tmp_path) as store:  # also creates the run directory
        assert store.meta() is None and store.latest_plan() is None
        store.save_meta(meta)
        store.save_plan(1, b"\x93plan-1", {"at": 1.0, "by": "coordinator", "dead": []})
        store.save_plan(2, b"\x93plan-2", {"at": 2.0, "by": "coordinator", "dead": ["R2"]})
        store.add_result("E", "R1", RECORD)
        store.add_result("A", "R2", RECORD | {"verdict": "safe"})
        store.save_robot("R2", {"status": "active", "pid": 12, "host": "h", "entrance": "C"})
        store.save_robot("R1", {"status": "active", "pid": 11, "final": None})
        store.add_event("death", 5.5, {"robot": "R2", "room": "B"})
        store.add_event("replan", 6.0, {"epoch": 2})
    with _open(tmp_path) as store:
        assert store.meta() == meta
        assert store.plans() == [(1, b"\x93plan-1", {"at": 1.0, "by": "coordinator", "dead": []}),
                                 (2, b"\x93plan-2", {"at": 2.0, "by": "coordinator",
                                                     "dead": ["R2"]})]
        assert store.latest_plan() == store.plans()[-1]
        assert store.results() == [("E", "R1", RECORD), ("A", "R2", RECORD | {"verdict": "safe"})]
        assert store.robots() == {"R2": {"status": "active", "pid": 12, "host": "h",
                                         "entrance": "C"},
                                  "R1": {"status": "active", "pid": 11, "final": None}}
        assert list(store.robots()) == ["R2", "R1"]  # first-saved order
        assert store.events() == [("death", 5.5, {"robot": "R2", "room": "B"}),
                                  ("replan", 6.0, {"epoch": 2})]


def test_a_resent_result_is_stored_once_and_the_first_record_kept(tmp_path):
    with _open(tmp_path) as store:
        assert store.add_result("E", "R1", RECORD)
        assert not store.add_result("E", "R1", RECORD | {"verdict": "safe"})  # a re-send
        assert store.add_result("E", "R2", RECORD)  # another robot: a duplicate inspection
        assert store.results() == [("E", "R1", RECORD), ("E", "R2", RECORD)]


def test_a_plan_epoch_saved_twice_keeps_the_first(tmp_path):
    with _open(tmp_path) as store:
        assert store.save_plan(1, b"first", {"by": "a"})
        assert not store.save_plan(1, b"second", {"by": "b"})
        assert store.plans() == [(1, b"first", {"by": "a"})]


def test_save_robot_merges_fields(tmp_path):
    with _open(tmp_path) as store:
        store.save_robot("R1", {"status": "active", "pid": 11, "entrance": "F"})
        store.save_robot("R1", {"status": "dead", "died_at": 9.5})
        assert store.robots() == {"R1": {"status": "dead", "pid": 11, "entrance": "F",
                                         "died_at": 9.5}}


def test_a_batch_commits_at_its_end_and_single_writes_at_once(tmp_path):
    with _open(tmp_path) as store:
        reader = sqlite3.connect(store.path)
        count = lambda: reader.execute("SELECT count(*) FROM results").fetchone()[0]  # noqa: E731
        try:
            store.add_result("A", "R1", RECORD)
            assert count() == 1
            with store.batch():
                store.add_result("B", "R1", RECORD)
                store.add_result("C", "R1", RECORD)
                assert count() == 1 and len(store.results()) == 3
            assert count() == 3
        finally:
            reader.close()


def test_a_batch_that_raises_stores_nothing(tmp_path):
    with _open(tmp_path) as store:
        with pytest.raises(RuntimeError), store.batch():
            store.add_result("A", "R1", RECORD)
            raise RuntimeError("handler failed")
        assert store.results() == []
        assert store.add_result("A", "R1", RECORD)  # usable afterwards


def test_ten_thousand_results_in_one_batch_well_under_a_second(tmp_path):
    with _open(tmp_path) as store:
        start = time.perf_counter()
        with store.batch():
            for i in range(10_000):
                store.add_result(f"room{i}", "R1", RECORD)
        assert time.perf_counter() - start < 1.0
        assert len(store.results()) == 10_000


def _sqlite_db_of_another_app(path: Path) -> None:
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE notes (text TEXT)")
    db.commit()
    db.close()


@pytest.mark.parametrize("write, problem", [
    (lambda p: p.write_bytes(os.urandom(4096)), "not an SQLite database"),
    (lambda p: p.write_text(json.dumps({"mission": "m1", "results": []})),
     "not an SQLite database"),
    (_sqlite_db_of_another_app, "an SQLite database, but not a QLACS mission store"),
], ids=["garbage", "json", "other-sqlite"])
def test_a_file_that_is_not_a_store_is_refused_and_left_alone(tmp_path, write, problem):
    path = tmp_path / "mission.sqlite"
    write(path)
    before = path.read_bytes()
    with pytest.raises(ConfigError) as err:
        MissionStore.open(path, "m1")
    assert str(err.value) == f"mission store {path}: {problem}"
    assert path.read_bytes() == before


def test_another_missions_store_is_refused(tmp_path):
    _open(tmp_path, "m1").close()
    with pytest.raises(ConfigError) as err:
        _open(tmp_path, "m2")
    assert str(err.value) == (f"mission store {tmp_path / 'run' / 'mission.sqlite'}: "
                              "the store of mission 'm1', not of mission 'm2'")


def test_a_store_of_another_schema_version_is_refused(tmp_path):
    with _open(tmp_path) as store:
        path = store.path
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.close()
    with pytest.raises(ConfigError, match="store schema version 99, this QLACS reads version 1"):
        _open(tmp_path)


def test_a_store_locked_by_another_process_is_refused(tmp_path):
    with _open(tmp_path) as store:
        path = store.path
    other = sqlite3.connect(path, isolation_level=None)
    try:
        other.execute("BEGIN EXCLUSIVE")
        with pytest.raises(ConfigError) as err:
            _open(tmp_path, timeout=0.1)
        assert str(err.value) == (f"mission store {path}: locked by another process "
                                  "(is another coordinator of this mission running?)")
    finally:
        other.close()


def test_a_corrupt_store_is_refused(tmp_path):
    with _open(tmp_path) as store:
        path = store.path
    data = bytearray(path.read_bytes())
    data[100:4096] = b"\xff" * 3996  # page 1 past the file header: the schema's b-tree
    path.write_bytes(data)
    with pytest.raises(ConfigError, match="a corrupt SQLite database"):
        _open(tmp_path)


def test_a_parent_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "run").write_text("not a directory")
    with pytest.raises(ConfigError, match="mission store .*: cannot create its directory"):
        _open(tmp_path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write a read-only file")
def test_a_read_only_store_is_refused(tmp_path):
    with _open(tmp_path) as store:
        path = store.path
    path.chmod(0o444)
    with pytest.raises(ConfigError, match="read-only"):
        _open(tmp_path)


WRITER = """
import sys
from pathlib import Path
from coordinator.store import MissionStore

store = MissionStore.open(Path(sys.argv[1]), "crash")
n = 0
while True:
    with store.batch():
        for _ in range(100):
            store.add_result(f"room{n}", "R1", {"verdict": "safe", "n": n})
            n += 1
    print(n, flush=True)
"""


@pytest.mark.processes
def test_a_sigkilled_writer_keeps_every_committed_batch(tmp_path):
    path = tmp_path / "mission.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    try:
        printed = 0
        while printed < 5000:
            line = proc.stdout.readline()
            assert line, f"the writer exited early with code {proc.wait()}"
            printed = int(line)
        time.sleep(0.05)  # let it commit more batches unread, then kill it at any point
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        printed = max([printed, *map(int, proc.stdout.read().split())])
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
    with MissionStore.open(path, "crash") as store:
        stored = [record["n"] for _, _, record in store.results()]
    assert len(stored) >= printed
    assert stored == list(range(len(stored)))  # no gap, no half batch
    assert len(stored) % 100 == 0
    check = sqlite3.connect(path)
    try:
        assert check.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    finally:
        check.close()
