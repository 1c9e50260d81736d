"""The direct step link (DESIGN §8): central answers the agents' steps on a listening session of
its own, the agents use it while it is up and their router otherwise; real processes over real
zenoh sessions on loopback, and a central killed with SIGKILL.
"""

from __future__ import annotations

import os
import random
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from conftest import wait_until
from test_fleet_faults import kill_central, results

from central.config import CentralConfig
from fleet.agent.config import AgentConfig
from fleet.agent.step_client import ZenohStepClient
from fleet.agent.step_link import StepLink
from fleet.apps import runner
from fleet.apps.collect import collect
from fleet.apps.run_config import SPIN_US, RunConfig
from fleet.store.journal import read_journal
from fleet.wire import messages as m
from fleet.wire.session import (
    LossSpec,
    LossyLink,
    NetConfig,
    client_config,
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
        requests = r["counters"]["step_requests"]
        if link == "direct":
            assert fleet.step_endpoint is not None
            # The direct session opens in the background: the first steps may use the router.
            assert r["counters"]["step_direct"] > requests // 2 > 0
            assert r["counters"]["step_direct_pub"] > requests // 2  # the steps as pub/sub
        else:
            assert fleet.step_endpoint is None and r["counters"]["step_direct"] == 0
            assert r["counters"]["step_direct_pub"] == 0
        _exactly_once(fleet)
        collect(fleet.config.out)
        legs[link] = (r["legs"], (fleet.config.out / "legs.csv").read_bytes())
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
        assert r["counters"]["step_direct_pub"] > before[r["agent"]] + 10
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


@fleet_test
def test_garbage_on_the_direct_links_step_keys_is_counted_and_dropped(
        make_fleet: Callable[..., runner.Fleet]) -> None:
    """Anyone who reaches central's listening session may put anything on the step request
    keys: central counts it by reason and drops it; the run finishes, every step once."""
    fleet = make_fleet(agents=2, trials=6, seed=4, step_link="direct")
    fleet.start()
    wait_until(lambda: all(k in fleet.progress and fleet.progress[k].total_steps >= 10
                           for k in (0, 1)), 60, "the agents to make progress")
    assert fleet.step_endpoint is not None
    f = fleet.config.fleet
    impostor = m.encode(m.StepRequest(1, 5, (0, 0), 0))  # agent 1's request on agent 0's key
    bad = [(m.key_step_request(f, 0), p) for p in (b"", b"\xff" * 50, b"\x93\x01", impostor)]
    bad += [(m.key_step_request(f, 7), impostor),  # not in the fleet
            (f"dynafleet/{f}/central/step_request/x", impostor)]
    with zenoh.open(client_config([fleet.step_endpoint])) as s:
        def rejected() -> int:
            st = fleet.status()
            return 0 if st is None else int(st.counters["rejected"])
        # Resent until central has counted them all (its subscriber may be reached late).
        wait_until(lambda: [s.put(k, p) for k, p in bad] and rejected() >= len(bad), 60,
                   "central to count the garbage")
    assert fleet.wait_agents(150) == {0: 0, 1: 0}
    st = fleet.status()
    assert st is not None
    for reason in ("malformed", "sender_mismatch", "unknown_sender"):
        assert st.counters.get(f"rejected_{reason}", 0) >= 1, (reason, st.counters)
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


# -- steps as pub/sub on the direct session ----------------------------------------------------

F = "tpubsub"


def _answer(data: bytes) -> bytes:
    req = m.decode(data, m.StepRequest)
    assert isinstance(req, m.StepRequest)
    return m.encode(m.StepReply(m.CENTRAL_ID, req.seq, req.sender, 1, req.cell, False, 0, False))


class _Central:
    """Central's two faces as this test needs them: the step query on a main session, and on a
    listening direct session the step as pub/sub (answered while ``answering`` is set)."""

    def __init__(self) -> None:
        self.main_ep, self.direct_ep = tcp_endpoint(free_port()), tcp_endpoint(free_port())
        self.main = zenoh.open(router_config([self.main_ep]))
        self.direct = zenoh.open(router_config([self.direct_ep]))
        self.answering = threading.Event()
        self.answering.set()
        self.via_main = 0
        pub = self.direct.declare_publisher(m.key_step_reply(F, 0))

        def on_request(sample: Any) -> None:
            if self.answering.is_set():
                pub.put(_answer(bytes(sample.payload.to_bytes())))

        def on_query(query: Any) -> None:
            self.via_main += 1
            query.reply(query.key_expr, _answer(bytes(query.payload.to_bytes())))
        self.decls = [pub, self.direct.declare_subscriber(m.key_step_request(F, 0), on_request),
                      self.main.declare_queryable(m.key_step(F, 0), on_query)]

    def close(self) -> None:
        for d in self.decls:
            d.undeclare()
        self.direct.close()
        self.main.close()


@pytest.fixture
def central() -> Iterator[_Central]:
    c = _Central()
    yield c
    c.close()


def _client(central: _Central, counters: dict[str, int], rejections: m.Rejections,
            stop: threading.Event, spin_us: int = 0) -> tuple[StepLink, ZenohStepClient]:
    link = StepLink(central.main, NetConfig(connect=(central.main_ep,)), (central.direct_ep,),
                    stop, counters, spin_us,
                    pubsub=(m.key_step(F, 0), m.key_step_request(F, 0), m.key_step_reply(F, 0)))
    client = ZenohStepClient(
        link, F, 0, timeout_s=0.5, backoff_min_s=0.01, backoff_max_s=0.05,
        link=LossyLink(lambda b: None, LossSpec(), np.random.default_rng(0)),
        backoff_rng=random.Random(0), stop=stop, position=lambda: (1, 1), counters=counters,
        rejections=rejections, central_alive=lambda: True)
    client.shape = (4, 4)
    for name in ("step_requests", "step_retries", "step_requests_lost", "step_replies_lost",
                 "step_timeouts", "step_refusals", "paused"):
        counters[name] = 0
    link.start()
    return link, client


def _step(client: ZenohStepClient, seq: int) -> int:
    client.submit(0, 1, seq)
    (r,) = client.advance(0.0)
    return r.seq


@pytest.mark.parametrize("spin_us", [0, 500_000])
def test_steps_go_as_pub_sub_once_direct_and_forged_replies_are_unmatched(
        central: _Central, spin_us: int) -> None:
    counters: dict[str, int] = {}
    rejections, stop = m.Rejections(), threading.Event()
    link, client = _client(central, counters, rejections, stop, spin_us)
    try:
        seq = 1
        while not link.direct_up or counters["step_direct_pub"] == 0:  # the session opens
            assert _step(client, seq) == seq and seq < 2000, "the direct session never opened"
            seq += 1
        pub_before, main_before = counters["step_direct_pub"], central.via_main
        assert _step(client, seq) == seq and counters["step_direct_pub"] == pub_before + 1
        # Forged or late replies on the agent's reply key: an older seq, another sender,
        # another agent, garbage. Each is handed to the client beside the step's own reply and
        # counted, the step answered all the same.
        with zenoh.open(client_config([central.direct_ep])) as forger:
            forged = [m.encode(m.StepReply(m.CENTRAL_ID, seq, 0, 1, (1, 1), False, 0, False)),
                      m.encode(m.StepReply(1, 10**6, 0, 1, (1, 1), False, 0, False)),
                      m.encode(m.StepReply(m.CENTRAL_ID, 10**6, 1, 1, (1, 1), False, 0, False)),
                      b"\xff\x00"]

            def forge_and_step() -> bool:
                nonlocal seq
                for p in forged:
                    forger.put(m.key_step_reply(F, 0), p)
                seq += 1
                assert _step(client, seq) == seq
                snap = rejections.snapshot()
                return snap.get("unmatched_reply", 0) >= 3 and sum(snap.values()) >= 4
            wait_until(forge_and_step, 30, "the forged replies to be counted")
        assert counters["step_timeouts"] == 0 and central.via_main == main_before
    finally:
        stop.set()
        link.close()


def test_an_unanswered_pub_sub_step_falls_back_to_the_router(central: _Central) -> None:
    counters: dict[str, int] = {}
    rejections, stop = m.Rejections(), threading.Event()
    link, client = _client(central, counters, rejections, stop)
    try:
        wait_until(lambda: link.direct_up or _step(client, 1) < 0, 20, "the direct session")
        seq = 1 + counters["step_requests"]
        assert _step(client, seq) == seq and counters["step_direct_pub"] >= 1
        central.answering.clear()  # central's direct side goes quiet
        via_main, fallbacks = central.via_main, counters["step_direct_fallbacks"]
        assert _step(client, seq + 1) == seq + 1  # retried through the router, same seq
        assert counters["step_direct_fallbacks"] == fallbacks + 1
        assert central.via_main == via_main + 1 and counters["step_timeouts"] == 1
    finally:
        stop.set()
        link.close()
