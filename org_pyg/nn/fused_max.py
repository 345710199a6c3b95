r"""The fast path of :class:`~org_pyg.nn.ObjectRelationConv`: for max aggregation, a
per-channel batch norm and a (leaky) ReLU, everything after the layer's matmul in
one autograd function.

With the per-node terms :math:`c_i, n_j` of the linear map (messages
:math:`m_{ij} = c_i + n_j`), a per-channel affine norm :math:`y = s\,m + t` and a
non-decreasing activation :math:`\sigma`,

.. math::
    \max_{j} \sigma(s(c_i + n_j) + t) = \sigma\big(s\,p_i + t\big), \qquad
    p_i = c_i + \max_j n_j \quad (s \ge 0;\ \text{a min where } s < 0)

and the norm's statistics over all edges come from node-level sums. One pass over
the neighbour slots finds the max, the neighbour attaining it and the neighbour sums
:math:`S_i = \sum_{j \in \mathcal{N}(i)} n_j` together; the moments, the affine map
and the activation follow. The backward pass writes the gradients of :math:`c` and
:math:`n` with one row scatter per slot and one element scatter for the max: no
edge-sized tensor, no sparse matrix. Against the layer's general path (the
``[N, k, C]`` block of all messages, which ``torch.compile`` traces) it reads and
writes far fewer tensors, which is what a training step on small graphs spends its
time on (``benchmarks/layer_speed.py``, ``benchmarks/compile_speed.py``).

All arithmetic is in float32 for bf16 / fp16 input (float64 input stays float64),
with autocast off inside; the output has the input's dtype. The activation's
gradient is taken from the saved output, in its dtype (that of the incoming
gradient), and then widened: the backward pass recomputes nothing.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import once_differentiable

from ._autograd import FREE_BITS, apply, stats_dtype
from .knn import NeighborTable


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


def fused_slope(act: torch.nn.Module) -> Optional[float]:
    """The negative slope of an activation the fused path computes itself
    (LeakyReLU with slope >= 0, ReLU, Identity); ``None`` for any other."""
    if isinstance(act, torch.nn.LeakyReLU) and act.negative_slope >= 0:
        return float(act.negative_slope)
    if isinstance(act, torch.nn.ReLU):
        return 0.0
    if isinstance(act, torch.nn.Identity):
        return 1.0
    return None


class _Setting(NamedTuple):
    eps: float
    slope: float
    batch_stats: bool  # normalise with the edges' moments (else the given ones)
    num_edges: int
    padded: bool  # some rows have fewer than k neighbours
    empty: bool  # some rows have none
    free_bits: int  # zero low bits of the float32 values (see _packed_max)
    track: bool  # gradients wanted
    self_first: bool  # slot 0 of every row is the node itself (a kNN table with loop)


class _NeighborSum:
    """Sum over the real neighbours of the gathered slots, started by the second
    slot (one operation for the first two), the padding's copies of slot 0 left out
    through ``pad_weight`` (degree minus ``k - 1``)."""

    def __init__(self, first: Tensor, pad_weight: Optional[Tensor]):
        self.first, self.pad_weight, self.total = first, pad_weight, None

    def add(self, value: Tensor) -> None:
        if self.total is not None:
            self.total.add_(value)
        elif self.pad_weight is not None:
            self.total = torch.addcmul(value, self.first, self.pad_weight)
        else:
            self.total = self.first + value

    def result(self) -> Tensor:
        if self.total is not None:
            return self.total
        return self.first * self.pad_weight if self.pad_weight is not None else self.first.clone()


def _neighbor_max(values: Tensor, columns: Tensor, want_sum: bool, pad_weight,
                  setting: _Setting):
    """Max over the slots of ``columns`` [k, N] of the rows of ``values``, the
    neighbour attaining it (when tracked: ``(ids, True)``, int32 node ids, or
    ``(slots, False)``, uint8 / long slots) and the sum over the real neighbours
    (when asked)."""
    k, num_nodes = columns.shape
    if setting.track and setting.free_bits and values.dtype == torch.float32:
        if num_nodes <= 1 << setting.free_bits:
            # bf16 / fp16 numbers held in float32 carry a neighbour's node id in their
            # zero low bits: one float max per slot finds value and neighbour together
            # (ties go to some maximising neighbour)
            return _packed_max(values, columns, want_sum, pad_weight, setting, ids=True)
        if k <= 1 << setting.free_bits:
            return _packed_max(values, columns, want_sum, pad_weight, setting, ids=False)
    # slot 0 is the rows themselves in a kNN table with loop: no gather (a view that
    # nothing below changes in place unless k == 1)
    first = values if setting.self_first and k > 1 else values.index_select(0, columns[0])
    best = first
    total = _NeighborSum(best, pad_weight) if want_sum else None
    slot = None
    if setting.track:
        slot_dtype = values.dtype if k <= 256 else torch.float32
        slot = torch.zeros(best.shape, dtype=slot_dtype, device=best.device)
    for s in range(1, k):
        gathered = values.index_select(0, columns[s])
        if want_sum:
            total.add(gathered)
        candidate = torch.maximum(best, gathered)
        if setting.track:  # 1 where slot s is strictly larger, 0 where not
            step = (candidate - best).sign_()
            slot.addcmul_(step, slot.neg().add_(s))
        best = candidate
    total = total.result() if want_sum else None
    if slot is None:
        return best, None, total
    return best, (slot.to(torch.uint8 if k <= 256 else torch.long), False), total


def _packed_max(values: Tensor, columns: Tensor, want_sum: bool, pad_weight,
                setting: _Setting, ids: bool):
    """:func:`_neighbor_max` for float32 ``values`` whose lowest ``free_bits`` are zero:
    each candidate carries its node id (``ids``) or ``k - 1 - slot`` in those bits."""
    k = columns.size(0)
    low = (1 << setting.free_bits) - 1
    bits = values.view(torch.int32)
    tags = (columns.to(torch.int32).unsqueeze(-1).unbind(0) if ids else
            [k - 1 - s for s in range(k)])
    best, total = None, None
    for s in range(k):
        shared = s == 0 and setting.self_first  # the rows themselves, never changed
        candidate = bits if shared else bits.index_select(0, columns[s])
        if best is None:
            if want_sum:  # the sum reads the untagged first candidate later
                total = _NeighborSum(candidate.view(torch.float32), pad_weight)
            if ids or tags[s]:
                candidate = (candidate.bitwise_or(tags[s]) if want_sum or shared else
                             candidate.bitwise_or_(tags[s]))
            elif shared:
                candidate = candidate.clone()  # best changes in place below
            best = candidate.view(torch.float32)
            continue
        if want_sum:
            total.add(candidate.view(torch.float32))
        if ids or tags[s]:
            candidate.bitwise_or_(tags[s])
        torch.maximum(best, candidate.view(torch.float32), out=best)
    total = total.result() if want_sum else None
    keys = best.view(torch.int32)
    choice = keys.bitwise_and(low)
    if not ids:
        choice = choice.neg_().add_(k - 1).to(torch.uint8 if k <= 256 else torch.long)
    keys.bitwise_and_(~low)  # the value itself, in place
    return best, (choice, ids), total


class _RelationMax(torch.autograd.Function):
    r""":math:`\sigma(\mathrm{BN}(p))`, :math:`p_i = c_i + \max_j n_j`, from ``both =
    [c | n]`` :math:`(N, 2C)`; with ``batch_stats`` the norm uses the moments over the
    edges of :math:`c_i + n_j` and returns them (for the running statistics)."""

    cast_inputs = None  # the body casts once, to float32, with autocast off

    @staticmethod
    def forward(ctx, both: Tensor, weight: Tensor, bias: Tensor, index: Tensor,
                mask: Tensor, deg: Tensor, in_deg: Tensor, mean: Tensor, var: Tensor,
                setting: _Setting):
        with torch.autocast(both.device.type, enabled=False):
            return _RelationMax._forward(ctx, both, weight, bias, index, mask, deg, in_deg,
                                         mean, var, setting)

    @staticmethod
    def _forward(ctx, both, weight, bias, index, mask, deg, in_deg, mean, var, setting):
        dtype = stats_dtype(both.dtype)
        c_out = both.size(1) // 2
        values = both.to(dtype)
        center, neighbor = values[:, :c_out], values[:, c_out:]
        param_dtype = weight.dtype
        weight, bias = weight.to(dtype), bias.to(dtype)
        signed, sign = neighbor, None
        if bool((weight < 0).any()):  # negative scale: the max of those channels is a min
            sign = torch.where(weight < 0, -1.0, 1.0).to(dtype)
            signed = neighbor * sign
        k = index.size(1)
        columns = index.t().contiguous()
        pad_weight = (deg - (k - 1))[:, None] if setting.padded else None
        best, choice, total = _neighbor_max(signed, columns, setting.batch_stats,
                                            pad_weight, setting)
        choice, is_id = choice if choice is not None else (None, False)
        if sign is not None:
            best.mul_(sign)
            if total is not None:
                total.mul_(sign)
        e = float(setting.num_edges)
        c0 = n0 = None
        if setting.batch_stats:
            mean_n = (in_deg @ neighbor) / e
            mean = (deg @ center) / e + mean_n
            # Both terms are centred before squaring, which keeps the rounding of the
            # variance small unless |c| and |n| exceed the spread of m by ~1000x.
            c0 = center - (mean - mean_n)
            n0 = neighbor - mean_n
            s0 = total.addr_(deg, mean_n, alpha=-1.0)  # sum of n0 over each row's edges
            var = ((deg @ (c0 * c0)) + 2 * (c0 * s0).sum(0) + (in_deg @ (n0 * n0))) / e
            var = var.clamp_(min=0)
        else:
            mean, var, s0 = mean.to(dtype), var.to(dtype), None
        inv = torch.rsqrt(var + setting.eps)
        scale = weight * inv
        pre = best.add_(center)  # p = c + max n
        y = torch.addcmul(bias - mean * scale, pre, scale)
        out = F.leaky_relu(y, setting.slope) if setting.slope != 1.0 else y
        out = out.to(both.dtype)
        has_neighbor = None
        if setting.empty:
            has_neighbor = mask.any(1, keepdim=True)
            out = out.masked_fill_(~has_neighbor, 0.0)
        if setting.track:
            # the output's sign is the activation's input's (a slope >= 0 keeps it):
            # the backward pass takes the activation's gradient from it
            ctx.save_for_backward(index, mask, choice, pre, c0, n0, s0, deg, in_deg,
                                  weight, mean, inv, has_neighbor,
                                  out if setting.slope != 1.0 else None)
            ctx.setting, ctx.both_dtype, ctx.param_dtype = setting, both.dtype, param_dtype
            ctx.is_id = is_id
        if setting.batch_stats:
            mean_out, var_out = mean.detach().clone(), var.detach().clone()
            ctx.mark_non_differentiable(mean_out, var_out)
            return out, mean_out, var_out
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: Tensor, *unused):
        with torch.autocast(grad_out.device.type, enabled=False):
            return _RelationMax._backward(ctx, grad_out)

    @staticmethod
    def _backward(ctx, grad_out):
        (index, mask, choice, pre, c0, n0, s0, deg, in_deg, weight, mean, inv,
         has_neighbor, out) = ctx.saved_tensors
        setting = ctx.setting
        given = grad_out
        if out is not None:  # in the output's dtype, then float32
            grad_out = torch.ops.aten.leaky_relu_backward(grad_out, out, setting.slope, True)
        g = grad_out.to(pre.dtype)
        if g is given:
            g = g.clone()  # changed in place below
        if has_neighbor is not None:
            g.masked_fill_(~has_neighbor, 0.0)
        scale = weight * inv
        grad_bias = g.sum(0)
        centred = (g * pre).sum(0) - mean * grad_bias  # sum of g (p - mean)
        grad_weight = centred * inv
        grad_pre = g.mul_(scale)
        num_nodes, c_out = pre.shape
        k = index.size(1)
        # [N, C] the neighbour attaining each max
        chosen = choice.long() if ctx.is_id else index.gather(1, choice.long())
        if setting.batch_stats:
            e = float(setting.num_edges)
            grad_var = -0.5 * weight * inv * inv * centred * inv
            grad_mean = -scale * grad_bias
            alpha, beta = grad_var * (2.0 / e), grad_mean / e
            # d var / d n_j = 2/E (d_in_j n0_j + T0_j), T0_j the sum of c0 over the
            # edges into j; d mean / d n_j = d_in_j / E. (Scatters go to contiguous
            # tensors: into a column slice they run several times slower.)
            grad_neighbor = torch.addcmul(beta, n0, alpha).mul_(in_deg[:, None])
            grad_neighbor.scatter_add_(0, chosen, grad_pre)
            scaled = c0 * alpha
            # d var / d c_i = 2/E (d_i c0_i + S0_i); d mean / d c_i = d_i / E
            # (grad_pre is not needed any more: the centre's gradient takes its place)
            grad_center = grad_pre.addcmul_(s0, alpha).addcmul_(scaled, deg[:, None])
            grad_center.addr_(deg, beta)
            columns = index.t()
            for s in range(k):
                if s == 0 and setting.self_first:
                    grad_neighbor.add_(scaled)
                else:
                    grad_neighbor.index_add_(0, columns[s], scaled)
            if setting.padded:  # padding repeats slot 0: take its extra copies back
                rows = (deg < k).nonzero().squeeze(1)
                grad_neighbor.index_add_(0, columns[0].index_select(0, rows),
                                         scaled.index_select(0, rows)
                                         .mul_((deg.index_select(0, rows) - k)[:, None]))
        else:
            grad_center = grad_pre
            grad_neighbor = torch.zeros_like(grad_pre).scatter_add_(0, chosen, grad_pre)
        # [c | n] in the input's dtype, cast while copied
        grad_both = torch.empty(num_nodes, 2 * c_out, dtype=ctx.both_dtype, device=pre.device)
        grad_both[:, :c_out].copy_(grad_center)
        grad_both[:, c_out:].copy_(grad_neighbor)
        return (grad_both, grad_weight.to(ctx.param_dtype),
                grad_bias.to(ctx.param_dtype), None, None, None, None, None, None, None)


def relation_max(both: Tensor, table: NeighborTable, bn: torch.nn.BatchNorm1d,
                 slope: float, training: bool,
                 source_dtype: Optional[torch.dtype] = None) -> Tensor:
    r""":math:`\max_j \sigma(\mathrm{BN}(c_i + n_j))` over the rows of ``table`` for
    ``both = [c | n]``, a batch norm ``bn`` and a LeakyReLU of ``slope`` (0: ReLU, 1:
    none); zeros for rows without neighbours. In training mode with more than one
    edge the norm uses the edges' batch statistics and updates ``bn``'s running ones.

    Shapes:
        - **input:** ``both`` :math:`(N, 2C)`; ``table`` :math:`(N, k)`
        - **output:** :math:`(N, C)`, the dtype of ``both``

    ``source_dtype`` (bf16 / fp16) says that float32 ``both`` holds numbers of that
    dtype, which lets the max carry its slot in their unused low bits; bf16 / fp16
    ``both`` itself is computed on in float32.
    """
    mask = table.mask
    dtype = stats_dtype(both.dtype)
    deg = mask.sum(1)
    num_edges = int(deg.sum())
    deg = deg.to(dtype)
    batch_stats = training and num_edges > 1
    if num_edges == mask.numel():
        in_deg = torch.bincount(table.index.flatten(), minlength=both.size(0)).to(dtype)
    else:  # the real slots only
        in_deg = deg.new_zeros(both.size(0)).index_add_(0, table.index.flatten(),
                                                        mask.flatten().to(dtype))
    free_bits = FREE_BITS.get(source_dtype or both.dtype, 0)
    setting = _Setting(eps=float(bn.eps), slope=float(slope), batch_stats=batch_stats,
                       num_edges=num_edges, padded=num_edges < mask.numel(),
                       empty=bool((deg == 0).any()), free_bits=free_bits,
                       track=torch.is_grad_enabled() and (
                           both.requires_grad or bn.weight.requires_grad
                           or bn.bias.requires_grad),
                       self_first=torch.equal(table.index[:, 0], torch.arange(
                           both.size(0), device=both.device)))
    out = apply(_RelationMax, both, bn.weight, bn.bias, table.index, mask, deg,
                 in_deg, bn.running_mean, bn.running_var, setting)
    if not batch_stats:
        return out
    out, mean, var = out
    update_running_stats(bn, mean, var, num_edges)
    return out
