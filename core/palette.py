"""The colours that mean the same thing in the console and in the paper's figures.

An interface has one colour everywhere: in the console (``widgets/style.py`` builds its palette
on these) and in the report's figures (``study/analysis/figures.py``). Both layers may import
``core`` (docs/design.md section 2), so the colours live here, as plain hex strings (no Qt, no
matplotlib). Orange and teal are from the colour-blind-safe Okabe-Ito set.
"""

from __future__ import annotations

from types import MappingProxyType

from core.kinds import Interface

TRANSMITTER_COLOR = "#E69F00"  # orange: the RC transmitter
BODY_COLOR = "#009E8C"  # teal: body motion

# Keyed by :class:`~core.kinds.Interface` (a ``StrEnum``, so ``"body"`` finds it too).
INTERFACE_COLORS = MappingProxyType(
    {Interface.TRANSMITTER: TRANSMITTER_COLOR, Interface.BODY: BODY_COLOR}
)
