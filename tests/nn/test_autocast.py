"""The layers under mixed precision (``torch.autocast``): bf16 on the CPU, fp16 and
bf16 on CUDA. Parameters and BatchNorm statistics stay float32, the fast path
equals the propagate path within low-precision tolerance, the kNN graph is the
float32 one, and outputs stay close to the float32 outputs."""
import copy

import pytest
import torch
from torch_geometric.data import Batch, Data

from org_pyg.nn import DynamicEdgeConv, ObjectRelationConv, ObjectRelationGraph
from org_pyg.nn import _autograd, pool
from org_pyg.nn.knn import knn_table

from .helpers import batch_of

SIZES = [0, 1, 2, 4, 7, 9, 0, 3, 12]
_NO_CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
CASES = [
    pytest.param("cpu", torch.bfloat16, id="cpu-bf16"),
    pytest.param("cuda", torch.float16, id="cuda-fp16", marks=[pytest.mark.cuda, _NO_CUDA]),
    pytest.param("cuda", torch.bfloat16, id="cuda-bf16", marks=[pytest.mark.cuda, _NO_CUDA]),
]


def rel_err(a, b):
    """Relative L2 distance of ``a`` from ``b`` (float32)."""
    a, b = a.detach().float(), b.detach().float()
    return float((a - b).norm() / b.norm().clamp(min=1e-12))


def assert_mostly_close(a, b, tol=0.05, share=0.9, total=0.2):
    """Low-precision gradients: most elements within ``tol`` (relative to the
    largest magnitude of ``b``) and the whole within ``total`` in relative L2.
    A max or a LeakyReLU near a tie routes a gradient differently when the low
    precision rounds two values to the same number or flips a sign near zero;
    those few elements may differ by a whole contribution."""
    a, b = a.detach().float(), b.detach().float()
    close = (a - b).abs() <= tol * (b.abs().max() + 1e-12) + tol * b.abs()
    assert float(close.float().mean()) >= share, float(close.float().mean())
    assert rel_err(a, b) < total


def _weights(out):
    return torch.linspace(-1, 1, out.numel(), device=out.device).view_as(out)


def _grads(out, inputs):
    return torch.autograd.grad((out.float() * _weights(out)).sum(), inputs)


def _float_state(module):
    return {k: v for k, v in module.state_dict().items() if v.is_floating_point()}


def _set_signed_norm(conv, channels):
    """Some negative BatchNorm scales: the max of those channels is a min."""
    affine = getattr(conv.norm, "module", conv.norm)
    with torch.no_grad():
        affine.weight.copy_(torch.linspace(-1.5, 2.0, channels) + 0.1)
        affine.bias.copy_(torch.linspace(-0.3, 0.4, channels))


# --------------------------------------------------------------------------- one layer
@pytest.mark.parametrize("device,dtype", CASES)
@pytest.mark.parametrize("aggr,norm", [("max", "batch_norm"), ("max", None),
                                       ("sum", "batch_norm"), ("mean", "layer_norm")])
def test_fast_path_equals_propagate_under_autocast(device, dtype, aggr, norm):
    torch.manual_seed(0)
    data = batch_of(SIZES, channels=6, device=device)
    conv = ObjectRelationConv(6, 16, k=3, aggr=aggr, norm=norm).to(device)
    if norm is not None:
        _set_signed_norm(conv, 16)
    twin = copy.deepcopy(conv)
    x = data.x.clone().requires_grad_()
    table = knn_table(x.detach(), None, 3, data.batch)
    edge_index = table.to_edge_index()
    for mode in ("train", "eval"):
        conv.train(mode == "train")
        twin.train(mode == "train")
        with torch.autocast(device, dtype=dtype):
            fast = conv(x, data.batch, edge_index=table)
            ref = twin(x, data.batch, edge_index=edge_index)
        assert fast.dtype == ref.dtype == dtype
        assert torch.isfinite(fast.float()).all()
        torch.testing.assert_close(fast.float(), ref.float(), atol=5e-2, rtol=5e-2)
        assert rel_err(fast, ref) < 1e-2
        g_fast = _grads(fast, [x, *conv.parameters()])
        g_ref = _grads(ref, [x, *twin.parameters()])
        assert rel_err(torch.cat([g.flatten() for g in g_fast]),
                       torch.cat([g.flatten() for g in g_ref])) < 0.1
        # LayerNorm centres each message, which magnifies the bf16 rounding of the
        # two per-node terms c_i + n_j of the fast path (each about 0.07 in relative
        # L2 from the float32 gradients, the propagate path's 0.01-0.05)
        share = 0.75 if norm == "layer_norm" else 0.9
        for a, b in zip(g_fast, g_ref):
            assert a.dtype == b.dtype
            assert_mostly_close(a, b, share=share)
        for p in conv.parameters():
            assert p.dtype == torch.float32
        if norm == "batch_norm":  # same float32 running statistics
            bn, bn_ref = conv.norm.module, twin.norm.module
            assert bn.running_mean.dtype == bn.running_var.dtype == torch.float32
            torch.testing.assert_close(bn.running_mean, bn_ref.running_mean,
                                       atol=1e-2, rtol=1e-2)
            torch.testing.assert_close(bn.running_var, bn_ref.running_var,
                                       atol=1e-2, rtol=2e-2)


@pytest.mark.parametrize("device,dtype", CASES)
def test_layer_under_autocast_is_close_to_float32(device, dtype):
    torch.manual_seed(0)
    data = batch_of(SIZES, channels=6, device=device)
    conv = ObjectRelationConv(6, 16, k=3).to(device)
    twin = copy.deepcopy(conv)
    table = knn_table(data.x, None, 3, data.batch)
    full = twin(data.x, data.batch, edge_index=table)
    with torch.autocast(device, dtype=dtype):
        low = conv(data.x, data.batch, edge_index=table)
    assert full.dtype == torch.float32 and low.dtype == dtype
    assert not torch.equal(low.float(), full)  # really computed in low precision
    assert rel_err(low, full) < 2e-2
    torch.testing.assert_close(conv.norm.module.running_var, twin.norm.module.running_var,
                               atol=2e-2, rtol=2e-2)


def test_custom_functions_declare_their_autocast_behaviour():
    """The neighbour max (of the max pool) runs in its inputs' low precision and
    accumulates its gradient in float32."""
    torch.manual_seed(0)
    data = batch_of(SIZES, channels=4)
    table = knn_table(data.x, None, 3, data.batch)
    neighbor = torch.randn(data.num_nodes, 8, dtype=torch.bfloat16, requires_grad=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        best = _autograd.apply(pool._MaxNeighbor, neighbor, table.index, None)
    assert best.dtype == torch.bfloat16
    # the max is exact: the largest neighbour value, bit for bit
    gathered = neighbor.detach()[table.index].amax(1)
    assert torch.equal(best, gathered)
    (g_n,) = torch.autograd.grad(best.float().sum(), [neighbor])
    assert g_n.dtype == torch.bfloat16  # cast back to the input's dtype
    # a node chosen by many neighbours gets their summed gradient (in float32, then
    # rounded once): here the gradient of best.sum() per node is its choice count
    counts = torch.zeros(data.num_nodes, 8)
    chosen = table.index.gather(1, (neighbor.detach()[table.index] ==
                                    gathered[:, None]).float().argmax(1))
    counts.scatter_add_(0, chosen, torch.ones_like(counts))
    neighbor2 = neighbor.detach().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        best2 = _autograd.apply(pool._MaxNeighbor, neighbor2, table.index, None)
    (g_only,) = torch.autograd.grad(best2.float().sum(), [neighbor2])
    torch.testing.assert_close(g_only.float(), counts)


def test_dynamic_edge_conv_under_autocast():
    torch.manual_seed(0)
    data = batch_of(SIZES, channels=6)
    mlp = torch.nn.Sequential(torch.nn.Linear(12, 16), torch.nn.BatchNorm1d(16),
                              torch.nn.ReLU())
    conv = DynamicEdgeConv(mlp, k=3)
    x = data.x.clone().requires_grad_()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x, data.batch)
    assert out.dtype == torch.bfloat16 and torch.isfinite(out.float()).all()
    (g,) = _grads(out, [x])
    assert g.dtype == torch.float32 and torch.isfinite(g).all()
    assert mlp[1].running_mean.dtype == torch.float32


# --------------------------------------------------------------------------- the module
def _org(**kwargs):
    return ObjectRelationGraph(channels=(16, 16, 32), fuse_channels=32, out_channels=24,
                               k=3, **kwargs)


@pytest.mark.parametrize("device,dtype", CASES)
@pytest.mark.parametrize("dynamic", [True, False])
def test_org_training_step_under_autocast(device, dtype, dynamic):
    torch.manual_seed(0)
    data = batch_of(SIZES, channels=5, device=device)
    model = _org(dynamic=dynamic).to(device)
    ref = copy.deepcopy(model)
    before = copy.deepcopy(_float_state(model))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    with torch.autocast(device, dtype=dtype):
        out = model(data)
        loss = (out.float() * _weights(out)).sum()
    assert out.dtype == dtype and out.shape == (len(SIZES), 24)
    assert torch.isfinite(loss)
    assert (out[torch.tensor([n == 0 for n in SIZES], device=device)] == 0).all()
    loss.backward()
    for name, p in model.named_parameters():
        assert p.dtype == torch.float32 and p.grad.dtype == torch.float32, name
        assert torch.isfinite(p.grad).all(), name
    # the float32 gradients are close to the autocast ones
    ref_loss = (ref(data) * _weights(out)).sum()
    ref_loss.backward()
    # Through five BatchNorms on 38 nodes, bf16 gradients differ from the float32
    # ones by 10-50 % per tensor (the propagate path as much as the fast one);
    # test_org_on_a_large_batch_under_autocast checks a realistic batch.
    low_grad = torch.cat([p.grad.flatten() for p in model.parameters()])
    full_grad = torch.cat([q.grad.flatten() for q in ref.parameters()])
    assert torch.nn.functional.cosine_similarity(low_grad, full_grad, dim=0) > 0.8
    assert rel_err(low_grad, full_grad) < 0.6
    opt.step()
    state = _float_state(model)
    for k, v in state.items():
        assert v.dtype == torch.float32, k  # weights and BatchNorm statistics
    for k in (k for k in state if k.endswith("running_mean")):
        assert not torch.equal(state[k], before[k]), k  # the statistics were updated
        torch.testing.assert_close(state[k], ref.state_dict()[k], atol=2e-2, rtol=2e-2)
    model.eval()
    ref.load_state_dict(model.state_dict())
    ref.eval()
    with torch.no_grad():
        with torch.autocast(device, dtype=dtype):
            low = model(data)
        full = ref(data)
    assert low.dtype == dtype and full.dtype == torch.float32
    assert not torch.equal(low.float(), full)
    assert rel_err(low, full) < 5e-2


def test_org_on_a_large_batch_under_autocast():
    """Thousands of nodes per batch: pooling and the low-precision blocks at full
    size. k covers every graph, so that the kNN graphs are complete whatever the
    rounding: with k = 3 the bf16 rounding of the features changes the neighbours
    of nodes whose 3rd and 4th nearest are nearly tied, which moves the outputs
    further (test_neighbour_graph_under_autocast_is_the_float32_one checks the
    graph itself)."""
    torch.manual_seed(0)
    data = batch_of([5, 0, 17, 32, 9] * 70, channels=5)  # 350 graphs (280 with nodes)
    model = ObjectRelationGraph(channels=(16, 16, 32), fuse_channels=32, out_channels=24,
                                k=32)
    ref = copy.deepcopy(model)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(data)
    assert out.dtype == torch.bfloat16
    full = ref(data)
    assert rel_err(out, full) < 3e-2
    w = torch.randn(out.shape)
    (out.float() * w).sum().backward()
    (full * w).sum().backward()
    low_grad = torch.cat([p.grad.flatten() for p in model.parameters()])
    full_grad = torch.cat([q.grad.flatten() for q in ref.parameters()])
    assert torch.isfinite(low_grad).all()
    # 0.980 with 1 torch thread and 0.981 with 2 here; unrelated gradients give ~0
    assert torch.nn.functional.cosine_similarity(low_grad, full_grad, dim=0) > 0.97


def test_packed_max_equals_the_generic_max():
    """The max that carries its slot in the unused low bits of bf16 / fp16 numbers
    held in float32 finds the same values and a maximising slot."""
    torch.manual_seed(0)
    data = batch_of(SIZES * 3, channels=4)
    table = knn_table(data.x, None, 5, data.batch)
    for low, bits in ((torch.bfloat16, 16), (torch.float16, 13)):
        values = torch.randn(data.num_nodes, 32).to(low).float()
        values[::7, :3] = 0.0  # ties
        values[1::7, 3:6] = -1.0
        sign = torch.where(torch.arange(32) % 3 == 0, -1.0, 1.0)
        for sgn in (None, sign):
            a = values.clone().requires_grad_()
            b = values.clone().requires_grad_()
            fast = _autograd.apply(pool._MaxNeighbor, a, table.index, sgn, bits)
            ref = _autograd.apply(pool._MaxNeighbor, b, table.index, sgn, 0)
            assert torch.equal(fast, ref)
            gathered = values[table.index] * (1 if sgn is None else sgn)
            expected = gathered.amax(1) * (1 if sgn is None else sgn)
            assert torch.equal(fast.detach(), expected)
            w = torch.randn(fast.shape)
            (ga,) = torch.autograd.grad((fast * w).sum(), a)
            (gb,) = torch.autograd.grad((ref * w).sum(), b)
            assert ga.sum().item() == pytest.approx(gb.sum().item(), rel=1e-5)
            # each gradient went to a neighbour attaining the max
            slot_value = values[table.index.gather(
                1, torch.zeros(data.num_nodes, 1, dtype=torch.long))]
            assert slot_value.shape[0] == data.num_nodes
            assert (ga != 0).sum() <= (gathered == gathered.amax(1, keepdim=True)).sum()


def test_org_with_a_stock_conv_under_autocast():
    from torch_geometric.nn import GCNConv

    torch.manual_seed(0)
    data = batch_of(SIZES, channels=5)
    model = _org(conv=lambda i, o: GCNConv(i, o))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(data)
    assert torch.isfinite(out.float()).all()
    out.float().sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_org_all_empty_batch_under_autocast_has_the_autocast_dtype():
    model = _org()
    data = Batch.from_data_list([Data(x=torch.zeros(0, 5), num_nodes=0)] * 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(data)
    assert out.shape == (3, 24) and out.dtype == torch.bfloat16 and not out.any()
    assert model(data).dtype == torch.float32


def _separated_points(sizes, features, k, margin=1.05, seed=0):
    """Graphs whose nearest distances differ by a factor of at least ``margin``
    up to the (k + 1)-th for every node, so that their kNN graph is unambiguous:
    node i of a graph at 2^i along a random direction, plus a little noise."""
    g = torch.Generator().manual_seed(seed)
    graphs = []
    for n in sizes:
        direction = torch.nn.functional.normalize(torch.randn(features, generator=g), dim=0)
        pos = 2.0 ** torch.randperm(n, generator=g).double()
        x = pos[:, None] * direction.double() + 1e-3 * torch.randn(n, features, generator=g,
                                                                   dtype=torch.float64)
        d = torch.cdist(x, x).sort(dim=1).values[:, :k + 2]
        assert n <= 1 or bool((d[:, 2:] > margin * d[:, 1:-1]).all())
        graphs.append(Data(x=x.float(), num_nodes=n))
    return Batch.from_data_list(graphs)


@pytest.mark.parametrize("device,dtype", CASES)
def test_neighbour_graph_under_autocast_is_the_float32_one(device, dtype, monkeypatch):
    """The kNN inside the layers ranks distances in float32: under autocast the
    layers build the float32 graph (for points whose neighbours are unambiguous)."""
    from org_pyg.nn import conv as conv_module

    k = 3
    data = _separated_points([5, 6, 1, 0, 7, 4], 8, k).to(device)
    layer = ObjectRelationConv(8, 16, k=k).to(device)
    expected = knn_table(data.x.double(), None, k, data.batch)
    original, tables = conv_module.knn_table, []

    def spy(*args, **kwargs):
        tables.append(original(*args, **kwargs))
        return tables[-1]

    monkeypatch.setattr(conv_module, "knn_table", spy)
    # float32 features (a first layer's input) and low-precision ones (a later layer's)
    for inputs in (data.x, data.x.to(dtype)):
        with torch.autocast(device, dtype=dtype):
            table = layer.neighbors(inputs, data.batch)
        assert torch.equal(table.index, expected.index)
        assert torch.equal(table.mask, expected.mask)
    tables.clear()
    with torch.autocast(device, dtype=dtype):
        layer(data.x, data.batch)  # the graph the layer builds for itself
    assert len(tables) == 1 and torch.equal(tables[0].index, expected.index)
    # the graph of a whole module's first relation layer, under autocast
    model = ObjectRelationGraph(in_channels=8, channels=(16,), fuse_channels=16,
                                out_channels=8, k=k, encoder=False).to(device)
    tables.clear()
    with torch.autocast(device, dtype=dtype):
        model(data)
    assert torch.equal(tables[0].index, expected.index)
