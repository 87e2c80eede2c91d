"""Withdrawals: recorded beside the ledger, never deleting data; the counterbalancing skips them."""

from __future__ import annotations

from pathlib import Path

import pytest

from study.records.participants import RecordError, ResultsRoot


def _register(root: ResultsRoot, *pids: str) -> list[str]:
    starts = []
    for pid in pids:
        p = root.register(pid, seed=1)
        starts.append(p.condition_order[0])
        p.close()
    return starts


def test_without_withdrawals_the_orders_alternate(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    starts = _register(root, "P01", "P02", "P03", "P04")
    assert starts[1] != starts[0] and starts[2] == starts[0] and starts[3] == starts[1]
    assert [e.assignment for e in root.ledger()] == [
        "random",
        "alternate",
        "alternate",
        "alternate",
    ]


def test_a_withdrawn_participants_order_goes_to_the_next_one(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    a, b, c = _register(root, "P01", "P02", "P03")  # a, b, a
    w = root.withdraw("P03", "felt motion sick in practice", "EX")
    assert w.participant == "P03" and w.reason == "felt motion sick in practice"
    (d,) = _register(root, "P04")
    assert d == c == a  # P04 takes the withdrawn P03's order, not the plain alternation
    assert root.ledger()[-1].assignment == "balance"
    (e,) = _register(root, "P05")
    assert e == b  # and the alternation goes on from there
    bal = root.balance()
    assert bal[a] == {"registered": 3, "withdrawn": 1, "staying": 2, "completed": 0}
    assert bal[b]["staying"] == 2
    # The data stay; reading is allowed, resuming is refused naming the withdrawal.
    assert (tmp_path / "P03" / "session.json").exists()
    assert root.open("P03", write=False).id == "P03"
    with pytest.raises(RecordError, match=r"P03 withdrew .*motion sick"):
        root.open("P03")
    listing = {row.pid: row for row in root.listing()}
    assert listing["P03"].withdrawal is not None and listing["P01"].withdrawal is None


def test_withdraw_refuses_unknown_twice_and_without_reason(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    _register(root, "P01")
    with pytest.raises(RecordError, match="not registered"):
        root.withdraw("P02", "left")
    with pytest.raises(RecordError, match="needs a reason"):
        root.withdraw("P01", "   ")
    root.withdraw("P01", "left, early")
    with pytest.raises(RecordError, match="withdrew already"):
        root.withdraw("P01", "again")
    assert root.withdrawals()["P01"].reason == "left, early"  # a comma survives the CSV
    # Every participant withdrew: the sequence goes on alternating from the last one.
    (s,) = _register(root, "P02")
    assert s != root.ledger()[0].starting_interface


def test_a_torn_withdrawal_row_is_ignored_and_a_bad_one_is_named(tmp_path: Path) -> None:
    root = ResultsRoot(tmp_path)
    _register(root, "P01", "P02")
    root.withdraw("P01", "left")
    with open(root.withdrawals_path, "a", encoding="utf-8") as f:
        f.write("P02,2026-")  # a writer killed mid-row
    assert set(root.withdrawals()) == {"P01"}
    root.withdraw("P02", "also left")  # the torn row is ended first
    assert set(root.withdrawals()) == {"P01", "P02"}
    root.withdrawals_path.write_text("who,when\n", encoding="utf-8")
    with pytest.raises(RecordError, match="unexpected header"):
        root.withdrawals()


def test_the_participants_command_withdraws_and_lists(tmp_path: Path, capsys) -> None:
    from app.cli import main

    root = ResultsRoot(tmp_path)
    _register(root, "P01", "P02", "P03")
    assert main(["participants", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "P03" in out and "next: consent" in out and "2 staying" in out
    code = main(["participants", "withdraw", "P03", "--reason", "no time", "--root", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "P03 withdrawn" in out and "(balance)" in out
    main(["participants", "--root", str(tmp_path)])
    assert "WITHDRAWN" in capsys.readouterr().out
    assert main(["participants", "withdraw", "P09", "--reason", "x", "--root", str(tmp_path)]) == 1
    assert "P09 is not registered" in capsys.readouterr().err
