"""Course files: the shipped courses meet the protocol, and bad files name file and field."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from core.errors import CourseError
from sim.course import COURSES_DIR, Box, load_course, parse_course


@pytest.mark.parametrize(("cid", "turn"), [("course1", "left"), ("course2", "right")])
def test_recorded_courses_meet_the_protocol(cid: str, turn: str) -> None:
    c = load_course(cid)
    assert len(c.gates) == 7
    assert len(c.stars) == 316
    assert c.turn == turn
    # Every gate has stars across its opening, all inside it.
    for g in c.gates:
        idx = np.flatnonzero(c.star_gate == g.index)
        assert len(idx) > 0
        for s in c.stars[idx]:
            lat, vert = g.in_plane_offset(s)
            assert abs(lat) < g.width / 2 and abs(vert) < g.height / 2
            assert abs(g.signed_distance(s)) < 1e-9
    # Gates demand horizontal translation, altitude change and a change of spacing.
    offsets = [g.in_plane_offset(np.asarray(g.panel_center))[0] for g in c.gates]
    assert np.ptp(offsets) >= 4.0
    assert np.ptp([g.center[2] for g in c.gates]) >= 3.0
    assert np.ptp([min(g.width, g.height) for g in c.gates]) >= 1.5


def test_a_box_footprint_is_its_corners_from_above() -> None:
    box = Box("w", (3.0, -2.0, 1.5), (2.0, 0.5, 1.5), yaw_deg=30.0)
    fp = box.footprint()
    assert fp.shape == (4, 2)
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    local = np.array([[-2.0, -0.5], [2.0, -0.5], [2.0, 0.5], [-2.0, 0.5]])
    expected = local @ np.array([[c, -s], [s, c]]).T + np.array([3.0, -2.0])
    np.testing.assert_allclose(fp, expected, atol=1e-12)
    # Each corner is on the box's edge (at mid height): inside with a hair of margin, outside
    # a little further out.
    for x, y in fp:
        p = np.array([x, y, 1.5])
        assert box.contains(p, margin=1e-9)
        assert not box.contains(p + 0.01 * (p - np.array(box.center)))
    closed = box.footprint(closed=True)
    assert closed.shape == (5, 2) and np.array_equal(closed[0], closed[-1])
    assert np.array_equal(closed[:4], fp)
    # Counter-clockwise: a positive signed area equal to the box's.
    x, y = closed[:, 0], closed[:, 1]
    assert 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])) == pytest.approx(4.0 * 1.0)


def test_practice_course_is_shorter_and_different() -> None:
    p, c1 = load_course("practice"), load_course("course1")
    assert p.length_m < c1.length_m
    assert len(p.gates) < len(c1.gates)


def test_gate_panel_pieces_leave_the_opening_free() -> None:
    g = load_course("course1").gates[1]
    boxes = g.panel_boxes()
    assert len(boxes) == 4
    assert not any(b.contains(np.asarray(g.center)) for b in boxes)
    # A point in the panel beside the opening is inside one of the pieces.
    beside = np.asarray(g.center) + g.lateral * (g.width / 2 + 0.5)
    assert any(b.contains(beside) for b in boxes)


def _doc() -> dict:
    return tomllib.loads((COURSES_DIR / "course1.toml").read_text())


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["start"].pop("position"), "start.position"),
        (lambda d: d["gates"][2].__setitem__("opening", [4.0]), "gates[2].opening"),
        (lambda d: d["gates"][0].__setitem__("normal", [0, 0]), "gates[0].normal"),
        (lambda d: d["gates"][3].__setitem__("opening", [30.0, 4.0]), "gates[3].opening"),
        (lambda d: d["walls"][1].__setitem__("size", [1, -2, 3]), "walls[1].size"),
        (lambda d: d["gates"][1].__setitem__("widht", 3), "gates[1].widht"),
        (lambda d: d.__setitem__("version", "one"), "version"),
        (lambda d: d["gates"][4]["stars"].__setitem__("rows", 0), "gates[4].stars.rows"),
        (lambda d: d.pop("finish"), "finish"),
    ],
)
def test_malformed_course_names_file_and_field(mutate, field: str) -> None:
    d = _doc()
    mutate(d)
    with pytest.raises(CourseError) as info:
        parse_course(d, source="bad.toml")
    assert info.value.field == field
    assert str(info.value).startswith(f"bad.toml: {field}: ")


def test_unreadable_and_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(CourseError, match="cannot read"):
        load_course(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("id = [unclosed\n")
    with pytest.raises(CourseError, match="not valid TOML") as info:
        load_course(bad)
    assert str(bad) in str(info.value)


def test_course_check_cli(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["course", "check", str(COURSES_DIR / "course2.toml")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gates"] == 7 and out["stars"] == 316 and out["turn"] == "right"
    assert out["length_m"] > 150


def test_course_check_cli_reports_bad_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = (COURSES_DIR / "course1.toml").read_text().replace("heading_deg = 0", "heading_deg = 'x'")
    f = tmp_path / "c.toml"
    f.write_text(d)
    assert main(["course", "check", str(f)]) == 1
    err = capsys.readouterr().err
    assert "start.heading_deg" in err and str(f) in err


# ---- issue 11, finding 11: ids are names, every count and size has an upper bound -------------
def _gate_with(d: dict, i: int, **fields: object) -> dict:
    d["gates"][i].update(fields)
    return d


@pytest.mark.parametrize(
    "cid", ["../escape", "../../tmp/x", "/abs/path", "a/b", "a\\b", "..", ".hidden", "", "a b", "é"]
)
def test_a_course_id_must_be_a_name(cid: str) -> None:
    d = _doc()
    d["id"] = cid
    with pytest.raises(CourseError) as info:
        parse_course(d, source="bad.toml")
    assert info.value.field == "id"


@pytest.mark.parametrize("cid", ["course1", "my-course_2", "c.v2", "A1"])
def test_a_course_id_that_is_a_name_is_accepted(cid: str) -> None:
    d = _doc()
    d["id"] = cid
    assert parse_course(d).id == cid


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (
            lambda d: d["gates"][4]["stars"].__setitem__("columns", 2_000_000_000),
            "gates[4].stars.columns",
        ),
        (lambda d: d["gates"][4]["stars"].__setitem__("rows", 10**6), "gates[4].stars.rows"),
        (lambda d: d.__setitem__("gates", d["gates"] * 200), "gates"),
        (lambda d: d.__setitem__("walls", d["walls"] * 1000), "walls"),
        (lambda d: d["walls"][1].__setitem__("size", [1, 1e9, 3]), "walls[1].size"),
        (lambda d: d["walls"][1].__setitem__("center", [1e12, 0, 3]), "walls[1].center"),
        (lambda d: d["start"].__setitem__("position", [0, 0, 1e300]), "start.position"),
        (lambda d: _gate_with(d, 0, opening=[1e8, 4.0], panel_size=[2e8, 8.0]), "gates[0].opening"),
        (lambda d: d.__setitem__("version", 10**30), "version"),
        (lambda d: d["defaults"].__setitem__("star_radius", 1e9), "defaults.star_radius"),
        (lambda d: d.__setitem__("stars", [{"position": [1, 2, 3]}] * 20_000), "stars"),
    ],
)
def test_every_count_and_size_has_an_upper_bound(mutate, field: str) -> None:
    d = _doc()
    mutate(d)
    with pytest.raises(CourseError) as info:
        parse_course(d, source="bad.toml")
    assert info.value.field == field


def test_simulate_refuses_a_course_whose_id_leaves_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (COURSES_DIR / "practice.toml").read_text().replace('id = "practice"', 'id = "../../x"')
    f = tmp_path / "c.toml"
    f.write_text(text)
    out = tmp_path / "a" / "b" / "out"
    assert main(["simulate", "--course", str(f), "--agents", "3", "--out", str(out)]) == 1
    assert "id" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]  # nothing written anywhere


# ---- fuzz: no exception but CourseError, whatever the file holds --------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_LEAF = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**40), max_value=10**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
_VALUE = st.recursive(
    _LEAF,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def _paths(obj: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


_DOC_PATHS = [p for p in _paths(_doc()) if p]
# Numbers most of the time (the counts and sizes), anything else the rest.
_NUMBER = st.integers(min_value=-(10**12), max_value=10**12) | st.floats(allow_nan=True)
_CHANGE = _NUMBER | _NUMBER | _VALUE


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(_DOC_PATHS), _CHANGE), min_size=1, max_size=6))
def test_fuzzed_courses_raise_only_course_errors(changes: list[tuple[tuple, object]]) -> None:
    d = _doc()
    for path, value in changes:
        node: object = d
        try:
            for k in path[:-1]:
                node = node[k]  # type: ignore[index]
            node[path[-1]] = value  # type: ignore[index]
        except (KeyError, IndexError, TypeError):
            continue  # an earlier change replaced the way there
    try:
        course = parse_course(d, source="fuzz.toml")
    except CourseError:
        return
    assert len(course.stars) <= 10_000 and len(course.gates) <= 100
