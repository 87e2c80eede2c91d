"""Helpers for the simulation tests: an open-space course far from every wall."""

from __future__ import annotations

import pytest

from sim.course import Course, parse_course


def open_course(gate_x: float = 400.0) -> Course:
    """A course whose only geometry is far away: a floor deep below and one distant gate."""
    return parse_course(
        {
            "id": "open",
            "version": 1,
            "start": {"position": [0.0, 0.0, 50.0], "heading_deg": 0.0},
            "finish": {"point": [gate_x + 50.0, 0.0, 50.0], "normal": [1.0, 0.0]},
            "walls": [{"name": "floor", "center": [0.0, 0.0, -5.0], "size": [2000, 2000, 2]}],
            "gates": [
                {
                    "center": [gate_x, 0.0, 50.0],
                    "normal": [1.0, 0.0],
                    "opening": [20.0, 20.0],
                    "panel_center": [gate_x, 0.0, 50.0],
                    "panel_size": [40.0, 40.0],
                    "stars": {"columns": 3, "rows": 3},
                }
            ],
        },
        source="open-space",
    )


@pytest.fixture
def open_space() -> Course:
    return open_course()
