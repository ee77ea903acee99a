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
The frames a ROLLBACK left look the same until the next transaction overwrites them (the telemetry
writer does not roll back unless a batch fails, which the server-kill test would see in its counters).
"""

from __future__ import annotations

import struct
from pathlib import Path

__all__ = ["WalTail"]

_HEADER = 32
_FRAME_HEADER = 24
_MAGICS = (0x377F0682, 0x377F0683)


class WalTail:
    """Reads one WAL file's frame headers incrementally: each :meth:`uncommitted` call scans only the
    frames after the last commit frame it found before (from the start again when the WAL restarted:
    new salts), so it stays cheap against a WAL of thousands of frames."""

    def __init__(self, wal: Path) -> None:
        self.wal = wal
        self._salts: tuple[int, int] | None = None
        self._after_commit = _HEADER
        """Offset of the first frame after the last commit frame found."""

    def uncommitted(self) -> int:
        """Frames of the current generation after its last commit frame (module docstring); 0 when
        there is no WAL, an empty one, or one that is not a WAL."""
        try:
            f = self.wal.open("rb")
        except FileNotFoundError:
            return 0
        with f:
            header = f.read(_HEADER)
            if len(header) < _HEADER:
                return 0
            magic, _version, page_size, _ckpt, salt1, salt2 = struct.unpack_from(">6I", header, 0)
            if magic not in _MAGICS or page_size < 512:
                return 0
            if self._salts != (salt1, salt2):
                self._salts, self._after_commit = (salt1, salt2), _HEADER
            frame = _FRAME_HEADER + page_size
            since_commit = 0
            offset = self._after_commit
            while True:
                f.seek(offset)
                head = f.read(_FRAME_HEADER)
                if len(head) < _FRAME_HEADER:
                    break
                _page, commit, s1, s2 = struct.unpack_from(">4I", head, 0)
                if (s1, s2) != (salt1, salt2):
                    break
                offset += frame
                if commit:
                    since_commit, self._after_commit = 0, offset
                else:
                    since_commit += 1
            return since_commit
