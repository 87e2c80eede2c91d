"""Qt-free device layer: drivers over transports, simulated twins, calibration and mappings."""
