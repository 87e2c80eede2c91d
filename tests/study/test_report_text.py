"""The report's sentences (issue 13): each outcome as the paper's results section states it,
exact text from constructed rows and from a constructed table through the statistics."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from study.analysis.report import add_sentences
from study.analysis.stats import compare
from study.analysis.text import number, outcome_sentence, p_phrase, p_value


def _row(key, label, unit, mb, mt, lower, higher, p_holm, n=14):
    pct = 100 * (mb - mt) / mt if mt else float("nan")
    return {
        "outcome": key,
        "label": label,
        "unit": unit,
        "n": n,
        "mean_body": mb,
        "mean_transmitter": mt,
        "percent_change": pct,
        "n_body_lower": lower,
        "n_body_higher": higher,
        "p_holm": p_holm,
    }


def test_the_papers_completion_time_sentence():
    row = _row("completion_time_s", "Completion time", "s", 93.1, 115.5, 13, 1, 0.0011)
    assert outcome_sentence(row) == (
        "Completion time was 19.4 % lower with body motion, a mean reduction of 22.4 s "
        "(93.1 versus 115.5 s; Holm-adjusted p = 0.001); 13 of 14 participants were faster."
    )


@pytest.mark.parametrize(
    ("row", "text"),
    [
        (
            _row("multi_dof_pct", "Multi-DOF coordination", "%", 62.0, 39.5, 0, 14, 0.00024),
            "Multi-DOF coordination was 22.5 percentage points higher with body motion "
            "(62.0 % versus 39.5 %; Holm-adjusted p < 0.001); 14 of 14 participants had higher "
            "values with body motion.",
        ),
        (
            _row("path_directness", "Path directness", "", 0.712, 0.660, 3, 11, 0.032),
            "Path directness was 0.052 higher with body motion (0.712 versus 0.660; "
            "Holm-adjusted p = 0.032); 11 of 14 participants had higher values with body motion.",
        ),
        (
            _row("excess_horizontal_m", "Excess horizontal travel", "m", 48.8, 56.8, 9, 5, 0.153),
            "Excess horizontal travel was 14.1 % lower with body motion, a mean reduction of "
            "8.0 m (48.8 versus 56.8 m; Holm-adjusted p = 0.153), so no difference was detected; "
            "9 of 14 participants had lower values with body motion.",
        ),
        (
            _row("collection_yield", "Collection yield", "", 0.713, 0.701, 6, 8, 1.0),
            "Collection yield was 1.2 percentage points higher with body motion (71.3 % versus "
            "70.1 %; Holm-adjusted p = 1.000), so no difference was detected; 8 of 14 "
            "participants had higher values with body motion.",
        ),
        (
            _row("tlx_weighted", "NASA-TLX (weighted)", "", 55.0, 47.8, 5, 9, 0.482),
            "NASA-TLX (weighted) was 7.2 points higher with body motion (55.0 versus 47.8; "
            "Holm-adjusted p = 0.482), so no difference was detected; 9 of 14 participants had "
            "higher values with body motion.",
        ),
        (
            _row("crashes", "Crash count", "", 0.0, 0.0, 0, 0, 1.0),
            "Crash count did not differ: all 14 participants had equal values under both "
            "interfaces (0.0 versus 0.0; Holm-adjusted p = 1.000).",
        ),
        (
            # A ratio-scale outcome with a transmitter mean of 0 has no relative change.
            _row("crashes", "Crash count", "", 0.5, 0.0, 0, 3, 0.75),
            "Crash count was 0.500 higher with body motion (0.500 versus 0.000; Holm-adjusted "
            "p = 0.750), so no difference was detected; 3 of 14 participants had higher values "
            "with body motion.",
        ),
        (
            _row("mean_speed_mps", "Mean speed", "m/s", 4.5, 4.0, 1, 13, 0.0011),
            "Mean speed was 12.5 % higher with body motion, a mean increase of 0.500 m/s "
            "(4.500 versus 4.000 m/s; Holm-adjusted p = 0.001); 13 of 14 participants were faster.",
        ),
        (
            _row("gate_error_m", "Gate-centering error", "m", 1.2, 1.2, 7, 7, 1.0),
            "Gate-centering error was the same on average with both interfaces (1.2 versus "
            "1.2 m; Holm-adjusted p = 1.000); 7 of 14 participants had lower and 7 higher "
            "values with body motion.",
        ),
        (
            # A small difference of large means: the means carry the difference's decimals.
            _row("mean_speed_mps", "Mean speed", "m/s", 4.0524, 4.0481, 6, 8, 0.67),
            "Mean speed was 0.1 % higher with body motion, a mean increase of 0.004 m/s "
            "(4.052 versus 4.048 m/s; Holm-adjusted p = 0.670), so no difference was detected; "
            "8 of 14 participants were faster.",
        ),
        (
            _row("completion_time_s", "Completion time", "s", 0.0, 0.0, 0, 0, float("nan"), n=0),
            "Completion time: no participant has values under both interfaces.",
        ),
    ],
)
def test_sentences_of_every_style(row, text):
    assert outcome_sentence(row) == text


def test_number_and_p_formats():
    assert [number(v) for v in (22.44, 0.0519, 0.0, -8.04, 1.0)] == [
        "22.4",
        "0.052",
        "0.0",
        "-8.0",
        "1.0",
    ]
    assert [p_phrase(p) for p in (0.0011, 0.00099, 1.0, float("nan"))] == [
        "p = 0.001",
        "p < 0.001",
        "p = 1.000",
        "p = n/a",
    ]
    # The tables' cells: the same rule (one function), without the "p =".
    assert [p_value(p) for p in (0.0011, 0.00099, 1.0, float("nan"), None)] == [
        "0.001",
        "<0.001",
        "1.000",
        "n/a",
        "n/a",
    ]
    # Fixed decimals as the tables and Table I use them; none, NaN and infinity are n/a, also
    # for a float32 NaN (the report's own formatter used to print it as "nan").
    assert [number(v, 2) for v in (1.0, 2, None, float("inf"), np.float32("nan"))] == [
        "1.00",
        "2.00",
        "n/a",
        "n/a",
        "n/a",
    ]


def test_the_sentence_of_a_constructed_table_through_the_statistics():
    """Four participants, known completion times: transmitter 100, 110, 120, 130 s (mean 115),
    body 80, 90, 100, 140 s (mean 102.5): 10.9 % lower, 12.5 s; differences -20, -20, -20, +10
    give W+ = 1 of ranks (3, 3, 3, 1) and p = 4 / 16 exactly (the only measure of its family,
    so Holm leaves it)."""
    tx = [100.0, 110.0, 120.0, 130.0]
    body = [80.0, 90.0, 100.0, 140.0]
    rows = []
    for i, (t, b) in enumerate(zip(tx, body, strict=True)):
        rows.append(
            {"participant": f"P{i + 1}", "interface": "transmitter", "completion_time_s": t}
        )
        rows.append({"participant": f"P{i + 1}", "interface": "body", "completion_time_s": b})
    stats = add_sentences(compare(pd.DataFrame(rows)))
    assert stats["sentence"].tolist() == [
        "Completion time was 10.9 % lower with body motion, a mean reduction of 12.5 s (102.5 "
        "versus 115.0 s; Holm-adjusted p = 0.250), so no difference was detected; 3 of 4 "
        "participants were faster."
    ]
