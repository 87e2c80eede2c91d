"""The analysis names who is left out (withdrawals), the orders' balance, and a lab settings file
that changed between participants, with the keys that differ."""

from __future__ import annotations

from pathlib import Path

from study.analysis.report import collect
from study.labsettings import load
from study.records.participants import ResultsRoot
from study.records.sample import balance_lines, settings_changes


def _lab(tmp_path: Path, name: str, text: str):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return load(p)


def test_withdrawals_balance_and_changed_settings_are_reported(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path / "root")
    a = _lab(tmp_path, "a.toml", "[body_mapping]\ndeadzone_torso_deg = 5.0\n")
    b = _lab(tmp_path, "b.toml", "[body_mapping]\ndeadzone_torso_deg = 6.0\n")
    for pid, lab in (("P01", a), ("P02", a), ("P03", b), ("P04", b)):
        root.register(pid, seed=2, config={"lab_settings": lab.provenance()}).close()
    root.withdraw("P04", "unwell")
    data = collect(root.root)
    assert any(n.startswith("P04 withdrew") and "unwell" in n for n in data.notes)
    assert list(data.sessions["participant"]) == ["P01", "P02", "P03"]
    balance = next(n for n in data.notes if n.startswith("Condition orders"))
    assert "1 withdrawn participant(s) left out" in balance
    changed = [m for m in data.problems if "lab settings changed" in m]
    assert changed and "P01, P02" in changed[0] and "P03" in changed[0]
    assert any("body_mapping.deadzone_torso_deg 5.0 -> 6.0" in m for m in data.problems)


def test_one_settings_file_for_everyone_is_no_problem(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path / "root")
    a = _lab(tmp_path, "a.toml", "")
    ps = [
        root.register(pid, seed=2, config={"lab_settings": a.provenance()}) for pid in ("P1", "P2")
    ]
    assert settings_changes(ps) == []
    lines = balance_lines(ps)
    assert lines == [
        "Condition orders: body first: 1 (0 complete); transmitter first: 1 (0 complete)"
    ]
    for p in ps:
        p.close()


def test_unbalanced_orders_are_named(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path / "root")
    ps = [root.register(pid, seed=2) for pid in ("P1", "P2", "P3", "P4")]
    root.withdraw("P2", "left")
    root.withdraw("P4", "left")
    staying = [p for p in ps if p.id in ("P1", "P3")]
    assert "unbalanced" in balance_lines(staying, withdrawn=2)[-1]
    for p in ps:
        p.close()
