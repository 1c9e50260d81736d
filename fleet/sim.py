"""The in-process fleet simulator: N agents in one maze, in rounds, over a seeded lossy channel.

Every round each agent on the floor decides a real step; obstacles are answered from the maze;
the rest goes through central's arbitration (:mod:`central.arbitration`); the agents observe their
outcomes, their messages cross the channel (each delivery dropped with probability ``loss``), and
then every agent makes its hypothetical steps. No processes, no network, no clock: sweeps run fast
and the same seed gives the same run. The distributed fleet runs the same agents the same way.

An agent that has finished its legs is taken off the floor (lifted away, as a person would), so it
never blocks the others.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from central.arbitration import Request, arbitrate
from fleet.grid import Outcome, step_cell
from fleet.learner import (
    Discovery,
    DynaAgent,
    DynaQAgent,
    LearnerConfig,
    LegStats,
    Message,
    PolicyValue,
    agent_rng,
    make_agent,
)
from fleet.maze import Maze, MazeError

Agent = DynaAgent | DynaQAgent


@dataclass
class FleetRun:
    """The outcome of one simulated run."""

    agents: list[Agent]
    legs: list[list[LegStats]]
    """Per agent, its legs in order; an unfinished last leg is included when the budget ran out."""
    unfinished: list[bool]
    rounds: int
    messages: dict[str, int] = field(default_factory=dict)


def channel_rng(seed: int, run: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(run, 1 << 20)))


class LossyChannel:
    """Broadcast with a seeded, independent drop per delivery (SPEC §5, §8)."""

    def __init__(self, loss: float, rng: np.random.Generator) -> None:
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {loss}")
        self.loss = loss
        self.rng = rng
        self.sent = 0
        self.lost = 0

    def deliver(self, receivers: int) -> list[bool]:
        """Which of ``receivers`` deliveries of one message arrive."""
        self.sent += 1
        if receivers == 0:
            return []
        if self.loss == 0.0:
            return [True] * receivers
        ok = (self.rng.random(receivers) >= self.loss).tolist()
        self.lost += receivers - sum(ok)
        return ok


def apply_message(agent: Agent, msg: Message) -> bool:
    if isinstance(msg, Discovery):
        return agent.receive_discovery(msg.cell, msg.kind)
    if isinstance(msg, PolicyValue):
        return agent.receive_value(msg.cell, msg.action, msg.value)
    raise TypeError(f"not a fleet message: {msg!r}")


def run_fleet(maze: Maze, n_agents: int, config: LearnerConfig, legs: int, seed: int,
              run: int = 0, loss: float = 0.0, max_decisions_per_leg: int = 100_000,
              on_round: Callable[[int, list[Agent]], None] | None = None) -> FleetRun:
    """Run ``n_agents`` agents until each has done ``legs`` legs (or exhausted the leg budget)."""
    if n_agents < 1:
        raise ValueError(f"agents must be at least 1, got {n_agents}")
    if n_agents > len(maze.starts):
        raise MazeError(f"maze {maze.name} has {len(maze.starts)} starts, not {n_agents}")
    if legs < 1:
        raise ValueError(f"legs (trials) must be at least 1, got {legs}")
    agents: list[Agent] = [
        make_agent(k, maze.shape, maze.starts[k], config, agent_rng(seed, run, k))
        for k in range(n_agents)
    ]
    channel = LossyChannel(loss, channel_rng(seed, run))
    rank = None if config.escape == "paper" else {k: k for k in range(n_agents)}
    on_floor = [True] * n_agents
    unfinished = [False] * n_agents
    rounds = 0
    while any(on_floor):
        rounds += 1
        active = [k for k in range(n_agents) if on_floor[k]]
        positions = {k: agents[k].position for k in active}
        actions: dict[int, int] = {}
        requests: list[Request] = []
        for k in active:
            a = agents[k].decide()
            if a < 0:
                continue
            actions[k] = a
            target = step_cell(positions[k], a)
            if not maze.is_obstacle(target):
                requests.append(Request(k, positions[k], target))
        verdicts = arbitrate(requests, positions, rank=rank) if requests else {}
        outbox: list[tuple[int, Message]] = []
        for k, a in actions.items():
            agent = agents[k]
            target = step_cell(positions[k], a)
            v = verdicts.get(k)
            if v is None:
                msgs = agent.observe(a, Outcome.OBSTACLE)
            elif v.granted:
                msgs = agent.observe(a, Outcome.MOVED, target, target == maze.goal)
            else:
                assert v.reason is not None
                msgs = agent.observe(a, Outcome.BLOCKED, reason=v.reason,
                                     must_yield=v.must_yield)
            outbox.extend((k, m) for m in msgs)
        for sender, msg in outbox:
            receivers = [j for j in range(n_agents) if j != sender and on_floor[j]]
            ok = channel.deliver(len(receivers))
            stats = agents[sender].completed[-1] if _just_finished(agents[sender]) \
                else agents[sender].leg
            stats.messages_sent += 1
            stats.messages_lost += len(receivers) - sum(ok)
            for j, arrived in zip(receivers, ok, strict=True):
                if arrived:
                    apply_message(agents[j], msg)
        for k in active:
            agent = agents[k]
            if agent.legs_done >= legs:
                on_floor[k] = False
                continue
            agent.plan()
            if agent.leg.decisions >= max_decisions_per_leg:
                unfinished[k] = True
                on_floor[k] = False
        if on_round is not None:
            on_round(rounds, agents)
    all_legs = []
    for k, agent in enumerate(agents):
        done = list(agent.completed[:legs])
        if unfinished[k]:
            done.append(agent.leg)
        all_legs.append(done)
    return FleetRun(agents, all_legs, unfinished, rounds,
                    {"sent": channel.sent, "lost": channel.lost})


def _just_finished(agent: Agent) -> bool:
    # A leg that ended this round has been archived; its messages still belong to it.
    return bool(agent.completed) and agent.leg.decisions == 0
