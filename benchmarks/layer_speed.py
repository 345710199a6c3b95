"""Speed and memory of the ORG module against the same architecture built from stock
PyG pieces.

For B graphs of N nodes each ("uniform") or of sizes drawn uniformly from [0, N]
("variable"), the paper's widths and k = 5, this measures forward (eval mode, no
grad) and forward + backward (a training step) of

* ``org_pyg``: :class:`org_pyg.nn.ObjectRelationGraph` (fast path);
* ``stock PyG``: ``EdgeConv`` layers on a batched-``cdist`` kNN graph (our ``"torch"``
  kNN backend), ``global_max_pool`` / ``global_mean_pool``;
* ``stock PyG + torch-cluster``: the same with ``torch_cluster.knn_graph`` (when installed);

for the whole module and for its relation layers alone, plus the tensor memory saved
for backward, the matmul GFLOP of a training step and the achieved GFLOP/s beside the
machine's own matmul rate; and the kNN graph alone with each backend at several
feature widths, the measurement behind ``knn_graph(backend="auto")``.

A second pair of tables runs the same steps under mixed precision
(``torch.autocast("cpu", dtype=torch.bfloat16)``): ``org_pyg`` and ``stock PyG`` in
float32 and in bf16, measured interleaved (A, B, C, A, B, C, ...) so that the ratios
compare the same moments of a shared machine, with the 1024³ matmul rate in both
dtypes measured the same way.

Usage::

    python benchmarks/layer_speed.py                      # print the tables
    python benchmarks/layer_speed.py --write docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import datetime
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode
from torch_geometric.data import Batch, Data
from torch_geometric.nn import EdgeConv, global_max_pool, global_mean_pool

from org_pyg import _optional
from org_pyg.nn import ObjectRelationGraph, knn_graph

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

CHANNELS = (64, 64, 128, 256)
KNN_FEATURES = (5, 16, 64, 256)  # raw detections, and the ORG layers' widths
MARK_BEGIN, MARK_END = common.markers("layer_speed")
machine = common.machine


def _block(i: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, o, bias=False), nn.BatchNorm1d(o), nn.LeakyReLU(0.2))


class StockORG(nn.Module):
    """The ORG architecture composed from stock PyG layers."""

    def __init__(self, k: int = 5, knn_backend: str = "torch"):
        super().__init__()
        self.k, self.knn_backend = k, knn_backend
        self.encoder = nn.Sequential(nn.Linear(5, 64), nn.LeakyReLU(0.2))
        widths = (64,) + CHANNELS
        self.convs = nn.ModuleList(EdgeConv(_block(2 * i, o), aggr="max")
                                   for i, o in zip(widths[:-1], widths[1:]))
        self.fuse = _block(sum(CHANNELS), 1024)
        self.head = _block(2048, 1024)

    def _graph(self, x, batch):
        if self.knn_backend == "torch_cluster":
            return _optional.torch_cluster.knn_graph(x, self.k, batch, loop=True)
        return knn_graph(x, self.k, batch, loop=True, backend="torch")

    def relation_features(self, x, batch):
        h = self.encoder(x)
        outs = [h]
        for conv in self.convs:
            h = conv(h, self._graph(h, batch))
            outs.append(h)
        return outs

    def forward(self, x, batch, num_graphs):
        h = self.fuse(torch.cat(self.relation_features(x, batch)[1:], -1))
        pooled = torch.cat([global_max_pool(h, batch, num_graphs),
                            global_mean_pool(h, batch, num_graphs)], -1)
        return self.head(pooled)


class RelationLayers(nn.Module):
    """Only the encoder and the relation layers (with their kNN graphs) of a model."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, x, batch, num_graphs):
        return torch.cat(self.model.relation_features(x, batch), -1)


@dataclass
class Measurement:
    forward_ms: float
    train_ms: float
    saved_mb: float  # activation memory held for backward by one training forward
    gflop: float  # matmul GFLOP of one training step (forward + backward)

    @property
    def gflops(self) -> float:
        return self.gflop / (self.train_ms / 1e3)


@dataclass
class Row:
    sizes: str  # "uniform" or "variable"
    n: int
    nodes: int
    module: Dict[str, Measurement]
    layers: Dict[str, Measurement]
    knn_ms: Dict[str, float]


def make_batch(num_graphs: int, max_nodes: int, seed: int = 0, uniform: bool = False) -> Batch:
    """Random detection graphs: N nodes each (``uniform``) or sizes uniform in [0, N]."""
    g = torch.Generator().manual_seed(seed)
    sizes = ([max_nodes] * num_graphs if uniform else
             torch.randint(0, max_nodes + 1, (num_graphs,), generator=g).tolist())
    graphs = []
    for n in sizes:
        box = torch.rand(n, 4, generator=g)
        cls = torch.randint(0, 10, (n, 1), generator=g).float()
        graphs.append(Data(x=torch.cat([box, cls], 1), num_nodes=n))
    return Batch.from_data_list(graphs)


def _median_ms(fn: Callable[[], object], reps: int, warmup: int = 2) -> float:
    return common.median_ms(fn, reps, warmup)


def _saved_mb(model: nn.Module, args) -> float:
    """Bytes of the distinct storages, other than parameters, autograd keeps for the
    backward pass: the activation memory of a training step."""
    storages: Dict[int, int] = {}
    params = {p.untyped_storage().data_ptr() for p in model.parameters()}

    def pack(t):
        if t.is_sparse:
            for part in (t._indices(), t._values()):
                pack(part)
        else:
            storage = t.untyped_storage()
            storages[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        model(*args)
    return sum(n for ptr, n in storages.items() if ptr not in params) / 1e6


def measure(model: nn.Module, data: Batch, reps: int) -> Measurement:
    args = (data.x, data.batch, data.num_graphs)

    def forward():
        with torch.no_grad():
            model(*args)

    def train_step():
        model.zero_grad(set_to_none=True)
        model(*args).sum().backward()

    model.eval()
    forward_ms = _median_ms(forward, reps)
    model.train()
    train_ms = _median_ms(train_step, reps)
    counter = FlopCounterMode(display=False)
    with counter:
        train_step()
    return Measurement(forward_ms, train_ms, _saved_mb(model, args),
                       counter.get_total_flops() / 1e9)


def matmul_gflops(size: int = 1024, reps: int = 10) -> float:
    """This machine's float32 matmul rate: the ceiling for the dense parts."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    return 2 * size ** 3 / (_median_ms(lambda: a @ b, reps) / 1e3) / 1e9


# --------------------------------------------------------------------------- mixed precision
AMP_DTYPE = torch.bfloat16
PRECISIONS = {"float32": None, "bf16": AMP_DTYPE}


def interleaved_ms(fns: Dict[str, Callable[[], object]], reps: int,
                   warmup: int = 2) -> Dict[str, float]:
    """Median milliseconds of each function, timed in turns (A, B, C, C, B, A, ...)
    so that every one sees the same drift of a shared machine."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: Dict[str, List[float]] = {name: [] for name in fns}
    order = list(fns)
    for rep in range(reps):
        for name in (order if rep % 2 == 0 else order[::-1]):
            t0 = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - t0)
    return {name: 1e3 * statistics.median(t) for name, t in times.items()}


def matmul_rates(size: int = 1024, reps: int = 10) -> Dict[str, float]:
    """GFLOP/s of a ``size``³ matmul in float32 and in bf16, measured interleaved."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a16, b16 = a.to(AMP_DTYPE), b.to(AMP_DTYPE)
    ms = interleaved_ms({"float32": lambda: a @ b, "bf16": lambda: a16 @ b16}, reps)
    return {name: 2 * size ** 3 / (t / 1e3) / 1e9 for name, t in ms.items()}


def _cast(dtype):
    return torch.autocast("cpu", dtype=dtype or AMP_DTYPE, enabled=dtype is not None)


def measure_interleaved(variants: Dict[str, tuple], data: Batch, reps: int
                        ) -> Dict[str, Measurement]:
    """``variants``: name → (model, autocast dtype or None). Forward passes are timed
    in turns, then training steps in turns."""
    args = (data.x, data.batch, data.num_graphs)

    def forward(model, dtype):
        def run():
            model.eval()
            with torch.no_grad(), _cast(dtype):
                model(*args)
        return run

    def train_step(model, dtype):
        def run():
            model.train()
            model.zero_grad(set_to_none=True)
            with _cast(dtype):
                out = model(*args)
            out.float().sum().backward()
        return run

    fwd = interleaved_ms({k: forward(*v) for k, v in variants.items()}, reps)
    train = interleaved_ms({k: train_step(*v) for k, v in variants.items()}, reps)
    out = {}
    for name, (model, dtype) in variants.items():
        model.train()
        counter = FlopCounterMode(display=False)
        with counter:
            train_step(model, dtype)()
        with _cast(dtype):
            saved = _saved_mb(model, args)
        out[name] = Measurement(fwd[name], train[name], saved, counter.get_total_flops() / 1e9)
    return out


@dataclass
class AmpRow:
    sizes: str
    n: int
    nodes: int
    module: Dict[str, Measurement]
    layers: Dict[str, Measurement]


def run_amp(sizes: List[int], num_graphs: int, reps: int) -> List[AmpRow]:
    rows = []
    for uniform in (False, True):
        for n in sizes:
            data = make_batch(num_graphs, n, seed=n, uniform=uniform)
            torch.manual_seed(0)
            org, stock = ObjectRelationGraph(channels=CHANNELS), StockORG(knn_backend="torch")
            parts = {}
            for part, wrap in (("module", lambda m: m), ("layers", RelationLayers)):
                variants = {}
                for precision, dtype in PRECISIONS.items():
                    variants[f"org_pyg {precision}"] = (wrap(org), dtype)
                    variants[f"stock PyG {precision}"] = (wrap(stock), dtype)
                parts[part] = measure_interleaved(variants, data, reps)
            rows.append(AmpRow("uniform" if uniform else "variable", n, data.num_nodes,
                               parts["module"], parts["layers"]))
    return rows


def _amp_table(rows: List[AmpRow], part: str, rates: Dict[str, float]) -> List[str]:
    lines = ["| sizes | N | nodes | model | forward ms | fwd+bwd ms | forward: stock "
             "float32 / this | fwd+bwd: stock float32 / this | fwd+bwd: org_pyg float32 / "
             "this | saved MB | GFLOP/s | % of the dtype's matmul rate |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        results = getattr(row, part)
        stock, own = results["stock PyG float32"], results["org_pyg float32"]
        for name, m in results.items():
            rate = rates[name.rsplit(" ", 1)[1]]
            lines.append(
                f"| {row.sizes} | {row.n} | {row.nodes} | {name} | {m.forward_ms:.2f} | "
                f"{m.train_ms:.2f} | {stock.forward_ms / m.forward_ms:.2f}× | "
                f"{stock.train_ms / m.train_ms:.2f}× | {own.train_ms / m.train_ms:.2f}× | "
                f"{m.saved_mb:.1f} | {m.gflops:.0f} | {100 * m.gflops / rate:.0f} % |")
    return lines


def format_amp_table(rows: List[AmpRow], num_graphs: int, rates: Dict[str, float]) -> str:
    lines = ["### Mixed precision (bf16 autocast)", "",
             f"The same B = {num_graphs} graphs, widths {CHANNELS}, k = 5; `bf16` runs "
             "the forward pass under `torch.autocast(\"cpu\", dtype=torch.bfloat16)` "
             "(forward: eval mode, no grad, also under autocast; fwd+bwd: a training "
             "step, backward outside autocast). The four variants of a row group are timed "
             "in turns, so their ratios compare the same moments of the machine. "
             f"1024³ matmul, measured the same way: {rates['float32']:.0f} GFLOP/s in "
             f"float32, {rates['bf16']:.0f} GFLOP/s in bf16; the last column sets a "
             "variant's GFLOP/s against the rate of its own dtype.", "",
             "The whole module:", ""]
    lines += _amp_table(rows, "module", rates)
    lines += ["", "The encoder and the four relation layers only, with their kNN graphs:", ""]
    lines += _amp_table(rows, "layers", rates)
    lines += _amp_targets(rows)
    return "\n".join(lines)


#: The targets of the bf16 training step: (part, baseline, ratio).
AMP_TARGETS = (("module", "stock PyG float32", 3.0), ("module", "org_pyg float32", 1.5),
               ("layers", "stock PyG float32", 3.0))


def _amp_targets(rows: List[AmpRow]) -> List[str]:
    """One line per target: the org_pyg bf16 training step's speed-up over the
    baseline, for sizes uniform in [0, 32] when that row was run (else every row)."""
    chosen = [r for r in rows if r.sizes == "variable" and r.n == 32] or rows
    lines = ["", "Targets (fwd+bwd of `org_pyg bf16`):", ""]
    names = {"module": "whole module", "layers": "encoder + relation layers"}
    for part, base, want in AMP_TARGETS:
        for row in chosen:
            results = getattr(row, part)
            got = results[base].train_ms / results["org_pyg bf16"].train_ms
            lines.append(f"- {names[part]}, {row.sizes} N = {row.n}: {got:.2f}× faster than "
                         f"{base} (target {want:.1f}×: {'met' if got >= want else 'not met'})")
    return lines


def run(sizes: List[int], num_graphs: int, reps: int) -> List[Row]:
    rows = []
    for uniform in (False, True):
        for n in sizes:
            data = make_batch(num_graphs, n, seed=n, uniform=uniform)
            torch.manual_seed(0)
            models = {"org_pyg": ObjectRelationGraph(channels=CHANNELS),
                      "stock PyG": StockORG(knn_backend="torch")}
            if _optional.WITH_TORCH_CLUSTER:
                models["stock PyG + torch-cluster"] = StockORG(knn_backend="torch_cluster")
            module = {name: measure(m, data, reps) for name, m in models.items()}
            layers = {name: measure(RelationLayers(m), data, reps) for name, m in models.items()}
            knn_ms = {}
            if not uniform:
                g = torch.Generator().manual_seed(n)
                for features in KNN_FEATURES:
                    points = torch.randn(data.num_nodes, features, generator=g)
                    backends = ["torch"] + (["torch_cluster"] if _optional.WITH_TORCH_CLUSTER else [])
                    for backend in backends:
                        knn_ms[f"{backend}, F={features}"] = _median_ms(
                            lambda: knn_graph(points, 5, data.batch, loop=True, backend=backend),
                            reps)
            rows.append(Row("uniform" if uniform else "variable", n, data.num_nodes,
                            module, layers, knn_ms))
    return rows


def _ratio(value: float, base: float, name: str) -> str:
    return "" if name == "org_pyg" else f"{value / base:.2f}×"


def _model_table(rows: List[Row], part: str) -> List[str]:
    lines = ["| sizes | N | nodes | model | forward ms | fwd+bwd ms | forward ratio | "
             "fwd+bwd ratio | saved MB | memory ratio | GFLOP | GFLOP/s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        results = getattr(row, part)
        base = results["org_pyg"]
        for name, m in results.items():
            lines.append(
                f"| {row.sizes} | {row.n} | {row.nodes} | {name} | {m.forward_ms:.2f} | "
                f"{m.train_ms:.2f} | {_ratio(m.forward_ms, base.forward_ms, name)} | "
                f"{_ratio(m.train_ms, base.train_ms, name)} | {m.saved_mb:.1f} | "
                f"{_ratio(base.saved_mb, m.saved_mb, name)} | {m.gflop:.2f} | {m.gflops:.0f} |")
    return lines


def format_table(rows: List[Row], num_graphs: int, peak_gflops: float) -> str:
    lines = [f"B = {num_graphs} graphs of N nodes (uniform) or of sizes uniform in [0, N] "
             f"(variable), widths {CHANNELS}, k = 5. Medians in milliseconds; ratios are "
             "stock / org_pyg for time and org_pyg / stock for memory. forward: eval mode, "
             "no grad; fwd+bwd: a training step. saved MB: tensor memory held for the "
             "backward pass (activations; parameters excluded). GFLOP: matmul work of a training step (torch's FLOP counter); "
             f"this machine's 1024³ float32 matmul runs at {peak_gflops:.0f} GFLOP/s.", "",
             "The whole module (encoder, relation layers, fuse, pooling, head):", ""]
    lines += _model_table(rows, "module")
    lines += ["", "The encoder and the four relation layers only, with their kNN graphs:", ""]
    lines += _model_table(rows, "layers")
    knn_rows = [row for row in rows if row.knn_ms]
    if knn_rows:
        names = list(knn_rows[0].knn_ms)
        lines += ["", "kNN graph alone (k = 5, loop, F features per point, variable sizes), "
                  "median milliseconds; `backend=\"auto\"` follows the crossover:", "",
                  "| N | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for row in knn_rows:
            lines.append(f"| {row.n} | " + " | ".join(f"{row.knn_ms[k]:.3f}" for k in names) + " |")
    return "\n".join(lines)


def write_section(path: Path, body: str) -> None:
    """Replace this benchmark's section of ``path`` (or append it), atomically."""
    common.write_section(path, body, "layer_speed")


AMP_TITLE = "### Mixed precision (bf16 autocast)"


def write_amp_subsection(path: Path, table: str, argv_text: str) -> None:
    """Replace the mixed-precision subsection (its title to the section's end) of the
    layer_speed section of ``path`` with ``table``, under its own command, date and
    machine lines; the tables above it are left as they are."""
    text = Path(path).read_text()
    if MARK_BEGIN not in text or MARK_END not in text:
        raise SystemExit(f"{path} has no layer_speed section; run without --amp-only first")
    head, rest = text.split(MARK_BEGIN, 1)
    section = rest.split(MARK_END, 1)[0]
    above = section.split(AMP_TITLE, 1)[0].rstrip("\n")
    title, body = table.split("\n", 1)
    sub = (f"{title}\n\nCommand: `python benchmarks/layer_speed.py {argv_text}` (this "
           f"subsection; the tables above are from an earlier run)  \nDate: "
           f"{datetime.date.today().isoformat()}  \nMachine: {machine()}\n{body}")
    write_section(path, (above.strip("\n") + "\n\n" + sub).strip("\n"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 32, 100],
                        help="graph size N of each run")
    parser.add_argument("--graphs", type=int, default=64, help="graphs per batch B")
    parser.add_argument("--reps", type=int, default=20, help="timed repetitions")
    parser.add_argument("--write", type=Path, help="Markdown file to update")
    parser.add_argument("--no-amp", action="store_true",
                        help="skip the mixed-precision (bf16 autocast) tables")
    parser.add_argument("--amp-sizes", type=int, nargs="+", default=None,
                        help="graph sizes N of the mixed-precision tables (default: --sizes)")
    parser.add_argument("--amp-only", action="store_true",
                        help="run only the mixed-precision tables; --write then replaces "
                             "only their subsection of the layer_speed section")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: torch's own choice)")
    parser.add_argument("--note", default="",
                        help="a paragraph appended to the mixed-precision subsection "
                             "(with --amp-only --write): the conditions of the run")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    words = list(sys.argv[1:] if argv is None else argv)
    if "--note" in words[:-1]:  # the paragraph itself is printed below the tables
        words[words.index("--note") + 1] = '"(the paragraph at the end)"'
    argv_text = " ".join(words)
    matmul_reps = min(10, max(3, args.reps))  # a bf16 matmul takes seconds without AMX
    if args.amp_only:
        rates = matmul_rates(reps=matmul_reps)
        amp_sizes = args.sizes if args.amp_sizes is None else args.amp_sizes
        table = format_amp_table(run_amp(amp_sizes, args.graphs, args.reps), args.graphs, rates)
        if args.note:
            table += "\n\n" + args.note
        print(table)
        if args.write:
            write_amp_subsection(args.write, table, argv_text)
        return 0

    peak = matmul_gflops(reps=matmul_reps)
    rows = run(args.sizes, args.graphs, args.reps)
    table = format_table(rows, args.graphs, peak)
    if not args.no_amp:
        rates = matmul_rates(reps=matmul_reps)
        amp_sizes = args.sizes if args.amp_sizes is None else args.amp_sizes
        table += "\n\n" + format_amp_table(run_amp(amp_sizes, args.graphs, args.reps),
                                              args.graphs, rates)
    print(table)
    if args.write:
        body = (f"## Layer speed\n\nCommand: `python benchmarks/layer_speed.py {argv_text}` "
                f"(also `make bench`)  \nDate: {datetime.date.today().isoformat()}  \n"
                f"Machine: {machine()}\n\n{table}")
        write_section(args.write, body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
