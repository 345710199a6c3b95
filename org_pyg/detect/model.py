r"""An FCOS detector of configurable size (:func:`build_detector`) and its weights
file, which records what is needed to rebuild it (:func:`save_detector`,
:func:`read_detector_file`).

The network is torchvision's :class:`~torchvision.models.detection.FCOS` on a
ResNet-18 / 34 / 50 with a feature pyramid over the levels ``P{min_level}`` ..
``P{max_level}`` (``P_l`` has stride ``2^l``; ``P6`` and ``P7`` are torchvision's
extra levels, computed from ``P5``), ``fpn_channels`` channels and a head of
``head_convs`` convolutions. Levels above the highest one asked for are not
computed: ``max_level: 4`` skips ResNet's last stage.

A weights file is a ``torch.save`` of plain containers and tensors, read back
with ``torch.load(weights_only=True)``::

    {"format": "org_pyg.fcos", "version": 1, "model": state dict,
     "class_names": [...], "architecture": {...}}
"""
from __future__ import annotations

import io
import os
import pathlib
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

import torch

from .._errors import DataFileError
from .._io import atomic_write

PathLike = Union[str, os.PathLike]

#: ``format`` of a detector weights file.
FORMAT = "org_pyg.fcos"
FORMAT_VERSION = 1
#: Backbone name → channels of its stages ``layer1..layer4`` (``C2..C5``).
BACKBONES: Dict[str, tuple] = {"resnet18": (64, 128, 256, 512), "resnet34": (64, 128, 256, 512),
                               "resnet50": (256, 512, 1024, 2048)}
#: The architecture of a detector: what :func:`build_detector` takes (the stock
#: ``fcos_resnet50_fpn`` but for the class count).
DEFAULT_ARCHITECTURE: Dict[str, Any] = {
    "backbone": "resnet50", "fpn_channels": 256, "head_convs": 4, "min_level": 3,
    "max_level": 7, "num_classes": 91, "min_size": 800, "max_size": 1333,
    "score_threshold": 0.3, "nms_threshold": 0.6, "detections_per_img": 100}


def check_architecture(arch: Mapping[str, Any], where: str = "architecture") -> Dict[str, Any]:
    """``arch`` with the defaults of :data:`DEFAULT_ARCHITECTURE` filled in, checked.

    Raises:
        DataFileError: naming ``where`` and the key of an unknown or bad value.
    """
    if not isinstance(arch, Mapping):
        raise DataFileError(f"{where}: expected a mapping, got {type(arch).__name__}")
    unknown = sorted(set(arch) - set(DEFAULT_ARCHITECTURE))
    if unknown:
        raise DataFileError(f"{where}: unknown key {unknown[0]!r} (expected "
                            f"{sorted(DEFAULT_ARCHITECTURE)})")
    out = {**DEFAULT_ARCHITECTURE, **arch}
    ints = ("fpn_channels", "head_convs", "min_level", "max_level", "num_classes", "min_size",
            "max_size", "detections_per_img")
    for key in ints:
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if key == "head_convs" else 1):
            raise DataFileError(f"{where}: {key}: expected a positive int, got {v!r}")
    for key in ("score_threshold", "nms_threshold"):
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise DataFileError(f"{where}: {key}: expected a number in [0, 1], got {v!r}")
        out[key] = float(v)
    if out["backbone"] not in BACKBONES:
        raise DataFileError(f"{where}: backbone: expected one of {sorted(BACKBONES)}, got "
                            f"{out['backbone']!r}")
    if not 2 <= out["min_level"] <= min(out["max_level"], 5):
        raise DataFileError(f"{where}: min_level: expected 2..5 and <= max_level, got "
                            f"{out['min_level']}")
    if out["max_level"] not in (2, 3, 4, 5, 7):
        raise DataFileError(f"{where}: max_level: expected 2..5 (ResNet stages) or 7 (with "
                            f"torchvision's P6, P7), got {out['max_level']}")
    if out["fpn_channels"] % 32 and out["head_convs"]:
        raise DataFileError(f"{where}: fpn_channels: the head's GroupNorm needs a multiple "
                            f"of 32, got {out['fpn_channels']}")
    return out


#: Initial bias of the box-side outputs (strides): positive, so every side passes
#: its ReLU at the start of training.
REGRESSION_BIAS = 1.0


def _no_extra_levels():
    """An FPN block that adds no level above the backbone's (torchvision adds a
    max-pool level by default)."""
    from torchvision.ops.feature_pyramid_network import ExtraFPNBlock

    class NoExtraLevels(ExtraFPNBlock):
        def forward(self, results, x, names):
            return results, names

    return NoExtraLevels()


def build_detector(arch: Mapping[str, Any], backbone_weights: Optional[PathLike] = None):
    r"""A randomly initialised FCOS of architecture ``arch`` (see
    :data:`DEFAULT_ARCHITECTURE`; missing keys take those values).

    Args:
        arch: the architecture.
        backbone_weights: a local torchvision ResNet state dict (e.g.
            ``resnet18-f37072fd.pth``) for the backbone; its ``fc`` entries are
            ignored. Nothing is downloaded.

    Returns:
        :class:`~torchvision.models.detection.FCOS`: ``model(list of [3, H, W])``
        gives, in eval mode, per image ``{"boxes": [n, 4] x1 y1 x2 y2 pixels,
        "labels": [n], "scores": [n]}``; in train mode, with targets, the losses.
    """
    import torchvision
    from torchvision.models.detection import FCOS
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.backbone_utils import BackboneWithFPN
    from torchvision.models.detection.fcos import FCOSHead
    from torchvision.ops.feature_pyramid_network import LastLevelP6P7

    a = check_architecture(arch)
    resnet = getattr(torchvision.models, a["backbone"])(weights=None)
    if backbone_weights is not None:
        _load_backbone(resnet, pathlib.Path(backbone_weights))
    stages = list(range(a["min_level"] - 1, min(a["max_level"], 5)))  # layer1 is C2
    channels = BACKBONES[a["backbone"]]
    c = a["fpn_channels"]
    extra = LastLevelP6P7(c, c) if a["max_level"] == 7 else _no_extra_levels()
    backbone = BackboneWithFPN(resnet, {f"layer{s}": str(i) for i, s in enumerate(stages)},
                               [channels[s - 1] for s in stages], c, extra_blocks=extra)
    levels = range(a["min_level"], a["max_level"] + 1)
    # FCOS assigns a box to a level by comparing its size with the "anchor" size
    # (4x to 8x of it), which is the level's stride as in torchvision's FCOS
    anchors = AnchorGenerator(tuple((2 ** lv,) for lv in levels), ((1.0,),) * len(levels))
    head = FCOSHead(c, 1, a["num_classes"], num_convs=a["head_convs"])
    # The box sides (in units of the level's stride) pass a ReLU, and torchvision
    # starts them at a zero bias: a side whose output starts negative everywhere gets
    # no gradient, and one such side gives every box zero area, where the GIoU loss
    # is exactly 1 and no gradient is left at all (a random-init detector that never
    # learns a box). Every side starts at one stride, alive.
    torch.nn.init.constant_(head.regression_head.bbox_reg.bias, REGRESSION_BIAS)
    return FCOS(backbone, a["num_classes"], min_size=a["min_size"], max_size=a["max_size"],
                anchor_generator=anchors, head=head, score_thresh=a["score_threshold"],
                nms_thresh=a["nms_threshold"], detections_per_img=a["detections_per_img"])


def _load_backbone(resnet: torch.nn.Module, path: pathlib.Path) -> None:
    if not path.is_file():
        raise DataFileError(f"{path}: no backbone weights file (a local torchvision ResNet "
                            f"state dict; nothing is downloaded)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise DataFileError(f"{path}: not a torch file of tensors ({type(e).__name__}: "
                            f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataFileError(f"{path}: expected a ResNet state dict of tensors")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = {k: v for k, v in resnet.state_dict().items() if not k.startswith("fc.")}
    missing = sorted(set(own) - set(state))
    shapes = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or shapes or set(state) - set(own):
        bad = (missing or shapes or sorted(set(state) - set(own)))[0]
        raise DataFileError(f"{path}: does not fit the backbone: entry {bad!r} is "
                            f"{'missing' if missing else 'of another shape' if shapes else 'unexpected'}")
    resnet.load_state_dict(state, strict=False)


def detector_state(model: torch.nn.Module, class_names: Sequence[str],
                   arch: Mapping[str, Any]) -> Dict[str, Any]:
    """What a weights file holds (see the module doc)."""
    return {"format": FORMAT, "version": FORMAT_VERSION,
            "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "class_names": [str(n) for n in class_names], "architecture": dict(arch)}


def save_detector(path: PathLike, model: torch.nn.Module, class_names: Sequence[str],
                  arch: Mapping[str, Any]) -> pathlib.Path:
    """Writes the weights file of a detector built by :func:`build_detector`
    atomically (a temporary file renamed into place); returns ``path``."""
    buf = io.BytesIO()
    torch.save(detector_state(model, class_names, arch), buf)
    path = pathlib.Path(path)
    atomic_write(path, buf.getvalue())
    return path


def read_detector_file(obj: Mapping[str, Any], path: PathLike) -> tuple:
    """``(state dict, class names, architecture)`` of a loaded weights file
    (``obj``, what ``torch.load(weights_only=True)`` returned).

    Raises:
        DataFileError: naming ``path`` and the field that is missing or bad.
    """
    if obj.get("version") != FORMAT_VERSION:
        raise DataFileError(f"{path}: version: expected {FORMAT_VERSION}, got "
                            f"{obj.get('version')!r}")
    state = obj.get("model")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor)
                                              for v in state.values()):
        raise DataFileError(f"{path}: model: expected a state dict of tensors")
    names = obj.get("class_names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise DataFileError(f"{path}: class_names: expected a non-empty list of names")
    arch = check_architecture(obj.get("architecture"), f"{path}: architecture")
    if arch["num_classes"] != len(names):
        raise DataFileError(f"{path}: class_names: {len(names)} names for a "
                            f"{arch['num_classes']}-class detector")
    return state, list(names), arch


def is_detector_file(obj: Any) -> bool:
    """Whether a loaded file is a weights file of :func:`save_detector`."""
    return isinstance(obj, dict) and obj.get("format") == FORMAT


def fit_message(model: torch.nn.Module, state: Mapping[str, torch.Tensor]) -> List[str]:
    """How ``state`` fails to fit ``model``: the missing, unexpected and
    differently shaped entries (empty when it fits)."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = sorted(k for k in set(expected) & set(state) if expected[k].shape != state[k].shape)

    def head(keys):
        return ", ".join(keys[:5]) + (f" (+{len(keys) - 5} more)" if len(keys) > 5 else "")
    parts = []
    if missing:
        parts.append(f"{len(missing)} missing: {head(missing)}")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected: {head(unexpected)}")
    if shapes:
        parts.append(f"{len(shapes)} with other shapes: " + head(
            [f"{k} {tuple(state[k].shape)} vs {tuple(expected[k].shape)}" for k in shapes]))
    return parts
