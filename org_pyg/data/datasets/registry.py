"""Dataset name (:data:`~org_pyg.data.datasets.NAMES`) → the class that reads it."""
from . import NAMES
from .rio10 import RIO10
from .robotcar import RobotCar
from .seven_scenes import SevenScenes

#: The synthetic scene is written in the 7-Scenes layout and read as such.
DATASETS = {"7scenes": SevenScenes, "rio10": RIO10, "robotcar": RobotCar,
            "synthetic": SevenScenes}
assert tuple(DATASETS) == NAMES
