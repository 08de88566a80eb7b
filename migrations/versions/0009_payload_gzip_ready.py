"""trajectory.payload stored gzip-ready: each side a raw-deflate segment with its CRC-32 and length

``GET /api/me/next`` compressed each ~0.45 MB pair at level 9 at every request (Starlette's
gzip middleware), ~90 % of its time; the worker now stores each side so that the route sends it
in a gzip stream as it is (``server.gzip_parts``). No schema change: this revision marks the
format, so that code of revision 0008 (which reads ``zlib.compress`` of the JSON) does not start
on rows it cannot read.

Upgrade converts nothing: a payload in 0008's format is still served (inflated, and gzipped by
the middleware as before), and would take a recompression per side (~33 ms) to convert.
Downgrade rewrites each new payload as a zlib stream of the side's JSON without compressing it
again: a zlib header, the opening brace deflated, the stored segment, a final empty block and
the Adler-32 (one inflate per side, ~0.6 ms, for that checksum).

Revision ID: 0009
Revises: 0008
Create Date: 2027-01-17
"""
from __future__ import annotations

import struct
import zlib

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

# Kept here, not imported from server.gzip_parts: a migration must read what it was written for.
MAGIC = b"PNd1"
HEAD = struct.Struct("<4sII")

trajectory = sa.table("trajectory", sa.column("id", sa.Integer), sa.column("payload", sa.LargeBinary))


def upgrade() -> None:
    pass


def as_zlib(stored: bytes) -> bytes:
    """A 0009 payload (the side's JSON after its opening brace) as 0008's: a zlib stream of the JSON."""
    _, crc, size = HEAD.unpack_from(stored)
    seg = stored[HEAD.size:]
    body = zlib.decompressobj(-15).decompress(seg)
    if len(body) != size or zlib.crc32(body) != crc:
        raise ValueError("a stored payload does not match its length or CRC-32")
    brace = zlib.compressobj(6, zlib.DEFLATED, -15)
    final = zlib.compressobj(6, zlib.DEFLATED, -15)
    return (b"\x78\x9c" + brace.compress(b"{") + brace.flush(zlib.Z_FULL_FLUSH) + seg + final.flush()
            + struct.pack(">I", zlib.adler32(b"{" + body)))


def downgrade() -> None:
    conn = op.get_bind()
    # Ids first, then one payload at a time: a study's payloads are ~50 kB each.
    ids = conn.execute(sa.select(trajectory.c.id).where(trajectory.c.payload.is_not(None))).scalars().all()
    for tid in ids:
        stored = conn.execute(sa.select(trajectory.c.payload).where(trajectory.c.id == tid)).scalar_one()
        if stored.startswith(MAGIC):
            conn.execute(trajectory.update().where(trajectory.c.id == tid).values(payload=as_zlib(stored)))
