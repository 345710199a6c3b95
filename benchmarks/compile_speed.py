"""``torch.compile`` of ObjectRelationGraph against eager mode and stock PyG.

At the paper's widths (channels 64-64-128-256, fuse 1024, out 1024, k = 5), on
``--batches`` different batches of ``--graphs`` (64) detection graphs with sizes
uniform in ``[0, --max-nodes]`` (``[0, 32]``), so the node count changes from batch
to batch, in float32 and under bf16 autocast, for the forward pass (eval mode, no
gradient) and the training step (forward, backward, SGD step in train mode):

* ``eager``: the module as it runs without compiling (the hand-fused max path);
* ``eager, tensor-op max``: the same with ``conv.fused = False``, i.e. the max path
  that ``torch.compile`` traces, run eagerly (the row that decides whether the
  hand-fused path earns its place);
* ``compiled``: ``torch.compile(model, dynamic=True, fullgraph=True)``;
* ``stock PyG``: the same architecture from stock PyG layers (``EdgeConv`` on a kNN
  graph, ``global_max_pool`` / ``global_mean_pool``; ``benchmarks/layer_speed.py``).

Per row: the median milliseconds per batch, timed interleaved (all variants of a
precision and mode in turns, batch by batch, rep by rep, the order reversed every
other rep), the speed against ``eager`` and against stock PyG in float32, and for
``compiled`` the compile time (first pass over the batches minus the steady-state
time of that pass), the graphs compiled and the graph breaks. The process keeps
freed memory for reuse, as ``org-pyg``'s do (:func:`org_pyg.train.keep_freed_memory`;
``ORG_PYG_MALLOC=system`` measures with glibc's own settings).

Usage::

    python benchmarks/compile_speed.py                      # print the table
    python benchmarks/compile_speed.py --quick              # small sizes, dynamo only
    python benchmarks/compile_speed.py --write docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional

os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", tempfile.mkdtemp(prefix="org_compile_"))

import torch  # noqa: E402
from torch._dynamo.utils import counters  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)
import layer_speed  # noqa: E402  (the stock PyG composition)

from org_pyg.nn import ObjectRelationConv, ObjectRelationGraph  # noqa: E402
from org_pyg.train.malloc import keep_freed_memory  # noqa: E402

NAME = "compile_speed"
PRECISIONS = ("float32", "bf16")
MODES = ("forward", "train step")
VARIANTS = ("eager", "eager, tensor-op max", "compiled", "stock PyG")


@dataclass
class Row:
    precision: str
    mode: str
    variant: str
    ms: float
    vs_eager: float  # eager ms / this ms
    vs_stock: Optional[float]  # stock PyG float32 ms / this ms
    compile_s: Optional[float] = None
    graphs: Optional[int] = None
    breaks: Optional[int] = None


def make_batches(args):
    gen = torch.Generator().manual_seed(0)
    batches = []
    for _ in range(args.batches):
        sizes = torch.randint(0, args.max_nodes + 1, (args.graphs,), generator=gen)
        batch = torch.repeat_interleave(torch.arange(args.graphs), sizes)
        batches.append((torch.rand(len(batch), 5, generator=gen), batch, args.graphs))
    return batches


def build(args) -> ObjectRelationGraph:
    torch.manual_seed(0)
    return ObjectRelationGraph(channels=tuple(args.channels), fuse_channels=args.fuse,
                               out_channels=args.out, k=args.k)


def stock(args) -> torch.nn.Module:
    torch.manual_seed(0)
    model = layer_speed.StockORG(k=args.k)
    if tuple(args.channels) != layer_speed.CHANNELS or args.fuse != 1024 or args.out != 1024:
        model = _small_stock(args)
    return model


def _small_stock(args) -> torch.nn.Module:
    """The stock composition at the widths of ``--quick``."""
    from torch_geometric.nn import EdgeConv

    block = layer_speed._block
    model = layer_speed.StockORG(k=args.k)
    widths = (64,) + tuple(args.channels)
    model.convs = torch.nn.ModuleList(EdgeConv(block(2 * i, o), aggr="max")
                                      for i, o in zip(widths[:-1], widths[1:]))
    model.fuse = block(sum(args.channels), args.fuse)
    model.head = block(2 * args.fuse, args.out)
    return model


def runner(model: torch.nn.Module, fn: Callable, mode: str, low: bool) -> Callable:
    """One call on a batch: a forward pass, or a training step with SGD."""
    if mode == "forward":
        model.eval()

        def forward(batch):
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=low):
                fn(*batch)
        return forward
    model.train()
    opt = torch.optim.SGD(model.parameters(), lr=1e-4)

    def step(batch):
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=low):
            out = fn(*batch)
        out.float().square().mean().backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
    return step


def measure(precision: str, mode: str, batches, args,
            stock_ms: Dict[str, float]) -> List[Row]:
    low = precision == "bf16"
    ours = build(args)
    tensor_op = copy.deepcopy(ours)
    for conv in tensor_op.modules():
        if isinstance(conv, ObjectRelationConv):
            conv.fused = False
    compiled_model = copy.deepcopy(ours)
    torch._dynamo.reset()
    counters.clear()
    compiled = torch.compile(compiled_model, dynamic=True, fullgraph=True,
                             backend=args.backend)
    base = stock(args)
    fns = {"eager": runner(ours, ours, mode, low),
           "eager, tensor-op max": runner(tensor_op, tensor_op, mode, low),
           "compiled": runner(compiled_model, compiled, mode, low),
           "stock PyG": runner(base, base, mode, low)}
    t0 = time.perf_counter()
    for batch in batches:
        fns["compiled"](batch)
    first_pass = time.perf_counter() - t0
    graphs = int(counters["stats"]["unique_graphs"])
    breaks = sum(counters["graph_break"].values())
    for fn in fns.values():  # warm-up
        fn(batches[0])
    times: Dict[str, List[float]] = {name: [] for name in fns}
    order = list(fns)
    for rep in range(args.reps):
        for batch in batches:
            for name in (order if rep % 2 == 0 else order[::-1]):
                t = time.perf_counter()
                fns[name](batch)
                times[name].append(time.perf_counter() - t)
    ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
    if precision == "float32":
        stock_ms[mode] = ms["stock PyG"]
    compile_s = max(first_pass - len(batches) * ms["compiled"] / 1e3, 0.0)
    rows = []
    for name in VARIANTS:
        reference = stock_ms.get(mode)
        rows.append(Row(precision, mode, name, ms[name], ms["eager"] / ms[name],
                        None if reference is None else reference / ms[name],
                        *((compile_s, graphs, breaks) if name == "compiled" else ())))
    return rows


#: The operators of matrix products in a profile (torch.profiler names).
MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addmv",
              "aten::mv", "aten::addr", "mkldnn::_linear_pointwise")


def matmul_share(batches, args, precision: str = "float32") -> float:
    """The share of matrix products in the self time of the eager training step
    (``torch.profiler``, two passes over the batches): what a compiler that fuses
    everything else, but calls the same matrix products, cannot shorten. A compiled
    step is at most ``1 / share`` times faster than eager."""
    from torch.profiler import ProfilerActivity, profile

    model = build(args)
    step = runner(model, model, "train step", precision == "bf16")
    step(batches[0])
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(2):
            for batch in batches:
                step(batch)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    return sum(e.self_cpu_time_total for e in events if e.key in MATMUL_OPS) / max(total, 1)


def run(args) -> List[Row]:
    batches = make_batches(args)
    rows: List[Row] = []
    stock_ms: Dict[str, float] = {}
    for precision in args.precisions:
        for mode in args.modes:
            got = measure(precision, mode, batches, args, stock_ms)
            for r in got:
                print(f"# {precision} {mode} {r.variant}: {r.ms:.1f} ms, {r.vs_eager:.2f}x eager",
                      file=sys.stderr, flush=True)
            rows += got
    return rows


def _ratio(value: Optional[float]) -> str:
    return "" if value is None else f"{value:.2f}×"


def format_table(rows: List[Row], args, batches, share: Optional[float] = None) -> str:
    nodes = ", ".join(str(b[0].size(0)) for b in batches)
    lines = [f"ObjectRelationGraph, channels {tuple(args.channels)}, fuse {args.fuse}, "
             f"out {args.out}, k = {args.k}, random weights; {args.batches} batches of "
             f"{args.graphs} graphs with sizes uniform in [0, {args.max_nodes}] "
             f"(N = {nodes} nodes); {torch.get_num_threads()} torch thread(s), CPU; "
             f"compile backend `{args.backend}`, `dynamic=True, fullgraph=True`. forward: "
             f"eval mode under `torch.no_grad`; train step: forward + backward + SGD. "
             f"ms: median per batch over {args.reps} interleaved reps of every batch. "
             f"compile s: the first pass over the batches less its steady-state time.", "",
             "| precision | mode | variant | ms / batch | vs eager | vs stock PyG float32 "
             "| compile s | graphs compiled | graph breaks |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        extra = ("| | |" if r.compile_s is None else
                 f"| {r.compile_s:.1f} | {r.graphs} | {r.breaks} |")
        lines.append(f"| {r.precision} | {r.mode} | {r.variant} | {r.ms:.1f} | "
                     f"{_ratio(r.vs_eager)} | {_ratio(r.vs_stock)} {extra}")
    lines += ["", "Targets:", ""] + [f"- {t}" for t in targets(rows)]
    if share is not None:
        lines.append(f"- what bounds the training step: matrix products "
                     f"({', '.join(MATMUL_OPS)}) are {100 * share:.0f} % of the float32 "
                     f"eager step's time (torch.profiler self time); compiling calls the "
                     f"same products, so a compiled step is at most {1 / share:.2f}× eager "
                     f"even if everything else took no time")
    return "\n".join(lines)


def targets(rows: List[Row]) -> List[str]:
    """The issue's targets, met or not, on this run."""
    out = []
    by = {(r.precision, r.mode, r.variant): r for r in rows}
    for precision in PRECISIONS:
        row = by.get((precision, "train step", "compiled"))
        if row is not None:
            out.append(f"{precision}: compiled training step {row.vs_eager:.2f}× eager "
                       f"(target ≥ 1.2×: {'met' if row.vs_eager >= 1.2 else 'not met'})")
    compiled = [r for r in rows if r.variant == "compiled"]
    if compiled:
        worst = min(compiled, key=lambda r: r.vs_eager)
        out.append(f"compiled never slower than eager: slowest row {worst.precision} "
                   f"{worst.mode} at {worst.vs_eager:.2f}× "
                   f"({'met' if worst.vs_eager >= 1.0 else 'not met'})")
    step = [r for r in rows if r.precision == "bf16" and r.mode == "train step"
            and r.variant in ("eager", "compiled") and r.vs_stock is not None]
    if step:
        best = max(step, key=lambda r: r.vs_stock)
        out.append(f"bf16 training step against stock PyG float32: {best.vs_stock:.2f}× "
                   f"({best.variant}; target 3× on CPUs with AVX-512 BF16 or AMX: "
                   f"{common.bf16_hardware()})")
    return out


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--channels", type=int, nargs="+", default=[64, 64, 128, 256])
    p.add_argument("--fuse", type=int, default=1024)
    p.add_argument("--out", type=int, default=1024)
    p.add_argument("--k", type=int, default=5)
    p.add_argument("--graphs", type=int, default=64, help="graphs per batch (default: 64)")
    p.add_argument("--max-nodes", type=int, default=32, help="largest graph (default: 32)")
    p.add_argument("--batches", type=int, default=3, help="different batches (default: 3)")
    p.add_argument("--reps", type=int, default=4, help="timed reps per batch (default: 4)")
    p.add_argument("--precisions", nargs="+", default=list(PRECISIONS), choices=PRECISIONS)
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    p.add_argument("--backend", default="inductor",
                   help="torch.compile backend (default: inductor)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: widths 8-8, 16-d, 2 batches of 4 graphs of "
                        "0-6 nodes, one rep, float32, backend 'eager' (dynamo only)")
    p.add_argument("--write", type=Path, help="Markdown file to update")
    args = p.parse_args(argv)
    if args.quick:
        args.channels, args.fuse, args.out, args.k = [8, 8], 16, 16, 3
        args.graphs, args.max_nodes, args.batches, args.reps = 4, 6, 2, 1
        args.precisions, args.backend = ["float32"], "eager"
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    keep_freed_memory()  # as in org-pyg's processes; ORG_PYG_MALLOC=system for glibc's own
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    rows = run(args)
    share = (matmul_share(make_batches(args), args)
             if "train step" in args.modes and "float32" in args.precisions else None)
    table = format_table(rows, args, make_batches(args), share)
    print(table)
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = common.header("torch.compile of ObjectRelationGraph", "compile_speed.py",
                             argv_text)
        common.write_section(args.write, body + "\n\n" + table, NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
