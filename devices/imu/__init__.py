"""The LPMS-B2 IMU: the LP-BUS protocol, the serial driver and a byte-level emulator of the sensor."""
