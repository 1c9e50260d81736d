"""Zenoh configuration builders and per-channel loss injection (DESIGN §1, §8, §10).

* :func:`router_config` — an embedded router (a Python session in ``mode: router``) listening on
  ``tcp/127.0.0.1:PORT``; :func:`client_config` — a client that waits for its router
  (``connect.timeout_ms = -1``). Both switch multicast scouting and gossip off so test runs on
  one host never find each other, and both merge a user's ``--zenoh-config FILE`` (JSON5, for
  credentials, TLS or access control): the file wins for every key it sets, except the mode and
  endpoints given explicitly on the command line.
* :class:`LossyLink` — drops each message with a seeded probability, and optionally delays or
  duplicates it, counting what it did; one per channel (``step``, ``discovery``, ``value``).
"""

from __future__ import annotations

import faulthandler
import heapq
import json
import os
import re
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet.wire.messages import check_fleet

LOCALHOST = "127.0.0.1"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOCALHOST, 0))
        return int(s.getsockname()[1])


def tcp_endpoint(port: int, host: str = LOCALHOST) -> str:
    if not 0 < port < 65536:
        raise ValueError(f"port must be in 1..65535, got {port}")
    return f"tcp/{host}:{port}"


_HOST = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9.\-_]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.%a-z]+\]")


_PATH = re.compile(r"/[A-Za-z0-9._\-/]{1,200}")


def check_endpoint(endpoint: str) -> str:
    """``proto/host:port``, or ``unixsock-stream/`` and an absolute path (a Unix socket on this
    machine), or ValueError naming the value."""
    proto, _, rest = endpoint.partition("/")
    if proto == "unixsock-stream":
        if not rest.startswith("/") or not _PATH.fullmatch(rest):
            raise ValueError(f"endpoint {endpoint!r}: a Unix socket needs an absolute path of "
                             f"letters, digits and ._-/")
        return endpoint
    host, _, port = rest.rpartition(":")
    if proto not in ("tcp", "udp", "tls", "quic", "ws") or not host or not port.isdigit():
        raise ValueError(f"endpoint must look like tcp/HOST:PORT, got {endpoint!r}")
    if not _HOST.fullmatch(host):  # a name, an IPv4 or a [bracketed] IPv6 address only
        raise ValueError(f"endpoint {endpoint!r}: {host!r} is not a host name or an address")
    if not 0 < int(port) < 65536:
        raise ValueError(f"endpoint {endpoint!r}: port must be in 1..65535")
    return endpoint


#: zenoh's port for a fleet's router, and the router a process on this machine connects to by
#: default.
ROUTER_PORT = 7447
LOCAL_ROUTER = f"tcp/127.0.0.1:{ROUTER_PORT}"


@dataclass(frozen=True)
class NetConfig:
    """How a process reaches its fleet: the fleet's name and the routers to connect to."""

    fleet: str = "dynafleet"
    """Fleet name: every key is under dynafleet/<fleet>/ (1-64 of letters, digits, _ and -)."""
    connect: tuple[str, ...] = (LOCAL_ROUTER,)
    """Router endpoint to connect to (repeatable)."""
    zenoh_config: Path | None = None
    """A zenoh JSON5 file merged under the defaults (credentials, TLS, access control)."""
    lease_ms: int = 2000
    """Transport lease, ms: a hung peer is declared gone after about this long."""
    router_wait_s: float = 60.0
    """How long a process waits for its router before it gives up, seconds (a router started
    later, in another container, is waited for this long)."""

    def __post_init__(self) -> None:
        check_fleet(self.fleet)
        if not self.connect:
            raise ValueError("at least one router endpoint is needed")
        for e in self.connect:
            check_endpoint(e)
        if not 100 <= self.lease_ms <= 600_000:
            raise ValueError(f"lease_ms must be in 100..600000, got {self.lease_ms}")
        if not 0.1 <= self.router_wait_s <= 86400.0:
            raise ValueError(f"router_wait_s must be in [0.1, 86400] s, got {self.router_wait_s}")

    def open(self, who: str, stop: threading.Event | None = None) -> Any:
        """This fleet's client session (:func:`open_session`)."""
        return open_session(self.client(), who, self.connect, self.router_wait_s, stop)

    def client(self) -> Any:
        """The ``zenoh.Config`` of a client of this fleet."""
        return client_config(list(self.connect), self.zenoh_config, self.lease_ms)


def _base(lease_ms: int | None) -> dict[str, Any]:
    if lease_ms is None:
        lease_ms = NetConfig.lease_ms
    return {
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": lease_ms,
        # No shared memory: the fleet's messages are small, and zenoh's default gives every
        # session a 16 MiB pool that the router maps and keeps (about 19 MiB of the router's RSS
        # per session ever connected: it grew with every restarted child, DESIGN §8).
        "transport/shared_memory/enabled": False,
    }


def router_settings(listen: list[str], lease_ms: int | None = None,
                    connect: list[str] | None = None) -> dict[str, Any]:
    """Flat ``path -> value`` settings of an embedded router (lease: :class:`NetConfig`'s);
    ``connect``: other routers to link to (one per site, DESIGN §15)."""
    s = {"mode": "router", "listen/endpoints": [check_endpoint(e) for e in listen],
         "connect/endpoints": [check_endpoint(e) for e in connect or []]}
    s.update(_base(lease_ms))
    return s


def client_settings(connect: list[str], lease_ms: int | None = None) -> dict[str, Any]:
    """Flat ``path -> value`` settings of a client that waits until its router answers."""
    s = {"mode": "client", "connect/endpoints": [check_endpoint(e) for e in connect],
         "connect/timeout_ms": -1}
    s.update(_base(lease_ms))
    return s


_EXPLICIT = ("mode", "listen/endpoints", "connect/endpoints")


def build_config(settings: dict[str, Any], config_file: str | Path | None = None,
                 explicit: tuple[str, ...] = _EXPLICIT) -> Any:
    """A ``zenoh.Config``: ``settings`` over zenoh's defaults, under a user's file if given.

    Keys in ``explicit`` (mode and endpoints from the command line) always take ours; every other
    key takes the file's value when the file sets one.
    """
    if config_file is None:
        conf = zenoh.Config()
        for path, value in settings.items():
            conf.insert_json5(path, json.dumps(value))
        return conf
    p = Path(config_file)
    if not p.is_file():
        raise ValueError(f"zenoh config file {p} does not exist")
    try:
        conf = zenoh.Config.from_file(str(p))
    except Exception as exc:
        raise ValueError(f"zenoh config file {p} is not valid: {_one_line(exc)}") from None
    for path, value in settings.items():
        if path not in explicit:
            try:
                current = conf.get_json(path)
            except Exception:
                current = "null"
            if current not in ("null", "[]", ""):
                continue
        conf.insert_json5(path, json.dumps(value))
    return conf


def _one_line(exc: Exception) -> str:
    """Zenoh's multi-line parse error as one line: where, and what was expected."""
    lines = [x.strip() for x in str(exc).strip().splitlines() if x.strip()]
    where = next((x[3:].strip() for x in lines if x.startswith("-->")), "")
    what = [re.sub(r" at /\S+$", "", x.lstrip("= ").strip()) for x in lines if x.startswith("= ")]
    if not what:
        return re.sub(r" at /\S+", "", " ".join(lines))
    return (f"line:col {where}: " if where else "") + "; ".join(what)


def router_config(listen: list[str], config_file: str | Path | None = None,
                  lease_ms: int | None = None, connect: list[str] | None = None) -> Any:
    return build_config(router_settings(listen, lease_ms, connect), config_file)


def client_config(connect: list[str], config_file: str | Path | None = None,
                  lease_ms: int | None = None) -> Any:
    return build_config(client_settings(connect, lease_ms), config_file)


# -- loss injection -----------------------------------------------------------------------------

@dataclass(frozen=True)
class LossSpec:
    """What a channel does to each message: drop with ``loss``; else delay and/or duplicate."""

    loss: float = 0.0
    """Probability that a message is dropped."""
    delay_s: float = 0.0
    """Extra latency of every delivered message, seconds."""
    duplicate: float = 0.0
    """Probability that a delivered message is sent twice."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if not (0.0 <= self.delay_s < 60.0):
            raise ValueError(f"delay_s must be in [0, 60) seconds, got {self.delay_s}")

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.delay_s > 0 or self.duplicate > 0


def loss_rng(seed: int, run: int, agent: int, channel: int) -> np.random.Generator:
    """The loss generator of one channel of one process; never the learner's generator."""
    return np.random.default_rng(np.random.SeedSequence(
        entropy=seed, spawn_key=(run, agent, 1 << 24, channel)))


class LossyLink:
    """Wraps a ``put(bytes)`` with seeded loss, delay and duplication (DESIGN §8)."""

    def __init__(self, put: Callable[[bytes], None], spec: LossSpec,
                 rng: np.random.Generator) -> None:
        self._put = put
        self.spec = spec
        self.rng = rng
        self.sent = 0
        self.lost = 0
        self.duplicated = 0
        self.delayed = 0
        self._heap: list[tuple[float, int, bytes]] = []
        self._cv = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._n = 0

    def drop(self) -> bool:
        """One draw: True when the next message is lost (counted)."""
        if self.spec.loss > 0.0 and self.rng.random() < self.spec.loss:
            self.lost += 1
            return True
        return False

    def send(self, data: bytes) -> bool:
        """Send ``data`` through the channel; False when it was dropped."""
        self.sent += 1
        if self.drop():
            return False
        copies = 1
        if self.spec.duplicate > 0.0 and self.rng.random() < self.spec.duplicate:
            copies = 2
            self.duplicated += 1
        for _ in range(copies):
            if self.spec.delay_s > 0.0:
                self._schedule(data, time.monotonic() + self.spec.delay_s)
            else:
                self._put(data)
        return True

    def _schedule(self, data: bytes, when: float) -> None:
        with self._cv:
            if self._closed:
                return
            self.delayed += 1
            self._n += 1
            heapq.heappush(self._heap, (when, self._n, data))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="lossy-delay",
                                                daemon=True)
                self._thread.start()
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap or self._heap[0][0] >
                                            time.monotonic()):
                    timeout = None if not self._heap else self._heap[0][0] - time.monotonic()
                    self._cv.wait(timeout)
                if self._closed:
                    return
                _, _, data = heapq.heappop(self._heap)
            try:
                self._put(data)
            except Exception:
                return  # the session closed under us: nothing left to deliver to

    def close(self) -> None:
        """Stop the delay thread; delayed messages not yet sent are dropped."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def counters(self) -> dict[str, int]:
        return {"sent": self.sent, "lost": self.lost, "duplicated": self.duplicated,
                "delayed": self.delayed}


__all__ = [
    "LossSpec", "NetConfig", "LossyLink", "build_config", "check_endpoint",
    "client_config", "client_settings", "free_port", "loss_rng", "router_config",
    "router_settings", "tcp_endpoint",
]


#: How long a process may take to close its session at exit before it leaves anyway.
CLOSE_TIMEOUT_S = 5.0


def exit_watchdog(code: int, timeout_s: float = CLOSE_TIMEOUT_S) -> threading.Timer:
    """Leave the process with ``code`` if closing the session takes longer than ``timeout_s``.

    Called once results, checkpoint and journal are on disk: a close stuck on a broken link
    must not keep the process alive (its supervisor waits for the exit code).
    """
    t = threading.Timer(timeout_s, lambda: os._exit(code))
    t.daemon = True
    t.start()
    return t


def serve_router(listen: list[str], config_file: str | Path | None = None,
                 lease_ms: int | None = None, connect: list[str] | None = None) -> int:
    """A bare router (zenoh's own, from eclipse-zenoh) until SIGTERM/SIGINT: for fleets across
    machines, one per site (``connect``: the other sites' routers), and for network-fault
    setups."""
    stop = stop_on_signals()
    conf = router_config([check_endpoint(e) for e in listen], config_file, lease_ms, connect)
    with zenoh.open(conf):
        linked = f"; linked to {', '.join(connect)}" if connect else ""
        print(f"router listening on {', '.join(listen)}{linked}", flush=True)
        stop.wait()
    return 0


def undeclare_all(*declarations: Any) -> None:
    """Undeclare zenoh subscribers, queryables and tokens at shutdown, whatever state they are
    in (a session already closed, a router gone): closing must never raise."""
    for d in declarations:
        try:
            d.undeclare()
        except Exception:  # best effort at shutdown
            pass


class RouterUnreachable(RuntimeError):
    """No router answered in time (one line for the operator: exit 2)."""


class OpenStopped(RuntimeError):
    """The process was told to stop (SIGTERM) while it waited for its router."""


def open_session(conf: Any, who: str, endpoints: tuple[str, ...] | list[str], wait_s: float,
                 stop: threading.Event | None = None) -> Any:
    """``zenoh.open(conf)``, said first ("WHO: connecting to ROUTER ..."), given up after
    ``wait_s`` (:class:`RouterUnreachable`: the router is not there, or refuses the
    credentials) and left at once when ``stop`` is set (:class:`OpenStopped`): zenoh blocks in
    native code while it connects, so the session is opened on a thread and this one keeps
    handling signals."""
    where = ", ".join(endpoints)
    print(f"{who}: connecting to {where} ...", flush=True)
    box: dict[str, Any] = {}
    done = threading.Event()

    def opener() -> None:
        try:
            box["session"] = zenoh.open(conf)
        except Exception as exc:  # zenoh's ZError: a refused login, a bad certificate
            box["error"] = exc
        done.set()

    threading.Thread(target=opener, name="zenoh-open", daemon=True).start()
    deadline = time.monotonic() + wait_s
    while not done.wait(0.05):
        if stop is not None and stop.is_set():
            raise OpenStopped(f"{who}: stopped while connecting to {where}")
        if time.monotonic() > deadline:
            raise RouterUnreachable(f"{who}: no router at {where} answered in {wait_s:g} s "
                                    f"(is it running, and are the credentials right?)")
    if "error" in box:
        raise RouterUnreachable(f"{who}: cannot connect to {where}: "
                                f"{_one_line(box['error'])}")
    return box["session"]


def open_step_listener(endpoint: str, config_file: str | Path | None = None,
                       lease_ms: int | None = None, who: str = "central") -> Any | None:
    """Central's direct step link (DESIGN §8 "The direct step link"): a session of its own in
    router mode that listens on ``endpoint`` and links to nothing, for the agents' step queries
    only. None, said on stderr, when it cannot listen (the port is taken): the agents' step
    sessions then reach central through their router, as without it."""
    try:
        session = zenoh.open(router_config([check_endpoint(endpoint)], config_file, lease_ms))
    except Exception as exc:  # zenoh's ZError: the address is in use or not ours
        print(f"{who}: cannot listen on {endpoint} for steps ({_one_line(exc)}); the steps "
              f"come through the router", file=sys.stderr, flush=True)
        return None
    print(f"{who}: answering steps directly on {endpoint}", flush=True)
    return session


def close_quietly(session: Any | None) -> None:
    """Close a session that may be None or broken (shutdown never raises)."""
    if session is None:
        return
    try:
        session.close()
    except Exception:  # best effort at shutdown
        pass


def stop_on_signals(stop: threading.Event | None = None, install: bool = True
                    ) -> threading.Event:
    """The event a process's main loop watches; SIGTERM and SIGINT set it when ``install``.

    With ``install``, SIGUSR1 also writes the stack of every thread to stderr (the process's
    log), so a process that does not stop can be asked where it is (``kill -USR1 PID``).

    The handler never sets the event itself: Python runs a signal handler in the main thread
    between two bytecodes, also inside ``event.wait()`` while that holds the event's internal
    lock, and ``event.set()`` there takes the same lock: the process would hang for ever (it
    did, about one stop in twenty, in central's ``stop.wait(0.002)``). A short-lived thread
    sets it instead.
    """
    event = stop or threading.Event()
    if install:
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        watch_parent(event)

        def on_signal(signum: int, frame: object) -> None:
            threading.Thread(target=event.set, name="stop-signal", daemon=True).start()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
    return event


#: Set by ``dynafleet run`` in its children's environment: the runner's pid.
PARENT_ENV = "DYNAFLEET_PARENT_PID"


def watch_parent(event: threading.Event, period_s: float = 0.5) -> threading.Thread | None:
    """Set ``event`` when the process that spawned us (``$DYNAFLEET_PARENT_PID``) is gone.

    A fleet's processes stop like on SIGTERM (checkpoint, results) when ``dynafleet run`` dies
    without stopping them (``kill -9``): they do not linger waiting for a central that will
    not come back. Without the variable (processes started by hand or by systemd) nothing is
    watched.
    """
    text = os.environ.get(PARENT_ENV)
    if not text:
        return None
    try:
        parent = int(text)
    except ValueError:
        print(f"ignoring {PARENT_ENV}={text!r}: not a pid", file=sys.stderr)
        return None

    def watch() -> None:
        while not event.wait(period_s):
            if os.getppid() != parent:
                print(f"parent process {parent} is gone: stopping", file=sys.stderr, flush=True)
                event.set()

    t = threading.Thread(target=watch, name="parent-watch", daemon=True)
    t.start()
    return t
