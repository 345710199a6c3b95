r"""Global pooling over the nodes of each graph, for sorted or unsorted batches."""
from __future__ import annotations

import torch
from torch import Tensor


def global_max_pool(x: Tensor, batch: Tensor, size: int) -> Tensor:
    r"""Per-graph, per-channel maximum :math:`\mathbf{r}_b = \max_{i \in b} \mathbf{x}_i`.

    Same values as :func:`torch_geometric.nn.global_max_pool`; the gradient goes
    to one maximising node per graph and channel (the one with the largest index
    on ties), so the backward pass is a ``[size, C]`` scatter instead of a pass
    over all nodes. Graphs without nodes give zeros.

    Shapes:
        - **input:** ``x`` :math:`(N, C)`, ``batch`` :math:`(N)`
        - **output:** :math:`(B, C)` with :math:`B` = ``size``
    """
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
    empty = torch.bincount(batch, minlength=size) == 0
    return x.gather(0, chosen).masked_fill(empty[:, None], 0.0)


def global_mean_pool(x: Tensor, batch: Tensor, size: int) -> Tensor:
    r"""Per-graph mean :math:`\mathbf{r}_b = \frac{1}{|b|}\sum_{i \in b} \mathbf{x}_i`;
    zeros for graphs without nodes.

    Shapes:
        - **input:** ``x`` :math:`(N, C)`, ``batch`` :math:`(N)`
        - **output:** :math:`(B, C)`
    """
    count = torch.bincount(batch, minlength=size).clamp(min=1).to(x.dtype)
    return x.new_zeros(size, x.size(1)).index_add(0, batch, x) / count[:, None]
