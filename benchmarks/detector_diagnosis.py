"""Two diagnoses of the demo's detector on a scene build (docs/benchmarks.md,
*Graphs of augmented training frames* and *The score threshold is not the lever*).

``thresholds``: the best-F1 score threshold (IoU 0.5, pycocotools' matching) with
its F1, precision and recall on the training frames and on each test split. The
demo chooses its threshold on the training frames only; the test splits' values
are a diagnosis, never a setting.

``augmented-train --out DIR``: a copy of the demo's detections tree in which the
training frames are detected after the image models' photometric augmentation
(the recipe's colour jitter, blur and noise; one draw per frame, ``--seed``), so
the graph models can be trained on detector noise like the test walks'; prints
the detector's AP50 and detections per frame on those augmented frames, and the
``org-pyg train`` override that uses the tree.

The detector is the demo's of the build (``--detector-set`` as in ``org-pyg demo``),
trained first when the build has none yet.

Usage::

    python benchmarks/detector_diagnosis.py thresholds --scene <build>
    python benchmarks/detector_diagnosis.py augmented-train --scene <build> --out <dir>
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Dict, Optional, Sequence

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

#: Scores kept for the AP and F1 curves (that of ``org-pyg eval-detector``).
LOW_SCORE = 0.05
SPLITS = ("train", "in_distribution", "shifted")


def _detector(scene: Path, overrides: Sequence[str]):
    """``(FCOSDetector at LOW_SCORE, detector folder, summary)`` of the build's demo detector."""
    from org_pyg.detect.fcos import FCOSDetector
    from org_pyg.experiments.demo import SPLITS as TEST_SPLITS
    from org_pyg.experiments.demo_detector import ensure_detections
    from org_pyg.train.detector import WEIGHTS_FILE

    det_root, summary = ensure_detections(scene, TEST_SPLITS, overrides, progress=False)
    run_dir = Path(det_root).parent
    return (FCOSDetector(run_dir / WEIGHTS_FILE, batch_size=16, device="cpu",
                         score_threshold=LOW_SCORE), run_dir, summary)


def thresholds(scene: Path, overrides: Sequence[str] = ()) -> Dict[str, dict]:
    """``{split: {"score_threshold", "f1", "precision", "recall"}}`` of the demo
    detector's best-F1 threshold on each of :data:`SPLITS`."""
    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.detect.coco import (best_f1_threshold, detection_results, detections_by_id,
                                     read_coco)

    det, _, _ = _detector(scene, overrides)
    out = {}
    for split in SPLITS:
        coco = read_coco(coco_path(scene, split), scene / SCENE)
        found = dict(det.detect_files([im.path for im in coco.images], progress=False))
        out[split] = best_f1_threshold(
            coco, detection_results(coco, detections_by_id(coco, found), det.class_names))
    return out


def augmented_train(scene: Path, out: Path, overrides: Sequence[str] = (),
                    seed: int = 0) -> dict:
    """Writes the detections tree at ``out`` (every split's detections as the demo's,
    the training frames' from their augmented images, at the demo's threshold);
    returns ``{"ap50", "detections_per_frame", "objects_per_frame", "score_threshold",
    "best_f1"}`` on the augmented training frames (``best_f1``: as :func:`thresholds`')."""
    import numpy as np

    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.data.detections import save_npz
    from org_pyg.data.image_transforms import PhotometricAugment
    from org_pyg.detect.coco import (best_f1_threshold, coco_evaluate, detection_results,
                                     detections_by_id, read_coco)
    from org_pyg.detect.fcos import output_path, read_image
    from org_pyg.experiments.demo import RECIPE
    from org_pyg.train.config import load_config

    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out}: not empty; give a new folder")
    det, run_dir, summary = _detector(scene, overrides)
    threshold = summary["score_threshold"]["value"]
    a = load_config(None, [k for k in RECIPE if k.startswith("augment.")]).augment
    augment = PhotometricAugment(a.color_jitter, a.hue, a.blur, a.noise)
    shutil.copytree(run_dir / "detections", out, dirs_exist_ok=True)
    torch.manual_seed(seed)
    train = read_coco(coco_path(scene, "train"), scene / SCENE)
    paths = [im.path for im in train.images]
    found = {}
    for start in range(0, len(paths), det.batch_size):
        chunk = paths[start:start + det.batch_size]
        for path, d in zip(chunk, det([augment(read_image(p)) for p in chunk])):
            found[path] = d
            save_npz(output_path(path, scene, out), d.above(threshold))
    results = detection_results(train, detections_by_id(train, found), det.class_names)
    return {"ap50": coco_evaluate(train, results)["AP50"], "score_threshold": threshold,
            "best_f1": best_f1_threshold(train, results),
            "detections_per_frame": float(np.mean([len(d.above(threshold))
                                                   for d in found.values()])),
            "objects_per_frame": float(np.mean([len(im.labels) for im in train.images]))}


def _threshold(best: dict) -> str:
    t = best["score_threshold"]
    return "none" if t is None else f"{t:.3f}"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("thresholds", "augmented-train"))
    p.add_argument("--scene", type=Path, required=True,
                   help="the scene build (the folder holding synthetic/)")
    p.add_argument("--out", type=Path, help="augmented-train: the new detections tree")
    p.add_argument("--seed", type=int, default=0, help="augmented-train: augmentation seed")
    p.add_argument("--detector-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a train-detector setting, as in org-pyg demo (repeatable)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    args = p.parse_args(argv)
    if not (args.scene / "synthetic").is_dir():
        p.error(f"--scene {args.scene}: not a scene build (no synthetic/ folder)")
    if args.what == "augmented-train" and args.out is None:
        p.error("augmented-train: --out is required")
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {common.machine()}")
    if args.what == "thresholds":
        for split, best in thresholds(args.scene, args.detector_set).items():
            print(f"  {split:<16} best-F1 threshold {_threshold(best)}: "
                  f"F1 {best['f1']:.3f}, precision {best['precision']:.3f}, "
                  f"recall {best['recall']:.3f}")
        return 0
    res = augmented_train(args.scene, args.out, args.detector_set, args.seed)
    print(f"  augmented training frames: AP50 {res['ap50']:.3f}, "
          f"{res['detections_per_frame']:.1f} detections (score >= "
          f"{res['score_threshold']:.3f}) for {res['objects_per_frame']:.1f} objects a frame; "
          f"their best-F1 threshold {_threshold(res['best_f1'])} (F1 {res['best_f1']['f1']:.3f})")
    print(f"  train on them: org-pyg train --config <demo run>/config.yaml --set "
          f"dataset.kwargs.detections_root={args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
