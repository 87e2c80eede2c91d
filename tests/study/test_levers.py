"""The levers of the synthetic participants (devices.twins.operators.OperatorModel, docs/design.md
section 14): each moves its own outcome, and leaves the outcomes it is documented not to move
within a stated tolerance.

The same synthetic people fly the practice course with the lever off and on (common random
numbers: same seeds, same skill), one recorded-style run each, through the full device ->
mapping -> sim pipeline, and the metrics of the two are compared. Effects are in units of the
outcome's between-participant standard deviation with the lever off (SD), the scale on which a
study would notice them:

* the own outcome must move in the lever's direction by at least ``own`` SD (set at about half
  of what was measured when the levers were made, so a lever that stops working fails);
* every guarded outcome must move by less than ``GUARD_SD`` = 0.75 SD: less than the spread
  between two participants, and more than the largest guarded move measured then (0.53 SD).
  The guards are headline outcomes of the *other* families (completion time, directness, E_cmd,
  multi-DOF, gate error, yield, crashes) that the lever is documented to leave alone (the
  table in docs/design.md section 14 lists what each lever does move); a lever's coupling
  inside its own family (the task family's gate error, yield and crashes are physically coupled: a swarm
  closer to the frame both collects and crashes more) is documented in docs/design.md, and the
  fit (study.synthetic.fit) solves for all levers at once.

The body flies 8 people; the transmitter, whose thumbs' bursts make its runs less repeatable
under common random numbers, 16.
"""

from __future__ import annotations

import dataclasses
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytestmark = pytest.mark.slow

GUARD_SD = 0.75
SEED = 700
PEOPLE = {"body": 8, "transmitter": 16}
# Headline outcomes of the families (study.analysis.stats.FAMILIES) that the guards pick from.
T, D, E, M = "completion_time_s", "path_directness", "command_variation", "multi_dof_pct"
Y, C, G = "collection_yield", "crashes", "gate_error_m"

# lever: (interface, changes, own outcome, direction, own SD at least, guarded outcomes)
LEVERS = {
    "drift_lat": ("body", {"drift_lat": 0.15}, "excess_horizontal_m", +1, 3.0, (T, E, M, G, Y, C)),
    "drift_vert": ("body", {"drift_vert": 0.08}, "excess_vertical_m", +1, 1.0, (T, E, M, G, Y, C)),
    "burst_s": ("transmitter", {"burst_s": 0.12}, E, +1, 3.0, (T, D, G, Y, C)),
    "synergy": ("body", {"synergy": 0.9}, "co_fwd_rho", +1, 2.0, (T, D, E, G, Y, C)),
    "bimanual": ("transmitter", {"bimanual": 1.0}, "co_fwd_yaw", +1, 1.0, (T, E, G, Y, C)),
    "gate_margin_m": ("body", {"gate_margin_m": 1.5}, Y, -1, 1.2, (T, D, M)),
    "reopen_early_m": ("body", {"reopen_early_m": 4.0}, C, +1, 0.8, (T, D, E, M)),
    "tremor": ("body", {"tremor": 0.02}, "co_fwd_vert", +1, 1.0, (T, D, G, Y, C)),
    "pace": ("body", {"pace": 1.3}, T, -1, 0.9, (Y,)),
}


def _fly(args: tuple[str, dict, int]) -> dict[str, float]:
    from devices.twins.simulated import synthetic_calibration
    from sim.course import load_course
    from study.analysis.metrics import compute_metrics
    from study.synthetic.demo import (
        draw_traits,
        fly_synthetic_run,
        participant_ranges,
        run_seed_of,
    )
    from study.synthetic.effects import load

    iface, changes, number = args
    eff = load("defaults")
    eff = dataclasses.replace(eff, **{iface: dataclasses.replace(eff.operator(iface), **changes)})
    traits = draw_traits(SEED, number, eff)
    true = participant_ranges(traits)
    captured = synthetic_calibration(true, seed=traits.seed).validate()
    course = load_course("practice")
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        fly_synthetic_run(
            run, course, iface, traits, seed=run_seed_of(traits, 10), effects=eff,
            runs_before=2, true_ranges=true, captured=captured,
        )  # fmt: skip
        flat = compute_metrics(run, course).flat()
    return {
        k: float(v)
        for k, v in flat.items()
        if isinstance(v, int | float) and not isinstance(v, bool)
    }


@pytest.fixture(scope="module")
def flights() -> dict[str, pd.DataFrame]:
    jobs: list[tuple[str, str, dict, int]] = []
    for iface, n in PEOPLE.items():
        jobs += [(f"base-{iface}", iface, {}, k) for k in range(1, n + 1)]
    for name, (iface, changes, *_rest) in LEVERS.items():
        jobs += [(name, iface, changes, k) for k in range(1, PEOPLE[iface] + 1)]
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(_fly, [(i, c, k) for _, i, c, k in jobs]))
    out: dict[str, list[dict[str, float]]] = {}
    for (name, *_rest), row in zip(jobs, rows, strict=True):
        out.setdefault(name, []).append(row)
    return {name: pd.DataFrame(r) for name, r in out.items()}


def _moves(flights: dict[str, pd.DataFrame], name: str, iface: str, key: str) -> float:
    """The mean change of ``key`` in units of its between-participant SD with the lever off."""
    base, on = flights[f"base-{iface}"][key], flights[name][key]
    sd = float(base.std(ddof=1))
    change = float((on - base).mean())
    if sd == 0:
        return 0.0 if change == 0 else np.inf * np.sign(change)
    return change / sd


@pytest.mark.parametrize("name", list(LEVERS))
def test_a_lever_moves_its_own_outcome_and_not_the_other_families(flights, name) -> None:
    iface, _changes, own, direction, at_least, guarded = LEVERS[name]
    moved = _moves(flights, name, iface, own)
    assert direction * moved >= at_least, f"{name}: {own} moved {moved:+.2f} SD"
    for key in guarded:
        z = _moves(flights, name, iface, key)
        assert abs(z) < GUARD_SD, f"{name} moved {key} by {z:+.2f} SD"


def test_levers_off_change_nothing(flights) -> None:
    """Every lever's "off" value (LEVER_OFF) is the defaults': an operator with the levers
    written out at their off values flies the same runs, number for number."""
    from devices.twins.operators import LEVER_OFF, OperatorModel

    defaults = OperatorModel()
    assert all(getattr(defaults, k) == v for k, v in LEVER_OFF.items())
    off = dict(LEVER_OFF)
    for iface in PEOPLE:
        again = pd.DataFrame([_fly((iface, off, k)) for k in (1, 2)])
        base = flights[f"base-{iface}"].iloc[:2].reset_index(drop=True)
        pd.testing.assert_frame_equal(again[base.columns], base, check_exact=True)
