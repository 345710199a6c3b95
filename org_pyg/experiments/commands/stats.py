"""``org-pyg stats``: a dataset's pose and pixel statistics files."""
from __future__ import annotations

import argparse
import sys

from org_pyg.data.datasets import NAMES

HELP = ("compute pose_stats.txt (translation mean / std rows) and stats.txt (pixel "
        "mean / variance rows) from a dataset's training split")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", choices=NAMES)
    p.add_argument("--root", required=True, help="dataset root folder")
    p.add_argument("--scene", required=True,
                   help="scene (7-Scenes: chess ...; RIO10: seq01 ...; RobotCar: full)")
    p.add_argument("--only", choices=("pose", "pixel"), default=None,
                   help="write only one of the two files")
    p.add_argument("--pose-mode", choices=("default", "computed"), default="default",
                   help="default: the dataset's convention (7-Scenes writes mean 0 / std 1); "
                        "computed: mean / std of the training poses")
    p.add_argument("--image-size", type=int, default=256,
                   help="short side the images are resized to before pixel stats "
                        "(0 = stored size)")
    p.add_argument("--every", type=int, default=1, help="use every N-th training image")
    p.add_argument("--stats-dir", default=None,
                   help="where to write the files (default: the scene folder)")
    p.add_argument("--traversal", nargs="+", default=None,
                   help="RobotCar: training traversals to use instead of the route's")
    p.add_argument("--overwrite", action="store_true", help="replace existing files")


def run(args: argparse.Namespace) -> int:
    from org_pyg.data.datasets import DATASETS

    cls = DATASETS[args.dataset]
    extra = {}
    if args.traversal is not None:
        if args.dataset != "robotcar":
            print("org-pyg stats: error: --traversal applies to robotcar only", file=sys.stderr)
            return 2
        extra["traversal"] = args.traversal
    written = cls.write_stats(
        args.root, args.scene, pose=args.only in (None, "pose"),
        pixel=args.only in (None, "pixel"), pose_mode=args.pose_mode,
        overwrite=args.overwrite, image_size=args.image_size or None, every=args.every,
        stats_dir=args.stats_dir, progress=True, **extra)
    for kind, path in written.items():
        print(f"wrote {kind} stats: {path}")
    return 0
