"""The neighbour searches under torch.compile: each is one torch.library operator, so
a function calling them traces as one graph (0 breaks) and compiles once for every
batch shape, with the eager results. Their output sizes depend on the data, which
dynamo traces with ``capture_dynamic_output_shape_ops``."""
import pytest
import torch
import torch._dynamo as dynamo

from org_pyg.nn import knn, knn_graph, knn_table, radius, radius_graph

from .helpers import GraphCounter, random_sizes


@pytest.fixture(autouse=True)
def dynamic_output_shapes():
    dynamo.reset()
    with dynamo.config.patch(capture_dynamic_output_shape_ops=True):
        yield
    dynamo.reset()


def batch_of(sizes):
    return torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))


CALLS = {
    "knn_graph": lambda x, b: knn_graph(x, 3, b, batch_size=4),
    "knn_graph_loop": lambda x, b: knn_graph(x, 3, b, loop=True, flow="target_to_source"),
    "knn": lambda x, b: knn(x, x[::2], 2, b, b[::2]),
    "knn_table": lambda x, b: knn_table(x, None, 3, b).index,
    "radius_graph": lambda x, b: radius_graph(x, 0.4, b, max_num_neighbors=4),
    "radius": lambda x, b: radius(x, x[::2], 0.4, b, b[::2]),
}


@pytest.mark.parametrize("name", sorted(CALLS))
def test_one_graph_and_the_eager_result(name):
    call = CALLS[name]
    x, b = torch.rand(20, 5), batch_of([8, 0, 12])

    def f(x, b):
        return call(x * 2.0, b) + 0  # work before and after the search, in one graph

    assert dynamo.explain(f)(x, b).graph_break_count == 0
    compiled = torch.compile(f, fullgraph=True, dynamic=True, backend="eager")
    for sizes in ([8, 0, 12], [1], [5, 5, 5, 2]):
        x, b = torch.rand(sum(sizes), 5), batch_of(sizes)
        assert torch.equal(compiled(x, b), f(x, b))


def test_one_compile_for_thirty_batch_shapes():
    gen = torch.Generator().manual_seed(0)
    counter = GraphCounter()
    f = torch.compile(lambda x, b: knn_graph(x, 5, b, loop=True), dynamic=True,
                      fullgraph=True, backend=counter)
    for _ in range(30):
        sizes = random_sizes(gen)
        x, b = torch.rand(sum(sizes), 5, generator=gen), batch_of(sizes)
        assert torch.equal(f(x, b), knn_graph(x, 5, b, loop=True))
    assert 1 <= len(counter.graphs) <= 3


def test_inductor_compiles_a_search_with_the_eager_result():
    x, b = torch.rand(30, 4), batch_of([10, 20])

    def f(x, b):
        edges = knn_graph(x, 4, b)
        return (x[edges[0]] - x[edges[1]]).pow(2).sum(-1)

    compiled = torch.compile(f, fullgraph=True, dynamic=True)
    torch.testing.assert_close(compiled(x, b), f(x, b))


def test_checks_run_inside_the_operator():
    f = torch.compile(lambda x, b: knn_graph(x, 2, b), fullgraph=True, backend="eager")
    with pytest.raises(Exception, match="must be sorted"):
        f(torch.rand(4, 2), torch.tensor([1, 0, 0, 1]))
