"""The device status bar: each input device with its sample rate and the age of its newest
sample: green when it delivers as it should, amber when it is degraded (below 90 % of its nominal
rate, or its newest sample older than two sample periods), red when it has gone stale.

:class:`DeviceStatusBar` polls a status provider (a callable returning
:class:`~devices.common.status.DeviceStatus`, e.g. ``DeviceRig.status``) on its own timer at 5 Hz; it
never touches a device.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QHBoxLayout, QLabel, QWidget

from devices.common.status import DeviceStatus
from widgets import style

REFRESH_HZ = 5


def age_text(age_s: float) -> str:
    if not math.isfinite(age_s):
        return "no sample"
    if age_s < 1.0:
        return f"{age_s * 1000:.0f} ms"
    return f"{age_s:.1f} s"


class DeviceStatusBar(QWidget):
    def __init__(
        self,
        provider: Callable[[], Sequence[DeviceStatus]] | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.provider = provider
        self.labels: dict[str, QLabel] = {}
        self.layout_ = QHBoxLayout(self)
        self.layout_.setContentsMargins(2, 0, 2, 0)
        self.note = QLabel("")
        self.note.setStyleSheet(f"color: {style.MUTED_COLOR};")
        self.layout_.addWidget(self.note)
        self.timer = QTimer(self)
        self.timer.setInterval(int(1000 / REFRESH_HZ))
        self.timer.timeout.connect(self.refresh)
        self.timer.start()

    def set_provider(self, provider: Callable[[], Sequence[DeviceStatus]] | None) -> None:
        self.provider = provider
        for label in self.labels.values():
            self.layout_.removeWidget(label)
            label.deleteLater()
        self.labels = {}
        self.refresh()

    def set_note(self, text: str) -> None:
        self.note.setText(text)

    def refresh(self) -> None:
        if self.provider is None:
            return
        for st in self.provider():
            label = self.labels.get(st.key)
            if label is None:
                label = QLabel("")
                label.setContentsMargins(6, 1, 6, 1)
                self.layout_.insertWidget(self.layout_.count() - 1, label)
                self.labels[st.key] = label
            paused = st.paused  # a simulated twin not stepped at the moment (shown grey)
            text = (
                f"{st.label}: paused during the fast run"
                if paused
                else f"{st.label}: {st.rate_hz:.0f} Hz, {age_text(st.age_s)}"
            )
            if label.text() != text:
                label.setText(text)
            tip = st.detail or ("simulated twin" if st.simulated else "")
            if label.toolTip() != tip:
                label.setToolTip(tip)
            degraded = st.degraded  # delivering, but below its nominal rate (shown amber)
            look = (
                "paused" if paused else ("stale" if st.stale else "degraded" if degraded else "ok")
            )
            if label.property("look") != look:
                bg = {
                    "paused": style.MUTED_COLOR,
                    "stale": style.FAULT_COLOR,
                    "degraded": style.DEGRADED_COLOR,
                }.get(look, style.OK_COLOR)
                label.setStyleSheet(
                    f"background: {bg}; color: {style.ON_COLOR_TEXT}; border-radius: 3px;"
                )
                label.setProperty("look", look)
                label.setProperty("stale", bool(st.stale))

    def looks(self) -> dict[str, str]:
        """Each device's look now: ``ok``, ``degraded``, ``stale`` or ``paused``."""
        return {k: str(label.property("look")) for k, label in self.labels.items()}

    def stale_keys(self) -> list[str]:
        return [k for k, label in self.labels.items() if label.property("stale")]

    def texts(self) -> dict[str, Any]:
        return {k: label.text() for k, label in self.labels.items()}
