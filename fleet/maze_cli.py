"""``dynafleet maze``: generate a solvable maze file, or show one with its shortest paths."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleet import options as cliutil
from fleet.core.maze import generate_maze, load_maze, shortest_path, shortest_path_length


@dataclass(frozen=True)
class GenerateOptions:
    """``dynafleet maze generate``: a random solvable maze."""

    rows: int
    """Rows of the maze."""
    cols: int
    """Columns of the maze."""
    density: float = 0.25
    """Probability that a cell is an obstacle."""
    agents: int = 1
    """Starts to place (agents 0-9 as digits, 10-15 as S)."""
    seed: int = 0
    """Seed of the obstacle draw."""
    out: str = "-"
    """File to write (-: stdout)."""


def build_parser() -> cliutil.Parser:
    p = cliutil.Parser(prog="dynafleet maze", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="action", required=True, parser_class=cliutil.Parser)
    g = sub.add_parser("generate", help="write a random solvable maze")
    cliutil.add_config_options(g, GenerateOptions, prefix="g.")
    s = sub.add_parser("show", help="check a maze file and print it with its shortest paths")
    s.add_argument("file")
    return p


def cli_main(argv: list[str]) -> int:
    ns = build_parser().parse_args(argv)
    if ns.action == "generate":
        values = cliutil.given(ns, "g.")
        missing = [f"--{k}" for k in ("rows", "cols") if k not in values]
        if missing:
            raise cliutil.UsageError(f"the following arguments are required: "
                                     f"{', '.join(missing)}")
        a = cliutil.config_from(GenerateOptions, values)
        maze = generate_maze(a.rows, a.cols, a.density, a.agents, np.random.default_rng(a.seed))
        d = [shortest_path_length(maze, s) for s in maze.starts]
        header = (f"; dynafleet maze generate --rows {a.rows} --cols {a.cols} --density "
                  f"{a.density} --agents {a.agents} --seed {a.seed}\n; shortest paths: "
                  + ", ".join(f"agent {k}: {v}" for k, v in enumerate(d)) + "\n")
        text = header + maze.to_text()
        if a.out == "-":
            sys.stdout.write(text)
        else:
            Path(a.out).write_text(text, encoding="utf-8")
            print(f"wrote {a.out} ({a.rows}x{a.cols}, {int(maze.obstacles.sum())} obstacles)")
        return 0
    maze = load_maze(ns.file)
    print(f"{ns.file}: {maze.rows} rows x {maze.cols} cols, {int(maze.obstacles.sum())} "
          f"obstacles, goal {maze.goal}, {len(maze.starts)} start(s)")
    grid = [list(row) for row in maze.to_text().splitlines()]
    for k, s in enumerate(maze.starts):
        path = shortest_path(maze, s)
        print(f"  agent {k}: start {s}, shortest path {len(path) - 1} steps")
        if k == 0:
            for cell in path[1:-1]:
                if grid[cell[0]][cell[1]] == ".":
                    grid[cell[0]][cell[1]] = "*"
    print("\n".join("".join(r) for r in grid))
    return 0
