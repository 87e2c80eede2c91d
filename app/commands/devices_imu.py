"""``swarm-study devices imu``: live readings from an LPMS-B2.

``swarm-study devices imu [--port PORT] [--settings FILE] [--sensor-id N|auto] [--rate HZ]
[--forward-axis AXIS] [--int16 [--int16-divisor auto|1000|10000]] [--seconds N] [--json]``
connects to the sensor and prints one line per sample: time, sagittal and lateral inclination in
degrees, relative to the orientation of the first sample (sit upright when it starts).

* The sensor's settings are the lab settings' ``[devices.imu]`` (the defaults without a file:
  :class:`~devices.imu.config.ImuConfig`, which the console's rig uses too); ``--port``,
  ``--sensor-id``, ``--rate`` and ``--forward-axis`` replace its values, checked as the file's.

* ``--sensor-id auto`` (the default) discovers the sensor's id on connect (the driver addresses id
  0, then id 1, and takes the id of the reply); a number addresses that id only, for a sensor that
  answers nothing else.
* ``--rate`` takes only the sensor's own rates (5, 10, 25, 50, 100, 200, 400 Hz): argparse refuses
  another before anything is opened, so the rate asked for is the rate streamed.
* ``--int16`` uses the 16-bit data mode, whose quaternion and Euler scale the driver picks from
  the firmware version it reads (1000 before 2.0.5, else 10000); ``--int16-divisor`` forces it.

Once connected, one line on stderr names what the connect learnt (``imu: sensor id 7
(discovered), firmware 2.0.5, ...``). Drops, link losses and the give-up after ``--reconnect-s``
are reported as for the transmitter (see :mod:`app.commands.devices`); the command never ends in
a traceback. Pairing the sensor so that it has a port at all: ``docs/imu-pairing.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from app.commands.argtypes import forward_axis, serial_port
from app.commands.devices_live import RETRY_S, Watch, add_reconnect_option, say, until
from core.errors import ConfigError
from devices.common.base import DeviceError, DeviceUnavailable
from devices.imu import lpbus
from devices.imu.config import SENSOR_ID_AUTO, SENSOR_ID_MAX, ImuConfig, SensorId, check_sensor_id
from devices.imu.lpms import LpmsB2
from devices.model.orientation import AXIS_NAMES, TorsoInclination, sample_rotation


def sensor_id(text: str) -> SensorId:
    """``auto`` (any case: discovered on connect), else an id in [0, 65535]."""
    t = text.strip().lower()
    if t == SENSOR_ID_AUTO:
        return SENSOR_ID_AUTO
    try:
        return check_sensor_id(int(t, 10))
    except (ValueError, ConfigError):
        raise argparse.ArgumentTypeError(
            f"must be {SENSOR_ID_AUTO!r} or a sensor id in [0, {SENSOR_ID_MAX}], got {text!r}"
        ) from None


def int16_divisor(text: str) -> int | None:
    """``auto`` -> None (from the firmware version), ``1000`` or ``10000``."""
    t = text.strip().lower()
    if t == "auto":
        return None
    if t in ("1000", "10000"):
        return int(t)
    raise argparse.ArgumentTypeError(f"must be auto, 1000 or 10000, got {text!r}")


def register(dsub: argparse._SubParsersAction) -> None:
    """Add ``imu`` to the ``devices`` subcommands."""
    imu = dsub.add_parser(
        "imu",
        help="stream an LPMS-B2: time, sagittal and lateral inclination",
        description="Stream an LPMS-B2: time, sagittal and lateral inclination (degrees, relative "
        "to the first sample). Pair the sensor first: docs/imu-pairing.md.",
    )
    imu.add_argument(
        "--port",
        type=serial_port,
        help="serial port (/dev/rfcomm0, COM5, a pty, a pyserial URL); default: the settings'",
    )
    imu.add_argument(
        "--settings",
        type=Path,
        help="lab settings file: [devices.imu] port, sensor_id, stream_hz and forward_axis are "
        "the defaults of the options",
    )
    imu.add_argument("--seconds", type=float, default=0.0, help="stop after N s (0: Ctrl-C)")
    imu.add_argument("--json", action="store_true", help="one JSON object per line")
    imu.add_argument(
        "--sensor-id",
        type=sensor_id,
        default=argparse.SUPPRESS,
        metavar="N|auto",
        help="the sensor's LPBUS id (default: the settings' or auto, discovered on connect)",
    )
    rates = ", ".join(str(r) for r in lpbus.STREAM_RATES_HZ)
    imu.add_argument(
        "--rate",
        type=int,
        choices=lpbus.STREAM_RATES_HZ,
        default=None,
        metavar="HZ",
        help=f"stream frequency in Hz, one of {rates} (default: the settings' or 100)",
    )
    imu.add_argument("--int16", action="store_true", help="use the sensor's 16-bit data mode")
    imu.add_argument(
        "--int16-divisor",
        type=int16_divisor,
        default=None,
        metavar="auto|1000|10000",
        help="int16 quaternion/Euler divisor (default auto: from the firmware version)",
    )
    imu.add_argument(
        "--forward-axis",
        type=forward_axis,
        default=None,
        metavar="AXIS",
        help=f"sensor axis out of the chest, one of {', '.join(AXIS_NAMES)} (default: the "
        "settings' or +z)",
    )
    add_reconnect_option(imu)
    imu.set_defaults(func=run_imu)


def describe_link(dev: LpmsB2) -> str:
    """One line on what the connect learnt: id (and how), firmware, data mode, rate."""
    info = dev.link_info()
    how = "discovered" if dev.sensor_id == SENSOR_ID_AUTO else "configured"
    fw = info["firmware"] or "unknown"
    mode = f"int16 / {info['int16_divisor']}" if dev.int16 else "float32"
    rate = f"{dev.stream_hz} Hz"
    if info["reported_hz"] not in (None, dev.stream_hz):
        rate += f" (the sensor reports {info['reported_hz']} Hz)"
    return f"sensor id {info['sensor_id']} ({how}), firmware {fw}, {mode}, {rate}"


def resolve(args: argparse.Namespace) -> ImuConfig:
    """The sensor's settings: the lab settings' ``[devices.imu]`` (or the defaults), the options
    given on the command line replacing theirs."""
    from study.labsettings import load_or_default

    imu = load_or_default(args.settings).devices.imu
    given = {
        "port": args.port,
        "sensor_id": getattr(args, "sensor_id", None),  # SUPPRESSed when not given
        "stream_hz": args.rate,
        "forward_axis": args.forward_axis,
    }
    imu = imu.replace(**{k: v for k, v in given.items() if v is not None})
    if not imu.port:
        raise ConfigError("--port", "no port given and none in the settings' devices.imu.port")
    return imu


def run_imu(args: argparse.Namespace) -> int:
    imu = resolve(args)
    dev = LpmsB2(
        imu.port,
        sensor_id=imu.sensor_id,
        int16=args.int16,
        int16_divisor=args.int16_divisor,
        stream_hz=imu.stream_hz,
        reconnect_interval_s=RETRY_S,
    )
    watch = Watch("imu", args.reconnect_s)
    incl: TorsoInclination | None = None
    t0 = time.monotonic()
    try:
        try:
            dev.connect()  # the first connect must succeed: a wrong port is an error at once
        except OSError as exc:
            raise DeviceUnavailable(f"LPMS-B2 {imu.port}: {exc}") from exc
        end = until(args.seconds)  # N s of readings: the connect's handshake is not counted
        say("imu", describe_link(dev))
        link_drops = reconnects = 0
        while time.monotonic() < end:
            for s in dev.step():
                rot = sample_rotation(s)  # the driver delivers usable orientations only
                if incl is None:
                    incl = TorsoInclination(rot, imu.forward_axis)
                theta, phi = incl(rot)
                t = s.t - t0
                if args.json:
                    row = {
                        "t": round(t, 4),
                        "sensor_t": round(s.sensor_time_s, 4),
                        "sagittal_deg": round(theta, 3),
                        "lateral_deg": round(phi, 3),
                    }
                    print(json.dumps(row), flush=True)
                else:
                    print(f"{t:9.3f}  sagittal {theta:+7.2f}  lateral {phi:+7.2f}", flush=True)
            st = dev.stats
            watch.drops(st.dropped, st.last_drop)
            if st.link_drops > link_drops:
                link_drops = st.link_drops
                watch.lost(f"link lost: {st.last_link_error}")
            if st.reconnects > reconnects:
                reconnects = st.reconnects
                watch.back()
            if watch.gone():
                why = dev.last_connect_error or st.last_link_error
                raise DeviceError(
                    f"LPMS-B2 {imu.port} is gone: no link for {args.reconnect_s:g} s ({why})"
                )
    finally:  # also after Ctrl-C, the way a reading without --seconds ends
        dev.close()
        print(f"LPMS-B2 {imu.port}: {json.dumps(dev.stats.as_dict())}", file=sys.stderr)
    return 0
