"""Withdrawing a participant from the start screen: recorded, shown, not resumable, balanced."""

from __future__ import annotations

import pytest
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QInputDialog

from study.records.participants import ResultsRoot

pytestmark = pytest.mark.gui


def test_withdraw_from_the_start_screen(make_console, tmp_path, qtbot, monkeypatch) -> None:
    root = ResultsRoot(tmp_path / "root")
    for pid in ("P01", "P02", "P03"):
        root.register(pid, seed=3).close()
    window = make_console(tmp_path / "root")
    page = window.start_page
    page.refresh()
    page.select("P03")
    assert page.withdraw_button.isEnabled()
    page.experimenter_edit.setText("EX")
    monkeypatch.setattr(QInputDialog, "getText", lambda *a, **k: ("motion sickness", True))
    qtbot.mouseClick(page.withdraw_button, Qt.MouseButton.LeftButton)
    w = root.withdrawals()["P03"]
    assert w.reason == "motion sickness" and w.experimenter == "EX"
    page.select("P03")
    assert not page.resume_button.isEnabled() and not page.withdraw_button.isEnabled()
    row = next(r for r in range(page.table.rowCount()) if page.table.item(r, 0).text() == "P03")
    assert page.table.item(row, 4).text() == "withdrawn: motion sickness"
    assert "balancing" in page.assignment_label.text()
    assert page.assignment[0] == root.ledger()[2].starting_interface  # P03's order, again
    # A cancelled dialog records nothing; a second withdrawal is refused with a message.
    page.select("P01")
    monkeypatch.setattr(QInputDialog, "getText", lambda *a, **k: ("", False))
    qtbot.mouseClick(page.withdraw_button, Qt.MouseButton.LeftButton)
    assert set(root.withdrawals()) == {"P03"}
    assert not page.withdraw("P03", "again")
    assert "withdrew already" in page.table_error.text()
