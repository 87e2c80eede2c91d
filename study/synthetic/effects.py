"""The known truth of the synthetic study: which model parameters make the interfaces differ.

``swarm-study demo --effects paper|none|FILE.toml`` picks an :class:`Effects`: four tables of
named parameters, every one documented where it is defined.

* ``[participant]`` (:class:`ParticipantModel`): the person, shared by both interfaces: a skill
  (a speed factor drawn once per participant), a learning effect across the runs flown, and
  run-to-run variation.
* ``[body]`` and ``[transmitter]`` (:class:`devices.twins.operators.OperatorModel`): how the person
  operates each interface: the control style (integral body motion, separable thumbs), speed,
  reaction time, noise, the thumbs' burst and switch times, the lean-hands coupling, exertion.
* ``[responder]`` (:class:`ResponderModel`): how the questionnaire answers follow from what the
  operator went through (fatigue, corrections and control switches, crashes, missed stars).
* ``[pipeline]`` (:class:`PipelineModel`): what differs in the device pipelines besides the
  person: the transmitter's temporal filtering (none in the paper).

Bases and presets:

* ``defaults``: the models' own defaults, the hand-tuned integral body operator and separable
  thumb operator this project started from (:data:`DEFAULT_BODY`, :data:`DEFAULT_TRANSMITTER`):
  the effects *emerge* from the mechanisms (separable thumbs switch, release and correct in
  bursts; the body is smoothed and coupled; holding the torso and arms tires), not from
  outcome offsets. They are the starting point of ``swarm-study fit-effects``.
* ``paper``: shipped as ``study/synthetic/presets/paper.toml``, to be the output of
  ``swarm-study fit-effects`` for the paper's targets (its Table and Fig. 4 values and its
  nulls): ``defaults`` with the fitted levers, the training and held-out seeds and the held-out
  check in its ``[fit]`` table (study.synthetic.fit; docs/design.md section 14). No fit has been
  shipped yet: the file is ``defaults`` with no ``[fit]`` table until one is.
* ``none``: both interfaces share one operator (the defaults' body, without the lean coupling,
  which is a body-only mechanism), and the transmitter is read through the body mapping's
  filter (:class:`devices.twins.simulated.FilteredTransmitterMapping`; without it the sticks'
  11-bit counts alone split rates near the co-change threshold differently), so the same person
  delivers the same commands through both pipelines: every difference is chance.

A file holds any subset of the tables and keys; the rest come from the ``base`` it names
(``base = "paper"``, ``"none"`` or ``"defaults"``, default ``paper``). Unknown tables or keys and
bad values are a :class:`~core.errors.ConfigError` naming the file, the table and the key.

Two more tables are optional:

* ``[fit]``: where the file came from (``swarm-study fit-effects`` writes it: the method, the
  targets, the training and held-out seeds and what they gave). Kept as provenance; it does not
  change what the synthetic participants do.
* ``[[draws]]``: parameter draws (``fit-effects --pilot`` writes one per bootstrap resample of
  the pilot), each a set of ``[draws.body]``, ``[draws.transmitter]``, ``[draws.participant]``,
  ``[draws.responder]`` and ``[draws.pipeline]`` tables applied on top of the file's own. A
  synthetic participant with number ``k`` (1, 2, ...) takes draw ``(k - 1) mod D``
  (:meth:`Effects.for_participant`), so a pool holds every draw equally often and
  ``swarm-study power`` can report the power of each draw (the pilot's uncertainty).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from core.config import changes_from_table, from_table
from core.document import DocumentError, parse_toml
from core.errors import ConfigError
from devices.twins.operators import OperatorModel

PRESETS = ("paper", "none")
BASES = ("paper", "none", "defaults")
PRESET_PACKAGE = "study.synthetic.presets"  # the shipped preset files (package data)
MAX_DRAWS = 1000


def _check_numbers(obj: Any, bounds: dict[str, tuple[float, float]]) -> None:
    for name, (lo, hi) in bounds.items():
        v = getattr(obj, name)
        if not lo <= v <= hi:
            raise ConfigError(name, f"must be in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class ParticipantModel:
    """The person behind both interfaces."""

    skill_sd: float = 0.15  # sd of log(speed factor) across participants (shared skill)
    learning: float = 0.12  # speed gained after many runs (fraction), whatever the interface
    learning_runs: float = 3.0  # runs flown (practice included) for 63 % of that gain
    run_sd: float = 0.04  # sd of log(speed factor) from run to run

    def __post_init__(self) -> None:
        _check_numbers(
            self,
            {
                "skill_sd": (0.0, 1.0),
                "learning": (0.0, 1.0),
                "learning_runs": (0.1, 100.0),
                "run_sd": (0.0, 1.0),
            },
        )

    def speed_factor(self, skill_z: float, runs_before: int, run_z: float) -> float:
        """The factor on an operator's speed for a person of skill ``skill_z`` (a standard
        normal draw) in a run after ``runs_before`` runs, with run noise ``run_z``."""
        learned = self.learning * (1.0 - math.exp(-runs_before / self.learning_runs))
        return math.exp(self.skill_sd * skill_z + self.run_sd * run_z) * (1.0 + learned)


@dataclass(frozen=True)
class ResponderModel:
    """The synthetic questionnaire answers as functions of what the operator went through.

    Per block the responder averages the recorded runs' *fatigue* (devices.twins.operators: held
    deflection x exertion, accumulated over the block), *corrections* and *switches* per
    minute, *trouble* (crashes + disconnections) and *missed* stars (fraction). Ratings are
    ``base + gains x state + N(0, tlx_sd)``, rounded to the 21 marks; the base of each subscale
    is drawn per participant (uniform in [base_low, base_high])."""

    tlx_sd: float = 7.0
    base_low: float = 15.0
    base_high: float = 45.0
    physical_per_fatigue: float = 1.8  # physical demand points per unit of fatigue
    effort_per_fatigue: float = 0.1
    mental_per_correction: float = 0.3  # points per correction a minute
    mental_per_switch: float = 0.6  # points per control switch a minute
    temporal_per_correction: float = 0.2
    effort_per_correction: float = 0.2
    frustration_per_trouble: float = 4.0  # points per crash or disconnection
    frustration_per_switch: float = 0.4
    performance_per_missed: float = 40.0  # points (poor) per missed fraction of the stars
    performance_per_trouble: float = 2.0
    choice_consistency: float = 0.8  # P(the higher-rated subscale wins a TLX pair)
    sus_sd: float = 0.1
    sus_per_fatigue: float = 0.004  # SUS level (0..1) lost per unit of fatigue
    sus_per_switch: float = 0.004  # ... per control switch a minute
    sus_per_correction: float = 0.002  # ... per correction a minute
    neutral_band: float = 5.0  # |balance difference| below which the preference is neutral

    def __post_init__(self) -> None:
        bounds = {f.name: (0.0, 1000.0) for f in fields(self)}
        bounds["choice_consistency"] = (0.5, 1.0)
        bounds["sus_sd"] = (0.0, 1.0)
        bounds["base_high"] = (0.0, 100.0)
        bounds["base_low"] = (0.0, 100.0)
        _check_numbers(self, bounds)
        if self.base_low > self.base_high:
            raise ConfigError("base_low", "must be <= base_high")


@dataclass(frozen=True)
class PipelineModel:
    """Device-pipeline differences that are not the person's."""

    transmitter_smoothing_s: float = 0.0  # first-order filter on the transmitter's commands

    def __post_init__(self) -> None:
        _check_numbers(self, {"transmitter_smoothing_s": (0.0, 5.0)})


# The operators of the ``defaults`` base (the hand-tuned start of the paper fit). Body: integral,
# smoothed by the mapping, coupled. Thumbs:
# separable, bursty, switching to the knob (the right thumb leaves the planar stick, which
# springs to centre, so every spacing change costs forward speed). The paper's participants were
# equally careful with both interfaces (no difference in gate error, yield or crashes), so the
# thumbs pass the gates slower than they cruise (``gate_speed`` < ``speed``), with a wider
# margin (``gate_margin_m`` 1.4 m against the body's 1 m: a tighter formation through the
# opening) and a finer stick tolerance. Measured on course 1 and 2 (one recorded run per
# interface and participant, seeds 0 and 1, 14 participants): at the body's 1 m margin the
# thumbs hit the gate frames 2.3-4.2 times a run against the body's 0.9-2.1 at any gate speed
# that gives the paper's completion time; at 1.4 m, 0.6-1.5 times. In the full demo (seeds 0 and 1, 100 Hz) this preset gives
# completion -21.2 % and -20.3 % (paper -19.4 %, -22.4 s), path length -5.3/-5.7 % (-7.0 %),
# directness +0.046/+0.049 (+0.052), command variation -86.9/-87.5 % (-88.8 %), multi-DOF
# +17.7/+17.9 pp (+22.5), and none of the paper's nulls Holm-significant at those two seeds. On
# seeds it was not tuned on, several nulls were not nulls (yield, gate error, excess horizontal
# travel, two co-change pairs): the ``paper`` preset is this base refitted (study.synthetic.fit).
DEFAULT_BODY = OperatorModel()
DEFAULT_TRANSMITTER = OperatorModel(
    style="separable",
    speed=1.0,
    gate_speed=0.55,
    gate_margin_m=1.4,
    reaction_s=0.25,
    noise=0.03,
    noise_fwd=1.0,
    noise_lat=1.0,
    noise_vert=1.0,
    noise_yaw=1.0,
    noise_rho=1.0,
    gain=0.5,
    exertion=0.1,
    dwell_s=0.35,
    burst_s=0.25,
    switch_s=0.35,
    tolerance=0.06,
    bimanual=0.5,
    knob_thumb="right",
    coupling=0.0,
)


@dataclass(frozen=True)
class Effects:
    """Everything the synthetic study's truth depends on (see the module docstring).

    ``draws`` (parameter draws, each an :class:`Effects` without draws of its own) and ``fit``
    (provenance) come from a fitted file; the other fields are what one synthetic person does.
    """

    name: str = "defaults"
    participant: ParticipantModel = field(default_factory=ParticipantModel)
    body: OperatorModel = DEFAULT_BODY
    transmitter: OperatorModel = DEFAULT_TRANSMITTER
    responder: ResponderModel = field(default_factory=ResponderModel)
    pipeline: PipelineModel = field(default_factory=PipelineModel)
    draws: tuple[Effects, ...] = ()
    fit: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        if any(d.draws for d in self.draws):
            raise ConfigError("draws", "a parameter draw cannot carry draws of its own")
        if len(self.draws) > MAX_DRAWS:
            raise ConfigError("draws", f"at most {MAX_DRAWS} draws, got {len(self.draws)}")

    def operator(self, interface: str) -> OperatorModel:
        return self.body if interface == "body" else self.transmitter

    def for_participant(self, number: int) -> Effects:
        """What synthetic participant ``number`` (1, 2, ...) is made of: draw
        ``(number - 1) mod D`` of an effects file with ``D`` draws, else these effects."""
        if not self.draws:
            return self
        return self.draws[draw_index(number, len(self.draws))]

    def parameters(self) -> dict[str, Any]:
        """The five tables as data (what one synthetic person does)."""
        return {
            "participant": asdict(self.participant),
            "body": self.body.to_dict(),
            "transmitter": self.transmitter.to_dict(),
            "responder": asdict(self.responder),
            "pipeline": asdict(self.pipeline),
        }

    def to_dict(self) -> dict[str, Any]:
        """The name, the tables and the draws' tables (a pool's identity; the ``fit``
        provenance is not part of it)."""
        out: dict[str, Any] = {"name": self.name, **self.parameters()}
        if self.draws:
            out["draws"] = [d.parameters() for d in self.draws]
        return out


def draw_index(number: int, draws: int) -> int:
    """The draw that synthetic participant ``number`` (1, 2, ...) takes out of ``draws``."""
    if number < 1 or draws < 1:
        raise ConfigError("draws", f"participant number {number} and {draws} draws: need >= 1")
    return (number - 1) % draws


def defaults() -> Effects:
    """The models' defaults (the hand-tuned start of the paper fit)."""
    return Effects()


@functools.lru_cache(maxsize=1)
def _paper() -> Effects:
    from importlib.resources import files

    resource = files(PRESET_PACKAGE).joinpath("paper.toml")
    try:
        data = parse_toml(resource.read_bytes())
    except (OSError, DocumentError) as exc:
        raise ConfigError("effects", f"the shipped paper preset cannot be read: {exc}") from None
    return from_dict(data, "paper")


def paper() -> Effects:
    """The shipped ``paper`` preset (``study/synthetic/presets/paper.toml``, written by
    ``swarm-study fit-effects``)."""
    return _paper()


def none() -> Effects:
    from devices.body.mapping_config import BodyMappingConfig

    shared = dataclasses.replace(DEFAULT_BODY, coupling=0.0)
    same_filter = PipelineModel(transmitter_smoothing_s=BodyMappingConfig().smoothing_tau_s)
    return Effects(name="none", body=shared, transmitter=shared, pipeline=same_filter)


TABLES = {
    "participant": ParticipantModel,
    "body": OperatorModel,
    "transmitter": OperatorModel,
    "responder": ResponderModel,
    "pipeline": PipelineModel,
}


def preset(name: str) -> Effects:
    if name == "paper":
        return paper()
    if name == "none":
        return none()
    if name == "defaults":
        return defaults()
    raise ConfigError("effects", f"unknown preset {name!r}; one of {', '.join(PRESETS)}")


@dataclass(frozen=True)
class EffectsFile:
    """The shape of an effects file: a base, a name, tables of parameters that replace the
    base's (each checked against its model), parameter draws and the fit's provenance."""

    base: Literal["paper", "none", "defaults"] = "paper"
    name: str = ""
    participant: dict[str, Any] = field(default_factory=dict)
    body: dict[str, Any] = field(default_factory=dict)
    transmitter: dict[str, Any] = field(default_factory=dict)
    responder: dict[str, Any] = field(default_factory=dict)
    pipeline: dict[str, Any] = field(default_factory=dict)
    draws: list[dict[str, Any]] = field(default_factory=list)
    fit: dict[str, Any] = field(default_factory=dict)


def _apply_tables(
    base: Effects, data: dict[str, Any], source: str, where: str = ""
) -> dict[str, Any]:
    """The tables of ``data`` applied to ``base``'s (each key checked by its model)."""
    parts: dict[str, Any] = {}
    for table, cls in TABLES.items():
        if table not in data:
            continue
        values = data[table]
        label = f"{where}{table}"
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: [{label}]", "must be a table")
        try:
            parts[table] = dataclasses.replace(
                getattr(base, table), **changes_from_table(cls, values)
            )
        except ConfigError as exc:
            raise ConfigError(
                f"{source}: [{label}] {exc.field}", str(exc).split(": ", 1)[-1]
            ) from None
    return parts


def from_dict(data: dict[str, Any], source: str = "<effects>") -> Effects:
    """An :class:`Effects` from a parsed effects document (see the module docstring);
    ``source`` names the file in errors."""
    try:
        doc = from_table(EffectsFile, data)
    except ConfigError as exc:
        where = exc.field if exc.field in ("base", "name", "<document>") else f"[{exc.field}]"
        raise ConfigError(f"{source}: {where}", str(exc).split(": ", 1)[-1]) from None
    base = preset(doc.base)
    if base.draws:
        raise ConfigError(f"{source}: base", f"the base {doc.base!r} carries draws")
    own = dataclasses.replace(base, **_apply_tables(base, data, source), draws=())
    if len(doc.draws) > MAX_DRAWS:
        raise ConfigError(f"{source}: [[draws]]", f"at most {MAX_DRAWS} draws")
    draws = []
    for i, d in enumerate(doc.draws):
        unknown = sorted(set(d) - set(TABLES))
        if unknown:
            raise ConfigError(
                f"{source}: [[draws]] {i + 1}",
                f"unknown table {unknown[0]!r}; one of {', '.join(TABLES)}",
            )
        draws.append(dataclasses.replace(own, **_apply_tables(own, d, source, f"draws {i + 1}.")))
    name = doc.name or (Path(source).stem if source != "<effects>" else "custom")
    draws = [dataclasses.replace(d, name=f"{name}#{i + 1}") for i, d in enumerate(draws)]
    return dataclasses.replace(own, name=name, draws=tuple(draws), fit=dict(doc.fit))


def load(spec: str | Path) -> Effects:
    """``paper``, ``none``, ``defaults`` or the path of a TOML effects file."""
    if isinstance(spec, str) and spec in BASES:
        return preset(spec)
    path = Path(spec)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read the effects file: {exc}") from None
    try:
        data = parse_toml(raw)
    except DocumentError as exc:
        raise ConfigError(str(path), str(exc)) from None
    return from_dict(data, str(path))
