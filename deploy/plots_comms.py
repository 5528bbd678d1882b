"""The radio figure of `qlacs experiment --comms`: makespan, the time until every room's
result is at base and how many rooms' results got there, against the radio range (SubT's
`comms_cost_max`), one line per policy (carry: keep working out of contact; recall: the
policy before, a robot cut off is dead), with ``--comms full`` as a dashed line across.
Drawn like `deploy.plots` (its canvas and writer: PNG and a reproducible SVG; matplotlib
imported only when drawing)."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from deploy.plots import _figure, _key, _number, _save

_METRICS = (("makespan", "makespan (cost units), complete runs"),
            ("results_at_base_s", "every result at base (s after the plan)"),
            ("rooms_at_base", "rooms with their result at base"))
_STYLE = {"carry": ("C0", "o"), "recall": ("C3", "s")}


def comms_figure(rows: list[dict[str, Any]], out: Path, *, title: str = "") -> list[Path]:
    """rows: one per run, {"comms_range": float|None (None: full), "policy": str|None,
    "complete": bool, "makespan": float|None, "results_at_base_s": float|None,
    "rooms_at_base": int|None} (None values are skipped; the makespan of a run that missed
    rooms is left out: it is the cost of robots that gave up). Median per (policy, range)
    with min-max error bars, as `deploy.plots.scaling_figure`. Raises ValueError naming a
    row that is not a run."""
    if not isinstance(rows, list) or not rows:
        raise ValueError("no runs to plot: rows must be a non-empty list")
    runs: dict[tuple[str, float | None], dict[str, list[float]]] = {}
    for k, row in enumerate(rows, start=1):
        if not isinstance(row, dict):
            raise ValueError(f"row {k} must be a table, got {type(row).__name__}")
        reach = row.get("comms_range")
        if reach is not None and _number(reach) is None:
            raise ValueError(f"row {k}: 'comms_range' must be a number or null, got {reach!r}")
        policy = "full" if reach is None else str(row.get("policy") or "carry")
        got = runs.setdefault((policy, reach), {m: [] for m, _ in _METRICS})
        for metric, _ in _METRICS:
            value = row.get(metric)
            if metric == "makespan" and not row.get("complete"):
                value = None
            if value is not None:
                if _number(value) is None:
                    raise ValueError(f"row {k}: {metric!r} must be a number or null, "
                                     f"got {value!r}")
                got[metric].append(float(value))
    ranges = sorted({r for _, r in runs if r is not None})
    policies = [p for p in ("carry", "recall") if any(q == p for q, _ in runs)]
    fig, _ = _figure(14.0, 4.2, axes=False)
    handles: list[Any] = []
    for ax, (metric, label) in zip(fig.subplots(1, len(_METRICS)), _METRICS):
        full = runs.get(("full", None), {}).get(metric)
        if full:
            ax.axhline(statistics.median(full), color="grey", ls="--", lw=1)
        for j, policy in enumerate(policies):
            points = [(r, v) for r in ranges if (v := runs.get((policy, r), {}).get(metric))]
            if not points:
                continue
            mid = [statistics.median(v) for _, v in points]
            colour, marker = _STYLE[policy]
            ax.errorbar([r * (1 + (j - 0.5) * 0.03) for r, _ in points], mid,
                        yerr=[[m - min(v) for m, (_, v) in zip(mid, points)],
                              [max(v) - m for m, (_, v) in zip(mid, points)]],
                        color=colour, marker=marker, capsize=3)
        if not ax.has_data():
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", color="grey")
        if ranges:
            ax.set_xticks(ranges)
        ax.set(xlabel="radio range (visibility cost, SubT comms_cost_max)", ylabel=label)
        ax.grid(alpha=0.3)
    handles = [_key(p, color=_STYLE[p][0], marker=_STYLE[p][1], ls="-") for p in policies]
    if ("full", None) in runs:
        handles.append(_key("full (every radio hears every other)", color="grey", ls="--"))
    fig.legend(handles=handles, loc="outside upper center", ncols=max(1, len(handles)),
               frameon=False, title=title or None)
    return _save(fig, out)
