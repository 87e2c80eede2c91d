"""The transmitter set-up page: find which channel carries each control, show it, save it.

The page is a view of :class:`devices.transmitter.setup.TxSetup` (the Qt-free model does the detection)
fed from any transmitter source (``latest() -> TransmitterSample | None``: the running
:class:`~devices.transmitter.taranis.TaranisTransmitter`, or a simulated twin). It polls the source on its
own timer (30 Hz, while shown), feeds each new sample to the model and redraws: the step and its
prompt ("Move the right stick fully right and hold it"), what the model is waiting for, one bar
per HID axis (X..Dial, channels 1-8: the live value) with the control found on it, and, at the end, the map with
any problem (a knob that never moved is named). **Save** writes the map into the lab settings
file's ``[devices.transmitter.channels]`` (``study.labsettings.save_section``, atomic) and emits
``finished(ChannelMap)``; without a settings file the button reads **Use this map** and only
emits. **Start again** restarts, **Try this step again** restarts a step that timed out,
**Cancel** emits ``cancelled()``.

The step count explains itself: a list of the six steps shows which are done and how (the rest
pose is recorded by itself, as soon as every channel has held still for the model's
``rest_s``, so the page often opens with step 1 already done, and says so). Each bar's value
is printed beside it, never on it.

Laptop mode (the source is the keyboard's :class:`~devices.twins.simulated.VirtualSticks`, or any
source with ``bindings``): the page names the keys that act as the sticks, read from the
source's bindings, and for each step the key to hold. A source that can put its controls back
(``positions()`` and ``restore()``, as the virtual sticks do) is put back where the page found
it when the set-up ends: on **Cancel**, on a **Save** (the set-up's test movements are not the
participant's: turning the knob fully clockwise must not leave the spacing at 5 m), and when
the dialog around the page is closed. A radio's own sticks are the experimenter's to put back.

Embedding (the console's start screen)::

    page = TxSetupPage(rig_transmitter, settings_path=Path("lab.toml"))
    page.finished.connect(lambda channels: ...)  # e.g. rebuild the rig with the new map
    page.cancelled.connect(...)
    stack.addWidget(page)  # the timer runs while the page is shown

A save that fails (a read-only file, a settings file with an error) is shown on the page and
emits nothing, so nothing is lost and the experimenter can try again.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, cast

from PySide6.QtCore import QTimer, Signal
from PySide6.QtGui import QHideEvent, QShowEvent
from PySide6.QtWidgets import (
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from core.errors import ConfigError
from devices.common.base import TransmitterSample
from devices.model.channels import AXIS_NAMES, ChannelMap
from devices.transmitter.setup import REST, SetupResult, TxSetup
from widgets import style

log = logging.getLogger(__name__)

POLL_HZ = 30
CHANNELS_SECTION = ("devices", "transmitter", "channels")


class TransmitterFeed(Protocol):
    def latest(self) -> TransmitterSample | None: ...


class RestorableFeed(Protocol):
    """A source whose controls can be put back (the keyboard's virtual sticks)."""

    def positions(self) -> dict[str, float]: ...

    def restore(self, positions: dict[str, float]) -> None: ...


# What each step asks of the keyboard, per control: the binding of its positive direction.
_STEP_WORDS = {
    "forward": "right stick forward",
    "lateral": "right stick right",
    "throttle": "throttle up",
    "yaw": "left stick right",
    "knob": "knob clockwise",
}


class TxSetupPage(QWidget):
    """The set-up page (see the module docstring for how to embed it)."""

    finished = Signal(object)  # ChannelMap: saved (or accepted without a settings file)
    cancelled = Signal()

    def __init__(
        self,
        source: TransmitterFeed,
        *,
        settings_path: Path | str | None = None,
        setup: TxSetup | None = None,
        clock: Callable[[], float] = time.monotonic,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.source = source
        self.settings_path = Path(settings_path) if settings_path is not None else None
        self.setup = setup or TxSetup()
        self._clock = clock
        self._last_t: float | None = None
        self.result: SetupResult | None = None
        self.bindings = getattr(source, "bindings", None)  # laptop mode: the keyboard's keys
        self._before: dict[str, float] | None = None  # the controls as the page found them
        self._remember_controls()

        lay = QVBoxLayout(self)
        lay.addWidget(style.title_label("Transmitter set-up", 18))
        self.step_label = QLabel("")
        self.step_label.setStyleSheet(f"color: {style.MUTED_COLOR};")
        lay.addWidget(self.step_label)
        self.steps_label = QLabel("")
        self.steps_label.setWordWrap(True)
        lay.addWidget(self.steps_label)
        self.keys_label = style.wrap_label("", color=style.MUTED_COLOR)
        self.keys_label.setVisible(self.bindings is not None)
        if self.bindings is not None:
            self.keys_label.setText(
                "Laptop mode: the keyboard is the transmitter. Keys: "
                + "; ".join(self.bindings.lines())
                + "."
            )
        lay.addWidget(self.keys_label)
        self.prompt = style.wrap_label("", 16)
        lay.addWidget(self.prompt)
        self.hint = style.wrap_label("", color=style.MUTED_COLOR)
        lay.addWidget(self.hint)
        self.status = style.wrap_label("")
        lay.addWidget(self.status)

        grid = QGridLayout()
        self.bars: list[QProgressBar] = []
        self.values: list[QLabel] = []  # each bar's value, beside the bar
        self.assigned: list[QLabel] = []
        for i, name in enumerate(AXIS_NAMES):
            grid.addWidget(QLabel(f"{name} (channel {i + 1})"), i, 0)
            bar = QProgressBar()
            bar.setRange(-100, 100)
            bar.setValue(0)
            bar.setTextVisible(False)  # a style may draw the text on the bar: it goes beside
            grid.addWidget(bar, i, 1)
            value = QLabel("0")
            value.setMinimumWidth(value.fontMetrics().horizontalAdvance("-100") + 8)
            grid.addWidget(value, i, 2)
            found = QLabel("")
            grid.addWidget(found, i, 3)
            self.bars.append(bar)
            self.values.append(value)
            self.assigned.append(found)
        grid.setColumnStretch(1, 1)
        lay.addLayout(grid)

        self.result_label = QLabel("")
        self.result_label.setStyleSheet("font-family: monospace;")
        self.result_label.setWordWrap(True)
        lay.addWidget(self.result_label)
        self.error = style.error_label()
        lay.addWidget(self.error)

        row = QHBoxLayout()
        self.restart_button = QPushButton("Start again")
        self.retry_button = QPushButton("Try this step again")
        save_text = "Save to lab settings" if self.settings_path else "Use this map"
        self.save_button = QPushButton(save_text)
        self.cancel_button = QPushButton("Cancel")
        for b in (self.restart_button, self.retry_button, self.save_button, self.cancel_button):
            row.addWidget(b)
        lay.addLayout(row)
        lay.addStretch(1)
        self.restart_button.clicked.connect(self.restart)
        self.retry_button.clicked.connect(self.retry)
        self.save_button.clicked.connect(self.save)
        self.cancel_button.clicked.connect(self.cancel)

        self.timer = QTimer(self)
        self.timer.setInterval(int(1000 / POLL_HZ))
        self.timer.timeout.connect(self.poll)
        self.refresh()

    # -- driving -------------------------------------------------------------------------------

    def showEvent(self, event: QShowEvent) -> None:
        super().showEvent(event)
        if not event.spontaneous():
            self._remember_controls()
        self.timer.start()

    def hideEvent(self, event: QHideEvent) -> None:
        self.timer.stop()
        if not event.spontaneous():  # closed (not minimised): the controls go back
            self.restore_controls()
        super().hideEvent(event)

    def _remember_controls(self) -> None:
        if self._before is None and hasattr(self.source, "positions"):
            self._before = dict(cast("RestorableFeed", self.source).positions())

    def restore_controls(self) -> bool:
        """Put the source's controls back where the page found them (a source that cannot:
        nothing). True when they were put back; once per showing."""
        before, self._before = self._before, None
        if before is None or not hasattr(self.source, "restore"):
            return False
        cast("RestorableFeed", self.source).restore(before)
        log.info("transmitter set-up: the keyboard's controls are back where they were")
        return True

    def cancel(self) -> None:
        """Put the controls back and emit ``cancelled``."""
        self.restore_controls()
        self.cancelled.emit()

    def poll(self) -> None:
        """Feed the source's newest sample (once per sample) and redraw."""
        sample = self.source.latest()
        if sample is not None and sample.t != self._last_t and len(sample.axes) == len(AXIS_NAMES):
            self._last_t = sample.t
            self.setup.feed(sample.t, sample.axes)
        self.setup.check_timeout(self._clock())
        self.refresh()

    def restart(self) -> None:
        self.setup.restart()
        self.result = None
        style.show_error(self.error, "")
        self.refresh()

    def retry(self) -> None:
        self.setup.retry()
        self.refresh()

    def save(self) -> None:
        """Save the map (when a settings file is named) and emit ``finished``."""
        if self.result is None:
            return
        channels = self.result.channels
        if self.settings_path is not None:
            from study.labsettings import save_section

            try:
                save_section(self.settings_path, CHANNELS_SECTION, channels.to_dict())
            except (ConfigError, OSError) as exc:
                log.warning("transmitter set-up: cannot save %s: %s", self.settings_path, exc)
                style.show_error(self.error, f"Not saved: {exc}")
                return
            style.show_error(self.error, "")
            self.status.setText(f"Saved to {self.settings_path}")
        self.restore_controls()
        self.finished.emit(channels)

    # -- drawing -------------------------------------------------------------------------------

    def _key_hint(self, control: str) -> str:
        """Laptop mode: the key(s) a step asks for ("" with a radio)."""
        b = self.bindings
        if b is None:
            return ""
        if control == REST:
            return f"Keyboard: let go of every key ({b.centre_throttle} centres the throttle)."
        plus = getattr(b, control)[0]
        return f"Keyboard: hold {plus} ({_STEP_WORDS[control]})."

    def _steps_text(self) -> str:
        """The six steps, each marked done, in progress or to come, with how the done ones
        were found (the rest pose is recorded by itself, often before the page is read)."""
        s = self.setup
        lines = []
        for i, st in enumerate(s.steps):
            if i < s.index:
                mark = "done"
                if st.control == REST:
                    how = (
                        f"recorded by itself once every channel held still for {s.rest_s:g} s; "
                        "every movement is measured from it"
                    )
                elif st.control in s.detections:
                    d = s.detections[st.control]
                    how = f"found on {d.axis_name}" + (" (inverted)" if d.sign < 0 else "")
                else:
                    how = "never moved"
                what = "rest pose" if st.control == REST else st.control
                lines.append(f"{i + 1}. {what}: {mark}, {how}")
            elif i == s.index:
                what = "rest pose" if st.control == REST else st.control
                lines.append(f"{i + 1}. {what}: now")
            else:
                lines.append(f"{i + 1}. {st.control}")
        return "\n".join(lines)

    def refresh(self) -> None:
        s = self.setup
        step = s.step
        n = len(s.steps)
        if step is not None:
            done = "" if s.index == 0 else f" ({s.index} done, see below)"
            self.step_label.setText(f"Step {s.index + 1} of {n}{done}")
            self.prompt.setText(step.prompt)
            key = self._key_hint(step.control)
            self.hint.setText(step.hint + (f"\n{key}" if key else ""))
            self.status.setText(s.message)
        elif self.result is None:
            self.result = s.result()
            self.step_label.setText(f"Done: {n} of {n}")
            self.prompt.setText("The transmitter's channels")
            self.hint.setText("Save the map, or start again.")
            self.status.setText("")
            self.result_label.setText("\n".join(self.result.lines()))
        self.steps_label.setText(self._steps_text())
        for bar, value, v in zip(self.bars, self.values, s.axes, strict=True):
            pct = max(-100, min(100, round(v * 100)))
            bar.setValue(pct)
            value.setText(str(pct))
        found: dict[int, str] = {}
        for d in s.detections.values():
            found[d.axis] = d.control + (" (inverted)" if d.sign < 0 else "")
        if self.result is not None and not self.result.knob_moved:
            found[self.result.channels.knob] = "knob (never moved)"
        for i, label in enumerate(self.assigned):
            label.setText(found.get(i, ""))
        self.retry_button.setEnabled(s.failed)
        self.save_button.setEnabled(self.result is not None)
        if self.result is None:
            self.result_label.setText("")

    @property
    def channels(self) -> ChannelMap | None:
        """The map found, once every step is done."""
        return None if self.result is None else self.result.channels

    def describe(self) -> dict[str, Any]:
        """The page's state, for logs and tests."""
        return {
            "step": None if self.setup.step is None else self.setup.step.control,
            "message": self.setup.message,
            "failed": self.setup.failed,
            "channels": None if self.channels is None else self.channels.to_dict(),
        }
