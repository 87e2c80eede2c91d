"""The console's lab settings page: every table of the lab settings file as a form, saved to TOML.

The form is built from the settings' own tables (:meth:`study.labsettings.LabSettings.to_dict`),
one tab per top-level table and one row per key, so a setting added to a settings dataclass shows
up here without a widget change. Values are edited as text in the type the table holds (floats
as their exact ``repr``, so a round trip through the page changes nothing); Save validates the
whole file with the same rules as ``--settings`` (a bad value is shown naming its table and key,
and nothing is written) and replaces the file atomically. The transmitter's channel map has its
own button, which opens the transmitter set-up page where that page is available.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QLabel,
    QLineEdit,
    QPushButton,
    QScrollArea,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from core.errors import ConfigError
from devices.imu.config import SENSOR_ID_AUTO
from study.labsettings import LabSettings, load, save, settings_from_dict
from widgets import style

TAB_LABELS = {
    "devices": "Devices",
    "display": "Display timing",
    "results_root": "Results",
    "lsl": "Lab streaming",
    "labrecorder": "LabRecorder",
    "questionnaires": "Questionnaires",
    "protocol": "Protocol",
    "body_mapping": "Body mapping",
    "transmitter_mapping": "Transmitter mapping",
    "sim": "Simulation",
}
TOP_LEVEL = "general"  # the tab of the plain keys at the top of the file (results_root)


class _Field:
    """One key's editor, parsing its text back to the type the table held."""

    def __init__(self, path: tuple[str, ...], value: Any) -> None:
        self.path = path
        self.value = value
        if isinstance(value, bool):
            self.widget: QWidget = QCheckBox()
            self.widget.setChecked(value)
        else:
            edit = QLineEdit(self._text(value))
            edit.setObjectName(".".join(path))
            self.widget = edit

    @staticmethod
    def _text(value: Any) -> str:
        if isinstance(value, list):
            return ", ".join(str(v) for v in value)
        return repr(value) if isinstance(value, float) else str(value)

    def read(self) -> Any:
        key = ".".join(self.path)
        if isinstance(self.widget, QCheckBox):
            return self.widget.isChecked()
        assert isinstance(self.widget, QLineEdit)
        text = self.widget.text().strip()
        v = self.value
        try:
            if isinstance(v, list):
                return [s.strip() for s in text.split(",") if s.strip()]
            if isinstance(v, float):
                return float(text)
            if isinstance(v, int) or self.path[-1] == "sensor_id":
                return text if text == SENSOR_ID_AUTO else int(text, 10)
        except ValueError:
            kind = "a list" if isinstance(v, list) else "a number"
            raise ConfigError(key, f"must be {kind}, got {text!r}") from None
        return text


def _flatten(table: dict[str, Any], prefix: tuple[str, ...]) -> list[tuple[tuple[str, ...], Any]]:
    out: list[tuple[tuple[str, ...], Any]] = []
    for k, v in table.items():
        if isinstance(v, dict):
            out += _flatten(v, (*prefix, k))
        else:
            out.append(((*prefix, k), v))
    return out


def _set(tree: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    for name in path[:-1]:
        tree = tree.setdefault(name, {})
    tree[path[-1]] = value


class LabSettingsDialog(QDialog):
    """Edit and save a lab settings file; ``saved`` carries the validated :class:`LabSettings`."""

    saved = Signal(object)

    def __init__(
        self,
        settings: LabSettings,
        path: Path | None = None,
        *,
        transmitter_setup: Callable[[], dict[str, Any] | None] | None = None,
        parent: QWidget | None = None,
    ) -> None:
        super().__init__(parent)
        self.setWindowTitle("Lab settings")
        self.resize(720, 640)
        self.path = Path(path) if path is not None else None
        self.settings = settings
        self._transmitter_setup = transmitter_setup
        self.fields: dict[str, _Field] = {}
        self.tabs = QTabWidget()
        self._build(settings.to_dict())
        self.path_label = QLabel(str(self.path) if self.path else "not saved yet")
        self.error = style.error_label()
        buttons = QDialogButtonBox(
            QDialogButtonBox.StandardButton.Save | QDialogButtonBox.StandardButton.Cancel
        )
        self.save_button = buttons.button(QDialogButtonBox.StandardButton.Save)
        self.save_as_button = QPushButton("Save as…")
        buttons.addButton(self.save_as_button, QDialogButtonBox.ButtonRole.ActionRole)
        layout = QVBoxLayout(self)
        layout.addWidget(self.tabs, 1)
        layout.addWidget(self.path_label)
        layout.addWidget(self.error)
        layout.addWidget(buttons)
        buttons.rejected.connect(self.reject)
        self.save_button.clicked.connect(lambda: self.save_to(self.path))
        self.save_as_button.clicked.connect(lambda: self.save_to(None))

    def _build(self, tree: dict[str, Any]) -> None:
        general = {k: v for k, v in tree.items() if not isinstance(v, dict)}
        tables = [(TOP_LEVEL, general)] + [(k, v) for k, v in tree.items() if isinstance(v, dict)]
        for name, table in tables:
            page = QWidget()
            layout = QVBoxLayout(page)
            groups: dict[tuple[str, ...], QFormLayout] = {}
            prefix = () if name == TOP_LEVEL else (name,)
            for path, value in _flatten(table, prefix):
                group_key = path[1:-1] if name != TOP_LEVEL else ()
                form = groups.get(group_key)
                if form is None:
                    box = QGroupBox(".".join(path[:-1]) or "results")
                    form = QFormLayout(box)
                    groups[group_key] = form
                    layout.addWidget(box)
                f = _Field(path, value)
                self.fields[".".join(path)] = f
                form.addRow(path[-1], f.widget)
            if name == "devices":
                self.transmitter_button = QPushButton("Set up the transmitter's channels…")
                self.transmitter_button.setEnabled(self._transmitter_setup is not None)
                self.transmitter_button.clicked.connect(self._set_up_transmitter)
                layout.addWidget(self.transmitter_button)
            layout.addStretch(1)
            scroll = QScrollArea()
            scroll.setWidgetResizable(True)
            scroll.setWidget(page)
            label = TAB_LABELS.get(name, "Results" if name == TOP_LEVEL else name)
            self.tabs.addTab(scroll, label)

    def _set_up_transmitter(self) -> None:
        if self._transmitter_setup is None:
            return
        channels = self._transmitter_setup()
        if channels is None:
            return
        for key, value in channels.items():
            f = self.fields.get(f"devices.transmitter.channels.{key}")
            if f is not None and isinstance(f.widget, QLineEdit):
                f.widget.setText(_Field._text(value))

    def values(self) -> dict[str, Any]:
        """The form as plain tables (what the file will hold)."""
        tree: dict[str, Any] = {}
        for f in self.fields.values():
            _set(tree, f.path, f.read())
        return tree

    def validated(self) -> LabSettings:
        """The form's settings, validated as the file would be (ConfigError names the key)."""
        return settings_from_dict(self.values(), source=str(self.path or ""))

    def save_to(self, path: Path | None) -> bool:
        """Validate and write; ``path`` None asks for a file. True when saved."""
        try:
            settings = self.validated()
        except ConfigError as exc:
            style.show_error(self.error, f"Not saved: {exc}")
            return False
        if path is None:
            name, _ = QFileDialog.getSaveFileName(
                self, "Save lab settings", "lab.toml", "TOML (*.toml)"
            )
            if not name:
                return False
            path = Path(name)
        try:
            save(path, settings)
        except (ConfigError, OSError) as exc:
            style.show_error(self.error, f"Not saved: {exc}")
            return False
        self.path = path
        self.settings = load(path)
        self.path_label.setText(str(path))
        style.show_error(self.error, "")
        self.saved.emit(self.settings)
        return True
