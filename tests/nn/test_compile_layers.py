"""The layers and the ORG pose models under torch.compile: one graph (0 breaks),
one compile for every batch shape, and the eager values, gradients and BatchNorm
statistics, in float32 and under bf16 autocast, in train and eval mode."""
import copy

import pytest
import torch
import torch._dynamo as dynamo
from torch_geometric.data import Batch, Data

from org_pyg.nn import DynamicEdgeConv, ObjectRelationConv, ObjectRelationGraph, knn_table
from org_pyg.pose.models import ORGMapNet, ORGOnly, ORGPoseNet

from .helpers import GraphCounter, random_sizes


@pytest.fixture(autouse=True)
def fresh_dynamo():
    dynamo.reset()
    yield
    dynamo.reset()


def batch_of(sizes, channels=5, seed=0):
    gen = torch.Generator().manual_seed(seed)
    batch = torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes, dtype=torch.long))
    return torch.rand(len(batch), channels, generator=gen), batch


def small_org(**kwargs):
    return ObjectRelationGraph(channels=(16, 16, 32), fuse_channels=64, out_channels=32,
                               encoder_channels=16, **kwargs)


def signed(module):
    """Some negative BatchNorm scales in every relation layer: their max is a min."""
    for conv in module.modules():
        if isinstance(conv, ObjectRelationConv) and conv.norm is not None:
            bn = conv.norm.module
            with torch.no_grad():
                bn.weight.copy_(torch.linspace(-1.0, 1.5, bn.num_features))
    return module


def graphs(sizes, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return Batch.from_data_list([Data(x=torch.rand(n, 5, generator=gen)) for n in sizes])


# ----------------------------------------------------------------------- one graph
LAYERS = {
    "ObjectRelationConv": lambda: (ObjectRelationConv(5, 8), lambda m, x, b: m(x, b)),
    "ObjectRelationConv static": lambda: (
        ObjectRelationConv(5, 8), lambda m, x, b: m(x, knn_table(x, None, 5, b, pad=True))),
    # the PyG form, as EdgeConv: the graph given as a [2, E] input
    "ObjectRelationConv(x, edge_index)": lambda: (ObjectRelationConv(5, 8), lambda m, x, e: m(x, e)),
    "ObjectRelationConv sum layer_norm": lambda: (
        ObjectRelationConv(5, 8, aggr="sum", norm="layer_norm"), lambda m, x, b: m(x, b)),
    "ObjectRelationGraph": lambda: (small_org(), lambda m, x, b: m(x, b, 4)),
    "ObjectRelationGraph static": lambda: (small_org(dynamic=False), lambda m, x, b: m(x, b, 4)),
    "ObjectRelationGraph score_feature": lambda: (
        small_org(score_feature=True), lambda m, x, b: m(x, b, 4, score=x[:, 0].clone())),
}


@pytest.mark.parametrize("name,mode", [
    (name, mode) for name in sorted(LAYERS) for mode in ("train", "eval")
    if mode == "train" or name in ("ObjectRelationConv", "ObjectRelationGraph")])
def test_layers_trace_as_one_graph(name, mode):
    module, call = LAYERS[name]()
    module.train(mode == "train")
    x, b = batch_of([3, 0, 7, 5])
    if name.endswith("edge_index)"):
        b = knn_table(x, None, 5, b).to_edge_index()
    explained = dynamo.explain(lambda x, b: call(module, x, b))(x, b)
    assert explained.graph_break_count == 0, [r.reason for r in explained.break_reasons]
    assert explained.graph_count == 1


def test_dynamic_edge_conv_traces_with_dynamic_output_shapes():
    """Its kNN edge list has a data-dependent length: dynamo captures it with
    ``capture_dynamic_output_shape_ops`` (the relation layers need no setting)."""
    conv = DynamicEdgeConv(torch.nn.Sequential(torch.nn.Linear(10, 8), torch.nn.ReLU()), k=3)
    x, b = batch_of([4, 0, 6])
    with dynamo.config.patch(capture_dynamic_output_shape_ops=True):
        assert dynamo.explain(conv)(x, b).graph_break_count == 0
        compiled = torch.compile(conv, fullgraph=True, dynamic=True, backend="eager")
        torch.testing.assert_close(compiled(x, b), conv(x, b))


@pytest.mark.slow
@pytest.mark.parametrize("cls", [ORGPoseNet, ORGOnly, ORGMapNet])
def test_pose_models_trace_as_one_graph(cls):
    model = cls() if cls is ORGOnly else cls(backbone="resnet18", conv_channels=32,
                                             image_channels=32, hidden_channels=16)
    if cls is ORGOnly:
        args = (graphs([3, 0, 5, 2]),)
    elif cls is ORGMapNet:
        args = (torch.rand(2, 2, 3, 32, 32), graphs([3, 0, 5, 2]))
    else:
        args = (torch.rand(4, 3, 32, 32), graphs([3, 0, 5, 2]))
    for mode in (True, False):
        model.train(mode)
        assert dynamo.explain(model)(*args).graph_break_count == 0


# -------------------------------------------------------------- one compile, all shapes
def test_thirty_batch_shapes_compile_at_most_three_graphs():
    gen = torch.Generator().manual_seed(0)
    counter = GraphCounter()
    org = small_org().train()
    compiled = torch.compile(org, dynamic=True, fullgraph=True, backend=counter)
    for step in range(30):
        sizes = random_sizes(gen, empty_share=0.2)  # empty images included
        x, b = batch_of(sizes, seed=step)
        compiled(x, b, len(sizes)).sum().backward()
    assert 1 <= len(counter.graphs) <= 3


# ------------------------------------------------------------ compiled equals eager
def _grads(out, module):
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(1))
    return torch.autograd.grad((out.float() * weights).sum(), list(module.parameters()))


def _rel(a, b):
    a, b = a.detach().float(), b.detach().float()
    return float((a - b).norm() / b.norm().clamp(min=1e-12))


@pytest.mark.parametrize("build,precision", [
    ("org", "float32"), ("org", "bf16"), ("conv signed", "bf16"), ("conv loop=False", "float32")])
def test_compiled_equals_eager(build, precision):
    """aot_eager traces forward and backward as the compiler does; the compiled
    module and an eager twin see the same batches in train then eval mode."""
    torch.manual_seed(0)
    if build == "org":
        module = signed(small_org())
        call = lambda m, x, b, n: m(x, b, n)  # noqa: E731
    else:
        module = signed(ObjectRelationConv(5, 16, k=3, loop=build != "conv loop=False"))
        call = lambda m, x, b, n: m(x, b)  # noqa: E731
    eager, f32 = copy.deepcopy(module), copy.deepcopy(module)
    compiled = torch.compile(module, dynamic=True, fullgraph=True, backend="aot_eager")
    low = precision == "bf16"
    errors = []  # bf16: distances of the compiled and eager gradients from float32's
    for step, sizes in enumerate([[3, 0, 7, 5, 1], [9, 2, 0, 12], [1], [0, 6]]):
        x, b = batch_of(sizes, seed=step)
        for mode in (True, False):
            for m in (module, eager, f32):
                m.train(mode)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=low):
                out, ref = call(compiled, x, b, len(sizes)), call(eager, x, b, len(sizes))
            assert out.dtype == ref.dtype
            got, want = _grads(out, module), _grads(ref, eager)
            if not low:  # float32 sums in another order, through several norms
                torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-4)
                for g, w in zip(got, want):
                    torch.testing.assert_close(g, w, atol=1e-4, rtol=1e-3)
            else:
                # both are bf16 computations: the compiled one is close to the eager
                # one, and as close to the float32 model
                truth = _grads(call(f32, x, b, len(sizes)), f32)
                got, want, truth = (torch.cat([g.flatten() for g in v]) for v in (got, want, truth))
                assert _rel(out, ref) < 2e-2
                assert _rel(got, want) < 0.15
                errors.append((_rel(got, truth), _rel(want, truth)))
            for (name, a), c in zip(module.state_dict().items(), eager.state_dict().values()):
                torch.testing.assert_close(a, c, atol=1e-5, rtol=1e-5, msg=name)
    if low:  # one batch's bf16 error varies with the rounding; their median does not
        compiled_error, eager_error = (sorted(e)[len(e) // 2] for e in zip(*errors))
        assert compiled_error <= 1.25 * eager_error + 0.01


def test_identity_max_equals_the_fused_max_in_eager():
    """The tensor-operation max (compiled) and the hand-fused one (eager) give the
    same values, gradients and statistics, the min of negative-scale channels and
    rows without neighbours included."""
    torch.manual_seed(3)
    fused = signed(ObjectRelationConv(6, 12, k=4, loop=False))
    plain = copy.deepcopy(fused)
    plain.fused = False
    x, b = batch_of([1, 5, 0, 9, 2], channels=6)
    for mode in (True, False):
        fused.train(mode)
        plain.train(mode)
        out_f, out_p = fused(x, b), plain(x, b)
        torch.testing.assert_close(out_p, out_f, atol=1e-5, rtol=1e-4)
        for g, w in zip(_grads(out_p, plain), _grads(out_f, fused)):
            torch.testing.assert_close(g, w, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(plain.norm.module.running_var, fused.norm.module.running_var)


@pytest.mark.slow
def test_inductor_compiles_the_module_with_the_eager_result():
    """Inductor's code for the forward pass (the backward is traced, and checked,
    by the aot_eager tests above; the training step's speed by compile_speed.py)."""
    torch.manual_seed(0)
    org = small_org().eval()
    compiled = torch.compile(org, dynamic=True, fullgraph=True)
    with torch.no_grad():
        for step, sizes in enumerate([[3, 0, 7, 5], [9, 2, 12, 4, 1, 0]]):  # one compile
            x, b = batch_of(sizes, seed=step)
            torch.testing.assert_close(compiled(x, b, len(sizes)), org(x, b, len(sizes)),
                                       atol=1e-5, rtol=1e-4)


def test_compiled_max_pool_keeps_negative_maxima_and_zeros_for_empty_graphs():
    """The traced max pool starts from -inf (the reduction inductor generates): all
    negative graphs keep their max, graphs without nodes give zeros, and the gradient
    reaches the maximising node."""
    from org_pyg.nn.pool import global_max_pool

    pooled = torch.compile(global_max_pool, dynamic=True, fullgraph=True, backend="aot_eager")
    x = -torch.rand(7, 3) - 1.0  # every value negative
    x.requires_grad_(True)
    batch = torch.tensor([0, 0, 0, 2, 2, 3, 3])  # graph 1 has no nodes
    out = pooled(x, batch, 4)
    torch.testing.assert_close(out, global_max_pool(x.detach(), batch, 4))
    assert out[1].eq(0).all() and out[0].lt(-1).all()
    out.sum().backward()
    assert x.grad.sum(0).eq(3).all()  # one unit per non-empty graph and channel
