r"""The typed configuration of an :class:`~org_pyg.nn.ObjectRelationGraph`
(:class:`org_pyg.nn.ORGConfig`, defined here, without torch, so that a training
configuration is read and checked before torch is imported).

:class:`ORGConfig` holds every setting of the ORG module that a configuration file
can express (numbers, strings, flags); modules (a custom ``encoder`` or ``conv``)
and the ``norm`` / ``act`` shared with the rest of a pose network are given to
:meth:`ObjectRelationGraph.from_config <org_pyg.nn.ObjectRelationGraph.from_config>`
beside it. The pose networks take it as ``org=`` and a training configuration
holds it as the ``model.org`` block, so each setting has one spelling and is
checked once, by :meth:`ORGConfig.validate`.

Example:
    >>> cfg = ORGConfig(layers=2, k=3)
    >>> cfg.relation_channels()
    (64, 64)
    >>> from org_pyg.nn import ObjectRelationGraph
    >>> org = ObjectRelationGraph.from_config(cfg)
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Union

__all__ = ["ORGConfig", "ORG_AGGRS", "AUTO_CLASSES", "DEFAULT_ORG_CHANNELS",
           "CLASS_ENCODINGS", "KNN_BACKENDS"]

#: Widths of the paper's four ORG relation layers.
DEFAULT_ORG_CHANNELS = (64, 64, 128, 256)
#: Class encodings of :class:`~org_pyg.nn.DetectionEncoder`.
CLASS_ENCODINGS = ("scalar", "embedding", "onehot")
#: Backends of :func:`~org_pyg.nn.knn_graph`.
KNN_BACKENDS = ("auto", "torch", "scipy", "torch_cluster", "pyg_lib")
#: Neighbour aggregations of :class:`~org_pyg.nn.ObjectRelationConv`.
ORG_AGGRS = ("max", "sum", "mean")
#: ``num_classes`` to be counted from the dataset (by
#: :func:`org_pyg.train.builders.count_classes`) before a model is built.
AUTO_CLASSES = "auto"


def _f(default: Any, help: str):
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"help": help})
    return field(default=default, metadata={"help": help})


@dataclass
class ORGConfig:
    """Settings of the object relation graph (defaults: the paper's).

    Attributes:
        layers: number of relation layers; truncates ``channels`` or repeats its last
            width. ``None``: one layer per entry of ``channels``. ``0`` keeps the
            graph branch without relation layers (encoder, fusion, pooling).
        channels: widths of the relation layers.
        in_channels: node input width (``cx, cy, w, h, class``).
        fuse_channels: width of the fused node feature.
        out_channels: width of the graph feature :math:`\\mathbf{x}_g`.
        k: neighbours per node.
        aggr: neighbour aggregation of the built-in relation layer (``max``, ``sum``,
            ``mean``); a custom ``conv`` aggregates itself, so it must stay ``max``.
        dynamic: rebuild the kNN graph at every layer.
        encoder_channels: width of the default detection encoder.
        class_encoding: ``scalar`` (the paper), ``embedding`` or ``onehot``.
        num_classes: class count for ``embedding`` / ``onehot``: an int, or
            ``"auto"`` (a training configuration counts them from the dataset).
        loop: count each node among its neighbours.
        score_feature: insert each detection's score in its input, before the class id
            (the paper drops it).
        knn_backend: see :func:`~org_pyg.nn.knn_graph`.
    """

    layers: Optional[int] = _f(None, "number of relation layers: truncates channels or "
                                     "repeats its last width; null = one per width; 0 = "
                                     "no relation layers (encoder, fusion, pooling only)")
    channels: List[int] = _f(list(DEFAULT_ORG_CHANNELS), "widths of the relation layers "
                                                         "(paper: [64, 64, 128, 256])")
    in_channels: int = _f(5, "node input width (cx, cy, w, h, class id)")
    fuse_channels: int = _f(1024, "width of the fused node feature (paper: 1024)")
    out_channels: int = _f(1024, "width of the graph feature x_g (paper: 1024)")
    k: int = _f(5, "neighbours per node (paper: 5)")
    aggr: str = _f("max", "neighbour aggregation: max (paper) | sum | mean")
    dynamic: bool = _f(True, "rebuild the kNN graph at every layer (paper: true)")
    encoder_channels: int = _f(64, "width of the detection encoder")
    class_encoding: str = _f("scalar", "scalar (the class id as one number, the paper) | "
                                       "embedding | onehot; the last two need num_classes")
    num_classes: Optional[Union[int, str]] = _f(None, "classes for embedding / onehot: a "
                                                      "number, or auto (counted from the "
                                                      "dataset); null for scalar")
    loop: bool = _f(True, "count each node among its neighbours")
    score_feature: bool = _f(False, "insert the detector's score (the graph's score) in "
                                    "each node's input, before the class id (paper: "
                                    "dropped)")
    knn_backend: str = _f("auto", "kNN backend: auto | torch | scipy | torch_cluster | "
                                  "pyg_lib")

    def __post_init__(self) -> None:
        if isinstance(self.channels, (tuple, list)):
            self.channels = [int(c) if isinstance(c, float) and c.is_integer() else c
                             for c in self.channels]

    # ------------------------------------------------------------------ building
    @classmethod
    def coerce(cls, value: Union["ORGConfig", Mapping[str, Any], None],
               prefix: str = "org") -> "ORGConfig":
        """``value`` as a validated :class:`ORGConfig`: a config (copied), a mapping
        of its fields, or ``None`` (the defaults).

        Raises:
            ValueError: for an unknown field or a bad value, naming ``prefix.field``.
        """
        if value is None:
            cfg = cls()
        elif isinstance(value, cls):
            cfg = dataclasses.replace(value)
        elif isinstance(value, Mapping):
            names = [f.name for f in dataclasses.fields(cls)]
            unknown = [k for k in value if k not in names]
            if unknown:
                raise ValueError(f"{prefix}: unknown field {unknown[0]!r}; "
                                 f"ORGConfig has {names}")
            cfg = cls(**dict(value))
        else:
            raise ValueError(f"{prefix}: expected an ORGConfig or a mapping, got "
                             f"{type(value).__name__} {value!r}")
        cfg.validate(prefix)
        return cfg

    def validate(self, prefix: str = "org", resolved: bool = False) -> None:
        """Checks every value; ``resolved=True`` also refuses ``num_classes: auto``.

        Raises:
            ValueError: ``"<prefix>.<field>: expected ..., got ..."``.
        """
        def fail(name: str, expected: str, got: Any) -> None:
            raise ValueError(f"{prefix}.{name}: expected {expected}, got {got!r}")

        def is_int(v: Any) -> bool:
            return isinstance(v, int) and not isinstance(v, bool)

        if self.layers is not None and (not is_int(self.layers) or self.layers < 0):
            fail("layers", "an int >= 0 or null", self.layers)
        if isinstance(self.channels, (str, bytes)) or not hasattr(self.channels, "__len__") \
                or not all(is_int(c) and c >= 1 for c in self.channels):
            fail("channels", "a list of ints >= 1", self.channels)
        if self.layers and not len(self.channels):
            fail("channels", f"at least one width for layers={self.layers}", self.channels)
        for name in ("in_channels", "fuse_channels", "out_channels", "k", "encoder_channels"):
            v = getattr(self, name)
            if not is_int(v) or v < 1:
                fail(name, "an int >= 1", v)
        if self.aggr not in ORG_AGGRS:
            fail("aggr", f"one of {list(ORG_AGGRS)}", self.aggr)
        for name in ("dynamic", "loop", "score_feature"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "a bool", getattr(self, name))
        if self.knn_backend not in KNN_BACKENDS:
            fail("knn_backend", f"one of {list(KNN_BACKENDS)}", self.knn_backend)
        if self.class_encoding not in CLASS_ENCODINGS:
            fail("class_encoding", f"one of {list(CLASS_ENCODINGS)}", self.class_encoding)
        n = self.num_classes
        if n is not None and n != AUTO_CLASSES and (not is_int(n) or n < 1):
            fail("num_classes", f"an int >= 1, '{AUTO_CLASSES}' (counted from the dataset) "
                                f"or null", n)
        if self.class_encoding != "scalar" and n is None:
            raise ValueError(f"{prefix}.num_classes: class_encoding={self.class_encoding!r} "
                             f"needs the number of classes (an int, or '{AUTO_CLASSES}' to "
                             f"count them from the dataset)")
        if resolved and n == AUTO_CLASSES:
            raise ValueError(f"{prefix}.num_classes: '{AUTO_CLASSES}' is resolved from the "
                             f"dataset by a training configuration "
                             f"(org_pyg.train.builders); give the number here")

    def relation_channels(self) -> tuple:
        """The widths of the relation layers after ``layers`` is applied."""
        channels = tuple(int(c) for c in self.channels)
        if self.layers is None or self.layers <= len(channels):
            return channels if self.layers is None else channels[:self.layers]
        return channels + (channels[-1],) * (self.layers - len(channels))

    def kwargs(self) -> Dict[str, Any]:
        """The :class:`~org_pyg.nn.ObjectRelationGraph` keyword arguments (after
        :meth:`validate` with ``resolved=True``)."""
        self.validate(resolved=True)
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("layers", "channels")}
        out["channels"] = self.relation_channels()
        return out

    def _effective(self) -> Dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in ("layers", "channels")}
        out["channels"] = self.relation_channels()
        return out

    def is_default(self) -> bool:
        """Whether it builds the default module (``layers: 4`` with the four default
        widths counts as the default)."""
        return self._effective() == type(self)()._effective()

    def changed(self) -> Dict[str, Any]:
        """The fields that differ from their defaults."""
        default = type(self)()
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(default, f.name)}
