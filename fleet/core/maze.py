"""Maze files: parsing, validation, shortest paths and generation (DESIGN §2).

Format: one line per row, one character per cell: ``.`` free, ``#`` obstacle, ``G`` the goal,
``S`` a start, or a digit ``0``-``9`` for the start of agent k. Blank lines and lines starting with
``;`` are ignored. Digits fix an agent's start; every ``S`` takes the lowest agent index still free,
in reading order. Pure code apart from :func:`load_maze`, which only reads the file.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleet.core.grid import DELTAS, Cell

FREE_CH, OBSTACLE_CH, GOAL_CH, START_CH = ".", "#", "G", "S"
#: ``dynafleet maze generate`` writes at most this many starts (the physical world's robots).
MAX_GENERATED_AGENTS = 16
MAX_SIDE = 1000


class MazeError(ValueError):
    """A maze that cannot be used; the message names file, line and column where it can."""


@dataclass(frozen=True, eq=False)
class Maze:
    """A grid maze. ``obstacles`` is a bool array ``[rows, cols]``; ``starts[k]`` is agent k's."""

    obstacles: np.ndarray
    goal: Cell
    starts: tuple[Cell, ...]
    name: str = "maze"

    @property
    def rows(self) -> int:
        return int(self.obstacles.shape[0])

    @property
    def cols(self) -> int:
        return int(self.obstacles.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    def is_obstacle(self, cell: Cell) -> bool:
        """True for a black cell and for any cell off the grid."""
        r, c = cell
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            return True
        return bool(self.obstacles[r, c])

    def to_text(self) -> str:
        chars = np.where(self.obstacles, OBSTACLE_CH, FREE_CH).astype(object)
        chars[self.goal] = GOAL_CH
        for k, s in enumerate(self.starts):
            chars[s] = str(k) if k < 10 else START_CH
        return "\n".join("".join(row) for row in chars) + "\n"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Maze):
            return NotImplemented
        return (
            np.array_equal(self.obstacles, other.obstacles)
            and self.goal == other.goal
            and self.starts == other.starts
        )

    __hash__ = None  # type: ignore[assignment]


def parse_maze(text: str, source: str = "<maze>", name: str | None = None) -> Maze:
    """Parse maze text; MazeError names ``source:line:col`` of the first problem."""
    rows: list[str] = []
    line_numbers: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r")
        if not line.strip() or line.lstrip().startswith(";"):
            continue
        line = line.rstrip()
        if rows and len(line) != len(rows[0]):
            raise MazeError(
                f"{source}:{lineno}:{min(len(line), len(rows[0])) + 1}: row has {len(line)} "
                f"cells, expected {len(rows[0])} like line {line_numbers[0]}"
            )
        rows.append(line)
        line_numbers.append(lineno)
    if not rows:
        raise MazeError(f"{source}:1:1: maze has no rows")
    n_rows, n_cols = len(rows), len(rows[0])
    if n_rows > MAX_SIDE or n_cols > MAX_SIDE:
        raise MazeError(f"{source}:1:1: maze is {n_rows}x{n_cols}, at most {MAX_SIDE} per side")
    obstacles = np.zeros((n_rows, n_cols), dtype=bool)
    goal: Cell | None = None
    numbered: dict[int, Cell] = {}
    plain: list[Cell] = []
    for r, (line, lineno) in enumerate(zip(rows, line_numbers, strict=True)):
        for c, ch in enumerate(line):
            where = f"{source}:{lineno}:{c + 1}"
            if ch == OBSTACLE_CH:
                obstacles[r, c] = True
            elif ch == FREE_CH:
                pass
            elif ch == GOAL_CH:
                if goal is not None:
                    raise MazeError(f"{where}: second goal 'G' (first at row {goal[0]}, col "
                                    f"{goal[1]})")
                goal = (r, c)
            elif ch == START_CH:
                plain.append((r, c))
            elif ch.isdigit() and ch.isascii():
                k = int(ch)
                if k in numbered:
                    raise MazeError(f"{where}: second start of agent {k}")
                numbered[k] = (r, c)
            else:
                raise MazeError(
                    f"{where}: unexpected character {ch!r} (expected one of . # G S 0-9)"
                )
    if goal is None:
        raise MazeError(f"{source}:{line_numbers[-1]}:1: maze has no goal 'G'")
    n_agents = len(numbered) + len(plain)
    if n_agents == 0:
        raise MazeError(f"{source}:{line_numbers[-1]}:1: maze has no start 'S' or 0-9")
    starts: list[Cell | None] = [None] * max(n_agents, max(numbered, default=-1) + 1)
    for k, cell in numbered.items():
        starts[k] = cell
    it = iter(plain)
    for k in range(len(starts)):
        if starts[k] is None:
            nxt = next(it, None)
            if nxt is None:
                raise MazeError(f"{source}:1:1: agents are numbered up to "
                                f"{len(starts) - 1} but agent {k} has no start")
            starts[k] = nxt
    maze = Maze(obstacles, goal, tuple(s for s in starts if s is not None),
                name=name or Path(source).stem)
    dist = bfs_distances(maze, goal)
    for k, s in enumerate(maze.starts):
        if dist[s] < 0:
            lineno = line_numbers[s[0]]
            raise MazeError(f"{source}:{lineno}:{s[1] + 1}: the goal is unreachable from the "
                            f"start of agent {k}")
    return maze


def load_maze(path: str | Path) -> Maze:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MazeError(f"{p}: no such maze file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MazeError(f"{p}: cannot read maze file: {exc}") from None
    return parse_maze(text, source=str(p), name=p.stem)


def bfs_distances(maze: Maze, source: Cell) -> np.ndarray:
    """Steps from ``source`` to every cell through free cells; -1 where unreachable."""
    dist = np.full(maze.shape, -1, dtype=np.int64)
    if maze.is_obstacle(source):
        return dist
    dist[source] = 0
    queue: deque[Cell] = deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in DELTAS:
            n = (r + int(dr), c + int(dc))
            if not maze.is_obstacle(n) and dist[n] < 0:
                dist[n] = dist[r, c] + 1
                queue.append(n)
    return dist


def shortest_path_length(maze: Maze, start: Cell, goal: Cell | None = None) -> int:
    """Length of a shortest path; MazeError when there is none."""
    goal = maze.goal if goal is None else goal
    d = int(bfs_distances(maze, goal)[start])
    if d < 0:
        raise MazeError(f"{maze.name}: no path from {start} to {goal}")
    return d


def shortest_path(maze: Maze, start: Cell, goal: Cell | None = None) -> list[Cell]:
    """One shortest path ``[start, ..., goal]`` (ties broken in action order)."""
    goal = maze.goal if goal is None else goal
    dist = bfs_distances(maze, goal)
    if dist[start] < 0:
        raise MazeError(f"{maze.name}: no path from {start} to {goal}")
    path = [start]
    cur = start
    while cur != goal:
        for dr, dc in DELTAS:
            n = (cur[0] + int(dr), cur[1] + int(dc))
            if not maze.is_obstacle(n) and dist[n] == dist[cur] - 1:
                cur = n
                break
        path.append(cur)
    return path


def generate_maze(rows: int, cols: int, density: float, agents: int,
                  rng: np.random.Generator, max_tries: int = 1000,
                  name: str | None = None) -> Maze:
    """A random solvable maze: goal at the bottom-right corner, starts packed at the top-left.

    Obstacles are drawn independently with probability ``density``; draws whose goal is not
    reachable from every start are rejected (seeded, so the result is reproducible).
    """
    if rows < 1 or cols < 1 or rows > MAX_SIDE or cols > MAX_SIDE:
        raise MazeError(f"rows and cols must be in 1..{MAX_SIDE}, got {rows}x{cols}")
    if not 0.0 <= density < 1.0:
        raise MazeError(f"density must be a probability in [0, 1), got {density}")
    if not 1 <= agents <= MAX_GENERATED_AGENTS:
        raise MazeError(f"agents must be in 1..{MAX_GENERATED_AGENTS}, got {agents}")
    if agents + 1 > rows * cols:
        raise MazeError(f"a {rows}x{cols} maze has no room for {agents} starts and a goal")
    goal = (rows - 1, cols - 1)
    # Starts fill the cells nearest the top-left corner, in order of (row + col, row).
    order = sorted(((r, c) for r in range(rows) for c in range(cols) if (r, c) != goal),
                   key=lambda rc: (rc[0] + rc[1], rc[0]))
    # Agents 0-9 are written as digits, the others as ``S`` (numbered in reading order when
    # read back): their starts go in reading order, so the text reads back as the same maze.
    starts = tuple(order[:min(agents, 10)]) + tuple(sorted(order[10:agents]))
    keep = np.zeros((rows, cols), dtype=bool)
    keep[goal] = True
    for s in starts:
        keep[s] = True
    for _ in range(max_tries):
        obstacles = (rng.random((rows, cols)) < density) & ~keep
        maze = Maze(obstacles, goal, starts, name=name or f"random{rows}x{cols}")
        dist = bfs_distances(maze, goal)
        if all(dist[s] >= 0 for s in starts):
            return maze
    raise MazeError(f"no solvable {rows}x{cols} maze at density {density} in {max_tries} tries")


def render_maze(maze: Maze, visits: np.ndarray | None = None,
                known_obstacles: np.ndarray | None = None) -> str:
    """Text picture of a maze, or seed2's per-trial report when ``visits`` is given.

    With ``visits``: every visited cell shows its visit count, ``#`` marks identified obstacles,
    ``G`` the goal, and unvisited cells are blank (seed2 §5).
    """
    if visits is None:
        return maze.to_text()
    width = max(2, len(str(int(visits.max(initial=0)))) + 1)
    lines = []
    for r in range(maze.rows):
        cells = []
        for c in range(maze.cols):
            if known_obstacles is not None and known_obstacles[r, c]:
                s = "#"
            elif (r, c) == maze.goal and visits[r, c] == 0:
                s = "G"
            elif visits[r, c] > 0:
                s = str(int(visits[r, c]))
            else:
                s = "."
            cells.append(s.rjust(width))
        lines.append("".join(cells))
    return "\n".join(lines) + "\n"
