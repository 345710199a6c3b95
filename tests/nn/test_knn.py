import pytest
import torch

from org_pyg import _optional
from org_pyg.nn import knn, knn_graph, knn_table

from .helpers import brute_force_knn, pairs_of

SIZES = [0, 1, 3, 5, 6, 0, 11, 2, 0]  # empty, single node, n <= k, n > k, trailing empty


def _batch(sizes, device="cpu"):
    return torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes)).to(device)


@pytest.mark.parametrize("loop", [True, False])
@pytest.mark.parametrize("flow", ["source_to_target", "target_to_source"])
@pytest.mark.parametrize("k", [1, 3, 5])
def test_knn_graph_matches_brute_force(device, loop, flow, k):
    torch.manual_seed(k)
    batch = _batch(SIZES, device)
    x = torch.randn(batch.numel(), 4, device=device)
    edge_index = knn_graph(x, k, batch, loop=loop, flow=flow, batch_size=len(SIZES))
    query_row = 1 if flow == "source_to_target" else 0
    got = pairs_of(edge_index.cpu(), query_row)
    want = brute_force_knn(x.cpu(), x.cpu(), k, batch.cpu(), batch.cpu(),
                           exclude_self=not loop)
    assert got == want
    assert edge_index.size(1) == len(want)  # no duplicate edges
    if loop:
        assert all((i, i) in got for i in range(batch.numel()))
    else:
        assert not any(q == n for q, n in got)


def test_graphs_smaller_than_k_connect_all_nodes():
    batch = _batch([3, 1])
    x = torch.randn(4, 2)
    ei = knn_graph(x, 5, batch, loop=False)
    assert pairs_of(ei, 1) == {(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)}
    ei = knn_graph(x, 5, batch, loop=True)
    assert (3, 3) in pairs_of(ei, 1) and ei.size(1) == 9 + 1


def test_edges_grouped_by_node_nearest_first():
    x = torch.tensor([[0.0], [1.0], [3.0], [7.0]])
    ei = knn_graph(x, 2, loop=False)
    # source_to_target: row 1 is the node, row 0 its neighbours, nearest first
    assert ei.tolist() == [[1, 2, 0, 2, 1, 0, 2, 1], [0, 0, 1, 1, 2, 2, 3, 3]]


def test_ties_broken_by_node_index():
    x = torch.zeros(6, 3)  # all points identical
    table = knn_table(x, None, 3, loop=False, backend="torch")
    assert table.index.tolist() == [[1, 2, 3], [0, 2, 3], [0, 1, 3],
                                    [0, 1, 2], [0, 1, 2], [0, 1, 2]]
    x64 = x.double()
    assert torch.equal(knn_table(x64, None, 3, loop=False, backend="torch").index,
                       table.index)
    # every backend keeps exactly k neighbours per node, the node itself excluded
    for backend in ["auto"] + (["torch_cluster"] if _optional.WITH_TORCH_CLUSTER else []):
        edge_index = knn_graph(x, 3, loop=False, backend=backend)
        assert edge_index.size(1) == 18 and bool((edge_index[0] != edge_index[1]).all())


def test_knn_bipartite_matches_brute_force(device):
    torch.manual_seed(1)
    batch_x = _batch([4, 0, 7, 2], device)
    batch_y = _batch([3, 2, 0, 4], device)
    x = torch.randn(batch_x.numel(), 3, device=device)
    y = torch.randn(batch_y.numel(), 3, device=device)
    assign = knn(x, y, 3, batch_x, batch_y)
    assert pairs_of(assign.cpu(), 0) == brute_force_knn(x.cpu(), y.cpu(), 3, batch_x.cpu(),
                                                        batch_y.cpu())
    # queries of graph 1 find nothing: graph 1 has no points in x
    assert not (assign[0] == 3).any() and not (assign[0] == 4).any()


def test_batch_size_with_trailing_empty_graphs():
    batch = _batch([3, 4])
    x = torch.randn(7, 2)
    a = knn_graph(x, 2, batch)
    b = knn_graph(x, 2, batch, batch_size=5)
    assert torch.equal(a, b)
    with pytest.raises(ValueError, match="batch_size"):
        knn_graph(x, 2, batch, batch_size=1)


def test_cosine_distance_ranks_by_angle():
    x = torch.tensor([[1.0, 0.0], [10.0, 1.0], [0.0, 1.0], [0.1, 0.0]])
    ei = knn_graph(x, 1, loop=False, cosine=True)
    # node 0's nearest by angle is node 3 (same direction), not node 1
    assert pairs_of(ei, 1) >= {(0, 3), (3, 0)}


def test_empty_input():
    x = torch.zeros(0, 3)
    assert knn_graph(x, 3).shape == (2, 0)
    assert knn_graph(x, 3, torch.zeros(0, dtype=torch.long)).shape == (2, 0)


def test_large_graph_is_chunked_and_exact(monkeypatch):
    import importlib

    knn_module = importlib.import_module("org_pyg.nn.knn")
    monkeypatch.setattr(knn_module, "_MAX_BLOCK", 64)  # force many query chunks
    torch.manual_seed(0)
    batch = _batch([30, 25])
    x = torch.randn(55, 3)
    got = pairs_of(knn_graph(x, 4, batch, loop=True), 1)
    assert got == brute_force_knn(x, x, 4, batch, batch)


@pytest.mark.parametrize("bad, match", [
    (dict(k=0), "k must be"),
    (dict(batch=torch.tensor([1, 0, 0, 1])), "sorted"),
    (dict(batch=torch.tensor([0, 0, 1])), "entries"),
    (dict(x=torch.ones(4, 2, dtype=torch.bool)), "floating-point or integer"),
    (dict(flow="down"), "flow"),
    (dict(backend="faiss"), "backend"),
])
def test_bad_input_raises_value_error(bad, match):
    args = dict(x=torch.randn(4, 2), k=2, batch=torch.tensor([0, 0, 1, 1]))
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        knn_graph(**args)


def test_knn_mismatched_feature_widths():
    with pytest.raises(ValueError, match="same number of features"):
        knn(torch.randn(3, 2), torch.randn(3, 4), 2)


@pytest.mark.skipif(not _optional.WITH_TORCH_CLUSTER, reason="torch-cluster not installed")
@pytest.mark.parametrize("loop", [True, False])
def test_torch_cluster_backend_equals_torch(loop):
    torch.manual_seed(3)
    batch = _batch(SIZES)
    x = torch.randn(batch.numel(), 6)
    a = knn_graph(x, 4, batch, loop=loop, backend="torch")
    b = knn_graph(x, 4, batch, loop=loop, backend="torch_cluster")
    assert pairs_of(a, 1) == pairs_of(b, 1)
    ta = knn_table(x, None, 4, batch, loop=loop, backend="torch")
    tb = knn_table(x, None, 4, batch, loop=loop, backend="torch_cluster")
    assert torch.equal(ta.mask.sum(1), tb.mask.sum(1))


@pytest.mark.skipif(not _optional.WITH_PYG_LIB_KNN, reason="pyg-lib with knn not installed")
def test_pyg_lib_backend_equals_torch():
    torch.manual_seed(4)
    batch = _batch(SIZES)
    x = torch.randn(batch.numel(), 6)
    a = knn_graph(x, 4, batch, backend="torch")
    b = knn_graph(x, 4, batch, backend="pyg_lib")
    assert pairs_of(a, 1) == pairs_of(b, 1)


def test_missing_optional_backend_names_the_package(monkeypatch):
    monkeypatch.setattr(_optional, "WITH_TORCH_CLUSTER", False)
    with pytest.raises(ImportError, match="torch-cluster"):
        knn_graph(torch.randn(4, 2), 2, backend="torch_cluster")


def test_auto_backend_choice(monkeypatch):
    knn_module = __import__("importlib").import_module("org_pyg.nn.knn")
    cpu = torch.device("cpu")
    monkeypatch.setattr(_optional, "WITH_TORCH_CLUSTER", True)
    # an installed torch-cluster is never picked implicitly: it is outside the
    # exactness and loop guarantees
    assert knn_module._resolve_backend("auto", cpu, 5, False) == "torch"
    assert knn_module._resolve_backend("auto", cpu, 64, False) == "torch"
    assert knn_module._resolve_backend("auto", cpu, 5, True) == "torch"
    assert knn_module._resolve_backend("auto", torch.device("cuda"), 5, False) == "torch"
    monkeypatch.setattr(_optional, "WITH_TORCH_CLUSTER", False)
    assert knn_module._resolve_backend("auto", cpu, 5, False) == "torch"


def test_auto_takes_the_tree_for_large_low_dimensional_graphs():
    knn_module = __import__("importlib").import_module("org_pyg.nn.knn")
    cpu = torch.device("cpu")
    resolve = knn_module._resolve_backend
    for max_features, min_nodes in knn_module._TREE_MIN_NODES:
        big = torch.zeros(min_nodes, dtype=torch.long)
        small = torch.arange(4).repeat_interleave(min_nodes // 4 + 1)  # many, each below
        assert resolve("auto", cpu, max_features, False, big) == "scipy"
        assert resolve("auto", cpu, max_features, True, big) == "scipy"  # cosine too
        assert resolve("auto", cpu, max_features, False, big[1:]) != "scipy"
        assert resolve("auto", cpu, max_features, False, small) != "scipy"
        assert resolve("auto", torch.device("cuda"), max_features, False, big) == "torch"
    widest = knn_module._TREE_MIN_NODES[-1][0]
    assert resolve("auto", cpu, widest + 1, False, torch.zeros(10 ** 5, dtype=torch.long)) \
        == "torch"
    # what knn_graph runs: the same edges either way
    torch.manual_seed(5)
    x = torch.rand(300, 3)
    assert torch.equal(knn_graph(x, 4), knn_graph(x, 4, backend="scipy"))


def _sets(table):
    return [set(r[m].tolist()) for r, m in zip(table.index, table.mask)]


@pytest.mark.parametrize("loop", [True, False])
@pytest.mark.parametrize("k", [1, 3, 5, 12])
def test_scipy_backend_equals_torch(device, loop, k):
    torch.manual_seed(k)
    batch = _batch(SIZES, device)
    x = torch.randn(batch.numel(), 3, device=device)
    a = knn_table(x, None, k, batch, loop=loop, backend="torch", batch_size=len(SIZES))
    b = knn_table(x, None, k, batch, loop=loop, backend="scipy", batch_size=len(SIZES))
    assert b.index.device == x.device
    assert a.index.shape == b.index.shape and torch.equal(a.mask, b.mask)
    assert _sets(a) == _sets(b)
    assert torch.equal(a.index[:, :1], b.index[:, :1])  # nearest (or the node) first
    for flow in ("source_to_target", "target_to_source"):
        ea = knn_graph(x, k, batch, loop=loop, flow=flow, backend="torch")
        eb = knn_graph(x, k, batch, loop=loop, flow=flow, backend="scipy")
        assert pairs_of(ea.cpu(), 1) == pairs_of(eb.cpu(), 1)


def test_scipy_backend_bipartite_and_cosine():
    torch.manual_seed(2)
    batch_x, batch_y = _batch([4, 0, 7, 2]), _batch([3, 2, 0, 4])
    x, y = torch.randn(13, 3), torch.randn(9, 3)
    a = knn(x, y, 3, batch_x, batch_y, backend="scipy")
    assert pairs_of(a, 0) == brute_force_knn(x, y, 3, batch_x, batch_y)
    assert not (a[0] == 3).any() and not (a[0] == 4).any()  # graph 1 has no points in x
    x = torch.tensor([[1.0, 0.0], [10.0, 1.0], [0.0, 1.0], [0.1, 0.0]])
    assert pairs_of(knn_graph(x, 1, cosine=True, backend="scipy"), 1) >= {(0, 3), (3, 0)}


def test_scipy_backend_ties_broken_by_index():
    x = torch.zeros(6, 3)
    for loop, want in ((False, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2], [0, 1, 2],
                                [0, 1, 2]]),
                       (True, [[0, 1, 2], [1, 0, 2], [2, 0, 1], [3, 0, 1], [4, 0, 1],
                               [5, 0, 1]])):
        assert knn_table(x, None, 3, loop=loop, backend="scipy").index.tolist() == want
    # a grid: the k-th neighbour ties with others; both backends take the lower indices
    g = torch.arange(6.0)
    grid = torch.cartesian_prod(g, g, g)
    for k in (4, 7, 10):
        a = knn_table(grid, None, k, loop=False, backend="torch")
        b = knn_table(grid, None, k, loop=False, backend="scipy")
        assert _sets(a) == _sets(b)
