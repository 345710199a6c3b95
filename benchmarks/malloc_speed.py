"""Training with glibc's own allocator settings against ``keep_freed_memory``.

``org_pyg.train.keep_freed_memory`` (what ``org-pyg`` applies to every command) keeps
freed blocks in the heap instead of unmapping them (org_pyg/train/malloc.py). The
setting is per process and cannot be undone, so every measurement is a process of
its own, started alternately with ``ORG_PYG_MALLOC=system`` and ``keep`` (A, B, B,
A, ...), each running the same work:

* ``org``: the training step of ``compile_speed.py`` (ObjectRelationGraph at the
  paper's widths, 64 graphs of 0-32 nodes, float32, eager);
* ``posenet``: a PoseNet training step at the demo's size (ResNet-18, 64 px,
  batch 16, Adam) with ``amp: auto`` (bf16 autocast where the CPU computes bf16);
* ``--command ...``: any command, timed from outside (for example a cached demo).

Per row: median milliseconds per step (or seconds per command), the speed-up, the
page faults per step and the process's peak resident memory, each setting's median
over ``--rounds`` processes.

Usage::

    python benchmarks/malloc_speed.py                               # org and posenet
    python benchmarks/malloc_speed.py --write docs/benchmarks.md
    python benchmarks/malloc_speed.py --rounds 2 --command org-pyg demo --seed 9 \\
        --data-root SCENE --epochs 4 --no-progress --out /tmp/malloc_demo
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List

NAME = "malloc_speed"
SETTINGS = ("system", "keep")
WORKLOADS = ("org", "posenet")


def _org_step():
    import compile_speed

    args = compile_speed.parse_args([])
    batches = compile_speed.make_batches(args)
    model = compile_speed.build(args)
    step = compile_speed.runner(model, model, "train step", False)
    turns = itertools.cycle(batches)
    return lambda: step(next(turns))


def _posenet_step():
    import torch

    from org_pyg._amp import autocast, resolve_amp
    from org_pyg.pose.models import PoseNet

    torch.manual_seed(0)
    model = PoseNet(backbone="resnet18").train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    images = torch.rand(16, 3, 64, 85)
    amp = resolve_amp("auto", "cpu")

    def one():
        with autocast("cpu", amp):
            out = model(images)
        out.float().square().mean().backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
    return one


def child(workload: str, steps: int, threads: int) -> Dict[str, float]:
    """Runs ``steps`` steps of ``workload`` in this process (after
    ``keep_freed_memory()``, which reads ``ORG_PYG_MALLOC``)."""
    from org_pyg.train.malloc import keep_freed_memory

    kept = keep_freed_memory()
    import warnings

    import torch

    warnings.filterwarnings("ignore")

    torch.set_num_threads(threads)
    one = {"org": _org_step, "posenet": _posenet_step}[workload]()
    for _ in range(3):
        one()
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        one()
        times.append(time.perf_counter() - t)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {"kept": kept, "ms": 1e3 * statistics.median(times),
            "faults": (usage.ru_minflt - faults0) / steps, "rss_mb": usage.ru_maxrss / 1024}


def _spawn(cmd: List[str], setting: str) -> Dict[str, float]:
    env = dict(os.environ, ORG_PYG_MALLOC=setting)
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if status != 0:
        raise SystemExit(f"{' '.join(cmd)} failed under ORG_PYG_MALLOC={setting}")
    return {"out": out, "wall": wall, "faults": usage.ru_minflt,
            "rss_mb": usage.ru_maxrss / 1024}


def measure(args) -> List[dict]:
    """Rows of the table: one per workload, the settings alternated round by round."""
    rows = []
    jobs = [(w, [sys.executable, __file__, "--child", w, "--steps", str(args.steps),
                 "--threads", str(args.threads)]) for w in args.workloads]
    if args.command:
        jobs.append((" ".join(args.command), list(args.command)))
    for name, cmd in jobs:
        got: Dict[str, List[dict]] = {s: [] for s in SETTINGS}
        for r in range(args.rounds):
            for setting in (SETTINGS if r % 2 == 0 else SETTINGS[::-1]):
                run = _spawn(cmd, setting)
                if name in WORKLOADS:
                    run.update(json.loads(run["out"].decode().strip().splitlines()[-1]))
                    if run["kept"] != (setting == "keep"):
                        raise SystemExit(f"ORG_PYG_MALLOC={setting} was not applied in "
                                         f"the {name} process (not glibc, or MALLOC_* set)")
                got[setting].append(run)
                print(f"[malloc] {name} {setting}: "
                      f"{run['ms'] if 'ms' in run else run['wall']:.1f}", file=sys.stderr)
        rows.append({"workload": name, "command": name not in WORKLOADS, **{
            s: {key: statistics.median(run[key] for run in got[s])
                for key in ("ms" if name in WORKLOADS else "wall", "faults", "rss_mb")}
            for s in SETTINGS}})
    return rows


def format_table(rows: List[dict], args) -> str:
    lines = [f"{args.rounds} processes per setting, alternated; a step workload's figures "
             f"are per step ({args.steps} timed steps after 3 untimed ones, "
             f"{args.threads} torch thread(s)), a command's per run.", "",
             "| workload | system | keep | speed-up | page faults, system | page faults, "
             "keep | peak memory MB, system | peak memory MB, keep |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        key, unit = ("wall", "s") if row["command"] else ("ms", "ms")
        a, b = row["system"], row["keep"]
        name = f"`{row['workload']}`" if row["command"] else row["workload"]
        lines.append(f"| {name} | {a[key]:.1f} {unit} | {b[key]:.1f} {unit} | "
                     f"{a[key] / b[key]:.2f}× | {a['faults']:.0f} | {b['faults']:.0f} | "
                     f"{a['rss_mb']:.0f} | {b['rss_mb']:.0f} |")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workloads", nargs="*", default=list(WORKLOADS), choices=WORKLOADS)
    p.add_argument("--rounds", type=int, default=3, help="processes per setting (default: 3)")
    p.add_argument("--steps", type=int, default=20, help="timed steps per process")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument("--write", type=Path, help="Markdown file to update")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: the org workload, 1 round, 2 steps")
    p.add_argument("--child", choices=WORKLOADS, help=argparse.SUPPRESS)
    p.add_argument("--command", nargs=argparse.REMAINDER, default=[],
                   help="a command to time as well (the rest of the line)")
    args = p.parse_args(argv)
    if args.quick:
        args.workloads, args.rounds, args.steps = ["org"], 1, 2
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    if args.child:
        print(json.dumps(child(args.child, args.steps, args.threads)))
        return 0
    import common  # noqa: E402  (benchmarks/common.py)
    import torch

    torch.set_num_threads(args.threads)
    table = format_table(measure(args), args)
    print(table)
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = common.header("The allocator: glibc's settings against keep_freed_memory",
                             "malloc_speed.py", argv_text)
        common.write_section(args.write, body + "\n\n" + table, NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
