"""The pre-session device check: is every device there, fast enough, fresh and sane?

Before a participant arrives the experimenter wants one table that says whether the rig is ready:
for each device whether it was found (the driver, or which twin stands in for it), the rate it
delivered over a few seconds against its nominal rate, the age of its newest sample, and whether
its values make sense (the IMU's quaternion has unit norm, the transmitter's channels are inside
their range, the headset and both controllers are tracked), plus the OpenXR runtime and the
extensions it offers. ``swarm-study devices check`` prints the table, the start screen shows it,
and the console saves it with the participant it preceded (``checks/device-check.json`` in the
participant's folder), so a reviewer can see what the rig looked like on the day.

:func:`run_check` is Qt-free and reads the rig only through its public face (``keys``,
``history``, ``status``), so it judges a hardware rig and a simulated one by the same rules; a
simulated device passes or fails on its own samples and is marked simulated, which a hardware
session reports as a failure (the participant would fly a twin).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from devices.common.base import (
    ControllerSample,
    DeviceSample,
    HeadSample,
    ImuSample,
    TransmitterSample,
)
from devices.common.status import DEGRADED_RATE, DeviceStatus

if TYPE_CHECKING:
    from devices.rig import DeviceRig

log = logging.getLogger(__name__)

CHECK_S = 3.0  # seconds of samples the check judges
QUAT_NORM_TOLERANCE = 0.02  # |q| within 1 +- this (the LPMS sends unit quaternions)
AXIS_LIMIT = 1.0  # transmitter axes are normalised to [-1, 1]
XR_PROBE_TIMEOUT_S = 5.0  # a runtime that does not answer in this time is reported as hung


@dataclass(frozen=True)
class CheckItem:
    """One row of the check: ``ok`` is True (pass), False (fail) or None (information)."""

    device: str
    item: str
    value: str
    expected: str = ""
    ok: bool | None = None

    @property
    def verdict(self) -> str:
        return {True: "pass", False: "FAIL", None: "info"}[self.ok]


@dataclass(frozen=True)
class CheckReport:
    """The whole check: when, how long, in which mode, and its rows."""

    started_at: str
    duration_s: float
    mode: str
    items: tuple[CheckItem, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        return all(i.ok is not False for i in self.items)

    @property
    def failures(self) -> list[CheckItem]:
        return [i for i in self.items if i.ok is False]

    def to_dict(self) -> dict[str, Any]:
        return {
            "started_at": self.started_at,
            "duration_s": self.duration_s,
            "mode": self.mode,
            "passed": self.passed,
            "items": [asdict(i) | {"verdict": i.verdict} for i in self.items],
        }

    def table_text(self) -> str:
        """The table as fixed-width text (the CLI's output)."""
        headers = ("device", "check", "value", "expected", "")
        rows = [(i.device, i.item, i.value, i.expected, i.verdict) for i in self.items]
        widths = [max(len(str(r[c])) for r in [headers, *rows]) for c in range(len(headers))]
        lines = [
            "  ".join(str(v).ljust(w) for v, w in zip(r, widths, strict=True))
            for r in [headers, *rows]
        ]
        lines.insert(1, "  ".join("-" * w for w in widths))
        verdict = (
            "PASSED" if self.passed else f"FAILED ({len(self.failures)} of {len(self.items)} rows)"
        )
        lines.append(f"device check {verdict}: {self.mode} mode, {self.duration_s:.1f} s")
        return "\n".join(lines)


# ---- value sanity, one rule per sample kind ----------------------------------------------
def _imu_problem(sample: ImuSample) -> str | None:
    q = sample.quat_wxyz
    if q is None:
        return "no quaternion in the stream (enable it in the sensor's output)"
    if not all(math.isfinite(v) for v in q):
        return "quaternion not finite"
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
        return f"quaternion norm {norm:.3f} (the int16 scale may not match the firmware)"
    return None


def _transmitter_problem(sample: TransmitterSample) -> str | None:
    for i, a in enumerate(sample.axes):
        if not math.isfinite(a) or abs(a) > AXIS_LIMIT:
            return f"axis {i} is {a}, outside [-1, 1]"
    return None


def _head_problem(sample: HeadSample) -> str | None:
    if not math.isfinite(sample.yaw_deg) or not all(math.isfinite(v) for v in sample.position):
        return "head pose not finite"
    return None


def _controller_problem(sample: ControllerSample) -> str | None:
    lost = [n for n, ok in (("left", sample.left_valid), ("right", sample.right_valid)) if not ok]
    if lost:
        return f"{' and '.join(lost)} controller not tracked"
    return None


@dataclass(frozen=True)
class _SanityRule:
    """What the check expects of one sample kind (the table's text) and the rule itself."""

    kind: type
    expected: str
    problem: Callable[[Any], str | None]


_SANITY_RULES = (
    _SanityRule(ImuSample, f"|q| = 1 +- {QUAT_NORM_TOLERANCE}", _imu_problem),
    _SanityRule(TransmitterSample, "all channels in [-1, 1]", _transmitter_problem),
    _SanityRule(HeadSample, "finite pose", _head_problem),
    _SanityRule(ControllerSample, "both controllers tracked", _controller_problem),
)
_RULE_BY_KIND = {rule.kind: rule for rule in _SANITY_RULES}
_EXPECTED = {rule.kind: rule.expected for rule in _SANITY_RULES}


def sanity_problem(sample: DeviceSample) -> str | None:
    """Why a sample's values cannot be right (None when they can)."""
    rule = _RULE_BY_KIND.get(type(sample))
    if rule is None:  # a subclass of a sample kind
        rule = next((r for r in _SANITY_RULES if isinstance(sample, r.kind)), None)
    if rule is None:
        return f"unknown sample type {type(sample).__name__}"
    return rule.problem(sample)


def _sanity_item(label: str, samples: Sequence[DeviceSample]) -> CheckItem:
    kind = type(samples[-1]) if samples else None
    exp = _EXPECTED.get(kind, "") if kind else ""
    if not samples:
        return CheckItem(label, "values", "no samples", exp, False)
    bad = [(s, p) for s in samples if (p := sanity_problem(s)) is not None]
    if not bad:
        return CheckItem(label, "values", f"{len(samples)} samples sane", exp, True)
    return CheckItem(label, "values", f"{len(bad)} of {len(samples)} bad: {bad[-1][1]}", exp, False)


# ---- OpenXR runtime --------------------------------------------------------------------
@dataclass(frozen=True)
class XrProbe:
    status: str  # runtime_status()'s line
    extensions: tuple[str, ...] = ()
    present: bool = False


class XrProber:
    """The runtime's line and extensions, probed in a worker thread started at once, so that
    it runs while the devices are watched; :meth:`result` waits at most until the deadline (a
    runtime can hang in its calls, and the check must still finish)."""

    def __init__(self, timeout_s: float = XR_PROBE_TIMEOUT_S) -> None:
        self.timeout_s = timeout_s
        self._box: dict[str, XrProbe] = {}
        self._deadline = time.monotonic() + timeout_s
        self._worker = threading.Thread(target=self._probe, name="openxr-probe", daemon=True)
        self._worker.start()

    def _probe(self) -> None:
        try:
            from devices.headset import openxr

            status = openxr.runtime_status()
            exts: tuple[str, ...] = ()
            present = status.startswith("runtime:")
            if present:
                exts = openxr.instance_extensions()
            self._box["probe"] = XrProbe(status, exts, present)
        except Exception as exc:  # any runtime failure is a row of the table, not a crash
            log.warning("OpenXR probe failed", exc_info=True)
            self._box["probe"] = XrProbe(f"the OpenXR probe failed ({exc})")

    def result(self) -> XrProbe:
        self._worker.join(max(0.0, self._deadline - time.monotonic()))
        if self._worker.is_alive():
            return XrProbe(
                f"the OpenXR runtime did not answer within {self.timeout_s:.0f} s (hung)"
            )
        return self._box.get("probe", XrProbe("the OpenXR probe failed (see the log)"))


def _xr_items(probe: XrProbe, hardware: bool) -> list[CheckItem]:
    items = [
        CheckItem(
            "OpenXR",
            "runtime",
            probe.status,
            "a runtime and a headset",
            probe.present if hardware else None,
        )
    ]
    if probe.present:
        have = set(probe.extensions)
        gl = [e for e in ("XR_KHR_opengl_enable", "XR_MNDX_egl_enable") if e in have]
        items.append(
            CheckItem(
                "OpenXR",
                "graphics binding",
                ", ".join(gl) or "none",
                "XR_KHR_opengl_enable or XR_MNDX_egl_enable",
                bool(gl) if hardware else None,
            )
        )
        items.append(CheckItem("OpenXR", "extensions", ", ".join(probe.extensions) or "none"))
    return items


# ---- the check ---------------------------------------------------------------------------
class PendingCheck:
    """A check that is watching the devices: :func:`start_check` begins it, :meth:`finish`
    judges what arrived since (the console starts it, lets its event loop run for the window,
    then finishes it; the CLI sleeps in between)."""

    def __init__(self, rig: DeviceRig, probe: Callable[[], XrProber] | None = XrProber) -> None:
        self.rig = rig
        self.started_at = datetime.now(UTC).isoformat(timespec="seconds")
        self.t0 = rig.clock()
        self._prober = probe() if probe is not None else None

    def finish(self) -> CheckReport:
        rig = self.rig
        hardware = rig.config.mode == "hardware"
        t1 = rig.clock()
        span = max(t1 - self.t0, 1e-9)
        statuses = {s.key: s for s in rig.status()}
        items: list[CheckItem] = []
        for key in rig.keys:
            items += _device_items(rig, statuses[key], self.t0, t1, span, hardware)
        if self._prober is not None:
            items += _xr_items(self._prober.result(), hardware)
        return CheckReport(self.started_at, round(span, 3), rig.config.mode, tuple(items))


def start_check(rig: DeviceRig, probe: Callable[[], XrProber] | None = XrProber) -> PendingCheck:
    """Begin watching a started rig (and probing the OpenXR runtime, unless ``probe`` is None)."""
    return PendingCheck(rig, probe)


def _device_items(
    rig: DeviceRig, st: DeviceStatus, t0: float, t1: float, span: float, hardware: bool
) -> list[CheckItem]:
    window = [s for s in rig.history(st.key).samples() if t0 <= s.t <= t1]
    if not st.simulated:
        found = "driver open"
    else:
        found = "MISSING: its simulated twin stands in" if hardware else "simulated twin"
    items = [
        CheckItem(st.label, "found", found, "the device", (not st.simulated) if hardware else None)
    ]
    rate = len(window) / span
    if st.nominal_hz:
        floor = DEGRADED_RATE * st.nominal_hz
        expected = f">= {floor:.0f} Hz (nominal {st.nominal_hz:.0f})"
        items.append(CheckItem(st.label, "rate", f"{rate:.1f} Hz", expected, rate >= floor))
    else:
        items.append(CheckItem(st.label, "rate", f"{rate:.1f} Hz", "> 0 Hz", rate > 0))
    age_limit = max(rig.stale_after_s, 2.0 / st.nominal_hz if st.nominal_hz else 0.0)
    age = "none" if math.isinf(st.age_s) else f"{st.age_s * 1000:.0f} ms"
    items.append(
        CheckItem(
            st.label, "sample age", age, f"<= {age_limit * 1000:.0f} ms", st.age_s <= age_limit
        )
    )
    items.append(_sanity_item(st.label, window))
    return items


def run_check(
    rig: DeviceRig,
    duration_s: float = CHECK_S,
    *,
    sleep: Callable[[float], None] = time.sleep,
    probe: Callable[[], XrProber] | None = XrProber,
) -> CheckReport:
    """Watch every device of a started rig for ``duration_s`` and judge it (module docstring);
    ``probe=None`` leaves the OpenXR runtime out."""
    pending = start_check(rig, probe)
    sleep(duration_s)
    return pending.finish()
