"""An agent's result file and final tables, written at its end (DESIGN §10).

The result (``agent_K.json``): the finished legs' counters (and the unfinished one), the
counters, rejections and links of the process, its learner's parameters and ``stepping``, the
``time.monotonic()`` of its first and last answered real step. The tables go in the experiment's
``tables/*.npz`` format (for ``dynafleet plot``). A full disk is said once: the checkpoint holds
what was learned.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import Any

from fleet.store.files import write_atomically
from fleet.store.tables import write_agent_tables


def write_result(node: Any, unfinished: bool) -> None:
    """Write the result file and tables of ``node`` (a :class:`fleet.agent.node.AgentNode`;
    nothing without a result path or a learner)."""
    cfg, a = node.config, node.learner
    if cfg.result is None or a is None:
        return
    legs = node.finished_legs()[:cfg.trials]
    if unfinished:
        legs.append(a.leg.counts())
    out = {"agent": node.id, "legs": legs, "legs_done": a.legs_done,
           "finished": a.legs_done >= cfg.trials, "unfinished": unfinished,
           "seq": node.seq, "counters": node.all_counters(),
           "rejections": node.rejections.snapshot(),
           "links": {"step": node.step_link.counters(),
                     "discovery": node.disc_link.counters(),
                     "value": node.value_link.counters()},
           "learner": asdict(cfg.learner), "stepping": node.stepping}
    data = json.dumps(out, indent=1).encode()
    try:
        write_atomically(cfg.result, lambda tmp: tmp.write_bytes(data), sync=False)
        if cfg.tables is not None:
            write_agent_tables(cfg.tables, a)
    except OSError as exc:
        node._say(f"agent {node.id}: results not written into {cfg.result.parent} "
                  f"({exc.strerror or exc}); the checkpoint holds them")
