"""kNN: the cost of exact ranking in the ORG layers' regime, and N log N scaling.

Three tables:

* **(a) ORG regime**: B = 64 graphs of 0..32 nodes, k = 5, the node included (the
  ORG layers' call), F in {5, 16, 64, 256}. ``knn_table(backend="auto")`` against
  the previous ranking (plain float32 ``|x|^2 + |y|^2 - 2 x.y``, kept below as
  ``previous_knn_table``), timed interleaved (previous, current, previous, ...);
  the ratio is the median of the per-pair ratios current / previous, beside the
  same ratio of the previous ranking against itself (the measurement's noise).
* **(b) growth**: one graph of N points uniform in the unit cube (3-D), k = 16:
  ``knn_graph(backend="auto")`` against ``scipy.spatial.cKDTree`` (build + query of
  k + 1, as the graph excludes the node itself), torch-cluster when importable and
  the dense ``"torch"`` backend up to ``--dense-max`` points.
* **(c) crossover**: one graph of n points with F features, k = 16: the dense
  ``"torch"`` backend against the ``"scipy"`` tree, and what ``"auto"`` picks.

Usage::

    python benchmarks/knn_scale.py                      # print the tables
    python benchmarks/knn_scale.py --write docs/benchmarks.md
    python benchmarks/knn_scale.py --quick              # tiny sizes (smoke test)
    python benchmarks/knn_scale.py --threads 1          # one torch thread (a busy machine)
"""
from __future__ import annotations

import argparse
import importlib
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, List, Optional, Sequence

import torch
from torch import Tensor

from org_pyg import _optional
from org_pyg.nn import NeighborTable, knn_graph, knn_table, search

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

NAME = "knn_scale"
knn_module = importlib.import_module("org_pyg.nn.knn")

ORG_FEATURES = (5, 16, 64, 256)
GROWTH_SIZES = (2000, 4000, 8000, 16000, 32000, 64000, 128000)
CROSS_FEATURES = (3, 8, 16)
CROSS_SIZES = (64, 128, 256, 512, 1024, 2048)


# --- the previous ranking, kept verbatim for the A/B comparison --------------------

def _previous_smallest_k(dist: Tensor, k: int):
    k = min(k, dist.size(-1))
    if dist.dtype == torch.float32:
        col = torch.arange(dist.size(-1), device=dist.device)
        key = ((dist.view(torch.int32) & 0x7FFFFFFF).to(torch.int64) << 32) | col
        key, _ = torch.topk(key, k, dim=-1, largest=False, sorted=True)
        index = key & 0xFFFFFFFF
        finite = (key >> 32) < 0x7F800000
        return index, finite
    values, index = torch.sort(dist, dim=-1, stable=True)
    return index[..., :k], torch.isfinite(values[..., :k])


def _previous_torch_table(x, y, k, batch_x, batch_y, num_graphs, cosine, self_mode):
    device = y.device
    m = y.size(0)
    if m == 0 or x.size(0) == 0 or num_graphs == 0:
        return NeighborTable(torch.zeros(m, 0, dtype=torch.long, device=device),
                             torch.zeros(m, 0, dtype=torch.bool, device=device))
    work_dtype = torch.float64 if x.dtype == torch.float64 else torch.float32
    x = x.detach().to(work_dtype)
    y = y.detach().to(work_dtype)
    if cosine:
        x = torch.nn.functional.normalize(x, dim=-1)
        y = torch.nn.functional.normalize(y, dim=-1)
    xd, nx, ptr_x, _ = search.pad(x, batch_x, num_graphs)
    if self_mode is None:
        yd, _, _, local_y = search.pad(y, batch_y, num_graphs)
    else:
        yd, local_y = xd, torch.arange(m, device=device) - ptr_x[batch_y]
    n_max_x, n_max_y = xd.size(1), yd.size(1)
    kk = min(k, n_max_x)
    x_valid = torch.arange(n_max_x, device=device) < nx[:, None]
    xx = (xd * xd).sum(-1).masked_fill_(~x_valid, float("inf"))
    chunk = max(1, knn_module._MAX_BLOCK // max(1, num_graphs * n_max_x))
    index_blocks, finite_blocks = [], []
    for start in range(0, n_max_y, chunk):
        yb = yd[:, start:start + chunk]
        yy = (yb * yb).sum(-1, keepdim=True)
        dist = torch.baddbmm(xx[:, None, :] + yy, yb, xd.transpose(1, 2), alpha=-2.0)
        dist.clamp_(min=0.0)
        if self_mode is not None:
            torch.diagonal(dist, offset=start, dim1=1, dim2=2).fill_(
                0.0 if self_mode else float("inf"))
        index, finite = _previous_smallest_k(dist, kk)
        index_blocks.append(index)
        finite_blocks.append(finite)
    index = torch.cat(index_blocks, dim=1)[batch_y, local_y]
    mask = torch.cat(finite_blocks, dim=1)[batch_y, local_y]
    index = index + ptr_x[batch_y][:, None]
    return NeighborTable(knn_module._pad_rows(index, mask, self_mode is not None), mask)


def previous_knn_table(x: Tensor, k: int, batch: Tensor, loop: bool = True) -> NeighborTable:
    """``knn_table(x, None, k, batch, loop=loop)`` with the previous ranking: the same
    argument checks, then the plain float32 expansion."""
    search.check_points("x", x)
    batch = search.check_batch("batch", batch, x.size(0), x.device)
    num_graphs = search.num_graphs(None, batch)
    knn_module._resolve_backend("auto", x.device, x.size(1), False)
    return _previous_torch_table(x, x, k, batch, batch, num_graphs, False, loop)


# --- timing -------------------------------------------------------------------------

def _once(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def interleaved(a: Callable[[], object], b: Callable[[], object], reps: int,
                warmup: int = 5):
    """Times of ``a`` and ``b`` called alternately (the order flips every pair), in
    ms, and the median of the per-pair ratios b / a."""
    for _ in range(warmup):
        a()
        b()
    ta, tb = [], []
    for i in range(reps):
        if i % 2:
            ta.append(_once(a))
            tb.append(_once(b))
        else:
            tb.append(_once(b))
            ta.append(_once(a))
    ratio = statistics.median(y / x for x, y in zip(ta, tb))
    return 1e3 * statistics.median(ta), 1e3 * statistics.median(tb), ratio


def org_batch(features: int, num_graphs: int = 64, max_nodes: int = 32, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    sizes = torch.randint(0, max_nodes + 1, (num_graphs,), generator=g)
    batch = torch.repeat_interleave(torch.arange(num_graphs), sizes)
    return torch.randn(batch.numel(), features, generator=g), batch


def org_rows(reps: int) -> List[dict]:
    rows = []
    for features in ORG_FEATURES:
        x, batch = org_batch(features, seed=features)
        old, new, ratio = interleaved(lambda: previous_knn_table(x, 5, batch),
                                      lambda: knn_table(x, None, 5, batch, loop=True), reps)
        # the same function against itself: how far the ratio moves by chance
        _, _, noise = interleaved(lambda: previous_knn_table(x, 5, batch),
                                  lambda: previous_knn_table(x, 5, batch), reps)
        rows.append(dict(F=features, nodes=x.size(0), old=old, new=new, ratio=ratio,
                         noise=noise))
    return rows


def _ckdtree(points, k: int, workers: int = 1):
    from scipy.spatial import cKDTree

    data = points.double().numpy()
    return cKDTree(data).query(data, k=k + 1, workers=workers)


def growth_rows(sizes: Sequence[int], reps: int, dense_max: int) -> List[dict]:
    rows = []
    for n in sizes:
        x = torch.rand(n, 3, generator=torch.Generator().manual_seed(n))
        tree, ours, _ = interleaved(lambda: _ckdtree(x, 16), lambda: knn_graph(x, 16), reps,
                                    warmup=1)
        row = dict(N=n, ours=ours, tree=tree, cluster=None, dense=None,
                   backend=knn_module._resolve_backend("auto", x.device, 3, False,
                                                       torch.zeros(n, dtype=torch.long)))
        if _optional.WITH_TORCH_CLUSTER:
            row["cluster"] = common.median_ms(
                lambda: _optional.torch_cluster.knn_graph(x, 16), reps, warmup=1)
        if n <= dense_max:
            row["dense"] = common.median_ms(lambda: knn_graph(x, 16, backend="torch"),
                                            max(1, reps // 2), warmup=1)
        rows.append(row)
    return rows


def crossover_rows(features: Sequence[int], sizes: Sequence[int], reps: int) -> List[dict]:
    rows = []
    for f in features:
        for n in sizes:
            x = torch.rand(n, f, generator=torch.Generator().manual_seed(n + f))
            dense, tree, _ = interleaved(lambda: knn_graph(x, 16, backend="torch"),
                                         lambda: knn_graph(x, 16, backend="scipy"), reps,
                                         warmup=1)
            auto = knn_module._resolve_backend("auto", x.device, f, False,
                                               torch.zeros(n, dtype=torch.long))
            rows.append(dict(F=f, n=n, dense=dense, tree=tree, auto=auto))
    return rows


# --- report -------------------------------------------------------------------------

def _ms(value: Optional[float]) -> str:
    return "—" if value is None else f"{value:.2f}"


def format_tables(org: List[dict], growth: List[dict], cross: List[dict]) -> str:
    lines = ["**(a) ORG regime**: B = 64 graphs of 0..32 nodes, k = 5, node included, "
             "`knn_table(backend=\"auto\")`. *previous*: the plain float32 expansion "
             "(inexact far from the origin); *current*: exact ranking (matmul "
             "candidates, rounding-error certificate, exact float64 scan of the rows "
             "in doubt, mean shift when many are). Interleaved A/B; ratio = median of "
             "per-pair current / previous; A/A = the same for previous against itself "
             "(the noise of the measurement).", "",
             "| F | nodes | previous ms | current ms | ratio | A/A |",
             "|---|---|---|---|---|---|"]
    for r in org:
        lines.append(f"| {r['F']} | {r['nodes']} | {r['old']:.3f} | {r['new']:.3f} | "
                     f"{r['ratio']:.3f} | {r['noise']:.3f} |")
    lines += ["", "**(b) growth**: one graph of N points uniform in the unit cube, 3-D, "
              "k = 16, `knn_graph(x, 16)` (`\"auto\"`) against `cKDTree(x).query(x, 17)` "
              "(build + query, float64, 1 worker); exponent: slope of log time against "
              "log N from the previous row (1 = linear, 2 = quadratic).", "",
              "| N | auto picks | ours ms | cKDTree ms | ours / cKDTree | exponent | "
              "torch-cluster ms | dense `\"torch\"` ms |", "|---|---|---|---|---|---|---|---|"]
    prev = None
    for r in growth:
        slope = "" if prev is None else \
            f"{math.log(r['ours'] / prev['ours']) / math.log(r['N'] / prev['N']):.2f}"
        lines.append(f"| {r['N']} | {r['backend']} | {r['ours']:.1f} | {r['tree']:.1f} | "
                     f"{r['ours'] / r['tree']:.2f}× | {slope} | {_ms(r['cluster'])} | "
                     f"{_ms(r['dense'])} |")
        prev = r
    if len(growth) > 1:
        first, last = growth[0], growth[-1]
        lines += ["", f"From {first['N']} to {last['N']} points ({last['N'] // first['N']}× "
                  f"more) ours grows {last['ours'] / first['ours']:.1f}×, cKDTree "
                  f"{last['tree'] / first['tree']:.1f}×."]
    lines += ["", "**(c) crossover**: one graph of n points with F features uniform in the "
              "unit cube, k = 16: dense `\"torch\"` against the `\"scipy\"` tree (median ms, "
              "interleaved); `\"auto\"` takes the tree from the sizes in "
              f"`_TREE_MIN_NODES` = {knn_module._TREE_MIN_NODES} (max features, min nodes "
              "of the largest graph).", "",
              "| F | n | dense ms | tree ms | faster | auto picks |", "|---|---|---|---|---|---|"]
    for r in cross:
        faster = "tree" if r["tree"] < r["dense"] else "dense"
        lines.append(f"| {r['F']} | {r['n']} | {r['dense']:.2f} | {r['tree']:.2f} | {faster} | "
                     f"{r['auto']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes, few repetitions")
    parser.add_argument("--reps", type=int, default=None,
                        help="A/B pairs for table (a) (default 400, quick 10)")
    parser.add_argument("--sizes", type=int, nargs="+", default=None,
                        help="point counts of table (b)")
    parser.add_argument("--dense-max", type=int, default=8000,
                        help="largest N timed with the dense backend in table (b)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads while timing (default: torch's own)")
    parser.add_argument("--write", type=Path, help="Markdown file to update")
    args = parser.parse_args(argv)
    threads = torch.get_num_threads()
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        return _run(args, argv)
    finally:
        torch.set_num_threads(threads)


def _run(args, argv) -> int:

    if args.quick:
        reps, sizes, growth_reps = args.reps or 4, args.sizes or [300, 600], 1
        cross_f, cross_n, cross_reps = (3,), (64, 256), 1
    else:
        reps, sizes, growth_reps = args.reps or 400, args.sizes or list(GROWTH_SIZES), 3
        cross_f, cross_n, cross_reps = CROSS_FEATURES, CROSS_SIZES, 7
    org = org_rows(reps)
    growth = growth_rows(sizes, growth_reps, args.dense_max)
    cross = crossover_rows(cross_f, cross_n, cross_reps)
    table = format_tables(org, growth, cross)
    print(table)
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = common.header("kNN: exact ranking and scale", "knn_scale.py", argv_text)
        common.write_section(args.write, f"{body}\n\n{table}", NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
