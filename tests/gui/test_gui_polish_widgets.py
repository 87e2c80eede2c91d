"""Widget polish a participant or the experimenter reported: outline names cut off, small
questionnaire targets, the spacing bar and the finish line of the monitor, the replay's pause
button."""

from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QRect, Qt
from PySide6.QtGui import QFontMetrics
from PySide6.QtWidgets import QStyle, QStyleOptionButton, QVBoxLayout, QWidget

from sim.config import RHO_MAX, RHO_MIN
from sim.course import load_course
from sim.progress import RunProgress
from study.records.participants import ResultsRoot
from widgets import style
from widgets.models import SessionModel
from widgets.monitor import CommandBars, MonitorFrame, MonitorView, command_bars
from widgets.outline import SessionOutline
from widgets.questionnaires import ConsentPage, FinalPage, SUSPage, TLXPage
from widgets.replay import ReplayView

pytestmark = pytest.mark.gui

DOCK_MIN_PX = 290  # app/main_window.py: the outline dock's minimum width


# ---- outline ------------------------------------------------------------------------------------


def test_outline_step_names_wrap_instead_of_scrolling_sideways(qtbot, tmp_path) -> None:
    p = ResultsRoot(tmp_path).register("P01", seed=1, synthetic=True)
    model = SessionModel()
    host = QWidget()
    outline = SessionOutline(model)
    QVBoxLayout(host).addWidget(outline)
    qtbot.addWidget(host)
    host.resize(DOCK_MIN_PX, 900)
    host.show()
    model.set_participant(p)
    qtbot.waitExposed(host)
    lst = outline.list
    assert lst.horizontalScrollBarPolicy() == Qt.ScrollBarPolicy.ScrollBarAlwaysOff
    assert not lst.horizontalScrollBar().isVisible()
    assert lst.horizontalScrollBar().maximum() == 0  # nothing hidden to the right
    viewport = lst.viewport().width()
    long_items = 0
    for i in range(lst.count()):
        item = lst.item(i)
        rect = lst.visualItemRect(item)
        assert rect.right() <= viewport, item.text()
        fm = QFontMetrics(item.font())
        one_line = fm.horizontalAdvance(item.text())
        if one_line > viewport - 8:  # too long for one line: it takes more lines, in full
            long_items += 1
            need = fm.boundingRect(
                QRect(0, 0, rect.width() - 6, 10_000), Qt.TextFlag.TextWordWrap, item.text()
            )
            assert rect.height() >= need.height() > fm.height(), item.text()
        if item.data(Qt.ItemDataRole.UserRole):
            assert item.toolTip() and item.toolTip() in item.text()  # the full name, on hover
    assert long_items >= 2  # "... practice traversal (not recorded)" of both blocks


# ---- questionnaires -----------------------------------------------------------------------------

MIN_INDICATOR_PX = 24


def _indicator(button, element: QStyle.SubElement) -> QRect:
    opt = QStyleOptionButton()
    button.initStyleOption(opt)
    return button.style().subElementRect(element, opt, button)


def test_consent_checkbox_and_sus_radio_buttons_are_large(qtbot) -> None:
    consent = ConsentPage("# Info\n\ntext", "consent_v9", "ab" * 32)
    sus = SUSPage("Body motion")
    final = FinalPage()
    for w in (consent, sus, final):
        qtbot.addWidget(w)
        w.show()
    check = consent.check
    metric = check.style().pixelMetric(QStyle.PixelMetric.PM_IndicatorWidth, None, check)
    assert metric >= MIN_INDICATOR_PX
    r = _indicator(check, QStyle.SubElement.SE_CheckBoxIndicator)
    assert min(r.width(), r.height()) >= MIN_INDICATOR_PX
    assert check.sizeHint().height() >= MIN_INDICATOR_PX
    radios = [b for row in sus.items for b in row.buttons()] + final.preference.buttons()
    for b in radios:
        r = _indicator(b, QStyle.SubElement.SE_RadioButtonIndicator)
        assert min(r.width(), r.height()) >= MIN_INDICATOR_PX
        assert b.font().pointSize() >= style.PARTICIPANT_FONT_PT
    # the large indicators are painted, not only laid out: the 26 px circle's outline is there
    sus.resize(1100, 800)
    b = sus.items[0].buttons()[0]
    img = b.grab().toImage()
    r = _indicator(b, QStyle.SubElement.SE_RadioButtonIndicator)
    dark = [
        (x, y)
        for x in range(img.width())
        for y in range(img.height())
        if img.pixelColor(x, y).lightness() < 200 and r.contains(QPoint(x, y))
    ]
    xs, ys = [x for x, _ in dark], [y for _, y in dark]
    assert max(xs) - min(xs) >= MIN_INDICATOR_PX - 4 and max(ys) - min(ys) >= MIN_INDICATOR_PX - 4


def test_tlx_pair_buttons_use_large_type(qtbot) -> None:
    page = TLXPage("Body motion", np.random.default_rng(3))
    qtbot.addWidget(page)
    page.show()
    for group in page.pair_groups:
        for b in group.buttons():
            assert b.font().pointSize() >= style.PARTICIPANT_FONT_PT
            assert b.minimumHeight() >= 48
            assert b.width() >= QFontMetrics(b.font()).horizontalAdvance(b.text())


# ---- monitor ------------------------------------------------------------------------------------


def _frame(course, rho: float) -> MonitorFrame:
    st = np.asarray(course.start_position)
    return MonitorFrame(
        t=1.0,
        pos=st + np.array([[0.0, 0, 0], [2, 1, 0]]),
        status=np.zeros(2, int),
        focal=0,
        heading_deg=course.start_heading_deg,
        centroid=st,
        u=np.array([5.0, -2.0, 1.0, 10.0, rho]),
        progress=RunProgress.of_course(course),
    )


def test_the_spacing_bar_grows_up_from_the_bottom_of_its_own_scale(qtbot) -> None:
    bars = CommandBars()
    qtbot.addWidget(bars)
    bars.resize(300, 180)
    tops = []
    for rho in (RHO_MIN, 2.0, 3.0, RHO_MAX):
        u = np.array([0, 0, 0, 0, rho])
        bars.set_values(command_bars(u), u)
        top, bottom, mid, _half = bars._axes()
        r = bars.bar_rect(4)
        assert r.bottom() == pytest.approx(bottom)  # anchored at 1 m, the bottom
        assert r.height() == pytest.approx((rho - RHO_MIN) / (RHO_MAX - RHO_MIN) * (bottom - top))
        tops.append(r.top())
    assert tops == sorted(tops, reverse=True)  # more spacing: a taller bar, upward
    # The velocity bars keep their shared zero line, which does not run through the spacing
    # slot: a 2 m spacing (the bar below the middle) cannot read as a negative command.
    u = np.array([5.0, -5.0, 0, 0, 2.0])
    bars.set_values(command_bars(u), u)
    _top, bottom, mid, _half = bars._axes()
    assert bars.bar_rect(0).bottom() == pytest.approx(mid)
    assert bars.bar_rect(1).top() == pytest.approx(mid)
    img = bars.grab().toImage()
    x = int(bars.bar_rect(4).center().x())
    assert img.pixelColor(x, int(mid)).name() != style.BAR_ZERO_COLOR
    assert (
        img.pixelColor(int(bars.bar_rect(2).center().x()), int(mid)).name() == style.BAR_ZERO_COLOR
    )
    assert img.pixelColor(x, int(bottom) - 2).name() == style.RHO_COLOR


def test_the_monitor_draws_the_finish_line(qtbot) -> None:
    course = load_course("course1")  # finish at (128, 62), normal +y, between x = 120 and 136
    view = MonitorView(course)
    qtbot.addWidget(view)
    view.resize(1100, 650)
    view.show_frame(_frame(course, 3.0))
    seg = view.view.finish_segment
    assert seg is not None
    assert sorted(seg[:, 0]) == pytest.approx([120.0, 136.0]) and np.allclose(seg[:, 1], 62.0)
    img = view.view.grab().toImage()
    finish = 0
    for f in np.linspace(0.1, 0.9, 17):
        x, y = seg[0] + f * (seg[1] - seg[0])
        q = view.view.to_px(float(x), float(y))
        names = {img.pixelColor(int(q.x()), int(q.y()) + dy).name() for dy in (-2, -1, 0, 1, 2)}
        finish += style.FINISH_COLOR in names
    assert finish >= 15  # the dark line (under its light dashes) all along the corridor
    # elsewhere in the corridor, short of the finish, nothing of it
    q = view.view.to_px(128.0, 55.0)
    assert img.pixelColor(int(q.x()), int(q.y())).name() != style.FINISH_COLOR


# ---- replay -------------------------------------------------------------------------------------


def test_the_play_pause_button_shows_an_icon_and_a_word_in_both_states(qtbot, logged_run) -> None:
    view = ReplayView()
    qtbot.addWidget(view)
    view.open(logged_run)
    button = view.play_button

    def renders(text: str) -> bool:
        fm = QFontMetrics(button.font())
        return bool(text.strip()) and all(fm.inFontUcs4(ord(c)) for c in text)

    assert not view.timer.isActive()
    assert not button.icon().isNull() and renders(button.text()) and "Play" in button.text()
    play_key = button.icon().cacheKey()
    button.click()
    assert view.timer.isActive()
    assert not button.icon().isNull() and renders(button.text()) and "Pause" in button.text()
    assert button.icon().cacheKey() != play_key  # the pause icon, not the play one again
    button.click()
    assert not view.timer.isActive() and "Play" in button.text()
