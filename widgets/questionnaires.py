"""Participant-facing forms in large type: consent, demographics, NASA-TLX, SUS, final questions.

Each page collects its answers into the response dataclass of :mod:`study.records.questionnaires` and
emits ``submitted(response)``; the console stores it the moment it is emitted. A page cannot be
submitted incomplete: its submit button stays disabled until every required answer is given, and
the response is validated once more before it is emitted (a :class:`ResponseError` is shown on
the page, naming the item).

Nothing is preselected: a scale, a radio group or a choice box starts without an answer, so an
untouched item can never pass as an answer.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QFocusEvent
from PySide6.QtWidgets import (
    QAbstractButton,
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QFrame,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPlainTextEdit,
    QPushButton,
    QRadioButton,
    QScrollArea,
    QSizePolicy,
    QSpinBox,
    QStackedWidget,
    QTextBrowser,
    QVBoxLayout,
    QWidget,
)

from study.records.questionnaire_texts import QuestionnaireTexts, load_texts
from study.records.questionnaires import (
    AGE_RANGE,
    FINAL_OPTIONS,
    TLX_MARKS,
    Demographics,
    FinalResponse,
    ResponseError,
    SUSResponse,
    TLXResponse,
    tlx_pair_order,
)
from widgets import style

MARK_W_PX, MARK_H_PX = 34, 48  # a TLX mark: a finger's width on a touch screen


def _texts(texts: QuestionnaireTexts | None) -> QuestionnaireTexts:
    """The texts a page shows: the session's language, else the shipped English."""
    return texts if texts is not None else load_texts()


def _scrolled(inner: QWidget) -> QScrollArea:
    area = QScrollArea()
    area.setWidgetResizable(True)
    area.setFrameShape(QFrame.Shape.NoFrame)
    area.setWidget(inner)
    return area


def _big_button(text: str) -> QPushButton:
    b = QPushButton(text)
    b.setFont(style.participant_font(style.PARTICIPANT_FONT_PT, bold=True))
    b.setMinimumHeight(48)
    return b


class MarkScale(QWidget):
    """A 21-mark scale (0..100 in steps of 5) with its two anchors; no mark until one is clicked."""

    changed = Signal(int)

    def __init__(self, low: str, high: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.group = QButtonGroup(self)
        self.group.setExclusive(True)
        row = QHBoxLayout()
        row.setSpacing(2)
        for i, mark in enumerate(TLX_MARKS):
            b = QPushButton("")
            b.setCheckable(True)
            b.setFixedSize(MARK_W_PX, MARK_H_PX if i % 2 == 0 else MARK_H_PX - 12)
            b.setToolTip(str(mark))
            b.setAccessibleName(f"mark {mark}")
            b.setStyleSheet(
                f"QPushButton {{ border: 1px solid {style.BUTTON_BORDER_COLOR};"
                f" background: {style.BUTTON_BACKGROUND}; }}"
                f"QPushButton:checked {{ background: {style.ACCENT_COLOR};"
                f" border: 2px solid {style.ACCENT_BORDER_COLOR}; }}"
            )
            self.group.addButton(b, mark)
            row.addWidget(b, 0, Qt.AlignmentFlag.AlignBottom)
        row.addStretch(1)
        anchors = QHBoxLayout()
        lo, hi = QLabel(low), QLabel(high)
        anchors.addWidget(lo)
        anchors.addStretch(1)
        anchors.addWidget(hi)
        anchors_w = QWidget()
        anchors_w.setLayout(anchors)
        anchors_w.setFixedWidth((MARK_W_PX + 2) * len(TLX_MARKS))
        anchors.setContentsMargins(0, 0, 0, 0)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(row)
        layout.addWidget(anchors_w)
        self.group.idClicked.connect(self.changed.emit)

    def value(self) -> int | None:
        v = self.group.checkedId()
        return None if v < 0 else v

    def set_value(self, mark: int) -> None:
        button = self.group.button(mark)
        if button is None:
            raise ValueError(f"{mark} is not a mark of the scale")
        button.click()


class ChoiceRow(QWidget):
    """Exclusive choices as large radio buttons (nothing chosen at first)."""

    changed = Signal(str)

    def __init__(
        self,
        options: Sequence[tuple[str, str]],
        parent: QWidget | None = None,
        vertical: bool = False,
    ) -> None:
        super().__init__(parent)
        self.group = QButtonGroup(self)
        self._keys: dict[int, str] = {}
        layout = QVBoxLayout(self) if vertical else QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(8 if vertical else 22)  # large targets, far enough apart to hit
        for i, (key, label) in enumerate(options):
            b = QRadioButton(label)
            self.group.addButton(b, i)
            self._keys[i] = key
            layout.addWidget(b)
        if not vertical:
            layout.addStretch(1)
        self.group.idClicked.connect(lambda i: self.changed.emit(self._keys[i]))

    def value(self) -> str | None:
        i = self.group.checkedId()
        return None if i < 0 else self._keys[i]

    def choose(self, key: str) -> None:
        for i, k in self._keys.items():
            if k == key:
                self.group.button(i).click()
                return
        raise ValueError(f"no option {key!r}")

    def buttons(self) -> list[QAbstractButton]:
        return list(self.group.buttons())


# ----------------------------------------------------------------------------------------------
# Consent


class ConsentPage(QWidget):
    """The consent text of one version, an acceptance checkbox and the experimenter's initials.

    ``accepted(initials)`` when the experimenter records consent; ``declined(initials)`` when the
    participant does not consent (recorded too; the session cannot go on).
    """

    accepted = Signal(str)
    declined = Signal(str)

    def __init__(self, text: str, version: str, sha256: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        style.make_participant_facing(self)
        self.text = text
        self.version = version
        self.browser = QTextBrowser()
        self.browser.setMarkdown(text)
        self.browser.setOpenExternalLinks(False)
        self.version_label = QLabel(f"Consent text version {version} (sha256 {sha256[:12]}…)")
        self.version_label.setStyleSheet(f"color: {style.MUTED_COLOR}; font-size: 11pt;")
        self.check = QCheckBox(
            "The participant has read this information and consents to take part."
        )
        self.initials = QLineEdit()
        self.initials.setPlaceholderText("experimenter initials")
        self.initials.setMaxLength(8)
        self.initials.setMaximumWidth(320)
        self.accept_button = _big_button("Record consent")
        self.decline_button = QPushButton("Participant declines")
        self.accept_button.setEnabled(False)
        self.error = style.error_label()
        row = QHBoxLayout()
        row.addWidget(QLabel("Experimenter:"))
        row.addWidget(self.initials)
        row.addStretch(1)
        row.addWidget(self.decline_button)
        row.addWidget(self.accept_button)
        layout = QVBoxLayout(self)
        layout.addWidget(style.title_label("Informed consent"))
        layout.addWidget(self.browser, 1)
        layout.addWidget(self.version_label)
        layout.addWidget(self.check)
        layout.addLayout(row)
        layout.addWidget(self.error)
        self.check.toggled.connect(self._update)
        self.initials.textChanged.connect(self._update)
        self.accept_button.clicked.connect(self._accept)
        self.decline_button.clicked.connect(self._decline)

    def _update(self) -> None:
        self.accept_button.setEnabled(self.check.isChecked() and bool(self.initials.text().strip()))

    def _accept(self) -> None:
        if not (self.check.isChecked() and self.initials.text().strip()):
            style.show_error(self.error, "Tick the consent box and enter your initials first.")
            return
        self.accepted.emit(self.initials.text().strip())

    def _decline(self) -> None:
        if not self.initials.text().strip():
            style.show_error(self.error, "Enter your initials to record that consent was declined.")
            return
        self.declined.emit(self.initials.text().strip())


# ----------------------------------------------------------------------------------------------
# Demographics


class AgeBox(QSpinBox):
    """The age: a spin box that selects its text whenever it takes the focus, so digits typed
    replace the "–" shown before an answer (or an earlier answer) instead of joining it and
    being refused."""

    def focusInEvent(self, event: QFocusEvent) -> None:
        super().focusInEvent(event)
        QTimer.singleShot(0, self.selectAll)  # after Qt has placed the cursor


class DemographicsPage(QWidget):
    submitted = Signal(object)  # Demographics

    def __init__(
        self, parent: QWidget | None = None, *, texts: QuestionnaireTexts | None = None
    ) -> None:
        super().__init__(parent)
        style.make_participant_facing(self)
        self.text = _texts(texts).demographics
        self.age = AgeBox()
        self.age.setRange(AGE_RANGE[0] - 1, AGE_RANGE[1])
        self.age.setSpecialValueText("–")
        self.age.setValue(AGE_RANGE[0] - 1)
        self.age.setMinimumWidth(120)
        self.choices: dict[str, QComboBox] = {}
        form = QGridLayout()
        form.addWidget(QLabel(self.text.age), 0, 0)
        form.addWidget(self.age, 0, 1, Qt.AlignmentFlag.AlignLeft)
        for row, item in enumerate(self.text.choices, start=1):
            box = QComboBox()
            box.addItem("–", None)
            for opt in item.options:
                box.addItem(item.label(opt), opt)
            box.setMinimumWidth(280)
            self.choices[item.key] = box
            form.addWidget(QLabel(item.question), row, 0)
            form.addWidget(box, row, 1, Qt.AlignmentFlag.AlignLeft)
            box.currentIndexChanged.connect(self._update)
        self.age.valueChanged.connect(self._update)
        self.submit_button = _big_button("Submit")
        self.submit_button.setEnabled(False)
        self.error = style.error_label()
        layout = QVBoxLayout(self)
        layout.addWidget(style.title_label("About you"))
        layout.addLayout(form)
        layout.addStretch(1)
        layout.addWidget(self.error)
        layout.addWidget(self.submit_button, 0, Qt.AlignmentFlag.AlignRight)
        self.submit_button.clicked.connect(self._submit)

    def response(self) -> Demographics:
        age = self.age.value()
        answers = {k: box.currentData() for k, box in self.choices.items()}
        return Demographics(
            None if age < AGE_RANGE[0] else age,
            {k: v for k, v in answers.items() if v is not None},
            text=self.text.ref.as_dict(),
        )

    def _update(self) -> None:
        try:
            self.response().validate()
        except ResponseError:
            self.submit_button.setEnabled(False)
        else:
            self.submit_button.setEnabled(True)
            style.show_error(self.error, "")

    def _submit(self) -> None:
        resp = self.response()
        try:
            resp.validate()
        except ResponseError as exc:
            style.show_error(self.error, f"Please answer every question ({exc}).")
            return
        self.submitted.emit(resp)

    def fill(self, age: int, answers: dict[str, str]) -> None:
        """Set the answers (tests and screenshots)."""
        self.age.setValue(age)
        for k, v in answers.items():
            box = self.choices[k]
            box.setCurrentIndex(box.findData(v))


# ----------------------------------------------------------------------------------------------
# NASA-TLX


class TLXPage(QWidget):
    """The six ratings (with definitions), then the 15 pairwise comparisons in random order."""

    submitted = Signal(object)  # TLXResponse

    def __init__(
        self,
        interface_label: str,
        rng: np.random.Generator | None = None,
        parent: QWidget | None = None,
        *,
        texts: QuestionnaireTexts | None = None,
    ) -> None:
        super().__init__(parent)
        style.make_participant_facing(self)
        self.text = _texts(texts).tlx
        titles = {s.key: s.title for s in self.text.subscales}
        rng = rng if rng is not None else np.random.default_rng()
        self.pairs: list[tuple[str, str]] = tlx_pair_order(rng)
        self.stack = QStackedWidget()

        # Screen 1: ratings.
        ratings = QWidget()
        rl = QVBoxLayout(ratings)
        rl.addWidget(style.title_label(f"Workload: {interface_label}"))
        rl.addWidget(
            style.wrap_label(
                "Think of the two recorded runs you just flew. For each scale, click the mark "
                "that matches your experience."
            )
        )
        self.scales: dict[str, MarkScale] = {}
        for s in self.text.subscales:
            box = QFrame()
            box.setFrameShape(QFrame.Shape.StyledPanel)
            bl = QVBoxLayout(box)
            head = style.item_label(f"<b>{s.title}</b> — {s.question}")
            desc = style.wrap_label(s.description, color=style.MUTED_COLOR)
            desc.setFont(style.participant_font(style.PARTICIPANT_NOTE_PT))
            scale = MarkScale(s.low_anchor, s.high_anchor)
            scale.changed.connect(self._update)
            self.scales[s.key] = scale
            bl.addWidget(head)
            bl.addWidget(desc)
            bl.addWidget(scale)
            rl.addWidget(box)
        self.next_button = _big_button("Next: comparisons")
        self.next_button.setEnabled(False)
        rl.addWidget(self.next_button, 0, Qt.AlignmentFlag.AlignRight)
        self.stack.addWidget(_scrolled(ratings))

        # Screen 2: pairs.
        pairs_w = QWidget()
        pl = QVBoxLayout(pairs_w)
        pl.addWidget(style.title_label(f"Workload: {interface_label}"))
        pl.addWidget(style.wrap_label(f"{self.text.pair_prompt} {self.text.pair_instruction}"))
        grid = QGridLayout()
        self.pair_groups: list[QButtonGroup] = []
        for i, (a, b) in enumerate(self.pairs):
            group = QButtonGroup(self)
            for col, key in enumerate((a, b)):
                btn = QPushButton(titles[key])
                btn.setCheckable(True)
                btn.setMinimumHeight(52)
                btn.setMinimumWidth(270)
                btn.setStyleSheet(
                    f"QPushButton:checked {{ background: {style.ACCENT_COLOR};"
                    f" color: {style.ON_COLOR_TEXT}; }}"
                )
                # after the style sheet, which drops the page's inherited large type
                btn.setFont(style.participant_font(style.PARTICIPANT_CHOICE_PT))
                group.addButton(btn, col)
                grid.addWidget(btn, i, 1 + 2 * col)
            grid.addWidget(QLabel(f"{i + 1}."), i, 0)
            grid.addWidget(QLabel("or"), i, 2, Qt.AlignmentFlag.AlignCenter)
            group.idClicked.connect(self._update)
            self.pair_groups.append(group)
        pl.addLayout(grid)
        self.back_button = QPushButton("Back to the ratings")
        self.submit_button = _big_button("Submit")
        self.submit_button.setEnabled(False)
        self.error = style.error_label()
        row = QHBoxLayout()
        row.addWidget(self.back_button)
        row.addStretch(1)
        row.addWidget(self.submit_button)
        pl.addWidget(self.error)
        pl.addLayout(row)
        pl.addStretch(1)
        self.stack.addWidget(_scrolled(pairs_w))

        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.stack)
        self.next_button.clicked.connect(lambda: self.stack.setCurrentIndex(1))
        self.back_button.clicked.connect(lambda: self.stack.setCurrentIndex(0))
        self.submit_button.clicked.connect(self._submit)

    def ratings(self) -> dict[str, int | None]:
        return {k: s.value() for k, s in self.scales.items()}

    def choices(self) -> list[str | None]:
        out: list[str | None] = []
        for (a, b), group in zip(self.pairs, self.pair_groups, strict=True):
            i = group.checkedId()
            out.append(None if i < 0 else (a, b)[i])
        return out

    def _update(self) -> None:
        self.next_button.setEnabled(all(v is not None for v in self.ratings().values()))
        complete = all(c is not None for c in self.choices())
        self.submit_button.setEnabled(complete and self.next_button.isEnabled())

    def response(self) -> TLXResponse:
        chosen = self.choices()
        return TLXResponse(
            ratings=self.ratings(),
            pairs_shown=[tuple(p) for p in self.pairs],
            choices=[c for c in chosen if c is not None],
            text=self.text.ref.as_dict(),
        )

    def _submit(self) -> None:
        resp = self.response()
        try:
            resp.validate()
        except ResponseError as exc:
            style.show_error(self.error, f"Please answer every item ({exc}).")
            return
        self.submitted.emit(resp)

    def choose_pair(self, index: int, key: str) -> None:
        a, _b = self.pairs[index]
        self.pair_groups[index].button(0 if key == a else 1).click()


# ----------------------------------------------------------------------------------------------
# SUS


class SUSPage(QWidget):
    submitted = Signal(object)  # SUSResponse

    def __init__(
        self,
        interface_label: str,
        parent: QWidget | None = None,
        *,
        texts: QuestionnaireTexts | None = None,
    ) -> None:
        super().__init__(parent)
        self.text = _texts(texts).sus
        low, high = self.text.anchors
        style.make_participant_facing(self)
        inner = QWidget()
        il = QVBoxLayout(inner)
        il.addWidget(style.title_label(f"Usability: {interface_label}"))
        il.addWidget(
            style.wrap_label(self.text.instruction.format(low=low.lower(), high=high.lower()))
        )
        self.items: list[ChoiceRow] = []
        grid = QGridLayout()
        # The statements take the width (a narrow column wrapped them into three lines on a
        # full screen); the five choices keep theirs.
        grid.setColumnStretch(0, 3)
        grid.setColumnStretch(1, 2)
        for i, text in enumerate(self.text.items):
            label = style.item_label(f"{i + 1}. {text}")
            row = ChoiceRow([(str(v), str(v)) for v in range(1, 6)])
            row.changed.connect(self._update)
            self.items.append(row)
            grid.addWidget(label, i, 0)
            grid.addWidget(row, i, 1)
        il.addLayout(grid)
        anchors = QLabel(f"1 = {low}   …   5 = {high}")
        anchors.setStyleSheet(f"color: {style.MUTED_COLOR};")
        # its own style sheet drops the page's type
        anchors.setFont(style.participant_font(style.PARTICIPANT_NOTE_PT))
        il.addWidget(anchors)
        self.submit_button = _big_button("Submit")
        self.submit_button.setEnabled(False)
        self.error = style.error_label()
        il.addWidget(self.error)
        il.addWidget(self.submit_button, 0, Qt.AlignmentFlag.AlignRight)
        il.addStretch(1)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(_scrolled(inner))
        self.submit_button.clicked.connect(self._submit)

    def answers(self) -> list[int | None]:
        return [None if (v := r.value()) is None else int(v) for r in self.items]

    def _update(self) -> None:
        self.submit_button.setEnabled(all(a is not None for a in self.answers()))

    def _submit(self) -> None:
        resp = SUSResponse(self.answers(), text=self.text.ref.as_dict())
        try:
            resp.validate()
        except ResponseError as exc:
            style.show_error(self.error, f"Please answer every statement ({exc}).")
            return
        self.submitted.emit(resp)

    def answer(self, item: int, value: int) -> None:
        self.items[item].choose(str(value))


# ----------------------------------------------------------------------------------------------
# Final questions


class FinalPage(QWidget):
    submitted = Signal(object)  # FinalResponse

    def __init__(
        self, parent: QWidget | None = None, *, texts: QuestionnaireTexts | None = None
    ) -> None:
        super().__init__(parent)
        style.make_participant_facing(self)
        self.text = _texts(texts).final
        options = [(k, self.text.options[k]) for k in FINAL_OPTIONS]
        self.preference = ChoiceRow(options, vertical=True)
        self.sickness = ChoiceRow(options, vertical=True)
        self.comments = QPlainTextEdit()
        self.comments.setPlaceholderText("optional")
        self.comments.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.submit_button = _big_button("Submit")
        self.submit_button.setEnabled(False)
        self.error = style.error_label()
        layout = QVBoxLayout(self)
        layout.addWidget(style.title_label("Last questions"))
        layout.addWidget(style.item_label(f"<b>{self.text.questions['preference']}</b>"))
        layout.addWidget(self.preference)
        layout.addWidget(style.item_label(f"<b>{self.text.questions['more_sickness']}</b>"))
        layout.addWidget(self.sickness)
        layout.addWidget(style.item_label(f"<b>{self.text.questions['comments']}</b>"))
        layout.addWidget(self.comments, 1)
        layout.addWidget(self.error)
        layout.addWidget(self.submit_button, 0, Qt.AlignmentFlag.AlignRight)
        self.preference.changed.connect(self._update)
        self.sickness.changed.connect(self._update)
        self.submit_button.clicked.connect(self._submit)

    def response(self) -> FinalResponse:
        return FinalResponse(
            self.preference.value(),
            self.sickness.value(),
            self.comments.toPlainText().strip(),
            text=self.text.ref.as_dict(),
        )

    def _update(self) -> None:
        self.submit_button.setEnabled(
            self.preference.value() is not None and self.sickness.value() is not None
        )

    def _submit(self) -> None:
        resp = self.response()
        try:
            resp.validate()
        except ResponseError as exc:
            style.show_error(self.error, f"Please answer both questions ({exc}).")
            return
        self.submitted.emit(resp)
