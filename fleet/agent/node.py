"""One robot agent as its own process over Zenoh: the node around the learner (DESIGN §3-6, §10).

:class:`AgentNode` runs the learner of :mod:`fleet.core.agents` through the one driver
(:class:`fleet.core.driver.Driver`), exactly as the in-process simulator does, one real step at a
time: decide -> central answers the step -> observe -> publish -> merge what arrived -> plan.

* The agent never reads the maze: it asks central (``hello``) for the grid size and its start.
* Real steps go through :class:`fleet.agent.step_client.ZenohStepClient` (exactly once,
  retried). While central is gone the agent pauses its real steps and keeps learning alone
  (hypothetical steps on its own model), then resumes.
* The node is the driver's :class:`~fleet.core.driver.Network`: it publishes its discoveries and
  policy values (through seeded lossy links) and merges those of the others, each validated
  (:mod:`fleet.wire.messages`); a bad one is counted by reason and dropped, never reaching a
  table. With the network down it simply learns alone (Zwaan §2.3).
* It checkpoints tables, model, counters, seq and the rng state atomically every K real steps,
  at the end of every leg and at the end (:mod:`fleet.store.checkpoint`); ``resume`` continues
  from the checkpoint.
* Telemetry: its progress (a few times a second) and its tables for the live view.
"""

from __future__ import annotations

import random
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from fleet.agent.ckpt_writer import CheckpointWriter
from fleet.agent.config import AgentConfig
from fleet.agent.leg_log import LegLog, leg_log_path, read_legs
from fleet.agent.result import write_result
from fleet.agent.resume import check_tables_finite, read_resume_state
from fleet.agent.shed import Shedder
from fleet.agent.step_client import ZenohStepClient
from fleet.agent.step_link import StepLink
from fleet.core.agents import Agent, make_agent
from fleet.core.driver import Driver, StepResult
from fleet.core.grid import on_grid, step_cell
from fleet.core.learner import Discovery, DiscoveryKind, LegStats, Message, agent_rng
from fleet.wire import messages as m
from fleet.wire import view_messages as vm
from fleet.wire.session import LossSpec, LossyLink, loss_rng, undeclare_all

CHANNEL_STEP, CHANNEL_DISCOVERY, CHANNEL_VALUE = 0, 1, 2
EXIT_OK, EXIT_STOPPED, EXIT_UNFINISHED = 0, 3, 4
#: Messages taken from the inbox in one round at most (the rest waits for the next round): a
#: flood never keeps the agent from its next real step or from seeing SIGTERM.
DRAIN_PER_ROUND = 2000
#: The process's own counters (in its progress and result), besides the step link's.
COUNTERS = ("step_requests", "step_retries", "step_requests_lost", "step_replies_lost",
            "step_timeouts", "step_refusals", "paused", "idle_planning_updates", "coop_sent",
            "coop_lost", "coop_received", "coop_applied", "resumed_from_seq", "resyncs",
            "checkpoint_failures", "leg_log_failures", "coop_bytes_sent", "coop_bytes_received")


class AgentNode:
    """The zenoh side of one agent: join, exactly-once steps, cooperation, checkpoints."""

    def __init__(self, config: AgentConfig, session: Any,
                 stop: threading.Event | None = None) -> None:
        self.config = config
        self.session = session
        self.id = config.agent_id
        self.fleet = config.fleet
        self.stop = stop or threading.Event()
        self.rejections = m.Rejections()
        self.seen = m.SeenWindow()
        self.inbox: deque[tuple[int, str, bytes]] = deque()
        self._inbox_max = 20_000
        self.shedder = Shedder(self.id, lambda: self.n_agents, self.rejections)
        #: The finished legs' counters, appended as they end (None: kept in the learner).
        self.leg_log = None if config.result is None else LegLog(leg_log_path(config.result))
        self._ckpt = CheckpointWriter(config.checkpoint or Path(), self.leg_log,
                                      self._checkpoint_failed)
        self._legs_before: dict[str, int] = {}
        self.counters: dict[str, int] = dict.fromkeys(COUNTERS, 0) | {"resumed_from_seq": -1}
        self._said_at = -1e9
        self.learner: Agent | None = None
        self.driver: Driver | None = None
        self._seq = 0
        self.pub_seq = time.time_ns() // 1000  # never repeats across restarts of this agent
        self.central_alive = False
        self._zenoh = zenoh
        step_rng = loss_rng(config.seed, config.run, config.agent_id, CHANNEL_STEP)
        self.step_link = LossyLink(lambda b: None, LossSpec(loss=config.step_loss), step_rng)
        coop_pubs = self._coop_links()
        #: Where the step queries go: central's direct step link when it is up (DESIGN §8).
        f, k = self.fleet, self.id
        self.steps = StepLink(session, config.net, config.step_connect, self.stop,
                              self.counters, config.step_spin_us, pubsub=(
                                  m.key_step(f, k), m.key_step_request(f, k),
                                  m.key_step_reply(f, k)))
        self.client = ZenohStepClient(
            self.steps, self.fleet, self.id, timeout_s=config.step_timeout_s,
            backoff_min_s=config.backoff_min_s, backoff_max_s=config.backoff_max_s,
            link=self.step_link,
            backoff_rng=random.Random(config.seed * 1_000_003 + config.agent_id),
            stop=self.stop, position=lambda: self._learner().position,
            counters=self.counters, rejections=self.rejections,
            central_alive=lambda: self.central_alive, on_pause=self._learn_alone)
        self._decls = [
            *coop_pubs,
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
        self.view_off = False  # set once the grid is too large for the live view's tables
        self._since_ckpt = 0
        #: time.monotonic() of this process's first and last answered real step (the result
        #: file's ``stepping``: a fleet's rate while it steps, start-up and exit left out).
        self.stepping: list[float] = []

    def _coop_links(self) -> list[Any]:
        """Set up the discovery and value channels (seeded loss, DESIGN §8); their publishers
        (REMOTE only: an agent never hears its own messages, so one with its id is a forgery)."""
        cfg, remote = self.config, self._zenoh.Locality.REMOTE
        pubs = [self.session.declare_publisher(key(self.fleet, self.id),
                                               allowed_destination=remote)
                for key in (m.key_discovery, m.key_value)]
        self.disc_link = LossyLink(
            lambda b: self._put(pubs[0], b), cfg.coop_loss,
            loss_rng(cfg.seed, cfg.run, cfg.agent_id, CHANNEL_DISCOVERY))
        self.value_link = LossyLink(
            lambda b: self._put(pubs[1], b), cfg.coop_loss,
            loss_rng(cfg.seed, cfg.run, cfg.agent_id, CHANNEL_VALUE))
        return pubs

    def use_learner(self, learner: Agent, agents: int) -> None:
        """Run ``learner`` in a fleet of ``agents`` on a grid of the learner's shape (:meth:`join`
        does this after central's answer; a tool that builds its learner itself calls it)."""
        self.learner = learner
        if self.leg_log is not None:
            # Its legs go to the leg log as they end: the learner keeps no history.
            learner.drop_visits()
            if not self.config.resume:
                self.leg_log.truncate()  # a fresh start: no legs of an earlier run
            for d in read_legs(self.leg_log.path, learner.legs_done):
                for name in ("deadlocks", "robot_blocks"):
                    self._legs_before[name] = self._legs_before.get(name, 0) + int(d.get(name, 0))
            self._log_legs()
        self.client.shape = (learner.rows, learner.cols)
        self.client.n_agents = agents

    def _learner(self) -> Agent:
        assert self.learner is not None, "join first"
        return self.learner

    @property
    def seq(self) -> int:
        """The number of the agent's last real step (the next one is ``seq + 1``)."""
        return self.driver.seq[0] if self.driver is not None else self._seq

    @property
    def shape(self) -> tuple[int, int] | None:
        return self.client.shape

    @property
    def n_agents(self) -> int:
        return self.client.n_agents

    # -- network callbacks (no zenoh calls, no tables: just queue) ------------------------------
    def _put(self, pub: Any, data: bytes) -> None:
        # A fleet of one has no teammate to tell (DESIGN §8): nothing goes out, and the
        # counters stay what they are in any fleet.
        if self.n_agents > 1:
            pub.put(data)
        self.counters["coop_bytes_sent"] += len(data)

    def _on_coop(self, channel: int, sample: Any) -> None:
        try:
            key = str(sample.key_expr)
            if not self.shedder.admit(key, len(sample.payload)):
                return  # shed before decoding (counted by reason)
            if len(self.inbox) >= self._inbox_max:
                self.shedder.drop("overflow")
                return
            self.inbox.append((channel, key, bytes(sample.payload.to_bytes())))
        except Exception:
            self.shedder.drop("malformed")

    def _on_central(self, sample: Any) -> None:
        self.central_alive = sample.kind == self._zenoh.SampleKind.PUT

    # -- joining --------------------------------------------------------------------------------
    def join(self, ckpt: dict[str, Any] | None = None) -> bool:
        """Ask central for grid and start; build or restore the learner. False when stopped.

        ``ckpt``: the state to resume from, already read by :func:`read_resume_state`; read
        here when resuming without one."""
        if self.config.resume and ckpt is None:
            ckpt = read_resume_state(self.config)
        ck_seq = int(ckpt["seq"]) if ckpt else 0
        ck_cell = self._ckpt_cell(ckpt) if ckpt else (-1, -1)
        self.steps.start()
        assign = self.client.hello(ck_seq, ckpt is not None, ck_cell)
        if assign is None:
            return False
        cfg = self.config
        learner = make_agent(self.id, (assign.rows, assign.cols), assign.start, cfg.learner,
                             agent_rng(cfg.seed, cfg.run, self.id))
        if ckpt is not None:
            learner.load_state_dict(ckpt["learner"])
            self.counters.update({k: int(v) for k, v in ckpt["counters"].items()
                                  if k in self.counters})
            self.rejections.load(ckpt["rejections"])
            self.counters["resumed_from_seq"] = ck_seq
        self.use_learner(learner, assign.agents)
        # Central's answer is the record both sides agree on (it took our claim, or its own
        # record stands: steps after our last checkpoint, or a claim it could not believe).
        self._seq = assign.last_seq
        if assign.cell != learner.position:
            learner.relocate(assign.cell)
        return True

    @staticmethod
    def _ckpt_cell(ckpt: dict[str, Any]) -> tuple[int, int]:
        cols = int(ckpt["learner"]["shape"][1])
        pos = int(ckpt["learner"]["pos"])
        return (pos // cols, pos % cols)

    def _learn_alone(self) -> None:
        """While central is unreachable: hypothetical steps on the agent's own model."""
        n = self._learner().plan()
        self.counters["idle_planning_updates"] += n
        self.publish_progress()
        self.publish_view()

    # -- cooperation: the driver's network ------------------------------------------------------
    def send(self, sender: int, messages: Sequence[Message], stats: LegStats) -> None:
        for msg in messages:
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

    def deliver(self, on_floor: Sequence[bool]) -> None:
        if self.inbox:
            self.drain_inbox(DRAIN_PER_ROUND)

    def drain_inbox(self, limit: int | None = None) -> int:
        """Validate and apply what was received (at most ``limit`` messages, default all);
        returns how many changed the learner."""
        applied = 0
        self.counters["coop_received"] += self.shedder.take_shed()
        n = len(self.inbox) if limit is None else min(limit, len(self.inbox))
        for _ in range(n):
            channel, key, data = self.inbox.popleft()
            self.counters["coop_received"] += 1
            self.counters["coop_bytes_received"] += len(data)
            try:
                applied += self._apply(channel, key, data)
            except m.Rejected as exc:
                self.rejections.count(exc.reason)
        self.counters["coop_applied"] += applied
        return applied

    def _apply(self, channel: int, key: str, data: bytes) -> int:
        learner, shape = self._learner(), self.shape
        assert shape is not None
        expect = m.DiscoveryMsg if channel == CHANNEL_DISCOVERY else m.ValueMsg
        k = m.agent_of_key(key)
        if k is None or k >= self.n_agents:
            raise m.Rejected("unknown_sender", key)
        msg = m.decode(data, expect, shape=shape, agents=self.n_agents)
        if msg.sender != k:
            raise m.Rejected("sender_mismatch", f"key says {k}, message says {msg.sender}")
        if msg.sender == self.id:
            raise m.Rejected("own_sender", "a message with this agent's own id")
        if not self.seen.check_and_add(msg.sender, msg.seq):
            raise m.Rejected("duplicate", f"({msg.sender}, {msg.seq})")
        if isinstance(msg, m.DiscoveryMsg):
            return int(learner.receive_discovery(msg.cell, DiscoveryKind(msg.kind), k))
        assert isinstance(msg, m.ValueMsg)
        if not on_grid(step_cell(msg.cell, msg.action), *shape):
            raise m.Rejected("off_grid", f"action {msg.action} leaves the grid from {msg.cell}")
        return int(learner.receive_value(msg.cell, msg.action, msg.value, k))

    # -- bookkeeping ----------------------------------------------------------------------------
    def _say(self, text: str) -> None:
        """A warning on stderr, at most one every 10 s (a full disk fails every checkpoint)."""
        now = time.monotonic()
        if now - self._said_at >= 10.0:
            self._said_at = now
            try:
                print(text, file=sys.stderr, flush=True)
            except OSError:
                pass  # the log is on the full disk too

    def state(self) -> dict[str, Any]:
        history = self.leg_log is None  # with a leg log, the checkpoint holds no history
        return {"agent_id": self.id, "seq": self.seq,
                "learner": self._learner().state_dict(history=history),
                "counters": dict(self.counters), "rejections": self.rejections.snapshot(),
                "trials": self.config.trials, "time": time.time()}

    def checkpoint(self, wait: bool = False) -> None:
        """The state to the checkpoint writer (DESIGN §12); ``wait``: until it is written."""
        if self.config.checkpoint is None or self.learner is None:
            return
        try:
            check_tables_finite(self.learner)
        except ValueError as exc:  # never write a state nobody could resume from
            print(f"agent {self.id}: checkpoint not written: {exc}", file=sys.stderr, flush=True)
            return
        self._ckpt.submit(self.state())
        self._since_ckpt = 0
        if wait:
            self._ckpt.wait()

    def _checkpoint_failed(self, exc: OSError) -> None:
        """A full disk (the writer's thread): the previous one stands, and the learner too."""
        self.counters["checkpoint_failures"] += 1
        self._since_ckpt = max(self._since_ckpt, self.config.checkpoint_every)
        self._say(f"agent {self.id}: checkpoint not written ({exc.strerror or exc}); "
                  f"the previous one stands, the next is tried at the next leg end")

    def all_counters(self) -> dict[str, int]:
        out = {k: v for k, v in self.counters.items() if v >= 0}
        out.update({f"rejected_{k}": v for k, v in self.rejections.snapshot().items()})
        out["rejected"] = self.rejections.total
        a = self.learner
        if a is not None:  # conflicts so far, for the monitor and the live view
            legs = [*a.completed, a.leg]
            for name in ("deadlocks", "robot_blocks"):
                out[name] = self._legs_before.get(name, 0) + sum(getattr(s, name) for s in legs)
            out.update({f"claims_{k}": v for k, v in a.trust.counts.items()})
            out["claims_dropped"] = sum(a.trust.counts.values())
        return out

    def _log_legs(self) -> None:
        """Append the legs the learner finished to the leg log and forget them (bounded
        memory); the first time, the legs of a checkpoint written with its history too."""
        a = self.learner
        if self.leg_log is None or a is None or not a.completed:
            return
        try:
            self.leg_log.append(s.counts() for s in a.completed)
        except OSError as exc:  # a full disk: the legs stay in memory, tried again next time
            self.counters["leg_log_failures"] += 1
            self._say(f"agent {self.id}: legs not logged ({exc.strerror or exc})")
            return
        for name in ("deadlocks", "robot_blocks"):
            self._legs_before[name] = (self._legs_before.get(name, 0)
                                       + sum(getattr(s, name) for s in a.completed))
        a.completed.clear()

    def finished_legs(self) -> list[dict[str, Any]]:
        """The counters of every finished leg, in order (from the leg log, or the learner)."""
        a = self._learner()
        if self.leg_log is None:
            return [s.counts() for s in a.completed]
        self._log_legs()
        return read_legs(self.leg_log.path, a.legs_done)

    def publish_progress(self, force: bool = False, finished: bool = False,
                         leg: LegStats | None = None) -> None:
        """Progress every ``progress_period_s`` (``force``: now); ``leg``: the leg that just
        ended, whose counters go with it."""
        now = time.monotonic()
        if not force and now - self._last_progress < self.config.progress_period_s:
            return
        self._last_progress = now
        a = self._learner()
        total = a.steps_total
        msg = m.Progress(sender=self.id, seq=self.pub_seq, legs_done=a.legs_done,
                         trials=self.config.trials, leg_steps=a.leg.steps, total_steps=total,
                         step_seq=self.seq, cell=a.position, paused=not self.central_alive,
                         finished=finished, counters=self.all_counters(),
                         last_leg={} if leg is None else {k: int(v)
                                                          for k, v in leg.counts().items()})
        try:
            self.session.put(m.key_progress(self.fleet, self.id), m.encode(msg))
        except Exception:
            pass  # progress is telemetry: never worth stopping for

    def publish_view(self, force: bool = False) -> None:
        """Publish the agent's world model, policy and evaluation for the live view.

        Every ``view_period_s`` (and whenever ``force``d: leg ends, the finish). Telemetry: put
        with congestion control DROP at low priority, and a failed put never stops the agent.
        A grid beyond :data:`fleet.wire.view_messages.MAX_VIEW_CELLS` publishes no tables at all.
        """
        a = self.learner
        if a is None or self.view_off:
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
            data = m.encode(vm.AgentView(
                sender=self.id, seq=self.view_seq, legs_done=a.legs_done, direction=direction,
                cell=a.position, goal=goal if goal is not None else (-1, -1),
                model=a.world_model(), w=a.policy(), E=a.evaluation()[direction]))
        except ValueError:
            self.view_off = True  # too large a grid for the view: it shows no tables
            return
        z = self._zenoh
        try:
            self.session.put(m.key_view(self.fleet, self.id), data,
                             congestion_control=z.CongestionControl.DROP,
                             priority=z.Priority.DATA_LOW)
        except Exception:
            pass  # telemetry: never worth stopping for

    # -- the loop -------------------------------------------------------------------------------
    def _after_result(self, k: int, r: StepResult, stats: LegStats) -> None:
        if r.refused:
            return
        now = time.monotonic()
        if self.stepping:
            self.stepping[1] = now
        else:
            self.stepping = [now, now]
        self._since_ckpt += 1
        if stats is not self._learner().leg:  # the step ended a leg
            self._log_legs()
            self.checkpoint()
            self.publish_progress(force=True, leg=stats)
            self.publish_view(force=True)

    def run(self) -> int:
        """Real steps until the trials are done (DESIGN §3-6). Returns the exit code."""
        a = self._learner()
        cfg = self.config
        driver = Driver([a], self.client, cfg.trials, network=self,
                        limits=cfg.limits,
                        seq=[self._seq], on_result=self._after_result)
        self.driver = driver
        while driver.running and not self.stop.is_set():
            driver.round()
            if not driver.running:
                break
            if cfg.checkpoint_every and self._since_ckpt >= cfg.checkpoint_every:
                self.checkpoint()
            self.publish_progress()
            self.publish_view()
        unfinished = driver.unfinished[0]
        done = a.legs_done >= cfg.trials or unfinished
        self.checkpoint(wait=True)
        if done:
            self.client.leave(self.seq)
        self.publish_progress(force=True, finished=done, leg=a.leg if unfinished else None)
        self.publish_view(force=True)
        self.write_result(unfinished)
        if unfinished:
            return EXIT_UNFINISHED
        return EXIT_OK if done else EXIT_STOPPED

    def write_result(self, unfinished: bool) -> None:
        """The result file and the final tables (:func:`fleet.agent.result.write_result`)."""
        write_result(self, unfinished)

    def close(self) -> None:
        for link in (self.disc_link, self.value_link):
            link.close()
        self._ckpt.close()  # before the leg log it syncs
        if self.leg_log is not None:
            self.leg_log.close()
        undeclare_all(*self._decls, self._token)
        self.steps.close()
