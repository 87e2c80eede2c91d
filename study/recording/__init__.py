"""Synchronized recording: the LSL outlets of a run and the LabRecorder remote control (docs/design.md section 9)."""
