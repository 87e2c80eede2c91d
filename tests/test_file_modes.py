"""Every file a registration and a run write has the mode any new file gets: ``0o666`` less the
umask (folders ``0o777`` less it), the atomically replaced state files (``session.json``,
``consent.json``, ``meta.json``...) exactly like the appended CSVs (core/fsio.py). Under umask
022 another account can read them all; under 077 none of them."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import pytest

from study.export.bids import subject_labels
from study.records.participants import ResultsRoot
from tests.study.test_bids import _drive

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX file modes")

EXPECTED = {
    "session.json",
    "consent.json",
    "demographics.json",
    "meta.json",
    "samples.csv",
    "events.csv",
    "ledger.csv",
    "withdrawals.csv",
    "bids-labels.json",
}


def _study(root: Path) -> ResultsRoot:
    results = ResultsRoot(root)
    p = results.register("P01", seed=0)
    try:
        _drive(p, 30, 1)  # consent, demographics, calibration, the runs, the questionnaires
    finally:
        p.close()
    results.register("P02", seed=0).close()
    results.withdraw("P02", "no time")
    subject_labels(results)
    return results


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_every_participant_file_follows_the_umask(tmp_path, umask) -> None:
    old = os.umask(umask)
    try:
        results = _study(tmp_path / "results")
    finally:
        os.umask(old)
    files = [p for p in results.root.rglob("*") if p.is_file()]
    names = {p.name for p in files}
    assert names >= EXPECTED, EXPECTED - names
    assert any(p.parent.name == "questionnaires" for p in files)
    assert not [p for p in files if p.name.endswith(".tmp")]
    want_file, want_dir = 0o666 & ~umask, 0o777 & ~umask
    wrong = {
        str(p.relative_to(results.root)): oct(stat.S_IMODE(p.stat().st_mode))
        for p in files
        if stat.S_IMODE(p.stat().st_mode) != want_file
    }
    assert not wrong, f"want {oct(want_file)}: {wrong}"
    dirs = [p for p in results.root.rglob("*") if p.is_dir()]
    wrong = {
        str(p.relative_to(results.root)): oct(stat.S_IMODE(p.stat().st_mode))
        for p in dirs
        if stat.S_IMODE(p.stat().st_mode) != want_dir
    }
    assert not wrong, f"want {oct(want_dir)}: {wrong}"


def test_a_replaced_state_file_keeps_the_rule(tmp_path) -> None:
    """session.json is replaced after every step; each replacement is created anew."""
    old = os.umask(0o022)
    try:
        results = ResultsRoot(tmp_path)
        p = results.register("P01", seed=0)
        p.submit_consent("I agree.", "v1", "EX", True)
        p.close()
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "P01" / "session.json").stat().st_mode) == 0o644
