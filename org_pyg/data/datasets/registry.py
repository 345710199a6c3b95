"""Dataset name (:func:`~org_pyg.data.datasets.dataset_names`) → the class that
reads it, and :func:`register_dataset` for a user's own format."""
from . import NAMES, REGISTERED_NAMES
from .colmap import Colmap
from .common import RelocDataset
from .rio10 import RIO10
from .robotcar import RobotCar
from .seven_scenes import SevenScenes

__all__ = ["DATASETS", "register_dataset", "unregister_dataset"]

#: The synthetic scene is written in the 7-Scenes layout and read as such.
DATASETS = {"7scenes": SevenScenes, "rio10": RIO10, "robotcar": RobotCar,
            "synthetic": SevenScenes, "colmap": Colmap}
assert tuple(DATASETS) == NAMES


def register_dataset(name: str, cls: type) -> type:
    """Adds a dataset format under ``name``, so that ``dataset.name: <name>`` in a
    configuration reads it (training, evaluation, statistics, the ablation grid).

    Args:
        name: lower-case name, not one of the built-in ones or already registered.
        cls: a :class:`~org_pyg.data.datasets.RelocDataset` subclass, constructed as
            ``cls(root, scene, split, image_size=..., detections=..., transform=...,
            image_transform=..., pose_stats=..., pixel_stats=..., load_images=...,
            **dataset.kwargs)`` like the built-in ones (see docs/architecture.md).

    Returns:
        ``cls``, so that it works as a decorator's body too.
    """
    if not isinstance(name, str) or not name or name != name.strip().lower():
        raise ValueError(f"register_dataset: the name must be a non-empty lower-case string, "
                         f"got {name!r}")
    if name in DATASETS:
        raise ValueError(f"a dataset named {name!r} is already registered")
    if not (isinstance(cls, type) and issubclass(cls, RelocDataset)):
        raise TypeError(f"register_dataset({name!r}): expected a RelocDataset subclass, got "
                        f"{cls!r}")
    DATASETS[name] = cls
    REGISTERED_NAMES.append(name)
    return cls


def unregister_dataset(name: str) -> None:
    """Removes a dataset added with :func:`register_dataset` (built-in ones stay)."""
    if name in NAMES:
        raise ValueError(f"{name!r} is a built-in dataset and cannot be removed")
    if name not in REGISTERED_NAMES:
        raise KeyError(f"no dataset named {name!r} is registered")
    REGISTERED_NAMES.remove(name)
    del DATASETS[name]
