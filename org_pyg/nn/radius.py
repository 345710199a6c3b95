r"""Radius graphs that run on a plain ``pip install``.

PyG 2.8's :func:`torch_geometric.nn.radius` and :func:`~torch_geometric.nn.radius_graph`
need ``pyg-lib``. The functions here keep PyG's contract and make two choices that
PyG leaves open:

* **Boundary.** A point is a neighbour when its squared distance is *strictly* below
  :math:`r^2`, as in torch-cluster (nanoflann's radius search and the CUDA kernel
  both test ``dist < r * r``). With ``r = 0`` there are no edges, self-loops
  included.
* **More than** ``max_num_neighbors`` **points within** :math:`r`. PyG and
  torch-cluster keep an arbitrary subset (biased by the tree's layout on CPU). Here
  the nearest ones are kept, ties broken by the lower index, so the result does not
  depend on the backend, the device or the number of threads.

Distances are exact: every candidate pair is checked with explicit coordinate
differences in float64, so points far from the origin lose nothing to cancellation,
whatever stage proposed the candidates. Backends (``backend=``):

* ``"torch"``: all graphs at once. Coordinates are centred per graph, padded into
  ``[B, n_max, F]`` blocks, and squared distances come from one batched matmul (in
  float32; in float64 for float64 or integer input, and when float32 matmuls are
  allowed TF32 or bf16 rounding); pairs within :math:`r^2` plus a
  rounding margin become candidates. Query rows are processed in chunks, so memory
  stays bounded.
* ``"scipy"``: a :class:`scipy.spatial.cKDTree` per graph (``query_pairs`` for a
  graph, ``sparse_distance_matrix`` between two sets), for low-dimensional, large
  graphs on CPU. Graphs are spread over ``num_workers`` threads.
* ``"torch_cluster"``: ``torch_cluster.radius`` proposes the candidates (CPU only;
  when asked for by name).
* ``"auto"``: on CPU, ``"scipy"`` for points with at most 8 features when the largest
  graph has at least 256 nodes, else ``"torch"``; ``"torch"`` on other devices and
  while ``torch.compile`` traces. The policy, the input checks and their messages
  are those of :func:`~org_pyg.nn.knn_graph` (:mod:`org_pyg.nn.search`).

Under :func:`torch.autocast` the distances are still computed in float32 or float64,
never in a reduced precision.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from typing import Optional

import torch
from torch import Tensor

from .. import _optional
from .search import (check_batch, check_flow, check_pair, check_points, check_workers,
                     exact_fp32_matmul, graph_ptr, no_autocast, pad, resolve_backend)
from .knn import _detached
from .search import num_graphs as num_graphs_of

BACKENDS = ("auto", "torch", "scipy", "torch_cluster")

#: ``"auto"`` uses a tree (scipy, else torch-cluster) on CPU only for points with at
#: most this many features (trees lose their edge as the dimension grows) ...
_TREE_MAX_FEATURES = 8
#: ... and only when the largest graph has at least this many nodes: below it the
#: batched matmul over all graphs wins (a tree costs a Python-level step per graph).
#: Timings behind both numbers are in docs/layers.md.
_TREE_MIN_NODES = 256

# Upper bound on elements of one distance block of the "torch" backend.
_MAX_BLOCK = 1 << 24


def _check_radius(r) -> float:
    if isinstance(r, Tensor):
        if r.numel() != 1:
            raise ValueError(f"r must be a number, got a tensor of shape {tuple(r.shape)}")
        r = r.item()
    if isinstance(r, bool) or not isinstance(r, (int, float)):
        raise ValueError(f"r must be a number >= 0, got {r!r}")
    r = float(r)
    if math.isnan(r) or r < 0:
        raise ValueError(f"r must be a number >= 0, got {r!r}")
    return r


def _check_max_neighbors(max_num_neighbors) -> Optional[int]:
    if max_num_neighbors is None:
        return None
    if (isinstance(max_num_neighbors, bool) or not isinstance(max_num_neighbors, int)
            or max_num_neighbors < 1):
        raise ValueError("max_num_neighbors must be an integer >= 1 or None (no limit), "
                         f"got {max_num_neighbors!r}")
    return max_num_neighbors


def _resolve_backend(backend: str, device: torch.device, num_features: int,
                     n_max: int) -> str:
    """The backend that runs (:func:`~org_pyg.nn.search.resolve_backend`), for points
    of ``num_features`` features whose largest graph has ``n_max`` nodes."""
    return resolve_backend(
        backend, BACKENDS, device,
        lambda: 1 <= num_features <= _TREE_MAX_FEATURES and n_max >= _TREE_MIN_NODES,
        cpu_only=("scipy", "torch_cluster"))


# ----------------------------------------------------------------------------------
# Exact check and selection, shared by every backend.

def _columns(x64: Tensor) -> tuple[Tensor, ...]:
    """The coordinate columns, contiguous (1-D gathers from them are the fastest)."""
    return tuple(x64.t().contiguous())


def _select(query: Tensor, neighbor: Tensor, x_cols: tuple, y_cols: tuple, r2: float,
            max_nn: Optional[int]) -> tuple[Tensor, Tensor]:
    """Keep candidate pairs with exact squared distance ``< r2`` (float64 coordinate
    differences), ordered by (query, distance, neighbour index), at most ``max_nn``
    per query. Candidates may repeat no pair."""
    if query.numel() == 0:
        return query, neighbor
    d2 = None
    for xc, yc in zip(x_cols, y_cols):
        d = xc.index_select(0, neighbor).sub_(yc.index_select(0, query))
        d2 = d.mul_(d) if d2 is None else d2.addcmul_(d, d)
    if d2 is None:  # points with no coordinates: every distance is 0
        d2 = torch.zeros(query.numel(), dtype=torch.float64, device=query.device)
    keep = d2 < r2
    if not bool(keep.all()):
        query, neighbor, d2 = query[keep], neighbor[keep], d2[keep]
    if query.numel() == 0:
        return query, neighbor
    order = _lexsort(query, d2, neighbor, r2)
    query, neighbor = query.index_select(0, order), neighbor.index_select(0, order)
    if max_nn is not None:
        num_queries = int(query.max()) + 1
        counts = torch.bincount(query, minlength=num_queries)
        start = torch.zeros(num_queries, dtype=torch.long, device=query.device)
        torch.cumsum(counts[:-1], dim=0, out=start[1:])
        rank = torch.arange(query.numel(), device=query.device) - start[query]
        keep = rank < max_nn
        query, neighbor = query[keep], neighbor[keep]
    return query, neighbor


def _lexsort(query: Tensor, d2: Tensor, neighbor: Tensor, r2: float) -> Tensor:
    """Permutation ordering pairs by (query, d2, neighbor), with ``0 <= d2 < r2``."""
    # One sort on an int64 key (query bits, then d2 scaled to the remaining bits:
    # multiplying and flooring are monotone, so the key orders like (query, d2)). If
    # two keys tie (equal distances, or distances closer than the key resolves) the
    # exact three-pass sort decides.
    qbits = max(1, int(query.max()).bit_length())
    dbits = 62 - qbits
    if dbits >= 20 and math.isfinite(r2) and r2 > 0:
        scale = float(2 ** dbits) / r2
        if math.isfinite(scale):
            top = float(2 ** dbits - 1)
            key = (query << dbits) | (d2 * scale).floor_().clamp_(0, top).to(torch.int64)
            key, order = torch.sort(key)
            if not bool((key[1:] == key[:-1]).any()):
                return order
    # least significant key first, each sort stable
    order = torch.argsort(neighbor, stable=True)
    order = order[torch.argsort(d2[order], stable=True)]
    return order[torch.argsort(query[order], stable=True)]


def _padded_radius(r: float, num_features: int, dtype: torch.dtype) -> float:
    """A radius that an inexact search in ``dtype`` cannot shrink below ``r``."""
    eps = torch.finfo(dtype).eps
    return r * math.sqrt(1.0 + 8.0 * (num_features + 2) * eps)


# ----------------------------------------------------------------------------------
# Candidate generators: each returns (query, neighbor) with no repeated pair.

def _torch_candidates(x: Tensor, y: Tensor, r2: float, x64: Tensor, y64: Tensor,
                      batch_x: Tensor, batch_y: Tensor, num_graphs: int,
                      self_mode: Optional[bool], max_nn: Optional[int]):
    device = x.device
    work = torch.float64
    if x.dtype != torch.float64 and exact_fp32_matmul(device):
        work = torch.float32
    num_features = x.size(1)
    # centre each graph on the mean of its x points so that far-away coordinates do
    # not cancel in |x|^2 + |y|^2 - 2 x.y
    counts_x = torch.bincount(batch_x, minlength=num_graphs)
    centre = torch.zeros(num_graphs, num_features, dtype=torch.float64, device=device)
    centre.index_add_(0, batch_x, x64)
    centre /= counts_x.clamp(min=1)[:, None].to(torch.float64)
    xc64 = x64 - centre[batch_x]
    yc64 = xc64 if self_mode is not None else y64 - centre[batch_y]
    xc, yc = xc64.to(work), yc64.to(work)

    xd, nx, ptr_x, _ = pad(xc, batch_x, num_graphs)
    if self_mode is None:
        yd, ny, ptr_y, _ = pad(yc, batch_y, num_graphs)
    else:
        yd, ny, ptr_y = xd, nx, ptr_x
    n_max_x, n_max_y = xd.size(1), yd.size(1)
    x_valid = torch.arange(n_max_x, device=device) < nx[:, None]
    y_valid = torch.arange(n_max_y, device=device) < ny[:, None]
    xx = (xd * xd).sum(-1).masked_fill_(~x_valid, float("inf"))  # [B, nx]
    yy_all = (yd * yd).sum(-1).masked_fill_(~y_valid, float("inf"))  # [B, ny]

    # rounding margin of the matmul form, per graph (see _padded_radius)
    norm2 = torch.zeros(num_graphs, dtype=torch.float64, device=device)
    if xc64.numel():
        norm2.scatter_reduce_(0, batch_x, xc64.pow(2).sum(-1), reduce="amax")
    if self_mode is None and yc64.numel():
        norm2.scatter_reduce_(0, batch_y, yc64.pow(2).sum(-1), reduce="amax")
    eps = torch.finfo(work).eps
    thr = (r2 * (1.0 + 8.0 * eps) + (8.0 * num_features + 40.0) * eps * norm2)
    # |y|^2 + |x|^2 - 2 x.y <= thr  <=>  [y, 1] . [x, -|x|^2 / 2] >= (|y|^2 - thr) / 2:
    # one bmm per block of rows and one comparison, no [rows, nx] broadcast sum
    # (padded x columns hold -inf, padded y rows a bound of +inf)
    row_bound = (yy_all - thr.to(work)[:, None]) * 0.5  # [B, ny]
    xa = torch.cat([xd, (xx * -0.5)[..., None]], dim=-1)  # [B, nx, F + 1]
    ya = torch.cat([yd, torch.ones_like(yd[..., :1])], dim=-1)  # [B, ny, F + 1]
    xa_t = xa.transpose(1, 2)

    x_cols = _columns(x64)
    y_cols = x_cols if self_mode is not None else _columns(y64)
    chunk = max(1, _MAX_BLOCK // max(1, num_graphs * n_max_x))
    queries, neighbors = [], []
    for start in range(0, n_max_y, chunk):
        yb = ya[:, start:start + chunk]
        rows = yb.size(1)
        cand = torch.bmm(yb, xa_t) >= row_bound[:, start:start + rows, None]
        if not math.isfinite(r2):
            cand &= x_valid[:, None, :] & y_valid[:, start:start + rows, None]
        if self_mode is not None:  # the diagonal of this block of rows
            diag = torch.diagonal(cand, offset=start, dim1=1, dim2=2)
            if self_mode:
                diag.copy_(y_valid[:, start:start + diag.size(-1)])
            else:
                diag.fill_(False)
        b, i, j = cand.nonzero(as_tuple=True)
        q = ptr_y.index_select(0, b).add_(i).add_(start)
        n = ptr_x.index_select(0, b).add_(j)
        q, n = _select(q, n, x_cols, y_cols, r2, max_nn)
        queries.append(q)
        neighbors.append(n)
    if len(queries) == 1:
        return queries[0], neighbors[0]
    query, neighbor = torch.cat(queries), torch.cat(neighbors)
    # each query lives in one chunk, already ordered there: a stable sort by query
    # restores the global order
    order = torch.argsort(query, stable=True)
    return query[order], neighbor[order]


def _scipy_candidates(x64: Tensor, y64: Tensor, r: float, batch_x: Tensor,
                      batch_y: Tensor, num_graphs: int, self_mode: Optional[bool],
                      num_workers: int):
    import numpy as np

    spatial = _optional.scipy_spatial()
    xn = x64.numpy()
    yn = xn if self_mode is not None else y64.numpy()
    _, ptr_x = graph_ptr(batch_x, num_graphs)
    ptr_y = ptr_x if self_mode is not None else graph_ptr(batch_y, num_graphs)[1]
    ptr_x, ptr_y = ptr_x.tolist(), ptr_y.tolist()
    r_pad = _padded_radius(r, x64.size(1), torch.float64)

    def one(b):
        x0, x1, y0, y1 = ptr_x[b], ptr_x[b + 1], ptr_y[b], ptr_y[b + 1]
        if x0 == x1 or y0 == y1:
            return None
        tree = spatial.cKDTree(xn[x0:x1])
        if self_mode is not None:
            pairs = tree.query_pairs(r_pad, output_type="ndarray").astype(np.int64)
            q = [pairs[:, 0], pairs[:, 1]]
            n = [pairs[:, 1], pairs[:, 0]]
            if self_mode:
                own = np.arange(x1 - x0, dtype=np.int64)
                q.append(own)
                n.append(own)
            return np.concatenate(q) + y0, np.concatenate(n) + x0
        other = spatial.cKDTree(yn[y0:y1])
        m = other.sparse_distance_matrix(tree, r_pad, output_type="ndarray")
        return m["i"].astype(np.int64) + y0, m["j"].astype(np.int64) + x0

    graphs = range(num_graphs)
    if num_workers > 1 and num_graphs > 1:
        with ThreadPoolExecutor(max_workers=num_workers) as pool:
            parts = list(pool.map(one, graphs))
    else:
        parts = [one(b) for b in graphs]
    parts = [p for p in parts if p is not None]
    if not parts:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    query = torch.from_numpy(np.concatenate([p[0] for p in parts]))
    neighbor = torch.from_numpy(np.concatenate([p[1] for p in parts]))
    return query, neighbor


def _cluster_candidates(x: Tensor, y: Tensor, r: float, batch_x: Tensor,
                        batch_y: Tensor, num_graphs: int, self_mode: Optional[bool],
                        num_workers: int):
    work = x.dtype if x.dtype in (torch.float32, torch.float64) else torch.float32
    xw = x.to(work).contiguous()
    yw = xw if self_mode is not None else y.to(work).contiguous()
    n_max = int(torch.bincount(batch_x, minlength=num_graphs).max())
    r_pad = _padded_radius(r, x.size(1), work)
    edges = _optional.torch_cluster.radius(
        xw, yw, r_pad, batch_x, batch_y if self_mode is None else batch_x,
        max_num_neighbors=max(n_max, 1), num_workers=num_workers,
        batch_size=num_graphs)
    query, neighbor = edges[0], edges[1]
    if self_mode is False:
        keep = query != neighbor
        query, neighbor = query[keep], neighbor[keep]
    return query, neighbor


# ----------------------------------------------------------------------------------

def _radius_pairs(x: Tensor, y: Optional[Tensor], r, batch_x: Optional[Tensor],
                  batch_y: Optional[Tensor], max_num_neighbors, num_workers,
                  batch_size: Optional[int], loop: bool, backend: str,
                  batch_name: str = "batch_x") -> tuple[Tensor, Tensor]:
    """``(query, neighbor)`` index vectors; ``y=None`` means the query set is ``x``."""
    x = check_points("x", x, vectors=True)
    same = y is None
    if not same:
        y = check_points("y", y, vectors=True)
        check_pair(x, y)
    r = _check_radius(r)
    max_nn = _check_max_neighbors(max_num_neighbors)
    num_workers = check_workers(num_workers)
    batch_x = check_batch(batch_name, batch_x, x.size(0), x.device)
    batch_y = batch_x if same else check_batch("batch_y", batch_y, y.size(0), x.device)
    num_graphs = num_graphs_of(batch_size, batch_x, batch_y)
    self_mode = loop if same else None

    device = x.device
    empty = torch.zeros(0, dtype=torch.long, device=device)
    m = x.size(0) if same else y.size(0)
    if x.size(0) == 0 or m == 0 or num_graphs == 0 or r == 0.0:
        return empty, empty

    counts_x = torch.bincount(batch_x, minlength=num_graphs)
    backend = _resolve_backend(backend, device, x.size(1), int(counts_x.max()))
    r2 = r * r
    with no_autocast(device), torch.no_grad():
        x = x.detach()
        if not x.is_floating_point():
            x = x.to(torch.float64)
        x64 = x.to(torch.float64)
        if same:
            y, y64 = x, x64
        else:
            y = y.detach()
            if not y.is_floating_point():
                y = y.to(torch.float64)
            y64 = y.to(torch.float64)
        if backend == "torch":
            return _torch_candidates(x, y, r2, x64, y64, batch_x, batch_y, num_graphs,
                                     self_mode, max_nn)
        if backend == "scipy":
            query, neighbor = _scipy_candidates(x64.cpu(), y64.cpu(), r, batch_x.cpu(),
                                                batch_y.cpu(), num_graphs, self_mode,
                                                num_workers)
        else:
            query, neighbor = _cluster_candidates(x, y, r, batch_x, batch_y, num_graphs,
                                                  self_mode, num_workers)
        query, neighbor = query.to(device), neighbor.to(device)
        x_cols = _columns(x64)
        y_cols = x_cols if same else _columns(y64)
        return _select(query, neighbor, x_cols, y_cols, r2, max_nn)


def radius(x: Tensor, y: Tensor, r: float, batch_x: Optional[Tensor] = None,
           batch_y: Optional[Tensor] = None, max_num_neighbors: Optional[int] = 32,
           num_workers: int = 1, batch_size: Optional[int] = None, *,
           backend: str = "auto") -> Tensor:
    r"""For each point of ``y``, the points of ``x`` of the same graph within ``r``.

    Same contract as :func:`torch_geometric.nn.radius`, without ``pyg-lib``:

    .. math::
        \mathcal{N}(i) = \{\, j : b^x_j = b^y_i,\ \lVert x_j - y_i \rVert_2^2 < r^2 \,\}

    keeping, when :math:`|\mathcal{N}(i)|` exceeds ``max_num_neighbors``, the nearest
    ones (ties by the lower index of ``x``), where PyG keeps an arbitrary subset.

    Args:
        x (Tensor): reference points :math:`(N, F)`; a 1-D tensor is read as
            :math:`(N, 1)`; integer points are converted to float64.
        y (Tensor): query points :math:`(M, F)`.
        r (float): the radius, ``>= 0``; the boundary is excluded.
        batch_x (Tensor, optional): sorted graph index per point of ``x``
            :math:`(N,)`; ``None`` puts every point in graph 0.
        batch_y (Tensor, optional): sorted graph index per point of ``y`` :math:`(M,)`.
        max_num_neighbors (int, optional): the most neighbours returned per query;
            ``None`` for no limit. (default: ``32``)
        num_workers (int): CPU threads for the tree backends.
        batch_size (int, optional): number of graphs; may exceed what the batch
            vectors index (trailing empty graphs).
        backend (str): one of :data:`BACKENDS` (see the module docstring).

    Returns:
        ``[2, E]`` long tensor: row 0 indexes ``y``, row 1 indexes ``x``; grouped by
        ``y`` in increasing order, nearest first within a group.

    Shapes:
        - **input:** ``x`` :math:`(N, F)`, ``y`` :math:`(M, F)`, ``batch_x``
          :math:`(N,)`, ``batch_y`` :math:`(M,)`
        - **output:** :math:`(2, E)` with
          :math:`E \le M \cdot \texttt{max\_num\_neighbors}`
    """
    if y is None:
        raise ValueError("y must be a torch.Tensor of query points (radius_graph builds "
                         "the graph of x with itself)")
    if torch.compiler.is_compiling():  # one opaque operator (see org_pyg.nn.knn)
        return torch.ops.org_pyg.radius(_detached(x), _detached(y), float(r), batch_x,
                                        batch_y, max_num_neighbors, num_workers, batch_size,
                                        backend)
    query, neighbor = _radius_pairs(x, y, r, batch_x, batch_y, max_num_neighbors,
                                    num_workers, batch_size, loop=True, backend=backend)
    return torch.stack([query, neighbor])


def radius_graph(x: Tensor, r: float, batch: Optional[Tensor] = None, loop: bool = False,
                 max_num_neighbors: Optional[int] = 32, flow: str = "source_to_target",
                 num_workers: int = 1, batch_size: Optional[int] = None, *,
                 backend: str = "auto") -> Tensor:
    r"""Edges from every node to the nodes of its graph within distance ``r``.

    Same contract as :func:`torch_geometric.nn.radius_graph`, without ``pyg-lib``:

    .. math::
        \mathcal{N}(i) = \{\, j : b_j = b_i,\ \lVert x_j - x_i \rVert_2^2 < r^2,\
        j \ne i \text{ unless } \texttt{loop} \,\}

    truncated to the ``max_num_neighbors`` nearest (ties by the lower index). With
    ``loop=False`` the node itself does not count towards ``max_num_neighbors``.

    Args:
        x (Tensor): node positions or features :math:`(N, F)`; a 1-D tensor is read
            as :math:`(N, 1)`; integer input is converted to float64.
        r (float): the radius, ``>= 0``; the boundary is excluded.
        batch (Tensor, optional): sorted graph index per node :math:`(N,)`.
        loop (bool): whether each node is its own neighbour (at distance 0).
        max_num_neighbors (int, optional): the most neighbours per node; ``None``
            for no limit. (default: ``32``)
        flow (str): ``"source_to_target"``: ``edge_index[1]`` is the node and
            ``edge_index[0]`` its neighbours; ``"target_to_source"`` the reverse.
        num_workers (int): CPU threads for the tree backends.
        batch_size (int, optional): number of graphs (trailing empty graphs).
        backend (str): one of :data:`BACKENDS` (see the module docstring).

    Returns:
        ``edge_index`` :math:`(2, E)`, grouped by node in increasing order, nearest
        first within a group.

    Shapes:
        - **input:** ``x`` :math:`(N, F)`, ``batch`` :math:`(N,)`
        - **output:** :math:`(2, E)`
    """
    if torch.compiler.is_compiling():
        return torch.ops.org_pyg.radius_graph(_detached(x), float(r), batch, loop,
                                              max_num_neighbors, flow, num_workers,
                                              batch_size, backend)
    check_flow(flow)
    query, neighbor = _radius_pairs(x, None, r, batch, None, max_num_neighbors,
                                    num_workers, batch_size, loop=loop, backend=backend,
                                    batch_name="batch")
    if flow == "source_to_target":
        return torch.stack([neighbor, query])
    return torch.stack([query, neighbor])


# --------------------------------------------------------------------------- operators
# One torch.library operator per search under torch.compile (see org_pyg.nn.knn).
@torch.library.custom_op("org_pyg::radius", mutates_args=())
def _radius_op(x: Tensor, y: Tensor, r: float, batch_x: Optional[Tensor],
               batch_y: Optional[Tensor], max_num_neighbors: Optional[int], num_workers: int,
               batch_size: Optional[int], backend: str) -> Tensor:
    return radius(x, y, r, batch_x, batch_y, max_num_neighbors, num_workers, batch_size,
                  backend=backend)


@_radius_op.register_fake
def _(x, y, r, batch_x, batch_y, max_num_neighbors, num_workers, batch_size, backend):
    return x.new_empty((2, torch.library.get_ctx().new_dynamic_size()), dtype=torch.long)


@torch.library.custom_op("org_pyg::radius_graph", mutates_args=())
def _radius_graph_op(x: Tensor, r: float, batch: Optional[Tensor], loop: bool,
                     max_num_neighbors: Optional[int], flow: str, num_workers: int,
                     batch_size: Optional[int], backend: str) -> Tensor:
    return radius_graph(x, r, batch, loop, max_num_neighbors, flow, num_workers, batch_size,
                        backend=backend)


@_radius_graph_op.register_fake
def _(x, r, batch, loop, max_num_neighbors, flow, num_workers, batch_size, backend):
    return x.new_empty((2, torch.library.get_ctx().new_dynamic_size()), dtype=torch.long)
