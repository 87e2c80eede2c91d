"""``swarm-study``: the command-line entry point. Each subcommand lives in ``app/commands``.

Command modules import numpy, numba, pybullet, scipy or Qt at their top, which costs seconds, so
this module imports one only when its command is asked for (docs/design.md section 11: ``--help``
under 0.3 s). ``main`` parses twice: first against a parser whose subcommands are stubs built
from the table in :mod:`app.commands` (enough for the top-level help, an unknown command and
finding which command was named), then against a parser where that one command is registered in
full, which parses its arguments, prints its help and reports its errors exactly as before.

Every command ends a :class:`~core.errors.SwarmStudyError` or an ``OSError`` (a full or
read-only disk, a missing folder) with one ``swarm-study COMMAND: error: ...`` line on stderr
and exit status 1; the traceback is shown only with ``--debug`` or ``SWARM_STUDY_DEBUG=1``.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import logging
import os
import sys
import traceback
from collections.abc import Iterable
from typing import NoReturn

from app.commands import COMMANDS
from core.errors import SwarmStudyError


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The ``swarm-study`` parser with ``commands`` registered in full (default: all of them).

    Every other command gets a stub with its one-line help and no arguments of its own, so the
    top-level help and the "invalid choice" error list every command without importing any.
    """
    full = None if commands is None else set(commands)
    parser = argparse.ArgumentParser(
        prog="swarm-study",
        description="Study console for body-motion vs. transmitter control of an FPV drone swarm.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of an error (also: SWARM_STUDY_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for cmd in COMMANDS:
        if full is None or cmd.name in full:
            importlib.import_module(cmd.module).register(sub)
        else:
            sub.add_parser(cmd.name, help=cmd.help, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # Stage 1: stubs only. Exits here for the top-level --help and an unknown command; the stub
    # of the named command collects its arguments as extras, which stage 2 parses properly.
    stubs = build_parser(())
    named = stubs.parse_known_args(argv)[0].command
    if named is None:
        parser = stubs
    else:
        parser = build_parser([named])
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (SwarmStudyError, OSError) as exc:
        if args.debug or _debug_env():
            traceback.print_exc()
        print(f"swarm-study {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def entry() -> NoReturn:
    """The ``swarm-study`` console script: :func:`main`, then the exit.

    The process is marked as the command's own (:mod:`app.process`), and before the interpreter
    shuts down the collector is frozen (``gc.freeze``): its final passes would walk every object
    numba, llvmlite and the loaded kernels made (0.2-0.3 s of a 1 s ``simulate``). Nothing that
    holds data is skipped: every command has closed its files by the time it returns, and
    finalizers of plain (non-cyclic) objects still run. Not in :func:`main`, which tests call in
    their own process."""
    from app.process import own_process

    own_process()
    code = main()
    gc.freeze()
    sys.exit(code)


def _debug_env() -> bool:
    return os.environ.get("SWARM_STUDY_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def error_line(exc: BaseException) -> str:
    """The error as one line: the message (an ``OSError``'s reason and file) and its notes,
    no chain."""
    if isinstance(exc, OSError) and not isinstance(exc, SwarmStudyError) and exc.strerror:
        text = exc.strerror
        if exc.filename is not None:
            text += f": {exc.filename}"
        if exc.filename2 is not None:
            text += f" -> {exc.filename2}"
    else:
        text = str(exc) or type(exc).__name__
    notes = [str(n) for n in getattr(exc, "__notes__", ())]  # e.g. which task failed (core.fanout)
    if notes:
        text += f" ({'; '.join(notes)})"
    return " ".join(text.split())


if __name__ == "__main__":
    entry()
