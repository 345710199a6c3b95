"""Object detection: a torchvision FCOS adapter producing
:class:`~org_pyg.data.Detections` (:mod:`.fcos`). Names load on first use."""
from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ("fcos",), {n: "fcos" for n in (
    "FCOSDetector", "build_fcos", "detect_folder", "find_images", "output_path",
    "read_class_names", "read_image", "COCO_CATEGORIES", "CLASS_PRESETS", "OUTDOOR_STATIC",
    "INDOOR_STATIC", "DYNAMIC")})
