"""`qlacs experiment`: the paper's Tables 5-7 written from real runs, parsed back and checked
against runs.json; the writers and the statistics on hand-made rows; one-line input errors."""

from __future__ import annotations

import copy
import csv
import io
import json
import signal
import statistics
import subprocess
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import processes_mentioning, wait_for

from deploy import experiment as exp
from deploy import experiment_report as exp_report
from deploy.launcher import Outcome
from qlacs_kernel.errors import ConfigError

ROOMS_2EE = sorted("ABCDEFG")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# -- reading report.md back ------------------------------------------------------------------

def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split(" | ")]


def parse_report(text: str) -> dict:
    """{"teams": {(n, planner): {"runs": [row dicts], "stats": {label: {col: text}}}},
    "side": [row dicts], "above": text above the measured heading}."""
    above, _, _ = text.partition(exp_report.MEASURED)
    teams: dict = {}
    side: list[dict] = []
    n = planner = None
    section = None
    lines = above.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("## ") and line.endswith(" robots"):
            n, planner, section = int(line[3:].split()[0]), None, "team"
        elif line == "## Planners side by side":
            section = "side"
        elif line.startswith("### "):
            planner = line[4:]
            teams[n, planner] = {"runs": [], "stats": {}}
        elif line.startswith("|"):
            head = _cells(line)
            body = []
            i += 2  # the header and the |---| line
            while i < len(lines) and lines[i].startswith("|"):
                body.append(dict(zip(head, _cells(lines[i]))))
                i += 1
            if section == "side":
                side = body
            elif head[0] == "Run":
                teams[n, planner]["runs"] = body
            else:
                teams[n, planner]["stats"] = {row[""]: row for row in body}
            continue
        i += 1
    return {"teams": teams, "side": side, "above": above}


def _num(text: str) -> float | None:
    return None if text == "-" else float(text)


def check_stats(stats_rows: dict, runs: list[dict]) -> None:
    for key, label in exp_report.STATS:
        values = [r[key] for r in runs if r[key] is not None]
        row = stats_rows[label]
        assert _num(row["Mean"]) == pytest.approx(statistics.mean(values), abs=1e-4)
        assert _num(row["Median"]) == pytest.approx(statistics.median(values), abs=1e-4)
        assert _num(row["Min"]) == pytest.approx(min(values), abs=1e-4)
        assert _num(row["Max"]) == pytest.approx(max(values), abs=1e-4)
        if len(values) > 1:
            assert _num(row["Std dev"]) == pytest.approx(statistics.stdev(values), abs=1e-4)
        else:
            assert row["Std dev"] == "-"


def check_tables_against_runs(parsed: dict, data: dict) -> None:
    s = data["settings"]
    for n in s["robots"]:
        for planner in s["planners"]:
            runs = [r for r in data["runs"] if r["robots"] == n and r["planner"] == planner]
            table = parsed["teams"][n, planner]
            assert [int(row["Run"]) for row in table["runs"]] == [r["run"] for r in runs]
            for row, r in zip(table["runs"], runs):
                assert _num(row["Makespan"]) == r["makespan"]
                assert _num(row["Memory (bytes)"]) == r["learning_bytes"]
                assert _num(row["Time (s)"]) == pytest.approx(r["mission_time_s"], abs=1e-4)
                assert int(row["Duplicates"]) == r["duplicates"]
                assert int(row["Missed"]) == r["missed"]
                for rid in (f"R{i + 1}" for i in range(n)):
                    shown = row[f"Inspected states ({rid})"]
                    assert shown == (",".join(r["inspected"].get(rid, [])) or "-")
            completed = [r for r in runs if not r["problem"]]
            if completed:
                check_stats(table["stats"], completed)
            else:
                assert table["stats"] == {}


# -- a real experiment -----------------------------------------------------------------------

@pytest.mark.processes
def test_experiment_on_2ee_tables_statistics_and_plots(qlacs, tmp_path):
    """The issue's CI requirement: 2EE, --runs 2, 2 and 3 robots (both planners)."""
    out = tmp_path / "exp"
    qlacs.missions.append(str(out))  # every child names its run dir: the cleanup finds them
    proc = qlacs.call("experiment", "--robots", "2,3", "--runs", "2",  # sim clock, 1 s/cost
                      "--out", str(out), "--quiet", timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    data = json.loads((out / "runs.json").read_text())
    assert data["schema"] == "qlacs.experiment/1" and data["command"][:2] == ["qlacs",
                                                                            "experiment"]
    assert data["settings"]["robots"] == [2, 3] and data["settings"]["runs"] == 2
    runs = data["runs"]
    assert [(r["planner"], r["robots"], r["run"], r["seed"]) for r in runs] == [
        (pl, n, k, k) for pl in ("paper", "minmax") for n in (2, 3) for k in (1, 2)]
    assert len({r["mission"] for r in runs}) == len(runs)
    for r in runs:
        assert r["complete"] and r["problem"] is None, r
        assert sorted(room for rooms in r["inspected"].values() for room in rooms) == ROOMS_2EE
        assert r["duplicates"] == 0 and r["missed"] == 0 and r["deaths"] == 0
        assert r["learning_bytes"] > 0 and r["peak_rss_mb"] > 0 and r["wall_time_s"] > 0
        assert Path(r["run_dir"]) == out / "runs" / f"{r['planner']}-{r['robots']}r-{r['run']}"
        assert (Path(r["run_dir"]) / "report.json").is_file()
        if r["planner"] == "minmax":
            assert r["makespan"] == 7  # the optimum on 2EE for 2 and 3 robots
        else:
            assert r["makespan"] == 11 and r["inspected"]["R1"] == list("FGED")  # Table 5

    text = (out / "report.md").read_text()
    parsed = parse_report(text)
    check_tables_against_runs(parsed, data)
    assert [(int(row["Robots"]), row["Planner"]) for row in parsed["side"]] == [
        (2, "paper"), (2, "minmax"), (3, "paper"), (3, "minmax")]
    for row in parsed["side"]:
        sel = [r for r in runs if r["robots"] == int(row["Robots"])
               and r["planner"] == row["Planner"]]
        assert _num(row["Median makespan"]) == statistics.median(r["makespan"] for r in sel)
        assert int(row["Duplicates"]) == 0 and int(row["Missed"]) == 0
    # Nothing that depends on the machine or the date above the measured section.
    for r in runs:
        assert r["mission"] not in parsed["above"] and r["mission"] in text
    assert data["started_at"] not in parsed["above"]

    with (out / "runs.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [row["mission"] for row in table] == [r["mission"] for r in runs]
    for row, r in zip(table, runs):
        assert float(row["makespan"]) == r["makespan"]
        for rid in ("R1", "R2", "R3"):
            assert row[f"inspected_{rid}"] == ",".join(r["inspected"].get(rid, []))

    plots = out / "plots"
    expected = ["scaling"] + [f"mission-{pl}-{n}r" for pl in ("paper", "minmax") for n in (2, 3)]
    for stem in expected:
        check_png(plots / f"{stem}.png")
        check_svg(plots / f"{stem}.svg")
        assert f"](plots/{stem}.png)" in text and f"(plots/{stem}.svg)" in text
    assert sorted(data["plots"]) == sorted(f"plots/{s}.{x}" for s in expected
                                           for x in ("png", "svg"))


@pytest.mark.processes
def test_same_seed_on_the_sim_clock_gives_the_same_report(qlacs, tmp_path):
    """The module's promise: report.md above the measured section is byte-identical (here with
    a fault, so that the timeline figure is drawn too)."""
    out = f"exp-{uuid.uuid4().hex[:10]}"  # the same --out (so the same command) in two places
    qlacs.missions.append(f"{out}/runs")
    procs = []
    for where in ("a", "b"):  # both at once: on the simulated clock, load changes nothing
        (tmp_path / where).mkdir()
        procs.append(subprocess.Popen(qlacs.cmd(
            "experiment", "--planner", "minmax", "--robots", "3", "--runs", "1", "--clock",
            "sim", "--time-scale", "1", "--fault", "kill:R2:after=1", "--out", out, "--quiet"),
            cwd=tmp_path / where, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            stdin=subprocess.DEVNULL))
    try:
        errs = [proc.communicate(timeout=120)[1] for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    texts = []
    for where, proc, err in zip(("a", "b"), procs, errs):
        assert proc.returncode == 0, err
        texts.append((tmp_path / where / out / "report.md").read_text())
    assert texts[0].partition(exp_report.MEASURED)[0] == texts[1].partition(exp_report.MEASURED)[0]
    parsed = parse_report(texts[0])
    (row,) = parsed["teams"][3, "minmax"]["runs"]
    assert row["Deaths"] == "1" and row["Missed"] == "0" and row["Duplicates"] == "0"
    plots = tmp_path / "a" / out / "plots"
    for stem in ("timeline-minmax-3r", "mission-minmax-3r"):
        check_png(plots / f"{stem}.png")
        check_svg(plots / f"{stem}.svg")
        assert f"](plots/{stem}.png)" in texts[0]


@pytest.mark.processes
def test_a_failed_run_is_recorded_and_the_experiment_goes_on(qlacs, tmp_path):
    out = tmp_path / "exp"
    qlacs.missions.append(str(out))
    # 1 s is too short for a mission at one second per unit of cost: each run is aborted
    proc = qlacs.call("experiment", "--planner", "minmax", "--robots", "2", "--runs", "2",
                      "--clock", "wall", "--time-scale", "1", "--timeout", "1",
                      "--out", str(out), "--quiet",
                      timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    runs = json.loads((out / "runs.json").read_text())["runs"]
    assert [r["run"] for r in runs] == [1, 2]
    for r in runs:
        assert not r["complete"] and "aborted" in r["problem"] and r["missed"] > 0
        assert f"run minmax-2r-{r['run']} failed: aborted" in proc.stderr
    text = (out / "report.md").read_text()
    assert "0 of 2 runs completed." in text and "Run 2 failed: aborted" in text


@pytest.mark.processes
def test_ctrl_c_writes_the_finished_runs(qlacs, tmp_path):
    out = tmp_path / "exp"
    qlacs.missions.append(str(out))
    log = tmp_path / "experiment.log"
    proc = qlacs.spawn("experiment", "--planner", "minmax", "--robots", "2", "--runs", "3",
                       "--clock", "wall", "--time-scale", "0.5", "--out", str(out),
                       "--quiet", log=log)
    try:
        wait_for(lambda: (out / "runs" / "minmax-2r-2" / "logs").is_dir(), 60,
                 "the second run to start")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "interrupted after 1 of 3 runs" in log.read_text()
    assert processes_mentioning(str(out)) == []
    data = json.loads((out / "runs.json").read_text())
    assert data["interrupted"] is True
    assert [(r["run"], r["complete"]) for r in data["runs"]] == [(1, True)]
    text = (out / "report.md").read_text()
    assert "1 of 3 runs completed; interrupted after 1 run(s)." in text
    assert parse_report(text)["teams"][2, "minmax"]["runs"][0]["Makespan"] == "7"
    assert (out / "runs.csv").read_text().count("\n") == 2


def check_png(path: Path) -> None:
    from matplotlib import image

    assert path.read_bytes()[:8] == PNG_SIGNATURE, path
    pixels = image.imread(path)
    assert pixels.ndim == 3 and pixels.shape[0] > 50 and pixels.shape[1] > 50


def check_svg(path: Path) -> None:
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg"), path


# -- bad input: one line, exit 2, nothing started ---------------------------------------------

@pytest.mark.parametrize("args, expected", [
    (["--robots", "2,x"], "'x' is not a team size"),
    (["--robots", "0"], "at least 1 robot"),
    (["--robots", "2,3,2"], "2 is given twice"),
    (["--planner", "greedy"], "'greedy' is not a planner"),
    (["--runs", "0"], "--runs 0"),
    (["--clock", "fast"], "--clock 'fast'"),
    (["--fault", "explode:R1"], "explode"),
    (["--mine", "nowhere.json"], "nowhere.json"),
])
def test_bad_input_one_line_exit_2(qlacs, tmp_path, args, expected):
    out = tmp_path / "exp"
    proc = qlacs.call("experiment", "--out", str(out), *args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qlacs: error: "), proc.stderr
    assert expected in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists() and proc.stdout == ""


def test_out_that_is_a_file_or_holds_an_experiment(qlacs, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    proc = qlacs.call("experiment", "--out", str(f))
    assert proc.returncode == 2 and "is a file" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    (tmp_path / "old" / "runs").mkdir(parents=True)
    with pytest.raises(ConfigError, match="already holds an experiment"):
        exp.prepare(exp.Settings(out=tmp_path / "old"))


def test_parse_lists():
    assert exp.parse_robots("2,3,4") == (2, 3, 4)
    assert exp.parse_robots(" 4 , 2") == (4, 2)
    assert exp.parse_planners("minmax") == ("minmax",)
    for bad in ("", "2,", "-1", "2.5"):
        with pytest.raises(ConfigError):
            exp.parse_robots(bad)
    with pytest.raises(ConfigError, match="given twice"):
        exp.parse_planners("paper,paper")


def test_prepare_collects_faults_per_team_and_seed(tmp_path):
    p = exp.prepare(exp.Settings(out=tmp_path / "o", robots=(2, 3), runs=2, seed=5,
                                 faults=("kill:R2:after=1",)))
    assert sorted(p.faults) == [(2, 5), (2, 6), (3, 5), (3, 6)]
    assert all(spec.target == "R2" for specs in p.faults.values() for spec in specs)
    assert p.total == 2 * 2 * 2 and (tmp_path / "o").is_dir()
    with pytest.raises(ConfigError, match="room 'Z'"):
        exp.prepare(exp.Settings(out=tmp_path / "p", faults=("sensor:Z:tg:nan",)))


# -- the writers on hand-made rows -----------------------------------------------------------

def _row(planner: str, n: int, k: int, **kw) -> dict:
    inspected = {"R1": ["F", "G", "E", "D"], "R2": ["C", "B", "A"]} if n == 2 else {
        "R1": ["C"], "R2": ["F", "E", "D"], "R3": ["B", "A", "G"]}
    row = {"planner": planner, "robots": n, "run": k, "seed": k, "mission": f"m-x-{k}-{n}",
           "complete": True, "entry_decision": "clear", "makespan": 7.0 + k,
           "lower_bound": 7.0, "mission_time_s": 7.0004 + k / 3, "wall_time_s": 1.5 + k,
           "learning_bytes": 10300 + k,
           "peak_rss_mb": 41.5, "inspected": inspected, "duplicates": 0, "missed": 0,
           "failures": 0, "deaths": 0, "run_dir": f"/o/runs/{planner}-{n}r-{k}",
           "problem": None}
    return row | kw


def _data(rows: list[dict], runs: int = 3) -> dict:
    settings = exp.settings_json(exp.Settings(out=Path("/o"), robots=(2, 3), runs=runs,
                                              planners=("paper",), clock="sim"))
    return {"schema": exp.SCHEMA, "command": ["qlacs", "experiment", "--out", "/o"],
            "settings": settings, "interrupted": False, "started_at": "2026-01-01T00:00:00Z",
            "finished_at": "2026-01-01T00:01:00Z", "host": "h", "cpus": 2, "runs": rows}


def test_markdown_tables_and_statistics_parse_back():
    rows = [_row("paper", n, k) for n in (2, 3) for k in (1, 2, 3)]
    rows[4] |= {"duplicates": 1, "learning_bytes": 14936, "entry_decision": "do-not-enter"}
    data = _data(rows)
    text = exp_report.report_markdown(data, "paper 2EE (Table 4)", [], Path("/o"))
    parsed = parse_report(text)
    check_tables_against_runs(parsed, data)
    assert "| Run | Time (s) | Memory (bytes) | Inspected states (R1) | Inspected states (R2) "\
           "| Inspected states (R3) |" in text
    stats = parsed["teams"][3, "paper"]["stats"]
    assert stats["Duplicates"]["Max"] == "1" and stats["Memory (bytes)"]["Max"] == "14936"
    assert text.index("## Planners side by side") < text.index(exp_report.MEASURED)
    # Each run's entry decision, and per team how many runs ended with each.
    assert [r["Entry"] for r in parsed["teams"][3, "paper"]["runs"]] == [
        "clear", "do-not-enter", "clear"]
    side = {int(r["Robots"]): r for r in parsed["side"]}
    assert side[3]["Entry"] == "2 clear, 1 do-not-enter" and side[2]["Entry"] == "3 clear"


def test_markdown_above_measured_depends_only_on_the_command():
    rows = [_row("paper", n, k) for n in (2, 3) for k in (1, 2, 3)]
    other = copy.deepcopy(rows)
    for r in other:  # what another machine, another day, other pids would change
        r |= {"wall_time_s": r["wall_time_s"] * 3.7, "peak_rss_mb": 99.9,
              "mission": r["mission"] + "-later", "run_dir": r["run_dir"]}
    a, b = _data(rows), _data(other)
    b |= {"started_at": "2027-05-05T05:05:05Z", "finished_at": "2027-05-05T06:00:00Z",
          "host": "elsewhere", "cpus": 64}
    text_a = exp_report.report_markdown(a, "m", [], Path("/o"))
    text_b = exp_report.report_markdown(b, "m", [], Path("/o"))
    assert text_a != text_b
    assert text_a.partition(exp_report.MEASURED)[0] == text_b.partition(exp_report.MEASURED)[0]
    assert "m-x-1-2-later" in text_b.partition(exp_report.MEASURED)[2]


def test_single_run_has_no_stdev_and_failed_runs_are_named():
    rows = [_row("paper", 2, 1),
            _row("paper", 3, 1, complete=False, makespan=None, mission_time_s=None,
                 learning_bytes=None, inspected={}, duplicates=None, missed=None,
                 problem="the coordinator wrote no report")]
    text = exp_report.report_markdown(_data(rows, runs=1), "m", [], Path("/o"))
    parsed = parse_report(text)
    assert parsed["teams"][2, "paper"]["stats"]["Makespan"]["Std dev"] == "-"
    assert "Run 1 failed: the coordinator wrote no report" in text
    assert "No run completed: no statistics." in text
    assert parsed["teams"][3, "paper"]["stats"] == {}
    assert "1 of 2 runs completed." in text
    assert parsed["teams"][3, "paper"]["runs"][0]["Makespan"] == "-"
    side = {int(r["Robots"]): r for r in parsed["side"]}
    assert side[3]["Runs completed"] == "0/1" and side[2]["Runs completed"] == "1/1"


def test_stats_and_numbers():
    values = [7.0004, 10.0006, 10.0006, 11.0007]
    got = exp_report.stats(values)
    assert got == {"mean": statistics.mean(values), "median": statistics.median(values),
                   "min": 7.0004, "max": 11.0007, "stdev": statistics.stdev(values)}
    assert exp_report.stats([3.0])["stdev"] is None
    assert exp_report.num(None) == "-" and exp_report.num(7.0) == "7"
    assert exp_report.num(10304) == "10304"
    assert exp_report.num(0.123456) == "0.1235" and exp_report.num(2.5) == "2.5"


def test_csv_has_a_column_per_robot():
    rows = [_row("paper", 2, 1), _row("minmax", 3, 1, problem="x, \"quoted\"")]
    table = list(csv.DictReader(io.StringIO(exp_report.runs_csv(rows))))
    assert list(table[0])[-3:] == ["inspected_R1", "inspected_R2", "inspected_R3"]
    assert table[0]["inspected_R1"] == "F,G,E,D" and table[0]["inspected_R3"] == ""
    assert table[1]["inspected_R3"] == "B,A,G" and table[1]["problem"] == "x, \"quoted\""
    assert [list(t)[: len(exp_report.FIELDS) - 1] for t in table][0] == [
        f for f in exp_report.FIELDS if f != "inspected"]


def _outcome(report: dict | None, code: int = 0, problem: str | None = None) -> Outcome:
    return Outcome(code=code, report=report, report_path=Path("/r/report.json"),
                   run_dir=Path("/r"), endpoint="tcp/127.0.0.1:1", mission="m1",
                   wall_time_s=1.25, problem=problem)


def test_run_row_from_an_outcome():
    report = {"complete": True, "makespan": 7.0, "lower_bound": 7.0, "wall_time_s": 0.04,
              "sim_time_s": 7.0, "duplicates": [], "missed": [], "failures": [{"robot": "R2"}],
              "robots": [
                  {"id": "R1", "inspected": ["F"], "learning_bytes": 100, "rss_bytes": 2**21,
                   "status": "shutdown"},
                  {"id": "R2", "inspected": [], "learning_bytes": None, "rss_bytes": None,
                   "status": "dead"}]}
    row = exp.run_row("minmax", 2, 3, 7, _outcome(report))
    assert row["mission_time_s"] == 7.0  # the sim clock's time when there is one
    assert row["learning_bytes"] == 100 and row["peak_rss_mb"] == 2.0
    assert row["deaths"] == 1 and row["failures"] == 1 and row["problem"] is None
    assert row["inspected"] == {"R1": ["F"], "R2": []} and row["wall_time_s"] == 1.25
    assert set(row) == set(exp_report.FIELDS)
    report.pop("sim_time_s")
    assert exp.run_row("minmax", 2, 3, 7, _outcome(report))["mission_time_s"] == 0.04
    failed = exp.run_row("paper", 2, 1, 1, _outcome(None, 1, "the coordinator wrote no report"))
    assert failed["problem"] == "the coordinator wrote no report" and not failed["complete"]
    incomplete = exp.run_row("paper", 2, 1, 1, _outcome(
        report | {"complete": False, "missed": ["A"]}, 1))
    assert "missed A" in incomplete["problem"]
