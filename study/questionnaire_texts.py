"""Questionnaire texts as versioned files: ``study/questionnaire_texts/<short>_<lang>_v<N>.toml``.

The instruments' structure is code (which subscales, how many items, which answers exist and how
they are scored: :mod:`study.questionnaires`); their wording is data, so that a lab can add its
validated translation, or a corrected wording, as a new file without touching code, the way it
adds a consent text. ``short`` is ``tlx``, ``sus``, ``final`` or ``demographics``; the highest
``N`` of a language is used. Every stored answer records the text it was given with
(:attr:`TextRef.as_dict`: file name, language and the sha256 of the file's bytes), so a later
change of wording never makes an earlier answer ambiguous.

A file is checked against the structure when it is loaded: every subscale, item and option must
be there, in the code's order, and nothing else; a problem is a :class:`~core.errors.ConfigError`
naming the file and the key (``tlx_de_v1.toml: subscales[3].key``).
"""

from __future__ import annotations

import functools
import hashlib
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.errors import ConfigError
from core.resources import shipped_dir

TEXTS_DIR = shipped_dir("study", "questionnaire_texts")
DEFAULT_LANGUAGE = "en"
SHORT_NAMES = {"nasa_tlx": "tlx", "sus": "sus", "final": "final", "demographics": "demographics"}
_NAME_RE = re.compile(r"(tlx|sus|final|demographics)_([a-z]{2,3}(?:-[A-Za-z0-9]+)?)_v(\d+)")

# The structure the texts must fit (the stored values and the scoring depend on it).
TLX_KEYS: tuple[str, ...] = (
    "mental",
    "physical",
    "temporal",
    "performance",
    "effort",
    "frustration",
)
SUS_ITEM_COUNT = 10
FINAL_QUESTION_KEYS: tuple[str, ...] = ("preference", "more_sickness", "comments")
FINAL_OPTIONS: tuple[str, ...] = ("body", "transmitter", "neutral")
DEMOGRAPHIC_OPTIONS: dict[str, tuple[str, ...]] = {
    "gender": ("woman", "man", "non-binary", "prefer not to say"),
    "handedness": ("right", "left", "ambidextrous"),
    "vr_experience": ("none", "occasional", "regular"),
    "drone_experience": ("none", "occasional", "regular"),
    "gaming_experience": ("none", "occasional", "regular"),
}


@dataclass(frozen=True)
class TextRef:
    """Which text file an answer was given with."""

    name: str  # the file's stem, e.g. tlx_en_v1
    instrument: str
    language: str
    sha256: str

    def as_dict(self) -> dict[str, str]:
        return {
            "name": self.name,
            "instrument": self.instrument,
            "language": self.language,
            "sha256": self.sha256,
        }


@dataclass(frozen=True)
class Subscale:
    key: str
    title: str
    question: str
    description: str
    low_anchor: str
    high_anchor: str


@dataclass(frozen=True)
class ChoiceItem:
    key: str
    question: str
    options: tuple[str, ...]  # the stored values
    labels: tuple[str, ...] = ()  # what the participant reads, one per option

    def label(self, option: str) -> str:
        labels = self.labels or self.options
        return labels[self.options.index(option)]


@dataclass(frozen=True)
class TlxText:
    ref: TextRef
    subscales: tuple[Subscale, ...]
    pair_prompt: str
    pair_instruction: str


@dataclass(frozen=True)
class SusText:
    ref: TextRef
    items: tuple[str, ...]
    anchors: tuple[str, str]
    instruction: str  # with {low} and {high}


@dataclass(frozen=True)
class FinalText:
    ref: TextRef
    questions: dict[str, str]
    options: dict[str, str]


@dataclass(frozen=True)
class DemographicsText:
    ref: TextRef
    age: str
    choices: tuple[ChoiceItem, ...]


@dataclass(frozen=True)
class QuestionnaireTexts:
    """The four instruments' texts of one language."""

    language: str
    tlx: TlxText
    sus: SusText
    final: FinalText
    demographics: DemographicsText

    def refs(self) -> dict[str, dict[str, str]]:
        return {
            t.ref.instrument: t.ref.as_dict()
            for t in (self.tlx, self.sus, self.final, self.demographics)
        }


# ---- reading and checking one file ---------------------------------------------------------
class _File:
    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            raw = path.read_bytes()
            self.data = tomllib.loads(raw.decode("utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(path.name, f"{path} not found") from exc
        except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(path.name, f"is not valid UTF-8 TOML ({exc})") from exc
        self.sha256 = hashlib.sha256(raw).hexdigest()

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.path.name}: {key}", message)

    def text(self, table: dict[str, Any], key: str, where: str = "") -> str:
        value = table.get(key)
        if not isinstance(value, str) or not value.strip():
            raise self.fail(f"{where}{key}", "missing text")
        return value

    def only(self, table: dict[str, Any], keys: set[str], where: str = "") -> None:
        extra = sorted(set(table) - keys)
        if extra:
            raise self.fail(f"{where}{extra[0]}", "unknown key")

    def ref(self, instrument: str, language: str) -> TextRef:
        if self.data.get("instrument") != instrument:
            raise self.fail(
                "instrument", f"must be {instrument!r}, got {self.data.get('instrument')!r}"
            )
        if self.data.get("language") != language:
            raise self.fail(
                "language",
                f"must be {language!r} (the file name's), got {self.data.get('language')!r}",
            )
        return TextRef(self.path.stem, instrument, language, self.sha256)

    def list_of(self, key: str, n: int) -> list[Any]:
        value = self.data.get(key)
        if not isinstance(value, list) or len(value) != n:
            got = len(value) if isinstance(value, list) else type(value).__name__
            raise self.fail(key, f"expected {n} entries, got {got}")
        return value


_HEAD = {"instrument", "language", "source"}


def _tlx(f: _File, language: str) -> TlxText:
    ref = f.ref("nasa_tlx", language)
    f.only(f.data, _HEAD | {"pair_prompt", "pair_instruction", "subscales"})
    subscales = []
    for i, s in enumerate(f.list_of("subscales", len(TLX_KEYS))):
        where = f"subscales[{i}]."
        if not isinstance(s, dict):
            raise f.fail(f"subscales[{i}]", "must be a table")
        fields = ("key", "title", "question", "description", "low_anchor", "high_anchor")
        f.only(s, set(fields), where)
        values = [f.text(s, k, where) for k in fields]
        if values[0] != TLX_KEYS[i]:
            raise f.fail(
                f"{where}key", f"expected {TLX_KEYS[i]!r} (the subscales' order), got {values[0]!r}"
            )
        subscales.append(Subscale(*values))
    return TlxText(
        ref, tuple(subscales), f.text(f.data, "pair_prompt"), f.text(f.data, "pair_instruction")
    )


def _sus(f: _File, language: str) -> SusText:
    ref = f.ref("sus", language)
    f.only(f.data, _HEAD | {"instruction", "anchors", "items"})
    items = f.list_of("items", SUS_ITEM_COUNT)
    anchors = f.list_of("anchors", 2)
    for key, values in (("items", items), ("anchors", anchors)):
        for i, v in enumerate(values):
            if not isinstance(v, str) or not v.strip():
                raise f.fail(f"{key}[{i}]", "missing text")
    instruction = f.text(f.data, "instruction")
    try:
        instruction.format(low="", high="")
    except (KeyError, IndexError, ValueError) as exc:
        raise f.fail("instruction", f"may use only {{low}} and {{high}} ({exc})") from exc
    return SusText(ref, tuple(items), (anchors[0], anchors[1]), instruction)


def _table(f: _File, key: str, keys: tuple[str, ...]) -> dict[str, str]:
    table = f.data.get(key)
    if not isinstance(table, dict):
        raise f.fail(key, "missing table")
    f.only(table, set(keys), f"{key}.")
    return {k: f.text(table, k, f"{key}.") for k in keys}


def _final(f: _File, language: str) -> FinalText:
    ref = f.ref("final", language)
    f.only(f.data, _HEAD | {"questions", "options"})
    return FinalText(
        ref, _table(f, "questions", FINAL_QUESTION_KEYS), _table(f, "options", FINAL_OPTIONS)
    )


def _demographics(f: _File, language: str) -> DemographicsText:
    ref = f.ref("demographics", language)
    f.only(f.data, _HEAD | {"age", "items"})
    keys = tuple(DEMOGRAPHIC_OPTIONS)
    choices = []
    for i, item in enumerate(f.list_of("items", len(keys))):
        where = f"items[{i}]."
        if not isinstance(item, dict):
            raise f.fail(f"items[{i}]", "must be a table")
        f.only(item, {"key", "question", "labels"}, where)
        key = f.text(item, "key", where)
        if key != keys[i]:
            raise f.fail(f"{where}key", f"expected {keys[i]!r} (the items' order), got {key!r}")
        options = DEMOGRAPHIC_OPTIONS[key]
        labels = item.get("labels")
        if (
            not isinstance(labels, list)
            or len(labels) != len(options)
            or not all(isinstance(x, str) and x.strip() for x in labels)
        ):
            raise f.fail(
                f"{where}labels", f"expected {len(options)} labels, one per option {options}"
            )
        choices.append(ChoiceItem(key, f.text(item, "question", where), options, tuple(labels)))
    return DemographicsText(ref, f.text(f.data, "age"), tuple(choices))


_READERS = {"tlx": _tlx, "sus": _sus, "final": _final, "demographics": _demographics}


def text_files(language: str, folder: Path | None = None) -> dict[str, Path]:
    """The newest file of each instrument in ``language``: a lab's ``folder`` first, then the
    shipped texts."""
    found: dict[str, tuple[int, int, Path]] = {}
    folders = [TEXTS_DIR] if folder is None else [TEXTS_DIR, Path(folder)]
    for rank, d in enumerate(folders):
        for p in sorted(Path(d).glob("*.toml")):
            m = _NAME_RE.fullmatch(p.stem)
            if m and m.group(2) == language:
                key = (int(m.group(3)), rank, p)
                if m.group(1) not in found or key[:2] > found[m.group(1)][:2]:
                    found[m.group(1)] = key
    return {short: v[2] for short, v in found.items()}


@functools.cache
def _load_cached(language: str, folder: str | None) -> QuestionnaireTexts:
    files = text_files(language, Path(folder) if folder else None)
    missing = [s for s in _READERS if s not in files]
    if missing:
        where = f"{TEXTS_DIR}" + (f" or {folder}" if folder else "")
        raise ConfigError(
            "questionnaires.language",
            f"no {', '.join(f'{m}_{language}_v<N>.toml' for m in missing)} in {where}",
        )
    parts = {short: _READERS[short](_File(files[short]), language) for short in _READERS}
    return QuestionnaireTexts(language, **parts)  # type: ignore[arg-type]


def load_texts(
    language: str = DEFAULT_LANGUAGE, folder: Path | str | None = None
) -> QuestionnaireTexts:
    """The newest texts of ``language`` (a lab's ``folder`` is searched as well)."""
    return _load_cached(language, str(folder) if folder is not None else None)


def read_text_file(path: Path | str) -> Any:
    """Check one text file on its own (for a lab writing a translation): the parsed text."""
    p = Path(path)
    m = _NAME_RE.fullmatch(p.stem)
    if m is None:
        raise ConfigError(
            p.name, "the name must be <tlx|sus|final|demographics>_<language>_v<N>.toml"
        )
    return _READERS[m.group(1)](_File(p), m.group(2))
