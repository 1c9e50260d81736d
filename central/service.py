"""The central process: step service, arbitration, start cells, fleet monitor (SPEC §1, §6, §8).

``dynafleet central --executor grid --maze FILE`` answers every agent's real step with
``moved`` / ``obstacle`` / ``blocked``, the resulting cell and whether it is the goal. The grid
executor answers instantly from the maze; conflicts go through
:func:`fleet.core.arbitration.arbitrate` with rank = agent id when the preset's escape rule
is ``retreat`` and no ranks for ``paper``.

Exactly once: every step carries ``(agent, seq)``. Central executes ``seq == last + 1`` from the
cell it has on record, replays its stored answer for ``seq == last`` (a retry after a lost reply)
and refuses anything else, telling the agent what it has on record. Every executed step, join,
leave and freed cell is appended to a journal file (flushed per line); a restarted central replays
the journal and continues where it was, so no step is lost or done twice.

Agents never read the maze: they ask central (``hello``) for the grid size and their start cell.
The monitor watches each agent's liveliness token and takes a dead agent off the floor after a
grace period; an agent that has finished its trials leaves the floor itself. ``status`` answers
per-agent leg, counters and central's own counters. Every received message is validated
(:mod:`fleet.wire.messages`); a bad one is counted and dropped.

``dynafleet central --executor physical --agents N`` (SPEC §7) is not given the maze: it drives
the world process (:mod:`simworld.process`) in lock-step through
:class:`central.physical.zenoh_world.ZenohWorld` and answers steps with
:class:`central.physical.executor.PhysicalExecutor` (camera, tracking, cell vision, control).
A step that starts a move is *held* (its query is answered when the move ends; a retry of the
same seq joins the held ones), so agents need no new status. ``dynafleet stop`` raises or
releases the emergency stop on the fleet's stop key (:mod:`fleet.stop`).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

from fleet.core.arbitration import Request, arbitrate
from fleet.core.grid import Cell, Outcome, step_cell
from fleet.core.learner import PRESETS, BlockReason
from fleet.core.maze import Maze, MazeError, load_maze
from fleet.wire import messages as m
from fleet.wire.session import CLOSE_TIMEOUT_S, exit_watchdog, stop_on_signals, undeclare_all

EXECUTORS = ("grid", "physical")


class _Held(bytes):
    """The type of :data:`HELD`."""


#: A handler's answer meaning "the query is held; it is answered (and dropped) later".
HELD = _Held()


@dataclass(frozen=True)
class CentralConfig:
    """Everything one central process needs."""

    maze: Path | None
    """Maze file of the grid executor (only central reads it); none for ``physical``."""
    fleet: str = "dynafleet"
    """Fleet name: the key prefix ``dynafleet/<fleet>/``."""
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    """Router endpoints to connect to."""
    zenoh_config: Path | None = None
    """A zenoh JSON5 file merged under the defaults (credentials, TLS, ...)."""
    preset: str = "default"
    """Learner preset of the fleet: its escape rule decides the arbitration ranks."""
    agents: int | None = None
    """Fleet size; default: the number of starts in the maze."""
    journal: Path | None = None
    """Exactly-once journal; replayed at start when it exists."""
    grace_s: float = 1.0
    """A dead agent's cell is freed this long after its liveliness token went away."""
    executor: str = "grid"
    status_file: Path | None = None
    """Final status written here (JSON) at exit."""
    lease_ms: int = 2000
    link: str = "ideal"
    """Physical executor: the radio link model, ``radio`` or ``ideal``."""
    camera_hz: float | None = None
    """Physical executor: camera rate (default: the world's)."""
    cruise_wheel_rad_s: float = 16.0
    """Physical executor: the controller's cruise wheel speed."""
    world_wait_s: float = 60.0
    """Physical executor: how long to wait for the world process at start."""
    record: Path | None = None
    """Physical executor: write annotated camera frames and ``run.gif`` into this directory."""
    view: str | None = None
    """Serve the live web view on ``HOST:PORT`` (loopback unless told)."""
    view_remote: bool = False

    def __post_init__(self) -> None:
        m.check_fleet(self.fleet)
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.executor not in EXECUTORS:
            raise ValueError(f"central's executor {self.executor!r} is not available here; "
                             f"use one of {', '.join(EXECUTORS)}")
        if self.executor == "grid" and self.maze is None:
            raise ValueError("the grid executor needs --maze FILE")
        if self.executor == "physical" and self.agents is None:
            raise ValueError("the physical executor needs --agents N")
        if self.link not in ("radio", "ideal"):
            raise ValueError(f"link must be radio or ideal, got {self.link!r}")
        if not (0.5 <= self.cruise_wheel_rad_s <= 20.0):
            raise ValueError(f"cruise must be in [0.5, 20] rad/s, got {self.cruise_wheel_rad_s}")
        if not 0.0 <= self.grace_s <= 3600.0:
            raise ValueError(f"grace_s must be in [0, 3600], got {self.grace_s}")


@dataclass
class AgentRecord:
    """What central knows of one agent."""

    start: Cell
    cell: Cell
    last_seq: int = 0
    last_reply: m.StepReply | None = None
    on_floor: bool = False
    finished: bool = False
    joined: bool = False
    executed: int = 0
    replayed: int = 0
    refused: int = 0
    freed: int = 0
    progress: dict[str, Any] = field(default_factory=dict)


class StepService:
    """Central's state machine, free of zenoh: hello, step, leave, free, status, journal."""

    def __init__(self, maze: Maze, agents: int, rank: dict[int, int] | None,
                 journal: Path | None = None) -> None:
        if not 1 <= agents <= len(maze.starts):
            raise MazeError(f"maze {maze.name} has {len(maze.starts)} starts, not {agents}")
        self.maze = maze
        self.grid_shape = (maze.rows, maze.cols)
        self.n_agents = agents
        self.rank = rank
        self.records = {k: AgentRecord(maze.starts[k], maze.starts[k]) for k in range(agents)}
        self.lock = threading.Lock()
        self.counters: dict[str, int] = {"executed": 0, "replayed": 0, "refused": 0,
                                         "journal_replayed": 0}
        self._journal: IO[str] | None = None
        if journal is not None:
            if journal.exists():
                self._replay(journal)
            self._journal = open(journal, "a", encoding="utf-8")  # noqa: SIM115

    # -- journal --------------------------------------------------------------------------------
    def _log(self, entry: dict[str, Any]) -> None:
        if self._journal is not None:
            self._journal.write(json.dumps(entry, separators=(",", ":")) + "\n")
            self._journal.flush()  # in the OS before the answer leaves: survives kill -9

    def _replay(self, path: Path) -> None:
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                e = json.loads(line)
                rec = self.records[int(e["a"])]
            except (ValueError, KeyError, TypeError):
                continue  # a torn last line of a crash: that step was never answered
            kind = e.get("e")
            if kind == "step":
                reply = m.StepReply(m.CENTRAL_ID, int(e["q"]), int(e["a"]), int(e["o"]),
                                    (int(e["c"][0]), int(e["c"][1])), bool(e["g"]), int(e["r"]),
                                    bool(e["y"]))
                rec.cell, rec.last_seq, rec.last_reply = reply.cell, reply.seq, reply
                rec.executed += 1
                self.counters["executed"] += 1
                self.counters["journal_replayed"] += 1
            elif kind == "join":
                rec.cell = (int(e["c"][0]), int(e["c"][1]))
                if "s" in e:  # the physical executor's start, as tracked when it first joined
                    rec.start = (int(e["s"][0]), int(e["s"][1]))
                rec.last_seq = max(rec.last_seq, int(e.get("q", 0)))
                rec.on_floor, rec.joined, rec.finished = True, True, False
            elif kind == "leave":
                rec.on_floor, rec.finished = False, True
            elif kind == "free":
                rec.on_floor = False
                rec.freed += 1

    def close(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None

    # -- requests -------------------------------------------------------------------------------
    def hello(self, msg: m.Hello) -> m.Assign:
        with self.lock:
            rec = self.records[msg.sender]
            if (msg.resume and msg.seq > rec.last_seq and msg.cell != (-1, -1)
                    and not self.maze.is_obstacle(msg.cell)):
                # Central lost its record (no journal): take the agent's checkpoint as truth.
                rec.cell, rec.last_seq, rec.last_reply = msg.cell, msg.seq, None
            rec.on_floor, rec.joined, rec.finished = True, True, False
            self._log({"e": "join", "a": msg.sender, "c": list(rec.cell), "q": rec.last_seq})
            return m.Assign(m.CENTRAL_ID, msg.seq, msg.sender, self.maze.rows, self.maze.cols,
                            rec.start, rec.cell, rec.last_seq, self.n_agents)

    def _refuse(self, rec: AgentRecord, k: int, seq: int, status: str) -> m.StepReply:
        rec.refused += 1
        self.counters["refused"] += 1
        return m.StepReply(m.CENTRAL_ID, seq, k, int(Outcome.BLOCKED), rec.cell, False,
                           int(BlockReason.ROBOT_AHEAD), True, status, rec.last_seq)

    def _unknown_or_replay(self, rec: AgentRecord, k: int, seq: int) -> m.StepReply | None:
        """Refuse an agent that has not joined; replay the answer to a retried step. (Lock held.)"""
        if not rec.joined:
            return self._refuse(rec, k, seq, "unknown_agent")
        if seq == rec.last_seq and rec.last_reply is not None:
            rec.replayed += 1
            self.counters["replayed"] += 1
            return rec.last_reply
        return None

    def step(self, msg: m.StepRequest) -> m.StepReply:
        k = msg.sender
        with self.lock:
            rec = self.records[k]
            early = self._unknown_or_replay(rec, k, msg.seq)
            if early is not None:
                return early
            if msg.seq != rec.last_seq + 1:
                return self._refuse(rec, k, msg.seq, "stale")
            if msg.cell != rec.cell:
                return self._refuse(rec, k, msg.seq, "wrong_cell")
            if not rec.on_floor:  # freed while it hung, or told to leave by someone else
                rec.on_floor, rec.finished = True, False
                self._log({"e": "join", "a": k, "c": list(rec.cell), "q": rec.last_seq})
            target = step_cell(rec.cell, msg.action)
            reason, must_yield, is_goal = BlockReason.ROBOT_AHEAD, True, False
            if self.maze.is_obstacle(target):
                outcome, cell = Outcome.OBSTACLE, rec.cell
            else:
                positions = {j: r.cell for j, r in self.records.items() if r.on_floor}
                v = arbitrate([Request(k, rec.cell, target)], positions, rank=self.rank)[k]
                if v.granted:
                    outcome, cell, is_goal = Outcome.MOVED, target, target == self.maze.goal
                else:
                    assert v.reason is not None
                    outcome, cell = Outcome.BLOCKED, rec.cell
                    reason, must_yield = v.reason, v.must_yield
            reply = m.StepReply(m.CENTRAL_ID, msg.seq, k, int(outcome), cell, is_goal,
                                int(reason), must_yield)
            self._log({"e": "step", "a": k, "q": msg.seq, "o": int(outcome), "c": list(cell),
                       "g": is_goal, "r": int(reason), "y": must_yield})
            rec.cell, rec.last_seq, rec.last_reply = cell, msg.seq, reply
            rec.executed += 1
            self.counters["executed"] += 1
            return reply

    def leave(self, k: int) -> None:
        with self.lock:
            rec = self.records[k]
            if rec.on_floor or not rec.finished:
                rec.on_floor, rec.finished = False, True
                self._log({"e": "leave", "a": k})

    def free(self, k: int) -> bool:
        """Take a dead agent off the floor (its record stays, for a resumed agent)."""
        with self.lock:
            rec = self.records[k]
            if not rec.on_floor:
                return False
            rec.on_floor = False
            rec.freed += 1
            self._log({"e": "free", "a": k})
            return True

    def on_floor(self) -> list[int]:
        with self.lock:
            return [k for k, r in self.records.items() if r.on_floor]

    def set_progress(self, k: int, progress: dict[str, Any]) -> None:
        with self.lock:
            self.records[k].progress = progress

    def status(self, rejected: dict[str, int], alive: set[int]) -> dict[str, Any]:
        with self.lock:
            agents = {}
            for k, r in self.records.items():
                agents[k] = {"cell": list(r.cell), "start": list(r.start), "on_floor": r.on_floor,
                             "finished": r.finished, "joined": r.joined, "alive": k in alive,
                             "last_seq": r.last_seq, "executed": r.executed,
                             "replayed": r.replayed, "refused": r.refused, "freed": r.freed,
                             "legs_done": int(r.progress.get("legs_done", 0)),
                             "leg_steps": int(r.progress.get("leg_steps", 0)),
                             "progress": r.progress}
            counters = dict(self.counters)
            counters.update({f"rejected_{k}": v for k, v in rejected.items()})
            counters["rejected"] = sum(rejected.values())
            return {"agents": agents, "counters": counters}


def rank_for(preset: str, agents: int) -> dict[int, int] | None:
    """Rank = agent id for the ``retreat`` escape rule; none for the paper's rule."""
    return None if PRESETS[preset].escape == "paper" else {k: k for k in range(agents)}


class CentralNode:
    """The zenoh side of central: queryables, subscribers, liveliness monitor."""

    def __init__(self, config: CentralConfig, session: Any, service: StepService) -> None:
        import zenoh

        self._zenoh = zenoh
        self.config = config
        self.session = session
        self.service = service
        self.rejections = m.Rejections()
        self.fleet = config.fleet
        self.alive: set[int] = set()
        self.dead_since: dict[int, float] = {}
        self._alive_lock = threading.Lock()
        self._status_seq = 0
        self.shape = service.grid_shape
        f = config.fleet
        self._decls = [
            session.declare_queryable(m.key_step(f), self._guard(self._on_step)),
            session.declare_queryable(m.key_hello(f), self._guard(self._on_hello)),
            session.declare_queryable(m.key_leave(f), self._guard(self._on_leave)),
            session.declare_queryable(m.key_status(f), self._guard(self._on_status)),
            session.declare_subscriber(m.key_progress(f), self._on_progress),
            session.liveliness().declare_subscriber(m.key_alive_agent(f), self._on_alive,
                                                    history=True),
        ]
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

    def _decode_keyed(self, query: Any, expect: type) -> m.Message:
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
        return m.encode(self.service.step(msg))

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
            if now - since >= self.config.grace_s and self.service.free(k):
                freed.append(k)
        return freed

    def close(self) -> None:
        undeclare_all(*self._decls, self._token)


def main(config: CentralConfig, stop: threading.Event | None = None,
         install_signals: bool = True) -> int:
    """Run central until SIGTERM/SIGINT (or ``stop`` is set). Returns the exit code."""
    if config.executor == "physical":
        return main_physical(config, stop, install_signals)
    import zenoh

    from fleet.wire.session import client_config

    assert config.maze is not None
    maze = load_maze(config.maze)
    agents = config.agents if config.agents is not None else len(maze.starts)
    service = StepService(maze, agents, rank_for(config.preset, agents), config.journal)
    stop = stop_on_signals(stop, install_signals)
    conf = client_config(list(config.connect), config.zenoh_config, config.lease_ms)
    node: CentralNode | None = None

    def write_status() -> None:
        if config.status_file is not None:
            alive = node.alive if node is not None else set()
            rej = node.rejections.snapshot() if node is not None else {}
            st = service.status(rej, alive)
            tmp = config.status_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(st, indent=1, default=str), encoding="utf-8")
            tmp.replace(config.status_file)

    try:
        with zenoh.open(conf) as session:
            node = CentralNode(config, session, service)
            print(f"central: fleet {config.fleet!r}, maze {maze.name} {maze.rows}x{maze.cols}, "
                  f"{agents} agents, journal replayed "
                  f"{service.counters['journal_replayed']} steps", flush=True)
            live = None
            if config.view is not None:
                from fleet.view.live import LiveView

                live = LiveView(session, config.fleet, config.view, maze=maze, agents=agents,
                                allow_remote=config.view_remote).start()
                print(f"central: live view at {live.url}", flush=True)
            started = time.monotonic()
            try:
                while not stop.wait(0.05):
                    for k in node.sweep(started):
                        print(f"central: agent {k} is gone, its cell is free", flush=True)
            finally:
                if live is not None:
                    live.close()
            node.close()
            write_status()
            service.close()
            if install_signals:  # journal and status are on disk: never hang in close
                exit_watchdog(0, CLOSE_TIMEOUT_S)
    finally:
        service.close()
    return 0


# ------------------------------------------------------------------------ physical executor


@dataclass
class _HeldQuery:
    query: Any
    t: float


class PhysicalStepService(StepService):
    """The step service over a :class:`~central.physical.executor.PhysicalExecutor` (SPEC §7).

    Central is not given the maze: the grid comes from the world's survey, obstacles from cell
    vision and each agent's start cell from tracking. Exactly-once is the grid service's rule
    (``seq == last + 1`` executes, ``seq == last`` replays, anything else is refused), with one
    more state: a step whose move is in flight. Its query (and every retry of the same seq) is
    *held* and answered when the move ends; the answer is journaled before it is sent, and from
    then on replayed. The executor is touched only by :meth:`pump` (central's loop thread);
    zenoh callbacks only queue work, so a callback never waits on the world.
    """

    #: Held queries kept per in-flight step (older ones have timed out at the agent).
    MAX_HELD = 4

    def __init__(self, executor: Any, agents: int, journal: Path | None = None) -> None:
        if not 1 <= agents <= executor.n:
            raise MazeError(f"the world has {executor.n} robots, not {agents}")
        self.executor = executor
        self.maze = None  # type: ignore[assignment]
        self.grid_shape = (executor.frame.rows, executor.frame.cols)
        self.n_agents = agents
        self.rank = executor.rank
        starts = executor.positions()
        self.records = {k: AgentRecord(starts[k], starts[k]) for k in range(agents)}
        self.lock = threading.Lock()
        self.counters = {"executed": 0, "replayed": 0, "refused": 0, "journal_replayed": 0,
                         "held": 0, "held_dropped": 0, "estop_requests": 0}
        self._inflight: dict[int, int] = {}
        self._submit: list[tuple[int, int, int]] = []
        self._held: dict[tuple[int, int], list[_HeldQuery]] = {}
        self._estop: list[tuple[bool, str]] = []
        self._lift: list[int] = []
        self._journal = None
        if journal is not None:
            if journal.exists():
                self._replay(journal)
                self._home_after_restart(starts)
            self._journal = open(journal, "a", encoding="utf-8")  # noqa: SIM115

    def _home_after_restart(self, seen: dict[int, Cell]) -> None:
        """A robot seen away from the cell of its last answered step was moving when the last
        central died: that step was never answered, so the robot goes back to its cell first."""
        for k, rec in self.records.items():
            if not rec.joined or rec.finished or seen[k] == rec.cell:
                continue
            try:
                self.executor.home(k, rec.cell)
            except ValueError as exc:
                print(f"central: robot {k} seen in {seen[k]}, on record in {rec.cell}: "
                      f"cannot home it ({exc})", file=sys.stderr, flush=True)
                continue
            self.counters["homed"] = self.counters.get("homed", 0) + 1
            print(f"central: robot {k} seen in {seen[k]} but on record in {rec.cell} (a move "
                  f"was in flight): driving it back", flush=True)

    def _free(self, cell: Cell) -> bool:
        r, c = cell
        rows, cols = self.grid_shape
        return 0 <= r < rows and 0 <= c < cols and not bool(self.executor.obstacles[r, c])

    def hello(self, msg: m.Hello) -> m.Assign:
        with self.lock:
            rec = self.records[msg.sender]
            rec.on_floor, rec.joined, rec.finished = True, True, False
            self._log({"e": "join", "a": msg.sender, "c": list(rec.cell), "q": rec.last_seq,
                       "s": list(rec.start)})
            return m.Assign(m.CENTRAL_ID, msg.seq, msg.sender, self.grid_shape[0],
                            self.grid_shape[1], rec.start, rec.cell, rec.last_seq,
                            self.n_agents)

    def step_or_hold(self, msg: m.StepRequest, query: Any) -> m.StepReply | None:
        """The answer now, or None when ``query`` is held until the move is done."""
        k = msg.sender
        with self.lock:
            rec = self.records[k]
            early = self._unknown_or_replay(rec, k, msg.seq)
            if early is not None:
                return early
            if self._inflight.get(k) != msg.seq:
                if msg.seq != rec.last_seq + 1 or k in self._inflight:
                    return self._refuse(rec, k, msg.seq, "stale")
                if msg.cell != rec.cell:
                    return self._refuse(rec, k, msg.seq, "wrong_cell")
                if not rec.on_floor:
                    rec.on_floor, rec.finished = True, False
                    self._log({"e": "join", "a": k, "c": list(rec.cell), "q": rec.last_seq,
                               "s": list(rec.start)})
                self._inflight[k] = msg.seq
                self._submit.append((k, msg.action, msg.seq))
            held = self._held.setdefault((k, msg.seq), [])
            held.append(_HeldQuery(query, time.monotonic()))
            self.counters["held"] += 1
            dropped = held[:-self.MAX_HELD]
            del held[:-self.MAX_HELD]
            self.counters["held_dropped"] += len(dropped)
        for h in dropped:
            _drop(h.query)
        return None

    def leave(self, k: int) -> None:
        """The agent has finished: off the floor, and its robot lifted away (by the loop)."""
        super().leave(k)
        with self.lock:
            self._lift.append(k)

    def request_estop(self, on: bool, source: str) -> None:
        with self.lock:
            self._estop.append((on, source))
            self.counters["estop_requests"] += 1

    def busy(self) -> bool:
        with self.lock:
            return bool(self._inflight or self._submit)

    def pump(self, dt_s: float) -> list[tuple[Any, bytes]]:
        """Loop thread: submit, answer at once what needs no time, advance the executor
        ``dt_s`` if a robot moves (or the fleet is held by an emergency stop), finish the steps
        that ended.

        Returns the held queries to answer, with their answers (sent by the caller, outside the
        lock).
        """
        ex = self.executor
        with self.lock:
            submit, self._submit = self._submit, []
            estop, self._estop = self._estop, []
            lift, self._lift = self._lift, []
        for k in lift:
            if k in ex.lifted:
                continue
            try:
                ex.lift(k)
            except ValueError:  # still moving: try again on the next pump
                with self.lock:
                    self._lift.append(k)
        for on, source in estop:
            ex.estop(on, source)
        for k, action, seq in submit:
            try:
                ex.submit(k, action, seq)
            except ValueError as exc:  # cannot happen with one step in flight per agent
                print(f"central: step {seq} of agent {k} not submitted: {exc}", file=sys.stderr)
                with self.lock:
                    self._inflight.pop(k, None)
        # Immediate answers (obstacle, robot ahead) first, without moving time; a camera frame
        # only when a robot is moving or the fleet is held by an emergency stop (time goes on,
        # the robots stay still): an obstacle answer never waits for a frame.
        results = ex.advance(0.0)
        if dt_s > 0.0 and (ex.moving or ex.estopped):
            results += ex.advance(dt_s)
        out: list[tuple[Any, bytes]] = []
        with self.lock:
            for r in results:
                rec = self.records.get(r.agent)
                if rec is None or self._inflight.get(r.agent) != r.seq:
                    continue
                del self._inflight[r.agent]
                reason = r.reason if r.reason is not None else BlockReason.ROBOT_AHEAD
                reply = m.StepReply(m.CENTRAL_ID, r.seq, r.agent, int(r.outcome), r.cell,
                                    bool(r.is_goal), int(reason), bool(r.must_yield))
                self._log({"e": "step", "a": r.agent, "q": r.seq, "o": int(r.outcome),
                           "c": list(r.cell), "g": bool(r.is_goal), "r": int(reason),
                           "y": bool(r.must_yield)})
                rec.cell, rec.last_seq, rec.last_reply = r.cell, r.seq, reply
                rec.executed += 1
                self.counters["executed"] += 1
                data = m.encode(reply)
                for h in self._held.pop((r.agent, r.seq), []):
                    out.append((h.query, data))
        return out

    def release_held(self) -> None:
        """Drop every held query (at exit): the agents retry against the next central."""
        with self.lock:
            held, self._held = self._held, {}
        for hs in held.values():
            for h in hs:
                _drop(h.query)


def _drop(query: Any) -> None:
    try:
        query.drop()
    except Exception:
        pass


class PhysicalCentralNode(CentralNode):
    """Central's zenoh side for the physical executor: held step queries and the e-stop key."""

    service: PhysicalStepService

    def __init__(self, config: CentralConfig, session: Any,
                 service: PhysicalStepService) -> None:
        super().__init__(config, session, service)
        self._decls.append(session.declare_queryable(m.key_estop(config.fleet),
                                                     self._guard(self._on_estop)))

    def _on_step(self, query: Any) -> bytes:
        msg = self._decode_keyed(query, m.StepRequest)
        assert isinstance(msg, m.StepRequest)
        reply = self.service.step_or_hold(msg, query)
        return HELD if reply is None else m.encode(reply)

    def _on_estop(self, query: Any) -> bytes:
        msg = m.decode(self._payload(query), m.EStop, agents=self.service.n_agents)
        assert isinstance(msg, m.EStop)
        self.service.request_estop(msg.on, msg.source)
        print(f"central: emergency stop {'raised' if msg.on else 'released'} by "
              f"{msg.source!r}", flush=True)
        return m.encode(m.Ack(m.CENTRAL_ID, msg.seq, 0))


def answer(replies: list[tuple[Any, bytes]]) -> None:
    """Send the answers of held queries and drop them (an expired query is simply dropped)."""
    for query, data in replies:
        try:
            query.reply(query.key_expr, data)
        except Exception:
            pass
        finally:
            _drop(query)


def main_physical(config: CentralConfig, stop: threading.Event | None = None,
                  install_signals: bool = True) -> int:
    """``central --executor physical``: the world over zenoh, tracked by camera (SPEC §7)."""
    import zenoh

    from central.physical.control import drive_config, max_safe_cruise_rad_s
    from central.physical.executor import PhysicalExecutor
    from central.physical.radio import control_rate_hz
    from central.physical.zenoh_world import WorldUnavailable, ZenohWorld
    from fleet.core.robot import WHEEL_RADIUS_M
    from fleet.wire.session import client_config

    assert config.agents is not None
    stop = stop_on_signals(stop, install_signals)
    conf = client_config(list(config.connect), config.zenoh_config, config.lease_ms)
    service: PhysicalStepService | None = None
    node: PhysicalCentralNode | None = None
    rc = 0
    try:
        with zenoh.open(conf) as session:
            src = ZenohWorld(session, config.fleet, wait_s=config.world_wait_s)
            hz = config.camera_hz or src.camera_hz
            period = 1.0 / hz
            if config.link == "radio":
                period = max(period, 1.0 / control_rate_hz(src.n_robots))
            cruise = min(config.cruise_wheel_rad_s,
                         max_safe_cruise_rad_s(src.frame.cell_size_m, period, WHEEL_RADIUS_M))
            if cruise < config.cruise_wheel_rad_s:
                print(f"central: cruise {config.cruise_wheel_rad_s:g} rad/s is too fast for a "
                      f"command every {period:.3f} s (link {config.link}, {src.n_robots} "
                      f"robots): driving at {cruise:.2f} rad/s", flush=True)
            ex = PhysicalExecutor(
                src, src.n_robots, src.frame.cell_size_m,
                rank=rank_for(config.preset, src.n_robots), link=config.link,
                camera_rate_hz=hz,
                controller=drive_config(cruise, period, WHEEL_RADIUS_M))
            service = PhysicalStepService(ex, config.agents, config.journal)
            node = PhysicalCentralNode(config, session, service)
            recorder = None
            if config.record is not None:
                from central.physical.recorder import FrameRecorder

                recorder = FrameRecorder(config.record)
            live = None
            if config.view is not None:
                from fleet.view.live import LiveView

                live = LiveView(session, config.fleet, config.view, shape=service.grid_shape,
                                agents=config.agents, executor="physical",
                                allow_remote=config.view_remote).start()
                print(f"central: live view at {live.url}", flush=True)
            from central.physical.camera_feed import CameraFeed

            feed = CameraFeed(session, config.fleet,
                              sink=None if live is None else live.state.set_camera)
            print(f"central: fleet {config.fleet!r}, physical executor, grid "
                  f"{service.grid_shape[0]}x{service.grid_shape[1]}, {config.agents} agents, "
                  f"starts {[r.start for r in service.records.values()]}, goal {ex.goal}, "
                  f"link {config.link}, {hz:g} Hz", flush=True)
            started = time.monotonic()
            last_sweep = 0.0
            fp = 1.0 / hz
            while not stop.is_set():
                busy = service.busy() or ex.estopped or ex.moving
                try:
                    answer(service.pump(fp))  # a frame only if a robot moves or is held
                    if recorder is not None and busy:
                        recorder.maybe_record(ex)
                    if busy:
                        feed.maybe_publish(ex)
                except WorldUnavailable as exc:
                    print(f"central: {exc}; stopping", file=sys.stderr, flush=True)
                    rc = 1
                    break
                if not busy:
                    stop.wait(0.002)
                if time.monotonic() - last_sweep > 0.05:
                    last_sweep = time.monotonic()
                    for k in node.sweep(started):
                        print(f"central: agent {k} is gone, its cell is free", flush=True)
            feed.close()
            if live is not None:
                live.close()
            st = ex.stats()
            print(f"central: {st.moves} moves, {st.frames} frames, sim {st.sim_time_s:.1f} s, "
                  f"sim speed {st.sim_speed:.2f}x, {st.estops} e-stops, {st.timeouts} move "
                  f"timeouts, {st.lost_reports} lost, {st.guard_stops} guard stops, "
                  f"{st.blocked_answers} blocked, min distance {st.min_distance_m:.3f} m",
                  flush=True)
            with service.lock:
                service.counters.update({"moves": st.moves, "move_timeouts": st.timeouts,
                                         "lost_reports": st.lost_reports,
                                         "guard_stops": st.guard_stops, "frames": st.frames,
                                         "homings": st.homings,
                                         # Closest two robots came (ground truth), mm.
                                         "min_distance_mm": (int(st.min_distance_m * 1000)
                                                             if math.isfinite(st.min_distance_m)
                                                             else -1)})
            service.release_held()
            node.close()
            if config.status_file is not None:
                st_all = service.status(node.rejections.snapshot(), set(node.alive))
                tmp = config.status_file.with_suffix(".tmp")
                tmp.write_text(json.dumps(st_all, indent=1, default=str), encoding="utf-8")
                tmp.replace(config.status_file)
            service.close()
            if recorder is not None:  # last: results first, pictures after
                try:
                    for path in recorder.write(ex):
                        print(f"central: wrote {path}", flush=True)
                except (OSError, ValueError) as exc:  # a figure is never worth the results
                    print(f"central: could not write the camera frames: {exc}",
                          file=sys.stderr, flush=True)
            if install_signals:
                exit_watchdog(rc, CLOSE_TIMEOUT_S)
    finally:
        if service is not None:
            service.close()
    return rc


def cli_main(argv: list[str]) -> int:
    from fleet.options import Parser, UsageError, non_negative_int
    from fleet.wire.session import check_endpoint

    p = Parser(prog="dynafleet central", description="The central process (grid or physical "
               "executor).")
    p.add_argument("--maze", default=None, help="maze file (grid executor only)")
    p.add_argument("--executor", default="grid", choices=list(EXECUTORS))
    p.add_argument("--link", default="ideal", choices=["ideal", "radio"],
                   help="physical: radio link model")
    p.add_argument("--camera-hz", type=float, default=None, help="physical: camera rate "
                   "(default: the world's)")
    p.add_argument("--cruise", type=float, default=16.0,
                   help="physical: cruise wheel speed, rad/s (16: 0.4 m/s)")
    p.add_argument("--fleet", default="dynafleet", help="fleet name (key prefix)")
    p.add_argument("--router", action="append", default=None,
                   help="router endpoint to connect to (repeatable), default tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-config", default=None, help="zenoh JSON5 config file to merge")
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--agents", type=non_negative_int, default=None)
    p.add_argument("--journal", default=None, help="exactly-once journal file")
    p.add_argument("--grace", type=float, default=1.0, help="seconds before freeing a dead "
                   "agent's cell")
    p.add_argument("--status-file", default=None)
    p.add_argument("--record", default=None, metavar="DIR",
                   help="physical: write annotated camera frames and run.gif into DIR")
    p.add_argument("--view", default=None, metavar="HOST:PORT",
                   help="serve the live web view, e.g. 127.0.0.1:8080")
    p.add_argument("--view-remote", action="store_true",
                   help="allow --view on a non-loopback address")
    a = p.parse_args(argv)
    try:
        connect = tuple(check_endpoint(e) for e in (a.router or ["tcp/127.0.0.1:7447"]))
        config = CentralConfig(
            maze=Path(a.maze) if a.maze else None, fleet=a.fleet, connect=connect,
            zenoh_config=Path(a.zenoh_config) if a.zenoh_config else None, preset=a.preset,
            agents=a.agents or None, journal=Path(a.journal) if a.journal else None,
            grace_s=a.grace, status_file=Path(a.status_file) if a.status_file else None,
            executor=a.executor, link=a.link, camera_hz=a.camera_hz,
            cruise_wheel_rad_s=a.cruise, record=Path(a.record) if a.record else None,
            view=a.view, view_remote=a.view_remote)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if a.maze is not None and not Path(a.maze).exists():
        raise MazeError(f"{a.maze}: no such maze file")
    return main(config)
