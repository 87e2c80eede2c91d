"""The rig builds its devices from the table of device kinds; each interface's devices fall
back to their twins together; the device thread is a ReaderThread like every driver's."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from typing import NoReturn

import pytest

from core.kinds import INTERFACES, Interface
from devices.imu.config import ImuConfig
from devices.rig import DEVICE_KINDS, DeviceConfig, DeviceRig


def test_the_table_names_every_device_kind_once_per_interface() -> None:
    assert list(DEVICE_KINDS) == ["imu", "head", "hands", "transmitter"]
    assert {k.interface for k in DEVICE_KINDS.values()} == {Interface(i) for i in INTERFACES}
    assert [k.key for k in DEVICE_KINDS.values() if k.interface == Interface.TRANSMITTER] == [
        "transmitter"
    ]


@pytest.mark.parametrize(
    ("mode", "body", "transmitter"),
    [("simulated", "simulated", "keyboard"), ("synthetic", "synthetic", "synthetic")],
)
def test_twin_labels_follow_the_table(mode: str, body: str, transmitter: str) -> None:
    rig = DeviceRig(DeviceConfig(mode=mode))
    labels = {s.key: s.label for s in rig.status()}
    assert labels == {
        "imu": f"IMU ({body})",
        "head": f"Headset ({body})",
        "hands": f"Controllers ({body})",
        "transmitter": f"Transmitter ({transmitter})",
    }
    assert rig.sticks is not None and rig.person is not None
    assert (rig.transmitter_twin is not None) == (mode == "synthetic")
    assert all(s.nominal_hz == 100.0 for s in rig.status())  # the twins' step rate


def test_a_body_device_missing_sends_the_whole_body_block_to_the_twins() -> None:
    rig = DeviceRig(
        DeviceConfig(mode="hardware", imu=ImuConfig(port="/dev/does-not-exist"), headset=False)
    )
    try:
        labels = {s.key: s.label for s in rig.status()}
        assert labels["imu"] == "IMU (simulated)" and labels["hands"] == "Controllers (simulated)"
        assert "headset disabled: the body block uses the simulated person" in rig.notes
        assert "the configured IMU is not used without the headset" in rig.notes
        assert rig.body_simulated and rig.sticks is not None and rig.headset is None
    finally:
        rig.close()


def test_no_imu_port_does_not_open_the_headset() -> None:
    opened: list[object] = []

    def factory(course: object) -> NoReturn:
        opened.append(course)
        raise AssertionError("the headset is not needed without an IMU")

    rig = DeviceRig(DeviceConfig(mode="hardware"), headset_factory=factory)
    try:
        assert opened == []
        assert rig.notes[0] == "no IMU port configured: the body block uses the simulated person"
        assert rig.describe()["devices"]["head"] == "Headset (simulated)"
    finally:
        rig.close()


def test_the_device_thread_starts_once_and_closes_twice() -> None:
    rig = DeviceRig(DeviceConfig(mode="simulated"))
    rig.start()
    rig.start()
    names = [t.name for t in threading.enumerate()]
    assert names.count("device-rig") == 1
    rig.close()
    rig.close()
    assert "device-rig" not in [t.name for t in threading.enumerate()]


def test_importing_the_rig_does_not_load_the_swarm_model() -> None:
    code = (
        "import json, sys\nimport devices.rig\n"
        "print(json.dumps([m for m in ('numba', 'pybullet', 'sim.swarm', 'sim.world',"
        " 'sim.render', 'PySide6') if m in sys.modules]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_a_rebuilt_rig_keeps_the_keyboard_knob_of_the_last_one(tmp_path) -> None:
    """Laptop mode: the console rebuilds its rig (a restart, or new device settings); with the
    console's sticks state the transmitter block's spacing stays where the participant left
    it."""
    from devices.body.mapping import TransmitterMapping
    from devices.twins.simulated import STICKS_STATE_NAME

    state = tmp_path / STICKS_STATE_NAME
    rig = DeviceRig(DeviceConfig(mode="simulated"), sticks_state=state)
    rig.keyboard().set(knob=-1.0)  # 1 m
    rig.keyboard().release()
    rig.close()
    again = DeviceRig(DeviceConfig(mode="simulated"), sticks_state=state)
    try:
        sample = again.source("transmitter").latest()
        assert sample is not None
        assert TransmitterMapping().map(sample, 0.01).u[4] == pytest.approx(1.0)
    finally:
        again.close()
    fresh = DeviceRig(DeviceConfig(mode="simulated"))  # no state: the knob at its middle
    try:
        sample = fresh.source("transmitter").latest()
        assert sample is not None
        assert TransmitterMapping().map(sample, 0.01).u[4] == pytest.approx(3.0)
    finally:
        fresh.close()


def test_the_headset_shows_amber_while_its_display_misses_frames() -> None:
    """The headset's head source (one pose per frame) has the display's rate as its nominal
    rate and says when display periods went without a new frame: the device bar's amber."""
    import time

    from devices.common.base import HeadSample
    from devices.headset.openxr import HeadSource
    from sim.frames import FrameRateMeter, FrameTimes

    meter = FrameRateMeter()
    head = HeadSource("headset-head", meter)
    assert head.nominal_hz is None and head.problem() == ""
    rig = DeviceRig(DeviceConfig(mode="simulated"))
    rig._devices["head"].source = head  # what prepare_course does with a real session
    now = time.monotonic()
    p = 1 / 72
    d = now - 1.5
    for i in range(100):
        d += p * (2 if i % 10 == 0 else 1)  # a missed period every tenth frame
        meter.add(FrameTimes("headset", d, p, d, d, d))
    head.put(HeadSample(t=rig.clock(), yaw_deg=90.0, position=(0.0, 0.0, 1.6)))
    assert head.nominal_hz == pytest.approx(72.0)
    assert "missed frames in the last 2 s" in head.problem()
    (st,) = [s for s in rig.status() if s.key == "head"]
    assert st.degraded and not st.stale
    assert "missed frames" in st.detail
    rig.close()
