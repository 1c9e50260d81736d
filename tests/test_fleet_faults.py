"""Faults with real processes (DESIGN §8): step loss, kill -9 of an agent, central restarted.

Every wait is on an event (progress, status, process exit) with a timeout, never a fixed sleep.
"""

from __future__ import annotations

import json
import signal
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_until

from fleet import runner
from fleet.wire.checkpoint import read_checkpoint
from fleet.wire.journal import read_journal

REPO = Path(__file__).resolve().parent.parent
MAZE = REPO / "mazes" / "two_robot.maze"
pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]  # processes killed and restarted


@pytest.fixture
def make_fleet(tmp_path: Path) -> Iterator[Callable[..., runner.Fleet]]:
    made: list[runner.Fleet] = []

    def make(**kw: Any) -> runner.Fleet:
        cfg = runner.RunConfig(maze=MAZE, out=tmp_path / "out", progress=False,
                               fleet=f"t{uuid.uuid4().hex[:10]}", **kw)
        f = runner.Fleet(cfg)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()  # SIGTERM, then SIGKILL: no process outlives its test


def results(fleet: runner.Fleet) -> list[dict[str, Any]]:
    out = []
    for k in range(fleet.config.agents):
        r = fleet.read_result(k)
        assert r is not None, f"agent {k} wrote no result"
        out.append(r)
    return out


def answered(res: dict[str, Any]) -> int:
    return sum(leg["steps"] + leg["obstacle_hits"] + leg["deadlocks"] + leg["robot_blocks"]
               for leg in res["legs"])


def test_step_loss_every_step_executed_once(make_fleet: Callable[..., runner.Fleet]) -> None:
    fleet = make_fleet(agents=2, trials=2, seed=2, step_loss=0.3)
    fleet.start()
    codes = fleet.wait_agents(150)
    assert codes == {0: 0, 1: 0}
    st = fleet.status()
    assert st is not None
    res = results(fleet)
    lost_replies = 0
    for r in res:
        rec = st.agents[r["agent"]]
        c = r["counters"]
        assert c["step_requests_lost"] > 0 and c["step_replies_lost"] > 0
        assert rec["executed"] == r["seq"] == c["step_requests"] == answered(r)
        assert rec["replayed"] == c["step_replies_lost"]  # each retry after a lost reply
        lost_replies += c["step_replies_lost"]
    assert st.counters["replayed"] == lost_replies


def test_kill_agent_others_finish_resume_continues(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    fleet = make_fleet(agents=2, trials=4, seed=4, checkpoint_every=10, grace_s=0.5)
    fleet.start()
    ckpt = fleet.checkpoint_path(1)
    wait_until(lambda: ckpt.exists() and 1 in fleet.progress
               and fleet.progress[1].total_steps >= 40, 60, "agent 1 to checkpoint")
    fleet.signal_agent(1, signal.SIGKILL)
    fleet.wait_agents(10, agents=[1])

    def freed() -> bool:
        st = fleet.status(1.0)
        return st is not None and not st.agents[1]["on_floor"] and st.agents[1]["freed"] >= 1
    wait_until(freed, 20, "central to free the dead agent's cell")
    assert fleet.wait_agents(150, agents=[0]) == {0: 0}  # the other one finished alone
    saved = read_checkpoint(ckpt)
    before = saved["learner"]["completed"]
    fleet.start_agent(1, resume=True)
    assert fleet.wait_agents(150, agents=[1]) == {1: 0}
    res = fleet.read_result(1)
    assert res is not None and res["finished"] and len(res["legs"]) == 4
    assert res["counters"]["resumed_from_seq"] == saved["seq"]
    # The legs done before the checkpoint are the checkpoint's, unchanged.
    for old, new in zip(before, res["legs"], strict=False):
        assert old["steps"] == new["steps"] and old["planning_updates"] == new[
            "planning_updates"]
    st = fleet.status()
    assert st is not None and st.agents[1]["executed"] == res["seq"]


def test_central_restart_agents_pause_and_resume(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    fleet = make_fleet(agents=2, trials=2, seed=6)
    fleet.start()
    wait_until(lambda: all(k in fleet.progress and fleet.progress[k].total_steps >= 30
                           for k in (0, 1)), 60, "both agents to make progress")
    fleet.signal_central(signal.SIGKILL)
    assert fleet.central is not None
    fleet.central.wait(10)
    wait_until(lambda: all(fleet.progress[k].paused for k in (0, 1)), 20,
               "agents to pause without central")
    fleet.start_central()  # replays its journal
    assert fleet.wait_agents(150) == {0: 0, 1: 0}
    st = fleet.status()
    assert st is not None and st.counters["journal_replayed"] > 0
    for r in results(fleet):
        assert r["counters"]["paused"] > 0
        rec = st.agents[r["agent"]]
        assert rec["executed"] == r["seq"] == answered(r), (rec, r["seq"], answered(r))
    steps = [e for e in read_journal(fleet.config.out / "central.journal") if e["e"] == "step"]
    for k in (0, 1):
        seqs = [e["q"] for e in steps if e["a"] == k]
        assert seqs == list(range(1, len(seqs) + 1))  # none lost, none doubled


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(t) for t in text]
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_fleet_stops_when_the_runner_is_killed(tmp_path: Path) -> None:
    """``kill -9`` of ``dynafleet run``: central and the agents notice and stop on their own,
    and the agent leaves its checkpoint (learned data is not lost)."""
    import subprocess
    import sys

    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "run", "--maze", str(MAZE), "--agents", "1",
         "--trials", "400", "--out", str(out), "--fleet", f"t{uuid.uuid4().hex[:10]}",
         "--checkpoint-every", "20", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=str(REPO))
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # progress lines: wait until the agent has stepped
            rec = json.loads(line) if line.startswith(b"{") else {}
            if rec.get("event") == "progress" and rec.get("steps", 0) > 50:
                steps = int(rec["steps"])
                break
        else:
            raise AssertionError("the fleet never made progress")
        kids = _children(proc.pid)
        assert len(kids) == 2, kids  # central and one agent
        proc.kill()
        proc.wait(10)
        wait_until(lambda: not any(_alive(k) for k in kids), 30.0, "the children to stop")
    finally:
        if proc.poll() is None:
            proc.kill()
    for name in ("agent_0.log", "central.log"):
        assert "is gone: stopping" in (out / name).read_text(), name
    # The agent stopped as on SIGTERM: a checkpoint at least as new as the last progress seen.
    assert read_checkpoint(out / "agent_0.ckpt")["seq"] >= steps


def test_central_restarted_without_its_journal_agents_converge(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    """Issue 11, stall 1: central comes back knowing nothing (its journal gone). The agents are
    refused as unknown, say hello again with their last seq and cell, central checks and takes
    the claims, and the fleet finishes; the new central executes every step once."""
    fleet = make_fleet(agents=2, trials=8, seed=6)
    fleet.start()
    wait_until(lambda: all(k in fleet.progress and fleet.progress[k].total_steps >= 30
                           for k in (0, 1)), 60, "both agents to make progress")
    fleet.signal_central(signal.SIGKILL)
    assert fleet.central is not None
    fleet.central.wait(10)
    running = [k for k in (0, 1) if not fleet.progress[k].finished]
    assert running
    (fleet.config.out / "central.journal").unlink()
    fleet.start_central()
    assert fleet.wait_agents(150) == {0: 0, 1: 0}
    st = fleet.status()
    assert st is not None and st.counters["journal_replayed"] == 0
    assert st.counters.get("claims_accepted", 0) == len(running)
    for r in results(fleet):
        if r["agent"] not in running:
            continue
        rec = st.agents[r["agent"]]
        assert rec["last_seq"] == r["seq"] and r["counters"]["resyncs"] >= 1
        assert rec["executed"] < r["seq"]  # the old central's steps are not in this record
    assert "is not on record: its claim" in (fleet.config.out / "central.log").read_text()
