"""``type=`` validators for the commands' numeric arguments: finite and in range, or a usage error.

argparse turns the :class:`argparse.ArgumentTypeError` of a validator into the command's usage
and ``argument --lag: must be a finite number in [0, 10], got 'inf'`` with exit status 2,
before the command runs, so a bad number never reaches a run folder or a ``meta.json``. This
module imports nothing heavy (``swarm-study --help`` stays fast): the port names' rule is in
:mod:`devices.common.portnames`, which imports only ``re``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from core.errors import ConfigError
from devices.common.portnames import serial_port_name

SEED_MAX = 2**32 - 1  # numpy's seeds: 0 .. 2**32 - 1


def integer(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in ``[lo, hi]`` (decimal digits only: ``1e3`` and ``2.0`` are refused)."""

    def parse(text: str) -> int:
        try:
            v = int(text.strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {text!r}")
        return v

    parse.__name__ = "integer"
    return parse


def number(
    lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False
) -> Callable[[str], float]:
    """A finite number in ``[lo, hi]`` (``lo_open``/``hi_open``: that end excluded)."""
    left, right = "(" if lo_open else "[", ")" if hi_open else "]"

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = (
            math.isfinite(v)
            and (v > lo if lo_open else v >= lo)
            and (v < hi if hi_open else v <= hi)
        )
        if not ok:
            raise argparse.ArgumentTypeError(
                f"must be a finite number in {left}{lo:g}, {hi:g}{right}, got {text!r}"
            )
        return v

    parse.__name__ = "number"
    return parse


seed = integer(0, SEED_MAX)


def serial_port(text: str) -> str:
    """A serial port name for the LPMS-B2 (``COM5``, ``\\\\.\\COM12``, ``/dev/rfcomm0``, a pty,
    a pyserial URL; :mod:`devices.common.portnames`), accepted the same on every system."""
    try:
        return serial_port_name(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("port: ")) from None


def forward_axis(text: str) -> str:
    """The IMU's axis out of the chest (``+x``, ``-x`` ... ``-z``), checked as the lab settings
    check it (numpy is imported only when such an option is given)."""
    from devices.model.orientation import parse_axis

    try:
        parse_axis(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None
    return text.strip().lower()


positive_seconds = number(0, 86_400, lo_open=True)  # a duration: more than 0, at most a day
