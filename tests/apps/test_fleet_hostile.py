"""Hostile input on every key, and a secured router (DESIGN §8).

Random bytes, truncated and oversized messages, wrong versions, out-of-grid cells, NaN/inf
values and valid-looking messages with another agent's id: no process crashes, no table changes,
rejection counters rise. A client without credentials is refused by a generated secure router
(tests/apps/test_fleet_secure.py holds the roles' tests).
"""

from __future__ import annotations

import json
import math
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from conftest import wait_until

from central import service
from central.node import CentralNode
from fleet.agent.main import AgentConfig
from fleet.agent.node import AgentNode
from fleet.apps import runner
from fleet.core.agents import make_agent
from fleet.core.dyna_ac import DynaAgent
from fleet.core.learner import PRESETS, agent_rng
from fleet.core.maze import load_maze
from fleet.wire import messages as m
from fleet.wire import view_messages as vm
from fleet.wire import world_messages as wm
from fleet.wire.session import (
    NetConfig,
    build_config,
    client_config,
    client_settings,
    free_port,
    router_config,
    tcp_endpoint,
)

REPO = Path(__file__).resolve().parents[2]
MAZE = REPO / "mazes" / "two_robot.maze"
pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]  # zenoh sessions and processes


def hostile_payloads(shape: tuple[int, int], victim: int, impostor: int,
                     rng: np.random.Generator) -> list[bytes]:
    """Bad messages of every kind, for a fleet of 2 on a grid of ``shape``."""
    rows, cols = shape
    good_value = m.encode(m.ValueMsg(impostor, 10**15, (1, 1), 1, 0.5))
    out = [bytes(rng.integers(0, 256, int(n), dtype=np.uint8)) for n in rng.integers(1, 200, 8)]
    out += [good_value[:n] for n in (1, 5, len(good_value) - 1)]
    out += [b"\x00" * (m.MAX_MESSAGE_BYTES + 10), b"", msgpack.packb([1, 2])]

    def raw(**f: Any) -> bytes:
        d: dict[str, Any] = {"v": 1, "t": "value", "s": impostor, "q": int(rng.integers(10**9)),
                             "cell": [1, 1], "action": 1, "value": 0.5}
        d.update(f)
        return msgpack.packb(d)

    out += [raw(v=0), raw(v=99), raw(cell=[rows, 0]), raw(cell=[0, cols]), raw(cell=[-1, 2]),
            raw(value=math.nan), raw(value=math.inf), raw(value=-math.inf), raw(action=7),
            raw(t="disc", kind=5), raw(t="disc", kind=0, cell=[rows + 3, 0]),
            raw(s=victim),  # the receiver's own id
            raw(s=37),  # an agent that is not in the fleet
            raw(t="step", cell=[0, 0], action=0), raw(t="hello", resume=True, cell=[0, 0]),
            raw(t="leave"), raw(t="progress")]
    return out


@pytest.fixture
def router() -> Iterator[str]:
    ep = tcp_endpoint(free_port())
    with zenoh.open(router_config([ep])):
        yield ep


def test_agent_tables_never_change_under_hostile_input(router: str) -> None:
    fleet = f"h{uuid.uuid4().hex[:8]}"
    maze = load_maze(MAZE)
    shape = maze.shape
    with zenoh.open(client_config([router])) as s_agent, \
            zenoh.open(client_config([router])) as s_bad:
        node = AgentNode(AgentConfig(agent_id=0, trials=1, net=NetConfig(fleet)), s_agent)
        learner = make_agent(0, shape, maze.starts[0], PRESETS["default"], agent_rng(0, 0, 0))
        assert isinstance(learner, DynaAgent)
        learner.w[...] = np.random.default_rng(1).normal(size=learner.w.shape)
        node.use_learner(learner, 2)

        def tables() -> dict[str, Any]:
            return {"E": learner.E.copy(), "w": learner.w.copy(), "model": learner.model.copy(),
                    "goal": learner.goal, "n_free": learner.n_free,
                    "merged": learner.leg.values_merged}

        before = tables()
        sent = 0
        rng = np.random.default_rng(2)
        payloads = hostile_payloads(shape, victim=0, impostor=1, rng=rng)
        valid = m.encode(m.ValueMsg(1, 5, (1, 1), 1, 0.5))
        valid_disc = m.encode(m.DiscoveryMsg(1, 6, (2, 2), 0))

        def probe() -> bool:  # until the router routes to the agent's fresh subscribers
            s_bad.put(m.key_value(fleet, 1), b"probe")
            s_bad.put(m.key_discovery(fleet, 1), b"probe")
            return len(node.inbox) >= 2
        wait_until(probe, 30, "the agent's subscriptions to reach the router")
        for key in m.all_keys(fleet, 0) + m.all_keys(fleet, 1):
            for p in payloads:
                s_bad.put(key, p, congestion_control=zenoh.CongestionControl.BLOCK)
                sent += "coop" in key
        # Valid-looking messages on a key of one agent that claim to be another.
        block = zenoh.CongestionControl.BLOCK  # never dropped in the sender's queue
        for key in (m.key_value(fleet, 0), m.key_discovery(fleet, 0)):
            s_bad.put(key, valid, congestion_control=block)
            s_bad.put(key, valid_disc, congestion_control=block)
            sent += 2
        s_bad.put(m.key_value(fleet, 37), valid, congestion_control=block)  # not in the fleet
        s_bad.put(m.key_value(fleet, 1), b"end", congestion_control=block)  # behind the rest
        sent += 2
        # Generous: the sender queues hundreds of messages, and CI's two cores may be busy.
        wait_until(lambda: any(item[2] == b"end" for item in list(node.inbox)), 60,
                   "the hostile messages to arrive")
        assert node.drain_inbox() == 0
        after = tables()
        for k, v in before.items():
            assert np.array_equal(v, after[k]), k
        counts = node.rejections.snapshot()
        assert node.rejections.total == node.counters["coop_received"] >= sent
        for reason in ("malformed", "too_large", "version", "off_grid", "non_finite",
                       "sender_mismatch", "unknown_sender", "wrong_type", "own_sender",
                       "out_of_range"):
            assert counts.get(reason, 0) > 0, (reason, counts)
        node.close()


def test_central_survives_hostile_queries(router: str) -> None:
    fleet = f"h{uuid.uuid4().hex[:8]}"
    maze = load_maze(MAZE)
    svc = service.StepService.grid(maze, 2, service.rank_for("default", 2))
    with zenoh.open(client_config([router])) as s_central, \
            zenoh.open(client_config([router])) as s_bad:
        node = CentralNode(s_central, fleet, svc, grace_s=1.0)
        svc.hello(m.Hello(0, 0))
        rng = np.random.default_rng(3)
        payloads = hostile_payloads(maze.shape, victim=0, impostor=1, rng=rng)
        payloads += [m.encode(m.StepRequest(0, 999, maze.starts[0], 1)),  # seq from nowhere
                     m.encode(m.StepRequest(0, 1, (3, 3), 1)),  # not where agent 0 stands
                     m.encode(m.StepRequest(1, 1, maze.starts[1], 1))]  # key 0, sender 1
        n = 0
        keys = m.all_keys(fleet, 0) + [m.key_step(fleet, 7), f"dynafleet/{fleet}/central/step/x"]
        for key in keys:
            for p in payloads:
                list(s_bad.get(key, payload=p, timeout=2.0))
                n += 1
        st = svc.status(node.rejections.snapshot(), set())
        assert st["counters"]["executed"] == 0
        assert st["agents"][0]["cell"] == list(maze.starts[0])
        assert st["agents"][1]["joined"] is False
        assert node.rejections.total > 0 and st["agents"][0]["refused"] >= 2
        node.close()


def _view(k: int, seq: int, shape: tuple[int, int], fill: float = 1.0, **raw: Any) -> bytes:
    rows, cols = shape
    model = np.ones(shape, np.uint8)
    model[0, 0] = 2
    v = vm.AgentView(k, seq, 0, 0, (1, 1), (-1, -1), model,
                     np.full((rows, cols, 4), fill, np.float32), np.full(shape, 0.5, np.float32))
    data = m.encode(v)
    if not raw:
        return data
    d = msgpack.unpackb(data, raw=False)
    d.update(raw)
    return msgpack.packb(d, use_bin_type=True)


def test_live_view_drops_hostile_views_and_camera_pictures(tmp_path: Path) -> None:
    """The view's keys (agents' tables, central's camera picture) under hostile input: every bad
    message is counted by reason and dropped, the tables shown never change."""
    from fleet.apps.view import LiveView, jpeg_from_rgb

    maze = load_maze(MAZE)
    shape = maze.shape
    cfg = runner.RunConfig(maze=MAZE, agents=2, trials=1, out=tmp_path / "out", progress=False,
                           fleet=f"h{uuid.uuid4().hex[:8]}")
    fleet = runner.Fleet(cfg)
    fleet.open()  # the runner's router session, no processes
    live = LiveView(fleet.session, cfg.fleet, "127.0.0.1:0", maze=maze, agents=2).start()
    fleet.stream_camera(live)
    src = live.source
    block = zenoh.CongestionControl.BLOCK
    try:
        with zenoh.open(client_config([fleet.endpoint])) as s_bad:
            good = _view(0, 100, shape, fill=1.0)

            def probe() -> bool:  # until the router routes to the view's subscribers
                s_bad.put(m.key_view(cfg.fleet, 0), good)
                return 0 in src.views
            wait_until(probe, 30, "the view's subscription to reach the router")
            before = src.views[0]
            rng = np.random.default_rng(7)
            bad = hostile_payloads(shape, victim=0, impostor=1, rng=rng)
            bad += [b"\x00" * (vm.MAX_VIEW_BYTES + 1),
                    _view(1, 200, shape, fill=-5.0),  # agent 1's view on agent 0's key
                    _view(0, 201, (shape[0] + 1, shape[1])),  # another grid
                    _view(0, 202, shape, cell=[shape[0], 0]),  # off the grid
                    _view(0, 203, shape, goal=[0, shape[1]]),
                    _view(0, 204, shape, model=b"\x07" * (shape[0] * shape[1])),
                    _view(0, 205, shape, w=np.full(shape[0] * shape[1] * 4, np.nan,
                                                   "<f2").tobytes()),
                    _view(0, 206, shape, E=np.full(shape[0] * shape[1], -np.inf,
                                                   "<f2").tobytes()),
                    _view(0, 207, shape, E=b"\x00\x3c" * 3),  # too few values
                    _view(0, 208, shape, rows=100, cols=100),
                    _view(0, 209, shape, s=37), _view(0, 210, shape, v=2),
                    _view(0, 211, shape, t="vcam"),
                    m.encode(vm.CameraPicture(1, 0.0, b"\xff\xd8\xff\xe0jpeg"))]  # wrong key
            for p in bad:
                s_bad.put(m.key_view(cfg.fleet, 0), p, congestion_control=block)
            s_bad.put(m.key_view(cfg.fleet, 37), _view(1, 300, shape), congestion_control=block)
            s_bad.put(m.key_view(cfg.fleet, 1), _view(1, 301, shape, fill=2.0),
                      congestion_control=block)  # behind the rest: a valid view of agent 1
            n_bad = len(bad) + 1
            wait_until(lambda: 1 in src.views, 60, "the hostile views to arrive")
            assert src.views[0].seq == before.seq == 100  # (the probe may arrive twice: stale)
            assert src.rejected == n_bad, (src.rejected, n_bad, src.rejections.snapshot())
            counts = src.rejections.snapshot()
            for reason in ("malformed", "too_large", "version", "off_grid", "non_finite",
                           "sender_mismatch", "unknown_sender", "wrong_type", "out_of_range",
                           "bad_field", "not_a_map"):
                assert counts.get(reason, 0) > 0, (reason, counts)
            doc = src.snapshot()
            assert np.array_equal(doc["agents"][0]["model"], before.model)
            assert float(doc["agents"][0]["w"].max()) == 1.0
            assert float(doc["agents"][1]["w"].max()) == 2.0
            # Central's camera picture: garbage counted by the runner, never shown.
            cam_bad = bad[:12] + [m.encode(vm.CameraPicture(1, 0.0, b"GIF89a...")),
                                  m.encode(vm.CameraPicture(2, float("nan"), b"\xff\xd8\xff")),
                                  m.encode(wm.Frame(1, 0.0, np.zeros((20, 20, 3), np.uint8))),
                                  good]
            for p in cam_bad:
                s_bad.put(m.key_view_camera(cfg.fleet), p, congestion_control=block)
            jpeg = jpeg_from_rgb(np.zeros((30, 40, 3), np.uint8))
            s_bad.put(m.key_view_camera(cfg.fleet), m.encode(vm.CameraPicture(3, 1.0, jpeg)),
                      congestion_control=block)
            wait_until(lambda: live.state.camera() is not None, 60, "the valid picture")
            assert live.state.camera() == jpeg and live.state.camera_seq == 1
            assert fleet.rejections.snapshot().get("camera_frame") == len(cam_bad)
    finally:
        live.close()
        fleet.close()


def test_fleet_finishes_while_flooded(tmp_path: Path) -> None:
    cfg = runner.RunConfig(maze=MAZE, agents=2, trials=2, out=tmp_path / "out", seed=8,
                           progress=False, fleet=f"h{uuid.uuid4().hex[:8]}")
    fleet = runner.Fleet(cfg)
    stop = threading.Event()
    try:
        fleet.start()

        def flood() -> None:
            with zenoh.open(client_config([fleet.endpoint])) as s:
                rng = np.random.default_rng(4)
                payloads = hostile_payloads(load_maze(MAZE).shape, 0, 1, rng)
                while not stop.is_set():
                    for k in (0, 1):
                        for key in m.all_keys(cfg.fleet, k):
                            for p in payloads[:: 3]:
                                if "central" in key:
                                    list(s.get(key, payload=p, timeout=0.5))
                                else:
                                    s.put(key, p)
                    stop.wait(0.05)

        t = threading.Thread(target=flood)
        t.start()
        codes = fleet.wait_agents(150)
        stop.set()
        t.join(10)
        assert codes == {0: 0, 1: 0}
        st = fleet.status()
        assert st is not None and st.counters["rejected"] > 0
        for k in (0, 1):
            res = fleet.read_result(k)
            assert res is not None and res["finished"]
            assert res["counters"]["rejected"] > 0
            assert st.agents[k]["executed"] == res["seq"]
    finally:
        stop.set()
        fleet.close()


def test_secure_router_refuses_a_client_without_credentials(tmp_path: Path) -> None:
    """The generated secure configuration (dynafleet secure-config): no credentials or a wrong
    password is refused; the monitor's puts are dropped, agent 0's reach central."""
    from fleet.apps.secure import generate

    ep = tcp_endpoint(free_port())
    files = generate(tmp_path / "s", 2, "sec", endpoint=ep)
    conf = build_config({"listen/endpoints": [ep], "mode": "router"}, files.router)

    def client(role: str | None, user: str | None = None, password: str | None = None) -> Any:
        s = client_settings([ep])
        s["connect/timeout_ms"] = 1500
        c = build_config(s, files.client(role) if role else None)
        if user is not None:
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        return zenoh.open(c)

    with zenoh.open(conf):
        with pytest.raises(zenoh.ZError):
            client(None)
        with pytest.raises(zenoh.ZError):
            client(None, "agent-0", "wrong-password")
        got: list[str] = []
        done = threading.Event()
        with client("agent-0") as agent, client("central") as central, \
                client("monitor") as monitor:
            def on(s: Any) -> None:
                got.append(bytes(s.payload.to_bytes()).decode())
                if "agent" in got:
                    done.set()
            sub = central.declare_subscriber("dynafleet/sec/progress/*", on)
            ok = False
            for _ in range(200):  # the subscription reaches the router: retry until it does
                monitor.put("dynafleet/sec/progress/0", b"monitor")  # access control drops it
                agent.put("dynafleet/sec/progress/0", b"agent")
                if done.wait(0.05):
                    ok = True
                    break
            assert ok
            sub.undeclare()
        assert "monitor" not in got


@pytest.mark.slow
def test_forged_step_replies_on_an_open_router_do_not_stall_the_fleet(tmp_path: Path) -> None:
    """For 3 s a client on the open router answers agent 0's step queries
    first, refusing them with a huge seq. The agent never adopts a refusal on its own word: it
    asks central again (hello), agrees with it and finishes; every step executed once."""
    import time

    # Steps through the router: the direct step link (DESIGN §8) never asks the router, so
    # the forger would never be asked either.
    cfg = runner.RunConfig(maze=MAZE, agents=2, trials=6, out=tmp_path / "out", seed=9,
                           progress=False, fleet=f"h{uuid.uuid4().hex[:8]}", step_link="router")
    fleet = runner.Fleet(cfg)
    try:
        fleet.start()
        wait_until(lambda: 0 in fleet.progress and fleet.progress[0].total_steps >= 10, 60,
                   "agent 0 to step")
        with zenoh.open(client_config([fleet.endpoint])) as s_bad:
            shape = load_maze(MAZE).shape
            forged = [0]

            def answer(q: Any) -> None:
                try:
                    req = m.decode(bytes(q.payload.to_bytes()), m.StepRequest, shape=shape)
                    q.reply(q.key_expr, m.encode(m.StepReply(
                        m.CENTRAL_ID, req.seq, 0, 2, (0, 0), False, 2, True, "stale", 10**12)))
                    forged[0] += 1
                except Exception:
                    pass
                finally:
                    q.drop()

            qa = s_bad.declare_queryable(m.key_step(cfg.fleet, 0), answer)
            t_end = time.monotonic() + 3.0
            wait_until(lambda: time.monotonic() > t_end, 10, "3 s of forgery")
            qa.undeclare()
        assert forged[0] > 0
        assert fleet.wait_agents(150) == {0: 0, 1: 0}
        st = fleet.status()
        assert st is not None
        for k in (0, 1):
            res = fleet.read_result(k)
            assert res is not None and res["finished"]
            assert st.agents[k]["executed"] == res["seq"] == st.agents[k]["last_seq"]
    finally:
        fleet.close()


@pytest.mark.slow
def test_damaged_journal_and_checkpoint_do_not_stop_the_fleet(tmp_path: Path) -> None:
    """With real processes: the whole fleet is killed, central's journal gets
    random bytes in the middle and a torn tail, agent 1's newest checkpoint is garbled. Central
    starts anyway (a warning), agent 1 falls back to its previous checkpoint (a warning), both
    agents finish, and the steps of the new lives are executed once."""
    import signal

    from fleet.store.journal import read_journal

    cfg = runner.RunConfig(maze=MAZE, agents=2, trials=30, out=tmp_path / "out", seed=5,
                           progress=False, checkpoint_every=10,
                           fleet=f"h{uuid.uuid4().hex[:8]}")
    fleet = runner.Fleet(cfg)
    out = cfg.out
    try:
        fleet.start()
        ckpt1 = fleet.checkpoint_path(1)
        wait_until(lambda: ckpt1.with_name(ckpt1.name + ".prev").exists()
                   and all(k in fleet.progress and fleet.progress[k].total_steps >= 40
                           for k in (0, 1)), 60, "two checkpoint generations of agent 1")
        for k in (0, 1):
            fleet.signal_agent(k, signal.SIGKILL)
        fleet.signal_central(signal.SIGKILL)
        fleet.wait_agents(10)
        assert fleet.central is not None
        fleet.central.wait(10)
        journal = out / "central.journal"
        lines = journal.read_bytes().split(b"\n")
        mid = len(lines) // 2
        journal.write_bytes(b"\n".join(lines[:mid] + [bytes(range(200, 232))] + lines[mid:])
                            + b'{"e":"step","a":0,"q')
        raw = bytearray(ckpt1.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        ckpt1.write_bytes(bytes(raw))
        fleet.start_central()
        for k in (0, 1):
            fleet.start_agent(k, resume=True)
        assert fleet.wait_agents(150) == {0: 0, 1: 0}
        st = fleet.status()
        assert st is not None
        assert st.counters["journal_corrupt"] >= 1 and st.counters["journal_torn_bytes"] > 0
        assert "warning: journal" in (out / "central.log").read_text()
        assert "falling back to the previous generation" in (out / "agent_1.log").read_text()
        for k in (0, 1):
            seqs = [e["q"] for e in read_journal(journal) if e["e"] == "step" and e["a"] == k]
            assert len(seqs) == len(set(seqs)), "a step executed twice"
            res = fleet.read_result(k)
            assert res is not None and res["finished"]
            assert st.agents[k]["last_seq"] == res["seq"]
    finally:
        fleet.close()


def test_a_world_that_cannot_step_says_why_and_exits_to_be_restarted(
        router: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A step query the world rejects is answered with the reason, at once; one it fails to
    carry out with the error, which central's client reports; after MAX_STEP_FAILURES of those
    in a row the world process exits with code 1 (its supervisor restarts it from its floor)
    and leaves the floor as last saved."""
    from central.physical.zenoh_world import WorldUnavailable, ZenohWorld
    from simworld import process
    from simworld.world import World

    fleet = f"w{uuid.uuid4().hex[:8]}"
    floor = tmp_path / "floor.json"
    cfg = process.WorldConfig(maze=MAZE, agents=2, image="96x72", state=floor,
                              net=NetConfig(fleet=fleet, connect=(router,)))
    stop = threading.Event()
    code: list[int] = []
    world = threading.Thread(target=lambda: code.append(process.main(cfg, stop, False)),
                             daemon=True)
    world.start()
    try:
        with zenoh.open(client_config([router])) as s:
            zw = ZenohWorld(s, fleet, wait_s=30.0, query_timeout_s=2.0, retries=2)
            assert zw.render().shape == (72, 96, 3)
            replies = list(s.get(m.key_world_step(fleet), payload=b"\x93garbage", timeout=2.0))
            said = [bytes(r.err.payload.to_bytes()).decode() for r in replies if r.err]
            assert len(said) == 1 and said[0].startswith("rejected: "), said
            saved = floor.read_bytes()

            def fail(self: World, dt_s: float) -> None:
                raise RuntimeError("physics server gone")

            monkeypatch.setattr(World, "step", fail)
            zw.step(0.1)
            with pytest.raises(WorldUnavailable, match="internal: RuntimeError.*server gone"):
                zw.sync()  # 2 tries: 2 failures, the world still serves
            assert world.is_alive()
            with pytest.raises(WorldUnavailable, match="server gone"):
                zw.sync()  # the third failure in a row: the world gives up
            world.join(timeout=30)
            assert code == [1]
            assert floor.read_bytes() == saved
    finally:
        stop.set()
        world.join(timeout=30)
