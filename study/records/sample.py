"""Who is in the analysis, and under which settings: withdrawals, counterbalancing, lab settings.

The analysis reports, before any result, what a reviewer asks first: which participants were
left out and why (a withdrawal is recorded, never deleted: :meth:`ResultsRoot.withdraw`), whether
the two condition orders are balanced among the participants analysed, and whether every
participant ran under the same lab settings (``session.json``'s ``config.lab_settings``: the
file's sha256 and its resolved values). A settings file that changed between participants is
named with the keys that differ, because a changed gain or deadzone mid-study is a confound.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from core.kinds import INTERFACES
from study.records.participants import Participant, Withdrawal


def withdrawal_note(w: Withdrawal) -> str:
    return f"{w.participant} withdrew ({w.withdrawn_at}: {w.reason}); left out of the analysis"


def balance_lines(participants: Iterable[Participant], withdrawn: int = 0) -> list[str]:
    """The condition orders among the participants analysed (complete and in progress)."""
    counts = {i: [0, 0] for i in INTERFACES}  # [analysed, complete]
    for p in participants:
        c = counts[p.condition_order[0]]
        c[0] += 1
        c[1] += int(p.done)
    parts = [f"{iface} first: {n} ({done} complete)" for iface, (n, done) in counts.items()]
    line = "Condition orders: " + "; ".join(parts)
    if withdrawn:
        line += f"; {withdrawn} withdrawn participant(s) left out"
    lines = [line]
    analysed = [n for n, _ in counts.values()]
    if max(analysed) - min(analysed) > 1:
        lines.append(
            "The condition orders are unbalanced among the participants analysed "
            f"({' vs '.join(str(n) for n in analysed)})."
        )
    return lines


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= _flatten(v, f"{key}.")
        else:
            out[key] = v
    return out


def settings_changes(participants: Iterable[Participant], max_keys: int = 8) -> list[str]:
    """One problem line when the participants ran under different lab settings (none when all
    ran under the same file contents, or none recorded any)."""
    groups: dict[str, list[str]] = {}
    resolved: dict[str, dict[str, Any]] = {}
    files: dict[str, str] = {}
    unrecorded: list[str] = []
    for p in participants:
        lab = p.manifest.lab_settings()
        if lab is None:
            unrecorded.append(p.id)
            continue
        sha = lab.sha256 or "code defaults"
        groups.setdefault(sha, []).append(p.id)
        resolved.setdefault(sha, _flatten(lab.resolved))
        files.setdefault(sha, lab.file or "no file")
    lines = []
    if len(groups) > 1:
        shas = list(groups)
        first = resolved[shas[0]]
        parts = [f"{sha[:12]} ({files[sha]}: {', '.join(groups[sha])})" for sha in shas]
        lines.append("The lab settings changed between participants: " + "; ".join(parts) + ".")
        for sha in shas[1:]:
            other = resolved[sha]
            keys = sorted(k for k in set(first) | set(other) if first.get(k) != other.get(k))
            if not keys:
                detail = "the same values (only the file's bytes differ)"
            else:
                shown = [f"{k} {first.get(k)!r} -> {other.get(k)!r}" for k in keys[:max_keys]]
                more = f" and {len(keys) - max_keys} more" if len(keys) > max_keys else ""
                detail = ", ".join(shown) + more
            lines.append(f"Settings {shas[0][:12]} -> {sha[:12]}: {detail}.")
    if unrecorded and groups:
        lines.append(
            f"{', '.join(unrecorded)} recorded no lab settings (registered before settings "
            "files, or by another tool); their settings cannot be compared."
        )
    return lines
