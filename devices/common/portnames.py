"""Which serial port names the LPMS-B2 driver is given: checked once, the same on every system.

The driver opens whatever pyserial opens, so a typo (``COM``, ``rfcomm0`` without ``/dev/``, a
stray quote) would surface only as "cannot open" after the connect retries. A name is accepted
when it has one of these forms, whatever system checks it (a lab's settings file may be written
on Linux for a Windows PC), and refused with the forms listed otherwise:

* Windows: ``COM<n>`` (any case, n from 1 to 256) or the device path ``\\\\.\\COM<n>`` that
  COM ports above 9 need in the Win32 API (pyserial adds it itself, both work);
* Linux and macOS: a device node under ``/dev/``: ``/dev/rfcomm0`` (the LPMS-B2 bound over
  Bluetooth), ``/dev/ttyUSB0``, ``/dev/ttyACM0``, ``/dev/pts/3`` (the emulator's pty),
  ``/dev/tty.LPMS-B2-...`` and ``/dev/cu.*`` (macOS), a udev symlink such as
  ``/dev/serial/by-id/...``;
* a pyserial URL (``loop://``, ``socket://host:port``, ``rfc2217://host:port``, ``spy://...``).

Whether the port exists is not checked here: that is the driver's first connect, which names
the port in its error.
"""

from __future__ import annotations

import re

from core.errors import ConfigError

MAX_COM = 256
WIN_DEVICE_PREFIX = "\\\\.\\"  # the Win32 device namespace (two backslashes, a dot, one)
_COM_RE = re.compile(r"(?:\\\\\.\\)?COM([1-9][0-9]{0,2})", re.IGNORECASE)
_DEV_RE = re.compile(r"/dev/[A-Za-z0-9._+:@-]+(?:/[A-Za-z0-9._+:@-]+)*")
URL_SCHEMES = ("loop", "socket", "rfc2217", "spy", "alt", "hwgrep", "cp2110")
FORMS = (
    "COM5, \\\\.\\COM12, /dev/rfcomm0, /dev/ttyUSB0, or a pyserial URL such as socket://host:port"
)


def serial_port_name(name: str, field: str = "port") -> str:
    """``name`` stripped (``com5`` becomes ``COM5``) when it has a serial port's form; else a
    :class:`~core.errors.ConfigError` naming ``field`` and the accepted forms."""
    text = name.strip() if isinstance(name, str) else ""
    m = _COM_RE.fullmatch(text)
    if m and 1 <= int(m.group(1)) <= MAX_COM:
        return (WIN_DEVICE_PREFIX if text.startswith("\\") else "") + f"COM{m.group(1)}"
    if _DEV_RE.fullmatch(text) and ".." not in text.split("/"):
        return text
    scheme, sep, _ = text.partition("://")
    if sep and scheme.lower() in URL_SCHEMES:
        return text
    raise ConfigError(field, f"{name!r} is not a serial port name (expected {FORMS})")
