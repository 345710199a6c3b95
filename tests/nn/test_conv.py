import copy

import pytest
import torch
from torch_geometric.nn import EdgeConv

from org_pyg.nn import DynamicEdgeConv, ObjectRelationConv, knn, knn_graph

from .helpers import batch_of

SIZES = [0, 1, 2, 4, 7, 9, 0, 3]


def _grads(out, inputs):
    return torch.autograd.grad((out * torch.linspace(-1, 1, out.numel(), dtype=out.dtype,
                                                     device=out.device).view_as(out)).sum(),
                               inputs)


@pytest.mark.parametrize("aggr", ["max", "sum", "mean"])
@pytest.mark.parametrize("loop", [True, False])
@pytest.mark.parametrize("norm", ["batch_norm", "layer_norm", None])
# LeakyReLU, ReLU and none take the fused max path with a batch norm, ELU the
# composed one (see test_fused.py)
@pytest.mark.parametrize("act", ["leaky_relu", "relu", None, "elu"])
def test_fast_path_equals_propagate(device, aggr, loop, norm, act):
    torch.manual_seed(0)
    data = batch_of(SIZES, channels=6, device=device, dtype=torch.float64)
    conv = ObjectRelationConv(6, 8, k=3, aggr=aggr, loop=loop, norm=norm,
                              act=act).double().to(device)
    if norm is not None:  # some negative scales: the max of those channels is a min
        affine = getattr(conv.norm, "module", conv.norm)
        with torch.no_grad():
            affine.weight.copy_(torch.linspace(-1.5, 2.0, 8) + 0.1)
            affine.bias.copy_(torch.linspace(-0.3, 0.4, 8))
    twin = copy.deepcopy(conv)
    x = data.x.clone().requires_grad_()
    edge_index = knn_graph(x.detach(), 3, data.batch, loop=loop)

    for mode in ("train", "eval"):
        conv.train(mode == "train")
        twin.train(mode == "train")
        fast = conv(x, data.batch)
        ref = twin(x, data.batch, edge_index=edge_index)
        torch.testing.assert_close(fast, ref)
        for a, b in zip(_grads(fast, [x, *conv.parameters()]),
                        _grads(ref, [x, *twin.parameters()])):
            torch.testing.assert_close(a, b)
        if norm == "batch_norm":  # same running statistics
            torch.testing.assert_close(conv.norm.module.running_mean,
                                       twin.norm.module.running_mean)
            torch.testing.assert_close(conv.norm.module.running_var,
                                       twin.norm.module.running_var)
        if not loop:  # the single-node graph has no neighbours: zeros
            assert fast[0].abs().sum() == 0


def test_static_graph_reuses_given_neighbours():
    torch.manual_seed(0)
    data = batch_of([6, 5])
    conv = ObjectRelationConv(5, 4, k=2).eval()
    table = conv.neighbors(data.x, data.batch)
    moved = data.x + torch.randn_like(data.x)  # new features, old graph
    static = conv(moved, data.batch, edge_index=table)
    ref = conv(moved, data.batch, edge_index=table.to_edge_index())
    torch.testing.assert_close(static, ref)
    assert not torch.allclose(static, conv(moved, data.batch))


def test_matches_hand_computed_message():
    conv = ObjectRelationConv(1, 1, k=2, norm=None, act=None)
    with torch.no_grad():
        conv.lin.weight.copy_(torch.tensor([[2.0, 3.0]]))
        conv.lin.bias.fill_(0.5)
    x = torch.tensor([[0.0], [1.0], [5.0]])
    # node 0: neighbours {0, 1}: max(2*0 + 3*0, 2*0 + 3*1) + 0.5 = 3.5
    # node 1: {1, 0}: max(2, 2 - 3) + 0.5 = 2.5 ; node 2: {2, 1}: max(10, 10 - 12) + 0.5
    assert conv(x).view(-1).tolist() == [3.5, 2.5, 10.5]


def test_permuting_nodes_permutes_outputs():
    torch.manual_seed(1)
    data = batch_of([7, 5])
    conv = ObjectRelationConv(5, 8, k=3)
    perm = torch.cat([torch.randperm(7), 7 + torch.randperm(5)])
    out = conv(data.x, data.batch)
    torch.testing.assert_close(conv(data.x[perm], data.batch)[torch.argsort(perm)], out)


def test_gradcheck_float64():
    torch.manual_seed(2)
    data = batch_of([5, 3], channels=3, dtype=torch.float64)
    conv = ObjectRelationConv(3, 4, k=3).double()
    x = data.x.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda v: conv(v, data.batch), (x,), eps=1e-6, atol=1e-5)


def test_single_node_training_batch_does_not_crash():
    conv = ObjectRelationConv(5, 8).train()
    out = conv(torch.rand(1, 5))
    assert out.shape == (1, 8) and torch.isfinite(out).all()


def test_empty_input_gives_empty_output():
    conv = ObjectRelationConv(5, 8)
    assert conv(torch.zeros(0, 5), torch.zeros(0, dtype=torch.long)).shape == (0, 8)


def test_bad_arguments():
    with pytest.raises(ValueError, match="aggr"):
        ObjectRelationConv(5, 8, aggr="median")
    with pytest.raises(ValueError, match="k must be"):
        ObjectRelationConv(5, 8, k=0)
    with pytest.raises(ValueError, match=r"\[num_nodes, 5\]"):
        ObjectRelationConv(5, 8)(torch.rand(3, 4))


def test_repr_and_reset_parameters():
    conv = ObjectRelationConv(5, 8, k=4, aggr="mean")
    assert repr(conv).startswith("ObjectRelationConv(5, 8, k=4, aggr='mean'")
    before = conv.lin.weight.clone()
    conv.reset_parameters()
    assert not torch.equal(before, conv.lin.weight)


@pytest.mark.parametrize("aggr", ["max", "add", "mean"])
def test_dynamic_edge_conv_equals_pyg_edge_conv(device, aggr):
    torch.manual_seed(3)
    data = batch_of(SIZES, channels=4, device=device)
    mlp = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.ReLU(),
                              torch.nn.Linear(16, 6)).to(device)
    ours = DynamicEdgeConv(mlp, k=3, aggr=aggr)
    theirs = EdgeConv(mlp, aggr=aggr)
    edge_index = knn_graph(data.x, 3, data.batch, loop=True)
    torch.testing.assert_close(ours(data.x, data.batch), theirs(data.x, edge_index))


def test_dynamic_edge_conv_bipartite():
    torch.manual_seed(4)
    xs, xt = torch.randn(6, 3), torch.randn(4, 3)
    bs, bt = torch.tensor([0, 0, 0, 1, 1, 1]), torch.tensor([0, 0, 1, 1])
    mlp = torch.nn.Linear(6, 5)
    ours, theirs = DynamicEdgeConv(mlp, k=2), EdgeConv(mlp)  # both reset `mlp`: build first
    out = ours((xs, xt), (bs, bt))
    ref = theirs((xs, xt), knn(xs, xt, 2, bs, bt).flip([0]))
    assert out.shape == (4, 5)
    torch.testing.assert_close(out, ref)


@pytest.mark.parametrize("scale", [1.0, 256.0, 5000.0])
def test_fast_path_float32_accuracy_at_pixel_scale(scale):
    # raw-pixel boxes (the authors' inputs) make |c_i|, |n_j| much larger than the
    # spread of the messages; the batch statistics must stay accurate in float32
    torch.manual_seed(0)
    x = torch.rand(400, 5) * scale
    batch = torch.arange(400) // 20
    conv = ObjectRelationConv(5, 32).train()
    exact_conv = copy.deepcopy(conv).double()
    fast = conv(x, batch)
    exact = exact_conv(x.double(), batch,
                       edge_index=knn_graph(x.double(), 5, batch, loop=True)).float()
    torch.testing.assert_close(fast, exact, atol=1e-4, rtol=1e-4)
