"""Print the README's result tables (Markdown) from ``summary.json`` files.

Usage: ``.venv/bin/python docs/tables.py DIR [DIR ...]`` where each DIR holds a summary.json
written by ``dynafleet experiment``. ``docs/results.sh`` runs every experiment the README quotes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def fmt(t: dict) -> str:
    if t["mean"] is None:
        return "-"
    lo, hi = t["ci95"]
    return f"{t['mean']:.1f} [{lo:.1f}, {hi:.1f}]"


def table(path: Path) -> str:
    s = json.loads((path / "summary.json").read_text())
    confs = s["configurations"]
    n_trials = max(len(c["trials"]) for c in confs)
    head = ("| configuration | " + " | ".join(f"trial {i + 1}" for i in range(n_trials))
            + " | unfinished runs | deadlocks / run | worst leg: deadlocks | longest leg |")
    legs = s["legs"] if isinstance(s["legs"], int) else s.get("legs_per_run")
    lines = [f"`{path.name}`: {s['maze']}, {s['runs']} runs, {legs} legs per agent, "
             f"seed {s['seed']}, budget {s['max_decisions_per_leg']} decisions per leg", "",
             head, "|" + "---|" * (n_trials + 5)]
    for c in confs:
        cells = [fmt(t) for t in c["trials"]] + ["-"] * (n_trials - len(c["trials"]))
        dl = c["deadlocks_total_mean"]
        lines.append(f"| {c['label']} | " + " | ".join(cells)
                     + f" | {c['unfinished_runs']}/{c['runs']} | "
                     + ("-" if dl is None else f"{dl:.1f}")
                     + f" | {c['deadlocks_worst_leg']} | {c['max_leg_steps']} |")
    found = [c for c in confs if c.get("shortest_found_by_out_leg")]
    if found and not confs[0]["symmetric"]:
        lines.append("")
        for c in found:
            by = c["shortest_found_by_out_leg"]
            lines.append(f"- {c['label']}: shortest path taken by trial 1/2/3: "
                         + " / ".join(f"{100 * x:.0f} %" for x in by[:3]))
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    for d in argv:
        print(table(Path(d)))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
