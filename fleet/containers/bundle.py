"""A compose bundle: everything one containerised fleet needs, in one directory (DESIGN §15.2).

:func:`write_bundle` turns a :class:`fleet.run_config.RunConfig` and a :class:`ComposeSpec` into

- ``compose.yml``: one service per process (``router`` or ``router-a``/``router-b``, ``world``,
  ``central``, ``agent-K``), every one on the local ``dynafleet:latest`` image with
  ``pull_policy: never``, on private networks;
- ``config/<service>.json``: each process's whole configuration (``--config``), made by
  :class:`fleet.supervisor.FleetPlan` — the code ``dynafleet run`` gives its children — with the
  containers' paths; ``config/run.json`` is the host's view of the run, for collecting it;
- ``zenoh/<process>.json5``: each process's zenoh file, mounted as its only one (the names the
  hardening issue's ``dynafleet secure-config`` writes: ``router.json5``, ``central.json5``,
  ``world.json5``, ``agent-K.json5``, ``monitor.json5``); today made from ``deploy/``'s
  user/password and access-control files with passwords drawn for this bundle, or taken as they
  are from ``ComposeSpec.zenoh_dir``;
- the maze the world builds its floor from.

Inside every container: its configuration is ``/etc/dynafleet/config.json``, its zenoh file
``/etc/dynafleet/zenoh.json5``, and the run's files live in the ``state`` volume at
``/var/lib/dynafleet`` (journal, checkpoints, results, tables, camera frames, the floor).
"""

from __future__ import annotations

import dataclasses
import json
import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleet.containers.images import IMAGE, ROOT
from fleet.options import write_config
from fleet.run_config import RunConfig

DEPLOY = ROOT / "deploy"
ETC = Path("/etc/dynafleet")
STATE = Path("/var/lib/dynafleet")
ROUTER_PORT = 7447
VIEW_PORT = 8080
#: The zenoh files a bundle mounts, by process (issue 11's ``secure-config`` output names).
ZENOH_FILES = ("router.json5", "central.json5", "world.json5", "monitor.json5")


@dataclass(frozen=True)
class ComposeSpec:
    """How the fleet is laid out in containers."""

    sites: int = 1
    """1: one router; 2: two linked routers (site A: router-a, world, central and the first
    agents; site B: router-b and the other agents)."""
    site_b: tuple[int, ...] | None = None
    """Two sites: the agents at site B (default: the upper half)."""
    view_port: int | None = None
    """Publish central's live view on 127.0.0.1:PORT of the host."""
    router_port: int | None = None
    """Publish (site A's) router on 127.0.0.1:PORT of the host (the host's monitor)."""
    net_admin: tuple[int, ...] = ()
    """Agents whose containers may shape their own traffic (tc, iptables: NET_ADMIN)."""
    restart_retries: int = 5
    """Restarts the engine makes of a process that failed (restart: on-failure:N)."""
    zenoh_dir: Path | None = None
    """The zenoh files of ``dynafleet secure-config`` (one per process and tls/), used as they
    are instead of the ones made from deploy/."""
    image: str = IMAGE
    """The image every service runs (local; never pulled)."""
    stop_grace_s: int = 60
    """How long central and the world get to write their files when stopped."""
    proto: str = "tcp"
    """The links' protocol: tcp, or tls (the zenoh files then carry the certificates, in
    zenoh/tls/, mounted at /etc/dynafleet/tls)."""

    def __post_init__(self) -> None:
        if self.proto not in ("tcp", "tls"):
            raise ValueError(f"proto must be tcp or tls, got {self.proto!r}")
        if self.sites not in (1, 2):
            raise ValueError(f"sites must be 1 or 2, got {self.sites}")
        for port in (self.view_port, self.router_port):
            if port is not None and not 0 < port < 65536:
                raise ValueError(f"port must be in 1..65535, got {port}")


@dataclass
class Bundle:
    """A written bundle: its directory, files and services."""

    dir: Path
    compose_file: Path
    services: dict[str, str] = field(default_factory=dict)
    """service -> role (router, world, central, agent)."""
    agents: dict[int, str] = field(default_factory=dict)
    """agent id -> its service."""
    site: dict[str, str] = field(default_factory=dict)
    """service -> its site (a or b); one site: a."""
    monitor_zenoh: Path | None = None
    """The host's zenoh file (the monitor's credentials) for the published router."""
    networks: dict[str, str] = field(default_factory=dict)
    """service -> the network it reaches its router over (for partitions)."""
    proto: str = "tcp"
    """The links' protocol."""

    def host_endpoint(self, port: int) -> str:
        """The published router as the host reaches it (a certificate names localhost)."""
        return f"{self.proto}/{'localhost' if self.proto == 'tls' else '127.0.0.1'}:{port}"


def agent_service(k: int) -> str:
    return f"agent-{k}"


# -- zenoh files --------------------------------------------------------------------------------

def _json5(path: Path) -> Any:
    import zenoh

    return zenoh.Config.from_file(str(path))


def _usrpwd(path: Path) -> tuple[str, str]:
    auth = json.loads(_json5(path).get_json("transport/auth/usrpwd"))
    return str(auth["user"]), str(auth["password"])


_OFF = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def _write_json5(path: Path, data: dict[str, Any], origin: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"// Made by dynafleet for this bundle from {origin}; "
                    f"passwords drawn for it.\n" + json.dumps(data, indent=1) + "\n",
                    encoding="utf-8")
    path.chmod(0o600)


def write_zenoh_files(dest: Path, agents: int, sites: int) -> dict[str, str]:
    """The processes' zenoh files from deploy/'s (user/password, access control), each role
    with a password drawn here; returns user -> password."""
    central_user, _ = _usrpwd(DEPLOY / "zenoh-client-central.json5")
    agent_user, _ = _usrpwd(DEPLOY / "zenoh-client-agent.json5")
    names = [central_user, agent_user, "monitor"] + (["router"] if sites == 2 else [])
    users = {u: secrets.token_urlsafe(18) for u in names}
    acl = json.loads(_json5(DEPLOY / "zenoh-router-secure.json5").get_json("access_control"))
    if sites == 2:  # the other site's router carries its processes' messages: one of the fleet
        for s in acl["subjects"]:
            if central_user in (s.get("usernames") or []):
                s["usernames"] = [*s["usernames"], "router"]
    router: dict[str, Any] = {
        "mode": "router", "scouting": _OFF, "access_control": acl,
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(ETC / "credentials.txt")}}},
    }
    origin = "deploy/zenoh-router-secure.json5"
    if sites == 1:
        _write_json5(dest / "router.json5", router, origin)
    else:
        # Router B logs in to router A as "router" (one of the fleet in A's access control);
        # router A does not log in to B, so B's access control knows A's link by A's zenoh id.
        b = json.loads(json.dumps(router))
        router["id"] = secrets.token_hex(16)
        b["transport"]["auth"]["usrpwd"].update({"user": "router", "password": users["router"]})
        acl_b = b["access_control"]
        acl_b["subjects"].append({"id": "site_a_router", "zids": [router["id"]]})
        fleet_rules = [s["id"] for s in acl["subjects"] if "router" in (s.get("usernames") or [])]
        for policy in acl_b["policies"]:
            if set(policy.get("subjects") or []) & set(fleet_rules):
                policy["subjects"] = [*policy["subjects"], "site_a_router"]
        _write_json5(dest / "router-a.json5", router, origin)
        _write_json5(dest / "router-b.json5", b, origin)
    (dest / "credentials.txt").write_text(
        "".join(f"{u}:{p}\n" for u, p in users.items()), encoding="utf-8")
    (dest / "credentials.txt").chmod(0o600)

    def client(user: str) -> dict[str, Any]:
        return {"mode": "client", "scouting": _OFF,
                "transport": {"auth": {"usrpwd": {"user": user, "password": users[user]}}}}

    _write_json5(dest / "central.json5", client(central_user),
                 "deploy/zenoh-client-central.json5")
    _write_json5(dest / "world.json5", client(central_user),
                 "deploy/zenoh-client-central.json5 (the world is on central's side)")
    _write_json5(dest / "monitor.json5", client("monitor"),
                 "the monitor subject of deploy/zenoh-router-secure.json5")
    for k in range(agents):
        _write_json5(dest / f"agent-{k}.json5", client(agent_user),
                     "deploy/zenoh-client-agent.json5")
    return users


def _check_zenoh_dir(src: Path, agents: int, sites: int) -> None:
    need = ["central.json5", "world.json5", "monitor.json5"]
    need += ["router.json5"] if sites == 1 else ["router-a.json5", "router-b.json5"]
    need += [f"agent-{k}.json5" for k in range(agents)]
    missing = [n for n in need if not (src / n).is_file()]
    if missing:
        raise ValueError(f"{src} lacks the zenoh files {', '.join(missing)}")


# -- compose.yml ---------------------------------------------------------------------------------

def yaml(value: Any, indent: int = 0) -> str:
    """A small YAML writer for compose files: mappings, lists, and scalars written as JSON
    (a JSON string is a YAML double-quoted string)."""
    pad = "  " * indent
    if isinstance(value, dict):
        if not value:
            return "{}"
        lines = []
        for k, v in value.items():
            if isinstance(v, dict) and v or isinstance(v, list) and v:
                lines.append(f"{pad}{k}:\n{yaml(v, indent + 1)}")
            else:
                lines.append(f"{pad}{k}: {yaml(v, indent + 1)}")
        return "\n".join(lines)
    if isinstance(value, list):
        if not value:
            return "[]"
        if all(not isinstance(v, dict | list) for v in value):
            return pad + "- " + f"\n{pad}- ".join(json.dumps(v) for v in value)
        return "\n".join(f"{pad}-\n{yaml(v, indent + 1)}" for v in value)
    return json.dumps(value)


def _service(spec: ComposeSpec, command: list[str], mounts: list[str], networks: list[str],
             role: str, restart: bool = True) -> dict[str, Any]:
    s: dict[str, Any] = {
        "image": spec.image, "pull_policy": "never", "command": command,
        "volumes": mounts, "networks": networks, "labels": {"dynafleet.role": role},
        "working_dir": str(STATE), "stop_grace_period": f"{spec.stop_grace_s}s",
    }
    if restart:
        s["restart"] = f"on-failure:{spec.restart_retries}"
    return s


def host_monitor_file(b: Bundle) -> Path:
    """The monitor's zenoh file as the host reads it: certificates named by their place in the
    containers (/etc/dynafleet/tls) are named by their place in the bundle."""
    import zenoh

    assert b.monitor_zenoh is not None
    conf = zenoh.Config.from_file(str(b.monitor_zenoh))
    moved = False
    for key in ("root_ca_certificate", "connect_private_key", "connect_certificate"):
        path = f"transport/link/tls/{key}"
        value = json.loads(conf.get_json(path))
        if isinstance(value, str) and value.startswith(str(ETC / "tls")):
            conf.insert_json5(path, json.dumps(value.replace(str(ETC / "tls"),
                                                             str(b.dir / "zenoh" / "tls"), 1)))
            moved = True
    if not moved:
        return b.monitor_zenoh
    out = b.dir / "monitor-host.json5"
    out.write_text(str(conf), encoding="utf-8")
    out.chmod(0o600)
    return out


def write_bundle(run: RunConfig, spec: ComposeSpec, dest: Path) -> Bundle:
    """Write the bundle of ``run`` laid out by ``spec`` into ``dest`` (replacing one there)."""
    from fleet.core.maze import load_maze
    from fleet.supervisor import FleetPlan

    maze = load_maze(run.maze)
    if run.agents > len(maze.starts):
        raise ValueError(f"maze {maze.name} has {len(maze.starts)} starts, not {run.agents}")
    if dest.exists():
        shutil.rmtree(dest)
    (dest / "config").mkdir(parents=True)
    zdir = dest / "zenoh"
    if spec.zenoh_dir is not None:
        _check_zenoh_dir(spec.zenoh_dir, run.agents, spec.sites)
        shutil.copytree(spec.zenoh_dir, zdir)
    else:
        write_zenoh_files(zdir, run.agents, spec.sites)
    shutil.copy(run.maze, dest / "floor.maze")

    site_b = set(spec.site_b if spec.site_b is not None else
                 range(run.agents // 2, run.agents)) if spec.sites == 2 else set()
    inside = dataclasses.replace(run, out=STATE, maze=ETC / "maze",
                                 zenoh_config=ETC / "zenoh.json5", router=None, progress=False,
                                 view=None)
    routers = {"a": "router" if spec.sites == 1 else "router-a", "b": "router-b"}
    plans = {site: FleetPlan(inside, f"{spec.proto}/{routers[site]}:{ROUTER_PORT}")
             for site in "ab"}
    b = Bundle(dest, dest / "compose.yml", monitor_zenoh=zdir / "monitor.json5",
               proto=spec.proto)
    nets = {"a": "fleet" if spec.sites == 1 else "site-a", "b": "site-b"}
    services: dict[str, Any] = {}
    zenoh = zdir

    def conf(name: str, config: Any) -> str:
        return f"./config/{write_config(config, dest / 'config' / f'{name}.json').name}"

    def zmount(file: str) -> str:
        return f"./zenoh/{file}:{ETC / 'zenoh.json5'}:ro"

    tls = ["./zenoh/tls:/etc/dynafleet/tls:ro"] if (zenoh / "tls").is_dir() else []
    # routers
    for site in ("a", "b")[: spec.sites]:
        name = routers[site]
        cmd = ["dynafleet", "router", "--listen", f"{spec.proto}/0.0.0.0:{ROUTER_PORT}",
               "--zenoh-config", str(ETC / "zenoh.json5"), "--lease-ms", str(run.lease_ms)]
        networks = [nets[site]]
        if spec.sites == 2:
            networks.append("wan")
        if site == "b":
            cmd += ["--connect", f"{spec.proto}/{routers['a']}:{ROUTER_PORT}"]
        zfile = "router.json5" if spec.sites == 1 else f"{name}.json5"
        creds = ([f"./zenoh/credentials.txt:{ETC / 'credentials.txt'}:ro"]
                 if (zenoh / "credentials.txt").is_file() else [])
        svc = _service(spec, cmd, [zmount(zfile), *creds, *tls], networks, "router")
        svc["restart"] = "unless-stopped"
        svc["stop_grace_period"] = "10s"
        if site == "a" and spec.router_port is not None:
            svc["networks"] = [*networks, "edge"]
            svc["ports"] = [f"127.0.0.1:{spec.router_port}:{ROUTER_PORT}"]
        services[name] = svc
        b.services[name], b.site[name], b.networks[name] = "router", site, nets[site]
    plan = plans["a"]
    # world (physical executor)
    if run.executor == "physical":
        wc = dataclasses.replace(plan.world_config(), state=STATE / "floor.json")
        services["world"] = _service(
            spec, ["dynafleet", "world", "--config", str(ETC / "config.json")],
            [f"{conf('world', wc)}:{ETC / 'config.json'}:ro", zmount("world.json5"),
             f"./floor.maze:{ETC / 'maze'}:ro", f"state:{STATE}", *tls],
            [nets["a"]], "world")
        services["world"]["depends_on"] = [routers["a"]]
        b.services["world"], b.site["world"], b.networks["world"] = "world", "a", nets["a"]
    # central
    cc = plan.central_config()
    if run.executor == "grid":
        cc = dataclasses.replace(cc, maze=ETC / "maze")
    cmd = ["dynafleet", "central", "--config", str(ETC / "config.json")]
    mounts = [f"{conf('central', cc)}:{ETC / 'config.json'}:ro", zmount("central.json5"),
              f"state:{STATE}", *tls]
    if run.executor == "grid":
        mounts.append(f"./floor.maze:{ETC / 'maze'}:ro")
    central = _service(spec, cmd, mounts, [nets["a"]], "central")
    if spec.view_port is not None:
        central["command"] = [*cmd, "--view", f"0.0.0.0:{VIEW_PORT}", "--view-remote"]
        central["networks"] = [nets["a"], "edge"]
        central["ports"] = [f"127.0.0.1:{spec.view_port}:{VIEW_PORT}"]
    central["depends_on"] = [routers["a"]] + (["world"] if run.executor == "physical" else [])
    services["central"] = central
    b.services["central"], b.site["central"], b.networks["central"] = "central", "a", nets["a"]
    # agents
    for k in range(run.agents):
        site = "b" if k in site_b else "a"
        name = agent_service(k)
        p = plans[site]
        fresh = conf(name, p.agent_config(k))
        resume = conf(f"{name}-resume", p.agent_config(k, resume=True))
        ckpt = p.checkpoint_path(k)
        script = (f"if [ -f {ckpt} ]; then exec dynafleet agent --config {ETC}/resume.json; "
                  f"fi; exec dynafleet agent --config {ETC}/config.json")
        svc = _service(spec, ["sh", "-c", script],
                       [f"{fresh}:{ETC / 'config.json'}:ro", f"{resume}:{ETC / 'resume.json'}:ro",
                        zmount(f"agent-{k}.json5"), f"state:{STATE}", *tls], [nets[site]],
                       "agent")
        svc["depends_on"] = [routers[site]]
        if k in spec.net_admin:
            svc["cap_add"] = ["NET_ADMIN"]
        services[name] = svc
        b.services[name], b.site[name], b.networks[name] = "agent", site, nets[site]
        b.agents[k] = name
    nets_doc: dict[str, Any] = {nets["a"]: {"internal": True}}
    if spec.sites == 2:
        nets_doc.update({nets["b"]: {"internal": True}, "wan": {"internal": True}})
    if spec.view_port is not None or spec.router_port is not None:
        nets_doc["edge"] = {}
    doc = {"services": services, "networks": nets_doc, "volumes": {"state": {}}}
    header = ("# Made by dynafleet (fleet/containers/bundle.py) for one run: "
              f"{run.agents} agents, {run.executor} executor, {spec.sites} site(s).\n"
              "# Every service runs the local image (make images); nothing is pulled.\n")
    b.compose_file.write_text(header + yaml(doc) + "\n", encoding="utf-8")
    host = dataclasses.replace(run, zenoh_config=host_monitor_file(b))
    write_config(host, dest / "config" / "run.json")
    return b

