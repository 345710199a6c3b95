"""The layers' linear map on each GEMM library: the same values and gradients as
``torch.nn.functional.linear``, the ``auto`` choice per CPU, and one graph under
``torch.compile``."""
import copy

import pytest
import torch
import torch._dynamo as dynamo

import org_pyg.nn.linear as linear_module
from org_pyg.nn import ObjectRelationGraph
from org_pyg.nn.linear import gemm_backend, linear, set_gemm_backend

from .helpers import GraphCounter

LIBRARIES = ("aten", "onednn")


def _needs(library):
    if library == "onednn" and not linear_module._onednn_available():
        pytest.skip("this torch build has no oneDNN linear (torch.ops.mkldnn)")


@pytest.fixture
def library(request):
    _needs(request.param)
    previous = set_gemm_backend(request.param)
    assert linear_module._ACTIVE == request.param
    yield request.param
    set_gemm_backend(previous)


def _inputs(rows, bias, transposed=False, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = (torch.randn(33, rows, generator=gen).t() if transposed
         else torch.randn(rows, 33, generator=gen))
    w = torch.randn(17, 33, generator=gen)
    b = torch.randn(17, generator=gen) if bias else None
    return [t if t is None else t.clone().requires_grad_() for t in (x, w, b)]


@pytest.mark.parametrize("library", LIBRARIES, indirect=True)
@pytest.mark.parametrize("rows", [0, 1, 7, 130])
@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("transposed", [False, True])
def test_values_and_gradients_equal_functional_linear(library, rows, bias, transposed):
    ours, ref = _inputs(rows, bias, transposed), _inputs(rows, bias, transposed)
    out = linear(*ours)
    expected = torch.nn.functional.linear(*ref)
    torch.testing.assert_close(out, expected)
    upstream = torch.randn_like(expected)
    (out * upstream).sum().backward()
    (expected * upstream).sum().backward()
    for a, b in zip(ours, ref):
        if a is not None:
            torch.testing.assert_close(a.grad, b.grad)


def test_the_operator_passes_torch_library_checks():
    _needs("onednn")
    x, w, b = (t.detach().requires_grad_() for t in _inputs(6, True))
    torch.library.opcheck(torch.ops.org_pyg.onednn_linear.default, (x, w, b))
    torch.library.opcheck(torch.ops.org_pyg.onednn_linear.default, (x, w, None))


@pytest.mark.parametrize("vendor,capability,expected", [
    ("AuthenticAMD", "AVX512", "onednn"), ("AuthenticAMD", "AVX2", "onednn"),
    ("GenuineIntel", "AVX512", "aten"), ("GenuineIntel", "AVX2", "aten"),
    ("AuthenticAMD", "DEFAULT", "aten"), ("", "AVX512", "aten")])
def test_auto_takes_onednn_on_x86_cpus_that_are_not_intels(monkeypatch, vendor, capability,
                                                           expected):
    _needs("onednn")
    monkeypatch.setattr(linear_module, "_cpu_vendor", lambda: vendor)
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    assert gemm_backend("auto") == expected
    assert gemm_backend("aten") == "aten" and gemm_backend("onednn") == "onednn"


def test_the_environment_variable_chooses_and_a_bad_value_is_named(monkeypatch):
    monkeypatch.setenv("ORG_PYG_CPU_GEMM", "aten")
    assert gemm_backend() == "aten"
    monkeypatch.setenv("ORG_PYG_CPU_GEMM", "mkl")
    with pytest.raises(ValueError, match="ORG_PYG_CPU_GEMM.*'mkl'"):
        gemm_backend()
    with pytest.raises(ValueError, match="ORG_PYG_CPU_GEMM"):
        set_gemm_backend("fast")


@pytest.mark.parametrize("library", ["onednn"], indirect=True)
def test_autocast_and_other_dtypes_go_to_functional_linear(library, monkeypatch):
    def refuse(*args):
        raise AssertionError("the oneDNN operator was called")
    monkeypatch.setattr(linear_module, "_onednn_linear", refuse)
    x, w, b = (t.detach() for t in _inputs(5, True))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert linear(x, w, b).dtype == torch.bfloat16
    assert linear(x.double(), w.double(), b.double()).dtype == torch.float64
    assert linear(x[None], w, b).shape == (1, 5, 17)  # not a [N, F] input
    with pytest.raises(AssertionError, match="oneDNN operator"):
        linear(x, w, b)


def _small_org():
    torch.manual_seed(0)
    return ObjectRelationGraph(channels=(16, 16, 32), fuse_channels=64, out_channels=32,
                               encoder_channels=16).train()


def _step(model, x, batch):
    out = model(x, batch, 4)
    out.square().mean().backward()
    return out.detach(), {n: p.grad.clone() for n, p in model.named_parameters()}


def _graphs():
    gen = torch.Generator().manual_seed(1)
    sizes = torch.tensor([5, 0, 9, 3])
    return torch.rand(int(sizes.sum()), 5, generator=gen), torch.repeat_interleave(
        torch.arange(4), sizes)


def test_the_org_module_trains_the_same_on_both_libraries():
    _needs("onednn")
    x, batch = _graphs()
    results = []
    for library in LIBRARIES:
        previous = set_gemm_backend(library)
        try:
            results.append(_step(_small_org(), x, batch))
        finally:
            set_gemm_backend(previous)
    (out_a, grads_a), (out_b, grads_b) = results
    torch.testing.assert_close(out_a, out_b, rtol=1e-4, atol=1e-5)
    for name in grads_a:
        torch.testing.assert_close(grads_a[name], grads_b[name], rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("library", ["onednn"], indirect=True)
def test_compiled_org_module_on_onednn_is_one_graph_with_the_eager_result(library):
    dynamo.reset()
    eager = _small_org()
    model = copy.deepcopy(eager)
    counter = GraphCounter()
    compiled = torch.compile(model, dynamic=True, fullgraph=True, backend=counter)
    x, batch = _graphs()
    out, grads = _step(eager, x, batch)
    out_c = compiled(x, batch, 4)
    out_c.square().mean().backward()
    assert len(counter.graphs) == 1
    assert any("onednn_linear" in str(node.target) for gm in counter.graphs
               for node in gm.graph.nodes)
    torch.testing.assert_close(out_c, out)
    for name, p in model.named_parameters():
        torch.testing.assert_close(p.grad, grads[name], rtol=1e-4, atol=1e-6)
    dynamo.reset()


@pytest.mark.parametrize("library", ["onednn"], indirect=True)
def test_inductor_calls_the_operator_with_trainable_weights(library):
    """Inductor's own lowering of the oneDNN linear wants constant weights; the
    library's operator is called as it is."""
    dynamo.reset()
    lin = torch.nn.Linear(12, 6)

    def loss(x):
        return linear(x, lin.weight, lin.bias).relu().sum()
    compiled = torch.compile(loss, dynamic=True, fullgraph=True)
    for rows in (3, 8):
        x = torch.randn(rows, 12, requires_grad=True)
        x_ref = x.detach().clone().requires_grad_()
        torch.testing.assert_close(compiled(x), loss(x_ref))
        compiled(x).backward()
        loss(x_ref).backward()
        torch.testing.assert_close(x.grad, x_ref.grad)
    dynamo.reset()


@pytest.mark.parametrize("library", ["onednn"], indirect=True)
def test_torch_func_transforms_work_through_functional_linear(library):
    """``vmap`` and ``grad`` (per-sample gradients, say) see torch's product."""
    from torch.func import grad, vmap

    gen = torch.Generator().manual_seed(2)
    w, b = torch.randn(4, 3, generator=gen), torch.randn(4, generator=gen)
    xs = torch.randn(5, 7, 3, generator=gen)
    torch.testing.assert_close(vmap(lambda x: linear(x, w, b))(xs),
                               torch.nn.functional.linear(xs, w, b))

    def loss(weight, x):
        return linear(x, weight, b).square().sum()
    per_sample = vmap(grad(loss), in_dims=(None, 0))(w, xs)
    for i in range(len(xs)):
        ref = w.clone().requires_grad_()
        torch.nn.functional.linear(xs[i], ref, b).square().sum().backward()
        torch.testing.assert_close(per_sample[i], ref.grad)


@pytest.mark.parametrize("library", LIBRARIES, indirect=True)
def test_mismatched_widths_get_torchs_error(library):
    with pytest.raises(RuntimeError, match="cannot be multiplied"):
        linear(torch.randn(4, 3), torch.randn(5, 2))
