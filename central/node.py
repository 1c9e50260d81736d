"""The zenoh side of central: queryables, subscribers and the liveliness monitor (DESIGN §8, §10).

:class:`CentralNode` answers the fleet's ``central/step|hello|leave/K`` and ``central/status``
queries through the :class:`central.service.StepService` (the first three also on the direct
step link's session, when central has one: DESIGN §8), records every agent's progress, and
watches the agents' liveliness tokens: an agent whose token has been gone for the grace period is
taken off the floor (its cell is freed). With a physical executor it also answers the fleet's
emergency-stop key. Every received message is validated (:mod:`fleet.wire.messages`); a bad one
is counted by reason and dropped, never crashes central. Callbacks neither block nor call zenoh
(besides the reply); a held step query is answered later (:func:`answer`) by central's loop (a
move that takes time) or by the journal's committer (once the step's record is durable), and
once the journal has failed a query gets no answer at all.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import zenoh

from central.service import StepService
from fleet.store.journal import JournalFailed
from fleet.wire import messages as m
from fleet.wire.session import undeclare_all


class _Held(bytes):
    """The type of :data:`HELD`."""


#: A handler's answer meaning "the query is held; it is answered (and dropped) later".
HELD = _Held()


class _Published:
    """A step request put on the direct step link, in the shape of a query (DESIGN §8 "The direct
    step link"): its reply is put on the sender's reply key; there is nothing to drop."""

    __slots__ = ("key_expr", "payload", "_pub")

    def __init__(self, sample: Any, pubs: list[Any]) -> None:
        self.key_expr = sample.key_expr
        self.payload = sample.payload
        k = m.agent_of_key(str(self.key_expr))  # checked against the message before any reply
        self._pub = pubs[k] if k is not None and 0 <= k < len(pubs) else None

    def reply(self, key: Any, data: bytes) -> None:
        if self._pub is not None:
            self._pub.put(data)

    def drop(self) -> None:
        pass


class CentralNode:
    """Central's queryables and monitor on an open session, for fleet ``fleet``."""

    def __init__(self, session: Any, fleet: str, service: StepService,
                 grace_s: float, direct: Any = None) -> None:
        self._zenoh = zenoh
        self.session = session
        self.service = service
        self.grace_s = grace_s
        self.rejections = m.Rejections()
        self.fleet = m.check_fleet(fleet)
        self.alive: set[int] = set()
        self.dead_since: dict[int, float] = {}
        self._alive_lock = threading.Lock()
        self._status_seq = 0
        self.shape = service.grid_shape
        service.gate.deliver = answer  # answers held until their records are durable
        self._step_guarded = self._guard(self._on_step)
        f = fleet
        self._decls = [
            session.declare_queryable(m.key_step(f), self._step_guarded),
            session.declare_queryable(m.key_hello(f), self._guard(self._on_hello)),
            session.declare_queryable(m.key_leave(f), self._guard(self._on_leave)),
            session.declare_queryable(m.key_status(f), self._guard(self._on_status)),
            session.declare_subscriber(m.key_progress(f), self._on_progress),
            session.liveliness().declare_subscriber(m.key_alive_agent(f), self._on_alive,
                                                    history=True),
        ]
        if direct is not None:  # the direct step link: the same three queries, one hop less,
            self._decls += [  # and the step also as pub/sub (DESIGN §8 "The direct step link")
                direct.declare_queryable(m.key_step(f), self._step_guarded),
                direct.declare_queryable(m.key_hello(f), self._guard(self._on_hello)),
                direct.declare_queryable(m.key_leave(f), self._guard(self._on_leave)),
            ]
            self._reply_pubs = [direct.declare_publisher(m.key_step_reply(f, k))
                                for k in range(service.n_agents)]
            self._decls += [*self._reply_pubs, direct.declare_subscriber(
                m.key_step_request(f), self._on_step_request)]
        if service.timed is not None:  # an executor that can hold its robots
            self._decls.append(session.declare_queryable(m.key_estop(f),
                                                         self._guard(self._on_estop)))
        self._token = session.liveliness().declare_token(m.key_alive_central(f))

    # -- callbacks (no blocking, no zenoh calls besides the reply) ------------------------------
    def _guard(self, handler: Callable[[Any], bytes | None]) -> Callable[[Any], None]:
        def cb(query: Any) -> None:
            held = False
            try:
                out = handler(query)
                if out is HELD:
                    held = True  # answered and dropped by whoever holds it
                elif out is not None:
                    query.reply(query.key_expr, out)
            except m.Rejected as exc:
                self.rejections.count(exc.reason)
            except JournalFailed:
                pass  # no answer: central stops and says why once (the agent retries)
            except Exception as exc:  # never let a query take central down
                self.rejections.count("internal")
                print(f"central: error answering {query.key_expr}: {exc!r}", file=sys.stderr)
            finally:
                if not held:
                    query.drop()
        return cb

    def _payload(self, query: Any) -> bytes:
        p = query.payload
        if p is None:
            raise m.Rejected("malformed", "query without payload")
        return bytes(p.to_bytes())

    def _decode_keyed(self, query: Any, expect: type[m.Message]) -> m.Message:
        k = m.agent_of_key(str(query.key_expr))
        if k is None or k >= self.service.n_agents:
            raise m.Rejected("unknown_sender", str(query.key_expr))
        msg = m.decode(self._payload(query), expect, shape=self.shape,
                       agents=self.service.n_agents)
        if msg.sender != k:
            raise m.Rejected("sender_mismatch", f"key says {k}, message says {msg.sender}")
        return msg

    def _on_step(self, query: Any) -> bytes:
        msg = self._decode_keyed(query, m.StepRequest)
        assert isinstance(msg, m.StepRequest)
        reply = self.service.step(msg, query)
        return HELD if reply is None else m.encode(reply)

    def _on_step_request(self, sample: Any) -> None:
        """A step put on the direct link: answered as the step query is, on the agent's reply
        key."""
        self._step_guarded(_Published(sample, self._reply_pubs))

    def _on_hello(self, query: Any) -> bytes:
        msg = self._decode_keyed(query, m.Hello)
        assert isinstance(msg, m.Hello)
        return m.encode(self.service.hello(msg))

    def _on_leave(self, query: Any) -> bytes:
        msg = self._decode_keyed(query, m.Leave)
        self.service.leave(msg.sender)
        return m.encode(m.Ack(m.CENTRAL_ID, msg.seq, msg.sender))

    def _on_status(self, query: Any) -> bytes:
        p = query.payload
        if p is not None and len(p.to_bytes()) > 0:
            m.decode(bytes(p.to_bytes()), m.StatusRequest, agents=self.service.n_agents)
        with self._alive_lock:
            alive = set(self.alive)
        st = self.service.status(self.rejections.snapshot(), alive)
        self._status_seq += 1
        return m.encode(m.Status(m.CENTRAL_ID, self._status_seq, st["agents"], st["counters"]))

    def _on_estop(self, query: Any) -> bytes:
        msg = m.decode(self._payload(query), m.EStop, agents=self.service.n_agents)
        assert isinstance(msg, m.EStop)
        self.service.request_estop(msg.on, msg.source)
        print(f"central: emergency stop {'raised' if msg.on else 'released'} by "
              f"{msg.source!r}", flush=True)
        return m.encode(m.Ack(m.CENTRAL_ID, msg.seq, 0))

    def _on_progress(self, sample: Any) -> None:
        try:
            k = m.agent_of_key(str(sample.key_expr))
            if k is None or k >= self.service.n_agents:
                raise m.Rejected("unknown_sender", str(sample.key_expr))
            msg = m.decode(bytes(sample.payload.to_bytes()), m.Progress, shape=self.shape,
                           agents=self.service.n_agents)
            if msg.sender != k:
                raise m.Rejected("sender_mismatch", f"key says {k}, message says {msg.sender}")
            assert isinstance(msg, m.Progress)
            d = asdict(msg)
            d["cell"] = list(msg.cell)
            self.service.set_progress(k, d)
        except m.Rejected as exc:
            self.rejections.count(exc.reason)
        except Exception:
            self.rejections.count("internal")

    def _on_alive(self, sample: Any) -> None:
        k = m.agent_of_key(str(sample.key_expr))
        if k is None:
            return
        with self._alive_lock:
            if sample.kind == self._zenoh.SampleKind.PUT:
                self.alive.add(k)
                self.dead_since.pop(k, None)
            else:
                self.alive.discard(k)
                self.dead_since.setdefault(k, time.monotonic())

    # -- monitor --------------------------------------------------------------------------------
    def sweep(self, started: float) -> list[int]:
        """Free the cells of agents on the floor whose token has been gone for the grace period."""
        now = time.monotonic()
        freed = []
        for k in self.service.on_floor():
            with self._alive_lock:
                if k in self.alive:
                    continue
                since = self.dead_since.setdefault(k, max(started, now))
            if now - since >= self.grace_s and self.service.free(k):
                freed.append(k)
        return freed

    def status(self) -> dict[str, Any]:
        """The service's status with this node's rejections and the agents alive now."""
        with self._alive_lock:
            alive = set(self.alive)
        return self.service.status(self.rejections.snapshot(), alive)

    def close(self) -> None:
        undeclare_all(*self._decls, self._token)


def answer(replies: list[tuple[Any, bytes]]) -> None:
    """Send the answers of held queries and drop them (an expired query is simply dropped)."""
    for query, data in replies:
        try:
            query.reply(query.key_expr, data)
        except Exception:
            pass
        finally:
            try:
                query.drop()
            except Exception:
                pass
