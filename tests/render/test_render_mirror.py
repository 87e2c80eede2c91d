"""The desktop FPV mirror widget, driven with pytest-qt on the offscreen platform."""

from __future__ import annotations

import numpy as np
import pytest

from sim.course import load_course
from sim.render import FpvRenderer, FrameInput, RenderSettings
from widgets.fpv_mirror import FpvMirror, FpvMirrorWindow, choose_screen

pytestmark = [pytest.mark.gui, pytest.mark.gl]

SETTINGS = RenderSettings(width=160, height=120)


@pytest.fixture(scope="module")
def course():
    return load_course("course1")


def snapshot(course, dx: float = 0.0) -> FrameInput:
    pos = np.asarray(course.start_position) + np.array([[dx, 0, 0], [4, 0.5, 0], [6, -1, 0.5]])
    return FrameInput(pos, np.zeros(3, np.int8), 0, 0.0, np.zeros(len(course.stars), bool))


def test_mirror_shows_the_left_eye(qtbot, course) -> None:
    frame = snapshot(course)
    mirror = FpvMirror(course, lambda: frame, SETTINGS)
    qtbot.addWidget(mirror)
    mirror.resize(320, 240)
    mirror.show()
    qtbot.waitUntil(lambda: mirror.frames_shown >= 1, timeout=5000)
    with FpvRenderer(course, SETTINGS) as ref:
        expected = ref.render_eye_image(frame, eye=0)
    assert np.array_equal(mirror.last_image, expected)
    # what is painted is that image, scaled to the widget
    shot = mirror.grab().toImage()
    rect = mirror.image_rect()
    assert (rect.width(), rect.height()) == (320, 240)
    c = shot.pixelColor(rect.center())
    want = expected[60, 80]
    assert abs(c.red() - int(want[0])) < 40 and abs(c.blue() - int(want[2])) < 40
    mirror.release()


def test_side_by_side_mode_and_letterboxing(qtbot, course) -> None:
    frame = snapshot(course)
    mirror = FpvMirror(course, lambda: frame, SETTINGS, mode="side_by_side")
    qtbot.addWidget(mirror)
    mirror.resize(640, 480)
    assert mirror.refresh()
    assert mirror.last_image.shape == (120, 320, 3)
    left, right = mirror.last_image[:, :160], mirror.last_image[:, 160:]
    assert not np.array_equal(left, right)  # two eye views
    rect = mirror.image_rect()
    assert (rect.width(), rect.height()) == (640, 240) and rect.top() == 120
    mirror.set_mode("left")
    assert mirror.refresh()  # the same snapshot is re-rendered in the new layout
    assert mirror.last_image.shape == (120, 160, 3)
    with pytest.raises(ValueError, match="mode must be one of"):
        mirror.set_mode("anaglyph")
    mirror.release()


def test_polls_on_a_timer_and_skips_unchanged_snapshots(qtbot, course) -> None:
    frames = [snapshot(course), snapshot(course, dx=1.0)]
    current = {"frame": None}
    calls = []

    def provider() -> FrameInput | None:
        calls.append(1)
        return current["frame"]

    mirror = FpvMirror(course, provider, SETTINGS)
    qtbot.addWidget(mirror)
    assert mirror.timer.interval() == round(1000 / SETTINGS.fps)
    assert not mirror.timer.isActive()  # hidden: no polling
    assert not mirror.refresh() and mirror.frames_shown == 0  # nothing to show yet
    current["frame"] = frames[0]
    assert mirror.refresh()
    assert not mirror.refresh()  # the very same snapshot is not rendered again
    assert mirror.frames_shown == 1
    first = mirror.last_image
    current["frame"] = frames[1]
    assert mirror.refresh() and mirror.frames_shown == 2
    assert not np.array_equal(first, mirror.last_image)
    mirror.show()
    assert mirror.timer.isActive()
    qtbot.waitUntil(lambda: len(calls) >= 6, timeout=5000)
    mirror.hide()
    assert not mirror.timer.isActive()
    mirror.release()


def test_without_opengl_the_mirror_says_so(qtbot, course, caplog) -> None:
    def no_gl() -> FpvRenderer:
        raise RuntimeError("cannot create an OpenGL 3.3 context (egl: no display)")

    mirror = FpvMirror(course, lambda: snapshot(course), SETTINGS, renderer_factory=no_gl)
    qtbot.addWidget(mirror)
    mirror.show()
    assert not mirror.refresh()
    assert mirror.error is not None and "OpenGL" in mirror.error
    assert not mirror.timer.isActive()
    assert not mirror.refresh()  # said once, not retried per tick
    assert caplog.text.count("FPV mirror unavailable") == 1
    mirror.grab()  # paints the message without raising


def test_window_goes_to_a_screen(qtbot, course) -> None:
    mirror = FpvMirror(course, lambda: snapshot(course), SETTINGS)
    window = FpvMirrorWindow(mirror)
    qtbot.addWidget(window)
    screen = window.show_on_screen(prefer_secondary=True)
    assert window.isVisible()
    assert screen.availableGeometry().contains(window.geometry().topLeft())
    qtbot.waitUntil(lambda: mirror.frames_shown >= 1, timeout=5000)
    window.close()
    assert mirror._renderer is None  # closing the window frees the GL context


def test_choose_screen_prefers_a_secondary_one() -> None:
    a, b, c = object(), object(), object()
    assert choose_screen([a, b, c], a) is b
    assert choose_screen([b, a], a) is b
    assert choose_screen([a], a) is a
    assert choose_screen([a, b], a, prefer_secondary=False) is a


def test_snapshots_of_another_course_are_skipped(qtbot, course, caplog) -> None:
    other = load_course("practice")
    wrong = FrameInput(
        np.asarray([other.start_position]),
        np.zeros(1, np.int8),
        0,
        0.0,
        np.zeros(len(other.stars), bool),
    )
    current = {"frame": wrong}
    mirror = FpvMirror(course, lambda: current["frame"], SETTINGS)
    qtbot.addWidget(mirror)
    assert not mirror.refresh() and not mirror.refresh()
    assert mirror.snapshot_errors == 1 and mirror.frames_shown == 0
    assert caplog.text.count("snapshot not shown") == 1
    right = snapshot(course)
    mirror.set_frames(lambda: right)
    assert mirror.refresh() and mirror.frames_shown == 1
    mirror.release()


def test_mirror_as_the_participants_display_logs_its_frames(qtbot, course, tmp_path) -> None:
    """Laptop mode: the mirror draws from the run's feed at the time its image will be up,
    interpolated between ticks, and reports each frame, so the run's frame log holds it."""
    from sim.framelog import FRAMES_NAME
    from sim.frames import RecordedFeed, Tick
    from sim.runfolder import read_frame_log

    now = [10.0]
    start = np.asarray(course.start_position, dtype=float)
    n_stars = len(course.stars)

    def tick(k: int) -> Tick:
        pos = start + np.array([[0.0, 0.0, 0.0], [4, 0.5, 0], [6, -1, 0.5]]) + [0.5 * k, 0, 0]
        u = np.array([float(k // 3), 0, 0, 0, 2.0])
        return Tick(k, k * 0.01, pos, np.zeros(3, np.int8), 0, 0.0, np.zeros(n_stars, bool), u,
                    9.9 + k * 0.01 - 0.002)  # fmt: skip

    def ticks(after: int) -> list[Tick]:
        newest = int((now[0] - 9.9) / 0.01 + 1e-9)  # tick k is there at 9.9 + k * 10 ms
        return [tick(k) for k in range(max(after + 1, 0), newest + 1)]

    def clock() -> float:
        return now[0]

    feed = RecordedFeed(ticks, tmp_path, 0.01)
    mirror = FpvMirror(course, feed, SETTINGS, clock=clock)
    qtbot.addWidget(mirror)
    shown = 0
    for _ in range(12):
        if mirror.refresh():
            shown += 1
        now[0] += 1 / 30  # the mirror's 30 Hz
    q = feed.close()
    mirror.release()
    assert q is not None and q["display"] == "mirror" and q["display_clock"] == "handed"
    assert shown == q["frames"] == 12 and q["missed"] == 0
    assert q["display_hz"] == pytest.approx(30.0)
    log = read_frame_log(tmp_path)
    assert log is not None and (tmp_path / FRAMES_NAME).exists()
    f = log.frames
    assert np.allclose(np.diff(f["shown_t"]), 1 / 30, atol=1e-6)  # even motion at 30 Hz
    assert np.all(f["shown_tick"] <= f["newest_tick"])
    assert np.isfinite(f["render_left_ms"]).all()
    assert len(log.latency) > 0
