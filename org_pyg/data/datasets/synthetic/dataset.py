"""The synthetic scene as a dataset (:class:`SyntheticScene`): a
:class:`~org_pyg.data.datasets.seven_scenes.SevenScenes` over a build, made on first
use, with the build's metadata, camera intrinsics and the world that made it."""
from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional, Union

import numpy as np

from ...stats import PoseStats, compute_pose_stats
from ..common import RelocDataset
from ..seven_scenes import SevenScenes
from .build import build_name, build_synthetic, cache_dir, read_complete, read_metadata
from .config import COMPLETE_FILE, SCENE
from .world import SyntheticWorld

PathLike = Union[str, os.PathLike]


class SyntheticScene(SevenScenes):
    r"""The synthetic scene as a dataset, built into the cache on first use.

    Args:
        root (str or Path, optional): the build folder (see
            :func:`build_synthetic`); default the cache.
        preset (str): ``"tiny"``, ``"small"`` or ``"full"``.
        seed (int): the scene seed.
        split (str): ``"train"``, ``"in_distribution"`` (held-out walks, training
            appearance) or ``"shifted"`` (appearance-shifted, more dynamic objects;
            ``"test"`` is the same frames).
        options (dict, optional): :class:`SyntheticConfig` fields to override.
        build (bool): build when missing (else a missing build is an error).
        **kwargs: see :class:`~org_pyg.data.datasets.common.RelocDataset`
            (``image_size``, ``detections``, ``transform``, ...).

    Targets are normalised by the training split's ``pose_stats.txt`` (mean /
    std of the camera centres), images by its ``stats.txt``.

    Attributes (besides :class:`SevenScenes`'):
        metadata (dict): the build's ``synthetic.json``.
        class_names (list of str): class of each class id.
        world: the :class:`SyntheticWorld` (generated on first access).
    """

    name = "synthetic"

    def __init__(self, root: Optional[PathLike] = None, preset: str = "small", seed: int = 0,
                 split: str = "train", *, options: Optional[dict] = None, build: bool = True,
                 **kwargs):
        options = dict(options or {})
        if build:
            root = build_synthetic(preset, seed, root=root, **options)
        else:
            root = Path(root) if root is not None else cache_dir() / build_name(
                preset, seed, **options)
            if read_complete(root) is None:
                raise FileNotFoundError(f"{root}: no finished synthetic build ({COMPLETE_FILE} "
                                        f"missing); build it with build_synthetic or "
                                        f"`org-pyg synth`")
        self.preset, self.seed, self.options = preset, int(seed), options
        super().__init__(root, SCENE, split, **kwargs)
        self.metadata = read_metadata(self.root / SCENE)
        self.class_names: List[str] = list(self.metadata["class_names"])
        self._world: Optional[SyntheticWorld] = None

    @property
    def world(self) -> SyntheticWorld:
        if self._world is None:
            self._world = SyntheticWorld.from_metadata(self.metadata)
        return self._world

    def intrinsics(self, index: int = 0) -> np.ndarray:
        """``[3, 3]`` camera matrix in pixels of the stored image."""
        i = self.metadata["intrinsics"]
        return np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1]], np.float64)

    @classmethod
    def training_pose_stats(cls, dataset: RelocDataset) -> PoseStats:
        """Mean / std of the training camera centres (the build writes these)."""
        return compute_pose_stats(dataset.poses)

    @classmethod
    def write_stats(cls, root: PathLike, scene: str = SCENE, **kwargs):
        """Recompute ``pose_stats.txt`` / ``stats.txt`` of a build (``root`` as
        returned by :func:`build_synthetic`); arguments as
        :meth:`RelocDataset.write_stats`, pose statistics computed from the poses."""
        kwargs.setdefault("pose_mode", "computed")
        return SevenScenes.write_stats.__func__(SevenScenes, root, scene, **kwargs)

    def __repr__(self) -> str:
        return (f"SyntheticScene(preset={self.preset!r}, seed={self.seed}, split="
                f"{self.split!r}, frames={len(self)}, root={str(self.root)!r})")
