"""``torch.compile`` of ObjectRelationGraph on batches whose node count changes.

At the paper's widths (channels 64-64-128-256, fuse 1024, out 1024, k = 5) and
batches of ``--graphs`` (64) detection graphs with sizes uniform in
``[0, --max-nodes]`` (``[0, 32]``), several different batches (so the node count
``N`` changes from batch to batch), this measures for each mode (``eval``: forward
under ``torch.no_grad`` in eval mode; ``train``: forward, backward and an SGD step
in train mode) and each compile variant

* ``default``: ``torch.compile(model)`` (dynamo marks a size dynamic after the
  first recompile it causes);
* ``dynamic=True``: ``torch.compile(model, dynamic=True)``;
* ``mark_dynamic(x)``: ``torch.compile(model)`` with
  ``torch._dynamo.mark_dynamic(x, 0)`` (the node dimension) on every batch;
* ``mark_dynamic(x, batch)``: the same, and ``mark_dynamic(batch, 0)``;

the wall time of the first call (compiling included) and of the first pass over
all batches, the number of graphs dynamo compiled after each batch of the first
pass (``torch._dynamo.utils.counters["stats"]["unique_graphs"]``) and after a
second pass, the graph breaks, whether the recompile limit was hit, the largest
difference to the eager output (eval), and the steady-state time against eager,
timed interleaved (eager and compiled alternate, batch by batch, rep by rep; the
ratio is the median of the per-pair eager / compiled ratios).

Each variant starts from ``torch._dynamo.reset()`` with fresh inductor caches in a
temporary directory (within one run the variants share it).

Usage::

    python benchmarks/compile_speed.py                      # print the table
    python benchmarks/compile_speed.py --quick              # small sizes, one variant
    python benchmarks/compile_speed.py --write docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", tempfile.mkdtemp(prefix="org_compile_"))

import torch  # noqa: E402
from torch_geometric.data import Batch, Data  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

from org_pyg.nn import ObjectRelationGraph  # noqa: E402

NAME = "compile_speed"
VARIANTS = ("default", "dynamic=True", "mark_dynamic(x)", "mark_dynamic(x, batch)")
MODES = ("eval", "train")


@dataclass
class Row:
    mode: str
    variant: str
    first_s: float = float("nan")
    pass_s: float = float("nan")
    graphs: List[int] = field(default_factory=list)  # unique graphs after each batch
    graphs_second: int = 0
    breaks: int = 0
    limit_hit: bool = False
    max_diff: Optional[float] = None
    eager_ms: float = float("nan")
    compiled_ms: float = float("nan")
    ratio: float = float("nan")
    error: str = ""


class _LimitHits(logging.Handler):
    """Counts dynamo's 'hit config.recompile_limit' warnings."""

    def __init__(self):
        super().__init__()
        self.hits = 0

    def emit(self, record):
        if "recompile_limit" in record.getMessage() or "cache_size_limit" in record.getMessage():
            self.hits += 1


def make_batches(args) -> List[Batch]:
    """``args.batches`` batches of ``args.graphs`` detection graphs, sizes uniform in
    ``[0, args.max_nodes]``, rows ``[cx, cy, w, h, class]``."""
    out = []
    for seed in range(args.batches):
        g = torch.Generator().manual_seed(seed)
        sizes = torch.randint(0, args.max_nodes + 1, (args.graphs,), generator=g).tolist()
        graphs = []
        for n in sizes:
            box = torch.rand(n, 4, generator=g)
            cls = torch.randint(0, 20, (n, 1), generator=g).float()
            graphs.append(Data(x=torch.cat([box, cls], 1), num_nodes=n))
        out.append(Batch.from_data_list(graphs))
    return out


def build(args) -> ObjectRelationGraph:
    torch.manual_seed(0)
    return ObjectRelationGraph(channels=args.channels, fuse_channels=args.fuse,
                               out_channels=args.out, k=args.k)


def step_fn(model, mode: str, opt):
    """One call on batch ``b``: eval forward, or a training step."""
    if mode == "eval":
        def run(fn, b):
            with torch.no_grad():
                return fn(b.x, b.batch, b.num_graphs)
        return run

    def run(fn, b):
        out = fn(b.x, b.batch, b.num_graphs)
        out.square().mean().backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        return out
    return run


def measure(mode: str, variant: str, batches: List[Batch], args) -> Row:
    from torch._dynamo.utils import counters

    row = Row(mode, variant)
    torch._dynamo.reset()
    counters.clear()
    model = build(args).train(mode == "train")
    opt = torch.optim.SGD(model.parameters(), lr=1e-4)
    run = step_fn(model, mode, opt)
    compiled = torch.compile(model, dynamic=True if variant == "dynamic=True" else None,
                             backend=args.backend)
    mark = variant.startswith("mark_dynamic")
    # fresh tensors per variant, so marks of one variant do not leak into another
    batches = [Batch.from_data_list(b.to_data_list()) for b in batches]
    if mark:
        for b in batches:
            torch._dynamo.mark_dynamic(b.x, 0)
            if "batch" in variant:
                torch._dynamo.mark_dynamic(b.batch, 0)
    hits = _LimitHits()
    log = logging.getLogger("torch._dynamo")
    log.addHandler(hits)
    try:
        t0 = time.perf_counter()
        for i, b in enumerate(batches):
            t = time.perf_counter()
            out = run(compiled, b)
            if i == 0:
                row.first_s = time.perf_counter() - t
            row.graphs.append(int(counters["stats"]["unique_graphs"]))
            if mode == "eval":
                diff = float((out - run(model, b)).abs().max()) if out.numel() else 0.0
                row.max_diff = max(row.max_diff or 0.0, diff)
        row.pass_s = time.perf_counter() - t0
        for b in batches:
            run(compiled, b)
        row.graphs_second = int(counters["stats"]["unique_graphs"])
        row.breaks = int(sum(counters["graph_break"].values()))
        row.limit_hit = hits.hits > 0
        pairs, eager_t, comp_t = [], [], []
        for rep in range(args.reps):
            for i, b in enumerate(batches):
                order = [(model, eager_t), (compiled, comp_t)]
                if (rep + i) % 2:
                    order.reverse()
                times = {}
                for fn, sink in order:
                    t = time.perf_counter()
                    run(fn, b)
                    dt = time.perf_counter() - t
                    sink.append(dt)
                    times[fn is model] = dt
                pairs.append(times[True] / times[False])
        row.eager_ms = 1e3 * statistics.median(eager_t)
        row.compiled_ms = 1e3 * statistics.median(comp_t)
        row.ratio = statistics.median(pairs)
    except Exception as e:  # a variant that fails is reported, not fatal
        row.error = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200]}"
    finally:
        log.removeHandler(hits)
    return row


def run(args) -> List[Row]:
    batches = make_batches(args)
    rows = []
    for mode in args.modes:
        for variant in args.variants:
            row = measure(mode, variant, batches, args)
            print(f"# {mode} {variant}: first {row.first_s:.1f} s, graphs {row.graphs} "
                  f"-> {row.graphs_second}, ratio {row.ratio:.2f} {row.error}",
                  file=sys.stderr, flush=True)
            rows.append(row)
    return rows


def format_table(rows: List[Row], args, batches: List[Batch]) -> str:
    sizes = ", ".join(str(b.num_nodes) for b in batches)
    lines = [f"ObjectRelationGraph, channels {tuple(args.channels)}, fuse {args.fuse}, "
             f"out {args.out}, k = {args.k}, random weights; backend `{args.backend}`; {args.batches} batches of "
             f"{args.graphs} graphs with sizes uniform in [0, {args.max_nodes}] "
             f"(N = {sizes} nodes); {torch.get_num_threads()} torch thread(s), CPU. "
             f"eval: forward under `torch.no_grad`; train: forward + backward + SGD step. "
             f"Graphs compiled: dynamo's `unique_graphs` after each batch of the first "
             f"pass, then after a second pass over the same batches. Steady state: "
             f"median ms per batch over {args.reps} interleaved reps per batch; "
             f"ratio = median of eager / compiled per pair (> 1: compiled faster).", "",
             "| mode | variant | first call s | first pass s | graphs compiled per batch "
             "| after 2nd pass | graph breaks | recompile limit hit | max abs diff "
             "| eager ms | compiled ms | ratio |",
             "|---|---|---:|---:|---|---:|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        if r.error:
            lines.append(f"| {r.mode} | {r.variant} | failed: {r.error} "
                         f"| | | | | | | | | |")
            continue
        diff = "" if r.max_diff is None else f"{r.max_diff:.1e}"
        lines.append(f"| {r.mode} | {r.variant} | {r.first_s:.1f} | {r.pass_s:.1f} | "
                     f"{' → '.join(map(str, r.graphs))} | {r.graphs_second} | {r.breaks} | "
                     f"{'yes' if r.limit_hit else 'no'} | {diff} | {r.eager_ms:.1f} | "
                     f"{r.compiled_ms:.1f} | {r.ratio:.2f}× |")
    lines += ["", f"- inductor caches: fresh in a temporary directory per run "
              f"(`TORCHINDUCTOR_CACHE_DIR`), shared by the variants of the run; "
              f"`torch._dynamo.config.recompile_limit` = "
              f"{torch._dynamo.config.recompile_limit}."]
    return "\n".join(lines)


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
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--backend", default="inductor",
                   help="torch.compile backend (default: inductor)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: widths 8-8, 16-d, 2 batches of 4 graphs of "
                        "0-6 nodes, one rep, eval, default variant, backend 'eager' (dynamo only)")
    p.add_argument("--write", type=Path, help="Markdown file to update")
    args = p.parse_args(argv)
    if args.quick:
        args.channels, args.fuse, args.out, args.k = [8, 8], 16, 16, 3
        args.graphs, args.max_nodes, args.batches, args.reps = 4, 6, 2, 1
        args.modes, args.variants, args.backend = ["eval"], ["default"], "eager"
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    rows = run(args)
    table = format_table(rows, args, make_batches(args))
    print(table)
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = common.header("torch.compile of ObjectRelationGraph", "compile_speed.py",
                             argv_text)
        common.write_section(args.write, body + "\n\n" + table, NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
