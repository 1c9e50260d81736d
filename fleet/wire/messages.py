"""The fleet's messages: what agents, central and operators say to each other (DESIGN §8).

Each message is a frozen dataclass with a tag ``TAG`` whose fields carry their wire specs
(:mod:`fleet.wire.codec`, :mod:`fleet.wire.specs`): the generic :func:`encode` and
:func:`decode` read them, so a field's declaration is at once its format and its validation.
Every fleet message starts with the sender ``s`` (an agent id, or :data:`CENTRAL_ID` for
central and operators) and the sequence number ``q``.

This module is also the one the fleet's code imports (``from fleet.wire import messages as
m``): it re-exports the codec's machinery and limits and the key functions of
:mod:`fleet.wire.keys`. The world's and the live view's messages are in
:mod:`fleet.wire.world_messages` and :mod:`fleet.wire.view_messages`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from fleet.core.learner import BlockReason
from fleet.wire.codec import (
    CENTRAL_ID,
    MAX_AGENTS,
    MAX_MESSAGE_BYTES,
    MAX_SEQ,
    MAX_SIDE,
    MAX_STATUS_BYTES,
    REASONS,
    SCHEMA_VERSION,
    Rejected,
    Rejections,
    SeenWindow,
    Wire,
    decode,
    encode,
    pack_fields,
    read_fields,
    spec,
)
from fleet.wire.keys import (
    agent_of_key,
    all_keys,
    check_fleet,
    key_alive_agent,
    key_alive_central,
    key_alive_world,
    key_discovery,
    key_estop,
    key_fleet_all,
    key_hello,
    key_leave,
    key_progress,
    key_status,
    key_step,
    key_step_reply,
    key_step_request,
    key_value,
    key_view,
    key_view_camera,
    key_world_frames,
    key_world_info,
    key_world_poses,
    key_world_step,
    key_world_wheels,
)
from fleet.wire.specs import AgentId, Bool, Cell, Counters, Float, Int, Map, Name, OneOf, Records

#: Bound on a policy value (any real one is far smaller; beyond it the sender is broken).
MAX_VALUE = 1e12
#: Every ``StepReply.status`` a receiver accepts.
STEP_STATUSES = ("ok", "stale", "wrong_cell", "unknown_agent", "off_floor")

_SEQ = Int(0, MAX_SEQ)
_ACTION = Int(0, 3)
#: The ranges of an answered step's fields: the reply on the wire and the journal's step record
#: (:mod:`fleet.wire.steps`) are both declared with these.
STEP_SEQ = _SEQ
STEP_OUTCOME = Int(0, 2)  # grid.Outcome
STEP_REASON = Int(0, max(BlockReason))  # 3 is RESERVED (DESIGN §6)


@dataclass(frozen=True)
class FleetMessage(Wire):
    """The header of every fleet message: who sends it and its sequence number."""

    sender: int = field(metadata=spec(AgentId(central=True), key="s"))
    seq: int = field(metadata=spec(_SEQ, key="q"))


@dataclass(frozen=True)
class Hello(FleetMessage):
    """agent -> central: who am I, and (on resume) where my checkpoint says I am."""

    TAG: ClassVar[str] = "hello"
    resume: bool = field(default=False, metadata=spec(Bool()))
    cell: tuple[int, int] = field(default=(-1, -1), metadata=spec(Cell(none_ok=True)))


@dataclass(frozen=True)
class Assign(FleetMessage):
    """central -> agent: the grid size, the agent's start and what central knows of it."""

    TAG: ClassVar[str] = "assign"
    agent: int = field(metadata=spec(AgentId()))
    rows: int = field(metadata=spec(Int(1, MAX_SIDE)))
    cols: int = field(metadata=spec(Int(1, MAX_SIDE)))
    # The agent does not know the grid yet: the cells lie in the one this message gives.
    start: tuple[int, int] = field(metadata=spec(Cell(grid=("rows", "cols"))))
    cell: tuple[int, int] = field(metadata=spec(Cell(grid=("rows", "cols"))))
    last_seq: int = field(metadata=spec(_SEQ))
    agents: int = field(metadata=spec(Int(1, MAX_AGENTS)))


@dataclass(frozen=True)
class StepRequest(FleetMessage):
    """agent -> central: execute ``action`` from ``cell``; ``seq`` makes it exactly-once."""

    TAG: ClassVar[str] = "step"
    cell: tuple[int, int] = field(metadata=spec(Cell()))
    action: int = field(metadata=spec(_ACTION))


@dataclass(frozen=True)
class StepReply(FleetMessage):
    """central -> agent: the outcome (grid.Outcome) of step ``seq`` and the resulting cell.

    ``status`` is ``ok`` or a refusal (``stale``, ``wrong_cell``, ``unknown_agent``,
    ``off_floor``); a refusal carries central's record in ``cell`` and ``last_seq``.
    """

    TAG: ClassVar[str] = "result"
    agent: int = field(metadata=spec(AgentId()))
    outcome: int = field(metadata=spec(STEP_OUTCOME))
    cell: tuple[int, int] = field(metadata=spec(Cell()))
    is_goal: bool = field(metadata=spec(Bool()))
    reason: int = field(metadata=spec(STEP_REASON))
    must_yield: bool = field(metadata=spec(Bool()))
    status: str = field(default="ok", metadata=spec(OneOf(STEP_STATUSES)))
    last_seq: int = field(default=0, metadata=spec(_SEQ))


@dataclass(frozen=True)
class EStop(FleetMessage):
    """operator -> central: raise (``on``) or release the fleet's emergency stop (DESIGN §7)."""

    TAG: ClassVar[str] = "estop"
    on: bool = field(metadata=spec(Bool()))
    source: str = field(default="operator", metadata=spec(Name(64)))


@dataclass(frozen=True)
class Leave(FleetMessage):
    """agent -> central: I finished my trials, take me off the floor."""

    TAG: ClassVar[str] = "leave"


@dataclass(frozen=True)
class Ack(FleetMessage):
    """central -> asker: done (a leave, an emergency stop)."""

    TAG: ClassVar[str] = "ack"
    agent: int = field(metadata=spec(AgentId()))


@dataclass(frozen=True)
class DiscoveryMsg(FleetMessage):
    """An obstacle (kind 0) or the goal (kind 1) found by a real step (DESIGN §5)."""

    TAG: ClassVar[str] = "disc"
    cell: tuple[int, int] = field(metadata=spec(Cell()))
    kind: int = field(metadata=spec(Int(0, 1)))


@dataclass(frozen=True)
class ValueMsg(FleetMessage):
    """The policy value ``w[cell, action]`` of a real transition, outward frame (DESIGN §5)."""

    TAG: ClassVar[str] = "value"
    cell: tuple[int, int] = field(metadata=spec(Cell()))
    action: int = field(metadata=spec(_ACTION))
    value: float = field(metadata=spec(Float(MAX_VALUE)))


@dataclass(frozen=True)
class Progress(FleetMessage):
    """agent -> anyone: where it is in its trials (for the monitor and the live display)."""

    TAG: ClassVar[str] = "progress"
    legs_done: int = field(metadata=spec(_SEQ))
    trials: int = field(metadata=spec(_SEQ))
    leg_steps: int = field(metadata=spec(_SEQ))
    total_steps: int = field(metadata=spec(_SEQ))
    step_seq: int = field(metadata=spec(_SEQ))
    cell: tuple[int, int] = field(metadata=spec(Cell(none_ok=True)))
    paused: bool = field(metadata=spec(Bool()))
    finished: bool = field(metadata=spec(Bool()))
    counters: dict[str, int] = field(default_factory=dict, metadata=spec(Counters()))
    #: The counters of the leg that just ended (``LegStats.counts()``, ``finished`` as 0/1), in
    #: the progress sent at a leg's end and, for an unfinished last leg, at the finish; off the
    #: wire otherwise. A recording keeps them (its legs, DESIGN §7.12).
    last_leg: dict[str, int] = field(default_factory=dict,
                                     metadata=spec(Counters(), optional=True))


@dataclass(frozen=True)
class StatusRequest(FleetMessage):
    """anyone -> central: send your status."""

    TAG: ClassVar[str] = "status?"


@dataclass(frozen=True)
class Status(FleetMessage):
    """central -> anyone: per-agent records (leg, counters) and central's own counters.

    Informative only, never applied to a table: checked for its shape, not its content.
    """

    TAG: ClassVar[str] = "status"
    MAX_BYTES: ClassVar[int] = MAX_STATUS_BYTES
    agents: dict[int, dict[str, Any]] = field(metadata=spec(Records()))
    counters: dict[str, int] = field(metadata=spec(Map()))


Message = (Hello | Assign | StepRequest | StepReply | Leave | Ack | DiscoveryMsg | ValueMsg
           | Progress | StatusRequest | Status | EStop)

__all__ = [
    "CENTRAL_ID", "MAX_AGENTS", "MAX_MESSAGE_BYTES", "MAX_SEQ", "MAX_SIDE", "MAX_STATUS_BYTES",
    "MAX_VALUE", "REASONS", "SCHEMA_VERSION", "STEP_OUTCOME", "STEP_REASON", "STEP_SEQ",
    "STEP_STATUSES", "Ack", "Assign", "DiscoveryMsg",
    "EStop", "FleetMessage", "Hello", "Leave", "Message", "Progress", "Rejected", "Rejections",
    "SeenWindow", "Status", "StatusRequest", "StepReply", "StepRequest", "ValueMsg", "Wire",
    "agent_of_key", "all_keys", "check_fleet", "decode", "encode", "pack_fields", "read_fields",
    "key_alive_agent",
    "key_alive_central", "key_alive_world", "key_discovery", "key_estop", "key_fleet_all",
    "key_hello", "key_leave", "key_progress", "key_status", "key_step", "key_step_reply",
    "key_step_request", "key_value", "key_view", "key_view_camera", "key_world_frames",
    "key_world_info", "key_world_poses", "key_world_step", "key_world_wheels",
]
