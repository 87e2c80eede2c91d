"""A full or read-only disk (issue 11, finding 9): the run ends as a ``fault`` with the reason,
the run loop stops, the run job returns the error, and every command ends with one ``error:``
line and a non-zero exit. The disk is "full" by monkeypatching the writes to raise ENOSPC (no
root tricks: chmod does not stop root)."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pytest

from app.cli import main
from core.errors import SwarmStudyError
from devices.body.mapping import TransmitterMapping
from devices.model.channels import Sticks
from devices.twins.simulated import VirtualClock
from sim import logger as logger_mod
from sim.config import SimConfig
from sim.course import load_course
from sim.logger import RunLogger
from sim.simulation import Simulation
from study.running.runloop import RunLoop, RunLoopConfig
from study.running.runs import Run
from tests.study.test_runloop import StickSource

COURSE = load_course("practice")
ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class FullDisk:
    """``os.write`` that succeeds ``ok`` times, then raises ENOSPC (only for ``fd``, if set)."""

    def __init__(self, ok: int, fd: int | None = None) -> None:
        self.ok, self.fd, self.calls = ok, fd, 0
        self.real = os.write

    def __call__(self, fd: int, data: bytes) -> int:
        if self.fd is None or fd == self.fd:
            self.calls += 1
            if self.calls > self.ok:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.real(fd, data)


def _meta(run_dir: Path) -> dict:
    return json.loads((run_dir / "meta.json").read_text())


def _logged_run(tmp_path: Path, raw_columns: list[str] | None = None) -> Run:
    cfg = SimConfig()
    logger = RunLogger(
        tmp_path / "run", cfg.n_agents, {"run_id": "t"}, raw_columns=raw_columns or []
    )
    return Run(Simulation(COURSE, cfg, seed=0), logger)


def test_a_full_disk_while_logging_ends_the_run_as_a_fault(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = _logged_run(tmp_path)
    full = FullDisk(ok=5, fd=run.logger._samples_fd)  # type: ignore[union-attr]
    monkeypatch.setattr(logger_mod.os, "write", full)
    u = run.state.u.copy()
    with pytest.raises(SwarmStudyError, match="No space left"):
        for _ in range(50):
            run.step(u)
    assert run.done and run.outcome == "fault"
    monkeypatch.setattr(logger_mod.os, "write", full.real)  # meta.json can still be written
    summary = run.close()
    assert summary.outcome == "fault"
    meta = _meta(tmp_path / "run")
    assert meta["outcome"] == "fault"
    assert "No space left" in meta["fault"]
    assert "samples.csv" in meta["fault"]


def test_the_run_loop_stops_on_a_dead_logger(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    mapping = TransmitterMapping()
    run = _logged_run(tmp_path, RunLoop.raw_columns(mapping))
    clock = VirtualClock()
    src = StickSource(clock, Sticks(1.0, 0.0, 0.3, 0.0, 0.5))
    loop = RunLoop(run, src, mapping, RunLoopConfig(paced=False), clock=clock)
    monkeypatch.setattr(logger_mod.os, "write", FullDisk(ok=20, fd=run.logger._samples_fd))  # type: ignore[union-attr]
    with pytest.raises(SwarmStudyError):
        loop.run(max_ticks=500)
    assert loop.stats.ticks <= 21  # not one tick on after the failed write
    assert run.outcome == "fault"
    run.close()
    assert _meta(tmp_path / "run")["outcome"] == "fault"


def test_meta_json_that_cannot_be_written_either_still_closes_the_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = _logged_run(tmp_path)
    monkeypatch.setattr(logger_mod.os, "write", FullDisk(ok=0))

    def no_space(*_a: object, **_k: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(logger_mod, "atomic_write_json", no_space)
    with pytest.raises(SwarmStudyError):
        run.step(run.state.u.copy())
    with pytest.raises(SwarmStudyError, match=r"meta\.json"):
        run.close()
    assert run.logger is not None and run.logger.closed
    assert _meta(tmp_path / "run")["outcome"] == "running"  # the old file, untouched


def test_the_run_job_returns_the_error_and_the_step_waits_for_a_repeat(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from devices.rig import DeviceRig
    from study.records.participants import ResultsRoot
    from study.running.runjob import RunJob
    from tests.gui.conftest import FAST, fast_forward

    root = ResultsRoot(tmp_path / "root")
    p = root.register("P01", seed=5, synthetic=True)
    with DeviceRig(FAST) as rig:
        fast_forward(p, rig, lambda step: step.is_run)
        job = RunJob(p, rig)
        monkeypatch.setattr(logger_mod.os, "write", FullDisk(ok=30))
        result = job.run(practice_s=5.0)
        monkeypatch.undo()
        assert result.outcome == "fault"
        assert result.error is not None and "No space left" in result.error
        meta = _meta(job.run_dir)
        assert meta["outcome"] == "fault" and "No space left" in meta["fault"]
        assert job.finish() is False  # a fault is no valid run: repeat it


def test_the_run_job_returns_a_result_when_meta_json_cannot_be_written_either(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from devices.rig import DeviceRig
    from study.records.participants import ResultsRoot
    from study.running.runjob import RunJob
    from tests.gui.conftest import FAST, fast_forward

    def no_space(*_a: object, **_k: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    root = ResultsRoot(tmp_path / "root")
    p = root.register("P01", seed=5, synthetic=True)
    with DeviceRig(FAST) as rig:
        fast_forward(p, rig, lambda step: step.is_run)
        job = RunJob(p, rig)
        monkeypatch.setattr(logger_mod.os, "write", FullDisk(ok=30))
        monkeypatch.setattr(logger_mod, "atomic_write_json", no_space)
        result = job.run(practice_s=5.0)
        monkeypatch.undo()
        assert result.outcome == "fault"
        assert result.error is not None and "meta.json" in result.error
        assert _meta(job.run_dir)["outcome"] == "running"  # what the disk still holds


def test_simulate_on_a_full_disk_ends_in_one_error_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("SWARM_STUDY_DEBUG", raising=False)
    monkeypatch.setattr(logger_mod.os, "write", FullDisk(ok=100))
    code = main(["simulate", "--course", "practice", "--agents", "3", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 1
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error:" in lines[0] and "No space left" in lines[0]
    (run_dir,) = tmp_path.iterdir()
    assert _meta(run_dir)["outcome"] == "fault"


def test_an_os_error_in_any_command_is_one_line_and_debug_shows_the_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import app.commands.course as course_cmd

    def boom(_args: object) -> int:
        try:
            raise KeyError("inner")
        except KeyError as exc:
            raise PermissionError(errno.EROFS, "Read-only file system", "/x/y") from exc

    monkeypatch.setattr(course_cmd, "run_check", boom)
    monkeypatch.delenv("SWARM_STUDY_DEBUG", raising=False)
    assert main(["course", "check", "practice"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err and "Read-only file system" in err
    assert "Traceback" not in err
    assert main(["--debug", "course", "check", "practice"]) == 1
    assert "Traceback" in capsys.readouterr().err
    monkeypatch.setenv("SWARM_STUDY_DEBUG", "1")
    assert main(["course", "check", "practice"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_analyze_leaves_nothing_half_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The report writer fails half-way: nothing in --out looks complete (no 0-byte runs.csv)."""
    import study.analysis.report as report

    def half(root: Path, out: Path, **_kw: object) -> object:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "runs.csv").write_text("")  # opened, then the disk was full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(report, "analyze", half)
    out = tmp_path / "out"
    assert main(["analyze", str(tmp_path), "--out", str(out), "-q"]) == 1
    assert "error:" in capsys.readouterr().err
    assert not (out / "runs.csv").exists()
    assert [p for p in tmp_path.iterdir() if p.name != "out"] == []  # no staging left behind


# ---- the console ------------------------------------------------------------------------------
# The console fixtures of tests/gui (a window on a temporary root, a fast-forwarded participant).
from tests.gui.conftest import *  # noqa: E402, F403 (the fixtures make_console, prepared)


@pytest.mark.gui
def test_a_full_disk_during_a_console_run_shows_the_reason_and_leaves_running(
    make_console,
    prepared,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from app.scripted import ScriptedSession, wait_until
    from widgets.runpage import ENDED, RunPage

    p = prepared(lambda step: step.kind == "recorded_run")
    window = make_console(p.results.root)
    ScriptedSession(window).resume(p.id)
    page = window.current_page()
    assert isinstance(page, RunPage)
    wait_until(lambda: not page.start_blocked, 10, "the input to be neutral")
    monkeypatch.setattr(logger_mod.os, "write", FullDisk(ok=50))
    import study.records.manifest as manifest

    def read_only(*_a: object, **_k: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    page.start_button.click()
    wait_until(lambda: window.session.run_active, 10, "the run to start")
    monkeypatch.setattr(manifest, "atomic_write_json", read_only)  # session.json too
    wait_until(lambda: page.state == ENDED, 20, "the run to end")
    monkeypatch.undo()
    text = page.result.text()
    assert "No space left" in text
    assert not window.session.run_active


@pytest.mark.gui
def test_a_read_only_root_refuses_register_and_saves_with_a_message(
    make_console,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from app.scripted import ScriptedSession
    from study.records.participants import ResultsRoot
    from widgets.questionnaires import ConsentPage

    window = make_console(tmp_path / "root")
    ScriptedSession(window).register("P01")
    page = window.current_page()
    assert isinstance(page, ConsentPage)

    def read_only(*_a: object, **_k: object) -> None:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    import study.records.manifest as manifest
    import study.records.participants as records

    monkeypatch.setattr(records, "write_new_json", read_only)  # the consent record
    monkeypatch.setattr(manifest, "write_new_json", read_only)  # session.json
    monkeypatch.setattr(manifest, "atomic_write_json", read_only)
    page.check.setChecked(True)
    page.initials.setText("EX")
    page.accept_button.click()
    assert "Read-only file system" in page.error.text()
    assert window.current_page() is page  # not on to the next step

    monkeypatch.setattr(ResultsRoot, "register", read_only)
    window.show_start()
    sp = window.start_page
    sp.id_edit.setText("P02")
    sp.experimenter_edit.setText("EX")
    sp.register_button.click()
    assert "Read-only file system" in sp.register_error.text()
