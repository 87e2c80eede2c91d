"""Taranis joystick reports byte for byte through an injected HID device object."""

from __future__ import annotations

import pytest
from devices_fakes import FakeClock, FakeHid
from hypothesis import given
from hypothesis import strategies as st

from core.errors import ConfigError
from devices.common.base import DeviceUnavailable
from devices.transmitter.hid_descriptor import JoystickLayout
from devices.transmitter.taranis import (
    FALLBACK_LAYOUTS,
    ChannelMap,
    Sticks,
    TaranisTransmitter,
    decode_report,
    encode_report,
    enumerate_taranis,
    open_taranis,
    report_problem,
)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# buttons 0x000005; X=1024 (centre), Y=2047, Z=0, Rx=1536, Ry=512, Rz=1024, Slider=1024, Dial=2047
R19 = h("05 00 00  0004 FF07 0000 0006 0002 0004 0004 FF07")
R20 = R19 + h("5A")  # EdgeTX: a trailing battery byte
# OpenTX 2.2: int8 axes 0, 127, -127, 64, -64, 0, 0, 127; buttons bit 9
R11 = h("00 02 00  00 7F 81 40 C0 00 00 7F")


def test_golden_19_byte_report() -> None:
    r = decode_report(R19)
    assert r is not None
    assert r.buttons == 5
    assert r.raw == (1024, 2047, 0, 1536, 512, 1024, 1024, 2047)
    assert r.axes == pytest.approx((0.0, 1023 / 1024, -1.0, 0.5, -0.5, 0.0, 0.0, 1023 / 1024))


def test_golden_20_byte_report_ignores_the_trailing_byte() -> None:
    r20, r19 = decode_report(R20), decode_report(R19)
    assert r20 is not None and r19 is not None
    assert (r20.raw, r20.axes, r20.buttons) == (r19.raw, r19.axes, r19.buttons)


def test_golden_11_byte_report_with_8_bit_axes() -> None:
    r = decode_report(R11)
    assert r is not None
    assert r.buttons == 1 << 9
    assert r.raw == (0, 127, -127, 64, -64, 0, 0, 127)
    assert r.axes == pytest.approx((0.0, 1.0, -1.0, 64 / 127, -64 / 127, 0.0, 0.0, 1.0))


@pytest.mark.parametrize("n", [1, 3, 10, 12, 18, 21, 32, 64])
def test_other_lengths_are_rejected(n: int) -> None:
    assert decode_report(bytes(n)) is None


def test_wrong_lengths_are_counted_never_raised_and_good_reports_still_decode() -> None:
    dev = FakeHid([bytes(18), R19, bytes(64), bytes(18), R11])
    tx = TaranisTransmitter(dev, clock=FakeClock())
    samples = tx.poll()
    dev.assert_consumed()
    assert len(samples) == 2
    assert tx.stats.reports == 2 and tx.stats.rejected == 3
    assert tx.stats.rejected_lengths == {18: 2, 64: 1}
    assert tx.latest() is samples[-1]
    assert samples[0].raw == (1024, 2047, 0, 1536, 512, 1024, 1024, 2047)


def test_first_read_waits_then_the_rest_are_drained_without_waiting() -> None:
    dev = FakeHid([R19, R19])
    tx = TaranisTransmitter(dev, read_timeout_ms=10)
    tx.poll()
    assert dev.reads == [(64, 10), (64, 0), (64, 0)]


def test_a_quiet_but_attached_radio_restamps_its_newest_sample() -> None:
    clock = FakeClock(t=5.0)
    dev = FakeHid([R19])
    tx = TaranisTransmitter(dev, clock=clock)
    tx.poll()
    first = tx.latest()
    assert first is not None and first.t == 5.0
    clock.advance(0.5)
    assert tx.poll() == []
    again = tx.latest()
    assert again is not None and again.t == 5.5 and again.axes == first.axes


def test_default_channel_map_is_the_radios_reta_template() -> None:
    """OpenTX/EdgeTX template 0 is RETA: CH1 rudder (X), CH2 elevator (Y), CH3 throttle (Z),
    CH4 aileron (Rx); the knob is assumed mixed onto CH5 (Ry)."""
    tx = TaranisTransmitter(FakeHid([R19]))
    (s,) = tx.poll()
    sticks = tx.sticks(s)
    # X=1024 yaw, Y=2047 forward, Z=0 throttle, Rx=1536 lateral, Ry=512 knob
    assert sticks == Sticks(forward=1023 / 1024, lateral=0.5, throttle=-1.0, yaw=0.0, knob=-0.5)
    assert ChannelMap().to_dict() == {
        "forward": "Y",
        "lateral": "Rx",
        "throttle": "Z",
        "yaw": "X",
        "knob": "Ry",
        "invert": [],
        "mode": 2,
    }


def test_an_aetr_map_is_still_configurable() -> None:
    aetr = ChannelMap.from_dict({"lateral": "X", "yaw": "Rx"})
    r = decode_report(R19)
    assert r is not None
    s = aetr.sticks(r.axes)
    assert (s.lateral, s.yaw) == (0.0, 0.5)


def test_channel_map_from_configuration() -> None:
    cm = ChannelMap.from_dict(
        {
            "forward": "Rz",
            "lateral": "X",
            "throttle": "Y",
            "yaw": "Z",
            "knob": "Dial",
            "invert": ["throttle"],
        }
    )
    r = decode_report(R19)
    assert r is not None
    s = cm.sticks(r.axes)
    assert s.forward == 0.0 and s.throttle == pytest.approx(-1023 / 1024) and s.yaw == -1.0
    assert s.knob == pytest.approx(1023 / 1024)
    assert ChannelMap.from_dict(cm.to_dict()) == cm
    assert cm.sticks(cm.axes(s)) == s


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"forward": 9}, "transmitter.channels.forward"),
        ({"knob": "Wheel"}, "transmitter.channels.knob"),
        ({"forward": 0}, "transmitter.channels"),  # shares X with lateral
        ({"invert": ["roll"]}, "transmitter.channels.invert"),
        ({"mode": 5}, "transmitter.channels.mode"),
        ({"gain": 2}, "transmitter.channels.gain"),
    ],
)
def test_bad_channel_maps_name_the_field(data: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        ChannelMap.from_dict(data)
    assert err.value.field == field


@given(
    axes=st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8),
    buttons=st.integers(0, (1 << 24) - 1),
    length=st.sampled_from([11, 19, 20]),
)
def test_encode_decode_round_trip(axes: list[float], buttons: int, length: int) -> None:
    r = decode_report(encode_report(axes, buttons, length))
    assert r is not None and r.buttons == buttons
    resolution = 1 / 127 if length == 11 else 1 / 1024
    assert r.axes == pytest.approx(axes, abs=resolution)


def test_read_errors_reopen_the_device() -> None:
    broken = FakeHid()
    broken.error = OSError("read error")
    fresh = FakeHid([R19])
    opened = []

    def opener() -> FakeHid:
        opened.append(fresh)
        return fresh

    tx = TaranisTransmitter(broken, opener=opener, reopen_interval_s=0.0)
    tx.run_once()
    assert tx.stats.read_errors == 1 and broken.closed and opened == [fresh]
    assert tx.stats.reopens == 1
    tx.run_once()
    assert tx.status == "streaming" and tx.stats.reports == 1
    fresh.assert_consumed()


@pytest.mark.skipif(bool(enumerate_taranis()), reason="a Taranis is attached")
def test_no_radio_is_a_clear_device_unavailable() -> None:
    with pytest.raises(DeviceUnavailable, match=r"0483:5710, 1209:4f54"):
        open_taranis()


def test_encode_and_decode_with_a_layout_from_a_descriptor() -> None:
    # EdgeTX 2.10 advanced mode: 32 button bits, then 8 16-bit axes (see test_hid_descriptor.py)
    advanced = JoystickLayout.from_descriptor(
        h(
            "05 01 09 04 a1 01 a1 00 05 09 19 01 29 08 15 00 25 01 95 20 75 01 81 02"
            " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 37"
            " 16 00 00 26 ff 07 75 10 95 08 81 02 c0 c0"
        )
    )
    axes = (0.0, 1023 / 1024, -1.0, 0.5, -0.5, 0.0, 0.0, 1023 / 1024)
    data = encode_report(axes, buttons=5, layout=advanced)
    assert data == h("05 00 00 00") + R19[3:]
    r = decode_report(data, advanced)
    assert r is not None and r.buttons == 5 and r.axes == pytest.approx(axes)
    assert report_problem(data, advanced) is None
    assert report_problem(R19, advanced) == "19-byte report (expected 20)"


def test_a_given_layout_is_used_without_asking_the_device() -> None:
    class Asked(FakeHid):
        def get_report_descriptor(self) -> list[int]:
            raise AssertionError("the layout was given")

    tx = TaranisTransmitter(Asked([R11]), layout=FALLBACK_LAYOUTS[11])
    (s,) = tx.poll()
    assert s.raw == (0, 127, -127, 64, -64, 0, 0, 127)
    assert tx.stats.as_dict()["layout"].startswith("given: 11 bytes")


def test_the_20_byte_fallback_is_edgetx_211s_battery_layout() -> None:
    r = decode_report(R19[:3] + h("0004 0008 0000 0006 0002 0004 0004 0008") + h("5A"))
    assert r is not None and r.raw[1] == 2048 and r.axes[1] == 1.0  # 2.11 axes reach 2048


@pytest.mark.hardware
def test_a_real_radio_declares_a_descriptor_the_driver_decodes() -> None:
    """With a Taranis in USB joystick mode attached (``pytest --hardware``): its descriptor
    parses, and half a second of reports decodes without a drop."""
    import time

    tx = TaranisTransmitter(read_timeout_ms=50)
    try:
        tx.open()
        assert tx.stats.layout.startswith("descriptor:"), tx.stats.layout
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            tx.poll()
        assert tx.stats.reports > 0 and tx.stats.dropped == 0, tx.stats.as_dict()
    finally:
        tx.close()
