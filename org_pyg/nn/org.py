r"""The Object Relation Graph module: detections of each image → one feature vector."""
from __future__ import annotations

from typing import Callable, List, Optional, Sequence, Union

import torch
from torch import Tensor
from torch_geometric.data import Data

from .blocks import ActSpec, NormSpec, LinearBlock, float_input, param_dtype
from .conv import ObjectRelationConv
from .encoder import DetectionEncoder
from .knn import NeighborTable, knn_table
from .pool import _max_mean_pool, check_graph_count, graph_sizes

ConvFactory = Callable[[int, int], torch.nn.Module]


class ObjectRelationGraph(torch.nn.Module):
    r"""The ORG network of "Objects Matter" (Qiao et al.): per graph,

    .. math::
        \mathbf{x}^0 &= \mathrm{enc}(\mathbf{o}), \qquad
        \mathbf{x}^{l} = \mathrm{conv}_l(\mathbf{x}^{l-1}, \mathcal{G}^{l-1}),
        \quad l = 1..L \\
        \mathbf{x}^a_i &= \sigma(\mathrm{N}(\mathbf{W}_a[\mathbf{x}^1_i \| \dots \|
        \mathbf{x}^L_i])) \\
        \mathbf{x}_g &= \sigma(\mathrm{N}(\mathbf{W}_g[\max_i \mathbf{x}^a_i \,\|\,
        \mathrm{mean}_i \mathbf{x}^a_i]))

    where :math:`\mathcal{G}^{l}` is the kNN graph of :math:`\mathbf{x}^{l}`
    (``dynamic=True``) or of :math:`\mathbf{x}^0` for every layer (``dynamic=False``).
    With no layers (``channels=()``) the fuse layer sees :math:`\mathbf{x}^0`.
    A graph with no nodes gets an all-zero row and takes no part in the norm's
    batch statistics.

    Args:
        in_channels (int): node input width. (default: ``5``: box and class id)
        channels (sequence of int): widths of the relation layers.
            (default: ``(64, 64, 128, 256)``)
        fuse_channels (int): width :math:`d_a` of the fused node feature. (default: ``1024``)
        out_channels (int): width :math:`d_g` of the graph feature. (default: ``1024``)
        k (int): neighbours per node. (default: ``5``)
        aggr (str, optional): neighbour aggregation of the built-in relation layer,
            ``"max"``, ``"sum"`` or ``"mean"``. (default: ``"max"``) A custom ``conv``
            aggregates by itself, so giving ``aggr`` beside it is a :class:`ValueError`.
        dynamic (bool): rebuild the kNN graph at every layer. (default: ``True``)
        encoder (Module, optional): input encoder with an ``out_channels``
            attribute; default a :class:`DetectionEncoder` with scalar class ids.
            ``False`` feeds the inputs to the first layer unchanged.
        encoder_channels (int): width of the default encoder. (default: ``64``)
        class_encoding (str): class encoding of the default encoder: ``"scalar"``
            (the paper), ``"embedding"`` or ``"onehot"`` (see :class:`DetectionEncoder`).
        num_classes (int, optional): number of classes, for ``"embedding"`` / ``"onehot"``.
        conv (callable, optional): ``conv(in_channels, out_channels)`` building a
            layer to use instead of :class:`ObjectRelationConv`; it is called as
            ``layer(x, edge_index)`` on the kNN graph (e.g. ``GATConv``).
        norm, act, act_kwargs: norm and activation of every block.
        loop (bool): count each node among its neighbours. (default: ``True``)
        knn_backend (str): see :func:`~org_pyg.nn.knn_graph`.
        score_feature (bool): insert each detection's score before its class id, so
            the encoder reads :math:`F_{in} + 1` columns: ``score`` of the input
            ``Batch``, or the ``score`` argument with a tensor ``x``. The paper
            drops the score; a detector's false detections score lower than its
            true ones. (default: ``False``)
        check_inputs (bool): check that ``x`` holds no NaN or infinite value at every
            call, raising a :class:`ValueError` that names the node and its graph;
            off by default (it costs a pass over ``x`` and a device sync). It is a
            runtime check, not a setting of the architecture: it is not part of
            :class:`~org_pyg.nn.ORGConfig`, and may be switched on an existing
            module, ``org.check_inputs = True``. Without it a NaN node gives NaN in
            its graph's output, and in training mode in the whole batch's and the
            norms' running statistics (docs/layers.md, "NaN and infinite inputs").

    Shapes:
        - **input:** a :class:`~torch_geometric.data.Batch` (or ``Data``) with
          ``x`` :math:`(N, F_{in})`; or ``x``, ``batch`` :math:`(N)` and ``num_graphs``
        - **output:** :math:`(B, F_{out})`

    Integer ``x`` is converted to the parameters' dtype; a float64 ``x`` with float32
    parameters is a :class:`ValueError` that says to pass ``x.float()`` or convert the
    module with ``.double()`` (:func:`~org_pyg.nn.blocks.float_input`). A
    ``num_graphs`` smaller than ``batch`` needs is a :class:`ValueError`.
    """

    def __init__(self, in_channels: int = 5, channels: Sequence[int] = (64, 64, 128, 256),
                 fuse_channels: int = 1024, out_channels: int = 1024, k: int = 5,
                 aggr: Optional[str] = None, dynamic: bool = True,
                 encoder: Union[torch.nn.Module, None, bool] = None,
                 encoder_channels: int = 64, class_encoding: str = "scalar",
                 num_classes: Optional[int] = None, conv: Optional[ConvFactory] = None,
                 norm: NormSpec = "batch_norm", act: ActSpec = "leaky_relu",
                 act_kwargs: Optional[dict] = None, loop: bool = True,
                 knn_backend: str = "auto", check_inputs: bool = False,
                 score_feature: bool = False):
        super().__init__()
        self.score_feature = bool(score_feature)
        self.check_inputs = bool(check_inputs)
        if conv is not None and aggr is not None:
            raise ValueError(f"aggr={aggr!r} applies to the built-in ObjectRelationConv only; "
                             f"a custom conv aggregates by itself (drop aggr, or build the "
                             f"aggregation into conv)")
        if conv is None and aggr is None:
            aggr = "max"  # a custom conv keeps aggr None: it aggregates by itself
        self.in_channels = in_channels
        self.channels = tuple(int(c) for c in channels)
        self.fuse_channels = fuse_channels
        self.out_channels = out_channels
        self.k = k
        self.aggr = aggr
        self.dynamic = dynamic
        self.loop = loop
        self.knn_backend = knn_backend

        if encoder is None:
            encoder = DetectionEncoder(in_channels + self.score_feature, encoder_channels,
                                       class_encoding=class_encoding, num_classes=num_classes,
                                       act=act,
                                       act_kwargs=act_kwargs)
        self.encoder = encoder if isinstance(encoder, torch.nn.Module) else None
        width = (self.encoder.out_channels if self.encoder is not None
                 else in_channels + self.score_feature)

        self.convs = torch.nn.ModuleList()
        for c in self.channels:
            if conv is None:
                layer = ObjectRelationConv(width, c, k=k, aggr=aggr, act=act,
                                           act_kwargs=act_kwargs, norm=norm, loop=loop,
                                           knn_backend=knn_backend)
            else:
                layer = conv(width, c)
            self.convs.append(layer)
            width = c
        concat = sum(self.channels) if self.channels else width
        self.fuse = LinearBlock(concat, fuse_channels, norm=norm, act=act, act_kwargs=act_kwargs)
        self.head = LinearBlock(2 * fuse_channels, out_channels, norm=norm, act=act,
                                act_kwargs=act_kwargs)

    @classmethod
    def from_config(cls, config, **modules) -> "ObjectRelationGraph":
        r"""Builds the module from an :class:`~org_pyg.nn.ORGConfig` (or a mapping of
        its fields, or ``None`` for the defaults), validated first.

        Args:
            config (ORGConfig or dict, optional): the settings.
            **modules: the arguments a config cannot hold: ``encoder``, ``conv``,
                ``norm``, ``act``, ``act_kwargs``, and the runtime ``check_inputs``.
                With ``conv``, ``config.aggr`` must keep its default (``"max"``): a
                custom layer aggregates by itself.

        Raises:
            ValueError: naming the config field (``org.k: expected an int >= 1, got 0``).
        """
        from .config import ORGConfig

        cfg = ORGConfig.coerce(config)
        allowed = {"encoder", "conv", "norm", "act", "act_kwargs", "check_inputs"}
        extra = sorted(set(modules) - allowed)
        if extra:
            raise TypeError(f"from_config: unexpected arguments {extra}; settings go in the "
                            f"ORGConfig, and only {sorted(allowed)} beside it")
        kwargs = cfg.kwargs()
        if modules.get("conv") is not None:
            if cfg.aggr != "max":
                raise ValueError(f"org.aggr: {cfg.aggr!r} applies to the built-in "
                                 f"ObjectRelationConv only; a custom conv aggregates by "
                                 f"itself")
            kwargs.pop("aggr")
        return cls(**kwargs, **modules)

    def reset_parameters(self) -> None:
        for module in [self.encoder, *self.convs, self.fuse, self.head]:
            if module is not None and hasattr(module, "reset_parameters"):
                module.reset_parameters()

    def _conv(self, layer: torch.nn.Module, x: Tensor, batch: Tensor, graph) -> Tensor:
        if isinstance(layer, ObjectRelationConv):
            return layer(x, batch, edge_index=graph)
        if graph is None:
            graph = self._neighbors(x, batch)
        return layer(x, graph.to_edge_index())

    def _neighbors(self, x: Tensor, batch: Tensor) -> NeighborTable:
        # k columns under torch.compile: a shape that does not depend on the data
        return knn_table(x, None, self.k, batch, loop=self.loop, backend=self.knn_backend,
                         pad=torch.compiler.is_compiling())

    def relation_features(self, x: Tensor, batch: Optional[Tensor] = None) -> List[Tensor]:
        """The encoder output followed by each relation layer's output,
        :math:`[\\mathbf{x}^0, \\mathbf{x}^1, \\dots, \\mathbf{x}^L]`, each ``[N, C_l]``."""
        if batch is None:
            batch = torch.zeros(x.size(0), dtype=torch.long, device=x.device)
        h = self.encoder(x) if self.encoder is not None else x
        graph = None
        if not self.dynamic and self.convs:
            graph = self._neighbors(h, batch)
        outs = [h]
        for layer in self.convs:
            h = self._conv(layer, h, batch, graph)
            outs.append(h)
        return outs

    def node_features(self, x: Tensor, batch: Optional[Tensor] = None) -> Tensor:
        """Fused per-node features :math:`\\mathbf{x}^a` of shape ``[N, fuse_channels]``."""
        levels = self.relation_features(x, batch)
        return self.fuse(torch.cat(levels[1:], dim=-1) if len(levels) > 1 else levels[0])

    def forward(self, x: Union[Tensor, Data], batch: Optional[Tensor] = None,
                num_graphs: Optional[int] = None, score: Optional[Tensor] = None) -> Tensor:
        if isinstance(x, Data):
            data = x
            x, batch = data.x, getattr(data, "batch", None)
            num_graphs = data.num_graphs if batch is not None else 1
            if score is None:
                score = getattr(data, "score", None)
        if x is None:
            raise ValueError("the graph batch has no node features 'x'")
        x = float_input(x, param_dtype(self), type(self).__name__)
        if x.dim() != 2 or x.size(1) != self.in_channels:
            raise ValueError(f"x must have shape [num_nodes, {self.in_channels}], "
                             f"got {tuple(x.shape)}")
        if batch is None:
            batch = torch.zeros(x.size(0), dtype=torch.long, device=x.device)
        if num_graphs is None:
            num_graphs = int(batch.max()) + 1 if batch.numel() else 1
        else:
            num_graphs = check_graph_count(batch, num_graphs, type(self).__name__,
                                           "num_graphs", x.size(0))
        if self.check_inputs:
            self._check_finite(x, batch)
        if self.score_feature:
            x = self._with_score(x, score)
        if x.size(0) == 0:  # the dtype the head would give (autocast's, if on)
            dtype = (torch.get_autocast_dtype(x.device.type)
                     if torch.is_autocast_enabled(x.device.type) else x.dtype)
            return x.new_zeros(num_graphs, self.out_channels, dtype=dtype)
        h = self.node_features(x, batch)
        # The mean sums up to thousands of nodes, so bf16 / fp16 features are summed
        # in float32 (the max is exact in any dtype).
        top, mean = _max_mean_pool(h, batch, num_graphs)
        pooled = torch.cat([top, mean], dim=-1)
        nonempty = graph_sizes(batch, num_graphs) > 0
        if torch.compiler.is_compiling():  # the same without a sync or indexing
            rows = self.head.post(self.head.linear(pooled), nonempty)
            return rows.masked_fill(~nonempty[:, None], 0.0)
        if bool(nonempty.all()):
            return self.head(pooled)
        # The linear map runs on every row (an empty graph's zeros cost nothing and
        # keep the matmul's shape that of the batch, which the bf16 kernels tile far
        # better than an odd row count); its norm and activation see real graphs only.
        rows = self.head.post(self.head.linear(pooled)[nonempty])
        out = rows.new_zeros(num_graphs, self.out_channels)
        out[nonempty] = rows
        return out

    def _check_finite(self, x: Tensor, batch: Tensor) -> None:
        """``check_inputs``: a ValueError naming the first node of ``x`` with a NaN or
        infinite value, its graph and its position in the graph."""
        bad = ~torch.isfinite(x)
        if not bool(bad.any()):
            return
        rows = bad.any(dim=1).nonzero().flatten()
        node = int(rows[0])
        column = int(bad[node].nonzero()[0])
        graph = int(batch[node])
        local = int((batch[:node] == graph).sum())
        more = f"; {rows.numel()} nodes in all" if rows.numel() > 1 else ""
        raise ValueError(f"{type(self).__name__}: x holds {x[node, column].item()} at node "
                         f"{node} (node {local} of graph {graph}), column {column}{more}; "
                         f"node features must be finite")

    def _with_score(self, x: Tensor, score: Optional[Tensor]) -> Tensor:
        """``x`` with ``score`` inserted before its last (class) column."""
        if score is None:
            raise ValueError(f"{type(self).__name__}: score_feature=True needs each "
                             f"detection's score (the graph's 'score', or score=)")
        if score.shape != (x.size(0),):
            raise ValueError(f"{type(self).__name__}: score must have shape "
                             f"[{x.size(0)}], got {tuple(score.shape)}")
        if self.check_inputs and not bool(torch.isfinite(score).all()):
            node = int((~torch.isfinite(score)).nonzero()[0])
            raise ValueError(f"{type(self).__name__}: score holds {score[node].item()} at "
                             f"node {node}; scores must be finite")
        return torch.cat([x[:, :-1], score.to(x.dtype).unsqueeze(-1), x[:, -1:]], dim=-1)

    def __repr__(self) -> str:
        conv = self.convs[0].__class__.__name__ if len(self.convs) else None
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"channels={self.channels}, fuse_channels={self.fuse_channels}, "
                f"k={self.k}, aggr={self.aggr!r}, dynamic={self.dynamic}, conv={conv})")
