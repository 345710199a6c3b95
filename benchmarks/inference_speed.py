"""Inference speed of ORGPoseNet end to end, beside PoseNet, and of the FCOS detector.

At the paper's setting (ResNet-34, 256×341 input, ORG widths 64-64-128-256, k = 5,
1024-d features; detection graphs of 10–20 objects per frame) this measures, per
batch size (1 and 32):

* PoseNet and ORGPoseNet forward in eval mode under ``torch.no_grad`` (what
  :func:`org_pyg.eval.prediction.predict` runs), frames per second;
* ORGPoseNet's image branch and graph (ORG) branch alone, and the graph branch's
  share of the whole model's time;
* the variants ``torch.inference_mode``, channels-last memory format and
  ``torch.compile`` of the image branch (compiled in a child process with the
  inductor caches off; its compile time is reported on its own, and the variant is
  dropped with a note when compiling takes longer than ``--compile-limit``
  seconds, 120 by default);
* the FCOS detector (:class:`org_pyg.detect.FCOSDetector` over torchvision's
  ``fcos_resnet50_fpn`` with random weights, resizing to the same 256×341) per
  frame at batch 1, the cost a real pipeline adds before the pose network.

``--device cuda`` (or ``auto`` on a machine with a GPU) runs the same measurements
on the GPU, synchronising before every clock read, and the table sets the frames
per second beside the paper's 51.6 FPS (GTX 2080Ti).

Usage::

    python benchmarks/inference_speed.py                      # print the tables
    python benchmarks/inference_speed.py --quick              # seconds: small sizes
    python benchmarks/inference_speed.py --write docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import torch
from torch_geometric.data import Batch, Data

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

from org_pyg.pose.models import ORGPoseNet, PoseNet  # noqa: E402

NAME = "inference_speed"
PAPER_FPS = 51.6  # ORGPoseNet, GTX 2080Ti (Qiao et al.)


@dataclass
class Row:
    batch: int
    model: str
    ms: float  # per batch
    note: str = ""
    compile_s: Optional[float] = None

    @property
    def fps(self) -> float:
        return 1e3 * self.batch / self.ms


@dataclass
class Result:
    device: str
    threads: int
    rows: List[Row] = field(default_factory=list)
    share: Dict[int, float] = field(default_factory=dict)  # batch -> ORG share of time
    detector_ms: Optional[float] = None
    detector_boxes: Optional[float] = None
    notes: List[str] = field(default_factory=list)


def resolve_device(spec: str) -> torch.device:
    """``auto``: CUDA when available, else the CPU."""
    if spec == "auto":
        spec = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(spec)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("inference_speed: --device cuda requested but CUDA is not available")
    return device


def synchronizer(device: torch.device) -> Callable[[], None]:
    """A function waiting for the device's queued work (a no-op on the CPU)."""
    if device.type == "cuda":
        return lambda: torch.cuda.synchronize(device)
    return lambda: None


def detection_graphs(batch: int, min_objects: int = 10, max_objects: int = 20,
                     num_classes: int = 20, seed: int = 0) -> Batch:
    """``batch`` detection graphs of ``min_objects``–``max_objects`` nodes each, node
    features ``[cx, cy, w, h, class]`` (normalised boxes, scalar class id)."""
    g = torch.Generator().manual_seed(seed)
    graphs = []
    for _ in range(batch):
        n = int(torch.randint(min_objects, max_objects + 1, (1,), generator=g))
        centre = torch.rand(n, 2, generator=g)
        size = 0.05 + 0.3 * torch.rand(n, 2, generator=g)
        cls = torch.randint(0, num_classes, (n, 1), generator=g).float()
        graphs.append(Data(x=torch.cat([centre, size, cls], 1), num_nodes=n))
    return Batch.from_data_list(graphs)


def build(backbone: str, device: torch.device, seed: int = 0):
    """PoseNet and ORGPoseNet with the paper's widths, random weights, eval mode."""
    torch.manual_seed(seed)
    posenet = PoseNet(backbone=backbone).to(device).eval()
    torch.manual_seed(seed)
    org = ORGPoseNet(backbone=backbone).to(device).eval()
    return posenet, org


def inputs(batch: int, size, device: torch.device, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(batch, 3, size[0], size[1], generator=g).to(device)
    return images, detection_graphs(batch, seed=seed).to(device)


def _timer(device: torch.device, reps: int, warmup: int):
    sync = synchronizer(device)
    return lambda fn: common.median_ms(fn, reps, warmup, sync)


def measure_batch(batch: int, args, device: torch.device) -> Tuple[List[Row], float]:
    """Rows of one batch size, and the ORG branch's share of ORGPoseNet's time."""
    reps = args.reps if batch == 1 else args.reps_large
    time_ms = _timer(device, reps, 1 if batch > 1 else 2)
    posenet, org = build(args.backbone, device)
    images, graphs = inputs(batch, args.size, device)
    rows = []

    with torch.no_grad():
        rows.append(Row(batch, "PoseNet", time_ms(lambda: posenet(images)), "no_grad"))
        whole = time_ms(lambda: org(images, graphs))
        rows.append(Row(batch, "ORGPoseNet", whole, "no_grad (library default)"))
        rows.append(Row(batch, "  image branch only", time_ms(lambda: org.image_branch(images)),
                        "no_grad"))
        graph_ms = time_ms(lambda: org.graph_branch(graphs))
        rows.append(Row(batch, "  graph (ORG) branch only", graph_ms,
                        f"no_grad; {graphs.num_nodes} objects in {batch} graph(s)"))
    with torch.inference_mode():
        rows.append(Row(batch, "ORGPoseNet", time_ms(lambda: org(images, graphs)),
                        "inference_mode"))
    del posenet
    cl_org = org.to(memory_format=torch.channels_last)
    cl_images = images.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        rows.append(Row(batch, "ORGPoseNet", time_ms(lambda: cl_org(cl_images, graphs)),
                        "channels-last, no_grad"))
    return rows, graph_ms / whole


def compile_worker(batch: int, args, device: torch.device) -> dict:
    """In a child process: compiles ORGPoseNet's image branch for ``batch`` and times it."""
    _, org = build(args.backbone, device)
    images, graphs = inputs(batch, args.size, device)
    org.image_branch = torch.compile(org.image_branch)
    sync = synchronizer(device)
    with torch.no_grad():
        t0 = time.perf_counter()
        org(images, graphs)
        sync()
        compile_s = time.perf_counter() - t0
        reps = args.reps if batch == 1 else args.reps_large
        ms = _timer(device, reps, 1)(lambda: org(images, graphs))
    return {"compile_s": compile_s, "ms": ms}


def measure_compiled(batch: int, args, device: torch.device) -> Tuple[Optional[Row], Optional[str]]:
    """Runs :func:`compile_worker` in a child process with a time limit."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--compile-worker", str(batch),
           "--device", str(device), "--backbone", args.backbone,
           "--size", str(args.size[0]), str(args.size[1]),
           "--reps", str(args.reps), "--reps-large", str(args.reps_large),
           "--threads", str(torch.get_num_threads())]
    limit = args.compile_limit
    wall = limit + 60  # the compile, plus start-up and the timed runs
    try:
        # caches off: the compile time reported is that of a first run on a machine
        env = dict(os.environ, TORCHINDUCTOR_FORCE_DISABLE_CACHES="1")
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=wall, env=env)
    except subprocess.TimeoutExpired:
        return None, (f"torch.compile at batch {batch}: skipped, compiling and timing did not "
                      f"finish in {wall} s (compile limit {limit} s)")
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return None, f"torch.compile at batch {batch} failed: {tail}"
    res = json.loads(lines[-1][len("RESULT "):])
    if res["compile_s"] > limit:
        return None, (f"torch.compile at batch {batch}: compiling took {res['compile_s']:.0f} s "
                      f"(> {limit} s); not reported")
    return Row(batch, "ORGPoseNet", res["ms"], "torch.compile(image branch), no_grad",
               res["compile_s"]), None


def measure_detector(args, device: torch.device) -> Tuple[float, float]:
    """Milliseconds per frame of the FCOS detector at batch 1, and boxes kept per frame."""
    from torchvision.models.detection import fcos_resnet50_fpn

    from org_pyg.detect import FCOSDetector

    torch.manual_seed(0)
    h, w = args.size
    net = fcos_resnet50_fpn(weights=None, weights_backbone=None, num_classes=91,
                            min_size=min(h, w), max_size=max(h, w))
    det = FCOSDetector(model=net, batch_size=1, device=device)
    image = torch.rand(3, h, w, generator=torch.Generator().manual_seed(0)).to(device)
    counts = []

    def run():
        counts.append(len(det([image])[0].class_ids))

    ms = _timer(device, args.reps_detector, 1)(run)
    return ms, sum(counts) / len(counts)


def run(args) -> Result:
    device = resolve_device(args.device)
    res = Result(str(device), torch.get_num_threads())
    for batch in args.batches:
        rows, share = measure_batch(batch, args, device)
        res.rows += rows
        res.share[batch] = share
        if args.compile:
            row, note = measure_compiled(batch, args, device)
            if row is not None:
                res.rows.append(row)
            if note:
                res.notes.append(note)
    if not args.compile:
        res.notes.append("torch.compile not measured (--no-compile or --quick)")
    res.notes.append("library default: `org_pyg.eval.prediction.predict` runs the model in "
                     "eval mode under `torch.no_grad`, contiguous (NCHW) images, no "
                     "`torch.compile`")
    if not args.no_detector:
        res.detector_ms, res.detector_boxes = measure_detector(args, device)
    if device.type != "cuda":
        res.notes.append("CUDA not run: no GPU on this machine (the same script runs there "
                         "with --device cuda, synchronising before each clock read)")
    return res


def format_tables(res: Result, args) -> str:
    h, w = args.size
    lines = [f"{args.backbone}, {h}×{w} input, ORG widths (64, 64, 128, 256), k = 5, "
             f"1024-d x_c and x_g; 10–20 objects per frame; random weights, eval mode; "
             f"device {res.device}, {res.threads} torch thread(s). Median milliseconds per "
             f"batch; ratio = time of the library default (ORGPoseNet, no_grad) / time "
             f"of the row at the same batch.", "",
             "| batch | model | variant | ms / batch | ms / frame | frames/s | ratio | "
             "compile s |",
             "|---:|---|---|---:|---:|---:|---:|---:|"]
    for batch in args.batches:
        rows = [r for r in res.rows if r.batch == batch]
        base = next(r.ms for r in rows if "library default" in r.note)
        for r in rows:
            ratio = "" if r.model.startswith("  ") else f"{base / r.ms:.2f}×"
            cs = "" if r.compile_s is None else f"{r.compile_s:.0f}"
            lines.append(f"| {r.batch} | {r.model} | {r.note} | {r.ms:.1f} | "
                         f"{r.ms / r.batch:.2f} | {r.fps:.1f} | {ratio} | {cs} |")
    lines += ["", "Share of ORGPoseNet's time spent in the graph (ORG) branch (graph branch "
              "alone / whole model, no_grad): " + ", ".join(
                  f"{100 * s:.1f} % at batch {b}" for b, s in res.share.items()) + "."]
    if res.device.startswith("cuda"):
        best = {b: max(r.fps for r in res.rows if r.batch == b and r.model == "ORGPoseNet")
                for b in args.batches}
        lines += ["", "ORGPoseNet frames per second on this GPU: " + ", ".join(
            f"{f:.1f} at batch {b}" for b, f in best.items())
            + f" (paper: {PAPER_FPS} FPS on a GTX 2080Ti)."]
    if res.detector_ms is not None:
        lines += ["", f"FCOS detector (fcos_resnet50_fpn, random weights, resized to "
                  f"{min(h, w)}–{max(h, w)} px, batch 1; its post-processing and the "
                  f"conversion to detections are included, but random weights leave "
                  f"(almost) no box above torchvision's 0.2 score threshold, so the NMS "
                  f"of a trained detector's boxes is not):", "",
                  "| detector | input | ms / frame | frames/s | boxes / frame |",
                  "|---|---|---:|---:|---:|",
                  f"| FCOS ResNet-50-FPN | {h}×{w} | {res.detector_ms:.1f} | "
                  f"{1e3 / res.detector_ms:.1f} | {res.detector_boxes:.0f} |"]
    if res.notes:
        lines += [""] + [f"- {n}" for n in res.notes]
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="auto", help="auto, cpu or cuda (default: auto)")
    p.add_argument("--backbone", default="resnet34", help="image backbone (default: resnet34)")
    p.add_argument("--size", type=int, nargs=2, default=[256, 341], metavar=("H", "W"),
                   help="input height and width (default: 256 341)")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 32],
                   help="batch sizes (default: 1 32)")
    p.add_argument("--reps", type=int, default=10, help="timed repetitions at batch 1")
    p.add_argument("--reps-large", type=int, default=3,
                   help="timed repetitions at larger batches (default: 3)")
    p.add_argument("--reps-detector", type=int, default=5, help="timed detector frames")
    p.add_argument("--no-compile", dest="compile", action="store_false",
                   help="skip the torch.compile variant")
    p.add_argument("--compile-limit", type=int, default=120,
                   help="seconds a compile may take before the variant is dropped")
    p.add_argument("--no-detector", action="store_true", help="skip the FCOS timing")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: resnet18, 64×85, batches 1 and 2, one repetition, "
                        "no compile")
    p.add_argument("--write", type=Path, help="Markdown file to update")
    p.add_argument("--compile-worker", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.backbone, args.size, args.batches = "resnet18", [64, 85], [1, 2]
        args.reps = args.reps_large = args.reps_detector = 1
        args.compile = False
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.compile_worker is not None:
        out = compile_worker(args.compile_worker, args, resolve_device(args.device))
        print("RESULT " + json.dumps(out), flush=True)
        return 0
    res = run(args)
    table = format_tables(res, args)
    print(table)
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = common.header("Inference speed", "inference_speed.py", argv_text)
        common.write_section(args.write, body + "\n\n" + table, NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
