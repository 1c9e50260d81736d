"""Recorded results stay the same, byte for byte: the redesigns keep behaviour.

Each file in ``tests/golden/`` is the ``legs.csv`` of one command, recorded before the layout
changed (``tests/golden/README.md`` names the commands). The same arguments must give the same
bytes, for the in-process experiment runner (1, 2 and 4 agents, both presets, with loss, and
Dyna-Q) and for a one-agent distributed run (real processes over zenoh).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
GOLDEN = REPO / "tests" / "golden"

_DEFAULT = ["--maze", "mazes/two_robot.maze", "--agents", "1,2,4", "--loss", "0,0.3",
            "--trials", "6", "--runs", "2", "--seed", "5"]
_DYNAQ = ["--maze", "mazes/random10x10.maze", "--agents", "1", "--learner", "dyna-q",
          "--no-symmetric", "--trials", "4", "--runs", "2", "--seed", "5"]

#: ``*_v1.csv`` were recorded with the default before issue 10 (now ``--preset v1``, the same
#: bytes); the others with today's default.
EXPERIMENTS = {
    "experiment_default.csv": _DEFAULT,
    "experiment_v1.csv": [*_DEFAULT, "--preset", "v1"],
    "experiment_corridors.csv": ["--maze", "mazes/corridors.maze", "--agents", "4",
                                 "--trials", "6", "--runs", "2", "--seed", "5"],
    "experiment_paper.csv": ["--maze", "mazes/two_robot.maze", "--agents", "1,2,4",
                             "--trials", "4", "--runs", "2", "--seed", "5", "--preset", "paper",
                             "--max-decisions", "3000"],
    "experiment_dynaq.csv": _DYNAQ,
    "experiment_dynaq_v1.csv": [*_DYNAQ, "--preset", "v1"],
}


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_experiment_legs_are_the_recorded_ones(tmp_path: Path, name: str) -> None:
    from fleet.cli import main

    out = tmp_path / "out"
    args = ["experiment", *EXPERIMENTS[name], "--jobs", "1", "--quiet", "--no-figures",
            "--out", str(out)]
    assert main([a if not a.startswith("mazes/") else str(REPO / a) for a in args]) == 0
    assert (out / "legs.csv").read_bytes() == (GOLDEN / name).read_bytes()


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("name,extra", [("run_one_agent.csv", []),
                                        ("run_one_agent_v1.csv", ["--preset", "v1"])])
def test_one_agent_run_legs_are_the_recorded_ones(tmp_path: Path, name: str,
                                                  extra: list[str]) -> None:
    out = tmp_path / "out"
    rc = subprocess.run([sys.executable, "-m", "fleet.cli", "run", "--maze",
                         str(REPO / "mazes" / "two_robot.maze"), "--agents", "1", "--trials", "4",
                         "--seed", "2", "--quiet", *extra, "--out", str(out)], cwd=tmp_path,
                        timeout=220).returncode
    assert rc == 0
    got = (out / "legs.csv").read_bytes()
    if extra:  # recorded when v1 was the default: only the configuration's label differs
        got = got.replace(b"\nfleet-v1-", b"\nfleet-default-")
    assert got == (GOLDEN / name).read_bytes()
