"""The checkpoint writer (DESIGN §12): an agent's checkpoints written behind its steps, the leg
log synced first, the newest state handed over the one written, a failure reported."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from fleet.agent.ckpt_writer import CheckpointWriter
from fleet.agent.leg_log import LegLog, read_legs
from fleet.store.checkpoint import read_checkpoint


def _state(seq: int) -> dict[str, Any]:
    return {"agent_id": 0, "seq": seq, "learner": {}, "counters": {}, "rejections": {},
            "trials": 1, "time": 0.0}


def test_states_are_written_behind_and_waited_for(tmp_path: Path) -> None:
    log = LegLog(tmp_path / "a.legs.jsonl")
    log.append([{"leg": 0, "steps": 3}])
    failures: list[OSError] = []
    w = CheckpointWriter(tmp_path / "a.ckpt", log, failures.append)
    try:
        for seq in range(1, 6):
            w.submit(_state(seq))
        w.wait()
        assert read_checkpoint(tmp_path / "a.ckpt")["seq"] == 5  # the newest one stands
        assert read_legs(log.path) == [{"leg": 0, "steps": 3}]
        w.submit(_state(6))
    finally:
        w.close()  # writes what is waiting
        log.close()
    assert read_checkpoint(tmp_path / "a.ckpt")["seq"] == 6 and not failures


def test_a_failed_write_is_reported_and_the_writer_goes_on(tmp_path: Path) -> None:
    failed = threading.Event()
    w = CheckpointWriter(tmp_path / "missing" / "dir" / "a.ckpt", None,
                         lambda exc: failed.set())
    try:
        w.submit(_state(1))
        w.wait()
        assert failed.is_set()
        w.path = tmp_path / "a.ckpt"
        w.submit(_state(2))
        w.wait()
        assert read_checkpoint(w.path)["seq"] == 2
    finally:
        w.close()
