"""The synthetic study end to end: the protocol through the synthetic participants of both
interfaces, every file marked synthetic, the analysis written, and the data independent of the
number of worker processes."""

from __future__ import annotations

import json
from dataclasses import replace

import pandas as pd
import pytest

from study.records.participants import RecordError, ResultsRoot
from study.synthetic.demo import DemoSettings, SyntheticResponder, draw_traits, run_demo
from study.synthetic.effects import ResponderModel

# The shared small demo (tests/study/conftest.py) flies all runs on the short practice course to
# keep the test quick; the 14-participant demo on the real courses is the benchmark
# (benchmarks/bench_demo.py).


@pytest.mark.slow
def test_demo_runs_the_protocol_and_is_reproducible(small_demo, small_demo_settings, tmp_path):
    # tests/study/conftest.py: 2 participants, seed 5, 2 workers, every run on the practice course
    a = small_demo
    assert a.workers == 2
    assert a.runs == 16 and a.participants == ["P01", "P02"]
    root = ResultsRoot(a.root)
    orders = [p.condition_order for p in root.participants()]
    assert orders[0] != orders[1]  # counterbalanced
    for p in root.participants():
        assert p.done and p.synthetic
        assert len(p.run_dirs()) == 8
    # Every participant file (the root's own files are not a participant's: the BIDS export
    # tests, which share this demo, keep their sub- label ledger there).
    files = [f for p in root.participants() for f in p.folder.rglob("*.json")]
    assert len(files) > 20
    for f in files:
        assert json.loads(f.read_text())["synthetic"] is True, f
    ledger = pd.read_csv(a.root / "ledger.csv")
    assert ledger["synthetic"].tolist() == [True, True]
    body_run = root.open("P01", write=False).completed_run("body.run1")
    meta = json.loads((body_run / "meta.json").read_text())
    assert (
        meta["mapping"]["kind"] == "body" and meta["participant_model"]["kind"] == "synthetic-body"
    )
    assert meta["participant_model"]["operator"]["style"] == "integral"
    assert meta["effects"] == "paper"
    tx_run = root.open("P01", write=False).completed_run("transmitter.run1")
    tx_meta = json.loads((tx_run / "meta.json").read_text())
    assert tx_meta["participant_model"]["operator"]["style"] == "separable"
    session = json.loads((a.root / "P01" / "session.json").read_text())
    assert "effects" in json.dumps(session)  # the known truth is in the config snapshot
    header = (body_run / "samples.csv").read_text().split("\n", 1)[0].split(",")
    assert "raw_theta" in header and "raw_u_fwd" in header  # the full device pipeline
    rep = a.report.out
    for name in ("runs.csv", "participants.csv", "stats.csv", "report.md"):
        assert (rep / name).exists()
    assert "Synthetic data" in (rep / "report.md").read_text()
    cal = pd.read_csv(rep / "calibration_spans.csv")
    assert len(cal) == 2 and cal.notna().all().all()

    # The same seed on one worker gives the same data.
    b = run_demo(tmp_path / "b", replace(small_demo_settings, workers=1))
    assert b.workers == 1
    pa = pd.read_csv(a.report.out / "participants.csv")
    pb = pd.read_csv(b.report.out / "participants.csv")
    pd.testing.assert_frame_equal(pa, pb)


def test_demo_refuses_a_used_folder(tmp_path):
    (tmp_path / "participants").mkdir()
    (tmp_path / "participants" / "ledger.csv").write_text("x\n")
    with pytest.raises(RecordError, match="not empty"):
        run_demo(tmp_path, DemoSettings(participants=1))


def test_synthetic_responder_gives_valid_answers():
    r = SyntheticResponder(draw_traits(3, 1))
    for iface in ("body", "transmitter"):
        r.note_run(iface, {"fatigue": 10.0, "corrections_per_min": 30.0, "trouble": 1.0})
        assert 0 <= r.tlx(iface).score().weighted <= 100
        assert 0 <= r.sus(iface).score() <= 100
    r.final().validate()
    r.demographics().validate()
    assert draw_traits(3, 1) == draw_traits(3, 1) and draw_traits(3, 1) != draw_traits(3, 2)


def _answers(state: dict[str, float], model: ResponderModel | None = None):
    r = SyntheticResponder(draw_traits(4, 2), model)  # the same person and random draws
    r.note_run("body", state)
    return r.tlx("body").ratings, r.sus("body").score()


def test_the_answers_follow_the_operators_state_not_a_script():
    calm = {"fatigue": 0.0, "corrections_per_min": 10.0, "switches_per_min": 0.0}
    tired = {**calm, "fatigue": 25.0}
    busy = {**calm, "corrections_per_min": 60.0, "switches_per_min": 20.0}
    troubled = {**calm, "trouble": 6.0, "missed": 0.8}
    r0, s0 = _answers(calm)
    r1, s1 = _answers(tired)
    assert r1["physical"] >= r0["physical"] + 30 and s1 < s0
    r2, s2 = _answers(busy)
    assert r2["mental"] > r0["mental"] and r2["temporal"] > r0["temporal"] and s2 < s0
    assert r2["physical"] == r0["physical"]
    r3, _ = _answers(troubled)
    assert r3["frustration"] > r0["frustration"] and r3["performance"] > r0["performance"]
    # The gains are the effects' parameters: with none, fatigue does not change the rating.
    flat = ResponderModel(physical_per_fatigue=0.0)
    assert _answers(tired, flat)[0]["physical"] == _answers(calm, flat)[0]["physical"]
