"""deploy/ holds only what is tested (DESIGN §15.5): its files are the ones listed here, the
systemd units pass ``systemd-analyze verify`` and run exactly the commands of the compose
bundle's containers, with the same files in the same places."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from fleet.containers import bundle as bd
from fleet.run_config import RunConfig

REPO = Path(__file__).resolve().parent.parent
DEPLOY = REPO / "deploy"
UNITS = DEPLOY / "systemd"
VENV_BIN = "/opt/dynafleet/.venv/bin/dynafleet"

#: Every file of deploy/ and what tests it.
TESTED = {
    "README.md": "the documentation",
    "Dockerfile": "make images, every docker test",
    "Dockerfile.deps": "make images, every docker test",
    "zenoh-router-secure.json5": "the compose bundles' access control (test_containers)",
    "zenoh-client-agent.json5": "the compose bundles' users (test_containers)",
    "zenoh-client-central.json5": "the compose bundles' users (test_containers)",
    "credentials.txt": "the compose bundles' router dictionary format (test_containers)",
    "systemd/dynafleet-router.service": "this file",
    "systemd/dynafleet-central.service": "this file",
    "systemd/dynafleet-world.service": "this file",
    "systemd/dynafleet-agent@.service": "this file",
    "robot/robot_radio.c": "test_robot_reference (compiled, decodes the codec's frames)",
}


def test_deploy_holds_only_what_is_tested() -> None:
    files = sorted(str(p.relative_to(DEPLOY)) for p in DEPLOY.rglob("*") if p.is_file())
    assert files == sorted(TESTED)


def _exec_start(unit: str, instance: str = "0") -> list[str]:
    text = (UNITS / unit).read_text()
    line = re.search(r"^ExecStart=(.*)$", text, flags=re.M)
    assert line is not None
    cmd = line.group(1).replace("%i", instance).replace(VENV_BIN, "dynafleet")
    return [w for w in shlex.split(cmd) if w != "$LINK"]


def _bindings(unit: str, instance: str = "0") -> str:
    m = re.search(r"^BindReadOnlyPaths=(.*)$", (UNITS / unit).read_text(), flags=re.M)
    assert m is not None
    return m.group(1).replace("%i", instance)


def test_units_run_what_the_containers_run(tmp_path: Path) -> None:
    """The same command lines as the bundle's services, seeing their files where the
    containers see theirs (/etc/dynafleet, state in /var/lib/dynafleet)."""
    run = RunConfig(maze=REPO / "mazes" / "two_robot.maze", agents=2, trials=2,
                    out=tmp_path / "out", executor="physical")
    b = bd.write_bundle(run, bd.ComposeSpec(), tmp_path / "b")
    text = b.compose_file.read_text()

    def command(service: str) -> list[str]:
        block = text.split(f"\n  {service}:\n", 1)[1].split("\n    volumes:", 1)[0]
        import json
        return [json.loads(w) for w in re.findall(r'^      - (".*")$', block, flags=re.M)]

    assert _exec_start("dynafleet-router.service") == command("router")
    assert _exec_start("dynafleet-central.service") == command("central")
    assert _exec_start("dynafleet-world.service") == command("world")
    assert ["sh" if w == "/bin/sh" else w for w in _exec_start("dynafleet-agent@.service",
                                                                "1")] == command("agent-1")
    for unit, where in (("dynafleet-router.service", "/etc/dynafleet/router"),
                        ("dynafleet-central.service", "/etc/dynafleet/central"),
                        ("dynafleet-world.service", "/etc/dynafleet/world"),
                        ("dynafleet-agent@.service", "/etc/dynafleet/agent-0")):
        assert _bindings(unit) == f"{where}:{bd.ETC}"
        if "router" not in unit:
            assert f"StateDirectory={bd.STATE.name}" in (UNITS / unit).read_text()


def test_systemd_units_verify(tmp_path: Path) -> None:
    """``systemd-analyze verify`` on the units, in a root that holds what they name (the
    project's environment at /opt/dynafleet, /bin/sh, systemd's own units)."""
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd; make test "
                    "installs it where it can)")
    root = tmp_path / "root"
    units = root / "etc" / "systemd" / "system"
    units.mkdir(parents=True)
    for u in UNITS.iterdir():
        shutil.copy(u, units / u.name)
    for lib in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")):
        if lib.is_dir():
            shutil.copytree(lib, root / "usr" / "lib" / "systemd" / "system", symlinks=True,
                            dirs_exist_ok=True)
            break
    venv = root / VENV_BIN.lstrip("/")
    venv.parent.mkdir(parents=True)
    venv.write_text("#!/bin/sh\n")
    venv.chmod(0o755)
    (root / "bin").mkdir()
    shutil.copy("/bin/sh", root / "bin" / "sh")
    names = ["dynafleet-router.service", "dynafleet-central.service",
             "dynafleet-world.service", "dynafleet-agent@3.service"]
    r = subprocess.run([exe, "verify", f"--root={root}",
                        *[f"/etc/systemd/system/{n}" for n in names]],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    # It would say so: a unit with a wrong key and a missing program fails.
    (units / "bad.service").write_text("[Service]\nExecStart=/opt/none\nRestartt=always\n")
    r = subprocess.run([exe, "verify", f"--root={root}", "/etc/systemd/system/bad.service"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "Restartt" in r.stderr
