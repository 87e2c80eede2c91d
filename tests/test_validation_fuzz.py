"""Fuzz of every document loader: thousands of generated documents (valid ones with values
replaced by anything a TOML or JSON file can hold, at known and unknown keys), and each either
loads or ends in one of the project's named errors, never a traceback."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.document import parse_json, parse_toml
from core.errors import SwarmStudyError
from devices.body.calibration import Calibration
from study import labsettings
from study.analysis.stats import MEASURES
from study.records.questionnaire_texts import TEXTS_DIR, read_text_file
from study.synthetic import effects, power

# About 400 documents a loader (a few seconds each on a loaded 2-core machine; the file-backed
# ones fewer): some 2,000 documents in all.
FUZZ = settings(
    max_examples=400,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,  # the same documents every run: a failure reproduces
)

LEAVES = (
    st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.sampled_from(["", "auto", "+z", "-x", "course1", "nosuch", "Y", "{low}", "P01"])
    | st.dates()
    | st.datetimes()
    | st.times()
)
VALUES = st.recursive(
    LEAVES,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=12,
)
JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=12,
)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every key path of a nested document (tables and list entries)."""
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    """``doc`` with ``value`` at ``path`` (a table on the way replaced as needed)."""
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(doc, list) and isinstance(head, int) and head < len(doc):
        doc = list(doc)
        doc[head] = _set(doc[head], rest, value)
        return doc
    doc = dict(doc) if isinstance(doc, dict) else {}
    doc[str(head)] = _set(doc.get(str(head)), rest, value)
    return doc


def mutations(base: Any, values: st.SearchStrategy[Any] = VALUES) -> st.SearchStrategy[Any]:
    """``base`` with up to three values replaced, at its own key paths or new ones."""
    paths = _paths(base)
    path = st.sampled_from(paths) | st.lists(st.text(max_size=5), min_size=1, max_size=3).map(tuple)
    edits = st.lists(st.tuples(path, values), max_size=3)
    return edits.map(lambda es: _apply(base, es))


def _apply(base: Any, edits: list[tuple[tuple[Any, ...], Any]]) -> Any:
    doc = base
    for path, value in edits:
        doc = _set(doc, path, value)
    return doc


LAB = labsettings.LabSettings().to_dict()


@FUZZ
@given(mutations(LAB))
def test_fuzz_lab_settings(doc: Any) -> None:
    try:
        got = labsettings.settings_from_dict(doc)
    except SwarmStudyError:
        return
    # What loads is what it says: written out and read again, the same settings.
    assert labsettings.settings_from_dict(got.to_dict()) == got


EFFECTS = {"base": "paper", "name": "x", **{k: v for k, v in effects.paper().to_dict().items()
                                             if k != "name"}}  # fmt: skip


@FUZZ
@given(mutations(EFFECTS))
def test_fuzz_effects(doc: Any) -> None:
    with contextlib.suppress(SwarmStudyError):
        effects.from_dict(doc, "fx.toml")


TEXTS = {
    short: parse_toml((TEXTS_DIR / f"{short}_en_v1.toml").read_bytes())
    for short in ("tlx", "sus", "final", "demographics")
}


FILE_FUZZ = settings(FUZZ, max_examples=250)


@FILE_FUZZ
@given(st.sampled_from(sorted(TEXTS)).flatmap(lambda s: st.tuples(st.just(s), mutations(TEXTS[s]))))
def test_fuzz_questionnaire_texts(tmp_path_factory: Any, case: tuple[str, Any]) -> None:
    short, doc = case
    try:
        raw = tomli_w.dumps(doc).encode()
    except (TypeError, ValueError):  # not a document TOML can hold (a list of mixed tables)
        return
    path = Path(tmp_path_factory.getbasetemp()) / f"{short}_en_v1.toml"
    path.write_bytes(raw)
    with contextlib.suppress(SwarmStudyError):
        read_text_file(path)


def _calibration() -> dict[str, Any]:
    from devices.twins.simulated import synthetic_calibration, synthetic_ranges

    return synthetic_calibration(synthetic_ranges(3), seed=3).to_dict()


CALIBRATION = json.loads(json.dumps(_calibration()))


@FUZZ
@given(mutations(CALIBRATION, JSON_VALUES))
def test_fuzz_calibration_json(doc: Any) -> None:
    with contextlib.suppress(SwarmStudyError):
        Calibration.from_dict(doc).validate()


def _manifest() -> dict[str, Any]:
    return {
        "format": power.POOL_FORMAT,
        "kind": "swarm-study power pool",
        "synthetic": True,
        "settings": {"size": 2, "seed": 0},
        "version": "0.1.0",
        "software": {"version": "0.1.0"},
        "created": "2026-01-01T00:00:00+00:00",
        "participants": 2,
        "rows": 4,
        "csv": "pool.csv",
        "csv_sha256": "",
        "build_s": 1.0,
        "runs": 4,
        "run_outcomes": {"finished": 4},
        "problems": [],
    }


def _pool_csv() -> bytes:
    head = ["participant", "interface", *(o.key for o in MEASURES)]
    rows = [",".join(head)]
    for i in range(2):
        for iface in ("transmitter", "body"):
            rows.append(
                ",".join([f"P{i}", iface, *(str(float(i + k)) for k in range(len(MEASURES)))])
            )
    return ("\n".join(rows) + "\n").encode()


@FILE_FUZZ
@given(mutations(_manifest(), JSON_VALUES), st.binary(max_size=40), st.integers(0, 3))
def test_fuzz_power_pool(tmp_path_factory: Any, doc: Any, noise: bytes, where: int) -> None:
    import hashlib

    folder = Path(tmp_path_factory.getbasetemp()) / "pool"
    folder.mkdir(exist_ok=True)
    csv = _pool_csv()
    if where:  # bytes spliced into the table, the manifest's sha256 kept matching
        cut = len(csv) * where // 4
        csv = csv[:cut] + noise + csv[cut:]
    (folder / "pool.csv").write_bytes(csv)
    if isinstance(doc, dict) and doc.get("csv_sha256") == "":
        doc = {**doc, "csv_sha256": hashlib.sha256(csv).hexdigest()}
    (folder / "manifest.json").write_text(json.dumps(doc), encoding="utf-8")
    with contextlib.suppress(SwarmStudyError):
        power.load_pool(folder)


@FUZZ
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_fuzz_document_bytes(raw: bytes) -> None:
    for parse in (parse_toml, parse_json):
        with contextlib.suppress(SwarmStudyError):
            parse(raw)


def _answers() -> dict[str, dict[str, Any]]:
    from study.records.questionnaires import (
        TLX_KEYS,
        TLX_PAIRS,
        FinalResponse,
        SUSResponse,
        TLXResponse,
    )

    tlx = TLXResponse(dict.fromkeys(TLX_KEYS, 50), list(TLX_PAIRS), [a for a, _ in TLX_PAIRS])
    return {
        "tlx": tlx.to_record(),
        "sus": SUSResponse([3] * 10).to_record(),
        "final": FinalResponse("body", "neutral", "fine").to_record(),
    }


ANSWERS = json.loads(json.dumps(_answers()))


@FUZZ
@given(
    st.sampled_from(sorted(ANSWERS)).flatmap(
        lambda k: st.tuples(st.just(k), mutations(ANSWERS[k], JSON_VALUES))
    )
)
def test_fuzz_questionnaire_records(case: tuple[str, Any]) -> None:
    from study.records.questionnaires import FinalResponse, SUSResponse, TLXResponse

    kind, doc = case
    reader = {"tlx": TLXResponse, "sus": SUSResponse, "final": FinalResponse}[kind]
    with contextlib.suppress(SwarmStudyError):
        reader.from_record(doc)


META = {"schema": 1, "outcome": "finished", "interface": "body", "run_id": "r1", "n_agents": 15,
        "recorded": True, "synthetic": True, "summary": {"duration_s": 1.0}, "quality": {}}  # fmt: skip


@FILE_FUZZ
@given(mutations(META, JSON_VALUES))
def test_fuzz_run_meta(tmp_path_factory: Any, doc: Any) -> None:
    from sim.logger import read_meta

    run = Path(tmp_path_factory.getbasetemp()) / "run"
    run.mkdir(exist_ok=True)
    (run / "meta.json").write_text(json.dumps(doc), encoding="utf-8")
    with contextlib.suppress(SwarmStudyError):
        read_meta(run)


def test_the_fuzz_documents_reach_the_checks() -> None:
    """The generated documents are not all refused at the first key: the strategies can make
    a document that loads, and ones refused deep inside (a guard against a fuzz that tests
    nothing)."""
    assert labsettings.settings_from_dict(LAB).to_dict() == LAB
    assert effects.from_dict(EFFECTS).to_dict()["body"] == EFFECTS["body"]
    assert Calibration.from_dict(CALIBRATION).complete
    from study.records.questionnaires import FinalResponse, SUSResponse, TLXResponse

    assert TLXResponse.from_record(ANSWERS["tlx"]).score().weighted == 50.0
    assert SUSResponse.from_record(ANSWERS["sus"]).score() == 50.0
    assert FinalResponse.from_record(ANSWERS["final"]).preference == "body"
