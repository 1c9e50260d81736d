"""``dynafleet run --view``: the live view of a real distributed fleet (processes + zenoh)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from fleet.transport import free_port

ROOT = Path(__file__).resolve().parents[1]


def test_run_serves_a_live_view_that_updates(tmp_path):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "run", "--maze", str(ROOT / "mazes/two_robot.maze"),
         "--agents", "2", "--trials", "4", "--out", str(tmp_path / "out"),
         "--view", f"127.0.0.1:{port}", "--fleet", f"v{port}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    seen: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/state", timeout=2) as r:
                    state = json.loads(r.read())
            except OSError:
                time.sleep(0.1)  # the server is not up yet
                continue
            if not state.get("agents"):
                time.sleep(0.1)  # nothing heard from the fleet yet
                continue
            assert state["shape"] == [8, 10] and len(state["agents"]) == 2
            total = sum(a["steps"] for a in state["agents"])
            if not seen or total != seen[-1]:
                seen.append(total)
            if len(seen) >= 3:
                break
            time.sleep(0.1)
        assert len(seen) >= 3, f"the view never showed the step count changing: {seen}"
        assert proc.wait(timeout=180) == 0
    finally:
        if proc.poll() is None:
            proc.terminate()  # the runner stops its central and agents on SIGTERM
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
        out = proc.communicate()[0].decode(errors="replace")
    assert "live view at http://127.0.0.1:" in out


def test_physical_run_streams_the_camera_to_the_view(tmp_path):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "run", "--executor", "physical",
         "--maze", str(ROOT / "mazes/seed2_fig2.maze"), "--agents", "1", "--trials", "2",
         "--planning", "20", "--cruise", "8", "--out", str(tmp_path / "out"),
         "--view", f"127.0.0.1:{port}", "--fleet", f"c{port}", "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    jpeg = b""
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and proc.poll() is None and not jpeg:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/camera.jpg",
                                            timeout=2) as r:
                    jpeg = r.read()
            except OSError:
                time.sleep(0.2)  # no server or no frame yet (404)
        assert jpeg[:2] == b"\xff\xd8", "the view never served a camera frame"
        assert proc.wait(timeout=180) == 0
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
        proc.communicate()


def test_central_serves_the_view_on_its_own(tmp_path):
    import zenoh

    from fleet.transport import router_config, tcp_endpoint

    router = tcp_endpoint(free_port())
    port = free_port()
    with zenoh.open(router_config([router])):
        proc = subprocess.Popen(
            [sys.executable, "-m", "fleet.cli", "central", "--executor", "grid", "--maze",
             str(ROOT / "mazes/two_robot.maze"), "--agents", "2", "--fleet", f"cv{port}",
             "--router", router, "--view", f"127.0.0.1:{port}"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        state = None
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and proc.poll() is None:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/state",
                                                timeout=2) as r:
                        state = json.loads(r.read())
                except OSError:
                    time.sleep(0.1)
                    continue
                if state.get("central_alive") and len(state.get("agents", [])) == 2:
                    break
                time.sleep(0.1)
            assert state is not None and state["shape"] == [8, 10]
            assert state["central_alive"] and len(state["agents"]) == 2
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
            out = proc.communicate()[0].decode(errors="replace")
    assert "live view at http://127.0.0.1:" in out
