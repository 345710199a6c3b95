r"""EdgeConv-style layers on kNN graphs in feature space, without ``pyg-lib``."""
from __future__ import annotations

from typing import Callable, Optional, Tuple, Union

import torch
from torch import Tensor
from torch_geometric.nn.conv import MessagePassing
from torch_geometric.nn.inits import reset

from ._autograd import stats_dtype
from .blocks import (ActSpec, NormSpec, float_input, init_linear, make_act, make_norm,
                     norm_rows, normalize_with, param_dtype, plain_batch_norm)
from .fused_max import fused_slope, relation_max
from .knn import NeighborTable, knn, knn_table
from .linear import linear

PairTensor = Tuple[Tensor, Tensor]
_AGGRS = ("max", "sum", "add", "mean")
_MONOTONE = (torch.nn.Identity, torch.nn.ReLU, torch.nn.ReLU6, torch.nn.ELU, torch.nn.CELU,
             torch.nn.SELU, torch.nn.Sigmoid, torch.nn.Tanh, torch.nn.Softplus,
             torch.nn.Hardtanh, torch.nn.Hardsigmoid)


def is_monotone(act: torch.nn.Module) -> bool:
    """Whether ``act`` is non-decreasing, so that it commutes with a max."""
    if isinstance(act, torch.nn.LeakyReLU):
        return act.negative_slope >= 0
    return isinstance(act, _MONOTONE)


class ObjectRelationConv(MessagePassing):
    r"""The object relation layer of the ORG paper (an EdgeConv on a kNN graph):

    .. math::
        \mathbf{x}'_i = \bigoplus_{j \in \mathcal{N}_k(i)}
        \sigma\Big(\mathrm{N}\big(\mathbf{W}\,[\mathbf{x}_i \,\|\,
        \mathbf{x}_j - \mathbf{x}_i]\big)\Big)

    where :math:`\mathcal{N}_k(i)` are the :math:`k` nearest nodes of the same graph
    in feature space (node :math:`i` itself included when ``loop=True``), the norm
    :math:`\mathrm{N}` runs over all edges of the batch, and :math:`\bigoplus` is
    max, sum or mean. A node with no neighbours (``loop=False``, a single-node
    graph) gets zeros.

    Without ``edge_index`` the graph is built from ``x`` (dynamic graph); with one
    it is used as given (static graph). Two code paths give the same values:

    * fast path (``edge_index`` is ``None`` or a :class:`NeighborTable`): since
      :math:`\mathbf{W}[\mathbf{x}_i \| \mathbf{x}_j - \mathbf{x}_i] =
      (\mathbf{W}_1 - \mathbf{W}_2)\mathbf{x}_i + \mathbf{W}_2\mathbf{x}_j`, the
      matmul runs once per node; messages are gathered into a packed
      ``[N, k, C]`` block and reduced over the ``k`` axis.
    * reference path (``edge_index`` a ``[2, E]`` tensor): PyG's
      :meth:`propagate` on any graph.

    Args:
        in_channels (int): input width :math:`F_{in}`.
        out_channels (int): output width :math:`F_{out}`.
        k (int): neighbours per node. (default: ``5``)
        aggr (str): ``"max"``, ``"sum"`` (or ``"add"``) or ``"mean"``. (default: ``"max"``)
        act (str, optional): activation :math:`\sigma`. (default: ``"leaky_relu"``,
            negative slope 0.2)
        act_kwargs (dict, optional): activation arguments.
        norm (str, optional): ``"batch_norm"``, ``"layer_norm"`` or ``None``.
            The linear map has a bias only without norm. (default: ``"batch_norm"``)
        loop (bool): count each node among its own neighbours. (default: ``True``)
        cosine (bool): build the kNN graph with cosine distance. (default: ``False``)
        knn_backend (str): see :func:`~org_pyg.nn.knn_graph`. (default: ``"auto"``)

    Shapes:
        - **input:** node features :math:`(N, F_{in})`, batch vector :math:`(N)`
          (sorted, optional), ``edge_index`` :math:`(2, E)` or a
          :class:`NeighborTable` (optional)
        - **output:** node features :math:`(N, F_{out})`

    Integer ``x`` is converted to the parameters' dtype; a float64 ``x`` with float32
    parameters is a :class:`ValueError` (see :func:`~org_pyg.nn.blocks.float_input`).
    """

    def __init__(self, in_channels: int, out_channels: int, k: int = 5,
                 aggr: str = "max", *, act: ActSpec = "leaky_relu",
                 act_kwargs: Optional[dict] = None, norm: NormSpec = "batch_norm",
                 loop: bool = True, cosine: bool = False, knn_backend: str = "auto"):
        if aggr not in _AGGRS:
            raise ValueError(f"aggr must be one of {_AGGRS}, got {aggr!r}")
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be an integer >= 1, got {k!r}")
        aggr = "sum" if aggr == "add" else aggr
        super().__init__(aggr=aggr, flow="source_to_target")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.k = k
        self.loop = loop
        self.cosine = cosine
        self.knn_backend = knn_backend
        self.norm = make_norm(norm, out_channels)
        self.lin = torch.nn.Linear(2 * in_channels, out_channels, bias=self.norm is None)
        self.act = make_act(act, act_kwargs)
        #: the max path of eager mode: the hand-fused autograd function where it
        #: applies (``True``), else the tensor operations ``torch.compile`` traces
        self.fused = True
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        init_linear(self.lin)
        if self.norm is not None and hasattr(self.norm, "reset_parameters"):
            self.norm.reset_parameters()

    def neighbors(self, x: Tensor, batch: Optional[Tensor] = None) -> NeighborTable:
        """The kNN graph this layer builds from ``x``, as a :class:`NeighborTable`;
        pass it back as ``edge_index`` to reuse it (a static graph). Under
        ``torch.compile`` the table has exactly ``k`` columns (padding masked), so
        its shape does not depend on the data."""
        return knn_table(x, None, self.k, batch, loop=self.loop, cosine=self.cosine,
                         backend=self.knn_backend, pad=torch.compiler.is_compiling())

    def forward(self, x: Tensor, batch: Union[Tensor, NeighborTable, None] = None,
                edge_index: Union[Tensor, NeighborTable, None] = None) -> Tensor:
        """``conv(x, batch)`` builds the kNN graph of ``x`` (dynamic);
        ``conv(x, edge_index)``, as for PyG's ``EdgeConv``, or
        ``conv(x, batch, edge_index=...)`` uses the given ``[2, E]`` graph or
        :class:`NeighborTable` (static)."""
        if edge_index is None and (isinstance(batch, NeighborTable)
                                   or (isinstance(batch, Tensor) and batch.dim() == 2)):
            batch, edge_index = None, batch  # the PyG form: conv(x, edge_index)
        x = float_input(x, self.lin.weight.dtype, type(self).__name__)
        if x.dim() != 2 or x.size(1) != self.in_channels:
            raise ValueError(f"x must have shape [num_nodes, {self.in_channels}], "
                             f"got {tuple(x.shape)}")
        if isinstance(edge_index, Tensor):
            return self.propagate(edge_index, x=x)
        table = self.neighbors(x, batch) if edge_index is None else edge_index
        num_nodes, width = table.index.shape
        if num_nodes != x.size(0):
            raise ValueError(f"the neighbour table has {num_nodes} rows but x has "
                             f"{x.size(0)} nodes")
        if num_nodes == 0 or width == 0:
            return x.new_zeros(num_nodes, self.out_channels)
        w_i, w_d = self.lin.weight[:, :self.in_channels], self.lin.weight[:, self.in_channels:]
        # One matmul for both per-node terms: (W1 - W2) x_i and W2 x_j.
        both = linear(x, torch.cat([w_i - w_d, w_d], dim=0))
        bn = plain_batch_norm(self.norm)
        if self.aggr == "max" and is_monotone(self.act) and (bn is not None or self.norm is None):
            slope = fused_slope(self.act)
            if (self.fused and bn is not None and slope is not None
                    and not torch.compiler.is_compiling()):
                return relation_max(both, table, bn, slope, self.training)
            return self._identity_max(both, table, bn)
        return self._gathered(both, table)

    def message(self, x_i: Tensor, x_j: Tensor) -> Tensor:
        h = self.lin(torch.cat([x_i, x_j - x_i], dim=-1))
        if self.norm is not None:
            h = norm_rows(self.norm, h)
        return self.act(h)

    def _terms(self, both: Tensor) -> Tuple[Tensor, Tensor]:
        """The per-node terms ``c`` (bias included) and ``n`` of the matmul output
        ``both``, in float32 for a bf16 / fp16 ``both`` (under autocast)."""
        center, neighbor = both.to(stats_dtype(both.dtype)).split(self.out_channels, dim=1)
        if self.lin.bias is not None:
            center = center + self.lin.bias.to(center.dtype)
        return center, neighbor

    def _identity_max(self, both: Tensor, table: NeighborTable,
                      bn: Optional[torch.nn.BatchNorm1d]) -> Tensor:
        r"""The max path in tensor operations (what ``torch.compile`` traces): with a
        monotone activation and a per-channel batch norm of scale :math:`s` (or none),
        :math:`\max_j \sigma(\mathrm{BN}(c_i + n_j)) = \sigma(\mathrm{BN}(c_i +
        \epsilon \max_j \epsilon n_j))` (:math:`\epsilon = \mathrm{sign}(s)`),
        and the edges' moments come from per-node sums over the neighbours; the
        compiler fuses each gather into its reduction, so no ``[N, k, C]`` block is
        stored. Same values and statistics as :func:`~org_pyg.nn.fused_max.relation_max`;
        where several neighbours attain a max the gradient is shared among them
        (the fused function gives it to one)."""
        center, neighbor = self._terms(both)
        sign = (center.new_ones(()) if bn is None else
                torch.where(bn.weight < 0, -1.0, 1.0).to(center.dtype).detach())
        pre = center + self._neighbor_max(neighbor, table, sign)
        mean = var = count = None
        if bn is not None and bn.training:
            w = table.mask.to(center.dtype)
            deg = w.sum(1, keepdim=True)  # [N, 1]
            in_deg = torch.zeros_like(deg).index_add_(0, table.index.flatten(),
                                                      w.view(-1, 1))
            count = deg.sum().clamp(min=1)
            mean_c, mean_n = (deg * center).sum(0) / count, (in_deg * neighbor).sum(0) / count
            # centred terms (c0_i + n0_j = m_ij - mean) keep the float rounding small
            c0, n0 = center - mean_c, neighbor - mean_n
            s0 = (n0[table.index] * w[..., None]).sum(1)  # the compiler fuses the gather
            var = ((deg * c0 * c0 + 2 * c0 * s0).sum(0) + (in_deg * n0 * n0).sum(0)) / count
            mean, var, count = mean_c + mean_n, var.clamp(min=0), deg.sum()
        out = self.act(pre if bn is None else normalize_with(bn, pre, mean, var, count))
        return out.masked_fill(~table.mask.any(dim=1, keepdim=True), 0.0).to(both.dtype)

    @staticmethod
    def _neighbor_max(neighbor: Tensor, table: NeighborTable, sign: Tensor) -> Tensor:
        """:math:`\epsilon \max_j \epsilon n_j` over each row's table slots ``[N, C]``.
        Padded slots repeat a real neighbour: the max needs no mask, and their share
        of a tied gradient goes back to that neighbour. The amax's backward gathers
        rows of the table; picking the maximising slot instead (argmax, then a gather
        per element) reads and writes an ``[N, C]`` index, and the compiled training
        step is slower for it (``benchmarks/step_variants.py org gather_max``)."""
        return (neighbor * sign)[table.index].amax(dim=1) * sign

    def _gathered(self, both: Tensor, table: NeighborTable) -> Tensor:
        """The messages of every table slot as one ``[N, k, C]`` block, normed over
        the real ones, activated and reduced: tensor operations only, so it traces as
        one graph. Under autocast the bf16 / fp16 matmul output is worked on in
        float32 and the result returned in the matmul's dtype (the next layer's)."""
        num_nodes, width = table.index.shape
        c = self.out_channels
        center, neighbor = self._terms(both)
        msg = (center.unsqueeze(1) + neighbor[table.index]).reshape(-1, c)
        if self.norm is not None:  # over the real edges only
            msg = norm_rows(self.norm, msg, table.mask.reshape(-1))
        msg = self.act(msg).view(num_nodes, width, c)
        real = table.mask.unsqueeze(-1)
        if self.aggr == "max":
            out = msg.masked_fill(~real, float("-inf")).amax(dim=1)
            out = out.masked_fill(~table.mask.any(dim=1, keepdim=True), 0.0)
        else:
            out = msg.masked_fill(~real, 0.0).sum(dim=1)
            if self.aggr == "mean":
                out = out / table.mask.sum(dim=1, keepdim=True).clamp(min=1).to(out.dtype)
        return out.to(both.dtype)

    def __repr__(self) -> str:
        norm = None if self.norm is None else self.norm.__class__.__name__
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"k={self.k}, aggr={self.aggr!r}, norm={norm}, act={self.act}, "
                f"loop={self.loop})")


class DynamicEdgeConv(MessagePassing):
    r"""Drop-in replacement for :class:`torch_geometric.nn.DynamicEdgeConv` that
    works without ``pyg-lib``:

    .. math::
        \mathbf{x}'_i = \bigoplus_{j \in \mathcal{N}_k(i)}
        h_{\mathbf{\Theta}}(\mathbf{x}_i \,\|\, \mathbf{x}_j - \mathbf{x}_i)

    with :math:`\mathcal{N}_k(i)` the :math:`k` nearest nodes of ``x`` (node
    :math:`i` included), recomputed at every call.

    Args:
        nn (torch.nn.Module): maps ``[-1, 2 * in_channels]`` to ``[-1, out_channels]``.
        k (int): number of neighbours.
        aggr (str): ``"add"``, ``"mean"`` or ``"max"``. (default: ``"max"``)
        num_workers (int): CPU threads for the ``torch_cluster`` backend.
        knn_backend (str): see :func:`~org_pyg.nn.knn_graph`. (default: ``"auto"``)
        **kwargs: passed to :class:`~torch_geometric.nn.conv.MessagePassing`.

    Shapes:
        - **input:** node features :math:`(|\mathcal{V}|, F_{in})` or a pair
          :math:`((|\mathcal{V}_s|, F_{in}), (|\mathcal{V}_t|, F_{in}))`,
          batch vector :math:`(|\mathcal{V}|)` or a pair (optional)
        - **output:** :math:`(|\mathcal{V}|, F_{out})` or :math:`(|\mathcal{V}_t|, F_{out})`

    Integer ``x`` is converted to the dtype of ``nn``'s parameters (the default dtype
    when it has none); a float64 ``x`` with float32 parameters is a
    :class:`ValueError` (see :func:`~org_pyg.nn.blocks.float_input`).
    """

    def __init__(self, nn: Callable, k: int, aggr: str = "max", num_workers: int = 1,
                 knn_backend: str = "auto", **kwargs):
        super().__init__(aggr=aggr, flow="source_to_target", **kwargs)
        self.nn = nn
        self.k = k
        self.num_workers = num_workers
        self.knn_backend = knn_backend
        self.reset_parameters()

    def reset_parameters(self) -> None:
        super().reset_parameters()
        reset(self.nn)

    def forward(self, x: Union[Tensor, PairTensor],
                batch: Union[Tensor, None, Tuple[Optional[Tensor], Optional[Tensor]]] = None
                ) -> Tensor:
        dtype, owner = param_dtype(self.nn), type(self).__name__
        if isinstance(x, Tensor):
            x = float_input(x, dtype, owner)
            x = (x, x)
        else:
            x = (float_input(x[0], dtype, owner, "x[0]"), float_input(x[1], dtype, owner, "x[1]"))
        if x[0].dim() != 2:
            raise ValueError("Static graphs not supported in DynamicEdgeConv")
        b = (batch, batch) if not isinstance(batch, tuple) else batch
        edge_index = knn(x[0], x[1], self.k, b[0], b[1], num_workers=self.num_workers,
                         backend=self.knn_backend).flip([0])
        return self.propagate(edge_index, x=x, size=(x[0].size(0), x[1].size(0)))

    def message(self, x_i: Tensor, x_j: Tensor) -> Tensor:
        return self.nn(torch.cat([x_i, x_j - x_i], dim=-1))

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(nn={self.nn}, k={self.k})"
