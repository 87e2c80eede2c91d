"""Questionnaire texts as versioned files: ``study/records/questionnaire_texts/<short>_<lang>_v<N>.toml``.

The instruments' structure is code (which subscales, how many items, which answers exist and how
they are scored: :mod:`study.records.questionnaires`); their wording is data, so that a lab can add its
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

import dataclasses
import functools
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from core.config import from_table
from core.document import DocumentError, parse_toml
from core.errors import ConfigError
from core.resources import shipped_dir

TEXTS_DIR = shipped_dir("study.records", "questionnaire_texts")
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
_T = TypeVar("_T")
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
# The shapes of the four files (checked strictly by core.schema); the order of the subscales,
# items and options and the placeholders are checked after.
@dataclass(frozen=True)
class _TlxFile:
    instrument: str
    language: str
    pair_prompt: str
    pair_instruction: str
    subscales: tuple[Subscale, ...]
    source: str = ""


@dataclass(frozen=True)
class _SusFile:
    instrument: str
    language: str
    instruction: str
    anchors: tuple[str, str]
    items: tuple[str, ...]
    source: str = ""


@dataclass(frozen=True)
class _FinalQuestions:
    preference: str
    more_sickness: str
    comments: str


@dataclass(frozen=True)
class _FinalOptions:
    body: str
    transmitter: str
    neutral: str


@dataclass(frozen=True)
class _FinalFile:
    instrument: str
    language: str
    questions: _FinalQuestions
    options: _FinalOptions
    source: str = ""


@dataclass(frozen=True)
class _DemographicItem:
    key: str
    question: str
    labels: tuple[str, ...]


@dataclass(frozen=True)
class _DemographicsFile:
    instrument: str
    language: str
    age: str
    items: tuple[_DemographicItem, ...]
    source: str = ""


SUS_PLACEHOLDERS = ("low", "high")


class _File:
    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            raw = path.read_bytes()
        except FileNotFoundError as exc:
            raise ConfigError(path.name, f"{path} not found") from exc
        except OSError as exc:
            raise ConfigError(path.name, f"cannot read {path} ({exc})") from exc
        try:
            self.data = parse_toml(raw)
        except DocumentError as exc:
            raise ConfigError(path.name, str(exc)) from exc
        self.sha256 = hashlib.sha256(raw).hexdigest()

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.path.name}: {key}", message)

    def read(self, cls: type[_T], instrument: str, language: str) -> tuple[_T, TextRef]:
        """The file as ``cls`` (strict: every key and type), every text non-blank, and the
        instrument and language the file's name says."""
        try:
            doc = from_table(cls, self.data)
        except ConfigError as exc:
            raise self.fail(exc.field, str(exc).split(": ", 1)[-1]) from None
        self._texts(doc, "")
        for key, want in (("instrument", instrument), ("language", language)):
            got = getattr(doc, key)
            if got != want:
                why = " (the file name's)" if key == "language" else ""
                raise self.fail(key, f"must be {want!r}{why}, got {got!r}")
        return doc, TextRef(self.path.stem, instrument, language, self.sha256)

    def _texts(self, value: Any, where: str) -> None:
        if isinstance(value, str):
            if not value.strip():
                raise self.fail(where, "missing text")
        elif isinstance(value, tuple):
            for i, v in enumerate(value):
                self._texts(v, f"{where}[{i}]")
        elif dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                if f.name != "source":
                    self._texts(getattr(value, f.name), f"{where}.{f.name}" if where else f.name)

    def count(self, key: str, values: tuple[Any, ...], n: int) -> None:
        if len(values) != n:
            raise self.fail(key, f"expected {n} entries, got {len(values)}")


def _tlx(f: _File, language: str) -> TlxText:
    doc, ref = f.read(_TlxFile, "nasa_tlx", language)
    f.count("subscales", doc.subscales, len(TLX_KEYS))
    for i, s in enumerate(doc.subscales):
        if s.key != TLX_KEYS[i]:
            raise f.fail(
                f"subscales[{i}].key",
                f"expected {TLX_KEYS[i]!r} (the subscales' order), got {s.key!r}",
            )
    return TlxText(ref, doc.subscales, doc.pair_prompt, doc.pair_instruction)


def check_placeholders(text: str, allowed: tuple[str, ...]) -> str | None:
    """Why ``text`` cannot be filled with ``allowed`` plain ``{name}`` placeholders (a format
    spec, conversion, attribute or index would fail or leak when the page fills it), or None."""
    import string

    use = f"use only {', '.join('{' + a + '}' for a in allowed)} (and {{{{ }}}} for braces)"
    try:
        parts = list(string.Formatter().parse(text))
    except ValueError as exc:
        return f"is not a valid text with placeholders ({exc}); {use}"
    for _, name, spec, conversion in parts:
        if name is None:
            continue
        if name not in allowed:
            return f"unknown placeholder {{{name}}}; {use}"
        if spec or conversion:
            return f"{{{name}}} takes no format spec or conversion; {use}"
    return None


def _sus(f: _File, language: str) -> SusText:
    doc, ref = f.read(_SusFile, "sus", language)
    f.count("items", doc.items, SUS_ITEM_COUNT)
    problem = check_placeholders(doc.instruction, SUS_PLACEHOLDERS)
    if problem:
        raise f.fail("instruction", problem)
    return SusText(ref, doc.items, doc.anchors, doc.instruction)


def _final(f: _File, language: str) -> FinalText:
    doc, ref = f.read(_FinalFile, "final", language)
    # The dataclasses' fields are FINAL_QUESTION_KEYS and FINAL_OPTIONS, in that order.
    return FinalText(ref, dataclasses.asdict(doc.questions), dataclasses.asdict(doc.options))


def _demographics(f: _File, language: str) -> DemographicsText:
    doc, ref = f.read(_DemographicsFile, "demographics", language)
    keys = tuple(DEMOGRAPHIC_OPTIONS)
    f.count("items", doc.items, len(keys))
    choices = []
    for i, item in enumerate(doc.items):
        if item.key != keys[i]:
            raise f.fail(
                f"items[{i}].key", f"expected {keys[i]!r} (the items' order), got {item.key!r}"
            )
        options = DEMOGRAPHIC_OPTIONS[item.key]
        if len(item.labels) != len(options):
            raise f.fail(
                f"items[{i}].labels", f"expected {len(options)} labels, one per option {options}"
            )
        choices.append(ChoiceItem(item.key, item.question, options, item.labels))
    return DemographicsText(ref, doc.age, tuple(choices))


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
