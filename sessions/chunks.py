"""Chunk codec: a block of ticks ↔ the bytes stored in one ``session_chunks`` row.

A chunk is a block X of n ticks × C channels, float64 (shape (n, C)). It is
stored column by column (X.T, so each channel's n values are contiguous) as
little-endian IEEE doubles, optionally byte-shuffled and zlib-compressed:

``raw``
    ``X.T.astype("<f8").tobytes()``: 8·n·C bytes.
``zlib``
    the same bytes regrouped by byte significance (all first bytes of every
    value, then all second bytes, …, as blosc's shuffle does) and deflated
    (zlib stream, level 1, run-length strategy). Slowly varying channels (t,
    cycle, setpoints, exponents and signs) then compress well; on simulated
    arm telemetry this stores ~80 % of the raw size at ~550k ticks/s per core,
    1.7x faster than zlib's default strategy for 3 % less saving.

Every chunk carries the CRC-32 of the raw bytes, so a torn or corrupt row is
detected on read (:class:`CorruptChunk`) instead of being returned as numbers.
The module is pure (no I/O) so the store, the importer and tests share it.
"""

from __future__ import annotations

import zlib

import numpy as np

CODECS = ("raw", "zlib")
DEFAULT_CODEC = "raw"


class CorruptChunk(ValueError):
    """A stored chunk does not decode to the shape and checksum it was written with."""


def encode(block: np.ndarray, codec: str = DEFAULT_CODEC) -> tuple[bytes, int]:
    """Encode a (n, C) block.

    Returns
    -------
    data : the stored bytes
    crc : CRC-32 of the raw column-major bytes (before shuffling/compression)
    """
    if codec not in CODECS:
        raise ValueError(f"codec {codec!r}: must be one of {', '.join(CODECS)}")
    cols = np.ascontiguousarray(np.asarray(block, dtype="<f8").T)
    raw = cols.tobytes()
    crc = zlib.crc32(raw)
    if codec == "raw":
        return raw, crc
    shuffled = cols.reshape(-1).view(np.uint8).reshape(-1, 8).T.tobytes()
    z = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_RLE)
    return z.compress(shuffled) + z.flush(), crc


def decode(data: bytes, n: int, ncols: int, codec: str, crc: int | None = None) -> np.ndarray:
    """Decode stored bytes back to a (n, C) float64 block (a fresh array, Fortran order).

    Raises
    ------
    CorruptChunk
        When the bytes do not decompress, have the wrong length or fail the CRC.
    """
    expected = 8 * n * ncols
    if codec == "raw":
        raw = np.frombuffer(bytes(data), np.uint8).copy()
    elif codec == "zlib":
        try:
            shuffled = zlib.decompress(data)
        except zlib.error as exc:
            raise CorruptChunk(f"does not decompress: {exc}") from None
        if len(shuffled) != expected:
            raise CorruptChunk(f"{len(shuffled)} bytes after decompression, expected {expected} "
                               f"({n} samples x {ncols} channels)")
        raw = np.ascontiguousarray(np.frombuffer(shuffled, np.uint8).reshape(8, -1).T).reshape(-1)
    else:
        raise CorruptChunk(f"unknown codec {codec!r}")
    if raw.nbytes != expected:
        raise CorruptChunk(f"{raw.nbytes} bytes, expected {expected} ({n} samples x {ncols} channels)")
    if crc is not None and zlib.crc32(raw) != crc:
        raise CorruptChunk("checksum mismatch")
    # a transposed view (Fortran order) of a private buffer: column slices stay contiguous
    return raw.view("<f8").reshape(ncols, n).T
