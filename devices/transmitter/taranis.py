"""FrSky Taranis X9D Plus as a USB joystick (OpenTX / EdgeTX), read with ``hidapi``.

The driver decodes each input report from the radio's HID report descriptor, read once when the
device is opened (``device.get_report_descriptor()``, hidapi >= 0.14; parsed by
:mod:`devices.transmitter.hid_descriptor`), because the layout depends on the firmware and its joystick mode:

* OpenTX 2.2: 3 button bytes (24 buttons), 8 axes int8 -127..127 (11 bytes);
* OpenTX 2.3 and EdgeTX <= 2.10 (and EdgeTX's classic mode again on main after v2.12.2, commit
  68873e2955): 3 button bytes, 8 axes uint16 0..2047, centre 1024 (19 bytes);
* EdgeTX 2.11/2.12 classic: the same with axes 0..2048 and a battery byte (20 bytes);
* EdgeTX "advanced" mode: the axes the model's USB joystick page assigns, 16-bit. EdgeTX
  2.9/2.10 (``radio/src/usb_joystick.cpp``, ``button_ix = 0``, ``axis_ix = 4``) send 32 button
  bits first and the axes after them (20 bytes for 8 axes, the length of a 2.11 classic report:
  decoded by length it is garbage); EdgeTX 2.11 and later send the axes first, then 32 button
  bits and the battery byte (21 bytes for 8 axes).

None of them declares a report id; a descriptor that does (another firmware, or hidapi's
reconstruction on Windows) is decoded with the id byte hidapi puts first. Without a descriptor
(an old hidapi, a read that fails, a descriptor without axes) the report length picks one of the
published layouts above (11, 19 or 20 bytes, :data:`FALLBACK_LAYOUTS`), with a logged warning.

Any report that is not the joystick's (its length or id), or an axis beyond the logical range,
is a dropped sample: counted with its reason (``stats.dropped``, ``stats.last_drop``), never
raised. Sources: OpenTX ``radio/src/targets/common/arm/stm32/usbd_hid_joystick.c``
(``HID_JOYSTICK_ReportDesc``, tags 2.2.4 and release/2.3.15) and ``usb_driver.cpp``
(``usbJoystickUpdate``: axis i carries channel output i + 1); EdgeTX ``radio/src/usb_joystick.cpp``
(tags v2.10.6, v2.11.7, main).

The axes carry the radio's mixer channels 1-8. The default model template of OpenTX and EdgeTX is
RETA (``radio/src/CMakeLists.txt``: ``DEFAULT_TEMPLATE_SETUP 0`` unless the radio has an internal
multi-protocol module, which the X9D Plus has not; OpenTX ``opentx.cpp``: ``bchout_ar[0] = 0x1B``,
``channelOrder`` 1, 2, 3, 4 = Rud, Ele, Thr, Ail, and ``applyDefaultTemplate`` mixes input i to
channel i for the 4 sticks only; EdgeTX ``input_mapping.cpp``: ``_channel_order_lut[0] =
_CHANNEL_ORDER(RUD,ELE,THR,AIL)``, ``model_init.cpp`` ``setDefaultMixes`` the same), so on a factory
radio X is the rudder, Y the elevator, Z the throttle and Rx the aileron, and channels 5-8 stay
centred until the lab mixes a control there. :class:`ChannelMap` assigns axes to the paper's
controls (section II-D, mode 2); its default is RETA with the knob (S2) on channel 5 (Ry), which
the lab must mix there. The set-up (:mod:`devices.transmitter.setup`) finds the real assignment.

The driver takes a device object with ``read(n, timeout_ms) -> list[int]`` and optionally
``get_report_descriptor() -> list[int]`` (``hid.device`` opened on the radio, or a test double).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from devices.common.base import DeviceError, DeviceUnavailable, TransmitterSample
from devices.common.drops import Drops
from devices.common.sources import Latest, ReaderThread
from devices.model.channels import ChannelMap, Sticks
from devices.transmitter.hid_descriptor import JoystickLayout, Report

log = logging.getLogger(__name__)

TARANIS_IDS: tuple[tuple[int, int], ...] = ((0x0483, 0x5710), (0x1209, 0x4F54))
READ_SIZE = 64
MAX_REPORTS_PER_POLL = 64

# The published report descriptors (see the module docstring for the files), used when the radio's
# own cannot be read. The button and axis items are the same in all three; they differ in the
# axis size and range, OpenTX's second Slider (EdgeTX: Dial) and EdgeTX 2.11's battery byte.
_BUTTONS_24 = bytes.fromhex("05 09 19 01 29 18 15 00 25 01 95 18 75 01 81 02")
_AXES_8 = bytes.fromhex("05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 36")
OPENTX_2_2_DESCRIPTOR = (
    bytes.fromhex("05 01 09 05 a1 01 a1 00")
    + _BUTTONS_24
    + _AXES_8
    + bytes.fromhex("15 81 25 7f 75 08 95 08 81 02 c0 c0")
)
OPENTX_2_3_DESCRIPTOR = (
    bytes.fromhex("05 01 09 05 a1 01 a1 00")
    + _BUTTONS_24
    + _AXES_8
    + bytes.fromhex("16 00 00 26 ff 07 75 10 95 08 81 02 c0 c0")
)
EDGETX_2_11_DESCRIPTOR = bytes.fromhex(
    "05 01 09 05 a1 01 09 01 a1 00 05 09 75 01 14 25 01 19 01 29 18 95 18 81 02"
    " 05 01 09 30 09 31 09 32 09 33 09 34 09 35 09 36 09 37 14 26 00 08 75 10 95 08 81 02 c0"
    " 05 06 09 20 14 25 64 75 08 95 01 81 02 c0"
)
FALLBACK_LAYOUTS: dict[int, JoystickLayout] = {
    11: JoystickLayout.from_descriptor(OPENTX_2_2_DESCRIPTOR, "length table: OpenTX 2.2"),
    19: JoystickLayout.from_descriptor(OPENTX_2_3_DESCRIPTOR, "length table: OpenTX 2.3"),
    20: JoystickLayout.from_descriptor(EDGETX_2_11_DESCRIPTOR, "length table: EdgeTX 2.11"),
}
REPORT_LENGTHS = tuple(sorted(FALLBACK_LAYOUTS))
AXIS16_MAX = 2047
AXIS8_MAX = 127


def ids_text() -> str:
    return ", ".join(f"{v:04x}:{p:04x}" for v, p in TARANIS_IDS)


class HidDevice(Protocol):
    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...


def _problem(data: bytes, layout: JoystickLayout | None) -> tuple[str, str] | None:
    if layout is None:
        layout = FALLBACK_LAYOUTS.get(len(data))
        if layout is None:
            return "length", f"{len(data)}-byte report (expected 11, 19 or 20)"
    return layout.problem(data)


def report_problem(data: bytes | Sequence[int], layout: JoystickLayout | None = None) -> str | None:
    """Why a report cannot be used (None when it can): not the report ``layout`` describes (by
    default: a length the length table does not know), or an axis beyond its logical range."""
    p = _problem(bytes(data), layout)
    return None if p is None else p[1]


def decode_report(
    data: bytes | Sequence[int], layout: JoystickLayout | None = None
) -> Report | None:
    """Decode one joystick report with ``layout`` (default: the layout its length names in
    :data:`FALLBACK_LAYOUTS`); None for a report that is not that layout's."""
    b = bytes(data)
    lay = layout if layout is not None else FALLBACK_LAYOUTS.get(len(b))
    return None if lay is None else lay.decode(b)


def encode_report(
    axes: Sequence[float],
    buttons: int = 0,
    length: int = 19,
    layout: JoystickLayout | None = None,
) -> bytes:
    """The report the radio sends for normalised ``axes`` (simulated transmitters and tests):
    with ``layout``, that layout's; else the published layout of ``length`` bytes."""
    if len(axes) != 8:
        raise ValueError("a report has 8 axes")
    if layout is None:
        layout = FALLBACK_LAYOUTS.get(length)
        if layout is None:
            raise ValueError(f"report length must be 11, 19 or 20, got {length}")
    return layout.encode(axes, buttons)


@dataclass
class TaranisStats:
    reports: int = 0
    rejected: int = 0  # reports that are not the joystick report (length, report id)
    rejected_lengths: dict[int, int] = field(default_factory=dict)
    out_of_range: int = 0  # reports with an axis beyond what the radio sends
    read_errors: int = 0
    reopens: int = 0
    last_error: str = ""  # the last read error
    last_open_error: str = ""  # the last failed reopen after it
    drops: Drops = field(default_factory=lambda: Drops("Taranis"))
    layout: str = ""  # where the decoder layout came from: "descriptor: ..." or "length table ..."

    @property
    def dropped(self) -> int:
        """Reports not delivered: a wrong length or an axis out of range."""
        return self.drops.count

    @property
    def last_drop(self) -> str:
        return self.drops.last_reason

    def as_dict(self) -> dict[str, Any]:
        return {
            "reports": self.reports,
            "dropped": self.dropped,
            "last_drop": self.last_drop,
            "rejected": self.rejected,
            "rejected_lengths": dict(self.rejected_lengths),
            "out_of_range": self.out_of_range,
            "read_errors": self.read_errors,
            "reopens": self.reopens,
            "layout": self.layout,
        }


def enumerate_taranis() -> list[dict[str, Any]]:
    """HID devices with a Taranis VID:PID (empty when hidapi or the radio is absent)."""
    try:
        import hid
    except ImportError as exc:
        log.info("hidapi not importable: %s", exc)
        return []
    found = []
    for vid, pid in TARANIS_IDS:
        found.extend(hid.enumerate(vid, pid))
    return found


def open_taranis() -> Any:
    """Open the first Taranis found, as a ``hid.device``; DeviceUnavailable if there is none."""
    try:
        import hid
    except ImportError as exc:
        raise DeviceUnavailable(f"Taranis: the hidapi package cannot be imported ({exc})") from exc
    errors = []
    for vid, pid in TARANIS_IDS:
        dev = hid.device()
        try:
            dev.open(vid, pid)
        except OSError as exc:
            errors.append(f"{vid:04x}:{pid:04x}: {exc}")
            continue
        return dev
    raise DeviceUnavailable(
        f"no Taranis transmitter found (looked for {ids_text()}): " + "; ".join(errors)
    )


class TaranisTransmitter(ReaderThread):
    """Reads reports from a HID device object; ``latest()`` is the newest decoded sample.

    On open the driver asks the device for its report descriptor (``get_report_descriptor()``,
    when the object has it) and decodes every report with the layout it declares; without one
    it decodes by report length (:data:`FALLBACK_LAYOUTS`) and logs a warning once per device.
    A ``layout`` passed in is used as it is. A device opened again after a read error is asked
    again: a radio re-plugged in another joystick mode sends another layout.

    HID reports may arrive only when a control moves, so a read that times out without an error
    still proves the radio is attached: the newest sample is then re-stamped with the time of
    that read, and the run loop's staleness check sees a live device. :meth:`start` runs
    :meth:`run_once` in a reader thread (:class:`~devices.common.sources.ReaderThread`).
    """

    name = "transmitter"

    def __init__(
        self,
        device: HidDevice | None = None,
        *,
        channels: ChannelMap | None = None,
        layout: JoystickLayout | None = None,
        opener: Callable[[], HidDevice] | None = None,
        read_timeout_ms: int = 10,
        reopen_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__("taranis")
        self.channels = channels or ChannelMap()
        self._opener = opener if opener is not None else (open_taranis if device is None else None)
        self._device: Any = device
        self._fixed_layout = layout
        self.layout: JoystickLayout | None = layout  # None: by report length
        self._described = layout is not None
        self.read_timeout_ms = read_timeout_ms
        self.reopen_interval_s = reopen_interval_s
        self._clock = clock
        self.stats = TaranisStats(drops=Drops("Taranis", clock=clock))
        if layout is not None:
            self.stats.layout = f"given: {layout.describe()}"
        self._newest: Latest[TransmitterSample] = Latest(self.name)
        self.status = "idle"

    def open(self) -> None:
        if self._device is None:
            if self._opener is None:
                raise DeviceUnavailable("Taranis: no device and no way to open one")
            self._device = self._opener()
            self.status = "open"
        if not self._described:
            self._described = True
            self.layout = self._read_layout(self._device)

    def _read_layout(self, device: Any) -> JoystickLayout | None:
        """The layout the device's report descriptor declares; None (decode by length) when it
        has none, with a warning saying why."""
        get = getattr(device, "get_report_descriptor", None)
        if get is None:
            why = "this hidapi cannot read report descriptors (hidapi >= 0.14 can)"
        else:
            try:
                desc = bytes(get())
                if not desc:
                    raise DeviceError("HID descriptor: empty")
                layout = JoystickLayout.from_descriptor(desc, "descriptor")
            except (OSError, ValueError, DeviceError) as exc:
                why = f"its report descriptor is unusable ({exc})"
            else:
                self.stats.layout = f"descriptor: {layout.describe()}"
                log.info("Taranis: %s", self.stats.layout)
                return layout
        self.stats.layout = f"length table ({why})"
        log.warning("Taranis: decoding reports by their length: %s", why)
        return None

    def poll(self) -> list[TransmitterSample]:
        """Read the reports available now (waits at most ``read_timeout_ms`` for the first)."""
        self.open()
        out: list[TransmitterSample] = []
        timeout = self.read_timeout_ms
        for _ in range(MAX_REPORTS_PER_POLL):
            data = self._device.read(READ_SIZE, timeout)
            now = self._clock()
            if not data:
                prev = self._newest.latest()
                if prev is not None and not out:
                    self._newest.put(TransmitterSample(now, prev.axes, prev.buttons, prev.raw))
                return out
            b = bytes(data)
            problem = _problem(b, self.layout)
            report = None if problem is not None else decode_report(b, self.layout)
            if report is None:
                kind, why = problem or ("length", f"{len(b)}-byte report")
                if kind == "range":
                    self.stats.out_of_range += 1
                else:
                    n = len(b)
                    self.stats.rejected += 1
                    self.stats.rejected_lengths[n] = self.stats.rejected_lengths.get(n, 0) + 1
                self.stats.drops.drop(why)
            else:
                self.stats.reports += 1
                sample = TransmitterSample(now, report.axes, report.buttons, report.raw)
                self._newest.put(sample)
                out.append(sample)
            timeout = 0
        return out

    def latest(self) -> TransmitterSample | None:
        return self._newest.latest()

    def sticks(self, sample: TransmitterSample) -> Sticks:
        return self.channels.sticks(sample.axes)

    def step(self) -> list[TransmitterSample]:
        """One reader-loop step, returning the samples read: poll, or after a read error close
        the device, wait ``reopen_interval_s`` and try to open it again. Never raises a read or
        open error: it is counted (``stats.read_errors``, ``stats.reopens``) and kept in
        ``stats.last_error`` (``stats.last_open_error`` for a failed reopen). ``swarm-study devices transmitter`` calls it directly to print
        every report; the reader thread (:meth:`run_once`) keeps only the newest."""
        try:
            samples = self.poll()
            self.status = "streaming"
            return samples
        except (OSError, DeviceUnavailable) as exc:
            self.stats.read_errors += 1
            self.stats.last_error = str(exc)
            log.warning("Taranis: %s", exc)
            self.status = "reconnecting"
            if self._opener is not None:
                self._close_device()
            self.sleep(self.reopen_interval_s)
            if self._opener is not None:
                try:
                    self.open()
                    self.stats.reopens += 1
                except (OSError, DeviceUnavailable) as exc2:
                    self.stats.last_open_error = str(exc2)
                    log.info("Taranis: reopen failed: %s", exc2)
            return []

    def run_once(self) -> None:
        """One reader-thread step (:meth:`step`)."""
        self.step()

    def _close_device(self) -> None:
        dev, self._device = self._device, None
        if self._fixed_layout is None:
            self._described = False  # the next device is asked for its descriptor again
        close = getattr(dev, "close", None)
        if close is not None:
            try:
                close()
            except OSError as exc:
                log.debug("Taranis close: %s", exc)

    def close(self) -> None:
        self.stop()
        if self._opener is not None:
            self._close_device()
        self.status = "closed"

    def __enter__(self) -> TaranisTransmitter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
