"""Benchmark figures as data: each measured figure, its bar, whether it meets it, and a baseline.

``make bench`` used to print figures and exit 0 whatever they were, so a regression only showed
when someone read the numbers. Every benchmark module now returns :class:`Figure` values next to
its printed lines; ``python -m benchmarks`` writes them to JSON and exits non-zero when a figure
misses its bar (docs/design.md section 11), and ``make bench-check`` also compares each figure's ratio
to a committed baseline so that a slow drift fails before it crosses the bar.

The ratio is the figure divided by its bar, as the printed lines give it. Which way is better
depends on the figure (a real-time factor should be high, a wall time low), so each figure says
so; "worse than the baseline by more than the tolerance" is ``ratio < base * (1 - tol)`` for a
higher-is-better figure and ``ratio > base * (1 + tol)`` for a lower-is-better one. A baseline
entry may carry its own, wider ``tolerance`` for a figure whose spread between runs on a shared
machine is larger than the default (the loop's jitter p99 varies tenfold from run to run).
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

Better = Literal["higher", "lower"]

DEFAULT_TOLERANCE = 0.3


@dataclass(frozen=True)
class Figure:
    """One measured figure; ``bar`` None: reported only, nothing to pass or compare."""

    name: str
    value: float
    unit: str
    bar: float | None = None
    better: Better = "higher"

    @property
    def ratio(self) -> float | None:
        if self.bar is None or not math.isfinite(self.value):
            return None
        return self.value / self.bar

    @property
    def passes(self) -> bool | None:
        """Whether the figure meets its bar (None without one; a NaN figure never passes)."""
        if self.bar is None:
            return None
        if not math.isfinite(self.value):
            return False
        return self.value >= self.bar if self.better == "higher" else self.value <= self.bar

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "ratio": self.ratio, "passes": self.passes}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Figure:
        return cls(d["name"], float(d["value"]), d["unit"], d.get("bar"), d.get("better", "higher"))


@dataclass(frozen=True)
class BenchError:
    """A benchmark module that raised instead of returning its figures: that fails the run."""

    bench: str
    error: str


def failures(figures: Iterable[Figure]) -> list[Figure]:
    """The figures that miss their bar."""
    return [f for f in figures if f.passes is False]


def machine() -> dict[str, Any]:
    """What the figures were measured on: they mean little without it."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "load_average": load,
    }


def write_results(
    path: Path,
    figures: Sequence[Figure],
    errors: Sequence[BenchError] = (),
    info: dict[str, Any] | None = None,
) -> None:
    """``bench-results.json``: every figure with its bar, ratio and verdict, and the errors."""
    doc = {
        "measured": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": info if info is not None else machine(),
        "figures": [f.to_dict() for f in figures],
        "errors": [asdict(e) for e in errors],
        "passes": not failures(figures) and not errors,
    }
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def read_figures(path: Path) -> list[Figure]:
    return [Figure.from_dict(d) for d in json.loads(path.read_text(encoding="utf-8"))["figures"]]


def baseline_of(figures: Iterable[Figure], info: dict[str, Any] | None = None) -> dict[str, Any]:
    """A baseline document: the ratio of every figure that has a bar, and where it was measured."""
    return {
        "recorded": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": info if info is not None else machine(),
        "ratios": {
            f.name: {"ratio": round(f.ratio, 4), "better": f.better}
            for f in figures
            if f.ratio is not None
        },
    }


@dataclass(frozen=True)
class Comparison:
    """One figure against its baseline ratio; ``change`` is signed so that negative is worse."""

    name: str
    ratio: float | None
    base: float | None
    better: Better
    tolerance: float

    @property
    def change(self) -> float | None:
        if self.ratio is None or self.base is None or self.base == 0:
            return None
        rel = self.ratio / self.base - 1.0
        return rel if self.better == "higher" else -rel

    @property
    def status(self) -> str:
        if self.base is None:
            return "new"
        if self.ratio is None:
            return "missing"
        change = self.change
        if change is None:
            return "new"
        return "WORSE" if change < -self.tolerance else "ok"

    @property
    def regressed(self) -> bool:
        """Worse than the baseline by more than the tolerance, or no longer measured."""
        return self.status in ("WORSE", "missing")


def compare(
    figures: Iterable[Figure],
    baseline: dict[str, Any],
    tolerance: float = DEFAULT_TOLERANCE,
    only_measured: bool = True,
) -> list[Comparison]:
    """Each figure with a bar against the baseline's ratio of the same name.

    With ``only_measured`` a baseline entry whose figure was not measured this time (a run of
    some benchmarks only) is left out; without it, it counts as missing, which fails."""
    base = baseline.get("ratios", {})

    def tol(name: str) -> float:
        return max(tolerance, float(base.get(name, {}).get("tolerance", 0.0)))

    out: list[Comparison] = []
    seen: set[str] = set()
    for f in figures:
        if f.bar is None:
            continue
        seen.add(f.name)
        b = base.get(f.name)
        ratio = None if b is None else b["ratio"]
        out.append(Comparison(f.name, f.ratio, ratio, f.better, tol(f.name)))
    if not only_measured:
        for name, b in base.items():
            if name not in seen:
                better = b.get("better", "higher")
                out.append(Comparison(name, None, b["ratio"], better, tol(name)))
    return out


def _num(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def figures_table(figures: Sequence[Figure]) -> str:
    """The figures as a fixed-width table (what ``python -m benchmarks`` prints at the end)."""
    lines = [f"{'figure':44s} {'value':>12s} {'unit':8s} {'bar':>9s} {'ratio':>7s}  verdict"]
    for f in figures:
        verdict = {None: "", True: "meets", False: "MISSES"}[f.passes]
        bar = "-" if f.bar is None else f"{'>=' if f.better == 'higher' else '<='}{f.bar:g}"
        lines.append(
            f"{f.name:44s} {f.value:12.4g} {f.unit:8s} {bar:>9s} {_num(f.ratio, '7.2f'):>7s}  "
            f"{verdict}"
        )
    return "\n".join(lines)


def comparison_table(comparisons: Sequence[Comparison]) -> str:
    lines = [f"{'figure':44s} {'baseline':>9s} {'now':>9s} {'change':>8s} {'allowed':>8s}  status"]
    for c in comparisons:
        change = "-" if c.change is None else f"{100 * c.change:+7.1f}%"
        allowed = f"-{100 * c.tolerance:.0f}%"
        lines.append(
            f"{c.name:44s} {_num(c.base, '9.3f')} {_num(c.ratio, '9.3f')} {change:>8s} "
            f"{allowed:>8s}  {c.status}"
        )
    return "\n".join(lines)
