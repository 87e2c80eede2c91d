"""The synthetic study end to end: the protocol through the synthetic participants of both
interfaces, every file marked synthetic, the analysis written, and the data independent of the
number of worker processes."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from study.demo import DemoSettings, SyntheticResponder, draw_traits, run_demo
from study.protocol import ProtocolSettings
from study.records import RecordError, ResultsRoot

# All runs on the short practice course keep the test quick; the 14-participant demo on the real
# courses is the benchmark (benchmarks/bench_demo.py).
FAST = ProtocolSettings(recorded_courses=("practice", "practice"))


@pytest.mark.slow
def test_demo_runs_the_protocol_and_is_reproducible(tmp_path):
    a = run_demo(
        tmp_path / "a",
        DemoSettings(participants=2, seed=5, workers=2, free_practice_s=1.0, protocol=FAST),
    )
    assert a.runs == 16 and a.participants == ["P01", "P02"]
    root = ResultsRoot(a.root)
    orders = [p.condition_order for p in root.participants()]
    assert orders[0] != orders[1]  # counterbalanced
    for p in root.participants():
        assert p.done and p.synthetic
        assert len(p.run_dirs()) == 8
    files = [f for f in a.root.rglob("*.json")]
    assert len(files) > 20
    for f in files:
        assert json.loads(f.read_text())["synthetic"] is True, f
    ledger = pd.read_csv(a.root / "ledger.csv")
    assert ledger["synthetic"].tolist() == [True, True]
    body_run = root.open("P01").completed_run("body.run1")
    meta = json.loads((body_run / "meta.json").read_text())
    assert (
        meta["mapping"]["kind"] == "body" and meta["participant_model"]["kind"] == "synthetic-body"
    )
    header = (body_run / "samples.csv").read_text().split("\n", 1)[0].split(",")
    assert "raw_theta" in header and "raw_u_fwd" in header  # the full device pipeline
    rep = a.report.out
    for name in ("runs.csv", "participants.csv", "stats.csv", "report.md"):
        assert (rep / name).exists()
    assert "Synthetic data" in (rep / "report.md").read_text()
    cal = pd.read_csv(rep / "calibration_spans.csv")
    assert len(cal) == 2 and cal.notna().all().all()

    # The same seed on one worker gives the same data.
    b = run_demo(
        tmp_path / "b",
        DemoSettings(participants=2, seed=5, workers=1, free_practice_s=1.0, protocol=FAST),
    )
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
        r.note_run(iface, {"usage": 0.4, "trouble": 1.0, "missed": 0.6})
        assert 0 <= r.tlx(iface).score().weighted <= 100
        assert 0 <= r.sus(iface).score() <= 100
    r.final().validate()
    r.demographics().validate()
    assert draw_traits(3, 1) == draw_traits(3, 1) and draw_traits(3, 1) != draw_traits(3, 2)
