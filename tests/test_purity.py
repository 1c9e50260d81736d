"""The pure core imports no middleware, physics, vision, clock or global randomness (DESIGN §10)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = ["fleet/core/grid.py", "fleet/core/maze.py", "fleet/core/kernels.py",
        "fleet/core/learner.py", "fleet/core/symmetric.py", "fleet/core/sim.py",
        "fleet/core/arbitration.py", "fleet/core/geometry.py", "central/physical/control.py",
        "central/physical/radio.py", "central/physical/estop_latch.py",
        "central/physical/separation.py"]
FORBIDDEN = {"zenoh", "pybullet", "cv2", "time", "datetime", "socket", "random", "threading",
             "subprocess", "multiprocessing"}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("module", PURE)
def test_pure_module_imports(module):
    bad = imported_modules(ROOT / module) & FORBIDDEN
    assert not bad, f"{module} imports {sorted(bad)}"


@pytest.mark.parametrize("module", PURE)
def test_no_global_numpy_randomness(module):
    text = (ROOT / module).read_text(encoding="utf-8")
    for call in ("np.random.seed(", "np.random.rand(", "np.random.randint(",
                 "np.random.random(", "np.random.choice("):
        assert call not in text, f"{module} uses global randomness: {call}"
