"""``org-pyg ablate``: the paper's ablation grid from one base config.

The grid, the cells' folder layout and the resume rules are described in
:mod:`org_pyg.experiments.ablation`, which implements them; this module is the
command (``HELP``, ``add_arguments``, ``run``) and re-exports the ablation's public
names, loaded on first use, so that ``org-pyg ablate --help`` imports no torch.
"""
from __future__ import annotations

from pathlib import Path

from .._lazy import attach

#: Names re-exported from :mod:`org_pyg.experiments.ablation`, loaded on first use.
_PUBLIC = ("Cell", "AblationError", "default_grid", "load_grid", "select_cells",
           "cell_config", "fingerprint", "run_ablation", "format_table", "table_rows",
           "BASE_CELL")
_REEXPORTED = (*_PUBLIC, "REPLACED_KEYS", "KEEP_RATIOS", "LAYER_COUNTS", "COSMETIC_KEYS",
               "ORG_KEY", "COLUMNS")
__all__ = [*_PUBLIC, "add_arguments", "run"]


__getattr__, _names, _ = attach(__name__, (), {n: "ablation" for n in _REEXPORTED},
                               base="org_pyg.experiments")


def __dir__():
    return sorted({*globals(), *_names()})


HELP = ("run the paper's ablation grid (GNN layers, k, aggregation, dynamic graph, keep ratio, "
        "class encoding, box normalisation) from one config; writes a Table IV-like Markdown "
        "table")


def add_arguments(p) -> None:
    p.add_argument("--config", default=None, help="base YAML configuration")
    p.add_argument("--out", required=True, help="output folder (ablation.md, ablation.json, "
                                                "cells/<name>/)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a field of every cell (repeatable)")
    p.add_argument("--cells", default=None,
                   help="comma-separated cell names to run (the base cell is always run)")
    p.add_argument("--grid", default=None, help="YAML grid file instead of the paper's grid")
    p.add_argument("--list", action="store_true", help="print the grid's cells and exit")
    p.add_argument("--jobs", type=int, default=1,
                   help="cells trained at the same time, one process each (default: 1)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads per process with --jobs > 1 (default: 1)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    from .ablation import (BASE_CELL, Cell, cell_config, default_grid, load_grid,
                           run_ablation, select_cells)

    names = [n.strip() for n in args.cells.split(",") if n.strip()] if args.cells else None
    if args.list:
        cfg = cell_config(args.config, args.overrides, Cell(BASE_CELL, "", ""))
        grid = load_grid(args.grid) if args.grid else default_grid(cfg)
        for c in select_cells(grid, names):
            kind = " [test-time]" if c.test_only else ""
            print(f"{c.name:<18} {c.group + ': ' + c.label:<44}{kind} "
                  f"{' '.join(c.overrides) or '(no overrides)'}")
        return 0
    result = run_ablation(args.config, args.out, args.overrides, names, args.grid,
                          quiet=args.quiet, jobs=args.jobs, threads=args.threads)
    print(Path(result["table"]).read_text(), end="")
    print(f"ran {len(result['ran'])} cell(s), skipped {len(result['skipped'])} finished; "
          f"wrote {result['table']} and {result['json']}")
    return 0
