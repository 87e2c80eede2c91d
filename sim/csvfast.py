"""Fast, deterministic CSV formatting of numeric rows (numba), for the 100 Hz sample log.

Python's ``"%.4f" % x`` costs about 0.1 us a value; a 15-agent row has 71 of them, which alone
would use a fifth of a headless tick. :func:`format_row` writes fixed-point decimal text straight
into a byte buffer instead. Each value is scaled by ``10**decimals`` and rounded half-to-even
(``numpy.rint``), so the same number always gives the same bytes; ``-0`` is written as ``0``;
NaN, infinities and magnitudes above 1e12 are written as an empty
field; ``decimals = 0`` writes an integer.
"""

from __future__ import annotations

import math

import numpy as np

from sim.jit import jit

_COMMA, _NEWLINE, _MINUS, _DOT, _ZERO = 44, 10, 45, 46, 48


@jit
def _put_uint(out: np.ndarray, pos: int, v: int | np.int64, min_digits: int) -> int:
    """Write ``v`` >= 0 in decimal at ``out[pos:]``, zero-padded to ``min_digits``; the end."""
    k = 1  # the digits of v, counted first so that they go straight to their place
    rest = v // 10
    while rest > 0:
        k += 1
        rest //= 10
    k = max(k, min_digits)
    end = pos + k
    for j in range(end - 1, pos - 1, -1):
        out[j] = _ZERO + v % 10
        v //= 10
    return end


@jit
def format_row(values: np.ndarray, decimals: np.ndarray, out: np.ndarray) -> int:
    """Write ``values`` as one CSV line into ``out``; returns the number of bytes written.

    ``out`` must hold at least ``len(values) * 24 + 1`` bytes.
    """
    pos = 0
    n = values.shape[0]
    for i in range(n):
        if i:
            out[pos] = _COMMA
            pos += 1
        v = values[i]
        if not math.isfinite(v) or abs(v) > 1e12:
            continue  # NaN (no value) and out-of-range values are written as an empty field
        d = decimals[i]
        scale = 10.0**d
        q = np.rint(v * scale)
        if q < 0:
            out[pos] = _MINUS
            pos += 1
            q = -q
        iq = np.int64(q)
        if d == 0:
            pos = _put_uint(out, pos, iq, 1)
        else:
            p10 = np.int64(10) ** d
            pos = _put_uint(out, pos, iq // p10, 1)
            out[pos] = _DOT
            pos += 1
            pos = _put_uint(out, pos, iq % p10, d)
    out[pos] = _NEWLINE
    return pos + 1


def format_line(values: np.ndarray, decimals: np.ndarray) -> str:
    """Convenience wrapper for tests and one-off rows."""
    buf = np.empty(len(values) * 24 + 1, dtype=np.uint8)
    n = format_row(np.asarray(values, dtype=np.float64), np.asarray(decimals, np.int64), buf)
    return buf[:n].tobytes().decode("ascii")


@jit
def format_sample(
    row: np.ndarray,
    t: float,
    u: np.ndarray,
    heading: float,
    focal: int,
    centroid: np.ndarray,
    pos: np.ndarray,
    status: np.ndarray,
    raw: np.ndarray,
    decimals: np.ndarray,
    out: np.ndarray,
) -> int:
    """Assemble one ``samples.csv`` row into ``row`` and format it into ``out`` (bytes written).

    Layout: t, u (5), heading, focal, centroid (3), then x, y, z, s per agent, then raw values.
    """
    row[0] = t
    for k in range(5):
        row[1 + k] = u[k]
    row[6] = heading
    row[7] = focal
    for k in range(3):
        row[8 + k] = centroid[k]
    n = pos.shape[0]
    for i in range(n):
        for k in range(3):
            row[11 + 4 * i + k] = pos[i, k]
        row[11 + 4 * i + 3] = status[i]
    base = 11 + 4 * n
    for k in range(raw.shape[0]):
        row[base + k] = raw[k]
    return format_row(row, decimals, out)
