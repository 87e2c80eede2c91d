"""Settings as validated data: building frozen settings dataclasses from plain tables (a TOML or
JSON file, a run's ``meta.json``) in strict mode, every unknown key and wrong type named.

The validation is :mod:`core.schema`'s (pydantic v2, strict); it is imported on the first call,
so a module that declares settings costs nothing to import.
"""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")


def from_table(cls: type[T], data: Any, prefix: str = "") -> T:
    """Build the settings dataclass ``cls`` from ``data`` (nested dataclasses from their own
    tables); a :class:`~core.errors.ConfigError` names ``prefix`` and the path of the bad key."""
    from core.schema import validate

    result: T = validate(cls, data, prefix)
    return result


def changes_from_table(cls: type, data: Any, prefix: str = "") -> dict[str, Any]:
    """The fields ``data`` sets, checked as :func:`from_table` checks them, to apply to an
    existing ``cls`` with :func:`dataclasses.replace` (whose ``__post_init__`` checks the
    values)."""
    from core.schema import validate_changes

    return validate_changes(cls, data, prefix)
