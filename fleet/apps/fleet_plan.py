"""What one run is made of, without starting anything: :class:`FleetPlan` (DESIGN §10.5).

Each child's whole configuration (world, central, agents), the run's files under ``OUT``, and
the collection of its results (``legs.csv``, ``summary.json``) from the agents' result files.
:class:`fleet.apps.supervisor.Fleet` runs a plan; ``dynafleet collect`` and the container
bundle use the plan alone.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from central.config import CentralConfig
from fleet.agent.config import AgentConfig, step_timeout_for
from fleet.apps import results
from fleet.apps.options import write_config
from fleet.apps.results import slug
from fleet.apps.run_config import RunConfig
from fleet.core.driver import DriveLimits
from fleet.core.learner import LegStats
from fleet.core.maze import load_maze, shortest_path_length
from fleet.wire.session import LossSpec, NetConfig
from simworld.process import WorldConfig


class FleetPlan:
    """What one run is made of, without starting anything: every child's whole configuration
    (reaching the router at ``endpoint``), where the run's files are, and the collection of
    ``legs.csv`` and ``summary.json`` from them. :class:`Fleet` runs a plan on this machine;
    the compose bundle (:mod:`fleet.apps.containers.bundle`) writes one for containers, with the
    containers' paths, and collects it on the host afterwards."""

    def __init__(self, config: RunConfig, endpoint: str) -> None:
        self.config = config
        self.endpoint = endpoint
        #: ``--secure``: this run's credentials and certificates (:mod:`fleet.apps.secure`).
        self.secure_files: Any = None
        #: Every restart of a child: process, time, how it ended, what was done (the supervisor
        #: fills it; summary.json reports it).
        self.restarts: list[dict[str, Any]] = []
        #: Why the run was given up (a one-line reason), or None.
        self.failure: str | None = None
        #: Central's direct step link (DESIGN §8), or None: every step through the router.
        self.step_endpoint: str | None = None

    # -- files and the children's configurations -------------------------------------------
    def path(self, name: str) -> Path:
        return self.config.out / name

    def result_path(self, k: int) -> Path:
        return self.path(f"agent_{k}.json")

    @property
    def label(self) -> str:
        """The configuration's label in legs.csv and summary.json (and the tables' names)."""
        return f"fleet-{self.config.preset}-loss{self.config.loss:g}"

    def checkpoint_path(self, k: int) -> Path:
        return self.path(f"agent_{k}.ckpt")

    def secure(self) -> Any:
        """``--secure``: one credential per process, access control per key and mutual TLS,
        generated afresh into ``OUT/secure`` (:func:`fleet.apps.secure.generate`)."""
        if self.secure_files is None:
            from fleet.apps.secure import generate  # lazy: cryptography (0.2 s), --secure only

            c = self.config
            self.secure_files = generate(self.path("secure"), c.agents, c.fleet, tls=True,
                                         endpoint=self.endpoint)
        return self.secure_files

    def zenoh_config_of(self, role: str) -> Path | None:
        """The zenoh file of process ``role`` (``router``, ``central``, ``world``, ``agent-K``,
        ``monitor``): its own with ``--secure``, else the user's ``--zenoh-config``."""
        if not self.config.secure:
            return self.config.zenoh_config
        files = self.secure()
        return Path(files.router) if role == "router" else Path(files.client(role))

    def net(self, role: str = "monitor") -> NetConfig:
        """How child ``role`` reaches the fleet: the run's router, fleet name and its zenoh
        file (its own credential with ``--secure``)."""
        c = self.config
        return NetConfig(c.fleet, (self.endpoint,), self.zenoh_config_of(role), c.lease_ms)

    def world_config(self) -> WorldConfig:
        """The world process of the physical executor (lock-step, robots on the maze starts;
        its floor kept in OUT/floor.json, so a restarted world finds the robots where they
        stood)."""
        c = self.config
        return WorldConfig(maze=c.maze, agents=c.agents, net=self.net("world"), image=c.image,
                           camera_hz=c.camera_hz, seed=c.seed, radio=c.world_radio,
                           state=self.path("floor.json"))

    def central_config(self) -> CentralConfig:
        c = self.config
        physical = c.executor == "physical"
        return CentralConfig(
            maze=None if physical else c.maze, net=self.net("central"), preset=c.preset,
            traffic=c.traffic,
            agents=c.agents, journal=self.path("central.journal"), grace_s=c.grace_s,
            journal_sync=c.journal_sync,
            executor=c.executor, status_file=self.path("central.json"), link=c.link,
            camera_hz=c.camera_hz if physical else None, cruise_wheel_rad_s=c.cruise,
            record=self.path("camera") if physical else None,
            record_stream=physical and c.record, record_images=c.record_images,
            record_run=self.path("config") / "run.json" if physical and c.record else None,
            foxglove=c.foxglove if physical else None, foxglove_remote=c.foxglove_remote,
            step_listen=self.step_endpoint)

    def agent_config(self, k: int, resume: bool = False) -> AgentConfig:
        c = self.config
        timeout = c.step_timeout_s or step_timeout_for(c.executor)
        return AgentConfig(
            agent_id=k, trials=c.trials, net=self.net(f"agent-{k}"), learner=c.learner(),
            seed=c.seed,
            run=c.run, coop_loss=LossSpec(c.loss, c.delay_s, c.duplicate),
            step_loss=c.step_loss, checkpoint=self.checkpoint_path(k),
            checkpoint_every=c.checkpoint_every, resume=resume, result=self.result_path(k),
            tables=self.path("tables") / f"{slug(self.label)}_agent{k}.npz",
            limits=DriveLimits(max_decisions_per_leg=c.max_decisions_per_leg),
            step_timeout_s=timeout, step_spin_us=c.spin_us(),
            step_connect=() if self.step_endpoint is None else (self.step_endpoint,))

    def _args(self, command: str, config: Any, name: str) -> list[str]:
        """``COMMAND --config OUT/config/NAME.json``: the child gets its configuration whole."""
        return [command, "--config", str(write_config(config, self.path("config") /
                                                       f"{name}.json"))]

    def world_args(self) -> list[str]:
        return self._args("world", self.world_config(), "world")

    def central_args(self) -> list[str]:
        return self._args("central", self.central_config(), "central")

    def agent_args(self, k: int, resume: bool = False) -> list[str]:
        return self._args("agent", self.agent_config(k, resume), f"agent_{k}")

    #: What a run leaves in OUT; a new run replaces them (never other files).
    RUN_FILES = ("secure/*.json5", "secure/credentials.txt", "secure/tls/*",
                 "central.journal", "central.json", "central.log", "world.log", "legs.csv",
                 "summary.json", "agent_*.ckpt", "agent_*.ckpt.prev", "agent_*.json",
                 "agent_*.log", "tables/*.npz", "camera/*.png", "camera/*.gif", "camera/*.npz",
                 "camera/*.mkv", "camera/*.mcap", "camera/*.csv", "camera/camera.json",
                 "config/*.json", "floor.json")

    def clear_previous(self) -> int:
        """Remove a previous run's files from OUT (its journal would otherwise be replayed by
        the new central, and its logs appended to); how many were removed."""
        n = 0
        for pattern in self.RUN_FILES:
            for p in self.config.out.glob(pattern):
                if p.is_file():
                    p.unlink()
                    n += 1
        return n

    def write_run_config(self) -> Path:
        """OUT/config/run.json: the run's own configuration (``dynafleet collect OUT`` reads
        it to rebuild legs.csv and summary.json from the files of the run)."""
        return write_config(self.config, self.path("config") / "run.json")

    # -- results ----------------------------------------------------------------------------
    def read_result(self, k: int) -> dict[str, Any] | None:
        try:
            return dict(json.loads(self.result_path(k).read_text(encoding="utf-8")))
        except (FileNotFoundError, ValueError):
            return None

    def collect(self, wall_s: float) -> dict[str, Any]:
        """Write legs.csv and summary.json from the agents' result files; the summary."""
        c = self.config
        maze = load_maze(c.maze)
        rows: list[dict[str, Any]] = []
        label = self.label
        totals: dict[str, int] = {}
        finished = 0
        for k in range(c.agents):
            res = self.read_result(k)
            if res is None:
                continue
            finished += int(bool(res["finished"]))
            legs = [LegStats.from_counts(d) for d in res["legs"]]
            d = shortest_path_length(maze, maze.starts[k])
            rows += results.leg_rows(label, c.agents, c.run, k, legs, d, d)
            for name, v in res["counters"].items():
                totals[name] = totals.get(name, 0) + int(v)
        results.write_legs_csv(self.path("legs.csv"), rows)
        lc = c.learner()
        summary = results.run_summary(rows, c.trials, lc, c.agents, label, {"loss": c.loss})
        steps = sum(int(r["steps"]) for r in rows)
        central: dict[str, Any] = {}
        try:
            central = json.loads(self.path("central.json").read_text(encoding="utf-8"))
        except (FileNotFoundError, ValueError):
            pass
        summary.update({
            "format": 1, "config": label, "maze": str(c.maze), "executor": c.executor,
            "seed": c.seed, "runs": 1, "max_decisions_per_leg": c.max_decisions_per_leg,
            "loss": c.loss, "step_loss": c.step_loss, "preset": c.preset,
            "agents_finished": finished, "wall_s": wall_s, "real_steps": steps,
            "real_steps_per_s": steps / wall_s if wall_s > 0 else None,
            "agent_counters": totals, "central_counters": central.get("counters", {}),
            "restarts": self.restarts, "stopped_because": self.failure,
            "learner": lc.to_dict(),
        })
        results.write_summary(self.path("summary.json"), summary)
        if c.executor == "physical":  # Zwaan Figure 3 from central's last recorded picture
            from fleet.apps import plots  # lazy: matplotlib (0.4 s), physical runs only

            try:
                plots.camera_overlay_from_record(self.path("camera"))
            except (OSError, ValueError) as exc:  # a figure is never worth the results
                print(f"dynafleet run: could not draw the camera overlay: {exc}",
                      file=sys.stderr, flush=True)
        return summary
