"""``org-pyg train-detector``: train an FCOS detector on the boxes of a COCO JSON file
(:func:`org_pyg.train.detector.train_detector`)."""
from __future__ import annotations

HELP = "train an FCOS detector on the boxes of a COCO JSON file (writes <out>/detector.pt)"


def add_arguments(p) -> None:
    p.add_argument("--images", default=None, metavar="DIR",
                   help="folder the file_name entries of --annotations are relative to "
                        "(data.images)")
    p.add_argument("--annotations", default=None, metavar="FILE.json",
                   help="COCO JSON of the training boxes (data.annotations)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="run folder (output; default runs/detector)")
    p.add_argument("--config", default=None, help="YAML configuration (default: all defaults; "
                                                  "--print-config shows them)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set model.fpn_channels=64 (repeatable)")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="CKPT",
                   help="continue from <out>/checkpoints/last.pt, or from CKPT")
    p.add_argument("--overwrite", action="store_true",
                   help="start over in a run folder that already holds a run (its checkpoints, "
                        "metrics and weights are deleted); without it such a folder is refused")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration with comments and exit")


def run(args) -> int:
    from org_pyg.train.detector import train_detector
    from org_pyg.train.detector_config import dump_config, load_detector_config

    from ._training import resume_conflict, run_interruptible

    conflict = resume_conflict("train-detector", args)
    if conflict is not None:
        return conflict
    given = [f"data.{k}={v}" for k, v in (("images", args.images),
                                          ("annotations", args.annotations)) if v is not None]
    if args.out is not None:
        given.append(f"output={args.out}")
    if args.no_progress:
        given.append("progress=false")
    cfg = load_detector_config(args.config, list(args.overrides) + given)
    if args.print_config:
        print(dump_config(cfg), end="")
        return 0
    result, status = run_interruptible(
        "train-detector", lambda: train_detector(cfg, resume=args.resume,
                                                 overwrite=args.overwrite))
    if status is not None:
        return status
    if result.get("finished_before"):
        print(f"nothing left to do: the run already trained its {result['epochs']} epochs "
              f"({result['weights']}); raise epochs to train on")
    else:
        print(f"trained {result['epochs']} epochs, {result['steps']} steps in "
              f"{result['seconds']:.0f} s; weights {result['weights']}")
    return 0
