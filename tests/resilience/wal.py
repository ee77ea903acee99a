"""What a SQLite write-ahead log holds that no COMMIT covers yet: a transaction being written.

The WAL file format (https://www.sqlite.org/fileformat2.html §4.1, "The WAL File Format"), all
integers big-endian: a 32-byte header (magic, version, page size at offset 8, checkpoint
sequence, salt-1 and salt-2 at offsets 16 and 20, checksums), then frames of a 24-byte header
(page number, "commit size" at offset 4 — the database size in pages for the last frame of a
transaction, 0 for every other frame —, salt-1 and salt-2 at offsets 8 and 12, checksums) and
one page. The frames of the current WAL generation are the leading run whose salts equal the
header's (a WAL restarted after a checkpoint overwrites from the start; older frames beyond keep
older salts). Frames of that run after its last commit frame belong to a transaction that has
not committed: a writer stopped there is caught mid-commit (or with a spilled cache mid-transaction).
"""

from __future__ import annotations

import struct
from pathlib import Path

__all__ = ["uncommitted_frames"]

_HEADER = 32
_FRAME_HEADER = 24
_MAGICS = (0x377F0682, 0x377F0683)


def uncommitted_frames(wal: Path) -> int:
    """Frames of the current generation after its last commit frame (module docstring); 0 when
    there is no WAL, an empty one, or one that is not a WAL."""
    try:
        data = wal.read_bytes()
    except FileNotFoundError:
        return 0
    if len(data) < _HEADER:
        return 0
    magic, _version, page_size, _ckpt, salt1, salt2 = struct.unpack_from(">6I", data, 0)
    if magic not in _MAGICS or page_size < 512:
        return 0
    frame = _FRAME_HEADER + page_size
    since_commit = 0
    offset = _HEADER
    while offset + _FRAME_HEADER <= len(data):
        _page, commit, s1, s2 = struct.unpack_from(">4I", data, offset)
        if (s1, s2) != (salt1, salt2):
            break
        since_commit = 0 if commit else since_commit + 1
        offset += frame
    return since_commit
