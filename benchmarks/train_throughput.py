"""Training throughput of PoseNet, ORGPoseNet and ORGMapNet on the CPU, in one
process and in two ``torchrun`` processes (gloo) at the same global batch.

Every measurement is a fresh child process (or a ``torchrun`` group of them)
running :class:`org_pyg.train.Trainer` on the demo's configuration
(:func:`org_pyg.experiments.demo.demo_config`: synthetic scene, 64 px short side, ResNet-18 with
random weights, global batch 16, the paper's losses and optimiser). The time of a
step is taken between consecutive calls of the trainer's ``on_step`` hook, so it is
the engine's whole optimiser step: loading and collating the batch, forward, loss,
backward (with DDP's gradient all-reduce), the optimiser step and logging. After
``--warmup`` untimed steps, ``--steps`` steps are timed and their median is
reported as steps/s and images/s (ORGMapNet's tuples hold 3 frames, so a step of
its batch of 16 tuples processes 48 images).

Threads matter on a small machine: each run states the torch threads of each
process; the default compares one process with all cores' threads against two
processes with half each (and one process with the per-process thread count of
the two-process run, which isolates the cost of splitting the batch).

Usage::

    python benchmarks/train_throughput.py                      # print the table
    python benchmarks/train_throughput.py --quick              # seconds: tiny scene
    python benchmarks/train_throughput.py --write docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

NAME = "train_throughput"
MODELS = ("posenet", "orgposenet", "orgmapnet")


@dataclass
class Run:
    model: str
    procs: int
    threads: int  # torch threads per process
    step_s: float  # median seconds per optimiser step (rank 0)
    images_per_step: int  # over all processes
    batch: int  # global batch (frames or tuples)
    steps: int

    @property
    def steps_per_s(self) -> float:
        return 1.0 / self.step_s

    @property
    def images_per_s(self) -> float:
        return self.images_per_step / self.step_s


# --------------------------------------------------------------------------- worker
def worker(args) -> int:
    """One training process: builds the demo configuration of ``args.model``, takes
    ``warmup + steps`` optimiser steps and (rank 0) writes the step times to
    ``args.result`` as JSON."""
    import torch

    torch.set_num_threads(args.threads)
    from org_pyg.experiments.demo import demo_config
    from org_pyg.train import ddp
    from org_pyg.train.engine import Trainer, TrainingInterrupted

    cfg = demo_config(args.model, preset=args.preset, data_root=args.data_root,
                      out=Path(args.out), epochs=1000, image_size=args.image_size,
                      batch_size=args.batch_size, backbone=args.backbone,
                      backbone_weights=None, seed=0, progress=False)
    cfg.device = "cpu"
    cfg.log_every = 10 ** 9
    total = args.warmup + args.steps
    stamps: List[float] = []

    def on_step(epoch: int, step: int) -> None:
        stamps.append(time.perf_counter())
        if len(stamps) >= total:
            raise KeyboardInterrupt  # the trainer saves a checkpoint and stops

    trainer = Trainer(cfg, on_step=on_step)
    frames = cfg.tuples.steps if args.model in ("mapnet", "orgmapnet") else 1
    try:
        trainer.fit()
    except TrainingInterrupted:
        pass
    if len(stamps) < total:
        raise SystemExit(f"train_throughput: only {len(stamps)} of {total} steps ran")
    # step i (from 1) ends at stamps[i - 1]; the timed steps are warmup + 1 .. total
    times = [b - a for a, b in zip(stamps[args.warmup - 1:total - 1], stamps[args.warmup:total])]
    if trainer.dist.is_main:
        Path(args.result).write_text(json.dumps({
            "step_s": statistics.median(times), "times": times,
            "world_size": trainer.dist.world_size, "threads": torch.get_num_threads(),
            "images_per_step": cfg.batch_size * frames, "batch": cfg.batch_size}))
    ddp.cleanup_distributed()
    return 0


# --------------------------------------------------------------------------- driver
def _worker_args(args, model: str, threads: int, out: Path, result: Path) -> List[str]:
    return [str(Path(__file__).resolve()), "--worker", "--model", model,
            "--threads", str(threads), "--preset", args.preset,
            "--data-root", args.data_root, "--image-size", str(args.image_size),
            "--batch-size", str(args.batch_size), "--backbone", args.backbone,
            "--warmup", str(args.warmup), "--steps", str(args.steps),
            "--out", str(out), "--result", str(result)]


def measure(args, model: str, procs: int, threads: int, tmp: Path) -> Run:
    """Runs one configuration in fresh process(es) and reads rank 0's result."""
    tag = f"{model}-{procs}x{threads}"
    result = tmp / f"{tag}.json"
    wargs = _worker_args(args, model, threads, tmp / tag, result)
    if procs == 1:
        cmd = [sys.executable] + wargs
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
               f"--nproc_per_node={procs}"] + wargs
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    done = subprocess.run(cmd, capture_output=True, text=True, env=env,
                          timeout=args.timeout)
    if done.returncode != 0 or not result.exists():
        tail = "\n".join((done.stderr or done.stdout).strip().splitlines()[-15:])
        raise RuntimeError(f"train_throughput: {tag} failed (exit {done.returncode}):\n{tail}")
    r = json.loads(result.read_text())
    return Run(model, r["world_size"], r["threads"], r["step_s"], r["images_per_step"],
               r["batch"], len(r["times"]))


def configurations(args):
    """(processes, threads per process) pairs measured for every model."""
    cores = args.cores
    half = max(1, cores // 2)
    out = [(1, cores), (2, half)]
    if half != cores and not args.quick:
        out.insert(1, (1, half))
    return out


def run(args) -> List[Run]:
    from org_pyg.experiments.demo import demo_config
    from org_pyg.train.builders import ensure_synthetic

    with tempfile.TemporaryDirectory(prefix="train_throughput-") as tmp:
        tmp = Path(tmp)
        if args.quick and not args.data_root:
            args.data_root = str(tmp / "data")  # a fresh tiny scene (built in a second)
        cfg = demo_config("posenet", preset=args.preset, data_root=args.data_root,
                          out=tmp, epochs=1, image_size=args.image_size,
                          batch_size=args.batch_size, backbone=args.backbone,
                          backbone_weights=None, seed=0, progress=False)
        ensure_synthetic(cfg.dataset)  # build once, before the timed children
        runs = []
        for model in args.models:
            for procs, threads in configurations(args):
                runs.append(measure(args, model, procs, threads, tmp))
                r = runs[-1]
                print(f"[train_throughput] {model}, {procs} process(es) × {threads} "
                      f"thread(s): {r.images_per_s:.1f} images/s", file=sys.stderr, flush=True)
        return runs


def format_table(runs: List[Run], args) -> str:
    lines = [f"Synthetic '{args.preset}' scene, the demo's configuration: {args.backbone} "
             f"(random weights), {args.image_size} px short side, global batch "
             f"{args.batch_size} (split evenly over the processes), Adam with the "
             f"paper's parameter groups; CPU, gloo for two processes. Median of "
             f"{args.steps} engine steps after {args.warmup} warm-up steps, data loading "
             f"included (num_workers 0). ORGMapNet steps take tuples of 3 frames. "
             f"speed-up: steps/s over the same model's single process with "
             f"{args.cores} thread(s).", "",
             "| model | processes × threads | global batch | images / step | steps/s | "
             "images/s | speed-up |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for model in args.models:
        rows = [r for r in runs if r.model == model]
        base = next((r for r in rows if r.procs == 1 and r.threads == args.cores), rows[0])
        for r in rows:
            lines.append(f"| {model} | {r.procs} × {r.threads} | {r.batch} | "
                         f"{r.images_per_step} | {r.steps_per_s:.2f} | {r.images_per_s:.1f} | "
                         f"{r.steps_per_s / base.steps_per_s:.2f}× |")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    p.add_argument("--preset", default="small", help="synthetic scene (default: small)")
    p.add_argument("--data-root", default="", help="where the scene is (default: the cache)")
    p.add_argument("--image-size", type=int, default=64, help="short side in px (default: 64)")
    p.add_argument("--batch-size", type=int, default=16, help="global batch (default: 16)")
    p.add_argument("--backbone", default="resnet18")
    p.add_argument("--warmup", type=int, default=3, help="untimed steps, >= 1 (default: 3)")
    p.add_argument("--steps", type=int, default=10, help="timed steps (default: 10)")
    p.add_argument("--cores", type=int, default=os.cpu_count() or 1,
                   help="threads of the single-process run (default: all cores)")
    p.add_argument("--timeout", type=int, default=300, help="seconds per configuration")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: tiny scene built in a temporary folder, 32 px, "
                        "batch 4, 1 + 2 steps, 1 process × cores and 2 processes")
    p.add_argument("--write", type=Path, help="Markdown file to update")
    # worker-only options
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--model", help=argparse.SUPPRESS)
    p.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--result", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.warmup < 1:
        p.error("--warmup must be >= 1 (the first step starts the clock)")
    if args.quick:
        args.preset, args.image_size, args.batch_size = "tiny", 32, 4
        args.warmup, args.steps = 1, 2
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        return worker(args)
    runs = run(args)
    table = format_table(runs, args)
    print(table)
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = common.header("Training throughput", "train_throughput.py", argv_text)
        common.write_section(args.write, body + "\n\n" + table, NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
