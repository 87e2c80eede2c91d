"""The BIDS export (study/export/bids.py, ``swarm-study export-bids``): a hand-built results root
exported and checked file by file, and a 2-participant synthetic study exported and validated
with the BIDS validator (bids-validator-deno, bundled schema, no network) with no errors."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from app.cli import main as cli_main
from sim.events import Event
from sim.logger import RunLogger
from sim.runfolder import read_events, read_samples
from study.export.bids import (
    FRAMES_DICTIONARY,
    TRACKING_SYSTEMS,
    BidsError,
    check_key_path,
    export_bids,
    sample_columns_dictionary,
    write_key,
)
from study.records.participants import ResultsRoot
from study.records.questionnaires import (
    TLX_KEYS,
    TLX_PAIRS,
    Demographics,
    FinalResponse,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)

EXPERIMENTER = "XQZ"  # initials that must never reach the export
COMMENT = "I am Jane Roe from the third floor"
BODY_RAW = ("raw_theta", "raw_phi", "raw_psi", "raw_h", "raw_s")
TX_RAW = ("raw_fwd", "raw_lat", "raw_thr", "raw_yaw", "raw_knob")
CMD_RAW = ("raw_u_fwd", "raw_u_lat", "raw_u_vert", "raw_u_yaw", "raw_u_rho")


# ----------------------------------------------------------------------------------------------
# A hand-built results root


def _fly(slot, interface: str, seed: int, n: int = 25) -> None:
    """A short run through the real logger: 2 agents, the raw device columns of the interface
    (the first tick without a device sample, as the run loop logs it), and a few events."""
    raw_cols = (BODY_RAW if interface == "body" else TX_RAW) + CMD_RAW
    rng = np.random.default_rng(seed)
    with RunLogger(slot.path, 2, slot.meta, raw_columns=raw_cols) as log:
        log.write_events([Event(0.0, "start", agent=0, x=0.0, y=0.0, z=5.0)])
        for i in range(n):
            raw = [np.nan] * len(raw_cols) if i == 0 else rng.normal(size=len(raw_cols)).tolist()
            pos = rng.normal(size=(2, 3))
            log.write_sample(
                i * 0.01, rng.normal(size=5), 1.5 * i, i % 2, pos.mean(0), pos, np.array([0, 1]),
                raw=raw,
            )  # fmt: skip
            if i == 10:
                log.write_events(
                    [
                        Event(0.1, "star", agent=1, gate=1, star=3, x=1.0, y=2.0, z=3.0),
                        Event(0.095, "gate", gate=1, x=1.0, y=0.5, z=4.0),  # interpolated
                    ]
                )
        log.close("ended" if slot.step.kind == "free_practice" else "finished")


def _tlx(seed: int) -> TLXResponse:
    pairs = tlx_pair_order(np.random.default_rng(seed))
    ratings = {k: 5 * (i + seed) for i, k in enumerate(TLX_KEYS)}
    return TLXResponse(ratings, pairs, [b if j % 3 else a for j, (a, b) in enumerate(pairs)])


def _drive(p, age: int, seed: int) -> None:
    while (step := p.next_step()) is not None:
        if step.kind == "consent":
            p.submit_consent("I agree.", "v1", EXPERIMENTER, True)
        elif step.kind == "demographics":
            answers = {
                "gender": "woman",
                "handedness": "left",
                "vr_experience": "none",
                "drone_experience": "occasional",
                "gaming_experience": "regular",
            }
            p.submit_demographics(Demographics(age, answers))
        elif step.kind == "calibration":
            p.submit_calibration({"poses": [], "spans": {"head_yaw_deg": 100.0}})
        elif step.is_run:
            slot = p.begin_run()
            _fly(slot, step.interface, seed)
            assert p.finish_run(slot.run_id)
        elif step.kind == "tlx":
            p.submit_tlx(_tlx(seed + (step.interface == "body")))
        elif step.kind == "sus":
            p.submit_sus(SUSResponse([1 + (i + seed) % 5 for i in range(10)]))
        elif step.kind == "final":
            p.submit_final(FinalResponse("body", "transmitter", COMMENT))


@pytest.fixture
def tiny_root(tmp_path):
    root = ResultsRoot(tmp_path / "results")
    for pid, age, seed in (("P07", 93, 1), ("P09", 24, 2)):
        p = root.register(pid, seed=0, experimenter=EXPERIMENTER)
        try:
            _drive(p, age, seed)
        finally:
            p.close()
    return root


def _tsv(path: Path) -> pd.DataFrame:
    return pd.read_csv(
        path, sep="\t", na_values=["n/a"], keep_default_na=False, float_precision="round_trip"
    )


def _all_text(folder: Path) -> str:
    return "\n".join(
        p.read_text(encoding="utf-8") for p in sorted(folder.rglob("*")) if p.is_file()
    )


def test_export_of_a_hand_built_root(tiny_root, tmp_path):
    out = tmp_path / "bids"
    res = export_bids(tiny_root.root, out)
    assert res.problems == []
    assert res.subjects == {"P07": "sub-01", "P09": "sub-02"}  # ledger order
    assert len(res.runs) == 2 * 4  # the recorded runs only
    # File names: sub, ses, task (the course), tracksys, acq (the interface), run.
    beh = out / "sub-01/ses-01/beh"
    assert sorted(p.name for p in beh.glob("*_beh.tsv")) == [
        "sub-01_ses-01_task-course1_acq-body_run-1_beh.tsv",
        "sub-01_ses-01_task-course1_acq-transmitter_run-1_beh.tsv",
        "sub-01_ses-01_task-course2_acq-body_run-1_beh.tsv",
        "sub-01_ses-01_task-course2_acq-transmitter_run-1_beh.tsv",
    ]
    motion = out / "sub-01/ses-01/motion"
    assert sorted(p.name for p in motion.glob("*_motion.tsv")) == [
        f"sub-01_ses-01_task-{c}_tracksys-{t}_acq-body_run-1_motion.tsv"
        for c in ("course1", "course2")
        for t in ("imu", "quest")
    ]  # body runs only

    # beh.tsv is samples.csv: the same header, and every cell the same text (empty -> n/a).
    p07 = ResultsRoot(tiny_root.root).open("P07", write=False)
    run_dir = p07.completed_run("body.run1")
    src = (run_dir / "samples.csv").read_text().splitlines()
    got = (beh / "sub-01_ses-01_task-course1_acq-body_run-1_beh.tsv").read_text().splitlines()
    assert len(got) == len(src) == 26
    for a, b in zip(src, got, strict=True):
        assert b.split("\t") == [c if c else "n/a" for c in a.split(",")]
    assert got[1].split("\t")[-10:] == ["n/a"] * 10  # no device sample on the first tick

    # The sidecar describes every column of its table.
    sidecar = json.loads((beh / "sub-01_ses-01_task-course1_acq-body_run-1_beh.json").read_text())
    for col in got[0].split("\t"):
        assert sidecar[col]["Description"], col
    assert sidecar["raw_theta"]["Units"] == "deg" and sidecar["s1"]["Levels"]["2"] == "crashed"
    assert sidecar["TaskName"] == "course1" and sidecar["Interface"] == "body"

    # events.tsv: onset, duration, trial_type first, sorted by onset (the interpolated gate
    # crossing before the star logged ahead of it), -1 and empty positions kept as logged.
    ev = _tsv(beh / "sub-01_ses-01_task-course1_acq-body_run-1_events.tsv")
    assert list(ev.columns[:3]) == ["onset", "duration", "trial_type"]
    assert ev["trial_type"].tolist() == ["start", "gate", "star"]
    assert ev["onset"].tolist() == sorted(ev["onset"])
    assert ev["duration"].eq(0).all()
    src_ev = read_events(run_dir)[0].sort_values("t", kind="stable")
    assert ev["onset"].tolist() == src_ev["t"].tolist()
    assert ev["star"].tolist() == src_ev["star"].tolist()
    np.testing.assert_array_equal(ev["x"].to_numpy(), src_ev["x"].to_numpy())

    # Motion: one file per tracking system, no header, latency first, channels.tsv in the
    # same order, values those of the raw columns.
    samples = read_samples(run_dir)[0]
    for ts in TRACKING_SYSTEMS:
        stem = f"sub-01_ses-01_task-course1_tracksys-{ts.label}_acq-body_run-1"
        data = pd.read_csv(
            motion / f"{stem}_motion.tsv",
            sep="\t",
            header=None,
            na_values="n/a",
            float_precision="round_trip",
        )
        ch = _tsv(motion / f"{stem}_channels.tsv")
        assert list(ch.columns[:5]) == ["name", "component", "type", "tracked_point", "units"]
        assert ch["type"].iloc[0] == "LATENCY"
        cols = [c.column for c in ts.channels]
        np.testing.assert_array_equal(data.to_numpy(), samples[cols].to_numpy())
        meta = json.loads((motion / f"{stem}_motion.json").read_text())
        assert meta["SamplingFrequency"] == 100.0 and meta["TaskName"] == "course1"
        assert meta["MotionChannelCount"] == len(ch) and meta["TrackingSystemName"]
    # The events are beside the motion files as well.
    assert (motion / "sub-01_ses-01_task-course1_acq-body_run-1_events.tsv").exists()

    # participants.tsv: pseudonymous ids, the age binned above 89, every column described.
    part = _tsv(out / "participants.tsv")
    assert part["participant_id"].tolist() == ["sub-01", "sub-02"]
    assert part["age"].tolist() == [89, 24]
    assert part["handedness"].tolist() == ["left", "left"]
    pj = json.loads((out / "participants.json").read_text())
    assert list(part.columns) == list(pj)
    assert part["first_interface"].tolist() == [
        ResultsRoot(tiny_root.root).open(pid, write=False).condition_order[0]
        for pid in ("P07", "P09")
    ]

    # Phenotype: one row per participant, raw answers and scores per interface.
    tlx = _tsv(out / "phenotype/nasa_tlx.tsv")
    assert tlx["participant_id"].tolist() == ["sub-01", "sub-02"]
    rec = p07.completed_file("body.tlx")
    resp = TLXResponse.from_record(rec)
    row = tlx.iloc[0]
    assert row["body_weighted"] == resp.score().weighted
    for k in TLX_KEYS:
        assert row[f"body_{k}"] == rec["ratings"][k]
    for pos, (shown, choice) in enumerate(zip(resp.pairs_shown, resp.choices, strict=True)):
        a, b = next(p for p in TLX_PAIRS if set(p) == set(shown))
        assert row[f"body_pair_{a}_{b}_choice"] == choice
        assert row[f"body_pair_{a}_{b}_order"] == pos + 1
        assert row[f"body_pair_{a}_{b}_left"] == shown[0]
    tj = json.loads((out / "phenotype/nasa_tlx.json").read_text())
    assert "MeasurementToolMetadata" in tj
    assert list(tlx.columns) == [k for k in tj if k != "MeasurementToolMetadata"]
    sus = _tsv(out / "phenotype/sus.tsv")
    assert sus.loc[1, "transmitter_item01"] == 3  # P09: 1 + (0 + 2) % 5
    assert (
        sus.loc[1, "transmitter_sus"]
        == SUSResponse.from_record(
            ResultsRoot(tiny_root.root).open("P09", write=False).completed_file("transmitter.sus")
        ).score()
    )
    final = _tsv(out / "phenotype/final.tsv")
    assert final["preference"].tolist() == ["body", "body"] and "comments" not in final

    # Nothing identifying: no original id, experimenter, free text, run id or path.
    text = _all_text(out)
    assert not re.search(r"\bP0[79]\b", text)
    for leak in (EXPERIMENTER, COMMENT, str(tiny_root.root), "I agree", run_dir.name):
        assert leak not in text, leak
    desc = json.loads((out / "dataset_description.json").read_text())
    assert (
        tuple(map(int, desc["BIDSVersion"].split("."))) >= (1, 9, 0)
        and desc["DatasetType"] == "raw"
    )
    assert (out / "README.md").exists()
    p07.close()


def test_practice_runs_comments_and_the_key(tiny_root, tmp_path):
    out = tmp_path / "bids"
    res = export_bids(tiny_root.root, out, include_practice=True, include_comments=True)
    assert len(res.runs) == 2 * 8
    names = sorted(p.name for p in (out / "sub-02/ses-01/beh").glob("*task-practice*_beh.tsv"))
    # Free practice, then the practice traversal, numbered per course and interface.
    assert names == [
        f"sub-02_ses-01_task-practice_acq-{i}_run-{r}_beh.tsv"
        for i in ("body", "transmitter")
        for r in (1, 2)
    ]
    kinds = {(r.subject, r.acq, r.run): r.kind for r in res.runs if r.task == "practice"}
    assert kinds[("sub-02", "body", 1)] == "free_practice"
    assert kinds[("sub-02", "body", 2)] == "practice_run"
    assert _tsv(out / "phenotype/final.tsv")["comments"].tolist() == [COMMENT, COMMENT]

    with pytest.raises(BidsError, match="inside the dataset"):
        check_key_path(out, out / "key.csv")
    key = write_key(res, tmp_path / "key.csv")
    rows = list(csv.reader(key.read_text().splitlines()))
    assert rows == [["participant", "participant_id"], ["P07", "sub-01"], ["P09", "sub-02"]]
    with pytest.raises(BidsError, match="never overwritten"):
        check_key_path(out, key)
    # A used output folder is refused; the dataset there is left as it is.
    before = _all_text(out)
    with pytest.raises(BidsError, match="not an empty folder"):
        export_bids(tiny_root.root, out)
    assert _all_text(out) == before


def test_withdrawn_and_unreadable_participants_are_left_out(tiny_root, tmp_path):
    withdraw = getattr(tiny_root, "withdraw", None)
    if withdraw is None:
        pytest.skip("the ledger has no withdrawals yet")
    withdraw("P07", "changed their mind", experimenter=EXPERIMENTER)
    res = export_bids(tiny_root.root, tmp_path / "bids")
    assert res.subjects == {"P09": "sub-02"}  # its label, whoever else is exported
    part = _tsv(tmp_path / "bids/participants.tsv")
    assert part["participant_id"].tolist() == ["sub-02"]
    assert not (tmp_path / "bids/sub-01").exists()
    assert "changed their mind" not in _all_text(tmp_path / "bids")


def test_a_broken_run_is_reported_and_the_rest_exported(tiny_root, tmp_path):
    p = ResultsRoot(tiny_root.root).open("P09", write=False)
    samples = p.completed_run("transmitter.run2") / "samples.csv"
    p.close()
    samples.write_text("t,u_fwd\n")  # a sample log with no rows
    res = export_bids(tiny_root.root, tmp_path / "bids")
    assert len(res.runs) == 2 * 4 - 1
    assert any("P09: transmitter.run2: not exported" in x for x in res.problems)
    assert not list((tmp_path / "bids/sub-02").rglob("*task-course2_acq-transmitter*"))


def test_every_sample_column_has_a_description():
    cols = ["t", "u_fwd", "heading", "focal", "cx", "x0", "s12", *BODY_RAW, *TX_RAW, *CMD_RAW]
    d = sample_columns_dictionary([*cols, "raw_new", "mystery"])
    assert all(d[c]["Description"] for c in cols)
    assert (
        d["raw_u_yaw"]["Units"] == "deg/s"
        and "before the input-fault gate" in (d["raw_u_yaw"]["Description"])
    )
    assert "'new'" in d["raw_new"]["Description"] and "'mystery'" in d["mystery"]["Description"]


# ----------------------------------------------------------------------------------------------
# The synthetic study, validated


def _validator() -> list[str]:
    """The BIDS validator on the Deno runtime of the ``deno`` wheel, with read and env
    permissions only: no network (a schema fetch would fail, so the bundled schema is the one
    used) and no writes. The installed ``bids-validator-deno`` script allows the network."""
    try:
        from deno import find_deno_bin
    except ImportError:  # pragma: no cover - the test extra installs both
        pytest.fail("install the test extra: pip install -e '.[test]' (bids-validator-deno)")
    bundle = resources.files("bids_validator_deno") / "bids-validator.js"
    argv = [os.fsdecode(find_deno_bin()), "run", "--no-prompt", "--allow-read", "--allow-env"]
    if sys.platform.startswith("win"):
        argv.append("--allow-sys=osRelease")
    return [*argv, str(bundle)]


def validate(dataset: Path, tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "BIDS_SCHEMA"}  # never a remote schema
    env.update(DENO_NO_UPDATE_CHECK="1", DENO_DIR=str(tmp_path / "deno"), NO_COLOR="1")
    proc = subprocess.run(
        [*_validator(), str(dataset), "--format", "json", "--max-rows", "-1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert proc.stdout.strip(), proc.stderr
    return json.loads(proc.stdout)


@pytest.fixture
def demo_root(small_demo):
    """The shared 2-participant demo (tests/study/conftest.py: the practice course for the
    recorded runs too; the export relies only on the run-folder contract). Read only."""
    return small_demo.root


@pytest.mark.slow
def test_demo_export_validates_with_no_errors(demo_root, tmp_path, capsys):
    out = tmp_path / "bids"
    assert cli_main(["export-bids", str(demo_root), "--out", str(out), "-q"]) == 0
    assert "2 participants, 8 runs" in capsys.readouterr().out
    report = validate(out, tmp_path)
    issues = report["issues"]["issues"]
    warnings = sorted({f"{i['code']} {i.get('subCode') or ''}".strip() for i in issues})
    print("validator warnings:", *warnings, sep="\n  ")  # listed in the test output
    errors = [i for i in issues if i["severity"] == "error"]
    assert errors == [], json.dumps(errors[:5], indent=1)
    summary = report["summary"]
    assert sorted(summary["subjects"]) == ["01", "02"]
    assert set(summary["modalities"]) == {"beh", "motion"}
    assert "phenotype" in summary["dataTypes"]

    # The ids are mapped consistently: the ledger order gives sub-01, sub-02, and each run's
    # beh.tsv holds exactly the rows of the samples.csv it came from.
    results = ResultsRoot(demo_root)
    pids = results.participant_ids()
    assert pids == ["P01", "P02"]
    for n, pid in enumerate(pids, start=1):
        p = results.open(pid, write=False)
        sub = f"sub-{n:02d}"
        for iface in ("body", "transmitter"):
            for k in (1, 2):
                run_dir = p.completed_run(f"{iface}.run{k}")
                beh = (
                    out
                    / sub
                    / "ses-01/beh"
                    / f"{sub}_ses-01_task-practice_acq-{iface}_run-{k}_beh.tsv"
                )
                got = _tsv(beh)
                want = read_samples(run_dir)[0]
                assert list(got.columns) == list(want.columns)
                np.testing.assert_array_equal(got.to_numpy(np.float64), want.to_numpy())
        demo = p.completed_file("demographics")
        part = _tsv(out / "participants.tsv").set_index("participant_id")
        assert part.loc[sub, "age"] == min(demo["age"], 89)
        assert part.loc[sub, "gender"] == demo["gender"]
        sus = _tsv(out / "phenotype/sus.tsv").set_index("participant_id")
        assert sus.loc[sub, "body_sus"] == p.completed_file("body.sus")["scores"]["sus"]
        p.close()
    text = _all_text(out)
    assert not re.search(r"\bP0[12]\b", text)
    for pid in pids:  # run ids hold the time of day; none is written
        for run_dir in results.open(pid, write=False).run_dirs():
            assert run_dir.name not in text


@pytest.mark.parametrize(
    ("csv_text", "tsv"),
    [
        ("a,b", "a\tb"),
        ("a,,b", "a\tn/a\tb"),
        (",a,", "n/a\ta\tn/a"),
        (",,,,", "\t".join(["n/a"] * 5)),
        ("x,y\n,\n1,,,2", "x\ty\nn/a\tn/a\n1\tn/a\tn/a\t2"),
    ],
)
def test_empty_cells_become_na(csv_text, tsv):
    from study.export.bids import _csv_to_tsv

    assert _csv_to_tsv(csv_text) == tsv


@pytest.mark.slow
def test_a_runs_frame_log_is_exported_beside_it_and_validates(tiny_root, tmp_path):
    """A run shown on a display has its frame log exported as _frames.tsv and
    _inputlatency.tsv (times from the first frame, every column described), listed in
    .bidsignore, and the dataset still validates."""
    from sim.framelog import FrameLog, FrameRow, LatencyRow

    p07 = ResultsRoot(tiny_root.root).open("P07", write=False)
    run_dir = p07.completed_run("body.run1")
    p07.close()
    log = FrameLog(run_dir)
    t0 = 5123.25  # the console's clock since boot: not exported
    for i in range(4):
        d = t0 + i / 72
        log.frame(FrameRow(i, 10**12 + i, 13.889, d, d - 0.02, d - 0.0199, d - 0.01, 2.5, 2.6,
                           True, True, i, i + 1, 0.5, i + 1, 0.01 * i + 0.005, i + 2, False))  # fmt: skip
    log.latency(LatencyRow(2, t0 - 0.01, 1, t0 + 1 / 72))
    log.close()
    out = tmp_path / "bids"
    res = export_bids(tiny_root.root, out)
    assert res.problems == []
    stem = out / "sub-01/ses-01/beh/sub-01_ses-01_task-course1_acq-body_run-1"
    frames = _tsv(Path(f"{stem}_frames.tsv"))
    side = json.loads(Path(f"{stem}_frames.json").read_text())
    assert list(frames.columns) == [c for c in side if c in FRAMES_DICTIONARY]
    assert all(side[c]["Description"] for c in frames.columns)
    assert frames["display_time"].tolist() == pytest.approx([i / 72 for i in range(4)], abs=1e-6)
    assert frames["shown_tick"].tolist() == [1, 2, 3, 4] and frames["blend"].eq(0.5).all()
    lat = _tsv(Path(f"{stem}_inputlatency.tsv"))
    assert lat["input_time"].iloc[0] == pytest.approx(-0.01)
    assert lat["latency"].iloc[0] == pytest.approx(1e3 / 72 + 10, abs=1e-3)
    text = _all_text(out)
    assert "5123" not in text and str(10**12) not in text  # no clock since boot
    assert "_frames.tsv" in (out / ".bidsignore").read_text()
    # runs without a display have no frame log in the export
    assert not list(out.glob("sub-02/**/*_frames.tsv"))
    report = validate(out, tmp_path)
    errors = [i for i in report["issues"]["issues"] if i["severity"] == "error"]
    assert errors == [], json.dumps(errors[:5], indent=1)
