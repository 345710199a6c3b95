"""``org-pyg prepare``: preprocess raw downloads (RobotCar's centre images)."""
from __future__ import annotations

import argparse

HELP = ("preprocess raw downloads: `prepare robotcar` demosaics, optionally "
        "undistorts and resizes the centre images into stereo/centre_processed/")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", choices=("robotcar",))
    p.add_argument("--root", required=True, help="folder holding the traversal folders")
    p.add_argument("--scene", default="full", help="route whose traversals to process")
    p.add_argument("--traversal", nargs="+", default=None,
                   help="traversal names or FULL1..FULL5 (default: all of the route found)")
    p.add_argument("--camera-model", default=None,
                   help="the SDK's models folder or its stereo_narrow_left_distortion_lut.bin; "
                        "omit to skip undistortion")
    p.add_argument("--size", type=int, default=256, help="short side of the outputs (0 = keep)")
    p.add_argument("--skip-missing", action="store_true",
                   help="skip timestamps whose raw image is not downloaded")
    p.add_argument("--overwrite", action="store_true", help="re-process existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from org_pyg.data.datasets.robotcar import prepare_robotcar

    counts = prepare_robotcar(args.root, args.traversal, scene=args.scene,
                              camera_model=args.camera_model, size=args.size or None,
                              skip_missing=args.skip_missing, overwrite=args.overwrite,
                              progress=not args.no_progress)
    print(f"written {counts['written']}, already present {counts['skipped_existing']}, "
          f"missing raw {counts['missing']}")
    return 0
