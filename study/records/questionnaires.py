"""Questionnaire definitions, response validation and scoring (docs/design.md section 9).

* **Weighted NASA-TLX** (Hart and Staveland 1988): six subscales rated on 21 marks (0..100 in
  steps of 5; Performance is anchored Good on the left and Poor on the right, the others Low and
  High), then the 15 pairwise comparisons of the subscales shown in random order. A subscale's
  weight is the number of times it was chosen (the weights sum to 15); the weighted score is
  ``sum(rating x weight) / 15``; the raw TLX is the mean of the six ratings.
* **SUS** (Brooke 1996): ten items answered 1..5 (strongly disagree .. strongly agree); odd items
  score ``answer - 1``, even items ``5 - answer``; the sum times 2.5 gives 0..100. All ten items
  are required.
* **Final questions** after both blocks: interface preference and which interface caused more
  motion sickness (body, transmitter or neutral), and optional comments.
* **Demographics**: age, gender, handedness and prior experience.

Responses are plain dataclasses. :meth:`validate` raises :class:`ResponseError` naming the item
(``tlx.physical``, ``sus.item7``, ``final.preference``...), :meth:`to_record` gives the raw answers
as stored in ``questionnaires/*.json`` (including the order the 15 pairs were shown) and
``from_record`` reads them back, so analysis always re-scores from the raw answers.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from core.config import from_table
from core.errors import ConfigError, SwarmStudyError
from study.records.questionnaire_texts import (
    DEFAULT_LANGUAGE,
    FINAL_OPTIONS,
    ChoiceItem,
    Subscale,
    load_texts,
)

__all__ = ["ChoiceItem", "Subscale"]  # defined with the texts, used here and by the pages


_R = TypeVar("_R")


class ResponseError(SwarmStudyError):
    """A questionnaire response is incomplete or out of range; ``item`` names the item."""

    def __init__(self, item: str, message: str) -> None:
        self.item = item
        self.message = message
        super().__init__(f"{item}: {message}")

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        return (type(self), (self.item, self.message))


# The shapes of the stored answers as read back (core.schema, strict). The records are open:
# their other keys (the participant's envelope, the scores) are not answers. The values are
# checked by each response's ``validate``.
@dataclass(frozen=True)
class _TlxRecord:
    __schema_open__: ClassVar[bool] = True
    questionnaire: str
    ratings: dict[str, Any]
    pairs_shown: tuple[tuple[str, ...], ...]
    choices: tuple[str, ...]
    text: dict[str, str] | None = None


@dataclass(frozen=True)
class _SusRecord:
    __schema_open__: ClassVar[bool] = True
    questionnaire: str
    answers: tuple[Any, ...]
    text: dict[str, str] | None = None


@dataclass(frozen=True)
class _FinalRecord:
    __schema_open__: ClassVar[bool] = True
    questionnaire: str
    preference: str | None
    more_sickness: str | None
    comments: str = ""
    text: dict[str, str] | None = None


def _record(cls: type[_R], data: Mapping[str, Any], what: str, kind: str) -> _R:
    if not isinstance(data, Mapping) or data.get("questionnaire") != kind:
        raise ResponseError(what, f"not a {kind} record")
    try:
        return from_table(cls, dict(data))
    except ConfigError as exc:
        raise ResponseError(f"{what}.{exc.field}", exc.message) from None


# ----------------------------------------------------------------------------------------------
# NASA-TLX


# The wording comes from the versioned text files (study.records.questionnaire_texts); these module
# constants are the shipped English texts, for code that shows or scripts answers.
_EN = load_texts(DEFAULT_LANGUAGE)
TLX_SUBSCALES: tuple[Subscale, ...] = _EN.tlx.subscales
TLX_KEYS: tuple[str, ...] = tuple(s.key for s in TLX_SUBSCALES)
TLX_MARKS: tuple[int, ...] = tuple(range(0, 101, 5))  # the 21 marks of each scale
TLX_PAIRS: tuple[tuple[str, str], ...] = tuple(itertools.combinations(TLX_KEYS, 2))  # 15 pairs
TLX_PAIR_PROMPT = _EN.tlx.pair_prompt


def tlx_pair_order(rng: np.random.Generator) -> list[tuple[str, str]]:
    """The 15 pairs in a random order, each with a random left/right placement."""
    order = rng.permutation(len(TLX_PAIRS))
    flips = rng.integers(0, 2, size=len(TLX_PAIRS))
    out = []
    for i, flip in zip(order.tolist(), flips.tolist(), strict=True):
        a, b = TLX_PAIRS[i]
        out.append((b, a) if flip else (a, b))
    return out


def _int_answer(item: str, value: Any) -> int:
    if isinstance(value, bool) or value is None:
        raise ResponseError(item, f"expected a whole number, got {value!r}")
    if isinstance(value, float):
        if not math.isfinite(value) or value != int(value):
            raise ResponseError(item, f"expected a whole number, got {value!r}")
        value = int(value)
    if not isinstance(value, int):
        raise ResponseError(item, f"expected a whole number, got {value!r}")
    return value


@dataclass(frozen=True)
class TLXScore:
    ratings: dict[str, int]
    weights: dict[str, int]
    weighted: float  # sum(rating x weight) / 15
    raw: float  # mean of the six ratings

    def to_dict(self) -> dict[str, Any]:
        return {
            "ratings": dict(self.ratings),
            "weights": dict(self.weights),
            "weighted": self.weighted,
            "raw": self.raw,
        }


@dataclass(frozen=True)
class TLXResponse:
    """Ratings per subscale, the pairs in the order shown (left, right) and the chosen subscale
    of each shown pair."""

    ratings: Mapping[str, Any]
    pairs_shown: Sequence[Sequence[str]]
    choices: Sequence[str]
    text: Mapping[str, str] | None = field(default=None, compare=False)  # TextRef.as_dict

    def validate(self) -> None:
        ratings = dict(self.ratings)
        for key in TLX_KEYS:
            item = f"tlx.{key}"
            if key not in ratings or ratings[key] is None:
                raise ResponseError(item, "missing rating")
            value = _int_answer(item, ratings[key])
            if value not in TLX_MARKS:
                raise ResponseError(item, f"rating {value} is not one of 0, 5, ..., 100")
        extra = set(ratings) - set(TLX_KEYS)
        if extra:
            raise ResponseError(f"tlx.{sorted(extra)[0]}", "unknown subscale")
        if len(self.pairs_shown) != len(TLX_PAIRS):
            raise ResponseError(
                "tlx.pairs", f"expected the 15 pairs as shown, got {len(self.pairs_shown)}"
            )
        seen: set[frozenset[str]] = set()
        for i, pair in enumerate(self.pairs_shown):
            item = f"tlx.pair{i + 1}"
            if len(pair) != 2 or any(p not in TLX_KEYS for p in pair) or pair[0] == pair[1]:
                raise ResponseError(item, f"not a pair of two different subscales: {pair!r}")
            shown = frozenset(pair)
            if shown in seen:
                raise ResponseError(item, f"pair {pair[0]}/{pair[1]} shown twice")
            seen.add(shown)
        if len(self.choices) != len(self.pairs_shown):
            missing = len(self.choices) + 1
            raise ResponseError(f"tlx.pair{missing}", "no choice made")
        for i, (pair, choice) in enumerate(zip(self.pairs_shown, self.choices, strict=True)):
            if choice not in pair:
                raise ResponseError(
                    f"tlx.pair{i + 1}",
                    f"choice {choice!r} is not one of {pair[0]!r} or {pair[1]!r}",
                )

    def score(self) -> TLXScore:
        self.validate()
        ratings = {k: _int_answer(f"tlx.{k}", self.ratings[k]) for k in TLX_KEYS}
        weights = {k: 0 for k in TLX_KEYS}
        for c in self.choices:
            weights[c] += 1
        weighted = sum(ratings[k] * weights[k] for k in TLX_KEYS) / 15.0
        raw = sum(ratings.values()) / len(TLX_KEYS)
        return TLXScore(ratings, weights, weighted, raw)

    def to_record(self) -> dict[str, Any]:
        score = self.score()
        return {
            "questionnaire": "nasa_tlx",
            "version": 1,
            "text": dict(self.text or _EN.tlx.ref.as_dict()),
            "ratings": score.ratings,
            "pairs_shown": [list(p) for p in self.pairs_shown],
            "choices": list(self.choices),
            "scores": {"weights": score.weights, "weighted": score.weighted, "raw": score.raw},
        }

    @classmethod
    def from_record(cls, data: Mapping[str, Any]) -> TLXResponse:
        rec = _record(_TlxRecord, data, "tlx", "nasa_tlx")
        resp = cls(
            ratings=rec.ratings,
            pairs_shown=list(rec.pairs_shown),
            choices=list(rec.choices),
            text=rec.text,
        )
        resp.validate()
        return resp


# ----------------------------------------------------------------------------------------------
# SUS

SUS_ITEMS: tuple[str, ...] = _EN.sus.items
SUS_ANCHORS = _EN.sus.anchors  # answer 1 and answer 5


@dataclass(frozen=True)
class SUSResponse:
    """The ten answers in item order, each 1..5."""

    answers: Sequence[Any]
    text: Mapping[str, str] | None = field(default=None, compare=False)

    def validate(self) -> None:
        answers = list(self.answers)
        if len(answers) > len(SUS_ITEMS):
            raise ResponseError("sus", f"expected 10 answers, got {len(answers)}")
        for i in range(len(SUS_ITEMS)):
            item = f"sus.item{i + 1}"
            if i >= len(answers) or answers[i] is None:
                raise ResponseError(item, "missing answer (all ten items are required)")
            value = _int_answer(item, answers[i])
            if not 1 <= value <= 5:
                raise ResponseError(item, f"answer {value} is outside 1..5")

    def score(self) -> float:
        self.validate()
        total = 0
        for i, a in enumerate(self.answers):
            a = int(a)
            total += (a - 1) if i % 2 == 0 else (5 - a)  # i even = odd item number
        return total * 2.5

    def to_record(self) -> dict[str, Any]:
        score = self.score()  # validates
        return {
            "questionnaire": "sus",
            "version": 1,
            "text": dict(self.text or _EN.sus.ref.as_dict()),
            "answers": [int(a) for a in self.answers],
            "scores": {"sus": score},
        }

    @classmethod
    def from_record(cls, data: Mapping[str, Any]) -> SUSResponse:
        rec = _record(_SusRecord, data, "sus", "sus")
        resp = cls(list(rec.answers), text=rec.text)
        resp.validate()
        return resp


# ----------------------------------------------------------------------------------------------
# Final questions

FINAL_QUESTIONS: dict[str, str] = _EN.final.questions
FINAL_OPTION_LABELS = _EN.final.options
MAX_COMMENT_CHARS = 10_000


@dataclass(frozen=True)
class FinalResponse:
    preference: str | None
    more_sickness: str | None
    comments: str = ""
    text: Mapping[str, str] | None = field(default=None, compare=False)

    def validate(self) -> None:
        for item in ("preference", "more_sickness"):
            value = getattr(self, item)
            if value is None or value == "":
                raise ResponseError(f"final.{item}", "missing answer")
            if value not in FINAL_OPTIONS:
                raise ResponseError(
                    f"final.{item}", f"{value!r} is not one of {', '.join(FINAL_OPTIONS)}"
                )
        if len(self.comments) > MAX_COMMENT_CHARS:
            raise ResponseError("final.comments", f"longer than {MAX_COMMENT_CHARS} characters")

    def to_record(self) -> dict[str, Any]:
        self.validate()
        return {
            "questionnaire": "final",
            "version": 1,
            "text": dict(self.text or _EN.final.ref.as_dict()),
            "preference": self.preference,
            "more_sickness": self.more_sickness,
            "comments": self.comments,
        }

    @classmethod
    def from_record(cls, data: Mapping[str, Any]) -> FinalResponse:
        rec = _record(_FinalRecord, data, "final", "final")
        resp = cls(rec.preference, rec.more_sickness, rec.comments, text=rec.text)
        resp.validate()
        return resp


# ----------------------------------------------------------------------------------------------
# Demographics


AGE_RANGE = (18, 99)
DEMOGRAPHIC_CHOICES: tuple[ChoiceItem, ...] = _EN.demographics.choices


@dataclass(frozen=True)
class Demographics:
    age: Any
    answers: Mapping[str, str] = field(default_factory=dict)
    text: Mapping[str, str] | None = field(default=None, compare=False)

    def validate(self) -> None:
        age = _int_answer("demographics.age", self.age)
        if not AGE_RANGE[0] <= age <= AGE_RANGE[1]:
            raise ResponseError(
                "demographics.age", f"{age} is outside {AGE_RANGE[0]}..{AGE_RANGE[1]}"
            )
        known = {c.key for c in DEMOGRAPHIC_CHOICES}
        extra = set(self.answers) - known
        if extra:
            raise ResponseError(f"demographics.{sorted(extra)[0]}", "unknown item")
        for c in DEMOGRAPHIC_CHOICES:
            value = self.answers.get(c.key)
            if value is None or value == "":
                raise ResponseError(f"demographics.{c.key}", "missing answer")
            if value not in c.options:
                raise ResponseError(
                    f"demographics.{c.key}", f"{value!r} is not one of {', '.join(c.options)}"
                )

    def to_record(self) -> dict[str, Any]:
        self.validate()
        return {
            "questionnaire": "demographics",
            "version": 1,
            "text": dict(self.text or _EN.demographics.ref.as_dict()),
            "age": int(self.age),
            **{c.key: self.answers[c.key] for c in DEMOGRAPHIC_CHOICES},
        }
