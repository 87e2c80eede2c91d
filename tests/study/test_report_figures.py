"""The report's figures (issue 13): the representative-participant rule and Fig. 7's interval on
constructed data; every figure written as PNG (300 dpi), PDF and SVG by a real analysis; the
Holm families and sentences named in stats.csv and report.md."""

from __future__ import annotations

import math
import struct
import zlib

import numpy as np
import pandas as pd
import pytest

from sim.course import load_course
from study.analysis.figures import (
    TurnWindow,
    positive_share,
    representative_order,
    turn_gates,
    turn_window,
    window_mask,
)
from study.analysis.report import analyze
from study.analysis.stats import FAMILIES, FAMILY_LABELS
from tests.study.test_study_report import build_study

# ----------------------------------------------------------------------------------------------
# The representative participant


def _runs(times: dict[str, tuple[float, float]], course: str = "course2") -> pd.DataFrame:
    rows = []
    for pid, (tx, body) in times.items():
        for iface, t in (("transmitter", tx), ("body", body)):
            rows.append(
                {
                    "participant": pid,
                    "interface": iface,
                    "course": course,
                    "used": True,
                    "run_number": 2,
                    "completion_time_s": t,
                    "run_dir": f"/runs/{pid}-{iface}",
                }
            )
    return pd.DataFrame(rows)


def test_the_representative_is_closest_to_the_median_difference():
    # Differences body - transmitter: P01 -10, P02 -30, P03 -22, P04 -25, P05 +5; median -22.
    runs = _runs(
        {
            "P01": (100, 90),
            "P02": (130, 100),
            "P03": (122, 100),
            "P04": (125, 100),
            "P05": (95, 100),
        }
    )
    # Rows that must not count: another course, a run not used, a run with no time, and a
    # participant with only one interface on this course.
    extra = _runs({"P02": (100, 300)}, course="course1")
    unused = _runs({"P06": (100, 78)}).assign(used=False)
    no_time = _runs({"P07": (math.nan, 100)})
    one_side = _runs({"P08": (122, 100)})
    one_side = one_side[one_side["interface"] == "body"]
    table = pd.concat([runs, extra, unused, no_time, one_side], ignore_index=True)
    order = representative_order(table, "course2")
    assert [pid for pid, _ in order] == ["P03", "P04", "P02", "P01", "P05"]
    assert order[0] == ("P03", -22.0)


def test_ties_go_to_the_first_participant_id_and_the_first_run_counts():
    # Differences -10, -20, -30, -40: median -25, P02 and P03 both 5 s from it.
    runs = _runs({"P04": (140, 100), "P03": (130, 100), "P02": (120, 100), "P01": (110, 100)})
    later = _runs({"P01": (100, 300)}).assign(run_number=3)  # a later run of the same course
    order = representative_order(pd.concat([runs, later], ignore_index=True), "course2")
    assert [pid for pid, _ in order] == ["P02", "P03", "P01", "P04"]
    assert representative_order(runs, "course1") == []


# ----------------------------------------------------------------------------------------------
# Fig. 7's interval


def _events(rows):
    return pd.DataFrame(rows, columns=["t", "event", "gate"])


def test_the_turn_window_runs_from_5_s_before_g5_to_the_g6_crossing():
    ev = _events(
        [
            (0.0, "start", -1),
            *((4.0 * g, "gate", g) for g in range(1, 5)),
            (22.0, "gate", 6),  # a G6 crossing before G5 (flown backwards): not the end
            (30.0, "gate", 5),
            (33.0, "gate", 5),  # a second G5 crossing: the first one counts
            (38.5, "gate", 6),
            (41.0, "gate", 6),
            (50.0, "gate", 7),
            (55.0, "finish", -1),
        ]
    )
    assert turn_window(ev) == TurnWindow(start=25.0, gate_a=30.0, end=38.5)
    assert turn_window(ev, 6, 7, lead=2.0) == TurnWindow(20.0, 22.0, 50.0)
    # Never before the run's start event; None without both crossings.
    early = _events([(0.0, "start", -1), (3.0, "gate", 5), (9.0, "gate", 6)])
    assert turn_window(early) == TurnWindow(0.0, 3.0, 9.0)
    assert turn_window(_events([(0.0, "start", -1), (3.0, "gate", 5)])) is None
    assert turn_window(_events([(0.0, "start", -1), (3.0, "gate", 6)])) is None


def test_the_forward_share_is_the_time_with_a_positive_command_in_the_window():
    """A constructed trajectory at 2 Hz: forward command 4 m/s until t = 33 s, then -1 m/s;
    the window 25..38.5 s holds 8 s of positive command out of 13.5 s."""
    t = np.arange(0.0, 50.0, 0.5)
    u = np.where(t < 33.0, 4.0, -1.0)
    w = TurnWindow(25.0, 30.0, 38.5)
    assert positive_share(t, u, w) == pytest.approx(8.0 / 13.5)
    mask = window_mask(t, w)
    assert t[mask][0] == 25.0 and t[mask][-1] == 38.5 and mask.sum() == 28
    # A window that starts between samples takes the held command from the sample before.
    assert positive_share(t, u, TurnWindow(24.75, 30.0, 33.25)) == pytest.approx(8.25 / 8.5)
    assert positive_share(t, np.zeros_like(t), w) == 0.0


def test_the_turn_gates_come_from_the_course():
    assert turn_gates(load_course("course1")) == (5, 6)
    assert turn_gates(load_course("course2")) == (5, 6)
    assert turn_gates(load_course("practice")) == (3, 4)
    assert turn_gates(None) == (5, 6)


# ----------------------------------------------------------------------------------------------
# Every figure, written by a real analysis


FIGURES = (
    "fig3_course_layouts",
    "fig4_paired_outcomes",
    "fig5_subjective_responses",
    "fig6_co_change",
    "fig7_turn_course2",
    "fig8_trajectories_course2",
    "table1_calibration_spans",
)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    base = tmp_path_factory.mktemp("figures")
    build_study(base / "participants", n=3)
    return analyze(base / "participants", base / "report")


def _png_dpi(data: bytes) -> tuple[float, float]:
    """The pixels per inch of a PNG's pHYs chunk (CRC checked)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos = 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert zlib.crc32(kind + body) == crc
        if kind == b"pHYs":
            x, y, unit = struct.unpack(">IIB", body)
            assert unit == 1  # metres
            return x * 0.0254, y * 0.0254
        pos += 12 + length
    raise AssertionError("no pHYs chunk")


def test_every_figure_is_written_as_png_at_300_dpi_pdf_and_svg(report):
    figdir = report.out / "figures"
    names = {p.name for p in figdir.iterdir()}
    assert names == {f"{f}.{ext}" for f in FIGURES for ext in ("png", "pdf", "svg")}
    for f in FIGURES:
        png = (figdir / f"{f}.png").read_bytes()
        assert _png_dpi(png) == pytest.approx((300, 300), abs=0.05)
        width, height = struct.unpack(">II", png[16:24])  # IHDR: at least 6 x 2 inches
        assert width >= 6 * 300 and height >= 2 * 300
        pdf = (figdir / f"{f}.pdf").read_bytes()
        assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
        svg = (figdir / f"{f}.svg").read_text(encoding="utf-8")
        assert "<svg" in svg and svg.rstrip().endswith("</svg>")
    md = (report.out / "report.md").read_text(encoding="utf-8")
    for f in FIGURES:
        for ext in ("png", "pdf", "svg"):
            assert f"figures/{f}.{ext}" in md


def test_families_and_sentences_are_named_in_stats_csv_and_report_md(report):
    stats = pd.read_csv(report.out / "stats.csv")
    assert set(stats["family"]) == set(FAMILIES)
    for fam, label in FAMILY_LABELS.items():
        sel = stats[stats["family"] == fam]
        assert (sel["family_label"] == label).all()
        assert (sel["family_m"] == len(sel)).all()
    md = (report.out / "report.md").read_text(encoding="utf-8")
    assert "## Holm families" in md
    for fam, label in FAMILY_LABELS.items():
        m = int((stats["family"] == fam).sum())
        assert f"### {label} (family `{fam}`, m = {m})" in md
    for sentence in stats["sentence"]:
        assert sentence.replace("E_cmd", "*E*<sub>cmd</sub>") in md
    ct = stats.set_index("outcome").loc["completion_time_s", "sentence"]
    assert ct.startswith("Completion time was ") and "of 3 participants were faster." in ct


def test_fig7_and_fig8_name_the_rule_and_the_forward_share(report):
    md = (report.out / "report.md").read_text(encoding="utf-8")
    fig7 = md.split("### Fig. 7")[1].split("### Fig. 8")[0]
    assert "5 s before G5 to the G6 crossing" in fig7
    assert "closest to the median difference" in fig7
    assert fig7.count("forward command positive for") == 2
    # The fixture's runs hold a constant positive forward command: 100 % of each interval.
    assert "positive for 100.0 % of the displayed body-motion interval" in fig7
    fig8 = md.split("### Fig. 8")[1].split("### Table I")[0]
    assert "Thin lines show non-focal agents" in fig8 and "Participant P0" in fig8


def test_an_analysis_without_runs_of_the_course_draws_no_fig7_or_fig8(report, tmp_path):
    only = ("turn", "trajectories")
    rep = analyze(report.data.root, tmp_path / "out", trajectory_course="nowhere", figures=only)
    assert not any((tmp_path / "out" / "figures").iterdir())
    md = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    for title in ("Fig. 7: representative 90° turn", "Fig. 8: example trajectories"):
        assert md.split(f"### {title}")[1].split("###")[0].strip() == "Not drawn: no data for it."
    fig3 = md.split("### Fig. 3: obstacle course layouts")[1].split("###")[0]
    assert fig3.strip() == "Not drawn: left out of this analysis."
    assert not any(k.startswith("figure_") for k in rep.files)
    with pytest.raises(ValueError, match="no such figure: fig9"):
        analyze(report.data.root, tmp_path / "out2", figures=("fig9",))


def test_the_analyst_can_name_the_participant(report, tmp_path):
    analyze(report.data.root, tmp_path / "out", trajectory_participant="P02", figures=["turn"])
    md = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    fig7 = md.split("### Fig. 7")[1].split("### Fig. 8")[0]
    assert "Participant P02, named by the analyst" in fig7
    assert (tmp_path / "out" / "figures" / "fig7_turn_course2.png").exists()


def test_figure_groups_share_the_cost_and_keep_fig7_with_fig8():
    from study.analysis.report import _figure_groups

    names = ["course_layouts", "paired", "subjective", "co_change", "turn", "trajectories"]
    groups = _figure_groups(names, 2)
    assert sorted(n for g in groups for n in g) == sorted(names)
    assert len(groups) == 2
    together = next(g for g in groups if "turn" in g)
    assert together.index("trajectories") == together.index("turn") + 1
    assert "paired" not in together  # the two costliest units are apart
    assert _figure_groups(["paired"], 4) == [["paired"]]


def test_figures_drawn_in_worker_processes_are_the_same_files(report, tmp_path):
    only = ["subjective", "co_change", "calibration"]
    rep = analyze(report.data.root, tmp_path / "out", figures=only, workers=2)
    for key in ("subjective", "co_change", "calibration"):
        png = rep.files[f"figure_{key}"]
        for ext in ("pdf", "svg"):
            mine = png.with_suffix(f".{ext}").read_bytes()
            assert mine == (report.out / "figures" / f"{png.stem}.{ext}").read_bytes()


def test_a_figure_that_fails_in_a_worker_is_raised_by_the_analysis(report, tmp_path, monkeypatch):
    import study.analysis.report as module

    def broken(*_a, **_kw):
        raise RuntimeError("figure broke")

    monkeypatch.setattr(module, "figure_subjective", broken)
    with pytest.raises(RuntimeError, match="figure broke"):
        analyze(
            report.data.root, tmp_path / "out", figures=["subjective", "calibration"], workers=2
        )


def test_a_named_participant_whose_run_cannot_be_read_gets_no_fig7_or_fig8(report, tmp_path):
    import shutil

    root = tmp_path / "participants"
    shutil.copytree(report.data.root, root)
    runs = report.data.runs
    row = runs[(runs.participant == "P02") & runs.used & (runs.course == "course2")].iloc[0]
    (root / "P02" / "runs" / row.run_id / "samples.csv").write_bytes(b"\xff\xfe not csv\n")
    figures = ["turn", "trajectories"]
    rep = analyze(root, tmp_path / "out", trajectory_participant="P02", figures=figures)
    assert not any(k.startswith("figure_") for k in rep.files)
    md = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    assert md.split("### Fig. 8: example trajectories")[1].split("###")[0].strip() == (
        "Not drawn: no data for it."
    )


def test_fig3s_route_turns_at_the_corridor_corner_not_through_the_inner_wall() -> None:
    from sim.course import load_course
    from study.analysis.figures import _traversal_points

    for cid in ("course1", "course2"):
        course = load_course(cid)
        pts = _traversal_points(course)
        assert len(pts) == len(course.waypoints()) + 1  # one turn, one corner
        g5, g6 = course.gates[4].center, course.gates[5].center
        corner = pts[6]  # start, G1..G5, then the corner
        assert corner[0] == pytest.approx(g6[0]) and corner[1] == pytest.approx(g5[1])
