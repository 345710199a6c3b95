"""The fused max path of ObjectRelationConv (``org_pyg.nn.fused_max``) and the fused
max + mean pooling of low-precision node features (``org_pyg.nn.pool``): same values
and gradients as the step-by-step composition, in every mode the fused code picks."""
import copy

import pytest
import torch

from org_pyg.nn import ObjectRelationConv, ObjectRelationGraph, fused_max
from org_pyg.nn.knn import NeighborTable, knn_table
from org_pyg.nn.pool import _max_mean_pool, global_max_pool, global_mean_pool

from .helpers import batch_of

SIZES = [0, 1, 2, 4, 7, 9, 0, 3]


def _grads(out, inputs, seed=0):
    w = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed),
                    dtype=torch.float64).to(out.dtype)
    return torch.autograd.grad((out * w).sum(), inputs)


def test_which_activations_are_fused():
    """The fused path computes LeakyReLU (slope >= 0), ReLU and no activation itself;
    any other activation takes the composed path (both are checked against
    ``propagate`` in test_conv.py)."""
    assert fused_max.fused_slope(torch.nn.LeakyReLU(0.2)) == 0.2
    assert fused_max.fused_slope(torch.nn.ReLU()) == 0.0
    assert fused_max.fused_slope(torch.nn.Identity()) == 1.0
    assert fused_max.fused_slope(torch.nn.ELU()) is None
    assert fused_max.fused_slope(torch.nn.LeakyReLU(-0.1)) is None  # not monotone


def _edge_by_edge(both, table, bn, slope):
    """The relation max computed edge by edge: every message c_i + n_j of the table's
    real slots, torch's BatchNorm1d over them, the activation, a max per node."""
    c = both.size(1) // 2
    msg = both[:, :c].unsqueeze(1) + both[:, c:][table.index]  # [N, k, C]
    h = torch.nn.functional.leaky_relu(bn(msg[table.mask]), slope)
    block = msg.new_full(msg.shape, float("-inf")).masked_scatter(table.mask[..., None], h)
    return block.amax(1).masked_fill(~table.mask.any(1, keepdim=True), 0.0)


def _fused_vs_composed(both, table, bn, source_dtype=None):
    """relation_max against the edge-by-edge composition on the same float32 inputs
    (train mode)."""
    bn_a, bn_b = copy.deepcopy(bn), copy.deepcopy(bn)
    a = both.clone().requires_grad_()
    b = both.clone().requires_grad_()
    out_a = fused_max.relation_max(a, table, bn_a, 0.2, True, source_dtype=source_dtype)
    out_b = _edge_by_edge(b, table, bn_b, 0.2)
    # float32 moments over up to 45 000 edges, summed in other orders
    torch.testing.assert_close(out_a, out_b, atol=1e-4, rtol=1e-4)
    (ga, gwa), (gb, gwb) = (_grads(out_a, [a, bn_a.weight]), _grads(out_b, [b, bn_b.weight]))
    torch.testing.assert_close(gwa, gwb, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(bn_a.running_var, bn_b.running_var)
    return ga, gb


@pytest.mark.parametrize("num_nodes,low,mode", [
    (300, torch.bfloat16, "node ids"),  # fits the 16 free bits
    (9000, torch.float16, "slots"),  # more nodes than fp16's 13 free bits hold
    (300, None, "generic"),  # float32 numbers: no free bits
])
def test_max_modes_agree_with_the_composed_path(num_nodes, low, mode):
    """The fused max carries a neighbour's node id, or its slot, in the free low bits
    of bf16 / fp16 numbers held in float32, or tracks the slot in float arithmetic;
    each gives the composed path's values and gradients (ties among them included:
    a gradient may go to another maximising neighbour, so the per-node sums of the
    gradient over channels with ties are compared)."""
    torch.manual_seed(1)
    sizes = [10] * (num_nodes // 10)
    data = batch_of(sizes, channels=4)
    table = knn_table(data.x, None, 5, data.batch)
    both = torch.randn(num_nodes, 2 * 6)
    # neighbour terms distinct within each graph (small integers: exact in bf16 and
    # fp16), but for one channel where all are tied
    both[:, 6:] = torch.stack([torch.randperm(10) for _ in range(num_nodes // 10 * 6)]
                              ).view(-1, 6, 10).transpose(1, 2).reshape(-1, 6).float()
    both[:, 6] = 0.25
    if low is not None:
        both = both.to(low).float()
    bn = torch.nn.BatchNorm1d(6)
    with torch.no_grad():
        bn.weight.copy_(torch.tensor([1.0, -0.5, 2.0, 0.3, -1.0, 0.7]))
    ga, gb = _fused_vs_composed(both, table, bn, source_dtype=low)
    tied = torch.zeros(12, dtype=torch.bool)
    tied[6] = True
    torch.testing.assert_close(ga[:, ~tied], gb[:, ~tied], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(ga[:, tied].sum(), gb[:, tied].sum(), atol=1e-3, rtol=1e-4)


@pytest.mark.parametrize("k", [3, 300])
def test_slot_packing_past_256_slots(k):
    """With more nodes than the free bits number, the slot is packed instead; past
    256 slots it no longer fits a byte."""
    torch.manual_seed(7)
    num_nodes, channels = 9000, 3
    values = torch.randn(num_nodes, channels).to(torch.float16).float()
    columns = torch.randint(0, num_nodes, (k, num_nodes))
    setting = fused_max._Setting(eps=1e-5, slope=0.2, batch_stats=False, num_edges=k * num_nodes,
                                 padded=False, empty=False, free_bits=13, track=True,
                                 self_first=False)
    best, (slot, is_id), _ = fused_max._neighbor_max(values, columns, False, None, setting)
    assert not is_id
    gathered = values[columns.t()]  # [N, k, C]
    assert torch.equal(best, gathered.amax(1))
    picked = gathered.gather(1, slot.long()[:, None, :]).squeeze(1)
    assert torch.equal(picked, best)  # the slot attains the max


def test_tables_whose_first_slot_is_not_the_node():
    """A table given by hand (its first slot another node, padding, a row without
    neighbours) takes the gathering path and still equals the composed one."""
    torch.manual_seed(2)
    index = torch.tensor([[1, 2, 1], [0, 0, 0], [3, 1, 0], [2, 2, 2], [4, 4, 4]])
    mask = torch.tensor([[True, True, False], [True, False, False], [True, True, True],
                         [True, False, False], [False, False, False]])
    table = NeighborTable(index, mask)
    both = torch.randn(5, 8)
    _fused_vs_composed(both, table, torch.nn.BatchNorm1d(4))
    out = fused_max.relation_max(both, table, torch.nn.BatchNorm1d(4), 0.2, True)
    assert torch.all(out[4] == 0)  # no neighbours: zeros


def test_fused_path_under_autocast_keeps_its_dtypes():
    torch.manual_seed(3)
    data = batch_of([12, 5, 30], channels=6)
    conv = ObjectRelationConv(6, 16, k=4).train()
    x = data.x.clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x, data.batch)
    assert out.dtype == torch.bfloat16
    out.float().sum().backward()
    assert x.grad.dtype == torch.float32 and torch.isfinite(x.grad).all()
    assert all(p.grad.dtype == torch.float32 for p in conv.parameters())
    assert conv.norm.module.running_var.dtype == torch.float32


@pytest.mark.parametrize("act", ["leaky_relu", "relu"])
def test_activation_gradient_comes_from_the_saved_output(act):
    """The backward pass reads the activation's gradient off the output: changing the
    output in place before backward() is autograd's error, not a wrong gradient."""
    torch.manual_seed(4)
    data = batch_of([9, 6], channels=5)
    conv = ObjectRelationConv(5, 8, k=3, act=act).train()
    out = conv(data.x.clone().requires_grad_(), data.batch)
    out.add_(1.0)
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        out.sum().backward()


# --------------------------------------------------------------------------- pooling
def _pool_reference(x, batch, size):
    xf = x.detach().float().requires_grad_()
    top = global_max_pool(xf, batch, size)
    mean = global_mean_pool(xf, batch, size)
    return xf, top, mean


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
@pytest.mark.parametrize("sorted_batch", [True, False])
def test_low_precision_max_mean_pool(dtype, sorted_batch):
    """Max and mean of bf16 / fp16 features in one function: the max exact, the mean
    summed in float32, the gradient in the input's dtype and each graph's max
    gradient at a maximising node."""
    torch.manual_seed(4)
    counts = torch.tensor([3, 0, 7, 1, 12, 0])
    batch = torch.repeat_interleave(torch.arange(6), counts)
    if not sorted_batch:
        batch = batch[torch.randperm(batch.numel())]
    x = torch.randn(batch.numel(), 5).to(dtype)
    x[batch == 4, 0] = 1.5  # a tie in graph 4, channel 0
    xl = x.clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):  # declared: runs as given
        top, mean = _max_mean_pool(xl, batch, 6)
    xf, ref_top, ref_mean = _pool_reference(x, batch, 6)
    assert top.dtype == mean.dtype == torch.float32
    assert torch.equal(top, ref_top.detach())
    torch.testing.assert_close(mean, ref_mean.detach(), atol=1e-6, rtol=1e-6)
    g_top, g_mean = torch.randn(6, 5), torch.randn(6, 5)
    (grad,) = torch.autograd.grad((top * g_top).sum() + (mean * g_mean).sum(), xl)
    assert grad.dtype == dtype
    share = (g_mean / counts.clamp(min=1)[:, None])[batch]
    extra = grad.float() - share.to(dtype).float()
    # outside the maxima, the mean's share alone
    for b in range(6):
        for c in range(5):
            rows = (batch == b).nonzero().flatten()
            if rows.numel() == 0:
                continue
            hit = rows[(extra[rows, c].abs() > 1e-2 * g_top[b, c].abs())]
            assert hit.numel() == 1  # one node takes the max's gradient
            assert x[hit, c].float() == top[b, c]  # and it attains the max
            want = (share[hit, c] + g_top[b, c]).to(dtype).float()
            assert grad[hit, c].float() == want  # the two shares summed in float32


def test_pool_of_many_nodes_takes_the_slot_path():
    """More nodes than the free bits can number: the float32 copy with slots."""
    torch.manual_seed(5)
    counts = torch.tensor([40000, 30000])
    batch = torch.repeat_interleave(torch.arange(2), counts)
    x = torch.randn(batch.numel(), 3).to(torch.bfloat16).requires_grad_()
    top, mean = _max_mean_pool(x, batch, 2)
    xf, ref_top, ref_mean = _pool_reference(x, batch, 2)
    assert torch.equal(top.detach(), ref_top.detach())
    torch.testing.assert_close(mean.detach(), ref_mean.detach())
    (grad,) = torch.autograd.grad(top.sum(), x)
    assert int(grad.count_nonzero()) == 2 * 3


def test_org_under_autocast_matches_float32():
    """The whole module with the fused layers and pooling under bf16 autocast stays
    close to its float32 self, and its gradients point the same way."""
    torch.manual_seed(6)
    data = batch_of([0, 5, 9, 1, 14, 3], channels=5)
    org = ObjectRelationGraph(channels=(16, 16, 32), fuse_channels=64, out_channels=32,
                              k=3).train()
    twin = copy.deepcopy(org)
    out = twin(data)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low = org(data)
    assert float((low.detach().float() - out.detach()).norm() / out.detach().norm()) < 0.05
    w = torch.randn(out.shape)  # (a plain sum of batch-normed rows has ~zero gradient)
    for name in ("convs.0.lin.weight", "fuse.lin.weight", "head.lin.weight"):
        (ga,) = torch.autograd.grad((low.float() * w).sum(), [org.get_parameter(name)],
                                    retain_graph=True)
        (gb,) = torch.autograd.grad((out * w).sum(), [twin.get_parameter(name)],
                                    retain_graph=True)
        # bf16 rounding through batch norms of a few rows: close in direction
        cosine = torch.nn.functional.cosine_similarity(ga.flatten(), gb.flatten(), dim=0)
        assert float(cosine) > 0.9, name
