"""kNN neighbour sets are exact (up to ties) with respect to float64 distances of the
given values: far from the origin, for low-precision and integer input, under reduced
float32 matmul precision and inside autocast regions."""
import contextlib
import importlib

import pytest
import torch

from org_pyg.nn import knn, knn_graph, knn_table, search

knn_module = importlib.import_module("org_pyg.nn.knn")

SIZES = [0, 1, 2, 5, 40, 0, 100, 3, 0]  # empty, single node, n <= k, n > k, trailing empty
OFFSETS = [0.0, 1e3, 1e5, 1e6]


def _batch(sizes, device="cpu"):
    return torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes)).to(device)


def _points(n, features, offset, dtype, seed=0, device="cpu"):
    """``offset`` + unit-spread points, rounded to ``dtype`` (integers: spread 20)."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(n, features, generator=g, dtype=torch.float64)
    if not dtype.is_floating_point:
        return (offset + (20 * base).round()).to(dtype).to(device)
    return (offset + base).to(dtype).to(device)


def _true_distances(x, y, k, batch_x, batch_y, exclude_self):
    """Per query, the ``k`` smallest float64 squared distances (sorted)."""
    x64, y64 = x.cpu().double(), y.cpu().double()
    batch_x, batch_y = batch_x.cpu(), batch_y.cpu()
    out = []
    for q in range(y64.size(0)):
        cand = (batch_x == batch_y[q]).nonzero().view(-1)
        if exclude_self:
            cand = cand[cand != q]
        dist = ((x64[cand] - y64[q]) ** 2).sum(-1)
        out.append(dist.sort().values[:k])
    return out


def _table_distances(table, x, y):
    x64, y64 = x.cpu().double(), y.cpu().double()
    index, mask = table.index.cpu(), table.mask.cpu()
    out = []
    for q in range(index.size(0)):
        nbrs = index[q][mask[q]]
        assert nbrs.unique().numel() == nbrs.numel(), f"query {q} repeats a neighbour"
        out.append(((x64[nbrs] - y64[q]) ** 2).sum(-1).sort().values)
    return out


def _wrong_rows(got, want):
    return [q for q, (a, b) in enumerate(zip(got, want)) if not torch.equal(a, b)]


def _check_graph(x, batch, k, loop, backend="torch"):
    table = knn_table(x, None, k, batch, loop=loop, backend=backend)
    want = _true_distances(x, x, k, batch, batch, exclude_self=not loop)
    assert _wrong_rows(_table_distances(table, x, x), want) == []
    if loop:  # the node itself, first, in every row
        rows = torch.arange(x.size(0), device=x.device)
        assert torch.equal(table.index[:, 0], rows) and bool(table.mask[:, 0].all())
    else:
        rows = torch.arange(x.size(0), device=x.device)[:, None]
        assert not bool(((table.index == rows) & table.mask).any())
    return table


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16, torch.int64],
                         ids=str)
@pytest.mark.parametrize("loop", [True, False])
def test_knn_graph_exact_far_from_origin(device, offset, dtype, loop):
    batch = _batch(SIZES, device)
    x = _points(batch.numel(), 3, offset, dtype, seed=int(offset) % 97, device=device)
    _check_graph(x, batch, 5, loop)


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.int64], ids=str)
@pytest.mark.parametrize("loop", [True, False])
def test_tree_backend_exact_far_from_origin(offset, dtype, loop):
    batch = _batch(SIZES)
    x = _points(batch.numel(), 3, offset, dtype, seed=int(offset) % 89)
    table = _check_graph(x, batch, 5, loop, backend="scipy")
    assert torch.equal(table.mask, knn_table(x, None, 5, batch, loop=loop).mask)
    y = _points(50, 3, offset, dtype, seed=3)
    batch_y = _batch([10, 0, 5, 5, 20, 0, 10])
    got = knn_table(x, y, 4, batch, batch_y, backend="scipy")
    want = _true_distances(x, y, 4, batch, batch_y, exclude_self=False)
    assert _wrong_rows(_table_distances(got, x, y), want) == []


@pytest.mark.parametrize("offset", OFFSETS)
def test_issue_example_three_graphs_of_100(offset):
    # Before exact re-ranking, 243 of these 300 nodes got a wrong set at offset 1e3.
    torch.manual_seed(0)
    x = offset + torch.randn(300, 3)
    batch = _batch([100, 100, 100])
    for k in (5, 16):
        _check_graph(x, batch, k, loop=False)
        ei = knn_graph(x, k, batch, loop=False)
        assert ei.size(1) == 300 * k


def test_plain_float32_expansion_is_wrong_on_this_data():
    """The data above is hard: ranking |x|^2 + |y|^2 - 2 x.y in float32 without a
    shift picks wrong sets for most nodes, so the exactness tests can fail."""
    torch.manual_seed(0)
    x = 1e5 + torch.randn(100, 3)
    dist = (x * x).sum(-1)[:, None] + (x * x).sum(-1)[None, :] - 2 * x @ x.T
    dist.fill_diagonal_(float("inf"))
    naive = dist.topk(5, largest=False).indices
    x64 = x.double()
    true = torch.cdist(x64, x64).fill_diagonal_(float("inf")).topk(5, largest=False).indices
    wrong = sum(set(a.tolist()) != set(b.tolist()) for a, b in zip(naive, true))
    assert wrong > 50


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.int32], ids=str)
def test_knn_bipartite_exact(device, offset, dtype):
    batch_x = _batch([4, 0, 60, 2, 30], device)
    batch_y = _batch([3, 2, 0, 40, 7], device)
    x = _points(batch_x.numel(), 3, offset, dtype, seed=1, device=device)
    y = _points(batch_y.numel(), 3, offset, dtype, seed=2, device=device)
    table = knn_table(x, y, 6, batch_x, batch_y, backend="torch")
    want = _true_distances(x, y, 6, batch_x, batch_y, exclude_self=False)
    assert _wrong_rows(_table_distances(table, x, y), want) == []
    assign = knn(x, y, 6, batch_x, batch_y)
    assert assign.size(1) == sum(len(w) for w in want)
    assert not bool(((assign[0] >= 3) & (assign[0] < 5)).any())  # graph 1: no points in x


@contextlib.contextmanager
def _matmul_precision(value):
    before = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(value)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(before)


@pytest.mark.parametrize("offset", [0.0, 1e3, 1e6])
def test_exact_under_medium_matmul_precision(offset):
    batch = _batch(SIZES)
    x = _points(batch.numel(), 16, offset, torch.float32, seed=3)
    with _matmul_precision("medium"):
        assert not search.exact_fp32_matmul(x.device)
        _check_graph(x, batch, 5, loop=True)
        _check_graph(x, batch, 5, loop=False)
    assert search.exact_fp32_matmul(x.device)


@pytest.mark.parametrize("offset", [0.0, 1e3, 1e5])
def test_exact_inside_autocast(device, offset):
    batch = _batch(SIZES, device)
    x = _points(batch.numel(), 8, offset, torch.float32, seed=4, device=device)
    dtype = torch.bfloat16 if device.type == "cpu" else torch.float16
    with torch.autocast(device.type, dtype=dtype):
        table = _check_graph(x, batch, 5, loop=False)
        assert torch.get_autocast_dtype(device.type) == dtype  # the caller's region is intact
    with torch.autocast(device.type, dtype=dtype), _matmul_precision("medium"):
        assert torch.equal(knn_table(x, None, 5, batch, loop=False).index, table.index)


def test_bf16_input_is_ranked_in_float32_or_better():
    # bf16 values 1024 apart at 1e6 collapse to a few distinct points: heavy ties.
    batch = _batch([50, 50])
    x = _points(100, 3, 1e3, torch.bfloat16, seed=5)
    _check_graph(x, batch, 8, loop=False)
    table = knn_table(x, None, 8, batch, loop=False)
    assert torch.equal(table.index, knn_table(x.float(), None, 8, batch, loop=False).index)


def test_integer_input_matches_float64():
    batch = _batch([7, 30])
    x = _points(37, 2, 1e6, torch.int64, seed=6)
    a = knn_table(x, None, 4, batch, loop=False)
    b = knn_table(x.double(), None, 4, batch, loop=False)
    assert torch.equal(a.index, b.index) and torch.equal(a.mask, b.mask)
    # integers beyond float32's 24-bit mantissa still rank exactly
    big = torch.tensor([[2 ** 40], [2 ** 40 + 1], [2 ** 40 + 3], [2 ** 40 + 7]])
    assert knn_graph(big, 1, loop=False).tolist() == [[1, 0, 1, 2], [0, 1, 2, 3]]


def test_loop_keeps_each_node_first_among_duplicates():
    # Every point appears three times; a lower-index duplicate must not push the
    # node itself out of its own neighbourhood.
    base = torch.randn(10, 3)
    x = base.repeat(3, 1)[torch.randperm(30)]
    batch = torch.zeros(30, dtype=torch.long)
    for k in (1, 2, 3, 5):
        table = _check_graph(x, batch, k, loop=True)
        assert table.index.size(1) == k
        ei = knn_graph(x, k, batch, loop=True)
        assert all(pair in set(zip(ei[0].tolist(), ei[1].tolist())) for pair in
                   ((i, i) for i in range(30)))
    x0 = torch.zeros(6, 2)  # all identical: the node, then the lowest other indices
    assert knn_table(x0, None, 3, loop=True).index.tolist() == [
        [0, 1, 2], [1, 0, 2], [2, 0, 1], [3, 0, 1], [4, 0, 1], [5, 0, 1]]


@pytest.mark.parametrize("offset", [0.0, 1e5])
def test_cosine_exact(offset):
    batch = _batch([20, 33])
    x = _points(53, 4, offset, torch.float32, seed=7) - offset + 0.01 * offset
    table = knn_table(x, None, 4, batch, loop=False, cosine=True)
    unit = torch.nn.functional.normalize(x.double(), dim=-1)
    want = _true_distances(unit, unit, 4, batch, batch, exclude_self=True)
    assert _wrong_rows(_table_distances(table, unit, unit), want) == []


def test_chunked_exact_far_from_origin(monkeypatch):
    monkeypatch.setattr(knn_module, "_MAX_BLOCK", 256)  # many query chunks, scan chunks
    batch = _batch([70, 0, 45])
    x = _points(115, 3, 1e5, torch.float32, seed=8)
    x[10:20] = x[0]  # duplicates: the exact scan runs, chunked
    _check_graph(x, batch, 6, loop=True)
    _check_graph(x, batch, 6, loop=False)


def test_single_graph_chunked_exact(monkeypatch):
    monkeypatch.setattr(knn_module, "_MAX_BLOCK", 300)  # one graph, several row blocks
    x = _points(90, 2, 1e6, torch.float32, seed=9)
    batch = torch.zeros(90, dtype=torch.long)
    a = _check_graph(x, batch, 7, loop=False)
    monkeypatch.undo()
    assert torch.equal(knn_table(x, None, 7, batch, loop=False).index, a.index)


def test_table_width_is_min_k_n_max():
    batch = _batch([3, 2])
    x = torch.randn(5, 2)
    for loop in (True, False):
        for k in (1, 2, 3, 4, 8):
            table = knn_table(x, None, k, batch, loop=loop)
            assert table.index.shape == (5, min(k, 3))
            assert table.degree.tolist() == [min(k, n - (not loop)) for n in (3, 3, 3, 2, 2)]
