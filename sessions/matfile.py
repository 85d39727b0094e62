"""A streaming writer for MATLAB 5.0 MAT-files: long n×1 double columns in constant memory.

``scipy.io.savemat`` needs every array in memory. Here the file layout is
computed up front from the row count n: the 128-byte header, small variables
(char rows, a cell of strings), then one miMATRIX element per column whose
8·n data bytes sit at a known offset. Blocks of rows are written into an
unlinked temporary file at those offsets (``os.pwrite``), and the finished
file is streamed out in 1 MiB pieces. Format: MathWorks, "MAT-File Format",
level 5 (little-endian, uncompressed elements).
"""

from __future__ import annotations

import os
import re
import struct
import tempfile
from datetime import datetime, timezone
from typing import Iterable, Iterator

import numpy as np

MI_INT8, MI_UINT16, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX = 1, 4, 5, 6, 9, 14
MX_CELL, MX_CHAR, MX_DOUBLE = 1, 4, 6
#: rows per column a MAT 5.0 element can hold (its byte count is a uint32)
MAX_ROWS = (2**32 - 256) // 8
_READ = 1 << 20


def _pad8(n: int) -> int:
    return (n + 7) // 8 * 8


def _tag(mtype: int, nbytes: int) -> bytes:
    return struct.pack("<II", mtype, nbytes)


def _sub(mtype: int, data: bytes) -> bytes:
    return _tag(mtype, len(data)) + data + b"\0" * (_pad8(len(data)) - len(data))


def _matrix_head(cls: int, dims: tuple[int, int], name: str, body_bytes: int) -> bytes:
    """miMATRIX tag, array flags, dimensions and name; ``body_bytes`` is what follows (padded)."""
    sub = (_sub(MI_UINT32, struct.pack("<II", cls, 0)) + _sub(MI_INT32, struct.pack("<ii", *dims))
           + _sub(MI_INT8, name.encode("ascii")))
    return _tag(MI_MATRIX, len(sub) + body_bytes) + sub


def header(text: str = "") -> bytes:
    """The 128-byte file header (descriptive text, version 0x0100, little-endian mark)."""
    stamp = datetime.now(timezone.utc).strftime("%a %b %d %H:%M:%S %Y")
    desc = (text or f"MATLAB 5.0 MAT-file, Platform: armlab, Created on: {stamp}").encode("ascii", "replace")
    return desc[:116].ljust(116) + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"


def char(name: str, text: str) -> bytes:
    """A 1×L char variable. MATLAB chars are UTF-16 code units; characters beyond the BMP become '?'."""
    units = np.array([ord(c) if ord(c) < 0x10000 else ord("?") for c in text], dtype="<u2")
    body = _sub(MI_UINT16, units.tobytes())
    return _matrix_head(MX_CHAR, (1, len(units)), name, len(body)) + body


def cellstr(name: str, items: list[str]) -> bytes:
    """A 1×N cell array of char rows."""
    cells = b"".join(char("", s) for s in items)
    return _matrix_head(MX_CELL, (1, len(items)), name, len(cells)) + cells


def variable_names(names: list[str], reserved: set[str] = frozenset()) -> list[str]:
    """MATLAB identifiers (letter first, ≤ 63 of [A-Za-z0-9_]) for ``names``, unique and not in ``reserved``."""
    taken = set(reserved)
    out = []
    for c in names:
        v = re.sub(r"\W", "_", c, flags=re.ASCII) or "x"
        if not v[0].isalpha():
            v = "x" + v
        v = base = v[:63]
        k = 1
        while v in taken:
            k += 1
            v = f"{base[:58]}_{k}"
        taken.add(v)
        out.append(v)
    return out


def stream_columns(variables: list[str], n: int, blocks: Iterable[np.ndarray], extras: bytes = b"",
                   text: str = "") -> Iterator[bytes]:
    """The file: header, ``extras`` (ready elements), then one n×1 double per variable.

    ``blocks`` are (rows, len(variables)) arrays in row order; rows beyond n
    are ignored, missing rows stay 0.
    """
    if n > MAX_ROWS:
        raise ValueError(f"{n} rows: a MAT 5.0 variable holds at most {MAX_ROWS}")
    head = header(text) + extras
    heads, offsets, pos = [], [], len(head)
    for v in variables:
        data_tag = _tag(MI_DOUBLE, 8 * n)
        h = _matrix_head(MX_DOUBLE, (n, 1), v, len(data_tag) + 8 * n) + data_tag
        heads.append((pos, h))
        offsets.append(pos + len(h))
        pos += len(h) + 8 * n
    fd, path = tempfile.mkstemp(prefix="armlab-", suffix=".mat")
    os.unlink(path)   # gone from the directory at once: nothing is left behind if the process dies
    try:
        os.ftruncate(fd, pos)
        os.pwrite(fd, head, 0)
        for p, h in heads:
            os.pwrite(fd, h, p)
        row = 0
        for b in blocks:
            b = b[:max(0, n - row)]
            for j, off in enumerate(offsets):
                os.pwrite(fd, np.ascontiguousarray(b[:, j], dtype="<f8").tobytes(), off + 8 * row)
            row += len(b)
        os.lseek(fd, 0, os.SEEK_SET)
        while piece := os.read(fd, _READ):
            yield piece
    finally:
        os.close(fd)
