r"""The configuration of ``org-pyg train-detector``: YAML mapped onto dataclasses,
loaded as strictly as :mod:`org_pyg.train.config` (an unknown key is an error naming
it, values are checked against the field types, ``--set key=value`` overrides).

The defaults are the settings measured on the ``small`` synthetic scene on two CPU
cores (``docs/benchmarks.md``, *Training a detector*): a ResNet-18 FPN of 128
channels over P3..P5, a head of two convolutions, the image at its own size.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Dict, Optional, Sequence, Union

from .config import (AMP_MODES, ConfigError, _build, _f, _parse_override,
                     _set_path, dump_config, read_yaml)

__all__ = ["DetectorConfig", "DetectorModelConfig", "DetectorDataConfig",
           "DetectorOptimConfig", "DetectorAugmentConfig", "load_detector_config",
           "detector_config_from_dict", "architecture_of", "dump_config"]


@dataclass
class DetectorModelConfig:
    """The FCOS network (:func:`org_pyg.detect.model.build_detector`)."""

    backbone: str = _f("resnet18", "resnet18 | resnet34 | resnet50, with an FPN")
    backbone_weights: Optional[str] = _f(None, "a local torchvision ResNet state dict to start "
                                               "the backbone from; null = random init "
                                               "(nothing is downloaded)")
    fpn_channels: int = _f(128, "channels of the FPN and the head (torchvision: 256)")
    head_convs: int = _f(2, "convolutions of each head branch (torchvision: 4)")
    min_level: int = _f(3, "lowest FPN level P_l (stride 2^l): 2..5")
    max_level: int = _f(5, "highest FPN level: up to 5 (ResNet stages), or 7 (with "
                           "torchvision's P6 and P7); levels above it are not computed")
    min_size: int = _f(120, "FCOS resizes the short image side to this many pixels "
                            "(torchvision: 800; the small scene's images are 160 x 120)")
    max_size: int = _f(160, "and the long side to at most this many (torchvision: 1333)")
    score_threshold: float = _f(0.3, "detections scoring below are dropped by org-pyg detect "
                                     "(stored in the weights file; eval-detector uses its own)")
    nms_threshold: float = _f(0.6, "IoU of FCOS's per-class non-maximum suppression")
    detections_per_img: int = _f(100, "most detections kept per image")


@dataclass
class DetectorDataConfig:
    """The boxes: COCO JSON files over image folders."""

    images: str = _f("", "image folder the training file's file_name entries are relative to "
                         "(--images)")
    annotations: str = _f("", "COCO JSON of the training boxes (--annotations)")
    val_images: Optional[str] = _f(None, "image folder of a validation COCO file; null = "
                                         "--images")
    val_annotations: Optional[str] = _f(None, "COCO JSON measured (COCO AP, AP50) every "
                                              "val_every epochs; null = no validation")


@dataclass
class DetectorOptimConfig:
    """Optimiser and schedule: AdamW, linear warm-up, then cosine decay to zero."""

    lr: float = _f(2e-3, "peak learning rate")
    weight_decay: float = _f(1e-4, "AdamW weight decay")
    warmup_steps: int = _f(100, "steps of linear warm-up from 0")
    grad_clip: Optional[float] = _f(10.0, "clip the gradient norm; null = no clipping")


@dataclass
class DetectorAugmentConfig:
    """Training augmentation: the image models' photometric recipe and flips."""

    color_jitter: float = _f(0.5, "brightness / contrast / saturation jitter in [0, 1]")
    hue: float = _f(0.0, "hue jitter in [0, 0.5]")
    color_cast: float = _f(0.0, "colour cast: each channel's gain changed by up to this "
                                "much, in [0, 1)")
    blur: float = _f(1.5, "largest Gaussian blur sigma (pixels), half the images")
    noise: float = _f(0.03, "largest additive sensor-noise std")
    flip: float = _f(0.5, "probability of a horizontal flip (boxes flipped with it)")


@dataclass
class DetectorConfig:
    """A detector training run."""

    model: DetectorModelConfig = field(default_factory=DetectorModelConfig,
                                       metadata={"help": "the network"})
    data: DetectorDataConfig = field(default_factory=DetectorDataConfig,
                                     metadata={"help": "the boxes"})
    optim: DetectorOptimConfig = field(default_factory=DetectorOptimConfig,
                                       metadata={"help": "optimiser and schedule"})
    augment: DetectorAugmentConfig = field(default_factory=DetectorAugmentConfig,
                                           metadata={"help": "training augmentation"})
    epochs: int = _f(12, "training epochs (the cosine schedule spans them)")
    batch_size: int = _f(8, "images per optimiser step")
    seed: int = _f(0, "seed of initialisation, shuffling and augmentation")
    output: str = _f("runs/detector", "run folder: detector.pt, checkpoints/, metrics.jsonl, "
                                      "config.yaml (--out)")
    val_every: int = _f(0, "measure data.val_annotations every n epochs (and after the "
                           "last); 0 = never")
    checkpoint_every: int = _f(1, "write checkpoints/last.pt and detector.pt every n epochs "
                                  "(and after the last)")
    num_workers: int = _f(0, "DataLoader worker processes")
    device: str = _f("auto", "auto (cuda when available, else cpu) | cpu | cuda | cuda:N | mps")
    amp: str = _f("auto", "mixed precision: off | auto (bf16 where the device computes it "
                          "natively, else fp16 on CUDA, float32 on other CPUs) | bf16 | fp16 "
                          "(CUDA)")
    threads: int = _f(0, "torch CPU threads; 0 = torch's default")
    progress: bool = _f(True, "progress bar and one line per epoch")
    log_every: int = _f(10, "write a step line to metrics.jsonl every n steps")


#: The model keys that fix the weights' shapes (a resumed run cannot change them).
SHAPE_KEYS = ("backbone", "fpn_channels", "head_convs", "min_level", "max_level")


def validate(cfg: DetectorConfig, source: str = "") -> None:
    """Checks values the types cannot express."""
    from org_pyg.detect.model import BACKBONES

    m, a, o = cfg.model, cfg.augment, cfg.optim
    checks = [
        (m.backbone in BACKBONES, "model.backbone", f"one of {sorted(BACKBONES)}", m.backbone),
        (m.fpn_channels > 0 and m.fpn_channels % 32 == 0, "model.fpn_channels",
         "a positive multiple of 32 (GroupNorm of the head)", m.fpn_channels),
        (m.head_convs >= 0, "model.head_convs", ">= 0", m.head_convs),
        (2 <= m.min_level <= min(m.max_level, 5), "model.min_level", "2..5 and <= max_level",
         m.min_level),
        (m.max_level in (2, 3, 4, 5, 7), "model.max_level", "2..5 or 7", m.max_level),
        (m.min_size > 0 and m.max_size >= m.min_size, "model.min_size",
         "> 0 and <= model.max_size", m.min_size),
        (0 <= m.score_threshold <= 1, "model.score_threshold", "in [0, 1]", m.score_threshold),
        (0 <= m.nms_threshold <= 1, "model.nms_threshold", "in [0, 1]", m.nms_threshold),
        (m.detections_per_img > 0, "model.detections_per_img", "> 0", m.detections_per_img),
        (o.lr > 0, "optim.lr", "> 0", o.lr),
        (o.weight_decay >= 0, "optim.weight_decay", ">= 0", o.weight_decay),
        (o.warmup_steps >= 0, "optim.warmup_steps", ">= 0", o.warmup_steps),
        (o.grad_clip is None or o.grad_clip > 0, "optim.grad_clip", "> 0 or null", o.grad_clip),
        (0 <= a.color_jitter <= 1, "augment.color_jitter", "in [0, 1]", a.color_jitter),
        (0 <= a.hue <= 0.5, "augment.hue", "in [0, 0.5]", a.hue),
        (0 <= a.color_cast < 1, "augment.color_cast", "in [0, 1)", a.color_cast),
        (0 <= a.blur < math.inf, "augment.blur", "finite and >= 0", a.blur),
        (0 <= a.noise <= 1, "augment.noise", "in [0, 1]", a.noise),
        (0 <= a.flip <= 1, "augment.flip", "in [0, 1]", a.flip),
        (cfg.epochs >= 0, "epochs", ">= 0", cfg.epochs),
        (cfg.batch_size > 0, "batch_size", "> 0", cfg.batch_size),
        (cfg.val_every >= 0, "val_every", ">= 0", cfg.val_every),
        (cfg.checkpoint_every > 0, "checkpoint_every", "> 0", cfg.checkpoint_every),
        (cfg.num_workers >= 0, "num_workers", ">= 0", cfg.num_workers),
        (cfg.threads >= 0, "threads", ">= 0", cfg.threads),
        (cfg.log_every > 0, "log_every", "> 0", cfg.log_every),
        (cfg.amp in AMP_MODES, "amp", f"one of {list(AMP_MODES)}", cfg.amp),
    ]
    for ok, key, expected, value in checks:
        if not ok:
            pre = f"{source}: " if source else ""
            raise ConfigError(f"{pre}{key}: expected {expected}, got {value!r}")


def detector_config_from_dict(data: Dict[str, Any], source: str = "") -> DetectorConfig:
    """A :class:`DetectorConfig` from nested mappings (the parsed YAML).

    Raises:
        ConfigError: naming the source and the dotted key.
    """
    try:
        cfg = _build(DetectorConfig, data, "")
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}" if source else str(e)) from None
    validate(cfg, source)
    return cfg


def load_detector_config(path: Optional[Union[str, os.PathLike]] = None,
                         overrides: Sequence[str] = ()) -> DetectorConfig:
    """Reads a YAML file (or the defaults when ``path`` is ``None``) and applies the
    ``key.sub=value`` overrides.

    Raises:
        ConfigError: naming the file or the override and the key.
    """
    if path is None:
        cfg = DetectorConfig()
    else:
        data = read_yaml(path) or {}
        cfg = detector_config_from_dict(data, str(path))
    for text in overrides or ():
        keys, raw = _parse_override(text)
        _set_path(cfg, keys, raw, text)
    try:
        validate(cfg)
    except ConfigError as e:
        raise ConfigError(f"{' '.join('--set ' + o for o in overrides) or path or 'defaults'}"
                          f": {e}") from None
    return cfg


def architecture_of(cfg: DetectorConfig, num_classes: int) -> Dict[str, Any]:
    """The architecture a weights file records
    (:data:`org_pyg.detect.model.DEFAULT_ARCHITECTURE`'s keys)."""
    m = cfg.model
    return {"backbone": m.backbone, "fpn_channels": m.fpn_channels, "head_convs": m.head_convs,
            "min_level": m.min_level, "max_level": m.max_level, "num_classes": int(num_classes),
            "min_size": m.min_size, "max_size": m.max_size,
            "score_threshold": float(m.score_threshold),
            "nms_threshold": float(m.nms_threshold),
            "detections_per_img": m.detections_per_img}
