"""Which session an agent's step queries go on: the direct step link (DESIGN §8).

Central can answer the step, hello and leave queries on a listening session of its own
(``dynafleet central --step-listen ENDPOINT``), one hop shorter than through the router. An agent
given that endpoint (``--step-connect``) opens a second client session to it, in the background,
and sends its queries there while that session is connected to central; otherwise, and whenever a
query there goes unanswered, on its own session through the router, as without it. So the direct
link only ever makes a step faster: central gone, restarted on another port, or never listening,
the steps still come through the router. A check every ``CHECK_S`` that finds the direct
session without central closes it and opens a new one in the background, retried until central
listens again.

On the direct session a step goes as pub/sub, not as a query (``pubsub``: the step's query key
and the agent's request and reply keys): the request is put on the agent's request key, central's
subscriber answers it through the step queryable's own handler and puts the reply on the agent's
reply key, which this link's subscriber receives; a zenoh query costs about twice a put each
way (BENCHMARKS.md "The direct step link and waiting awake"). The replies are received into a
zenoh channel (filled without Python's lock: a thread waiting awake does not hold it up); a
channel's wait has no timeout, so a watchdog thread wakes one that outlives its deadline with
an empty sample put to this session only. No reply within the query's timeout is an
unanswered query: the retry goes through the router. Replies left over from an earlier step
(late, or forged) come first, and the step client counts them unmatched.

With ``spin_us`` the agent waits for a reply awake (polling, yielding the CPU to any other
runnable process) for up to that long before it sleeps: a sleeping thread is woken late.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from typing import Any

import zenoh

from fleet.wire.session import NetConfig, client_config, close_quietly

#: Seconds between two looks at whether the direct session is connected (a call into zenoh:
#: cheap, but not free on every step), and the pause after a query there went unanswered.
CHECK_S = 0.5
#: How long one attempt to open the direct session waits for central, ms (on loopback a port
#: nobody listens on refuses at once); attempts repeat every ``RETRY_S`` until one succeeds or
#: the agent stops, so the link is back within about a second of central listening again.
OPEN_TIMEOUT_MS = 500
RETRY_S = 0.5
#: How often a wait for a pub/sub reply is looked at (it ends at most this late, seconds), and
#: how many received replies wait to be read.
WAKE_S = 0.05
RING = 64


class StepLink:
    """A ``get`` for step queries: on the direct session when it is up, else on ``main``."""

    def __init__(self, main: Any, net: NetConfig, direct: tuple[str, ...],
                 stop: threading.Event, counters: dict[str, int], spin_us: int = 0,
                 pubsub: tuple[str, str, str] | None = None) -> None:
        self.main = main
        self.net = net
        self.endpoints = direct
        self.stop = stop
        self.spin_s = spin_us * 1e-6
        self.counters = counters
        #: (the step's query key, the request key, the reply key): steps as pub/sub when direct.
        self.pubsub = pubsub
        for name in ("step_direct", "step_direct_pub", "step_direct_fallbacks",
                     "step_direct_reopened", "step_spin_answers"):
            counters.setdefault(name, 0)
        self._direct: Any = None
        #: The direct session's pub/sub step, set before the session is handed over.
        self._wires: _Wires | None = None
        self._watchdog: threading.Thread | None = None
        self._up = False
        self._next_check = 0.0
        self._closed = threading.Event()
        #: An opener thread is at work (cleared by it before it hands over its session, so a
        #: session found dead right after is always followed by a new opener).
        self._opening = False
        self._thread: threading.Thread | None = None
        #: Direct sessions that lost central, closed with the link (closing one whose peer
        #: is gone may block: never while the agent steps).
        self._dead: list[Any] = []

    def start(self, old: Any = None) -> None:
        """Open the direct session in the background (nothing when no endpoint was given);
        ``old``: a session that lost central (closed with the link)."""
        if old is not None:
            self._dead.append(old)
        if self.endpoints and self.pubsub is not None and self._watchdog is None:
            self._watchdog = threading.Thread(target=self._watch, name="step-watch", daemon=True)
            self._watchdog.start()
        if self.endpoints and not self._opening:
            self._opening = True
            self._thread = threading.Thread(target=self._open, name="step-link", daemon=True)
            self._thread.start()

    def _open(self) -> None:
        conf = client_config(list(self.endpoints), self.net.zenoh_config, self.net.lease_ms)
        conf.insert_json5("connect/timeout_ms", str(OPEN_TIMEOUT_MS))
        session = None
        while session is None and not (self.stop.is_set() or self._closed.is_set()):
            try:
                session = zenoh.open(conf)
            except Exception:  # central not listening (yet): the router serves meanwhile
                self._closed.wait(RETRY_S)
        if session is not None and self.pubsub is not None:
            session = self._declare(session)
        self._opening = False
        if session is not None and self._closed.is_set():
            close_quietly(session)
        elif session is not None:
            self._direct = session

    def _declare(self, session: Any) -> Any:
        """``session`` with the pub/sub step's publisher and reply subscriber declared (None,
        the session closed, when that fails)."""
        assert self.pubsub is not None
        try:
            self._wires = _Wires(session, *self.pubsub[1:])
        except Exception:
            close_quietly(session)
            return None
        return session

    def _watch(self) -> None:
        """Wake a wait for a pub/sub reply that outlived its deadline (or the agent's stop):
        an empty sample put on the reply key, to this session only (a channel's ``recv`` has no
        timeout of its own)."""
        while not self._closed.wait(WAKE_S):
            wires = self._wires
            due = None if wires is None else wires.waiting
            if due is not None and (time.perf_counter() >= due or self.stop.is_set()):
                assert wires is not None
                try:
                    wires.session.put(wires.reply_key, b"",
                                      allowed_destination=zenoh.Locality.SESSION_LOCAL)
                except Exception:  # a closed session: its channel has ended the wait
                    pass

    def _pick(self) -> Any:
        direct = self._direct
        if direct is None:
            return self.main
        now = time.monotonic()
        if now >= self._next_check:
            self._next_check = now + CHECK_S
            try:
                self._up = bool(list(direct.info.routers_zid()))
            except Exception:  # a closed session
                self._up = False
            if not self._up:  # central gone: a new session, opened as at the start (a client
                self._direct = None  # gives up reconnecting after its connect timeout)
                self.counters["step_direct_reopened"] += 1
                self.start(old=direct)
        return direct if self._up else self.main

    def get(self, key: str, payload: bytes, timeout: float) -> Iterator[Any]:
        """The replies of one query, as ``session.get`` gives them."""
        session = self._pick()
        direct = session is not self.main
        if direct:
            self.counters["step_direct"] += 1
            wires = self._wires
            if self.pubsub is not None and key == self.pubsub[0] and wires is not None \
                    and wires.session is session:
                yield from self._publish(wires, payload, timeout)
                return
        answered = False
        if self.spin_s > 0.0:
            replies = self._spin(session.get(key, payload=payload, timeout=timeout,
                                             handler=zenoh.handlers.FifoChannel(8)))
        else:
            replies = session.get(key, payload=payload, timeout=timeout)
        for reply in replies:
            answered = answered or reply.ok is not None
            yield reply
        if direct and not answered:
            self._fall_back()

    def _publish(self, wires: _Wires, payload: bytes, timeout: float) -> Iterator[Any]:
        """The step as pub/sub: put the request, then the replies received (the ones left over
        from earlier steps first) until ``timeout``. Still asked for more at the deadline, no
        reply answered the step (none came, or only stray or forged ones): a fallback."""
        stale = []
        while (sample := wires.sub.try_recv()) is not None:
            if len(sample.payload) > 0:  # an empty one: a wake-up that came late
                stale.append(sample)
        self.counters["step_direct_pub"] += 1
        wires.pub.put(payload)
        for sample in stale:
            yield _Reply(sample)
        start = time.perf_counter()
        deadline = start + timeout
        spin_end = min(deadline, start + self.spin_s)
        while (sample := self._await(wires, spin_end, deadline)) is not None:
            yield _Reply(sample)
        self._fall_back()

    def _fall_back(self) -> None:
        """A step on the direct session went unanswered: the retry, and every step until the
        next look at the session, goes through the router."""
        self._up = False
        self._next_check = time.monotonic() + CHECK_S
        self.counters["step_direct_fallbacks"] += 1

    def _await(self, wires: _Wires, spin_end: float, deadline: float) -> Any:
        """The next reply received: awaited awake until ``spin_end`` (the channel is filled
        without Python's lock, so a spinning thread does not hold it up), then asleep until
        ``deadline`` (woken by :meth:`_watch`); None when none came."""
        sub = wires.sub
        while time.perf_counter() < spin_end:
            sample = sub.try_recv()
            if sample is not None and len(sample.payload) > 0:
                self.counters["step_spin_answers"] += 1
                return sample
            os.sched_yield()  # any other runnable process goes first
        while True:
            sample = sub.try_recv()
            if sample is None:
                if time.perf_counter() >= deadline or self.stop.is_set():
                    return None
                wires.waiting = deadline
                try:
                    sample = sub.recv()
                except Exception:  # the session closed under the wait
                    return None
                finally:
                    wires.waiting = None
            if len(sample.payload) > 0:
                return sample
            if time.perf_counter() >= deadline:  # the watchdog's wake-up
                return None

    def _spin(self, handler: Any) -> Iterator[Any]:
        """The replies in ``handler``, the first one awaited awake for up to ``spin_s`` (a
        thread that sleeps is woken late: about 0.2 ms on this project's test machine), then
        asleep as usual."""
        deadline = time.perf_counter() + self.spin_s
        while time.perf_counter() < deadline:
            try:
                reply = handler.try_recv()
            except zenoh.ZError:  # the query ended (no answer, or all of them given)
                return
            if reply is not None:
                self.counters["step_spin_answers"] += 1
                yield reply
                break
            os.sched_yield()  # any other runnable process goes first
        yield from handler

    @property
    def direct_up(self) -> bool:
        """The direct session is open and was connected at the last look."""
        return self._direct is not None and self._up

    def close(self) -> None:
        """Close the direct session; an attempt to open one in progress is waited for first (a
        thread left inside zenoh's open while the interpreter exits aborts the process)."""
        self._closed.set()
        for thread in (self._thread, self._watchdog):
            if thread is not None:
                thread.join(OPEN_TIMEOUT_MS / 1000 + 1.0)
        for session in (self._direct, *self._dead):
            close_quietly(session)
        self._direct = None
        self._wires = None
        self._dead.clear()


class _Wires:
    """The pub/sub step on a direct session: the agent's request publisher and the subscriber
    of its reply key, whose samples wait in a ring (a flood of forged ones pushes out the
    oldest, never blocks zenoh); ``waiting``: the deadline of a ``recv`` under way."""

    def __init__(self, session: Any, request_key: str, reply_key: str) -> None:
        self.session = session
        self.reply_key = reply_key
        self.pub = session.declare_publisher(request_key)
        self.sub = session.declare_subscriber(reply_key, zenoh.handlers.RingChannel(RING))
        self.waiting: float | None = None


class _Reply:
    """A received pub/sub step reply in the shape of a query's reply (``ok``: the sample)."""

    __slots__ = ("ok",)

    def __init__(self, sample: Any) -> None:
        self.ok = sample
