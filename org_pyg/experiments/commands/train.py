"""``org-pyg train``: train a pose network from a YAML configuration
(:func:`org_pyg.train.engine.train`; ``torchrun`` for several processes), then draw
its training curves into ``<output>/curves.png`` (as ``org-pyg plot`` does)."""
from __future__ import annotations

import os

HELP = "train a pose network from a YAML configuration (torchrun for several processes)"


def add_arguments(p) -> None:
    p.add_argument("--config", default=None, help="YAML configuration, a file or a built-in "
                                                  "name (`org-pyg configs`; default: all "
                                                  "defaults)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set optim.lr=1e-4 (repeatable)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="CKPT",
                   help="continue from <output>/checkpoints/last.pt, or from CKPT")
    p.add_argument("--overwrite", action="store_true",
                   help="start over in an output folder that already holds a run (its "
                        "checkpoints and metrics are deleted); without it such a folder is "
                        "refused")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration with comments and exit")


def run(args) -> int:
    from org_pyg.train import ddp
    from org_pyg.train.config import dump_config, load_config
    from org_pyg.train.engine import train

    from ._training import resume_conflict, run_interruptible
    from .plot import write_curves

    conflict = resume_conflict("train", args)
    if conflict is not None:
        return conflict
    cfg = load_config(args.config, args.overrides)
    if args.print_config:
        print(dump_config(cfg), end="")
        return 0
    try:
        result, status = run_interruptible(
            "train", lambda: train(cfg, resume=args.resume, overwrite=args.overwrite))
    finally:
        ddp.cleanup_distributed()
    if status is not None:
        return status
    if int(os.environ.get("RANK", "0")) != 0:
        return 0
    if result.get("finished_before"):
        print(f"nothing left to do: the run already trained its {result['epochs']} epochs "
              f"(checkpoint {result['checkpoint']}); raise epochs to train on")
    else:
        print(f"trained {result['epochs']} epochs, {result['steps']} steps; checkpoint "
              f"{result['checkpoint']}")
    try:
        print(f"training curves: {write_curves(cfg.output)}")
    except ValueError:  # nothing trained yet (epochs: 0): no curves to draw
        pass
    return 0

