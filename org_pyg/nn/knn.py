r"""k-nearest-neighbour graphs that run on a plain ``pip install``.

PyG 2.8's :func:`torch_geometric.nn.knn_graph` needs ``pyg-lib``, which PyPI does not
ship. The functions here keep PyG's contract and add two backends of their own:

* ``"torch"``: all graphs of a batch at once. Nodes are padded per graph into a
  ``[B, n_max, F]`` block, candidate squared distances come from one batched matmul,
  padding and the diagonal are masked, and the ``k + 1`` smallest are selected per
  row. A rigorous bound on the matmul's rounding error certifies each row's
  ``k``-set; rows it cannot certify (near-ties, duplicate points, points far from
  the origin, where each graph's mean is subtracted first) are ranked by exact
  float64 differences. Neighbour sets are therefore exact for the float64 distances
  of the given values, whatever autocast region or float32 matmul precision is in
  effect (reduced precision switches the matmul to float64). Ties are broken by
  node index, so results are deterministic on every device.
* ``"scipy"``: one ``scipy.spatial.cKDTree`` per graph, in float64, on CPU:
  :math:`O(N \log N)` for low-dimensional points, same table and tie rule.
* ``"torch_cluster"`` and ``"pyg_lib"``: when importable and asked for by name;
  their own float precision and tie order, outside the exactness guarantee.
* ``"auto"``: on CPU, ``"scipy"`` when the largest graph is large and the points
  have few features (:data:`_TREE_MIN_NODES`), else ``"torch"``; on other devices
  and while ``torch.compile`` traces, ``"torch"``. It never picks an optional
  backend, so the guarantees above hold whatever is installed. The crossover is
  measured by ``benchmarks/knn_scale.py`` (docs/benchmarks.md).

With ``loop=True`` every node is its own first neighbour, even among duplicates.
Integer points are accepted (ranked exactly below :math:`2^{53}`); bf16 / fp16
points are ranked in float32 or better.

Besides the PyG-style edge lists, :func:`knn_table` returns the same neighbourhoods as
a packed ``[num_queries, k]`` table, the form the fast path of
:class:`~org_pyg.nn.ObjectRelationConv` consumes.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import torch
from torch import Tensor

from .. import _optional
from .._org_config import KNN_BACKENDS
from .search import (check_batch, check_flow, check_pair, check_points, check_workers,
                     exact_fp32_matmul, layout, resolve_backend)
from .search import num_graphs as num_graphs_of

BACKENDS = KNN_BACKENDS

# On CPU, a k-d tree per graph (scipy's cKDTree) beats the batched matmul for points
# with few features once the largest graph is large enough: (max features, min nodes)
# pairs, from the crossover measured by benchmarks/knn_scale.py (docs/benchmarks.md).
_TREE_MIN_NODES = ((3, 256), (8, 256), (16, 1024))

# Upper bound on elements of one distance block; larger problems are split into
# chunks of query rows so memory stays bounded (~256 MB in float32).
_MAX_BLOCK = 1 << 26



class NeighborTable(NamedTuple):
    r"""Neighbourhoods packed as a table.

    Row ``i`` lists the neighbours of query ``i`` (indices into the reference set),
    nearest first; ``mask[i, j]`` is ``False`` for padding. Padded slots repeat the
    row's first neighbour, so a max or min over a row is unaffected by padding; a
    row without neighbours holds the query's own index when query and reference set
    coincide, else ``0``.

    Shapes:
        - **index:** :math:`(M, k)`, long
        - **mask:** :math:`(M, k)`, bool
    """

    index: Tensor
    mask: Tensor

    @property
    def degree(self) -> Tensor:
        """Number of real neighbours per row, :math:`(M,)`."""
        return self.mask.sum(dim=1)

    def to_edge_index(self, flow: str = "source_to_target") -> Tensor:
        """Edges ``[2, E]`` in PyG's convention, grouped by query node.

        With ``flow="source_to_target"`` row 0 holds the neighbours (sources) and
        row 1 the query nodes (targets); ``"target_to_source"`` swaps them.
        """
        check_flow(flow)
        num_rows, k = self.index.shape
        query = torch.arange(num_rows, device=self.index.device)[:, None].expand(num_rows, k)
        if bool(self.mask.all()):
            query, neighbor = query.reshape(-1), self.index.reshape(-1)
        else:
            query, neighbor = query[self.mask], self.index[self.mask]
        out = torch.empty(2, query.numel(), dtype=torch.long, device=self.index.device)
        out[0 if flow == "source_to_target" else 1] = neighbor
        out[1 if flow == "source_to_target" else 0] = query
        return out

    def padded(self, width: int) -> "NeighborTable":
        """The same neighbourhoods in ``width >=`` :attr:`index`'s columns: the new
        slots are padding (``mask`` ``False``, ``index`` the row's first entry)."""
        rows, have = self.index.shape
        if have >= width:
            return self
        first = (self.index[:, :1] if have else
                 torch.zeros(rows, 1, dtype=torch.long, device=self.index.device))
        index = torch.cat([self.index, first.expand(rows, width - have)], dim=1)
        mask = torch.cat([self.mask, self.mask.new_zeros(rows, width - have)], dim=1)
        return NeighborTable(index, mask)


def _float_points(x: Tensor) -> Tensor:
    """Points in a dtype the external backends rank exactly: integers become float64
    (exact below 2**53), bf16 / fp16 become float32 (exact)."""
    if not x.is_floating_point():
        return x.to(torch.float64)
    if x.dtype in (torch.float16, torch.bfloat16):
        return x.to(torch.float32)
    return x


def _resolve_backend(backend: str, device: torch.device, num_features: int,
                     cosine: bool, batch: Optional[Tensor] = None) -> str:
    """The backend that runs (:func:`~org_pyg.nn.search.resolve_backend`); ``batch``
    (the reference points' graph index) lets ``"auto"`` see the graph sizes."""
    def tree_pays() -> bool:
        min_nodes = _tree_min_nodes(num_features)
        return (batch is not None and batch.numel() >= min_nodes
                and _largest_graph(batch) >= min_nodes)

    return resolve_backend(backend, BACKENDS, device, tree_pays, cosine=cosine, cpu_only=())


def _tree_min_nodes(num_features: int) -> float:
    """Size of the largest graph from which ``"auto"`` takes the tree (inf: never)."""
    for max_features, min_nodes in _TREE_MIN_NODES:
        if num_features <= max_features:
            return min_nodes
    return float("inf")


def _largest_graph(batch: Tensor) -> int:
    """Number of nodes of the largest graph of a sorted ``batch`` vector."""
    if batch.numel() == 0:
        return 0
    return int(torch.bincount(batch).max())


def _pad_copies(x: Tensor, batch: Tensor, num_graphs: int):
    """:func:`_pad` with each graph's padding slots holding copies of its last node
    (finite values, and one gather instead of zero-filling the block and scattering
    into it)."""
    counts, ptr, n_max, local = layout(x, batch, num_graphs)
    slots = torch.minimum(torch.arange(n_max, device=x.device),
                          (counts - 1).clamp(min=0)[:, None])
    rows = (ptr[:-1, None] + slots).clamp_(max=max(x.size(0) - 1, 0))
    dense = x.index_select(0, rows.view(-1)).view(num_graphs, n_max, x.size(1))
    return dense, counts, ptr, local


def _scatter_rows(values: Tensor, batch: Tensor, local: Tensor, shape) -> Tensor:
    """Per-node ``values [N]`` laid out as ``[B, n_max]`` (zeros elsewhere)."""
    out = values.new_zeros(shape)
    out[batch, local] = values
    return out


def _smallest_k(dist: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Indices of the ``k`` smallest entries of each row of ``dist [..., n]`` ordered
    by (distance, index), and whether each is finite."""
    index, finite, _ = _decode(_smallest_k_raw(dist, k))
    return index, finite


def _smallest_k_raw(dist: Tensor, k: int) -> tuple[Tensor, ...]:
    """The ``k`` smallest entries of each row ordered by (distance, index), in a form
    that can be gathered row-wise before :func:`_decode`: one int64 key tensor for
    float32, ``(values, index)`` otherwise."""
    k = min(k, dist.size(-1))
    if dist.dtype == torch.float32:
        # Non-negative float32 bit patterns order like their values, so one int64
        # key (bits << 32 | column) gives exact index tie-breaking inside topk.
        # The sign bit is cleared so that -0.0 orders as 0.0.
        col = torch.arange(dist.size(-1), device=dist.device)
        key = ((dist.view(torch.int32) & 0x7FFFFFFF).to(torch.int64) << 32) | col
        return (torch.topk(key, k, dim=-1, largest=False, sorted=True)[0],)
    values, index = torch.sort(dist, dim=-1, stable=True)
    return values[..., :k], index[..., :k]


def _decode(raw: tuple[Tensor, ...]) -> tuple[Tensor, Tensor, Tensor]:
    """``(index, finite, values)`` from :func:`_smallest_k_raw`'s output."""
    if len(raw) == 1:
        key = raw[0]
        bits = key >> 32
        finite = bits < 0x7F800000  # below the bit pattern of +inf
        return key & 0xFFFFFFFF, finite, bits.to(torch.int32).view(torch.float32)
    values, index = raw
    return index, torch.isfinite(values), values


def _work_dtype(dtype: torch.dtype, device: torch.device) -> torch.dtype:
    """dtype of the candidate (matmul) stage: float32, or float64 for float64 and
    integer points and when float32 matmuls would round their inputs to fewer bits."""
    if dtype == torch.float64 or not dtype.is_floating_point:
        return torch.float64
    return torch.float32 if exact_fp32_matmul(device) else torch.float64


def _torch_table(x: Tensor, y: Tensor, k: int, batch_x: Tensor, batch_y: Tensor,
                 num_graphs: int, cosine: bool, self_mode: Optional[bool]) -> NeighborTable:
    r"""Batched dense kNN, exact with respect to float64 distances of the given values.

    ``self_mode`` is None when ``x`` and ``y`` are different sets, True to count each
    node as its own (first) neighbour, False to exclude it.

    Candidates come from one batched matmul, :math:`|x_j|^2 + |y_i|^2 - 2 x_j \cdot
    y_i`, on coordinates from which each graph's mean is subtracted, so the rounding
    error scales with the graph's spread and not with its distance from the origin.
    A rigorous bound on that error (see :func:`_certify`) proves most rows' k-sets;
    the other rows (near-ties at the k-th neighbour, duplicate points) are ranked by
    exact float64 differences :math:`\sum_f (x_{jf} - y_{if})^2`.
    """
    device = y.device
    m = y.size(0)
    if m == 0 or x.size(0) == 0 or num_graphs == 0:
        return NeighborTable(torch.zeros(m, 0, dtype=torch.long, device=device),
                             torch.zeros(m, 0, dtype=torch.bool, device=device))
    # Distances are never ranked in bf16/fp16, whatever autocast region calls this.
    with torch.autocast(device_type=device.type, enabled=False):
        return _dense_table(x, y, k, batch_x, batch_y, num_graphs, cosine, self_mode)


def _dense_table(x: Tensor, y: Tensor, k: int, batch_x: Tensor, batch_y: Tensor,
                 num_graphs: int, cosine: bool, self_mode: Optional[bool]) -> NeighborTable:
    device = y.device
    m = y.size(0)
    same = self_mode is not None
    x = x.detach()
    y = x if same else y.detach()
    if cosine:
        # On unit vectors, euclidean order is cosine-distance order.
        x = torch.nn.functional.normalize(x.double(), dim=-1)
        y = x if same else torch.nn.functional.normalize(y.double(), dim=-1)
    work = _work_dtype(x.dtype, device)

    xw = x.to(work)
    xd, nx, ptr_x, local_x = _pad_copies(xw, batch_x, num_graphs)
    # squared norms from the nodes themselves: half the elements of the padded block
    xx = _scatter_rows((xw * xw).sum(-1), batch_x, local_x, xd.shape[:2])
    if same:
        yd, local_y, yy = xd, local_x, None
    else:
        yw = y.to(work)
        yd, _, _, local_y = _pad_copies(yw, batch_y, num_graphs)
        yy = _scatter_rows((yw * yw).sum(-1), batch_y, local_y, yd.shape[:2])
    n_max_x = xd.size(1)
    x_pad = torch.arange(n_max_x, device=device) >= nx[:, None]  # [B, nx]

    width = min(k, n_max_x)
    others = n_max_x - 1 if same else n_max_x  # most neighbours a row can pick
    want = min(k - 1 if self_mode else k, others)  # besides the node itself
    ranked = None
    if want > 0:
        # First as given; when the certificate leaves many rows in doubt (points far
        # from the origin: the rounding error grows with |x|^2), once more with each
        # graph's mean subtracted. Any shift is sound for the bound, which is
        # measured on the values the matmul sees; the mean makes them smallest.
        ctx = (x, y, xd, yd, x_pad, nx, ptr_x, batch_y, local_y, num_graphs, m, same,
               want, others, work)
        ranked = _rank(*ctx, max_doubt=None if cosine else 4 + m // 32, norms=(xx, yy))
        if ranked is None:
            total = xw.new_zeros(num_graphs, xw.size(1)).index_add_(0, batch_x, xw)
            shift = (total / nx.clamp(min=1)[:, None])[:, None, :]
            xd.sub_(shift)
            if not same:
                yd.sub_(shift)
            ranked = _rank(*ctx, max_doubt=None)  # norms of the shifted values
        index, mask = ranked
    else:
        index = torch.zeros(m, 0, dtype=torch.long, device=device)
        mask = torch.zeros(m, 0, dtype=torch.bool, device=device)
    if self_mode:  # at distance 0, first, whatever duplicates the graph holds
        index = torch.cat([torch.arange(m, device=device)[:, None], index], dim=1)
        mask = torch.cat([torch.ones(m, 1, dtype=torch.bool, device=device), mask], dim=1)
    if index.size(1) < width:  # the table width min(k, n_max) of every backend
        extra = width - index.size(1)
        index = torch.cat([index, index.new_zeros(m, extra)], dim=1)
        mask = torch.cat([mask, mask.new_zeros(m, extra)], dim=1)
    return NeighborTable(_pad_rows(index, mask, same), mask)


def _rank(x: Tensor, y: Tensor, xd: Tensor, yd: Tensor, x_pad: Tensor, nx: Tensor,
          ptr_x: Tensor, batch_y: Tensor, local_y: Tensor, num_graphs: int, m: int,
          same: bool, want: int, others: int, work: torch.dtype,
          max_doubt: Optional[int], norms=(None, None)
          ) -> Optional[tuple[Tensor, Tensor]]:
    """Matmul candidates for the padded ``xd``/``yd`` and their certificate (see
    :func:`_certify`); None when more than ``max_doubt`` rows are in doubt.
    ``norms``: the squared norms ``[B, n_max]`` of ``xd``'s and ``yd``'s rows when
    already known (``None``: computed here)."""
    device = xd.device
    n_max_x, n_max_y, num_features = xd.size(1), yd.size(1), xd.size(2)
    xx, yy = norms
    xx = (xd * xd).sum(-1) if xx is None else xx
    r2 = xx.masked_fill(x_pad, 0.0).amax(1)  # largest |x_j|^2 per graph
    # Padding columns get |x|^2 = inf, so their distances are inf without a mask pass.
    xx.masked_fill_(x_pad, float("inf"))
    if same:
        yy_all = xx
    else:
        yy_all = (yd * yd).sum(-1) if yy is None else yy
    # One candidate more than needed: its gap to the last one is the certificate.
    num_cand = min(want + 1, others)
    chunk = max(1, _MAX_BLOCK // max(1, num_graphs * n_max_x))
    parts = []
    # Without padding rows (one graph, or graphs of one size) the blocks' rows are
    # the queries in order; otherwise only the real queries' rows are gathered and
    # ranked, not the padding's.
    unpadded = num_graphs * n_max_y == m
    for start in range(0, n_max_y, chunk):
        stop = min(start + chunk, n_max_y)
        if unpadded and (num_graphs == 1 or stop - start == n_max_y):
            rows = slice(start, stop) if num_graphs == 1 else None
            b = loc = None
        elif stop - start == n_max_y:
            rows, b, loc = None, batch_y, local_y  # all queries
        else:
            rows = ((local_y >= start) & (local_y < stop)).nonzero().view(-1)
            b, loc = batch_y[rows], local_y[rows] - start
        yb = yd[:, start:stop]
        dist = torch.baddbmm(xx[:, None, :] + yy_all[:, start:stop, None],
                             yb, xd.transpose(1, 2), alpha=-2.0)
        if same:  # the node itself is handled apart from the others
            torch.diagonal(dist, offset=start, dim1=1, dim2=2).fill_(float("inf"))
        dist = dist.view(-1, n_max_x) if b is None else dist[b, loc]
        parts.append((rows, _smallest_k_raw(dist.clamp_(min=0.0), num_cand)))
    if len(parts) == 1:
        raw = parts[0][1]
    else:
        raw = tuple(torch.empty((m, num_cand), dtype=t.dtype, device=device)
                    for t in parts[0][1])
        for rows, block in parts:
            for out, t in zip(raw, block):
                out[rows] = t
    cand, fin, val = _decode(raw)
    return _certify(x, y, cand, fin, val, yy_all[batch_y, local_y], r2, nx, ptr_x,
                    batch_y, local_y if same else None, want, num_features, work,
                    max_doubt)


def _certify(x: Tensor, y: Tensor, cand: Tensor, fin: Tensor, val: Tensor, yy: Tensor,
             r2: Tensor, nx: Tensor, ptr_x: Tensor, batch_y: Tensor,
             self_local: Optional[Tensor], want: int, num_features: int,
             work: torch.dtype, max_doubt: Optional[int] = None
             ) -> Optional[tuple[Tensor, Tensor]]:
    r"""The exact ``want`` nearest columns of each query from its matmul candidates.

    ``cand``/``fin``/``val`` ``[M, C]`` (``C <= want + 1``) are candidate columns
    local to the query's graph, their validity and matmul distances, ordered by
    (distance, index); ``yy`` is :math:`|y_i|^2` and ``r2`` the graph's largest
    :math:`|x_j|^2`, both of the shifted values in the work dtype (unit roundoff
    :math:`u`). With :math:`S = |x_j|^2 + |y_i|^2`, rounding the shift moves a
    squared distance by at most :math:`4uS`, the squared norms and the dot product
    over :math:`F` features (any summation order) by :math:`FuS` each, and the two
    final additions by :math:`3uS`; so every matmul distance of row :math:`i` is
    within ``err`` :math:`= (2F + 8)\,u\,(|y_i|^2 + \max_j |x_j|^2)` of the true one
    (the terms in :math:`u^2` are covered by rounding 7 up to 8). The first ``want``
    candidates are then the exact set when the next one is more than ``2 err``
    farther, or when there is no other point. Rows left in doubt are ranked by exact
    float64 differences over their whole graph, ties going to the lower index;
    ``self_local`` excludes each query's own column.
    """
    unit = 2.0 ** -24 if work == torch.float32 else 2.0 ** -53
    offset = ptr_x[batch_y][:, None]
    index = cand[:, :want] + offset
    mask = fin[:, :want]
    if cand.size(1) == want:  # every row holds all its graph's points
        return index, mask
    # in doubt: a next candidate exists and is at most 2 err farther (NaN: none either)
    gap = val[:, want] - val[:, want - 1]
    doubt = (gap <= (2.0 * (2.0 * num_features + 8.0) * unit) * (yy + r2[batch_y])) \
        & fin[:, want]
    scan = doubt.nonzero().view(-1)
    if scan.numel() == 0:
        return index, mask
    if max_doubt is not None and scan.numel() > max_doubt:
        return None

    mask = mask.clone()
    n_max = int(nx.max())
    step = max(1, (_MAX_BLOCK // 8) // max(1, n_max * x.size(1)))
    cols = torch.arange(n_max, device=x.device)
    for start in range(0, scan.numel(), step):
        rows = scan[start:start + step]
        base = offset[rows]  # [R, 1]: first node of each row's graph
        ref = (base + cols).clamp_(max=x.size(0) - 1)
        diff = x[ref].double() - y[rows].double()[:, None, :]
        dist = (diff * diff).sum(-1)
        # padding columns, and the node itself in a kNN graph, are never picked
        far = cols >= (nx[batch_y[rows]][:, None])
        if self_local is not None:
            far |= cols == self_local[rows][:, None]
        dist, col = torch.sort(dist.masked_fill_(far, float("inf")), dim=1, stable=True)
        index[rows] = col[:, :want] + base  # ties -> lower index (stable sort)
        mask[rows] = torch.isfinite(dist[:, :want])
    return index, mask


def _tree_table(x: Tensor, y: Tensor, k: int, batch_x: Tensor, batch_y: Tensor,
                num_graphs: int, cosine: bool, self_mode: Optional[bool],
                num_workers: int) -> NeighborTable:
    """kNN with one ``scipy.spatial.cKDTree`` per graph, in float64 (exact for
    float32, bf16, fp16 and integer points below 2**53). Same table as
    :func:`_torch_table`: the node itself first with ``self_mode=True``, ties
    broken by index (a tie at the k-th neighbour is settled by an exact ball query)."""
    import numpy as np

    spatial = _optional.scipy_spatial()
    device = y.device
    m = y.size(0)
    same = self_mode is not None
    xs = x.detach().to("cpu", torch.float64)
    ys = xs if same else y.detach().to("cpu", torch.float64)
    if cosine:
        xs = torch.nn.functional.normalize(xs, dim=-1)
        ys = xs if same else torch.nn.functional.normalize(ys, dim=-1)
    xn, yn = xs.numpy(), ys.numpy()
    counts_x = torch.bincount(batch_x.cpu(), minlength=num_graphs).numpy()
    counts_y = torch.bincount(batch_y.cpu(), minlength=num_graphs).numpy()
    ptr_x = np.concatenate([[0], np.cumsum(counts_x)])
    ptr_y = np.concatenate([[0], np.cumsum(counts_y)])
    width = min(k, int(counts_x.max()) if num_graphs else 0)
    index = np.zeros((m, width), dtype=np.int64)
    mask = np.zeros((m, width), dtype=bool)
    workers = max(1, int(num_workers)) if num_workers != -1 else -1
    for g in np.nonzero((counts_x > 0) & (counts_y > 0))[0]:
        px, nx = int(ptr_x[g]), int(counts_x[g])
        py, ny = int(ptr_y[g]), int(counts_y[g])
        xg, yg = xn[px:px + nx], yn[py:py + ny]
        first = 0
        if self_mode:
            index[py:py + ny, 0] = np.arange(py, py + ny)
            mask[py:py + ny, 0] = True
            first = 1
        want = min(k - first, nx - int(same))
        if want <= 0:
            continue
        tree = spatial.cKDTree(xg)
        # one more than needed (two in a kNN graph, the node itself among them): a
        # tie between the k-th and the next says the set needs the ball query below
        num = min(want + 1 + int(same), nx)
        dist, col = tree.query(yg, k=num, workers=workers)
        dist, col = dist.reshape(ny, num), col.reshape(ny, num)
        if same:  # drop the node itself, or the farthest when it was not returned
            own = col == np.arange(ny)[:, None]
            if own[:, 0].all():  # no duplicates: the node came first everywhere
                dist, col = dist[:, 1:], col[:, 1:]
            else:
                slot = np.where(own, num, np.arange(num)[None, :])
                keep = np.argsort(slot, axis=1, kind="stable")[:, :num - 1]
                dist = np.take_along_axis(dist, keep, axis=1)
                col = np.take_along_axis(col, keep, axis=1)
        tied = np.nonzero((dist[:, 1:] == dist[:, :-1]).any(axis=1))[0]
        if tied.size:  # rows with equal distances: order those by index
            order = np.lexsort((col[tied], dist[tied]), axis=1)
            dist[tied] = np.take_along_axis(dist[tied], order, axis=1)
            col[tied] = np.take_along_axis(col[tied], order, axis=1)
        if dist.shape[1] > want:
            for row in np.nonzero(dist[:, want] == dist[:, want - 1])[0]:
                col[row, :want] = _ball_nearest(tree, xg, yg[row], dist[row, want - 1],
                                                want, row if same else None)
        index[py:py + ny, first:first + want] = col[:, :want] + px
        mask[py:py + ny, first:first + want] = True
    index_t = torch.from_numpy(index).to(device)
    mask_t = torch.from_numpy(mask).to(device)
    return NeighborTable(_pad_rows(index_t, mask_t, same), mask_t)


def _ball_nearest(tree, xg, point, radius: float, want: int, own: Optional[int]):
    """The ``want`` nearest points by exact float64 distance, ties to the lower
    index, among those the tree finds within ``radius`` (the k-th distance)."""
    import numpy as np

    near = np.asarray(tree.query_ball_point(point, radius * (1 + 1e-9)), dtype=np.int64)
    if own is not None:
        near = near[near != own]
    dist = ((xg[near] - point) ** 2).sum(1)
    return near[np.lexsort((near, dist))[:want]]


def _pad_rows(index: Tensor, mask: Tensor, self_pad: bool) -> Tensor:
    """Fill padded slots with the row's first neighbour (see :class:`NeighborTable`)."""
    if index.size(1) == 0:
        return index
    none = torch.arange(index.size(0), device=index.device) if self_pad else \
        torch.zeros(index.size(0), dtype=index.dtype, device=index.device)
    first = torch.where(mask[:, 0], index[:, 0], none)
    return torch.where(mask, index, first[:, None])


def _edges_to_table(query: Tensor, neighbor: Tensor, num_queries: int, k: int,
                    self_pad: bool) -> NeighborTable:
    """Pack an edge list grouped by ``query`` (ascending) into a table."""
    device = query.device
    width = k
    if query.numel():
        counts = torch.bincount(query, minlength=num_queries)
        width = max(int(counts.max()), 0)
        order = torch.argsort(query, stable=True)
        query, neighbor = query[order], neighbor[order]
        start = torch.zeros(num_queries + 1, dtype=torch.long, device=device)
        torch.cumsum(counts, dim=0, out=start[1:])
        slot = torch.arange(query.numel(), device=device) - start[query]
        if width > k:  # k + 1 candidates asked for, the node itself not among them
            keep = slot < k
            query, neighbor, slot, width = query[keep], neighbor[keep], slot[keep], k
    else:
        width = 0
        slot = query
    index = torch.zeros(num_queries, width, dtype=torch.long, device=device)
    mask = torch.zeros(num_queries, width, dtype=torch.bool, device=device)
    index[query, slot] = neighbor
    mask[query, slot] = True
    return NeighborTable(_pad_rows(index, mask, self_pad), mask)


def _external_edges(backend: str, x: Tensor, y: Tensor, k: int, batch_x: Tensor,
                    batch_y: Tensor, num_graphs: int, cosine: bool,
                    num_workers: int) -> Tensor:
    """[2, E] with row 0 = query (y) index, row 1 = neighbour (x) index."""
    if backend == "torch_cluster":
        return _optional.torch_cluster.knn(x, y, k, batch_x, batch_y, cosine=cosine,
                                           num_workers=num_workers,
                                           batch_size=num_graphs)
    counts_x = torch.bincount(batch_x, minlength=num_graphs)
    counts_y = torch.bincount(batch_y, minlength=num_graphs)
    zero = torch.zeros(1, dtype=torch.long, device=x.device)
    ptr_x = torch.cat([zero, counts_x.cumsum(0)])
    ptr_y = torch.cat([zero, counts_y.cumsum(0)])
    return torch.ops.pyg.knn(x, y, ptr_x, ptr_y, k, cosine, num_workers)


def knn_table(x: Tensor, y: Optional[Tensor], k: int, batch_x: Optional[Tensor] = None,
              batch_y: Optional[Tensor] = None, *, loop: bool = True,
              cosine: bool = False, batch_size: Optional[int] = None,
              backend: str = "auto", num_workers: int = 1,
              pad: bool = False) -> NeighborTable:
    r"""The ``k`` nearest points of ``x`` for each point of ``y``, as a table.

    With ``y=None`` the query set is ``x`` itself (a kNN graph); ``loop`` then says
    whether a node counts among its own neighbours. Rows of graphs with fewer than
    ``k`` candidates are padded (see :class:`NeighborTable`).

    Args:
        x (Tensor): reference points :math:`(N, F)`, floating point or integer.
        y (Tensor, optional): query points :math:`(M, F)`; ``None`` for ``x``.
        k (int): neighbours per query, ``>= 1``.
        batch_x, batch_y (Tensor, optional): sorted graph index per point.
        loop (bool): only with ``y=None``: include the node itself (always in
            column 0, also among duplicate points).
        cosine (bool): rank by cosine distance instead of euclidean.
        batch_size (int, optional): number of graphs (for trailing empty graphs).
        backend (str): one of :data:`BACKENDS`.
        num_workers (int): CPU threads for the ``torch_cluster`` and ``scipy``
            backends.
        pad (bool): return exactly ``k`` columns, padding included, so that the
            table's shape does not depend on the data (what the relation layers use
            under ``torch.compile``).

    Neighbour sets are exact (up to ties, which go to the lower index) for the
    float64 squared distances :math:`\sum_f (x_{jf} - y_{if})^2` of the given
    values with the ``"torch"`` and ``"scipy"`` backends.

    Shapes:
        - **output:** ``index`` and ``mask`` of shape :math:`(M, \min(k, n_{max}))`,
          :math:`(M, k)` with ``pad=True``
    """
    if torch.compiler.is_compiling():  # one opaque operator in the traced graph
        return NeighborTable(*torch.ops.org_pyg.knn_table(
            _detached(x), _detached(y), k, batch_x, batch_y, loop, cosine, batch_size,
            backend, num_workers, pad))
    if pad:
        return knn_table(x, y, k, batch_x, batch_y, loop=loop, cosine=cosine,
                         batch_size=batch_size, backend=backend,
                         num_workers=num_workers).padded(k)
    x = check_points("x", x)
    num_workers = check_workers(num_workers)
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k must be an integer >= 1, got {k!r}")
    same = y is None
    if same:
        y, batch_y = x, batch_x
    else:
        y = check_points("y", y)
        check_pair(x, y)
    batch_x = check_batch("batch_x" if not same else "batch", batch_x, x.size(0), x.device)
    batch_y = batch_x if same else check_batch("batch_y", batch_y, y.size(0), x.device)
    num_graphs = num_graphs_of(batch_size, batch_x, batch_y)
    backend = _resolve_backend(backend, x.device, x.size(1), cosine, batch_x)

    if backend == "torch":
        return _torch_table(x, y, k, batch_x, batch_y, num_graphs, cosine,
                            self_mode=loop if same else None)
    if backend == "scipy":
        return _tree_table(x, y, k, batch_x, batch_y, num_graphs, cosine,
                           self_mode=loop if same else None, num_workers=num_workers)

    kk = k + (1 if same and not loop else 0)
    edges = _external_edges(backend, _float_points(x.detach()), _float_points(y.detach()), kk, batch_x, batch_y,
                            num_graphs, cosine, num_workers)
    query, neighbor = edges[0], edges[1]
    if same and not loop:
        keep = query != neighbor
        query, neighbor = query[keep], neighbor[keep]
    return _edges_to_table(query, neighbor, y.size(0), k, self_pad=same)


def knn(x: Tensor, y: Tensor, k: int, batch_x: Optional[Tensor] = None,
        batch_y: Optional[Tensor] = None, cosine: bool = False, num_workers: int = 1,
        batch_size: Optional[int] = None, *, backend: str = "auto") -> Tensor:
    r"""For each point of ``y``, its ``k`` nearest points of ``x`` (same graph only).

    Same contract as :func:`torch_geometric.nn.knn`: for query :math:`y_i` of graph
    :math:`g`, the ``k`` points :math:`x_j` of graph :math:`g` with the smallest
    :math:`\|x_j - y_i\|^2` (exact in float64 for the given values, ties to the
    lower index).

    Args:
        x (Tensor): reference points :math:`(N, F)`, floating point or integer.
        y (Tensor): query points :math:`(M, F)`.
        k (int): neighbours per query, ``>= 1``.
        batch_x, batch_y (Tensor, optional): sorted graph index per point.
        cosine (bool): rank by cosine distance.
        num_workers (int): CPU threads for the ``torch_cluster`` and ``scipy``
            backends.
        batch_size (int, optional): number of graphs.
        backend (str): one of :data:`BACKENDS` (see :func:`knn_graph`).

    Returns:
        ``[2, E]``: row 0 indexes ``y``, row 1 indexes ``x``; grouped by ``y``,
        nearest first (``"torch"`` and ``"scipy"`` backends). Graphs with fewer than
        ``k`` points in ``x`` give all of them; queries in graphs with no points in
        ``x`` give none.

    Shapes:
        - **input:** :math:`(N, F)`, :math:`(M, F)`, batches :math:`(N,)`, :math:`(M,)`
        - **output:** :math:`(2, E)` with :math:`E \le M k`, long
    """
    if torch.compiler.is_compiling():
        return torch.ops.org_pyg.knn(_detached(x), _detached(y), k, batch_x, batch_y, cosine,
                                     num_workers, batch_size, backend)
    table = knn_table(x, y, k, batch_x, batch_y, cosine=cosine, batch_size=batch_size,
                      backend=backend, num_workers=num_workers)
    return table.to_edge_index(flow="target_to_source")


def knn_graph(x: Tensor, k: int, batch: Optional[Tensor] = None, loop: bool = False,
              flow: str = "source_to_target", cosine: bool = False,
              num_workers: int = 1, batch_size: Optional[int] = None, *,
              backend: str = "auto") -> Tensor:
    r"""Edges from every node to its ``k`` nearest nodes of the same graph.

    Same contract as :func:`torch_geometric.nn.knn_graph`, without ``pyg-lib``.

    Args:
        x (Tensor): node features :math:`(N, F)`, floating point or integer.
        k (int): neighbours per node, ``>= 1``.
        batch (Tensor, optional): sorted graph index per node :math:`(N,)`.
        loop (bool): whether a node counts among its own neighbours (at
            distance 0, first, also when other nodes duplicate it).
        flow (str): ``"source_to_target"``: ``edge_index[1]`` is the node and
            ``edge_index[0]`` its neighbours; ``"target_to_source"`` the reverse.
        cosine (bool): rank by cosine distance.
        num_workers (int): CPU threads for the ``torch_cluster`` and ``scipy``
            backends.
        batch_size (int, optional): number of graphs; needed only to be explicit
            about trailing empty graphs.
        backend (str): ``"auto"``, ``"torch"``, ``"scipy"``, ``"torch_cluster"`` or
            ``"pyg_lib"`` (see the module docstring).

    Returns:
        ``edge_index`` :math:`(2, E)`, grouped by node, nearest first (``"torch"``
        and ``"scipy"`` backends); a graph with ``n <= k`` nodes connects each node
        to all ``n - 1`` others (plus itself with ``loop=True``); empty graphs give
        no edges. Neighbour sets are exact for the float64 distances of the given
        values (see :func:`knn_table`).

    Shapes:
        - **input:** :math:`(N, F)`, batch :math:`(N,)`
        - **output:** :math:`(2, E)` with :math:`E \le N k`, long
    """
    if torch.compiler.is_compiling():
        return torch.ops.org_pyg.knn_graph(_detached(x), k, batch, loop, flow, cosine,
                                           num_workers, batch_size, backend)
    check_flow(flow)
    table = knn_table(x, None, k, batch, loop=loop, cosine=cosine,
                      batch_size=batch_size, backend=backend, num_workers=num_workers)
    return table.to_edge_index(flow=flow)


# --------------------------------------------------------------------------- operators
# Under torch.compile each search is one torch.library operator: its eager
# implementation (with every check) runs when the compiled graph runs, and its fake
# kernel gives the traced graph the output's shape, whose width (table) or length
# (edge list) depends on the data. So the layers that call the searches trace as one
# graph without a sync, for any batch shape.
def _detached(x):
    return x.detach() if isinstance(x, Tensor) else x


@torch.library.custom_op("org_pyg::knn_table", mutates_args=())
def _knn_table_op(x: Tensor, y: Optional[Tensor], k: int, batch_x: Optional[Tensor],
                  batch_y: Optional[Tensor], loop: bool, cosine: bool,
                  batch_size: Optional[int], backend: str, num_workers: int,
                  pad: bool) -> tuple[Tensor, Tensor]:
    table = knn_table(x, y, k, batch_x, batch_y, loop=loop, cosine=cosine,
                      batch_size=batch_size, backend=backend, num_workers=num_workers,
                      pad=pad)
    return table.index.clone(), table.mask.clone()


@_knn_table_op.register_fake
def _(x, y, k, batch_x, batch_y, loop, cosine, batch_size, backend, num_workers, pad):
    # padded: a static width, so the layers need no dynamic output shapes
    width = k if pad else torch.library.get_ctx().new_dynamic_size(max=k)
    rows = (x if y is None else y).size(0)
    return (x.new_empty((rows, width), dtype=torch.long),
            x.new_empty((rows, width), dtype=torch.bool))


@torch.library.custom_op("org_pyg::knn", mutates_args=())
def _knn_op(x: Tensor, y: Tensor, k: int, batch_x: Optional[Tensor],
            batch_y: Optional[Tensor], cosine: bool, num_workers: int,
            batch_size: Optional[int], backend: str) -> Tensor:
    return knn(x, y, k, batch_x, batch_y, cosine, num_workers, batch_size, backend=backend)


@_knn_op.register_fake
def _(x, y, k, batch_x, batch_y, cosine, num_workers, batch_size, backend):
    return x.new_empty((2, torch.library.get_ctx().new_dynamic_size()), dtype=torch.long)


@torch.library.custom_op("org_pyg::knn_graph", mutates_args=())
def _knn_graph_op(x: Tensor, k: int, batch: Optional[Tensor], loop: bool, flow: str,
                  cosine: bool, num_workers: int, batch_size: Optional[int],
                  backend: str) -> Tensor:
    return knn_graph(x, k, batch, loop, flow, cosine, num_workers, batch_size,
                     backend=backend)


@_knn_graph_op.register_fake
def _(x, k, batch, loop, flow, cosine, num_workers, batch_size, backend):
    return x.new_empty((2, torch.library.get_ctx().new_dynamic_size()), dtype=torch.long)
