"""Questionnaire texts as versioned files: the shipped English, a lab's translation, a bad file
named by key, and every stored answer naming the text it was given with."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from core.errors import ConfigError
from study.records import questionnaire_texts as qt
from study.records.questionnaires import (
    SUS_ITEMS,
    TLX_SUBSCALES,
    FinalResponse,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)


def test_the_shipped_english_texts_are_the_module_constants() -> None:
    en = qt.load_texts("en")
    assert en.tlx.subscales == TLX_SUBSCALES and en.sus.items == SUS_ITEMS
    assert [s.key for s in en.tlx.subscales] == list(qt.TLX_KEYS)
    raw = (qt.TEXTS_DIR / "tlx_en_v1.toml").read_bytes()
    assert en.tlx.ref.sha256 == hashlib.sha256(raw).hexdigest()
    assert en.refs()["sus"]["name"] == "sus_en_v1"


def _translation(tmp_path: Path, lang: str = "de") -> Path:
    folder = tmp_path / "texts"
    folder.mkdir()
    for short in ("tlx", "sus", "final", "demographics"):
        text = (qt.TEXTS_DIR / f"{short}_en_v1.toml").read_text(encoding="utf-8")
        text = text.replace('language = "en"', f'language = "{lang}"')
        (folder / f"{short}_{lang}_v1.toml").write_text(text, encoding="utf-8")
    return folder


def test_a_labs_translation_loads_without_code_and_a_newer_version_wins(tmp_path: Path) -> None:
    folder = _translation(tmp_path)
    sus = (folder / "sus_de_v1.toml").read_text(encoding="utf-8")
    sus2 = sus.replace("I thought the system was easy to use.", "Ich fand das System einfach.")
    (folder / "sus_de_v2.toml").write_text(sus2, encoding="utf-8")
    de = qt.load_texts("de", folder)
    assert de.sus.ref.name == "sus_de_v2" and de.sus.items[2] == "Ich fand das System einfach."
    assert de.tlx.ref.language == "de" and de.tlx.ref.name == "tlx_de_v1"
    with pytest.raises(ConfigError, match=r"no tlx_fr_v<N>\.toml"):
        qt.load_texts("fr", folder)


@pytest.mark.parametrize(
    ("short", "old", "new", "field"),
    [
        ("tlx", 'key = "physical"', 'key = "bodily"', "subscales[1].key"),
        ("tlx", 'low_anchor = "Good"', 'low_anchor = ""', "subscales[3].low_anchor"),
        ("tlx", 'pair_instruction = "Choose one of each pair."\n', "", "pair_instruction"),
        ("sus", '  "I felt very confident using the system.",\n', "", "items"),
        ("sus", "instruction = ", "colour = 'x'\ninstruction = ", "colour"),
        ("final", 'neutral = "Neutral / no difference"', "", "options.neutral"),
        (
            "demographics",
            'labels = ["Right", "Left", "Ambidextrous"]',
            'labels = ["R"]',
            "items[1].labels",
        ),
        ("tlx", 'language = "de"', 'language = "fr"', "language"),
    ],
)
def test_a_bad_text_file_is_named_by_file_and_key(tmp_path, short, old, new, field) -> None:
    folder = _translation(tmp_path)
    path = folder / f"{short}_de_v1.toml"
    text = path.read_text(encoding="utf-8")
    assert old in text
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        qt.read_text_file(path)
    assert err.value.field == f"{short}_de_v1.toml: {field}", str(err.value)


def test_every_answer_records_its_text(tmp_path: Path) -> None:
    import numpy as np

    pairs = tlx_pair_order(np.random.default_rng(0))
    de = qt.load_texts("de", _translation(tmp_path))
    tlx = TLXResponse(
        {k: 50 for k in qt.TLX_KEYS}, pairs, [p[0] for p in pairs], text=de.tlx.ref.as_dict()
    )
    rec = tlx.to_record()
    assert rec["text"] == de.tlx.ref.as_dict() and rec["text"]["language"] == "de"
    assert TLXResponse.from_record(rec).text == de.tlx.ref.as_dict()
    # Without a text given, the record names the shipped English one.
    sus = SUSResponse([3] * 10).to_record()
    assert sus["text"]["name"] == "sus_en_v1" and len(sus["text"]["sha256"]) == 64
    old = FinalResponse("body", "neutral").to_record()
    del old["text"]  # a record from before the texts were files
    assert FinalResponse.from_record(old).text is None
