"""Shared basics below every other package: errors, settings loading, angles, file helpers and
the project's vocabulary (outcomes, interfaces). Imports nothing heavier than the standard
library, so any module can use it without pulling in numpy, numba or pybullet."""
