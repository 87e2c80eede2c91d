"""File helpers that never lose data: atomic replacement and never-colliding folders.

JSON is written strictly: NaN and infinity are refused (:class:`NonFiniteJSONError`, naming the
field) instead of written as the bare ``NaN`` token that is not JSON. The data contract has no
field where a missing number is silently a NaN: a value that may be missing is ``null`` in the
data the caller builds, so a NaN reaching a writer is a bug upstream, and it fails loudly there.

File modes: every file is created with mode ``0o666`` less the process's umask
(:data:`NEW_FILE_MODE`), as ``open()`` and other programs create theirs, the atomically
replaced ones included (a :func:`tempfile.mkstemp` file would be ``0o600`` whatever the umask,
so another account's analysis or backup would miss exactly the state files). Folders get
``0o777`` less the umask. The umask of the account that runs the console decides who else may
read the data: ``022`` lets every account read it, ``077`` only the owner.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from core.errors import SwarmStudyError


class NonFiniteJSONError(SwarmStudyError, ValueError):
    """A value to be written as JSON is NaN or infinite; names the file and the field."""

    def __init__(self, what: str, field: str, value: float) -> None:
        self.field = field
        super().__init__(f"{what}: {field}: {value!r} cannot be written as JSON (not finite)")


# MoveFileExW flags (winbase.h): replace an existing file; return only when the move is on disk.
MOVEFILE_REPLACE_EXISTING = 0x1
MOVEFILE_WRITE_THROUGH = 0x8
_WIN_TRANSIENT = (5, 32)  # ERROR_ACCESS_DENIED, ERROR_SHARING_VIOLATION
REPLACE_RETRY_S = 1.0
NEW_FILE_MODE = 0o666  # less the umask (module docstring)


def fsync_dir(path: Path) -> None:
    """Make a rename or a new file in ``path`` durable, on POSIX: fsync the directory.

    A no-op on Windows, where a directory can be neither opened by ``os.open`` nor flushed by
    ``os.fsync`` (it refuses a descriptor open for reading only); there :func:`replace` writes
    each rename through instead, and a new directory entry is left to the NTFS journal. Also a
    no-op where a directory cannot be opened or flushed (some network file systems)."""
    if sys.platform == "win32":
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def replace(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
    """``os.replace`` made durable: when it returns, ``dst`` is the new file even after a power
    cut. POSIX: the rename, then an fsync of the directory. Windows: ``MoveFileExW`` with
    ``MOVEFILE_WRITE_THROUGH`` (what ``os.replace`` calls, without that flag), which returns
    only when the move has been flushed to disk."""
    if sys.platform == "win32":
        _move_write_through(src, dst)
    else:
        os.replace(src, dst)
        fsync_dir(Path(dst).parent)


def _move_write_through(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    move: Any = None,
    last_error: Any = None,
) -> None:
    """Windows' durable rename; ``move``/``last_error`` (MoveFileExW and GetLastError) are
    loaded from kernel32 unless given (a test passes stand-ins).

    Windows refuses to replace a file that another process holds open without delete sharing
    (a reader of ``session.json``, a virus scanner, the search indexer): access denied or a
    sharing violation, gone a moment later. Those two are retried for up to
    ``REPLACE_RETRY_S``; anything else, or a file still held then, raises."""
    if move is None:
        move, last_error = _kernel32_move()
    a, b = os.fspath(src), os.fspath(dst)
    deadline = time.monotonic() + REPLACE_RETRY_S
    while not move(a, b, MOVEFILE_REPLACE_EXISTING | MOVEFILE_WRITE_THROUGH):
        code = int(last_error())
        if code not in _WIN_TRANSIENT or time.monotonic() >= deadline:
            # On Windows OSError derives errno (and the subclass) from the Windows error code.
            raise OSError(0, f"cannot replace {b} (Windows error {code})", a, code, b)
        time.sleep(0.02)


def _kernel32_move() -> tuple[Any, Any]:
    if sys.platform != "win32":
        raise OSError("MoveFileExW is a Windows function")
    import ctypes
    from ctypes import wintypes

    kernel32 = ctypes.WinDLL("kernel32", use_last_error=True)
    move = kernel32.MoveFileExW
    move.argtypes = (wintypes.LPCWSTR, wintypes.LPCWSTR, wintypes.DWORD)
    move.restype = wintypes.BOOL
    return move, ctypes.get_last_error


def atomic_write_text(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically: a reader sees the old or the new file, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = new_temp_file(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def new_temp_file(path: Path) -> tuple[int, str]:
    """A new hidden file beside ``path`` (``.<name>.<random>.tmp``), open for writing: its
    descriptor and name. Created with :data:`NEW_FILE_MODE` less the umask, so the file that
    replaces ``path`` has the mode any new file gets (module docstring)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = os.path.join(path.parent, f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, flags, NEW_FILE_MODE), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{path}: no free temporary name beside it")


def dumps_json(data: Any, what: str = "<json>", **kw: Any) -> str:
    """``json.dumps`` with NaN and infinity refused (:class:`NonFiniteJSONError` names the field)."""
    try:
        return json.dumps(data, allow_nan=False, default=_jsonable, **kw)
    except ValueError:
        check_json(data, what)
        raise


def check_json(data: Any, what: str = "<json>") -> None:
    """Raise :class:`NonFiniteJSONError` naming the first NaN or infinite number in ``data``."""
    bad = _first_non_finite(data, "")
    if bad is not None:
        raise NonFiniteJSONError(what, bad[0] or "<value>", bad[1])


def _first_non_finite(obj: Any, path: str) -> tuple[str, float] | None:
    if isinstance(obj, float):
        return None if math.isfinite(obj) else (path, obj)
    if isinstance(obj, (str, int, bool)) or obj is None:
        return None
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = _first_non_finite(v, f"{path}.{k}" if path else str(k))
            if found is not None:
                return found
        return None
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            found = _first_non_finite(v, f"{path}[{i}]")
            if found is not None:
                return found
        return None
    try:
        converted = _jsonable(obj)
    except TypeError:
        return None  # json.dumps reports it
    return _first_non_finite(converted, path)


def atomic_write_json(path: Path, data: Any) -> None:
    """Replace ``path`` with ``data`` as JSON, atomically; NaN and infinity are refused."""
    text = dumps_json(data, Path(path).name, indent=2, sort_keys=False)
    atomic_write_text(path, text + "\n")


def write_new_json(path: Path, data: Any) -> None:
    """Create ``path`` with ``data``; refuses to overwrite an existing file."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists already; it is never overwritten")
    atomic_write_json(path, data)


def _jsonable(obj: Any) -> Any:
    """numpy arrays and scalars (anything with ``tolist``) and paths, as JSON values."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def new_unique_dir(parent: Path, stem: str) -> Path:
    """Create and return ``parent/stem`` or ``parent/stem-2``, ``-3``...: never an existing folder."""
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    n = 1
    while True:
        name = stem if n == 1 else f"{stem}-{n}"
        candidate = parent / name
        try:
            candidate.mkdir()
        except FileExistsError:
            n += 1
            continue
        fsync_dir(parent)
        return candidate


@contextlib.contextmanager
def staged_dir(final: Path, last: tuple[str, ...] = ()) -> Iterator[Path]:
    """A hidden folder beside ``final`` to write outputs into; on success each file is fsynced
    and moved into ``final`` by ``os.replace`` (``last``: these names move after the others),
    so every file in ``final`` is whole, the old one or absent, never half-written. On an
    error the staging folder is removed and ``final`` keeps what it had."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    try:
        yield stage
        files = sorted(p for p in stage.rglob("*") if p.is_file())
        files.sort(key=lambda p: p.name in last)
        final.mkdir(exist_ok=True)
        for src in files:
            dst = final / src.relative_to(stage)
            dst.parent.mkdir(parents=True, exist_ok=True)
            with open(src, "r+b") as f:  # Windows flushes only a descriptor open for writing
                os.fsync(f.fileno())
            replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
