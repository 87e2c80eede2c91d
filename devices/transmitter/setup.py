"""The transmitter set-up: which HID axis carries each control, and which way, found from the radio.

Why: the axes carry the radio's mixer channels, and their order depends on the model on the radio
(the factory template is RETA, a lab's model may be AETR or anything else), the direction on
each channel's reverse setting, and the knob reaches an axis only once the lab mixes it onto a
channel. Guessing any of it flies the swarm sideways. So the experimenter is asked to move one
control at a time, and the axis that moved most from the rest pose is that control; its sign
says whether it is inverted. The result is a :class:`~devices.model.channels.ChannelMap`, saved in the
lab settings (``[devices.transmitter.channels]``).

:class:`TxSetup` is the Qt-free model behind the console page (``widgets.tx_setup``) and
``swarm-study devices transmitter --setup``. It is fed samples (``feed(t, axes)``, time in
seconds on any monotonic clock, axes the 8 normalised HID axes) and walks :data:`STEPS`:

1. *rest*: the sticks let go, throttle and knob in the middle; recorded once every axis has
   stayed within ``rest_tolerance`` for ``rest_s``;
2. one step per control: the step is done when one axis not yet assigned has stayed at least
   ``threshold`` away from its rest value for ``hold_s`` and no other unassigned axis moved
   more than ``ambiguity`` times as far (a diagonal stick is asked again, never guessed).

Each step has ``timeout_s`` (checked by ``feed`` and by :meth:`TxSetup.check_timeout` when no
samples come). A knob that never moves is not an error: it is named in the result (the lab has
not mixed S2 onto a channel), the map keeps the knob on the first axis no control took, and
:attr:`SetupResult.problems` says so. Any other control that times out fails its step; the
caller may :meth:`TxSetup.retry` it or :meth:`TxSetup.restart`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from core.errors import ConfigError
from devices.model.channels import AXIS_NAMES, CONTROLS, ChannelMap

REST = "rest"


@dataclass(frozen=True)
class SetupStep:
    control: str  # "rest" or one of CONTROLS
    prompt: str  # what the experimenter is asked to do
    hint: str = ""  # why, or what to look at


STEPS: tuple[SetupStep, ...] = (
    SetupStep(
        REST,
        "Let go of both sticks, put the throttle and the knob (S2) in the middle",
        "the rest pose every movement is measured from; hold still",
    ),
    SetupStep(
        "forward",
        "Push the right stick fully forward (away from you) and hold it",
        "forward velocity: mode 2 elevator",
    ),
    SetupStep(
        "lateral",
        "Move the right stick fully right and hold it",
        "lateral velocity: mode 2 aileron",
    ),
    SetupStep(
        "throttle",
        "Push the throttle (left stick) fully up and hold it",
        "vertical velocity; the throttle stays where it is left",
    ),
    SetupStep(
        "yaw",
        "Move the left stick fully right and hold it",
        "yaw rate: mode 2 rudder",
    ),
    SetupStep(
        "knob",
        "Turn the right knob (S2) fully clockwise and hold it",
        "target spacing; the knob reaches the computer only if S2 is mixed onto a channel",
    ),
)


@dataclass(frozen=True)
class Detection:
    control: str
    axis: int  # 0-7, the HID axis slot (channel axis + 1 on a classic report)
    sign: int  # +1: the control's positive direction raises the axis; -1: inverted
    deviation: float  # how far it moved from rest when detected

    @property
    def axis_name(self) -> str:
        return AXIS_NAMES[self.axis]


@dataclass(frozen=True)
class SetupResult:
    channels: ChannelMap
    detections: dict[str, Detection]
    knob_moved: bool
    problems: tuple[str, ...] = ()

    def lines(self) -> list[str]:
        """The result as text, one control a line (the CLI prints it, the page shows it)."""
        out = []
        for name in CONTROLS:
            axis = getattr(self.channels, name)
            inv = "inverted" if name in self.channels.invert else "normal"
            d = self.detections.get(name)
            seen = f"moved {d.deviation:+.2f}" if d else "never moved"
            out.append(f"{name:<9} axis {AXIS_NAMES[axis]:<6} (channel {axis + 1}) {inv:<8} {seen}")
        return out + list(self.problems)


@dataclass
class _StepState:
    started: float | None = None  # time of the first sample in this step
    held_axis: int | None = None
    held_since: float | None = None
    failed: bool = False
    message: str = ""


@dataclass
class TxSetup:
    """The set-up model (see the module docstring)."""

    threshold: float = 0.5
    hold_s: float = 0.3
    rest_s: float = 0.5
    rest_tolerance: float = 0.03
    ambiguity: float = 0.5
    timeout_s: float = 30.0
    mode: int = 2
    steps: tuple[SetupStep, ...] = STEPS
    index: int = field(default=0, init=False)
    rest: tuple[float, ...] | None = field(default=None, init=False)
    detections: dict[str, Detection] = field(default_factory=dict, init=False)
    knob_missing: bool = field(default=False, init=False)
    deviations: tuple[float, ...] = field(default=(0.0,) * len(AXIS_NAMES), init=False)
    axes: tuple[float, ...] = field(default=(0.0,) * len(AXIS_NAMES), init=False)
    _state: _StepState = field(default_factory=_StepState, init=False)
    _rest_window: list[tuple[float, tuple[float, ...]]] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        for name in ("threshold", "hold_s", "rest_s", "rest_tolerance", "ambiguity", "timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"transmitter.setup.{name}", f"must be > 0, got {v!r}")
        if not 0 < self.threshold <= 1.0:
            raise ConfigError("transmitter.setup.threshold", "must be in (0, 1]")
        if not 0 < self.ambiguity < 1.0:
            raise ConfigError("transmitter.setup.ambiguity", "must be in (0, 1)")
        if [s.control for s in self.steps] != [REST, *CONTROLS]:
            raise ConfigError("transmitter.setup.steps", "must be rest, then every control once")

    # -- state ---------------------------------------------------------------------------------

    @property
    def step(self) -> SetupStep | None:
        """The step in progress; None once every step is done."""
        return self.steps[self.index] if self.index < len(self.steps) else None

    @property
    def done(self) -> bool:
        return self.index >= len(self.steps)

    @property
    def failed(self) -> bool:
        """The current step timed out (never for the knob: that is named, not failed)."""
        return self._state.failed

    @property
    def message(self) -> str:
        """What is happening in the current step ("Hold it: 0.2 of 0.3 s", why it failed...)."""
        return self._state.message

    @property
    def assigned(self) -> set[int]:
        return {d.axis for d in self.detections.values()}

    def restart(self) -> None:
        self.index = 0
        self.rest = None
        self.detections = {}
        self.knob_missing = False
        self.deviations = (0.0,) * len(AXIS_NAMES)
        self.retry()

    def retry(self) -> None:
        """Start the current step again (after it failed, or to redo it)."""
        self._state = _StepState()
        self._rest_window = []

    def _advance(self) -> None:
        self.index += 1
        self._state = _StepState()
        self._rest_window = []

    # -- feeding ---------------------------------------------------------------------------

    def feed(self, t: float, axes: Sequence[float]) -> None:
        """One sample of the 8 normalised axes at time ``t`` (seconds)."""
        if len(axes) != len(AXIS_NAMES):
            raise ValueError(f"a sample has {len(AXIS_NAMES)} axes, got {len(axes)}")
        self.axes = tuple(float(a) for a in axes)
        if self.rest is not None:
            self.deviations = tuple(a - r for a, r in zip(self.axes, self.rest, strict=True))
        step = self.step
        if step is None or self._state.failed:
            return
        st = self._state
        if st.started is None:
            st.started = t
        if step.control == REST:
            self._feed_rest(t)
        else:
            self._feed_control(step.control, t)
        if self.step is step:
            self.check_timeout(t)

    def _feed_rest(self, t: float) -> None:
        w = self._rest_window
        w.append((t, self.axes))
        lo = [min(v) for v in zip(*(a for _, a in w), strict=True)]
        hi = [max(v) for v in zip(*(a for _, a in w), strict=True)]
        if any(h - low > 2 * self.rest_tolerance for low, h in zip(lo, hi, strict=True)):
            self._rest_window = [(t, self.axes)]  # moved: the window starts again now
            self._state.message = "Hold still..."
            return
        span = t - w[0][0]
        if span < self.rest_s:
            self._state.message = f"Hold still: {span:.1f} of {self.rest_s:g} s"
            return
        n = len(w)
        self.rest = tuple(sum(a[i] for _, a in w) / n for i in range(len(AXIS_NAMES)))
        self.deviations = tuple(a - r for a, r in zip(self.axes, self.rest, strict=True))
        self._advance()

    def _feed_control(self, control: str, t: float) -> None:
        st = self._state
        taken = self.assigned
        free = [i for i in range(len(AXIS_NAMES)) if i not in taken]
        ranked = sorted(free, key=lambda i: abs(self.deviations[i]), reverse=True)
        best = ranked[0]
        dev = self.deviations[best]
        if abs(dev) < self.threshold:
            st.held_axis = st.held_since = None
            st.message = "Waiting for the movement..."
            return
        if len(ranked) > 1 and abs(self.deviations[ranked[1]]) > self.ambiguity * abs(dev):
            other = AXIS_NAMES[ranked[1]]
            st.held_axis = st.held_since = None
            st.message = (
                f"Two channels moved together ({AXIS_NAMES[best]} and {other}): "
                "move only this control, straight"
            )
            return
        if st.held_axis != best:
            st.held_axis, st.held_since = best, t
        held = t - (st.held_since if st.held_since is not None else t)
        if held < self.hold_s:
            st.message = f"{AXIS_NAMES[best]} moved: hold it ({held:.1f} of {self.hold_s:g} s)"
            return
        self.detections[control] = Detection(control, best, 1 if dev > 0 else -1, dev)
        self._advance()

    def check_timeout(self, now: float) -> None:
        """End a step that has waited ``timeout_s`` since its first sample (the knob: named and
        skipped; any other control: failed)."""
        step, st = self.step, self._state
        if step is None or st.failed or st.started is None or now - st.started < self.timeout_s:
            return
        if step.control == "knob":
            self.knob_missing = True
            self._advance()
        elif step.control == REST:
            st.failed = True
            st.message = (
                f"The sticks never held still for {self.rest_s:g} s in {self.timeout_s:g} s: "
                "let go of them and try again"
            )
        else:
            st.failed = True
            st.message = (
                f"No channel moved by {self.threshold:g} for {self.hold_s:g} s in "
                f"{self.timeout_s:g} s: is the radio's model mixing this stick? Try again"
            )

    # -- result --------------------------------------------------------------------------------

    def result(self) -> SetupResult:
        """The channel map found; ConfigError naming the control while a step is missing."""
        for name in CONTROLS:
            if name not in self.detections and not (name == "knob" and self.knob_missing):
                raise ConfigError(f"transmitter.setup.{name}", "not detected yet")
        chosen = {name: d.axis for name, d in self.detections.items()}
        problems: list[str] = []
        if "knob" not in chosen:
            taken = set(chosen.values())
            spare = next(i for i in (4, 5, 6, 7, 0, 1, 2, 3) if i not in taken)
            chosen["knob"] = spare
            problems.append(
                f"The knob (S2) never moved: no channel follows it, so the spacing stays at the "
                f"middle. Mix S2 onto a channel in the radio's model (MIXES, e.g. CH5) and run "
                f"the set-up again; until then the knob is read from {AXIS_NAMES[spare]} "
                f"(channel {spare + 1})."
            )
        invert = tuple(n for n in CONTROLS if n in self.detections and self.detections[n].sign < 0)
        cm = ChannelMap(**chosen, invert=invert, mode=self.mode)
        return SetupResult(cm, dict(self.detections), "knob" in self.detections, tuple(problems))
