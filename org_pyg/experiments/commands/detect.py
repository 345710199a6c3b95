"""``org-pyg detect``: detections for every image of a folder, one ``.npz`` each."""
from __future__ import annotations

import argparse

HELP = "detect objects in a folder of images and write one .npz per image"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--images", required=True, metavar="DIR",
                   help="folder searched recursively for images")
    p.add_argument("--weights", required=True, metavar="PATH",
                   help="local weights: the detector.pt of org-pyg train-detector, or a "
                        "fcos_resnet50_fpn state dict (nothing is downloaded)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="root mirroring --images; seq/frame.png -> seq.npz/frame.npz under it "
                        "(default: --images, where the dataset loaders look)")
    p.add_argument("--classes", metavar="FILE", default=None,
                   help="class names, one per line, line i naming class id i "
                        "(default: those the weights file stores, else COCO names for a "
                        "91-class head)")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="drop detections scoring below (default: what the weights file "
                        "records, else 0.3)")
    p.add_argument("--keep", default=None,
                   help="keep only these classes: a preset (outdoor_static, indoor_static) "
                        "or comma-separated names")
    p.add_argument("--drop", default=None,
                   help="drop these classes: a preset (dynamic) or comma-separated names")
    p.add_argument("--pattern", default=None,
                   help="glob of image files, e.g. '*.color.png' (default: common image suffixes)")
    p.add_argument("--batch-size", type=int, default=4, help="images per forward pass (default: 4)")
    p.add_argument("--min-size", type=int, default=None,
                   help="FCOS resizes the short side to this many pixels (default: what "
                        "the weights file records, else 800)")
    p.add_argument("--max-size", type=int, default=None,
                   help="and the long side to at most this many (default: what the "
                        "weights file records, else 1333)")
    p.add_argument("--device", default=None, help="e.g. cpu (default: the accelerator if any)")
    p.add_argument("--overwrite", action="store_true",
                   help="redo images whose .npz exists (default: skip them, resuming a run)")
    p.add_argument("--skip-bad", action="store_true",
                   help="go on past images that cannot be read, and list them at the end "
                        "(default: stop at the first, naming it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import sys

    from org_pyg._device import resolve_device
    from org_pyg.detect.fcos import FCOSDetector, detect_folder, read_class_names

    if args.device is not None:  # before anything is loaded
        resolve_device(args.device, what="--device")
    names = read_class_names(args.classes) if args.classes else None
    detector = FCOSDetector(args.weights, class_names=names,
                            score_threshold=args.score_threshold, keep=args.keep,
                            drop=args.drop, batch_size=args.batch_size, device=args.device,
                            min_size=args.min_size, max_size=args.max_size)
    skipped = []
    written = detect_folder(detector, args.images, args.out, pattern=args.pattern,
                            overwrite=args.overwrite, progress=not args.no_progress,
                            on_bad_image=(lambda p, e: skipped.append(e)) if args.skip_bad
                            else None)
    print(f"wrote {len(written)} detection files")
    if skipped:
        print(f"skipped {len(skipped)} image(s) that cannot be read:", file=sys.stderr)
        for e in skipped:
            print(f"  {e}", file=sys.stderr)
    return 0

