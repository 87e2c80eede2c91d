"""core/fsio.py's durable writes on both systems (issue 12): POSIX renames then fsyncs the
directory; Windows cannot fsync a directory and writes the rename through (MoveFileExW with
MOVEFILE_WRITE_THROUGH) instead. The Windows branch runs here with a stand-in for kernel32, so
what is checked is the flags, the paths and the error it raises, not Windows itself."""

from __future__ import annotations

import json
import os
import types
from pathlib import Path
from typing import Any

import pytest

from core import fsio


class FakeMove:
    """MoveFileExW: records each call and moves the file as Windows would, or fails with the
    next of ``errors`` (a Windows error code, for GetLastError) while there are any left."""

    def __init__(self) -> None:
        self.errors: list[int] = []
        self.always: int | None = None  # fail every call with this code
        self.calls: list[tuple[str, str, int]] = []
        self.code = 0

    def __call__(self, src: str, dst: str, flags: int) -> int:
        self.calls.append((src, dst, flags))
        if self.always is not None or self.errors:
            self.code = self.always if self.always is not None else self.errors.pop(0)
            return 0
        os.replace(src, dst)
        return 1


@pytest.fixture
def windows(monkeypatch: pytest.MonkeyPatch) -> FakeMove:
    """fsio as it runs on Windows: ``sys.platform`` is ``win32`` for fsio only, and kernel32's
    MoveFileExW is the stand-in."""
    move = FakeMove()
    monkeypatch.setattr(fsio, "sys", types.SimpleNamespace(platform="win32"))
    monkeypatch.setattr(fsio, "_kernel32_move", lambda: (move, lambda: move.code))
    monkeypatch.setattr(fsio, "REPLACE_RETRY_S", 0.2)
    return move


def test_posix_renames_then_fsyncs_the_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    order: list[str] = []
    real_replace, real_fsync_dir = os.replace, fsio.fsync_dir
    monkeypatch.setattr(fsio.os, "replace", lambda a, b: (order.append("rename"), real_replace(a, b)))  # fmt: skip
    monkeypatch.setattr(fsio, "fsync_dir", lambda d: (order.append(f"fsync {d}"), real_fsync_dir(d)))  # fmt: skip
    fsio.atomic_write_json(tmp_path / "s.json", {"a": 1})
    assert order == ["rename", f"fsync {tmp_path}"]
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": 1}


def test_windows_writes_the_rename_through(tmp_path: Path, windows: FakeMove) -> None:
    target = tmp_path / "session.json"
    target.write_text("old", encoding="utf-8")
    fsio.atomic_write_text(target, "new\n")
    assert target.read_bytes() == b"new\n"
    ((src, dst, flags),) = windows.calls
    assert dst == str(target) and Path(src).parent == tmp_path and not Path(src).exists()
    assert flags == fsio.MOVEFILE_REPLACE_EXISTING | fsio.MOVEFILE_WRITE_THROUGH == 0x9


def test_windows_never_opens_a_directory(
    tmp_path: Path, windows: FakeMove, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_open(*a: Any, **k: Any) -> int:
        raise AssertionError("os.open of a directory: Windows cannot open one")

    monkeypatch.setattr(fsio.os, "open", no_open)
    fsio.fsync_dir(tmp_path)
    assert fsio.new_unique_dir(tmp_path, "run").name == "run"
    assert fsio.new_unique_dir(tmp_path, "run").name == "run-2"


def test_a_failed_windows_rename_keeps_the_old_file(
    tmp_path: Path, windows: FakeMove, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "session.json"
    target.write_text("old", encoding="utf-8")
    windows.always = 5  # access denied, for longer than the retries last
    with pytest.raises(OSError, match=r"cannot replace .*session\.json \(Windows error 5\)") as e:
        fsio.atomic_write_text(target, "new")
    assert e.value.filename2 == str(target) and len(windows.calls) > 1
    assert target.read_text(encoding="utf-8") == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["session.json"]  # the temporary file is gone
    windows.always, windows.calls = 3, []  # path not found: not retried
    with pytest.raises(OSError, match=r"Windows error 3"):
        fsio.atomic_write_text(target, "new")
    assert len(windows.calls) == 1


def test_a_windows_file_held_open_for_a_moment_is_replaced(
    tmp_path: Path, windows: FakeMove
) -> None:
    """A reader (or a virus scanner) holding the old file: a sharing violation, then access
    denied, then the rename goes through."""
    target = tmp_path / "session.json"
    target.write_text("old", encoding="utf-8")
    windows.errors = [32, 5]
    fsio.atomic_write_text(target, "new")
    assert target.read_text(encoding="utf-8") == "new" and len(windows.calls) == 3


def test_staged_files_are_flushed_through_a_writable_descriptor(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Windows' fsync (FlushFileBuffers) refuses a descriptor open for reading only; so the
    staged files are opened for writing before they are flushed. ``os.write`` of no bytes
    fails the same way here on a read-only descriptor (EBADF)."""
    real = os.fsync
    flushed: list[int] = []

    def fsync(fd: int) -> None:
        os.write(fd, b"")
        flushed.append(fd)
        real(fd)

    monkeypatch.setattr(fsio.os, "fsync", fsync)
    with fsio.staged_dir(tmp_path / "report") as stage:
        (stage / "a.csv").write_text("x\n", encoding="utf-8")
        (stage / "sub").mkdir()
        (stage / "sub" / "b.md").write_text("y\n", encoding="utf-8")
    assert len(flushed) == 2
    assert (tmp_path / "report" / "sub" / "b.md").read_text(encoding="utf-8") == "y\n"
