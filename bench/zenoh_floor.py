"""The floor under the step path (BENCHMARKS "Step path"): a bare zenoh-python query round trip
between two processes on loopback, a 40-byte question and a 40-byte answer with no work on
either side, as our session builders configure them. Through a router process (a run's
topology: agent -> router -> central and back) and direct (the querier a client of the
answering process's own listening session: one hop less); and direct as pub/sub, as the direct
step link carries steps (DESIGN §8: the question put on one key, the answerer's subscriber puts
the answer through a declared publisher on another, received by the asker's subscriber), over
TCP and over a Unix socket (``unixsock-stream``). No dynafleet code runs between the two ends,
so no step of ours can be faster than this.

Run: ``.venv/bin/python -m bench.zenoh_floor [--samples 3000]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import queue
import tempfile
import time
from importlib.metadata import version
from typing import Any

import zenoh

from bench.machine import describe
from bench.step_rtt import summary
from fleet.wire.session import (
    client_config,
    free_port,
    router_config,
    tcp_endpoint,
)

KEY = "bench/floor"
REPLY_KEY = "bench/floor/reply"


def _router(endpoint: str, ready: Any, stop: Any) -> None:
    s = zenoh.open(router_config([endpoint]))
    ready.set()
    stop.wait()
    s.close()


def _answerer(endpoint: str, listen: bool, pubsub: bool, ready: Any, stop: Any) -> None:
    s = zenoh.open(router_config([endpoint]) if listen else client_config([endpoint]))
    if pubsub:
        pub = s.declare_publisher(REPLY_KEY)
        q = s.declare_subscriber(KEY, lambda sample: pub.put(b"a" * 40))
    else:
        q = s.declare_queryable(KEY, lambda query: query.reply(KEY, b"a" * 40))
    ready.set()
    stop.wait()
    q.undeclare()
    s.close()


def _measure(endpoint: str, samples: int, pubsub: bool) -> tuple[float, float]:
    s = zenoh.open(client_config([endpoint]))
    if pubsub:
        try:
            return _measure_pubsub(s, samples)
        finally:
            s.close()
    try:
        deadline = time.monotonic() + 30
        while not any(r.ok is not None for r in s.get(KEY, payload=b"q", timeout=1.0)):
            if time.monotonic() > deadline:
                raise SystemExit("zenoh_floor: the answering process never answered")
        times = []
        for _ in range(samples):
            t0 = time.perf_counter()
            answered = sum(r.ok is not None for r in s.get(KEY, payload=b"q" * 40, timeout=2.0))
            times.append(time.perf_counter() - t0)
            if answered != 1:  # a query nobody answered is no round trip
                raise SystemExit(f"zenoh_floor: a query got {answered} answers, not 1")
    finally:
        s.close()
    return _quantiles(times)


def _quantiles(times: list[float]) -> tuple[float, float]:
    """Median and p99 in µs, the first tenth dropped, as :func:`bench.step_rtt.summary`."""
    st = summary(times)
    return st["median_ms"] * 1e3, st["p99_ms"] * 1e3


def _measure_pubsub(s: Any, samples: int) -> tuple[float, float]:
    inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
    sub = s.declare_subscriber(REPLY_KEY, inbox.put)  # as the direct step link receives
    pub = s.declare_publisher(KEY)
    deadline = time.monotonic() + 30
    while True:  # until the answerer's subscriber is reached
        pub.put(b"q")
        try:
            inbox.get(timeout=0.5)
            break
        except queue.Empty:
            if time.monotonic() > deadline:
                raise SystemExit("zenoh_floor: the answering process never answered") from None
    times = []
    for _ in range(samples):
        t0 = time.perf_counter()
        pub.put(b"q" * 40)
        try:
            inbox.get(timeout=2.0)
        except queue.Empty:
            raise SystemExit("zenoh_floor: a question got no answer") from None
        times.append(time.perf_counter() - t0)
    sub.undeclare()
    return _quantiles(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.zenoh_floor",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=3000)
    a = ap.parse_args(argv)
    if a.samples < 10:
        ap.error(f"--samples must be at least 10, got {a.samples}")
    ctx = mp.get_context("spawn")
    print(f"machine: {describe()}; eclipse-zenoh {version('eclipse-zenoh')}; load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"| path | median | p99 |  ({a.samples} queries, first tenth dropped)")
    print("|---|---|---|")
    sock = f"unixsock-stream/{tempfile.gettempdir()}/zenoh_floor_{os.getpid()}.sock"
    ways = (("clients via a router (a run's topology)", True, False, "tcp"),
            ("direct (a client of the answerer's listening session)", False, False, "tcp"),
            ("direct, pub/sub (the direct step link's way)", False, True, "tcp"),
            ("direct over a Unix socket", False, False, sock),
            ("direct, pub/sub over a Unix socket", False, True, sock))
    for name, via_router, pubsub, proto in ways:
        stop = ctx.Event()
        procs = []
        endpoint = (tcp_endpoint(free_port()) if proto == "tcp" else
                    proto.replace(".sock", f"_{int(pubsub)}.sock"))  # one socket each
        if via_router:
            ready = ctx.Event()
            procs.append(ctx.Process(target=_router, args=(endpoint, ready, stop), daemon=True))
            procs[-1].start()
            ready.wait(30)
        ready = ctx.Event()
        procs.append(ctx.Process(target=_answerer,
                                 args=(endpoint, not via_router, pubsub, ready, stop),
                                 daemon=True))
        procs[-1].start()
        ready.wait(30)
        try:
            med, p99 = _measure(endpoint, a.samples, pubsub)
        finally:
            stop.set()
            for p in procs:
                p.join(10)
                if p.is_alive():
                    p.kill()
        print(f"| {name} | {med:.0f} us | {p99:.0f} us |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
