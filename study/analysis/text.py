"""The report's sentences: each outcome of ``stats.csv`` as the paper's results section would
state it (paper section IV), so the analyst can check a study against the paper line by line.

The paper's own wording is the model::

    Completion time was 19.4 % lower with body motion, a mean reduction of 22.4 s (Holm-adjusted
    p = 0.001); 13 of 14 participants were faster.

:func:`outcome_sentence` writes one such sentence from one row of :func:`study.analysis.stats.compare`.
Three ways of stating the change, as the paper uses them:

* a **relative** change (``19.4 % lower``, then the mean difference in the outcome's unit) for
  outcomes on a ratio scale: times, lengths, speeds, counts and E_cmd;
* **percentage points** for outcomes that are already percentages (multi-DOF coordination,
  co-change, collection yield shown in %), and **points** for the questionnaire scores: a
  relative change of a percentage would be ambiguous;
* the plain **difference** for path directness, a ratio between 0 and 1 (``increased by
  0.052``), and for a ratio-scale outcome whose transmitter mean is 0 (no relative change).

Means are always written body motion first (``48.8 versus 56.8 m``), as the paper does, with
the decimals of the difference (``4.052 versus 4.048 m/s``, not ``4.1 versus 4.0``). A
Holm-adjusted p at or above 0.05 says ``no difference was detected``; an outcome on which every
participant had equal values says so instead of a direction. Number formats: magnitudes of 1 or
more with one decimal, smaller ones with three (``0.052``), percentages with one decimal, p with
three decimals or ``< 0.001``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

ALPHA = 0.05

# Outcomes shown on another scale than stats.csv holds them: (factor, unit). Collection yield is
# a fraction of the course's stars in the tables and a percentage in the text and Fig. 4.
DISPLAY_SCALE: dict[str, tuple[float, str]] = {"collection_yield": (100.0, "%")}

# How each outcome's change is stated (the default is "relative").
DIFFERENCE_KEYS = frozenset({"path_directness"})
POINTS_KEYS = frozenset({"tlx_weighted", "sus"})  # and every tlx_* subscale, see _style

# What "k of n participants ..." says where the paper has a word for it.
_VERBS: dict[tuple[str, str], str] = {
    ("completion_time_s", "lower"): "were faster",
    ("completion_time_s", "higher"): "were slower",
    ("mean_speed_mps", "higher"): "were faster",
    ("mean_speed_mps", "lower"): "were slower",
    ("path_length_m", "lower"): "flew shorter paths",
    ("path_length_m", "higher"): "flew longer paths",
}


def decimals(v: float) -> int:
    """One decimal for magnitudes of 1 or more (and 0), three below (``0.052``)."""
    return 1 if v == 0 or abs(v) >= 1 else 3


def number(v: float | None, digits: int | None = None) -> str:
    """``v`` with ``digits`` decimals, by default :func:`decimals` of ``v``; ``n/a`` when there
    is none (None, NaN or infinite). The one number format of the report's text, tables and
    figures."""
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.{decimals(v) if digits is None else digits}f}"


P_FLOOR = 0.001  # smaller p-values are written "< 0.001"


def p_value(p: float | None) -> str:
    """A p-value as a table cell: ``0.012``, ``<0.001``, ``n/a`` when there is none."""
    if p is None or not math.isfinite(p):
        return "n/a"
    return f"<{P_FLOOR:g}" if p < P_FLOOR else f"{p:.3f}"


def p_phrase(p: float | None) -> str:
    """A p-value in a sentence: ``p = 0.012``, ``p < 0.001`` (``p = n/a`` when there is none)."""
    cell = p_value(p)
    return f"p < {cell[1:]}" if cell.startswith("<") else f"p = {cell}"


def display_unit(key: str, unit: str) -> str:
    return DISPLAY_SCALE.get(key, (1.0, unit))[1]


def display_value(key: str, v: float) -> float:
    return v * DISPLAY_SCALE.get(key, (1.0, ""))[0]


def _style(key: str, unit: str) -> str:
    if key in DIFFERENCE_KEYS:
        return "difference"
    if key in POINTS_KEYS or key.startswith("tlx_"):
        return "points"
    if unit == "%":
        return "percentage points"
    return "relative"


def _with_unit(text: str, unit: str) -> str:
    return f"{text} {unit}" if unit else text


def md_label(label: str) -> str:
    """The outcome's label for markdown (E_cmd with its subscript)."""
    return label.replace("E_cmd", "*E*<sub>cmd</sub>")


def outcome_sentence(row: Mapping[str, Any]) -> str:
    """The paper's sentence for one ``stats.csv`` row (see the module docstring).

    ``row`` needs ``outcome``, ``label``, ``unit``, ``n``, ``mean_body``, ``mean_transmitter``,
    ``percent_change``, ``n_body_lower``, ``n_body_higher`` and ``p_holm``."""
    key = str(row["outcome"])
    label = str(row["label"])
    n = int(row["n"])
    if n == 0:
        return f"{label}: no participant has values under both interfaces."
    unit = display_unit(key, str(row.get("unit") or ""))
    mb = display_value(key, float(row["mean_body"]))
    mt = display_value(key, float(row["mean_transmitter"]))
    diff = mb - mt
    lower, higher = int(row["n_body_lower"]), int(row["n_body_higher"])
    p = p_phrase(float(row["p_holm"]))
    # The means with as many decimals as the difference needs, so a small difference is not
    # rounded into means that look equal or more different than they are.
    dg = decimals(abs(diff))
    means = f"{number(mb, dg)} versus {_with_unit(number(mt, dg), unit)}"
    if lower == 0 and higher == 0:
        return (
            f"{label} did not differ: all {n} participants had equal values under both "
            f"interfaces ({means}; Holm-adjusted {p})."
        )
    if diff == 0:
        return (
            f"{label} was the same on average with both interfaces ({means}; Holm-adjusted {p}); "
            f"{lower} of {n} participants had lower and {higher} higher values with body motion."
        )
    direction = "lower" if diff < 0 else "higher"
    k = lower if diff < 0 else higher
    verb = _VERBS.get((key, direction), f"had {direction} values with body motion")
    style = _style(key, unit)
    pct = row.get("percent_change")
    pct = float(pct) if pct is not None else math.nan
    if style == "relative" and not math.isfinite(pct):
        style = "difference"
    if style == "relative":
        change = "reduction" if diff < 0 else "increase"
        head = (
            f"{label} was {abs(pct):.1f} % {direction} with body motion, a mean {change} of "
            f"{_with_unit(number(abs(diff)), unit)} ({means}; Holm-adjusted {p})"
        )
    else:
        if style == "percentage points":
            amount = f"{number(abs(diff))} percentage points"
            means = f"{_with_unit(number(mb, dg), unit)} versus {_with_unit(number(mt, dg), unit)}"
        elif style == "points":
            amount = f"{number(abs(diff))} points"
        else:
            amount = _with_unit(number(abs(diff)), unit)
        head = f"{label} was {amount} {direction} with body motion ({means}; Holm-adjusted {p})"
    p_holm = float(row["p_holm"])
    if not (math.isfinite(p_holm) and p_holm < ALPHA):
        head += ", so no difference was detected"
    return f"{head}; {k} of {n} participants {verb}."
