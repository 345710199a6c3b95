"""``org-pyg eval-detector``: COCO AP and AP50 (``pycocotools``) of a detector on the
boxes of a COCO JSON file, overall and per class, and with ``--errors-at`` its
errors at a score threshold (true positives, misses, false detections by kind)."""
from __future__ import annotations

HELP = "measure a detector on a COCO JSON file: COCO AP and AP50 (pycocotools), per class"


def add_arguments(p) -> None:
    p.add_argument("--weights", required=True, metavar="PATH",
                   help="detector.pt of org-pyg train-detector, or a fcos_resnet50_fpn state "
                        "dict (with --classes)")
    p.add_argument("--images", required=True, metavar="DIR",
                   help="folder the file_name entries of --annotations are relative to")
    p.add_argument("--annotations", required=True, metavar="FILE.json",
                   help="COCO JSON of the ground-truth boxes")
    p.add_argument("--out", default=None, metavar="FILE.json", help="write the report here")
    p.add_argument("--classes", metavar="FILE", default=None,
                   help="class names, one per line (default: those the weights file stores)")
    p.add_argument("--score-threshold", type=float, default=0.05,
                   help="detections scoring below are not counted (default: 0.05; AP "
                        "counts low-scoring detections too)")
    p.add_argument("--errors-at", type=float, default=None, metavar="SCORE",
                   help="also count, per image, the true positives, missed boxes and false "
                        "detections by kind (duplicate, localization, confusion, background) "
                        "of the detections scoring at least SCORE: what a graph built at that "
                        "threshold carries")
    p.add_argument("--batch-size", type=int, default=8, help="images per forward pass")
    p.add_argument("--device", default=None, help="e.g. cpu (default: the accelerator if any)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from org_pyg._errors import InputError
    from org_pyg._io import atomic_write_json
    from org_pyg.detect.coco import (coco_evaluate, detect_coco, detection_errors,
                                     detection_results, read_coco)
    from org_pyg.detect.fcos import FCOSDetector, read_class_names

    if args.errors_at is not None and args.errors_at < args.score_threshold:
        raise InputError(f"--errors-at {args.errors_at} is below --score-threshold "
                         f"{args.score_threshold}: the detections below it are not kept")
    coco = read_coco(args.annotations, args.images)
    names = read_class_names(args.classes) if args.classes else None
    detector = FCOSDetector(args.weights, class_names=names,
                            score_threshold=args.score_threshold, batch_size=args.batch_size,
                            device=args.device)
    detections = detect_coco(detector, coco, progress=not args.no_progress)
    results = detection_results(coco, detections, detector.class_names)
    report = {"weights": str(args.weights), "annotations": str(args.annotations),
              **coco_evaluate(coco, results)}
    if args.errors_at is not None:
        report["errors"] = detection_errors(coco, results, args.errors_at)
    print(f"AP {_num(report['AP'])}  AP50 {_num(report['AP50'])}  ({report['images']} images, "
          f"{report['detections']} detections)")
    for name, r in report["per_class"].items():
        print(f"  {name:<20} AP {_num(r['AP'])}  AP50 {_num(r['AP50'])}  "
              f"({r['instances']} boxes)")
    if "errors" in report:
        e = report["errors"]
        kinds = ", ".join(f"{k} {v:.2f}" for k, v in e["false_positive_kinds"].items())
        print(f"at score {e['score_threshold']:g}, per image: {e['objects_per_frame']:.2f} boxes, "
              f"{e['true_positives_per_frame']:.2f} found, {e['missed_per_frame']:.2f} missed, "
              f"{e['false_positives_per_frame']:.2f} false ({kinds})")
    if args.out:
        print(f"wrote {atomic_write_json(args.out, report, indent=1)}")
    return 0


def _num(v) -> str:
    return "  -  " if v is None else f"{v:.3f}"
