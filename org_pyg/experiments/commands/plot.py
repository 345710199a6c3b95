"""``org-pyg plot RUN``: the training curves of a run (loss and validation error
against the optimiser step, from ``RUN/metrics.jsonl``) into ``RUN/curves.png``.
``org-pyg train`` writes the same figure when it ends."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Optional

HELP = "draw a run's training loss and validation error (RUN/metrics.jsonl) into RUN/curves.png"
#: The figure's name in the run folder.
CURVES = "curves.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", metavar="RUN", help="the run folder (a training config's output)")
    p.add_argument("--out", default=None, metavar="PATH",
                   help=f"where to write the figure (default: RUN/{CURVES}; the extension "
                        "picks the format: .png, .pdf, .svg)")


def write_curves(run_dir, out: Optional[Path] = None) -> Path:
    """Draws the curves of the run in ``run_dir`` into ``out`` (default
    ``run_dir/curves.png``) and returns the path written.

    Raises:
        FileNotFoundError: the run has no ``metrics.jsonl``.
        ValueError: it holds no training or validation record.
    """
    from org_pyg.eval.plots import plot_training_curves

    run_dir = Path(run_dir)
    log = run_dir / "metrics.jsonl"
    if not log.is_file():
        raise FileNotFoundError(f"{log}: no such file ({run_dir} is not a run folder, or "
                                f"its training has not started)")
    out = Path(out) if out is not None else run_dir / CURVES
    # save_figure (via plot_training_curves) adds .png to a path without extension
    plot_training_curves(log, out, title=f"run {run_dir.resolve().name}")
    return out if out.suffix else out.with_suffix(".png")


def run(args: argparse.Namespace) -> int:
    path = write_curves(args.run, args.out)
    print(f"wrote {path}")
    return 0
