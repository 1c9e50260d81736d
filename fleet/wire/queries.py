"""Questions any client may ask a running fleet: central's status, the emergency stop.

Used by the runner, the live view, ``dynafleet stop`` and the tests; each sends one query on the
fleet's keys and validates the answer (:mod:`fleet.wire.messages`).
"""

from __future__ import annotations

import time
from typing import Any

from fleet.wire import messages as m


def query_status(session: Any, fleet: str, timeout_s: float = 2.0) -> m.Status | None:
    """Ask central for its status; None when no central answered."""
    payload = m.encode(m.StatusRequest(m.CENTRAL_ID, 0))
    for reply in session.get(m.key_status(fleet), payload=payload, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            msg = m.decode(bytes(reply.ok.payload.to_bytes()), m.Status,
                           max_bytes=m.MAX_STATUS_BYTES)
        except m.Rejected:
            continue
        assert isinstance(msg, m.Status)
        return msg
    return None


def send_estop(session: Any, fleet: str, on: bool, source: str = "operator",
               timeout_s: float = 3.0) -> bool:
    """Raise (``on``) or release the emergency stop; True when central acknowledged."""
    payload = m.encode(m.EStop(m.CENTRAL_ID, time.time_ns() & m.MAX_SEQ, on, source))
    for reply in session.get(m.key_estop(fleet), payload=payload, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            m.decode(bytes(reply.ok.payload.to_bytes()), m.Ack)
        except m.Rejected:
            continue
        return True
    return False
