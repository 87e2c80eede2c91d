"""The LPMS-B2 as a lab configures it, declared once: the lab settings' ``[devices.imu]`` table,
the rig's :attr:`~devices.rig.DeviceConfig.imu`, the options of ``swarm-study devices imu`` and
the driver's arguments are all :class:`ImuConfig` and its checks.

The sensor id is a number or :data:`SENSOR_ID_AUTO` (``"auto"``, the default), which has the
driver discover the id on every connect (:mod:`devices.imu.lpms`); ``"auto"`` is the one
spelling everywhere, in a settings file, on the command line and in Python. The stream rate is
one of the sensor's own rates (:data:`~devices.imu.lpbus.STREAM_RATES_HZ`): the driver refuses
any other instead of letting the sensor round it, so the configured rate is the rate streamed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Final, Literal

from core.errors import ConfigError
from devices.common.portnames import serial_port_name
from devices.imu.lpbus import STREAM_RATES_HZ
from devices.model.orientation import parse_axis

__all__ = [
    "SENSOR_ID_AUTO",
    "SENSOR_ID_MAX",
    "ImuConfig",
    "SensorId",
    "check_sensor_id",
    "check_stream_hz",
]

SENSOR_ID_AUTO: Final = "auto"
SENSOR_ID_MAX: Final = 0xFFFF  # the LPBUS id field is 16 bits
SensorId = int | Literal["auto"]
"""A configured sensor id: an LPBUS id, or ``"auto"`` (discovered on connect)."""


def check_sensor_id(value: object, field: str = "imu.sensor_id") -> SensorId:
    """``value`` when it is ``"auto"`` or an id in [0, 65535]; else a ConfigError naming ``field``."""
    if value == SENSOR_ID_AUTO:
        return SENSOR_ID_AUTO
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SENSOR_ID_MAX:
        raise ConfigError(
            field,
            f"must be {SENSOR_ID_AUTO!r} (discovered on connect) or an id in "
            f"[0, {SENSOR_ID_MAX}], got {value!r}",
        )
    return value


def check_stream_hz(value: object, field: str = "imu.stream_hz") -> int:
    """``value`` when it is one of the sensor's stream rates; else a ConfigError naming ``field``."""
    if isinstance(value, bool) or not isinstance(value, int) or value not in STREAM_RATES_HZ:
        rates = ", ".join(str(r) for r in STREAM_RATES_HZ)
        raise ConfigError(field, f"must be one of {rates} Hz (the sensor's rates), got {value!r}")
    return value


@dataclass(frozen=True)
class ImuConfig:
    """The torso IMU's settings (``[devices.imu]``); validated on construction, a ConfigError
    names the key (``imu.stream_hz``; ``devices.imu.stream_hz`` when read from a file)."""

    port: str = ""  # the serial port (/dev/rfcomm0, COM5, ...); "": none (the simulated person)
    sensor_id: SensorId = SENSOR_ID_AUTO  # the sensor's LPBUS id (LPMS-Control shows it)
    forward_axis: str = "+z"  # the sensor axis out of the chest
    stream_hz: int = 100  # one of STREAM_RATES_HZ

    def __post_init__(self) -> None:
        if self.port:
            serial_port_name(self.port, "imu.port")
        check_sensor_id(self.sensor_id)
        parse_axis(self.forward_axis, "imu.forward_axis")
        check_stream_hz(self.stream_hz)

    @property
    def discovers_id(self) -> bool:
        """True when the driver finds the sensor's id on connect (``sensor_id = "auto"``)."""
        return self.sensor_id == SENSOR_ID_AUTO

    def replace(self, **changes: Any) -> ImuConfig:
        return dataclasses.replace(self, **changes)
