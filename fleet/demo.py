"""``dynafleet demo``: the main job on its embedded defaults, with nothing to start by hand.

By default the physical fleet (DESIGN §7): an embedded zenoh router, the pybullet world process,
central with camera tracking, cell vision and control (not given the maze), and two agent
processes with symmetric cooperative learning on the two-robot maze, 5 trials out and back.
Live progress on the terminal; then the steps per trial, the results in the experiment's format
(``legs.csv``, ``summary.json``, figures) and central's annotated camera frames and animation.

``--in-process`` runs seed1's comparison instead: one symmetric agent against two cooperative
ones on the grid, many seeded runs, seed2's per-trial report and the figures.
"""

from __future__ import annotations

import json
from pathlib import Path

from fleet import options as cliutil
from fleet.experiment import run_experiment, spec_from_args

ROOT = Path(__file__).resolve().parents[1]
MAZE = ROOT / "mazes" / "two_robot.maze"


def _trial_table(summary: dict[str, object]) -> str:
    """Steps per trial (the mean over the agents of the trial's two legs) and deadlocks."""
    lines = ["trial  mean steps per leg  deadlocks"]
    trials = summary.get("trials")
    assert isinstance(trials, list)
    for t in trials:
        mean = "-" if t.get("mean") is None else f"{t['mean']:.1f}"
        lines.append(f"{t['trial'] + 1:>5}  {mean:>18}  {t.get('deadlocks_mean') or 0:>9.1f}")
    return "\n".join(lines)


def physical(out: Path, quiet: bool, view: str | None, seed: int, maze: Path = MAZE,
             legs: int = 10, json_lines: bool = False) -> int:
    from fleet import plots, runner

    args = ["--maze", str(maze), "--agents", "2", "--trials", str(legs), "--executor", "physical",
            "--seed", str(seed), "--out", str(out), "--fleet", "demo"]
    if quiet:
        args.append("--quiet")
    elif json_lines:
        args.append("--json")
    if view is not None:
        args += ["--view", view]
    rc = runner.cli_main(args)
    summary_path = out / "summary.json"
    if not summary_path.exists():
        return rc
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    written = plots.make_figures(out, out / "figures")
    camera = out / "camera"
    results = [str(out / n) for n in ("legs.csv", "summary.json")]
    figures = [str(p) for p in written]
    if json_lines:  # machine-readable to the end
        print(json.dumps({"event": "results", "trials": summary.get("trials"),
                          "results": results, "figures": figures,
                          "camera": str(camera) if camera.exists() else None}), flush=True)
        return rc
    print(_trial_table(summary))
    print("results: " + ", ".join(results))
    print("figures: " + ", ".join(figures))
    if camera.exists():
        print(f"camera frames and animation: {camera} (camera_overlay.png, frame_*.png, run.gif)")
    return rc


def cli_main(argv: list[str]) -> int:
    p = cliutil.Parser(prog="dynafleet demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    p.add_argument("--in-process", action="store_true",
                   help="seed1's comparison in one process instead (1 vs 2 agents, many runs)")
    p.add_argument("--runs", type=cliutil.positive_int, default=50,
                   help="--in-process: seeded runs per configuration")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--maze", default=str(MAZE), help="physical: maze with two starts "
                   "(default mazes/two_robot.maze)")
    p.add_argument("--trials", type=cliutil.positive_int, default=10,
                   help="physical: legs per agent (default 10: 5 trials out and back)")
    p.add_argument("--view", default=None, metavar="HOST:PORT",
                   help="physical: serve the live web view, e.g. 127.0.0.1:8080")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--quiet", action="store_true", help="no progress")
    out.add_argument("--json", action="store_true",
                     help="physical: progress and results as JSON lines on stdout")
    a = p.parse_args(argv)
    if not a.in_process:
        return physical(Path(a.out), a.quiet, a.view, a.seed, Path(a.maze), a.trials, a.json)
    args = ["--maze", str(MAZE), "--agents", "1,2", "--trials", "10", "--runs", str(a.runs),
            "--out", a.out, "--seed", str(a.seed)]
    if a.quiet:
        args.append("--quiet")
    summary = run_experiment(spec_from_args(args))
    first = {c["label"]: c["trials"][0]["mean"] for c in summary["configurations"]}
    print("first trial, mean steps: " + ", ".join(f"{k}: {v:.1f}" for k, v in first.items()))
    print(f"figures: {a.out}/steps_per_trial.png, {a.out}/policy_agent0.png")
    return 0
