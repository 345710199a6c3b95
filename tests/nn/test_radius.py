import math

import pytest
import torch

from org_pyg import _optional
from org_pyg.nn import radius, radius_graph
from org_pyg.nn.radius import BACKENDS, _resolve_backend

SIZES = [0, 1, 3, 7, 0, 12, 2, 0]  # empty, single node, small, larger, trailing empty


def _batch(sizes, device="cpu"):
    return torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes)).to(device)


def _backends():
    out = [pytest.param("torch", id="torch"), pytest.param("scipy", id="scipy")]
    out.append(pytest.param("torch_cluster", id="torch_cluster", marks=pytest.mark.skipif(
        not _optional.WITH_TORCH_CLUSTER,
        reason="torch-cluster is optional and not installed (CI installs it)")))
    return out


def brute_force_radius(x, y, r, batch_x, batch_y, max_nn=None, exclude_self=False):
    """Ordered (query, neighbour) pairs: float64 differences, ``d^2 < r^2``, nearest
    first, ties by index, at most ``max_nn`` per query."""
    x64, y64 = x.double().cpu(), y.double().cpu()
    batch_x, batch_y = batch_x.cpu(), batch_y.cpu()
    out = []
    for q in range(y64.size(0)):
        found = []
        for n in range(x64.size(0)):
            if batch_x[n] != batch_y[q] or (exclude_self and n == q):
                continue
            d2 = float(((x64[n] - y64[q]) ** 2).sum())
            if d2 < r * r:
                found.append((d2, n))
        found.sort()
        if max_nn is not None:
            found = found[:max_nn]
        out.extend((q, n) for _, n in found)
    return out


def _pairs(edge_index, query_row):
    return list(zip(edge_index[query_row].tolist(), edge_index[1 - query_row].tolist()))


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("offset", [0.0, 1e3, 1e5])
@pytest.mark.parametrize("loop", [False, True])
@pytest.mark.parametrize("max_nn", [None, 3, 32])
def test_radius_graph_matches_brute_force(backend, offset, loop, max_nn):
    torch.manual_seed(int(offset) % 97 + loop + (max_nn or 0))
    batch = _batch(SIZES)
    x = (torch.rand(batch.numel(), 3) + offset).float()
    r = 0.6
    ei = radius_graph(x, r, batch, loop=loop, max_num_neighbors=max_nn,
                      batch_size=len(SIZES), backend=backend)
    want = brute_force_radius(x, x, r, batch, batch, max_nn, exclude_self=not loop)
    assert _pairs(ei, 1) == want  # same pairs, same order (grouped, nearest first)
    assert ei.dtype == torch.long and ei.size(1) == len(want)


def test_radius_graph_on_device_matches_brute_force(device):
    torch.manual_seed(0)
    batch = _batch(SIZES, device)
    x = torch.rand(batch.numel(), 2, device=device) * 3 + 1e4
    ei = radius_graph(x, 1.0, batch, max_num_neighbors=4)
    assert ei.device == x.device
    assert _pairs(ei.cpu(), 1) == brute_force_radius(x, x, 1.0, batch, batch, 4, True)


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("offset", [0.0, 1e4])
def test_bipartite_radius_matches_brute_force(backend, offset):
    torch.manual_seed(1)
    sizes_x, sizes_y = [4, 0, 9, 3, 5], [2, 3, 0, 6, 4]  # each side has an empty graph
    bx, by = _batch(sizes_x), _batch(sizes_y)
    x = (torch.rand(bx.numel(), 3) + offset).double()
    y = (torch.rand(by.numel(), 3) + offset).double()
    got = radius(x, y, 0.7, bx, by, max_num_neighbors=4, backend=backend)
    assert _pairs(got, 0) == brute_force_radius(x, y, 0.7, bx, by, 4)
    got = radius(x, y, 0.7, bx, by, max_num_neighbors=None, backend=backend)
    assert _pairs(got, 0) == brute_force_radius(x, y, 0.7, bx, by)


def test_flow_swaps_rows():
    torch.manual_seed(2)
    x = torch.rand(20, 2)
    a = radius_graph(x, 0.4, flow="source_to_target")
    b = radius_graph(x, 0.4, flow="target_to_source")
    assert a.size(1) > 0 and torch.equal(a, b.flip(0))
    assert _pairs(b, 0) == brute_force_radius(x, x, 0.4, torch.zeros(20, dtype=torch.long),
                                              torch.zeros(20, dtype=torch.long),
                                              32, exclude_self=True)


def test_boundary_is_excluded_like_torch_cluster():
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    for backend in ("torch", "scipy"):
        assert radius_graph(x, 1.0, backend=backend).size(1) == 0
        ei = radius_graph(x, 1.0 + 1e-6, backend=backend)
        assert sorted(_pairs(ei, 1)) == [(0, 1), (1, 0)]
        # r = 0: nothing is strictly closer than 0, not even the node itself
        assert radius_graph(x, 0.0, loop=True, backend=backend).size(1) == 0


@pytest.mark.parametrize("backend", ["torch", "scipy"])
def test_max_num_neighbors_keeps_the_nearest_ties_by_index(backend):
    x = torch.zeros(6, 3)  # all points identical: every distance ties
    ei = radius_graph(x, 1.0, max_num_neighbors=2, backend=backend)
    assert _pairs(ei, 1) == [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1),
                             (3, 0), (3, 1), (4, 0), (4, 1), (5, 0), (5, 1)]
    line = torch.tensor([[0.0], [3.0], [1.0], [2.0], [0.5]])
    ei = radius_graph(line, 10.0, max_num_neighbors=2, loop=True, backend=backend)
    assert _pairs(ei, 1)[:2] == [(0, 0), (0, 4)]  # itself, then the nearest
    assert _pairs(ei, 1)[2:4] == [(1, 1), (1, 3)]


def test_empty_and_single_node_graphs():
    empty = torch.zeros(0, 3)
    assert radius_graph(empty, 1.0).shape == (2, 0)
    assert radius(empty, torch.rand(4, 3), 1.0).shape == (2, 0)
    assert radius(torch.rand(4, 3), empty, 1.0).shape == (2, 0)
    one = torch.rand(1, 3)
    assert radius_graph(one, 1.0).shape == (2, 0)
    assert radius_graph(one, 1.0, loop=True).tolist() == [[0], [0]]
    # batch_size larger than the batch vector needs: trailing empty graphs
    x = torch.rand(5, 2)
    batch = torch.tensor([0, 0, 1, 1, 1])
    a = radius_graph(x, 2.0, batch, batch_size=7)
    assert torch.equal(a, radius_graph(x, 2.0, batch))
    assert a.size(1) == 2 + 6


def test_integer_and_low_precision_input():
    xi = torch.tensor([[0, 0], [1, 0], [3, 0], [3, 1]])
    ei = radius_graph(xi, 1.5)
    assert sorted(_pairs(ei, 1)) == [(0, 1), (1, 0), (2, 3), (3, 2)]
    assert torch.equal(radius(xi, xi[:1], 1.5), torch.tensor([[0, 0], [0, 1]]))
    torch.manual_seed(3)
    x = torch.rand(30, 3)
    want = brute_force_radius(x.half(), x.half(), 0.4, torch.zeros(30, dtype=torch.long),
                              torch.zeros(30, dtype=torch.long), 32, True)
    assert _pairs(radius_graph(x.half(), 0.4), 1) == want
    # a 1-D tensor is a set of scalars
    assert torch.equal(radius_graph(torch.tensor([0.0, 0.5, 2.0]), 1.0),
                       radius_graph(torch.tensor([[0.0], [0.5], [2.0]]), 1.0))


def test_autocast_does_not_lower_the_precision():
    torch.manual_seed(4)
    batch = _batch([40, 25])
    x = torch.rand(65, 3) * 10 + 1e3
    want = brute_force_radius(x, x, 2.0, batch, batch, 8, True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = radius_graph(x, 2.0, batch, max_num_neighbors=8, backend="torch")
    assert _pairs(got, 1) == want


def test_reduced_float32_matmul_precision_keeps_results_exact():
    torch.manual_seed(6)
    batch = _batch([50, 30])
    x = torch.rand(80, 3) + 500.0
    want = brute_force_radius(x, x, 0.3, batch, batch, 5, True)
    before = torch.get_float32_matmul_precision()
    try:
        torch.set_float32_matmul_precision("medium")  # may allow bf16 matmul inputs
        got = radius_graph(x, 0.3, batch, max_num_neighbors=5, backend="torch")
    finally:
        torch.set_float32_matmul_precision(before)
    assert _pairs(got, 1) == want


def test_far_from_origin_no_cancellation():
    # neighbours 1e-3 apart at 1e6 from the origin (float64): |x|^2 - 2xy + |y|^2
    # would lose every digit; the exact check keeps them
    base = torch.tensor([[1e6, -1e6, 1e6]], dtype=torch.float64)
    steps = torch.arange(10, dtype=torch.float64)[:, None] * torch.tensor([[1e-3, 0, 0]])
    x = base + steps
    ei = radius_graph(x, 1.5e-3, backend="torch", max_num_neighbors=None)
    want = [(i, j) for i in range(10) for j in (i - 1, i + 1) if 0 <= j < 10]
    assert sorted(_pairs(ei, 1)) == sorted(want)


def test_backends_agree_on_a_large_graph():
    torch.manual_seed(5)
    batch = _batch([2500, 1500])
    x = torch.rand(4000, 3) * 10 + 100
    ref = radius_graph(x, 0.5, batch, max_num_neighbors=10, backend="torch")
    assert ref.size(1) > 4000
    assert torch.equal(radius_graph(x, 0.5, batch, max_num_neighbors=10,
                                    backend="scipy", num_workers=2), ref)
    if _optional.WITH_TORCH_CLUSTER:
        assert torch.equal(radius_graph(x, 0.5, batch, max_num_neighbors=10,
                                        backend="torch_cluster"), ref)
    # "auto" picks a tree for low-dimensional large graphs on CPU
    assert _resolve_backend("auto", x.device, 3, 2500) in ("scipy", "torch_cluster")
    assert _resolve_backend("auto", x.device, 64, 2500) == "torch"
    assert _resolve_backend("auto", x.device, 3, 50) == "torch"
    assert torch.equal(radius_graph(x, 0.5, batch, max_num_neighbors=10), ref)


@pytest.mark.parametrize("call, match", [
    (lambda: radius_graph(torch.rand(4, 2), -1.0), "r must be"),
    (lambda: radius_graph(torch.rand(4, 2), float("nan")), "r must be"),
    (lambda: radius_graph(torch.rand(4, 2), "1"), "r must be"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, max_num_neighbors=0), "max_num_neighbors"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, max_num_neighbors=2.5),
     "max_num_neighbors"),
    (lambda: radius_graph(torch.rand(4, 2, 1), 1.0), "x must have shape"),
    (lambda: radius_graph([[0.0]], 1.0), "x must be a torch.Tensor"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, torch.tensor([1, 0, 0, 0])),
     "batch must be sorted"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, torch.tensor([0, 0, 0])),
     "batch has 3 entries"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, flow="up"), "flow"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, backend="kd"), "backend"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, num_workers=0), "num_workers"),
    (lambda: radius_graph(torch.rand(4, 2), 1.0, torch.tensor([0, 0, 1, 1]),
                          batch_size=1), "batch_size"),
    (lambda: radius(torch.rand(4, 2), torch.rand(3, 3), 1.0), "same number of features"),
    (lambda: radius(torch.rand(4, 2), torch.rand(3, 2), 1.0, None,
                    torch.tensor([0, 1])), "batch_y has 2 entries"),
    (lambda: radius(torch.rand(4, 2), torch.ones(3, 2, dtype=torch.bool), 1.0),
     "y must hold real numbers"),
    (lambda: radius(torch.rand(4, 2), None, 1.0), "y must be"),
])
def test_errors_name_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_backend_names_and_availability():
    assert BACKENDS == ("auto", "torch", "scipy", "torch_cluster")
    if not _optional.WITH_TORCH_CLUSTER:
        with pytest.raises(ImportError, match="torch-cluster"):
            radius_graph(torch.rand(4, 2), 1.0, backend="torch_cluster")
    assert math.isclose(float(radius_graph(torch.rand(3, 1), math.inf).size(1)), 6.0)
