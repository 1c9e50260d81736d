"""The one ``dynafleet`` command: every subcommand lives in its own module's ``cli_main(argv)``.

Subcommands are imported only when used, so ``dynafleet maze show`` never loads zenoh or pybullet.
Every bad input (a malformed maze, a wrong flag value) ends with exit code 2 and one clear line
on stderr, never a traceback.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable

from fleet.core.maze import MazeError
from fleet.options import UsageError

#: subcommand -> (module, one-line help)
__all__ = ["SUBCOMMANDS", "UsageError", "main"]

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("fleet.demo", "the main job on its embedded defaults"),
    "experiment": ("fleet.experiment", "fast in-process sweeps reproducing the papers"),
    "maze": ("fleet.maze_cli", "generate or show maze files"),
    "run": ("fleet.runner", "the distributed fleet: router, central and N agent processes"),
    "central": ("central.service", "the central process (step service, arbitration, monitor)"),
    "agent": ("fleet.agent.main", "one robot agent process"),
    "world": ("simworld.process", "the pybullet world process"),
    "stop": ("fleet.stop", "raise or release the fleet's emergency stop"),
    "plot": ("fleet.plots", "figures from recorded results"),
}


def _usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = ["usage: dynafleet COMMAND [options]   (dynafleet COMMAND --help for more)", "",
             "commands:"]
    for name, (_, text) in SUBCOMMANDS.items():
        lines.append(f"  {name.ljust(width)}  {text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"dynafleet: unknown command {name!r}; one of: {', '.join(SUBCOMMANDS)}",
              file=sys.stderr)
        return 2
    module_name = SUBCOMMANDS[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            print(f"dynafleet: command {name!r} is not available in this build", file=sys.stderr)
            return 2
        raise
    entry: Callable[[list[str]], int] = module.cli_main
    try:
        return int(entry(rest) or 0)
    except (MazeError, UsageError) as exc:
        print(f"dynafleet {name}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `dynafleet maze show F | head`
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"dynafleet {name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
