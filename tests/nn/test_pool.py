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
