"""One module per ``swarm-study`` subcommand; each exposes ``register(subparsers)``.

A command module sets ``func`` on its parser with ``set_defaults(func=...)``; the function takes
the parsed ``argparse.Namespace`` and returns the process exit code.

The command modules import the heavy parts of the house (numpy, numba, pybullet, scipy,
pandas, matplotlib, Qt) at their top, so ``app.cli`` imports one only when its command runs.
``swarm-study --help`` lists the commands from the table below, which therefore repeats each
command's one-line help; ``tests/test_cli_fast.py`` checks that every ``register`` agrees with it.
This module must import nothing itself.
"""

from __future__ import annotations

from typing import NamedTuple


class Command(NamedTuple):
    """A subcommand as the top-level help lists it, and the module that implements it."""

    name: str
    help: str
    module: str


# In the order ``swarm-study --help`` lists them.
COMMANDS: tuple[Command, ...] = (
    Command("simulate", "fly a course headless with a synthetic pilot", "app.commands.simulate"),
    Command("course", "course files", "app.commands.course"),
    Command("metrics", "print the per-run metrics of a run folder", "app.commands.metrics"),
    Command(
        "analyze",
        "turn a results root into runs.csv, participants.csv, stats.csv, figures, report.md",
        "app.commands.analyze",
    ),
    Command("render", "render the stereo FPV (side by side) to a PNG", "app.commands.render"),
    Command(
        "demo",
        "run the whole protocol with synthetic participants, then analyse it",
        "app.commands.demo",
    ),
    Command(
        "export-bids",
        "export a results root as a BIDS dataset (beh, motion, phenotype)",
        "app.commands.export_bids",
    ),
    Command(
        "power",
        "estimate the power of the study's tests from a pool of synthetic participants",
        "app.commands.power",
    ),
    Command(
        "fit-effects",
        "fit the synthetic participants' parameters to target outcomes or to a pilot",
        "app.commands.fit_effects",
    ),
    Command("gui", "the experimenter console", "app.commands.gui"),
    Command("participants", "list participants; record a withdrawal", "app.commands.participants"),
    Command(
        "devices",
        "list attached devices; live IMU and transmitter readings",
        "app.commands.devices",
    ),
)
