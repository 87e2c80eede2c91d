"""Run logs that cannot be right are invalid, with the reason (issue 11, finding 7).

Sample rows repeated (time runs back), a second, early finish event (a mean speed no agent can
fly), a finish before the last gate, and star or gate numbers the course does not have: the run
is marked invalid in runs.csv with the reason, listed in report.md, and left out of the
statistics; the other runs stay in.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from test_study_report import _step_path, build_study

from sim.runfolder import read_run
from study.analysis.metrics import compute_metrics
from study.analysis.report import analyze
from study.records.validity import log_plausibility


def _events(run):
    return pd.read_csv(run / "events.csv", dtype={"event": str})


def _write_events(run, ev):
    ev.to_csv(run / "events.csv", index=False, lineterminator="\n")


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    base = tmp_path_factory.mktemp("plausibility")
    root = base / "participants"
    build_study(root, n=2)
    runs = {}
    # Sample rows repeated: a block of 20 rows written again, so time runs back.
    run = _step_path(root, "P01", "body.run1")
    lines = (run / "samples.csv").read_text().splitlines(keepends=True)
    (run / "samples.csv").write_text("".join([*lines[:60], *lines[40:60], *lines[60:]]))
    runs["repeated"] = run
    # A second finish event, early, written before the real one (646 m/s in the issue).
    run = _step_path(root, "P01", "transmitter.run2")
    ev = _events(run)
    early = ev[ev.event == "finish"].copy()
    early["t"] = 0.2
    _write_events(run, pd.concat([ev.iloc[:1], early, ev.iloc[1:]], ignore_index=True))
    runs["two_finishes"] = run
    # One finish, but before the last gate.
    run = _step_path(root, "P02", "body.run2")
    ev = _events(run)
    last_gate = ev[ev.event == "gate"].t.max()
    ev.loc[ev.event == "finish", "t"] = last_gate - 1.0
    _write_events(run, ev)
    runs["finish_before_gate"] = run
    # A star the course does not have.
    run = _step_path(root, "P02", "transmitter.run1")
    ev = _events(run)
    ev.loc[ev.index[ev.event == "star"][0], "star"] = 5000
    _write_events(run, ev)
    runs["star_out_of_range"] = run
    rep = analyze(root, base / "report", figures=())
    return root, runs, rep, base / "report"


def test_a_clean_log_is_plausible(tmp_path):
    build_study(tmp_path / "participants", n=1)
    for d in sorted((tmp_path / "participants" / "P01" / "runs").iterdir()):
        run = read_run(d)
        assert log_plausibility(run, run.course()) == [], d


@pytest.mark.parametrize(
    ("case", "words"),
    [
        ("repeated", "time runs back"),
        ("two_finishes", "2 finish events"),
        ("finish_before_gate", "before the last gate"),
        ("star_out_of_range", "star 5000"),
    ],
)
def test_an_implausible_log_is_an_invalid_run_with_the_reason(broken, case, words):
    _root, runs, rep, out = broken
    run = runs[case]
    table = pd.read_csv(out / "runs.csv")
    row = table[table.run_dir == str(run)].iloc[0]
    assert not row["used"] and row["status"] == "invalid" and not row["valid"]
    assert words in row["status_reason"] and "implausible" in row["status_reason"]
    assert any(run.name in m and words in m for m in rep.data.problems)
    section = (out / "report.md").read_text().split("## Run validity", 1)[1].split("\n## ", 1)[0]
    assert f"({run.name}): **excluded**: " in section
    reason = read_run(run)
    assert any(words in r for r in log_plausibility(reason, reason.course()))


def test_implausible_runs_leave_the_statistics_and_the_rest_stays(broken):
    _root, _runs, rep, out = broken
    table = rep.data.participants.set_index(["participant", "interface"])
    assert (table["n_runs"] == 1).all()  # one of the two recorded runs left in every block
    speeds = pd.read_csv(out / "runs.csv")
    used = speeds[speeds.used.astype(bool)]
    assert len(used) == 4 and used["mean_speed_mps"].max() < 14.0
    for iface in ("body", "transmitter"):
        assert table.loc[("P01", iface), "mean_speed_mps"] < 14.0
    stats = pd.read_csv(out / "stats.csv").set_index("outcome")
    assert stats.loc["mean_speed_mps", "mean_transmitter"] < 14.0


def test_a_mean_speed_above_the_agents_limit_is_implausible(broken):
    _root, runs, _rep, _out = broken
    # No sim configuration in this hand-made meta.json: SimConfig's default limit (14 m/s).
    m = compute_metrics(runs["two_finishes"])
    reasons = m.run["implausible"]
    assert "mean speed" in reasons and "14" in reasons
    assert json.loads(json.dumps(m.to_dict()))  # still a JSON-able metrics record
    assert np.isfinite(m.mean_speed_mps)
