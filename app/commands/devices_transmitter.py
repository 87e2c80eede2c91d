"""``swarm-study devices transmitter``: live readings from the Taranis, and its set-up.

* ``swarm-study devices transmitter [--seconds N] [--json] [--settings FILE]`` prints the decoded
  sticks and knob, one line per report, through the channel map of the lab settings file (the
  radio's RETA template without one);
* ``swarm-study devices transmitter --setup [--save FILE] [--step-timeout S] [--json]`` walks the
  set-up (:mod:`devices.transmitter.setup`): it prints each prompt (move the right stick right, throttle
  up, turn the knob...), the axis and direction found for each control, and the channel map;
  ``--save FILE`` writes that map into the lab settings file's
  ``[devices.transmitter.channels]`` (``study.labsettings.save_section``: atomic, every other
  table kept). A knob that never moves is named and the rest of the map is still saved; any other
  control that never moves ends the set-up with one ``error:`` line and exit status 1, nothing
  saved.

Both first print the layout the driver decodes with (from the radio's HID report descriptor, or
the length table and why) on stderr. Read errors, drops and a radio that stays away behave as in
the other live readings (:mod:`app.commands.devices`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from app.commands.argtypes import positive_seconds
from app.commands.devices_live import RETRY_S, Watch, add_reconnect_option, say, until
from devices.common.base import DeviceError
from devices.model.channels import CONTROLS, ChannelMap
from devices.transmitter.taranis import TaranisTransmitter

CHANNELS_SECTION = ("devices", "transmitter", "channels")
_now = time.monotonic  # the clock of the readings and the set-up (a test replaces it)


def register(dsub: argparse._SubParsersAction) -> None:
    tx = dsub.add_parser(
        "transmitter", help="read the Taranis: sticks and knob; --setup finds its channels"
    )
    tx.add_argument("--seconds", type=float, default=0.0, help="stop after N s (0: Ctrl-C)")
    tx.add_argument("--json", action="store_true", help="one JSON object per line")
    tx.add_argument(
        "--settings",
        type=Path,
        metavar="FILE",
        help="lab settings file whose [devices.transmitter.channels] to read through",
    )
    tx.add_argument(
        "--setup",
        action="store_true",
        help="find which channel carries each control, and its direction, from the radio",
    )
    tx.add_argument(
        "--save",
        type=Path,
        metavar="FILE",
        help="with --setup: write the map found into this lab settings file",
    )
    tx.add_argument(
        "--step-timeout",
        type=positive_seconds,
        default=30.0,
        metavar="S",
        help="with --setup: seconds each step waits for its movement (default 30)",
    )
    add_reconnect_option(tx)
    tx.set_defaults(func=run_transmitter)


def _channels(settings: Path | None) -> ChannelMap:
    if settings is None:
        return ChannelMap()
    from study.labsettings import load

    return load(settings).devices.transmitter.channels


def _sticks_row(t: float, tx: TaranisTransmitter, sample: Any) -> dict[str, Any]:
    sticks = tx.sticks(sample)
    row: dict[str, Any] = {"t": round(t, 4)}
    row.update({name: round(v, 4) for name, v in zip(CONTROLS, sticks.as_tuple(), strict=True)})
    row["buttons"] = sample.buttons
    return row


def run_transmitter(args: argparse.Namespace) -> int:
    if args.save is not None and not args.setup:
        raise DeviceError("--save needs --setup: only the set-up finds a map to save")
    if args.setup:
        return run_setup(args)
    tx = TaranisTransmitter(channels=_channels(args.settings), reopen_interval_s=RETRY_S)
    watch = Watch("transmitter", args.reconnect_s)
    t0 = time.monotonic()
    try:
        tx.open()  # the first open must succeed: no radio is an error at once
        end = until(args.seconds)  # N s of readings: opening the radio is not counted
        say("transmitter", tx.stats.layout)
        read_errors = 0
        while time.monotonic() < end:
            for s in tx.step():
                row = _sticks_row(s.t - t0, tx, s)
                if args.json:
                    print(json.dumps(row), flush=True)
                else:
                    text = "  ".join(f"{k} {row[k]:+.3f}" for k in CONTROLS)
                    print(f"{row['t']:9.3f}  {text}  buttons 0x{row['buttons']:06x}", flush=True)
            read_errors = _watch_step(tx, watch, read_errors, args.reconnect_s)
    finally:  # also after Ctrl-C, the way a reading without --seconds ends
        tx.close()
        print(f"Taranis: {json.dumps(tx.stats.as_dict())}", file=sys.stderr)
    return 0


def _watch_step(tx: TaranisTransmitter, watch: Watch, read_errors: int, reconnect_s: float) -> int:
    """Report drops, losses and recoveries; DeviceError when the radio stays away."""
    st = tx.stats
    watch.drops(st.dropped, st.last_drop)
    if st.read_errors > read_errors:
        read_errors = st.read_errors
        if not watch.away:  # later errors are the retries of this loss
            watch.lost(f"read error: {st.last_error}")
    elif tx.status == "streaming":
        watch.back()
    if watch.gone():
        why = st.last_open_error or st.last_error
        raise DeviceError(f"Taranis is gone: no reports for {reconnect_s:g} s ({why})")
    return read_errors


def _tell_step(setup: Any, done: Any, nxt: Any) -> None:
    """What the step just finished found, then the next prompt."""
    if done is not None and done.control in setup.detections:
        d = setup.detections[done.control]
        way = "inverted" if d.sign < 0 else "normal"
        print(f"    -> {d.axis_name} (channel {d.axis + 1}), {way}")
    elif done is not None and done.control == "knob":
        print("    -> the knob never moved")
    if nxt is not None:
        print(f"[{setup.index + 1}/{len(setup.steps)}] {nxt.prompt}", flush=True)


def run_setup(args: argparse.Namespace) -> int:
    """The set-up on the console: prompts on stdout, the map at the end (see the module)."""
    from devices.transmitter.setup import TxSetup

    setup = TxSetup(timeout_s=args.step_timeout)
    tx = TaranisTransmitter(reopen_interval_s=RETRY_S, clock=_now)
    watch = Watch("transmitter", args.reconnect_s)
    try:
        tx.open()
        say("transmitter", tx.stats.layout)
        shown: Any = None
        said = ""
        read_errors = 0
        while not setup.done:
            step = setup.step
            if step is not shown:
                if not args.json:
                    _tell_step(setup, shown, step)
                shown = step
            for s in tx.step():
                setup.feed(s.t, s.axes)
            setup.check_timeout(_now())
            if setup.failed and step is not None:
                raise DeviceError(f"transmitter set-up, {step.control}: {setup.message}")
            if setup.message.startswith("Two channels") and setup.message != said:
                print(f"    {setup.message}", flush=True)
            said = setup.message
            read_errors = _watch_step(tx, watch, read_errors, args.reconnect_s)
        if not args.json:
            _tell_step(setup, shown, None)
        result = setup.result()
    finally:
        tx.close()
    if args.json:
        doc = {
            "channels": result.channels.to_dict(),
            "knob_moved": result.knob_moved,
            "problems": list(result.problems),
        }
        print(json.dumps(doc))
    else:
        print("Channel map:")
        for line in result.lines():
            print(f"  {line}")
    if args.save is not None:
        from study.labsettings import save_section

        save_section(args.save, CHANNELS_SECTION, result.channels.to_dict())
        say("transmitter", f"saved to {args.save} [{'.'.join(CHANNELS_SECTION)}]")
    return 0
