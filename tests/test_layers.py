"""The layers of DESIGN §10 hold: who may import whom, checked on the code itself.

- core (``fleet.core``): imports only the core; no zenoh, pybullet, cv2 or matplotlib, no clock,
  threads, sockets, subprocesses or global randomness;
- wire (``fleet.wire``): imports only the core and the wire;
- processes (``fleet.agent``, ``central``, ``simworld``): import the core, the wire and their own
  package: central never imports simworld, simworld never central, an agent neither;
- applications (the other modules of ``fleet``, and ``bench``): anything.

Two checks: every import statement of every module (also those inside functions, which run
later), followed transitively through the project; and every module imported in a fresh
interpreter, its ``sys.modules`` read afterwards. And no import circle, anywhere.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fleet", "central", "simworld")
THIRD_PARTY_HEAVY = ("zenoh", "pybullet", "cv2", "matplotlib")
#: What no pure module may import (the pure core, and central's pure controllers).
IMPURE = {"zenoh", "pybullet", "cv2", "matplotlib", "time", "datetime", "socket", "random",
          "threading", "subprocess", "multiprocessing", "msgpack"}
#: Pure modules outside the core: central's controllers and safety rules (no I/O, no clock).
PURE_CENTRAL = ("central.physical.control", "central.physical.radio",
                "central.physical.separation", "central.physical.estop_latch")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out[module_name(path)] = path
    return out


MODULES = all_modules()


def layer(name: str) -> str:
    if name == "fleet" or name.startswith("fleet.core"):  # the package itself imports nothing
        return "core"
        return "core"
    if name.startswith("fleet.wire"):
        return "wire"
    if name.startswith("fleet.agent"):
        return "agent"
    if name.startswith("central"):
        return "central"
    if name.startswith("simworld"):
        return "simworld"
    return "app"


#: layer -> the layers it may import
ALLOWED = {
    "core": {"core"},
    "wire": {"core", "wire"},
    "agent": {"core", "wire", "agent"},
    "central": {"core", "wire", "central"},
    "simworld": {"core", "wire", "simworld"},
    "app": {"core", "wire", "agent", "central", "simworld", "app"},
}


def imports_of(path: Path) -> set[str]:
    """Every module an import statement of ``path`` names (anywhere in the file)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            for a in node.names:  # ``from fleet.wire import messages``: a module too
                names.add(f"{node.module}.{a.name}")
    return names


def project_edges() -> dict[str, set[str]]:
    """module -> the project modules it imports (a package's __init__ counts for the package)."""
    edges = {}
    for name, path in MODULES.items():
        edges[name] = {n for n in imports_of(path) if n in MODULES and n != name}
    return edges


EDGES = project_edges()


def reach(start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        for nxt in EDGES.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


@pytest.mark.parametrize("name", sorted(MODULES))
def test_imports_keep_to_the_layers(name: str) -> None:
    mine = layer(name)
    bad = sorted(n for n in reach(name) if layer(n) not in ALLOWED[mine])
    assert not bad, f"{name} ({mine}) reaches {bad} ({[layer(n) for n in bad]})"


@pytest.mark.parametrize("name", sorted(n for n in MODULES if layer(n) == "core")
                         + list(PURE_CENTRAL))
def test_pure_modules_import_nothing_impure(name: str) -> None:
    closure = {name} | reach(name)
    for mod in closure:
        top = {n.split(".")[0] for n in imports_of(MODULES[mod])}
        bad = (top & IMPURE) - ({"msgpack"} if layer(mod) == "wire" else set())
        assert not bad, f"{name} reaches {mod}, which imports {sorted(bad)}"
        text = MODULES[mod].read_text(encoding="utf-8")
        for call in ("np.random.seed(", "np.random.rand(", "np.random.randint(",
                     "np.random.random(", "np.random.choice("):
            assert call not in text, f"{mod} uses global randomness: {call}"


def test_no_import_circle() -> None:
    circles = []
    for name in sorted(MODULES):
        for nxt in EDGES[name]:
            if name in reach(nxt):
                circles.append(f"{name} -> {nxt} -> ... -> {name}")
    assert not circles, "\n".join(circles)


_PROBE = """
import json, sys
import numpy, numba  # allowed everywhere: loaded once, before the fork
import os
out = {}
for name in sys.argv[1:]:
    pid = os.fork()
    if pid == 0:
        import importlib
        importlib.import_module(name)
        loaded = sorted(m for m in sys.modules
                        if m.split(".")[0] in ("fleet", "central", "simworld", "zenoh",
                                               "pybullet", "cv2", "matplotlib"))
        sys.stdout.write(json.dumps([name, loaded]) + "\\n")
        sys.stdout.flush()
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    if status != 0:
        sys.stdout.write(json.dumps([name, None]) + "\\n")
"""


def test_every_module_loads_alone_within_its_layer() -> None:
    """Each module imported by itself in a clean interpreter (a fork taken before any project
    module was loaded): what ``sys.modules`` then holds keeps to the layers, and the core loads
    neither middleware, physics, vision nor plotting."""
    names = sorted(n for n in MODULES if not n.endswith(".__main__"))  # scripts: they run
    r = subprocess.run([sys.executable, "-c", _PROBE, *names], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    seen = dict(json.loads(line) for line in r.stdout.splitlines() if line.startswith("["))
    assert set(seen) == set(names)
    failures = []
    for name, loaded in seen.items():
        if loaded is None:
            failures.append(f"{name}: import failed")
            continue
        mine = layer(name)
        project = [m for m in loaded if m.split(".")[0] in PACKAGES and m in MODULES]
        bad = [m for m in project if layer(m) not in ALLOWED[mine]]
        heavy = sorted({m.split(".")[0] for m in loaded} & set(THIRD_PARTY_HEAVY))
        if bad:
            failures.append(f"{name} ({mine}) loaded {bad}")
        if mine == "core" and heavy:
            failures.append(f"{name} (core) loaded {heavy}")
        if mine == "wire" and set(heavy) - {"zenoh"}:
            failures.append(f"{name} (wire) loaded {heavy}")
        if name in ("central.physical.executor", "central.main") and "pybullet" in heavy:
            failures.append(f"{name} loaded pybullet: central must not need a simulator")
    assert not failures, "\n".join(failures)
