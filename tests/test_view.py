"""The live view (issue 5): state, server, sources, and the page in headless Chromium.

The browser tests drive Debian's ``chromium`` over its DevTools protocol on a pipe
(``--remote-debugging-pipe``: NUL-terminated JSON on file descriptors 3 and 4), so they need
nothing beyond the standard library. Without ``chromium`` on PATH they are skipped, unless
``DYNAFLEET_REQUIRE_BROWSER=1`` (then they fail).
"""

from __future__ import annotations

import base64
import fcntl
import http.client
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from central.view import (
    LiveView,
    SimSource,
    SimStopped,
    ViewError,
    ViewServer,
    ViewState,
    ZenohSource,
    parse_address,
)
from fleet import messages as m
from fleet.learner import PRESETS
from fleet.maze import load_maze
from fleet.sim import run_fleet

REPO = Path(__file__).resolve().parents[1]
MAZE = REPO / "mazes" / "two_robot.maze"
TIMEOUT_S = 30.0


def wait_until(pred: Callable[[], Any], timeout_s: float = TIMEOUT_S, what: str = "") -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or pred}")
        time.sleep(0.02)


def get(url: str, host: str | None = None) -> tuple[int, bytes, str]:
    req = urllib.request.Request(url, headers={"Host": host} if host else {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers.get("Content-Type", "")


def agent_rec(k: int, **kw: Any) -> dict[str, Any]:
    rec = {"id": k, "alive": True, "finished": False, "cell": [0, k], "leg": 0, "direction": 0,
           "steps": 0, "leg_steps": 0, "steps_per_leg": [], "messages_sent": 0,
           "messages_lost": 0, "messages_rejected": 0, "deadlocks": 0, "model": None, "w": None,
           "E": None}
    rec.update(kw)
    return rec


def snapshot(agents: list[dict[str, Any]], central_alive: bool = True) -> dict[str, Any]:
    return {"fleet": "t", "executor": "grid", "shape": [3, 4], "goal": [2, 3],
            "obstacles_truth": [[1, 1]], "agents": agents, "deadlocks": 0,
            "central_alive": central_alive, "time_s": 0.0}


@pytest.fixture
def served() -> Iterator[tuple[ViewState, ViewServer]]:
    state = ViewState()
    server = ViewServer(state, "127.0.0.1", 0).start()
    try:
        yield state, server
    finally:
        server.close()


class FleetThread:
    """``run_fleet`` with a :class:`SimSource` in a thread, stoppable."""

    def __init__(self, state: ViewState, legs: int = 400, delay_s: float = 0.003) -> None:
        self.maze = load_maze(MAZE)
        self.stop = threading.Event()
        self.source = SimSource(state, self.maze, fleet="test", legs=legs, period_s=0.05,
                                delay_s=delay_s, stop=self.stop)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.legs = legs

    def _run(self) -> None:
        try:
            run = run_fleet(self.maze, 2, PRESETS["default"], self.legs, seed=3,
                            on_round=self.source)
            self.source.publish(run.agents)
        except SimStopped:
            pass
        except BaseException as exc:  # reported by the test
            self.error = exc

    def __enter__(self) -> FleetThread:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=30)
        assert self.error is None, self.error


# -- (a) state and server -------------------------------------------------------------------

def test_versions_increase_and_json_is_cached() -> None:
    st = ViewState()
    assert st.version == 0
    v1 = st.update(snapshot([agent_rec(0)]))
    v2 = st.update(snapshot([agent_rec(0, steps=5)]))
    assert (v1, v2) == (1, 2)
    v, data = st.state_json()
    assert v == 2 and st.state_json()[1] is data
    doc = json.loads(data)
    assert doc["version"] == 2 and doc["agents"][0]["steps"] == 5 and doc["camera"] is False
    with pytest.raises(TypeError):
        st.update([])  # type: ignore[arg-type]


def test_numpy_and_non_finite_values_become_json() -> None:
    st = ViewState()
    E = np.array([[np.nan, 0.123456], [np.inf, 1.0]], dtype=np.float32)
    st.update(snapshot([agent_rec(0, E=E, model=np.ones((2, 2), np.int8), steps=np.int64(4))]))
    doc = json.loads(st.state_json()[1])
    a = doc["agents"][0]
    assert a["E"] == [[0, 123], [0, 1000]] and doc["value_scale"] == 1000
    assert a["model"] == [[1, 1], [1, 1]]
    assert a["steps"] == 4


def test_state_endpoint_serves_a_sim_snapshot(served: tuple[ViewState, ViewServer]) -> None:
    state, server = served
    maze = load_maze(MAZE)
    src = SimSource(state, maze, fleet="unit", legs=2, period_s=0.0)
    run_fleet(maze, 2, PRESETS["default"], 2, seed=1, on_round=src)
    status, body, ctype = get(server.url + "state")
    assert status == 200 and ctype == "application/json"
    doc = json.loads(body)
    assert doc["version"] == src.snapshots == state.version
    assert doc["shape"] == [8, 10] and doc["goal"] == [7, 9] and doc["executor"] == "grid"
    assert [0, 4] in doc["obstacles_truth"]
    assert [a["id"] for a in doc["agents"]] == [0, 1]
    for a in doc["agents"]:
        assert np.array(a["model"]).shape == (8, 10)
        assert np.array(a["w"]).shape == (8, 10, 4)
        assert np.array(a["E"]).shape == (8, 10)
        assert a["steps"] == sum(a["steps_per_leg"]) + a["leg_steps"] > 0
        assert a["alive"] is True
    status, page, ctype = get(server.url)
    assert status == 200 and ctype.startswith("text/html") and b'id="view"' in page


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "example.com", "::"])
def test_non_loopback_bind_is_refused(host: str) -> None:
    with pytest.raises(ViewError, match="loopback"):
        ViewServer(ViewState(), host, 0)
    ViewServer(ViewState(), host, 0, allow_remote=True)  # allowed when asked for (not started)


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "::1", "127.0.0.2"])
def test_loopback_hosts_are_accepted(host: str) -> None:
    ViewServer(ViewState(), host, 0)


@pytest.mark.parametrize(("text", "expected"), [
    ("127.0.0.1:8080", ("127.0.0.1", 8080)), ("8081", ("127.0.0.1", 8081)),
    ("[::1]:9000", ("::1", 9000)), ("localhost:0", ("localhost", 0))])
def test_parse_address(text: str, expected: tuple[str, int]) -> None:
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["127.0.0.1:http", "127.0.0.1:70000", ""])
def test_parse_address_rejects(text: str) -> None:
    with pytest.raises(ViewError):
        parse_address(text)


def test_read_only_and_host_checked(served: tuple[ViewState, ViewServer]) -> None:
    _, server = served
    req = urllib.request.Request(server.url + "state", data=b"x", method="POST")
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(req, timeout=5)
    assert info.value.code == 405
    assert get(server.url + "state", host="evil.example:80")[0] == 421  # DNS rebinding
    assert get(server.url + "state", host=f"localhost:{server.port}")[0] == 200
    assert get(server.url + "nope")[0] == 404


def test_camera_endpoint(served: tuple[ViewState, ViewServer]) -> None:
    state, server = served
    assert get(server.url + "camera.jpg")[0] == 404
    with pytest.raises(ValueError):
        state.set_camera(b"not a jpeg")
    jpeg = b"\xff\xd8\xff\xe0fake"
    state.set_camera(jpeg)
    state.update(snapshot([]))
    assert get(server.url + "camera.jpg") == (200, jpeg, "image/jpeg")
    assert json.loads(get(server.url + "state")[1])["camera"] is True


def _read_event(resp: http.client.HTTPResponse) -> dict[str, Any]:
    fields: dict[str, str] = {}
    while True:
        line = resp.readline()
        if not line:
            raise AssertionError("event stream ended")
        text = line.decode().rstrip("\n")
        if text == "":
            if "data" in fields:
                return {"id": int(fields["id"]), "event": fields.get("event"),
                        "doc": json.loads(fields["data"])}
            fields.clear()
            continue
        key, _, value = text.partition(": ")
        fields[key] = value


def test_events_deliver_each_new_version(served: tuple[ViewState, ViewServer]) -> None:
    state, server = served
    state.update(snapshot([agent_rec(0)]))
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    conn.request("GET", "/events")
    resp = conn.getresponse()
    assert resp.status == 200 and resp.getheader("Content-Type") == "text/event-stream"
    first = _read_event(resp)
    assert first["event"] == "state" and first["id"] == first["doc"]["version"] == 1
    v = state.update(snapshot([agent_rec(0, steps=7)]))
    nxt = _read_event(resp)
    assert nxt["id"] == v == 2 and nxt["doc"]["agents"][0]["steps"] == 7
    conn.close()


def test_close_ends_streams_and_frees_the_port() -> None:
    state = ViewState()
    server = ViewServer(state, "127.0.0.1", 0).start()
    port = server.port
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", "/events")
    resp = conn.getresponse()
    _read_event(resp)
    t0 = time.monotonic()
    server.close()
    assert time.monotonic() - t0 < 5
    again = ViewServer(state, "127.0.0.1", port).start()  # same port: central restarting
    try:
        assert get(again.url + "state")[0] == 200
    finally:
        again.close()
        conn.close()


# -- (c) sources: dead agents, lost central -------------------------------------------------

class FakeSample:
    def __init__(self, key: str, payload: bytes = b"", kind: str = "SampleKind.PUT") -> None:
        self.key_expr = key
        self.kind = kind
        self._payload = payload

    @property
    def payload(self) -> Any:
        data = self._payload

        class P:
            def to_bytes(self) -> bytes:
                return data
        return P()


def progress(k: int, legs_done: int, leg_steps: int, total: int, seq: int,
             finished: bool = False) -> bytes:
    return m.encode(m.Progress(k, seq, legs_done, 10, leg_steps, total, total, (0, k), False,
                               finished, {"coop_sent": total, "coop_lost": 1, "rejected": 2}))


def make_status(agents: dict[int, dict[str, Any]]) -> m.Status:
    return m.Status(m.CENTRAL_ID, 1, agents, {"executed": 3})


def test_zenoh_source_dead_agent_and_central_recovery() -> None:
    state = ViewState()
    answering = [True]
    status = make_status({0: {"cell": [0, 0], "alive": True}, 1: {"cell": [0, 1], "alive": True}})
    src = ZenohSource(state, None, "f1", maze=load_maze(MAZE), agents=2, debounce_s=0.0,
                      query=lambda: status if answering[0] else None)
    for k in (0, 1):
        src.on_agent_alive(FakeSample(m.key_alive_agent("f1", k)))
        src.on_progress(FakeSample(m.key_progress("f1", k), progress(k, 0, 3, 3, 10)))
    src.on_progress(FakeSample(m.key_progress("f1", 0), progress(0, 2, 1, 12, 11)))
    src.on_progress(FakeSample(m.key_progress("f1", 1), b"\x93garbage"))
    src.poll_once()
    doc = json.loads(state.state_json()[1])
    a0, a1 = doc["agents"]
    assert doc["central_alive"] is True and doc["view_rejected"] == 1
    assert a0["alive"] and a0["leg"] == 2 and a0["steps"] == 12 and a0["steps_per_leg"] == [6, 5]
    assert a0["messages_sent"] == 12 and a0["messages_lost"] == 1 and a0["messages_rejected"] == 2
    assert a0["model"] is None and doc["shape"] == [8, 10]
    src.on_agent_alive(FakeSample(m.key_alive_agent("f1", 1), kind="SampleKind.DELETE"))
    answering[0] = False
    src.poll_once()
    doc = json.loads(state.state_json()[1])
    assert doc["agents"][1]["alive"] is False and doc["agents"][0]["alive"] is True
    assert doc["central_alive"] is False
    answering[0] = True
    src.poll_once()
    assert json.loads(state.state_json()[1])["central_alive"] is True


def test_zenoh_source_debounces_a_router_restart() -> None:
    src = ZenohSource(ViewState(), None, "f2", shape=(4, 4), agents=1, debounce_s=60.0,
                      query=lambda: None)
    src.on_agent_alive(FakeSample(m.key_alive_agent("f2", 0)))
    src.on_agent_alive(FakeSample(m.key_alive_agent("f2", 0), kind="SampleKind.DELETE"))
    assert src.snapshot()["agents"][0]["alive"] is True  # not dead yet: maybe a router restart


def test_zenoh_source_over_a_real_session() -> None:
    """Progress, liveliness and central's status over zenoh on loopback."""
    zenoh = pytest.importorskip("zenoh")
    from central.service import CentralConfig, CentralNode, StepService, rank_for
    from fleet.transport import client_config, free_port, router_config, tcp_endpoint

    ep = tcp_endpoint(free_port())
    maze = load_maze(MAZE)
    fleet = "viewz"
    with zenoh.open(router_config([ep], lease_ms=1000)) as router, \
            zenoh.open(client_config([ep], lease_ms=1000)) as agent_s:
        live = LiveView(router, fleet, "127.0.0.1:0", maze=maze, agents=2, period_s=0.1).start()
        live.source.debounce_s = 0.2
        central_s = zenoh.open(client_config([ep], lease_ms=1000))
        node = CentralNode(CentralConfig(maze=MAZE, fleet=fleet), central_s,
                           StepService(maze, 2, rank_for("default", 2)))
        try:
            tokens = [agent_s.liveliness().declare_token(m.key_alive_agent(fleet, k))
                      for k in (0, 1)]

            def doc() -> dict[str, Any]:
                agent_s.put(m.key_progress(fleet, 0), progress(0, 1, 2, 9, time.time_ns()))
                status, body, _ = get(live.url + "state")
                assert status == 200
                return dict(json.loads(body))

            wait_until(lambda: doc()["central_alive"] and doc()["agents"][0]["steps"] == 9
                       and all(a["alive"] for a in doc()["agents"]), what="a live fleet")
            tokens[1].undeclare()
            wait_until(lambda: not doc()["agents"][1]["alive"], what="agent 1 shown dead")
            node.close()
            central_s.close()
            wait_until(lambda: not doc()["central_alive"], what="central shown unreachable")
            central_s = zenoh.open(client_config([ep], lease_ms=1000))
            node = CentralNode(CentralConfig(maze=MAZE, fleet=fleet), central_s,
                               StepService(maze, 2, rank_for("default", 2)))
            wait_until(lambda: doc()["central_alive"], what="central back")
            tokens[0].undeclare()
        finally:
            live.close()
            node.close()
            central_s.close()


# -- (b) the page in headless Chromium ------------------------------------------------------

def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("DYNAFLEET_REQUIRE_BROWSER") == "1":
            pytest.fail("chromium is not installed but DYNAFLEET_REQUIRE_BROWSER=1 "
                        "(apt-get install -y chromium)")
        pytest.skip("chromium is not installed (apt-get install -y chromium); "
                    "set DYNAFLEET_REQUIRE_BROWSER=1 to make this a failure")
    return path


def _high_fd(fd: int) -> int:
    high = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
    os.close(fd)
    return high


class Browser:
    """Headless Chromium driven over the DevTools protocol on a pipe (stdlib only)."""

    def __init__(self, exe: str, profile: str) -> None:
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        # Out of the way of 3 and 4, or the shell's redirections below would clobber them.
        to_child_r, from_child_w = (_high_fd(to_child_r), _high_fd(from_child_w))
        args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run", "--no-default-browser-check",
                "--disable-extensions", "--mute-audio", "--hide-scrollbars",
                "--window-size=1280,900", f"--user-data-dir={profile}",
                "--remote-debugging-pipe", "about:blank"]
        # Chromium reads commands on fd 3 and writes on fd 4; bash puts our pipes there (dash
        # cannot name descriptors above 9).
        cmd = ["bash", "-c", f'exec "$@" 3<&{to_child_r} 4>&{from_child_w}', "bash", *args]
        self.proc = subprocess.Popen(cmd, pass_fds=(to_child_r, from_child_w),
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_child_r)
        os.close(from_child_w)
        self._id = 0
        self._cond = threading.Condition()
        self._replies: dict[int, dict[str, Any]] = {}
        self.events: list[dict[str, Any]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._from_child, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                break
            buf += chunk
            *msgs, buf = buf.split(b"\0")
            with self._cond:
                for raw in msgs:
                    msg = json.loads(raw)
                    if "id" in msg:
                        self._replies[msg["id"]] = msg
                    else:
                        self.events.append(msg)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def send(self, method: str, params: dict[str, Any] | None = None,
             session: str | None = None, timeout_s: float = TIMEOUT_S) -> dict[str, Any]:
        with self._cond:
            self._id += 1
            mid = self._id
        msg: dict[str, Any] = {"id": mid, "method": method, "params": params or {}}
        if session is not None:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while mid not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise AssertionError(f"chromium did not answer {method}")
                self._cond.wait(min(left, 0.5))
            reply = self._replies.pop(mid)
        if "error" in reply:
            raise AssertionError(f"{method}: {reply['error']}")
        return dict(reply.get("result", {}))

    def open(self, url: str) -> Page:
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget", {"targetId": target,
                                                      "flatten": True})["sessionId"]
        page = Page(self, session)
        for domain in ("Runtime", "Log", "Page"):
            self.send(f"{domain}.enable", session=session)
        self.send("Page.navigate", {"url": url}, session=session)
        return page

    def close(self) -> None:
        try:
            self.send("Browser.close", timeout_s=5)
        except (AssertionError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        for fd in (self._to_child, self._from_child):
            try:
                os.close(fd)
            except OSError:
                pass


class Page:
    def __init__(self, browser: Browser, session: str) -> None:
        self.browser = browser
        self.session = session

    def eval(self, expression: str) -> Any:
        r = self.browser.send("Runtime.evaluate", {"expression": expression,
                                                   "returnByValue": True}, self.session)
        if "exceptionDetails" in r:
            raise AssertionError(f"evaluating {expression!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def errors(self) -> list[str]:
        """JS exceptions, console errors and error log entries of this page so far."""
        out = []
        with self.browser._cond:
            events = [e for e in self.browser.events if e.get("sessionId") == self.session]
        for e in events:
            method, p = e.get("method"), e.get("params", {})
            if method == "Runtime.exceptionThrown":
                out.append(json.dumps(p.get("exceptionDetails", {}))[:500])
            elif method == "Runtime.consoleAPICalled" and p.get("type") == "error":
                out.append(json.dumps(p.get("args", []))[:500])
            elif method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                entry = p["entry"]
                # a refused connection while the view server restarts is expected, not a bug
                if entry.get("source") != "network":
                    out.append(f"{entry.get('source')}: {entry.get('text')}")
        try:
            out.extend(self.eval("window.__errors || []"))
        except AssertionError as exc:
            out.append(str(exc))
        return out

    def dom(self) -> dict[str, Any]:
        v = self.eval("""(() => {
            const v = document.getElementById('view');
            if (!v) return null;
            return {version: Number(v.dataset.version), link: v.dataset.link,
                    central: v.dataset.central,
                    banner: document.getElementById('banner').classList.contains('show')
                            ? document.getElementById('banner').textContent : '',
                    agents: [...document.querySelectorAll('.agent')].map(e => ({
                        id: Number(e.dataset.agent), steps: Number(e.dataset.steps),
                        state: e.dataset.state}))};
        })()""")
        return v or {"version": 0, "agents": [], "link": "", "central": "", "banner": ""}

    def screenshot(self, path: Path) -> None:
        data = self.browser.send("Page.captureScreenshot", {"format": "png"},
                                 self.session)["data"]
        path.write_bytes(base64.b64decode(data))


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    exe = chromium_path()
    with tempfile.TemporaryDirectory(prefix="dynafleet-chromium-") as profile:
        b = Browser(exe, profile)
        try:
            b.send("Browser.getVersion")
            yield b
        finally:
            b.close()


def test_page_shows_a_running_grid_fleet(browser: Browser, tmp_path: Path) -> None:
    state = ViewState()
    with ViewServer(state, "127.0.0.1", 0) as server, FleetThread(state):
        page = browser.open(server.url)
        first = wait_until(lambda: (d := page.dom()) and len(d["agents"]) == 2
                           and all(a["steps"] > 0 for a in d["agents"]) and d,
                           what="both agents with steps on the page")
        assert not page.errors(), page.errors()
        assert [a["id"] for a in first["agents"]] == [0, 1]
        assert first["link"] == "live" and first["banner"] == ""
        second = wait_until(
            lambda: (d := page.dom()) and d["version"] > first["version"]
            and sum(a["steps"] for a in d["agents"]) > sum(a["steps"] for a in first["agents"])
            and d, what="the step count to change")
        assert all(a["state"] == "alive" for a in second["agents"])
        assert page.eval("document.querySelector('#maze').width") > 100
        shot = tmp_path / "live_view.png"
        page.screenshot(shot)
        assert shot.stat().st_size > 5000 and shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert not page.errors(), page.errors()


def test_page_shows_dead_agents_and_central_loss(browser: Browser) -> None:
    state = ViewState()
    state.update(snapshot([agent_rec(0, steps=3), agent_rec(1, steps=4)]))
    with ViewServer(state, "127.0.0.1", 0) as server:
        page = browser.open(server.url)
        wait_until(lambda: [a["state"] for a in page.dom()["agents"]] == ["alive", "alive"],
                   what="two live agents")
        state.update(snapshot([agent_rec(0, steps=5), agent_rec(1, steps=4, alive=False)]))
        wait_until(lambda: [a["state"] for a in page.dom()["agents"]] == ["alive", "dead"],
                   what="agent 1 shown dead")
        state.update(snapshot([agent_rec(0, steps=6), agent_rec(1, alive=False)],
                              central_alive=False))
        wait_until(lambda: "reconnecting" in page.dom()["banner"], what="the reconnecting banner")
        assert page.dom()["central"] == "unreachable"
        state.update(snapshot([agent_rec(0, steps=7), agent_rec(1, alive=False)]))
        wait_until(lambda: page.dom()["banner"] == "" and page.dom()["central"] == "alive",
                   what="the banner to go")
        assert not page.errors(), page.errors()


def test_page_reconnects_when_the_server_restarts(browser: Browser) -> None:
    state = ViewState()
    state.update(snapshot([agent_rec(0, steps=1)]))
    server = ViewServer(state, "127.0.0.1", 0).start()
    port = server.port
    page = browser.open(server.url)
    try:
        wait_until(lambda: page.dom()["link"] == "live", what="a live stream")
        server.close()  # central going away, with the view it served
        wait_until(lambda: page.dom()["link"] in ("reconnecting", "down")
                   and "reconnecting" in page.dom()["banner"], what="the page to notice")
        fresh = ViewState()  # a restarted central starts its versions again
        fresh.update(snapshot([agent_rec(0, steps=42)]))
        server = ViewServer(fresh, "127.0.0.1", port).start()
        wait_until(lambda: page.dom()["link"] == "live" and page.dom()["banner"] == ""
                   and page.dom()["agents"][0]["steps"] == 42, what="the page to reconnect")
        assert not page.errors(), page.errors()
    finally:
        server.close()
