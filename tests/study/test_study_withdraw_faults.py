"""Withdrawals under faults: a torn ledger tail, undecodable and control characters.

A writer killed mid-row leaves a torn last row; the next append must not be swallowed by it
(a cut inside a quoted field leaves the quote open), the torn bytes are kept aside, and a
withdrawal is read back before it is reported. Text that cannot be stored as UTF-8 (a command
line's argument with a byte that is not UTF-8 arrives with surrogate escapes) and control
characters are refused with one line naming the file, the participant and the field.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from study.records.participants import TORN_SUFFIX, RecordError, ResultsRoot

TORN = b'P02,2026-12-21T10:00:00Z,"felt sick, '  # a crash mid-write, inside the quotes


def _register(root: ResultsRoot, *pids: str) -> None:
    for pid in pids:
        root.register(pid, seed=1).close()


def test_a_torn_quoted_tail_does_not_swallow_the_next_withdrawal(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    _register(root, "P01", "P02", "P03")
    root.withdraw("P01", "no time")
    with open(root.withdrawals_path, "ab") as f:
        f.write(TORN)
    before = root.withdrawals_path.read_bytes()
    w = root.withdraw("P03", "motion sickness", "EX")
    gone = root.withdrawals()
    assert set(gone) == {"P01", "P03"} and gone["P03"] == w
    # The torn bytes are kept, byte for byte, beside the ledger; the ledger holds whole rows.
    aside = tmp_path / ("withdrawals.csv" + TORN_SUFFIX)
    assert aside.read_bytes() == TORN + b"\n"
    after = root.withdrawals_path.read_bytes()
    assert after.startswith(before[: -len(TORN)]) and after.endswith(b"\n")
    assert TORN not in after
    # On read-back P03 is withdrawn: resuming is refused.
    with pytest.raises(RecordError, match="P03 withdrew"):
        root.open("P03")
    # P02 (whose withdrawal was torn) is not withdrawn and can record one now.
    root.withdraw("P02", "felt sick, left")
    assert root.withdrawals()["P02"].reason == "felt sick, left"


def test_a_file_damaged_before_the_fix_still_reads_each_row(tmp_path: Path) -> None:
    """A ledger where a row was appended after an open-quoted torn row (what the old writer
    did): each line is parsed by itself, so the later row is read, the torn one is skipped."""
    root = ResultsRoot(tmp_path)
    _register(root, "P01", "P02", "P03")
    root.withdraw("P01", "no time")
    with open(root.withdrawals_path, "ab") as f:
        f.write(TORN + b"\nP03,2026-12-21T10:05:00Z,motion sickness,EX\n")
    assert set(root.withdrawals()) == {"P01", "P03"}


def test_a_torn_ledger_tail_is_set_aside_before_a_registration(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    _register(root, "P01")
    with open(root.ledger_path, "ab") as f:
        f.write(b"P02,2026-12-21T10:00:00Z,bo")
    _register(root, "P03")
    assert root.participant_ids() == ["P01", "P03"]
    assert (
        tmp_path / ("ledger.csv" + TORN_SUFFIX)
    ).read_bytes() == b"P02,2026-12-21T10:00:00Z,bo\n"


def test_a_withdrawal_that_does_not_read_back_is_not_reported(tmp_path: Path, monkeypatch) -> None:
    import study.records.participants as records

    root = ResultsRoot(tmp_path)
    _register(root, "P01")

    def lossy(path: Path, header: tuple[str, ...], row: list) -> None:  # a write that is lost
        path.write_text(",".join(header) + "\n", encoding="utf-8")

    monkeypatch.setattr(records, "_append_csv_row", lossy)
    with pytest.raises(RecordError, match=r"withdrawals\.csv: P01: .*does not read back"):
        root.withdraw("P01", "left")


def test_undecodable_and_control_characters_are_refused_naming_the_field(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    _register(root, "P01")
    bad_reason = os.fsdecode(b"motion sick \xff")  # what argv holds for a non-UTF-8 byte
    with pytest.raises(RecordError) as exc:
        root.withdraw("P01", bad_reason)
    msg = str(exc.value)
    assert "withdrawals.csv: P01: reason: not valid text (byte 0xff" in msg and "\n" not in msg
    with pytest.raises(
        RecordError, match=r"P01: experimenter: holds the control character U\+000D"
    ):
        root.withdraw("P01", "left", "\r")
    with pytest.raises(RecordError, match="U\\+001B"):
        root.withdraw("P01", "left \x1b[2J")
    assert root.withdrawals() == {}  # nothing was written
    # Line breaks and tabs in a reason are one line's spaces; a name reads back as written.
    w = root.withdraw("P01", "left\r\nearly\t(ok)", "Dr. Ä")
    back = root.withdrawals()["P01"]
    assert back == w and back.reason == "left early (ok)" and back.experimenter == "Dr. Ä"


@pytest.mark.skipif(sys.platform == "win32", reason="argv bytes are POSIX's")
def test_the_cli_gives_one_line_for_a_reason_that_is_not_utf8(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    _register(root, "P01")
    code = "import sys; from app.cli import main; sys.exit(main(sys.argv[1:]))"
    env = {**os.environ, "LC_ALL": "C.UTF-8", "PYTHONUTF8": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            code,
            "participants",
            "withdraw",
            "P01",
            "--reason",
            b"sick \xff".decode("utf-8", "surrogateescape"),
            "--root",
            str(tmp_path),
        ],
        capture_output=True,
        env=env,
        timeout=120,
    )
    err = proc.stderr.decode("utf-8", "replace").strip()
    assert proc.returncode == 1, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "participants: error:" in err and "reason: not valid text (byte 0xff" in err
    assert root.withdrawals() == {}


def test_a_withdrawal_in_a_folder_that_is_no_results_root_writes_nothing(tmp_path: Path) -> None:
    nowhere = tmp_path / "typo"
    with pytest.raises(RecordError, match=r"ledger\.csv: missing; .* is not a results root"):
        ResultsRoot(nowhere).withdraw("P01", "left")
    assert not nowhere.exists()
