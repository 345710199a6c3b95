"""The options of a synthetic scene (:class:`SyntheticConfig`), its size presets, the
split names and the on-disk format constants: standard library only, so the command
line can list the presets without importing numpy or torch (the camera of a config
is made on demand by :mod:`.render`)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Dict, Tuple

if TYPE_CHECKING:
    from .render import Camera

#: Version of the on-disk format; a build of another version is rebuilt.
FORMAT_VERSION = 2
#: Name of the scene folder under a build's root.
SCENE = "synthetic"
#: Marker file written last into a finished build.
COMPLETE_FILE = "COMPLETE"
#: Metadata file in the scene folder.
METADATA_FILE = "synthetic.json"
#: 3-D object boxes in the scene folder.
OBJECTS_FILE = "objects.npz"

#: The two test splits: held-out walks with the training appearance, and walks
#: under the appearance shift with more dynamic objects.
IN_DISTRIBUTION, SHIFTED = "in_distribution", "shifted"
#: 7-Scenes split names of the synthetic splits.
SPLIT_ALIASES = {"test": SHIFTED}
#: Split → split file written into the scene folder (``test`` is ``shifted``).
SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt",
               IN_DISTRIBUTION: "InDistributionSplit.txt", SHIFTED: "ShiftedSplit.txt"}


@dataclass(frozen=True)
class SyntheticConfig:
    """Everything that defines a synthetic scene besides its seed.

    Attributes:
        width, height: image size in pixels.
        focal_ratio: focal length in units of the image width.
        train_sequences: number of training sequences.
        test_sequences: number of ``shifted`` test sequences (the 7-Scenes ``test``
            split).
        in_distribution_sequences: number of ``in_distribution`` test sequences.
        routes: distinct camera routes (0: one per training sequence); sequence
            ``k`` (train, then shifted, then in-distribution) walks route
            ``k mod routes``.
        frames: frames per sequence (one loop of the trajectory).
        num_objects: static objects (20-60 is the intended range).
        room: hall size ``(Lx, Ly, Lz)`` in metres.
        train_dynamic, test_dynamic: ``(persons, cars)`` per sequence.
        detection_noise: jitter, misses and false positives on (else exact boxes,
            score 1).
        box_jitter: std of the box centre shift (fraction of the box size) and of
            the log of the size scale.
        miss_rate: probability that a visible object is not detected.
        false_positive_rate: mean number of false boxes per frame.
        min_visible: smallest visible area (fraction of the image) detected.
        test_appearance: apply the appearance shift to the shifted split.
    """

    width: int = 160
    height: int = 120
    focal_ratio: float = 0.8
    train_sequences: int = 4
    test_sequences: int = 2
    in_distribution_sequences: int = 2
    routes: int = 0
    frames: int = 100
    num_objects: int = 36
    room: Tuple[float, float, float] = (12.0, 9.0, 3.5)
    train_dynamic: Tuple[int, int] = (2, 1)
    test_dynamic: Tuple[int, int] = (5, 2)
    detection_noise: bool = True
    box_jitter: float = 0.04
    miss_rate: float = 0.08
    false_positive_rate: float = 0.3
    min_visible: float = 0.002
    test_appearance: bool = True

    def __post_init__(self):
        if int(self.in_distribution_sequences) < 0:
            raise ValueError(f"SyntheticConfig: in_distribution_sequences must be >= 0, got "
                             f"{self.in_distribution_sequences!r}")
        for name in ("width", "height", "train_sequences", "test_sequences", "frames"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SyntheticConfig: {name} must be >= 1, got "
                                 f"{getattr(self, name)!r}")
        if self.routes < 0:
            raise ValueError(f"SyntheticConfig: routes must be >= 0, got {self.routes!r}")
        if not 1 <= self.num_objects <= 200:
            raise ValueError(f"SyntheticConfig: num_objects must be in [1, 200], got "
                             f"{self.num_objects!r}")
        if not 0 <= self.miss_rate < 1:
            raise ValueError(f"SyntheticConfig: miss_rate must be in [0, 1), got "
                             f"{self.miss_rate!r}")
        object.__setattr__(self, "room", tuple(float(v) for v in self.room))
        object.__setattr__(self, "train_dynamic", tuple(int(v) for v in self.train_dynamic))
        object.__setattr__(self, "test_dynamic", tuple(int(v) for v in self.test_dynamic))

    @property
    def camera(self) -> Camera:
        """The pinhole :class:`~.render.Camera` of the images (imported here: this
        module imports the standard library only)."""
        from .render import Camera

        return Camera.centred(self.width, self.height, self.focal_ratio)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


#: Size presets. ``tiny``: tests (2 + 1 sequences × 12 frames at 80×60, under a
#: second); ``small``: the demo (6 + 2 walks of 3 routes × 80 frames at 160×120,
#: about 10 s); ``full``: benchmarks (6 + 4 × 250 frames at 320×240).
PRESETS: Dict[str, SyntheticConfig] = {
    "tiny": SyntheticConfig(width=80, height=60, train_sequences=2, test_sequences=1,
                            in_distribution_sequences=1, frames=12, num_objects=24),
    "small": SyntheticConfig(train_sequences=6, test_sequences=2, routes=3, frames=80),
    "full": SyntheticConfig(width=320, height=240, train_sequences=6, test_sequences=4,
                            in_distribution_sequences=4, frames=250, num_objects=48),
}


def preset_config(preset: str, **overrides) -> SyntheticConfig:
    """The :class:`SyntheticConfig` of ``preset`` with fields replaced by ``overrides``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown synthetic preset {preset!r}; expected one of "
                         f"{sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(SyntheticConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown synthetic scene option(s) {unknown}; expected fields of "
                         f"SyntheticConfig: {sorted(fields)}")
    return dataclasses.replace(PRESETS[preset], **overrides)

