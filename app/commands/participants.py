"""``swarm-study participants``: the results root's participants, withdrawals and balance.

* ``swarm-study participants [--root DIR]`` lists every participant of the ledger: order,
  progress, withdrawn or not, and the counterbalancing's state per starting interface;
* ``swarm-study participants withdraw P07 --reason "..." [--experimenter EX]`` records that P07
  withdrew (or was excluded). Nothing is deleted: the analysis leaves P07 out, the console
  refuses to resume it, and the next registration takes its order so the sequences stay
  balanced among the participants who stay.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("participants", help="list participants; record a withdrawal")
    p.add_argument("--root", type=Path, default=Path("participants"), help="results root")
    p.set_defaults(func=run_list)
    psub = p.add_subparsers(dest="participants_command", metavar="COMMAND")
    w = psub.add_parser("withdraw", help="record that a participant withdrew (data are kept)")
    w.add_argument("pid", help="participant id, e.g. P07")
    w.add_argument("--reason", required=True, help="why (stored with the withdrawal)")
    w.add_argument("--experimenter", default="", help="who records it (initials)")
    w.add_argument("--root", type=Path, default=argparse.SUPPRESS, help="results root")
    w.set_defaults(func=run_withdraw)


def run_list(args: argparse.Namespace) -> int:
    from study.records.participants import ResultsRoot

    root = ResultsRoot(args.root)
    rows = root.listing()
    if not rows:
        print(f"{root.root}: no participants registered")
        return 0
    for row in rows:
        order = " -> ".join(row.participant.condition_order) if row.participant else "?"
        if row.withdrawal is not None:
            state = f"WITHDRAWN {row.withdrawal.withdrawn_at}: {row.withdrawal.reason}"
        elif row.participant is None:
            state = f"cannot be opened: {row.problem}"
        elif row.participant.done:
            state = "complete"
        else:
            nxt = row.participant.next_step()
            state = f"next: {nxt.id if nxt else '-'}"
        print(f"{row.pid}  {order:<24} {state}")
    print(balance_text(root.balance()))
    return 0


def balance_text(balance: dict[str, dict[str, int]]) -> str:
    """One line per starting interface: who stays, completed, withdrew."""
    lines = ["balance (starting interface: staying / completed / withdrawn):"]
    for iface, c in balance.items():
        lines.append(
            f"  {iface} first: {c['staying']} staying, {c['completed']} completed, "
            f"{c['withdrawn']} withdrawn"
        )
    staying = [c["staying"] for c in balance.values()]
    if max(staying) - min(staying) > 1:
        lines.append("  unbalanced: register the next participants to even the sequences")
    return "\n".join(lines)


def run_withdraw(args: argparse.Namespace) -> int:
    from study.records.participants import ResultsRoot

    root = ResultsRoot(args.root)
    w = root.withdraw(args.pid, args.reason, args.experimenter)
    start, method, _seed = root.next_assignment(seed=0)
    print(f"{w.participant} withdrawn at {w.withdrawn_at}: {w.reason}")
    print(f"the next participant starts with {start} ({method})")
    return 0
