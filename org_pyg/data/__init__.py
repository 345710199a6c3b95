"""Data: detections as graphs, graph transforms, MapNet tuples and the datasets.

Names load on first use; ``import org_pyg.data`` imports neither torchvision nor the
pose networks.
"""
from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, (
    "detections", "transforms", "sequences", "datasets", "graph_dataset", "stats",
    "image_transforms"), {
    "Detections": "detections", "DetectionsWarning": "detections",
    "detection_path": "detections", "load_npz": "detections", "save_npz": "detections",
    "BoxJitter": "transforms", "DropLowScores": "transforms", "FalseDetections": "transforms",
    "FilterClasses": "transforms",
    "KeepRatio": "transforms", "MaxObjects": "transforms", "select_nodes": "transforms",
    "TupleDataset": "sequences", "collate_tuples": "sequences", "tuple_indices": "sequences",
    "RIO10": "datasets", "RobotCar": "datasets", "SevenScenes": "datasets",
    "SyntheticScene": "datasets", "build_synthetic": "datasets", "collate": "datasets",
    "RelocDataset": "datasets", "register_dataset": "datasets",
    "DetectionPoseDataset": "graph_dataset",
})
