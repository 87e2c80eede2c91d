"""One writer per participant (issue 11, finding 2): an OS file lock in the participant's folder,
taken by register / open / resume, held while the Participant lives, released by close(); a
second process is refused with the holder named; a stale lock (its holder died) is taken over."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from study.records.participants import LOCK_NAME, RecordError, ResultsRoot

REPO = Path(__file__).resolve().parents[2]

HOLDER = r"""
import sys, time
from study.records.participants import ResultsRoot
p = ResultsRoot(sys.argv[1]).open(sys.argv[2])
print("HELD", flush=True)
if sys.argv[3] == "hold":
    time.sleep(120)
elif sys.argv[3] == "close":
    p.close()
    print("CLOSED", flush=True)
    time.sleep(120)
"""


def _holder(root: Path, pid: str, mode: str = "hold") -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(root), pid, mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    if line != "HELD":
        proc.kill()
        _, err = proc.communicate(30)
        pytest.fail(f"the holder did not start: {line!r} {err}")
    return proc


def _stop(proc: subprocess.Popen[str], sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, sig)
    proc.communicate(30)


def test_a_second_process_is_refused_naming_the_holder(tmp_path):
    root = ResultsRoot(tmp_path)
    root.register("P01", seed=0).close()
    root.register("P02").close()
    proc = _holder(tmp_path, "P01")
    try:
        with pytest.raises(RecordError) as err:
            root.open("P01")
        msg = str(err.value)
        assert f"pid {proc.pid}" in msg and socket.gethostname() in msg and "since" in msg
        # Another participant and read-only access are not affected.
        root.open("P02").close()
        assert root.open("P01", write=False).id == "P01"
        assert [e.problem for e in root.listing()] == [None, None]
        held = json.loads((tmp_path / "P01" / LOCK_NAME).read_text())
        assert held["pid"] == proc.pid and held["host"] == socket.gethostname()
        assert held["since"].endswith("Z")
    finally:
        _stop(proc)


def test_close_releases_the_lock_for_another_process(tmp_path):
    root = ResultsRoot(tmp_path)
    root.register("P01", seed=0).close()
    proc = _holder(tmp_path, "P01", "close")
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "CLOSED"
        with root.open("P01") as p:  # the holder still runs, but has closed the participant
            assert p.next_step().id == "consent"
    finally:
        _stop(proc)


def test_a_stale_lock_is_named_and_taken_over(tmp_path, caplog):
    root = ResultsRoot(tmp_path)
    root.register("P01", seed=0).close()
    proc = _holder(tmp_path, "P01")
    dead = proc.pid
    _stop(proc, signal.SIGKILL)  # the holder dies without releasing: the file stays
    assert json.loads((tmp_path / "P01" / LOCK_NAME).read_text())["pid"] == dead
    with caplog.at_level(logging.WARNING, logger="study.records.participants"):
        p = root.open("P01")
    assert "stale" in caplog.text and f"pid {dead}" in caplog.text
    assert json.loads((tmp_path / "P01" / LOCK_NAME).read_text())["pid"] == os.getpid()
    p.close()
    assert (tmp_path / "P01" / LOCK_NAME).read_text() == ""  # released cleanly: not stale


def test_this_process_holding_it_refuses_a_child_and_a_closed_participant_refuses_writes(
    tmp_path,
):
    root = ResultsRoot(tmp_path)
    p = root.register("P01", seed=0)  # held from registration on
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.run(
        [sys.executable, "-c", HOLDER, str(tmp_path), "P01", "exit"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert child.returncode != 0 and f"pid {os.getpid()}" in child.stderr
    # Within one process a second open shares the lock (the console reopens what it holds).
    again = root.open("P01")
    again.close()
    p.submit_consent("I agree.", "v1", "E1", True)  # p still holds it
    p.close()
    p.close()  # idempotent
    with pytest.raises(RecordError, match="closed"):
        p.submit_demographics(None)  # type: ignore[arg-type]
    ro = root.open("P01", write=False)
    with pytest.raises(RecordError, match="read-only"):
        ro.begin_run()
    assert ro.next_step().id == "demographics"
