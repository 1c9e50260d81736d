"""The fleet's key expressions: every key is built here, under ``dynafleet/<fleet>/`` (DESIGN §8,
§10.6).

The layout is a **public wire contract**: other implementations (a real robot, a monitor, the
access-control files in ``deploy/``) rely on it, so it changes only with every process of a
fleet upgraded together. Two fleets on one network never mix because every key starts with the
fleet's name, which :func:`check_fleet` keeps free of key wildcards.
"""

from __future__ import annotations

import re

from fleet.wire.codec import MAX_AGENTS

_FLEET_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_fleet(fleet: str) -> str:
    """The fleet name, or ValueError: 1-64 letters, digits, ``_`` or ``-`` (no key wildcards)."""
    if not isinstance(fleet, str) or not _FLEET_RE.match(fleet):
        raise ValueError(f"fleet name must be 1-64 of [A-Za-z0-9_-], got {fleet!r}")
    return fleet


def _root(fleet: str) -> str:
    return f"dynafleet/{check_fleet(fleet)}"


def _agent_seg(agent: int | None) -> str:
    if agent is None:
        return "*"
    if type(agent) is not int or not 0 <= agent < MAX_AGENTS:
        raise ValueError(f"agent id must be in 0..{MAX_AGENTS - 1}, got {agent!r}")
    return str(agent)


def key_fleet_all(fleet: str) -> str:
    """Every key of one fleet (for monitors and hostile-input tests)."""
    return f"{_root(fleet)}/**"


def key_step(fleet: str, agent: int | None = None) -> str:
    """Step queries of ``agent`` (``None``: the wildcard central's queryable declares)."""
    return f"{_root(fleet)}/central/step/{_agent_seg(agent)}"


def key_step_request(fleet: str, agent: int | None = None) -> str:
    """Step requests of ``agent`` put on the direct step link (``None``: the wildcard central's
    subscriber declares); the pub/sub form of :func:`key_step` (DESIGN §8 "The direct step
    link")."""
    return f"{_root(fleet)}/central/step_request/{_agent_seg(agent)}"


def key_step_reply(fleet: str, agent: int | None = None) -> str:
    """Central's answers to ``agent``'s step requests on the direct step link."""
    return f"{_root(fleet)}/agent/step_reply/{_agent_seg(agent)}"


def key_hello(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/central/hello/{_agent_seg(agent)}"


def key_leave(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/central/leave/{_agent_seg(agent)}"


def key_status(fleet: str) -> str:
    return f"{_root(fleet)}/central/status"


def key_discovery(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/coop/discovery/{_agent_seg(agent)}"


def key_value(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/coop/value/{_agent_seg(agent)}"


def key_progress(fleet: str, agent: int | None = None) -> str:
    return f"{_root(fleet)}/progress/{_agent_seg(agent)}"


def key_alive_agent(fleet: str, agent: int | None = None) -> str:
    """Liveliness token of an agent process."""
    return f"{_root(fleet)}/alive/agent/{_agent_seg(agent)}"


def key_alive_central(fleet: str) -> str:
    return f"{_root(fleet)}/alive/central"


def key_estop(fleet: str) -> str:
    """The fleet's emergency-stop key (``dynafleet stop``; central's queryable), DESIGN §7."""
    return f"{_root(fleet)}/central/estop"


def key_world_info(fleet: str) -> str:
    """Queryable of the world process: robots, grid, camera, fiducials (DESIGN §7)."""
    return f"{_root(fleet)}/world/info"


def key_world_step(fleet: str) -> str:
    """Queryable of the world process: lock-step ``step dt`` / ``render`` with wheel commands."""
    return f"{_root(fleet)}/world/step"


def key_world_frames(fleet: str) -> str:
    """Camera frames the world publishes (raw RGB bytes with a shape header)."""
    return f"{_root(fleet)}/world/frames"


def key_world_wheels(fleet: str) -> str:
    """Wheel commands to the world (``put``), applied on arrival."""
    return f"{_root(fleet)}/world/wheels"


def key_world_poses(fleet: str) -> str:
    """Ground-truth poses: debug key, for tests and benchmarks only (DESIGN §7)."""
    return f"{_root(fleet)}/world/debug/poses"


def key_alive_world(fleet: str) -> str:
    return f"{_root(fleet)}/alive/world"


def key_view(fleet: str, agent: int | None = None) -> str:
    """An agent's tables for the live view (:class:`AgentView`, telemetry)."""
    return f"{_root(fleet)}/view/agent/{_agent_seg(agent)}"


def key_view_camera(fleet: str) -> str:
    """Central's annotated camera picture for the live view (physical executor)."""
    return f"{_root(fleet)}/view/camera"


def all_keys(fleet: str, agent: int) -> list[str]:
    """One concrete key of every kind (hostile-input tests publish and query on all of them)."""
    return [key_step(fleet, agent), key_hello(fleet, agent), key_leave(fleet, agent),
            key_status(fleet), key_discovery(fleet, agent), key_value(fleet, agent),
            key_progress(fleet, agent), key_view(fleet, agent), key_view_camera(fleet),
            key_step_request(fleet, agent), key_step_reply(fleet, agent)]


def agent_of_key(key: str) -> int | None:
    """The agent id in the last segment of a per-agent key, or None when it is not one."""
    last = str(key).rsplit("/", 1)[-1]
    if not last.isdigit() or len(last) > 6:
        return None
    k = int(last)
    return k if k < MAX_AGENTS else None


__all__ = [
    "agent_of_key", "all_keys", "check_fleet", "key_alive_agent", "key_alive_central",
    "key_alive_world", "key_discovery", "key_estop", "key_fleet_all", "key_hello", "key_leave",
    "key_progress", "key_status", "key_step", "key_step_reply", "key_step_request", "key_value",
    "key_view", "key_view_camera",
    "key_world_frames", "key_world_info", "key_world_poses", "key_world_step",
    "key_world_wheels",
]
