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

from fleet.apps import runner
from fleet.store.checkpoint import read_checkpoint
from fleet.store.journal import read_journal

REPO = Path(__file__).resolve().parents[2]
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


def kill_central(fleet: runner.Fleet, agents: tuple[int, ...] = (0, 1)) -> None:
    """SIGKILL central once ``agents`` have made progress; back once they have paused."""
    wait_until(lambda: all(k in fleet.progress and fleet.progress[k].total_steps >= 30
                           for k in agents), 60, "the agents to make progress")
    fleet.signal_central(signal.SIGKILL)
    assert fleet.central is not None
    fleet.central.wait(10)
    wait_until(lambda: all(fleet.progress[k].paused for k in agents), 20,
               "agents to pause without central")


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
    fleet = make_fleet(agents=2, trials=8, seed=4, checkpoint_every=10, grace_s=0.5)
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
    assert res is not None and res["finished"] and len(res["legs"]) == 8
    assert res["counters"]["resumed_from_seq"] == saved["seq"]
    # The legs done before the checkpoint are the checkpoint's, unchanged.
    for old, new in zip(before, res["legs"], strict=False):
        assert old["steps"] == new["steps"] and old["planning_updates"] == new[
            "planning_updates"]
    st = fleet.status()
    assert st is not None and st.agents[1]["executed"] == res["seq"]


def test_central_restart_agents_pause_and_resume(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    fleet = make_fleet(agents=2, trials=10, seed=6)  # long enough to outlive the restart
    fleet.start()
    kill_central(fleet)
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
        [sys.executable, "-m", "fleet.apps.cli", "run", "--maze", str(MAZE), "--agents", "1",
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
    """Central comes back knowing nothing (its journal gone). The agents are
    refused as unknown, say hello again with their last seq and cell, central checks the claims
    and takes them, and the fleet finishes; the new central executes every step once.

    One claim may be refused: with the direct step link each agent's replies have a connection
    of their own, so the kill can lose agent A's last reply (A claims the cell it left) and
    deliver B's later one (B moved into that cell): the first claim of that cell wins, the other
    agent takes central's record (its start), and the fleet still converges (DESIGN §8)."""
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
    accepted = st.counters.get("claims_accepted", 0)
    assert accepted >= 1
    assert accepted + st.counters.get("claims_refused", 0) == len(running)
    for r in results(fleet):
        if r["agent"] not in running:
            continue
        rec = st.agents[r["agent"]]
        assert rec["last_seq"] == r["seq"] and r["counters"]["resyncs"] >= 1
        assert rec["executed"] <= r["seq"]  # the old central's steps are not in this record
    assert "is not on record: its claim" in (fleet.config.out / "central.log").read_text()


def _child(pid: int, command: str) -> int | None:
    """The pid of the runner's child running ``dynafleet COMMAND`` (None when there is none)."""
    for kid in _children(pid):
        try:
            args = Path(f"/proc/{kid}/cmdline").read_bytes().split(b"\0")
        except FileNotFoundError:
            continue
        cli = b"fleet.apps.cli"
        if cli in args and args[args.index(cli) + 1] == command.encode():
            if _alive(kid):
                return kid
    return None


def _runner(tmp_path: Path, *args: str) -> Any:
    """``dynafleet run --json`` started in ``tmp_path`` with relative --maze and --out."""
    import shutil
    import subprocess
    import sys

    shutil.copy(MAZE, tmp_path / "my.maze")
    env = dict(__import__("os").environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "fleet.apps.cli", "run", "--maze", "my.maze", "--out", "o", "--json",
         "--fleet", f"t{uuid.uuid4().hex[:10]}", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=str(tmp_path), env=env)


def _progress(proc: Any, pred: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
    assert proc.stdout is not None
    for line in proc.stdout:
        rec = json.loads(line) if line.startswith(b"{") else {}
        if rec.get("event") == "progress" and pred(rec):
            return rec
    raise AssertionError("the run ended before the expected progress")


def test_runner_restarts_dead_children_from_another_directory(tmp_path: Path) -> None:
    """Run from another directory with relative paths; kill -9 central,
    then an agent: the runner sees each within 2 s, restarts central from its journal and the
    agent from its checkpoint, says so, and the run finishes, every step executed once."""
    proc = _runner(tmp_path, "--agents", "2", "--trials", "20", "--seed", "3",
                   "--checkpoint-every", "20")
    try:
        _progress(proc, lambda r: r["steps"] > 40)
        central = _child(proc.pid, "central")
        assert central is not None
        __import__("os").kill(central, signal.SIGKILL)
        wait_until(lambda: (c := _child(proc.pid, "central")) is not None and c != central, 10,
                   "the runner to restart central")
        _progress(proc, lambda r: r["steps"] > 120)
        agent = _child(proc.pid, "agent")
        assert agent is not None
        __import__("os").kill(agent, signal.SIGKILL)
        assert proc.wait(150) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.stderr is not None
    err = proc.stderr.read().decode()
    lines = err.strip().splitlines()
    assert len(lines) == 2, err
    assert lines[0].startswith("dynafleet run: central ended (signal 9)"), err
    assert "restarting it" in lines[0] and "restarting it" in lines[1], err
    assert lines[1].startswith("dynafleet run: agent ") and "(signal 9)" in lines[1], err
    out = tmp_path / "o"
    summary = json.loads((out / "summary.json").read_text())
    assert [r["process"] for r in summary["restarts"]][0] == "central"
    assert len(summary["restarts"]) == 2 and summary["stopped_because"] is None
    st = json.loads((out / "central.json").read_text())
    for k in (0, 1):
        res = json.loads((out / f"agent_{k}.json").read_text())
        assert res["finished"] and st["agents"][str(k)]["last_seq"] == res["seq"]
    assert not (REPO / "o").exists()  # nothing written into the checkout


def test_runner_gives_up_beyond_its_restart_limit(tmp_path: Path) -> None:
    proc = _runner(tmp_path, "--agents", "1", "--trials", "400", "--max-restarts", "0")
    try:
        _progress(proc, lambda r: r["steps"] > 20)
        central = _child(proc.pid, "central")
        assert central is not None
        __import__("os").kill(central, signal.SIGKILL)
        rc = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 1
    assert proc.stderr is not None
    err = proc.stderr.read().decode().strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dynafleet run: stopped: central ended"), err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert "giving up" in summary["stopped_because"]


def test_a_child_that_cannot_start_is_reported_at_once(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    import time

    fleet = make_fleet(agents=1, trials=1)
    fleet.supervising = True
    fleet.central_args = lambda: ["central", "--grace", "-1"]  # type: ignore[method-assign]
    t0 = time.monotonic()
    fleet.start()
    fleet.wait_agents(60)
    assert time.monotonic() - t0 < 20
    assert fleet.failure is not None and fleet.failure.startswith("central ended (exit 2)")
    assert "needs --maze" in fleet.failure and "not restarted" in fleet.failure


def test_an_agent_waiting_for_its_restart_keeps_the_run_going(tmp_path: Path) -> None:
    """The last agent still running is killed while the others have finished: the supervisor
    does not call the run over during the restart delay; it restarts the agent and waits for it.
    (The processes are plain interpreters here: what is under test is the supervisor's rule.)"""
    import subprocess
    import sys

    class Quick(runner.Fleet):
        def start_agent(self, k: int, resume: bool = False) -> None:
            self.agents[k] = subprocess.Popen([sys.executable, "-c", "pass"])

    cfg = runner.RunConfig(maze=MAZE, out=tmp_path / "out", progress=False,
                           fleet=f"t{uuid.uuid4().hex[:10]}", agents=2, trials=1)
    fleet = Quick(cfg)
    fleet.supervising = True
    try:
        fleet.agents[0] = subprocess.Popen([sys.executable, "-c", "pass"])
        fleet.agents[0].wait(30)
        killed = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        killed.kill()
        killed.wait(30)
        fleet.agents[1] = killed
        assert fleet.wait_agents(30) == {0: 0, 1: 0}
        assert [r["process"] for r in fleet.restarts] == ["agent 1"]
        assert fleet.agents[1] is not killed
    finally:
        for p in fleet.agents.values():
            if p.poll() is None:
                p.kill()


@pytest.mark.parametrize("code, given_up", [(75, False), (1, True)])
def test_central_whose_journal_failed_is_restarted_beyond_the_budget(
        tmp_path: Path, code: int, given_up: bool) -> None:
    """Central exiting with EXIT_JOURNAL_FAILED (its disk is full) is restarted for as long as
    it takes, never given up on; a central that crashes (exit 1) as often is given up on."""
    import subprocess
    import sys

    class Failing(runner.Fleet):
        def start_central(self) -> None:
            self.central = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({code})"])

    cfg = runner.RunConfig(maze=MAZE, out=tmp_path / "out", progress=False,
                           fleet=f"t{uuid.uuid4().hex[:10]}", agents=1, trials=1,
                           max_restarts=2)
    fleet = Failing(cfg)
    fleet.supervising = True
    fleet.agents[0] = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        fleet.start_central()
        wait_until(lambda: fleet.supervise() is not None or len(fleet.restarts) > 3, 60,
                   "more restarts than the budget, or giving up")
        assert (fleet.failure is not None) == given_up, fleet.failure
        if not given_up:
            assert all(r["ended"] == "exit 75" for r in fleet.restarts)
    finally:
        for p in [*fleet.agents.values(), fleet.central]:
            if p is not None and p.poll() is None:
                p.kill()
