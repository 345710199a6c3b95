r"""Transforms of detection graphs (the :class:`~torch_geometric.data.Data` of
:meth:`~org_pyg.data.Detections.to_data`).

A detection graph has ``x`` ``[n, 5]`` = ``cx, cy, w, h, class_id`` (boxes
normalised by the image width / height), and usually ``score`` ``[n]``,
``class_names`` (list of ``n`` str) and the graph-level ``image_size``. Every
transform here keeps all per-node attributes consistent (tensors whose first
dimension is the node count, and lists of length ``n`` such as ``class_names``);
``image_size`` is left alone whatever its length. Edges, if any, are restricted to
the kept nodes. Empty graphs pass through unchanged. Kept nodes stay in their
original order.

Random transforms take ``seed``: with a seed they draw from their own generator,
so a fresh transform reproduces the same sequence of draws; without one they use
torch's global generator (which a ``DataLoader`` seeds per worker).
"""
from __future__ import annotations

import copy
import math
from typing import Iterable, Optional, Union

import torch
from torch import Tensor
from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.data import Data
from torch_geometric.transforms import BaseTransform
from torch_geometric.utils import subgraph

from .records import BOX_COLUMNS, CLASS_COLUMN, class_ids

#: Attributes that describe the whole graph, never selected per node.
GRAPH_KEYS = frozenset({"image_size", "num_nodes", "edge_index", "edge_attr", "y", "pose"})

ClassSpec = Union[str, int]


def _take_nodes(data: Data, out: Data, index: Tensor) -> None:
    """Sets on ``out`` every attribute of ``data`` but :data:`GRAPH_KEYS`: the
    per-node ones (tensors whose first dimension is the node count, lists / tuples
    of that length) indexed by ``index`` (long), the others as they are."""
    n = data.num_nodes or 0
    for key, value in data:
        if key in GRAPH_KEYS:
            continue
        if isinstance(value, Tensor) and value.dim() > 0 and value.size(0) == n:
            out[key] = value[index.to(value.device)]
        elif isinstance(value, (list, tuple)) and not isinstance(value, str) and len(value) == n:
            picked = [value[i] for i in index.tolist()]
            out[key] = type(value)(picked) if isinstance(value, tuple) else picked
        else:
            out[key] = value


def select_nodes(data: Data, index: Tensor) -> Data:
    """A copy of ``data`` restricted to the nodes ``index`` (long indices, in the
    order given, or a bool mask of length ``num_nodes``).

    Tensors whose first dimension is the node count and lists / tuples of that
    length are indexed, except the graph-level keys in :data:`GRAPH_KEYS`; edges are
    kept between selected nodes and relabelled. Unlike ``Data.subgraph`` this never
    mistakes ``image_size`` for a node attribute.
    """
    n = data.num_nodes or 0
    if index.dtype == torch.bool:
        if index.numel() != n:
            raise ValueError(f"mask has {index.numel()} entries for a graph of {n} nodes")
        index = index.nonzero().flatten()
    index = index.long()
    out = data.__class__()
    _take_nodes(data, out, index)
    for key in GRAPH_KEYS - {"num_nodes", "edge_index", "edge_attr"}:
        if key in data:
            out[key] = data[key]
    if "edge_index" in data and data.edge_index is not None:
        edge_attr = data.edge_attr if "edge_attr" in data else None
        ei, ea = subgraph(index.to(data.edge_index.device), data.edge_index, edge_attr,
                          relabel_nodes=True, num_nodes=n)
        out.edge_index = ei
        if edge_attr is not None:
            out.edge_attr = ea
    out.num_nodes = int(index.numel())
    return out


def _generator(seed: Optional[int]) -> Optional[torch.Generator]:
    if seed is None:
        return None
    g = torch.Generator()
    g.manual_seed(int(seed))
    return g


class FilterClasses(BaseTransform):
    r"""Keeps or drops detections by class.

    Classes are given by name (matched against ``data.class_names``) or by integer
    id (matched against the class column ``x[:, 4]``), mixed freely. A node is kept
    when it matches ``keep`` (if given) and does not match ``drop`` (if given).

    Args:
        keep (iterable of str or int, optional): classes to keep, e.g. the static
            classes of a scene.
        drop (iterable of str or int, optional): classes to remove, e.g. dynamic
            ones such as ``["car", "person"]``.

    Example::

        FilterClasses(drop=["car", "person", "bicycle"])
    """

    def __init__(self, keep: Optional[Iterable[ClassSpec]] = None,
                 drop: Optional[Iterable[ClassSpec]] = None):
        if keep is None and drop is None:
            raise ValueError("FilterClasses needs keep= or drop= (class names or ids)")
        self.keep = None if keep is None else self._split(keep, "keep")
        self.drop = None if drop is None else self._split(drop, "drop")

    @staticmethod
    def _split(classes: Iterable[ClassSpec], arg: str):
        if isinstance(classes, (str, int)):
            classes = [classes]
        names, ids = set(), set()
        for c in classes:
            if isinstance(c, str):
                names.add(c)
            elif hasattr(c, "__index__") and not isinstance(c, bool):
                ids.add(int(c))
            else:
                raise ValueError(f"FilterClasses {arg}=: expected class names (str) or ids "
                                 f"(int); got {c!r}")
        return frozenset(names), frozenset(ids)

    def _match(self, data: Data, spec) -> Tensor:
        names, ids = spec
        n = data.num_nodes or 0
        hit = torch.zeros(n, dtype=torch.bool)
        if names:
            class_names = getattr(data, "class_names", None)
            if class_names is None:
                raise ValueError("FilterClasses by name needs data.class_names")
            hit |= torch.tensor([c in names for c in class_names], dtype=torch.bool).reshape(n)
        if ids and n:
            cls = class_ids(data.x).cpu()
            hit |= torch.isin(cls, torch.tensor(sorted(ids), dtype=torch.long))
        return hit

    def forward(self, data: Data) -> Data:
        n = data.num_nodes or 0
        mask = torch.ones(n, dtype=torch.bool)
        if self.keep is not None:
            mask &= self._match(data, self.keep)
        if self.drop is not None:
            mask &= ~self._match(data, self.drop)
        return data if bool(mask.all()) else select_nodes(data, mask)

    def __repr__(self) -> str:
        def fmt(spec):
            return None if spec is None else sorted(spec[0]) + sorted(spec[1])
        return f"{self.__class__.__name__}(keep={fmt(self.keep)}, drop={fmt(self.drop)})"


def _num_kept(n: int, p: float) -> int:
    """``floor(p·n + 0.5)``, at most ``n``: how many of ``n`` nodes a fraction ``p``
    keeps (:class:`KeepRatio`, :class:`DropLowScores`)."""
    # the epsilon keeps exact halves such as 0.3 * 5 from rounding down
    return min(n, int(math.floor(p * n + 0.5 + 1e-9)))


class KeepRatio(BaseTransform):
    r"""Keeps a random fraction ``p`` of the detections of each graph (the paper's
    robustness ablation), or with ``low`` a fraction drawn for each graph uniformly
    from ``[low, p]``.

    A graph of ``n`` nodes keeps exactly ``k = floor(p·n + 0.5)`` nodes (``p·n``
    rounded half up; e.g. ``p = 0.5`` keeps 2 of 3, 1 of 1, 0 of 0), chosen
    uniformly without replacement, in their original order. ``p = 1`` is the
    identity and ``p = 0`` empties every graph.

    Args:
        p (float): fraction in ``[0, 1]`` (with ``low``: the largest).
        seed (int, optional): seed of this transform's own generator.
        low (float, optional): the smallest fraction, in ``[0, p]``. (default:
            ``None``, the fraction is ``p``)
    """

    def __init__(self, p: float, seed: Optional[int] = None, low: Optional[float] = None):
        if not (0.0 <= float(p) <= 1.0):
            raise ValueError(f"KeepRatio p must be in [0, 1]; got {p}")
        if low is not None and not (0.0 <= float(low) <= float(p)):
            raise ValueError(f"KeepRatio low must be in [0, p = {p}]; got {low}")
        self.p = float(p)
        self.low = None if low is None else float(low)
        self.seed = seed
        self.generator = _generator(seed)

    def num_kept(self, n: int, p: Optional[float] = None) -> int:
        """How many of ``n`` nodes a fraction ``p`` (default: :attr:`p`) keeps."""
        return _num_kept(n, self.p if p is None else p)

    def forward(self, data: Data) -> Data:
        n = data.num_nodes or 0
        p = self.p
        if self.low is not None and n:
            p = self.low + (self.p - self.low) * torch.rand((), generator=self.generator).item()
        k = self.num_kept(n, p)
        if k == n:
            return data
        chosen = torch.randperm(n, generator=self.generator)[:k].sort().values
        return select_nodes(data, chosen)

    def __repr__(self) -> str:
        low = "" if self.low is None else f", low={self.low}"
        return f"{self.__class__.__name__}(p={self.p}{low}, seed={self.seed})"


class DropLowScores(BaseTransform):
    r"""Drops the lowest-scoring detections of each graph: a fraction drawn for each
    graph uniformly from ``[0, max_fraction]``, the ``n - k`` nodes of the lowest
    ``score`` (``k`` rounded as :meth:`KeepRatio.num_kept` rounds, the ``k`` kept as
    :class:`MaxObjects` ``by="score"`` keeps them: ties to the earlier node). These
    are the detections a detector loses first when the image degrades (its scores
    fall and the weakest drop below its threshold), where
    :class:`KeepRatio` drops any detection alike. A graph without ``score`` is left
    unchanged.

    Args:
        max_fraction (float): the largest fraction dropped, in ``[0, 1]``.
        seed (int, optional): seed of this transform's own generator.
    """

    def __init__(self, max_fraction: float, seed: Optional[int] = None):
        if not (0.0 <= float(max_fraction) <= 1.0):
            raise ValueError(f"DropLowScores max_fraction must be in [0, 1]; got "
                             f"{max_fraction}")
        self.max_fraction = float(max_fraction)
        self.seed = seed
        self.generator = _generator(seed)

    def forward(self, data: Data) -> Data:
        n = data.num_nodes or 0
        score = getattr(data, "score", None)
        if not n or score is None or self.max_fraction == 0:
            return data
        fraction = self.max_fraction * torch.rand((), generator=self.generator).item()
        return MaxObjects(_num_kept(n, 1.0 - fraction), by="score")(data)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(max_fraction={self.max_fraction}, seed={self.seed})"


class MaxObjects(BaseTransform):
    r"""Keeps at most ``n`` detections per graph: the ``n`` with the largest box
    area :math:`w·h` (``by="area"``, default) or the highest ``score``
    (``by="score"``). Ties go to the earlier node; the kept nodes stay in their
    original order.

    Args:
        n (int): the most nodes a graph keeps (``>= 0``).
        by (str): ``"area"`` or ``"score"``.
    """

    def __init__(self, n: int, by: str = "area"):
        if int(n) < 0:
            raise ValueError(f"MaxObjects n must be >= 0; got {n}")
        if by not in ("area", "score"):
            raise ValueError(f"MaxObjects by= must be 'area' or 'score'; got {by!r}")
        self.n = int(n)
        self.by = by

    def forward(self, data: Data) -> Data:
        num = data.num_nodes or 0
        if num <= self.n:
            return data
        if self.by == "score":
            if getattr(data, "score", None) is None:
                raise ValueError("MaxObjects(by='score') needs data.score")
            key = data.score.detach().float().cpu()
        else:
            key = (data.x[:, 2] * data.x[:, 3]).detach().float().cpu()
        order = torch.sort(-key, stable=True).indices[:self.n]
        return select_nodes(data, order.sort().values)

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(n={self.n}, by={self.by!r})"


class BoxJitter(BaseTransform):
    r"""Adds Gaussian noise to the boxes,
    :math:`(c_x, c_y, w, h) \leftarrow (c_x, c_y, w, h) + \sigma\,\boldsymbol{\epsilon}`,
    :math:`\boldsymbol{\epsilon} \sim \mathcal{N}(0, I)`, in normalised image units
    (or, with ``relative=True``, scaled by the box: :math:`\sigma w` for
    :math:`c_x, w` and :math:`\sigma h` for :math:`c_y, h`). Sizes are floored at
    0 and the box is then clipped to the image; the class column and every other
    attribute are unchanged.

    Args:
        sigma (float): noise standard deviation (``>= 0``).
        relative (bool): scale the noise by the box size. (default: ``False``)
        seed (int, optional): seed of this transform's own generator.
    """

    def __init__(self, sigma: float, relative: bool = False, seed: Optional[int] = None):
        if not 0 <= float(sigma) < math.inf:
            raise ValueError(f"BoxJitter sigma must be finite and >= 0; got {sigma}")
        self.sigma = float(sigma)
        self.relative = bool(relative)
        self.seed = seed
        self.generator = _generator(seed)

    def forward(self, data: Data) -> Data:
        n = data.num_nodes or 0
        if n == 0 or self.sigma == 0:
            return data
        x = data.x
        noise = torch.randn((n, 4), generator=self.generator).to(x.device, x.dtype) * self.sigma
        box = x[:, BOX_COLUMNS]
        if self.relative:
            noise = noise * box[:, [2, 3, 2, 3]]
        box = box + noise
        half = box[:, 2:].clamp(min=0) / 2
        lo = (box[:, :2] - half).clamp(0, 1)
        hi = (box[:, :2] + half).clamp(0, 1)
        hi = torch.maximum(hi, lo)
        box = torch.cat([(lo + hi) / 2, hi - lo], dim=1)
        data.x = torch.cat([box, x[:, CLASS_COLUMN:]], dim=1)
        return data

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(sigma={self.sigma}, relative={self.relative}, "
                f"seed={self.seed})")


def _append_nodes(data: Data, source: Tensor) -> Data:
    """``data`` with copies of its nodes ``source`` appended (every per-node
    attribute copied, as :func:`select_nodes` selects them); the copies have no
    edges (``select_nodes`` cannot repeat a node: it relabels the edges)."""
    n = data.num_nodes or 0
    out = copy.copy(data)  # the graph-level keys, edges included, stay as they are
    _take_nodes(data, out, torch.cat([torch.arange(n), source.long()]))
    out.num_nodes = n + int(source.numel())
    return out


class FalseDetections(BaseTransform):
    r"""Adds false detections to each graph, of the two kinds that a detector makes
    on frames unlike its training frames and seldom on those frames themselves:

    * **background**: a box of the graph moved to a random place (same size and
      class, centre uniform over the positions that keep it inside the image);
    * **confusion**: a box of the graph given the class (id and name) of another
      node of a different class; in a graph of one class it is a background box.

    A graph of ``n`` nodes gets :math:`m = \lfloor r\,n + u \rfloor` new nodes,
    :math:`u \sim U(0, 1)` (:math:`r\,n` on average), each kind with probability
    1/2. A new node copies every attribute of a random node of the graph (its
    ``score`` among them) before its box or class is changed; new nodes come after
    the original ones and have no edges. Empty graphs pass through unchanged.

    With ``score="low"`` a new node's ``score`` is drawn instead uniformly between the
    graph's lowest and median scores: where a detector's false detections score
    (below most of its right ones), so that a model that reads the score
    (``ObjectRelationGraph(score_feature=True)``) can learn to discount them.

    Args:
        ratio (float): false detections added per detection, on average (``>= 0``).
        score (str): the new nodes' ``score``: ``"copy"`` (that of the node copied)
            or ``"low"``. (default: ``"copy"``)
        seed (int, optional): seed of this transform's own generator.
    """

    SCORES = ("copy", "low")

    def __init__(self, ratio: float, score: str = "copy", seed: Optional[int] = None):
        if not 0 <= float(ratio) < math.inf:
            raise ValueError(f"FalseDetections ratio must be finite and >= 0; got {ratio}")
        if score not in self.SCORES:
            raise ValueError(f"FalseDetections score must be one of {self.SCORES}; "
                             f"got {score!r}")
        self.ratio = float(ratio)
        self.score = score
        self.seed = seed
        self.generator = _generator(seed)

    def forward(self, data: Data) -> Data:
        n = data.num_nodes or 0
        if n == 0 or self.ratio == 0:
            return data
        g = self.generator
        m = int(math.floor(self.ratio * n + torch.rand((), generator=g).item()))
        if m == 0:
            return data
        source = torch.randint(n, (m,), generator=g)
        out = _append_nodes(data, source)
        x = out.x[n:].clone()
        cls = class_ids(data.x).cpu()
        # confusion: the class of a random node among those of another class
        donor = torch.randint(n, (m, n), generator=g)
        other = cls[donor] != cls[source][:, None]
        has_other = other.any(dim=1)
        confused = (torch.rand(m, generator=g) < 0.5) & has_other
        pick = donor.gather(1, other.long().argmax(dim=1, keepdim=True)).squeeze(1)
        dev = x.device
        x[confused.to(dev), CLASS_COLUMN] = data.x[pick[confused].to(dev), CLASS_COLUMN]
        names = getattr(data, "class_names", None)
        if isinstance(names, (list, tuple)) and len(names) == n:
            new_names = list(out.class_names)
            for i in confused.nonzero().flatten().tolist():
                new_names[n + i] = names[int(pick[i])]
            out.class_names = type(names)(new_names)
        # background: the box's centre anywhere that keeps it inside [0, 1]
        moved = (~confused).to(dev)
        size = x[moved][:, 2:4].clamp(0, 1)
        u = torch.rand(size.shape, generator=g).to(dev, x.dtype)
        x[moved, 0:2] = size / 2 + u * (1 - size)
        out.x = torch.cat([data.x, x])
        if self.score == "low":
            score = getattr(data, "score", None)
            out.score = torch.cat([score, self._low_scores(score, m)])
        return out

    def _low_scores(self, score: Optional[Tensor], m: int) -> Tensor:
        """``m`` scores uniform between the lowest and the median of ``score``."""
        if score is None:
            raise ValueError("FalseDetections(score='low') needs data.score")
        s = score.detach().float()
        lo, mid = s.min(), torch.quantile(s, 0.5)  # the mean of the middle two of an even count
        u = torch.rand(m, generator=self.generator).to(s.device)
        return (lo + u * (mid - lo)).to(score.dtype)

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(ratio={self.ratio}, score={self.score!r}, "
                f"seed={self.seed})")


class PixelBoxes(BaseTransform):
    r"""Scales the normalised box columns of ``x`` (``cx, cy, w, h``, the first four)
    by the graph's ``image_size = (width, height)``: :math:`(c_x W, c_y H, w W, h H)`,
    boxes in pixels of the detection image, clipped to it as the detections are
    (:func:`~org_pyg.data.load_npz` clips on reading). The class column and every
    other attribute are unchanged; the input graph is not modified.

    This is not exactly what the authors' code feeds the network: theirs is
    ``[cy, cx, h, w, class]`` (centre and size swapped to y first), in pixels of a
    frame stretched to 341 px wide on 7-Scenes and RobotCar (RIO10: 455 px tall),
    and unclipped. Here the order stays ``cx, cy, w, h`` and the frame is the
    detection image's own size.

    Apply it after every transform that works in normalised units
    (:class:`BoxJitter` clips to ``[0, 1]``). Training selects it with
    ``dataset.box_units: pixels``.

    Raises:
        ValueError: for a graph with nodes but no ``image_size``, or one that is
            not two positive numbers.
    """

    def forward(self, data: Data) -> Data:
        x = getattr(data, "x", None)
        if x is None or x.numel() == 0:
            return data
        size = getattr(data, "image_size", None)
        if size is None:
            raise ValueError("PixelBoxes: the graph has no 'image_size' (width, height) to "
                             "scale its boxes by")
        try:
            w, h = (float(v) for v in size)
        except (TypeError, ValueError):
            raise ValueError(f"PixelBoxes: 'image_size' must be (width, height), got "
                             f"{size!r}") from None
        if not (w > 0 and h > 0):
            raise ValueError(f"PixelBoxes: 'image_size' must be positive (width, height), "
                             f"got {size!r}")
        out = copy.copy(data)  # shallow: the other attributes are shared, not converted
        out.x = torch.cat([x[:, BOX_COLUMNS] * x.new_tensor([w, h, w, h]), x[:, CLASS_COLUMN:]],
                          dim=1)
        return out
