"""Lab streaming layer outlets for a lab's co-recording, Qt-free.

Labs that run body-motion studies record EEG, eye tracking or motion capture next to the study
with LSL and LabRecorder. When ``lsl.enabled`` is set (the lab settings file, ``--lsl``) every run
publishes, each with a stable ``source_id`` ``{source_prefix}/{stream}`` (LabRecorder recovers a
stream by it after a dropout):

* ``Commands`` (``commands``): the delivered command ``u_t``, one sample per ``samples.csv``
  row, in ``double64`` so the values are the log's (which rounds them to 4 decimals).
* ``Signals`` (``signals``): the mapping's raw signals of each row (``raw_*`` in samples.csv):
  the torso inclinations, head-yaw deviation, hand height and separation of the body, or the
  five transmitter controls.
* ``Swarm`` (``swarm``): centroid, focal agent and its position, heading, spacing and the counts
  of connected and crashed agents, gates passed and stars collected.
* one stream per input device, with what the device delivered (``imu``: quaternion and Euler
  angles; ``head``: yaw and position; ``hands``: both controller positions and tracking flags;
  ``transmitter``: the 8 HID axes). The run loop polls the newest sample each tick, so a device
  faster than the tick rate is thinned to the tick rate: these streams are ``irregular``.
* ``Markers`` (``markers``): ``run_start``/``run_stop`` with the run id, every event of
  ``events.csv`` (gates, stars, crashes, disconnections, faults ...; :func:`marker_text`) and the
  console's questionnaire submissions. In the console one marker outlet lives as long as the
  participant is open (:class:`MarkerOutlet`), so submissions between runs are on the same stream.

Every stream's ``desc`` names the participant, run, step, interface, course and the software
version and git sha (:class:`StreamContext`); the channels carry labels and units.

**Timestamps.** A row of samples.csv at simulation time ``t`` is pushed with the LSL time
``clock_at_t0 + t``, where ``clock_at_t0`` is the LSL clock at the moment the paced schedule
started (``t = 0``); it goes into ``meta.json`` (``lsl.clock_at_t0``, with ``lsl.clock_at_end``
when the run ended). In a paced run tick ``k`` is due at ``t0 + k dt`` and the state it computes
is that of ``t = (k + 1) dt``, so the stamp is the schedule's time of the state, not the moment a
late tick actually ran (the ``quality`` block says how late ticks were). This makes the recorded
stream and the log the same data: ``stamp - clock_at_t0 == t`` exactly, which a lab can check
(tests/study/test_labrecorder_xdf.py does, after pyxdf applies LabRecorder's clock offsets). When
a stalled paced loop restarts its schedule the sim falls behind the wall clock: the mapping is
re-anchored there: ``lsl.rebases`` lists each ``clock_at_t0`` that holds for the rows with
``t > after_t``.
Device samples are stamped from their own host time (``sample.t``) through the offset between the
loop's clock and the LSL clock measured at start (``lsl.clock_offset``), so they line up with the
rows. A free-running (synthetic) run maps simulated time the same way; its stamps then run ahead
of the wall clock, which is harmless since nothing real is co-recorded with it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from core.errors import ConfigError
from core.kinds import COMMAND_COLUMNS
from devices.common.base import ControllerSample, HeadSample, ImuSample, TransmitterSample
from sim.events import Event

log = logging.getLogger(__name__)

TRANSMITTER_AXES = ("X", "Y", "Z", "Rx", "Ry", "Rz", "Slider", "Dial")
SWARM_CHANNELS = (
    ("cx", "m"),
    ("cy", "m"),
    ("cz", "m"),
    ("focal", "index"),
    ("fx", "m"),
    ("fy", "m"),
    ("fz", "m"),
    ("heading", "deg"),
    ("rho", "m"),
    ("connected", "count"),
    ("crashed", "count"),
    ("gates", "count"),
    ("stars", "count"),
)
COMMAND_UNITS = ("m/s", "m/s", "m/s", "deg/s", "m")
QUESTIONNAIRE_KINDS = ("demographics", "tlx", "sus", "final")


@dataclass(frozen=True)
class LslConfig:
    """Lab-streaming-layer outlets (the lab settings' ``[lsl]`` table, ``runloop.lsl``).

    ``source_id`` of each stream: ``{source_prefix}/{stream}``; its name ``{name_prefix}{Stream}``.
    ``devices``: also one stream per input device (what the device delivered).
    ``linger_s``: at the end of a run the outlets stay open until their consumers have let go,
    at most this long. liblsl has no flush: an outlet destroyed right after its last push drops
    what its sender threads had not yet written, so a viewer or a lab's own LabRecorder would
    lose the run's last rows (the built-in recording drains and stops before this)."""

    enabled: bool = False
    name_prefix: str = "SwarmStudy"
    source_prefix: str = "swarm-study"
    devices: bool = True
    linger_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("name_prefix", "source_prefix"):
            if not getattr(self, name).strip():
                raise ConfigError(f"lsl.{name}", "must be a non-empty string")
        if not self.linger_s >= 0:
            raise ConfigError("lsl.linger_s", f"must be >= 0, got {self.linger_s!r}")

    def source_id(self, stream: str) -> str:
        return f"{self.source_prefix}/{stream}"

    def stream_name(self, stream: str) -> str:
        return f"{self.name_prefix}{stream[:1].upper()}{stream[1:]}"


def linger_outlets(outlets: Sequence[Any], timeout_s: float) -> float:
    """Wait until none of ``outlets`` has a consumer, at most ``timeout_s``; the seconds waited.

    liblsl has no flush, so this is how an outlet's last samples reach its consumers before it
    is destroyed. A consumer that closes its inlet is gone within a millisecond, so a recorder
    that has stopped costs nothing; one that stays connected costs the whole ``timeout_s``."""
    import time

    start = time.monotonic()
    deadline = start + timeout_s
    while any(o.have_consumers() for o in outlets) and time.monotonic() < deadline:
        time.sleep(0.005)
    return time.monotonic() - start


@dataclass(frozen=True)
class StreamContext:
    """Who and what a stream belongs to; written into every stream's ``desc``."""

    participant: str = ""
    run_id: str = ""
    step: str = ""
    interface: str = ""
    course: str = ""
    software_version: str = ""
    git_sha: str = ""

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> StreamContext:
        """The context of a run from its ``meta.json`` fields (missing ones stay empty)."""
        sw = meta.get("software") or {}

        def text(v: Any) -> str:
            return "" if v is None else str(v)

        return cls(
            participant=text(meta.get("participant")),
            run_id=text(meta.get("run_id")),
            step=text(meta.get("step")),
            interface=text(meta.get("interface")),
            course=text(meta.get("course_id") or meta.get("course")),
            software_version=text(sw.get("version") if isinstance(sw, dict) else ""),
            git_sha=text(sw.get("git_sha") if isinstance(sw, dict) else ""),
        )

    def fields(self) -> dict[str, str]:
        return {
            "participant": self.participant,
            "run": self.run_id,
            "step": self.step,
            "interface": self.interface,
            "course": self.course,
        }


def lsl_clock() -> float:
    """The LSL clock (``pylsl.local_clock``)."""
    import pylsl

    return float(pylsl.local_clock())


class LslClock:
    """Maps the run loop's clock and the simulation time to the LSL clock (module docstring).

    ``offset``: LSL time minus loop time, measured once at start. :meth:`anchor` says which loop
    time simulation time ``t`` corresponds to (the schedule's start, or a restart); afterwards
    :meth:`of_sim` maps ``t`` to LSL time."""

    def __init__(self, offset: float) -> None:
        self.offset = float(offset)
        self.clock_at_t0: float | None = None  # LSL time of t = 0 (the first anchor)
        self.base = math.nan  # LSL time of t = 0 in the current anchoring
        self.rebases: list[dict[str, float]] = []

    @classmethod
    def measure(
        cls, loop_clock: Callable[[], float], lsl: Callable[[], float] = lsl_clock
    ) -> LslClock:
        """The offset between ``loop_clock`` and the LSL clock: the read of the loop clock is
        bracketed by two LSL reads and compared with their mean (three tries, the tightest
        bracket wins), so the measurement is good to the time one read takes."""
        best: tuple[float, float] | None = None
        for _ in range(3):
            a = lsl()
            t = loop_clock()
            b = lsl()
            if best is None or b - a < best[0]:
                best = (b - a, (a + b) / 2.0 - t)
        assert best is not None
        return cls(best[1])

    def of_loop(self, t_loop: float) -> float:
        return t_loop + self.offset

    def anchor(self, sim_t: float, loop_t: float) -> None:
        """From now on simulation time ``sim_t`` is loop time ``loop_t``."""
        base = loop_t + self.offset - sim_t
        if self.clock_at_t0 is None:
            self.clock_at_t0 = base
        elif base != self.base:
            self.rebases.append({"after_t": round(sim_t, 6), "clock_at_t0": base})
        self.base = base

    @property
    def anchored(self) -> bool:
        return not math.isnan(self.base)

    def of_sim(self, t: float) -> float:
        return self.base + t

    def as_meta(self) -> dict[str, Any]:
        return {
            "clock_at_t0": self.clock_at_t0,
            "clock_offset": self.offset,
            "rebases": list(self.rebases),
        }


def marker_text(e: Event) -> str:
    """An event as a marker string: ``gate:3``, ``star:120``, ``crash:agent=4``, ``fault:...``."""
    if e.event == "gate":
        return f"gate:{e.gate}"
    if e.event == "star":
        return f"star:{e.star}"
    if e.agent >= 0 and e.event in ("crash", "disconnect", "reconnect", "focal"):
        return f"{e.event}:agent={e.agent}"
    return f"{e.event}:{e.detail}" if e.detail else e.event


def run_marker(kind: str, context: StreamContext, **extra: Any) -> str:
    """``run_start:run=<id>;step=...;interface=...;course=...`` (or ``run_stop``, with the
    outcome): the run's identity on the marker stream, which outlives a run in the console."""
    parts = [f"run={context.run_id}"]
    parts += [f"{k}={v}" for k, v in context.fields().items() if k not in ("run",) and v]
    parts += [f"{k}={v}" for k, v in extra.items() if v is not None]
    return f"{kind}:{';'.join(parts)}"


def submission_marker(kind: str, step_id: str) -> str:
    """A submitted step page: ``questionnaire:tlx;step=body.tlx`` (or ``step:calibration;...``
    for a page that is no questionnaire)."""
    head = "questionnaire" if kind in QUESTIONNAIRE_KINDS else "step"
    return f"{head}:{kind};step={step_id}"


def _stream_info(
    pylsl: Any,
    config: LslConfig,
    stream: str,
    kind: str,
    channels: Sequence[tuple[str, str]],
    rate: float,
    fmt: int,
    context: StreamContext,
    extra: Mapping[str, str] | None = None,
) -> Any:
    info = pylsl.StreamInfo(
        config.stream_name(stream), kind, len(channels), rate, fmt, config.source_id(stream)
    )
    desc = info.desc()
    chans = desc.append_child("channels")
    for label, unit in channels:
        ch = chans.append_child("channel")
        ch.append_child_value("label", label)
        if unit:
            ch.append_child_value("unit", unit)
    for key, value in context.fields().items():
        desc.append_child_value(key, value)
    for key, value in (extra or {}).items():
        desc.append_child_value(key, value)
    sw = desc.append_child("software")
    sw.append_child_value("name", "swarm-study")
    sw.append_child_value("version", context.software_version)
    sw.append_child_value("git_sha", context.git_sha)
    return info


class MarkerOutlet:
    """One string marker stream (``{source_prefix}/markers``). The console keeps one open per
    participant, so questionnaire submissions and every run's events are on one stream."""

    def __init__(self, config: LslConfig, context: StreamContext) -> None:
        import pylsl

        self._pylsl = pylsl
        self.config = config
        info = _stream_info(
            pylsl,
            config,
            "markers",
            "Markers",
            [("marker", "")],
            pylsl.IRREGULAR_RATE,
            pylsl.cf_string,
            context,
        )
        self.name = config.stream_name("markers")
        self.source_id = config.source_id("markers")
        self.outlet: Any = pylsl.StreamOutlet(info)
        self.pushed = 0

    def push(self, text: str, stamp: float | None = None) -> None:
        if self.outlet is None:
            return
        ts = self._pylsl.local_clock() if stamp is None else stamp
        self.outlet.push_sample([text], ts)
        self.pushed += 1

    def submitted(self, kind: str, step_id: str) -> None:
        self.push(submission_marker(kind, step_id))

    def close(self, linger_s: float | None = None) -> None:
        """Let a consumer take the last markers (``LslConfig.linger_s``), then drop the outlet
        (a pylsl outlet unregisters when it is destroyed)."""
        if self.outlet is not None:
            linger_outlets([self.outlet], self.config.linger_s if linger_s is None else linger_s)
        self.outlet = None


# The device streams: layout name -> (stream kind, sample class, channels).
DEVICE_LAYOUTS: dict[str, tuple[str, type, tuple[tuple[str, str], ...]]] = {
    "imu": (
        "Orientation",
        ImuSample,
        (
            ("qw", ""),
            ("qx", ""),
            ("qy", ""),
            ("qz", ""),
            ("euler_x", "rad"),
            ("euler_y", "rad"),
            ("euler_z", "rad"),
        ),
    ),
    "head": (
        "Position",
        HeadSample,
        (("yaw", "deg"), ("x", "m"), ("y", "m"), ("z", "m")),
    ),
    "hands": (
        "Position",
        ControllerSample,
        (
            ("left_x", "m"),
            ("left_y", "m"),
            ("left_z", "m"),
            ("right_x", "m"),
            ("right_y", "m"),
            ("right_z", "m"),
            ("left_valid", "bool"),
            ("right_valid", "bool"),
        ),
    ),
    "transmitter": (
        "Control",
        TransmitterSample,
        tuple((a, "normalized") for a in TRANSMITTER_AXES),
    ),
}


def device_values(layout: str, sample: Any) -> list[float] | None:
    """The channel values of a device sample for its layout; None when it does not fit."""
    _, cls, chans = DEVICE_LAYOUTS[layout]
    if not isinstance(sample, cls):
        return None
    nan = math.nan
    if isinstance(sample, ImuSample):
        q = sample.quat_wxyz or (nan, nan, nan, nan)
        e = sample.euler_rad or (nan, nan, nan)
        return [float(v) for v in (*q, *e)]
    if isinstance(sample, HeadSample):
        return [float(sample.yaw_deg), *(float(v) for v in sample.position)]
    if isinstance(sample, ControllerSample):
        return [
            *(float(v) for v in sample.left),
            *(float(v) for v in sample.right),
            float(sample.left_valid),
            float(sample.right_valid),
        ]
    assert isinstance(sample, TransmitterSample)
    axes = [float(v) for v in sample.axes[: len(chans)]]
    return axes + [nan] * (len(chans) - len(axes))


def device_parts(source: Any, signal_columns: Sequence[str]) -> dict[str, tuple[str, Any]]:
    """The input devices behind a run's source: stream name -> (layout, device source).

    The body's three devices come from ``parts()`` (the rig's run input and the sample
    assembler) or from a synthetic participant's assembler (``.body``); a single device is the
    transmitter when the mapping reads the five sticks."""
    parts = getattr(source, "parts", None)
    named: dict[str, Any] = dict(parts()) if callable(parts) else {}
    if not any(n in DEVICE_LAYOUTS for n in named):
        for src in [*named.values(), source]:
            body_parts = getattr(getattr(src, "body", None), "parts", None)
            if callable(body_parts):
                named = dict(body_parts())
                break
    out: dict[str, tuple[str, Any]] = {}
    for name, src in named.items():
        if name in DEVICE_LAYOUTS and name != "transmitter":
            out[name] = (name, src)
    if not out and tuple(signal_columns) == ("fwd", "lat", "thr", "yaw", "knob"):
        src = next(iter(named.values())) if len(named) == 1 else source
        out["transmitter"] = ("transmitter", src)
    return out


class StreamRecorder(Protocol):
    """What records the run's streams (study.recording.labrecorder.RunRecording): started once the
    outlets exist, stopped before they close."""

    def start(self, outlets: LslOutlets) -> None: ...

    def stop(self) -> None: ...

    def describe(self) -> dict[str, Any]: ...


class LslOutlets:
    """The outlets of one run (module docstring); created only when enabled (imports pylsl).

    ``markers``: the console's marker outlet (kept open by the caller); without one the run
    opens its own and closes it with the others."""

    def __init__(
        self,
        config: LslConfig,
        rate_hz: float,
        n_agents: int,
        *,
        context: StreamContext | None = None,
        signal_columns: Sequence[str] = (),
        devices: Mapping[str, tuple[str, Any]] | None = None,
        markers: MarkerOutlet | None = None,
        clock: LslClock | None = None,
    ) -> None:
        import pylsl

        self._pylsl = pylsl
        self.config = config
        self.context = context or StreamContext()
        self.clock = clock or LslClock(0.0)
        ctx = self.context
        agents = {"n_agents": str(n_agents)}

        def outlet(stream: str, kind: str, chans: Sequence[tuple[str, str]], rate: float) -> Any:
            info = _stream_info(
                pylsl, config, stream, kind, chans, rate, pylsl.cf_double64, ctx, agents
            )
            return pylsl.StreamOutlet(info)

        self.commands = outlet(
            "commands", "Control", list(zip(COMMAND_COLUMNS, COMMAND_UNITS, strict=True)), rate_hz
        )
        self.swarm = outlet("swarm", "Position", SWARM_CHANNELS, rate_hz)
        self.n_signals = len(signal_columns)
        self.signals = (
            outlet("signals", "Control", [(c, "") for c in signal_columns], rate_hz)
            if signal_columns
            else None
        )
        self._devices: dict[str, tuple[str, Any, Any]] = {}
        for name, (layout, src) in (devices or {}).items() if config.devices else ():
            kind, _, chans = DEVICE_LAYOUTS[layout]
            self._devices[name] = (layout, src, outlet(name, kind, chans, pylsl.IRREGULAR_RATE))
        self._last: dict[str, Any] = {}
        self.own_markers = markers is None
        self.markers = markers if markers is not None else MarkerOutlet(config, ctx)
        self.rows = 0
        self.device_samples = dict.fromkeys(self._devices, 0)
        names = ["commands", "swarm", *(["signals"] if self.signals is not None else [])]
        names += list(self._devices)
        self._streams = {config.stream_name(n): config.source_id(n) for n in names}
        self._streams[self.markers.name] = self.markers.source_id

    def streams(self) -> dict[str, str]:
        """Stream name -> source_id of every outlet of this run (the marker stream included)."""
        return dict(self._streams)

    def wait_for_consumers(self, timeout_s: float) -> list[str]:
        """Wait until every outlet has a consumer (a recorder subscribed); the stream names that
        still have none after ``timeout_s`` (shared between the outlets)."""
        import time

        deadline = time.monotonic() + timeout_s
        missing = []
        for name, out in zip(self.streams(), self._named_outlets(), strict=True):
            left = max(0.0, deadline - time.monotonic())
            if not out.wait_for_consumers(left):
                missing.append(name)
        return missing

    def linger(self, timeout_s: float) -> float:
        """Wait until none of the run's outlets has a consumer, at most ``timeout_s``
        (:func:`linger_outlets`); the seconds waited."""
        outs = [o for o in self._named_outlets() if o is not None]
        if not self.own_markers:  # the console's marker outlet outlives the run
            outs = [o for o in outs if o is not self.markers.outlet]
        return linger_outlets(outs, timeout_s)

    def _named_outlets(self) -> list[Any]:
        outs = [self.commands, self.swarm]
        if self.signals is not None:
            outs.append(self.signals)
        outs += [o for _, _, o in self._devices.values()]
        outs.append(self.markers.outlet)
        return outs

    # ---- pushing --------------------------------------------------------------------------
    def push_row(
        self,
        state: Any,
        signals: Sequence[float] | None,
        progress: Any = None,
    ) -> None:
        """One samples.csv row (time ``state.t``): commands, signals and the swarm."""
        ts = self.clock.of_sim(state.t)
        self.commands.push_sample([float(v) for v in state.u], ts)
        if self.signals is not None:
            vals = list(signals) if signals is not None else []
            if len(vals) != self.n_signals:
                vals = [math.nan] * self.n_signals
            self.signals.push_sample([float(v) for v in vals], ts)
        c = state.centroid()
        f = int(state.focal)
        fp = state.pos[f] if f >= 0 else (math.nan, math.nan, math.nan)
        status = state.status
        self.swarm.push_sample(
            [
                float(c[0]),
                float(c[1]),
                float(c[2]),
                float(f),
                float(fp[0]),
                float(fp[1]),
                float(fp[2]),
                float(state.heading_deg),
                float(state.rho),
                float((status == 0).sum()),
                float((status == 2).sum()),
                float(getattr(progress, "gates_passed", math.nan)),
                float(getattr(progress, "stars_collected", math.nan)),
            ],
            ts,
        )
        self.rows += 1

    def push_events(self, events: Sequence[Event]) -> None:
        for e in events:
            self.markers.push(marker_text(e), self.clock.of_sim(e.t))

    def push_marker(self, text: str, t: float) -> None:
        """A marker at simulation time ``t``."""
        self.markers.push(text, self.clock.of_sim(t))

    def poll_devices(self) -> None:
        """Push each device's newest sample when it is new (stamped from its own time)."""
        for name, (layout, src, out) in self._devices.items():
            s = src.latest()
            if s is None or s is self._last.get(name):
                continue
            self._last[name] = s
            vals = device_values(layout, s)
            if vals is None:
                continue
            out.push_sample(vals, self.clock.of_loop(float(s.t)))
            self.device_samples[name] += 1

    def describe(self) -> dict[str, Any]:
        return {
            "streams": self.streams(),
            "rows": self.rows,
            "device_samples": dict(self.device_samples),
            **self.clock.as_meta(),
        }

    def close(self, linger_s: float | None = None) -> None:
        """Let the consumers take the last samples (``LslConfig.linger_s``), then drop the
        outlets (pylsl outlets unregister when destroyed)."""
        self.linger(self.config.linger_s if linger_s is None else linger_s)
        self.commands = self.swarm = self.signals = None
        self._devices = {}
        if self.own_markers:
            self.markers.close()
