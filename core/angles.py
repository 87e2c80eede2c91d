"""Angle helpers (degrees)."""

from __future__ import annotations


def wrap_deg(a: float) -> float:
    """Wrap an angle to [-180, 180)."""
    return (a + 180.0) % 360.0 - 180.0
