"""Reading a TOML or JSON document from bytes with one clear error for every way it can be bad.

Standard library only (the course loader uses it on the start-up path of ``simulate``): the
strict checks of the content are :mod:`core.schema`'s. Here: the bytes must be UTF-8 (a UTF-8
byte-order mark, which some Windows editors write, is accepted and skipped), the syntax valid,
and arrays and tables nested at most :data:`MAX_DEPTH` deep (the parsers recurse, so a document
nested a thousand deep would otherwise end in a RecursionError).
"""

from __future__ import annotations

import json
import tomllib
from typing import Any

from core.errors import ConfigError, SwarmStudyError

MAX_DEPTH = 32  # no settings file, course or record of this project nests half as deep
BOM = b"\xef\xbb\xbf"


class DocumentError(SwarmStudyError):
    """The bytes are not a readable document; the message says why (the caller names the
    file)."""


def _text(raw: bytes) -> str:
    if raw.startswith(BOM):
        raw = raw[len(BOM) :]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DocumentError(f"is not UTF-8 text ({exc})") from None


def parse_toml(raw: bytes) -> dict[str, Any]:
    """The tables of a TOML document (a leading UTF-8 byte-order mark is skipped)."""
    text = _text(raw)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DocumentError(f"is not valid TOML ({exc})") from None
    except RecursionError:
        raise DocumentError(f"nests arrays or tables deeper than {MAX_DEPTH} levels") from None
    check_depth_plain(data)
    return data


def parse_json(raw: bytes) -> Any:
    """The value of a JSON document (a leading UTF-8 byte-order mark is skipped)."""
    text = _text(raw)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DocumentError(f"is not valid JSON ({exc})") from None
    except RecursionError:
        raise DocumentError(f"nests arrays or objects deeper than {MAX_DEPTH} levels") from None
    check_depth_plain(data)
    return data


def _depth(value: Any) -> int:
    """The nesting depth of lists and tables in ``value`` (iterative: never recurses)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            children: Any = node.values()
        elif isinstance(node, list | tuple):
            children = node
        else:
            continue
        depth += 1
        if depth > deepest:
            deepest = depth
            if deepest > MAX_DEPTH:
                return deepest
        stack.extend((c, depth) for c in children)
    return deepest


def check_depth_plain(value: Any) -> None:
    if _depth(value) > MAX_DEPTH:
        raise DocumentError(f"nests arrays or tables deeper than {MAX_DEPTH} levels")


def check_depth(value: Any, field: str) -> None:
    """A :class:`ConfigError` naming ``field`` when ``value`` nests deeper than the bound."""
    if _depth(value) > MAX_DEPTH:
        raise ConfigError(field, f"nests arrays or tables deeper than {MAX_DEPTH} levels")
