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
from sim.logger import OUTCOMES, RunLogger
from study.analysis.figures import co_change_matrices
from study.analysis.report import analyze, attainability_note, calibration_spans
from study.analysis.stats import compare
from study.records.participants import ResultsRoot
from study.records.questionnaires import (
    TLX_KEYS,
    Demographics,
    FinalResponse,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)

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
        # Free practice ends when the experimenter ends it (outcome "ended" where the logger
        # knows it); traversals when the swarm finishes.
        free = slot.step.kind == "free_practice" and "ended" in OUTCOMES
        log.close("ended" if free else "finished")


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
    # The figures are tested in test_report_figures.py; here only the one cheap to draw.
    rep = analyze(
        study / "participants",
        out,
        progress=lambda *a: progress.append(a),
        figures=["subjective"],
    )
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
    assert figs == {f"fig5_subjective_responses.{ext}" for ext in ("png", "pdf", "svg")}
    md = (out / "report.md").read_text()
    for f in figs:
        assert f"figures/{f}" in md
    assert "Synthetic data" in md
    assert "Table I" in md and "Sagittal torso" in md
    assert rep.files["report"] == out / "report.md"
    cal = pd.read_csv(out / "calibration_spans.csv")
    assert len(cal) == 4 and cal["sagittal_torso_deg"].tolist() == [45, 50, 55, 60]


def test_co_change_matrix_is_symmetric(study):
    rep = analyze(study / "participants", study / "report2", figures=())
    mats = co_change_matrices(rep.data.participants)
    for m in mats.values():
        np.testing.assert_allclose(m, m.T)
        assert np.isfinite(np.diag(m)).all()


def test_calibration_spans_from_ranges():
    from devices.body.calibration import CalibrationRanges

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
    assert main(["analyze", str(study / "participants"), "--out", str(out), "--no-figures"]) == 0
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
    assert "Not drawn: no data for it." in md and "consent" not in md.split("## Sessions")[0]
    assert "| P02 | " in md and "demographics" in md
    with pytest.raises(Exception, match="outside the results root"):
        analyze(tmp_path / "participants", tmp_path / "participants" / "report")


def _step_path(root: Path, pid: str, step_id: str) -> Path:
    p = ResultsRoot(root).open(pid, write=False)
    rec = p.step_record(step_id)
    return p.folder / (rec.file or f"runs/{rec.run_id}")


def test_missing_and_corrupt_participant_files_are_problems_naming_them(tmp_path, capsys):
    """A deleted calibration.json, a truncated final-questions file, a corrupt TLX file and a
    recorded run without meta.json: analyze reports each as one problem line naming the file,
    leaves that part out and goes on (issue 9, item 5)."""
    root = tmp_path / "participants"
    build_study(root, n=3)
    cal = _step_path(root, "P01", "calibration")
    cal.unlink()
    final = _step_path(root, "P02", "final")
    final.write_bytes(final.read_bytes()[:25])  # a torn write
    tlx = _step_path(root, "P03", "body.tlx")
    tlx.write_text('{"questionnaire": "nasa_tlx", "ratings": ', encoding="utf-8")
    run = _step_path(root, "P03", "transmitter.run1")
    (run / "meta.json").unlink()

    rep = analyze(root, tmp_path / "out", figures=())
    problems = rep.data.problems
    assert any(f"{cal}: missing" in m and m.startswith("P01 calibration") for m in problems)
    assert any(str(final) in m and "not valid JSON" in m for m in problems)
    assert any(str(tlx) in m and m.startswith("P03 body TLX") for m in problems)
    assert any(str(run / "meta.json") in m and "missing" in m for m in problems)
    # Only that part is left out: the other participants' and the other files' data stay in.
    assert rep.data.calibration["participant"].tolist() == ["P02", "P03"]
    assert rep.data.final["participant"].tolist() == ["P01", "P03"]
    table = rep.data.participants.set_index(["participant", "interface"])
    assert np.isnan(table.loc[("P03", "body"), "tlx_weighted"])
    assert table.loc[("P03", "body"), "sus"] == 75.0  # the SUS of that block is still read
    assert table.loc[("P02", "body"), "tlx_weighted"] > 0
    runs = rep.data.runs.set_index(["participant", "run_id"])
    assert runs.loc[("P03", run.name), "error"] == f"{run / 'meta.json'}: missing; not a run folder"
    assert runs.loc[("P03", run.name), "used"]  # a recorded run: P03 drops out of its outcomes
    assert (tmp_path / "out" / "stats.csv").exists() and (tmp_path / "out" / "report.md").exists()
    # The command line shows them as warnings and succeeds (no traceback).
    assert main(["analyze", str(root), "--out", str(tmp_path / "out2"), "-q", "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert f"warning: P01 calibration: {cal}: missing" in err
    assert "Traceback" not in err


def test_a_participant_whose_session_cannot_be_read_is_skipped(tmp_path):
    root = tmp_path / "participants"
    build_study(root, n=2)
    session = root / "P02" / "session.json"
    session.write_bytes(session.read_bytes()[:40])
    rep = analyze(root, tmp_path / "out", figures=())
    assert any(m.startswith("P02:") and str(session) in m for m in rep.data.problems)
    assert rep.data.sessions["participant"].tolist() == ["P01"]


def test_the_report_uses_only_counting_runs_and_lists_excluded_kept_and_flagged(tmp_path):
    """An all-crashed attempt repeated, a timeout kept as recorded with a reason, a redone run,
    and a run with input faults: runs.csv and report.md say which counts and why."""
    root = tmp_path / "participants"
    results = build_study(root, n=2)
    p = results.open("P01")
    course1 = load_course("course1")
    first = p.condition_order[0]
    # Redo the first recorded run: an all-crashed attempt, then a timeout kept as recorded.
    old_run = p.step_record(f"{first}.run1").run_id
    p.redo_step(f"{first}.run1", "participant was not ready")
    crashed = p.begin_run()
    with RunLogger(crashed.path, N_AGENTS, dict(crashed.meta, course="course1")) as log:
        log.write_sample(0.0, np.zeros(5), 0.0, 0, np.zeros(3), np.zeros((3, 3)), np.zeros(3))
        log.close("all_crashed")
    assert not p.finish_run(crashed.run_id)
    kept = p.begin_run()
    fake_run(kept, course1, 5.0, 1.5, seed=99)
    meta = json.loads((kept.path / "meta.json").read_text())
    meta["outcome"] = "timeout"  # as if the swarm had not crossed the finish in time
    meta["quality"] = {"faults": 2, "fault_s": 0.4, "lateness_p99_ms": 1.0, "sources": {}}
    (kept.path / "meta.json").write_text(json.dumps(meta))
    assert not p.finish_run(kept.run_id)
    p.keep_run(kept.run_id, "software stopped the clock early")
    assert p.done

    out = tmp_path / "report"
    analyze(root, out, figures=())
    runs = pd.read_csv(out / "runs.csv")
    by_id = runs[runs.participant == "P01"].set_index("run_id")  # run ids are per participant
    assert by_id.loc[old_run, "status"] == "superseded" and not by_id.loc[old_run, "used"]
    assert by_id.loc[crashed.run_id, "status"] == "invalid"
    assert not by_id.loc[crashed.run_id, "used"]
    assert by_id.loc[kept.run_id, "status"] == "kept_invalid" and by_id.loc[kept.run_id, "used"]
    assert bool(by_id.loc[kept.run_id, "flagged"])
    assert int(runs[(runs.participant == "P01") & runs.used].shape[0]) == 4
    md = (out / "report.md").read_text()
    section = md.split("## Run validity and timing quality", 1)[1].split("\n## ", 1)[0]
    assert f"({old_run}): **excluded**: step redone: participant was not ready" in section
    assert f"({crashed.run_id}): **excluded**: every agent crashed" in section
    assert (
        f"({kept.run_id}): **kept as recorded** although the run reached its time limit "
        "without finishing; the experimenter's reason: software stopped the clock early; "
        "also flagged: 2 input fault(s)"
    ) in section
    assert "P02" not in section  # nothing to say about a clean participant


def _with_faults(run_dir: Path) -> None:
    meta = json.loads((run_dir / "meta.json").read_text())
    meta["quality"] = {"faults": 3, "fault_s": 0.6, "lateness_p99_ms": 1.0, "sources": {}}
    (run_dir / "meta.json").write_text(json.dumps(meta))


def test_each_run_is_listed_once_with_one_status_and_a_redone_questionnaire_with_its_reason(
    tmp_path,
):
    """A redone run that was also flagged is one line (excluded, with its flags), not an
    'excluded' line plus a 'flagged (not used)' one; a used flagged run is one 'flagged (used)'
    line; a redone TLX is listed with the experimenter's reason, the superseded file named and
    still on disk, and only the newer answers are used."""
    root = tmp_path / "participants"
    results = build_study(root, n=2)
    p = results.open("P01")
    first = p.condition_order[0]
    course = load_course(p.protocol.step(f"{first}.run1").course)
    old_run = p.step_record(f"{first}.run1").run_id
    flagged_used = p.step_record(f"{first}.run2").run_id
    _with_faults(p.folder / "runs" / old_run)
    _with_faults(p.folder / "runs" / flagged_used)
    p.redo_step(f"{first}.run1", "the headset slipped")
    again = p.begin_run()
    fake_run(again, course, 5.5, 0.3, seed=7)
    assert p.finish_run(again.run_id)
    # The TLX of the first block, redone: the first answers rated physical demand 80/30.
    old_tlx = p.step_record(f"{first}.tlx").file
    p.redo_step(f"{first}.tlx", "the participant rated the wrong interface")
    pairs = tlx_pair_order(np.random.default_rng(3))
    p.submit_tlx(TLXResponse(dict.fromkeys(TLX_KEYS, 10), pairs, [a for a, _ in pairs]))
    new_tlx = p.step_record(f"{first}.tlx").file
    assert p.done and new_tlx != old_tlx
    p.close()

    rep = analyze(root, tmp_path / "out", figures=())
    md = (tmp_path / "out" / "report.md").read_text()
    section = md.split("## Run validity and timing quality", 1)[1].split("\n## ", 1)[0]
    items = [line for line in section.splitlines() if line.startswith("- ")]
    for rid in (old_run, flagged_used):
        assert sum(f"({rid})" in line for line in items) == 1, rid
    assert (
        f"({old_run}): **excluded**: step redone: the headset slipped; "
        "also flagged: 3 input fault(s)"
    ) in section
    assert f"({flagged_used}): **flagged** (used): 3 input fault(s)" in section
    assert "not used" not in section
    assert len(items) == 2

    redone = md.split("## Redone steps", 1)[1].split("\n## ", 1)[0]
    lines = [line for line in redone.splitlines() if line.startswith("- ")]
    assert len(lines) == 1, redone  # the redone run is in the run list, not here
    assert lines[0].startswith(f"- P01 `{first}.tlx`: redone because the participant rated ")
    assert f"`{old_tlx}` is superseded and not used" in lines[0]
    assert f"the answers used are in `{new_tlx}`" in lines[0]
    assert (p.folder / old_tlx).exists()
    table = rep.data.participants.set_index(["participant", "interface"])
    assert table.loc[("P01", first), "tlx_weighted"] == pytest.approx(10.0)


def test_a_report_without_redone_steps_has_no_such_section(study, tmp_path):
    analyze(study / "participants", tmp_path / "out", figures=())
    md = (tmp_path / "out" / "report.md").read_text()
    assert "## Redone steps" not in md
    assert "## Run validity and timing quality" in md


def test_an_invalid_run_that_completed_its_step_under_the_old_rule_is_left_out(tmp_path):
    """Before run validity, an all-crashed recorded run completed its step: analyze of such a
    results root leaves it out and says so, instead of averaging it in."""
    root = tmp_path / "participants"
    build_study(root, n=1)
    p = ResultsRoot(root).open("P01")
    run_dir = p.completed_run("body.run1")
    meta = json.loads((run_dir / "meta.json").read_text())
    meta["outcome"] = "all_crashed"
    (run_dir / "meta.json").write_text(json.dumps(meta))
    data = analyze(root, tmp_path / "report", figures=()).data
    row = data.runs.set_index("run_id").loc[run_dir.name]
    assert not row["used"] and row["status"] == "invalid"
    assert row["status_reason"] == "every agent crashed"
    assert any("is not valid (every agent crashed)" in m for m in data.problems)


@pytest.mark.parametrize("kind", [None, "tlx"])
def test_a_counted_run_whose_meta_json_no_longer_says_a_run_kind_is_left_out(tmp_path, kind):
    """The one rule (study.records.validity.analysis_standing): a run counts only when it is
    valid or kept. A recorded run whose meta.json lost its kind (or names no run kind) is not a
    valid run step (the records refuse it); collect used to count it anyway (its own check took
    "cannot judge" for "valid"), so its numbers entered the statistics."""
    root = tmp_path / "participants"
    build_study(root, n=1)
    run_dir = ResultsRoot(root).open("P01", write=False).completed_run("body.run1")
    meta = json.loads((run_dir / "meta.json").read_text())
    if kind is None:
        del meta["kind"]
    else:
        meta["kind"] = kind
    (run_dir / "meta.json").write_text(json.dumps(meta))
    data = analyze(root, tmp_path / "report", figures=()).data
    row = data.runs.set_index("run_id").loc[run_dir.name]
    assert not row["used"] and row["status"] == "invalid"
    assert row["status_reason"] == f"its meta.json names no run kind (kind {kind!r})"
    assert row["valid"] is False or row["valid"] == False  # noqa: E712
    assert any(f"{run_dir.name}: completed the step but is not valid" in m for m in data.problems)
    assert "P01: 3 recorded runs instead of 4" in data.problems
    body = data.participants.set_index("interface").loc["body"]
    assert body["n_runs"] == 1  # the other body recorded run only


def _edit_session(root: Path, pid: str, edit) -> Path:
    path = root / pid / "session.json"
    session = json.loads(path.read_text(encoding="utf-8"))
    edit(session)
    path.write_text(json.dumps(session), encoding="utf-8")
    return path


def test_records_of_the_wrong_shape_undecodable_or_missing_are_one_problem_each(tmp_path, capsys):
    """Valid JSON of the wrong shape, non-UTF-8 bytes and a file named by session.json that is
    not there: analyze names each bad file in one problem line (also in report.md), leaves out
    what it holds, and analyses every other participant (issue 11, finding 10)."""
    root = tmp_path / "participants"
    build_study(root, n=7)
    bad: dict[str, Path] = {}
    # Whole participants that cannot be read: their session.json.
    bad["P01"] = _edit_session(root, "P01", lambda s: s.update(protocol="fast"))
    session2 = root / "P02" / "session.json"
    session2.write_bytes(b"\xff\xfe" + session2.read_bytes())
    bad["P02"] = session2
    bad["P05"] = _edit_session(root, "P05", lambda s: s.update(attempts={"body.run1": 1}))

    def run_id_as_list(s):
        rec = next(r for r in s["steps_completed"] if r["step"] == "body.run1")
        rec["run_id"] = [rec["run_id"]]

    bad["P06"] = _edit_session(root, "P06", run_id_as_list)
    # Single records of participants who are otherwise fine.
    sus = _step_path(root, "P03", "body.sus")
    sus.write_text('["not", "a", "SUS", "record"]', encoding="utf-8")
    tlx = _step_path(root, "P04", "transmitter.tlx")
    tlx.write_bytes(b"\x80" + tlx.read_bytes())
    final = _step_path(root, "P04", "final")
    final.unlink()
    spans = _step_path(root, "P03", "calibration")
    spans.write_text('{"spans": [1, 2, 3]}', encoding="utf-8")

    rep = analyze(root, tmp_path / "out", figures=())
    problems = rep.data.problems
    for path in [*bad.values(), sus, tlx, final, spans]:
        lines = [m for m in problems if str(path) in m]
        assert len(lines) == 1, (path, problems)
    for pid, path in bad.items():
        assert any(m.startswith(f"{pid}") and "skipped" in m for m in problems if str(path) in m)
    assert rep.data.sessions["participant"].tolist() == ["P03", "P04", "P07"]
    table = rep.data.participants.set_index(["participant", "interface"])
    assert sorted(set(table.index.get_level_values(0))) == ["P03", "P04", "P07"]
    assert (table["n_runs"] == 2).all()  # every run of the readable participants is in
    assert np.isnan(table.loc[("P03", "body"), "sus"]) and table.loc[("P03", "body"), "tlx_raw"]
    assert np.isnan(table.loc[("P04", "transmitter"), "tlx_weighted"])
    assert table.loc[("P04", "transmitter"), "sus"] == 75.0
    assert rep.data.final["participant"].tolist() == ["P03", "P07"]
    assert rep.data.calibration["participant"].tolist() == ["P04", "P07"]
    md = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    listed = md.split("## Problems found", 1)[1].split("\n## ", 1)[0]
    for path in [*bad.values(), sus, tlx, final, spans]:
        assert str(path) in listed
    # The command line: warnings, exit 0, no traceback.
    assert main(["analyze", str(root), "--out", str(tmp_path / "out2"), "-q", "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"{bad['P05']}" in err


def test_an_invalid_tlx_leaves_the_same_blocks_valid_sus_in(tmp_path):
    """A TLX record with a rating of 150 is one problem naming its file; the SUS of that block
    is read on its own and stays in participants.csv and the statistics (issue 11, finding 6)."""
    root = tmp_path / "participants"
    build_study(root, n=2)
    tlx = _step_path(root, "P01", "body.tlx")
    record = json.loads(tlx.read_text(encoding="utf-8"))
    record["ratings"]["mental"] = 150
    tlx.write_text(json.dumps(record), encoding="utf-8")
    out = tmp_path / "out"
    rep = analyze(root, out, figures=())
    lines = [m for m in rep.data.problems if str(tlx) in m]
    assert len(lines) == 1 and lines[0].startswith("P01 body TLX") and "150" in lines[0]
    assert not any("SUS" in m for m in rep.data.problems)
    table = pd.read_csv(out / "participants.csv").set_index(["participant", "interface"])
    assert np.isnan(table.loc[("P01", "body"), "tlx_weighted"])
    assert table.loc[("P01", "body"), "sus"] == 75.0
    assert table.loc[("P01", "transmitter"), "tlx_weighted"] > 0  # the other block is whole
    stats = pd.read_csv(out / "stats.csv").set_index("outcome")
    assert stats.loc["sus", "n"] == 2 and stats.loc["tlx_weighted", "n"] == 1
    md = (out / "report.md").read_text(encoding="utf-8")
    assert str(tlx) in md.split("## Problems found", 1)[1].split("\n## ", 1)[0]


def test_a_participant_whose_session_json_is_lost_is_rebuilt_not_dropped(tmp_path):
    """Issue 11, finding 3: the analysis used to drop such a participant with a log line."""
    from study.analysis.report import collect

    results = ResultsRoot(tmp_path)
    p = results.register("P01", seed=5, synthetic=True)
    p.submit_consent("text", "v1", "EX", True)
    p.submit_demographics(DEMO)
    p.close()
    (tmp_path / "P01" / "session.json").unlink()
    data = collect(tmp_path)
    assert data.sessions["participant"].tolist() == ["P01"]
    (problem,) = data.problems
    assert problem.startswith("P01: session.json is missing; the session was rebuilt")
    assert not (tmp_path / "P01" / "session.json").exists()  # the analysis writes nothing


def test_a_family_with_fewer_than_six_pairs_says_no_exact_test_can_reach_005(study, tmp_path):
    """Four participants: 2/2^4 = 0.125, so every family's section says why its p-values are
    what they are, next to its table, instead of p = 1.000 without comment."""
    rep = analyze(study / "participants", tmp_path / "out", figures=())
    md = (tmp_path / "out" / "report.md").read_text()
    families = md.split("## Results by outcome family", 1)[1].split("\n## Figures", 1)[0]
    sections = families.split("\n### ")[1:]
    assert sections
    for sec in sections:
        assert "With n = 4 pairs no exact two-sided test can reach p < 0.05" in sec, sec
        assert "2/2^4 = 0.125" in sec and "at least 6 pairs" in sec
    assert (rep.stats["p_min"] == 2 / 2**4).any()
    stats_csv = pd.read_csv(tmp_path / "out" / "stats.csv")
    assert "p_min" in stats_csv.columns


def _family_table(n, crashes_nonzero):
    rows = []
    for i in range(n):
        body_c = 1.0 if i < crashes_nonzero else 0.0
        for iface, t, c in (("body", 10.0 + i, body_c), ("transmitter", 12.0 + i, 0.0)):
            rows.append(
                {
                    "participant": f"P{i:02d}",
                    "interface": iface,
                    "completion_time_s": t,
                    "path_length_m": 100.0 + i + (iface == "body"),
                    "mean_speed_mps": 5.0 + 0.1 * i + 0.5 * (iface == "body"),
                    "gate_error_m": 0.5,
                    "crashes": c,
                }
            )
    return compare(pd.DataFrame(rows))


def test_the_attainability_note_covers_holm_and_outcomes_with_few_nonzero_differences():
    # Six pairs reach 0.031 alone, but Holm over the three traversal outcomes makes it 0.094.
    six = _family_table(6, 6)
    note = attainability_note(six, "traversal")
    assert "no exact two-sided test" not in note
    assert "Holm's adjustment over m = 3 outcomes makes it 0.094" in note
    assert "(that takes 7 pairs)" in note  # 3 x 2/128 = 0.047
    # Nine pairs: the traversal family can reach it; the task family's crash count, with only
    # three nonzero differences, cannot, and the note names it (so is the gate error, whose
    # differences are all zero: p = 1 and a floor of 1).
    nine = _family_table(9, 3)
    assert attainability_note(nine, "traversal") == ""
    task = attainability_note(nine, "task")
    assert "Crash count (3 of 9 differences nonzero)" in task
    assert "Gate-centering error (0 of 9 differences nonzero)" in task
    assert attainability_note(nine, "subjective") == ""  # not in the table: nothing to say
