"""An agent's checkpoints written behind its steps (DESIGN §12, "The leg log").

Every leg end writes a checkpoint: the leg log synced, then the state encoded, written beside,
synced, renamed over the previous generation and the directory synced: about 12 ms of a disk's
syncs on this project's test machine, which an agent stepping a few thousand times a second
spent standing still. :class:`CheckpointWriter` takes the state (copied by
:meth:`fleet.agent.node.AgentNode.state` when it is handed over) and writes it on a thread of its
own, in the same order (the leg log first: every leg the checkpoint counts is on disk before
it). A newer state handed over while one is being written replaces any still waiting (only the
newest generation matters). :meth:`wait` returns once everything handed over is written (the
agent's last checkpoint, before its result file, is waited for); a failure is handed to
``failed`` (the previous generation stands, the next leg end tries again).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fleet.agent.leg_log import LegLog
from fleet.store.checkpoint import write_checkpoint


class CheckpointWriter:
    """Writes the states handed to :meth:`submit` to ``path``, one at a time, newest first."""

    def __init__(self, path: Path, leg_log: LegLog | None,
                 failed: Callable[[OSError], None]) -> None:
        self.path = path
        self.leg_log = leg_log
        self.failed = failed
        self._cv = threading.Condition()
        self._next: dict[str, Any] | None = None
        self._busy = False
        self._closed = False
        self._thread: threading.Thread | None = None

    def submit(self, state: dict[str, Any]) -> None:
        """Write ``state`` soon (it must not change afterwards: a copy)."""
        with self._cv:
            if self._closed:
                raise RuntimeError("the checkpoint writer is closed")
            self._next = state
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="checkpoints",
                                                daemon=True)
                self._thread.start()
            self._cv.notify_all()

    def wait(self) -> None:
        """Until every state handed over is written (or failed)."""
        with self._cv:
            while self._next is not None or self._busy:
                self._cv.wait()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._next is None and not self._closed:
                    self._cv.wait()
                if self._next is None:
                    return
                state, self._next, self._busy = self._next, None, True
            try:
                if self.leg_log is not None:
                    self.leg_log.sync()  # every leg the checkpoint counts is on disk first
                write_checkpoint(self.path, state)
            except OSError as exc:  # a full disk: the previous generation stays
                self.failed(exc)
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()

    def close(self) -> None:
        """Write what is waiting, then stop the thread."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            thread = self._thread
        if thread is not None:
            thread.join()
