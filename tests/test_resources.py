"""Shipped data through importlib.resources (core/resources.py): a folder on disk as it is, a
package imported from a zip archive copied out, a missing data folder a ConfigError."""

from __future__ import annotations

import sys
import zipfile
from pathlib import Path

import pytest

from core.errors import ConfigError, CourseError
from core.resources import shipped_dir
from sim.course import COURSES_DIR, find_run_course, load_course
from study.records.consent import CONSENT_DIR, latest_consent_file


def test_shipped_data_lives_inside_the_packages() -> None:
    import courses
    import study.records

    assert Path(courses.__file__).parent == COURSES_DIR
    assert Path(study.records.__file__).parent / "consent" == CONSENT_DIR
    assert {p.stem for p in COURSES_DIR.glob("*.toml")} >= {"practice", "course1", "course2"}
    assert load_course("course2").source == str(COURSES_DIR / "course2.toml")
    assert latest_consent_file().parent == CONSENT_DIR


def test_a_zipped_package_is_copied_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    archive = tmp_path / "lib.zip"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("zpkg_data/__init__.py", "")
        z.writestr("zpkg_data/data/a.toml", b"x = 1\n")
        z.writestr("zpkg_data/data/archive/b.toml", b"y = 2\r\n")
    monkeypatch.syspath_prepend(str(archive))
    try:
        folder = shipped_dir("zpkg_data", "data")
        assert folder.is_dir() and archive not in folder.parents
        assert (folder / "a.toml").read_bytes() == b"x = 1\n"
        assert (folder / "archive" / "b.toml").read_bytes() == b"y = 2\r\n"  # bytes kept
    finally:
        sys.modules.pop("zpkg_data", None)
        shipped_dir.cache_clear()


def test_a_missing_data_folder_is_named_when_read(caplog: pytest.LogCaptureFixture) -> None:
    import sim

    folder = shipped_dir("sim", "nope")  # at import: no traceback before a command can report
    assert folder == Path(sim.__file__).parent / "nope" and not folder.exists()
    assert "nope: the data folder is not installed" in caplog.text
    with pytest.raises(CourseError, match=r"nope.x\.toml: <file>: cannot read"):
        load_course(folder / "x.toml")
    with pytest.raises(ConfigError, match=r"no_such_pkg_xyz/data: package"):
        shipped_dir("no_such_pkg_xyz", "data")


def test_a_zipped_package_without_the_folder_is_a_config_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    archive = tmp_path / "lib.zip"
    with zipfile.ZipFile(archive, "w") as z:
        z.writestr("zpkg_nodata/__init__.py", "")
    monkeypatch.syspath_prepend(str(archive))
    try:
        with pytest.raises(ConfigError, match=r"zpkg_nodata/data: the data folder is not"):
            shipped_dir("zpkg_nodata", "data")
    finally:
        sys.modules.pop("zpkg_nodata", None)


@pytest.mark.parametrize(
    "recorded",
    [
        "courses/course2.toml",
        "courses/archive/course2.toml",
        "sim/courses/course2.toml",
        "x/c.toml",
    ],
)
def test_a_run_folder_names_its_course_by_an_old_or_new_relative_path(
    recorded: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Folders name ``courses/...`` relative to the checkout (as now, and before the first
    move), or ``sim/courses/...`` (recorded while the courses lived in ``sim``); either finds the shipped file (for the last, by the id), from any
    working directory."""
    monkeypatch.chdir(tmp_path)
    sha = load_course("course2").sha256
    meta = {"course": {"file": recorded, "id": "course2", "sha256": sha}}
    found = find_run_course(meta)
    assert Path(found.source) == COURSES_DIR / "course2.toml" and found.sha256 == sha


def test_the_shaders_are_package_files_with_their_include_expanded(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from sim import render

    shaders = Path(render.__file__).parent / "shaders"
    for name in render.SHADER_PROGRAMS:
        vertex, fragment = render.program_sources(name)
        assert vertex == (shaders / f"{name}.vert").read_text(encoding="utf-8")
        assert vertex.startswith("#version 330") and fragment.startswith("#version 330")
        # the shared fog and grid code is pulled in, the include line is gone
        assert "float grid_line(vec2 uv)" in fragment and "#include" not in fragment
    monkeypatch.setattr(render, "SHADER_FOLDER", "no-such-folder")
    render.shader_source.cache_clear()
    try:
        with pytest.raises(ConfigError, match=r"no-such-folder/box\.vert.*package-data"):
            render.shader_source("box.vert")
    finally:
        monkeypatch.undo()
        render.shader_source.cache_clear()
