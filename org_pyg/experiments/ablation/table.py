"""The ablation's report: the Table IV-like Markdown table (``DIR/ablation.md``)
and all results (``DIR/ablation.json``)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from ..._io import atomic_write, atomic_write_json
from .grid import BASE_CELL, Cell


def write_json_atomic(path: Path, data: Any) -> None:
    atomic_write_json(path, data, indent=2, default=str)


def format_value(value: Optional[float], digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{float(value):.{digits}f}"


#: Columns of the table: title, summary key, decimals.
COLUMNS = (("median t (m)", "median_translation", 3), ("median r (°)", "median_rotation", 2),
           ("mean t (m)", "mean_translation", 3), ("mean r (°)", "mean_rotation", 2))


def table_rows(cells: Sequence[Cell], results: Dict[str, Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The table's rows in grid order, grouped: ``{"group", "label", "cell", "values"}``
    (``values`` keyed by summary key); a cell standing for several rows (the base)
    appears in each; cells without a result are left out."""
    groups: Dict[str, List[Dict[str, Any]]] = {}
    for c in cells:
        if c.name not in results:
            continue
        overall = (results[c.name].get("metrics") or {}).get("overall") or {}
        values = {key: overall.get(key) for _, key, _ in COLUMNS}
        for group, label in [(c.group, c.label)] + [tuple(r) for r in c.extra_rows]:
            groups.setdefault(group, []).append({"group": group, "label": label,
                                                 "cell": c.name, "values": values})
    order = {name: i for i, name in enumerate(["Base", "GNN layers", "KNN neighbours",
                                               "Aggregate mode", "Update mode",
                                               "Objects detected"])}
    rows: List[Dict[str, Any]] = []
    for group in sorted(groups, key=lambda g: order.get(g, len(order))):
        members = groups[group]
        if group == "Objects detected":
            members.sort(key=lambda r: _keep_of(r["label"]))
        rows.extend(members)
    return rows


def _keep_of(label: str) -> float:
    try:
        return float(label.split("=", 1)[1].split()[0])
    except (IndexError, ValueError):
        return float("inf")


def format_table(cells: Sequence[Cell], results: Dict[str, Dict[str, Any]],
                 title: str = "", note: str = "") -> str:
    """The Markdown report: the table like Table IV (one row per configuration,
    median and mean errors) and the list of cells with their overrides."""
    lines = [f"# {title or 'Ablation study'}", ""]
    if note:
        lines += [note, ""]
    lines.append("| Group | Configuration | Cell | " + " | ".join(c[0] for c in COLUMNS) + " |")
    lines.append("|---|---|---|" + "---:|" * len(COLUMNS))
    previous = None
    for row in table_rows(cells, results):
        group = row["group"] if row["group"] != previous else ""
        previous = row["group"]
        vals = " | ".join(format_value(row["values"][key], d) for _, key, d in COLUMNS)
        lines.append(f"| {group} | {row['label']} | `{row['cell']}` | {vals} |")
    lines += ["", "## Cells", ""]
    for c in cells:
        r = results.get(c.name)
        state = "not run" if r is None else (
            f"test-time only, evaluates `{BASE_CELL}`'s checkpoint" if c.test_only
            else "trained")
        sets = ", ".join(f"`{o}`" for o in c.overrides) or "no overrides (the base config)"
        extra = ""
        if r is not None and r.get("num_classes"):
            extra = f"; {r['num_classes']} classes"
        lines.append(f"- `{c.name}` ({state}{extra}): {sets}")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, header: Dict[str, Any], cells: Sequence[Cell],
                   results: Dict[str, Dict[str, Any]]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    metrics = (results.get(BASE_CELL) or {}).get("metrics") or {}
    title = (f"Ablation study: {header.get('model')} on {header.get('dataset')} / "
             f"{header.get('scene')}")
    sets = ", ".join(f"`{o}`" for o in header.get("overrides") or [])
    source = f"Base config `{header['base_config']}`" if header.get("base_config") \
        else "The default config"
    lines = [source + (f", with (every cell): {sets}." if sets else ".")]
    split = f"the `{metrics['split']}` split ({metrics.get('frames')} frames)" \
        if metrics.get("split") else "the test split"
    lines.append(f"Median and mean translation (m) and rotation (°) errors on {split}; every "
                 f"cell uses seed {header.get('seed')}.")
    text = format_table(cells, results, title, "\n\n".join(lines))
    atomic_write(out / "ablation.md", text)
    write_json_atomic(out / "ablation.json",
                       {**header, "cells": [results[c.name] for c in cells
                                            if c.name in results],
                        "grid_cells": [c.to_dict() for c in cells],
                        "rows": table_rows(cells, results)})
