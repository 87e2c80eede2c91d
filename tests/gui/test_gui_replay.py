"""The replay of a run whose course file changed since it was flown (sim.course's one rule)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim.course import RunCourseChanged, load_course
from sim.logger import RunLogger
from widgets.replay import ReplayModel, ReplayView


def _run_on_a_copy(tmp_path: Path) -> tuple[Path, Path]:
    mine = tmp_path / "mine.toml"
    text = Path(load_course("practice").source).read_text(encoding="utf-8")
    mine.write_text(text.replace('id = "practice"', 'id = "mine"', 1), encoding="utf-8")
    meta = {"course": "mine", "course_file": str(mine), "course_sha256": load_course(mine).sha256}
    run_dir = tmp_path / "run"
    with RunLogger(run_dir, 2, meta) as log:
        for k in range(3):
            pos = np.array([[k, 0.0, 5], [k, 1, 5]])
            log.write_sample(k * 0.01, np.zeros(5), 0.0, 0, pos.mean(axis=0), pos, np.zeros(2))
    return run_dir, mine


def test_the_replay_refuses_a_changed_course_unless_asked(qtbot, tmp_path: Path) -> None:
    run_dir, mine = _run_on_a_copy(tmp_path)
    model = ReplayModel(run_dir)
    assert model.course.id == "mine" and not model.course_changed
    assert "course file has changed" not in model.describe()
    with open(mine, "a", encoding="utf-8") as f:
        f.write("\n# edited after the run\n")
    with pytest.raises(RunCourseChanged, match="has changed since the run was flown"):
        ReplayModel(run_dir)
    view = ReplayView()
    qtbot.addWidget(view)
    with pytest.raises(RunCourseChanged):
        view.open(run_dir)
    model = view.open(run_dir, allow_changed_course=True)
    assert model.course_changed and len(model) == 3
    assert "the course file has changed since this run" in view.info.text()
