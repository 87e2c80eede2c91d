"""Fuzz the LPBUS decoder: 100 000 random and mutated chunks never raise and never yield a
frame that is not, byte for byte, a well-formed frame with a correct checksum in the input."""

from __future__ import annotations

import random
import struct

from devices.imu import lpbus
from devices.imu.lpbus import FrameDecoder, encode_frame

N_CHUNKS = 100_000


def independent_check(raw: bytes) -> bool:
    """A frame's bytes checked without the decoder's code."""
    if len(raw) < 11 or raw[0] != 0x3A or raw[-2:] != b"\r\n":
        return False
    sid, cmd, n = struct.unpack_from("<HHH", raw, 1)
    if len(raw) != 11 + n:
        return False
    (check,) = struct.unpack_from("<H", raw, 7 + n)
    return check == (sid + cmd + n + sum(raw[7 : 7 + n])) % 65536


def test_random_and_mutated_chunks() -> None:
    rng = random.Random(20240613)
    commands = [0, 1, 4, 6, 7, 9, 10, 11, 75]
    pieces: list[bytes] = []
    intact = 0
    for _ in range(N_CHUNKS):
        kind = rng.randrange(6)
        frame = encode_frame(
            rng.choice(commands), rng.randbytes(rng.randrange(40)), sensor_id=rng.randrange(3)
        )
        if kind == 0:  # random junk, biased towards start bytes and CR LF
            junk = bytearray(rng.randbytes(rng.randrange(30)))
            for i in range(len(junk)):
                if rng.random() < 0.15:
                    junk[i] = rng.choice((0x3A, 0x0D, 0x0A))
            pieces.append(bytes(junk))
        elif kind == 1:  # an intact frame
            pieces.append(frame)
            intact += 1
        elif kind == 2:  # bit flips
            b = bytearray(frame)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            pieces.append(bytes(b))
        elif kind == 3:  # truncated
            pieces.append(frame[: rng.randrange(1, len(frame))])
        elif kind == 4:  # a byte inserted or deleted
            b = bytearray(frame)
            i = rng.randrange(len(b))
            if rng.random() < 0.5:
                del b[i]
            else:
                b.insert(i, rng.randrange(256))
            pieces.append(bytes(b))
        else:  # length field corrupted
            b = bytearray(frame)
            b[5], b[6] = rng.randrange(256), rng.randrange(256)
            pieces.append(bytes(b))
    stream = b"".join(pieces)

    # feed in chunks of random sizes, unrelated to the piece boundaries
    dec = FrameDecoder()
    frames = []
    pos = 0
    while pos < len(stream):
        n = rng.randrange(64)
        frames += dec.feed(stream[pos : pos + n])
        pos += n

    search_from = 0
    for f in frames:
        raw = f.encode()
        assert independent_check(raw)
        at = stream.find(raw, search_from)
        assert at >= 0, "a decoded frame that is not in the input"
        search_from = at + len(raw)
    # resynchronisation: (almost) every intact frame is found despite the garbage around it
    assert len(frames) >= 0.99 * intact
    assert dec.stats.bad_frames > 0 and dec.stats.junk_bytes > 0
    assert dec.pending <= lpbus.OVERHEAD + lpbus.DEFAULT_MAX_DATA
