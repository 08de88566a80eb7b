"""Answers sent gzipped from pieces compressed ahead of time (issue 30, item 7).

A pair's two sides are ~0.45 MB of JSON. Compressing them at each ``GET /api/me/next``, as
Starlette's ``GZipMiddleware`` did (level 9), was ~90 % of the route's time and CPU the votes
wait for. The worker now stores each side as a *segment*: its bytes deflated on their own (raw
deflate, no header, no final block, ended by a full flush, so byte-aligned and referring to
nothing before it), with their CRC-32 and length. Deflate blocks simply follow one another, so
an answer is one gzip stream (RFC 1952) made of: a gzip header, the small per-request JSON
between the sides (deflated here, full-flushed too), the stored segments as they are, a final
empty block, and the trailer (the CRC-32 of the whole answer, combined from its parts' CRCs
without reading their bytes, and its length). Any gzip decoder reads it as one member.

A stored segment is ``MAGIC``, its CRC-32 and length (little-endian, 4 bytes each), then the
deflate bytes. ``MAGIC`` cannot begin a zlib stream (whose first byte's low four bits are 8),
so a payload stored in migration 0008's format (``zlib.compress`` of the JSON) is told apart.
"""
from __future__ import annotations

import struct
import zlib
from typing import NamedTuple, Sequence

MAGIC = b"PNd1"
#: Level 6 as the worker stored sides before (0008): 33 ms for a 10-robot 500-step side on this
#: project's machine, 2 % larger than level 9 (64 ms); the worker pays it, not the request.
LEVEL = 6
_HEAD = struct.Struct("<4sII")
#: RFC 1952 header: magic, deflate, no flags, no mtime, no extra flags, OS unknown.
GZIP_HEADER = b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\xff"


class Segment(NamedTuple):
    crc: int  #: CRC-32 of the uncompressed bytes
    size: int  #: their length
    deflate: bytes  #: raw deflate, full-flushed, no final block


def deflate_segment(data: bytes, level: int = LEVEL) -> bytes:
    """Raw deflate of ``data`` alone, ended by a full flush (no final block)."""
    c = zlib.compressobj(level, zlib.DEFLATED, -15)
    return c.compress(data) + c.flush(zlib.Z_FULL_FLUSH)


def stored_segment(data: bytes, level: int = LEVEL) -> bytes:
    """``data`` as a stored segment (see the module's docstring)."""
    return _HEAD.pack(MAGIC, zlib.crc32(data), len(data)) + deflate_segment(data, level)


def segment(stored: bytes | None) -> Segment | None:
    """The segment in ``stored``, or None where it is not one (None, or 0008's zlib format)."""
    if stored is None or not stored.startswith(MAGIC) or len(stored) < _HEAD.size:
        return None
    _, crc, size = _HEAD.unpack_from(stored)
    return Segment(crc, size, stored[_HEAD.size:])


def inflate(seg: Segment) -> bytes:
    out = zlib.decompressobj(-15).decompress(seg.deflate)
    if len(out) != seg.size or zlib.crc32(out) != seg.crc:
        raise ValueError("stored segment does not match its length or CRC-32")
    return out


# CRC-32 of a concatenation from its parts' CRCs (zlib's crc32_combine, which Python's zlib
# does not expose): polynomials over GF(2), reflected, as in zlib 1.2.12's crc32.c.
_POLY = 0xEDB88320


def _multmodp(a: int, b: int) -> int:
    """a(x) * b(x) modulo the CRC polynomial."""
    m, p = 1 << 31, 0
    while True:
        if a & m:
            p ^= b
            if (a & (m - 1)) == 0:
                return p
        m >>= 1
        b = (b >> 1) ^ _POLY if b & 1 else b >> 1


def _x2n_table() -> list[int]:
    p, table = 1 << 30, []  # x^1
    for _ in range(32):
        table.append(p)
        p = _multmodp(p, p)
    return table


_X2N = _x2n_table()


def _x2nmodp(n: int, k: int) -> int:
    """x^(n * 2^k) modulo the CRC polynomial."""
    p = 1 << 31  # x^0
    while n:
        if n & 1:
            p = _multmodp(_X2N[k & 31], p)
        n >>= 1
        k += 1
    return p


def crc32_combine(crc1: int, crc2: int, len2: int) -> int:
    """The CRC-32 of ``A + B`` from ``crc32(A)``, ``crc32(B)`` and ``len(B)``."""
    return _multmodp(_x2nmodp(len2, 3), crc1) ^ crc2


def gzip_join(parts: Sequence[bytes | Segment], level: int = LEVEL) -> bytes:
    """One gzip stream of the parts in order: bytes are deflated here, segments sent as stored."""
    c = zlib.compressobj(level, zlib.DEFLATED, -15)
    out, crc, size = [GZIP_HEADER], 0, 0
    for p in parts:
        if isinstance(p, Segment):
            out.append(p.deflate)
            crc, size = crc32_combine(crc, p.crc, p.size), size + p.size
        elif p:
            out.append(c.compress(p) + c.flush(zlib.Z_FULL_FLUSH))
            crc, size = zlib.crc32(p, crc), size + len(p)
    out.append(c.flush(zlib.Z_FINISH))  # the final (empty) block
    out.append(struct.pack("<II", crc, size & 0xFFFFFFFF))
    return b"".join(out)


def plain_join(parts: Sequence[bytes | Segment]) -> bytes:
    """The same answer uncompressed, for a client that does not take gzip."""
    return b"".join(inflate(p) if isinstance(p, Segment) else p for p in parts)


def accepts_gzip(accept_encoding: str | None) -> bool:
    """Whether an ``Accept-Encoding`` value takes gzip (RFC 9110 12.5.3: ``gzip`` or
    ``x-gzip``, else ``*``, with a q-value above 0)."""
    if not accept_encoding:
        return False
    q_of: dict[str, float] = {}
    for item in accept_encoding.split(","):
        name, _, params = item.partition(";")
        name, q = name.strip().lower(), 1.0
        for param in params.split(";"):
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value.strip())
                except ValueError:
                    q = 0.0
        if name:
            q_of[name] = q
    for name in ("gzip", "x-gzip"):
        if name in q_of:
            return q_of[name] > 0
    return q_of.get("*", 0.0) > 0
