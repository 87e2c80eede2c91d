"""Settings as validated data: building frozen settings dataclasses from plain tables (a TOML or
JSON file, a run's ``meta.json``) with every unknown key and wrong nesting named."""

from __future__ import annotations

import dataclasses
from typing import Any

from core.errors import ConfigError


def reject_unknown(cls: type, data: Any, prefix: str) -> None:
    """Raise :class:`ConfigError` naming the first key of ``data`` that ``cls`` has no field for
    (a typo in a settings file must never be ignored silently)."""
    if not isinstance(data, dict):
        raise ConfigError(prefix, f"must be a table of settings, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(data) - known)
    if bad:
        raise ConfigError(f"{prefix}.{bad[0]}" if prefix else bad[0], "unknown setting")


def config_from_dict(
    cls: type, data: Any, prefix: str, nested: dict[str, type] | None = None
) -> Any:
    """Build the settings dataclass ``cls`` from ``data``; ``nested`` names fields that are
    settings dataclasses themselves (built from their own tables with the same checks)."""
    reject_unknown(cls, data, prefix)
    data = dict(data)
    for name, sub in (nested or {}).items():
        if name in data and not isinstance(data[name], sub):
            data[name] = config_from_dict(sub, data[name], f"{prefix}.{name}" if prefix else name)
    return cls(**data)


def check_number(field: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
        raise ConfigError(field, f"must be a number, got {value!r}")
    if positive and not value > 0:
        raise ConfigError(field, f"must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise ConfigError(field, f"must be >= 0, got {value!r}")
