"""The live view's demo: an in-process grid fleet served live, slowed down for a human (DESIGN §9).

``python -m fleet.view --maze mazes/two_robot.maze --agents 2 --port 8080`` runs
:func:`fleet.core.sim.run_fleet` with a :class:`~fleet.view.sources.SimSource` as its
``on_round`` callback and serves the page on loopback.
"""

from __future__ import annotations

import argparse
import sys
import threading

from fleet.view.server import ViewServer
from fleet.view.sources import SimSource
from fleet.view.state import ViewState


def demo_main(argv: list[str] | None = None) -> int:
    """An in-process grid fleet (``run_fleet``) served live, slowed for a human."""
    from fleet.core.learner import PRESETS
    from fleet.core.maze import MazeError, load_maze
    from fleet.core.sim import run_fleet

    p = argparse.ArgumentParser(prog="python -m fleet.view",
                                description="Live view of an in-process grid fleet.")
    p.add_argument("--maze", default="mazes/two_robot.maze")
    p.add_argument("--agents", type=int, default=2)
    p.add_argument("--trials", type=int, default=20, help="trials (legs) per agent")
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--loss", type=float, default=0.0, help="message loss probability")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--allow-remote", action="store_true",
                   help="allow binding to a non-loopback address")
    p.add_argument("--delay", type=float, default=0.05, help="seconds to sleep per round")
    p.add_argument("--period", type=float, default=0.1, help="seconds between snapshots")
    p.add_argument("--exit-when-done", action="store_true",
                   help="stop serving when the fleet has finished")
    a = p.parse_args(argv)
    try:
        maze = load_maze(a.maze)
        state = ViewState()
        server = ViewServer(state, a.host, a.port, allow_remote=a.allow_remote).start()
    except (MazeError, ValueError, OSError) as exc:
        print(f"python -m fleet.view: {exc}", file=sys.stderr)
        return 2
    print(f"live view at {server.url}  (Ctrl-C to stop)", flush=True)
    source = SimSource(state, maze, fleet=maze.name, legs=a.trials, period_s=a.period,
                       delay_s=a.delay)
    try:
        run = run_fleet(maze, a.agents, PRESETS[a.preset], a.trials, a.seed, loss=a.loss,
                        on_round=source)
        source.publish(run.agents)
        print(f"fleet done after {run.rounds} rounds", flush=True)
        if not a.exit_when_done:
            threading.Event().wait()
    except KeyboardInterrupt:
        pass
    except (MazeError, ValueError) as exc:
        print(f"python -m fleet.view: {exc}", file=sys.stderr)
        return 2
    finally:
        server.close()
    return 0

