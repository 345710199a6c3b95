r"""Objects built from a :class:`~org_pyg.train.config.TrainConfig`: datasets with
their transforms, the model, the criterion, the optimiser and its schedule.

Training and evaluation both go through these functions, so a checkpoint is
evaluated on frames prepared exactly as it was trained on (minus augmentation).
Two settings that change a network's inputs or shape are resolved here for that
reason, from the configuration alone:

* ``dataset.box_units: pixels`` appends :class:`~org_pyg.data.transforms.PixelBoxes`
  to the graph transforms of every split (train, validation, test);
* ``model.org.num_classes: auto`` (with ``class_encoding: embedding``
  or ``onehot``) becomes :func:`count_classes` of the dataset when the model is
  built, a number that does not depend on the split being read, so ``org-pyg eval``
  rebuilds the same encoder the run was trained with (:func:`org_config` returns
  the settings with the number filled in).

Class ids are checked when a graph model's dataset is built
(:func:`check_class_ids`): an id at or above the class vocabulary (an explicit
``model.org.num_classes``, the resolved ``auto``, or a synthetic build's class names
with the scalar encoding) is an error naming the detection file and the frame, and
``auto`` counted from ids refuses an id of :data:`AUTO_MAX_CLASSES` or more.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import torch
from torch.utils.data import Dataset
from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.transforms import Compose

from ..data.datasets import DATASETS, collate
from ..data.sequences import TupleDataset, collate_tuples
from ..data.stats import PoseStats, compute_pose_stats
from ..pose.losses import MapNetCriterion, PoseNetCriterion
from ..pose.models import ModelKind, model_kind
from .config import ConfigError, DatasetConfig, TrainConfig

__all__ = [
    "FrameSubset", "build_dataset", "graph_transform", "build_train_dataset", "build_model_from_config",
    "build_criterion", "build_optimizer", "StepSchedule", "resolve_pose_stats", "count_classes",
    "model_kwargs", "org_config", "check_class_ids", "class_vocabulary", "AUTO_MAX_CLASSES",
]


def _kind(cfg: TrainConfig) -> ModelKind:
    """What the configuration's model takes (its class attributes)."""
    try:
        return model_kind(cfg.model.name)
    except ValueError as e:
        raise ConfigError(f"model.name: {e}") from e


# --------------------------------------------------------------------------- datasets
class FrameSubset(Dataset):
    """Every ``every``-th frame of a :class:`~org_pyg.data.datasets.RelocDataset`,
    keeping the attributes training and evaluation read (``sequences``, ``poses``,
    ``pose_stats``, ``image_paths``, ``targets``)."""

    def __init__(self, dataset, indices: Sequence[int]):
        self.dataset = dataset
        self.indices = [int(i) for i in indices]
        self.sequences = [dataset.sequences[i] for i in self.indices]
        self.poses = dataset.poses[self.indices]
        self.image_paths = [dataset.image_paths[i] for i in self.indices]
        self.targets = dataset.targets[self.indices]
        self.pose_stats = dataset.pose_stats
        self.pixel_stats = dataset.pixel_stats
        depth = getattr(dataset, "depth_paths", None)
        self.depth_paths = None if depth is None else [depth[i] for i in self.indices]

    def intrinsics(self, index: int):
        """The wrapped dataset's ``intrinsics`` of frame ``index`` of the subset."""
        return self.dataset.intrinsics(self.indices[index])

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int):
        return self.dataset[self.indices[index]]

    def __repr__(self) -> str:
        return f"FrameSubset({len(self)} of {self.dataset!r})"


def _dataset_class(name: str):
    return DATASETS[name]


def ensure_synthetic(cfg: DatasetConfig, progress: bool = False) -> Tuple[Path, str]:
    """Renders the synthetic scene of preset ``cfg.scene`` into ``cfg.root`` (``""``:
    the cache folder) unless a finished build is there, and returns ``(root, scene)``
    for :class:`~org_pyg.data.datasets.SevenScenes`. ``cfg.kwargs`` holds ``seed``
    and any :class:`~org_pyg.data.datasets.synthetic.SyntheticConfig` field."""
    from org_pyg.data.datasets import synthetic

    kwargs = {k: v for k, v in cfg.kwargs.items() if k not in SYNTHETIC_DATASET_KWARGS}
    seed = int(kwargs.pop("seed", 0))
    try:
        root = synthetic.build_synthetic(cfg.scene, seed, root=cfg.root or None,
                                         progress=progress, **kwargs)
    except ValueError as e:
        raise ConfigError(f"dataset (synthetic): {e}") from e
    return Path(root), synthetic.SCENE


_POSE_STATS_CACHE: Dict[tuple, PoseStats] = {}


def resolve_pose_stats(cfg: DatasetConfig):
    """The ``pose_stats`` argument of the dataset: ``"computed"`` becomes the
    :class:`PoseStats` of the training split's poses."""
    spec = cfg.pose_stats
    if spec == "none":
        return None
    if spec != "computed":
        return spec
    root, scene = _root_scene(cfg)
    key = (str(root), scene, cfg.train_split, repr(sorted(cfg.kwargs.items())))
    if key not in _POSE_STATS_CACHE:
        cls = _dataset_class(cfg.name)
        ds = cls(root, scene, cfg.train_split, image_size=cfg.image_size, detections="none",
                 pose_stats=None, pixel_stats=None,
                 **_dataset_kwargs(cfg, cfg.train_split))
        if len(ds) == 0:
            raise ValueError(f"{cls.name} {scene}: the training split has no frames to "
                             f"compute pose_stats from")
        _POSE_STATS_CACHE[key] = compute_pose_stats(ds.poses)
    return _POSE_STATS_CACHE[key]


#: ``dataset.kwargs`` of the synthetic scene passed to the dataset (the others
#: describe the build).
SYNTHETIC_DATASET_KWARGS = ("detections_root",)
#: Split names a per-split dataset argument may be keyed by.
SPLIT_NAMES = ("train", "val", "test")


def _dataset_kwargs(cfg: DatasetConfig, split: str) -> dict:
    """The dataset class's extra arguments for ``split``. A value that is a mapping
    keyed only by split names (e.g. RobotCar ``traversal: {train: [...], test:
    FULL1}``) gives each split its own value; a split it does not name gets the
    dataset's default."""
    if cfg.name == "synthetic":
        return {k: v for k, v in cfg.kwargs.items() if k in SYNTHETIC_DATASET_KWARGS}
    out = {}
    for key, value in cfg.kwargs.items():
        if isinstance(value, dict) and value and set(value) <= set(SPLIT_NAMES):
            if split in value:
                out[key] = value[split]
        else:
            out[key] = value
    return out


def _root_scene(cfg: DatasetConfig) -> Tuple[Path, str]:
    if cfg.name == "synthetic":
        return ensure_synthetic(cfg)
    return Path(cfg.root), cfg.scene


def graph_transform(cfg: TrainConfig, train: bool) -> Optional[Callable]:
    """The graph transforms of a split: class filter, ``max_objects``, training
    augmentation (low scores dropped, kept ratio, false detections, box jitter; or
    the test-time keep ratio) and, last, :class:`PixelBoxes` for
    ``dataset.box_units: pixels`` (the others work in normalised units)."""
    from org_pyg.data.transforms import (BoxJitter, DropLowScores, FalseDetections,
                                         FilterClasses, KeepRatio, MaxObjects, PixelBoxes)

    d, a = cfg.dataset, cfg.augment
    steps: List[Callable] = []
    if d.keep_classes is not None or d.drop_classes:
        steps.append(FilterClasses(keep=d.keep_classes, drop=d.drop_classes or None))
    if d.max_objects is not None:
        steps.append(MaxObjects(d.max_objects))
    if train:
        if a.score_drop > 0:
            steps.append(DropLowScores(a.score_drop))  # global torch RNG: checkpointed
        if a.keep_ratio < 1.0 or (a.keep_ratio_min is not None and a.keep_ratio_min < 1.0):
            # global torch RNG: checkpointed
            steps.append(KeepRatio(a.keep_ratio, low=a.keep_ratio_min))
        if a.false_ratio > 0:
            steps.append(FalseDetections(a.false_ratio, score=a.false_score))
        if a.box_jitter > 0:
            steps.append(BoxJitter(a.box_jitter))
    elif cfg.eval.keep_ratio < 1.0:
        steps.append(KeepRatio(cfg.eval.keep_ratio, seed=cfg.eval.keep_ratio_seed))
    if d.box_units == "pixels":
        steps.append(PixelBoxes())
    elif d.box_units != "normalized":
        raise ConfigError(f"dataset.box_units: expected normalized or pixels, got "
                          f"{d.box_units!r}")
    if not steps:
        return None
    return steps[0] if len(steps) == 1 else Compose(steps)


def _image_transform(cfg: TrainConfig, train: bool) -> Optional[Callable]:
    """The training images' photometric augmentation (none for other splits)."""
    from org_pyg.data.image_transforms import PhotometricAugment

    a = cfg.augment
    if not train:
        return None
    augment = PhotometricAugment(a.color_jitter, a.hue, a.blur, a.noise,
                                 a.color_cast)
    return None if augment.is_identity else augment


def build_dataset(cfg: TrainConfig, split: str, train: bool = False, *,
                  pose_stats=None, pixel_stats=None):
    """The frame dataset of ``split`` (:class:`~org_pyg.data.records.Frame` items), with the
    graph transforms of the configuration, augmentation when ``train``, and every
    ``train_every`` / ``test_every``-th frame.

    ``pose_stats`` / ``pixel_stats`` (a :class:`~org_pyg.data.PoseStats` /
    :class:`~org_pyg.data.PixelStats`) replace the configuration's: a checkpoint's
    normalisation, for evaluation."""
    d = cfg.dataset
    cls = _dataset_class(d.name)
    root, scene = _root_scene(d)
    pixel = None if d.pixel_stats == "none" else d.pixel_stats
    if pixel_stats is not None:
        pixel = pixel_stats
    detections = "none" if not _kind(cfg).takes_graphs and d.detections == "optional" \
        else d.detections
    with warnings.catch_warnings():
        if pixel == "auto":
            warnings.filterwarnings("once", category=UserWarning, message=".*pixel stats.*")
        ds = cls(root, scene, split, image_size=d.image_size, detections=detections,
                 transform=graph_transform(cfg, train),
                 image_transform=_image_transform(cfg, train),
                 pose_stats=pose_stats if pose_stats is not None else resolve_pose_stats(d),
                 pixel_stats=pixel,
                 load_images=_kind(cfg).takes_images, in_memory=train and d.in_memory,
                 **_dataset_kwargs(d, split))
    if _kind(cfg).takes_graphs:
        check_class_ids(cfg, split)
    every = d.train_every if train else d.test_every
    if every > 1:
        ds = FrameSubset(ds, range(0, len(ds), every))
    return ds


def build_train_dataset(cfg: TrainConfig):
    """The training dataset: frames, or :class:`~org_pyg.data.TupleDataset` tuples
    for MapNet / ORGMapNet."""
    ds = build_dataset(cfg, cfg.dataset.train_split, train=True)
    if _kind(cfg).takes_tuples:
        t = cfg.tuples
        ds = TupleDataset(ds, steps=t.steps, skip=t.skip, variable_skip=t.variable_skip,
                          seed=cfg.seed)
    return ds


def collate_fn(cfg: TrainConfig, train: bool = True):
    """``collate_tuples`` for tuple models in training, ``collate`` otherwise."""
    return collate_tuples if train and _kind(cfg).takes_tuples else collate


# --------------------------------------------------------------------------- classes
_CLASS_COUNT_CACHE: Dict[tuple, Tuple[int, str]] = {}


def count_classes(cfg: TrainConfig) -> Tuple[int, str]:
    """The number of detection classes of the configured dataset, for
    ``model.org.num_classes: auto``, and where it came from.

    * synthetic: the class vocabulary of the build (``class_names`` of
      ``synthetic.json``), the same for every split and seed;
    * RIO10 with ``detections: instances``: the instance-label vocabulary
      (:attr:`~org_pyg.data.datasets.RIO10.class_names`);
    * otherwise: one more than the largest class id in the detection files of the
      train, validation and test splits together (at least 1), so every split of
      the dataset gives the same count. Frames without a detection file count for
      nothing. An id of :data:`AUTO_MAX_CLASSES` or more (or of the number of
      distinct class names in the files, when larger) is refused.

    Raises:
        ConfigError: naming the file and frame of a refused id.

    Returns:
        ``(num_classes, source)``, ``source`` a short description for logs and
        error messages. Counts are cached per dataset for the process.
    """
    d = cfg.dataset
    splits = tuple(dict.fromkeys([d.train_split, d.val_split, d.test_split]))
    root, scene = _root_scene(d)
    key = (d.name, str(root), scene, splits, d.detections, repr(sorted(d.kwargs.items())))
    if key in _CLASS_COUNT_CACHE:
        return _CLASS_COUNT_CACHE[key]
    if d.name == "synthetic":
        from org_pyg.data.datasets.synthetic import read_metadata

        result = (len(read_metadata(root)["class_names"]),
                  f"the class names of {root / scene / 'synthetic.json'}")
    elif d.detections == "instances":
        ds = _dataset_class(d.name)(root, scene, splits[0], image_size=None,
                                    detections=d.detections, pose_stats=None,
                                    pixel_stats=None, **_dataset_kwargs(d, splits[0]))
        result = (len(ds.class_names), f"the RIO10 instance labels of {scene}")
    else:
        scans = [_scan_class_ids(cfg, split) for split in splits]
        top, where = max(((s.top, s.where) for s in scans), key=lambda t: t[0])
        names = frozenset().union(*(s.names for s in scans))
        limit = max(AUTO_MAX_CLASSES, len(names))
        if top >= limit:
            raise ConfigError(
                f"model.org.num_classes: 'auto' would size the class table from class id "
                f"{top} in {where}, but it takes ids below {limit} only (AUTO_MAX_CLASSES = "
                f"{AUTO_MAX_CLASSES}, or the number of distinct class names in the detection "
                f"files if larger): fix the file, or give model.org.num_classes (> {top}) "
                f"if the vocabulary is that large")
        result = (max(top + 1, 1), f"the largest class id in the detection files of "
                                   f"{d.name} {scene} ({', '.join(splits)}) plus one")
    _CLASS_COUNT_CACHE[key] = result
    return result


#: ``model.org.num_classes: auto`` counted from the class ids of the detection files
#: takes ids below this (or below the number of distinct class names in the files,
#: when more): a larger id is reported with its file and frame instead of sizing the
#: class table (one file with id 9999 would otherwise give 10000 rows). A vocabulary
#: that large is given as a number.
AUTO_MAX_CLASSES = 2048


class _IdScan(NamedTuple):
    """The class ids of one split's detection files: the largest (``-1``: none) and
    the file and frame holding it, the same over the detections the configured
    class filter keeps, and the distinct class names."""

    top: int
    where: str
    top_kept: int
    where_kept: str
    names: frozenset


_ID_SCAN_CACHE: Dict[tuple, _IdScan] = {}


def _scan_class_ids(cfg: TrainConfig, split: str) -> _IdScan:
    """Reads every detection file of ``split`` once per process (frames without one
    count for nothing)."""
    import numpy as np

    d = cfg.dataset
    root, scene = _root_scene(d)
    keep = None if d.keep_classes is None else set(d.keep_classes)
    drop = set(d.drop_classes or ())
    key = (d.name, str(root), scene, split, d.detections, repr(sorted(d.kwargs.items())),
           None if keep is None else tuple(sorted(keep)), tuple(sorted(drop)))
    if key in _ID_SCAN_CACHE:
        return _ID_SCAN_CACHE[key]
    ds = _dataset_class(d.name)(root, scene, split, image_size=None, detections=d.detections,
                                pose_stats=None, pixel_stats=None,
                                **_dataset_kwargs(d, split))
    top = top_kept = -1
    at = at_kept = None
    names = set()
    for i in range(len(ds) if d.detections != "none" else 0):
        if not Path(ds.detection_paths[i]).is_file():
            continue
        det = ds.detections_of(i, (1, 1))
        if not len(det.class_ids):
            continue
        names.update(det.class_names)
        ids = det.class_ids
        if int(ids.max()) > top:
            top, at = int(ids.max()), i
        kept = np.array([(keep is None or n in keep) and n not in drop
                         for n in det.class_names], dtype=bool)
        if kept.any() and int(ids[kept].max()) > top_kept:
            top_kept, at_kept = int(ids[kept].max()), i

    def where(i):
        if i is None:
            return ""
        return (f"{ds.detection_paths[i]} (frame {i} of {d.name} {scene} {split}, image "
                f"{ds.image_paths[i]})")

    scan = _IdScan(top, where(at), top_kept, where(at_kept), frozenset(names))
    _ID_SCAN_CACHE[key] = scan
    return scan


def class_vocabulary(cfg: TrainConfig) -> Optional[Tuple[int, str]]:
    """The number of classes the class ids of the configured dataset must stay
    below, and where it comes from, or ``None`` when nothing bounds them:

    * ``model.org.num_classes`` when it is a number, or ``auto`` resolved by
      :func:`count_classes` (whatever the ``class_encoding``);
    * else, with ``class_encoding: scalar``, the class names of a synthetic build;
    * ``None`` for other datasets with the scalar encoding and no ``num_classes``,
      and for ``detections: none``.
    """
    from .config import AUTO

    d, n = cfg.dataset, cfg.model.org.num_classes
    if d.detections == "none":
        return None
    if n == AUTO:
        count, source = count_classes(cfg)
        return count, f"model.org.num_classes: auto, {source}"
    if n is not None:
        return int(n), f"model.org.num_classes: {n}"
    if d.name == "synthetic":
        return count_classes(cfg)
    return None


def check_class_ids(cfg: TrainConfig, split: str) -> None:
    """Refuses class ids at or above :func:`class_vocabulary` in the detection files
    of ``split`` (the detections the configured class filter drops excepted): an
    embedding or one-hot table would be indexed past its end, and a scalar id would
    lie outside the range the model knows. With RIO10's ``detections: instances`` the
    ids index the instance-label vocabulary, so its size is compared instead.

    Raises:
        ConfigError: naming the file, the frame and the id.
    """
    vocab = class_vocabulary(cfg)
    if vocab is None:
        return
    n, source = vocab
    d = cfg.dataset
    if d.detections == "instances":
        labels, _ = count_classes(cfg)
        if labels > n:
            raise ConfigError(f"model.org.num_classes: {n}, but the RIO10 instance labels "
                              f"of {d.scene} name {labels} classes (ids up to {labels - 1}); "
                              f"give at least {labels}, or 'auto'")
        return
    scan = _scan_class_ids(cfg, split)
    if scan.top_kept >= n:
        key = "model.org.num_classes" if source.startswith("model.org") else "dataset"
        raise ConfigError(f"{key}: class id {scan.top_kept} in {scan.where_kept} is outside "
                          f"[0, {n}), the class ids of the model ({source}); fix the file, "
                          f"drop its class (dataset.drop_classes), or set "
                          f"model.org.num_classes above {scan.top_kept}")


def org_config(cfg: TrainConfig):
    """``cfg.model.org`` (an :class:`~org_pyg.nn.ORGConfig`, copied) with
    ``num_classes: auto`` replaced by :func:`count_classes` (the configuration
    itself is left unchanged)."""
    import dataclasses

    from .config import AUTO

    org = dataclasses.replace(cfg.model.org)
    if org.num_classes == AUTO:
        org.num_classes = count_classes(cfg)[0]
    return org


def _takes_org(factory) -> bool:
    """Whether a model factory takes ``org=`` (by name, or through ``**kwargs`` as
    ORGMapNet passes them to ORGPoseNet)."""
    import inspect

    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return False
    return any(p.name == "org" or p.kind is p.VAR_KEYWORD for p in params)


def model_kwargs(cfg: TrainConfig) -> dict:
    """The keyword arguments the model is built with: ``cfg.model.kwargs`` and, for
    a graph model that takes it, ``org=`` :func:`org_config` (``auto`` resolved)."""
    from org_pyg.pose.models import MODELS

    kwargs = dict(cfg.model.kwargs)
    factory = MODELS.get(cfg.model.name.lower())
    if _kind(cfg).takes_graphs and factory is not None and _takes_org(factory):
        kwargs["org"] = org_config(cfg)
    elif not cfg.model.org.is_default():
        raise ConfigError(f"model.org: model {cfg.model.name!r} takes no 'org' argument, "
                          f"so its ORG settings cannot be applied; remove model.org")
    return kwargs


# --------------------------------------------------------------------------- model / loss
def build_model_from_config(cfg: TrainConfig) -> torch.nn.Module:
    """``build_model(cfg.model.name, **kwargs)`` with the kwargs of
    :func:`model_kwargs`; errors name the config key."""
    from org_pyg.pose.models import build_model

    kwargs = model_kwargs(cfg)
    try:
        return build_model(cfg.model.name, **kwargs)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"model.{e}" if str(e).startswith("org.") else
                          f"model.kwargs: {e}") from e


def build_criterion(cfg: TrainConfig) -> torch.nn.Module:
    """:class:`~org_pyg.pose.MapNetCriterion` for tuple models,
    :class:`~org_pyg.pose.PoseNetCriterion` otherwise."""
    l = cfg.loss
    if _kind(cfg).takes_tuples:
        return MapNetCriterion(beta=l.beta, gamma=l.gamma, rel_beta=l.rel_beta,
                               rel_gamma=l.rel_gamma, learn_beta=l.learn_beta,
                               learn_gamma=l.learn_gamma, learn_rel_beta=l.learn_rel_beta,
                               learn_rel_gamma=l.learn_rel_gamma,
                               rotation_weight=l.rotation_weight, relative=l.relative,
                               pairs=l.pairs)
    return PoseNetCriterion(beta=l.beta, gamma=l.gamma, learn_beta=l.learn_beta,
                            learn_gamma=l.learn_gamma, rotation_weight=l.rotation_weight)


# --------------------------------------------------------------------------- optimiser
class StepSchedule:
    r"""Per-group step decay: the learning rate of each group named in
    ``decay_groups`` is ``base_lr · gamma^m`` with ``m`` the number of milestones
    at or below the current epoch; the other groups keep ``base_lr``. The paper's
    schedule is ``milestones=[300], gamma=0.1, decay_groups=["head", "loss"]``.

    Call :meth:`set_epoch` at the start of every epoch (epochs count from 0).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, milestones: Sequence[int],
                 gamma: float, decay_groups: Sequence[str]):
        self.optimizer = optimizer
        self.milestones = sorted(int(m) for m in milestones)
        self.gamma = float(gamma)
        self.decay_groups = list(decay_groups)
        self.base_lrs = [g["lr"] for g in optimizer.param_groups]
        self.epoch = 0

    def factor(self, epoch: int) -> float:
        return self.gamma ** sum(1 for m in self.milestones if epoch >= m)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        f = self.factor(self.epoch)
        for g, base in zip(self.optimizer.param_groups, self.base_lrs):
            g["lr"] = base * f if g.get("name") in self.decay_groups else base

    def state_dict(self) -> dict:
        return {"milestones": self.milestones, "gamma": self.gamma,
                "decay_groups": self.decay_groups, "base_lrs": self.base_lrs,
                "epoch": self.epoch}

    def load_state_dict(self, state: dict) -> None:
        self.milestones = list(state["milestones"])
        self.gamma = float(state["gamma"])
        self.decay_groups = list(state["decay_groups"])
        self.base_lrs = list(state["base_lrs"])
        self.set_epoch(state["epoch"])


def build_optimizer(cfg: TrainConfig, model: torch.nn.Module,
                    criterion: torch.nn.Module) -> Tuple[torch.optim.Optimizer, StepSchedule]:
    """Adam over :func:`~org_pyg.pose.losses.param_groups` and its schedule."""
    from org_pyg.pose.losses import param_groups

    o = cfg.optim
    groups = param_groups(model, criterion, backbone_lr=o.backbone_lr, lr=o.lr,
                          weight_decay=o.weight_decay)
    devices = {p.device.type for g in groups for p in g["params"]}
    fused = o.fused and devices <= {"cpu", "cuda"}
    opt = torch.optim.Adam(groups, lr=o.lr, betas=tuple(o.betas), eps=o.eps,
                           **({"fused": True} if fused else {"foreach": False}))
    return opt, StepSchedule(opt, o.milestones, o.lr_gamma, o.decay_groups)
