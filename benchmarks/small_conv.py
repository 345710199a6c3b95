"""The weight gradient of a convolution with a small output: oneDNN's kernel against
one GEMM over ``unfold`` columns (:class:`org_pyg.pose.small_conv.SmallOutputConv2d`),
per convolution of ResNet-18's last stages and for the whole trunk's training step.

Shapes are those of the demo: batch 16, 64 × 85 px input, so ``layer3`` runs at
4 × 6 and ``layer4`` at 2 × 3 positions. Every row is measured at 1 thread and at
``--threads`` (default: all cores), and the two variants alternate (A, B, A, B…)
within each round, so drift on a shared machine falls on both alike. A trunk step
is forward, ``sum().backward()`` and an Adam step; the engine rows time the
demo's whole training step (``--engine``: loss, backward, optimiser step) of
PoseNet and ORGPoseNet, the two variants swapping the convolutions' class in one
trainer.

Usage::

    python benchmarks/small_conv.py                  # print the tables
    python benchmarks/small_conv.py --quick          # fewer repetitions
    python benchmarks/small_conv.py --write docs/benchmarks.md
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, List, Sequence, Tuple

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

NAME = "small_conv"
#: (name, input shape, C_out, kernel, stride) of ResNet-18's convolutions at 64 × 85 px.
CONVS = (
    ("layer3 3x3 256->256", (16, 256, 4, 6), 256, 3, 1),
    ("layer4.0 3x3 256->512 /2", (16, 256, 4, 6), 512, 3, 2),
    ("layer4.0 1x1 256->512 /2", (16, 256, 4, 6), 512, 1, 2),
    ("layer4 3x3 512->512", (16, 512, 2, 3), 512, 3, 1),
)


def _interleaved(fns: Sequence[Callable[[], object]], rounds: int, reps: int) -> List[float]:
    """Median ms of each ``fn`` over ``rounds`` rounds of ``reps`` calls, the
    functions taking turns within every round."""
    times: List[List[float]] = [[] for _ in fns]
    for fn in fns:
        fn()  # warm-up
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            times[i].append(common.median_ms(fn, reps, warmup=0))
    return [statistics.median(t) for t in times]


def conv_rows(threads: int, rounds: int, reps: int) -> List[Tuple[str, float, float, float]]:
    """``(conv, output positions, oneDNN ms, GEMM ms)`` of each weight gradient."""
    from org_pyg.pose.small_conv import gemm_weight_grad

    torch.set_num_threads(threads)
    rows = []
    for name, shape, c_out, k, stride in CONVS:
        x = torch.randn(shape)
        w = torch.randn(c_out, shape[1], k, k)
        pad = k // 2
        grad = torch.randn_like(F.conv2d(x, w, None, stride, pad))

        def stock():
            torch.ops.aten.convolution_backward(grad, x, w, None, [stride] * 2,
                                                [pad] * 2, [1, 1], False, [0, 0], 1,
                                                [False, True, False])

        def gemm():
            gemm_weight_grad(x, grad, w.shape, (stride, stride), (pad, pad), (1, 1))

        a, b = _interleaved((stock, gemm), rounds, reps)
        rows.append((name, grad.size(2) * grad.size(3), a, b))
    return rows


def trunk_step(threads: int, rounds: int, reps: int) -> Tuple[float, float]:
    """Median ms of a ResNet-18 trunk's training step, stock and with small-output convs."""
    from org_pyg.pose.models import ResNetTrunk
    from org_pyg.pose.small_conv import use_small_output_convs

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    fast = ResNetTrunk("resnet18")
    stock = copy.deepcopy(fast)
    use_small_output_convs(stock, enabled=False)
    x = torch.rand(16, 3, 64, 85)
    steps = []
    for net in (stock, fast):
        opt = torch.optim.Adam(net.parameters())

        def step(net=net, opt=opt):
            opt.zero_grad(set_to_none=True)
            net(x).sum().backward()
            opt.step()
        steps.append(step)
    a, b = _interleaved(steps, rounds, reps)
    return a, b


def engine_step(model: str, threads: int, rounds: int, steps: int, preset: str,
                data_root: str) -> Tuple[float, float]:
    """Median ms of the demo's training step of ``model`` (the engine's loss,
    backward and optimiser step on the synthetic scene's batches; the oracle's
    graphs), with stock convolutions and with small-output ones. One trainer: the
    two variants swap the trunk's convolution class between rounds."""
    import tempfile

    from org_pyg.experiments.demo import demo_config
    from org_pyg.pose.small_conv import use_small_output_convs
    from org_pyg.train.engine import Trainer

    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = demo_config(model, preset=preset, data_root=data_root, out=Path(tmp),
                          epochs=2, image_size=64, batch_size=16, backbone="resnet18",
                          backbone_weights=None, seed=0, progress=False)
        trainer = Trainer(cfg)
        trainer.train_model.train()
        batches = list(trainer._epoch_batches(0, 0))[:steps]

        def run(small):
            use_small_output_convs(trainer.model, enabled=small)

            def go():
                for batch in batches:
                    loss, _ = trainer._loss(batch)
                    trainer.optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    trainer.optimizer.step()
            return go

        a, b = _interleaved((run(False), run(True)), rounds, 1)
    return a / len(batches), b / len(batches)


def report(threads: Sequence[int], rounds: int, reps: int,
           engine: Sequence[str] = (), preset: str = "small", data_root: str = "") -> str:
    lines = ["| threads | convolution | output positions | oneDNN weight grad (ms) | "
             "GEMM (ms) | speed-up |", "|---:|---|---:|---:|---:|---:|"]
    steps = []
    for t in threads:
        for name, pos, a, b in conv_rows(t, rounds, reps):
            lines.append(f"| {t} | {name} | {pos} | {a:.2f} | {b:.2f} | {a / b:.2f}× |")
        steps.append((t, *trunk_step(t, rounds, max(1, reps // 3))))
    lines += ["", "| threads | ResNet-18 trunk step, stock (ms) | with `SmallOutputConv2d` (ms) "
                  "| speed-up |", "|---:|---:|---:|---:|"]
    lines += [f"| {t} | {a:.1f} | {b:.1f} | {a / b:.2f}× |" for t, a, b in steps]
    if engine:
        lines += ["", f"| threads | the demo's training step ({preset} scene, batch 16) | "
                      "stock (ms) | with `SmallOutputConv2d` (ms) | speed-up |",
                  "|---:|---|---:|---:|---:|"]
        for t in threads:
            for model in engine:
                a, b = engine_step(model, t, rounds, max(2, reps), preset, data_root)
                lines.append(f"| {t} | {model} | {a:.1f} | {b:.1f} | {a / b:.2f}× |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=None,
                   help="the second thread count (default: torch's, all cores)")
    p.add_argument("--rounds", type=int, default=7, help="interleaved rounds")
    p.add_argument("--reps", type=int, default=9, help="calls per round")
    p.add_argument("--engine", default="posenet,orgposenet",
                   help="demo models whose whole training step is timed too, on the "
                        "synthetic scene (built into the cache on first use); '' for none")
    p.add_argument("--preset", default="small", help="the engine rows' synthetic scene")
    p.add_argument("--data-root", default="", help="the engine rows' scene folder "
                                                   "(default: the cache)")
    p.add_argument("--quick", action="store_true", help="2 rounds of 3 calls")
    p.add_argument("--write", default=None, metavar="FILE",
                   help="write the section into this Markdown file")
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.reps = 2, 3
    most = args.threads or torch.get_num_threads()
    threads = sorted({1, most})
    t0 = time.perf_counter()
    engine = [m.strip() for m in args.engine.split(",") if m.strip()]
    body = report(threads, args.rounds, args.reps, engine, args.preset, args.data_root)
    argv_text = " ".join(sys.argv[1:] if argv is None else argv)
    torch.set_num_threads(most)
    text = (common.header("Weight gradients of small convolutions", "small_conv.py", argv_text)
            + f"\n\n{body}\n\n({time.perf_counter() - t0:.0f} s)")
    print(text)
    if args.write:
        common.write_section(Path(args.write), text, NAME)
    return 0


if __name__ == "__main__":
    sys.exit(main())
