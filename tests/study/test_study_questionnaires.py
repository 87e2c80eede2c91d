"""NASA-TLX, SUS, final questions and demographics: scoring on answers with known scores and
validation that names the item."""

from __future__ import annotations

import numpy as np
import pytest

from study.records.questionnaires import (
    TLX_KEYS,
    TLX_MARKS,
    TLX_PAIRS,
    TLX_SUBSCALES,
    Demographics,
    FinalResponse,
    ResponseError,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)


def _choices_for(pairs, ranking):
    """Choose, in every pair, the subscale ranked higher: the k-th of ``ranking`` is then chosen
    5 - k times."""
    return [a if ranking.index(a) < ranking.index(b) else b for a, b in pairs]


def test_definitions():
    assert [s.key for s in TLX_SUBSCALES] == [
        "mental",
        "physical",
        "temporal",
        "performance",
        "effort",
        "frustration",
    ]
    perf = next(s for s in TLX_SUBSCALES if s.key == "performance")
    assert (perf.low_anchor, perf.high_anchor) == ("Good", "Poor")
    assert all(
        (s.low_anchor, s.high_anchor) == ("Low", "High") for s in TLX_SUBSCALES if s is not perf
    )
    assert len(TLX_MARKS) == 21 and TLX_MARKS[0] == 0 and TLX_MARKS[-1] == 100
    assert len(TLX_PAIRS) == 15 and len({frozenset(p) for p in TLX_PAIRS}) == 15


def test_pair_order_is_random_permutation_and_seeded():
    a = tlx_pair_order(np.random.default_rng(1))
    b = tlx_pair_order(np.random.default_rng(1))
    c = tlx_pair_order(np.random.default_rng(2))
    assert a == b and a != c
    assert {frozenset(p) for p in a} == {frozenset(p) for p in TLX_PAIRS}
    # Left/right placement is randomised too.
    assert any(tuple(p) not in TLX_PAIRS for p in a)


def test_weighted_tlx_known_score():
    ratings = {
        "mental": 70,
        "physical": 90,
        "temporal": 40,
        "performance": 25,
        "effort": 60,
        "frustration": 10,
    }
    weights = {
        "mental": 4,
        "physical": 5,
        "temporal": 2,
        "performance": 3,
        "effort": 1,
        "frustration": 0,
    }
    pairs = tlx_pair_order(np.random.default_rng(7))
    ranking = ["physical", "mental", "performance", "temporal", "effort", "frustration"]
    resp = TLXResponse(ratings, pairs, _choices_for(pairs, ranking))
    score = resp.score()
    assert score.weights == weights
    assert sum(score.weights.values()) == 15
    # (70*4 + 90*5 + 40*2 + 25*3 + 60*1 + 10*0) / 15 = 945 / 15 = 63
    assert score.weighted == pytest.approx(63.0)
    assert score.raw == pytest.approx((70 + 90 + 40 + 25 + 60 + 10) / 6)
    rec = resp.to_record()
    assert rec["pairs_shown"] == [list(p) for p in pairs]
    assert rec["choices"] == list(resp.choices)
    back = TLXResponse.from_record(rec)
    assert back.score() == score


@pytest.mark.parametrize(
    ("change", "item"),
    [
        ({"physical": 37}, "tlx.physical"),
        ({"mental": 105}, "tlx.mental"),
        ({"effort": -5}, "tlx.effort"),
        ({"temporal": None}, "tlx.temporal"),
        ({"frustration": "high"}, "tlx.frustration"),
        ({"performance": 50.5}, "tlx.performance"),
    ],
)
def test_tlx_rating_validation_names_item(change, item):
    ratings = dict.fromkeys(TLX_KEYS, 50) | change
    pairs = list(TLX_PAIRS)
    with pytest.raises(ResponseError) as ei:
        TLXResponse(ratings, pairs, [p[0] for p in pairs]).score()
    assert ei.value.item == item
    assert item in str(ei.value)


def test_tlx_pair_validation():
    ratings = dict.fromkeys(TLX_KEYS, 50)
    pairs = list(TLX_PAIRS)
    with pytest.raises(ResponseError, match=r"tlx\.pair15: no choice"):
        TLXResponse(ratings, pairs, [p[0] for p in pairs[:14]]).validate()
    bad = [p[0] for p in pairs]
    bad[3] = next(k for k in TLX_KEYS if k not in pairs[3])
    with pytest.raises(ResponseError) as ei:
        TLXResponse(ratings, pairs, bad).validate()
    assert ei.value.item == "tlx.pair4"
    dup = [*pairs[:14], pairs[0]]
    with pytest.raises(ResponseError, match="shown twice"):
        TLXResponse(ratings, dup, [p[0] for p in dup]).validate()
    with pytest.raises(ResponseError, match="15 pairs"):
        TLXResponse(ratings, pairs[:10], [p[0] for p in pairs[:10]]).validate()
    del ratings["mental"]
    with pytest.raises(ResponseError, match=r"tlx\.mental: missing"):
        TLXResponse(ratings, pairs, [p[0] for p in pairs]).validate()


@pytest.mark.parametrize(
    ("answers", "expected"),
    [
        ([5, 1, 5, 1, 5, 1, 5, 1, 5, 1], 100.0),
        ([1, 5, 1, 5, 1, 5, 1, 5, 1, 5], 0.0),
        ([3] * 10, 50.0),
        # odd: 4-1 + 5-1 + 3-1 + 4-1 + 5-1 = 16; even: 5-2 + 5-1 + 5-2 + 5-3 + 5-1 = 16 -> 80
        ([4, 2, 5, 1, 3, 2, 4, 3, 5, 1], 80.0),
    ],
)
def test_sus_known_scores(answers, expected):
    r = SUSResponse(answers)
    assert r.score() == pytest.approx(expected)
    assert SUSResponse.from_record(r.to_record()).score() == pytest.approx(expected)


def test_sus_validation_names_item():
    with pytest.raises(ResponseError) as ei:
        SUSResponse([3] * 9).validate()
    assert ei.value.item == "sus.item10"
    with pytest.raises(ResponseError) as ei:
        SUSResponse([3, 3, 3, 3, 3, 3, 6, 3, 3, 3]).validate()
    assert ei.value.item == "sus.item7"
    with pytest.raises(ResponseError) as ei:
        SUSResponse([3, None, 3, 3, 3, 3, 3, 3, 3, 3]).validate()
    assert ei.value.item == "sus.item2"
    with pytest.raises(ResponseError):
        SUSResponse([3] * 11).validate()
    with pytest.raises(ResponseError) as ei:
        SUSResponse([True] + [3] * 9).validate()
    assert ei.value.item == "sus.item1"


def test_final_questions():
    r = FinalResponse("body", "neutral", "fun")
    assert r.to_record()["preference"] == "body"
    assert FinalResponse.from_record(r.to_record()) == r
    with pytest.raises(ResponseError) as ei:
        FinalResponse("joystick", "body").validate()
    assert ei.value.item == "final.preference"
    with pytest.raises(ResponseError) as ei:
        FinalResponse("body", None).validate()
    assert ei.value.item == "final.more_sickness"
    FinalResponse("transmitter", "transmitter").validate()  # comments are optional


def test_demographics():
    answers = {
        "gender": "woman",
        "handedness": "right",
        "vr_experience": "none",
        "drone_experience": "occasional",
        "gaming_experience": "regular",
    }
    rec = Demographics(24, answers).to_record()
    assert rec["age"] == 24 and rec["gender"] == "woman"
    with pytest.raises(ResponseError) as ei:
        Demographics(12, answers).validate()
    assert ei.value.item == "demographics.age"
    with pytest.raises(ResponseError) as ei:
        Demographics(30, {**answers, "handedness": "both"}).validate()
    assert ei.value.item == "demographics.handedness"
    with pytest.raises(ResponseError) as ei:
        Demographics(30, {k: v for k, v in answers.items() if k != "gender"}).validate()
    assert ei.value.item == "demographics.gender"
