"""Write the schema-1 results root of this folder (see README.md): ``python make_v1.py OUT``.

It was run with the code of commit 8d3781e (the schema-1 writer); run today it writes the
current schema. Kept to say exactly how the committed files were made."""

import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from test_study_records import _fly, _tlx, drive

from study.analysis.report import redone_steps, run_verdicts
from study.records.participants import SESSION_NAME, ResultsRoot


def _left_running(p):
    slot = p.begin_run()  # the logger never closed: meta.json stays "running"
    slot.path.mkdir(parents=True, exist_ok=True)
    (slot.path / "meta.json").write_text(json.dumps({**slot.meta, "outcome": "running"}))
    return slot


def _flown(p, outcome):
    slot = p.begin_run()
    _fly(slot, outcome=outcome)
    return slot


def main(out: Path, *, expected: bool = True) -> None:
    if out.exists():
        shutil.rmtree(out)
    root = ResultsRoot(out)
    lab = {"file": "lab.toml", "sha256": "ab" * 32, "resolved": {"sim": {"dt": 0.01}}}
    config = {"lab_settings": lab, "consent_version": "v1"}
    p = root.register("P01", seed=0, synthetic=True, experimenter="E1", config=config)
    first, second = p.condition_order
    p.submit_consent("I agree.", "v1", "E1", False)  # declined
    p.submit_consent("I agree.", "v1", "E1", True)
    drive(p, until=f"{first}.run1")
    assert not p.finish_run(_flown(p, "all_crashed").run_id)  # invalid
    slot = _flown(p, "timeout")
    assert not p.finish_run(slot.run_id)
    p.keep_run(slot.run_id, "course blocked by a bug; counted as flown")  # kept as recorded
    _flown(p, "finished")
    p.close()  # a crash before the session update
    p = root.resume("P01")  # credits the finished run (recovered)
    p.submit_tlx(_tlx())
    p.redo_step(f"{first}.tlx", "participant rated the wrong scale")  # a redone file
    p.submit_tlx(_tlx(1))
    drive(p, until=f"{second}.free_practice")
    _left_running(p)
    p.close()
    p = root.resume("P01")  # interrupted
    drive(p, until=f"{second}.run2")
    p.redo_step(f"{second}.run1", "the participant was not ready")  # a redone run
    assert not p.finish_run(_flown(p, "aborted").run_id)
    drive(p)
    p.close()

    p2 = root.register("P02", seed=1, synthetic=True)  # session.json lost, rebuilt from disk
    drive(p2, until=f"{p2.condition_order[0]}.run1")
    assert not p2.finish_run(_flown(p2, "all_crashed").run_id)
    _left_running(p2)
    p2.close()
    (out / "P02" / SESSION_NAME).unlink()
    root.open("P02").close()

    root.register("P03", seed=2, synthetic=True).close()  # recreated from the ledger row
    (out / "P03" / SESSION_NAME).unlink()
    root.open("P03").close()
    if expected:
        _write_expected(root, out.parent / "expected.json")


def _write_expected(root: ResultsRoot, path: Path) -> None:
    """What the schema-1 code read from each participant (schema 1's dict API: this part runs
    with that code only)."""
    expected = {}
    for pid in ("P01", "P02", "P03"):
        q = root.open(pid, write=False)
        attempts = q.session["attempts"]
        expected[pid] = {
            "completed_steps": q.completed_steps,
            "next_step": getattr(q.next_step(), "id", None),
            "run_verdicts": run_verdicts(q),
            "redone_steps": redone_steps(q),
            "failed_attempts": {
                st.id: sum(
                    a.get("step") == st.id and a.get("outcome") not in (None, "started", "redo")
                    for a in attempts
                )
                for st in q.protocol.steps
            },
            "redos": {
                st.id: sum(a.get("step") == st.id and a.get("outcome") == "redo" for a in attempts)
                for st in q.protocol.steps
            },
        }
    path.write_text(json.dumps(expected, indent=1, sort_keys=True))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
