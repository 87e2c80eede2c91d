"""Simulated twins of the devices: synthetic operators (body and transmitter), the twins that speak the real byte formats, and the direct pilots."""
