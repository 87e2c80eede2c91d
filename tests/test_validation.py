"""Every file a lab writes is checked strictly when it loads (core.schema): wrong types, values
that are not finite, deep nesting and names that do not resolve are one named error, never a
traceback and never a silently different value."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pandas as pd
import pytest

from app.cli import main
from core.errors import ConfigError, CourseError
from sim.course import load_course
from study import labsettings
from study.analysis.stats import MEASURES
from study.records.questionnaire_texts import TEXTS_DIR, read_text_file
from study.synthetic import effects, power

DEEP = "x = " + "[" * 1200 + "]" * 1200 + "\n"


def _lab(tmp_path: Path, text: str | bytes) -> Path:
    p = tmp_path / "lab.toml"
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize(
    ("text", "field", "says"),
    [
        ("[devices.transmitter.channels]\ninvert = 1\n", "devices.transmitter.channels.invert",
         "must be a list, got 1"),
        ("[protocol]\nrecorded_courses = 1\n", "protocol.recorded_courses", "must be a list"),
        ('[protocol]\nrecorded_courses = "ab"\n', "protocol.recorded_courses",
         "must be a list, got 'ab'"),
        ("[protocol.recorded_courses]\na = 1\nb = 2\n", "protocol.recorded_courses",
         "must be a list, got a table"),
        ('[protocol]\nrecorded_courses = ["course1"]\n', "protocol.recorded_courses",
         "too few entries"),
        ('[protocol]\nfree_practice_s = "180 s"\n', "protocol.free_practice_s",
         "must be a number, got '180 s'"),
        ("[protocol]\nfree_practice_s = 2024-01-02\n", "protocol.free_practice_s",
         "must be a number, got a date"),
        ('[devices.imu]\nforward_axis = ["a"]\n', "devices.imu.forward_axis", "must be text"),
        ("[devices.imu]\nstream_hz = 100.0\n", "devices.imu.stream_hz", "must be an integer"),
        ("[devices.imu]\nstream_hz = 120\n", "devices.imu.stream_hz", "must be one of 5, 10"),
        ("[devices.imu]\nsensor_id = true\n", "devices.imu.sensor_id", "an integer or 'auto'"),
        ('[devices.imu]\nsensor_id = "Auto"\n', "devices.imu.sensor_id", "an integer or 'auto'"),
        ("[sim]\nmax_speed = true\n", "sim.max_speed", "must be a number, got True"),
        ("[sim]\nfocal_margin = nan\n", "sim.focal_margin", "must be a finite number"),
        ("[sim]\nstart_jitter = nan\n", "sim.start_jitter", "must be a finite number"),
        ("[sim.flocking]\na = inf\n", "sim.flocking.a", "must be a finite number"),
        ("[labrecorder]\ndrain_s = inf\n", "labrecorder.drain_s", "must be a finite number"),
        ("[labrecorder]\nwait_s = inf\n", "labrecorder.wait_s", "must be a finite number"),
        ("[lsl]\nlinger_s = inf\n", "lsl.linger_s", "must be a finite number"),
        ("[lsl]\nenabled = 1\n", "lsl.enabled", "must be true or false"),
        ("[devices.headset]\nenabled = 'yes'\n", "devices.headset.enabled", "true or false"),
        ("sim = [1]\n", "sim", "must be a table of settings"),
        ("source = 'x'\n", "source", "unknown setting"),
        ("[labrecorder]\ntemplate = '{task:.<2.0}/{task:.<2.0}/{task:.<2.0}/evil.xdf'\n",
         "labrecorder.template", "no format spec"),
        ("[labrecorder]\ntemplate = '{participant:d}.xdf'\n", "labrecorder.template",
         "no format spec"),
        ("[labrecorder]\ntemplate = '{task!r}.xdf'\n", "labrecorder.template", "no format spec"),
        ("[labrecorder]\ntemplate = '{task.real}.xdf'\n", "labrecorder.template",
         "unknown field"),
        ("[labrecorder]\ntemplate = '../{task}.xdf'\n", "labrecorder.template", "inside"),
        ('[protocol]\npractice_course = "nosuch"\n', "protocol.practice_course",
         "the course 'nosuch' cannot be used"),
        ('[protocol]\nrecorded_courses = ["course1", "nosuch"]\n',
         "protocol.recorded_courses[1]", "cannot be used"),
        ('[questionnaires]\nlanguage = "xx"\n', "questionnaires.language", "no tlx_xx_v<N>"),
        ('[questionnaires]\nfolder = "no-such-folder"\n', "questionnaires.folder", "no folder"),
        ("[sim]\n" + DEEP, "lab.toml", "deeper than 32 levels"),
    ],
)  # fmt: skip
def test_a_wrong_setting_is_one_named_error(
    tmp_path: Path, text: str, field: str, says: str
) -> None:
    with pytest.raises(ConfigError) as err:
        labsettings.load(_lab(tmp_path, text))
    want = field if field == "lab.toml" else f"lab.toml: {field}"
    assert err.value.field.endswith(want), str(err.value)
    assert says in str(err.value)


def test_the_values_the_checks_let_through_before_are_refused_and_good_ones_kept(
    tmp_path: Path,
) -> None:
    good = labsettings.load(
        _lab(
            tmp_path,
            '[protocol]\nrecorded_courses = ["course2", "course1"]\nfree_practice_s = 60\n'
            '[devices.transmitter.channels]\nforward = "Y"\ninvert = ["yaw"]\n'
            "[sim]\nmax_speed = 12\n",
        )
    )
    assert good.protocol.recorded_courses == ("course2", "course1")
    assert good.protocol.free_practice_s == 60.0
    assert good.devices.transmitter.channels.forward == 1
    assert good.devices.transmitter.channels.invert == ("yaw",)
    assert good.sim.max_speed == 12.0


def test_a_byte_order_mark_is_accepted(tmp_path: Path) -> None:
    text = b"[sim]\nfocal_hold = 0.75\n"
    s = labsettings.load(_lab(tmp_path, b"\xef\xbb\xbf" + text))
    assert s.sim.focal_hold == 0.75
    assert s.sha256 == hashlib.sha256(b"\xef\xbb\xbf" + text).hexdigest()  # of the bytes read
    course = tmp_path / "bom.toml"
    course.write_bytes(b"\xef\xbb\xbf" + (Path(load_course("practice").source).read_bytes()))
    assert load_course(course).id == "practice"


def test_demo_with_a_course_that_does_not_resolve_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lab = _lab(tmp_path, '[protocol]\npractice_course = "nosuch"\n')
    out = tmp_path / "out"
    assert main(["demo", "--settings", str(lab), "--out", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "lab.toml: protocol.practice_course" in err and "nosuch" in err
    assert "Traceback" not in err
    assert not out.exists() or not any(out.rglob("*.json"))


def test_deep_nesting_is_named_in_courses_effects_and_texts(tmp_path: Path) -> None:
    course = tmp_path / "deep.toml"
    course.write_text(DEEP, encoding="utf-8")
    with pytest.raises(CourseError, match="deeper than 32 levels"):
        load_course(course)
    fx = tmp_path / "fx.toml"
    fx.write_text("[body]\n" + DEEP, encoding="utf-8")
    with pytest.raises(ConfigError, match="deeper than 32 levels"):
        effects.load(fx)
    sus = tmp_path / "sus_de_v1.toml"
    sus.write_text(DEEP, encoding="utf-8")
    with pytest.raises(ConfigError, match="deeper than 32 levels"):
        read_text_file(sus)


@pytest.mark.parametrize(
    ("instruction", "says"),
    [
        ("Von 1 ({low.text}) bis 5 ({high})", "unknown placeholder {low.text}"),
        ("Von 1 ({low!r}) bis 5 ({high})", "no format spec"),
        ("Von 1 ({low:>9}) bis 5 ({high})", "no format spec"),
        ("Von 1 ({0}) bis 5 ({high})", "unknown placeholder {0}"),
        ("Von 1 ({low) bis 5", "not a valid text"),
    ],
)
def test_a_text_takes_only_its_documented_placeholders(
    tmp_path: Path, instruction: str, says: str
) -> None:
    text = (TEXTS_DIR / "sus_en_v1.toml").read_text(encoding="utf-8")
    text = text.replace('language = "en"', 'language = "de"')
    head, _, tail = text.partition("instruction = ")
    _, _, rest = tail.partition("\n")
    sus = tmp_path / "sus_de_v1.toml"
    sus.write_text(f"{head}instruction = {json.dumps(instruction)}\n{rest}", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"sus_de_v1\.toml: instruction") as err:
        read_text_file(sus)
    assert says in str(err.value)
    # ... and a lab's folder holding it stops its settings from loading, naming the file.
    for short in ("tlx", "final", "demographics"):
        src = (TEXTS_DIR / f"{short}_en_v1.toml").read_text(encoding="utf-8")
        (tmp_path / f"{short}_de_v1.toml").write_text(
            src.replace('language = "en"', 'language = "de"'), encoding="utf-8"
        )
    lab = _lab(tmp_path, f'[questionnaires]\nlanguage = "de"\nfolder = "{tmp_path.as_posix()}"\n')
    with pytest.raises(ConfigError, match=r"sus_de_v1\.toml: instruction"):
        labsettings.load(lab)


# ---- the power pool ---------------------------------------------------------------------------
def _table(n: int = 4) -> pd.DataFrame:
    rows = []
    for i in range(n):
        for j, iface in enumerate(("transmitter", "body")):
            row: dict[str, object] = {"participant": f"P{i:03d}", "interface": iface}
            row |= {o.key: float(i + j + k % 3) for k, o in enumerate(MEASURES)}
            rows.append(row)
    return pd.DataFrame(rows)


def _fake_simulation(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    built: list[Path] = []

    def simulate(settings, work, progress=None, scheduler=None, keep_runs=False):  # type: ignore[no-untyped-def]
        built.append(work.parent)
        return _table(settings.size), {"runs": 0}

    monkeypatch.setattr(power, "simulate_pool_table", simulate)
    return built


def _pool(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    _fake_simulation(monkeypatch)
    folder = tmp_path / "pool"
    power.ensure_pool(folder, power.PoolSettings(size=4))
    return folder


def _reseal(folder: Path) -> None:
    """The manifest's sha256 made to match a changed pool.csv (the case a checksum misses)."""
    man = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    man["csv_sha256"] = hashlib.sha256((folder / "pool.csv").read_bytes()).hexdigest()
    (folder / "manifest.json").write_text(json.dumps(man), encoding="utf-8")


@pytest.mark.parametrize("settings", [None, [1], "size=4", 3])
def test_a_manifest_of_the_wrong_shape_is_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, settings: object
) -> None:
    folder = _pool(tmp_path, monkeypatch)
    man = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    man["settings"] = settings
    (folder / "manifest.json").write_text(json.dumps(man), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"manifest\.json: settings: must be a table"):
        power.load_pool(folder)


def _csv_edit(kind: str, text: str) -> str:
    lines = text.splitlines(keepends=True)
    if kind == "1.2.3":
        head = lines[0].rstrip("\n").split(",")
        col = head.index(MEASURES[0].key)
        cells = lines[1].rstrip("\n").split(",")
        cells[col] = "1.2.3"
        lines[1] = ",".join(cells) + "\n"
    elif kind == "duplicate":
        lines.append(lines[1])
    elif kind == "empty":
        return ""
    elif kind == "long row":
        lines[2] = lines[2].rstrip("\n") + ",7,8\n"
    elif kind == "quote":
        lines[3] = lines[3].replace("P001", '"P001', 1)
    elif kind == "no measure":
        head = lines[0].rstrip("\n").split(",")
        col = head.index(MEASURES[-1].key)
        lines = [",".join(c for k, c in enumerate(ln.rstrip("\n").split(",")) if k != col) + "\n"
                 for ln in lines]  # fmt: skip
    elif kind == "interface":
        lines[1] = lines[1].replace("transmitter", "joystick", 1)
    return "".join(lines)


@pytest.mark.parametrize(
    ("kind", "says"),
    [
        ("1.2.3", "not a number: '1.2.3'"),
        ("duplicate", "has two transmitter rows"),
        ("empty", "not a readable CSV table"),
        ("long row", "not a readable CSV table"),
        ("quote", "not a readable CSV table"),
        ("no measure", f"no {MEASURES[-1].key!r} column"),
        ("interface", "interface 'joystick' is not one of"),
    ],
)
def test_a_pool_table_that_does_not_validate_is_named_and_rebuilt_beside_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str, says: str
) -> None:
    folder = _pool(tmp_path, monkeypatch)
    csv = folder / "pool.csv"
    csv.write_text(_csv_edit(kind, csv.read_text(encoding="utf-8")), encoding="utf-8")
    _reseal(folder)
    with pytest.raises(ConfigError) as err:
        power.load_pool(folder)
    assert says in str(err.value) and "pool.csv" in str(err.value)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    built = _fake_simulation(monkeypatch)
    pool = power.ensure_pool(folder, power.PoolSettings(size=4))
    assert pool.built and pool.folder == tmp_path / "pool-2" and built == [tmp_path / "pool-2"]
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # never overwritten
    assert power.load_pool(tmp_path / "pool-2").size == 4


# ---- records read back ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda s: s.update(steps_completed="abc"), "steps_completed: must be a list, got 'abc'"),
        (lambda s: s.update(steps_completed={"step": "consent"}), "steps_completed: must be a list"),
        (lambda s: s.update(condition_order=["body", 3]), "condition_order[1]: must be one of 'body' or 'transmitter', got 3"),
        (lambda s: s.update(condition_order=["body", "body"]), "a permutation"),
        (lambda s: s.update(attempts=[["consent"]]), "attempts[0]: must be a table"),
        (lambda s: s.update(steps_completed=[{"step": 1}]), "steps_completed[0].step: must be text"),
        (lambda s: s.update(protocol=[]), "protocol: must be a table"),
        (lambda s: s.pop("attempts"), "attempts: missing"),
    ],
)  # fmt: skip
def test_a_session_manifest_of_the_wrong_shape_is_named(tmp_path: Path, edit, says: str) -> None:  # type: ignore[no-untyped-def]
    from study.records.participants import RecordError, ResultsRoot

    ResultsRoot(tmp_path).register("P01", seed=1, synthetic=True).close()
    path = tmp_path / "P01" / "session.json"
    session = json.loads(path.read_text(encoding="utf-8"))
    edit(session)
    path.write_text(json.dumps(session), encoding="utf-8")
    with pytest.raises(RecordError) as err:
        ResultsRoot(tmp_path).open("P01", write=False)
    assert str(path) in str(err.value) and says in str(err.value)


def test_a_session_manifest_with_a_byte_order_mark_opens(tmp_path: Path) -> None:
    from study.records.participants import ResultsRoot

    ResultsRoot(tmp_path).register("P01", seed=1, synthetic=True).close()
    path = tmp_path / "P01" / "session.json"
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    p = ResultsRoot(tmp_path).open("P01", write=False)
    assert p.id == "P01"
    p.close()


@pytest.mark.parametrize(
    ("record", "item", "says"),
    [
        ({"questionnaire": "nasa_tlx", "ratings": [1, 2], "pairs_shown": [], "choices": []},
         "tlx.ratings", "must be a table"),
        ({"questionnaire": "nasa_tlx", "ratings": {}, "pairs_shown": "ab", "choices": []},
         "tlx.pairs_shown", "must be a list, got 'ab'"),
        ({"questionnaire": "nasa_tlx", "ratings": {}, "pairs_shown": [], "choices": {"a": 1}},
         "tlx.choices", "must be a list, got a table"),
        ({"questionnaire": "sus", "answers": {"1": 3}}, "sus.answers", "must be a list"),
        ({"questionnaire": "sus", "answers": [3] * 10, "text": "en"}, "sus.text", "must be"),
        ({"questionnaire": "final", "preference": "body", "more_sickness": "body",
          "comments": 3}, "final.comments", "must be text, got 3"),
        ({"questionnaire": "final", "preference": 1, "more_sickness": "body"},
         "final.preference", "must be text, got 1"),
        ({"questionnaire": "sus"}, "sus.answers", "missing"),
    ],
)  # fmt: skip
def test_a_stored_answer_of_the_wrong_shape_is_named(record: dict, item: str, says: str) -> None:  # type: ignore[type-arg]
    from study.records.questionnaires import FinalResponse, ResponseError, SUSResponse, TLXResponse

    reader = {"nasa_tlx": TLXResponse, "sus": SUSResponse, "final": FinalResponse}
    with pytest.raises(ResponseError) as err:
        reader[record["questionnaire"]].from_record(record)
    assert err.value.item == item and says in str(err.value)


def test_a_run_meta_of_the_wrong_shape_is_named(tmp_path: Path) -> None:
    from core.errors import LogError
    from sim.logger import read_meta

    run = tmp_path / "run"
    run.mkdir()
    meta = run / "meta.json"
    for doc, says in [
        ({"outcome": 3}, "outcome: must be text, got 3"),
        ({"n_agents": 15.5}, "n_agents: must be an integer, got 15.5"),
        ({"summary": [1]}, "summary: must be a table, got a list of 1"),
        ({"recorded": "yes"}, "recorded: must be true or false, got 'yes'"),
        ([1, 2], "not a JSON object"),
    ]:
        meta.write_text(json.dumps(doc), encoding="utf-8")
        with pytest.raises(LogError) as err:
            read_meta(run)
        assert str(meta) in str(err.value) and says in str(err.value), str(err.value)
    meta.write_bytes(b"\xef\xbb\xbf" + json.dumps({"outcome": "finished", "x": [1]}).encode())
    assert read_meta(run) == {"outcome": "finished", "x": [1]}  # other keys are the readers'


def test_the_settings_page_cannot_save_a_course_that_does_not_resolve(tmp_path: Path) -> None:
    path = _lab(tmp_path, "[sim]\nfocal_hold = 0.5\n")
    before = path.read_bytes()
    with pytest.raises(ConfigError, match=r"lab\.toml: protocol\.practice_course"):
        labsettings.save_section(path, ("protocol",), {"practice_course": "nosuch"})
    good = labsettings.load(path)
    bad = labsettings.LabSettings(
        protocol=labsettings.ProtocolSettings(practice_course="nosuch"), source=str(path)
    )
    with pytest.raises(ConfigError, match=r"lab\.toml: protocol\.practice_course"):
        labsettings.save(path, bad)
    assert path.read_bytes() == before and labsettings.load(path) == good
