"""Camera-relocalization datasets read from their official downloads: 7-Scenes,
RIO10 and Oxford RobotCar, on one shared base, the rendered synthetic scene, a
scene of one's own reconstructed by COLMAP, and the ``collate`` that batches their
items. Names load on first use."""
from ..._lazy import attach

#: The dataset names of configurations (``dataset.name``) and of the command line:
#: the one table of them; :data:`DATASETS` maps each to the class that reads it.
NAMES = ("7scenes", "rio10", "robotcar", "synthetic", "colmap")
#: Names added by :func:`~org_pyg.data.datasets.registry.register_dataset` (kept here,
#: torch-free, so that configurations can be checked without importing the readers).
REGISTERED_NAMES: list = []


def dataset_names() -> tuple:
    """The built-in :data:`NAMES` and those registered since."""
    return NAMES + tuple(REGISTERED_NAMES)


__getattr__, __dir__, _PUBLIC = attach(
    __name__, ("common", "rio10", "robotcar", "seven_scenes", "synthetic", "colmap", "registry"), {
        "RelocDataset": "common", "FrameIndex": "common", "StatsWarning": "common",
        "collate": "common", "RIO10": "rio10", "PoseWarning": "rio10",
        "boxes_from_instances": "rio10", "RobotCar": "robotcar",
        "prepare_robotcar": "robotcar", "SevenScenes": "seven_scenes",
        "SyntheticScene": "synthetic", "build_synthetic": "synthetic", "Colmap": "colmap",
        "DATASETS": "registry", "register_dataset": "registry",
        "unregister_dataset": "registry"})
__all__ = ["NAMES", "dataset_names", *_PUBLIC]
