"""Object detection: a torchvision FCOS adapter producing
:class:`~org_pyg.data.Detections` (:mod:`.fcos`), detectors of configurable size and
their weights files (:mod:`.model`), COCO files and their AP (:mod:`.coco`), and a
detector's training images (:mod:`.train`). Names load on first use."""
from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ("fcos", "model", "coco", "train"), {
    **{n: "fcos" for n in (
        "FCOSDetector", "build_fcos", "load_fcos", "detect_folder", "find_images",
        "output_path", "read_class_names", "read_image", "COCO_CATEGORIES", "CLASS_PRESETS",
        "OUTDOOR_STATIC", "INDOOR_STATIC", "DYNAMIC")},
    **{n: "model" for n in ("build_detector", "save_detector", "DEFAULT_ARCHITECTURE")},
    **{n: "coco" for n in ("read_coco", "coco_evaluate", "evaluate_detector", "CocoBoxes",
                           "detection_errors", "match_detections")},
})
