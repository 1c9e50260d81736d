"""One robot agent as its own process over Zenoh (SPEC §1, §3-6, §8).

``dynafleet agent --id K ...`` runs the learner of :mod:`fleet.learner` exactly as
:func:`fleet.sim.run_fleet` drives it, one real step at a time:

    decide -> central answers the step -> observe -> publish -> merge what arrived -> plan

* The agent never reads the maze: it asks central (``hello``) for the grid size and its start.
* Real steps are exactly-once: each carries ``(agent, seq)``; a lost request or reply is retried
  with exponential backoff and central replays its answer. While central is gone the agent pauses
  its real steps and keeps learning alone (hypothetical steps on its own model), then resumes.
* It publishes its discoveries and policy values and merges those of the others, each validated
  (:mod:`fleet.messages`); a bad one is counted by reason and dropped, never reaching a table.
  With the network down it simply learns alone (seed1 §2.3).
* It checkpoints tables, model, counters, seq and the rng state atomically (write, fsync,
  rename) every K real steps, at the end of every leg and on SIGTERM/SIGINT; ``--resume``
  continues from the checkpoint.
"""

from __future__ import annotations

import json
import os
import random
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from fleet import messages as m
from fleet.grid import Outcome, on_grid, step_cell
from fleet.learner import (
    PRESETS,
    BlockReason,
    Discovery,
    DiscoveryKind,
    DynaAgent,
    DynaQAgent,
    LearnerConfig,
    LegStats,
    Message,
    agent_rng,
    make_agent,
)
from fleet.transport import (
    LossSpec,
    LossyLink,
    client_config,
    loss_rng,
    stop_on_signals,
    undeclare_all,
)

Agent = DynaAgent | DynaQAgent
CHANNEL_STEP, CHANNEL_DISCOVERY, CHANNEL_VALUE = 0, 1, 2
EXIT_OK, EXIT_STOPPED, EXIT_UNFINISHED = 0, 3, 4


@dataclass(frozen=True)
class AgentConfig:
    """Everything one agent process needs (the maze is not part of it)."""

    agent_id: int
    trials: int
    """Legs to complete (one leg = one trial of seed2, half a trial of seed1)."""
    fleet: str = "dynafleet"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_config: Path | None = None
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    seed: int = 0
    run: int = 0
    coop_loss: LossSpec = field(default_factory=LossSpec)
    """Loss, delay and duplication of the cooperation channels (discovery and value)."""
    step_loss: float = 0.0
    """Probability of losing a step request, and independently its reply."""
    checkpoint: Path | None = None
    checkpoint_every: int = 200
    """Real steps between checkpoints (0: only at leg ends and on SIGTERM)."""
    resume: bool = False
    result: Path | None = None
    """Where the final JSON (legs and counters) is written."""
    tables: Path | None = None
    """Where the final tables (``E``, ``w``, model, first-goal snapshot) are written, in the
    experiment's ``tables/*.npz`` format (for ``dynafleet plot``)."""
    max_decisions_per_leg: int = 100_000
    step_timeout_s: float = 1.0
    backoff_min_s: float = 0.001
    backoff_max_s: float = 0.2
    progress_period_s: float = 0.25
    view_period_s: float = 0.5
    """Seconds between publications of the tables for the live view (and one at every leg
    end and at the finish); 0: at leg ends and the finish only."""
    lease_ms: int = 2000

    def __post_init__(self) -> None:
        m.check_fleet(self.fleet)
        if not 0 <= self.agent_id < m.MAX_AGENTS:
            raise ValueError(f"agent id must be in 0..{m.MAX_AGENTS - 1}, got {self.agent_id}")
        if self.trials < 1:
            raise ValueError(f"trials must be at least 1, got {self.trials}")
        if not 0.0 <= self.step_loss < 1.0:
            raise ValueError(f"step loss must be in [0, 1), got {self.step_loss}")
        if self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
        if self.resume and self.checkpoint is None:
            raise ValueError("--resume needs a checkpoint file")


# -- checkpoints --------------------------------------------------------------------------------

def _pack(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return {"__nd__": str(obj.dtype), "shape": list(obj.shape), "data": obj.tobytes()}
    if isinstance(obj, dict):
        return {k: _pack(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_pack(v) for v in obj]
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, int) and not isinstance(obj, bool) and not -(1 << 63) <= obj < (1 << 64):
        return {"__int__": str(obj)}  # the PCG64 state is 128 bits wide
    return obj


def _unpack(obj: Any) -> Any:
    if isinstance(obj, dict):
        if "__nd__" in obj:
            a = np.frombuffer(obj["data"], dtype=np.dtype(obj["__nd__"]))
            return a.reshape(obj["shape"]).copy()
        if "__int__" in obj:
            return int(obj["__int__"])
        return {k: _unpack(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unpack(v) for v in obj]
    return obj


def write_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` atomically: a reader sees the old file or the new one, never half."""
    data = msgpack.packb(_pack(state), use_bin_type=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_checkpoint(path: Path) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"checkpoint {path} does not exist") from None
    try:
        state = _unpack(msgpack.unpackb(raw, raw=False, strict_map_key=False))
    except Exception as exc:
        raise ValueError(f"checkpoint {path} is unreadable: {exc}") from None
    if not isinstance(state, dict) or "learner" not in state:
        raise ValueError(f"checkpoint {path} is not a dynafleet agent checkpoint")
    return state


def leg_to_json(s: LegStats) -> dict[str, Any]:
    d = {f.name: getattr(s, f.name) for f in fields(s) if f.name != "visits"}
    return {k: (bool(v) if k == "finished" else int(v)) for k, v in d.items()}


def leg_from_json(d: dict[str, Any]) -> LegStats:
    names = {f.name for f in fields(LegStats)} - {"visits"}
    return LegStats(**{k: v for k, v in d.items() if k in names})


# -- the node -----------------------------------------------------------------------------------

class AgentNode:
    """The zenoh side of one agent: join, exactly-once steps, cooperation, checkpoints."""

    def __init__(self, config: AgentConfig, session: Any,
                 stop: threading.Event | None = None) -> None:
        import zenoh

        self.config = config
        self.session = session
        self.id = config.agent_id
        self.fleet = config.fleet
        self.stop = stop or threading.Event()
        self.rejections = m.Rejections()
        self.seen = m.SeenWindow()
        self.inbox: deque[tuple[int, str, bytes]] = deque()
        self._inbox_max = 100_000
        self.counters: dict[str, int] = {
            "step_requests": 0, "step_retries": 0, "step_requests_lost": 0,
            "step_replies_lost": 0, "step_timeouts": 0, "step_refusals": 0, "paused": 0,
            "idle_planning_updates": 0, "coop_sent": 0, "coop_lost": 0, "coop_received": 0,
            "coop_applied": 0, "resumed_from_seq": -1,
        }
        self.learner: Agent | None = None
        self.shape: tuple[int, int] | None = None
        self.n_agents = m.MAX_AGENTS
        self.seq = 0
        self.pub_seq = time.time_ns() // 1000  # never repeats across restarts of this agent
        self.central_alive = False
        self._zenoh = zenoh
        self._backoff_rng = random.Random(config.seed * 1_000_003 + config.agent_id)
        step_rng = loss_rng(config.seed, config.run, config.agent_id, CHANNEL_STEP)
        self.step_link = LossyLink(lambda b: None, LossSpec(loss=config.step_loss), step_rng)
        self.disc_link = LossyLink(
            lambda b: self._put(m.key_discovery(self.fleet, self.id), b), config.coop_loss,
            loss_rng(config.seed, config.run, config.agent_id, CHANNEL_DISCOVERY))
        self.value_link = LossyLink(
            lambda b: self._put(m.key_value(self.fleet, self.id), b), config.coop_loss,
            loss_rng(config.seed, config.run, config.agent_id, CHANNEL_VALUE))
        self._decls = [
            session.declare_subscriber(m.key_discovery(self.fleet),
                                       lambda s: self._on_coop(CHANNEL_DISCOVERY, s)),
            session.declare_subscriber(m.key_value(self.fleet),
                                       lambda s: self._on_coop(CHANNEL_VALUE, s)),
            session.liveliness().declare_subscriber(m.key_alive_central(self.fleet),
                                                    self._on_central, history=True),
        ]
        self._token = session.liveliness().declare_token(m.key_alive_agent(self.fleet, self.id))
        self._last_progress = 0.0
        self._last_view = -1e9
        self.view_seq = time.time_ns() // 1000  # increasing, also across restarts
        self._view_off = False
        self._since_ckpt = 0

    # -- network callbacks (no zenoh calls, no tables: just queue) ------------------------------
    def _put(self, key: str, data: bytes) -> None:
        # REMOTE only: an agent never hears its own messages, so one with its id is a forgery.
        self.session.put(key, data, allowed_destination=self._zenoh.Locality.REMOTE)

    def _on_coop(self, channel: int, sample: Any) -> None:
        if len(self.inbox) >= self._inbox_max:
            self.rejections.count("overflow")
            return
        try:
            self.inbox.append((channel, str(sample.key_expr), bytes(sample.payload.to_bytes())))
        except Exception:
            self.rejections.count("malformed")

    def _on_central(self, sample: Any) -> None:
        self.central_alive = sample.kind == self._zenoh.SampleKind.PUT

    # -- joining --------------------------------------------------------------------------------
    def join(self) -> bool:
        """Ask central for grid and start; build or restore the learner. False when stopped."""
        ckpt: dict[str, Any] | None = None
        if self.config.resume:
            assert self.config.checkpoint is not None
            ckpt = read_checkpoint(self.config.checkpoint)
            if int(ckpt["agent_id"]) != self.id:
                raise ValueError(f"checkpoint is of agent {ckpt['agent_id']}, not {self.id}")
        ck_seq = int(ckpt["seq"]) if ckpt else 0
        ck_cell = self._ckpt_cell(ckpt) if ckpt else (-1, -1)
        hello = m.encode(m.Hello(self.id, ck_seq, ckpt is not None, ck_cell))
        attempt = 0
        assign: m.Assign | None = None
        while assign is None:
            if self.stop.is_set():
                return False
            for reply in self.session.get(m.key_hello(self.fleet, self.id), payload=hello,
                                          timeout=self.config.step_timeout_s):
                if reply.ok is None:
                    continue
                try:
                    msg = m.decode(bytes(reply.ok.payload.to_bytes()), m.Assign)
                except m.Rejected as exc:
                    self.rejections.count(exc.reason)
                    continue
                assert isinstance(msg, m.Assign)
                if msg.agent == self.id and msg.sender == m.CENTRAL_ID:
                    assign = msg
            if assign is None:
                attempt += 1
                self._sleep_backoff(attempt)
        self.shape = (assign.rows, assign.cols)
        self.n_agents = assign.agents
        cfg = self.config
        learner = make_agent(self.id, self.shape, assign.start, cfg.learner,
                             agent_rng(cfg.seed, cfg.run, self.id))
        if ckpt is not None:
            learner.load_state_dict(ckpt["learner"])
            self.seq = ck_seq
            self.counters.update({k: int(v) for k, v in ckpt["counters"].items()
                                  if k in self.counters})
            self.rejections.load(ckpt["rejections"])
            self.counters["resumed_from_seq"] = ck_seq
        self.learner = learner
        self._adopt(assign.cell, assign.last_seq)
        return True

    @staticmethod
    def _ckpt_cell(ckpt: dict[str, Any]) -> tuple[int, int]:
        cols = int(ckpt["learner"]["shape"][1])
        pos = int(ckpt["learner"]["pos"])
        return (pos // cols, pos % cols)

    def _adopt(self, cell: tuple[int, int], last_seq: int) -> None:
        """Take central's record as truth when it is ahead (steps after our last checkpoint)."""
        assert self.learner is not None
        if last_seq >= self.seq:
            self.seq = last_seq
            if cell != self.learner.position:
                flat = cell[0] * self.learner.cols + cell[1]
                self.learner._mark_free(flat)
                self.learner.pos = flat

    # -- real steps -----------------------------------------------------------------------------
    def _sleep_backoff(self, attempt: int) -> None:
        c = self.config
        delay = min(c.backoff_max_s, c.backoff_min_s * (2 ** min(attempt, 20)))
        self.stop.wait(delay * (0.5 + self._backoff_rng.random()))

    def _learn_alone(self) -> None:
        """While central is unreachable: hypothetical steps on the agent's own model."""
        assert self.learner is not None
        n = self.learner.plan()
        self.counters["idle_planning_updates"] += n

    def step(self, action: int) -> m.StepReply | None:
        """Execute ``action`` exactly once; None when stopped before an answer came."""
        assert self.learner is not None
        self.seq += 1
        self.counters["step_requests"] += 1
        req = m.encode(m.StepRequest(self.id, self.seq, self.learner.position, action))
        attempt = 0
        while not self.stop.is_set():
            if attempt > 0:
                self.counters["step_retries"] += 1
                self._sleep_backoff(attempt)
                if self.stop.is_set():
                    break
            attempt += 1
            if self.step_link.drop():
                self.counters["step_requests_lost"] += 1
                continue
            got = self._ask_step(req)
            if got is None:
                self.counters["step_timeouts"] += 1
                if not self.central_alive:
                    self.counters["paused"] += 1
                    self._learn_alone()
                    self.publish_progress()
                    self.publish_view()
                continue
            if self.step_link.drop():
                self.counters["step_replies_lost"] += 1  # central did it; the retry replays
                continue
            return got
        return None

    def _ask_step(self, req: bytes) -> m.StepReply | None:
        assert self.shape is not None
        for reply in self.session.get(m.key_step(self.fleet, self.id), payload=req,
                                      timeout=self.config.step_timeout_s):
            if reply.ok is None:
                continue
            try:
                msg = m.decode(bytes(reply.ok.payload.to_bytes()), m.StepReply, shape=self.shape,
                               agents=self.n_agents)
            except m.Rejected as exc:
                self.rejections.count(exc.reason)
                continue
            assert isinstance(msg, m.StepReply)
            if msg.agent != self.id or msg.sender != m.CENTRAL_ID or msg.seq != self.seq:
                self.rejections.count("sender_mismatch")
                continue
            return msg
        return None

    # -- cooperation ----------------------------------------------------------------------------
    def publish(self, msgs: list[Message], stats: LegStats) -> None:
        for msg in msgs:
            self.pub_seq += 1
            if isinstance(msg, Discovery):
                ok = self.disc_link.send(m.encode(m.DiscoveryMsg(
                    self.id, self.pub_seq, msg.cell, int(msg.kind))))
            else:
                ok = self.value_link.send(m.encode(m.ValueMsg(
                    self.id, self.pub_seq, msg.cell, int(msg.action), float(msg.value))))
            stats.messages_sent += 1
            self.counters["coop_sent"] += 1
            if not ok:
                stats.messages_lost += 1
                self.counters["coop_lost"] += 1

    def drain_inbox(self) -> int:
        """Validate and apply everything received; returns how many changed the learner."""
        assert self.learner is not None and self.shape is not None
        applied = 0
        while self.inbox:
            channel, key, data = self.inbox.popleft()
            self.counters["coop_received"] += 1
            try:
                applied += self._apply(channel, key, data)
            except m.Rejected as exc:
                self.rejections.count(exc.reason)
        self.counters["coop_applied"] += applied
        return applied

    def _apply(self, channel: int, key: str, data: bytes) -> int:
        assert self.learner is not None and self.shape is not None
        expect = m.DiscoveryMsg if channel == CHANNEL_DISCOVERY else m.ValueMsg
        k = m.agent_of_key(key)
        if k is None or k >= self.n_agents:
            raise m.Rejected("unknown_sender", key)
        msg = m.decode(data, expect, shape=self.shape, agents=self.n_agents)
        if msg.sender != k:
            raise m.Rejected("sender_mismatch", f"key says {k}, message says {msg.sender}")
        if msg.sender == self.id:
            raise m.Rejected("own_sender", "a message with this agent's own id")
        if not self.seen.check_and_add(msg.sender, msg.seq):
            raise m.Rejected("duplicate", f"({msg.sender}, {msg.seq})")
        if isinstance(msg, m.DiscoveryMsg):
            return int(self.learner.receive_discovery(msg.cell, DiscoveryKind(msg.kind)))
        assert isinstance(msg, m.ValueMsg)
        if not on_grid(step_cell(msg.cell, msg.action), *self.shape):
            raise m.Rejected("off_grid", f"action {msg.action} leaves the grid from {msg.cell}")
        return int(self.learner.receive_value(msg.cell, msg.action, msg.value))

    # -- bookkeeping ----------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        assert self.learner is not None
        return {"agent_id": self.id, "seq": self.seq, "learner": self.learner.state_dict(),
                "counters": dict(self.counters), "rejections": self.rejections.snapshot(),
                "trials": self.config.trials, "time": time.time()}

    def checkpoint(self) -> None:
        if self.config.checkpoint is not None and self.learner is not None:
            write_checkpoint(self.config.checkpoint, self.state())
            self._since_ckpt = 0

    def all_counters(self) -> dict[str, int]:
        out = {k: v for k, v in self.counters.items() if v >= 0}
        out.update({f"rejected_{k}": v for k, v in self.rejections.snapshot().items()})
        out["rejected"] = self.rejections.total
        a = self.learner
        if a is not None:  # conflicts so far, for the monitor and the live view
            legs = [*a.completed, a.leg]
            out["deadlocks"] = sum(s.deadlocks for s in legs)
            out["robot_blocks"] = sum(s.robot_blocks for s in legs)
        return out

    def publish_progress(self, force: bool = False, finished: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_progress < self.config.progress_period_s:
            return
        self._last_progress = now
        a = self.learner
        assert a is not None
        total = sum(s.steps for s in a.completed) + a.leg.steps
        msg = m.Progress(self.id, self.pub_seq, a.legs_done, self.config.trials, a.leg.steps,
                         total, self.seq, a.position, not self.central_alive, finished,
                         self.all_counters())
        try:
            self.session.put(m.key_progress(self.fleet, self.id), m.encode(msg))
        except Exception:
            pass  # progress is telemetry: never worth stopping for

    def publish_view(self, force: bool = False) -> None:
        """Publish the agent's world model, policy and evaluation for the live view.

        Every ``view_period_s`` (and whenever ``force``d: leg ends, the finish). Telemetry: put
        with congestion control DROP at low priority, and a failed put never stops the agent.
        A grid beyond :data:`fleet.messages.MAX_VIEW_CELLS` publishes no tables at all.
        """
        a = self.learner
        if a is None or self._view_off:
            return
        now = time.monotonic()
        period = self.config.view_period_s
        if not force and (period <= 0 or now - self._last_view < period):
            return
        self._last_view = now
        direction = min(int(a.direction), 1)
        goal = a.goal_cell
        self.view_seq += 1
        try:
            data = m.encode_view(m.AgentView(
                self.id, self.view_seq, a.legs_done, direction, a.position,
                goal if goal is not None else (-1, -1), a.world_model(), a.policy(),
                a.evaluation()[direction]))
        except ValueError:
            self._view_off = True  # too large a grid for the view: it shows no tables
            return
        z = self._zenoh
        try:
            self.session.put(m.key_view(self.fleet, self.id), data,
                             congestion_control=z.CongestionControl.DROP,
                             priority=z.Priority.DATA_LOW)
        except Exception:
            pass  # telemetry: never worth stopping for

    def leave(self) -> bool:
        """Tell central this agent is off the floor (retried a few times)."""
        payload = m.encode(m.Leave(self.id, self.seq))
        for attempt in range(20):
            for reply in self.session.get(m.key_leave(self.fleet, self.id), payload=payload,
                                          timeout=self.config.step_timeout_s):
                if reply.ok is not None:
                    try:
                        msg = m.decode(bytes(reply.ok.payload.to_bytes()), m.Ack)
                    except m.Rejected:
                        continue
                    if isinstance(msg, m.Ack) and msg.agent == self.id:
                        return True
            if self.stop.is_set():
                return False
            self._sleep_backoff(attempt + 1)
        return False

    # -- the loop -------------------------------------------------------------------------------
    def run(self) -> int:
        """Real steps until the trials are done (SPEC §3-6). Returns the exit code."""
        a = self.learner
        assert a is not None
        cfg = self.config
        unfinished = False
        while a.legs_done < cfg.trials and not self.stop.is_set():
            action = a.decide()
            if action >= 0:
                legs_before = a.legs_done
                reply = self.step(action)
                if reply is None:
                    break  # stopped while waiting: the checkpoint below keeps seq
                if reply.status != "ok":
                    self.counters["step_refusals"] += 1
                    self._adopt(reply.cell, reply.last_seq)
                    continue
                stats_msgs = a.observe(action, Outcome(reply.outcome), reply.cell,
                                       reply.is_goal, BlockReason(reply.reason),
                                       reply.must_yield)
                stats = a.completed[-1] if a.legs_done > legs_before else a.leg
                self.publish(stats_msgs, stats)
                self._since_ckpt += 1
                if a.legs_done > legs_before:
                    self.checkpoint()
                    self.publish_progress(force=True)
                    self.publish_view(force=True)
            if self.inbox:
                self.drain_inbox()
            if a.legs_done >= cfg.trials:
                break
            a.plan()
            if a.leg.decisions >= cfg.max_decisions_per_leg:
                unfinished = True
                break
            if cfg.checkpoint_every and self._since_ckpt >= cfg.checkpoint_every:
                self.checkpoint()
            self.publish_progress()
            self.publish_view()
        done = a.legs_done >= cfg.trials or unfinished
        self.checkpoint()
        if done:
            self.leave()
        self.publish_progress(force=True, finished=done)
        self.publish_view(force=True)
        self.write_result(unfinished)
        if unfinished:
            return EXIT_UNFINISHED
        return EXIT_OK if done else EXIT_STOPPED

    def write_result(self, unfinished: bool) -> None:
        if self.config.result is None or self.learner is None:
            return
        a = self.learner
        legs = [leg_to_json(s) for s in a.completed[:self.config.trials]]
        if unfinished:
            legs.append(leg_to_json(a.leg))
        out = {"agent": self.id, "legs": legs, "legs_done": a.legs_done,
               "finished": a.legs_done >= self.config.trials, "unfinished": unfinished,
               "seq": self.seq, "counters": self.all_counters(),
               "rejections": self.rejections.snapshot(),
               "links": {"step": self.step_link.counters(),
                         "discovery": self.disc_link.counters(),
                         "value": self.value_link.counters()},
               "learner": asdict(self.config.learner)}
        tmp = self.config.result.with_name(self.config.result.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=1), encoding="utf-8")
        os.replace(tmp, self.config.result)
        self.write_tables()

    def write_tables(self) -> None:
        if self.config.tables is None or self.learner is None:
            return
        from fleet.results import write_agent_tables

        write_agent_tables(self.config.tables, self.learner)

    def close(self) -> None:
        for link in (self.disc_link, self.value_link):
            link.close()
        undeclare_all(*self._decls, self._token)


def main(config: AgentConfig, stop: threading.Event | None = None,
         install_signals: bool = True) -> int:
    """Run one agent until its trials are done or SIGTERM/SIGINT. Returns the exit code."""
    import zenoh

    stop = stop_on_signals(stop, install_signals)
    conf = client_config(list(config.connect), config.zenoh_config, config.lease_ms)
    code = EXIT_STOPPED
    with zenoh.open(conf) as session:
        node = AgentNode(config, session, stop)
        try:
            if node.join():
                code = node.run()
        finally:
            # Result and checkpoint are on disk: a close stuck on a broken link must not keep
            # the process alive (the supervisor waits for the exit code).
            if install_signals:
                exit_watchdog(code, CLOSE_TIMEOUT_S)
            node.close()
    return code


CLOSE_TIMEOUT_S = 5.0


def exit_watchdog(code: int, timeout_s: float) -> threading.Timer:
    """Leave the process with ``code`` if closing the session takes longer than ``timeout_s``."""
    t = threading.Timer(timeout_s, lambda: os._exit(code))
    t.daemon = True
    t.start()
    return t


def learner_config(preset: str, planning: int | None = None, merge: str | None = None,
                   share_free: bool | None = None) -> LearnerConfig:
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
    cfg = PRESETS[preset]
    changes: dict[str, Any] = {}
    if planning is not None:
        changes["planning"] = planning
    if merge is not None:
        changes["merge"] = merge
    if share_free is not None:
        changes["share_free"] = share_free
    return cfg.with_(**changes) if changes else cfg


def cli_main(argv: list[str]) -> int:
    from fleet.cli import UsageError
    from fleet.cliutil import Parser, non_negative_int, positive_float, positive_int, probability
    from fleet.transport import check_endpoint

    p = Parser(prog="dynafleet agent", description="One robot agent process.")
    p.add_argument("--id", type=non_negative_int, required=True, help="agent id K")
    p.add_argument("--trials", type=positive_int, required=True, help="legs to complete")
    p.add_argument("--fleet", default="dynafleet")
    p.add_argument("--router", action="append", default=None,
                   help="router endpoint (repeatable), default tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-config", default=None)
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--planning", type=non_negative_int, default=None)
    p.add_argument("--merge", choices=["mirrored", "literal"], default=None)
    p.add_argument("--share-free", action="store_true", default=None)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--run", type=non_negative_int, default=0)
    p.add_argument("--loss", type=probability, default=0.0,
                   help="drop probability of the cooperation channels")
    p.add_argument("--delay", type=float, default=0.0, help="cooperation delay, seconds")
    p.add_argument("--duplicate", type=probability, default=0.0)
    p.add_argument("--step-loss", type=probability, default=0.0,
                   help="drop probability of step requests and of replies")
    p.add_argument("--checkpoint", default=None, help="checkpoint file")
    p.add_argument("--checkpoint-every", type=non_negative_int, default=200)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--result", default=None, help="final result JSON file")
    p.add_argument("--tables", default=None, help="final tables (.npz, for dynafleet plot)")
    p.add_argument("--max-decisions", type=positive_int, default=100_000)
    p.add_argument("--step-timeout", type=positive_float, default=1.0)
    a = p.parse_args(argv)
    try:
        config = AgentConfig(
            agent_id=a.id, trials=a.trials, fleet=a.fleet,
            connect=tuple(check_endpoint(e) for e in (a.router or ["tcp/127.0.0.1:7447"])),
            zenoh_config=Path(a.zenoh_config) if a.zenoh_config else None,
            learner=learner_config(a.preset, a.planning, a.merge, a.share_free),
            seed=a.seed, run=a.run,
            coop_loss=LossSpec(a.loss, a.delay, a.duplicate), step_loss=a.step_loss,
            checkpoint=Path(a.checkpoint) if a.checkpoint else None,
            checkpoint_every=a.checkpoint_every, resume=a.resume,
            result=Path(a.result) if a.result else None,
            tables=Path(a.tables) if a.tables else None, max_decisions_per_leg=a.max_decisions,
            step_timeout_s=a.step_timeout)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        return main(config)
    except ValueError as exc:  # an unusable checkpoint
        raise UsageError(str(exc)) from None
