"""The BIDS export's labels and guards: a participant's ``sub-`` label is given once, kept in the
results root and never given again, so two exports of one study name each person alike (also
when someone withdrew or cannot be read in between); ``--out`` inside the results root is
refused; a run log with a torn last line is exported without it, with a warning."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main as cli_main
from study.export.bids import LABELS_NAME, BidsError, export_bids, subject_labels
from study.records.participants import ResultsRoot
from tests.study.test_bids import _drive, _tsv


def _study(tmp_path: Path, pids: tuple[str, ...]) -> ResultsRoot:
    root = ResultsRoot(tmp_path / "results")
    for n, pid in enumerate(pids):
        p = root.register(pid, seed=0)
        try:
            _drive(p, 30 + n, n + 1)
        finally:
            p.close()
    return root


def _subjects(out: Path) -> list[str]:
    return _tsv(out / "participants.tsv")["participant_id"].tolist()


def _ages(out: Path) -> dict[str, int]:
    part = _tsv(out / "participants.tsv")
    return dict(zip(part["participant_id"], part["age"], strict=True))


def test_labels_stay_with_their_person_across_exports_and_a_withdrawal(tmp_path) -> None:
    root = _study(tmp_path, ("P01", "P02", "P03"))
    first = export_bids(root.root, tmp_path / "bids1")
    assert first.subjects == {"P01": "sub-01", "P02": "sub-02", "P03": "sub-03"}
    ages1 = _ages(tmp_path / "bids1")
    label_file = root.root / LABELS_NAME
    kept = json.loads(label_file.read_text(encoding="utf-8"))
    assert kept["labels"] == first.subjects and kept["highest"] == 3
    assert not list(root.root.glob(f".{LABELS_NAME}.*"))  # replaced atomically, no temp left

    root.withdraw("P02", "changed their mind")
    p = root.register("P04", seed=0)
    try:
        _drive(p, 50, 9)
    finally:
        p.close()
    second = export_bids(root.root, tmp_path / "bids2")
    assert second.subjects == {"P01": "sub-01", "P03": "sub-03", "P04": "sub-04"}
    assert _subjects(tmp_path / "bids2") == ["sub-01", "sub-03", "sub-04"]
    ages2 = _ages(tmp_path / "bids2")
    assert ages2["sub-01"] == ages1["sub-01"] and ages2["sub-03"] == ages1["sub-03"]
    assert ages2["sub-04"] == 50 and not (tmp_path / "bids2" / "sub-02").exists()
    assert (tmp_path / "bids2" / "sub-03" / "ses-01" / "beh").is_dir()


def test_an_unreadable_participant_keeps_the_others_labels(tmp_path) -> None:
    root = _study(tmp_path, ("P01", "P02", "P03"))
    (root.root / "P02" / "session.json").write_text("{", encoding="utf-8")
    res = export_bids(root.root, tmp_path / "bids")
    assert res.subjects == {"P01": "sub-01", "P03": "sub-03"}
    assert any(x.startswith("P02: not exported") for x in res.problems)


def test_a_label_is_never_given_again(tmp_path) -> None:
    root = _study(tmp_path, ("P01", "P02"))
    assert subject_labels(root) == {"P01": "sub-01", "P02": "sub-02"}
    path = root.root / LABELS_NAME
    data = json.loads(path.read_text(encoding="utf-8"))
    del data["labels"]["P02"]  # removed by hand: P02 gets a new number, sub-02 is not reused
    path.write_text(json.dumps(data), encoding="utf-8")
    root.register("P03", seed=0).close()
    labels = subject_labels(root)
    assert labels == {"P01": "sub-01", "P02": "sub-03", "P03": "sub-04"}
    assert json.loads(path.read_text(encoding="utf-8"))["highest"] == 4


@pytest.mark.parametrize(
    ("labels", "message"),
    [
        ({"P01": "sub-01", "P02": "sub-1"}, r"labels\.P02: sub-1 is P01's label too"),
        ({"P01": "01"}, r"labels\.P01: expected sub-<digits>"),
        ({"X1": "sub-01"}, r"labels\.X1: participant id 'X1' is not valid"),
    ],
)
def test_a_bad_label_file_is_named_with_its_key(tmp_path, capsys, labels, message) -> None:
    root = _study(tmp_path, ("P01",))
    path = root.root / LABELS_NAME
    text = json.dumps({"schema": 1, "highest": 2, "labels": labels})
    path.write_text(text, encoding="utf-8")
    with pytest.raises(BidsError, match=message):
        export_bids(root.root, tmp_path / "bids")
    assert path.read_text(encoding="utf-8") == text  # never overwritten
    assert not (tmp_path / "bids").exists()
    code = cli_main(["export-bids", str(root.root), "--out", str(tmp_path / "b2"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and LABELS_NAME in err, err


def test_out_inside_the_results_root_is_refused(tmp_path, capsys) -> None:
    root = _study(tmp_path, ("P01",))
    before = sorted(p.relative_to(root.root) for p in root.root.rglob("*"))
    for out in (root.root, root.root / "bids", root.root / "P01" / "x"):
        with pytest.raises(BidsError, match="inside the results root"):
            export_bids(root.root, out)
    code = cli_main(["export-bids", str(root.root), "--out", str(root.root / "export"), "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "inside the results root" in err and len(err.splitlines()) == 1
    assert sorted(p.relative_to(root.root) for p in root.root.rglob("*")) == before


def test_a_torn_last_line_is_exported_without_it_and_warned_about(tmp_path, capsys) -> None:
    root = _study(tmp_path, ("P01",))
    p = root.open("P01", write=False)
    run = p.completed_run("body.run1")
    p.close()
    assert run is not None
    before = export_bids(root.root, tmp_path / "bids0")
    assert not any("torn" in x for x in before.problems)
    with open(run / "samples.csv", "ab") as f:
        f.write(b"0.99,1.0,2")  # the writer killed mid-row
    res = export_bids(root.root, tmp_path / "bids")
    torn = [x for x in res.problems if "torn line" in x]
    assert len(torn) == 1 and "P01: body.run1: samples.csv" in torn[0], res.problems
    assert [r.samples for r in res.runs] == [r.samples for r in before.runs]
    for rel in before.files:  # the same dataset, byte for byte
        assert (tmp_path / "bids" / rel).read_bytes() == (tmp_path / "bids0" / rel).read_bytes()
    code = cli_main(["export-bids", str(root.root), "--out", str(tmp_path / "b2"), "-q"])
    assert code == 0
    assert "warning: P01: body.run1: samples.csv" in capsys.readouterr().err
