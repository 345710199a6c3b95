"""``org-pyg eval``: evaluate a checkpoint on a split of its configuration's dataset
(:func:`org_pyg.experiments.evaluate.evaluate`)."""
from __future__ import annotations

HELP = ("evaluate a checkpoint: median / mean errors per sequence and overall, per-frame "
        "errors JSON, trajectory PNG, time per frame")


def add_arguments(p) -> None:
    p.add_argument("--config", required=True,
                   help="YAML configuration the model was trained with (a file or a built-in "
                        "name); architecture values it does not set come from the checkpoint")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint file or run folder (default: <output>/checkpoints/last.pt)")
    p.add_argument("--split", default=None, help="dataset split (default: dataset.test_split)")
    p.add_argument("--out", default=None,
                   help="output folder (default: eval-<split> in the checkpoint's run folder)")
    p.add_argument("--device", default=None, help="overrides the config's device")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a config field (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-dcre", action="store_true",
                   help="skip the DCRE family (same as --set eval.dcre=false)")
    p.add_argument("--dcre-stride", type=int, default=None, metavar="S",
                   help="DCRE on every S-th depth pixel in each direction (same as --set "
                        "eval.dcre_stride=S; default 1, every pixel)")


def run(args) -> int:
    from org_pyg.eval.prediction import format_summary
    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.train.config import load_config

    extra = list(args.overrides)
    if args.no_dcre:
        extra.append("eval.dcre=false")
    if args.dcre_stride is not None:
        extra.append(f"eval.dcre_stride={args.dcre_stride}")
    cfg = load_config(args.config, extra)
    evaluation = evaluate(cfg, args.checkpoint, split=args.split, out_dir=args.out,
                          device=args.device, progress=not args.no_progress)
    print(format_summary(evaluation))
    for k, v in evaluation.paths.items():
        print(f"wrote {k}: {v}")
    return 0
