"""Shared look of the console: colours, the participant-facing large type, small helpers."""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QEvent, QObject, Qt
from PySide6.QtGui import QColor, QFont
from PySide6.QtWidgets import QLabel, QWidget

from core import palette

# ---- The palette: every colour the console draws with (widgets/ and app/ name a role here,
# never a value; tests/test_palette.py checks it).

# Status: ok, something to wait for or look at, a fault (stale device, failed check, blocked).
OK_COLOR = "#1e8a3c"
WARN_COLOR = "#a05a00"  # amber text
DEGRADED_COLOR = "#c77700"  # amber badge: a device delivering below its nominal rate
FAULT_COLOR = "#c62828"
MUTED_COLOR = "#777777"  # secondary text, a paused device
INFO_COLOR = "#555555"  # an informational verdict (neither pass nor fail)
ACCENT_COLOR = "#1f5fbf"  # in progress, a chosen answer
ACCENT_BORDER_COLOR = "#0b2f66"

# Text and backgrounds.
TEXT_COLOR = "#000000"
ON_COLOR_TEXT = "#ffffff"  # text on a coloured badge or button
BACKGROUND = "#ffffff"  # maps and plots
VIDEO_BACKGROUND = "#000000"  # around the FPV image
VIDEO_TEXT_COLOR = "#c8c8c8"  # the FPV mirror's message before the first frame
HIGHLIGHT_BACKGROUND = "#fff2c4"  # the current step of the outline
BUTTON_BACKGROUND = "#f4f4f4"
BUTTON_BORDER_COLOR = "#555555"

# The interfaces: the figures' colours (core/palette.py), and one for a step of neither.
INTERFACE_COLORS: dict[str, str] = {str(k): v for k, v in palette.INTERFACE_COLORS.items()}
NO_INTERFACE_COLOR = "#444444"

# Plot series (calibration signals) and reference lines (deadzones).
SERIES_COLORS = ("#1b6ac9", "#c93c1b")
REFERENCE_LINE_COLOR = "#999999"

# The monitor's map. Agent states: 0 connected, 1 disconnected, 2 crashed.
AGENT_COLORS = ("#2b7bff", "#ff9f1c", "#d62828")
FOCAL_COLOR = "#111111"
STAR_COLOR = "#f2c200"
STAR_DONE_COLOR = "#c8c8c8"
WALL_COLOR = "#555555"
GATE_COLOR = "#e25d12"
TRAIL_COLOR = "#7a3db8"
FINISH_COLOR = "#111111"  # the finish line: dark with light dashes, like a chequered flag
FINISH_DASH_COLOR = "#ffffff"
MAP_GRID_COLOR = "#ececec"

# The monitor's command bars.
COMMAND_BAR_COLOR = "#4a6fa5"
RHO_COLOR = "#6a9a5b"  # the spacing bar of the monitor and its track
RHO_TRACK_COLOR = "#eef4ec"
RHO_TICK_COLOR = "#9fb898"
BAR_GRID_COLOR = "#dddddd"
BAR_ZERO_COLOR = "#444444"
BAR_DIVIDER_COLOR = "#cccccc"
BAR_TEXT_COLOR = "#222222"

COMMAND_LABELS = ("fwd", "lat", "vert", "yaw", "ρ*")
COMMAND_UNITS = ("m/s", "m/s", "m/s", "°/s", "m")

PARTICIPANT_FONT_PT = 18  # questionnaires and consent: large type (items at 18 pt or more)
PARTICIPANT_VIEW_PT = 20  # the participant's own view (widgets.participant_view)
PARTICIPANT_NOTE_PT = 16  # definitions and anchors under an item
PARTICIPANT_TITLE_PT = 24
PARTICIPANT_CHOICE_PT = 20  # the TLX pair buttons: the whole answer is the button's text
PARTICIPANT_ITEM = "participantItem"  # the property marking an item's text (a question)
PARTICIPANT_INDICATOR_PX = 26  # check boxes and radio buttons a participant clicks
# On the page, not on each button: a style sheet set on a widget itself drops the font it
# inherits (the page's large type), one set on an ancestor does not.
PARTICIPANT_STYLESHEET = (
    "QCheckBox::indicator, QRadioButton::indicator {"
    f" width: {PARTICIPANT_INDICATOR_PX}px; height: {PARTICIPANT_INDICATOR_PX}px; }}"
    " QCheckBox, QRadioButton { spacing: 10px; }"
)


def participant_font(point_size: int = PARTICIPANT_FONT_PT, bold: bool = False) -> QFont:
    f = QFont()
    f.setPointSize(point_size)
    f.setBold(bold)
    return f


def make_participant_facing(widget: QWidget) -> None:
    """Large type and large click targets (check boxes, radio buttons) for a page the
    participant reads and answers."""
    widget.setFont(participant_font())
    widget.setStyleSheet(PARTICIPANT_STYLESHEET)
    widget.setProperty("participantFacing", True)


class _FontKeeper(QObject):
    """Gives a page's widgets their fonts again whenever the page is shown (see
    :func:`reparent_keeping_fonts`)."""

    def __init__(self, page: QWidget, explicit: dict[QWidget, QFont]) -> None:
        super().__init__(page)
        self.explicit = explicit

    def settle(self, page: QWidget) -> None:
        for child in page.findChildren(QWidget, options=Qt.FindChildOption.FindDirectChildrenOnly):
            font = self.explicit.get(child, QFont(page.font()))
            if child.font() != font:
                child.setFont(font)
            self.settle(child)

    def eventFilter(self, obj: QObject, event: QEvent) -> bool:
        if event.type() == QEvent.Type.Show and isinstance(obj, QWidget):
            self.settle(obj)
        return False


def reparent_keeping_fonts(
    page: QWidget, attach: Callable[[], object], point_size: int = 0
) -> None:
    """Put ``page`` in a new parent (``attach()`` does it) without losing its large type.

    Qt (6.12 at least) gives every descendant of a widget with a style sheet the application's
    font when the widget is reparented, and again when it is first shown (polished) under its
    new parent: the participant's 18 pt questionnaire came out in 9 pt in the console. The
    fonts set on the page's widgets are noted before its first reparenting; after each one, and
    whenever the page is shown, every descendant gets again its own font or its parent's.
    ``point_size`` (when not 0) is the page's new base type."""
    keeper = next((c for c in page.children() if isinstance(c, _FontKeeper)), None)
    if keeper is None:
        explicit = {
            w: QFont(w.font())
            for w in page.findChildren(QWidget)
            if w.testAttribute(Qt.WidgetAttribute.WA_SetFont)
        }
        keeper = _FontKeeper(page, explicit)
        page.installEventFilter(keeper)  # a child of the page: found again next time
    attach()
    if point_size:
        page.setFont(participant_font(point_size))
    keeper.settle(page)


def item_label(text: str) -> QLabel:
    """The text of a questionnaire item (a statement, a question): wrapped, in the page's large
    type, marked :data:`PARTICIPANT_ITEM`."""
    label = QLabel(text)
    label.setWordWrap(True)
    label.setProperty(PARTICIPANT_ITEM, True)
    return label


def title_label(text: str, point_size: int = PARTICIPANT_TITLE_PT) -> QLabel:
    label = QLabel(text)
    label.setFont(participant_font(point_size, bold=True))
    label.setWordWrap(True)
    return label


def wrap_label(text: str, point_size: int | None = None, color: str | None = None) -> QLabel:
    label = QLabel(text)
    label.setWordWrap(True)
    if point_size is not None:
        label.setFont(participant_font(point_size))
    if color is not None:
        label.setStyleSheet(f"color: {color};")
    return label


def error_label() -> QLabel:
    """A label for validation messages (red, hidden while empty)."""
    label = QLabel("")
    label.setWordWrap(True)
    label.setStyleSheet(f"color: {FAULT_COLOR}; font-weight: bold;")
    label.setVisible(False)
    return label


def show_error(label: QLabel, text: str) -> None:
    label.setText(text)
    label.setVisible(bool(text))


def qcolor(hex_color: str, alpha: int = 255) -> QColor:
    c = QColor(hex_color)
    c.setAlpha(alpha)
    return c


def _luminance(hex_color: str) -> float:
    """WCAG 2 relative luminance of ``#rrggbb``."""

    def channel(c: int) -> float:
        s = c / 255.0
        return s / 12.92 if s <= 0.04045 else ((s + 0.055) / 1.055) ** 2.4

    h = hex_color.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) for i in (0, 2, 4))
    return 0.2126 * channel(r) + 0.7152 * channel(g) + 0.0722 * channel(b)


def contrast(a: str, b: str) -> float:
    """WCAG 2 contrast ratio of two ``#rrggbb`` colours (1 to 21)."""
    la, lb = sorted((_luminance(a), _luminance(b)), reverse=True)
    return (la + 0.05) / (lb + 0.05)


def text_on(background: str) -> str:
    """:data:`ON_COLOR_TEXT` (white) or :data:`TEXT_COLOR` (black) on ``background``, whichever
    reads better: the interface badges' orange takes black, the fault red white."""
    if contrast(ON_COLOR_TEXT, background) >= contrast(TEXT_COLOR, background):
        return ON_COLOR_TEXT
    return TEXT_COLOR


def readable_on_white(color: str, ratio: float = 4.5) -> str:
    """``color`` darkened (towards black, keeping its hue) until text in it on white reaches
    ``ratio`` (WCAG AA for body text), for the interface colours written as text."""
    h = color.lstrip("#")
    rgb = [int(h[i : i + 2], 16) for i in (0, 2, 4)]
    for step in range(101):
        f = 1.0 - step / 100.0
        out = "#" + "".join(f"{round(c * f):02x}" for c in rgb)
        if contrast(out, "#ffffff") >= ratio:
            return out
    return TEXT_COLOR
