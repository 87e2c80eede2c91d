"""The body model: the 13-pose calibration, the mapping from body motion or sticks to swarm commands, its settings, and calibration samples."""
