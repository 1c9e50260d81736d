"""Central's exactly-once journal: one JSON line per executed step, join, leave and freed cell.

The format (DESIGN §11), one object per line, short keys:

- ``{"e": "step", "a": K, "q": SEQ, "o": OUTCOME, "c": [ROW, COL], "g": IS_GOAL, "r": REASON,
  "y": MUST_YIELD}``: agent K's step SEQ was executed with this answer;
- ``{"e": "join", "a": K, "c": [ROW, COL], "q": LAST_SEQ, "s": [ROW, COL]}``: K is on the floor
  on that cell (``s``: its start, as central knows it);
- ``{"e": "leave", "a": K}``: K finished and left the floor;
- ``{"e": "free", "a": K}``: K's process was gone; its cell was freed.

Each record reaches the operating system before the answer leaves central (it survives a
``kill -9`` of central; not a power cut). A restarted central replays the journal and continues
where it was. A record that cannot be read (a torn last line of a crash) is skipped.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


def read_journal(path: Path) -> Iterator[dict[str, Any]]:
    """The records of ``path`` in order; lines that are not a JSON object are skipped."""
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue  # a torn last line of a crash: that step was never answered
        if isinstance(e, dict):
            yield e


class Journal:
    """Appends records to one journal file (``None``: no journal, nothing is kept)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._file: IO[str] | None = None

    def replay(self) -> Iterator[dict[str, Any]]:
        """The records already in the file (none when it does not exist yet)."""
        if self.path is not None and self.path.exists():
            yield from read_journal(self.path)

    def open(self) -> None:
        if self.path is not None and self._file is None:
            self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115

    def append(self, entry: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(entry, separators=(",", ":")) + "\n")
            self._file.flush()  # in the OS before the answer leaves: survives kill -9

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
