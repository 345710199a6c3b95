"""``org-pyg synth``: render the synthetic scene into a folder."""
from __future__ import annotations

import argparse
import sys

HELP = "render a synthetic scene (7-Scenes layout plus detections) into a folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from org_pyg.data.datasets.synthetic.config import PRESETS

    p.add_argument("--preset", choices=sorted(PRESETS), default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--root", default=None,
                   help="output folder (default: the cache, $ORG_PYG_CACHE/synthetic/...)")
    p.add_argument("--no-noise", action="store_true",
                   help="exact detections: no jitter, misses or false positives")
    p.add_argument("--overwrite", action="store_true", help="rebuild an existing build")


def run(args: argparse.Namespace) -> int:
    from org_pyg.data.datasets.synthetic import SCENE, build_synthetic, write_coco

    options = {"detection_noise": False} if args.no_noise else {}
    try:
        root = build_synthetic(args.preset, args.seed, root=args.root,
                               overwrite=args.overwrite, progress=True, **options)
        coco = write_coco(root)  # a build of an older version may lack them
    except (OSError, ValueError) as e:
        print(f"org-pyg synth: error: {e}", file=sys.stderr)
        return 1
    print(f"{root}  (scene folder {root / SCENE}; read it with SevenScenes(root, "
          f"{SCENE!r}, split))")
    print(f"static-object boxes in COCO format: {', '.join(p.name for p in coco.values())} "
          f"in {root / SCENE} (org-pyg train-detector --images {root / SCENE} "
          f"--annotations {coco['train']})")
    return 0
