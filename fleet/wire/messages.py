"""The fleet's wire format and key expressions, in one module (DESIGN §8, §5, §6).

Every message is a frozen dataclass, encoded as a msgpack map with a schema version ``v``, a type
tag ``t``, a sender id ``s`` and a sequence number ``q``. Every message received from the network
goes through :func:`decode`, which checks size, encoding, version, type, every field's type and
range, cells inside the grid and finite numbers; a bad message raises :class:`Rejected` with a
reason, which the receiver counts in its :class:`Rejections` and drops. Nothing that fails here
ever reaches a table.

All key expressions live under ``dynafleet/<fleet>/...`` and are built only by the functions
below, so two fleets on one network never mix.
"""

from __future__ import annotations

import math
import re
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

import msgpack

SCHEMA_VERSION = 1
#: Largest message accepted on any fleet key, in bytes (a policy value is about 40).
MAX_MESSAGE_BYTES = 4096
#: Status replies carry one record per agent and are larger.
MAX_STATUS_BYTES = 1 << 20
#: Ids an agent may have (the maze format numbers at most 10, ``S`` cells may add more).
MAX_AGENTS = 1024
#: The sender id central uses.
CENTRAL_ID = -1
MAX_SEQ = (1 << 63) - 1
MAX_SIDE = 1000

_FLEET_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


# -- rejection bookkeeping ----------------------------------------------------------------------

class Rejected(ValueError):
    """A received message failed validation; ``reason`` is the counter it goes to."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


REASONS = ("too_large", "malformed", "not_a_map", "version", "unknown_type", "wrong_type",
           "bad_field", "out_of_range", "off_grid", "non_finite", "sender_mismatch",
           "own_sender", "unknown_sender", "duplicate", "stale_seq", "wrong_cell", "overflow")


class Rejections:
    """Per-reason counters of dropped messages; thread-safe (callbacks run on zenoh threads)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}

    def count(self, reason: str) -> None:
        with self._lock:
            self.counts[reason] = self.counts.get(reason, 0) + 1

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def load(self, counts: Mapping[str, int]) -> None:
        with self._lock:
            self.counts = {str(k): int(v) for k, v in counts.items()}


class SeenWindow:
    """Recently seen ``(sender, seq)`` pairs, to drop duplicated deliveries (bounded memory)."""

    def __init__(self, size: int = 4096) -> None:
        self.size = size
        self._order: dict[int, deque[int]] = {}
        self._seen: dict[int, set[int]] = {}

    def check_and_add(self, sender: int, seq: int) -> bool:
        """True when ``(sender, seq)`` is new (and remember it), False for a duplicate."""
        seen = self._seen.setdefault(sender, set())
        if seq in seen:
            return False
        order = self._order.setdefault(sender, deque())
        order.append(seq)
        seen.add(seq)
        if len(order) > self.size:
            seen.discard(order.popleft())
        return True


# -- messages -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Hello:
    """agent -> central: who am I, and (on resume) where my checkpoint says I am."""

    TAG: ClassVar[str] = "hello"
    sender: int
    seq: int
    resume: bool = False
    cell: tuple[int, int] = (-1, -1)


@dataclass(frozen=True)
class Assign:
    """central -> agent: the grid size, the agent's start and what central knows of it."""

    TAG: ClassVar[str] = "assign"
    sender: int
    seq: int
    agent: int
    rows: int
    cols: int
    start: tuple[int, int]
    cell: tuple[int, int]
    last_seq: int
    agents: int


@dataclass(frozen=True)
class StepRequest:
    """agent -> central: execute ``action`` from ``cell``; ``seq`` makes it exactly-once."""

    TAG: ClassVar[str] = "step"
    sender: int
    seq: int
    cell: tuple[int, int]
    action: int


@dataclass(frozen=True)
class StepReply:
    """central -> agent: the outcome (grid.Outcome) of step ``seq`` and the resulting cell.

    ``status`` is ``ok`` or a refusal (``stale``, ``wrong_cell``, ``unknown_agent``,
    ``off_floor``); a refusal carries central's record in ``cell`` and ``last_seq``.
    """

    TAG: ClassVar[str] = "result"
    sender: int
    seq: int
    agent: int
    outcome: int
    cell: tuple[int, int]
    is_goal: bool
    reason: int
    must_yield: bool
    status: str = "ok"
    last_seq: int = 0


#: Every ``StepReply.status`` a receiver accepts.
STEP_STATUSES = ("ok", "stale", "wrong_cell", "unknown_agent", "off_floor")


@dataclass(frozen=True)
class EStop:
    """operator -> central: raise (``on``) or release the fleet's emergency stop (DESIGN §7)."""

    TAG: ClassVar[str] = "estop"
    sender: int
    seq: int
    on: bool
    source: str = "operator"


@dataclass(frozen=True)
class Leave:
    """agent -> central: I finished my trials, take me off the floor."""

    TAG: ClassVar[str] = "leave"
    sender: int
    seq: int


@dataclass(frozen=True)
class Ack:
    TAG: ClassVar[str] = "ack"
    sender: int
    seq: int
    agent: int


@dataclass(frozen=True)
class DiscoveryMsg:
    """An obstacle (kind 0) or the goal (kind 1) found by a real step (DESIGN §5)."""

    TAG: ClassVar[str] = "disc"
    sender: int
    seq: int
    cell: tuple[int, int]
    kind: int


@dataclass(frozen=True)
class ValueMsg:
    """The policy value ``w[cell, action]`` of a real transition, outward frame (DESIGN §5)."""

    TAG: ClassVar[str] = "value"
    sender: int
    seq: int
    cell: tuple[int, int]
    action: int
    value: float


@dataclass(frozen=True)
class Progress:
    """agent -> anyone: where it is in its trials (for the monitor and the live display)."""

    TAG: ClassVar[str] = "progress"
    sender: int
    seq: int
    legs_done: int
    trials: int
    leg_steps: int
    total_steps: int
    step_seq: int
    cell: tuple[int, int]
    paused: bool
    finished: bool
    counters: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class StatusRequest:
    TAG: ClassVar[str] = "status?"
    sender: int
    seq: int


@dataclass(frozen=True)
class Status:
    """central -> anyone: per-agent records (leg, counters) and central's own counters."""

    TAG: ClassVar[str] = "status"
    sender: int
    seq: int
    agents: dict[int, dict[str, Any]]
    counters: dict[str, int]


Message = (Hello | Assign | StepRequest | StepReply | Leave | Ack | DiscoveryMsg | ValueMsg
           | Progress | StatusRequest | Status | EStop)
_TYPES: dict[str, type] = {c.TAG: c for c in (Hello, Assign, StepRequest, StepReply, Leave, Ack,
                                               DiscoveryMsg, ValueMsg, Progress,
                                               StatusRequest, Status, EStop)}
_SHORT = {"sender": "s", "seq": "q"}


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg`` (``v``, ``t``, ``s``, ``q`` and the message's own fields)."""
    d: dict[str, Any] = {"v": SCHEMA_VERSION, "t": type(msg).TAG}
    for f in fields(msg):
        v = getattr(msg, f.name)
        d[_SHORT.get(f.name, f.name)] = list(v) if isinstance(v, tuple) else v
    return msgpack.packb(d, use_bin_type=True)


# -- validation ---------------------------------------------------------------------------------

def _int(d: Mapping[str, Any], k: str, lo: int, hi: int) -> int:
    if k not in d:
        raise Rejected("bad_field", f"missing {k!r}")
    v = d[k]
    if type(v) is not int:
        raise Rejected("bad_field", f"{k!r} is not an integer: {v!r:.40}")
    if not lo <= v <= hi:
        raise Rejected("out_of_range", f"{k!r}={v} not in {lo}..{hi}")
    return v


def _bool(d: Mapping[str, Any], k: str) -> bool:
    v = d.get(k)
    if type(v) is not bool:
        raise Rejected("bad_field", f"{k!r} is not a bool: {v!r:.40}")
    return v


def _float(d: Mapping[str, Any], k: str, bound: float) -> float:
    v = d.get(k)
    if type(v) not in (int, float):
        raise Rejected("bad_field", f"{k!r} is not a number: {v!r:.40}")
    x = float(v)  # type: ignore[arg-type]
    if not math.isfinite(x):
        raise Rejected("non_finite", f"{k!r}={x}")
    if abs(x) > bound:
        raise Rejected("out_of_range", f"{k!r}={x} beyond +-{bound}")
    return x


def _str(d: Mapping[str, Any], k: str, allowed: tuple[str, ...]) -> str:
    v = d.get(k)
    if type(v) is not str or v not in allowed:
        raise Rejected("bad_field", f"{k!r}={v!r:.40} not one of {allowed}")
    return v


def _cell(d: Mapping[str, Any], k: str, shape: tuple[int, int] | None,
          allow_none: bool = False) -> tuple[int, int]:
    v = d.get(k)
    if not isinstance(v, list | tuple) or len(v) != 2 or any(type(x) is not int for x in v):
        raise Rejected("bad_field", f"{k!r} is not a [row, col] pair: {v!r:.40}")
    r, c = int(v[0]), int(v[1])
    if allow_none and (r, c) == (-1, -1):
        return (r, c)
    rows, cols = shape if shape is not None else (MAX_SIDE, MAX_SIDE)
    if not (0 <= r < rows and 0 <= c < cols):
        raise Rejected("off_grid", f"{k!r}=({r}, {c}) outside {rows}x{cols}")
    return (r, c)


def _counters(d: Mapping[str, Any], k: str) -> dict[str, int]:
    v = d.get(k)
    if not isinstance(v, dict) or len(v) > 64:
        raise Rejected("bad_field", f"{k!r} is not a small map")
    out: dict[str, int] = {}
    for kk, vv in v.items():
        if type(kk) is not str or len(kk) > 64 or type(vv) is not int or not 0 <= vv <= MAX_SEQ:
            raise Rejected("bad_field", f"{k!r} has a bad entry")
        out[kk] = vv
    return out


def decode(data: bytes | bytearray, expect: type | tuple[type, ...] | None = None, *,
           shape: tuple[int, int] | None = None, agents: int = MAX_AGENTS,
           max_bytes: int = MAX_MESSAGE_BYTES) -> Message:
    """Validate and decode one received message; raises :class:`Rejected` with a reason.

    ``expect`` restricts the accepted message types (a key carries one kind of message);
    ``shape`` is the grid (rows, cols) that every cell must lie in; ``agents`` the fleet size
    that every agent id must be below.
    """
    if len(data) > max_bytes:
        raise Rejected("too_large", f"{len(data)} bytes > {max_bytes}")
    try:
        d = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False, use_list=True,
                            max_str_len=max_bytes, max_bin_len=max_bytes,
                            max_array_len=max_bytes, max_map_len=max_bytes, max_ext_len=0)
    except Exception as exc:  # any malformed input: ExtraData, FormatError, ValueError, ...
        raise Rejected("malformed", type(exc).__name__) from None
    if not isinstance(d, dict):
        raise Rejected("not_a_map", type(d).__name__)
    if d.get("v") != SCHEMA_VERSION or type(d.get("v")) is not int:
        raise Rejected("version", f"{d.get('v')!r:.20}")
    tag = d.get("t")
    cls = _TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise Rejected("unknown_type", f"{tag!r:.20}")
    if expect is not None and not issubclass(cls, expect):
        raise Rejected("wrong_type", f"{tag!r} where {expect} expected")
    sender = _int(d, "s", CENTRAL_ID, agents - 1)
    seq = _int(d, "q", 0, MAX_SEQ)
    aid = (0, agents - 1)
    msg: Message
    if cls is Hello:
        msg = Hello(sender, seq, _bool(d, "resume"), _cell(d, "cell", shape, allow_none=True))
    elif cls is Assign:
        rows = _int(d, "rows", 1, MAX_SIDE)
        cols = _int(d, "cols", 1, MAX_SIDE)
        grid = (rows, cols)
        msg = Assign(sender, seq, _int(d, "agent", *aid), rows, cols, _cell(d, "start", grid),
                     _cell(d, "cell", grid), _int(d, "last_seq", 0, MAX_SEQ),
                     _int(d, "agents", 1, MAX_AGENTS))
    elif cls is StepRequest:
        msg = StepRequest(sender, seq, _cell(d, "cell", shape), _int(d, "action", 0, 3))
    elif cls is StepReply:
        msg = StepReply(sender, seq, _int(d, "agent", *aid), _int(d, "outcome", 0, 2),
                        _cell(d, "cell", shape), _bool(d, "is_goal"), _int(d, "reason", 0, 2),
                        _bool(d, "must_yield"),
                        _str(d, "status", STEP_STATUSES),
                        _int(d, "last_seq", 0, MAX_SEQ))
    elif cls is Leave:
        msg = Leave(sender, seq)
    elif cls is Ack:
        msg = Ack(sender, seq, _int(d, "agent", *aid))
    elif cls is DiscoveryMsg:
        msg = DiscoveryMsg(sender, seq, _cell(d, "cell", shape), _int(d, "kind", 0, 1))
    elif cls is ValueMsg:
        msg = ValueMsg(sender, seq, _cell(d, "cell", shape), _int(d, "action", 0, 3),
                       _float(d, "value", 1e12))
    elif cls is Progress:
        msg = Progress(sender, seq, _int(d, "legs_done", 0, MAX_SEQ),
                       _int(d, "trials", 0, MAX_SEQ), _int(d, "leg_steps", 0, MAX_SEQ),
                       _int(d, "total_steps", 0, MAX_SEQ), _int(d, "step_seq", 0, MAX_SEQ),
                       _cell(d, "cell", shape, allow_none=True), _bool(d, "paused"),
                       _bool(d, "finished"), _counters(d, "counters"))
    elif cls is StatusRequest:
        msg = StatusRequest(sender, seq)
    elif cls is EStop:
        src = d.get("source")
        if type(src) is not str or not 1 <= len(src) <= 64:
            raise Rejected("bad_field", f"'source' is not a short name: {src!r:.40}")
        msg = EStop(sender, seq, _bool(d, "on"), src)
    else:  # Status: informative only, never applied to a table; checked for shape
        agents_map = d.get("agents")
        counters = d.get("counters")
        if not isinstance(agents_map, dict) or not isinstance(counters, dict):
            raise Rejected("bad_field", "status needs 'agents' and 'counters' maps")
        recs: dict[int, dict[str, Any]] = {}
        for k, rec in agents_map.items():
            if type(k) is not int or not isinstance(rec, dict):
                raise Rejected("bad_field", "status agent records are keyed by id")
            recs[k] = rec
        msg = Status(sender, seq, recs, {str(k): v for k, v in counters.items()})
    return msg


# -- the world's wire format (DESIGN §7, §8) ------------------------------------------------------
#
# The world process and central's :mod:`central.physical.zenoh_world` speak msgpack maps with
# the same ``v`` / ``t`` / ``q`` header as the fleet's messages, but their own size limits (a
# camera frame is far larger than a fleet message). Frames carry raw RGB bytes and their shape.

#: Largest camera frame accepted (a 1280x960 RGB image with its header fits).
MAX_FRAME_BYTES = 4 << 20
#: Largest world control message (step query with wheel commands, poses, info).
MAX_WORLD_BYTES = 64 << 10
#: Largest image side accepted.
MAX_IMAGE_SIDE = 2048
#: Largest dt one step query may ask for, seconds of simulated time.
MAX_STEP_S = 5.0
#: Bound on every wheel speed accepted (rad/s); the world clamps further.
MAX_WHEEL_RAD_S = 1000.0
WORLD_OPS = ("step", "render")


def _unpack_map(data: bytes | bytearray, max_bytes: int) -> dict[str, Any]:
    if len(data) > max_bytes:
        raise Rejected("too_large", f"{len(data)} bytes > {max_bytes}")
    try:
        d = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False, use_list=True,
                            max_str_len=4096, max_bin_len=max_bytes, max_array_len=65536,
                            max_map_len=4096, max_ext_len=0)
    except Exception as exc:
        raise Rejected("malformed", type(exc).__name__) from None
    if not isinstance(d, dict):
        raise Rejected("not_a_map", type(d).__name__)
    if d.get("v") != SCHEMA_VERSION or type(d.get("v")) is not int:
        raise Rejected("version", f"{d.get('v')!r:.20}")
    return d


def _tag(d: Mapping[str, Any], tag: str) -> None:
    t = d.get("t")
    if t != tag:
        raise Rejected("wrong_type" if isinstance(t, str) else "unknown_type",
                       f"{t!r:.20} where {tag!r} expected")


def _floats(v: Any, name: str, n: int | None, width: int, bound: float) -> list[list[float]]:
    """A list of ``n`` rows of ``width`` finite numbers within ``+-bound``."""
    if not isinstance(v, list) or (n is not None and len(v) != n) or len(v) > 65536:
        raise Rejected("bad_field", f"{name!r} is not a list of {n} rows")
    out: list[list[float]] = []
    for row in v:
        if not isinstance(row, list) or len(row) != width or any(
                type(x) not in (int, float) for x in row):
            raise Rejected("bad_field", f"{name!r} rows must be {width} numbers")
        xs = [float(x) for x in row]
        if not all(math.isfinite(x) for x in xs):
            raise Rejected("non_finite", name)
        if any(abs(x) > bound for x in xs):
            raise Rejected("out_of_range", f"{name!r} beyond +-{bound}")
        out.append(xs)
    return out


def _pack(d: dict[str, Any]) -> bytes:
    d = {"v": SCHEMA_VERSION, **d}
    return msgpack.packb(d, use_bin_type=True)


def encode_frame(seq: int, t_s: float, image: Any) -> bytes:
    """A camera frame ``image`` (``(H, W, 3)`` uint8 array) taken at sim time ``t_s``."""
    h, w, c = image.shape
    return _pack({"t": "frame", "q": int(seq), "time": float(t_s), "shape": [int(h), int(w),
                  int(c)], "rgb": image.tobytes()})


def decode_frame(data: bytes | bytearray,
                 shape: tuple[int, int] | None = None) -> tuple[int, float, Any]:
    """``(seq, t_s, image)`` of a received frame; ``shape`` the ``(H, W)`` it must have."""
    import numpy as np

    d = _unpack_map(data, MAX_FRAME_BYTES)
    _tag(d, "frame")
    seq = _int(d, "q", 0, MAX_SEQ)
    t = _float(d, "time", 1e9)
    sh = d.get("shape")
    if (not isinstance(sh, list) or len(sh) != 3 or any(type(x) is not int for x in sh)
            or sh[2] != 3 or not all(16 <= x <= MAX_IMAGE_SIDE for x in sh[:2])):
        raise Rejected("bad_field", f"'shape' is not [H, W, 3]: {sh!r:.40}")
    if shape is not None and tuple(sh[:2]) != tuple(shape):
        raise Rejected("out_of_range", f"frame {sh[:2]} where {list(shape)} expected")
    rgb = d.get("rgb")
    if not isinstance(rgb, bytes) or len(rgb) != sh[0] * sh[1] * 3:
        raise Rejected("bad_field", "'rgb' does not hold H*W*3 bytes")
    img = np.frombuffer(rgb, dtype=np.uint8).reshape(sh[0], sh[1], 3).copy()
    return seq, t, img


def encode_wheels(seq: int, wheels: list[tuple[int, float, float]]) -> bytes:
    """Wheel commands ``(robot, left_rad_s, right_rad_s)`` for the wheels key."""
    return _pack({"t": "wheels", "q": int(seq),
                  "w": [[int(k), float(lft), float(r)] for k, lft, r in wheels]})


def _wheel_list(d: Mapping[str, Any], n_robots: int) -> list[tuple[int, float, float]]:
    rows = _floats(d.get("w"), "w", None, 3, MAX_WHEEL_RAD_S)
    if len(rows) > 4 * max(1, n_robots) + 64:
        raise Rejected("too_large", "too many wheel commands")
    out: list[tuple[int, float, float]] = []
    for k, lft, r in rows:
        if k != int(k) or not 0 <= int(k) < n_robots:
            raise Rejected("out_of_range", f"robot {k} not in 0..{n_robots - 1}")
        out.append((int(k), lft, r))
    return out


def decode_wheels(data: bytes | bytearray, n_robots: int) -> list[tuple[int, float, float]]:
    d = _unpack_map(data, MAX_WORLD_BYTES)
    _tag(d, "wheels")
    _int(d, "q", 0, MAX_SEQ)
    return _wheel_list(d, n_robots)


@dataclass(frozen=True)
class WorldStep:
    """central -> world (lock-step query): apply ``wheels``, then step ``dt_s`` or render."""

    seq: int
    op: str
    dt_s: float
    wheels: list[tuple[int, float, float]]
    lift: tuple[int, ...] = ()
    """Robots to take off the floor first (their agents have finished)."""


def encode_world_step(seq: int, op: str, dt_s: float,
                      wheels: list[tuple[int, float, float]],
                      lift: tuple[int, ...] = ()) -> bytes:
    d: dict[str, Any] = {"t": "wstep", "q": int(seq), "op": op, "dt": float(dt_s),
                         "w": [[int(k), float(lft), float(r)] for k, lft, r in wheels]}
    if lift:
        d["lift"] = [int(k) for k in lift]
    return _pack(d)


def decode_world_step(data: bytes | bytearray, n_robots: int) -> WorldStep:
    d = _unpack_map(data, MAX_WORLD_BYTES)
    _tag(d, "wstep")
    seq = _int(d, "q", 0, MAX_SEQ)
    op = _str(d, "op", WORLD_OPS)
    dt = _float(d, "dt", MAX_STEP_S)
    if dt < 0.0:
        raise Rejected("out_of_range", f"dt={dt} < 0")
    lift = d.get("lift", [])
    if (not isinstance(lift, list) or len(lift) > n_robots
            or any(type(k) is not int or not 0 <= k < n_robots for k in lift)):
        raise Rejected("out_of_range", f"'lift' is not a list of robots: {lift!r:.40}")
    return WorldStep(seq, op, dt, _wheel_list(d, n_robots), tuple(lift))


def encode_world_state(seq: int, t_s: float, poses: Any, frame: bytes | None = None) -> bytes:
    """world -> central: the sim time and ground truth after a step, the frame when rendered.

    Ground truth only feeds the executor's minimum-distance statistic, never its decisions.
    """
    return _pack({"t": "wstate", "q": int(seq), "time": float(t_s),
                  "poses": [[float(x) for x in row] for row in poses],
                  "frame": frame if frame is not None else b""})


def decode_world_state(data: bytes | bytearray, n_robots: int) -> tuple[float, list[list[float]],
                                                                       bytes]:
    d = _unpack_map(data, MAX_FRAME_BYTES + MAX_WORLD_BYTES)
    _tag(d, "wstate")
    _int(d, "q", 0, MAX_SEQ)
    t = _float(d, "time", 1e9)
    poses = _floats(d.get("poses"), "poses", n_robots, 3, 1e4)
    frame = d.get("frame")
    if not isinstance(frame, bytes):
        raise Rejected("bad_field", "'frame' is not bytes")
    return t, poses, frame


def encode_poses(seq: int, t_s: float, poses: Any) -> bytes:
    """Ground-truth poses ``(N, 3) [x_m, y_m, yaw_rad]`` for the debug key."""
    return _pack({"t": "poses", "q": int(seq), "time": float(t_s),
                  "poses": [[float(x) for x in row] for row in poses]})


def decode_poses(data: bytes | bytearray, n_robots: int | None = None) -> tuple[float,
                                                                               list[list[float]]]:
    d = _unpack_map(data, MAX_WORLD_BYTES)
    _tag(d, "poses")
    _int(d, "q", 0, MAX_SEQ)
    return _float(d, "time", 1e9), _floats(d.get("poses"), "poses", n_robots, 3, 1e4)


def encode_world_info(info: dict[str, Any]) -> bytes:
    return _pack({"t": "winfo", "q": 0, **info})


def decode_world_info(data: bytes | bytearray) -> dict[str, Any]:
    """The world's description: ``n_robots``, ``rows``, ``cols``, ``cell_size_m``, ``camera``,
    ``physics_dt_s``
    (the fields of :class:`simworld.world.CameraInfo`), ``fiducials`` and ``time``."""
    d = _unpack_map(data, MAX_WORLD_BYTES)
    _tag(d, "winfo")
    out: dict[str, Any] = {"n_robots": _int(d, "n_robots", 1, MAX_AGENTS),
                           "rows": _int(d, "rows", 1, MAX_SIDE),
                           "cols": _int(d, "cols", 1, MAX_SIDE),
                           "cell_size_m": _float(d, "cell_size_m", 100.0),
                           "camera_hz": _float(d, "camera_hz", 1000.0),
                           "physics_dt_s": _float(d, "physics_dt_s", 1.0),
                           "time": _float(d, "time", 1e9)}
    if out["cell_size_m"] <= 0 or out["camera_hz"] <= 0 or out["physics_dt_s"] <= 0:
        raise Rejected("out_of_range", "cell_size_m, camera_hz and physics_dt_s must be positive")
    cam = d.get("camera")
    if not isinstance(cam, dict):
        raise Rejected("bad_field", "'camera' is not a map")
    c: dict[str, Any] = {}
    for k in ("eye_m", "target_m", "up"):
        c[k] = tuple(_floats([cam.get(k)], k, 1, 3, 1e4)[0])
    for k in ("fov_y_deg", "near_m", "far_m"):
        c[k] = _float(cam, k, 1e4)
    c["width_px"] = _int(cam, "width_px", 16, MAX_IMAGE_SIDE)
    c["height_px"] = _int(cam, "height_px", 16, MAX_IMAGE_SIDE)
    out["camera"] = c
    out["fiducials"] = _floats(d.get("fiducials"), "fiducials", None, 2, 1e4)
    return out


# -- the live view's wire format (issue 5) -----------------------------------------------------
#
# Telemetry for people, never read by an agent or by central: each agent's tables for the page
# (world model, policy, evaluation) and central's annotated camera picture. Same ``v`` / ``t`` /
# ``q`` header, own size limits; a bad one is counted by the view and dropped.

#: Largest agent-view message accepted (a 64x64 grid's tables fit: 11 bytes a cell).
MAX_VIEW_BYTES = 64 << 10
#: Most cells (``rows * cols``) an agent view may carry; a larger grid publishes no tables.
MAX_VIEW_CELLS = 64 * 64
#: Bound on every policy preference and evaluation in a view (float16 holds up to 65504).
MAX_VIEW_VALUE = 60000.0
#: Largest annotated camera picture accepted (JPEG with its header).
MAX_VIEW_CAMERA_BYTES = 1 << 20


@dataclass(frozen=True, eq=False)
class AgentView:
    """agent -> live view: what the page draws of one agent (DESIGN §9).

    ``model`` is ``uint8 [rows, cols]`` (0 unknown, 1 free, 2 obstacle), ``w`` the policy
    ``float32 [rows, cols, 4]`` (LEFT, RIGHT, UP, DOWN) and ``E`` the evaluation ``float32
    [rows, cols]`` of the leg the agent is on; on the wire the floats are float16 (the page
    draws, it does not learn). ``goal`` is ``(-1, -1)`` while the agent does not know it.
    """

    sender: int
    seq: int
    legs_done: int
    direction: int
    cell: tuple[int, int]
    goal: tuple[int, int]
    model: Any
    w: Any
    E: Any

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.model.shape[0]), int(self.model.shape[1]))


def _f16(a: Any) -> bytes:
    import numpy as np

    x = np.nan_to_num(np.asarray(a, dtype=np.float64), nan=0.0, posinf=MAX_VIEW_VALUE,
                      neginf=-MAX_VIEW_VALUE)
    return bytes(np.clip(x, -MAX_VIEW_VALUE, MAX_VIEW_VALUE).astype("<f2").tobytes())


def encode_view(view: AgentView) -> bytes:
    """msgpack bytes of ``view``; ValueError when the grid is beyond :data:`MAX_VIEW_CELLS`."""
    import numpy as np

    rows, cols = view.shape
    if rows * cols > MAX_VIEW_CELLS:
        raise ValueError(f"a {rows}x{cols} grid is beyond the view's {MAX_VIEW_CELLS} cells")
    model = np.asarray(view.model)
    w = np.asarray(view.w)
    e = np.asarray(view.E)
    if w.shape != (rows, cols, 4) or e.shape != (rows, cols):
        raise ValueError(f"view tables of shapes {model.shape}, {w.shape}, {e.shape} disagree")
    return _pack({"t": "view", "s": int(view.sender), "q": int(view.seq), "rows": rows,
                  "cols": cols, "leg": int(view.legs_done), "dir": int(view.direction),
                  "cell": [int(x) for x in view.cell], "goal": [int(x) for x in view.goal],
                  "model": np.clip(model, 0, 255).astype(np.uint8).tobytes(),
                  "w": _f16(w), "E": _f16(e)})


def _f16_table(d: Mapping[str, Any], k: str, shape: tuple[int, ...]) -> Any:
    import numpy as np

    raw = d.get(k)
    n = 1
    for x in shape:
        n *= x
    if not isinstance(raw, bytes) or len(raw) != 2 * n:
        raise Rejected("bad_field", f"{k!r} does not hold {n} float16 values")
    a = np.frombuffer(raw, dtype="<f2").astype(np.float32).reshape(shape)
    if not np.isfinite(a).all():
        raise Rejected("non_finite", k)
    if np.abs(a).max(initial=0.0) > MAX_VIEW_VALUE:
        raise Rejected("out_of_range", f"{k!r} beyond +-{MAX_VIEW_VALUE}")
    return a


def decode_view(data: bytes | bytearray, shape: tuple[int, int] | None = None,
                agents: int = MAX_AGENTS) -> AgentView:
    """Validate and decode an :class:`AgentView`; ``shape`` is the grid it must have."""
    import numpy as np

    d = _unpack_map(data, MAX_VIEW_BYTES)
    _tag(d, "view")
    sender = _int(d, "s", 0, agents - 1)
    seq = _int(d, "q", 0, MAX_SEQ)
    rows = _int(d, "rows", 1, MAX_SIDE)
    cols = _int(d, "cols", 1, MAX_SIDE)
    if rows * cols > MAX_VIEW_CELLS:
        raise Rejected("too_large", f"{rows}x{cols} cells > {MAX_VIEW_CELLS}")
    if shape is not None and (rows, cols) != tuple(shape):
        raise Rejected("out_of_range", f"a {rows}x{cols} view where {list(shape)} expected")
    grid = (rows, cols)
    legs_done = _int(d, "leg", 0, MAX_SEQ)
    direction = _int(d, "dir", 0, 1)
    cell = _cell(d, "cell", grid)
    goal = _cell(d, "goal", grid, allow_none=True)
    raw = d.get("model")
    if not isinstance(raw, bytes) or len(raw) != rows * cols:
        raise Rejected("bad_field", f"'model' does not hold {rows * cols} cells")
    model = np.frombuffer(raw, dtype=np.uint8).reshape(grid).copy()
    if int(model.max(initial=0)) > 2:
        raise Rejected("out_of_range", "'model' cells must be 0, 1 or 2")
    w = _f16_table(d, "w", (rows, cols, 4))
    e = _f16_table(d, "E", grid)
    return AgentView(sender, seq, legs_done, direction, cell, goal, model, w, e)


def encode_view_camera(seq: int, t_s: float, jpeg: bytes) -> bytes:
    """central -> live view: a JPEG of the camera with grid and tracked poses drawn on it."""
    return _pack({"t": "vcam", "q": int(seq), "time": float(t_s), "jpeg": bytes(jpeg)})


def decode_view_camera(data: bytes | bytearray) -> tuple[int, float, bytes]:
    """``(seq, t_s, jpeg)`` of an annotated camera picture."""
    d = _unpack_map(data, MAX_VIEW_CAMERA_BYTES)
    _tag(d, "vcam")
    seq = _int(d, "q", 0, MAX_SEQ)
    t = _float(d, "time", 1e9)
    jpeg = d.get("jpeg")
    if not isinstance(jpeg, bytes) or len(jpeg) < 4 or jpeg[:2] != b"\xff\xd8":
        raise Rejected("bad_field", "'jpeg' is not a JPEG image")
    return seq, t, jpeg


def as_dict(msg: Message) -> dict[str, Any]:
    return asdict(msg)


# -- key expressions ----------------------------------------------------------------------------

def check_fleet(fleet: str) -> str:
    """The fleet name, or ValueError: 1-64 letters, digits, ``_`` or ``-`` (no key wildcards)."""
    if not isinstance(fleet, str) or not _FLEET_RE.match(fleet):
        raise ValueError(f"fleet name must be 1-64 of [A-Za-z0-9_-], got {fleet!r}")
    return fleet


def _root(fleet: str) -> str:
    return f"dynafleet/{check_fleet(fleet)}"


def _agent_seg(agent: int | None) -> str:
    if agent is None:
        return "*"
    if type(agent) is not int or not 0 <= agent < MAX_AGENTS:
        raise ValueError(f"agent id must be in 0..{MAX_AGENTS - 1}, got {agent!r}")
    return str(agent)


def key_fleet_all(fleet: str) -> str:
    """Every key of one fleet (for monitors and hostile-input tests)."""
    return f"{_root(fleet)}/**"


def key_step(fleet: str, agent: int | None = None) -> str:
    """Step queries of ``agent`` (``None``: the wildcard central's queryable declares)."""
    return f"{_root(fleet)}/central/step/{_agent_seg(agent)}"


def key_hello(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/central/hello/{_agent_seg(agent)}"


def key_leave(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/central/leave/{_agent_seg(agent)}"


def key_status(fleet: str) -> str:
    return f"{_root(fleet)}/central/status"


def key_discovery(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/coop/discovery/{_agent_seg(agent)}"


def key_value(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/coop/value/{_agent_seg(agent)}"


def key_progress(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/progress/{_agent_seg(agent)}"


def key_alive_agent(fleet: str, agent: int | None = None) -> str:
    """Liveliness token of an agent process."""
    return f"{_root(fleet)}/alive/agent/{_agent_seg(agent)}"


def key_alive_central(fleet: str) -> str:
    return f"{_root(fleet)}/alive/central"


def key_estop(fleet: str) -> str:
    """The fleet's emergency-stop key (``dynafleet stop``; central's queryable), DESIGN §7."""
    return f"{_root(fleet)}/central/estop"


def key_world_info(fleet: str) -> str:
    """Queryable of the world process: robots, grid, camera, fiducials (DESIGN §7)."""
    return f"{_root(fleet)}/world/info"


def key_world_step(fleet: str) -> str:
    """Queryable of the world process: lock-step ``step dt`` / ``render`` with wheel commands."""
    return f"{_root(fleet)}/world/step"


def key_world_frames(fleet: str) -> str:
    """Camera frames the world publishes (raw RGB bytes with a shape header)."""
    return f"{_root(fleet)}/world/frames"


def key_world_wheels(fleet: str) -> str:
    """Wheel commands to the world (``put``), applied on arrival."""
    return f"{_root(fleet)}/world/wheels"


def key_world_poses(fleet: str) -> str:
    """Ground-truth poses: debug key, for tests and benchmarks only (DESIGN §7)."""
    return f"{_root(fleet)}/world/debug/poses"


def key_alive_world(fleet: str) -> str:
    return f"{_root(fleet)}/alive/world"


def key_view(fleet: str, agent: int | None = None) -> str:
    """An agent's tables for the live view (:class:`AgentView`, telemetry)."""
    return f"{_root(fleet)}/view/agent/{_agent_seg(agent)}"


def key_view_camera(fleet: str) -> str:
    """Central's annotated camera picture for the live view (physical executor)."""
    return f"{_root(fleet)}/view/camera"


def all_keys(fleet: str, agent: int) -> list[str]:
    """One concrete key of every kind (hostile-input tests publish and query on all of them)."""
    return [key_step(fleet, agent), key_hello(fleet, agent), key_leave(fleet, agent),
            key_status(fleet), key_discovery(fleet, agent), key_value(fleet, agent),
            key_progress(fleet, agent), key_view(fleet, agent), key_view_camera(fleet)]


def agent_of_key(key: str) -> int | None:
    """The agent id in the last segment of a per-agent key, or None when it is not one."""
    last = str(key).rsplit("/", 1)[-1]
    if not last.isdigit() or len(last) > 6:
        return None
    k = int(last)
    return k if k < MAX_AGENTS else None


__all__ = [
    "CENTRAL_ID", "MAX_AGENTS", "MAX_MESSAGE_BYTES", "REASONS", "SCHEMA_VERSION", "Ack", "Assign",
    "DiscoveryMsg", "EStop", "Hello", "Leave", "Message", "Progress", "Rejected", "Rejections",
    "SeenWindow",
    "Status", "StatusRequest", "StepReply", "StepRequest", "ValueMsg", "agent_of_key", "all_keys",
    "as_dict", "check_fleet", "decode", "encode", "key_alive_agent", "key_alive_central",
    "key_discovery", "key_fleet_all", "key_hello", "key_leave", "key_progress", "key_status",
    "key_step", "key_value", "MAX_FRAME_BYTES", "STEP_STATUSES", "WorldStep", "decode_frame",
    "decode_poses", "decode_wheels", "decode_world_info", "decode_world_state",
    "decode_world_step", "encode_frame", "encode_poses", "encode_wheels", "encode_world_info",
    "encode_world_state", "encode_world_step", "key_alive_world", "key_estop",
    "key_world_frames", "key_world_info", "key_world_poses", "key_world_step",
    "key_world_wheels", "AgentView", "MAX_VIEW_BYTES", "MAX_VIEW_CAMERA_BYTES", "MAX_VIEW_CELLS",
    "decode_view", "decode_view_camera", "encode_view", "encode_view_camera", "key_view",
    "key_view_camera",
]
