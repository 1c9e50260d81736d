"""Zenoh config builders and the seeded loss-injection link (DESIGN §8)."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import zenoh

from fleet.wire.session import (
    LossSpec,
    LossyLink,
    build_config,
    check_endpoint,
    client_config,
    client_settings,
    free_port,
    loss_rng,
    router_config,
    router_settings,
    tcp_endpoint,
)


def test_router_and_client_settings() -> None:
    r = router_settings(["tcp/127.0.0.1:7450"])
    assert r["mode"] == "router" and r["listen/endpoints"] == ["tcp/127.0.0.1:7450"]
    c = client_settings(["tcp/127.0.0.1:7450"])
    assert c["mode"] == "client" and c["connect/timeout_ms"] == -1
    for s in (r, c):
        assert s["scouting/multicast/enabled"] is False
        assert s["scouting/gossip/enabled"] is False


def test_build_config_and_file_merge(tmp_path: Path) -> None:
    conf = build_config(client_settings(["tcp/127.0.0.1:7451"]))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7451"]
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.1:7447"] },\n'
                 '  transport: { auth: { usrpwd: { user: "u", password: "p" } } } }')
    conf = build_config(client_settings(["tcp/127.0.0.1:7451"]), f)
    # The command line's mode and endpoint win; the file keeps its credentials.
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7451"]
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "u"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False


def test_bad_config_inputs(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        build_config({}, tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ValueError, match="not valid"):
        build_config({}, bad)
    for e in ("127.0.0.1:7447", "tcp/127.0.0.1", "foo/x:1", "unixsock-stream/rel.sock",
              "unixsock-stream//tmp/a b.sock"):
        with pytest.raises(ValueError, match="endpoint"):
            check_endpoint(e)
    assert check_endpoint("unixsock-stream//tmp/s.sock") == "unixsock-stream//tmp/s.sock"


def test_free_port_is_bindable() -> None:
    assert 0 < free_port() < 65536


def test_loss_spec_rejects_bad_values() -> None:
    for kwargs in ({"loss": 1.5}, {"duplicate": -0.1}, {"delay_s": -1.0}):
        with pytest.raises(ValueError):
            LossSpec(**kwargs)


@pytest.mark.parametrize("loss", [0.0, 0.3, 1.0])
def test_lossy_link_is_seeded_and_counts(loss: float) -> None:
    def run() -> tuple[list[bytes], dict[str, int]]:
        got: list[bytes] = []
        link = LossyLink(got.append, LossSpec(loss=loss), loss_rng(5, 0, 1, 2))
        for i in range(2000):
            link.send(i.to_bytes(2, "big"))
        return got, link.counters()

    got, counters = run()
    got2, _ = run()
    assert got == got2  # same seed, same drops
    assert counters["sent"] == 2000 and counters["lost"] + len(got) == 2000
    assert abs(counters["lost"] / 2000 - loss) < 0.05


def test_lossy_link_duplicates_and_delays() -> None:
    got: list[bytes] = []
    done = threading.Event()

    def put(b: bytes) -> None:
        got.append(b)
        if len(got) >= 20:
            done.set()

    link = LossyLink(put, LossSpec(delay_s=0.01, duplicate=1.0), np.random.default_rng(0))
    for i in range(10):
        link.send(bytes([i]))
    assert done.wait(5.0)
    link.close()
    assert sorted(got) == sorted([bytes([i]) for i in range(10)] * 2)
    assert link.counters()["duplicated"] == 10 and link.counters()["delayed"] == 20


def test_stop_signal_handler_never_blocks_on_the_event_lock() -> None:
    """SIGTERM arriving while the main thread is inside ``stop.wait()`` (which holds the event's
    internal lock): the handler must return at once and the event be set right after. Setting
    the event in the handler itself deadlocked central about one stop in twenty."""
    import faulthandler
    import signal
    import threading

    from fleet.wire.session import stop_on_signals

    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        stop = stop_on_signals(install=True)
        handler = signal.getsignal(signal.SIGTERM)
        assert callable(handler)
        returned = threading.Event()

        def deliver() -> None:
            with stop._cond:  # type: ignore[attr-defined]  # held as inside stop.wait()
                handler(signal.SIGTERM, None)
                returned.set()

        threading.Thread(target=deliver, daemon=True).start()
        assert returned.wait(5.0), "the signal handler blocked on the event's lock"
        assert stop.wait(5.0)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        faulthandler.unregister(signal.SIGUSR1)


def _shmem_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssShmem:"):
            return int(line.split()[1])
    return 0


def test_sessions_map_no_shared_memory() -> None:
    """A router and a client made by our builders carry messages above zenoh's shared-memory
    threshold without mapping any shared memory (zenoh's default maps a 16 MiB pool per session,
    which a router kept for every session that ever connected: DESIGN §8)."""
    endpoint = tcp_endpoint(free_port())
    got = threading.Event()
    router = zenoh.open(router_config([endpoint]))
    try:
        sub = router.declare_subscriber("probe/shm", lambda sample: got.set())
        client = zenoh.open(client_config([endpoint]))
        try:
            before = _shmem_kib()
            for _ in range(20):
                client.put("probe/shm", b"x" * 20_000)
            assert got.wait(10)
            assert _shmem_kib() - before < 1024
        finally:
            client.close()
        sub.undeclare()
    finally:
        router.close()
