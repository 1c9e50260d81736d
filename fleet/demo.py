"""``dynafleet demo``: the main job on its embedded defaults, with nothing to start by hand.

Runs seed1's comparison on the two-robot maze in-process: one symmetric agent against two
cooperative symmetric agents, 5 trials out and back, many seeded runs, then prints seed2's
per-trial report of run 0, the steps per trial with confidence intervals, and writes the figures.
"""

from __future__ import annotations

from pathlib import Path

from fleet import cliutil
from fleet.experiment import run_experiment, spec_from_args

ROOT = Path(__file__).resolve().parents[1]


def cli_main(argv: list[str]) -> int:
    p = cliutil.Parser(prog="dynafleet demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/demo", help="output directory (default runs/demo)")
    p.add_argument("--runs", type=cliutil.positive_int, default=50)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--physical", action="store_true",
                   help="the distributed physical fleet instead: embedded router, pybullet "
                        "world, central with camera tracking and control, 2 agent processes")
    a = p.parse_args(argv)
    maze = ROOT / "mazes" / "two_robot.maze"
    if a.physical:
        from fleet import runner

        out = Path(a.out)
        args = ["--maze", str(maze), "--agents", "2", "--trials", "10", "--executor",
                "physical", "--cruise", "10", "--seed", "1", "--out", str(out),
                "--fleet", "demo"]
        if a.quiet:
            args.append("--quiet")
        rc = runner.cli_main(args)
        if (out / "summary.json").exists():
            from fleet import plots

            written = plots.make_figures(out, out / "figures")
            print("figures: " + ", ".join(str(p) for p in written))
        print(f"camera frames and animation: {out / 'camera'}")
        return rc
    args = ["--maze", str(maze), "--agents", "1,2", "--trials", "10", "--runs", str(a.runs),
            "--out", a.out, "--seed", "1"]
    if a.quiet:
        args.append("--quiet")
    summary = run_experiment(spec_from_args(args))
    first = {c["label"]: c["trials"][0]["mean"] for c in summary["configurations"]}
    print("first trial, mean steps: " + ", ".join(f"{k}: {v:.1f}" for k, v in first.items()))
    print(f"figures: {a.out}/steps_per_trial.png, {a.out}/policy_agent0.png")
    return 0
