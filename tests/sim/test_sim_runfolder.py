"""The one run-folder reader (sim.runfolder) and the one rule for the course of a recorded run
(sim.course.find_run_course): what a broken folder says, and a course file that changed."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from core.errors import LogError
from sim.course import (
    COURSES_DIR,
    RunCourseChanged,
    RunCourseError,
    RunCourseNotFound,
    find_run_course,
    load_course,
    recorded_course,
)
from sim.events import Event
from sim.logger import RunLogger
from sim.runfolder import read_events, read_run, read_samples

N = 3


def course_meta(path: Path | str) -> dict[str, object]:
    c = load_course(path)
    return {
        "course": c.id,
        "course_file": str(Path(c.source).resolve()),
        "course_sha256": c.sha256,
    }


def log_run(run_dir: Path, meta: dict[str, object] | None = None, rows: int = 5) -> Path:
    """``rows`` samples of ``N`` agents; agent 2 crashes at the third; stars 4 and 1 collected."""
    with RunLogger(run_dir, N, meta or course_meta("practice")) as log:
        log.write_events([Event(0.0, "start", agent=0, x=0.0, y=0.0, z=5.0)])
        for k in range(rows):
            t = k * 0.01
            pos = np.array([[k, 0.0, 5.0], [k, 1.0, 5.0], [k, -1.0, 5.0]])
            status = np.array([0, 1, 2 if k >= 2 else 0])
            u = np.array([1.0, 0.0, 0.0, 0.0, 3.0])
            log.write_sample(t, u, 10.0 * k, 1, pos.mean(axis=0), pos, status)
            if k in (1, 3):
                log.write_events([Event(t, "star", agent=0, star=4 if k == 1 else 1)])
    return run_dir


def test_a_run_folder_reads_as_arrays(tmp_path: Path) -> None:
    run = read_run(log_run(tmp_path / "r"))
    assert run.meta["outcome"] == "finished" and run.outcome == "finished"
    assert run.n_agents == N and not run.truncated and run.torn == ()
    np.testing.assert_allclose(run.t, [0.0, 0.01, 0.02, 0.03, 0.04])
    assert run.u.shape == (5, 5) and run.centroid.shape == (5, 3)
    assert run.pos.shape == (5, N, 3) and run.pos[3, 1].tolist() == [3.0, 1.0, 5.0]
    assert run.status[:, 2].tolist() == [0, 0, 2, 2, 2]
    assert run.focal.tolist() == [1] * 5 and run.heading[4] == 40.0
    assert run.event_times("star").tolist() == [0.01, 0.03]
    assert run.index_at(0.025) == 2 and run.index_at(-1.0) is None
    assert np.flatnonzero(run.collected_at(0.02, 10)).tolist() == [4]
    assert np.flatnonzero(run.collected_at(0.03, 10)).tolist() == [1, 4]
    with pytest.raises(LogError, match=r"events\.csv: star 4 does not exist"):
        run.collected_at(0.04, 3)
    assert run.course().id == "practice"
    # Only some columns: the rest is not parsed.
    part = read_run(tmp_path / "r", ["t", "cx"])
    assert list(part.samples.columns) == ["t", "cx"]
    with pytest.raises(LogError, match=r"samples\.csv: no columns 'cy', 'cz'"):
        _ = part.centroid


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    run = log_run(tmp_path / "r")
    (run / "events.csv").unlink()
    with pytest.raises(LogError, match=r"r/events\.csv: missing"):
        read_run(run)
    (run / "samples.csv").unlink()
    with pytest.raises(LogError, match=r"r/samples\.csv: missing"):
        read_run(run)
    (run / "meta.json").unlink()
    with pytest.raises(LogError, match=r"meta\.json: missing; not a run folder"):
        read_run(run)


def test_a_torn_last_line_is_dropped_and_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    run = log_run(tmp_path / "r")
    with open(run / "samples.csv", "a", encoding="utf-8") as f:
        f.write("0.050,1.0000,0.00")  # the writer was killed mid-line
    with caplog.at_level(logging.WARNING):
        folder = read_run(run)
    assert folder.torn == ("samples.csv",) and folder.truncated
    assert len(folder.t) == 5
    assert "samples.csv: dropping a torn last line" in caplog.text
    with open(run / "events.csv", "a", encoding="utf-8") as f:
        f.write("0.05,cra")
    assert read_run(run).torn == ("samples.csv", "events.csv")
    assert read_events(run)[1] is True


def test_a_missing_column_is_named(tmp_path: Path) -> None:
    run = log_run(tmp_path / "r")
    text = (run / "samples.csv").read_text(encoding="utf-8")
    header, rest = text.split("\n", 1)
    (run / "samples.csv").write_text(header.replace(",cy,", ",cyy,") + "\n" + rest)
    with pytest.raises(LogError, match=r"samples\.csv: no column 'cy'"):
        read_run(run)
    with pytest.raises(LogError, match=r"samples\.csv: no column 'cy'"):
        read_samples(run, ["t", "cx", "cy"])
    assert len(read_samples(run, ["t", "cx"])[0]) == 5  # the columns asked for are there
    (run / "samples.csv").write_text(header.replace(",s2", ",q2") + "\n" + rest)
    with pytest.raises(LogError, match=r"samples\.csv: no column 's2'"):
        read_run(run)
    events = (run / "events.csv").read_text(encoding="utf-8")
    (run / "events.csv").write_text(events.replace("t,event,", "time,event,", 1))
    with pytest.raises(LogError, match=r"events\.csv: no column 't'"):
        read_events(run)


def test_empty_and_unparsable_logs_are_errors(tmp_path: Path) -> None:
    run = log_run(tmp_path / "r")
    header = (run / "samples.csv").read_text(encoding="utf-8").split("\n", 1)[0]
    (run / "samples.csv").write_text(header + "\n")
    with pytest.raises(LogError, match=r"samples\.csv: holds no samples"):
        read_run(run)
    (run / "samples.csv").write_text("")
    with pytest.raises(LogError, match=r"samples\.csv: empty"):
        read_run(run)
    (run / "samples.csv").write_text(header + "\n" + ",".join(["x"] * header.count(",")) + ",1\n")
    with pytest.raises(LogError, match=r"samples\.csv: cannot be parsed"):
        read_run(run)
    (run / "samples.csv").write_bytes(header.encode() + b"\n\xff\xfe\n")
    with pytest.raises(LogError, match=r"samples\.csv: not UTF-8"):
        read_run(run)


# ---- the course of a run ---------------------------------------------------------------------


def edited_copy(tmp_path: Path, name: str, course_id: str | None = None) -> Path:
    """A copy of the practice course at ``tmp_path / name`` (with another id if given)."""
    path = tmp_path / name
    text = (COURSES_DIR / "practice.toml").read_text(encoding="utf-8")
    if course_id is not None:
        text = text.replace('id = "practice"', f'id = "{course_id}"', 1)
    path.write_text(text, encoding="utf-8")
    return path


def edit(path: Path) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write("\n# edited after the run\n")


def test_the_recorded_course_is_used_when_unchanged(tmp_path: Path) -> None:
    mine = edited_copy(tmp_path, "mine.toml", "mine")
    meta = course_meta(mine)
    run = read_run(log_run(tmp_path / "r", meta))
    course = run.course()
    assert course.id == "mine" and course.sha256 == meta["course_sha256"]
    assert recorded_course(meta) == ("mine", meta["course_sha256"], [meta["course_file"], "mine"])


def test_a_changed_course_file_is_refused_naming_both_hashes(tmp_path: Path) -> None:
    mine = edited_copy(tmp_path, "mine.toml", "mine")
    meta = course_meta(mine)
    run = read_run(log_run(tmp_path / "r", meta))
    edit(mine)
    now = load_course(mine).sha256
    with pytest.raises(RunCourseChanged) as err:
        run.course()
    msg = str(err.value)
    assert f"course file {mine.resolve()} has changed" in msg
    assert str(meta["course_sha256"]) in msg and now in msg
    assert err.value.recorded_sha256 == meta["course_sha256"] and err.value.found_sha256 == now
    # Naming the file explicitly does not get round the rule ...
    with pytest.raises(RunCourseChanged):
        run.course(mine)


def test_a_changed_course_may_be_looked_at_with_the_override(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    mine = edited_copy(tmp_path, "mine.toml", "mine")
    run = read_run(log_run(tmp_path / "r", course_meta(mine)))
    edit(mine)
    with caplog.at_level(logging.WARNING):
        course = run.course(allow_changed=True)
    assert course.sha256 == load_course(mine).sha256
    assert "has changed since the run was flown" in caplog.text and "allow_changed" in caplog.text


def test_a_copy_with_the_recorded_hash_in_courses_is_used(tmp_path: Path) -> None:
    """The run's course file changed, but courses/ still holds the version it was flown on."""
    moved = edited_copy(tmp_path, "practice.toml")
    meta = course_meta(moved)
    assert meta["course_sha256"] == load_course("practice").sha256
    run = read_run(log_run(tmp_path / "r", meta))
    edit(moved)
    course = run.course()
    assert Path(course.source) == COURSES_DIR / "practice.toml"
    assert course.sha256 == meta["course_sha256"]


def test_other_and_missing_courses(tmp_path: Path) -> None:
    run = read_run(log_run(tmp_path / "r", course_meta("practice")))
    with pytest.raises(RunCourseError, match="flown on course 'practice', not 'course1'"):
        run.course("course1")
    gone = edited_copy(tmp_path, "gone.toml", "gone")
    meta = course_meta(gone)
    gone.unlink()
    with pytest.raises(RunCourseNotFound, match="the run's course cannot be found"):
        find_run_course(meta, tmp_path)
    # A file that now holds another course is not the run's course either.
    other = edited_copy(tmp_path, "gone.toml", "other")
    with pytest.raises(RunCourseNotFound, match=r"other courses: .*'other'"):
        find_run_course(meta, tmp_path)
    assert other.exists()


def test_a_run_without_a_recorded_hash_gets_the_course_it_names(tmp_path: Path) -> None:
    """Older folders (and hand-made ones) record only the id: the first course found is used."""
    assert find_run_course({"course": "course1"}).id == "course1"
    shutil.copy(COURSES_DIR / "course2.toml", tmp_path / "c2.toml")
    assert find_run_course({"course_file": "c2.toml"}, tmp_path).id == "course2"
    assert find_run_course({"course": {"file": "courses/course2.toml"}}).id == "course2"
