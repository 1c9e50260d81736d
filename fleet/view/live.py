"""The live view: a read-only web page of a running fleet (issue 5, DESIGN §9).

A :class:`ViewServer` serves, on the standard library's threading HTTP server, one page
(``page.html``: plain HTML, JavaScript and canvas, no build step, nothing from a CDN) and the
latest :class:`ViewState` snapshot as JSON (``/state``), as Server-Sent Events (``/events``, one
event per new version, at most ``max_push_hz``) and, when a physical executor provides one, the
latest camera frame with its overlay (``/camera.jpg``; ``camera_seq`` in the state counts the
frames, so the page fetches each new one once). It binds to loopback unless told otherwise and
answers ``GET``/``HEAD`` only.

Sources fill the state: :class:`SimSource` is an ``on_round`` callback of
:func:`fleet.core.sim.run_fleet` (the in-process fleet, every table visible); :class:`ZenohSource`
listens to a distributed fleet's progress, liveliness, central's status (positions, legs,
counters) and each agent's :class:`fleet.wire.messages.AgentView` (its tables, a few times a
second).
The snapshot schema (JSON)::

    {"version": int, "fleet": str, "executor": "grid"|"physical", "shape": [rows, cols],
     "goal": [r, c]|null, "obstacles_truth": [[r, c], ...]|null, "deadlocks": int,
     "central_alive": bool, "time_s": float, "camera": bool, "camera_seq": int,
     "agents": [{"id": int, "alive": bool, "finished": bool, "cell": [r, c]|null, "leg": int,
                 "direction": int, "steps": int (all real steps so far), "leg_steps": int,
                 "steps_per_leg": [int, ...] (finished legs, the latest MAX_LEGS_SHOWN),
                 "steps_per_leg_offset": int, "messages_sent": int,
                 "messages_lost": int, "messages_rejected": int, "deadlocks": int,
                 "model": [[0|1|2]]|null, "w": [[[4 floats]]]|null, "E": [[float]]|null}]}

``model`` is the agent's world model ``[row, col]`` (0 unknown, 1 free, 2 obstacle), ``w`` its
policy ``[row, col, action]`` (LEFT, RIGHT, UP, DOWN) and ``E`` the evaluation ``[row, col]`` of
the leg it is on. Snapshots may hold numpy arrays; they become JSON only when somebody asks, so a
fleet that nobody watches pays for a few array copies per period, no more. Float arrays go out as
integers in units of ``1 / value_scale`` (the document carries ``"value_scale": 1000``).

Run ``python -m fleet.view.live --maze mazes/two_robot.maze --agents 2 --port 8080`` for an
in-process demo fleet slowed down for a human.
"""

from __future__ import annotations

import argparse
import http.server
import ipaddress
import json
import math
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from fleet.wire.session import undeclare_all

PAGE_PATH = Path(__file__).with_name("page.html")
#: Float arrays (``w``, ``E``) travel as integers of value * VALUE_SCALE (the page draws, it does
#: not learn: three decimals are plenty); the document says so in ``value_scale``.
VALUE_SCALE = 1000
#: Finished legs listed per agent in a snapshot (the latest); ``steps_per_leg_offset`` says how
#: many earlier ones were left out.
MAX_LEGS_SHOWN = 500
#: An SSE comment is sent this often on a quiet stream so proxies and browsers keep it open.
KEEPALIVE_S = 10.0
LOOPBACK_NAMES = ("localhost", "localhost.localdomain", "ip6-localhost")


class ViewError(ValueError):
    """A bad view setting (address, port, rate)."""


def _is_loopback(host: str) -> bool:
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT``, ``[V6]:PORT`` or ``PORT`` -> (host, port); ValueError naming the value."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = default_host, text
    host = host.strip("[]") or default_host
    if not port.isdigit() or not 0 <= int(port) < 65536:
        raise ViewError(f"view address must look like 127.0.0.1:8080, got {text!r}")
    return host, int(port)


# -- state ------------------------------------------------------------------------------------

def _to_jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f":
            # Fixed point (value * VALUE_SCALE as an integer): json writes integers about six
            # times faster than floats, and the encoding holds the fleet's GIL.
            a = np.nan_to_num(obj.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
            return np.rint(a * VALUE_SCALE).astype(np.int64).tolist()
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple | set):
        return list(obj)
    raise TypeError(f"not JSON-serializable in a view snapshot: {type(obj).__name__}")


def _clean_floats(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean_floats(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean_floats(v) for v in obj]
    return obj


class ViewState:
    """The latest fleet snapshot, shared between a source thread and the server's threads.

    :meth:`update` replaces the snapshot and bumps ``version`` (strictly increasing). The JSON
    text is made at most once per version, on first demand.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._version = 0
        self._snapshot: dict[str, Any] = {"fleet": "", "executor": "grid", "shape": [0, 0],
                                          "goal": None, "obstacles_truth": None, "agents": [],
                                          "deadlocks": 0, "central_alive": False, "time_s": 0.0}
        self._json: bytes | None = None
        self._json_version = -1
        self._camera: bytes | None = None
        self._camera_seq = 0

    @property
    def version(self) -> int:
        with self._cond:
            return self._version

    def update(self, snapshot: dict[str, Any]) -> int:
        """Publish ``snapshot`` (see the module docstring); returns its version."""
        if not isinstance(snapshot, dict):
            raise TypeError(f"a view snapshot is a dict, got {type(snapshot).__name__}")
        with self._cond:
            self._version += 1
            self._snapshot = snapshot
            self._json = None
            self._cond.notify_all()
            return self._version

    def set_camera(self, jpeg: bytes | None) -> None:
        """The latest camera frame (JPEG, overlay drawn) or None when there is none."""
        if jpeg is not None and not (isinstance(jpeg, bytes | bytearray)
                                     and bytes(jpeg[:2]) == b"\xff\xd8"):
            raise ValueError("set_camera expects JPEG bytes (starting FF D8) or None")
        with self._cond:
            self._camera = None if jpeg is None else bytes(jpeg)
            if jpeg is not None:
                self._camera_seq += 1

    def camera(self) -> bytes | None:
        with self._cond:
            return self._camera

    @property
    def camera_seq(self) -> int:
        """Camera frames set so far (the page's cue to fetch ``/camera.jpg`` again)."""
        with self._cond:
            return self._camera_seq

    def snapshot(self) -> tuple[int, dict[str, Any]]:
        """(version, the snapshot dict as given to :meth:`update`)."""
        with self._cond:
            return self._version, self._snapshot

    def state_json(self) -> tuple[int, bytes]:
        """(version, the snapshot as JSON bytes with ``version`` and ``camera`` added)."""
        with self._cond:
            version, snap, cached = self._version, self._snapshot, self._json
            if cached is not None and self._json_version == version:
                return version, cached
            has_camera = self._camera is not None
            camera_seq = self._camera_seq
        doc = dict(snap, version=version, camera=has_camera, camera_seq=camera_seq,
                   value_scale=VALUE_SCALE)
        text = json.dumps(doc, default=_to_jsonable, separators=(",", ":"), allow_nan=True)
        if "NaN" in text or "Infinity" in text:
            text = json.dumps(_clean_floats(json.loads(text)), separators=(",", ":"))
        data = text.encode("utf-8")
        with self._cond:
            if self._version == version:
                self._json, self._json_version = data, version
        return version, data

    def wait_newer(self, version: int, timeout_s: float,
                   cancelled: Callable[[], bool] = lambda: False) -> int:
        """Block until the version is above ``version``, the timeout, or ``cancelled()`` after a
        :meth:`kick`; returns the current version."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._version <= version and not cancelled():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            return self._version

    def kick(self) -> None:
        """Wake every waiter (a closing server's event streams) without a new version."""
        with self._cond:
            self._cond.notify_all()


# -- server -----------------------------------------------------------------------------------

class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    view: ViewServer


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"
    server_version = "dynafleet-view"
    sys_version = ""

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (stdlib's name)
        pass  # a page polling every second must not fill the fleet's log

    def _headers(self, status: int, ctype: str, length: int | None,
                 extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Content-Security-Policy",
                         "default-src 'none'; script-src 'unsafe-inline'; "
                         "style-src 'unsafe-inline'; img-src 'self'; connect-src 'self'; "
                         "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        if length is not None:
            self.send_header("Content-Length", str(length))
        self.end_headers()

    def _send(self, status: int, ctype: str, body: bytes) -> None:
        self._headers(status, ctype, len(body))
        if self.command != "HEAD":
            self.wfile.write(body)

    def _host_ok(self) -> bool:
        # Against DNS rebinding: a loopback-only view answers loopback host names only.
        view = self.server.view
        if view.allow_remote:
            return True
        host = self.headers.get("Host", "")
        name = urlsplit(f"//{host}").hostname or ""
        return _is_loopback(name) or name == view.host

    def do_HEAD(self) -> None:  # noqa: N802 (stdlib's name)
        self.do_GET()

    def do_GET(self) -> None:  # noqa: N802
        view = self.server.view
        if not self._host_ok():
            self._send(421, "text/plain; charset=utf-8", b"wrong host\n")
            return
        path = urlsplit(self.path).path
        try:
            if path in ("/", "/index.html"):
                self._send(200, "text/html; charset=utf-8", view.page())
            elif path == "/state":
                _, data = view.state.state_json()
                self._send(200, "application/json", data)
            elif path == "/events":
                self._events()
            elif path == "/camera.jpg":
                jpeg = view.state.camera()
                if jpeg is None:
                    self._send(404, "text/plain; charset=utf-8", b"no camera\n")
                else:
                    self._send(200, "image/jpeg", jpeg)
            elif path == "/favicon.ico":
                self._send(204, "image/x-icon", b"")
            else:
                self._send(404, "text/plain; charset=utf-8", b"not found\n")
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            self.close_connection = True

    def _refuse(self) -> None:
        self._send(405, "text/plain; charset=utf-8", b"the live view is read-only\n")

    do_POST = do_PUT = do_DELETE = do_PATCH = _refuse  # noqa: N815

    def _events(self) -> None:
        view = self.server.view
        self._headers(200, "text/event-stream", None, {"Connection": "close"})
        self.close_connection = True
        if self.command == "HEAD":
            return
        self.wfile.write(b"retry: 1000\n\n")
        self.wfile.flush()
        with view.lock:
            view.streams += 1
            view.events_sent_by_stream.append(0)
            slot = len(view.events_sent_by_stream) - 1
        try:
            self._stream(slot)
        finally:
            with view.lock:
                view.streams -= 1

    def _stream(self, slot: int) -> None:
        view = self.server.view
        state = view.state
        sent = -1
        min_gap_s = 1.0 / view.max_push_hz
        last_push = 0.0
        while not view.closing:
            v = state.wait_newer(sent, KEEPALIVE_S, lambda: view.closing)
            if view.closing:
                break
            if v <= sent:
                self.wfile.write(b": keepalive\n\n")
                self.wfile.flush()
                continue
            gap = last_push + min_gap_s - time.monotonic()
            if gap > 0:
                time.sleep(gap)  # rate limit: a fast fleet must not flood a slow page
            v, data = state.state_json()
            self.wfile.write(b"event: state\nid: " + str(v).encode() + b"\ndata: " + data
                             + b"\n\n")
            self.wfile.flush()
            sent, last_push = v, time.monotonic()
            with view.lock:
                view.events_sent += 1
                view.events_sent_by_stream[slot] += 1


class ViewServer:
    """The live view's HTTP server, in a daemon thread; ``start()``, ``url``, ``close()``."""

    def __init__(self, state: ViewState, host: str = "127.0.0.1", port: int = 8080, *,
                 allow_remote: bool = False, max_push_hz: float = 5.0) -> None:
        if not isinstance(port, int) or not 0 <= port < 65536:
            raise ViewError(f"view port must be in 0..65535, got {port!r}")
        if not allow_remote and not _is_loopback(host):
            raise ViewError(f"the live view binds to loopback only, got host {host!r}; "
                            f"pass allow_remote=True (--view-remote) to serve {host!r}")
        if not 0.1 <= max_push_hz <= 100.0:
            raise ViewError(f"max_push_hz must be in [0.1, 100], got {max_push_hz}")
        self.state = state
        self.host = host
        self.port = port
        self.allow_remote = allow_remote
        self.max_push_hz = max_push_hz
        self.closing = False
        self.lock = threading.Lock()
        self.streams = 0
        """Event streams open right now (pages watching)."""
        self.events_sent = 0
        self.events_sent_by_stream: list[int] = []
        self._httpd: _Server | None = None
        self._thread: threading.Thread | None = None
        self._page: bytes | None = None

    def page(self) -> bytes:
        if self._page is None:
            self._page = PAGE_PATH.read_bytes()
        return self._page

    def start(self) -> ViewServer:
        """Bind and serve in a daemon thread; OSError when the address is taken."""
        if self._httpd is not None:
            return self
        family = socket.AF_INET
        try:
            if ipaddress.ip_address(self.host.strip("[]")).version == 6:
                family = socket.AF_INET6
        except ValueError:
            pass

        class Server(_Server):
            address_family = family

        httpd = Server((self.host.strip("[]"), self.port), _Handler)
        httpd.view = self
        self.port = int(httpd.server_address[1])
        self._httpd = httpd
        self._thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="dynafleet-view", daemon=True)
        self._thread.start()
        return self

    @property
    def url(self) -> str:
        host = self.host if self.host not in ("", "0.0.0.0", "::") else "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        """Stop serving, end every event stream, free the port."""
        self.closing = True
        self.state.kick()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def __enter__(self) -> ViewServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- sources ----------------------------------------------------------------------------------

def _cell(c: Any) -> list[int] | None:
    if c is None:
        return None
    r, k = int(c[0]), int(c[1])
    return None if (r, k) == (-1, -1) else [r, k]


def maze_fields(maze: Any) -> dict[str, Any]:
    """``shape``, ``goal`` and ``obstacles_truth`` of a :class:`fleet.core.maze.Maze`."""
    return {"shape": [maze.rows, maze.cols], "goal": _cell(maze.goal),
            "obstacles_truth": np.argwhere(maze.obstacles).tolist()}


class SimStopped(Exception):
    """Raised from :class:`SimSource` inside ``run_fleet`` when its ``stop`` event is set."""


class _LegTotals:
    """Running sums over an agent's finished legs, so a snapshot costs O(new legs)."""

    def __init__(self) -> None:
        self.n = 0
        self.steps: list[int] = []
        self.total_steps = 0
        self.messages_sent = 0
        self.messages_lost = 0
        self.deadlocks = 0

    def add(self, legs: Sequence[Any]) -> None:
        for s in legs[self.n:]:
            self.steps.append(int(s.steps))
            self.total_steps += int(s.steps)
            self.messages_sent += int(s.messages_sent)
            self.messages_lost += int(s.messages_lost)
            self.deadlocks += int(s.deadlocks)
        self.n = len(legs)


def agent_snapshot(agent: Any, alive: bool = True, finished: bool = False,
                   tables: bool = True, totals: _LegTotals | None = None) -> dict[str, Any]:
    """One agent's record from a learner (``DynaAgent`` or ``DynaQAgent``)."""
    if totals is None:
        totals = _LegTotals()
    totals.add(agent.completed)
    cur = agent.leg
    direction = int(agent.direction)
    shown = totals.steps[-MAX_LEGS_SHOWN:]
    rec: dict[str, Any] = {
        "id": int(agent.agent_id), "alive": alive, "finished": finished,
        "cell": list(agent.position), "leg": int(agent.legs_done), "direction": direction,
        "steps": totals.total_steps + int(cur.steps), "leg_steps": int(cur.steps),
        "steps_per_leg": shown, "steps_per_leg_offset": len(totals.steps) - len(shown),
        "messages_sent": totals.messages_sent + cur.messages_sent,
        "messages_lost": totals.messages_lost + cur.messages_lost,
        "messages_rejected": 0,
        "deadlocks": totals.deadlocks + cur.deadlocks,
        "model": None, "w": None, "E": None,
    }
    if tables:
        rec["model"] = agent.world_model()
        rec["w"] = np.array(agent.policy(), dtype=np.float32)
        rec["E"] = np.array(agent.evaluation()[min(direction, 1)], dtype=np.float32)
    return rec


class SimSource:
    """``on_round`` callback of :func:`fleet.core.sim.run_fleet` that feeds a :class:`ViewState`.

    Snapshots at most every ``period_s`` of wall time (and on the first round); ``delay_s`` sleeps
    after every round so a human can follow the demo; ``stop`` (when set) ends the run by raising
    :class:`SimStopped` out of ``run_fleet``.
    """

    def __init__(self, state: ViewState, maze: Any, fleet: str = "sim", legs: int | None = None,
                 period_s: float = 0.2, delay_s: float = 0.0,
                 stop: threading.Event | None = None) -> None:
        if period_s < 0 or delay_s < 0:
            raise ValueError(f"period_s and delay_s must be >= 0, got {period_s}, {delay_s}")
        self.state = state
        self.fleet = fleet
        self.legs = legs
        self.period_s = period_s
        self.delay_s = delay_s
        self.stop = stop
        self._static = maze_fields(maze)
        self._t0 = time.monotonic()
        self._last = -math.inf
        self.rounds = 0
        self.snapshots = 0
        self._totals: dict[int, _LegTotals] = {}

    def __call__(self, round_: int, agents: Sequence[Any]) -> None:
        self.rounds = round_
        if self.stop is not None and self.stop.is_set():
            raise SimStopped(f"stopped at round {round_}")
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            self.publish(agents)
        if self.delay_s > 0:
            time.sleep(self.delay_s)

    def publish(self, agents: Sequence[Any]) -> int:
        recs = [agent_snapshot(a, finished=self.legs is not None and a.legs_done >= self.legs,
                               totals=self._totals.setdefault(int(a.agent_id), _LegTotals()))
                for a in agents]
        self.snapshots += 1
        return self.state.update({
            "fleet": self.fleet, "executor": "grid", **self._static, "agents": recs,
            "deadlocks": sum(r["deadlocks"] for r in recs), "central_alive": True,
            "time_s": round(time.monotonic() - self._t0, 3), "rounds": self.rounds})


class ZenohSource:
    """Feeds a :class:`ViewState` from a distributed fleet over an open zenoh session.

    Listens to every agent's ``Progress`` (:func:`fleet.wire.messages.key_progress`) and tables
    (:class:`fleet.wire.messages.AgentView` on :func:`fleet.wire.messages.key_view`), the
    agents' and
    central's liveliness tokens, and asks central's status (``query``, by default
    :func:`fleet.wire.queries.query_status`) every ``period_s`` from its own thread. An agent whose
    token has been gone for ``debounce_s`` is shown dead (a router restart drops and restores
    every token at once); central is shown unreachable while its status query goes unanswered
    and recovers when it answers again. ``model``, ``w`` and ``E`` are null until an agent's
    first view arrives (and keep the last one when it dies); steps per leg are rebuilt from the
    progress stream. Callbacks only validate and store; a bad message is counted by reason
    (``view_rejections`` in the snapshot, ``view_rejected`` their total) and dropped.
    """

    def __init__(self, state: ViewState, session: Any, fleet: str, *, maze: Any = None,
                 shape: tuple[int, int] | None = None, agents: int | None = None,
                 executor: str = "grid", period_s: float = 0.5, debounce_s: float = 0.5,
                 query: Callable[[], Any] | None = None, query_timeout_s: float = 1.0) -> None:
        from fleet.wire import messages as m

        self._m = m
        self.state = state
        self.session = session
        self.fleet = m.check_fleet(fleet)
        self.executor = executor
        self.period_s = period_s
        self.debounce_s = debounce_s
        self.n_agents = agents
        self._static: dict[str, Any] = {"shape": list(shape) if shape else None, "goal": None,
                                        "obstacles_truth": None}
        if maze is not None:
            self._static = maze_fields(maze)
            if agents is None:
                self.n_agents = len(maze.starts)
        if query is None:
            def query() -> Any:
                from fleet.wire.queries import query_status
                return query_status(session, self.fleet, query_timeout_s)
        self._query = query
        self._lock = threading.Lock()
        self.progress: dict[int, Any] = {}
        self.status_agents: dict[int, dict[str, Any]] = {}
        self.status_counters: dict[str, int] = {}
        self.alive: dict[int, bool] = {}
        self.dead_since: dict[int, float] = {}
        self.legs: dict[int, list[int]] = {}
        self.central_alive = False
        self.central_token = False
        self.rejected = 0
        self.rejections = m.Rejections()
        self.views: dict[int, Any] = {}
        """The latest :class:`fleet.wire.messages.AgentView` of each agent."""
        self._view_shape: tuple[int, int] | None = None
        self.views_stale = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread: threading.Thread | None = None
        self._decls: list[Any] = []

    # -- zenoh callbacks: store only, never block ---------------------------------------------
    def on_progress(self, sample: Any) -> None:
        m = self._m
        try:
            k = m.agent_of_key(str(sample.key_expr))
            shape = tuple(self._static["shape"]) if self._static["shape"] else None
            n = self.n_agents or m.MAX_AGENTS
            msg = m.decode(bytes(sample.payload.to_bytes()), m.Progress,
                           shape=shape, agents=n)
            if k != msg.sender:
                raise m.Rejected("sender_mismatch")
        except m.Rejected as exc:
            self._reject(exc.reason)
            return
        assert isinstance(msg, m.Progress)
        with self._lock:
            old = self.progress.get(k)
            # Progress carries the agent's latest publication seq (equal for consecutive reports,
            # higher after a restart): an older seq is a late delivery, not news.
            if old is None or msg.seq >= old.seq:
                self._legs_from(k, old, msg)
                self.progress[k] = msg

    def _reject(self, reason: str) -> None:
        self.rejections.count(reason)
        with self._lock:
            self.rejected += 1

    def on_view(self, sample: Any) -> None:
        """An agent's tables: validated (grid, ids, values), then kept if newer."""
        m = self._m
        try:
            k = m.agent_of_key(str(sample.key_expr))
            n = self.n_agents or m.MAX_AGENTS
            if k is None or k >= n:
                raise m.Rejected("unknown_sender", str(sample.key_expr)[:80])
            given = self._static["shape"]
            shape = (int(given[0]), int(given[1])) if given else None
            from fleet.wire.view_messages import AgentView

            view = m.decode(bytes(sample.payload.to_bytes()), AgentView,
                            shape=shape or self._view_shape, agents=n)
            if view.sender != k:
                raise m.Rejected("sender_mismatch", f"key says {k}, view says {view.sender}")
        except m.Rejected as exc:
            self._reject(exc.reason)
            return
        with self._lock:
            fixed = shape or self._view_shape
            if fixed is None:
                self._view_shape = view.shape  # no grid given: the first view fixes it
            elif view.shape != fixed:  # two first views of different grids at once
                self.rejections.count("out_of_range")
                self.rejected += 1
                return
            old = self.views.get(k)
            if old is not None and view.seq <= old.seq:
                self.views_stale += 1  # a late or repeated delivery: not news
                return
            self.views[k] = view

    def _legs_from(self, k: int, old: Any, new: Any) -> None:
        legs = self.legs.setdefault(k, [])
        done_steps = new.total_steps - new.leg_steps
        if new.legs_done > len(legs):
            before = sum(legs)
            gained = new.legs_done - len(legs)
            # Several legs between two progress messages: only their total is known.
            each, extra = divmod(max(0, done_steps - before), gained)
            legs.extend(each + (1 if i < extra else 0) for i in range(gained))
        elif new.legs_done < len(legs):  # a resumed agent from an older checkpoint
            del legs[new.legs_done:]

    def on_agent_alive(self, sample: Any) -> None:
        k = self._m.agent_of_key(str(sample.key_expr))
        if k is None:
            return
        put = "PUT" in str(sample.kind).upper()
        with self._lock:
            self.alive[k] = put
            if put:
                self.dead_since.pop(k, None)
            else:
                self.dead_since.setdefault(k, time.monotonic())

    def on_central_alive(self, sample: Any) -> None:
        put = "PUT" in str(sample.kind).upper()
        with self._lock:
            self.central_token = put
            if not put:
                self.central_alive = False
        self._wake.set()  # ask central's status now, not at the next period

    # -- polling ------------------------------------------------------------------------------
    def poll_once(self) -> int:
        """Ask central's status once, then publish a snapshot; returns its version."""
        try:
            st = self._query()
        except Exception:
            st = None
        with self._lock:
            self.central_alive = st is not None
            if st is not None:
                self.status_agents = {int(k): dict(v) for k, v in st.agents.items()}
                self.status_counters = dict(st.counters)
        return self.publish()

    def snapshot(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._lock:
            ids = set(self.progress) | set(self.status_agents) | set(self.alive)
            if self.n_agents is not None:
                ids |= set(range(self.n_agents))
            recs = []
            for k in sorted(ids):
                p = self.progress.get(k)
                s = self.status_agents.get(k, {})
                counters = dict(p.counters) if p is not None else {}
                finished = bool(p.finished) if p is not None else bool(s.get("finished"))
                seen = k in self.alive or "alive" in s
                alive = self.alive.get(k, bool(s.get("alive", False)))
                if not alive and k in self.dead_since \
                        and now - self.dead_since[k] < self.debounce_s:
                    alive = True
                cell = _cell(p.cell) if p is not None else _cell(s.get("cell"))
                all_legs = self.legs.get(k, [])
                legs = all_legs[-MAX_LEGS_SHOWN:]
                recs.append({
                    "id": k, "alive": alive or finished, "seen": seen, "finished": finished,
                    "paused": bool(p.paused) if p is not None else False,
                    "cell": cell, "leg": p.legs_done if p is not None
                    else int(s.get("legs_done", 0)),
                    "direction": (p.legs_done % 2) if p is not None else 0,
                    "steps": p.total_steps if p is not None else 0,
                    "leg_steps": p.leg_steps if p is not None else int(s.get("leg_steps", 0)),
                    "steps_per_leg": legs, "steps_per_leg_offset": len(all_legs) - len(legs),
                    "messages_sent": counters.get("coop_sent", 0),
                    "messages_lost": counters.get("coop_lost", 0),
                    "messages_rejected": counters.get("rejected", 0),
                    "deadlocks": counters.get("deadlocks", 0),
                    "model": None, "w": None, "E": None,
                })
                v = self.views.get(k)
                if v is not None:  # the arrays as the learner gives them (agent_snapshot)
                    recs[-1].update(model=v.model, w=v.w, E=v.E)
                    if recs[-1]["cell"] is None:
                        recs[-1]["cell"] = list(v.cell)
            static = dict(self._static)
            if static["shape"] is None and self._view_shape is not None:
                static["shape"] = list(self._view_shape)
            if static["shape"] is None:
                cells = [r["cell"] for r in recs if r["cell"] is not None]
                static["shape"] = [max((c[0] for c in cells), default=0) + 1,
                                   max((c[1] for c in cells), default=0) + 1]
            if static["goal"] is None:  # no maze given: the goal as the agents know it
                goals = [list(v.goal) for v in self.views.values() if v.goal != (-1, -1)]
                static["goal"] = goals[0] if goals else None
            return {"fleet": self.fleet, "executor": self.executor, **static, "agents": recs,
                    "deadlocks": sum(r["deadlocks"] for r in recs),
                    "central_alive": self.central_alive,
                    "central_counters": dict(self.status_counters),
                    "view_rejected": self.rejected,
                    "view_rejections": self.rejections.snapshot(),
                    "time_s": round(now - self._t0, 3)}

    def publish(self) -> int:
        return self.state.update(self.snapshot())

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.poll_once()
            self._wake.wait(self.period_s)
            self._wake.clear()

    def start(self) -> ZenohSource:
        """Declare the subscribers on the session and start the polling thread."""
        m = self._m
        f = self.fleet
        if self.session is not None:
            lv = self.session.liveliness()
            self._decls = [
                self.session.declare_subscriber(m.key_progress(f), self.on_progress),
                self.session.declare_subscriber(m.key_view(f), self.on_view),
                lv.declare_subscriber(m.key_alive_agent(f), self.on_agent_alive, history=True),
                lv.declare_subscriber(m.key_alive_central(f), self.on_central_alive,
                                      history=True),
            ]
        self._thread = threading.Thread(target=self._loop, name="dynafleet-view-source",
                                        daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        undeclare_all(*self._decls)
        self._decls = []


class LiveView:
    """What ``--view HOST:PORT`` starts beside a distributed fleet: a :class:`ViewServer` fed by a
    :class:`ZenohSource` on an open session (the runner's or central's). ``state`` takes camera
    frames (:meth:`ViewState.set_camera`) from a physical executor."""

    def __init__(self, session: Any, fleet: str, address: str, *, maze: Any = None,
                 shape: tuple[int, int] | None = None, agents: int | None = None,
                 executor: str = "grid", allow_remote: bool = False,
                 period_s: float = 0.5) -> None:
        host, port = parse_address(address)
        self.state = ViewState()
        self.server = ViewServer(self.state, host, port, allow_remote=allow_remote)
        self.source = ZenohSource(self.state, session, fleet, maze=maze, shape=shape,
                                  agents=agents, executor=executor, period_s=period_s)

    def start(self) -> LiveView:
        self.server.start()
        self.source.start()
        return self

    @property
    def url(self) -> str:
        return self.server.url

    def close(self) -> None:
        self.source.close()
        self.server.close()


def jpeg_from_rgb(frame: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of an ``[H, W, 3]`` uint8 RGB image (for :meth:`ViewState.set_camera`)."""
    import cv2

    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"camera frame must be [H, W, 3] uint8, got {frame.shape} {frame.dtype}")
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return bytes(buf.tobytes())


# -- demo -------------------------------------------------------------------------------------

def demo_main(argv: list[str] | None = None) -> int:
    """An in-process grid fleet (``run_fleet``) served live, slowed for a human."""
    from fleet.core.learner import PRESETS
    from fleet.core.maze import MazeError, load_maze
    from fleet.core.sim import run_fleet

    p = argparse.ArgumentParser(prog="python -m fleet.view.live",
                                description="Live view of an in-process grid fleet.")
    p.add_argument("--maze", default="mazes/two_robot.maze")
    p.add_argument("--agents", type=int, default=2)
    p.add_argument("--trials", type=int, default=20, help="trials (legs) per agent")
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--loss", type=float, default=0.0, help="message loss probability")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--allow-remote", action="store_true",
                   help="allow binding to a non-loopback address")
    p.add_argument("--delay", type=float, default=0.05, help="seconds to sleep per round")
    p.add_argument("--period", type=float, default=0.1, help="seconds between snapshots")
    p.add_argument("--exit-when-done", action="store_true",
                   help="stop serving when the fleet has finished")
    a = p.parse_args(argv)
    try:
        maze = load_maze(a.maze)
        state = ViewState()
        server = ViewServer(state, a.host, a.port, allow_remote=a.allow_remote).start()
    except (MazeError, ValueError, OSError) as exc:
        print(f"fleet.view.live: {exc}", file=sys.stderr)
        return 2
    print(f"live view at {server.url}  (Ctrl-C to stop)", flush=True)
    source = SimSource(state, maze, fleet=maze.name, legs=a.trials, period_s=a.period,
                       delay_s=a.delay)
    try:
        run = run_fleet(maze, a.agents, PRESETS[a.preset], a.trials, a.seed, loss=a.loss,
                        on_round=source)
        source.publish(run.agents)
        print(f"fleet done after {run.rounds} rounds", flush=True)
        if not a.exit_when_done:
            threading.Event().wait()
    except KeyboardInterrupt:
        pass
    except (MazeError, ValueError) as exc:
        print(f"fleet.view.live: {exc}", file=sys.stderr)
        return 2
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(demo_main())
