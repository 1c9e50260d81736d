"""The step round trip agent -> router -> central -> router -> agent, as one agent sees it:
``hello``, then ``samples`` real steps that central answers at once (UP from the top row is off
the grid: an obstacle, the robot stays put). Used by :mod:`bench.bench_fleet` on loopback and,
as a script (``python step_rtt.py --router ... --fleet ...``, printing one JSON line), inside a
container by :mod:`bench.bench_containers`; it needs only the installed project.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet.agent.step_link import StepLink
from fleet.wire import messages as m
from fleet.wire.session import client_config


def measure(session: Any, fleet: str, samples: int, agent: int = 0) -> list[float]:
    """Seconds of each step round trip (hello first, retried until central answers)."""
    hello = m.encode(m.Hello(agent, 0))
    assign = None
    deadline = time.monotonic() + 60
    while assign is None:
        for r in session.get(m.key_hello(fleet, agent), payload=hello, timeout=2.0):
            if r.ok is not None:
                assign = m.decode(bytes(r.ok.payload.to_bytes()), m.Assign)
        if assign is None and time.monotonic() > deadline:
            raise RuntimeError("central did not answer hello in 60 s")
    assert isinstance(assign, m.Assign)
    querier = session.declare_querier(m.key_step(fleet, agent), timeout=2.0)
    times = []
    try:
        for seq in range(assign.last_seq + 1, assign.last_seq + samples + 1):
            req = m.encode(m.StepRequest(agent, seq, assign.cell, 2))
            t0 = time.perf_counter()
            ok = False
            for r in querier.get(payload=req):
                if r.ok is not None:
                    reply = m.decode(bytes(r.ok.payload.to_bytes()), m.StepReply,
                                     shape=(assign.rows, assign.cols))
                    ok = isinstance(reply, m.StepReply) and reply.status == "ok"
            times.append(time.perf_counter() - t0)
            if not ok:
                raise RuntimeError(f"step {seq} got no answer")
    finally:
        querier.undeclare()
    return times


def measure_link(link: StepLink, fleet: str, samples: int, agent: int = 0) -> list[float]:
    """Seconds of each step round trip as an agent's :class:`StepLink` makes it (DESIGN §8 "The
    direct step link": pub/sub on the direct session, awaited awake for the link's spin), once
    its direct session is up: the steps before it went through the router are left out."""
    hello = m.encode(m.Hello(agent, 0))
    assign = None
    for r in link.get(m.key_hello(fleet, agent), hello, 10.0):
        if r.ok is not None:
            assign = m.decode(bytes(r.ok.payload.to_bytes()), m.Assign)
    if not isinstance(assign, m.Assign):
        raise RuntimeError("central did not answer hello")
    key, seq, times = m.key_step(fleet, agent), assign.last_seq, []
    deadline = time.monotonic() + 60
    while len(times) < samples:
        seq += 1
        direct = link.counters["step_direct_pub"]
        req = m.encode(m.StepRequest(agent, seq, assign.cell, 2))
        t0 = time.perf_counter()
        reply = None
        for r in link.get(key, req, 2.0):
            if r.ok is not None:
                reply = m.decode(bytes(r.ok.payload.to_bytes()), m.StepReply,
                                 shape=(assign.rows, assign.cols))
                break
        dt = time.perf_counter() - t0
        if not (isinstance(reply, m.StepReply) and reply.seq == seq):
            raise RuntimeError(f"step {seq} got no answer")
        if link.counters["step_direct_pub"] > direct:
            times.append(dt)
        elif time.monotonic() > deadline:
            raise RuntimeError("the direct step link never came up")
    return times


def summary(times: list[float]) -> dict[str, float]:
    t = np.asarray(times[len(times) // 10:]) * 1e3  # the first tenth warms up
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
            "mean_ms": float(t.mean()), "n": int(t.size)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--router", required=True)
    p.add_argument("--fleet", required=True)
    p.add_argument("--samples", type=int, default=3000)
    p.add_argument("--zenoh-config", type=Path, default=None)
    a = p.parse_args(argv)
    with zenoh.open(client_config([a.router], a.zenoh_config)) as session:
        times = measure(session, a.fleet, a.samples)
    print(json.dumps(summary(times)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
