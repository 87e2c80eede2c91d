"""HID report descriptor parsing and descriptor-driven decoding of the Taranis reports.

The descriptors are written out here, byte for byte, from the firmware sources (not imported
from the driver, so the driver's own copies are checked against them):

* OpenTX 2.2 (tag 2.2.4) and 2.3 (tag release/2.3.15):
  ``radio/src/targets/common/arm/stm32/usbd_hid_joystick.c``, ``HID_JOYSTICK_ReportDesc``;
* EdgeTX classic (v2.10.6 ``HID_JOYSTICK_ReportDesc``, main's ``HID_JOYSTICK_ClassicReportDesc``)
  and EdgeTX 2.11 classic with the battery byte (v2.11.7 ``HID_JOYSTICK_ReportDesc``):
  ``radio/src/usb_joystick.cpp``;
* EdgeTX advanced mode: what ``setupUSBJoystick()`` in ``radio/src/usb_joystick.cpp`` builds for
  a model's USB joystick page, worked through by hand for two configurations (v2.10.6: buttons
  first; v2.11.7: axes first, then buttons and the battery byte).
"""

from __future__ import annotations

import pytest
from devices_fakes import FakeClock, FakeHid
from hypothesis import given
from hypothesis import strategies as st

from devices.common.base import DeviceError
from devices.transmitter.hid_descriptor import (
    GLOBAL,
    LOCAL,
    MAIN,
    PAGE_BUTTON,
    JoystickLayout,
    items,
    parse,
)
from devices.transmitter.taranis import (
    EDGETX_2_11_DESCRIPTOR,
    FALLBACK_LAYOUTS,
    OPENTX_2_2_DESCRIPTOR,
    OPENTX_2_3_DESCRIPTOR,
    TaranisTransmitter,
    decode_report,
)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# OpenTX 2.2: Game Pad, 24 buttons, 8 axes X Y Z Rx Ry Rz Slider Slider, int8 -127..127
OPENTX_22 = h(
    "05 01 09 05 a1 01 a1 00"  # Generic Desktop, Game Pad, Application, Physical
    " 05 09 19 01 29 18 15 00 25 01 95 18 75 01 81 02"  # Button 1..24, 0..1, 24 x 1 bit
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 36"  # X Y Z Rx Ry Rz Slider Slider
    " 15 81 25 7f 75 08 95 08 81 02"  # -127..127, 8 x 8 bits
    " c0 c0"
)
# OpenTX 2.3: the same with 16-bit axes 0..2047
OPENTX_23 = h(
    "05 01 09 05 a1 01 a1 00"
    " 05 09 19 01 29 18 15 00 25 01 95 18 75 01 81 02"
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 36"
    " 16 00 00 26 ff 07 75 10 95 08 81 02"  # 0..2047, 8 x 16 bits
    " c0 c0"
)
# EdgeTX classic (<= 2.10, and main's classic mode): the last axis is a Dial
EDGETX_CLASSIC = h(
    "05 01 09 05 a1 01 a1 00"
    " 05 09 19 01 29 18 15 00 25 01 95 18 75 01 81 02"
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 37"
    " 16 00 00 26 ff 07 75 10 95 08 81 02"
    " c0 c0"
)
# EdgeTX 2.11 classic: Pointer, 0-byte LOGICAL_MINIMUM items (14), axes 0..2048, battery byte
EDGETX_211_CLASSIC = h(
    "05 01 09 05 a1 01 09 01 a1 00"
    " 05 09 75 01 14 25 01 19 01 29 18 95 18 81 02"
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 37"
    " 14 26 00 08 75 10 95 08 81 02 c0"
    " 05 06 09 20 14 25 64 75 08 95 01 81 02"  # Generic Device Controls, Battery Strength
    " c0"
)
# EdgeTX 2.10 advanced, Joystick interface (09 04), CH1-CH8 axes X..Dial, CH9-CH16 buttons 1-8:
# the first 24 bytes of the classic descriptor with [3] = 04, [13] = 8 buttons, [19] = 32
# bits, then the generic axes and the 12 bytes from offset 42 with the axis count.
EDGETX_210_ADVANCED = h(
    "05 01 09 04 a1 01 a1 00"
    " 05 09 19 01 29 08 15 00 25 01 95 20 75 01 81 02"  # Button 1..8, 32 x 1 bit
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 37"
    " 16 00 00 26 ff 07 75 10 95 08 81 02"
    " c0 c0"
)
# EdgeTX 2.11 advanced, Joystick interface, CH1-CH4 axes X Y Z Rx, CH5 Dial, no buttons (the
# firmware declares at least 2 for a Joystick): axes first, then 2 buttons, 30 bits of
# padding (81 03, constant), the battery byte.
EDGETX_211_ADVANCED = h(
    "05 01 09 04 a1 01"
    " 09 01 a1 00 09 30 09 31 09 32 09 33 09 37"
    " 14 26 00 08 75 10 95 05 81 02 c0"
    " 05 09 75 01 14 25 01 19 01 29 02 95 02 81 02"
    " 75 1e 95 01 81 03"
    " 05 06 09 20 14 25 64 75 08 95 01 81 02"
    " c0"
)

# buttons 0x000005; X=1024, Y=2047, Z=0, Rx=1536, Ry=512, Rz=1024, Slider=1024, Dial=2047
AXES16 = "0004 FF07 0000 0006 0002 0004 0004 FF07"
RAW16 = (1024, 2047, 0, 1536, 512, 1024, 1024, 2047)
NORM16 = (0.0, 1023 / 1024, -1.0, 0.5, -0.5, 0.0, 0.0, 1023 / 1024)


class DescribedHid(FakeHid):
    """A hidapi device double that also answers ``get_report_descriptor()``."""

    def __init__(self, descriptor: bytes | Exception, reports: list[bytes]) -> None:
        super().__init__(reports)
        self.descriptor = descriptor
        self.descriptor_reads = 0

    def get_report_descriptor(self) -> list[int]:
        self.descriptor_reads += 1
        if isinstance(self.descriptor, Exception):
            raise self.descriptor
        return list(self.descriptor)


def test_the_drivers_fallback_descriptors_are_the_published_ones() -> None:
    assert OPENTX_2_2_DESCRIPTOR == OPENTX_22
    assert OPENTX_2_3_DESCRIPTOR == OPENTX_23
    assert EDGETX_2_11_DESCRIPTOR == EDGETX_211_CLASSIC


def test_items_read_sizes_zero_byte_and_four_byte_data_and_skip_long_items() -> None:
    its = items(h("14 26 00 08 0b 30 00 01 00 fe 02 10 aa bb c0"))
    assert [(i.kind, i.tag, i.data) for i in its] == [
        (GLOBAL, 0x1, b""),  # LOGICAL_MINIMUM with no data: 0
        (GLOBAL, 0x2, h("00 08")),
        (LOCAL, 0x0, h("30 00 01 00")),  # a 4-byte usage: page 1, usage 0x30
        (MAIN, 0xC, b""),
    ]
    assert its[0].signed == 0 and its[1].signed == 2048


@pytest.mark.parametrize("cut", ["26 ff", "0b 30 00", "fe 05 10 aa"])
def test_a_cut_off_descriptor_is_a_device_error(cut: str) -> None:
    with pytest.raises(DeviceError, match="HID descriptor"):
        items(h("05 01 " + cut))


def test_opentx_22_fields() -> None:
    (rep,) = parse(OPENTX_22).values()
    assert rep.report_id is None and rep.length == 11
    buttons = [f for f in rep.fields if f.usage_page == PAGE_BUTTON]
    assert len(buttons) == 24 and [f.offset for f in buttons] == list(range(24))
    axes = rep.fields[24:]
    assert [(f.offset, f.size, f.usage) for f in axes] == [
        (24 + 8 * i, 8, u) for i, u in enumerate([0x30, 0x31, 0x32, 0x33, 0x34, 0x35, 0x36, 0x36])
    ]
    assert {(f.logical_min, f.logical_max, f.signed) for f in axes} == {(-127, 127, True)}


def test_opentx_22_report_decodes_signed_8_bit_axes() -> None:
    lay = JoystickLayout.from_descriptor(OPENTX_22)
    r = lay.decode(h("00 02 00  00 7F 81 40 C0 00 00 7F"))
    assert r is not None and r.buttons == 1 << 9
    assert r.raw == (0, 127, -127, 64, -64, 0, 0, 127)
    assert r.axes == pytest.approx((0.0, 1.0, -1.0, 64 / 127, -64 / 127, 0.0, 0.0, 1.0))
    assert lay.decode(bytes(19)) is None  # not this radio's report


@pytest.mark.parametrize("desc", [OPENTX_23, EDGETX_CLASSIC], ids=["opentx23", "edgetx"])
def test_classic_16_bit_report(desc: bytes) -> None:
    lay = JoystickLayout.from_descriptor(desc)
    assert lay.length == 19 and lay.report_id is None and len(lay.buttons) == 24
    r = lay.decode(h("05 00 00 " + AXES16))
    assert r is not None and r.buttons == 5 and r.raw == RAW16
    assert r.axes == pytest.approx(NORM16)


def test_opentx_second_slider_and_edgetx_dial_both_land_in_the_last_slot() -> None:
    names = [
        [a.name for a in JoystickLayout.from_descriptor(d).axes if a]
        for d in (OPENTX_23, EDGETX_CLASSIC)
    ]
    assert names[0][6:] == ["Slider", "Slider"] and names[1][6:] == ["Slider", "Dial"]


def test_edgetx_211_classic_report_has_the_battery_byte_and_range_0_2048() -> None:
    lay = JoystickLayout.from_descriptor(EDGETX_211_CLASSIC)
    assert lay.length == 20
    r = lay.decode(h("05 00 00 0004 0008 0000 0006 0002 0004 0004 0008 5A"))
    assert r is not None and r.buttons == 5
    assert r.raw == (1024, 2048, 0, 1536, 512, 1024, 1024, 2048)
    assert r.axes == pytest.approx((0.0, 1.0, -1.0, 0.5, -0.5, 0.0, 0.0, 1.0))
    assert lay.problem(h("05 00 00 0108 0008 0000 0006 0002 0004 0004 0008 5A")) == (
        "range",
        "axis X is 2049, beyond 0..2048",
    )


def test_edgetx_210_advanced_mode_buttons_first_then_axes() -> None:
    report = h("81 00 00 80 " + AXES16)  # buttons 1, 8 and bit 32 (the last padding usage)
    lay = JoystickLayout.from_descriptor(EDGETX_210_ADVANCED)
    assert lay.length == 20 and len(lay.buttons) == 32
    assert [a.field.offset for a in lay.axes if a] == [32 + 16 * i for i in range(8)]
    r = lay.decode(report)
    assert r is not None and r.buttons == 0x80000081 and r.raw == RAW16
    assert r.axes == pytest.approx(NORM16)
    # the bug of issue 12: by its length alone it is a 20-byte classic report, and garbage
    by_length = decode_report(report)
    assert by_length is not None and by_length.raw != RAW16


def test_edgetx_211_advanced_mode_axes_first_then_buttons_and_battery() -> None:
    lay = JoystickLayout.from_descriptor(EDGETX_211_ADVANCED)
    assert lay.length == 15 and len(lay.buttons) == 2
    assert [a.name if a else None for a in lay.axes] == [
        "X", "Y", "Z", "Rx", None, None, None, "Dial",
    ]  # fmt: skip
    r = lay.decode(h("0004 0008 0000 0006 0002  02 00 00 00  5A"))
    assert r is not None and r.buttons == 0b10
    assert r.raw == (1024, 2048, 0, 1536, 1024, 1024, 1024, 512)  # absent slots: the centre
    assert r.axes == pytest.approx((0.0, 1.0, -1.0, 0.5, 0.0, 0.0, 0.0, -0.5))


def test_simulation_page_axes_take_free_slots() -> None:
    # X and Y, then Simulation Controls Rudder and Throttle (EdgeTX's "sim" axis types)
    desc = h(
        "05 01 09 04 a1 01 a1 00 05 01 09 30 09 31 16 00 00 26 ff 07 75 10 95 02 81 02"
        " 05 02 09 ba 09 bb 16 00 00 26 ff 07 75 10 95 02 81 02 c0 c0"
    )
    lay = JoystickLayout.from_descriptor(desc)
    assert [a.name if a else None for a in lay.axes][:4] == ["X", "Y", "Rudder", "Throttle"]
    assert lay.buttons == ()


def test_a_report_id_byte_is_expected_first_and_checked() -> None:
    # OpenTX 2.3's descriptor with REPORT_ID (3) in its application collection
    desc = OPENTX_23[:6] + h("85 03") + OPENTX_23[6:]
    lay = JoystickLayout.from_descriptor(desc)
    assert lay.report_id == 3 and lay.length == 19
    r = lay.decode(h("03 05 00 00 " + AXES16))
    assert r is not None and r.raw == RAW16 and r.buttons == 5
    assert lay.problem(h("04 05 00 00 " + AXES16)) == (
        "length",
        "report id 4 (the joystick's is 3)",
    )
    padded = lay.decode(h("03 05 00 00 " + AXES16 + " 00 00"))  # Windows: longest report
    assert padded is not None and padded.raw == RAW16
    assert lay.encode(NORM16, 5) == h("03 05 00 00 " + AXES16)


def test_the_joystick_report_is_the_one_with_axes() -> None:
    desc = (
        h("05 01 09 06 a1 01 85 01 05 07 19 e0 29 e7 15 00 25 01 75 01 95 08 81 02 c0")  # keys
        + OPENTX_23[:6]
        + h("85 02")
        + OPENTX_23[6:]
    )
    reports = parse(desc)
    assert sorted(reports) == [1, 2]
    assert JoystickLayout.from_descriptor(desc).report_id == 2


@pytest.mark.parametrize(
    ("desc", "match"),
    [
        (h("85 00"), "report id 0"),
        (h("b4"), "Pop without Push"),
        (h("05 01 09 30 75 08 95 01 81 02 85 01 09 31 81 02"), "some reports but not"),
        (h("05 09 19 01 29 08 75 01 95 08 81 02"), "no input report with joystick axes"),
        (h("05 01 09 30 75 08 96 ff ff 81 02"), "65535 fields"),
    ],
)
def test_bad_descriptors_are_device_errors(desc: bytes, match: str) -> None:
    with pytest.raises(DeviceError, match=match):
        JoystickLayout.from_descriptor(desc)


def test_push_pop_and_an_unsigned_logical_maximum() -> None:
    # PUSH; 8-bit 0..255 written as 25 FF (reads -1 signed); POP restores 16-bit 0..2047
    desc = h("05 01 16 00 00 26 ff 07 75 10 95 01 a4 15 00 25 ff 75 08 09 30 81 02 b4 09 31 81 02")
    (rep,) = parse(desc).values()
    x, y = rep.fields
    assert (x.size, x.logical_min, x.logical_max) == (8, 0, 255)
    assert (y.offset, y.size, y.logical_max) == (8, 16, 2047)


DESCRIPTORS = {
    "opentx22": OPENTX_22,
    "opentx23": OPENTX_23,
    "edgetx_classic": EDGETX_CLASSIC,
    "edgetx211_classic": EDGETX_211_CLASSIC,
    "edgetx210_advanced": EDGETX_210_ADVANCED,
    "edgetx211_advanced": EDGETX_211_ADVANCED,
}


@given(
    name=st.sampled_from(sorted(DESCRIPTORS)),
    axes=st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8),
    buttons=st.integers(0, (1 << 24) - 1),
)
def test_encode_decode_round_trip_on_every_layout(
    name: str, axes: list[float], buttons: int
) -> None:
    lay = JoystickLayout.from_descriptor(DESCRIPTORS[name])
    data = lay.encode(axes, buttons)
    assert len(data) == lay.length
    r = lay.decode(data)
    assert r is not None and lay.problem(data) is None
    assert r.buttons == buttons & ((1 << len(lay.buttons)) - 1)
    for a, want, got in zip(lay.axes, axes, r.axes, strict=True):
        assert got == (pytest.approx(want, abs=1 / a.half) if a else 0.0)


def test_driver_reads_the_descriptor_once_and_decodes_advanced_mode() -> None:
    dev = DescribedHid(EDGETX_210_ADVANCED, [h("81 00 00 00 " + AXES16), h("05 00 00 " + AXES16)])
    tx = TaranisTransmitter(dev, clock=FakeClock())
    samples = tx.poll()
    tx.poll()
    assert dev.descriptor_reads == 1
    assert [s.raw for s in samples] == [RAW16]
    assert samples[0].buttons == 0x81
    assert tx.stats.layout.startswith("descriptor: 20 bytes, 32 buttons")
    assert tx.stats.rejected_lengths == {19: 1}  # a classic report is not this radio's
    assert tx.stats.last_drop == "19-byte report (expected 20)"


def test_driver_falls_back_to_the_length_table_with_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    dev = DescribedHid(OSError("get_report_descriptor failed"), [h("05 00 00 " + AXES16)])
    tx = TaranisTransmitter(dev, clock=FakeClock())
    (s,) = tx.poll()
    assert s.raw == RAW16
    assert "length table" in tx.stats.layout and "get_report_descriptor failed" in tx.stats.layout
    assert any(
        r.levelname == "WARNING" and "by their length" in r.getMessage() for r in caplog.records
    )
    assert tx.layout is None and FALLBACK_LAYOUTS[19].length == 19


def test_driver_with_a_report_id_descriptor() -> None:
    desc = OPENTX_23[:6] + h("85 01") + OPENTX_23[6:]
    dev = DescribedHid(desc, [h("01 05 00 00 " + AXES16), h("05 00 00 " + AXES16)])
    tx = TaranisTransmitter(dev, clock=FakeClock())
    samples = tx.poll()
    assert [s.raw for s in samples] == [RAW16] and tx.stats.rejected == 1


def test_a_reopened_device_is_asked_for_its_descriptor_again() -> None:
    broken = DescribedHid(OPENTX_23, [])
    broken.error = OSError("read error")
    fresh = DescribedHid(EDGETX_210_ADVANCED, [h("01 00 00 00 " + AXES16)])
    tx = TaranisTransmitter(broken, opener=lambda: fresh, reopen_interval_s=0.0)
    tx.run_once()  # the read fails: closed, reopened as the advanced-mode radio
    (s,) = tx.step()
    assert broken.descriptor_reads == 1 and fresh.descriptor_reads == 1
    assert s.raw == RAW16 and s.buttons == 1
