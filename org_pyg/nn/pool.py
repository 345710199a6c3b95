r"""Global pooling over the nodes of each graph, for sorted or unsorted batches."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

from ._autograd import FREE_BITS, apply, stats_dtype


def check_graph_count(batch: Tensor, size, owner: str, name: str = "size",
                      num_nodes: Optional[int] = None) -> int:
    """``size`` as the number of graphs of ``batch``: an int at least one more than
    its largest graph index.

    Raises:
        ValueError: naming ``owner`` and the argument ``name`` (``size``,
            ``num_graphs``) when ``size`` is smaller than the batch needs, or when
            ``batch`` is not a 1-D integer tensor (of ``num_nodes`` entries) of
            indices >= 0.
    """
    if isinstance(size, bool) or not isinstance(size, int) or size < 0:
        if isinstance(size, Tensor) and size.numel() == 1 and not size.is_floating_point():
            size = int(size)
        else:
            raise ValueError(f"{owner}: {name} must be an int >= 0, got {size!r}")
    if not isinstance(batch, Tensor) or batch.dim() != 1 or batch.is_floating_point() \
            or batch.dtype == torch.bool:
        raise ValueError(f"{owner}: batch must be a 1-D integer tensor of graph indices")
    if num_nodes is not None and batch.numel() != num_nodes:
        raise ValueError(f"{owner}: batch has {batch.numel()} entries but x has "
                         f"{num_nodes} nodes")
    if batch.numel() and not torch.compiler.is_compiling():  # a sync: eager only
        low, high = (int(v) for v in torch.aminmax(batch))
        if low < 0:
            raise ValueError(f"{owner}: batch holds the negative graph index {low}")
        if high >= size:
            raise ValueError(f"{owner}: {name}={size} but batch holds graph index {high} "
                             f"(needs {name} >= {high + 1})")
    return size


def graph_sizes(batch: Tensor, size: int) -> Tensor:
    """Nodes per graph ``[size]`` (long) of a ``batch`` vector whose indices are below
    ``size``: ``torch.bincount`` with a shape that does not depend on the data (it
    traces under ``torch.compile``)."""
    return torch.zeros(size, dtype=torch.long, device=batch.device).index_add_(
        0, batch, torch.ones_like(batch, dtype=torch.long))


def global_max_pool(x: Tensor, batch: Tensor, size: int) -> Tensor:
    r"""Per-graph, per-channel maximum :math:`\mathbf{r}_b = \max_{i \in b} \mathbf{x}_i`.

    Same values as :func:`torch_geometric.nn.global_max_pool`; the gradient goes
    to one maximising node per graph and channel (the one with the largest index
    on ties), so the backward pass is a ``[size, C]`` scatter instead of a pass
    over all nodes. Graphs without nodes give zeros.

    Shapes:
        - **input:** ``x`` :math:`(N, C)`, ``batch`` :math:`(N)`
        - **output:** :math:`(B, C)` with :math:`B` = ``size``

    Raises:
        ValueError: when ``size`` is smaller than the largest index of ``batch``
            plus one (not an index error, nor a device-side assert on CUDA).
    """
    size = check_graph_count(batch, size, "global_max_pool", num_nodes=x.size(0))
    return _max_pool(x, batch, size)


def _max_pool(x: Tensor, batch: Tensor, size: int,
              source_dtype: Optional[torch.dtype] = None) -> Tensor:
    """:func:`global_max_pool` without the checks. ``source_dtype`` (bf16 / fp16)
    says that float32 ``x`` holds numbers of that dtype, which lets the sorted path
    carry each candidate's slot in their unused low bits (ties of negative values
    then go to some maximising node)."""
    if torch.compiler.is_compiling():
        return _traced_max_pool(x, batch, size)
    if x.size(0) and bool((batch[1:] >= batch[:-1]).all()):
        counts = graph_sizes(batch, size)
        if size * int(counts.max()) <= 4 * x.size(0) + 4096:  # padding stays small
            return _max_pool_dense(x, batch, size, counts, source_dtype)
    channels = x.size(1)
    index = batch[:, None].expand(-1, channels)
    tracked = torch.is_grad_enabled() and x.requires_grad
    with torch.no_grad():
        # include_self=False leaves the zeros of graphs without nodes in place
        best = x.new_zeros(size, channels).scatter_reduce_(0, index, x.detach(), "amax",
                                                           include_self=False)
        if not tracked:
            return best
        hit = x.detach() == best[batch]
        # node indices as integers: a bf16 / fp16 index is not exact past 256 / 2048
        node = torch.arange(x.size(0), device=x.device)[:, None] * hit
        chosen = torch.zeros(size, channels, dtype=torch.long, device=x.device)
        chosen.scatter_reduce_(0, index, node, "amax", include_self=False)
    empty = graph_sizes(batch, size) == 0
    return x.gather(0, chosen).masked_fill(empty[:, None], 0.0)


def _traced_max_pool(x: Tensor, batch: Tensor, size: int) -> Tensor:
    """The max pool as one scatter-reduce (the form ``torch.compile`` traces: no sync,
    no data-dependent shape); on ties the gradient is shared among the maximising
    nodes."""
    index = batch[:, None].expand(-1, x.size(1))
    # include_self=True on a -inf start: inductor generates this reduction itself,
    # while include_self=False falls back to two aten scatters, several times slower
    top = x.new_full((size, x.size(1)), float("-inf")).scatter_reduce(0, index, x, "amax")
    return top.masked_fill((graph_sizes(batch, size) == 0)[:, None], 0.0)


def _max_pool_dense(x: Tensor, batch: Tensor, size: int, counts: Tensor,
                    source_dtype: Optional[torch.dtype] = None) -> Tensor:
    """:func:`_max_pool` for a sorted ``batch``, from each graph's nodes laid out in a
    ``[size, n_max]`` block, in reverse order so that the first maximising slot is
    the node with the largest index (the tie rule of the scatter version). It avoids
    the ``[N, C]`` integer passes of the scatter version, the larger part of its
    cost."""
    n_max = int(counts.max())
    end = torch.cumsum(counts, 0)  # one past each graph's last node
    empty = (counts == 0)[:, None]
    if n_max <= 64 and torch.is_grad_enabled() and x.requires_grad:
        # The neighbour max of the relation layers on a table of each graph's nodes
        # (padding repeats a node of the graph): one [size, C] pass per slot, where
        # torch.max with indices over a padded block is several times slower on CPU.
        slots = torch.minimum(torch.arange(n_max, device=x.device),
                              (counts - 1).clamp(min=0)[:, None])
        table = (end[:, None] - 1 - slots).clamp_(min=0)  # [size, n_max] node ids
        free_bits = FREE_BITS.get(source_dtype, 0) if x.dtype == torch.float32 else 0
        return apply(_MaxNeighbor, x, table, None, free_bits).masked_fill(empty, 0.0)
    num_nodes, channels = x.shape
    slot = end[batch] - 1 - torch.arange(num_nodes, device=x.device)  # reversed position
    dense = x.new_full((size, n_max, channels), float("-inf"))  # [size, n_max, C]
    dense[batch, slot] = x.detach()
    if not (torch.is_grad_enabled() and x.requires_grad):
        return dense.amax(dim=1).masked_fill_(empty, 0.0)
    chosen = (end[:, None] - 1 - dense.max(dim=1).indices).clamp_(min=0)  # [size, C]
    return x.gather(0, chosen).masked_fill(empty, 0.0)


def global_mean_pool(x: Tensor, batch: Tensor, size: int) -> Tensor:
    r"""Per-graph mean :math:`\mathbf{r}_b = \frac{1}{|b|}\sum_{i \in b} \mathbf{x}_i`;
    zeros for graphs without nodes.

    Shapes:
        - **input:** ``x`` :math:`(N, C)`, ``batch`` :math:`(N)`
        - **output:** :math:`(B, C)`

    Raises:
        ValueError: as :func:`global_max_pool`.
    """
    size = check_graph_count(batch, size, "global_mean_pool", num_nodes=x.size(0))
    return _mean_pool(x, batch, size)


def _mean_pool(x: Tensor, batch: Tensor, size: int) -> Tensor:
    """:func:`global_mean_pool` without the checks."""
    count = graph_sizes(batch, size).clamp(min=1).to(x.dtype)
    return x.new_zeros(size, x.size(1)).index_add(0, batch, x) / count[:, None]


class _MaxMeanLow(torch.autograd.Function):
    r"""Max and mean pooling of bf16 / fp16 ``x`` in one pass: the mean is summed in
    float32, and the max finds value and node together as one float max per element,
    each float32 copy of a node's value carrying the node's index in its zero low
    bits (ties go to some maximising node). The backward pass writes the gradient
    of ``x`` once, in ``x``'s dtype: the mean's share, and at each graph's
    maximising nodes the float32 sum of both shares, rounded once."""

    cast_inputs = None  # a max and a float32 sum of the given values

    @staticmethod
    def forward(ctx, x: Tensor, batch: Tensor, size: int, free_bits: int):
        num_nodes, channels = x.shape
        counts = graph_sizes(batch, size)
        wide = x.float()
        mean = wide.new_zeros(size, channels).index_add_(0, batch, wide)
        mean /= counts.clamp(min=1).to(mean.dtype)[:, None]
        nodes = torch.arange(num_nodes, dtype=torch.int32, device=x.device)[:, None]
        keys = wide.view(torch.int32).bitwise_or_(nodes).view(torch.float32)
        # zeros stay in place for graphs without nodes (include_self=False)
        best = keys.new_zeros(size, channels).scatter_reduce_(
            0, batch[:, None].expand(num_nodes, channels), keys, "amax", include_self=False)
        low = (1 << free_bits) - 1
        bits = best.view(torch.int32)
        chosen = bits.bitwise_and(low)
        bits.bitwise_and_(~low)  # the value itself, in place
        ctx.save_for_backward(batch, counts, chosen)
        ctx.dtype = x.dtype
        ctx.mark_non_differentiable(chosen)
        return best, mean

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_max: Optional[Tensor], grad_mean: Optional[Tensor]):
        batch, counts, chosen = ctx.saved_tensors
        size, channels = chosen.shape
        if grad_mean is None:
            share = chosen.new_zeros(size, channels, dtype=torch.float32)
        else:
            share = grad_mean.float() / counts.clamp(min=1).to(torch.float32)[:, None]
        grad = share.to(ctx.dtype).index_select(0, batch)
        if grad_max is not None:
            nonempty = counts > 0
            top = share + grad_max.float()
            # flat positions: one node per graph and channel, so none repeats
            flat = chosen.long() * channels + torch.arange(channels, device=grad.device)
            if not bool(nonempty.all()):
                top, flat = top[nonempty], flat[nonempty]
            grad.view(-1).index_put_((flat.view(-1),), top.to(ctx.dtype).view(-1))
        return grad, None, None, None


def _max_mean_pool(x: Tensor, batch: Tensor, size: int):
    """Max and mean pooling ``[B, C]`` each, float32 for bf16 / fp16 ``x`` (the mean
    summed in float32), else in ``x``'s dtype."""
    free_bits = FREE_BITS.get(x.dtype, 0)
    if torch.compiler.is_compiling():
        wide = x.float() if free_bits else x
        return _traced_max_pool(wide, batch, size), _mean_pool(wide, batch, size)
    if free_bits and x.size(0) and x.size(0) <= 1 << free_bits:
        return apply(_MaxMeanLow, x, batch, size, free_bits)
    wide = x.float() if free_bits else x
    # the float32 copy of bf16 / fp16 numbers lets the max carry its slot in its low bits
    top = _max_pool(wide, batch, size, source_dtype=x.dtype if free_bits else None)
    return top, _mean_pool(wide, batch, size)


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
