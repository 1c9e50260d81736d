"""``dynafleet stop [--release]``: raise or release the fleet's emergency stop (SPEC §7).

Sends an :class:`fleet.wire.messages.EStop` as a query on the fleet's stop key
(:func:`fleet.wire.messages.key_estop`). Central's physical executor engages (or releases) its
:class:`central.physical.estop_latch.EStopLatch` for the named source: every robot halts within one
control period and stays halted, and steps in flight are held until release. The latch holds
while any source holds it, so ``--source`` names who raised it. Exit code 0 when central
acknowledged, 1 when no central answered (the stop may not be in force!).
"""

from __future__ import annotations

import sys
from pathlib import Path

from fleet.wire import messages as m
from fleet.wire.queries import send_estop


def cli_main(argv: list[str]) -> int:
    import zenoh

    from fleet.options import Parser, UsageError
    from fleet.wire.session import build_config, check_endpoint, client_settings

    p = Parser(prog="dynafleet stop", description="Raise or release the emergency stop.")
    p.add_argument("--release", action="store_true", help="release instead of raising")
    p.add_argument("--fleet", default="dynafleet")
    p.add_argument("--router", action="append", default=None,
                   help="router endpoint (repeatable), default tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-config", default=None)
    p.add_argument("--source", default="operator", help="who holds the stop (1-64 chars)")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for central")
    a = p.parse_args(argv)
    try:
        m.check_fleet(a.fleet)
        connect = [check_endpoint(e) for e in (a.router or ["tcp/127.0.0.1:7447"])]
        if not 1 <= len(a.source) <= 64:
            raise ValueError("--source must be 1-64 characters")
        settings = client_settings(connect)
        settings["connect/timeout_ms"] = int(max(1.0, a.timeout) * 1000)  # never hang
        conf = build_config(settings, Path(a.zenoh_config) if a.zenoh_config else None)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    what = "released" if a.release else "raised"
    try:
        with zenoh.open(conf) as session:
            ok = send_estop(session, a.fleet, not a.release, a.source, a.timeout)
    except zenoh.ZError as exc:
        print(f"dynafleet stop: cannot reach the router: {exc}", file=sys.stderr)
        return 1
    if ok:
        print(f"dynafleet stop: emergency stop {what} on fleet {a.fleet!r}")
        return 0
    print(f"dynafleet stop: no central answered on fleet {a.fleet!r}; the stop is NOT "
          f"confirmed", file=sys.stderr)
    return 1
