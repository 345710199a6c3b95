"""A tiny on-disk 7-Scenes scene with detections, and configurations that train
on it in seconds on a CPU."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from org_pyg.data.detections import Detections, detection_path, save_npz
from org_pyg.train.config import TrainConfig, load_config
from tests.data.fixtures import make_seven_scenes


def make_scene(root: Path, frames: int = 4, size=(48, 32), seed: int = 0) -> Path:
    """``<root>/chess`` with train sequences 1, 2 and test sequence 3, ``frames``
    frames each, and a detection file with 2–4 boxes per frame."""
    out = make_seven_scenes(root, "chess", train=(1, 2), test=(3,), frames=frames, size=size,
                            seed=seed)
    rng = np.random.default_rng(seed)
    for rows in out["frames"].values():
        for _, _, image_path, _, _ in rows:
            n = int(rng.integers(2, 5))
            det = Detections(boxes=rng.uniform(0.2, 0.6, (n, 4)),
                             class_ids=rng.integers(0, 5, n), scores=np.ones(n),
                             class_names=[f"c{i}" for i in range(n)], image_size=size)
            save_npz(detection_path(image_path), det)
    return out["scene_dir"]


def tiny_config(root: Path, out: Path, model: str = "orgposenet",
                overrides: Sequence[str] = ()) -> TrainConfig:
    """A configuration of ``model`` with small widths on the scene of
    :func:`make_scene`."""
    kwargs = {"posenet": ["model.kwargs.backbone=resnet18", "model.kwargs.feat_channels=32"],
              "mapnet": ["model.kwargs.backbone=resnet18", "model.kwargs.feat_channels=32"],
              "orgonly": ["model.org.channels=[8,8]", "model.org.fuse_channels=16",
                          "model.org.out_channels=16", "model.kwargs.hidden_channels=16",
                          "model.org.k=2"]}
    org = ["model.kwargs.backbone=resnet18", "model.kwargs.conv_channels=16",
           "model.kwargs.image_channels=16"] + kwargs["orgonly"]
    kwargs["orgposenet"] = kwargs["orgmapnet"] = org
    base = [f"model.name={model}", f"dataset.root={root}", "dataset.scene=chess",
            "dataset.image_size=32", "dataset.pixel_stats=imagenet", "epochs=2",
            "batch_size=2", f"output={out}", "val_every=1", "progress=false", "log_every=1",
            "model.kwargs.dropout=0.0", "tuples.skip=1", "optim.lr=1e-3"]
    return load_config(None, base + kwargs[model] + list(overrides))


#: Overrides whose draws (dropout, graph augmentation) all come from the
#: checkpointed generators, for tests of exact resumption.
RANDOM = ["model.kwargs.dropout=0.3", "augment.keep_ratio=0.7", "augment.keep_ratio_min=0.4",
          "augment.false_ratio=0.3", "augment.false_score=low", "augment.score_drop=0.5", "augment.box_jitter=0.01"]


def assert_same_state(a, b) -> None:
    """Two state dicts hold the same keys and bit-identical tensors."""
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
