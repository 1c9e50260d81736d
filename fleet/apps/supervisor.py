"""The supervisor of one fleet on this machine: the router session and every child process.

:class:`Fleet` runs a :class:`fleet.apps.fleet_plan.FleetPlan` (what a run is made of): it embeds
the zenoh router (a Python session in router mode on ``tcp/127.0.0.1:PORT``) or connects to an
external one, writes each child's whole configuration (``OUT/config/*.json``) and starts the
world (physical executor), central and the agents as fresh interpreters (never forked after a
session exists), follows their progress and central's liveliness, stops them (SIGTERM, then the
threads' stacks into their logs and SIGKILL), and collects ``legs.csv`` and ``summary.json``
from the agents' result files. The multi-process tests and the benchmarks use it to kill,
restart and query single processes.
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
from pathlib import Path
from typing import IO, Any

import zenoh

from central.defaults import EXIT_JOURNAL_FAILED
from fleet.apps.fleet_plan import FleetPlan
from fleet.apps.paths import REPO_ROOT
from fleet.apps.run_config import RunConfig
from fleet.wire import messages as m
from fleet.wire import view_messages as vm
from fleet.wire.queries import query_status
from fleet.wire.session import (
    PARENT_ENV,
    client_config,
    free_port,
    router_config,
    tcp_endpoint,
    undeclare_all,
)


def child_env() -> dict[str, str]:
    """The environment of the fleet's processes: this checkout first on the path, unbuffered
    output, and the runner's pid (they stop when the runner dies)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_ENV] = str(os.getpid())  # the children stop when the runner dies
    return env


class Fleet(FleetPlan):
    """Supervisor of one fleet: router session, central and agent processes."""

    def __init__(self, config: RunConfig) -> None:
        config = config.resolved()  # every path against the user's working directory
        endpoint = config.router or tcp_endpoint(free_port())
        if config.secure and config.router is None:
            endpoint = "tls/" + endpoint.partition("/")[2]
        super().__init__(config, endpoint)
        if config.step_link == "direct" and not config.secure:
            self.step_endpoint = tcp_endpoint(free_port())  # the children are on this machine
        #: The children run where the user ran ``dynafleet run`` (paths in a user's zenoh
        #: config resolve as they would for the runner itself).
        self.cwd = Path.cwd()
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
        #: Restart children that die (``dynafleet run`` does; tests that kill and restart
        #: processes themselves leave it off).
        self.supervising = False
        self._recent: dict[str, list[float]] = {}
        self._due: dict[str, float] = {}
        self._reported_slow = False
        self._central_since = time.monotonic()

    # -- zenoh ------------------------------------------------------------------------------
    def open(self, connect_timeout_ms: int | None = None) -> None:
        """The runner's session; ``connect_timeout_ms``: give up on an external router that
        does not answer (zenoh.ZError) instead of waiting for it."""
        c = self.config
        if c.secure:
            conf = router_config([self.endpoint], self.zenoh_config_of("router"), c.lease_ms)
        elif c.external_router:
            conf = client_config([self.endpoint], c.zenoh_config, c.lease_ms)
            if connect_timeout_ms is not None:
                conf.insert_json5("connect/timeout_ms", str(int(connect_timeout_ms)))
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
        if sample.kind == zenoh.SampleKind.PUT:
            self._central_alive.set()
        else:
            self._central_alive.clear()

    def wait_central(self, timeout_s: float = 30.0) -> bool:
        return self._central_alive.wait(timeout_s)

    def status(self, timeout_s: float = 2.0) -> m.Status | None:
        return query_status(self.session, self.config.fleet, timeout_s)

    # -- processes --------------------------------------------------------------------------
    def spawn(self, args: list[str], log_name: str) -> subprocess.Popen[bytes]:
        """``dynafleet ARGS`` as a child (in its own session), its output appended to OUT/LOG."""
        log = open(self.path(log_name), "ab")  # noqa: SIM115 (closed in close())
        self._logs.append(log)
        return subprocess.Popen([*self.prefix, sys.executable, "-m", "fleet.apps.cli", *args],
                                stdout=log,
                                stderr=subprocess.STDOUT, env=child_env(), cwd=str(self.cwd),
                                start_new_session=True)

    def start_world(self) -> None:
        self.world = self.spawn(self.world_args(), "world.log")

    def start_central(self) -> None:
        self.central = self.spawn(self.central_args(), "central.log")
        self._central_since = time.monotonic()
        self._reported_slow = False

    def start_agent(self, k: int, resume: bool = False) -> None:
        self.agents[k] = self.spawn(self.agent_args(k, resume), f"agent_{k}.log")

    def start(self, resume: bool = False) -> None:
        """Start the run; ``resume``: continue the one in OUT (central replays its journal,
        every agent with a checkpoint continues from it) instead of replacing it."""
        if not resume:
            removed = self.clear_previous()
            if removed and self.config.progress:
                print(f"dynafleet run: {self.config.out} held a previous run: its {removed} "
                      f"files are replaced", flush=True)
        self.write_run_config()
        self.open()
        if self.config.executor == "physical":
            self.start_world()
        self.start_central()
        for k in range(self.config.agents):
            self.start_agent(k, resume=resume and self.checkpoint_path(k).exists())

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
            if self.supervising and self.supervise() is not None:
                return {k: self.agents[k].poll() for k in ids}
            codes = {k: self.agents[k].poll() for k in ids}
            if all(c is not None for c in codes.values()) and not self._restarts_pending(codes):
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

    def _restarts_pending(self, codes: dict[int, int | None]) -> bool:
        """Whether a supervised agent died and waits for its restart (its delay not over yet):
        the run is not over while one does, even when every other agent has finished."""
        return self.supervising and self.failure is None and any(
            c is not None and c not in self.AGENT_ENDS for c in codes.values())

    #: Exit codes of an agent that ended by itself: done, stopped, unfinished.
    AGENT_ENDS = (0, 3, 4)
    #: A child exiting with this code was given a configuration it cannot run: never restarted.
    EXIT_USAGE = 2

    def _last_line(self, log_name: str) -> str:
        try:
            lines = [x for x in self.path(log_name).read_text(errors="replace").splitlines()
                     if x.strip()]
        except OSError:
            return ""
        return lines[-1].strip()[:300] if lines else ""

    def _restart_due(self, name: str, code: int, log_name: str) -> bool:
        """Whether ``name`` may be restarted now (False: not yet, or given up: see failure)."""
        now = time.monotonic()
        if name in self._due:
            return now >= self._due[name]
        how = f"signal {-code}" if code < 0 else f"exit {code}"
        last = self._last_line(log_name)
        said = f"{name} ended ({how})" + (f": {last}" if last else "")
        if code == self.EXIT_USAGE:
            self.failure = f"{said} (a configuration it cannot run; not restarted)"
            return False
        window = self.config.restart_window_s
        recent = [t for t in self._recent.get(name, []) if now - t < window]
        # A journal that cannot be written (a full disk) is temporary: central is restarted for
        # as long as it takes, backing off to 8 s, never given up on.
        temporary = code == EXIT_JOURNAL_FAILED and name == "central"
        if len(recent) >= self.config.max_restarts and not temporary:
            self.failure = (f"{said}; it was restarted {len(recent)} times in {window:g} s "
                            f"(at most {self.config.max_restarts}): giving up")
            return False
        recent.append(now)
        self._recent[name] = recent
        delay = min(8.0, 0.25 * 2 ** (len(recent) - 1))  # 0.25 s, 0.5 s, 1 s, ... 8 s
        self._due[name] = now + delay
        self.restarts.append({"process": name, "at_s": round(now - self._t0, 3), "ended": how,
                              "last_line": last, "restart": len(recent)})
        budget = ("until its journal can be written again" if temporary else
                  f"{len(recent)} of at most {self.config.max_restarts} in {window:g} s")
        print(f"dynafleet run: {said}; restarting it in {delay:g} s ({budget})",
              file=sys.stderr, flush=True)
        return now >= self._due[name]

    def supervise(self) -> str | None:
        """See to every child once: one that died is restarted (central from its journal, an
        agent from its checkpoint, the world from its maze; central then homes the robots), a
        bounded number of times. Returns the reason the run must stop, or None."""
        if self.failure is not None:
            return self.failure
        running = [k for k, p in self.agents.items() if p.poll() is None]
        for k, p in list(self.agents.items()):
            code = p.poll()
            if code is None or code in self.AGENT_ENDS:
                continue
            if self._restart_due(f"agent {k}", code, f"agent_{k}.log"):
                del self._due[f"agent {k}"]
                self.start_agent(k, resume=self.checkpoint_path(k).exists())
        if not running and all(p.poll() in self.AGENT_ENDS for p in self.agents.values()):
            return self.failure  # every agent ended by itself: central's end is no failure
        for name, log in (("world", "world.log"), ("central", "central.log")):
            proc = self.world if name == "world" else self.central
            code = None if proc is None else proc.poll()
            if code is None or self.failure is not None:
                continue
            if self._restart_due(name, code, log):
                del self._due[name]
                if name == "world":
                    self.start_world()
                else:
                    self.start_central()
        if (not self._reported_slow and not self._central_alive.is_set()
                and self.central is not None and self.central.poll() is None
                and time.monotonic() - self._central_since > 60.0 and self.failure is None):
            self._reported_slow = True  # once per start of central
            print("dynafleet run: central has not come up in 60 s since it was started "
                  "(see central.log)", file=sys.stderr, flush=True)
        return self.failure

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
                what = args[args.index("fleet.apps.cli") + 1] if "fleet.apps.cli" in args else "?"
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
