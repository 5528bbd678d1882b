"""`qlacs experiment --comms ... --policy carry,recall --engine sim`: the radio model as a
sweep axis, each mission run by the simulator's cores; rows, the "Radio models side by side"
table and the comms figure; one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

from deploy import experiment as exp
from deploy import experiment_report as exp_report
from deploy.plots_comms import comms_figure
from qlacs_kernel.errors import ConfigError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_the_comms_axis_crosses_visibility_with_the_policies():
    assert exp.comms_axis("full") == ("full",)
    assert exp.comms_axis("full,visibility:max=20,visibility:max=5", "carry,recall") == (
        "full", "visibility:max=20,relays=0", "visibility:max=20,relays=0,policy=recall",
        "visibility:max=5,relays=0", "visibility:max=5,relays=0,policy=recall")
    # A model that names its policy keeps it; settings after a model are that model's.
    assert exp.comms_axis("visibility:max=10,policy=recall,relays=2", "carry") == (
        "visibility:max=10,relays=2,policy=recall",)
    assert exp.comms_axis("visibility,policy=recall") == (
        "visibility:max=10,relays=0,policy=recall",)
    for text, policy, says in [("full,wifi", None, "unknown mode 'wifi'"),
                               ("visibility:max=5,visibility:max=5", None, "given twice"),
                               ("visibility", "carry,stop", "'stop' is not a policy")]:
        with pytest.raises(ConfigError) as err:
            exp.comms_axis(text, policy)
        assert says in str(err.value) and "\n" not in str(err.value)


def test_visibility_needs_the_sim_engine(tmp_path):
    s = exp.Settings(out=tmp_path / "x", robots=(3,), runs=1, planners=("minmax",),
                     comms=exp.comms_axis("full,visibility:max=5"))
    with pytest.raises(ConfigError) as err:
        exp.prepare(s)
    assert "real processes cannot run visibility yet; add --engine sim" in str(err.value)
    with pytest.raises(ConfigError, match="--engine 'threads'"):
        exp.prepare(exp.Settings(out=tmp_path / "y", engine="threads"))


def _radio_table(text: str) -> list[dict[str, str]]:
    lines = text.partition("## Radio models side by side")[2].splitlines()
    rows = [line for line in lines if line.startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in rows]
    head, body = cells[0], cells[2:]
    end = next((i for i, c in enumerate(body) if c[0] == "Robots"), len(body))
    return [dict(zip(head, c)) for c in body[:end]]


def test_a_comms_experiment_in_the_simulator(tmp_path):
    """2EE where only F and C hear the outside (max=1), slowly (5 s per unit of cost) so a
    robot one room further is cut off for many leases: carry completes every run, recall
    loses robots (declared dead when cut off) as before issue 15."""
    out = tmp_path / "exp"
    cmd = [sys.executable, "-m", "deploy", "experiment", "--engine", "sim", "--robots", "3",
           "--runs", "2", "--planner", "minmax", "--time-scale", "5", "--comms",
           "full,visibility:max=1", "--policy", "carry,recall", "--out", str(out), "--quiet"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 1, done.stderr  # the recall runs miss rooms
    data = json.loads((out / "runs.json").read_text())
    rows = data["runs"]
    assert data["settings"]["comms"] == ["full", "visibility:max=1,relays=0",
                                         "visibility:max=1,relays=0,policy=recall"]
    assert len(rows) == 6 and {r["comms"] for r in rows} == set(data["settings"]["comms"])
    by = {(r["comms"], r["run"]): r for r in rows}
    for k in (1, 2):
        full, carry = by["full", k], by["visibility:max=1,relays=0", k]
        recall = by["visibility:max=1,relays=0,policy=recall", k]
        assert full["complete"] and carry["complete"] and not carry["deaths"]
        assert carry["results_at_base_s"] >= full["results_at_base_s"]
        assert carry["late_results"] > 0 and carry["policy"] == "carry"
        assert recall["deaths"] > 0 and recall["policy"] == "recall"
        assert (Path(carry["run_dir"]) / "report.json").is_file()
        assert Path(carry["run_dir"]).name == f"minmax-3r-vis1-{k}"
    text = (out / "report.md").read_text()
    table = {(r["Comms"], r["Policy"]): r for r in _radio_table(text)}
    assert table["full", "-"]["Runs completed"] == "2/2"
    assert table["visibility", "carry"]["Runs completed"] == "2/2"
    assert table["visibility", "carry"]["Deaths"] == "0"
    assert int(table["visibility", "recall"]["Deaths"]) > 0
    assert "### minmax, comms visibility:max=1,relays=0,policy=recall" in text
    assert (out / "plots" / "comms.png").read_bytes().startswith(PNG_SIGNATURE)
    assert "](plots/comms.png)" in text
    csv_head = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert {"comms", "policy", "results_at_base_s", "rooms_at_base"} <= set(csv_head)


def test_an_experiment_of_before_the_comms_axis_still_reads():
    rows = [{"planner": "paper", "robots": 2, "run": 1, "seed": 1, "mission": "m",
             "complete": True, "entry_decision": "clear", "makespan": 11, "lower_bound": 7,
             "mission_time_s": 11, "wall_time_s": 1.0, "learning_bytes": 10,
             "peak_rss_mb": 40.0, "inspected": {"R1": ["F"]}, "duplicates": 0, "missed": 0,
             "failures": 0, "deaths": 0, "run_dir": "/o/runs/paper-2r-1", "problem": None}]
    data = {"settings": {"seed": 1, "runs": 1, "clock": "sim", "time_scale": 1.0,
                         "planners": ["paper"], "robots": [2], "faults": [],
                         "scenario": None},
            "runs": rows, "command": ["qlacs"], "interrupted": False, "started_at": "a",
            "finished_at": "b", "host": "h", "cpus": 2}
    text = exp_report.report_markdown(data, "m", [], Path("/o"))
    assert "Radio models" not in text and "### paper\n" in text
    assert exp_report.runs_csv(rows).splitlines()[1].startswith("paper,2,1,1,m,True")


def test_the_comms_figure_draws_and_names_bad_rows(tmp_path):
    rows = [{"comms_range": None, "policy": None, "complete": True, "makespan": 7,
             "results_at_base_s": 0.7, "rooms_at_base": 7}]
    rows += [{"comms_range": r, "policy": pol, "complete": pol == "carry",
              "makespan": 7 if pol == "carry" else 3, "results_at_base_s": 2.0 / r,
              "rooms_at_base": 7 if pol == "carry" else 2}
             for r in (1, 2, 5) for pol in ("carry", "recall")]
    made = comms_figure(rows, tmp_path / "comms", title="2EE")
    assert [x.suffix for x in made] == [".png", ".svg"]
    again = comms_figure(rows, tmp_path / "again", title="2EE")
    assert made[1].read_bytes() == again[1].read_bytes()  # the same input, the same SVG
    with pytest.raises(ValueError, match="row 2: 'makespan' must be a number"):
        comms_figure([rows[0], {**rows[1], "makespan": "long"}], tmp_path / "bad")
    with pytest.raises(ValueError, match="no runs"):
        comms_figure([], tmp_path / "none")
