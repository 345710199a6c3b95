"""Graph batches and reference implementations shared by the layer tests."""
import torch
from torch_geometric.data import Batch, Data


def batch_of(sizes, channels=5, seed=0, device="cpu", dtype=torch.float32):
    """A Batch of random graphs with the given node counts (0 allowed)."""
    g = torch.Generator().manual_seed(seed)
    graphs = [Data(x=torch.rand(n, channels, generator=g, dtype=dtype), num_nodes=n)
              for n in sizes]
    return Batch.from_data_list(graphs).to(device)


def brute_force_knn(x, y, k, batch_x, batch_y, exclude_self=False):
    """Set of (query, neighbour) pairs from an explicit per-query sort."""
    pairs = set()
    for q in range(y.size(0)):
        cand = (batch_x == batch_y[q]).nonzero().view(-1).tolist()
        if exclude_self:
            cand = [c for c in cand if c != q]
        dist = [float(((x[c] - y[q]) ** 2).sum()) for c in cand]
        order = sorted(range(len(cand)), key=lambda i: (dist[i], cand[i]))
        pairs.update((q, cand[i]) for i in order[:k])
    return pairs


def pairs_of(edge_index, query_row):
    """Edges as a set of (query, neighbour) pairs."""
    q, n = edge_index[query_row].tolist(), edge_index[1 - query_row].tolist()
    return set(zip(q, n))


class GraphCounter:
    """A ``torch.compile`` backend that runs each graph dynamo hands it as it is and
    counts them (``len(counter.graphs)``)."""

    def __init__(self):
        self.graphs = []

    def __call__(self, gm, example_inputs):
        self.graphs.append(gm)
        return gm


def random_sizes(gen, max_graphs=64, max_nodes=32, empty_share=0.0):
    """Graph sizes of a random batch: 1..``max_graphs`` graphs of 0..``max_nodes``
    nodes, about ``empty_share`` of them made empty."""
    count = int(torch.randint(1, max_graphs + 1, (1,), generator=gen))
    sizes = torch.randint(0, max_nodes + 1, (count,), generator=gen)
    if empty_share:
        sizes[torch.rand(count, generator=gen) < empty_share] = 0
    return sizes.tolist()
