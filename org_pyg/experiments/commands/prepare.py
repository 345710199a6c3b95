"""``org-pyg prepare``: preprocess raw downloads (RobotCar's centre images) and check a
COLMAP project (split files, statistics)."""
from __future__ import annotations

import argparse

HELP = ("preprocess raw downloads: `prepare robotcar` demosaics, optionally "
        "undistorts and resizes the centre images into stereo/centre_processed/; "
        "`prepare colmap` checks a COLMAP project and writes its split files and statistics")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", choices=("robotcar", "colmap"))
    p.add_argument("--root", required=True,
                   help="folder holding the traversal folders (robotcar) or the scene "
                        "folders (colmap)")
    p.add_argument("--scene", default=None,
                   help="robotcar: route whose traversals to process (default: full); "
                        "colmap: the scene folder (a COLMAP project), required")
    p.add_argument("--traversal", nargs="+", default=None,
                   help="robotcar: traversal names or FULL1..FULL5 (default: all of the route "
                        "found)")
    p.add_argument("--camera-model", default=None,
                   help="robotcar: the SDK's models folder or its "
                        "stereo_narrow_left_distortion_lut.bin; omit to skip undistortion")
    p.add_argument("--size", type=int, default=256,
                   help="robotcar: short side of the outputs (0 = keep); colmap: short side "
                        "the images are resized to before pixel stats (0 = stored size)")
    p.add_argument("--skip-missing", action="store_true",
                   help="robotcar: skip timestamps whose raw image is not downloaded")
    rule = p.add_mutually_exclusive_group()
    rule.add_argument("--test-every", type=int, default=None, metavar="N",
                      help="colmap: every N-th registered image (in name order) to test.txt")
    rule.add_argument("--test-prefix", default=None, metavar="PREFIX",
                      help="colmap: the registered images whose name starts with PREFIX "
                           "(e.g. a subfolder 'walk3/') to test.txt")
    p.add_argument("--scale", type=float, default=None,
                   help="colmap: metres per model unit, written to scale.txt (without it "
                        "poses stay in the model's arbitrary units)")
    p.add_argument("--model", default="sparse/0",
                   help="colmap: the model folder inside the scene (default: sparse/0)")
    p.add_argument("--overwrite", action="store_true", help="re-process / replace existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.dataset == "colmap":
        return _colmap(args)
    from org_pyg.data.datasets.robotcar import prepare_robotcar

    counts = prepare_robotcar(args.root, args.traversal, scene=args.scene or "full",
                              camera_model=args.camera_model, size=args.size or None,
                              skip_missing=args.skip_missing, overwrite=args.overwrite,
                              progress=not args.no_progress)
    print(f"written {counts['written']}, already present {counts['skipped_existing']}, "
          f"missing raw {counts['missing']}")
    return 0


def _colmap(args: argparse.Namespace) -> int:
    from org_pyg.data.datasets.colmap import prepare_colmap

    if args.scene is None:
        raise ValueError("prepare colmap: --scene is required (the COLMAP project folder "
                         "under --root)")
    if args.test_every is None and args.test_prefix is None:
        raise ValueError("prepare colmap: give --test-every N or --test-prefix PREFIX")
    out = prepare_colmap(args.root, args.scene, test_every=args.test_every,
                         test_prefix=args.test_prefix, scale=args.scale, model=args.model,
                         image_size=args.size or None, overwrite=args.overwrite,
                         progress=not args.no_progress)
    missing = out["unregistered"]
    print(f"{out['registered']} registered images: {out['train']} train, {out['test']} test "
          f"(poses in {out['units']})")
    total = out["registered"] + len(missing)
    print(f"{len(missing)} of {total} images under images/ have no registered pose"
          + (": " + ", ".join(missing[:10]) + (" ..." if len(missing) > 10 else "")
             if missing else ""))
    for kind, path in out["written"].items():
        print(f"wrote {kind}: {path}")
    return 0
