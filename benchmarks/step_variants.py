"""Interleaved A/B of one training step against a variant of it, for the levers
tried on the demo's run times (docs/benchmarks.md, *Fresh demos on the AVX2-only
EPYC*): the step of

- ``posenet``: the demo's PoseNet (ResNet-18, batch 16 at 64 × 85 px, Adam);
  variants ``channels_last`` (weights and inputs) and ``channels_last_weights``;
- ``detector``: the demo's FCOS detector on real training batches of a scene
  build (``--scene``, batch 8, AdamW); variants ``channels_last``,
  ``gemm_layer4`` (the GEMM weight gradient of :mod:`org_pyg.pose.small_conv`
  up to ``--max-positions`` output positions an image, which takes in the
  backbone's bias-free ``layer4``: 4 × 5 there) and ``p2_p4`` (the pyramid
  levels P2–P4 instead of the default P3–P5: another network, from its own
  random weights);
- ``org``: the ORG module's compiled training step of
  ``benchmarks/compile_speed.py`` (float32, its batches); variant ``inductor``,
  the compile with the inductor options of ``--option KEY=VALUE`` against the
  plain compile, eager as the reference; in float32, or under bf16 autocast
  with ``--bf16``; variant ``gemm``, the float32 step eager and compiled with
  the layers' products on torch's GEMM (``aten``: MKL on x86) and on oneDNN
  (:mod:`org_pyg.nn.linear`), eager on ``aten`` as the reference; variant
  ``gather_max``, the compiled step with the relation layers' neighbour max as the
  maximising slot (argmax) and a gather of one neighbour per node and channel, the
  form the traced path had before its amax, against the compiled step as it is
  (float32, or ``--bf16``).

Every variant starts from a copy of the reference's weights, and the steps take
turns, the order reversed every round (A, B, B, A, …), so drift on a shared
machine falls on all alike. Prints the median ms of each and its speed-up over
the first (the stock step). The process keeps freed memory for reuse, as
``org-pyg``'s do (:func:`org_pyg.train.keep_freed_memory`; ``ORG_PYG_MALLOC=system``
measures with glibc's own settings).

Usage::

    python benchmarks/step_variants.py posenet channels_last --threads 2
    python benchmarks/step_variants.py detector gemm_layer4 --scene <build> --threads 1
    python benchmarks/step_variants.py detector p2_p4 --scene <build> --threads 1
    python benchmarks/step_variants.py org inductor --option cpp_wrapper=True
    python benchmarks/step_variants.py org gemm
    python benchmarks/step_variants.py org gather_max --rounds 16 [--bf16]
"""
from __future__ import annotations

import argparse
import copy
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (benchmarks/common.py)

VARIANTS = {"posenet": ("channels_last", "channels_last_weights"),
            "detector": ("channels_last", "gemm_layer4", "p2_p4"),
            "org": ("inductor", "gemm", "gather_max")}
Step = Callable[[object], None]


def interleave(steps: Dict[str, Step], batches: Sequence, rounds: int) -> Dict[str, float]:
    """Median ms of each step over ``rounds`` passes over ``batches`` after one
    untimed pass, the steps taking turns on every batch in an order reversed
    every round."""
    for step in steps.values():
        for b in batches:
            step(b)
    times: Dict[str, List[float]] = {k: [] for k in steps}
    order = list(steps)
    for r in range(rounds):
        for b in batches:
            for k in (order if r % 2 == 0 else order[::-1]):
                t0 = time.perf_counter()
                steps[k](b)
                times[k].append(time.perf_counter() - t0)
    return {k: 1e3 * statistics.median(v) for k, v in times.items()}


def _optimised(model: torch.nn.Module, loss_of: Callable, opt_cls, lr: float,
               prepare: Callable = lambda b: b) -> Step:
    model.train()
    opt = opt_cls(model.parameters(), lr=lr)

    def step(batch):
        loss = loss_of(model, prepare(batch))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    step.model = model  # the model it trains, for a check of the variants
    return step


def _channels_last(batch):
    return batch.contiguous(memory_format=torch.channels_last)


def posenet_steps(variant: str, seed: int = 0, image_size=(64, 85), batch_size: int = 16,
                  n_batches: int = 4):
    """``(steps, batches)`` of PoseNet's step, stock and ``variant``."""
    from org_pyg.pose.models import PoseNet

    torch.manual_seed(seed)
    stock = PoseNet(backbone="resnet18")
    other = copy.deepcopy(stock).to(memory_format=torch.channels_last)

    def loss(m, x):
        return m(x).square().mean()
    batches = [torch.rand(batch_size, 3, *image_size) for _ in range(n_batches)]
    prepare = _channels_last if variant == "channels_last" else (lambda b: b)
    return ({"stock": _optimised(stock, loss, torch.optim.Adam, 1e-4),
             variant: _optimised(other, loss, torch.optim.Adam, 1e-4, prepare)}, batches)


def detector_steps(variant: str, scene: Path, out: Path, max_positions: int = 20,
                   frames: int = 64, overrides: Sequence[str] = ()):
    """``(steps, batches)`` of the demo's detector step on the first ``frames``
    training frames of the build at ``scene`` (its trainer's folder: ``out``)."""
    from org_pyg.detect.model import build_detector
    from org_pyg.detect.train import collate, detection_loss
    from org_pyg.experiments.demo_detector import detector_config
    from org_pyg.pose import small_conv
    from org_pyg.train.detector import DetectorTrainer

    cfg = detector_config(scene, overrides, progress=False)
    cfg.output = str(out)
    trainer = DetectorTrainer(cfg, overwrite=True)
    batch_size = cfg.batch_size
    items = [trainer.train_set[i] for i in range(min(frames, len(trainer.train_set)))]
    batches = [collate(items[i:i + batch_size]) for i in range(0, len(items), batch_size)]
    stock = trainer.model
    if variant == "channels_last":
        other = copy.deepcopy(stock).to(memory_format=torch.channels_last)
    elif variant == "p2_p4":
        other = build_detector({**trainer.architecture, "min_level": 2, "max_level": 4},
                               cfg.model.backbone_weights).to(trainer.device)
    else:
        small_conv.MAX_OUTPUT_POSITIONS = max_positions  # read at every call
        other = small_conv.use_small_output_convs(copy.deepcopy(stock))

    def loss(m, b):
        return detection_loss(m, b[0], b[1])[0]
    return ({"stock": _optimised(stock, loss, torch.optim.AdamW, 1e-4),
             variant: _optimised(other, loss, torch.optim.AdamW, 1e-4)}, batches)


def _org_module(quick: bool):
    """``(compile_speed, module, batches)``: compile_speed.py's ORG module and batches
    (its ``--quick`` ones with ``quick``), dynamo's caches emptied."""
    import compile_speed as cs  # noqa: E402  (benchmarks/compile_speed.py)

    args = cs.parse_args(["--quick"] if quick else [])
    batches = cs.make_batches(args)
    base = cs.build(args)
    torch._dynamo.reset()
    return cs, base, batches


def org_steps(options: Dict[str, object], quick: bool = False, bf16: bool = False):
    """``(steps, batches)`` of the ORG module's step (compile_speed.py's model and
    batches, its ``--quick`` ones with ``quick``; in float32, or under bf16
    autocast with ``bf16``): eager, compiled, compiled with the inductor
    ``options``."""
    cs, base, batches = _org_module(quick)
    eager, plain, tuned = (copy.deepcopy(base) for _ in range(3))
    return ({"eager": cs.runner(eager, eager, "train step", bf16),
             "compiled": cs.runner(plain, torch.compile(plain, dynamic=True, fullgraph=True),
                                   "train step", bf16),
             "compiled, " + ", ".join(f"{k}={v}" for k, v in options.items()):
                 cs.runner(tuned, torch.compile(tuned, dynamic=True, fullgraph=True,
                                                options=options), "train step", bf16)},
            batches)


def org_gemm_steps(quick: bool = False):
    """``(steps, batches)`` of the ORG module's float32 step, eager and compiled, on
    each library of :func:`org_pyg.nn.linear.gemm_backend` (set around every call)."""
    from org_pyg.nn.linear import set_gemm_backend

    def on(library, step):
        def run(batch):
            previous = set_gemm_backend(library)
            try:
                step(batch)
            finally:
                set_gemm_backend(previous)
        run.model = step.model
        return run

    cs, base, batches = _org_module(quick)
    steps = {}
    for compiled in (False, True):
        for library in ("aten", "onednn"):
            model = copy.deepcopy(base)
            fn = torch.compile(model, dynamic=True, fullgraph=True) if compiled else model
            step = cs.runner(model, fn, "train step", False)
            step.model = model
            steps[f"{'compiled' if compiled else 'eager'}, {library}"] = on(library, step)
    return steps, batches


def _gather_max(neighbor, table, sign):
    """The relation layers' neighbour max as one maximising neighbour per node and
    channel (the gradient to it alone): the traced form before the amax of
    :meth:`org_pyg.nn.ObjectRelationConv._neighbor_max`."""
    with torch.no_grad():
        slot = (neighbor * sign)[table.index].argmax(dim=1)  # [N, C]
    return neighbor.gather(0, table.index.gather(1, slot))


def org_gather_max_steps(quick: bool = False, bf16: bool = False):
    """``(steps, batches)``: the ORG module's step eager, compiled, and compiled with
    :func:`_gather_max` as every relation layer's neighbour max."""
    from org_pyg.nn import ObjectRelationConv

    cs, base, batches = _org_module(quick)
    eager, plain, gather = (copy.deepcopy(base) for _ in range(3))
    for conv in gather.modules():
        if isinstance(conv, ObjectRelationConv):
            conv._neighbor_max = _gather_max
    return ({"eager": cs.runner(eager, eager, "train step", bf16),
             "compiled": cs.runner(plain, torch.compile(plain, dynamic=True, fullgraph=True),
                                   "train step", bf16),
             "compiled, max by argmax + gather": cs.runner(
                 gather, torch.compile(gather, dynamic=True, fullgraph=True), "train step",
                 bf16)}, batches)


def _option(text: str):
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--option {text!r}: expected KEY=VALUE")
    parsed: object = value
    if value in ("True", "False", "true", "false"):
        parsed = value.lower() == "true"
    elif value.lstrip("-").isdigit():
        parsed = int(value)
    return key, parsed


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", choices=sorted(VARIANTS))
    p.add_argument("variant", help="; ".join(f"{m}: {', '.join(v)}" for m, v in VARIANTS.items()))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rounds", type=int, default=6, help="passes over the batches (default 6)")
    p.add_argument("--scene", type=Path, help="detector: the scene build (a folder with "
                   "synthetic/train.coco.json)")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="detector: the trainer's scratch folder (default: a temporary one)")
    p.add_argument("--max-positions", type=int, default=20,
                   help="gemm_layer4: output positions an image up to which the weight "
                        "gradient is one GEMM (default 20; the library's is 12)")
    p.add_argument("--frames", type=int, default=64, help="detector: training frames used")
    p.add_argument("--detector-set", action="append", default=[], metavar="KEY=VALUE",
                   help="detector: override a train-detector setting (repeatable)")
    p.add_argument("--option", action="append", type=_option, default=[], metavar="KEY=VALUE",
                   help="org inductor: an inductor option (repeatable)")
    p.add_argument("--bf16", action="store_true", help="org: the step under bf16 autocast")
    p.add_argument("--quick", action="store_true",
                   help="smoke-test size: one round; PoseNet batch 4 at 32 x 43 px, 8 "
                        "detector frames, compile_speed.py's --quick ORG module")
    args = p.parse_args(argv)
    if args.quick:
        args.rounds, args.frames = 1, 8
    if args.variant not in VARIANTS[args.model]:
        p.error(f"{args.model}: unknown variant {args.variant!r}; choose from "
                f"{', '.join(VARIANTS[args.model])}")
    if args.model == "detector" and not (args.scene and (args.scene / "synthetic").is_dir()):
        p.error("detector: --scene must be a scene build (the folder holding synthetic/)")
    if args.model == "org" and args.variant == "inductor" and not args.option:
        p.error("org inductor: give at least one --option KEY=VALUE")
    if args.model == "org" and args.variant == "gemm" and args.bf16:
        p.error("org gemm: float32 only (under bf16 autocast the products are oneDNN's)")
    from org_pyg.train.malloc import keep_freed_memory

    kept = keep_freed_memory()  # as in org-pyg's processes; ORG_PYG_MALLOC=system: glibc's own
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        if args.model == "posenet":
            steps, batches = posenet_steps(args.variant, **(
                dict(image_size=(32, 43), batch_size=4, n_batches=2) if args.quick else {}))
        elif args.model == "detector":
            steps, batches = detector_steps(args.variant, args.scene, args.run_dir or Path(tmp),
                                            args.max_positions, args.frames, args.detector_set)
        elif args.variant == "gemm":
            steps, batches = org_gemm_steps(args.quick)
        elif args.variant == "gather_max":
            steps, batches = org_gather_max_steps(args.quick, args.bf16)
        else:
            steps, batches = org_steps(dict(args.option), args.quick, args.bf16)
        ms = interleave(steps, batches, args.rounds)
    ref = next(iter(ms))
    precision = " under bf16 autocast" if args.model == "org" and args.bf16 else ""
    print(f"{args.model} training step{precision}, {len(batches)} batches x {args.rounds} rounds; "
          f"{common.machine()}; freed memory {'kept' if kept else 'as glibc does'}")
    for name, value in ms.items():
        print(f"  {name:<40} {value:9.1f} ms  {ms[ref] / value:5.3f}x {ref}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
