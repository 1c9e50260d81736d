"""Figures in the style of the two papers, drawn from recorded results only (no fleet is run).

- :func:`plot_policy` -- seed2 Figure 2 ("Example with adjusted values"): per cell the arrow of
  the most likely action under the Boltzmann policy, its length the action's probability, the
  evaluation printed in the cell, unknown cells dark grey, known obstacles black, START / GOAL.
- :func:`plot_policy_pair` -- side-by-side policy maps: seed1 Figure 1 (the policy before and
  after the symmetric transform; an arrow only where the largest policy value is positive) and
  seed1 Figure 5 (world model and policy of one robot on first entering the goal, single agent
  vs cooperative).
- :func:`plot_steps_per_trial` -- seed1 Figure 4: mean steps per trial with a 95 % CI band, and
  mean deadlocks per trial, one line per configuration.
- :func:`plot_sweep` -- steps against a swept parameter: first / last trial against message loss
  rate, or one steps-per-trial curve per number of planning steps (Sutton & Barto's Dyna maze
  figure).
- :func:`plot_camera_overlay` -- seed1 Figure 3: the camera image with the maze superimposed and
  every tracked robot drawn as a circle and a heading line.
- :func:`cli_main` -- ``dynafleet plot DIR [--formats png,svg] [--out FIGDIR]``.

Conventions (DESIGN §2): row 0 at the top, arrays ``[row, col]``, policies ``[row, col, action]``
with ``LEFT=0, RIGHT=1, UP=2 (row-1), DOWN=3 (row+1)``; model cells ``0`` unknown, ``1`` free,
``2`` obstacle. Every ``plot_*`` function writes one file per format (``path`` with its suffix
replaced) and returns the written paths; the matching ``_build_*`` function returns the
:class:`~matplotlib.figure.Figure` without writing it. Figures are made with
``matplotlib.figure.Figure`` on an explicit Agg canvas (no pyplot, no global backend switch), so
they are safe in any process and thread.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle
from matplotlib.ticker import MaxNLocator

from central.physical.recorder import OVERLAY_DATA

Cell = tuple[int, int]
Panel = tuple[str, np.ndarray, np.ndarray, np.ndarray]

#: ``(d_row, d_col)`` per action, in the order of DESIGN §2: LEFT, RIGHT, UP, DOWN.
_DELTAS = ((0, -1), (0, 1), (-1, 0), (1, 0))
UNKNOWN, FREE, OBSTACLE = 0, 1, 2

DEFAULT_DPI = 100
SUPPORTED_FORMATS = ("png", "svg", "pdf")
_CELL_IN = 0.95  # inches per maze cell in policy maps

_COLOR_FREE = "#ffffff"
_COLOR_UNKNOWN = "#555555"
_COLOR_OBSTACLE = "#000000"
_COLOR_GOAL = "#c8f0c8"
_COLOR_START = "#c8dcf8"


# --------------------------------------------------------------------------------------------
# output


def _new_figure(**kwargs: Any) -> Figure:
    """A Figure on its own Agg canvas (no pyplot figure manager, nothing to close)."""
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path, formats: Sequence[str], dpi: int) -> list[Path]:
    """Write ``fig`` once per format next to ``path`` (its suffix replaced); return the paths."""
    if not formats:
        raise ValueError("no output format given")
    base = Path(path)
    if base.suffix.lower().lstrip(".") in SUPPORTED_FORMATS:
        base = base.with_suffix("")
    base.parent.mkdir(parents=True, exist_ok=True)
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    written = []
    for fmt in formats:
        fmt = fmt.lower().lstrip(".")
        if fmt not in SUPPORTED_FORMATS:
            raise ValueError(f"unsupported figure format {fmt!r}; one of {SUPPORTED_FORMATS}")
        out = base.parent / f"{base.name}.{fmt}"
        fig.savefig(out, format=fmt, dpi=dpi)
        written.append(out)
    return written


# --------------------------------------------------------------------------------------------
# policy maps (seed2 Fig. 2, seed1 Figs. 1 and 5)


def action_probabilities(w: np.ndarray, model: np.ndarray) -> np.ndarray:
    """Boltzmann ``P(a|x) = softmax(w[x])`` over the allowed actions of every cell.

    An action is allowed when its neighbour is on the grid and not a known obstacle; disallowed
    actions get probability 0 (a cell with none allowed gets all zeros). Shape ``[rows, cols, 4]``.
    """
    w = np.asarray(w, dtype=float)
    model = np.asarray(model)
    rows, cols = model.shape
    allowed = _allowed(model)
    logits = np.where(allowed, w, -np.inf)
    top = np.max(logits, axis=2, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    ex = np.where(allowed, np.exp(logits - top), 0.0)
    total = ex.sum(axis=2, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(total > 0, ex / np.where(total > 0, total, 1.0), 0.0)
    assert p.shape == (rows, cols, 4)
    return p


def _allowed(model: np.ndarray) -> np.ndarray:
    rows, cols = model.shape
    occ = np.ones((rows + 2, cols + 2), dtype=bool)
    occ[1:-1, 1:-1] = model == OBSTACLE
    out = np.zeros((rows, cols, 4), dtype=bool)
    for a, (dr, dc) in enumerate(_DELTAS):
        out[..., a] = ~occ[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
    return out


def _check_tables(E: np.ndarray, w: np.ndarray, model: np.ndarray) -> tuple[np.ndarray, ...]:
    E = np.asarray(E, dtype=float)
    w = np.asarray(w, dtype=float)
    model = np.asarray(model).astype(int)
    if model.ndim != 2:
        raise ValueError(f"model must be [rows, cols], got shape {model.shape}")
    if w.shape != (*model.shape, 4):
        raise ValueError(f"w must be shaped {(*model.shape, 4)}, got {w.shape}")
    if E.shape != model.shape:
        raise ValueError(f"E must be shaped {model.shape}, got {E.shape}")
    return E, w, model


def _draw_policy(ax: Axes, E: np.ndarray, w: np.ndarray, model: np.ndarray,
                 goal: Cell | None, start: Cell | None, title: str, arrow_mode: str) -> None:
    """One policy map on ``ax``.

    ``arrow_mode="boltzmann"``: the arrow of the most likely allowed action (every tied action
    when several are equally likely, as after initialisation). ``"positive"``: the same, but only
    where the largest allowed policy value is positive (seed1 Fig. 1). Arrow length is the
    action's probability (a full arrow reaches the cell border).
    """
    if arrow_mode not in ("boltzmann", "positive"):
        raise ValueError(f"arrow_mode must be 'boltzmann' or 'positive', got {arrow_mode!r}")
    E, w, model = _check_tables(E, w, model)
    rows, cols = model.shape
    p = action_probabilities(w, model)
    allowed = _allowed(model)
    font = 7.5
    for r in range(rows):
        for c in range(cols):
            state = int(model[r, c])
            if state == OBSTACLE:
                face = _COLOR_OBSTACLE
            elif state == UNKNOWN:
                face = _COLOR_UNKNOWN
            elif goal is not None and (r, c) == tuple(goal):
                face = _COLOR_GOAL
            elif start is not None and (r, c) == tuple(start):
                face = _COLOR_START
            else:
                face = _COLOR_FREE
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1.0, 1.0, facecolor=face,
                                   edgecolor="#999999", linewidth=0.8))
            ink = "white" if state in (OBSTACLE, UNKNOWN) else "black"
            ax.text(c - 0.45, r - 0.45, f"{E[r, c]:.2f}", ha="left", va="top", fontsize=font,
                    color=ink)
            if goal is not None and (r, c) == tuple(goal):
                ax.text(c + 0.45, r - 0.45, "GOAL", ha="right", va="top", fontsize=font,
                        fontweight="bold", color="#106010" if state != UNKNOWN else "white")
            if start is not None and (r, c) == tuple(start):
                ax.text(c + 0.45, r - 0.45, "START", ha="right", va="top", fontsize=font,
                        fontweight="bold", color="#103070" if state != UNKNOWN else "white")
            if state == OBSTACLE or not allowed[r, c].any():
                continue
            pc = p[r, c]
            if arrow_mode == "positive" and not np.max(w[r, c][allowed[r, c]]) > 0:
                continue
            best = np.flatnonzero(np.isclose(pc, pc.max(), rtol=1e-6, atol=1e-9)
                                  & allowed[r, c])
            for a in best:
                dr, dc = _DELTAS[int(a)]
                length = 0.42 * float(pc[a])
                head = min(0.13, 0.6 * length)
                ax.arrow(c, r, dc * length, dr * length, width=0.025, head_width=0.13,
                         head_length=head, length_includes_head=True, color=ink, zorder=3)
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(rows - 0.5, -0.5)  # row 0 at the top
    ax.set_aspect("equal")
    ax.set_xticks(range(cols))
    ax.set_yticks(range(rows))
    ax.tick_params(labelsize=7, length=0)
    ax.set_xlabel("column", fontsize=8)
    ax.set_ylabel("row", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)


def _policy_legend(fig: Figure) -> None:
    handles = [Rectangle((0, 0), 1, 1, facecolor=_COLOR_FREE, edgecolor="#999999"),
               Rectangle((0, 0), 1, 1, facecolor=_COLOR_UNKNOWN, edgecolor="#999999"),
               Rectangle((0, 0), 1, 1, facecolor=_COLOR_OBSTACLE, edgecolor="#999999")]
    fig.legend(handles, ["known free", "unknown", "known obstacle"], loc="outside lower center",
               ncols=3, fontsize=7, frameon=False)


def _build_policy(E: np.ndarray, w: np.ndarray, model: np.ndarray, goal: Cell | None,
                  start: Cell | None, title: str = "", arrow_mode: str = "boltzmann") -> Figure:
    rows, cols = np.asarray(model).shape
    fig = _new_figure(figsize=(max(3.2, cols * _CELL_IN + 0.9), rows * _CELL_IN + 1.3),
                 layout="constrained")
    ax = fig.add_subplot()
    _draw_policy(ax, E, w, model, goal, start, title, arrow_mode)
    _policy_legend(fig)
    return fig


def plot_policy(E: np.ndarray, w: np.ndarray, model: np.ndarray, goal: Cell | None,
                start: Cell | None, path: str | Path, title: str = "",
                formats: Sequence[str] = ("png",), arrow_mode: str = "boltzmann",
                dpi: int = DEFAULT_DPI) -> list[Path]:
    """seed2 Figure 2: policy arrows (length = Boltzmann probability) and evaluations per cell.

    ``E [rows, cols]``, ``w [rows, cols, 4]``, ``model [rows, cols]`` (0 unknown, 1 free,
    2 obstacle); ``goal`` / ``start`` are ``(row, col)`` or None.
    """
    fig = _build_policy(E, w, model, goal, start, title, arrow_mode)
    return _save(fig, path, formats, dpi)


def _build_policy_pair(panels: Sequence[Panel], goal: Cell | None, start: Cell | None,
                       suptitle: str = "", arrow_mode: str = "positive") -> Figure:
    if not panels:
        raise ValueError("no panels to draw")
    rows = max(np.asarray(m).shape[0] for _, _, _, m in panels)
    cols = max(np.asarray(m).shape[1] for _, _, _, m in panels)
    n = len(panels)
    fig = _new_figure(figsize=(n * max(2.6, cols * _CELL_IN + 0.6) + 0.3,
                          rows * _CELL_IN + 1.6), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    for ax, (label, E, w, model) in zip(axes, panels, strict=True):
        _draw_policy(ax, E, w, model, goal, start, label, arrow_mode)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    _policy_legend(fig)
    return fig


def plot_policy_pair(panels: Sequence[Panel], goal: Cell | None, start: Cell | None,
                     path: str | Path, suptitle: str = "", formats: Sequence[str] = ("png",),
                     arrow_mode: str = "positive", dpi: int = DEFAULT_DPI) -> list[Path]:
    """Side-by-side policy maps, ``panels = [(label, E, w, model), ...]`` (seed1 Figs. 1, 5).

    By default (seed1 Fig. 1) an arrow is drawn only where the largest policy value is positive.
    """
    fig = _build_policy_pair(panels, goal, start, suptitle, arrow_mode)
    return _save(fig, path, formats, dpi)


# --------------------------------------------------------------------------------------------
# steps per trial (seed1 Fig. 4) and sweeps


def _num(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f


def _count(v: Any) -> int:
    f = _num(v)
    return int(f) if math.isfinite(f) else 0


def _trial_arrays(trials: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Per-trial columns sorted by trial; missing or None values become NaN."""
    ts = sorted(trials, key=lambda t: int(t.get("trial", 0)))
    ci = [t.get("ci95") or [None, None] for t in ts]
    dci = [t.get("deadlocks_ci95") or [None, None] for t in ts]
    return {
        "trial": np.array([int(t.get("trial", i)) + 1 for i, t in enumerate(ts)], dtype=int),
        "mean": np.array([_num(t.get("mean")) for t in ts]),
        "median": np.array([_num(t.get("median")) for t in ts]),
        "lo": np.array([_num(c[0]) for c in ci]),
        "hi": np.array([_num(c[1]) for c in ci]),
        "dl_mean": np.array([_num(t.get("deadlocks_mean")) for t in ts]),
        "dl_lo": np.array([_num(c[0]) for c in dci]),
        "dl_hi": np.array([_num(c[1]) for c in dci]),
        "n": np.array([_count(t.get("n")) for t in ts], dtype=int),
        "unfinished": np.array([_count(t.get("unfinished")) for t in ts], dtype=int),
    }


def _wants_log(values: Sequence[np.ndarray], ratio: float = 30.0) -> bool:
    """Log scale when all finite values are positive and span more than ``ratio``."""
    cat = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values]) if values else \
        np.zeros(0)
    cat = cat[np.isfinite(cat)]
    if cat.size == 0 or np.any(cat <= 0):
        pos = cat[cat > 0]
        if pos.size == 0 or cat.min() < 0:
            return False
        cat = pos
    return bool(cat.max() / cat.min() > ratio)


def _trial_ticks(ax: Axes, trials: np.ndarray) -> None:
    if trials.size and trials.size <= 20 and trials.max() <= 30:
        ax.set_xticks(np.unique(trials))
    else:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _band(ax: Axes, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, color: Any,
          floor: float | None, alpha: float = 0.2) -> None:
    ok = np.isfinite(lo) & np.isfinite(hi)
    if not ok.any():
        return
    lo = lo.copy()
    if floor is not None:
        lo = np.maximum(lo, floor)
    ax.fill_between(x, lo, hi, where=ok, color=color, alpha=alpha, linewidth=0,
                    interpolate=False)


def _configurations(summary: dict[str, Any]) -> list[dict[str, Any]]:
    configs = summary.get("configurations")
    if not isinstance(configs, list):
        raise ValueError("summary has no 'configurations' list")
    return [c for c in configs if isinstance(c, dict)]


def _build_steps_per_trial(summary: dict[str, Any], title: str = "") -> Figure:
    configs = [c for c in _configurations(summary) if c.get("trials")]
    if not configs:
        raise ValueError("no configuration has any trials")
    crowded = len(configs) > 3  # then: no medians, fainter bands, legend below the panels
    legend_rows = (len(configs) + 1) // 2 if crowded else 0
    fig = _new_figure(figsize=(7.0, 6.2 + 0.2 * legend_rows), layout="constrained")
    ax, ax_dl = fig.subplots(2, 1, sharex=True, height_ratios=[2.2, 1.0])
    alpha = 0.08 if crowded else 0.2
    colors = matplotlib.colormaps["tab10"]
    data = [_trial_arrays(c["trials"]) for c in configs]
    log = _wants_log([d["mean"] for d in data] + [d["hi"] for d in data])
    floor = None
    if log:
        pos = np.concatenate([d["mean"][d["mean"] > 0] for d in data])
        floor = float(pos.min()) / 3.0 if pos.size else None
    all_trials = np.concatenate([d["trial"] for d in data])
    for i, (cfg, d) in enumerate(zip(configs, data, strict=True)):
        color = colors(i % 10)
        n = int(d["n"].max()) if d["n"].size else 0
        label = f"{cfg.get('label', f'configuration {i}')} (n={n})"
        ax.plot(d["trial"], d["mean"], "-o", color=color, label=label, markersize=4)
        if not crowded:
            ax.plot(d["trial"], d["median"], ":", color=color, linewidth=1.0)
        _band(ax, d["trial"].astype(float), d["lo"], d["hi"], color, floor, alpha)
        for t, m, u in zip(d["trial"], d["mean"], d["unfinished"], strict=True):
            if u > 0 and math.isfinite(m):
                ax.annotate(f"{u} unfinished", (t, m), textcoords="offset points",
                            xytext=(4, 6), fontsize=6.5, color=color)
        ax_dl.plot(d["trial"], d["dl_mean"], "-s", color=color, markersize=3.5, label=label)
        _band(ax_dl, d["trial"].astype(float), d["dl_lo"], d["dl_hi"], color, 0.0, alpha)
    if log:
        ax.set_yscale("log")
    ax.set_ylabel("steps per trial (mean, 95% CI)")
    ax.set_title(title or "Average number of steps per trial (seed1 Fig. 4)", fontsize=10)
    handles, labels = ax.get_legend_handles_labels()
    if crowded:
        fig.legend(handles, labels, fontsize=7.5, loc="outside lower center", ncols=2,
                   frameon=False)
    else:
        handles.append(Line2D([], [], color="grey", linestyle=":"))
        labels.append("median (dotted)")
        ax.legend(handles, labels, fontsize=7.5, loc="upper right")
    ax.grid(True, which="both", alpha=0.3)
    ax_dl.set_ylabel("deadlocks per trial")
    ax_dl.set_xlabel("trial")
    ax_dl.set_ylim(bottom=0)
    ax_dl.grid(True, alpha=0.3)
    _trial_ticks(ax_dl, all_trials)
    return fig


def plot_steps_per_trial(summary: dict[str, Any], path: str | Path,
                         formats: Sequence[str] = ("png",), title: str = "",
                         dpi: int = DEFAULT_DPI) -> list[Path]:
    """seed1 Figure 4: mean steps per trial (95 % CI band) and mean deadlocks per trial."""
    return _save(_build_steps_per_trial(summary, title), path, formats, dpi)


def _param_groups(configs: Sequence[dict[str, Any]], key: str
                  ) -> dict[str, list[dict[str, Any]]]:
    """Group configurations that carry ``params[key]`` by the other params that vary."""
    have = [c for c in configs if isinstance(c.get("params"), dict) and key in c["params"]
            and c.get("trials")]
    other: set[str] = set()
    for c in have:
        other.update(k for k in c["params"] if k != key)
    varying = sorted(k for k in other
                     if len({json.dumps(c["params"].get(k), sort_keys=True, default=str)
                             for c in have}) > 1)
    groups: dict[str, list[dict[str, Any]]] = {}
    for c in have:
        name = ", ".join(f"{k}={c['params'].get(k)}" for k in varying)
        groups.setdefault(name, []).append(c)
    return groups


def _build_sweep(summary: dict[str, Any], key: str, title: str = "", xlabel: str = "",
                 mode: str | None = None) -> Figure:
    mode = mode or ("endpoints" if key == "loss" else "curves")
    if mode not in ("endpoints", "curves"):
        raise ValueError(f"mode must be 'endpoints' or 'curves', got {mode!r}")
    groups = _param_groups(_configurations(summary), key)
    if not groups:
        raise ValueError(f"no configuration has params[{key!r}] and trials")
    fig = _new_figure(figsize=(7.0, 4.6), layout="constrained")
    ax = fig.add_subplot()
    colors = matplotlib.colormaps["tab10"]
    ys: list[np.ndarray] = []
    if mode == "endpoints":
        series = []  # (group index, label, linestyle, marker, x, mean, lo, hi)
        for gi, (gname, cfgs) in enumerate(groups.items()):
            cfgs = sorted(cfgs, key=lambda c: _num(c["params"][key]))
            x = np.array([_num(c["params"][key]) for c in cfgs])
            datas = [_trial_arrays(c["trials"]) for c in cfgs]
            last_trial = {int(d["trial"][-1]) for d in datas}
            last_name = (f"trial {last_trial.pop()}" if len(last_trial) == 1 else "last trial")
            for j, (which, name) in enumerate(((0, "trial 1"), (-1, last_name))):
                series.append((gi, f"{name} ({gname})" if gname else name, ("-", "--")[j],
                               ("o", "s")[j], x,
                               np.array([d["mean"][which] for d in datas]),
                               np.array([d["lo"][which] for d in datas]),
                               np.array([d["hi"][which] for d in datas])))
        ys = [m for *_, m, _, _ in series] + [hi for *_, hi in series]
        log = _wants_log(ys)
        means = np.concatenate([m for *_, m, _, _ in series])
        pos = means[np.isfinite(means) & (means > 0)]
        floor = float(pos.min()) / 3.0 if log and pos.size else -np.inf
        xs = np.concatenate([x for *_, x, _, _, _ in series])
        xs = xs[np.isfinite(xs)]
        span = float(xs.max() - xs.min()) if xs.size > 1 else 1.0
        dodge = 0.012 * (span or 1.0)  # keep overlapping error bars apart
        for si, (gi, label, style, marker, x, m, lo, hi) in enumerate(series):
            lo = np.maximum(lo, floor)
            err = np.vstack([np.nan_to_num(np.maximum(m - lo, 0.0)),
                             np.nan_to_num(np.maximum(hi - m, 0.0))])
            offset = (si - (len(series) - 1) / 2) * dodge
            ax.errorbar(x + offset, m, yerr=err, marker=marker, capsize=3, linestyle=style,
                        color=colors(gi % 10), label=label, markersize=5)
        ax.set_xlabel(xlabel or f"{key} rate")
        ax.set_ylabel("mean steps per trial (95% CI)")
    else:
        flat = [(gname, c) for gname, cfgs in groups.items() for c in cfgs]
        flat.sort(key=lambda gc: (gc[0], _num(gc[1]["params"][key])))
        cmap = matplotlib.colormaps["viridis"]
        values = sorted({_num(c["params"][key]) for _, c in flat})
        group_names = list(groups)
        styles = ("-", "--", "-.", ":")
        for gname, c in flat:
            d = _trial_arrays(c["trials"])
            v = _num(c["params"][key])
            frac = values.index(v) / max(1, len(values) - 1) if math.isfinite(v) else 0.0
            color = cmap(0.9 * frac)
            vtext = f"{int(v)}" if math.isfinite(v) and v == int(v) else f"{v:g}"
            label = f"{key} = {vtext}" + (f" ({gname})" if gname else "")
            ax.plot(d["trial"], d["mean"], styles[group_names.index(gname) % 4], color=color,
                    marker="o", markersize=3.5, label=label)
            if len(flat) <= 3:  # CI bands only while they stay readable
                _band(ax, d["trial"].astype(float), d["lo"], d["hi"], color, 0.0, 0.12)
            ys.append(d["mean"])
            _trial_ticks(ax, d["trial"])
        ax.set_xlabel(xlabel or "trial")
        ax.set_ylabel("steps per trial (mean)")
    if _wants_log(ys):
        ax.set_yscale("log")
    ax.set_title(title or f"Steps per trial against {key}", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if len(labels) > 6:
        fig.set_figheight(fig.get_figheight() + 0.2 * ((len(labels) + 1) // 2))
        fig.legend(handles, labels, fontsize=7.5, loc="outside lower center", ncols=2,
                   frameon=False)
    else:
        ax.legend(handles, labels, fontsize=7.5)
    return fig


def plot_sweep(summary: dict[str, Any], key: str, path: str | Path,
               formats: Sequence[str] = ("png",), title: str = "", xlabel: str = "",
               mode: str | None = None, dpi: int = DEFAULT_DPI) -> list[Path]:
    """Steps per trial against ``params[key]`` of the configurations.

    ``mode="endpoints"`` (default for ``key="loss"``): mean steps of trial 1 and of the last
    trial against the parameter, with 95 % CI error bars. ``mode="curves"`` (default otherwise,
    e.g. ``key="planning"``): one steps-per-trial curve per parameter value, as Sutton & Barto
    draw their Dyna maze figure. Configurations that also differ in other params are drawn as
    separate groups.
    """
    return _save(_build_sweep(summary, key, title, xlabel, mode), path, formats, dpi)


# --------------------------------------------------------------------------------------------
# camera overlay (seed1 Fig. 3)


def _build_camera_overlay(image_rgb: np.ndarray,
                          grid_lines_px: Sequence[tuple[tuple[float, float], tuple[float, float]]],
                          poses_px: np.ndarray, labels: Sequence[str] | None = None,
                          dpi: int = DEFAULT_DPI, radius_px: float | None = None,
                          title: str = "") -> Figure:
    img = np.asarray(image_rgb)
    if img.ndim not in (2, 3):
        raise ValueError(f"image must be [H, W] or [H, W, 3|4], got shape {img.shape}")
    h, w = img.shape[:2]
    poses = np.asarray(poses_px, dtype=float).reshape(-1, 3)
    if labels is not None and len(labels) != len(poses):
        raise ValueError(f"{len(labels)} labels for {len(poses)} poses")
    fig = _new_figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, interpolation="nearest")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_axis_off()
    pt = 72.0 / dpi  # points per output pixel: sizes below are in image pixels
    lw = max(1.5, min(w, h) / 250.0) * pt
    for (x0, y0), (x1, y1) in grid_lines_px:
        ax.plot([x0, x1], [y0, y1], color="#ffd400", linewidth=lw, alpha=0.9)
    r = radius_px if radius_px is not None else max(4.0, 0.025 * min(w, h))
    colors = matplotlib.colormaps["tab10"]
    font = max(8.0, 0.035 * min(w, h)) * pt
    for i, (u, v, heading) in enumerate(poses):
        color = colors(i % 10)
        ax.add_patch(Circle((u, v), r, fill=False, edgecolor=color, linewidth=2 * lw))
        ax.plot([u, u + 1.8 * r * math.cos(heading)], [v, v + 1.8 * r * math.sin(heading)],
                color=color, linewidth=2 * lw)
        text = labels[i] if labels is not None else f"robot {i}"
        ax.text(u + 1.2 * r, v - 1.2 * r, text, color=color, fontsize=font, fontweight="bold",
                bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 1.0})
    if title:
        ax.text(0.01 * w, 0.01 * h, title, va="top", ha="left", fontsize=1.2 * font,
                color="white", bbox={"facecolor": "black", "alpha": 0.5, "edgecolor": "none"})
    return fig


OVERLAY_TITLE = "maze grid and tracked poses (seed1 Fig. 3)"


def _load_overlay(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            image, lines, poses = (np.asarray(z[k]) for k in ("image", "grid_lines_px",
                                                                "poses_px"))
            robots = (np.asarray(z["robots"]).astype(int).tolist() if "robots" in z.files
                      else list(range(len(poses))))
    except (OSError, ValueError, KeyError) as exc:
        print(f"dynafleet plot: skipping {path}: {exc}", file=sys.stderr)
        return None
    if (image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8
            or lines.ndim != 3 or lines.shape[1:] != (2, 2) or poses.ndim != 2
            or poses.shape[1] != 3 or not np.isfinite(lines).all()
            or not np.isfinite(poses).all() or len(robots) != len(poses)):
        print(f"dynafleet plot: skipping {path}: unexpected shapes", file=sys.stderr)
        return None
    return image, lines, poses, [f"robot {k}" for k in robots]


def plot_camera_overlay(image_rgb: np.ndarray,
                        grid_lines_px: Sequence[tuple[tuple[float, float], tuple[float, float]]],
                        poses_px: np.ndarray, labels: Sequence[str] | None, path: str | Path,
                        formats: Sequence[str] = ("png",), dpi: int = DEFAULT_DPI,
                        radius_px: float | None = None, title: str = "") -> list[Path]:
    """seed1 Figure 3: the camera image, the maze grid lines and every tracked robot.

    ``grid_lines_px`` are image-pixel segments ``((x0, y0), (x1, y1))``; ``poses_px`` rows are
    ``[u, v, heading]`` in image pixels, the heading in radians in image axes (0 along +u, pi/2
    along +v, i.e. down the image). The output has the image's pixel size.
    """
    fig = _build_camera_overlay(image_rgb, grid_lines_px, poses_px, labels, dpi, radius_px,
                                title)
    return _save(fig, path, formats, dpi)


def camera_overlay_from_record(camera_dir: str | Path) -> list[Path]:
    """``camera_overlay.png`` in ``camera_dir`` from the recorder's :data:`OVERLAY_DATA` there,
    at the camera's own pixel size; nothing when the run recorded no picture."""
    path = Path(camera_dir) / OVERLAY_DATA
    overlay = _load_overlay(path) if path.is_file() else None
    if overlay is None:
        return []
    image, lines, poses, labels = overlay
    return plot_camera_overlay(
        image, [((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))) for a, b in lines],
        poses, labels, Path(camera_dir) / "camera_overlay.png", title=OVERLAY_TITLE)


# --------------------------------------------------------------------------------------------
# dynafleet plot DIR


def _slug(label: str) -> str:
    """The table-file slug of a configuration label (same rule as ``fleet.results.slug``)."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in label).strip("_")


def _file_slug(label: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", label.lower()).strip("-")


_TABLE_RE = re.compile(r"^(?P<slug>.+)_agent(?P<k>\d+)$")


def _cell_or_none(arr: Any) -> Cell | None:
    if arr is None:
        return None
    a = np.asarray(arr).ravel()
    if a.size != 2 or np.any(a < 0):
        return None
    return (int(a[0]), int(a[1]))


def _load_table(path: Path) -> dict[str, Any] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as exc:
        print(f"dynafleet plot: skipping {path}: {exc}", file=sys.stderr)
        return None
    missing = [k for k in ("E", "w", "model") if k not in data]
    if missing:
        print(f"dynafleet plot: skipping {path}: missing {', '.join(missing)}", file=sys.stderr)
        return None
    E = data["E"]
    if E.ndim == 2:
        E = E[None]
    model = data["model"].astype(int)
    if E.ndim != 3 or E.shape[1:] != model.shape or data["w"].shape != (*model.shape, 4):
        print(f"dynafleet plot: skipping {path}: inconsistent shapes E{E.shape} "
              f"w{data['w'].shape} model{model.shape}", file=sys.stderr)
        return None
    m = _TABLE_RE.match(path.stem)
    out: dict[str, Any] = {
        "path": path, "E": E, "w": data["w"], "model": model,
        "goal": _cell_or_none(data.get("goal")), "start": _cell_or_none(data.get("start")),
        "slug": m.group("slug") if m else path.stem, "agent": int(m.group("k")) if m else 0,
    }
    if all(k in data for k in ("first_goal_model", "first_goal_w", "first_goal_E")):
        fE = data["first_goal_E"]
        fE = fE[0] if fE.ndim == 3 else fE
        if fE.shape == model.shape and data["first_goal_w"].shape == (*model.shape, 4):
            out["first_goal"] = (fE, data["first_goal_w"], data["first_goal_model"].astype(int))
    return out


def _config_for_slug(configs: Sequence[dict[str, Any]], slug: str) -> dict[str, Any] | None:
    for c in configs:
        label = str(c.get("label", ""))
        if slug in (_slug(label), _file_slug(label), label):
            return c
    return None


def _agent_count(cfg: dict[str, Any] | None, files: int) -> int:
    if cfg is not None:
        params = cfg.get("params") if isinstance(cfg.get("params"), dict) else {}
        for src in (cfg, params):
            for k in ("agents", "n_agents", "robots"):
                v = _num(src.get(k)) if isinstance(src, dict) else math.nan
                if math.isfinite(v) and v >= 1:
                    return int(v)
    return files


def _distinct(configs: Sequence[dict[str, Any]], key: str) -> int:
    vals = {json.dumps(c["params"][key], default=str) for c in configs
            if isinstance(c.get("params"), dict) and key in c["params"] and c.get("trials")}
    return len(vals)


def make_figures(run_dir: str | Path, out_dir: str | Path | None = None,
                 formats: Sequence[str] = ("png",), dpi: int = DEFAULT_DPI) -> list[Path]:
    """Every figure the results in ``run_dir`` support; returns the written paths."""
    from fleet.core.symmetric import transform_policy
    from fleet.options import UsageError

    run = Path(run_dir)
    summary_path = run / "summary.json"
    if not run.is_dir() or not summary_path.is_file():
        raise UsageError(f"no results in DIR: {run} (no summary.json)")
    try:
        summary = json.loads(summary_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UsageError(f"no results in DIR: {summary_path} is not readable JSON ({exc})") \
            from None
    if not isinstance(summary, dict):
        raise UsageError(f"no results in DIR: {summary_path} is not a JSON object")
    out = Path(out_dir) if out_dir is not None else run / "figures"
    configs = summary.get("configurations")
    configs = [c for c in configs if isinstance(c, dict)] if isinstance(configs, list) else []
    written: list[Path] = []

    if any(c.get("trials") for c in configs):
        written += plot_steps_per_trial(summary, out / "steps_per_trial", formats, dpi=dpi)
        if _distinct(configs, "loss") > 1:
            written += plot_sweep(summary, "loss", out / "sweep_loss", formats,
                                  title="Steps in trial 1 and in the last trial against "
                                        "message loss", xlabel="message loss rate", dpi=dpi)
        if _distinct(configs, "planning") > 1:
            written += plot_sweep(summary, "planning", out / "sweep_planning", formats,
                                  title="Steps per trial for each number of planning steps",
                                  xlabel="trial", dpi=dpi)

    tables = [t for p in sorted((run / "tables").glob("*.npz")) if (t := _load_table(p))]
    per_slug: dict[str, list[dict[str, Any]]] = {}
    for t in tables:
        per_slug.setdefault(t["slug"], []).append(t)
    for t in tables:
        stem = t["path"].stem
        cfg = _config_for_slug(configs, t["slug"])
        name = str(cfg.get("label")) if cfg else t["slug"]
        written += plot_policy(t["E"][0], t["w"], t["model"], t["goal"], t["start"],
                               out / f"policy_{stem}", formats=formats, dpi=dpi,
                               title=f"{name}, agent {t['agent']}: policy and outward "
                                     f"evaluation (seed2 Fig. 2 style)")
        if t["agent"] == 0:
            E_back = t["E"][1] if t["E"].shape[0] > 1 else t["E"][0]
            after = transform_policy(t["w"], t["model"] == OBSTACLE)
            written += plot_policy_pair(
                [("before (outward policy, outward E)", t["E"][0], t["w"], t["model"]),
                 ("after transform (return E)", E_back, after, t["model"])],
                t["goal"], t["start"], out / f"symmetric_{stem}",
                suptitle=f"{name}, agent 0: policy before and after the symmetric transform "
                         f"(seed1 Fig. 1)", formats=formats, dpi=dpi)

    overlay = _load_overlay(run / "camera" / OVERLAY_DATA) \
        if (run / "camera" / OVERLAY_DATA).is_file() else None
    if overlay is not None:  # a physical run: seed1 Figure 3 from the recorded frame
        image, lines, poses, labels = overlay
        scale = max(1, -(-480 // image.shape[1]))  # a small camera image is drawn larger
        if scale > 1:
            image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
            lines = (lines + 0.5) * scale - 0.5  # pixel centers stay pixel centers
            poses = np.column_stack([(poses[:, :2] + 0.5) * scale - 0.5, poses[:, 2]])
        written += plot_camera_overlay(
            image, [((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))) for a, b in lines],
            poses, labels, out / "camera_overlay", formats,
            dpi=dpi, title=OVERLAY_TITLE)

    singles: list[dict[str, Any]] = []
    multis: list[dict[str, Any]] = []
    for slug, ts in per_slug.items():
        zero = [t for t in ts if t["agent"] == 0 and "first_goal" in t]
        if not zero:
            continue
        n = _agent_count(_config_for_slug(configs, slug), len(ts))
        (singles if n == 1 else multis).append(zero[0])
    pair = next(((s, m) for s in singles for m in multis if s["model"].shape == m["model"].shape),
                None)
    if pair is not None:
        s, m = pair
        panels: list[Panel] = []
        for t, kind in ((s, "single agent"), (m, "cooperative")):
            cfg = _config_for_slug(configs, t["slug"])
            fE, fw, fmodel = t["first_goal"]
            panels.append((f"{kind}: {cfg.get('label') if cfg else t['slug']}", fE, fw, fmodel))
        written += plot_policy_pair(
            panels, s["goal"], s["start"], out / "first_goal_entry",
            suptitle="World model and policy of agent 0 on first entering the goal "
                     "(seed1 Fig. 5)", formats=formats, arrow_mode="boltzmann", dpi=dpi)
    return written


def cli_main(argv: list[str]) -> int:
    """``dynafleet plot DIR [--formats png,svg] [--out FIGDIR]``: figures from recorded results."""
    from fleet.options import Parser, UsageError

    parser = Parser(prog="dynafleet plot",
                    description="Make the paper-style figures from a results directory "
                                "(DIR/summary.json and DIR/tables/*.npz).")
    parser.add_argument("dir", metavar="DIR", help="results directory")
    parser.add_argument("--formats", default="png",
                        help="comma-separated figure formats: png, svg, pdf (default png)")
    parser.add_argument("--out", metavar="FIGDIR", default=None,
                        help="where to write the figures (default DIR/figures)")
    parser.add_argument("--dpi", type=int, default=DEFAULT_DPI, help="raster resolution")
    args = parser.parse_args(argv)
    formats = [f.strip().lower().lstrip(".") for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in SUPPORTED_FORMATS]
    if not formats or bad:
        raise UsageError(f"--formats: need a comma-separated subset of "
                         f"{','.join(SUPPORTED_FORMATS)}, got {args.formats!r}")
    if args.dpi < 10:
        raise UsageError(f"--dpi: must be at least 10, got {args.dpi}")
    written = make_figures(args.dir, args.out, formats, args.dpi)
    for p in written:
        print(p)
    if not written:
        print(f"dynafleet plot: nothing to plot in {args.dir}", file=sys.stderr)
    return 0

