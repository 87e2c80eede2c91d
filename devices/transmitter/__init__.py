"""The FrSky Taranis transmitter over USB HID: report descriptor parsing, the driver and the guided channel set-up."""
