"""The analysis end to end on a small hand-made study: tables, figures, report.md, and the
``analyze`` and ``metrics`` commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from app.cli import main
from sim.course import load_course
from sim.events import Event
from sim.logger import RunLogger
from study.questionnaires import (
    TLX_KEYS,
    Demographics,
    FinalResponse,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)
from study.records import ResultsRoot
from study.report import analyze, calibration_spans, co_change_matrices

DT = 0.05  # coarse ticks keep the fixture fast; the metrics do not assume 100 Hz
N_AGENTS = 3
DEMO = Demographics(
    25,
    {
        "gender": "woman",
        "handedness": "right",
        "vr_experience": "none",
        "drone_experience": "none",
        "gaming_experience": "occasional",
    },
)


def fake_run(slot, course, speed, wobble, seed):
    """Fly the centroid through the course waypoints at ``speed`` with a vertical ``wobble``;
    log it with the real RunLogger into the slot's folder."""
    rng = np.random.default_rng(seed)
    wp = course.waypoints().copy()
    offsets = rng.normal(0, 0.3, size=(len(course.gates), 2))
    for i, g in enumerate(course.gates):
        wp[i + 1] = np.asarray(g.center) + g.lateral * offsets[i, 0] + [0, 0, offsets[i, 1]]
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    t_wp = np.concatenate([[0], np.cumsum(seg) / speed])
    t = np.arange(0, t_wp[-1], DT)
    c = np.stack([np.interp(t, t_wp, wp[:, k]) for k in range(3)], axis=1)
    c[:, 2] += wobble * np.sin(2 * np.pi * t / 4.0) * np.sin(np.pi * t / t_wp[-1])
    u = np.zeros((len(t), 5))
    if wobble < 1:  # body-like: smooth, several commands changing together
        u[:, 0] = speed + 2 * np.sin(t)
        u[:, 2] = 4 * np.sin(t)
        u[:, 4] = 3 + np.sin(t / 2)
    else:  # transmitter-like: one control at a time, in steps
        u[:, 0] = speed
        u[:, 2] = np.round(np.sin(t / 2)) * 4
        u[:, 4] = 3.0
    meta = dict(slot.meta, course=course.id, course_file=course.source, n_agents=N_AGENTS)
    offs = np.array([[0, 0.5, 0], [0, -0.5, 0], [0.5, 0, 0]])
    with RunLogger(slot.path, N_AGENTS, meta) as log:
        log.write_events([Event(0.0, "start", agent=0, x=wp[0, 0], y=wp[0, 1], z=wp[0, 2])])
        k = 1
        for i in range(len(t)):
            while k < len(t_wp) - 1 and t_wp[k] <= t[i]:
                p = wp[k]
                log.write_events([Event(t_wp[k], "gate", gate=k, x=p[0], y=p[1], z=p[2])])
                log.write_events(
                    [Event(t_wp[k], "star", agent=0, star=k * 10 + j) for j in range(5)]
                )
                k += 1
            log.write_sample(t[i], u[i], 0.0, i % N_AGENTS, c[i], c[i] + offs, np.zeros(N_AGENTS))
        p = wp[-1]
        log.write_events([Event(t_wp[-1], "finish", x=p[0], y=p[1], z=p[2])])
        log.write_sample(t_wp[-1], u[-1], 0.0, 0, p, p + offs, np.zeros(N_AGENTS))
        log.close("finished")


def build_study(root: Path, n=4, synthetic=True):
    results = ResultsRoot(root)
    courses = {c: load_course(c) for c in ("practice", "course1", "course2")}
    rng = np.random.default_rng(0)
    for i in range(1, n + 1):
        p = results.register(f"P{i:02d}", seed=11, synthetic=synthetic)
        while (step := p.next_step()) is not None:
            if step.kind == "consent":
                p.submit_consent("text", "v1", "E", True)
            elif step.kind == "demographics":
                p.submit_demographics(DEMO)
            elif step.kind == "calibration":
                p.submit_calibration(
                    {
                        "spans": {
                            "sagittal_torso_deg": 40 + 5 * i,
                            "lateral_torso_deg": 50.0,
                            "head_yaw_deg": 100 + i,
                            "controller_separation_m": 1.0,
                            "controller_height_m": 0.7,
                        }
                    }
                )
            elif step.is_run:
                slot = p.begin_run()
                body = step.interface == "body"
                course = courses[step.course]
                speed = (6.0 if body else 5.0) + 0.1 * i
                fake_run(slot, course, speed, 0.3 if body else 1.5, seed=i * 10 + (step.run or 0))
                assert p.finish_run(slot.run_id)
            elif step.kind == "tlx":
                pairs = tlx_pair_order(rng)
                ratings = dict.fromkeys(TLX_KEYS, 40)
                ratings["physical"] = 80 if step.interface == "body" else 30
                p.submit_tlx(TLXResponse(ratings, pairs, [a for a, _ in pairs]))
            elif step.kind == "sus":
                p.submit_sus(SUSResponse([4, 2, 4, 2, 4, 2, 4, 2, 4, 2]))
            elif step.kind == "final":
                p.submit_final(FinalResponse(("body", "transmitter", "neutral")[i % 3], "body"))
    return results


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    base = tmp_path_factory.mktemp("study")
    build_study(base / "participants")
    return base


def test_analyze_writes_every_table_and_figure(study):
    out = study / "report"
    progress = []
    rep = analyze(study / "participants", out, progress=lambda *a: progress.append(a))
    assert progress and progress[-1][0] == "figures"
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 4 * 8  # 4 participants x 2 interfaces x (free, practice, 2 recorded)
    assert runs["used"].sum() == 16
    assert set(runs.loc[runs.used, "course"]) == {"course1", "course2"}
    parts = pd.read_csv(out / "participants.csv")
    assert len(parts) == 8 and (parts["n_runs"] == 2).all()
    p1b = runs[(runs.participant == "P01") & (runs.interface == "body") & runs.used]
    row = parts[(parts.participant == "P01") & (parts.interface == "body")].iloc[0]
    assert row["completion_time_s"] == pytest.approx(p1b["completion_time_s"].mean())
    assert row["tlx_physical"] == 80 and row["sus"] == 75.0
    stats = pd.read_csv(out / "stats.csv")
    for col in (
        "family",
        "n",
        "mean_transmitter",
        "mean_body",
        "difference",
        "percent_change",
        "W",
        "p",
        "p_holm",
    ):
        assert col in stats.columns
    ct = stats.set_index("outcome").loc["completion_time_s"]
    assert ct["n"] == 4 and ct["mean_body"] < ct["mean_transmitter"]
    assert ct["n_improved"] == 4 and ct["p"] == pytest.approx(2 / 16)
    ev = stats.set_index("outcome").loc["excess_vertical_m"]
    assert ev["mean_body"] < ev["mean_transmitter"]
    phys = stats.set_index("outcome").loc["tlx_physical"]
    assert phys["difference"] == pytest.approx(50.0)
    assert (stats["family"] == "co_change").sum() == 10
    figs = {p.name for p in (out / "figures").iterdir()}
    assert figs == {
        "paired_outcomes.png",
        "co_change.png",
        "trajectories_course2.png",
        "calibration_spans.png",
        "subjective_responses.png",
    }
    for f in (out / "figures").iterdir():
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 5000
    md = (out / "report.md").read_text()
    for f in figs:
        assert f"figures/{f}" in md
    assert "Synthetic data" in md
    assert "Table I" in md and "Sagittal torso" in md
    assert rep.files["report"] == out / "report.md"
    cal = pd.read_csv(out / "calibration_spans.csv")
    assert len(cal) == 4 and cal["sagittal_torso_deg"].tolist() == [45, 50, 55, 60]


def test_co_change_matrix_is_symmetric(study):
    rep = analyze(study / "participants", study / "report2")
    mats = co_change_matrices(rep.data.participants)
    for m in mats.values():
        np.testing.assert_allclose(m, m.T)
        assert np.isfinite(np.diag(m)).all()


def test_calibration_spans_from_ranges():
    from devices.calibration import CalibrationRanges

    r = CalibrationRanges(
        theta_minus=-20,
        theta_plus=35,
        phi_minus=-25,
        phi_plus=26,
        psi0=0,
        psi_left=-60,
        psi_right=55,
        s_min=0.3,
        s_max=1.4,
        h_min=0.6,
        h0=1.0,
        h_max=1.4,
    )
    spans = calibration_spans({"ranges": r.to_dict()})
    assert spans == pytest.approx(
        {
            "sagittal_torso_deg": 55,
            "lateral_torso_deg": 51,
            "head_yaw_deg": 115,
            "controller_separation_m": 1.1,
            "controller_height_m": 0.8,
        }
    )


def test_analyze_cli(study, capsys):
    out = study / "cli-report"
    assert main(["analyze", str(study / "participants"), "--out", str(out)]) == 0
    text = capsys.readouterr()
    assert "report.md" in text.out
    assert (out / "stats.csv").exists()
    assert main(["analyze", str(study / "nothing"), "--out", str(out)]) == 1
    assert "not a results root" in capsys.readouterr().err


def test_metrics_cli(study, capsys):
    run = next((study / "participants" / "P01" / "runs").iterdir())
    assert main(["metrics", str(run), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in (
        "completion_time_s",
        "path_length_m",
        "mean_speed_mps",
        "path_directness",
        "excess_horizontal_m",
        "excess_vertical_m",
        "gate_error_m",
        "collection_yield",
        "crashes",
        "disconnections",
        "command_variation",
        "multi_dof_pct",
        "co_change_pct",
    ):
        assert key in data
    assert list(data["co_change_pct"]) == [
        "fwd-lat",
        "fwd-vert",
        "fwd-yaw",
        "fwd-rho",
        "lat-vert",
        "lat-yaw",
        "lat-rho",
        "vert-yaw",
        "vert-rho",
        "yaw-rho",
    ]
    assert main(["metrics", str(run)]) == 0
    assert "completion time" in capsys.readouterr().out.lower()
    assert main(["metrics", str(study / "missing")]) == 1


def test_analyze_a_study_that_has_not_started(tmp_path):
    root = ResultsRoot(tmp_path / "participants")
    root.register("P01", seed=1)
    p = root.register("P02")
    p.submit_consent("text", "v1", "E", True)
    rep = analyze(tmp_path / "participants", tmp_path / "out")
    assert rep.stats.empty or (rep.stats["n"] == 0).all()
    assert not (tmp_path / "out" / "figures").exists() or not any(
        (tmp_path / "out" / "figures").iterdir()
    )
    md = (tmp_path / "out" / "report.md").read_text()
    assert "not drawn: no data" in md and "consent" not in md.split("## Sessions")[0]
    assert "| P02 | " in md and "demographics" in md
    with pytest.raises(Exception, match="outside the results root"):
        analyze(tmp_path / "participants", tmp_path / "participants" / "report")
