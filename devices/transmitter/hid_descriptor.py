"""A small USB HID report descriptor parser, and the joystick decoder layout built from it.

Why: the Taranis sends different input reports depending on its firmware and its USB joystick
mode (docs/design.md section 10), and a report's length alone cannot tell them apart: EdgeTX 2.10's
"advanced" mode sends 4 button bytes and then 8 axes (20 bytes), the same length as EdgeTX 2.11's
classic report (3 button bytes, 8 axes, a battery byte). The radio's report descriptor says
exactly where each field lies, so the driver reads it once (hidapi's
``device.get_report_descriptor()``) and decodes every report from it.

The parser follows the HID 1.11 specification (section 6.2.2): short items (a prefix byte with
size, type and tag, then 0, 1, 2 or 4 data bytes, little-endian), long items skipped; the global
state (usage page, logical minimum/maximum, report size, report count, report id, push/pop) and
the local state (usages, usage minimum/maximum, cleared after every main item); every *Input*
main item adds ``report count`` fields of ``report size`` bits at the running bit offset of its
report id. Logical minimum and maximum are signed; a maximum that reads below the minimum is
taken unsigned (a common descriptor quirk, ``25 FF`` meaning 255). Output and feature items
only advance their own offsets and are not kept.

:class:`JoystickLayout` turns the input fields into a decoder: the bits on the Button page are
the buttons (bit i = the i-th button bit in report order); the axes go to 8 slots named as the
classic Taranis report names them (X, Y, Z, Rx, Ry, Rz, Slider, Dial): Generic Desktop X..Rz to
slots 0-5, the first Slider to slot 6 and a second Slider (OpenTX sends two) or a Dial to slot 7;
any other axis (Wheel, Simulation Controls such as Rudder or Throttle, a repeated usage) takes
the first free slot in report order. So an EdgeTX advanced-mode radio whose outputs are mapped
to the same axis usages decodes to the same slots as a classic one. Values are normalised with
the field's logical range: centre ``(min + max + 1) // 2`` (1024 for 0..2047 and 0..2048, 0 for
-127..127: what the firmware sends for a channel output of 0), half-span the larger distance
from the centre to an end, clipped to [-1, 1].
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from devices.common.base import DeviceError
from devices.model.channels import AXIS_NAMES

log = logging.getLogger(__name__)

# Item types (HID 1.11 section 6.2.2.2)
MAIN, GLOBAL, LOCAL = 0, 1, 2
# Main item tags
INPUT, OUTPUT, COLLECTION, FEATURE, END_COLLECTION = 0x8, 0x9, 0xA, 0xB, 0xC
# Global item tags
USAGE_PAGE, LOGICAL_MIN, LOGICAL_MAX = 0x0, 0x1, 0x2
REPORT_SIZE, REPORT_ID, REPORT_COUNT, PUSH, POP = 0x7, 0x8, 0x9, 0xA, 0xB
# Local item tags
USAGE, USAGE_MIN, USAGE_MAX = 0x0, 0x1, 0x2

PAGE_GENERIC_DESKTOP = 0x01
PAGE_SIMULATION = 0x02
PAGE_BUTTON = 0x09

# Generic Desktop usages (HID Usage Tables 1.3, section 4)
_DESKTOP_AXES = {
    0x30: "X",
    0x31: "Y",
    0x32: "Z",
    0x33: "Rx",
    0x34: "Ry",
    0x35: "Rz",
    0x36: "Slider",
    0x37: "Dial",
    0x38: "Wheel",
}
# Simulation Controls usages (section 5) that EdgeTX's advanced mode can send
_SIM_AXES = {
    0xB0: "Aileron",
    0xB8: "Elevator",
    0xBA: "Rudder",
    0xBB: "Throttle",
    0xC4: "Accelerator",
    0xC5: "Brake",
    0xC8: "Steering",
}
MAX_DESCRIPTOR = 4096  # HID_API_MAX_REPORT_DESCRIPTOR_SIZE
MAX_REPORT_BITS = 8 * 1024


@dataclass(frozen=True)
class Item:
    """One short item: its type (MAIN, GLOBAL, LOCAL), tag and data bytes."""

    kind: int
    tag: int
    data: bytes

    @property
    def unsigned(self) -> int:
        return int.from_bytes(self.data, "little")

    @property
    def signed(self) -> int:
        return int.from_bytes(self.data, "little", signed=True) if self.data else 0


@dataclass(frozen=True)
class Field:
    """One input field: ``size`` bits at ``offset`` bits into the report (after the id byte)."""

    offset: int
    size: int
    usage_page: int
    usage: int
    logical_min: int
    logical_max: int
    flags: int  # the Input item's data bits: bit 0 constant, bit 1 variable, bit 2 relative

    @property
    def constant(self) -> bool:
        return bool(self.flags & 0x01)

    @property
    def variable(self) -> bool:
        return bool(self.flags & 0x02)

    @property
    def signed(self) -> bool:
        return self.logical_min < 0

    def extract(self, value: int) -> int:
        """This field's value out of the report's bytes read as one little-endian integer."""
        v = (value >> self.offset) & ((1 << self.size) - 1)
        if self.signed and v >= 1 << (self.size - 1):
            v -= 1 << self.size
        return v


@dataclass
class InputReport:
    """The input fields of one report id (``None``: the descriptor declares no ids)."""

    report_id: int | None
    fields: list[Field] = field(default_factory=list)
    bits: int = 0

    @property
    def length(self) -> int:
        """Bytes of report data, not counting the report id byte."""
        return (self.bits + 7) // 8


def items(descriptor: bytes | Sequence[int]) -> list[Item]:
    """The short items of a descriptor; DeviceError for one cut off by the end."""
    d = bytes(descriptor)
    out: list[Item] = []
    i = 0
    while i < len(d):
        prefix = d[i]
        if prefix == 0xFE:  # long item: size, tag, data; no standard use, skipped
            if i + 2 >= len(d):
                raise DeviceError(f"HID descriptor: long item cut off at byte {i}")
            i += 3 + d[i + 1]
            continue
        size = (0, 1, 2, 4)[prefix & 0x03]
        if i + 1 + size > len(d):
            raise DeviceError(f"HID descriptor: item 0x{prefix:02x} at byte {i} is cut off")
        out.append(Item((prefix >> 2) & 0x03, prefix >> 4, d[i + 1 : i + 1 + size]))
        i += 1 + size
    if i > len(d):
        raise DeviceError("HID descriptor: long item runs past the end")
    return out


@dataclass
class _Globals:
    usage_page: int = 0
    logical_min: int = 0
    logical_max: int = 0
    logical_max_raw: bytes = b""
    report_size: int = 0
    report_count: int = 0
    report_id: int | None = None

    def copy(self) -> _Globals:
        return _Globals(**vars(self))


def parse(descriptor: bytes | Sequence[int]) -> dict[int | None, InputReport]:
    """The input reports a descriptor declares, keyed by report id (``None`` when it has none).

    DeviceError for a descriptor that cannot describe a report: an item cut off, report id 0
    (reserved), Pop without Push, ids on some reports but not others, or a report over 1 KiB."""
    parser = _Parser()
    for it in items(descriptor):
        parser.item(it)
    return parser.finish()


@dataclass
class _Parser:
    """The parser's state while it walks a descriptor's items: the global state and its Push
    stack, the local state (usages, cleared after every main item), and what the main items
    declared so far."""

    g: _Globals = field(default_factory=_Globals)
    stack: list[_Globals] = field(default_factory=list)
    usages: list[int] = field(default_factory=list)
    usage_min: int | None = None
    reports: dict[int | None, InputReport] = field(default_factory=dict)
    other_bits: dict[tuple[int, int | None], int] = field(default_factory=dict)
    saw_ids: bool = False
    saw_no_id: bool = False

    def item(self, it: Item) -> None:
        if it.kind == GLOBAL:
            self._global(it)
        elif it.kind == LOCAL:
            self._local(it)
        elif it.kind == MAIN:
            self._main(it)

    def finish(self) -> dict[int | None, InputReport]:
        if self.saw_ids and self.saw_no_id:
            raise DeviceError("HID descriptor: report ids on some reports but not on others")
        return self.reports

    def _global(self, it: Item) -> None:
        g, tag = self.g, it.tag
        if tag == USAGE_PAGE:
            g.usage_page = it.unsigned
        elif tag == LOGICAL_MIN:
            g.logical_min = it.signed
        elif tag == LOGICAL_MAX:
            g.logical_max, g.logical_max_raw = it.signed, it.data
        elif tag == REPORT_SIZE:
            g.report_size = it.unsigned
        elif tag == REPORT_COUNT:
            g.report_count = it.unsigned
        elif tag == REPORT_ID:
            if it.unsigned == 0:
                raise DeviceError("HID descriptor: report id 0 is reserved")
            g.report_id = it.unsigned
        elif tag == PUSH:
            self.stack.append(g.copy())
        elif tag == POP:
            if not self.stack:
                raise DeviceError("HID descriptor: Pop without Push")
            self.g = self.stack.pop()

    def _local(self, it: Item) -> None:
        page = self.g.usage_page
        if it.tag == USAGE:
            self.usages.append(_full_usage(it, page))
        elif it.tag == USAGE_MIN:
            self.usage_min = _full_usage(it, page)
        elif it.tag == USAGE_MAX and self.usage_min is not None:
            usage_max = _full_usage(it, page)
            if usage_max - self.usage_min > 0xFFFF:
                raise DeviceError("HID descriptor: a usage range over 65536 usages")
            self.usages.extend(range(self.usage_min, usage_max + 1))
            self.usage_min = None

    def _main(self, it: Item) -> None:
        if it.tag in (INPUT, OUTPUT, FEATURE):
            g = self.g
            if g.report_count > MAX_REPORT_BITS or g.report_size > MAX_REPORT_BITS:
                raise DeviceError(
                    f"HID descriptor: {g.report_count} fields of {g.report_size} bits"
                )
            if g.report_id is None:
                self.saw_no_id = True
            else:
                self.saw_ids = True
            if it.tag == INPUT:
                self._input(it.unsigned)
            else:  # output and feature items only advance their own offsets
                key = (it.tag, g.report_id)
                self.other_bits[key] = self.other_bits.get(key, 0) + g.report_size * g.report_count
        self.usages, self.usage_min = [], None  # local state ends with every main item

    def _input(self, flags: int) -> None:
        """An Input item: ``report count`` fields of ``report size`` bits, each with the usage
        at its index (the last usage repeats; 0 when there is none)."""
        g, usages = self.g, self.usages
        rep = self.reports.setdefault(g.report_id, InputReport(g.report_id))
        lmax = g.logical_max
        if lmax < g.logical_min:  # the quirk: an unsigned maximum
            lmax = int.from_bytes(g.logical_max_raw, "little")
        for k in range(g.report_count if g.report_size else 0):
            u = usages[min(k, len(usages) - 1)] if usages else 0
            rep.fields.append(
                Field(rep.bits, g.report_size, u >> 16, u & 0xFFFF, g.logical_min, lmax, flags)
            )
            rep.bits += g.report_size
        if rep.bits > MAX_REPORT_BITS:
            raise DeviceError("HID descriptor: an input report over 1 KiB")


def _full_usage(it: Item, page: int) -> int:
    """A usage as page << 16 | id: a 4-byte usage carries its own page (HID 1.11 6.2.2.8)."""
    return it.unsigned if len(it.data) == 4 else (page << 16) | it.unsigned


def usage_name(page: int, usage: int) -> str:
    if page == PAGE_GENERIC_DESKTOP and usage in _DESKTOP_AXES:
        return _DESKTOP_AXES[usage]
    if page == PAGE_SIMULATION and usage in _SIM_AXES:
        return _SIM_AXES[usage]
    return f"usage 0x{page:02x}:0x{usage:02x}"


def _is_axis(f: Field) -> bool:
    if f.constant or not f.variable or f.size < 2:
        return False
    if f.usage_page == PAGE_GENERIC_DESKTOP:
        return f.usage in _DESKTOP_AXES
    return f.usage_page == PAGE_SIMULATION


def _is_button(f: Field) -> bool:
    return f.usage_page == PAGE_BUTTON and f.variable and not f.constant and f.size == 1


@dataclass(frozen=True)
class Axis:
    """An input field in one of the 8 axis slots, with its range and the usage it carries."""

    slot: int
    name: str  # the usage's name (X, Slider, Rudder...)
    field: Field
    centre: int
    half: int

    def counts(self, a: float) -> int:
        """The value the radio sends for normalised ``a`` (clipped to the logical range)."""
        f = self.field
        return max(f.logical_min, min(f.logical_max, round(a * self.half + self.centre)))


@dataclass(frozen=True)
class Report:
    """One decoded joystick report."""

    buttons: int
    raw: tuple[int, ...]  # axis values as sent, in the 8 slots X..Dial
    axes: tuple[float, ...]  # normalised to [-1, 1]


class JoystickLayout:
    """Decodes the input report that carries the joystick's axes (see the module docstring)."""

    def __init__(self, report: InputReport, *, uses_ids: bool, source: str = "") -> None:
        self.report_id = report.report_id
        self.uses_ids = uses_ids
        self.length = report.length
        self.source = source
        self.buttons = tuple(f for f in report.fields if _is_button(f))
        slots = _assign_slots([f for f in report.fields if _is_axis(f)])
        if not any(slots):
            raise DeviceError("HID descriptor: no joystick axes in the input report")
        self.axes: tuple[Axis | None, ...] = tuple(slots)
        present = [a for a in slots if a is not None]
        self._fill = present[0].centre if present else 0
        self._compile(present)

    def _compile(self, present: list[Axis]) -> None:
        """A struct for byte-aligned 8/16/32-bit axes and one mask for contiguous button bits:
        the reader and the simulated twins decode every report, hundreds a second."""
        self._present = tuple(present)
        self._all_slots = [a.slot for a in present] == list(range(len(AXIS_NAMES)))
        self._centres = tuple(a.centre for a in present)
        self._halves = tuple(a.half for a in present)
        b = self.buttons
        n = len(b)
        self._button_shift: int | None = None
        if n and all(f.offset == b[0].offset + i for i, f in enumerate(b)):
            self._button_shift = b[0].offset
        self._struct: struct.Struct | None = None
        self._struct_order: tuple[int, ...] = ()
        self._struct_identity = False
        codes = {8: "b", 16: "h", 32: "i"}
        by_offset = sorted(range(len(present)), key=lambda i: present[i].field.offset)
        fmt, pos = "<", 0
        for i in by_offset:
            f = present[i].field
            if f.offset % 8 or f.size not in codes or f.offset // 8 < pos:
                return
            c = codes[f.size]
            fmt += "x" * (f.offset // 8 - pos) + (c if f.signed else c.upper())
            pos = f.offset // 8 + f.size // 8
        self._struct = struct.Struct(fmt)
        order = [0] * len(present)
        for k, i in enumerate(by_offset):
            order[i] = k
        self._struct_order = tuple(order)
        self._struct_identity = self._struct_order == tuple(range(len(order)))

    def _axis_values(self, body: bytes) -> tuple[int, ...]:
        """The present axes' values, in slot order."""
        if self._struct is not None:
            vals = self._struct.unpack_from(body)
            if self._struct_identity:
                return vals
            return tuple(vals[k] for k in self._struct_order)
        value = int.from_bytes(body, "little")
        return tuple(a.field.extract(value) for a in self._present)

    def _button_bits(self, body: bytes) -> int:
        n = len(self.buttons)
        if not n:
            return 0
        value = int.from_bytes(body, "little")
        if self._button_shift is not None:
            return (value >> self._button_shift) & ((1 << n) - 1)
        out = 0
        for i, f in enumerate(self.buttons):
            if (value >> f.offset) & 1:
                out |= 1 << i
        return out

    @classmethod
    def from_descriptor(cls, descriptor: bytes | Sequence[int], source: str = "") -> JoystickLayout:
        """The layout of the input report with the most axes; DeviceError if there is none."""
        reports = parse(descriptor)
        best = max(
            reports.values(),
            key=lambda r: sum(_is_axis(f) for f in r.fields),
            default=None,
        )
        if best is None or not any(_is_axis(f) for f in best.fields):
            raise DeviceError("HID descriptor: no input report with joystick axes")
        uses_ids = any(k is not None for k in reports)
        return cls(best, uses_ids=uses_ids, source=source)

    def describe(self) -> str:
        """One line for the log and the set-up page: the report's layout."""
        rid = f"report id {self.report_id}, " if self.report_id is not None else ""
        axes = ", ".join(
            f"{AXIS_NAMES[a.slot]}={a.name}/{a.field.size}b@{a.field.offset}"
            for a in self.axes
            if a is not None
        )
        return f"{rid}{self.length} bytes, {len(self.buttons)} buttons, axes {axes}"

    def _body(self, data: bytes) -> tuple[bytes | None, str]:
        """The report's data without its id byte, or None and why it is not this report."""
        if self.report_id is not None:
            if not data:
                return None, "empty report"
            if data[0] != self.report_id:
                return None, f"report id {data[0]} (the joystick's is {self.report_id})"
            body = data[1:]
            if len(body) < self.length:
                return None, f"{len(data)}-byte report (expected {self.length + 1})"
            return body[: self.length], ""  # Windows pads to the longest report of the device
        if len(data) != self.length:
            return None, f"{len(data)}-byte report (expected {self.length})"
        return data, ""

    def problem(self, data: bytes | Sequence[int]) -> tuple[str, str] | None:
        """Why a report cannot be used, as (kind, reason), kind ``"length"`` (not this report)
        or ``"range"`` (an axis beyond the logical range); None when it can."""
        body, why = self._body(bytes(data))
        if body is None:
            return "length", why
        for a, v in zip(self._present, self._axis_values(body), strict=True):
            if not a.field.logical_min <= v <= a.field.logical_max:
                lo, hi = a.field.logical_min, a.field.logical_max
                return "range", f"axis {AXIS_NAMES[a.slot]} is {v}, beyond {lo}..{hi}"
        return None

    def decode(self, data: bytes | Sequence[int]) -> Report | None:
        """Buttons, the 8 slots' raw values and normalised axes; None when the report is not
        this layout's (its length or id). An absent slot reads as the centre count and 0.0."""
        body, _ = self._body(bytes(data))
        if body is None:
            return None
        vals = self._axis_values(body)
        buttons = self._button_bits(body)
        if self._all_slots:  # every slot present, in slot order: the classic layouts
            norm = [
                (v - c) / hf for v, c, hf in zip(vals, self._centres, self._halves, strict=True)
            ]
            if not all(-1.0 <= x <= 1.0 for x in norm):
                norm = [max(-1.0, min(1.0, x)) for x in norm]
            return Report(buttons, vals, tuple(norm))
        raw = [self._fill] * len(self.axes)
        norm = [0.0] * len(self.axes)
        for a, v in zip(self._present, vals, strict=True):
            raw[a.slot] = v
            norm[a.slot] = max(-1.0, min(1.0, (v - a.centre) / a.half))
        return Report(buttons, tuple(raw), tuple(norm))

    def encode(self, axes: Sequence[float], buttons: int = 0) -> bytes:
        """The report the radio sends for 8 normalised slot values (simulated radios, tests);
        other fields (padding, battery) are 0."""
        if len(axes) != len(AXIS_NAMES):
            raise ValueError("a report has 8 axes")
        if self._struct is not None and self._button_shift is not None:
            out = bytearray(self.length)
            vals = [a.counts(float(axes[a.slot])) for a in self._present]
            if self._struct_identity:
                self._struct.pack_into(out, 0, *vals)
            else:
                ordered = [0] * len(vals)
                for i, k in enumerate(self._struct_order):
                    ordered[k] = vals[i]
                self._struct.pack_into(out, 0, *ordered)
            bits = (buttons & ((1 << len(self.buttons)) - 1)) << self._button_shift
            merged = int.from_bytes(out, "little") | bits
            body = merged.to_bytes(self.length, "little")
            return body if self.report_id is None else bytes([self.report_id]) + body
        value = 0
        for i, f in enumerate(self.buttons):
            if (buttons >> i) & 1:
                value |= 1 << f.offset
        for a, x in zip(self.axes, axes, strict=True):
            if a is None:
                continue
            v = a.counts(float(x)) & ((1 << a.field.size) - 1)
            value |= v << a.field.offset
        body = value.to_bytes(self.length, "little")
        return body if self.report_id is None else bytes([self.report_id]) + body


def _axis(slot: int, name: str, f: Field) -> Axis:
    centre = (f.logical_min + f.logical_max + 1) // 2
    half = max(f.logical_max - centre, centre - f.logical_min, 1)
    return Axis(slot, name, f, centre, half)


# The slots an axis usage goes to first, in order of preference: X..Rz their own, the first
# Slider to slot 6 and a second one (or a Dial) to slot 7.
_PREFERRED_SLOTS: dict[str, tuple[int, ...]] = {
    **{name: (i,) for i, name in enumerate(AXIS_NAMES[:6])},
    "Slider": (6, 7),
    "Dial": (7, 6),
}


def _assign_slots(candidates: list[Field]) -> list[Axis | None]:
    """The 8 axis slots filled from the axis fields in report order: each takes its preferred
    free slot; those left over (other usages, repeats) then take the first free ones."""
    slots: list[Axis | None] = [None] * len(AXIS_NAMES)
    rest: list[Field] = []
    for f in candidates:
        name = usage_name(f.usage_page, f.usage)
        slot = next((s for s in _PREFERRED_SLOTS.get(name, ()) if slots[s] is None), None)
        if slot is None:
            rest.append(f)
        else:
            slots[slot] = _axis(slot, name, f)
    for f in rest:
        slot = next((s for s, a in enumerate(slots) if a is None), None)
        name = usage_name(f.usage_page, f.usage)
        if slot is None:
            log.info("HID joystick: more than 8 axes, %s at bit %d ignored", name, f.offset)
            continue
        slots[slot] = _axis(slot, name, f)
    return slots
