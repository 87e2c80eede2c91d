"""The report's frame-timing section, figure and methods sentence (study.analysis.frames), on a
copy of the small demo whose recorded runs are given frame logs by the real run feed: the body
runs shown on a 72 Hz headset at full rate, the transmitter runs on one that misses frames."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from core.fsio import atomic_write_json
from sim.frames import FrameTimes, RecordedFeed, Tick
from study.analysis import frames as frame_report
from study.analysis.report import analyze
from study.records.participants import ResultsRoot
from study.records.protocol import RECORDED_RUN

DT = 0.01
PERIOD = 1 / 72


def _show(run_dir: Path, slow_every: int | None, n_frames: int = 144) -> dict:
    """Show a scripted run on a 72 Hz display through the real feed; ``slow_every``: every
    that many frames one period goes without a new frame."""
    t = [0.5]

    def ticks(after: int) -> list[Tick]:
        newest = math.floor((t[0] - 0.001) / DT)
        out = []
        for k in range(max(after + 1, newest - 127, 0), newest + 1):
            u = np.array([float(k // 4), 0, 0, 0, 2.0])
            pos = np.array([[0.02 * k, 0, 1.0]])
            out.append(Tick(k, k * DT, pos, np.zeros(1, np.int8), 0, 0.0, np.zeros(0, bool), u,
                            k * DT - 0.004))  # fmt: skip
        return out

    feed = RecordedFeed(ticks, run_dir, DT)
    k = round(t[0] / PERIOD) + 1
    for i in range(n_frames):
        if slow_every and i and i % slow_every == 0:
            k += 1  # a vsync without a new frame
        t[0] = k * PERIOD
        d = (k + 1) * PERIOD
        feed.frame_at(d)
        feed.frame_shown(FrameTimes("headset", d, PERIOD, t[0], t[0], t[0] + 0.004, (2.0, 2.0)))
        k += 1
    q = feed.close()
    assert q is not None
    meta_path = run_dir / "meta.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    meta["quality"] = {**meta.get("quality", {}), "frames": q}
    atomic_write_json(meta_path, meta)
    return q


@pytest.fixture
def shown_root(small_demo, tmp_path) -> Path:
    root = tmp_path / "root"
    shutil.copytree(small_demo.root, root)
    results = ResultsRoot(root)
    for pid in results.participant_ids():
        p = results.open(pid, write=False)
        for step in p.protocol.steps:
            if step.kind != RECORDED_RUN:
                continue
            run_dir = p.completed_run(step.id)
            assert run_dir is not None
            _show(run_dir, None if step.interface == "body" else 24)
        p.close()
    return root


def test_the_report_states_the_frame_timing_per_interface(shown_root, tmp_path) -> None:
    out = tmp_path / "report"
    report = analyze(shown_root, out, figures=[frame_report.FIGURE_KEY])
    table = pd.read_csv(out / frame_report.TABLE_NAME)
    used = table[table["used"]]
    assert len(used) == 8 and set(used["interface"]) == {"body", "transmitter"}
    body = used[used["interface"] == "body"]
    tx = used[used["interface"] == "transmitter"]
    assert (body["missed"] == 0).all() and not body["flagged"].any()
    assert (tx["missed"] == 5).all()  # frames 24, 48, ..., 120 each cost a period
    assert tx["flagged"].all()  # 5 of 149 periods: above 1 %
    rows = {r.interface: r for r in frame_report.summary(report.data.frames)}
    assert rows["transmitter"].missed == 20 and rows["body"].missed == 0
    assert rows["transmitter"].missed_share == pytest.approx(20 / (4 * 149))
    assert rows["body"].display_hz == pytest.approx(72.0)
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## Display frame timing" in md
    assert "| Transmitter | 4 | headset | " in md or "| RC transmitter | 4 | headset | " in md
    sentence = frame_report.methods_sentence(list(rows.values()))
    assert sentence.startswith("Frames were rendered on the headset at 72 Hz")
    assert "of display periods were missed" in sentence
    assert "median input-to-photon latency was" in sentence
    assert f"Methods: {sentence}" in md
    lat = report.data.frames.latency
    assert len(lat["body"]) > 0 and len(lat["transmitter"]) > 0
    assert f"{np.median(lat['body']):.0f} ms with body" in sentence
    png = out / "figures" / frame_report.FIGURE_NAME
    assert png.exists() and png.with_suffix(".svg").exists() and png.with_suffix(".pdf").exists()
    assert f"figures/{frame_report.FIGURE_NAME}" in md
    assert report.files["frame_timing"] == out / frame_report.TABLE_NAME
    # the frame flags reach the run table like the loop's
    runs = pd.read_csv(out / "runs.csv")
    flagged = runs[runs["quality_flags"].fillna("").str.contains("missed frames")]
    assert len(flagged) == 4


def test_a_study_without_frame_logs_says_so(small_demo, tmp_path) -> None:
    out = tmp_path / "report"
    analyze(small_demo.root, out, figures=[])
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## Display frame timing" in md and "No recorded run used here has a frame log" in md
    assert not (out / "figures" / frame_report.FIGURE_NAME).exists()


def test_the_methods_sentence_from_known_figures() -> None:
    rows = [
        frame_report.InterfaceFrames("transmitter", 2, ("headset",), 72.0, 71.5, 3, 300,
                                     0.01, 41.7, 100, 35.2, 48.9, 52.0, 0),
        frame_report.InterfaceFrames("body", 2, ("headset",), 72.0, 71.9, 0, 300, 0.0,
                                     13.9, 90, 38.0, 45.5, 47.0, 0),
    ]  # fmt: skip
    s = frame_report.methods_sentence(rows)
    assert s == (
        "Frames were rendered on the headset at 72 Hz (mean achieved rate 71.7 Hz over 4 "
        "recorded runs); 0.5 % of display periods were missed (no new frame); median "
        "input-to-photon latency was 35 ms with the transmitter (p99 49 ms, n = 100) and 38 ms "
        "with body motion (p99 46 ms, n = 90)."
    )


def test_a_run_that_never_closed_has_its_frame_quality_computed_from_its_log(tmp_path) -> None:
    """The console stopped before the run closed: meta.json has no quality.frames, the frame
    log is on disk, and the report computes the figures from it."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    atomic_write_json(run_dir / "meta.json", {"outcome": "running"})
    q = _show(run_dir, slow_every=24)
    meta = json.loads((run_dir / "meta.json").read_text(encoding="utf-8"))
    del meta["quality"]
    atomic_write_json(run_dir / "meta.json", meta)
    runs = pd.DataFrame(
        [{"run_dir": str(run_dir), "participant": "P01", "interface": "transmitter",
          "step": "transmitter.run1", "run_id": "r1", "used": True, "kind": RECORDED_RUN}]
    )  # fmt: skip
    timing = frame_report.frame_timing(runs)
    (row,) = timing.runs.to_dict("records")
    assert row["missed"] == q["missed"] == 5 and row["flagged"]
    assert row["latency_p50_ms"] == pytest.approx(q["latency_p50_ms"], abs=2e-3)  # file: to 1 us
    assert len(timing.latency["transmitter"]) == q["latency_n"]
