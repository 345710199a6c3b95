r"""The fast path of :class:`~org_pyg.nn.ObjectRelationConv` for max aggregation.

With messages :math:`m_{ij} = c_i + n_j` (the per-node terms of the linear map), a
per-channel affine norm :math:`y = s\,m + t` and a non-decreasing activation
:math:`\sigma`,

.. math::
    \max_{j \in \mathcal{N}(i)} \sigma(s(c_i + n_j) + t) =
    \sigma\big(s(c_i + \max_{j} n_j) + t\big) \quad (s \ge 0)

and the same with a min for channels with :math:`s < 0`. So the layer needs, per
node and channel, only the selected neighbour value, and the norm's batch
statistics over all edges come from node-level sums. Both are custom autograd
functions: their backward passes touch ``[N, C]`` tensors only and they keep little
for backward (the neighbour table, a one-byte slot per node and channel).

Under autocast (:func:`torch.autocast`, bf16 or fp16) the neighbour max runs in the
low precision of its inputs (a max rounds nothing) and accumulates its gradient in
float32; the edge moments, the norm's affine map and the running statistics are
float32; the layer's output has the dtype of its per-node terms (bf16 / fp16 under
autocast, so activations stay in low precision between layers).
"""
from __future__ import annotations

import functools
from typing import Optional, Tuple

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from .knn import NeighborTable

_MONOTONE = (torch.nn.Identity, torch.nn.ReLU, torch.nn.ReLU6, torch.nn.ELU, torch.nn.CELU,
             torch.nn.SELU, torch.nn.Sigmoid, torch.nn.Tanh, torch.nn.Softplus,
             torch.nn.Hardtanh, torch.nn.Hardsigmoid)


def is_monotone(act: torch.nn.Module) -> bool:
    """Whether ``act`` is non-decreasing, so that it commutes with a max."""
    if isinstance(act, torch.nn.LeakyReLU):
        return act.negative_slope >= 0
    return isinstance(act, _MONOTONE)


def batch_norm_of(norm: Optional[torch.nn.Module]):
    """The ``BatchNorm1d`` behind ``norm``; ``None`` without norm; ``False`` for a
    norm that is not a plain per-channel batch norm."""
    if norm is None:
        return None
    module = getattr(norm, "module", norm)
    if (isinstance(module, torch.nn.BatchNorm1d) and module.affine
            and module.track_running_stats):
        return module
    return False


_LOW_PRECISION = (torch.float16, torch.bfloat16)


def stats_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype statistics are accumulated in: float32 for bf16 / fp16 inputs."""
    return torch.float32 if dtype in _LOW_PRECISION else dtype


@functools.lru_cache(maxsize=None)
def _on_device(function: type, device_type: str) -> type:
    """``function`` with its autocast behaviour declared for ``device_type``
    (:func:`torch.amp.custom_fwd` / :func:`torch.amp.custom_bwd`): inputs cast to
    ``function.cast_inputs`` (and autocast off inside) when autocast is on, else
    run as given; the backward pass sees the forward's autocast state."""
    fwd = torch.amp.custom_fwd(function.forward, device_type=device_type,
                               cast_inputs=function.cast_inputs)
    bwd = torch.amp.custom_bwd(function.backward, device_type=device_type)
    return type(f"{function.__name__}_{device_type}", (function,),
                {"forward": staticmethod(fwd), "backward": staticmethod(bwd)})


def _apply(function: type, *args):
    return _on_device(function, args[0].device.type).apply(*args)


def _max_and_slot_packed(values: Tensor, columns: Tensor, free_bits: int):
    """Max over the ``k`` rows of ``columns`` and a maximising slot, for float32
    ``values`` whose lowest ``free_bits`` mantissa bits are zero (bf16 or fp16
    numbers held in float32): each candidate carries ``k - 1 - slot`` in those bits,
    which orders distinct values as before, so one float max per slot finds value
    and slot together. Ties go to the first slot for positive values and to another
    maximising slot for negative ones."""
    k = columns.size(0)
    low = (1 << free_bits) - 1
    bits = values.view(torch.int32)
    best = bits.index_select(0, columns[0]).bitwise_or_(k - 1).view(torch.float32)
    for s in range(1, k):
        candidate = bits.index_select(0, columns[s])
        if k - 1 - s:
            candidate.bitwise_or_(k - 1 - s)
        torch.maximum(best, candidate.view(torch.float32), out=best)
    keys = best.view(torch.int32)
    slot = keys.bitwise_and(low).neg_().add_(k - 1)
    keys.bitwise_and_(~low)  # the value itself, in place
    return best, slot


#: Zero low mantissa bits of a float32 holding a number of this dtype.
FREE_BITS = {torch.bfloat16: 16, torch.float16: 13}


class _MaxNeighbor(torch.autograd.Function):
    r"""Per node and channel, :math:`\max_{j \in \mathcal{N}(i)} \epsilon\, n_j` times
    :math:`\epsilon` (:math:`\epsilon = \pm 1` per channel: a min where it is -1).
    The gradient goes to one maximising neighbour. It runs in the dtype of
    ``neighbor`` (under autocast: bf16 / fp16); the gradient is summed in float32."""

    cast_inputs = None  # a max is exact in any precision

    @staticmethod
    def forward(ctx, neighbor: Tensor, index: Tensor, sign: Optional[Tensor],
                free_bits: int = 0) -> Tensor:
        values = neighbor if sign is None else neighbor * sign
        columns = index.t().contiguous()  # [k, N]; padding repeats a real neighbour
        k = columns.size(0)
        track = ctx.needs_input_grad[0]
        if track and free_bits and values.dtype == torch.float32 and k <= 1 << free_bits:
            best, slot = _max_and_slot_packed(values, columns, free_bits)
        else:
            best = values.index_select(0, columns[0])
            if track:
                # The first slot attaining the max, in float arithmetic: it
                # vectorises, where comparisons into bool / integer tensors and
                # argmax over the neighbour axis run many times slower on CPU.
                # Slot numbers are exact in bf16 up to 256.
                slot_dtype = values.dtype if k <= 256 else torch.float32
                slot = torch.zeros(best.shape, dtype=slot_dtype, device=best.device)
            for s in range(1, k):  # one [N, C] pass per slot, nothing of size [N, k, C]
                candidate = torch.maximum(best, values.index_select(0, columns[s]))
                if track:  # 1 where slot s is strictly larger, 0 where not
                    step = (candidate - best).sign_()
                    slot.addcmul_(step, slot.neg().add_(s))
                best = candidate
        if track:
            ctx.save_for_backward(index, slot.to(torch.uint8 if k <= 256 else torch.long))
            ctx.num_nodes = neighbor.size(0)
        return best if sign is None else best.mul_(sign)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        index, slot = ctx.saved_tensors
        chosen = index.gather(1, slot.long())  # [N, C] neighbour node per channel
        dtype = stats_dtype(grad.dtype)  # a node chosen by many sums many gradients
        grad_neighbor = grad.new_zeros(ctx.num_nodes, grad.size(1), dtype=dtype)
        return grad_neighbor.scatter_add_(0, chosen, grad.to(dtype)), None, None, None


class _EdgeMoments(torch.autograd.Function):
    r"""Mean :math:`\mu` and biased variance over all edges of :math:`m_{ij} = c_i + n_j`.

    With :math:`d_i` the degree, :math:`d^{in}_j` the in-degree and
    :math:`S_i = \sum_{j \in \mathcal{N}(i)} n_j`, :math:`T_j = \sum_{i: j \in
    \mathcal{N}(i)} c_i`:
    :math:`\partial \sigma^2 / \partial c_i = \tfrac{2}{E}(d_i(c_i - \mu) + S_i)` and
    :math:`\partial \sigma^2 / \partial n_j = \tfrac{2}{E}(d^{in}_j(n_j - \mu) + T_j)`.
    Computed in the dtype of ``deg`` (float32 for bf16 / fp16 inputs; under
    autocast the inputs are cast to float32 and autocast is off inside).
    """

    cast_inputs = torch.float32  # batch statistics need float32 sums

    @staticmethod
    def forward(ctx, center: Tensor, neighbor: Tensor, adjacency: Tensor, deg: Tensor,
                in_deg: Tensor, num_edges: int) -> Tuple[Tensor, Tensor]:
        center, neighbor = center.to(deg.dtype), neighbor.to(deg.dtype)
        mean_n = (in_deg @ neighbor) / num_edges
        mean = (deg @ center) / num_edges + mean_n
        # Both terms are centred before squaring, which keeps the float32 rounding of
        # the variance small unless |c_i| and |n_j| exceed the spread of m by ~1000x.
        c0, n0 = center - (mean - mean_n), neighbor - mean_n  # c0_i + n0_j = m_ij - mean
        cross = (c0 * torch.sparse.mm(adjacency, n0)).sum(0)
        var = (deg @ (c0 * c0) + 2 * cross + in_deg @ (n0 * n0)) / num_edges
        ctx.save_for_backward(center, neighbor, mean, deg, in_deg)
        ctx.adjacency, ctx.num_edges = adjacency, num_edges
        return mean, var.clamp_(min=0)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_mean: Optional[Tensor], grad_var: Optional[Tensor]):
        center, neighbor, mean, deg, in_deg = ctx.saved_tensors
        adjacency, e = ctx.adjacency, float(ctx.num_edges)
        grad_mean = torch.zeros_like(mean) if grad_mean is None else grad_mean
        grad_var = torch.zeros_like(mean) if grad_var is None else grad_var
        s = torch.sparse.mm(adjacency, neighbor)
        t = torch.sparse.mm(adjacency.t(), center)
        g_c = deg[:, None] * (center - mean) + s
        g_n = in_deg[:, None] * (neighbor - mean) + t
        grad_center = g_c.mul_(grad_var * (2 / e)).add_(deg[:, None] * (grad_mean / e))
        grad_neighbor = g_n.mul_(grad_var * (2 / e)).add_(in_deg[:, None] * (grad_mean / e))
        return grad_center, grad_neighbor, None, None, None, None


def edge_moments(center: Tensor, neighbor: Tensor, table: NeighborTable,
                 num_edges: int) -> Tuple[Tensor, Tensor]:
    """Mean and biased variance ``[C]`` over the edges of ``table`` of
    :math:`c_i + n_j` (differentiable in ``center`` and ``neighbor``)."""
    rows = torch.arange(table.index.size(0), device=center.device)
    rows = rows[:, None].expand_as(table.index)[table.mask]
    cols = table.index[table.mask]
    dtype = stats_dtype(center.dtype)
    adjacency = torch.sparse_coo_tensor(torch.stack([rows, cols]),
                                        torch.ones(rows.numel(), dtype=dtype,
                                                   device=center.device),
                                        (center.size(0), neighbor.size(0)),
                                        check_invariants=False)
    deg = table.mask.sum(1).to(dtype)
    in_deg = torch.bincount(cols, minlength=neighbor.size(0)).to(dtype)
    return _apply(_EdgeMoments, center, neighbor, adjacency, deg, in_deg, num_edges)


def update_running_stats(bn: torch.nn.BatchNorm1d, mean: Tensor, var: Tensor,
                         count: int) -> None:
    """The running-statistics update of :class:`torch.nn.BatchNorm1d` (in the dtype
    of the running statistics, float32 under autocast)."""
    mean, var = mean.to(bn.running_mean.dtype), var.to(bn.running_var.dtype)
    with torch.no_grad():
        bn.num_batches_tracked.add_(1)
        momentum = bn.momentum
        if momentum is None:  # cumulative moving average
            momentum = 1.0 / float(bn.num_batches_tracked)
        bn.running_mean.lerp_(mean, momentum)
        bn.running_var.lerp_(var * (count / (count - 1)), momentum)


def max_of_monotone(center: Tensor, neighbor: Tensor, table: NeighborTable,
                    bn: Optional[torch.nn.BatchNorm1d], act: torch.nn.Module,
                    training: bool, source_dtype: Optional[torch.dtype] = None) -> Tensor:
    r""":math:`\max_j \sigma(\mathrm{BN}(c_i + n_j))` over the rows of ``table``
    (zeros for rows without neighbours), for a monotone ``act`` and a per-channel
    batch norm ``bn`` (or ``None``).

    Shapes:
        - **input:** ``center``, ``neighbor`` :math:`(N, C)`; ``table`` :math:`(N, k)`
        - **output:** :math:`(N, C)`, the dtype of ``center``

    ``source_dtype`` (bf16 / fp16) says that float32 ``neighbor`` values are
    numbers of that dtype (a low-precision matmul's output, cast up), which lets
    the max carry its slot in their unused low bits.
    """
    mask = table.mask
    num_edges = int(mask.sum())
    sign = None
    if bn is not None and bool((bn.weight < 0).any()):  # negative scale: a min is the max
        sign = torch.where(bn.weight < 0, -1.0, 1.0).to(neighbor.dtype).detach()
    free_bits = FREE_BITS.get(source_dtype, 0)
    out = center + _apply(_MaxNeighbor, neighbor, table.index, sign, free_bits)
    if bn is not None:
        if training and num_edges > 1:
            mean, var = edge_moments(center, neighbor, table, num_edges)
            update_running_stats(bn, mean.detach(), var.detach(), num_edges)
        else:  # eval, or a single edge: the running statistics, like PyG's BatchNorm
            mean, var = bn.running_mean, bn.running_var
        scale = bn.weight * torch.rsqrt(var + bn.eps)  # float32, like the parameters
        out = torch.addcmul(bn.bias - mean * scale, out, scale)
    out = act(out).to(center.dtype)
    if num_edges < mask.numel():
        has_neighbor = mask.any(1, keepdim=True)
        if not bool(has_neighbor.all()):
            out = out.masked_fill(~has_neighbor, 0.0)
    return out
