"""The benchmark harness's logic with made-up figures: verdicts, JSON, exit codes, baselines.

Nothing here times anything (timings belong to ``make bench``, never to a test).
"""

from __future__ import annotations

import json
import math
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # benchmarks/ is a folder of the repository, not an installed package
    sys.path.insert(0, str(ROOT))

from benchmarks import __main__ as bench_main  # noqa: E402
from benchmarks.results import (  # noqa: E402
    Comparison,
    Figure,
    baseline_of,
    compare,
    failures,
    read_figures,
    write_results,
)

FAST = Figure("x.rtf", 250.0, "x", 200.0, "higher")
SLOW = Figure("x.wall_s", 1.5, "s", 1.0, "lower")
INFO = Figure("x.tick_us", 43.0, "us")
RUN_BENCHES = bench_main.run_benches


def test_a_figure_knows_its_ratio_and_verdict() -> None:
    assert (FAST.ratio, FAST.passes) == (1.25, True)
    assert (SLOW.ratio, SLOW.passes) == (1.5, False)
    assert (INFO.ratio, INFO.passes) == (None, None)
    assert Figure("at.bar", 1.0, "s", 1.0, "lower").passes is True
    nan = Figure("x.nan", math.nan, "s", 1.0, "lower")
    assert (nan.ratio, nan.passes) == (None, False)
    assert failures([FAST, SLOW, INFO]) == [SLOW]


def test_results_json_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "r.json"
    write_results(path, [FAST, SLOW, INFO], info={"host": "test"})
    doc = json.loads(path.read_text())
    assert doc["passes"] is False
    assert doc["machine"] == {"host": "test"}
    by_name = {f["name"]: f for f in doc["figures"]}
    assert by_name["x.wall_s"] == {
        "name": "x.wall_s",
        "value": 1.5,
        "unit": "s",
        "bar": 1.0,
        "better": "lower",
        "ratio": 1.5,
        "passes": False,
    }
    assert read_figures(path) == [FAST, SLOW, INFO]


def _baseline(**ratios: tuple[float, str]) -> dict[str, object]:
    return {"ratios": {k: {"ratio": r, "better": b} for k, (r, b) in ratios.items()}}


@pytest.mark.parametrize(
    ("now", "base", "better", "status"),
    [
        (1.00, 1.00, "higher", "ok"),
        (0.75, 1.00, "higher", "ok"),  # 25 % worse: inside 30 %
        (0.69, 1.00, "higher", "WORSE"),
        (2.00, 1.00, "higher", "ok"),  # better is never a failure
        (1.25, 1.00, "lower", "ok"),
        (1.31, 1.00, "lower", "WORSE"),
        (0.50, 1.00, "lower", "ok"),
    ],
)
def test_a_ratio_worse_than_the_baseline_by_more_than_the_tolerance_fails(
    now: float, base: float, better: str, status: str
) -> None:
    c = Comparison("f", now, base, better, 0.3)  # type: ignore[arg-type]
    assert c.status == status
    assert c.regressed is (status == "WORSE")


def test_compare_skips_figures_without_a_bar_and_flags_new_and_missing() -> None:
    base = _baseline(**{"x.rtf": (1.0, "higher"), "gone": (1.0, "higher")})
    got = {c.name: c.status for c in compare([FAST, SLOW, INFO], base, 0.3)}
    assert got == {"x.rtf": "ok", "x.wall_s": "new"}
    got = {c.name: c.status for c in compare([FAST], base, 0.3, only_measured=False)}
    assert got == {"x.rtf": "ok", "gone": "missing"}


def test_baseline_of_keeps_ratios_of_figures_with_a_bar() -> None:
    doc = baseline_of([FAST, SLOW, INFO], info={"host": "test"})
    assert doc["ratios"] == {
        "x.rtf": {"ratio": 1.25, "better": "higher"},
        "x.wall_s": {"ratio": 1.5, "better": "lower"},
    }


def _fake_benches(monkeypatch: pytest.MonkeyPatch, figures: dict[str, list[Figure]]) -> None:
    """Make ``python -m benchmarks`` run fake modules that return ``figures`` (or raise)."""

    def load(name: str) -> types.SimpleNamespace:
        short = name.split(".")[-1]

        def main() -> list[Figure]:
            if short == "bench_broken":
                raise RuntimeError("no GPU here")
            return figures[short]

        return types.SimpleNamespace(main=main)

    monkeypatch.setattr(bench_main, "BENCHES", [*figures, "bench_broken"])
    monkeypatch.setattr(bench_main, "run_benches", lambda names: RUN_BENCHES(names, load))


def test_exit_code_is_0_when_every_figure_meets_its_bar(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _fake_benches(monkeypatch, {"bench_a": [FAST, INFO]})
    out = tmp_path / "r.json"
    assert bench_main.main(["bench_a", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["passes"] is True
    assert "bench: ok" in capsys.readouterr().out


def test_exit_code_is_1_when_a_figure_misses_or_a_benchmark_breaks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _fake_benches(monkeypatch, {"bench_a": [FAST], "bench_b": [SLOW]})
    out = tmp_path / "r.json"
    assert bench_main.main(["bench_a", "bench_b", "--out", str(out)]) == 1
    assert "x.wall_s" in capsys.readouterr().out
    assert bench_main.main(["bench_a", "bench_broken", "--out", str(out)]) == 1
    doc = json.loads(out.read_text())
    assert doc["errors"] == [{"bench": "bench_broken", "error": "RuntimeError: no GPU here"}]
    assert doc["passes"] is False


def test_baseline_written_then_checked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out, base = tmp_path / "r.json", tmp_path / "baseline.json"
    _fake_benches(monkeypatch, {"bench_a": [FAST]})
    assert bench_main.main(["bench_a", "--out", str(out), "--write-baseline", str(base)]) == 0
    assert json.loads(base.read_text())["ratios"] == {"x.rtf": {"ratio": 1.25, "better": "higher"}}

    # the same figure, 20 % lower: inside the default 30 %, but not inside 10 %
    slower = Figure("x.rtf", 200.0, "x", 200.0, "higher")
    _fake_benches(monkeypatch, {"bench_a": [slower]})
    argv = ["bench_a", "--out", str(out), "--baseline", str(base)]
    assert bench_main.main(argv) == 0
    assert bench_main.main([*argv, "--tolerance", "0.1"]) == 1
    printed = capsys.readouterr().out
    assert "WORSE" in printed and "-20.0%" in printed

    # --compare checks an earlier run's results without running anything
    assert bench_main.main(["--compare", str(out), "--baseline", str(base)]) == 0
    argv = ["--compare", str(out), "--baseline", str(base), "--tolerance", "0.1"]
    assert bench_main.main(argv) == 1


def test_writing_a_baseline_for_some_benchmarks_keeps_the_others(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = tmp_path / "baseline.json"
    base.write_text(json.dumps(_baseline(**{"other.fig": (2.0, "lower")})))
    _fake_benches(monkeypatch, {"bench_a": [FAST]})
    out = str(tmp_path / "r.json")
    assert bench_main.main(["bench_a", "--out", out, "--write-baseline", str(base)]) == 0
    assert set(json.loads(base.read_text())["ratios"]) == {"other.fig", "x.rtf"}


def test_unknown_benchmark_names_are_refused() -> None:
    with pytest.raises(SystemExit) as exc:
        bench_main.main(["bench_nope"])
    assert exc.value.code == 2


def test_a_baseline_entry_may_allow_more_than_the_default_tolerance() -> None:
    noisy = Figure("x.jitter_ms", 0.4, "ms", 1.0, "lower")  # four times the baseline's 0.1
    base = {"ratios": {"x.jitter_ms": {"ratio": 0.1, "better": "lower", "tolerance": 10.0}}}
    (c,) = compare([noisy], base, 0.3)
    assert (c.tolerance, c.status) == (10.0, "ok")
    (c,) = compare([noisy], {"ratios": {"x.jitter_ms": {"ratio": 0.1, "better": "lower"}}}, 0.3)
    assert c.status == "WORSE"


def test_rewriting_a_baseline_keeps_its_tolerances_and_notes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = tmp_path / "baseline.json"
    entry = {"ratio": 1.0, "better": "higher", "tolerance": 0.5}
    base.write_text(json.dumps({"notes": "why", "ratios": {"x.rtf": entry}}))
    _fake_benches(monkeypatch, {"bench_a": [FAST]})
    out = str(tmp_path / "r.json")
    assert bench_main.main(["bench_a", "--out", out, "--write-baseline", str(base)]) == 0
    doc = json.loads(base.read_text())
    assert doc["notes"] == "why"
    assert doc["ratios"]["x.rtf"] == {"ratio": 1.25, "better": "higher", "tolerance": 0.5}
