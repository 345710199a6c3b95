r"""Training configuration: YAML files mapped onto dataclasses.

A configuration is a :class:`TrainConfig` tree. Every field has a default (the
paper's settings where the paper gives one, see ``reference.md`` §2) and a comment,
kept in the field's ``metadata["help"]``; :func:`dump_config` writes them back out
as YAML comments. Loading is strict: a key the dataclass does not have is an error
that names the key, its section and the file, and every value is checked against
the field's type.

Command-line overrides use dotted paths, ``--set optim.lr=1e-4`` or
``--set model.kwargs.backbone=resnet18`` or ``--set model.org.k=3``. The value is
typed from the field:
``int``, ``float``, ``bool`` (``true/false/yes/no/1/0``), ``str`` (taken
verbatim), ``Optional[...]`` (``null`` / ``none`` for ``None``), lists (YAML flow
syntax, ``[300, 400]``) and free-form dicts (the value parsed as YAML). A section
may be set whole from a YAML mapping, ``--set model.org={k: 3}`` (the fields not
given take their defaults; ``{}`` resets the section).

The graph models' ORG settings are the ``model.org`` block, an
:class:`~org_pyg.nn.ORGConfig`; the former spellings under ``model.kwargs``
(``k``, ``org_layers``, ``org_kwargs.*`` ...) are refused with the name of the new key
(:data:`MOVED_MODEL_KEYS`).

Example:
    >>> cfg = load_config("7scenes/orgposenet", ["epochs=10"])
    >>> cfg.epochs, cfg.model.name
    (10, 'orgposenet')
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import typing
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Type, Union

import yaml

from .. import _catalogue
from .._configs import find_config
from .._org_config import AUTO_CLASSES, ORGConfig
from ..data.datasets import NAMES, dataset_names
from .._errors import DataFileError, InputError
from ..data._files import one_line, read_text

__all__ = [
    "ConfigError", "ModelConfig", "DatasetConfig", "TupleConfig", "OptimConfig",
    "LossConfig", "AugmentConfig", "EvalConfig", "TrainConfig", "load_config",
    "config_from_dict", "config_to_dict", "apply_overrides", "dump_config",
    "DATASET_NAMES", "BOX_UNITS", "AMP_MODES", "AUTO", "MOVED_MODEL_KEYS",
    "DETECTION_MODES", "EXTRA_DETECTION_MODES", "detection_modes", "parse_yaml",
    "read_yaml", "YAML_MAX_VALUES",
]

#: Dataset names a configuration may use.
DATASET_NAMES = NAMES
#: Values of ``dataset.box_units``.
BOX_UNITS = ("normalized", "pixels")
#: ``model.org.num_classes`` counted from the dataset (see
#: :func:`org_pyg.train.builders.count_classes`).
AUTO = AUTO_CLASSES
#: The former ORG keys under ``model.kwargs`` and the ``model.org`` keys that replaced
#: them (``model.kwargs.org_kwargs.<field>`` became ``model.org.<field>``).
MOVED_MODEL_KEYS: Dict[str, str] = {
    "org_layers": "layers", "org_channels": "channels", "in_channels": "in_channels",
    "fuse_channels": "fuse_channels", "graph_channels": "out_channels", "k": "k",
    "aggr": "aggr", "dynamic": "dynamic",
}
#: Values of ``amp`` (mixed precision; ``auto``: see :func:`org_pyg._amp.resolve_amp`).
AMP_MODES = ("off", "auto", "bf16", "fp16")
#: Values of ``dataset.detections`` every dataset accepts
#: (:data:`org_pyg.data.datasets.common.DETECTION_MODES`), and those only some accept
#: (their classes' ``extra_detection_modes``); kept here so a configuration is checked
#: without importing the dataset classes (a test compares the two).
DETECTION_MODES = ("optional", "required", "none")
EXTRA_DETECTION_MODES: Dict[str, Tuple[str, ...]] = {"rio10": ("instances",)}


def detection_modes(dataset: str) -> Tuple[str, ...]:
    """The values of ``dataset.detections`` dataset ``dataset`` accepts."""
    return DETECTION_MODES + EXTRA_DETECTION_MODES.get(dataset, ())


def _on_cuda(device: str) -> bool:
    """Whether ``device`` (a config value) resolves to a CUDA device."""
    if device.startswith("cuda"):
        return True
    if device == "auto":
        import torch

        return torch.cuda.is_available()
    return False


class ConfigError(InputError, ValueError):
    """A configuration file or override is malformed; the message names the file,
    the key and what was expected."""


# --------------------------------------------------------------------------- YAML
#: The most values a YAML document may hold, an alias counted again at each use
#: (aliases of aliases would otherwise expand to billions when the config is copied).
YAML_MAX_VALUES = 100_000


def parse_yaml(text: str, where: str, error: Type[InputError] = ConfigError) -> Any:
    """``text`` as YAML, read with ``yaml.safe_load``: tags that would build Python
    objects (``!!python/object/apply:...``) are refused and nothing is run.

    Raises:
        ``error``: naming ``where``, for text that is not YAML (the parser's message
        on one line), a value the constructor refuses (a date such as 2001-13-45,
        an int of more than 4300 digits), nesting too deep, or an alias that refers
        to itself or expands to more than :data:`YAML_MAX_VALUES` values.
    """
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        note = ("; Python tags are refused, nothing was run"
                if "tag:yaml.org,2002:python/" in str(e) else "")
        raise error(f"{where}: not valid YAML ({one_line(e)}{note})") from None
    except ValueError as e:  # a value the constructor refuses: 2001-13-45, 5000 digits
        raise error(f"{where}: not valid YAML ({one_line(e)})") from None
    except RecursionError:
        raise error(f"{where}: not valid YAML (nested too deeply)") from None
    _count_values(data, where, error, {}, set())
    return data


def _count_values(node, where: str, error, counted: Dict[int, int], open_: set) -> int:
    """How many values ``node`` expands to (``counted`` memoises shared ones)."""
    if not isinstance(node, (list, dict)):
        return 1
    key = id(node)
    if key in counted:
        return counted[key]
    if key in open_:
        raise error(f"{where}: a YAML alias refers to itself (a recursive structure, "
                    f"which a configuration cannot hold)")
    open_.add(key)
    items = node.values() if isinstance(node, dict) else node
    n = 1 + sum(_count_values(v, where, error, counted, open_) for v in items)
    open_.discard(key)
    if n > YAML_MAX_VALUES:
        raise error(f"{where}: the YAML expands to more than {YAML_MAX_VALUES} values "
                    f"(aliases of aliases?)")
    counted[key] = n
    return n


def read_yaml(path: Union[str, os.PathLike], error: Type[InputError] = ConfigError) -> Any:
    """The YAML document of the file at ``path`` (see :func:`parse_yaml`).

    Raises:
        ``error``: naming the file, for text that is not UTF-8 or not YAML.
    """
    try:
        text = read_text(path, "a YAML file")
    except DataFileError as e:
        raise error(str(e)) from None
    return parse_yaml(text, str(path), error)


def _f(default: Any, help: str):
    """A dataclass field with a default (copied when mutable) and its comment."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"help": help})
    return field(default=default, metadata={"help": help})


# --------------------------------------------------------------------------- sections
@dataclass
class ModelConfig:
    """The network, built with :func:`org_pyg.pose.models.build_model`."""

    name: str = _f("orgposenet", "posenet | mapnet | orgposenet | orgmapnet | orgonly")
    kwargs: Dict[str, Any] = _f({}, "constructor arguments of the model (mapnet / orgmapnet: "
                                    "those of the per-frame network), e.g. backbone: resnet34, "
                                    "backbone_weights: path/to/resnet34.pth, dropout: 0.5; "
                                    "the ORG settings go in model.org")
    org: ORGConfig = field(default_factory=ORGConfig,
                           metadata={"help": "graph models (orgposenet, orgmapnet, orgonly): "
                                             "the object relation graph (ORGConfig); the "
                                             "image-only models take none"})
    graph_weights: Optional[str] = _f(None, "graph models: a run folder or checkpoint of a "
                                            "trained ORGOnly / ORGPoseNet this model starts "
                                            "from (graph branch, and the pose head where it "
                                            "fits) when training starts (not on --resume, not "
                                            "in eval); null = random init")
    image_weights: Optional[str] = _f(None, "image models: a run folder or checkpoint of a "
                                            "trained image model (PoseNet, MapNet, "
                                            "ORGPoseNet ...) whose ResNet trunk this model's "
                                            "trunk starts from when training starts (not on "
                                            "--resume, not in eval); null = "
                                            "model.kwargs.backbone_weights or random init")
    freeze_trunk: Union[bool, str] = _f(False, "image models: true = the ResNet trunk "
                                               "keeps the weights it starts with "
                                               "(model.image_weights, backbone_weights) "
                                               "and runs on its BatchNorm running "
                                               "statistics, only the rest of the model "
                                               "trains; a stage (stem | layer1 | layer2 | "
                                               "layer3) = frozen from the stem up to and "
                                               "including it, the later stages train")


@dataclass
class DatasetConfig:
    """Where the frames come from and how they are read."""

    name: str = _f("7scenes", "7scenes | rio10 | robotcar | synthetic")
    root: str = _f("data/7scenes", "dataset root folder (synthetic: the folder the scene "
                                   "is rendered into; '' = the cache)")
    scene: str = _f("chess", "scene / route (7-Scenes: chess ...; RIO10: seq01 ...; "
                             "RobotCar: full; synthetic: the preset tiny | small | full)")
    train_split: str = _f("train", "split trained on")
    val_split: str = _f("test", "split validated on during training (RIO10: val)")
    test_split: str = _f("test", "split `org-pyg eval` uses unless --split is given")
    image_size: int = _f(256, "short side of the network input in pixels (paper: 256)")
    detections: str = _f("optional", "optional (empty graph when a file is missing) | "
                                     "required | none (image-only) | instances (RIO10 masks)")
    drop_classes: List[str] = _f([], "detection classes removed before the graph is built "
                                     "(e.g. dynamic objects: [person, car])")
    keep_classes: Optional[List[str]] = _f(None, "if set, only these detection classes are kept")
    max_objects: Optional[int] = _f(None, "keep at most this many detections per frame "
                                          "(largest boxes first); null = all")
    box_units: str = _f("normalized", "units of the boxes fed to the graph models: normalized "
                                      "(cx, cy, w, h divided by the image width / height) | "
                                      "pixels (cx, cy, w, h times the detection image's width "
                                      "/ height, clipped to it as the detections are; the "
                                      "authors' code instead feeds [cy, cx, h, w] in pixels "
                                      "of a frame stretched to 341 px wide (RIO10: 455 px "
                                      "tall), unclipped); applied to every split")
    pose_stats: str = _f("auto", "auto (pose_stats.txt beside the scene, else the dataset's "
                                 "default) | computed (mean / std of the training split) | "
                                 "none (mean 0, std 1) | a path")
    pixel_stats: str = _f("auto", "auto (stats.txt beside the scene, else ImageNet's) | "
                                  "imagenet | none | a path")
    in_memory: bool = _f(False, "keep the training frames' decoded images and graphs in "
                                "memory after their first read (augmentation still runs "
                                "every epoch): for a small training split, as the demo's; "
                                "does not change results")
    train_every: int = _f(1, "use every n-th training frame")
    test_every: int = _f(1, "use every n-th validation / test frame")
    kwargs: Dict[str, Any] = _f({}, "further dataset arguments (RobotCar: traversal, images; "
                                    "RIO10: intrinsics; synthetic: seed and "
                                    "SyntheticConfig fields); a value may be given per "
                                    "split, e.g. traversal: {train: [...], test: FULL1}")


@dataclass
class TupleConfig:
    """MapNet tuples (used by mapnet / orgmapnet only)."""

    steps: int = _f(3, "frames per tuple s (paper: 3)")
    skip: int = _f(10, "gap k_f between consecutive frames of a tuple (paper: 10)")
    variable_skip: bool = _f(False, "draw each gap uniformly from [1, skip]")


@dataclass
class OptimConfig:
    """Adam with the paper's parameter groups and a step schedule."""

    lr: float = _f(1e-3, "learning rate of everything but the backbone (paper: 1e-3)")
    backbone_lr: float = _f(1e-4, "learning rate of the image backbone (paper: 1e-4)")
    weight_decay: float = _f(5e-4, "Adam weight decay of the model (paper: 5e-4); the loss "
                                   "weights beta, gamma get none")
    betas: List[float] = _f([0.9, 0.999], "Adam betas")
    eps: float = _f(1e-8, "Adam epsilon")
    milestones: List[int] = _f([300], "epochs at which the decayed groups' lr is multiplied by "
                                      "lr_gamma (paper: 300 of 600)")
    lr_gamma: float = _f(0.1, "factor applied at each milestone (paper: 0.1)")
    decay_groups: List[str] = _f(["head", "loss"], "parameter groups the schedule applies to "
                                                   "(backbone | head | loss); the paper keeps "
                                                   "the backbone's lr constant")
    grad_clip: Optional[float] = _f(None, "clip the gradient norm to this value; null = off")
    average_from: Optional[int] = _f(None, "average the weights (uniformly, BatchNorm statistics "
                                           "included) at the end of every epoch after this "
                                           "many, and validate, save and evaluate the "
                                           "average; null = off (the paper)")
    fused: bool = _f(True, "torch's fused Adam kernel on CPU / CUDA (the same update, several "
                           "times faster per step than the per-tensor loop)")


@dataclass
class LossConfig:
    """PoseNet / MapNet criterion arguments (learned weighting, reference.md §2)."""

    beta: float = _f(0.0, "initial translation weight beta (paper: 0)")
    gamma: float = _f(-3.0, "initial rotation weight gamma (paper: -3)")
    learn_beta: bool = _f(True, "beta is learned")
    learn_gamma: bool = _f(True, "gamma is learned")
    rotation_weight: float = _f(1.0, "fixed factor on the rotation term(s)")
    rel_beta: float = _f(0.0, "MapNet: initial weight of the relative translation term")
    rel_gamma: float = _f(-3.0, "MapNet: initial weight of the relative rotation term")
    learn_rel_beta: bool = _f(True, "MapNet: rel_beta is learned")
    learn_rel_gamma: bool = _f(True, "MapNet: rel_gamma is learned")
    relative: str = _f("difference", "MapNet relative term: difference (the authors' code) | "
                                     "geometric (true relative pose)")
    pairs: str = _f("consecutive", "MapNet pairs: consecutive | all")


@dataclass
class AugmentConfig:
    """Training-time augmentation (validation and test frames are never augmented)."""

    color_jitter: float = _f(0.0, "brightness / contrast / saturation jitter strength in "
                                  "[0, 1]; 0 = off")
    hue: float = _f(0.0, "hue jitter in [0, 0.5]; 0 = off")
    color_cast: float = _f(0.0, "colour cast: each channel's gain changed by up to this "
                                "much, in [0, 1); 0 = off")
    blur: float = _f(0.0, "largest Gaussian blur sigma in pixels of the network input, "
                          "applied to half the frames; 0 = off")
    noise: float = _f(0.0, "largest additive sensor-noise std (pixel values in [0, 1]); "
                           "0 = off")
    keep_ratio: float = _f(1.0, "KeepRatio: fraction of the detections kept per frame, "
                                "drawn at random each time (1 = all)")
    keep_ratio_min: Optional[float] = _f(None, "with it, each training frame keeps a fraction "
                                                "of its detections drawn uniformly from "
                                                "[keep_ratio_min, keep_ratio]; null = always "
                                                "keep_ratio")
    box_jitter: float = _f(0.0, "BoxJitter sigma in normalised image units; 0 = off")
    false_ratio: float = _f(0.0, "FalseDetections: false detections added per frame, as a "
                                 "fraction of its detections (boxes moved to a random place "
                                 "or given another class of the frame); 0 = off")
    false_score: str = _f("copy", "the false detections' score: copy (that of the detection "
                                  "copied) or low (uniform between the frame's lowest and "
                                  "median scores, where a detector's false detections score)")
    score_drop: float = _f(0.0, "DropLowScores: each training frame loses its lowest-scoring "
                                "detections, a fraction drawn uniformly from [0, score_drop] "
                                "(what a degraded image loses first); 0 = off")


@dataclass
class EvalConfig:
    """`org-pyg eval` settings."""

    batch_size: int = _f(16, "frames per forward pass")
    keep_ratio: float = _f(1.0, "KeepRatio at test time (the paper's robustness ablation)")
    keep_ratio_seed: int = _f(0, "seed of the test-time KeepRatio draws")
    plot: bool = _f(True, "write the trajectory PNG")
    dcre: bool = _f(True, "report RIO10's DCRE family (DCRE(0.05), DCRE(0.15), Outlier(0.5), "
                          "Score) when the split has depth images; `org-pyg eval --no-dcre` "
                          "turns it off")
    dcre_stride: int = _f(1, "DCRE on every n-th depth pixel in each direction (1 = every "
                             "pixel, the metric as defined); >1 is faster and approximate")
    dcre_intrinsics: Optional[List[float]] = _f(None, "DCRE camera [fx, fy, cx, cy] in pixels of "
                                                      "the depth image; null = the dataset's "
                                                      "(7-Scenes: the depth camera's 585, 585, "
                                                      "320, 240)")


@dataclass
class LogConfig:
    """What a run logs besides ``metrics.jsonl``."""

    tensorboard: bool = _f(False, "also write the metrics as TensorBoard scalars to "
                                  "<output>/tb; needs the tensorboard package (without it "
                                  "true is an error naming this key)")


@dataclass
class TrainConfig:
    """A full training / evaluation run."""

    model: ModelConfig = field(default_factory=ModelConfig, metadata={"help": "the network"})
    dataset: DatasetConfig = field(default_factory=DatasetConfig,
                                   metadata={"help": "the frames"})
    tuples: TupleConfig = field(default_factory=TupleConfig,
                                metadata={"help": "MapNet tuples (mapnet / orgmapnet)"})
    optim: OptimConfig = field(default_factory=OptimConfig,
                               metadata={"help": "optimiser and schedule"})
    loss: LossConfig = field(default_factory=LossConfig, metadata={"help": "the criterion"})
    augment: AugmentConfig = field(default_factory=AugmentConfig,
                                   metadata={"help": "training augmentation"})
    eval: EvalConfig = field(default_factory=EvalConfig, metadata={"help": "evaluation"})
    log: LogConfig = field(default_factory=LogConfig, metadata={"help": "logging"})
    epochs: int = _f(600, "training epochs (paper: 600)")
    batch_size: int = _f(64, "frames (or tuples) per optimiser step, summed over all processes "
                             "(paper: 64 for ORGPoseNet, 20 tuples for ORGMapNet)")
    seed: int = _f(0, "seed of initialisation, shuffling and augmentation")
    output: str = _f("runs/default", "run folder: checkpoints/, metrics.jsonl, config.yaml")
    val_every: int = _f(10, "validate every n epochs (and after the last); 0 = never")
    checkpoint_every: int = _f(1, "write checkpoints/last.pt every n epochs (and after the "
                                  "last)")
    num_workers: int = _f(0, "DataLoader worker processes per training process")
    device: str = _f("auto", "auto (cuda when available, else cpu) | cpu | cuda | cuda:N | mps")
    amp: str = _f("off", "mixed precision of forward and loss (training and evaluation): "
                         "off (float32) | auto (bf16 where the device computes it "
                         "natively: AMX / AVX-512 BF16 CPUs and bf16 GPUs; else fp16 on "
                         "CUDA, float32 on other CPUs) | bf16 (CPU and CUDA) | fp16 (CUDA "
                         "only, with a GradScaler); parameters and BatchNorm statistics "
                         "stay float32")
    drop_last: bool = _f(True, "drop each epoch's incomplete last batch (a batch of one "
                               "breaks BatchNorm)")
    sync_batchnorm: bool = _f(False, "multi-process: convert BatchNorm to SyncBatchNorm "
                                     "(accelerators only; by default each process "
                                     "normalises its own batch)")
    find_unused_parameters: Optional[bool] = _f(None, "multi-process: let DDP tolerate "
                                                      "parameters without a gradient (a batch "
                                                      "with no detections); null = for the "
                                                      "graph models only")
    progress: bool = _f(True, "show a tqdm progress bar per epoch")
    log_every: int = _f(10, "write a train record to metrics.jsonl every n steps (and "
                            "one per epoch)")
    #: The dotted keys the file and the ``--set`` overrides gave (``model.org.k``,
    #: ``optim``, ...): what :func:`is_set` reads. Not a setting: never read from or
    #: written to a file, and left out of :func:`config_to_dict`.
    given: frozenset = field(default=frozenset(), compare=False, repr=False,
                             metadata={"internal": True,
                                       "help": "the keys the file and --set gave"})


# --------------------------------------------------------------------------- typing
def _hints(cls) -> Dict[str, Any]:
    return typing.get_type_hints(cls)


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return f"{_type_name(args[0])} or null" if len(args) == 1 else \
            " or ".join(_type_name(a) for a in args)
    if origin in (list, List, Sequence):
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    if origin in (dict, Dict, Mapping):
        return "a mapping"
    if tp is Any:
        return "any value"
    if dataclasses.is_dataclass(tp):
        return f"a mapping ({tp.__name__})"
    return getattr(tp, "__name__", str(tp))


_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}


def _coerce(value: Any, tp, where: str, from_string: bool = False) -> Any:
    """Checks ``value`` against ``tp`` (converting strings when ``from_string``)."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return parse_yaml(value, where) if from_string else value
    if origin is Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None or (from_string and str(value).strip().lower() in ("null", "none",
                                                                             "~", "")):
            if type(None) in typing.get_args(tp):
                return None
        errors = []
        for a in args:
            try:
                return _coerce(value, a, where, from_string)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin in (list, List, Sequence):
        if from_string and isinstance(value, str):
            value = parse_yaml(value, where)
            from_string = False
        if isinstance(value, tuple):
            value = list(value)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        (item,) = typing.get_args(tp) or (Any,)
        return [_coerce(v, item, f"{where}[{i}]", from_string) for i, v in enumerate(value)]
    if origin in (dict, Dict, Mapping):
        if from_string and isinstance(value, str):
            value = parse_yaml(value, where)
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if from_string or isinstance(value, str):
            s = str(value).strip().lower()
            if s in _TRUE:
                return True
            if s in _FALSE:
                return False
        raise ConfigError(f"{where}: expected a bool (true / false), got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected an int, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected an int, got {value!r}")
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):  # PyYAML reads '1e-3' (no dot) as a string
            try:
                return float(value.strip())
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    raise ConfigError(f"{where}: unsupported field type {tp!r}")  # pragma: no cover


def _setting_names(cls) -> List[str]:
    """The fields of a section that are settings (not bookkeeping such as ``given``)."""
    return [f.name for f in dataclasses.fields(cls) if not f.metadata.get("internal")]


def _build(cls, data: Mapping[str, Any], where: str):
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping of {cls.__name__} fields, got "
                          f"{type(data).__name__} {data!r}")
    hints = _hints(cls)
    names = _setting_names(cls)
    unknown = [f"{where}.{k}" if where else str(k) for k in data if k not in names]
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r}"
                          + (f" (and {unknown[1:]})" if len(unknown) > 1 else "")
                          + f"; {where or 'the top level'} ({cls.__name__}) has {names}")
    kwargs = {}
    for name in names:
        if name not in data:
            continue
        tp = hints[name]
        sub = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, data[name], sub)
        else:
            kwargs[name] = _coerce(data[name], tp, sub)
    return cls(**kwargs)


def config_from_dict(data: Mapping[str, Any], source: str = "") -> TrainConfig:
    """Builds a :class:`TrainConfig` from nested mappings.

    Args:
        data: the parsed YAML.
        source: the file it came from, for error messages.

    Raises:
        ConfigError: naming the source, the dotted key and what was expected.
    """
    try:
        cfg = _build(TrainConfig, data, "")
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}" if source else str(e)) from None
    validate(cfg, source)
    return cfg


def config_to_dict(cfg) -> Dict[str, Any]:
    """The settings as plain nested dicts / lists (YAML- and JSON-ready)."""
    data = dataclasses.asdict(cfg)
    for f in dataclasses.fields(cfg):
        if f.metadata.get("internal"):
            data.pop(f.name)
    return data


def validate(cfg: TrainConfig, source: str = "") -> None:
    """Checks values the types cannot express."""
    pre = f"{source}: " if source else ""
    checks = [
        (_catalogue.is_registered(cfg.model.name), "model.name",
         f"one of {_catalogue.model_names()}", cfg.model.name),
        (cfg.dataset.name in dataset_names(), "dataset.name", f"one of {list(dataset_names())}",
         cfg.dataset.name),
        (cfg.epochs >= 0, "epochs", ">= 0", cfg.epochs),
        (cfg.batch_size >= 1, "batch_size", ">= 1", cfg.batch_size),
        (cfg.eval.batch_size >= 1, "eval.batch_size", ">= 1", cfg.eval.batch_size),
        (cfg.dataset.image_size >= 1, "dataset.image_size", ">= 1", cfg.dataset.image_size),
        (cfg.dataset.train_every >= 1, "dataset.train_every", ">= 1", cfg.dataset.train_every),
        (cfg.dataset.test_every >= 1, "dataset.test_every", ">= 1", cfg.dataset.test_every),
        (cfg.val_every >= 0, "val_every", ">= 0", cfg.val_every),
        (cfg.checkpoint_every >= 1, "checkpoint_every", ">= 1", cfg.checkpoint_every),
        (cfg.num_workers >= 0, "num_workers", ">= 0", cfg.num_workers),
        (cfg.log_every >= 1, "log_every", ">= 1", cfg.log_every),
        (0.0 <= cfg.augment.color_jitter <= 1.0, "augment.color_jitter", "in [0, 1]",
         cfg.augment.color_jitter),
        (0.0 <= cfg.augment.hue <= 0.5, "augment.hue", "in [0, 0.5]", cfg.augment.hue),
        (0.0 <= cfg.augment.color_cast < 1.0, "augment.color_cast", "in [0, 1)",
         cfg.augment.color_cast),
        (0.0 <= cfg.augment.blur < math.inf, "augment.blur", "finite and >= 0", cfg.augment.blur),
        (0.0 <= cfg.augment.noise <= 1.0, "augment.noise", "in [0, 1]", cfg.augment.noise),
        (0.0 <= cfg.augment.keep_ratio <= 1.0, "augment.keep_ratio", "in [0, 1]",
         cfg.augment.keep_ratio),
        (0.0 <= cfg.augment.box_jitter < math.inf, "augment.box_jitter", "finite and >= 0",
         cfg.augment.box_jitter),
        (cfg.augment.keep_ratio_min is None
         or 0.0 <= cfg.augment.keep_ratio_min <= cfg.augment.keep_ratio,
         "augment.keep_ratio_min", "null or in [0, augment.keep_ratio]",
         cfg.augment.keep_ratio_min),
        (0.0 <= cfg.augment.false_ratio < math.inf, "augment.false_ratio", "finite and >= 0",
         cfg.augment.false_ratio),
        (cfg.augment.false_score in ("copy", "low"), "augment.false_score", "copy or low",
         cfg.augment.false_score),
        (0.0 <= cfg.augment.score_drop <= 1.0, "augment.score_drop", "in [0, 1]",
         cfg.augment.score_drop),
        (0.0 <= cfg.eval.keep_ratio <= 1.0, "eval.keep_ratio", "in [0, 1]",
         cfg.eval.keep_ratio),
        (cfg.dataset.box_units in BOX_UNITS, "dataset.box_units", f"one of {list(BOX_UNITS)}",
         cfg.dataset.box_units),
        (cfg.eval.dcre_stride >= 1, "eval.dcre_stride", ">= 1", cfg.eval.dcre_stride),
        (cfg.eval.dcre_intrinsics is None or (len(cfg.eval.dcre_intrinsics) == 4 and all(
            v > 0 for v in cfg.eval.dcre_intrinsics[:2])), "eval.dcre_intrinsics",
         "null or [fx, fy, cx, cy] with fx, fy > 0", cfg.eval.dcre_intrinsics),
        (cfg.tuples.steps >= 2, "tuples.steps", ">= 2", cfg.tuples.steps),
        (cfg.tuples.skip >= 0, "tuples.skip", ">= 0", cfg.tuples.skip),
        (len(cfg.optim.betas) == 2, "optim.betas", "two numbers", cfg.optim.betas),
        (all(g in ("backbone", "head", "loss") for g in cfg.optim.decay_groups),
         "optim.decay_groups", "names among backbone, head, loss", cfg.optim.decay_groups),
        (cfg.loss.relative in ("difference", "geometric"), "loss.relative",
         "difference or geometric", cfg.loss.relative),
        (cfg.loss.pairs in ("consecutive", "all"), "loss.pairs", "consecutive or all",
         cfg.loss.pairs),
        (re.fullmatch(r"auto|cpu|cuda(:\d+)?|mps", str(cfg.device).strip().lower())
         is not None, "device", "auto, cpu, cuda, cuda:N or mps", cfg.device),
        (cfg.amp in AMP_MODES, "amp", f"one of {list(AMP_MODES)}", cfg.amp),
        (cfg.amp != "fp16" or _on_cuda(cfg.device), "amp",
         f"off or bf16 with device {cfg.device!r} (fp16 with its GradScaler runs on CUDA "
         f"only)", cfg.amp),
        (cfg.optim.lr >= 0.0, "optim.lr", ">= 0", cfg.optim.lr),
        (cfg.optim.backbone_lr >= 0.0, "optim.backbone_lr", ">= 0", cfg.optim.backbone_lr),
        (cfg.optim.weight_decay >= 0.0, "optim.weight_decay", ">= 0", cfg.optim.weight_decay),
        (cfg.optim.eps > 0.0, "optim.eps", "> 0", cfg.optim.eps),
        (len(cfg.optim.betas) != 2 or all(0.0 <= b < 1.0 for b in cfg.optim.betas),
         "optim.betas", "two numbers in [0, 1)", cfg.optim.betas),
        (cfg.optim.lr_gamma > 0.0, "optim.lr_gamma", "> 0", cfg.optim.lr_gamma),
        (all(m >= 0 for m in cfg.optim.milestones), "optim.milestones",
         "epochs >= 0", cfg.optim.milestones),
        (cfg.optim.grad_clip is None or cfg.optim.grad_clip > 0.0, "optim.grad_clip",
         "null or > 0", cfg.optim.grad_clip),
        (cfg.optim.average_from is None or 0 <= cfg.optim.average_from < cfg.epochs,
         "optim.average_from", f"null, or an epoch count from 0 to epochs - 1 = "
         f"{cfg.epochs - 1} (at least one epoch is averaged)", cfg.optim.average_from),
        (cfg.loss.rotation_weight >= 0.0, "loss.rotation_weight", ">= 0",
         cfg.loss.rotation_weight),
        (cfg.dataset.max_objects is None or cfg.dataset.max_objects >= 0,
         "dataset.max_objects", "null or >= 0", cfg.dataset.max_objects),
    ]
    for ok, key, expected, got in checks:
        if not ok:
            raise ConfigError(f"{pre}{key}: expected {expected}, got {got!r}")
    modes = detection_modes(cfg.dataset.name)
    if cfg.dataset.detections not in modes:
        raise ConfigError(f"{pre}dataset.detections: expected one of {' | '.join(modes)}, "
                          f"got {cfg.dataset.detections!r} (dataset {cfg.dataset.name})")
    _validate_org(cfg, pre)
    freeze = cfg.model.freeze_trunk
    if isinstance(freeze, str) and freeze not in _catalogue.TRUNK_STAGES:
        raise ConfigError(f"{pre}model.freeze_trunk: expected true, false or a trunk stage "
                          f"({', '.join(_catalogue.TRUNK_STAGES)}), got {freeze!r}")
    if freeze and not _catalogue.kind_of(cfg.model.name).takes_images:
        raise ConfigError(f"{pre}model.freeze_trunk: model {cfg.model.name!r} takes no "
                          f"images, so it has no ResNet trunk to freeze")


def moved_model_key(path: Sequence[str]) -> Optional[str]:
    """The message for a former ORG key (``["model", "kwargs", "k"]`` →
    ``"model.kwargs.k: moved to model.org.k"``), or ``None``."""
    path = list(path)
    if path[:2] != ["model", "kwargs"] or len(path) < 3:
        return None
    old = ".".join(path)
    if path[2] in MOVED_MODEL_KEYS:
        return f"{old}: moved to model.org.{MOVED_MODEL_KEYS[path[2]]}"
    if path[2] == "org_kwargs":
        fields = [f.name for f in dataclasses.fields(ORGConfig)]
        if len(path) > 3 and path[3] in fields:
            return f"{old}: moved to model.org.{path[3]}"
        return (f"{old}: moved to model.org (the ORGConfig fields {fields}; a custom "
                f"encoder or conv is a graph_branch module, see docs/composing.md)")
    return None


def _moved_in(kwargs: Mapping[str, Any]) -> Optional[str]:
    for key, value in kwargs.items():
        if key == "org_kwargs" and isinstance(value, Mapping) and value:
            return moved_model_key(["model", "kwargs", "org_kwargs", str(next(iter(value)))])
        msg = moved_model_key(["model", "kwargs", str(key)])
        if msg:
            return msg
    return None


def _is_builtin_model(name: str) -> bool:
    return _catalogue.is_builtin(name)


def _validate_org(cfg: TrainConfig, pre: str) -> None:
    """Refuses the former ORG keys under ``model.kwargs`` of the built-in models,
    checks ``model.org`` and refuses a changed one on a model that takes no graphs."""
    name = cfg.model.name.lower()
    moved = _moved_in(cfg.model.kwargs) if _is_builtin_model(name) else None
    if moved:
        raise ConfigError(f"{pre}{moved}")
    org = cfg.model.org
    if not isinstance(org, ORGConfig):
        raise ConfigError(f"{pre}model.org: expected a mapping (ORGConfig), got {org!r}")
    try:
        org.validate("model.org")
    except ValueError as e:
        raise ConfigError(f"{pre}{e}") from None
    if not _catalogue.kind_of(name).takes_graphs and not org.is_default():
        changed = sorted(org.changed())
        raise ConfigError(f"{pre}model.org: model {cfg.model.name!r} takes no graphs, so no "
                          f"ORG settings; remove model.org (it sets {changed})")


# --------------------------------------------------------------------------- overrides
def _parse_override(text: str) -> Tuple[List[str], str]:
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected key.sub=value")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: expected key.sub=value")
    return key.split("."), value


def _set_path(obj, path: List[str], raw: str, full: str) -> None:
    cls = type(obj)
    name = path[0]
    names = _setting_names(cls)
    if name not in names:
        raise ConfigError(f"--set {full}: unknown key {name!r} in {cls.__name__} "
                          f"(expected one of {names})")
    tp = _hints(cls)[name]
    where = f"--set {full}"
    if dataclasses.is_dataclass(tp):
        if len(path) == 1:
            value = parse_yaml(raw, where) if raw.strip() else None
            if isinstance(value, dict):  # the whole section: the keys given, defaults else
                setattr(obj, name, _build(tp, value, where))
                return
            raise ConfigError(f"{where}: {name!r} is a section; set one of its keys, e.g. "
                              f"{full.split('=')[0]}.{dataclasses.fields(tp)[0].name}=..., "
                              f"or all of it as a mapping, {{...}}")
        _set_path(getattr(obj, name), path[1:], raw, full)
        return
    origin = typing.get_origin(tp)
    if len(path) > 1:
        if origin not in (dict, Dict, Mapping):
            raise ConfigError(f"{where}: {name!r} is not a section or mapping")
        d = getattr(obj, name)
        for part in path[1:-1]:
            d = d.setdefault(part, {})
            if not isinstance(d, dict):
                raise ConfigError(f"{where}: {part!r} is not a mapping")
        d[path[-1]] = parse_yaml(raw, where) if raw.strip() else None
        return
    setattr(obj, name, _coerce(raw, tp, where, from_string=True))


def apply_overrides(cfg: TrainConfig, overrides: Sequence[str], source: str = "") -> TrainConfig:
    """Applies ``key.sub=value`` overrides in order (in place) and re-validates.

    Raises:
        ConfigError: for a malformed override, an unknown key or a badly typed value.
    """
    moved, keys = [], set(set_keys(cfg))
    for text in overrides or ():
        path, raw = _parse_override(text)
        msg = moved_model_key(path)
        if msg:
            moved.append(f"--set {text}: {msg}")
        _set_path(cfg, path, raw, text)
        keys.add(".".join(path))
    cfg.given = frozenset(keys)
    if moved and _is_builtin_model(cfg.model.name):  # a registered model may take a 'k'
        raise ConfigError(moved[0])
    if not overrides:
        validate(cfg, source or "--set")
        return cfg
    try:  # the configuration was valid before the overrides: they are the culprit
        validate(cfg)
    except ConfigError as e:
        raise ConfigError(f"{_culprit(str(e), overrides)}: {e}") from None
    return cfg


def _culprit(message: str, overrides: Sequence[str]) -> str:
    """``--set KEY=VALUE`` of the last override that set the key ``message`` (a
    :func:`validate` error, ``"key: expected ..."``) names, or a section above or a
    key below it; ``--set`` with every override when none did (a value that clashes
    with another, e.g. ``amp`` with ``device``)."""
    key = message.split(": ", 1)[0]
    for text in reversed(list(overrides)):
        k = text.split("=", 1)[0].strip()
        if k == key or key.startswith(k + ".") or k.startswith(key + "."):
            return f"--set {text}"
    return "--set " + " ".join(overrides)


def load_config(path: Optional[Union[str, os.PathLike]] = None,
                overrides: Sequence[str] = ()) -> TrainConfig:
    """Reads a YAML configuration (or the defaults when ``path`` is ``None``) and
    applies the overrides. ``path`` is a file or the name of a built-in
    configuration (``synthetic/orgonly``, see :func:`org_pyg._configs.find_config`).

    Raises:
        FileNotFoundError: when ``path`` is neither a file nor a built-in name.
        ConfigError: naming the file, for a file that is not UTF-8 YAML (see
            :func:`parse_yaml`), and the key for unknown keys or wrong types.
    """
    if path is None:
        cfg = TrainConfig()
        validate(cfg)
    else:
        path = find_config(path)  # a file, else a built-in name (synthetic/orgonly)
        data = read_yaml(path)
        cfg = config_from_dict(data or {}, str(path))
        cfg.given = frozenset(_dotted_keys(data or {}))
    return apply_overrides(cfg, overrides, str(path) if path else "")


def _dotted_keys(data: Mapping[str, Any], prefix: str = "") -> List[str]:
    out = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        out.append(name)
        if isinstance(value, Mapping):
            out.extend(_dotted_keys(value, name + "."))
    return out


def set_keys(cfg: TrainConfig) -> frozenset:
    """The dotted keys the configuration's file and ``--set`` overrides gave
    (``model.org.k``, ``optim``, ...), as :func:`load_config` records them in
    ``cfg.given``; empty for a configuration built otherwise."""
    return getattr(cfg, "given", frozenset())


def is_set(cfg: TrainConfig, key: str) -> bool:
    """Whether the file or an override gave ``key`` (``model.org.k``), itself or
    through a section above or below it (``model.org``, ``model.org.k``)."""
    keys = set_keys(cfg)
    parts = key.split(".")
    return any(".".join(parts[:i]) in keys for i in range(1, len(parts) + 1)) or \
        any(k.startswith(key + ".") for k in keys)


# --------------------------------------------------------------------------- dumping
def _yaml_scalar(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")]
    if text.endswith("..."):
        text = text[:-3].strip()
    return text


def dump_config(cfg, only: Optional[Mapping[str, Any]] = None, comments: bool = True,
                header: str = "") -> str:
    """The configuration as YAML, each field followed by its comment.

    Args:
        cfg: a :class:`TrainConfig` (or any section).
        only: a nested mapping of the keys to write (e.g. the keys a file sets); a
            section mapped to ``None`` is written whole, and ``only=None`` writes
            every field.
        comments: add each field's help text as a trailing comment.
        header: comment lines put at the top.
    """
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []

    def walk(obj, sel, indent):
        for f in dataclasses.fields(obj):
            if f.metadata.get("internal") or (sel is not None and f.name not in sel):
                continue
            value = getattr(obj, f.name)
            help_text = f.metadata.get("help", "")
            pad = "  " * indent
            if dataclasses.is_dataclass(value):
                lines.append(f"{pad}{f.name}:" + (f"  # {help_text}" if comments and help_text
                                                  else ""))
                walk(value, None if sel is None else sel[f.name], indent + 1)
                continue
            if isinstance(value, dict) and value:
                lines.append(f"{pad}{f.name}:" + (f"  # {help_text}" if comments else ""))
                for k, v in value.items():
                    lines.append(f"{pad}  {k}: {_yaml_scalar(v)}")
                continue
            text = _yaml_scalar(value)
            lines.append(f"{pad}{f.name}: {text}" + (f"  # {help_text}" if comments and help_text
                                                      else ""))

    walk(cfg, only, 0)
    return "\n".join(lines) + "\n"
