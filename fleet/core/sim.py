"""The in-process fleet simulator: N agents in one maze, in rounds, over a seeded lossy channel.

:func:`run_fleet` is the one agent driver (:func:`fleet.core.driver.drive`) on the grid executor
(:class:`fleet.core.grid_executor.GridExecutor`): every round each agent on the floor decides a
real step, the grid answers them together (obstacles from the maze, the rest through the
arbitration), the agents observe their outcomes, their messages cross a
:class:`BroadcastNetwork` (each delivery dropped with probability ``loss``), and then every agent
makes its hypothetical steps. No processes, no network, no clock: sweeps run fast and the same
seed gives the same run. The distributed fleet runs the same agents through the same driver.

An agent that has finished its legs is taken off the floor (lifted away, as a person would), so it
never blocks the others. ``traffic="reservations"`` turns on the grid's corridor reservations
(:mod:`fleet.core.traffic`, DESIGN §6); the default, ``none``, is the papers' rule.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from fleet.core.agents import Agent, make_agent
from fleet.core.driver import DriveLimits, drive
from fleet.core.grid_executor import GridExecutor
from fleet.core.learner import Discovery, LearnerConfig, LegStats, Message, PolicyValue, agent_rng
from fleet.core.maze import Maze, MazeError
from fleet.core.traffic import TrafficMode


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
    """Broadcast with a seeded, independent drop per delivery (DESIGN §5, §8)."""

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
    """Hand one cooperation message to a receiving agent; True when it changed something."""
    if isinstance(msg, Discovery):
        return agent.receive_discovery(msg.cell, msg.kind)
    if isinstance(msg, PolicyValue):
        return agent.receive_value(msg.cell, msg.action, msg.value)
    raise TypeError(f"not a fleet message: {msg!r}")


class BroadcastNetwork:
    """The in-process cooperation channel: a round's messages reach every other agent on the
    floor at the end of the round, each delivery through the seeded :class:`LossyChannel`."""

    def __init__(self, agents: Sequence[Agent], channel: LossyChannel) -> None:
        self.agents = agents
        self.channel = channel
        self._outbox: list[tuple[int, Message, LegStats]] = []

    def send(self, sender: int, messages: Sequence[Message], stats: LegStats) -> None:
        self._outbox.extend((sender, msg, stats) for msg in messages)

    def deliver(self, on_floor: Sequence[bool]) -> None:
        outbox, self._outbox = self._outbox, []
        for sender, msg, stats in outbox:
            receivers = [j for j in range(len(self.agents)) if j != sender and on_floor[j]]
            ok = self.channel.deliver(len(receivers))
            stats.messages_sent += 1
            stats.messages_lost += len(receivers) - sum(ok)
            for j, arrived in zip(receivers, ok, strict=True):
                if arrived:
                    apply_message(self.agents[j], msg)


def run_fleet(maze: Maze, n_agents: int, config: LearnerConfig, legs: int, seed: int,
              run: int = 0, loss: float = 0.0, limits: DriveLimits | None = None,
              on_round: Callable[[int, Sequence[Agent]], None] | None = None,
              traffic: TrafficMode = "none") -> FleetRun:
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
    grid = GridExecutor(maze, n_agents, rank, return_home=not config.symmetric, traffic=traffic)
    result = drive(agents, grid, legs, network=BroadcastNetwork(agents, channel), limits=limits,
                   on_round=on_round)
    return FleetRun(agents, result.legs, result.unfinished, result.rounds,
                    {"sent": channel.sent, "lost": channel.lost})
