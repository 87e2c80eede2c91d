"""The console's LSL marker stream (app/session.py with study/recording/lsl.py): open while a participant
is open, one marker per submitted questionnaire, pushed after the answers are on disk."""

from __future__ import annotations

import dataclasses
import uuid
from pathlib import Path

import pytest

from study.recording.labrecorder import LabRecorderSettings
from study.recording.lsl import LslConfig
from study.running.runloop import RunLoopConfig

pytestmark = pytest.mark.gui


def test_a_submitted_questionnaire_is_a_marker_on_the_participants_stream(
    qtbot, tmp_path: Path
) -> None:
    pylsl = pytest.importorskip("pylsl")
    from app.main_window import MainWindow
    from app.session import ConsoleSettings
    from tests.gui.conftest import DEMO, FAST
    from widgets.questionnaires import ConsentPage, DemographicsPage

    lsl = LslConfig(enabled=True, source_prefix=f"ss-test-{uuid.uuid4().hex[:10]}")
    settings = ConsoleSettings(
        root=tmp_path / "root", fpv_mirror=False, runloop=RunLoopConfig(lsl=lsl)
    )
    window = MainWindow(settings, FAST)
    qtbot.addWidget(window)
    inlet = None
    try:
        assert window.session.markers is None  # nobody open: no stream
        window.register("P01", "EX", 5)
        markers = window.session.markers
        assert markers is not None and markers.source_id == lsl.source_id("markers")
        found = pylsl.resolve_byprop("source_id", lsl.source_id("markers"), 1, 15.0)
        assert len(found) == 1
        inlet = pylsl.StreamInlet(found[0])
        inlet.open_stream(timeout=15.0)
        assert inlet.info().desc().child_value("participant") == "P01"
        page = window.session.page
        assert isinstance(page, ConsentPage)
        page.accepted.emit("EX")  # consent is no questionnaire: no marker
        page = window.session.page
        assert isinstance(page, DemographicsPage)
        page.submitted.emit(DEMO)
        sample, stamp = inlet.pull_sample(timeout=15.0)
        assert sample == ["questionnaire:demographics;step=demographics"]
        assert (tmp_path / "root" / "P01" / "demographics.json").is_file()
        assert stamp <= pylsl.local_clock()
        window.session.close_participant()
        assert window.session.markers is None and markers.outlet is None
        # Settings saved on the lab settings page apply to LSL and LabRecorder from then on.
        saved = dataclasses.replace(
            window.settings.lab,
            results_root=str(tmp_path / "root"),
            lsl=dataclasses.replace(lsl, enabled=False),
            labrecorder=LabRecorderSettings(mode="remote", host="lab-pc"),
        )
        window.apply_lab_settings(saved)
        assert not window.settings.runloop.lsl.enabled
        assert window.settings.labrecorder.host == "lab-pc"
    finally:
        if inlet is not None:
            inlet.close_stream()
        window.close()
        window.shutdown()
