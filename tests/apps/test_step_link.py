"""The direct step link (DESIGN §8): central answers the agents' steps on a listening session of
its own, the agents use it while it is up and their router otherwise; real processes over real
zenoh sessions on loopback, and a central killed with SIGKILL.
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from conftest import wait_until
from test_fleet_faults import kill_central, results

from central.config import CentralConfig
from fleet.agent.config import AgentConfig
from fleet.agent.step_link import StepLink
from fleet.apps import runner
from fleet.apps.run_config import SPIN_US, RunConfig
from fleet.store.journal import read_journal
from fleet.wire.session import (
    NetConfig,
    free_port,
    open_step_listener,
    router_config,
    tcp_endpoint,
)

REPO = Path(__file__).resolve().parents[2]
MAZE = REPO / "mazes" / "two_robot.maze"
pytestmark = pytest.mark.timeout(240)
#: The tests with a whole fleet of processes.
fleet_test = pytest.mark.slow


@pytest.fixture
def make_fleet(tmp_path: Path) -> Iterator[Callable[..., runner.Fleet]]:
    """Fleets on two_robot.maze, each in its own directory; all closed after the test."""
    made: list[runner.Fleet] = []

    def make(**kw: Any) -> runner.Fleet:
        made.append(runner.Fleet(runner.RunConfig(
            maze=MAZE, out=tmp_path / f"out{len(made)}", progress=False,
            fleet=f"t{uuid.uuid4().hex[:10]}", **kw)))
        return made[-1]

    yield make
    for f in made:
        f.close()


def _exactly_once(fleet: runner.Fleet) -> None:
    st = fleet.status()
    assert st is not None
    steps = [e for e in read_journal(fleet.config.out / "central.journal") if e["e"] == "step"]
    for r in results(fleet):
        assert st.agents[r["agent"]]["executed"] == r["seq"]
        seqs = [e["q"] for e in steps if e["a"] == r["agent"]]
        assert seqs == list(range(1, len(seqs) + 1))  # none lost, none doubled


@fleet_test
def test_one_agent_learns_the_same_over_either_link(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    """The link is transport only: one agent's legs are the same whichever way its steps go,
    and with ``direct`` they went the direct way."""
    legs = {}
    for link in ("direct", "router"):
        fleet = make_fleet(agents=1, trials=6, seed=4, step_link=link)
        fleet.start()
        assert fleet.wait_agents(120) == {0: 0}
        (r,) = results(fleet)
        legs[link] = r["legs"]
        requests = r["counters"]["step_requests"]
        if link == "direct":
            assert fleet.step_endpoint is not None
            # The direct session opens in the background: the first steps may use the router.
            assert r["counters"]["step_direct"] > requests // 2 > 0
        else:
            assert fleet.step_endpoint is None and r["counters"]["step_direct"] == 0
        _exactly_once(fleet)
    assert legs["direct"] == legs["router"]


@fleet_test
def test_steps_come_back_to_the_direct_link_after_central_restarts(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    """Central killed mid-run: the agents' steps pause, go through the router meanwhile, and
    once central listens again (same port) go direct again; every step exactly once."""
    fleet = make_fleet(agents=2, trials=20, seed=6, step_link="direct")  # outlives the restart
    fleet.start()
    kill_central(fleet)
    before = {k: fleet.progress[k].counters["step_direct"] for k in (0, 1)}
    fleet.start_central()  # replays its journal, listens on the same port again
    assert fleet.wait_agents(150) == {0: 0, 1: 0}
    for r in results(fleet):
        assert r["counters"]["step_direct"] > before[r["agent"]] + 10, (before, r["counters"])
        assert r["counters"]["step_direct_reopened"] >= 1
    _exactly_once(fleet)


@fleet_test
def test_steps_go_through_the_router_when_central_comes_back_without_its_listener(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    """Central restarted without --step-listen: the direct session finds nobody, the steps
    go through the router, the run finishes, every step exactly once."""
    fleet = make_fleet(agents=1, trials=12, seed=6, step_link="direct")
    fleet.start()
    kill_central(fleet, (0,))
    fleet.step_endpoint = None  # the next central does not listen
    fleet.start_central()
    assert fleet.wait_agents(150) == {0: 0}
    (r,) = results(fleet)
    assert r["counters"]["step_direct"] > 0
    assert r["counters"]["step_requests"] > r["counters"]["step_direct"] - 3  # hello, leave
    _exactly_once(fleet)


# -- the link itself, on real sessions in this process ---------------------------------------

def _answerer(endpoint: str, answer: bytes) -> tuple[Any, Any]:
    s = zenoh.open(router_config([endpoint]))
    q = s.declare_queryable("t/k", lambda query: query.reply("t/k", answer))
    return s, q


def test_link_without_direct_endpoint_asks_on_the_main_session() -> None:
    endpoint = tcp_endpoint(free_port())
    main, q = _answerer(endpoint, b"main")
    try:
        counters: dict[str, int] = {}
        link = StepLink(main, NetConfig(connect=(endpoint,)), (), threading.Event(), counters)
        link.start()
        got = [bytes(r.ok.payload.to_bytes()) for r in link.get("t/k", b"q", 1.0) if r.ok]
        assert got == [b"main"] and counters["step_direct"] == 0 and not link.direct_up
        link.close()
    finally:
        q.undeclare()
        main.close()


@pytest.mark.parametrize("spin_us", [0, 500_000])  # a spin that outlasts any reply here
def test_link_uses_the_direct_session_once_connected(spin_us: int) -> None:
    main_ep, direct_ep = tcp_endpoint(free_port()), tcp_endpoint(free_port())
    main, q1 = _answerer(main_ep, b"main")
    direct, q2 = _answerer(direct_ep, b"direct")
    stop = threading.Event()
    counters: dict[str, int] = {}
    link = StepLink(main, NetConfig(connect=(main_ep,)), (direct_ep,), stop, counters, spin_us)
    try:
        link.start()

        def ask() -> list[bytes]:
            return [bytes(r.ok.payload.to_bytes()) for r in link.get("t/k", b"q", 1.0) if r.ok]
        wait_until(lambda: ask() == [b"direct"], 20, "the direct session to answer")
        assert counters["step_direct"] >= 1
        if spin_us:
            assert counters["step_spin_answers"] >= 1
        q2.undeclare()
        direct.close()  # central gone: the next query falls back, then the main session
        wait_until(lambda: ask() == [b"main"], 20, "the main session to answer")
        assert counters["step_direct_fallbacks"] + int(not link.direct_up) >= 1
    finally:
        stop.set()
        link.close()
        q1.undeclare()
        main.close()


def test_link_spin_ends_with_the_query_when_nobody_answers() -> None:
    endpoint = tcp_endpoint(free_port())
    main = zenoh.open(router_config([endpoint]))
    try:
        counters: dict[str, int] = {}
        link = StepLink(main, NetConfig(connect=(endpoint,)), (), threading.Event(), counters,
                        spin_us=500_000)
        t0 = time.monotonic()
        assert list(link.get("t/nobody", b"q", 5.0)) == []
        assert time.monotonic() - t0 < 4.0  # no queryable: the query ends, the spin with it
        assert counters["step_spin_answers"] == 0
    finally:
        main.close()


def test_a_taken_port_is_said_and_central_goes_on_without_the_link(
        capfd: pytest.CaptureFixture[str]) -> None:
    endpoint = tcp_endpoint(free_port())
    first = open_step_listener(endpoint)
    assert first is not None
    try:
        assert open_step_listener(endpoint) is None
        assert f"cannot listen on {endpoint} for steps" in capfd.readouterr().err
    finally:
        first.close()


@pytest.mark.parametrize("make", [
    lambda: AgentConfig(agent_id=0, trials=1, step_connect=("nowhere",)),
    lambda: AgentConfig(agent_id=0, trials=1, step_spin_us=-1),
    lambda: CentralConfig(maze=MAZE, step_listen="tcp/127.0.0.1:99999"),
    lambda: RunConfig(maze=MAZE, agents=1, trials=1, out=Path("o"), step_link="carrier"),
    lambda: RunConfig(maze=MAZE, agents=1, trials=1, out=Path("o"), step_spin_us=10**7),
])
def test_bad_step_link_settings_are_refused(make: Callable[[], Any]) -> None:
    with pytest.raises(ValueError):
        make()


def test_spin_by_default_only_with_a_core_to_spare() -> None:
    cores = os.cpu_count() or 1
    one = RunConfig(maze=MAZE, agents=1, trials=1, out=Path("o"))
    many = RunConfig(maze=MAZE, agents=cores, trials=1, out=Path("o"))
    assert many.spin_us() == 0
    assert one.spin_us() == (SPIN_US if cores > 1 else 0)
    assert RunConfig(maze=MAZE, agents=cores, trials=1, out=Path("o"),
                     step_spin_us=5).spin_us() == 5
