"""Synthetic body and transmitter participants fly courses 1 and 2 through the whole pipeline
(device signals -> mapping -> run loop -> sim -> logs) via ``swarm-study simulate --interface``
and keep at least 12 of the 15 agents."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main


@pytest.mark.slow
@pytest.mark.parametrize("interface", ["body", "transmitter"])
@pytest.mark.parametrize("course", ["course1", "course2"])
def test_synthetic_participant_finishes_the_course(
    interface: str, course: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["simulate", "--course", course, "--interface", interface, "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    (run_dir,) = tmp_path.iterdir()
    meta = json.loads((run_dir / "meta.json").read_text())
    assert meta["outcome"] == "finished"
    assert meta["interface"] == interface
    assert meta["summary"]["survivors"] >= 12
    assert meta["summary"]["gates_passed"] == 7
    assert meta["participant_model"]["kind"] == f"synthetic-{interface}"
    assert meta["mapping"]["kind"] == interface
    assert meta["input_faults"] == [] and meta["runloop"]["faults"] == 0
    # the raw device signals were logged next to the delivered command
    with open(run_dir / "samples.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    raw = "raw_theta" if interface == "body" else "raw_fwd"
    values = np.array([float(r[raw]) for r in rows[1:]])
    assert np.isfinite(values).all() and values.std() > 0
    mapped = np.array([float(r["raw_u_fwd"]) for r in rows[1:]])
    delivered = np.array([float(r["u_fwd"]) for r in rows[1:]])
    assert np.allclose(mapped, delivered, atol=1e-3)  # no fault: delivered = mapped
