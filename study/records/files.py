"""What every participant record shares: the records' error and the strict reader of a record's
JSON object (docs/design.md section 7)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from core.document import DocumentError, parse_json
from core.errors import SwarmStudyError


class RecordError(SwarmStudyError):
    """A participant record cannot be created, read or updated as the data contract says."""


def read_json(path: Path) -> dict[str, Any]:
    """A record's JSON object. A missing file raises FileNotFoundError (the caller says what it
    means); unreadable, non-UTF-8, invalid JSON or JSON that is not an object raise RecordError
    naming the file."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise RecordError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordError(
            f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from exc
    try:
        data = parse_json(raw)
    except DocumentError as exc:
        raise RecordError(f"{path}: {exc}") from exc
    if not isinstance(data, dict):
        raise RecordError(f"{path}: not a JSON object (a {type(data).__name__})")
    return data
