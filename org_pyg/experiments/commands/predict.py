"""``org-pyg predict``: camera poses of a folder of images without ground truth
(:class:`org_pyg.experiments.localize.Localizer`)."""
from __future__ import annotations

import argparse

HELP = ("poses of new images (no ground truth): one line 'name tx ty tz qw qx qy qz' per "
        "image, camera-to-world")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True,
                   help="a checkpoint of org-pyg train (or its run folder); its network, "
                        "pose / pixel statistics and image size are used")
    p.add_argument("--images", required=True, metavar="DIR",
                   help="folder searched recursively for PNG / JPEG images")
    p.add_argument("--out", required=True, metavar="FILE", help="the poses file to write")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--detections", metavar="DIR", default=None,
                        help="graph models: root of the .npz files written by org-pyg detect "
                             "--out DIR (default: --images, where detect writes by default)")
    source.add_argument("--detector", metavar="WEIGHTS", default=None,
                        help="graph models: run this FCOS detector on each image instead")
    p.add_argument("--detector-classes", metavar="FILE", default=None,
                   help="with --detector: class names, one per line (as org-pyg detect "
                        "--classes)")
    p.add_argument("--score-threshold", type=float, default=0.3,
                   help="with --detector: drop detections scoring below (default: 0.3)")
    p.add_argument("--allow-missing-detections", action="store_true",
                   help="an image without a detection file gets an empty graph instead of "
                        "an error")
    p.add_argument("--pattern", default=None,
                   help="glob of image files, e.g. '*.color.png' (default: common image suffixes)")
    p.add_argument("--batch-size", type=int, default=16, help="images per forward pass")
    p.add_argument("--device", default=None, help="overrides the training config's device")
    p.add_argument("--amp", default=None, choices=("off", "auto", "bf16", "fp16"),
                   help="precision of the forward pass (default: as trained)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from org_pyg.experiments.localize import Localizer, localize_folder, pose_units, write_poses

    if args.batch_size < 1:
        raise ValueError(f"--batch-size: expected >= 1, got {args.batch_size}")
    localizer = Localizer.from_checkpoint(args.checkpoint, device=args.device, amp=args.amp)
    detector = None
    if args.detector is not None and localizer.takes_graphs:
        from org_pyg.detect.fcos import FCOSDetector, read_class_names

        names = read_class_names(args.detector_classes) if args.detector_classes else None
        detector = FCOSDetector(args.detector, class_names=names,
                                score_threshold=args.score_threshold,
                                device=localizer.device)
    names, t, q = localize_folder(localizer, args.images, detections=args.detections,
                                  detector=detector,
                                  allow_missing_detections=args.allow_missing_detections,
                                  batch_size=args.batch_size, pattern=args.pattern,
                                  progress=not args.no_progress)
    units = pose_units(localizer.config.dataset)
    path = write_poses(args.out, names, t, q, source=localizer.source, units=units)
    print(f"wrote {len(names)} poses ({localizer.config.model.name}, {units}) to {path}")
    return 0
