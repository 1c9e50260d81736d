"""``dynafleet central``: the central process (DESIGN §1, §6, §7, §10).

:class:`CentralConfig` is everything the process needs; :func:`main` builds the executor, the
:class:`central.service.StepService` over it and the :class:`central.node.CentralNode` on a zenoh
session, and runs until SIGTERM/SIGINT (or ``stop``):

- ``executor="grid"``: steps are answered at once from the maze (only central reads it), inside
  the queries' callbacks; central's loop only watches the agents' liveliness.
- ``executor="physical"``: central is not given the maze. It drives the world process in
  lock-step through :class:`central.physical.zenoh_world.ZenohWorld` and answers steps with
  :class:`central.physical.executor.PhysicalExecutor` (camera, tracking, cell vision, control);
  its loop pumps the executor (a camera frame only while a robot moves), publishes the annotated
  camera picture for the live view and records frames for the figures.

At exit central writes its status (``status_file``), closes the journal and the session.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from central.config import CentralConfig, Executor
from central.defaults import EXIT_JOURNAL_FAILED
from central.executor import CentralExecutor
from central.node import CentralNode
from central.service import StepService, rank_for
from fleet.core.grid_executor import GridExecutor
from fleet.core.maze import MazeError, load_maze
from fleet.radio.serial_port import SerialLineError
from fleet.store.files import write_atomically
from fleet.store.journal import JournalError
from fleet.wire.session import (
    CLOSE_TIMEOUT_S,
    OpenStopped,
    RouterUnreachable,
    close_quietly,
    exit_watchdog,
    open_step_listener,
    stop_on_signals,
)

__all__ = ["EXIT_JOURNAL_FAILED", "Attach", "CentralConfig", "Executor", "Extension", "GridRun",
           "check_journal", "main"]



@dataclass
class Extension:
    """Something an application runs beside central on its session (the live view)."""

    close: Callable[[], None]
    camera_sink: Callable[[bytes], None] | None = None
    """Takes central's annotated camera pictures (physical executor)."""


#: ``attach(session, service)``: started once the node answers, closed at exit.
Attach = Callable[[Any, StepService], Extension]


class Run(Protocol):
    """One executor's run on central's loop: :class:`GridRun` or
    :class:`central.physical.runtime.PhysicalRun`."""

    @property
    def executor(self) -> CentralExecutor: ...

    agents: int

    def start(self, session: Any, service: StepService, camera_sink: Any = None) -> None: ...

    def loop(self, stop: threading.Event, node: CentralNode, service: StepService) -> int: ...

    def close(self) -> None: ...

    def finish(self, service: StepService) -> None: ...

    def write_figures(self) -> None: ...


def check_journal(path: Path) -> None:
    """A journal central can use: a file (or none yet) it may read and append to; else
    :class:`fleet.store.journal.JournalError` (one line, exit 2), before any session."""
    if path.exists() and not path.is_file():
        raise JournalError(f"journal {path} is not a file")
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise JournalError(f"journal {path} cannot be written: {exc.strerror or exc}") from None


class GridRun:
    """The grid executor: steps answered from the maze inside the queries' callbacks; the loop
    only watches the agents' liveliness."""

    def __init__(self, config: CentralConfig) -> None:
        assert config.maze is not None
        maze = load_maze(config.maze)  # a bad maze fails before anything is opened
        self.agents = config.agents if config.agents is not None else len(maze.starts)
        if not 1 <= self.agents <= len(maze.starts):
            raise MazeError(f"maze {maze.name} has {len(maze.starts)} starts, not "
                            f"{self.agents} agents")
        self._executor = GridExecutor(maze, self.agents, rank_for(config.preset, self.agents),
                                      placed=False, traffic=config.traffic_mode)
        print(f"central: fleet {config.net.fleet!r}, maze {maze.name} {maze.rows}x{maze.cols}, "
              f"{self.agents} agents, traffic {config.traffic_mode}", flush=True)

    @property
    def executor(self) -> CentralExecutor:
        return self._executor

    def start(self, session: Any, service: StepService, camera_sink: Any = None) -> None:
        print(f"central: journal replayed {service.counters['journal_replayed']} steps",
              flush=True)

    def loop(self, stop: threading.Event, node: CentralNode, service: StepService) -> int:
        started = time.monotonic()
        while not stop.wait(0.05):
            for k in node.sweep(started):
                print(f"central: agent {k} is gone, its cell is free", flush=True)
        return 0

    def close(self) -> None:
        pass

    def finish(self, service: StepService) -> None:
        pass

    def write_figures(self) -> None:
        pass


def _open_port(config: CentralConfig) -> Any:
    """The serial line of ``--link serial:...`` (a device missing or busy fails before
    anything is opened), else None."""
    if not config.link.startswith("serial:"):
        return None
    from central.physical.serial_link import open_link  # lazy: pyserial, only for a radio

    return open_link(config.link)


def _physical_run(config: CentralConfig, session: Any, port: Any) -> Run | None:
    """The physical run, or None after one line when its camera or world is not there."""
    # lazy: OpenCV and the executor load only for --executor physical
    from central.physical.calibration import CalibrationError
    from central.physical.camera_source import CameraError
    from central.physical.runtime import PhysicalRun

    try:
        return PhysicalRun(config, session, port)
    except (CameraError, CalibrationError) as exc:  # one line, never a traceback
        print(f"central: error: {exc}", file=sys.stderr, flush=True)
        return None


def main(config: CentralConfig, stop: threading.Event | None = None,
         install_signals: bool = True, attach: Attach | None = None) -> int:
    """Run central until SIGTERM/SIGINT (or ``stop`` is set). Returns the exit code."""
    grid = GridRun(config) if config.executor == "grid" else None
    try:
        port = _open_port(config)
    except SerialLineError as exc:
        print(f"central: error: {exc}", file=sys.stderr, flush=True)
        return 2
    if config.journal is not None:
        check_journal(config.journal)  # so does a journal that cannot be used
    stop = stop_on_signals(stop, install_signals)
    service: StepService | None = None
    try:
        session = config.net.open("central", stop)
    except RouterUnreachable as exc:
        print(exc, file=sys.stderr, flush=True)
        return 2
    except OpenStopped:
        return 0
    direct = None
    try:
        with session:
            run = grid if grid is not None else _physical_run(config, session, port)
            if run is None:
                return 2
            service = StepService(run.executor, run.agents, config.journal,
                                  config.journal_sync)
            if config.step_listen is not None:
                direct = open_step_listener(config.step_listen, config.net.zenoh_config,
                                            config.net.lease_ms)
            rc = _serve(config, session, service, run, stop, attach, direct)
            if install_signals:  # journal and status are on disk: never hang in close
                exit_watchdog(rc, CLOSE_TIMEOUT_S)
    finally:
        if service is not None:
            service.close()
        close_quietly(direct)
    return rc


def _serve(config: CentralConfig, session: Any, service: StepService, run: Run,
           stop: threading.Event, attach: Attach | None, direct: Any = None) -> int:
    """Answer the fleet until ``stop`` (``direct``: the direct step link's session, or None);
    then the status, the journal, the figures."""
    service.gate.on_fault = lambda why: stop.set()  # a failed journal grants nothing more
    node = CentralNode(session, config.net.fleet, service, config.grace_s, direct)
    ext = attach(session, service) if attach is not None else None
    run.start(session, service, None if ext is None else ext.camera_sink)
    try:
        rc = run.loop(stop, node, service)
    finally:
        run.close()
        if ext is not None:
            ext.close()
    run.finish(service)
    node.close()
    if config.status_file is not None:
        data = json.dumps(node.status(), indent=1, default=str).encode()
        try:
            write_atomically(config.status_file, lambda tmp: tmp.write_bytes(data), sync=False)
        except OSError as exc:  # a full disk: the journal is what counts, and it stands
            print(f"central: status not written into {config.status_file} "
                  f"({exc.strerror or exc})", file=sys.stderr, flush=True)
    service.close()
    run.write_figures()  # last: results first
    if service.fault is not None:  # the last line of central's log: the supervisor shows it
        print(f"central: error: {service.fault}; no step is granted any more: exit "
              f"{EXIT_JOURNAL_FAILED}, to be restarted from the journal", file=sys.stderr,
              flush=True)
        return EXIT_JOURNAL_FAILED
    return rc
