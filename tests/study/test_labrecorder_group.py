"""A recorder that hangs while a program it started holds its output open: the run's start
still ends within about ``wait_s`` (the recorder is killed with its whole process group, so the
pipe closes and nothing waits on it), the error is in the run's ``xdf`` block, and the program
the recorder started is gone afterwards (study/recording/labrecorder.py, core/procgroup.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from core.procgroup import group_options, kill_group
from study.recording.labrecorder import (
    BundledRecorder,
    LabRecorderSettings,
    RecorderError,
    RunRecording,
)

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="checks POSIX process groups")

# Starts a child that inherits stdout (and so holds the pipe open), says so, and hangs: it
# never starts collecting. The child's pid goes to a file for the test to look for.
HANGING_CLI = textwrap.dedent(
    """
    import pathlib, subprocess, sys, time
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"])
    pathlib.Path(sys.argv[0]).with_suffix(".child").write_text(str(child.pid))
    print("Found SwarmStudyCommands@host.lab matching 'true()'", flush=True)
    print("Found SwarmStudyMarkers@host.lab matching 'true()'", flush=True)
    print("Starting the recording, press Enter to quit", flush=True)
    time.sleep(300)
    """
)


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie that its new parent has not reaped yet counts as gone)."""
    if sys.platform.startswith("linux"):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except (FileNotFoundError, ProcessLookupError):
            return False
        return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _wait_gone(pid: int, within_s: float = 10.0) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return not _alive(pid)


class Outlets:
    def streams(self) -> dict[str, str]:
        return {"SwarmStudyCommands": "swarm-study/commands", "SwarmStudyMarkers": "m"}

    def wait_for_consumers(self, timeout_s: float) -> list[str]:
        raise AssertionError("a recorder that never started is not waited on")


def _children(tmp_path: Path) -> list[int]:
    return [int(p.read_text()) for p in sorted(tmp_path.rglob("*.child")) if p.read_text()]


def test_a_hung_recorder_with_a_child_holding_its_output_ends_within_the_wait(tmp_path) -> None:
    script = tmp_path / "hanging_cli.py"
    script.write_text(HANGING_CLI, encoding="utf-8")
    wait_s = 1.5
    settings = LabRecorderSettings(mode="bundled", wait_s=wait_s)
    rec = RunRecording(
        settings,
        "sub-01_ses-01_task-course1_acq-body_run-1.xdf",
        tmp_path / "xdf",
        bundled=BundledRecorder([sys.executable, str(script)]),
    )
    t0 = time.monotonic()
    try:
        rec.start(Outlets())  # type: ignore[arg-type]
        took = time.monotonic() - t0
    finally:
        rec.close()
    # The outcome: not recorded, the reason in the meta, the start back (a generous bound: it
    # was still blocked after 12 s before the recorder's group was killed).
    assert took < wait_s + 5.0, took
    d = rec.describe()
    assert d["recorded"] is False and "no recording of" in d["error"], d
    assert not rec.started
    assert not (tmp_path / "xdf" / rec.name).exists()
    # Every launch's child is gone, and so is the recorder.
    kids = _children(tmp_path)
    assert kids, "the fake recorder did not start its child"
    assert all(_wait_gone(pid) for pid in kids), [p for p in kids if _alive(p)]
    assert rec.bundled is not None and rec.bundled.process is not None
    assert rec.bundled.process.poll() is not None
    assert rec.bundled._reader is not None and not rec.bundled._reader.is_alive()


def test_a_recorder_that_exits_leaves_no_child_behind(tmp_path) -> None:
    """The recorder writes its file and exits at the stop's newline, but a program it started
    would run on: ending the group after the exit ends it."""
    script = tmp_path / "cli.py"
    script.write_text(
        textwrap.dedent(
            """
            import pathlib, subprocess, sys
            child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"],
                                     stdout=subprocess.DEVNULL)
            pathlib.Path(sys.argv[0]).with_suffix(".child").write_text(str(child.pid))
            print("Started data collection for stream SwarmStudyCommands.", flush=True)
            sys.stdin.readline()
            pathlib.Path(sys.argv[1]).write_bytes(b"XDF")
            """
        ),
        encoding="utf-8",
    )
    rec = BundledRecorder([sys.executable, str(script)])
    out = tmp_path / "a.xdf"
    try:
        rec.start(out, ["SwarmStudyCommands"], 30.0)
        rec.stop()
    finally:
        rec.close()
    assert out.read_bytes() == b"XDF" and rec.returncode == 0
    (kid,) = _children(tmp_path)
    assert _wait_gone(kid)


def test_kill_group_ends_the_group_and_tolerates_an_ended_one(tmp_path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(300)"], **group_options()
    )
    assert os.getpgid(proc.pid) == proc.pid  # a group of its own
    kill_group(proc)
    assert proc.wait(10.0) != 0
    kill_group(proc)  # already ended: nothing to do, no error


def test_a_start_that_fails_for_another_reason_still_raises_one_line(tmp_path) -> None:
    rec = BundledRecorder([sys.executable, "-c", "import sys; print('bad'); sys.exit(3)"])
    with pytest.raises(RecorderError, match=r"exited with 3 before recording: bad$"):
        rec.start(tmp_path / "x.xdf", ["SwarmStudyCommands"], 10.0)
