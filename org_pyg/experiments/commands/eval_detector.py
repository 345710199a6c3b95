"""``org-pyg eval-detector``: COCO AP and AP50 (``pycocotools``) of a detector on the
boxes of a COCO JSON file, overall and per class."""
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
    p.add_argument("--batch-size", type=int, default=8, help="images per forward pass")
    p.add_argument("--device", default=None, help="e.g. cpu (default: the accelerator if any)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from org_pyg._io import atomic_write_json
    from org_pyg.detect.coco import evaluate_detector, read_coco
    from org_pyg.detect.fcos import FCOSDetector, read_class_names

    coco = read_coco(args.annotations, args.images)
    names = read_class_names(args.classes) if args.classes else None
    detector = FCOSDetector(args.weights, class_names=names,
                            score_threshold=args.score_threshold, batch_size=args.batch_size,
                            device=args.device)
    report = evaluate_detector(detector, coco, progress=not args.no_progress)
    report = {"weights": str(args.weights), "annotations": str(args.annotations), **report}
    print(f"AP {_num(report['AP'])}  AP50 {_num(report['AP50'])}  ({report['images']} images, "
          f"{report['detections']} detections)")
    for name, r in report["per_class"].items():
        print(f"  {name:<20} AP {_num(r['AP'])}  AP50 {_num(r['AP50'])}  "
              f"({r['instances']} boxes)")
    if args.out:
        print(f"wrote {atomic_write_json(args.out, report, indent=1)}")
    return 0


def _num(v) -> str:
    return "  -  " if v is None else f"{v:.3f}"
