"""``dynafleet run``: the whole distributed fleet on one machine (DESIGN §1, §8, §9).

Starts an embedded zenoh router (a Python session in router mode on ``tcp/127.0.0.1:PORT``),
one central process and N agent processes (fresh interpreters, never forked after a session
exists), shows live progress per agent, and stops everything cleanly on Ctrl-C or when every
agent has finished. An agent that finished its trials leaves the floor (central removes it from
the occupancy), so it never blocks the others. Results: ``legs.csv`` and ``summary.json`` in the
format of :mod:`fleet.results`, beside each process's log, result JSON, checkpoint and central's
journal.

``--executor physical`` also starts the pybullet world process (:mod:`simworld.process`, robots on
the maze's starts) before central, which is then not given the maze (DESIGN §7); agents get a
longer step timeout, since a real move takes seconds.

:class:`Fleet` is the process supervisor; the multi-process tests and the benchmark use it to
kill, restart and query single processes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

from central.main import CentralConfig
from fleet.agent.main import AgentConfig
from fleet.core.driver import DriveLimits
from fleet.core.learner import PRESETS, LearnerConfig, LegStats, Preset
from fleet.core.maze import MazeError, load_maze, shortest_path_length
from fleet.options import write_config
from fleet.results import slug
from fleet.wire import messages as m
from fleet.wire import view_messages as vm
from fleet.wire.session import (
    PARENT_ENV,
    LossSpec,
    NetConfig,
    check_endpoint,
    client_config,
    free_port,
    router_config,
    tcp_endpoint,
    undeclare_all,
)
from simworld.process import WorldConfig

REPO_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class RunConfig:
    """One distributed run on this machine."""

    maze: Path
    """Maze file (only central and the world read it)."""
    agents: int
    """Number of agent processes."""
    trials: int
    """Legs per agent (with symmetric learning: out and back count one each)."""
    out: Path
    """Output directory: results, logs, checkpoints, the journal, the children's configs."""
    executor: Literal["grid", "physical"] = "grid"
    """grid: steps answered from the maze; physical: the pybullet world through the camera."""
    loss: float = LossSpec.loss
    """Drop probability of the cooperation channels (discovery and value)."""
    delay_s: float = LossSpec.delay_s
    """Extra latency of every cooperation message, seconds."""
    duplicate: float = LossSpec.duplicate
    """Probability that a cooperation message is delivered twice."""
    step_loss: float = AgentConfig.step_loss
    """Drop probability of step requests and of their replies (exactly-once is kept)."""
    seed: int = AgentConfig.seed
    """Seed of the agents' generators (and of the world)."""
    run: int = AgentConfig.run
    """Run number, for independent runs with one seed."""
    preset: Preset = "default"
    """Learner preset: paper (the papers' algorithm) or default (dynafleet's)."""
    planning: int | None = None
    """Hypothetical steps per real step (default: the preset's)."""
    merge: Literal["mirrored", "literal"] | None = None
    """How received policy values are merged (default: the preset's)."""
    share_free: bool | None = None
    """Record a received transition's cells as FREE (default: the preset's)."""
    zenoh_config: Path | None = None
    """A zenoh JSON5 file every process merges (credentials, TLS, access control)."""
    router: str | None = None
    """Endpoint the embedded router listens on (default tcp/127.0.0.1:<free port>)."""
    external_router: bool = False
    """Connect to a running router at --router instead of embedding one."""
    fleet: str = "run"
    """Fleet name (the key prefix dynafleet/<fleet>/)."""
    checkpoint_every: int = AgentConfig.checkpoint_every
    """Real steps between an agent's checkpoints (0: only at leg ends and at exit)."""
    grace_s: float = CentralConfig.grace_s
    """A dead agent's cell is freed this long after its liveliness token went away."""
    max_decisions_per_leg: int = DriveLimits.max_decisions_per_leg
    """A leg that takes this many decisions is stopped and reported unfinished."""
    timeout_s: float | None = None
    """Stop the fleet after this many seconds (default: never)."""
    progress: bool = True
    """Show progress on the terminal."""
    json_progress: bool = False
    """Progress as JSON lines on stdout."""
    view: str | None = None
    """Serve a live web view of the fleet on HOST:PORT, e.g. 127.0.0.1:8080."""
    view_remote: bool = False
    """Allow --view on a non-loopback address."""
    lease_ms: int = NetConfig.lease_ms
    """Transport lease, ms: a hung process is declared gone after about this long."""
    image: str = WorldConfig.image
    """Physical executor: the world's camera image WxH."""
    camera_hz: float = WorldConfig.camera_hz
    """Physical executor: camera rate (simulated time)."""
    link: Literal["ideal", "radio"] = CentralConfig.link
    """Physical executor: ideal, or radio (seed1's 1200 bit/s link)."""
    cruise: float = CentralConfig.cruise_wheel_rad_s
    """Physical executor: cruise wheel speed, rad/s."""
    step_timeout_s: float | None = None
    """Agents' step query timeout (default: the agent's; 5 s with the physical executor)."""

    def __post_init__(self) -> None:
        m.check_fleet(self.fleet)
        if self.executor not in ("grid", "physical"):
            raise ValueError(f"executor {self.executor!r} is not available; use grid or "
                             f"physical")
        if self.link not in ("ideal", "radio"):
            raise ValueError(f"link must be ideal or radio, got {self.link!r}")
        if not 1 <= self.agents <= m.MAX_AGENTS:
            raise ValueError(f"agents must be in 1..{m.MAX_AGENTS}, got {self.agents}")
        if self.trials < 1:
            raise ValueError(f"trials must be at least 1, got {self.trials}")
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v}")
        if not 0.0 <= self.step_loss < 1.0:
            raise ValueError(f"step loss must be a probability in [0, 1), got {self.step_loss}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.external_router and self.router is None:
            raise ValueError("an external router needs --router ENDPOINT")
        if self.router is not None:
            check_endpoint(self.router)

    def learner(self) -> LearnerConfig:
        """The agents' learner: the preset with this run's changes."""
        changes = {k: v for k, v in (("planning", self.planning), ("merge", self.merge),
                                     ("share_free", self.share_free)) if v is not None}
        return PRESETS[self.preset].with_(**changes)


def child_env() -> dict[str, str]:
    """The environment of the fleet's processes: this checkout first on the path, unbuffered
    output, and the runner's pid (they stop when the runner dies)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_ENV] = str(os.getpid())  # the children stop when the runner dies
    return env


class Fleet:
    """Supervisor of one fleet: router session, central and agent processes."""

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.endpoint = config.router or tcp_endpoint(free_port())
        config.out.mkdir(parents=True, exist_ok=True)
        self.session: Any = None
        self.central: subprocess.Popen[bytes] | None = None
        self.world: subprocess.Popen[bytes] | None = None
        self.agents: dict[int, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self.progress: dict[int, m.Progress] = {}
        self.rejections = m.Rejections()
        self._central_alive = threading.Event()
        self._decls: list[Any] = []
        #: Prepended to every child's command line (e.g. ``ip netns exec NS`` in fault tests).
        self.prefix: list[str] = []
        self._t0 = time.monotonic()

    # -- files ------------------------------------------------------------------------------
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

    # -- zenoh ------------------------------------------------------------------------------
    def open(self) -> None:
        import zenoh

        c = self.config
        if c.external_router:
            conf = client_config([self.endpoint], c.zenoh_config, c.lease_ms)
        else:
            conf = router_config([self.endpoint], c.zenoh_config, c.lease_ms)
        self.session = zenoh.open(conf)
        self._decls.append(self.session.declare_subscriber(m.key_progress(c.fleet),
                                                           self._on_progress))
        self._decls.append(self.session.liveliness().declare_subscriber(
            m.key_alive_central(c.fleet), self._on_central, history=True))

    def subscribe(self, key: str, callback: Any) -> None:
        """Listen on ``key`` with the runner's session until the fleet closes (tests, tools)."""
        self._decls.append(self.session.declare_subscriber(key, callback))

    def stream_camera(self, live: Any) -> None:
        """Show central's annotated camera picture (grid and tracked poses drawn on it, at most
        about 2 Hz: :mod:`central.physical.camera_feed`) in the live view."""

        def on_picture(sample: Any) -> None:  # decode and store only: no zenoh calls here
            try:
                picture = m.decode(bytes(sample.payload.to_bytes()), vm.CameraPicture)
                live.state.set_camera(picture.jpeg)
            except (m.Rejected, ValueError):
                self.rejections.count("camera_frame")

        self._decls.append(self.session.declare_subscriber(
            m.key_view_camera(self.config.fleet), on_picture))

    def _on_progress(self, sample: Any) -> None:
        try:
            msg = m.decode(bytes(sample.payload.to_bytes()), m.Progress, agents=self.config.agents)
            if m.agent_of_key(str(sample.key_expr)) != msg.sender:
                raise m.Rejected("sender_mismatch")
            assert isinstance(msg, m.Progress)
            self.progress[msg.sender] = msg
        except m.Rejected as exc:
            self.rejections.count(exc.reason)

    def _on_central(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self._central_alive.set()
        else:
            self._central_alive.clear()

    def wait_central(self, timeout_s: float = 30.0) -> bool:
        return self._central_alive.wait(timeout_s)

    def status(self, timeout_s: float = 2.0) -> m.Status | None:
        from fleet.wire.queries import query_status

        return query_status(self.session, self.config.fleet, timeout_s)

    # -- processes --------------------------------------------------------------------------
    def spawn(self, args: list[str], log_name: str) -> subprocess.Popen[bytes]:
        """``dynafleet ARGS`` as a child (in its own session), its output appended to OUT/LOG."""
        log = open(self.path(log_name), "ab")  # noqa: SIM115 (closed in close())
        self._logs.append(log)
        return subprocess.Popen([*self.prefix, sys.executable, "-m", "fleet.cli", *args],
                                stdout=log,
                                stderr=subprocess.STDOUT, env=child_env(), cwd=str(REPO_ROOT),
                                start_new_session=True)

    def net(self) -> NetConfig:
        """How every child reaches the fleet: the run's router and fleet name."""
        c = self.config
        return NetConfig(c.fleet, (self.endpoint,), c.zenoh_config, c.lease_ms)

    def world_config(self) -> WorldConfig:
        """The world process of the physical executor (lock-step, robots on the maze starts)."""
        c = self.config
        return WorldConfig(maze=c.maze, agents=c.agents, net=self.net(), image=c.image,
                           camera_hz=c.camera_hz, seed=c.seed)

    def central_config(self) -> CentralConfig:
        c = self.config
        physical = c.executor == "physical"
        return CentralConfig(
            maze=None if physical else c.maze, net=self.net(), preset=c.preset,
            agents=c.agents, journal=self.path("central.journal"), grace_s=c.grace_s,
            executor=c.executor, status_file=self.path("central.json"), link=c.link,
            camera_hz=c.camera_hz if physical else None, cruise_wheel_rad_s=c.cruise,
            record=self.path("camera") if physical else None)

    def agent_config(self, k: int, resume: bool = False) -> AgentConfig:
        c = self.config
        timeout = c.step_timeout_s or (5.0 if c.executor == "physical"
                                       else AgentConfig.step_timeout_s)
        return AgentConfig(
            agent_id=k, trials=c.trials, net=self.net(), learner=c.learner(), seed=c.seed,
            run=c.run, coop_loss=LossSpec(c.loss, c.delay_s, c.duplicate),
            step_loss=c.step_loss, checkpoint=self.checkpoint_path(k),
            checkpoint_every=c.checkpoint_every, resume=resume, result=self.result_path(k),
            tables=self.path("tables") / f"{slug(self.label)}_agent{k}.npz",
            limits=DriveLimits(max_decisions_per_leg=c.max_decisions_per_leg),
            step_timeout_s=timeout)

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

    def start_world(self) -> None:
        self.world = self.spawn(self.world_args(), "world.log")

    def start_central(self) -> None:
        self.central = self.spawn(self.central_args(), "central.log")

    def start_agent(self, k: int, resume: bool = False) -> None:
        self.agents[k] = self.spawn(self.agent_args(k, resume), f"agent_{k}.log")

    #: What a run leaves in OUT; a new run replaces them (never other files).
    RUN_FILES = ("central.journal", "central.json", "central.log", "world.log", "legs.csv",
                 "summary.json", "agent_*.ckpt", "agent_*.json", "agent_*.log", "tables/*.npz",
                 "camera/*.png", "camera/*.gif", "camera/*.npz", "config/*.json")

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

    def start(self) -> None:
        removed = self.clear_previous()
        if removed and self.config.progress:
            print(f"dynafleet run: {self.config.out} held a previous run: its {removed} files "
                  f"are replaced", flush=True)
        self.open()
        if self.config.executor == "physical":
            self.start_world()
        self.start_central()
        for k in range(self.config.agents):
            self.start_agent(k)

    def signal_central(self, sig: int) -> None:
        if self.central is not None and self.central.poll() is None:
            self.central.send_signal(sig)

    def signal_agent(self, k: int, sig: int) -> None:
        p = self.agents.get(k)
        if p is not None and p.poll() is None:
            p.send_signal(sig)

    def wait_agents(self, timeout_s: float | None = None,
                    agents: list[int] | None = None) -> dict[int, int | None]:
        """Wait until the given agents exited (or the timeout); their exit codes."""
        ids = list(self.agents) if agents is None else agents
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        last_print = -math.inf  # a first progress record at once, then one a second
        while True:
            codes = {k: self.agents[k].poll() for k in ids}
            if all(c is not None for c in codes.values()):
                if self.config.progress and self.config.json_progress:
                    print(json.dumps(self.progress_record()), flush=True)  # the final state
                return codes
            if deadline is not None and time.monotonic() > deadline:
                return codes
            if self.config.progress and time.monotonic() - last_print >= 1.0:
                last_print = time.monotonic()
                if self.config.json_progress:
                    print(json.dumps(self.progress_record()), flush=True)
                else:
                    print(self.progress_line(), flush=True)
            time.sleep(0.02)

    def progress_record(self) -> dict[str, Any]:
        """Per agent leg and steps, fleet totals, elapsed time and an estimate of what is left.

        The estimate extrapolates the legs finished so far; later legs are usually shorter
        (the fleet learns), so it errs on the long side.
        """
        c = self.config
        elapsed = time.monotonic() - self._t0
        agents = []
        legs_done = steps = 0
        for k in range(c.agents):
            p = self.progress.get(k)
            if p is None:
                agents.append({"agent": k, "state": "starting"})
                continue
            state = "done" if p.finished else "paused" if p.paused else "running"
            agents.append({"agent": k, "state": state, "leg": min(p.legs_done + 1, p.trials),
                           "trials": p.trials, "leg_steps": p.leg_steps,
                           "steps": p.total_steps})
            legs_done += min(p.legs_done, c.trials)
            steps += p.total_steps
        total_legs = c.agents * c.trials
        eta = (elapsed / legs_done * (total_legs - legs_done)) if legs_done else None
        return {"event": "progress", "elapsed_s": round(elapsed, 1), "legs_done": legs_done,
                "legs_total": total_legs, "steps": steps,
                "eta_s": None if eta is None else round(eta, 1), "agents": agents}

    def progress_line(self) -> str:
        rec = self.progress_record()
        parts = []
        for a in rec["agents"]:
            if a["state"] == "starting":
                parts.append(f"a{a['agent']}: starting")
            else:
                state = a["state"] if a["state"] != "running" else \
                    f"leg {a['leg']}/{a['trials']}"
                parts.append(f"a{a['agent']}: {state} {a['leg_steps']} st")
        eta = "" if rec["eta_s"] is None else f", ~{rec['eta_s']:.0f} s left"
        return (" | ".join(parts) + f"  [{rec['legs_done']}/{rec['legs_total']} legs, "
                f"{rec['steps']} steps, {rec['elapsed_s']:.0f} s{eta}]")

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM every child still running, then SIGKILL what did not stop in time."""
        procs = [p for p in self.agents.values() if p.poll() is None]
        for p in procs:
            p.send_signal(signal.SIGTERM)
        self._reap(procs, timeout_s)
        if self.central is not None and self.central.poll() is None:
            self.central.send_signal(signal.SIGTERM)
            # A physical central may be inside a world query when told to stop; let it finish
            # and write its status and journal rather than kill it.
            self._reap([self.central],
                       timeout_s if self.config.executor == "grid" else 3 * timeout_s)
        if self.world is not None and self.world.poll() is None:
            if self.central is not None and self.central.poll() not in (None, 0):
                # Central failed (e.g. the world stopped answering): the world's stacks go to
                # world.log before it is stopped, to say where it was.
                self.world.send_signal(signal.SIGUSR1)
            self.world.send_signal(signal.SIGTERM)
            self._reap([self.world], timeout_s)

    @staticmethod
    def _reap(procs: list[subprocess.Popen[bytes]], timeout_s: float) -> None:
        """Wait for ``procs``; one that did not stop in time first writes every thread's stack
        to its log (SIGUSR1, :func:`fleet.wire.session.stop_on_signals`), then is killed."""
        deadline = time.monotonic() + timeout_s
        for p in procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                args = [str(a) for a in p.args]  # type: ignore[union-attr]
                what = args[args.index("fleet.cli") + 1] if "fleet.cli" in args else "?"
                print(f"dynafleet run: {what} (pid {p.pid}) did not stop in {timeout_s:.0f} s; "
                      f"its threads' stacks are in its log; killed", file=sys.stderr, flush=True)
                try:
                    p.send_signal(signal.SIGUSR1)
                    p.wait(1.0)
                except (subprocess.TimeoutExpired, ProcessLookupError):
                    pass
                p.kill()
                p.wait(5.0)

    def close(self) -> None:
        try:
            self.stop()
        finally:
            undeclare_all(*self._decls)
            self._decls.clear()
            if self.session is not None:
                self.session.close()
                self.session = None
            for log in self._logs:
                log.close()
            self._logs.clear()

    # -- results ----------------------------------------------------------------------------
    def read_result(self, k: int) -> dict[str, Any] | None:
        try:
            return dict(json.loads(self.result_path(k).read_text(encoding="utf-8")))
        except (FileNotFoundError, ValueError):
            return None

    def collect(self, wall_s: float) -> dict[str, Any]:
        """Write legs.csv and summary.json from the agents' result files; the summary."""
        from fleet import results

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
            "learner": lc.to_dict(),
        })
        results.write_summary(self.path("summary.json"), summary)
        if c.executor == "physical":  # seed1 Figure 3 from central's last recorded picture
            from fleet import plots

            try:
                plots.camera_overlay_from_record(self.path("camera"))
            except (OSError, ValueError) as exc:  # a figure is never worth the results
                print(f"dynafleet run: could not draw the camera overlay: {exc}",
                      file=sys.stderr, flush=True)
        return summary


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the fleet like Ctrl-C does


def main(config: RunConfig) -> int:
    """Run the fleet to the end; 0 when every agent finished its trials."""
    maze = load_maze(config.maze)
    if config.agents > len(maze.starts):
        raise MazeError(f"maze {maze.name} has {len(maze.starts)} starts, not {config.agents}")
    fleet = Fleet(config)
    t0 = time.monotonic()
    interrupted = False
    old = signal.signal(signal.SIGTERM, _interrupt)
    live = None
    try:
        fleet.start()
        if config.view is not None:
            from fleet.view.live import LiveView

            live = LiveView(fleet.session, config.fleet, config.view, maze=maze,
                            agents=config.agents, executor=config.executor,
                            allow_remote=config.view_remote).start()
            if config.executor == "physical":
                fleet.stream_camera(live)
        if config.progress and config.json_progress:
            print(json.dumps({"event": "start", "router": fleet.endpoint, "fleet": config.fleet,
                              "agents": config.agents, "out": str(config.out),
                              "view": None if live is None else live.url}), flush=True)
        elif config.progress:
            print(f"dynafleet run: router {fleet.endpoint}, fleet {config.fleet!r}, "
                  f"{config.agents} agents, out {config.out}", flush=True)
            if live is not None:
                print(f"dynafleet run: live view at {live.url}", flush=True)
        codes = fleet.wait_agents(config.timeout_s)
    except KeyboardInterrupt:
        interrupted = True
        codes = {k: p.poll() for k, p in fleet.agents.items()}
    finally:
        # A second Ctrl-C or SIGTERM while the fleet stops must not cut the cleanup short: a
        # zenoh session with callbacks left open hangs the interpreter at exit.
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            if live is not None:
                live.close()
        finally:
            fleet.close()
            signal.signal(signal.SIGTERM, old)
            signal.signal(signal.SIGINT, old_int)
    wall = time.monotonic() - t0
    summary = fleet.collect(wall)
    if config.progress and config.json_progress:
        print(json.dumps({"event": "done", "agents_finished": summary["agents_finished"],
                          "agents": config.agents, "real_steps": summary["real_steps"],
                          "wall_s": round(wall, 3), "out": str(config.out)}), flush=True)
    elif config.progress:
        print(f"dynafleet run: {summary['agents_finished']}/{config.agents} agents finished, "
              f"{summary['real_steps']} real steps in {wall:.1f} s; results in {config.out}",
              flush=True)
    if interrupted:
        return 130
    return 0 if all(c == 0 for c in codes.values()) else 1


RUN_FLAGS = {"delay_s": "--delay", "timeout_s": "--timeout", "progress": "--quiet",
             "json_progress": "--json", "grace_s": "--grace", "lease_ms": "--lease-ms",
             "step_timeout_s": "--step-timeout", "share_free": "--share-free"}


def cli_main(argv: list[str]) -> int:
    from fleet.options import Parser, UsageError, add_config_options, config_from, given

    p = Parser(prog="dynafleet run", description="The distributed fleet on this machine.")
    shown = ("progress", "json_progress")
    add_config_options(p, RunConfig, [f for f in RunConfig.__dataclass_fields__
                                      if f not in shown], flags=RUN_FLAGS, prefix="r.")
    g = p.add_mutually_exclusive_group()
    add_config_options(g, RunConfig, shown, flags=RUN_FLAGS, prefix="r.")
    s2 = p.add_argument_group("seed2's single robot (--localization odometry --sensing sonar)")
    s2.add_argument("--localization", default="camera", choices=["camera", "odometry"],
                    help="physical: camera tracking by central, or seed2's wheel odometry")
    s2.add_argument("--sensing", default="camera", choices=["camera", "sonar"],
                    help="physical: the cell ahead from the camera, or seed2's sonar")
    s2.add_argument("--drift", type=float, default=0.005,
                    help="odometry: wheel-radius error (0: exact dead reckoning)")
    s2.add_argument("--rehome", default="sonar", choices=["sonar", "every"],
                    help="odometry: re-home when sonar sees the drift, or every 3 trials")
    a = p.parse_args(argv)
    values = given(a, "r.")
    missing = [f"--{k}" for k in ("maze", "agents", "trials", "out") if k not in values]
    if missing:
        raise UsageError(f"the following arguments are required: {', '.join(missing)}")
    if not Path(values["maze"]).exists():
        raise MazeError(f"{values['maze']}: no such maze file")
    config = config_from(RunConfig, values)
    if (a.localization, a.sensing) != ("camera", "camera"):
        return _seed2_mode(a, config)
    return main(config)


def _seed2_mode(a: Any, c: RunConfig) -> int:
    """``--localization odometry --sensing sonar``: seed2's single robot (DESIGN §7)."""
    from fleet.options import UsageError
    from fleet.seed2 import Seed2Config, Seed2RunConfig, drift_config, run_to_dir

    if (a.localization, a.sensing) != ("odometry", "sonar"):
        raise UsageError("seed2's mode is --localization odometry --sensing sonar together "
                         f"(got --localization {a.localization} --sensing {a.sensing})")
    if c.executor != "physical" or c.agents != 1:
        raise UsageError("--localization odometry --sensing sonar needs --executor physical "
                         "and --agents 1 (seed2's single robot)")
    if c.view is not None or c.json_progress:
        raise UsageError("seed2's mode runs in one process: no --view, no --json")
    planning = 50 if c.planning is None else c.planning  # seed2: 50 steps, no symmetry
    lc = c.learner().with_(planning=planning, symmetric=False)
    try:
        cfg = Seed2RunConfig(legs=c.trials, seed=c.seed, learner=lc,
                             executor=Seed2Config(odometry=drift_config(a.drift),
                                                  rehome=a.rehome))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return run_to_dir(c.maze, c.out, cfg, quiet=not c.progress)
