"""Synthetic participants: effects files, demo studies through the full protocol, and the power analysis built on them."""
