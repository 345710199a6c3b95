"""The pose models by name and what each takes, without importing torch: the one
table that configuration checks, the ablation grid and the training code read.

The built-in models are listed here (``tests/pose/test_models.py`` checks their
classes against it); :func:`org_pyg.pose.models.register_model` adds a user's model
to it."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Mapping, Optional

__all__ = ["ModelKind", "BUILTIN_MODELS", "TRUNK_STAGES", "model_names", "kind_of",
           "is_builtin", "is_registered", "add", "remove"]

#: The stages of the image models' ResNet trunk, input first (``stem``: the first
#: convolution and its BatchNorm); ``model.freeze_trunk`` names one of them.
TRUNK_STAGES = ("stem", "layer1", "layer2", "layer3", "layer4")


@dataclass(frozen=True)
class ModelKind:
    """What a model takes (see :class:`org_pyg.pose.models.PoseRegressor`)."""

    takes_images: bool = True
    takes_graphs: bool = False
    takes_tuples: bool = False
    image_counterpart: Optional[str] = None


#: The package's own models.
BUILTIN_MODELS: Mapping[str, ModelKind] = {
    "posenet": ModelKind(),
    "mapnet": ModelKind(takes_tuples=True),
    "orgposenet": ModelKind(takes_graphs=True, image_counterpart="posenet"),
    "orgmapnet": ModelKind(takes_graphs=True, takes_tuples=True, image_counterpart="mapnet"),
    "orgonly": ModelKind(takes_images=False, takes_graphs=True),
}
_added: Dict[str, ModelKind] = {}


def model_names() -> List[str]:
    """Every model name, sorted: the built-in ones and those registered since."""
    return sorted({**BUILTIN_MODELS, **_added})


def is_registered(name: str) -> bool:
    return name.lower() in BUILTIN_MODELS or name.lower() in _added


def is_builtin(name: str) -> bool:
    return name.lower() in BUILTIN_MODELS


def kind_of(name: str) -> ModelKind:
    """The :class:`ModelKind` of a model name (case-insensitive).

    Raises:
        ValueError: naming the choices, for an unknown name.
    """
    key = name.lower()
    kind = BUILTIN_MODELS.get(key) or _added.get(key)
    if kind is None:
        raise ValueError(f"unknown model {name!r}; choose one of {model_names()}")
    return kind


def add(name: str, kind: ModelKind) -> None:
    """Records a registered model (:func:`org_pyg.pose.models.register_model`)."""
    _added[name.lower()] = kind


def remove(name: str) -> None:
    _added.pop(name.lower(), None)
