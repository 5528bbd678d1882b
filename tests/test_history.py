"""`qlacs history`: past missions from their stores, read-only; bad files listed, never a
traceback."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import pytest
from rich.console import Console

from coordinator.store import MissionStore
from deploy import history
from qlacs_kernel.errors import ConfigError


def _store(run_dir: Path, mission: str, started: float, report: dict | None = None,
           results: list[tuple[str, str]] = ()) -> Path:
    """A store as a coordinator leaves it (and its report, if given)."""
    db = run_dir / "mission.db"
    with MissionStore.open(db, mission) as store:
        store.save_meta({"mission": mission, "mine": "paper 2EE (Table 4)",
                         "mine_source": "builtin:2ee", "planner": "minmax", "seed": 1,
                         "robots": 2, "started_at": started})
        for room, robot in results:
            store.add_result(room, robot, {"verdict": "safe"})
    if report is not None:
        (run_dir / "report.json").write_text(json.dumps({"mission": mission} | report))
    return db


@pytest.fixture
def runs(tmp_path) -> Path:
    now = time.time()
    _store(tmp_path / "a", "m-complete", now - 400, {"complete": True, "makespan": 7.0,
                                                      "missed": [], "duplicates": []})
    _store(tmp_path / "deep" / "b", "m-incomplete", now - 300, {
        "complete": False, "aborted": None, "makespan": 9.0, "missed": ["A", "B"],
        "duplicates": ["C"]})
    _store(tmp_path / "c", "m-aborted", now - 200, {
        "complete": False, "aborted": "stopped by signal 2", "makespan": None,
        "missed": ["A"], "duplicates": []})
    _store(tmp_path / "d", "m-unfinished", now - 100, results=[("F", "R1"), ("F", "R2"),
                                                               ("G", "R1")])
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "mission.db").write_bytes(b"this is not a database at all" * 40)
    foreign = sqlite3.connect(tmp_path / "foreign.db")
    foreign.execute("CREATE TABLE t (x)")
    foreign.commit()
    foreign.close()
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign.db").rename(tmp_path / "foreign" / "mission.db")
    return tmp_path


def test_every_store_listed_newest_first_with_its_outcome(runs):
    entries = history.find(runs)
    readable = [e for e in entries if e["outcome"] != "unreadable"]
    assert [e["mission"] for e in readable] == [
        "m-unfinished", "m-aborted", "m-incomplete", "m-complete"]
    by = {e["mission"]: e for e in readable}
    assert by["m-complete"]["outcome"] == "complete" and by["m-complete"]["makespan"] == 7.0
    assert history.outcome_text(by["m-incomplete"]) == "incomplete (2 missed)"
    assert by["m-incomplete"]["duplicates"] == 1
    assert by["m-aborted"]["outcome"] == "aborted"
    assert history.outcome_text(by["m-aborted"]) == "aborted (1 missed)"
    assert by["m-aborted"]["reason"] == "stopped by signal 2"
    assert len({frozenset(e) for e in entries}) == 1  # every entry has the same keys
    assert by["m-unfinished"]["outcome"] == "unfinished"
    assert by["m-unfinished"]["duplicates"] == 1  # from the store: F by R1 and R2
    assert by["m-complete"]["robots"] == 2 and by["m-complete"]["planner"] == "minmax"
    assert by["m-complete"]["mine"] == "paper 2EE (Table 4)"
    assert by["m-complete"]["run_dir"] == str(runs / "a")
    bad = {Path(e["run_dir"]).name: e["reason"] for e in entries if e["outcome"] == "unreadable"}
    assert bad == {"junk": "not an SQLite database",
                   "foreign": "an SQLite database, but not a QLACS mission store"}
    assert history.find(runs, limit=2) == entries[:2]


def test_reading_creates_nothing(tmp_path):
    with pytest.raises(ConfigError):
        MissionStore.open_read_only(tmp_path / "mission.db")
    assert list(tmp_path.iterdir()) == []
    assert history.find(tmp_path / "nowhere") == []


def test_a_report_of_another_mission_is_not_believed(tmp_path):
    _store(tmp_path / "a", "m-1", time.time())
    (tmp_path / "a" / "report.json").write_text(json.dumps({"mission": "m-2",
                                                            "complete": True}))
    (entry,) = history.find(tmp_path)
    assert entry["outcome"] == "unfinished"


def test_table_fits_80_columns(runs):
    console = Console(width=80, record=True, color_system=None)
    console.print(history.table(history.find(runs), runs))
    text = console.export_text()
    assert max(len(line) for line in text.splitlines()) <= 80
    for shown in ("m-complete", "incomplete (2", "aborted", "unfinished", "unreadable",
                  str(time.localtime().tm_year)):
        assert shown in text, shown


def test_cli_lists_bad_files_without_a_traceback(qlacs, runs, tmp_path):
    out = qlacs.call("history", "--dir", str(runs))
    assert out.returncode == 0, out.stderr
    assert "unreadable" in out.stdout and "m-complete" in out.stdout
    assert "Traceback" not in out.stderr + out.stdout
    as_json = json.loads(qlacs.call("history", "--dir", str(runs), "--json").stdout)
    assert len(as_json) == 6 and {e["outcome"] for e in as_json} == {
        "complete", "incomplete", "aborted", "unfinished", "unreadable"}
    empty = qlacs.call("history", "--dir", str(tmp_path / "empty"))
    assert empty.returncode == 0
    assert empty.stdout.strip() == f"no missions found under {tmp_path / 'empty'}"
    bad = qlacs.call("history", "--dir", str(runs), "--limit", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.processes
def test_history_of_a_real_mission(qlacs, tmp_path):
    run_dir = tmp_path / "runs" / "a"
    qlacs.missions.append(str(run_dir))
    proc = qlacs.call("run", "--robots", "2", "--time-scale", "0", "--run-dir", str(run_dir),
                      "--quiet", timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((run_dir / "report.json").read_text())
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "mission.db").write_text("garbage")
    before = sorted(p.name for p in run_dir.iterdir())
    listed = qlacs.call("history", "--dir", str(tmp_path))
    assert listed.returncode == 0, listed.stderr
    assert report["mission"] in listed.stdout
    assert "complete" in listed.stdout and "unreadable" in listed.stdout
    entries = json.loads(qlacs.call("history", "--dir", str(tmp_path), "--json").stdout)
    (real,) = [e for e in entries if e["outcome"] != "unreadable"]
    assert real["mission"] == report["mission"] and real["outcome"] == "complete"
    assert real["makespan"] == report["makespan"] == 7 and real["duplicates"] == 0
    assert real["robots"] == 2 and real["planner"] == "minmax"
    assert real["run_dir"] == str(run_dir)
    (bad,) = [e for e in entries if e["outcome"] == "unreadable"]
    assert bad["reason"] == "not an SQLite database"
    # Listing opened the store read-only: the run directory holds what it held, at most the
    # WAL side files SQLite keeps beside a store.
    after = sorted(p.name for p in run_dir.iterdir())
    assert set(after) - set(before) <= {"mission.db-wal", "mission.db-shm"}
