"""``swarm-study render``: the stereo pair at the course start and at a moment of a recorded run."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.commands.render import frame_at
from sim.course import load_course
from sim.events import Event
from sim.logger import RunLogger

pytestmark = pytest.mark.gl


def read_png(path: Path) -> np.ndarray:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h, depth, colour = struct.unpack(">IIBB", data[16:26])
    assert (depth, colour) == (8, 2)
    pos, idat = 8, b""
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind == b"IDAT":
            idat += data[pos + 8 : pos + 8 + length]
        pos += 12 + length
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert np.all(raw[:, 0] == 0)
    return raw[:, 1:].reshape(h, w, 3)


@pytest.fixture
def recorded_run(tmp_path: Path) -> Path:
    """A short run on course 1: agent 2 flies ahead, agent 3 crashes at 0.05 s, stars 5 and
    9 are collected at 0.02 s and 0.06 s; the heading turns by 1 degree per sample."""
    course = load_course("course1")
    n = 4
    run_dir = tmp_path / "run"
    meta = {
        "course": course.id,
        "course_file": str(Path(course.source).resolve()),
        "course_sha256": course.sha256,
    }
    with RunLogger(run_dir, n, meta) as log:
        for k in range(9):
            t = k * 0.01
            pos = np.array([[0.0, 0, 5], [-1, 1, 5], [2 + k, 0, 5], [1, -1, 5]])
            status = np.array([0, 1, 0, 2 if t >= 0.05 else 0])
            log.write_sample(t, np.zeros(5), -float(k), 0, pos.mean(axis=0), pos, status)
            if k == 2:
                log.write_events([Event(t, "star", agent=2, gate=1, star=5)])
            if k == 6:
                log.write_events([Event(t, "star", agent=2, gate=1, star=9)])
    return run_dir


def test_render_course_start(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "start.png"
    code = main(
        ["render", "--course", "course1", "--width", "160", "--height", "120", "--out", str(out)]
    )
    assert code == 0
    img = read_png(out)
    assert img.shape == (120, 320, 3)
    left, right = img[:, :160], img[:, 160:]
    assert not np.array_equal(left, right) and left.std() > 10
    msg = capsys.readouterr().out
    assert "the start of course1" in msg and "0/316 stars collected" in msg


def test_frame_at_picks_the_sample_at_or_before_t(recorded_run: Path) -> None:
    course = load_course("course1")
    frame, t = frame_at(recorded_run, 0.055, course)
    assert t == pytest.approx(0.05)
    assert frame.pos[2].tolist() == [7.0, 0.0, 5.0]
    assert frame.status.tolist() == [0, 1, 0, 2]
    assert frame.heading_deg == pytest.approx(-5.0)
    assert frame.focal == 0
    assert np.flatnonzero(frame.collected).tolist() == [5]  # star 9 comes at 0.06 s
    frame, t = frame_at(recorded_run, 0.06, course)
    assert t == pytest.approx(0.06)
    assert np.flatnonzero(frame.collected).tolist() == [5, 9]


def test_render_a_moment_of_a_run(
    recorded_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "moment.png"
    args = ["render", "--run", str(recorded_run), "--t", "0.07", "--out", str(out)]
    assert main([*args, "--width", "160", "--height", "120"]) == 0
    assert read_png(out).shape == (120, 320, 3)
    msg = capsys.readouterr().out
    assert "t = 0.070 s" in msg and "2/316 stars collected" in msg and "3 agents flying" in msg
    # the output is never silently replaced
    assert main([*args]) == 1
    assert "exists; pass --force" in capsys.readouterr().err
    assert main([*args, "--force", "--width", "160", "--height", "120"]) == 0


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--course", "course2", "--t", "0.01"], "flown on course 'course1', not 'course2'"),
        (["--t", "5"], "the run ends at t = 0.08 s"),
        ([], "--t: give the moment of the run"),
    ],
)
def test_render_rejects_bad_run_requests(
    recorded_run: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    message: str,
) -> None:
    out = tmp_path / "x.png"
    assert main(["render", "--run", str(recorded_run), "--out", str(out), *extra]) == 1
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_render_needs_a_run_for_t(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["render", "--course", "course1", "--t", "3", "--out", str(tmp_path / "a.png")]) == 1
    )
    assert "--t: needs --run" in capsys.readouterr().err
    assert (
        main(
            [
                "render",
                "--run",
                str(tmp_path / "nope"),
                "--t",
                "1",
                "--out",
                str(tmp_path / "b.png"),
            ]
        )
        == 1
    )
    assert "missing; not a run folder" in capsys.readouterr().err


def test_render_refuses_a_changed_course_unless_asked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run's course file edited since the run is refused (both hashes named); the override
    renders it for a look and says so."""
    mine = tmp_path / "mine.toml"
    text = Path(load_course("course1").source).read_text(encoding="utf-8")
    mine.write_text(text.replace('id = "course1"', 'id = "mine"', 1), encoding="utf-8")
    recorded = load_course(mine).sha256
    run_dir = tmp_path / "run"
    meta = {"course": "mine", "course_file": str(mine), "course_sha256": recorded}
    with RunLogger(run_dir, 2, meta) as log:
        pos = np.array([[0.0, 0, 5], [1, 0, 5]])
        log.write_sample(0.0, np.zeros(5), 0.0, 0, pos.mean(axis=0), pos, np.zeros(2))
    with open(mine, "a", encoding="utf-8") as f:
        f.write("\n# edited after the run\n")
    out = tmp_path / "x.png"
    args = ["render", "--run", str(run_dir), "--t", "0", "--out", str(out)]
    args += ["--width", "160", "--height", "120"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "has changed since the run was flown" in err and recorded in err
    assert load_course(mine).sha256 in err and "--allow-changed-course" in err
    assert not out.exists()
    assert main([*args, "--allow-changed-course"]) == 0
    assert "with the changed course file" in capsys.readouterr().out
    assert read_png(out).shape == (120, 320, 3)
