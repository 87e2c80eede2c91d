"""The FPV mirror window keeps its place across courses: the console makes a new window per
course, and each one used to open at (0, 0), 640x480, over the console."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest
from PySide6.QtCore import QRect, QSize
from PySide6.QtWidgets import QApplication, QWidget

from sim.course import load_course
from widgets.fpv_mirror import FpvMirror, FpvMirrorWindow, Placement, default_geometry

pytestmark = pytest.mark.gui

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def no_memory() -> Iterator[None]:
    FpvMirrorWindow.forget_placement()
    yield
    FpvMirrorWindow.forget_placement()


@pytest.fixture(scope="module")
def course():
    return load_course("practice")


def _window(qtbot, course) -> FpvMirrorWindow:
    window = FpvMirrorWindow(FpvMirror(course, lambda: None))  # no snapshot: no OpenGL needed
    qtbot.addWidget(window)
    return window


def test_the_next_mirror_window_opens_where_the_last_one_was_left(qtbot, course) -> None:
    console = QWidget()
    qtbot.addWidget(console)
    avail = QApplication.primaryScreen().availableGeometry()
    console.setGeometry(avail)  # a console filling the only screen
    console.show()
    first = _window(qtbot, course)
    first.show_on_screen(prefer_secondary=True)
    # One screen, shared with the console: not 640x480 at (0, 0) over it.
    geo = first.geometry()
    assert geo.topLeft() != avail.topLeft()
    assert geo.width() <= avail.width() // 2 and geo.height() <= avail.height() // 2
    assert avail.contains(geo)
    # The experimenter moves and resizes it, then the course ends.
    want = QRect(avail.left() + 50, avail.top() + 60, 500, 350)
    first.setGeometry(want)
    qtbot.waitUntil(lambda: FpvMirrorWindow.remembered is not None)
    qtbot.waitUntil(lambda: FpvMirrorWindow.remembered.geometry == want)
    first.close()
    second = _window(qtbot, course)
    screen = second.show_on_screen(prefer_secondary=True)
    assert second.geometry() == want
    assert screen.name() == FpvMirrorWindow.remembered.screen
    second.close()
    # A placement partly off the screen (a screen layout that changed) is pulled back onto it.
    off = QRect(avail.right() - 100, avail.top() + 10, 500, 350)
    FpvMirrorWindow.remembered = Placement(off, screen.name())
    third = _window(qtbot, course)
    third.show_on_screen()
    assert avail.contains(third.geometry()) and third.geometry().size() == QSize(500, 350)
    third.close()


def test_a_placement_before_the_window_is_shown_is_not_remembered(qtbot, course) -> None:
    window = _window(qtbot, course)
    window.resize(300, 200)  # the constructor's own sizing is not the experimenter's
    window.move(10, 10)
    assert FpvMirrorWindow.remembered is None
    window.show_on_screen()
    window.showFullScreen()
    qtbot.waitUntil(window.isFullScreen)
    before = FpvMirrorWindow.remembered
    window.close()  # a full-screen geometry is not kept as the window's size
    assert FpvMirrorWindow.remembered == before


def test_default_geometry_keeps_out_of_the_consoles_way() -> None:
    screen = QRect(0, 0, 1920, 1080)
    # A screen of its own (the participant's monitor): top-left at the natural size.
    assert default_geometry(screen, QSize(640, 480), None, shared=False) == QRect(0, 0, 640, 480)
    assert default_geometry(screen, QSize(4000, 480), None, shared=False).width() == 1920
    # Shared with a console filling the screen: at most half of it each way, bottom-right.
    r = default_geometry(QRect(0, 0, 800, 800), QSize(640, 480), screen, shared=True)
    assert r.width() <= 400 and r.height() <= 400
    assert r.width() / r.height() == pytest.approx(640 / 480, rel=0.02)
    assert r.right() > 700 and r.bottom() > 700 and r.topLeft() != screen.topLeft()
    # A console on the right half: the window goes to a free corner on the left.
    r = default_geometry(screen, QSize(640, 480), QRect(960, 0, 960, 1080), shared=True)
    assert r.right() < 960


SCRIPT = textwrap.dedent(
    """
    import sys
    from PySide6.QtCore import QRect
    from PySide6.QtWidgets import QApplication
    from sim.course import load_course
    from widgets.fpv_mirror import FpvMirror, FpvMirrorWindow

    app = QApplication(sys.argv)
    a, b = app.screens()
    course = load_course("practice")
    first = FpvMirrorWindow(FpvMirror(course, lambda: None))
    assert first.show_on_screen(prefer_secondary=True).name() == "B"  # no memory: secondary
    # The experimenter drags it onto the primary screen and resizes it.
    first.setGeometry(QRect(40, 30, 520, 390))
    app.processEvents()
    first.close()
    second = FpvMirrorWindow(FpvMirror(course, lambda: None))
    screen = second.show_on_screen(prefer_secondary=True)
    app.processEvents()
    print(screen.name(), second.screen().name(), second.geometry().getRect())
    """
)


def test_the_remembered_screen_wins_over_the_secondary_one(tmp_path: Path) -> None:
    config = {
        "synchronousWindowSystemEvents": True,
        "windowFrameMargins": False,
        "screens": [
            {"name": "A", "x": 0, "y": 0, "width": 1280, "height": 800, "logicalDpi": 96},
            {"name": "B", "x": 1280, "y": 0, "width": 1024, "height": 768, "logicalDpi": 96},
        ],
    }
    cfg = tmp_path / "screens.json"
    cfg.write_text(json.dumps(config))
    env = {**os.environ, "QT_QPA_PLATFORM": f"offscreen:configfile={cfg}"}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[-2] == "A A (40, 30, 520, 390)"
