r"""``org-pyg demo`` (``make demo``): does an object relation graph make camera
relocalization more robust to appearance change, in a few minutes on a CPU?

1. builds the ``small`` synthetic scene into the cache, or reuses it: 6 training
   walks of 3 routes, and two test splits of 2 walks each, ``in_distribution``
   (held-out walks under the training appearance) and ``shifted`` (other
   lighting, fog, blur, noise and more moving people / cars);
   then, with ``--detections detector`` (the default), trains an FCOS detector on
   its training frames' static-object boxes, or reuses the one cached beside the
   build, and writes its detections of every frame into a tree of their own, the
   graph models' input (:mod:`.demo_detector`); ``--detections oracle`` reads the
   renderer's boxes with simulated noise beside the images instead;
2. trains PoseNet, ORGPoseNet and ORGOnly with one recipe (:data:`RECIPE`, the
   same augmentation, epochs, image size and schedule for every model; the graph
   models add the graph), in parallel processes (:func:`_schedule`): a detector to
   train trains beside PoseNet, which reads no graph, and the graph models wait
   for it;
3. evaluates each model on both test splits, beside the constant pose (the mean
   of the training poses), and checks the demo's targets (:func:`target_lines`;
   what each measures and what a miss means: :data:`TARGET_NOTES`);
4. writes ``table.md`` / ``table.json`` (the targets with their explanations and
   how many were met), error CDFs with the constant baseline per split, each
   model's training curves (``curves.png``), a trajectory plot per model and split
   (one colour scale per split, shared by the models) and one frame's object graph
   (the paper's Fig. 5) to ``runs/demo/``.

Everything is deterministic for ``--seed`` on the CPU with ``--threads 1``. By
default a model that is left training alone (PoseNet once ORGOnly is done, then
ORGPoseNet, which waits for both) takes all cores from its next step, and
multi-threaded CPU kernels need not sum in the same order twice, so the errors can
move by a few per cent from run to run.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from .._io import atomic_write, atomic_write_json
from ..train.workers import run_in_worker, worker_initializer

HELP = ("build the small synthetic scene, train PoseNet / ORGPoseNet / ORGOnly briefly on "
        "the CPU, evaluate them on the in-distribution and appearance-shifted test splits "
        "and print a table")

#: Models compared, in table order.
MODELS = ("posenet", "orgposenet", "orgonly")
#: The test splits, in table order.
SPLITS = ("in_distribution", "shifted")
#: Name of the constant-pose baseline row.
CONSTANT = "constant"
CONSTANT_LABEL = "constant pose (mean of the training poses)"
#: Default epochs per model (ORGOnly has no image branch and trains ~20× faster).
EPOCHS = {"posenet": 30, "orgposenet": 30, "orgonly": 60}
#: Detections of moving objects are dropped, as the paper keeps static classes only.
DYNAMIC = ("person", "car")
#: Seconds between two progress lines of a model trained in a worker process.
PROGRESS_EVERY = 20.0

#: The recipe every model of the demo trains with (``--set`` overrides), and why it
#: differs from the paper (printed with the table).
RECIPE = {
    "loss.gamma=-1": "rotation weight initialised at gamma = -1 (paper: -3, set for "
                     "translations in metres; here they are normalised to unit spread)",
    "augment.color_jitter=0.5": "photometric augmentation: colour jitter 0.5, blur up to "
                                "sigma 1.5 px, sensor noise up to 0.03 (paper: none)",
    "augment.blur=1.5": None,
    "augment.noise=0.03": None,
    "optim.decay_groups=[backbone, head, loss]": "every learning rate / 10 at half the "
                                                 "epochs (paper: the head's at epoch 300 "
                                                 "of 600)",
    "amp=auto": "bf16 autocast where the CPU computes bf16 natively (AMX / AVX-512 "
                "BF16), float32 elsewhere (paper: float32 on a GPU)",
}
#: The graph branch of ORGPoseNet and ORGOnly: one-hot classes and box
#: augmentation, the changes the ORGOnly study found to matter.
GRAPH_RECIPE = {
    "model.org.class_encoding=onehot": "classes one-hot (paper: the class id as a number)",
    "model.org.num_classes=auto": None,
    "augment.box_jitter=0.02": "training boxes jittered by 0.02 and 20 % of the detections "
                               "dropped at random (paper: none)",
    "augment.keep_ratio=0.8": None,
}
#: ORGPoseNet only: how the two branches are fused and trained.
FUSION_RECIPE = {
    "model.kwargs.image_dropout=0.25": "ORGPoseNet: starts from the trained ORGOnly (its "
                                       "graph branch and head, zero weights on the image "
                                       "feature) and the trained PoseNet's ResNet trunk; its "
                                       "image feature is zeroed for a quarter of the "
                                       "training frames (paper: none of the three)",
}
#: ORGPoseNet's warm start (not with ``--paper-recipe``): config key → the demo
#: model whose trained run it starts from.
WARM_START = {"model.graph_weights": "orgonly", "model.image_weights": "posenet"}


def warm_overrides(warm: Dict[str, str], freeze_trunk: bool = False) -> List[str]:
    """The ``--set`` overrides of ORGPoseNet's warm start (``warm``: keys of
    :data:`WARM_START` → run folders). The trunk started from PoseNet's trains on at
    the paper's backbone lr; with ``freeze_trunk`` (``--freeze-trunk``) it stays
    frozen (``model.freeze_trunk``): ORGPoseNet trains in half the time but is less
    robust to the appearance shift (docs/benchmarks.md, *The cached run's time, and
    ORGPoseNet on PoseNet's frozen trunk*)."""
    out = [f"{key}={run}" for key, run in warm.items()]
    if freeze_trunk and "model.image_weights" in warm:
        out.append("model.freeze_trunk=true")
    return out


#: The backbone's learning rate: the paper's 1e-4 for a backbone that starts from
#: trained weights (a local file, or ORGPoseNet's trunk from the trained PoseNet);
#: a random-init backbone learns nothing at 1e-4 in a few epochs.
BACKBONE_LR = {"trained": 1e-4, "random": 1e-3}


#: The recipe's weight averaging (``optim.average_from``, set from the epochs).
AVERAGE_NOTE = ("the weights averaged over the epochs after the learning-rate drop, "
                "the average evaluated (paper: the last weights)")


def recipe_overrides(name: str, epochs: int) -> List[str]:
    """The recipe's ``--set`` overrides of one model trained for ``epochs`` epochs."""
    out = list(RECIPE) + [f"optim.average_from={epochs // 2}"]
    if name != "posenet":
        out += list(GRAPH_RECIPE)
    if name == "orgposenet":
        out += list(FUSION_RECIPE)
    return out


def model_overrides(name: str, backbone: str, backbone_weights: Optional[str]) -> List[str]:
    """The ``--set`` overrides of one demo model (paper widths, smaller backbone)."""
    out = [f"model.name={name}"]
    if name != "orgonly":
        out.append(f"model.kwargs.backbone={backbone}")
        if backbone_weights:
            out.append(f"model.kwargs.backbone_weights={backbone_weights}")
    if name != "posenet":
        out.append(f"dataset.drop_classes=[{', '.join(DYNAMIC)}]")
    return out


def demo_config(name: str, *, preset: str, data_root: str, out: Path, epochs: int,
                image_size: int, batch_size: int, backbone: str,
                backbone_weights: Optional[str], seed: int, progress: bool,
                paper: bool = False, warm: Optional[Dict[str, str]] = None,
                detections_root: Optional[str] = None, extra: Sequence[str] = (),
                freeze_trunk: bool = False):
    """The :class:`~org_pyg.train.config.TrainConfig` of one demo model: the
    recipe (:data:`RECIPE`), or the paper's settings with ``paper=True``; the
    graphs are read from ``detections_root`` when given (the detector's), else
    from beside the images (the oracle's). ``warm`` maps the keys of
    :data:`WARM_START` to the run folders ORGPoseNet starts from, whose trunk stays
    frozen with ``freeze_trunk``; ``extra`` overrides are applied last."""
    from org_pyg.train.config import load_config

    warm = warm if warm and name == "orgposenet" and not paper else None
    trained = backbone_weights or "model.image_weights" in (warm or {})
    backbone_lr = BACKBONE_LR["trained" if trained else "random"]
    overrides = [
        "dataset.name=synthetic", f"dataset.root={data_root}", f"dataset.scene={preset}",
        f"dataset.kwargs.seed={seed}", f"dataset.image_size={image_size}",
        "dataset.test_split=shifted", "dataset.val_split=in_distribution",
        "dataset.in_memory=true",  # 480 small frames, each read every epoch
        f"epochs={epochs}", f"batch_size={batch_size}", f"seed={seed}",
        f"optim.milestones=[{max(1, epochs // 2)}]", f"optim.backbone_lr={backbone_lr}",
        f"output={out / name}", "val_every=0", f"checkpoint_every={max(epochs, 1)}",
        f"progress={'true' if progress else 'false'}", "log_every=10", "eval.batch_size=32",
    ] + model_overrides(name, backbone, backbone_weights)
    if detections_root:
        overrides.append(f"dataset.kwargs.detections_root={detections_root}")
    if not paper:
        overrides += recipe_overrides(name, epochs)
        if warm:
            overrides += warm_overrides(warm, freeze_trunk)
    return load_config(None, overrides + list(extra))


#: What each ``--detections`` source is, in the printed lines and ``table.md``.
DETECTION_LABELS = {
    "detector": "detector: FCOS trained on the training frames' static-object boxes, run "
                "on every frame (it sees the shifted split's fog, blur and lighting too)",
    "oracle": "oracle: the renderer's visible-object boxes with simulated noise, the same "
              "on every split (appearance change does not reach the graph; not a detector)",
}


def detector_lines(det: Optional[dict]) -> List[str]:
    """The detector's section of ``table.md``: its settings and a table of AP, AP50,
    detections and static objects per frame, and the objects found and missed and
    the false detections per frame, on each test split."""
    if not det:
        return []
    w, h = det["input_size"]
    lines = [f"FCOS {det['backbone']}, input {w} x {h}, {det['epochs']} epochs "
             f"({det['steps']} steps), trained in {det['train_seconds']:.0f} s"
             + (" (reused from an earlier run)" if det.get("reused") else "")
             + "; AP from pycocotools at score 0.05, detections per frame at the "
               "graphs' threshold" + _threshold_text(det.get("score_threshold")) + ".", "",
             "| split | COCO AP | AP50 | detections / frame | static objects / frame | "
             "found / missed / false per frame |",
             "|---|---:|---:|---:|---:|---:|"]
    for s in SPLITS:
        r = det["splits"][s]
        errors = ("–" if "found_per_frame" not in r else  # a detector cached before
                  f"{r['found_per_frame']:.1f} / {r['missed_per_frame']:.1f} / "
                  f"{r['false_per_frame']:.1f}")
        lines.append(f"| {s} | {_fmt(r['ap'], 3)} | {_fmt(r['ap50'], 3)} | "
                     f"{r['detections_per_frame']:.1f} | {r['objects_per_frame']:.1f} | "
                     f"{errors} |")
    return lines


def _threshold_text(choice: Optional[dict]) -> str:
    if not choice:
        return ""
    if choice["chosen_on"] != "train":
        return f" {choice['value']:.3f}, the detector's default (none of its training-frame boxes is right)"
    return (f" {choice['value']:.3f}, chosen on the training frames (best F1 at IoU 0.5: "
            f"{choice['f1']:.3f}, precision {choice['precision']:.3f}, recall "
            f"{choice['recall']:.3f})")


def reductions(args, epochs: Dict[str, int], frames: Dict[str, int]) -> List[str]:
    """What the demo runs with, against the paper's setting."""
    weights = (f"{args.backbone} from {args.backbone_weights}" if args.backbone_weights
               else f"{args.backbone}, random initialisation (no ImageNet weights offline)")
    fused = "frozen (--freeze-trunk)" if args.freeze_trunk else "1e-4"
    lr = ("1e-4" if args.backbone_weights else
          f"1e-3 (random init needs it; ORGPoseNet's trunk, started from PoseNet's, {fused})"
          if not args.paper_recipe else "1e-3 (random init needs it)")
    precision = "float32"
    if not args.paper_recipe:
        from .._amp import resolve_amp

        precision = {"bf16": "bf16 autocast", "off": "float32"}[resolve_amp("auto", "cpu")]
    lines = [
        f"scene      : synthetic '{args.preset}' preset, {frames['train']} training / "
        f"{frames['in_distribution']} in-distribution / {frames['shifted']} "
        f"appearance-shifted test frames (paper: 7-Scenes, RobotCar, RIO10)",
        f"backbone   : {weights} (paper: ResNet-34, ImageNet)",
        f"image size : short side {args.image_size} px (paper: 256)",
        "epochs     : " + ", ".join(f"{m} {e}" for m, e in epochs.items()) + " (paper: 600)",
        f"batch      : {args.batch_size} frames (paper: 64)",
        f"backbone lr: {lr} (paper: 1e-4); head 1e-3, weight decay 5e-4",
        "ORG widths : as in the paper (4 layers 64-64-128-256, k = 5, 1024-d x_g); "
        f"detections of {'/'.join(DYNAMIC)} dropped",
        f"device     : CPU, {args.jobs} model(s) trained at a time, in {precision}",
        f"graphs     : {DETECTION_LABELS[args.detections]} (paper: a detector)",
    ]
    if args.paper_recipe:
        return lines + ["recipe     : the paper's (gamma -3, no augmentation, the head's lr "
                        "/ 10 at half the epochs)"]
    notes = [n for n in RECIPE.values() if n] + [AVERAGE_NOTE] + [
        n for table in (GRAPH_RECIPE, FUSION_RECIPE) for n in table.values() if n]
    return lines + [f"recipe     : {n}" for n in notes]


def _fmt(v, digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _label(model: str) -> str:
    return CONSTANT_LABEL if model == CONSTANT else model


def format_table(rows: Sequence[dict]) -> str:
    """A Markdown table of the demo results, both test splits side by side."""
    head = ("| model | params (M) | epochs | train (s) | "
            + " | ".join(f"{s} median t (m) | {s} median r (°)" for s in SPLITS)
            + " | ms / frame |")
    lines = [head, "|---|---:|---:|---:|" + "---:|" * (2 * len(SPLITS)) + "---:|"]
    for r in rows:
        cells = []
        for s in SPLITS:
            o = r["splits"][s]["overall"]
            cells += [_fmt(o["median_translation"], 3), _fmt(o["median_rotation"], 1)]
        lines.append(f"| {_label(r['model'])} | {r['params'] / 1e6:.2f} | {r['epochs']} | "
                     f"{r['train_seconds']:.0f} | " + " | ".join(cells)
                     + f" | {_fmt(r['ms_per_frame'], 2)} |")
    return "\n".join(lines)


#: What each kind of target measures, and what missing it means (written with the
#: targets in ``table.md``).
TARGET_NOTES = {
    "posenet_vs_constant": (
        "whether PoseNet learned the pose from the images at all, under the training "
        "appearance.",
        "PoseNet learned little from the images (its error is more than half of what "
        "answering the mean training pose gives), most often from too few epochs or too "
        "small an image for the scene; the comparisons on the shifted split then say "
        "little."),
    "org_vs_posenet_shifted": (
        "the claim under test: with the object graph, the translation error under "
        "appearance change (other lighting, fog, blur, noise, more people and cars) is at "
        "least 30 % below the image-only PoseNet's.",
        "on this run the graph did not make relocalization that much more robust to "
        "appearance change."),
    "org_vs_constant_shifted": (
        "whether ORGPoseNet's predictions on the shifted frames still carry information "
        "about the pose.",
        "under appearance change it does no better than answering the mean training pose."),
    "org_vs_posenet_in_distribution": (
        "what the graph costs where the appearance does not change: ORGPoseNet's "
        "in-distribution translation error at most 5 % above PoseNet's (over seeds 0-2 "
        "the mean ratio should not exceed 1).",
        "on this run the robustness was bought with in-distribution accuracy; a ratio a "
        "few hundredths above 1.05 lies within the spread from seed to seed "
        "(docs/benchmarks.md, The demo with detector graphs)."),
}


#: ORGPoseNet's in-distribution median translation over PoseNet's, at most, per run.
IN_DISTRIBUTION_LIMIT = 1.05


def _targets(rows: Sequence[dict]) -> List[tuple]:
    """``(line, met, kind)`` per target, ``kind`` a key of :data:`TARGET_NOTES`."""
    med = {r["model"]: {s: r["splits"][s]["overall"] for s in SPLITS} for r in rows}
    out = []

    def add(kind: str, text: str, value: float, limit: float, strict: bool = False):
        ok = value < limit if strict else value <= limit
        line = (f"{'met    ' if ok else 'NOT MET'}  {text}: {value:.2f} "
                f"(target {'<' if strict else '<='} {limit:g})")
        out.append((line, ok, kind))

    c = med.get(CONSTANT)
    p, g = med.get("posenet"), med.get("orgposenet")
    if p and c:
        for key, what in (("median_translation", "translation"), ("median_rotation", "rotation")):
            add("posenet_vs_constant", f"posenet in_distribution median {what} / constant "
                f"pose's", p["in_distribution"][key] / c["in_distribution"][key], 0.5)
    if g and p:
        add("org_vs_posenet_shifted", "orgposenet shifted median translation / posenet's",
            g["shifted"]["median_translation"] / p["shifted"]["median_translation"], 0.7)
    if g and c:
        for key, what in (("median_translation", "translation"), ("median_rotation", "rotation")):
            add("org_vs_constant_shifted", f"orgposenet shifted median {what} / constant "
                f"pose's", g["shifted"][key] / c["shifted"][key], 1.0, strict=True)
    if g and p:
        add("org_vs_posenet_in_distribution",
            "orgposenet in_distribution median translation / posenet's",
            g["in_distribution"]["median_translation"]
            / p["in_distribution"]["median_translation"], IN_DISTRIBUTION_LIMIT)
    return out


def target_lines(rows: Sequence[dict]) -> List[str]:
    """One line per demo target, with its ratio and whether it is met:

    * PoseNet on ``in_distribution``: median translation and median rotation each
      at most 0.5× the constant pose's;
    * ORGPoseNet on ``shifted``: median translation at most 0.7× PoseNet's, and
      both medians below the constant pose's;
    * ORGPoseNet on ``in_distribution``: median translation at most 1.15× PoseNet's.

    Targets whose models were not run are left out.
    """
    return [line for line, _, _ in _targets(rows)]


def target_summary(rows: Sequence[dict]) -> str:
    """How many targets were met, e.g. ``"5 of 6 targets met"``."""
    targets = _targets(rows)
    return f"{sum(ok for _, ok, _ in targets)} of {len(targets)} targets met"


def format_targets(rows: Sequence[dict]) -> str:
    """The targets section of ``table.md``: the summary, then each target's line and
    what it measures; a missed target also says what the miss means."""
    lines = [target_summary(rows) + ".", ""]
    for line, ok, kind in _targets(rows):
        measures, miss = TARGET_NOTES[kind]
        lines.append(f"- {line}")
        lines.append(f"  - measures {measures}")
        lines.append(f"  - {'if missed' if ok else 'missed'}: {miss}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="small", choices=("tiny", "small", "full"),
                   help="synthetic scene size (default: small)")
    p.add_argument("--epochs", type=int, default=None,
                   help="epochs of every model (default: " + ", ".join(
                       f"{m} {e}" for m, e in EPOCHS.items()) + ")")
    p.add_argument("--models", default=",".join(MODELS),
                   help=f"comma-separated models to compare (default: {','.join(MODELS)})")
    p.add_argument("--image-size", type=int, default=64,
                   help="short side of the network input in px (default: 64; paper: 256)")
    p.add_argument("--batch-size", type=int, default=16, help="batch size (default: 16)")
    p.add_argument("--backbone", default="resnet18", choices=("resnet18", "resnet34"),
                   help="image backbone (default: resnet18)")
    p.add_argument("--backbone-weights", default=None, metavar="PATH",
                   help="local torchvision state dict of the backbone (e.g. ImageNet "
                        "weights); default: random initialisation")
    p.add_argument("--paper-recipe", action="store_true",
                   help="train with the paper's loss weights and schedule, no augmentation "
                        "(default: the demo's recipe, printed with the table)")
    p.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    p.add_argument("--data-root", default="",
                   help="where the scene is built (default: the cache, $ORG_PYG_CACHE)")
    p.add_argument("--seed", type=int, default=0, help="scene and training seed")
    p.add_argument("--jobs", type=int, default=2,
                   help="models trained at the same time, one process each (default: 2, "
                        "for 2 cores)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads per process (default: 1 with several jobs, "
                        "else torch's choice)")
    p.add_argument("--freeze-trunk", action="store_true",
                   help="ORGPoseNet keeps the trained PoseNet's ResNet trunk frozen "
                        "(model.freeze_trunk): it trains in about half the time, and is "
                        "less robust to the appearance shift (docs/benchmarks.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars or lines")
    p.add_argument("--detections", default="detector", choices=tuple(DETECTION_LABELS),
                   help="where the object graphs come from: detector (default; an FCOS "
                        "detector trained on the training frames, cached beside the scene) "
                        "or oracle (the renderer's boxes with simulated noise)")
    p.add_argument("--detector-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a train-detector setting of the detector, e.g. epochs=3 "
                        "(repeatable; a changed setting trains and caches another detector)")


#: The schedule's name of the detector's training (``--detections detector``, not cached).
DETECTOR = "detector"


def _schedule(models: List[str], warm_start: bool, detector: bool = False) -> Dict[str, tuple]:
    """Task → the tasks it must wait for, in the order tasks are started: the
    detector first (with ``detector``; every graph model waits for it, PoseNet
    trains beside it), then ORGOnly, then the rest (ORGPoseNet starts from ORGOnly
    and PoseNet, see :data:`WARM_START`)."""
    order = sorted(models, key=lambda m: 0 if m == "orgonly" else 1)
    warm = tuple(WARM_START.values())
    schedule = {DETECTOR: ()} if detector else {}
    for m in order:
        waits = (DETECTOR,) if detector and m != "posenet" else ()
        if warm_start and m == "orgposenet":
            waits += warm
        schedule[m] = waits
    return schedule


def run(args: argparse.Namespace) -> int:
    from org_pyg.train.builders import build_dataset, ensure_synthetic

    t_start = time.perf_counter()
    models = [m.strip().lower() for m in args.models.split(",") if m.strip()]
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        print(f"org-pyg demo: error: --models: unknown {unknown}; choose from {list(MODELS)}",
              file=sys.stderr)
        return 2
    warm_start = not args.paper_recipe and "orgposenet" in models
    for donor in WARM_START.values() if warm_start else ():
        if donor not in models:
            models.append(donor)
            print(f"[demo] orgposenet starts from a trained {donor}: training {donor} too")
    models = [m for m in MODELS if m in models]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    epochs = {m: args.epochs if args.epochs is not None else EPOCHS[m] for m in models}
    common = dict(preset=args.preset, data_root=args.data_root, out=out,
                  image_size=args.image_size, batch_size=args.batch_size,
                  backbone=args.backbone, backbone_weights=args.backbone_weights,
                  seed=args.seed, progress=progress, paper=args.paper_recipe,
                  freeze_trunk=args.freeze_trunk)

    print(f"[demo] building / reusing the synthetic '{args.preset}' scene ...", flush=True)
    t0 = time.perf_counter()
    first = demo_config(models[0], epochs=epochs[models[0]], **common)
    try:
        root, _ = ensure_synthetic(first.dataset, progress=progress)
    except (OSError, ValueError) as e:
        print(f"org-pyg demo: error: {e}", file=sys.stderr)
        return 1
    frames = {s: len(build_dataset(first, s)) for s in ("train",) + SPLITS}
    print(f"[demo] scene at {root} ({frames['train']} train / {frames['in_distribution']} "
          f"in-distribution / {frames['shifted']} shifted frames, "
          f"{time.perf_counter() - t0:.0f} s)")
    takes_graphs = any(m != "posenet" for m in models)
    print(f"[demo] graphs: {DETECTION_LABELS[args.detections]}" if takes_graphs else
          "[demo] graphs: none (no graph model among --models; no detector is trained)",
          flush=True)
    detector = train_detector = None
    jobs = max(1, min(args.jobs, len(models)))
    if args.detections == "detector" and takes_graphs:
        from org_pyg.train.config import ConfigError

        from .demo_detector import detector_run, ensure_detections

        try:
            det_root, cached = detector_run(root, args.detector_set)
            if cached:
                det_root, detector = ensure_detections(root, SPLITS, args.detector_set,
                                                       progress)
            else:  # trained in the schedule, beside PoseNet (which reads no graph)
                train_detector = {"root": str(root), "overrides": list(args.detector_set),
                                  "progress": progress}
        except (ConfigError, OSError, ValueError) as e:
            print(f"org-pyg demo: error: detector: {e}", file=sys.stderr)
            return 1
        common["detections_root"] = str(det_root)
    notes = reductions(args, epochs, frames)
    print("[demo] reduced from the paper to fit a few CPU minutes:")
    for line in notes:
        print("   " + line)

    threads = args.threads or (1 if jobs > 1 else None)
    print(f"[demo] training {', '.join(f'{m} ({epochs[m]} epochs)' for m in models)} "
          f"in {jobs} process(es)" + (f", {threads} thread(s) each" if threads else "")
          + (", all cores for a model left training alone"
             if jobs > 1 and not args.threads else "")
          + ((", the detector first" + (", posenet beside it" if "posenet" in models and jobs > 1 else ""))
             if train_detector else ""), flush=True)
    try:
        results = _train_all(_schedule(models, warm_start, detector=bool(train_detector)),
                             epochs, common, threads, jobs, out, solo_threads=args.threads,
                             detector=train_detector)
    except DetectorError as e:
        print(f"org-pyg demo: error: {e}", file=sys.stderr)
        return 1
    detector = results.pop(DETECTOR, detector)
    rows = [results[m][0] for m in models]
    evaluations = {m: results[m][1] for m in models}
    errors = {s: {m: evaluations[m][s].errors for m in models} for s in SPLITS}
    constant, constant_errors = constant_baseline(first)
    rows.append(constant)
    for s in SPLITS:
        errors[s][CONSTANT_LABEL] = constant_errors[s]

    table = format_table(rows)
    targets = target_lines(rows)
    summary = target_summary(rows)
    total = time.perf_counter() - t_start
    header = (f"Synthetic '{args.preset}' scene, seed {args.seed}: in-distribution test split "
              f"({frames['in_distribution']} frames, held-out walks under the training "
              f"appearance) and appearance-shifted test split ({frames['shifted']} frames); "
              f"median errors of the camera centre (m) and orientation (°); time per frame = "
              f"network forward on the CPU, batch 32, {rows[0]['threads']} thread(s). "
              f"Graphs: {DETECTION_LABELS[args.detections]}.")
    scales = _plot_trajectories(evaluations)
    det_text = ("\n\n## Detector\n\n" + "\n".join(detector_lines(detector))
                if detector else "")
    text = (header + "\n\n" + table + det_text + "\n\n## Targets\n\n" + format_targets(rows)
            + "\n\nThe trajectory plots of one split share one colour scale (error in m): "
            + ", ".join(f"{s} 0 to {hi:.2f}" for s, (_, hi) in scales.items())
            + "; the same colour is the same error in every model's plot."
            + "\n\nReduced from the paper:\n\n" + "\n".join(f"- {n}" for n in notes)
            + f"\n\nTotal wall time: {total:.0f} s\n")
    atomic_write(out / "table.md", text)
    atomic_write_json(out / "table.json",
                      {"seed": args.seed, "preset": args.preset,
                       "detections": args.detections, "detector": detector, "rows": rows,
                       "targets": targets, "target_summary": summary,
                       "trajectory_error_range": scales, "reductions": notes,
                       "wall_seconds": total},
                      indent=2, default=float)
    _plot_cdfs(errors, out)
    if "orgonly" in models or "orgposenet" in models:
        _plot_graph(demo_config("orgonly", epochs=1, **common), out)
    print()
    print(header)
    print(table)
    if detector:
        print("\nDetector (the graphs' source):")
        for line in detector_lines(detector):
            print("   " + line)
    print(f"\nTargets ({summary}):")
    for t in targets:
        print("   " + t)
    print(f"   (what each measures, and what a miss means: {out / 'table.md'})")
    print(f"\n[demo] wrote {out / 'table.md'}, {out / 'table.json'}, error CDFs per split, "
          f"object_graph.png and each model's curves.png and eval-<split>/ (metrics.json, "
          f"errors.json, trajectory.png, one colour scale per split) under {out}")
    print(f"[demo] total wall time {total:.0f} s")
    return 0


def _train_all(schedule: Dict[str, tuple], epochs: Dict[str, int], common: dict,
               threads: Optional[int], jobs: int, out: Path,
               solo_threads: Optional[int] = None, work=None,
               detector: Optional[dict] = None) -> Dict[str, Any]:
    """Runs every task of ``schedule`` (see :func:`_schedule`), ``jobs`` at a time,
    each starting once the tasks it waits for are done; returns model → (row,
    {split: Evaluation}), and :data:`DETECTOR` → the detector's summary (the
    :func:`~.demo_detector.ensure_detections` of ``detector``: ``{"root",
    "overrides", "progress"}``).
    A task that starts when no other is left runs with ``solo_threads`` threads
    (None: torch's choice, all cores); one that is left training alone while the
    rest wait for it (PoseNet once ORGOnly is done, the detector once PoseNet is)
    switches to that count at its next step, so that no core idles. Every model is
    evaluated and timed with ``threads``. With ``solo_threads == threads``
    (``--threads N``) the thread count never changes, and a run is deterministic
    for its seed. ``work`` runs one task (default :func:`_run_task`; a module-level
    function, as it runs in a worker process)."""
    import tempfile

    work = work or _run_task
    donors = set(WARM_START.values())

    def task(name, alone=False):
        warm = ({key: str(out / donor) for key, donor in WARM_START.items()}
                if donors <= set(schedule[name]) else None)
        return (name, detector if name == DETECTOR else epochs[name],
                common, threads, jobs > 1, warm, solo_threads, alone,
                str(flags / name) if jobs > 1 else None)

    if jobs == 1:
        return {name: work(*task(name)) for name in schedule}
    with tempfile.TemporaryDirectory(prefix="org-pyg-demo-") as tmp:
        flags = Path(tmp)
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        results: Dict[str, Any] = {}
        pending = list(schedule)
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                 initializer=worker_initializer,
                                 initargs=(os.getpid(),)) as pool:
            running = {}
            while pending or running:
                for name in list(pending):
                    if len(running) < jobs and all(a in results for a in schedule[name]):
                        alone = not running and len(pending) == 1
                        running[pool.submit(run_in_worker, work, *task(name, alone))] = name
                        pending.remove(name)
                if len(running) == 1:  # a free slot that nothing pending can take
                    (flags / next(iter(running.values()))).touch()
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    results[running.pop(fut)] = fut.result()
        return results


class DetectorError(RuntimeError):
    """The demo's detector could not be trained or run (the message says why)."""


def _run_task(name: str, what, common: dict, threads: Optional[int], quiet: bool,
              warm: Optional[Dict[str, str]], solo_threads: Optional[int], alone: bool,
              alone_flag: Optional[str]):
    """One task of :func:`_train_all`: the detector (``what``: its settings) or a
    model (``what``: its epochs, see :func:`_train_and_evaluate`)."""
    if name == DETECTOR:
        return _train_detector(what, threads, quiet, solo_threads, alone, alone_flag)
    return _train_and_evaluate(name, what, common, threads, quiet, warm, solo_threads,
                               alone, alone_flag)


def _all_cores(solo_threads: Optional[int]) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return solo_threads or cores or 1


def _train_detector(detector: dict, threads: Optional[int], quiet: bool,
                    solo_threads: Optional[int], alone: bool,
                    alone_flag: Optional[str]) -> dict:
    """Trains (or reuses) the demo's detector of ``detector["root"]`` with
    ``threads`` torch threads (all cores when ``alone``, or from the step after the
    file ``alone_flag`` appears), detects every frame and measures it; returns the
    summary of :func:`~.demo_detector.ensure_detections`. Raises
    :class:`DetectorError` where that fails."""
    import torch

    from org_pyg.train.config import ConfigError

    from .demo_detector import ensure_detections

    default_threads = torch.get_num_threads()  # a reused worker: the last task's count
    all_cores = _all_cores(solo_threads)
    torch.set_num_threads(all_cores if alone else (threads or default_threads))
    progress = detector["progress"]

    def hooks(trainer):
        return _worker_hooks(DETECTOR, trainer, progress and quiet, alone_flag, alone,
                             all_cores)[0]

    try:
        _, summary = ensure_detections(Path(detector["root"]), SPLITS, detector["overrides"],
                                       progress and not quiet, trainer_hook=hooks)
    except (ConfigError, OSError, ValueError) as e:
        raise DetectorError(f"detector: {e}") from None
    finally:
        torch.set_num_threads(threads or default_threads)
    return summary


def _worker_hooks(name: str, trainer, lines: bool, alone_flag: Optional[str], alone: bool,
                  all_cores: int):
    """The step hook of a task of :func:`_train_all` (a model's or the detector's
    trainer): progress lines when ``lines``, and the switch to ``all_cores`` threads
    once ``alone_flag`` appears, unless the task started ``alone``. Returns
    ``(on_step or None, the switch or None)``."""
    hooks = [_ProgressLine(name, trainer, PROGRESS_EVERY)] if lines else []
    switch = _AllCoresWhenAlone(trainer, alone_flag, all_cores) if alone_flag else None
    if switch is not None and not alone:
        hooks.append(switch)
    on_step = (lambda epoch, step: [hook(epoch, step) for hook in hooks]) if hooks else None
    return on_step, switch


class _AllCoresWhenAlone:
    """Step hook of a model trained beside others: once ``flag`` exists (the
    scheduler found it training alone), torch uses ``threads`` threads from the
    next step on. ``switched_at`` is the global step of the switch, or None."""

    def __init__(self, trainer, flag: str, threads: int):
        self.trainer, self.flag, self.threads = trainer, flag, threads
        self.switched_at: Optional[int] = None

    def __call__(self, epoch: int, step_in_epoch: int) -> None:
        if self.switched_at is None and os.path.exists(self.flag):
            import torch

            self.switched_at = self.trainer.global_step
            if torch.get_num_threads() != self.threads:
                torch.set_num_threads(self.threads)


def constant_baseline(cfg):
    """The table row of a constant prediction, the training split's mean camera
    centre and mean orientation (the chordal L2 mean of its quaternions) for every
    test frame: the error of a network that has learned nothing about the image.
    Returns ``(row, {split: per-frame errors})``."""
    from org_pyg.eval.metrics import constant_pose_errors, summarize
    from org_pyg.train.builders import build_dataset

    train = build_dataset(cfg, "train").poses
    errors = {s: constant_pose_errors(train, build_dataset(cfg, s).poses) for s in SPLITS}
    row = {"model": CONSTANT, "label": CONSTANT_LABEL, "params": 0, "epochs": 0, "steps": 0,
           "train_seconds": 0.0, "ms_per_frame": None,
           "splits": {s: {"overall": summarize(e).to_dict()} for s, e in errors.items()}}
    return row, errors


class _ProgressLine:
    """A progress line at most every ``every`` seconds: epoch, loss, elapsed, ETA."""

    def __init__(self, name: str, trainer, every: float):
        self.name, self.trainer, self.every = name, trainer, every
        self.t0 = self.last = time.perf_counter()
        self.total = trainer.cfg.epochs * trainer.steps_per_epoch

    def __call__(self, epoch: int, step_in_epoch: int) -> None:
        now = time.perf_counter()
        done = self.trainer.global_step
        if now - self.last < self.every:
            return
        self.last = now
        elapsed = now - self.t0
        eta = elapsed / max(done, 1) * (self.total - done)
        loss = self.trainer.last_step.get("loss", float("nan"))
        print(f"[demo] {self.name}: epoch {epoch + 1}/{self.trainer.cfg.epochs}, loss "
              f"{loss:.3f}, {elapsed:.0f} s elapsed, ETA {eta:.0f} s", flush=True)


def _train_and_evaluate(name: str, epochs: int, common: dict, threads: Optional[int],
                        quiet: bool, warm: Optional[Dict[str, str]] = None,
                        solo_threads: Optional[int] = None, alone: bool = False,
                        alone_flag: Optional[str] = None, extra: Sequence[str] = ()):
    """Trains one demo model with ``threads`` torch threads (``solo_threads`` when
    it trains ``alone``, or from the step after the file ``alone_flag`` appears;
    None: torch's choice), with the ``extra`` overrides of :func:`demo_config`, and
    evaluates it on both test splits with ``threads``;
    returns its table row and ``{split: Evaluation}``. Runs in a worker process
    when ``--jobs`` > 1, where it prints progress lines instead of bars."""
    import torch

    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.train.engine import Trainer

    from .commands.plot import write_curves

    default_threads = torch.get_num_threads()  # a reused worker: the last task's count
    all_cores = _all_cores(solo_threads)
    torch.set_num_threads(all_cores if alone else (threads or default_threads))
    lines = common["progress"] and quiet
    common = dict(common, progress=common["progress"] and not quiet)
    cfg = demo_config(name, epochs=epochs, warm=warm, extra=extra, **common)
    t0 = time.perf_counter()
    trainer = Trainer(cfg, overwrite=True)  # each demo run replaces the last one's models
    trainer.on_step, switch = _worker_hooks(name, trainer, lines, alone_flag, alone, all_cores)
    result = trainer.fit()
    train_s = time.perf_counter() - t0
    train_threads = torch.get_num_threads()
    torch.set_num_threads(threads or default_threads)
    write_curves(cfg.output)
    params = sum(p.numel() for p in trainer.model.parameters())
    row = {"model": name, "params": params, "epochs": epochs, "steps": result["steps"],
           "train_seconds": train_s, "final_train_loss": result["train"].get("loss"),
           "run": str(cfg.output), "threads": torch.get_num_threads(),
           "train_threads": train_threads,
           "all_cores_from_step": switch.switched_at if switch is not None else None,
           "graph_weights": (warm or {}).get("model.graph_weights"),
           "image_weights": (warm or {}).get("model.image_weights"), "splits": {}}
    evaluations = {}
    for split in SPLITS:
        ev = evaluate(cfg, result["checkpoint"], split=split, progress=False,
                      title=f"{name}, synthetic {split.replace('_', '-')}")
        evaluations[split] = ev
        row["splits"][split] = {"overall": ev.overall.to_dict(),
                                "sequences": {k: v.to_dict() for k, v in ev.sequences.items()}}
        row["ms_per_frame"] = ev.ms_per_frame
    o = {s: evaluations[s].overall for s in SPLITS}
    print(f"[demo] {name}: {epochs} epochs in {train_s:.0f} s; median " + ", ".join(
        f"{s} {_fmt(o[s].median_translation, 3)} m / {_fmt(o[s].median_rotation, 1)}°"
        for s in SPLITS), flush=True)
    return row, evaluations


def _plot_cdfs(errors: Dict[str, Dict[str, dict]], out: Path) -> None:
    """Error CDFs of every model and the constant pose, per split and kind
    (``errors``: split → model → ``{"translation", "rotation"}`` arrays)."""
    from org_pyg.eval.plots import plot_error_cdf

    for split, per_model in errors.items():
        for kind in ("translation", "rotation"):
            plot_error_cdf(per_model, kind, out / f"cdf_{kind}_{split}.png",
                           title=f"{split.replace('_', '-')} test split: {kind} error")


def _plot_trajectories(evaluations: Dict[str, Dict[str, Any]]) -> Dict[str, tuple]:
    """Redraws each model's ``eval-<split>/trajectory.png`` (``evaluations``: model →
    split → :class:`~org_pyg.eval.prediction.Evaluation`) with one colour scale per
    split, shared by the models (:func:`~org_pyg.eval.plots.shared_error_range`), so
    that the plots compare side by side; returns ``{split: (low, high)}``."""
    from org_pyg.eval.plots import plot_trajectory, shared_error_range

    scales = {}
    for split in SPLITS:
        per_model = {m: e[split] for m, e in evaluations.items()}
        scales[split] = shared_error_range([ev.translation_errors
                                            for ev in per_model.values()])
        for name, ev in per_model.items():
            o, pred = ev.overall, ev.predictions
            plot_trajectory(pred.gt_t, pred.t, errors=ev.translation_errors,
                            error_range=scales[split],
                            error_label="error (m), one scale for every model",
                            path=ev.paths["metrics"].parent / "trajectory.png",
                            title=f"{name}, synthetic {split.replace('_', '-')} — median "
                                  f"{_fmt(o.median_translation, 2)} m, "
                                  f"{_fmt(o.median_rotation, 1)}°")
    return scales


def _plot_graph(cfg, out: Path) -> None:
    """The paper's Fig. 5 for the first in-distribution frame with the most
    detections among its first ten: boxes on the image and the input kNN edges of
    the largest box (k = 5, in the space of box and class, as the first ORG layer
    sees them)."""
    import cv2

    from org_pyg.data.records import BOX_COLUMNS
    from org_pyg.eval.plots import plot_object_graph
    from org_pyg.nn import knn_graph
    from org_pyg.train.builders import build_dataset

    ds = build_dataset(cfg, "in_distribution")
    pick = max(range(min(10, len(ds))), key=lambda i: ds[i].graph.num_nodes)
    graph = ds[pick].graph
    if graph.num_nodes < 2:
        print("[demo] object_graph.png: not drawn, none of the first ten "
              "in-distribution frames has two detections", flush=True)
        return
    k = min(5, graph.num_nodes - 1)
    edges = knn_graph(graph.x, k=k)
    # shade the edges by the distance the kNN chose them by, not by pixels
    distances = (graph.x[edges[0]] - graph.x[edges[1]]).norm(dim=1)
    image = ds.read_image(pick)
    scale = max(1, round(640 / image.shape[1]))  # readable labels on a small frame
    image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    plot_object_graph(image, graph.x[:, BOX_COLUMNS], edges, path=out / "object_graph.png",
                      labels=list(graph.class_names), distances=distances,
                      title=f"{Path(ds.image_paths[pick]).parent.name} frame {pick}: "
                            f"the kNN edges of the largest box",
                      caption=f"Its k = {k} neighbours are chosen in feature space (box "
                              f"and class: centre, width, height, class id), not in the "
                              f"image, so a neighbour can lie across the frame while a box "
                              f"beside it is not linked.")

