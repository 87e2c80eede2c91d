"""Qt-free device layer. Sub-packages, from the bottom: ``common`` and ``model``; the drivers
(``imu``, ``transmitter``, ``headset``); the ``body`` model; the ``twins``; and the modules that
compose them (:mod:`devices.runinput`, :mod:`devices.rig`, :mod:`devices.check`). The order is an
import-linter contract (pyproject.toml)."""
