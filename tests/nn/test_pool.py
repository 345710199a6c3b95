import pytest
import torch
import torch_geometric.nn as pyg_nn

from org_pyg.nn.pool import global_max_pool, global_mean_pool


def test_pooling_equals_pyg_and_gradients_sum_to_one():
    torch.manual_seed(0)
    batch = torch.tensor([0, 0, 0, 2, 2, 3, 5])  # graphs 1 and 4 empty
    x = torch.randn(7, 4, requires_grad=True)
    ours_max, ours_mean = global_max_pool(x, batch, 6), global_mean_pool(x, batch, 6)
    torch.testing.assert_close(ours_max, pyg_nn.global_max_pool(x, batch, 6))
    torch.testing.assert_close(ours_mean, pyg_nn.global_mean_pool(x, batch, 6))
    assert torch.all(ours_max[[1, 4]] == 0) and torch.all(ours_mean[[1, 4]] == 0)
    (grad,) = torch.autograd.grad(ours_max.sum(), x)
    # each channel of each non-empty graph sends its gradient to its maximising node
    assert grad.sum().item() == 4 * 4
    want = torch.zeros(7, 4)
    for g in [0, 2, 3, 5]:
        nodes = (batch == g).nonzero().view(-1)
        want[nodes[x[nodes].argmax(0)], torch.arange(4)] = 1
    assert torch.equal(grad, want)


def test_max_pool_ties_send_gradient_to_one_node():
    x = torch.ones(3, 2, requires_grad=True)
    out = global_max_pool(x, torch.zeros(3, dtype=torch.long), 1)
    (grad,) = torch.autograd.grad(out.sum(), x)
    assert out.tolist() == [[1.0, 1.0]] and grad.tolist() == [[0, 0], [0, 0], [1, 1]]


def test_max_pool_without_grad_equals_with_grad():
    torch.manual_seed(1)
    batch = torch.tensor([0, 0, 2, 2, 2])
    x = torch.randn(5, 3)
    with torch.no_grad():
        plain = global_max_pool(x, batch, 4)
    tracked = global_max_pool(x.clone().requires_grad_(), batch, 4)
    assert torch.equal(plain, tracked.detach()) and torch.all(plain[[1, 3]] == 0)


def test_max_pool_gradient_in_bf16_past_256_nodes():
    # node indices above 256 are not exact in bf16; the gradient must still reach
    # the maximising node of every graph and channel
    n = 3000
    x = torch.randn(n, 4).to(torch.bfloat16).requires_grad_()
    batch = torch.repeat_interleave(torch.arange(3), torch.tensor([10, 2000, 990]))
    out = global_max_pool(x, batch, 3)
    out.float().sum().backward()
    ref = torch.stack([x.detach()[batch == b].max(0).values for b in range(3)])
    assert torch.equal(out.detach(), ref)
    assert int(x.grad.count_nonzero()) == 3 * 4
    for b in range(3):
        rows = (batch == b).nonzero().flatten()
        hit = x.grad[rows] != 0
        assert torch.equal(x.detach()[rows][hit], ref[b][hit.nonzero()[:, 1]])


def _max_pool_and_grad(x, batch, size):
    x = x.detach().clone().requires_grad_()
    out = global_max_pool(x, batch, size)
    out.float().sum().backward()
    return out.detach(), x.grad


def _reference_max_pool(x, batch, size):
    """Value and gradient by the definition: per graph and channel the largest node
    index attaining the max."""
    x = x.detach()
    out = torch.zeros(size, x.size(1), dtype=x.dtype)
    grad = torch.zeros_like(x)
    for g in range(size):
        nodes = (batch == g).nonzero().view(-1)
        if nodes.numel() == 0:
            continue
        vals = x[nodes]
        best = vals.max(0).values
        out[g] = best
        for c in range(x.size(1)):
            hit = nodes[vals[:, c] == best[c]]
            grad[hit.max(), c] = 1
    return out, grad


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
@pytest.mark.parametrize("sizes", [[3, 0, 5, 1, 7], [70, 2, 0, 9]])  # n_max <= 64 and > 64
def test_sorted_max_pool_paths_match_the_definition(dtype, sizes):
    torch.manual_seed(0)
    batch = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))
    x = (torch.randn(batch.numel(), 6) * 2).round().to(dtype)  # many ties, both signs
    want, want_grad = _reference_max_pool(x, batch, len(sizes) + 1)  # a trailing empty graph
    got, grad = _max_pool_and_grad(x, batch, len(sizes) + 1)
    assert got.dtype == dtype and torch.equal(got, want)
    assert torch.equal(grad.to(want_grad.dtype), want_grad)
    with torch.no_grad():
        assert torch.equal(global_max_pool(x, batch, len(sizes) + 1), want)


def test_unsorted_max_pool_matches_the_definition():
    torch.manual_seed(2)
    batch = torch.tensor([2, 0, 2, 1, 0, 2, 1, 1])
    x = torch.randn(8, 3).round()
    want, want_grad = _reference_max_pool(x, batch, 4)
    x = x.requires_grad_()
    out = global_max_pool(x, batch, 4)
    out.sum().backward()
    assert torch.equal(out.detach(), want) and torch.equal(x.grad, want_grad)


def test_sorted_max_pool_gradcheck():
    torch.manual_seed(3)
    batch = torch.tensor([0, 0, 0, 2, 2, 3])
    x = torch.randn(6, 4, dtype=torch.float64, requires_grad=True)  # distinct values
    assert torch.autograd.gradcheck(lambda v: global_max_pool(v, batch, 4), (x,))


def test_sorted_max_pool_under_autocast_keeps_bf16():
    torch.manual_seed(4)
    batch = torch.repeat_interleave(torch.arange(4), torch.tensor([5, 0, 3, 8]))
    x = torch.randn(16, 8).to(torch.bfloat16).requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = global_max_pool(x, batch, 4)
    assert out.dtype == torch.bfloat16
    want, want_grad = _reference_max_pool(x, batch, 4)
    out.float().sum().backward()
    assert torch.equal(out.detach(), want) and torch.equal(x.grad.float(), want_grad.float())
