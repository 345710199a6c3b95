"""Diagnoses of the demo's detector on a scene build (docs/benchmarks.md,
*Graphs of augmented training frames*, *The score threshold is not the lever* and
*What the shift costs the graph: false detections or misses*).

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

``errors``: at the demo's threshold, per split, the boxes found and missed and the
false detections by kind (``org_pyg.detect.coco.detection_errors``) of the demo's
detection files, the graphs the graph models read.

``corrected --out DIR [--runs RUN ...]``: two detections trees beside the demo's,
the test splits corrected with their ground truth: ``true_positives`` (the false
detections removed) and ``filled`` (the missed boxes added too, score 1); then each
trained run (a run folder of a graph model on the demo's graphs) is evaluated on both
test splits with the demo's graphs and with each tree: how much of the graph
model's error under the shift comes from false detections and how much from misses.
A diagnosis with the ground truth, never a setting.

``scores [--below S]``: at the demo's threshold, per split, the quartiles of the
scores of the right detections and of the false ones, and the share of each that
scores below ``S`` (default 0.65): whether a graph model can tell them apart by
their score (``model.org.score_feature``).

``components --out DIR``: which part of the shift costs the detector. The
``shifted`` split's frames rendered again under the training look, then with one
part of the test look at a time (its light's direction, the light's and the
ambient's colours, fog, blur, noise or exposure), and under the whole test look
(the frames as built); the demo's detector on each: AP50, and at the demo's
threshold the boxes found and missed and the false detections (``DIR`` holds the
rendered frames). The walks, and with them the viewpoints and the
people and cars, are the shifted split's in every row.

The detector is the demo's of the build (``--detector-set`` as in ``org-pyg demo``),
trained first when the build has none yet.

Usage::

    python benchmarks/detector_diagnosis.py thresholds --scene <build>
    python benchmarks/detector_diagnosis.py augmented-train --scene <build> --out <dir>
    python benchmarks/detector_diagnosis.py errors --scene <build>
    python benchmarks/detector_diagnosis.py corrected --scene <build> --out <dir> \
        --runs <orgonly run> <orgposenet run>
    python benchmarks/detector_diagnosis.py components --scene <build> --out <dir>
    python benchmarks/detector_diagnosis.py scores --scene <build>
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

#: Scores kept for the AP and F1 curves (that of ``org-pyg eval-detector``).
LOW_SCORE = 0.05
SPLITS = ("train", "in_distribution", "shifted")
#: The corrected trees of ``corrected``, beside the demo's own graphs ("detector").
CORRECTIONS = ("true_positives", "filled")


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
    augment = PhotometricAugment(a.color_jitter, a.hue, a.blur, a.noise, a.color_cast)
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


#: The parts of the test look, each the :class:`Appearance` fields it sets
#: (``lighting.<field>``: a field of its :class:`Lighting`).
LOOK_PARTS = {"light direction": ("lighting.direction",),
              "light colour": ("lighting.colour", "lighting.ambient"),
              "fog": ("fog_distance", "fog_colour"), "blur": ("blur",), "noise": ("noise",),
              "exposure": ("exposure",)}


def _with_fields(look, source, fields: Sequence[str]):
    """``look`` with ``fields`` (names of :data:`LOOK_PARTS`) taken from ``source``."""
    import dataclasses

    top = {f: getattr(source, f) for f in fields if "." not in f}
    light = {f.split(".", 1)[1]: getattr(source.lighting, f.split(".", 1)[1])
             for f in fields if f.startswith("lighting.")}
    if light:
        top["lighting"] = dataclasses.replace(look.lighting, **light)
    return dataclasses.replace(look, **top)


def look_variants() -> Dict[str, object]:
    """``{name: Appearance}``: the training look, the training look plus each of
    :data:`LOOK_PARTS` of the test look, and the test look."""
    from org_pyg.data.datasets.synthetic.appearance import TEST_APPEARANCE, TRAIN_APPEARANCE

    out = {"train look": TRAIN_APPEARANCE}
    for part, fields in LOOK_PARTS.items():
        out[f"train look + {part}"] = _with_fields(TRAIN_APPEARANCE, TEST_APPEARANCE, fields)
    out["test look"] = TEST_APPEARANCE
    return out


def components(scene: Path, out: Path, overrides: Sequence[str] = (),
               split: str = "shifted") -> Dict[str, dict]:
    """``{variant: detection_errors(...) plus "ap50"}``: the demo's detector on the
    frames of ``split`` rendered under each of :func:`look_variants` (written under
    ``out/<variant>``, in the build's layout)."""
    import cv2

    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.build import read_metadata
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.data.datasets.synthetic.world import SyntheticWorld
    from org_pyg.detect.coco import (coco_evaluate, detection_errors, detection_results,
                                     detections_by_id, read_coco)

    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out}: not empty; give a new folder")
    det, _, summary = _detector(scene, overrides)
    threshold = summary["score_threshold"]["value"]
    world = SyntheticWorld.from_metadata(read_metadata(scene))
    frames = read_coco(coco_path(scene, split), scene / SCENE).images
    result = {}
    for name, look in look_variants().items():
        root = out / name.replace(" + ", "+").replace(" ", "_") / SCENE
        for im in frames:
            rel = Path(im.path).relative_to(scene / SCENE)
            frame = int(rel.name.split(".")[0].split("-")[1])  # frame-000012.color.png
            path = root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            colour = world.render(rel.parts[0], frame, look).colour
            if not cv2.imwrite(str(path), cv2.cvtColor(colour, cv2.COLOR_RGB2BGR)):
                raise OSError(f"could not write {path}")
        coco = read_coco(coco_path(scene, split), root)
        found = dict(det.detect_files([im.path for im in coco.images], progress=False))
        results = detection_results(coco, detections_by_id(coco, found), det.class_names)
        result[name] = {"ap50": coco_evaluate(coco, results)["AP50"],
                        **detection_errors(coco, results, threshold)}
    return result


def _split_results(tree: Path, scene: Path, split: str, class_names: Sequence[str]):
    """``(coco, detections by image id, result entries, result → (image id, index of
    the detection))`` of one split's detections in the demo's ``tree`` (those above
    the graphs' threshold: what the graph models read)."""
    import numpy as np

    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.data.detections import load_npz
    from org_pyg.detect.coco import detection_results, read_coco
    from org_pyg.detect.fcos import canonical, output_path

    coco = read_coco(coco_path(scene, split), scene / SCENE)
    by_id = {im.id: load_npz(output_path(im.path, scene, tree)) for im in coco.images}
    known = {canonical(n) for n in coco.class_names}
    results, owner = [], []
    for im in coco.images:  # one image at a time, so each entry's detection is known
        d = by_id[im.id]
        # detection_results leaves out the classes the file lacks: index the rest
        index = np.flatnonzero([canonical(n) in known for n in d.class_names])
        results += detection_results(coco, {im.id: d}, class_names)
        owner += [(im.id, int(i)) for i in index]
    return coco, by_id, results, owner


def errors(scene: Path, overrides: Sequence[str] = ()) -> Dict[str, dict]:
    """``{split: detection_errors(...)}`` of the demo detector at the demo's threshold."""
    from org_pyg.detect.coco import detection_errors

    det, run_dir, summary = _detector(scene, overrides)
    threshold = summary["score_threshold"]["value"]
    tree = run_dir / "detections"
    return {split: detection_errors(coco, results, threshold)
            for split in SPLITS
            for coco, _, results, _ in [_split_results(tree, scene, split, det.class_names)]}


def scores(scene: Path, overrides: Sequence[str] = (), below: float = 0.65) -> Dict[str, dict]:
    """``{split: {"true": quartiles, "false": quartiles, "true_below", "false_below"}}``:
    the scores of the demo's detections above its threshold, right and false
    (pycocotools' matching at IoU 0.5), and the share of each below ``below``."""
    import numpy as np

    from org_pyg.detect.coco import match_detections

    det, run_dir, summary = _detector(scene, overrides)
    threshold = summary["score_threshold"]["value"]
    out = {}
    for split in SPLITS:
        coco, _, results, _ = _split_results(run_dir / "detections", scene, split,
                                             det.class_names)
        right, _ = match_detections(coco, results, threshold)
        score = np.array([r["score"] for r in results], np.float64)
        kept = score[score >= threshold]
        right = np.asarray(right, bool)
        row = {}
        for name, group in (("true", kept[right]), ("false", kept[~right])):
            row[name] = (np.quantile(group, [0.25, 0.5, 0.75]).tolist() if len(group)
                         else None)
            row[name + "_below"] = float(np.mean(group < below)) if len(group) else None
            row[name + "_count"] = int(len(group))
        out[split] = row
    return out


def corrected(scene: Path, out: Path, overrides: Sequence[str] = ()) -> Dict[str, Path]:
    """Writes the :data:`CORRECTIONS` trees under ``out`` (the demo's detections, the
    test splits' corrected); returns ``{name: tree}``."""
    import numpy as np

    from org_pyg.data.detections import Detections, save_npz
    from org_pyg.detect.coco import match_detections
    from org_pyg.detect.fcos import canonical, output_path
    from org_pyg.experiments.demo import SPLITS as TEST_SPLITS

    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out}: not empty; give a new folder")
    det, run_dir, summary = _detector(scene, overrides)
    threshold = summary["score_threshold"]["value"]
    trees = {name: out / name for name in CORRECTIONS}
    for tree in trees.values():
        shutil.copytree(run_dir / "detections", tree)
    class_of = {canonical(n): i for i, n in enumerate(det.class_names)}
    for split in TEST_SPLITS:
        coco, by_id, results, owner = _split_results(run_dir / "detections", scene, split,
                                                      det.class_names)
        right, missed = match_detections(coco, results, threshold)
        name_of = dict(zip(coco.category_ids, coco.class_names))
        keep = {im.id: np.zeros(len(by_id[im.id]), bool) for im in coco.images}
        for (image_id, i), ok in zip(owner, right):
            keep[image_id][i] = ok
        lost_of = {im.id: [] for im in coco.images}
        for m in missed:
            lost_of[m["image_id"]].append(m)
        for im in coco.images:
            d, keep_d, lost = by_id[im.id], keep[im.id], lost_of[im.id]
            true = Detections(d.boxes[keep_d], d.class_ids[keep_d], d.scores[keep_d],
                              [n for n, k in zip(d.class_names, keep_d) if k], d.image_size)
            save_npz(output_path(im.path, scene, trees["true_positives"]), true)
            names = [det.class_names[class_of[canonical(name_of[m["category_id"]])]]
                     for m in lost]
            boxes = np.array([[(x + w / 2) / im.width, (y + h / 2) / im.height,
                               w / im.width, h / im.height] for x, y, w, h in
                              (m["bbox"] for m in lost)], np.float32).reshape(-1, 4)
            filled = Detections(np.concatenate([true.boxes, boxes]),
                                np.concatenate([true.class_ids,
                                                [class_of[canonical(n)] for n in names]]),
                                np.concatenate([true.scores, np.ones(len(lost), np.float32)]),
                                true.class_names + names, d.image_size)
            save_npz(output_path(im.path, scene, trees["filled"]), filled)
    return trees


def evaluate_corrected(runs: Sequence[Path], trees: Dict[str, Path], out: Path) -> List[dict]:
    """Each run evaluated on both test splits with its own graphs and each tree (the
    reports under ``out/eval/<run>/<graphs>-<split>``): ``[{"run", "model",
    "graphs", "split", "median_translation", "median_rotation"}]``."""
    from org_pyg.experiments.demo import SPLITS as TEST_SPLITS
    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.train.config import load_config

    rows = []
    for run in runs:
        for graphs, tree in {"detector": None, **trees}.items():
            sets = [] if tree is None else [f"dataset.kwargs.detections_root={tree}"]
            cfg = load_config(run / "config.yaml", sets)
            for split in TEST_SPLITS:
                e = evaluate(cfg, run, split=split, progress=False,
                             out_dir=out / "eval" / run.name / f"{graphs}-{split}")
                s = e.overall.to_dict()
                rows.append({"run": str(run), "model": cfg.model.name, "graphs": graphs,
                             "split": split, "median_translation": s["median_translation"],
                             "median_rotation": s["median_rotation"]})
    return rows


def _errors_line(split: str, e: dict) -> str:
    kinds = ", ".join(f"{k} {v:.2f}" for k, v in e["false_positive_kinds"].items())
    return (f"  {split:<16} {e['objects_per_frame']:.2f} objects a frame: "
            f"{e['true_positives_per_frame']:.2f} found, {e['missed_per_frame']:.2f} missed; "
            f"{e['false_positives_per_frame']:.2f} false ({kinds})")


def _threshold(best: dict) -> str:
    t = best["score_threshold"]
    return "none" if t is None else f"{t:.3f}"


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("thresholds", "augmented-train", "errors", "corrected",
                                     "components", "scores"))
    p.add_argument("--scene", type=Path, required=True,
                   help="the scene build (the folder holding synthetic/)")
    p.add_argument("--out", type=Path,
                   help="augmented-train: the new detections tree; corrected: the folder "
                        "of the corrected trees; components: the folder of the rendered "
                        "frames")
    p.add_argument("--runs", type=Path, nargs="*", default=[],
                   help="corrected: run folders of graph models trained on the demo's "
                        "graphs of this build, evaluated on every tree")
    p.add_argument("--seed", type=int, default=0, help="augmented-train: augmentation seed")
    p.add_argument("--below", type=float, default=0.65,
                   help="scores: the score below which the shares are counted")
    p.add_argument("--detector-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a train-detector setting, as in org-pyg demo (repeatable)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    args = p.parse_args(argv)
    if not (args.scene / "synthetic").is_dir():
        p.error(f"--scene {args.scene}: not a scene build (no synthetic/ folder)")
    if args.what in ("augmented-train", "corrected", "components") and args.out is None:
        p.error(f"{args.what}: --out is required")
    for run in args.runs:
        if not (run / "config.yaml").is_file():
            p.error(f"--runs {run}: not a run folder (no config.yaml)")
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {common.machine()}")
    if args.what == "thresholds":
        for split, best in thresholds(args.scene, args.detector_set).items():
            print(f"  {split:<16} best-F1 threshold {_threshold(best)}: "
                  f"F1 {best['f1']:.3f}, precision {best['precision']:.3f}, "
                  f"recall {best['recall']:.3f}")
        return 0
    if args.what == "errors":
        for split, e in errors(args.scene, args.detector_set).items():
            print(_errors_line(split, e))
        return 0
    if args.what == "scores":
        def quartiles(q):
            return "none" if q is None else " / ".join(f"{v:.2f}" for v in q)

        for split, r in scores(args.scene, args.detector_set, args.below).items():
            print(f"  {split:<16} right {r['true_count']}: quartiles {quartiles(r['true'])}, "
                  f"{r['true_below'] or 0:.0%} below {args.below}; false {r['false_count']}: "
                  f"quartiles {quartiles(r['false'])}, {r['false_below'] or 0:.0%} below "
                  f"{args.below}")
        return 0
    if args.what == "components":
        for name, e in components(args.scene, args.out, args.detector_set).items():
            print(_errors_line(f"{name:<24} AP50 {e['ap50']:.3f}", e))
        return 0
    if args.what == "corrected":
        trees = corrected(args.scene, args.out, args.detector_set)
        print("  trees: " + ", ".join(f"{k} {v}" for k, v in trees.items()))
        for r in evaluate_corrected(args.runs, trees, args.out):
            print(f"  {Path(r['run']).name:<24} {r['graphs']:<15} {r['split']:<16} "
                  f"median {r['median_translation']:.3f} m / {r['median_rotation']:.1f} deg")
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
