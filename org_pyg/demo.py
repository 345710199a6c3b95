r"""``org-pyg demo`` (``make demo``): does an object relation graph make camera
relocalization more robust to appearance change, in a few minutes on a CPU?

1. builds the ``small`` synthetic scene (6 training and 2 test sequences of 80
   frames, 160×120; the test sequences have other lighting, fog, blur, noise and
   more moving people / cars) into the cache, or reuses it;
2. trains PoseNet, ORGPoseNet and ORGOnly on the training loops with the paper's
   losses and optimiser, scaled down to fit the budget (see :func:`reductions`);
3. evaluates each on the appearance-shifted test loops and prints a side-by-side
   table of median / mean errors and time per frame;
4. writes the table (``table.md``, ``table.json``), each model's run folder with
   its metrics, per-frame errors and trajectory plot, and error CDFs of all
   models to ``runs/demo/``.

Everything is deterministic for ``--seed`` (on the CPU, with the same thread count).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

HELP = ("build the small synthetic scene, train PoseNet / ORGPoseNet / ORGOnly briefly on "
        "the CPU, evaluate them on the appearance-shifted test split and print a table")

#: Models compared, in table order.
MODELS = ("posenet", "orgposenet", "orgonly")
#: Default epochs per model (ORGOnly has no image branch and trains ~20× faster).
EPOCHS = {"posenet": 15, "orgposenet": 15, "orgonly": 40}
#: Detections of moving objects are dropped, as the paper keeps static classes only.
DYNAMIC = ("person", "car")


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
                backbone_weights: Optional[str], seed: int, progress: bool):
    """The :class:`~org_pyg.train.config.TrainConfig` of one demo model."""
    from org_pyg.train.config import load_config

    # A random-init backbone learns nothing at the paper's 1e-4 in a few epochs.
    backbone_lr = 1e-4 if backbone_weights else 1e-3
    overrides = [
        "dataset.name=synthetic", f"dataset.root={data_root}", f"dataset.scene={preset}",
        f"dataset.kwargs.seed={seed}", f"dataset.image_size={image_size}",
        f"epochs={epochs}", f"batch_size={batch_size}", f"seed={seed}",
        f"optim.milestones=[{max(1, epochs // 2)}]", f"optim.backbone_lr={backbone_lr}",
        f"output={out / name}", "val_every=0", f"checkpoint_every={max(epochs, 1)}",
        f"progress={'true' if progress else 'false'}", "log_every=10", "eval.batch_size=32",
    ] + model_overrides(name, backbone, backbone_weights)
    return load_config(None, overrides)


def reductions(args, epochs: Dict[str, int], frames: Dict[str, int]) -> List[str]:
    """What the demo runs with, against the paper's setting."""
    weights = (f"{args.backbone} from {args.backbone_weights}" if args.backbone_weights
               else f"{args.backbone}, random initialisation (no ImageNet weights offline)")
    lr = "1e-4" if args.backbone_weights else "1e-3 (random init needs it)"
    return [
        f"scene      : synthetic '{args.preset}' preset, {frames['train']} training / "
        f"{frames['test']} appearance-shifted test frames (paper: 7-Scenes, RobotCar, RIO10)",
        f"backbone   : {weights} (paper: ResNet-34, ImageNet)",
        f"image size : short side {args.image_size} px (paper: 256)",
        "epochs     : " + ", ".join(f"{m} {e}" for m, e in epochs.items())
        + " (paper: 600), head lr / 10 at half of them (paper: epoch 300)",
        f"batch      : {args.batch_size} frames (paper: 64)",
        f"backbone lr: {lr} (paper: 1e-4); head 1e-3, weight decay 5e-4, "
        f"beta 0 / gamma -3 as in the paper",
        "ORG widths : as in the paper (4 layers 64-64-128-256, k = 5, 1024-d x_g); "
        f"detections of {'/'.join(DYNAMIC)} dropped",
        f"device     : CPU, {args.jobs} model(s) trained at a time",
    ]


def _fmt(v, digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def format_table(rows: Sequence[dict]) -> str:
    """A Markdown table of the demo results."""
    head = ("| model | params (M) | epochs | train (s) | median t (m) | median r (°) | "
            "mean t (m) | mean r (°) | ms / frame |")
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        o = r["overall"]
        lines.append(f"| {r['model']} | {r['params'] / 1e6:.2f} | {r['epochs']} | "
                     f"{r['train_seconds']:.0f} | {_fmt(o['median_translation'], 3)} | "
                     f"{_fmt(o['median_rotation'], 2)} | {_fmt(o['mean_translation'], 3)} | "
                     f"{_fmt(o['mean_rotation'], 2)} | {_fmt(r['ms_per_frame'], 2)} |")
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
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from org_pyg.train.builders import build_dataset, ensure_synthetic

    t_start = time.perf_counter()
    models = [m.strip().lower() for m in args.models.split(",") if m.strip()]
    unknown = [m for m in models if m not in MODELS]
    if unknown or not models:
        print(f"org-pyg demo: error: --models: unknown {unknown}; choose from {list(MODELS)}",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress
    epochs = {m: args.epochs if args.epochs is not None else EPOCHS[m] for m in models}
    common = dict(preset=args.preset, data_root=args.data_root, out=out,
                  image_size=args.image_size, batch_size=args.batch_size,
                  backbone=args.backbone, backbone_weights=args.backbone_weights,
                  seed=args.seed, progress=progress)

    print(f"[demo] building / reusing the synthetic '{args.preset}' scene ...", flush=True)
    t0 = time.perf_counter()
    first = demo_config(models[0], epochs=epochs[models[0]], **common)
    try:
        root, _ = ensure_synthetic(first.dataset, progress=progress)
    except (OSError, ValueError) as e:
        print(f"org-pyg demo: error: {e}", file=sys.stderr)
        return 1
    frames = {s: len(build_dataset(first, s)) for s in ("train", "test")}
    print(f"[demo] scene at {root} ({frames['train']} train / {frames['test']} test frames, "
          f"{time.perf_counter() - t0:.0f} s)")
    notes = reductions(args, epochs, frames)
    print("[demo] reduced from the paper to fit a few CPU minutes:")
    for line in notes:
        print("   " + line)

    jobs = max(1, min(args.jobs, len(models)))
    threads = args.threads or (1 if jobs > 1 else None)
    print(f"[demo] training {', '.join(f'{m} ({epochs[m]} epochs)' for m in models)} "
          f"in {jobs} process(es)" + (f", {threads} thread(s) each" if threads else ""),
          flush=True)
    tasks = [(name, epochs[name], common, threads, jobs > 1) for name in models]
    if jobs == 1:
        results = [_train_and_evaluate(*t) for t in tasks]
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            results = list(pool.map(_train_and_evaluate, *zip(*tasks)))
    rows = [r for r, _ in results]
    errors = {r["model"]: e for r, e in results}
    rows.append(constant_baseline(first))

    table = format_table(rows)
    total = time.perf_counter() - t_start
    header = (f"Synthetic '{args.preset}' scene, appearance-shifted test split "
              f"({frames['test']} frames); errors of the camera centre (m) and "
              f"orientation (°); time per frame = network forward on the CPU, batch 32, "
              f"{rows[0]['threads']} thread(s).")
    (out / "table.md").write_text(header + "\n\n" + table + "\n\nReduced from the paper:\n\n"
                                  + "\n".join(f"- {n}" for n in notes)
                                  + f"\n\nTotal wall time: {total:.0f} s\n")
    (out / "table.json").write_text(json.dumps({"rows": rows, "reductions": notes,
                                                "wall_seconds": total}, indent=2,
                                               default=float) + "\n")
    _plot_cdfs(errors, out)
    print()
    print(header)
    print(table)
    print(f"\n[demo] wrote {out / 'table.md'}, {out / 'table.json'}, error CDFs and each "
          f"model's eval-test/ (metrics.json, errors.json, trajectory.png) under {out}")
    print(f"[demo] total wall time {total:.0f} s")
    return 0


def constant_baseline(cfg) -> dict:
    """The table row of a constant prediction: the training split's mean camera
    centre and mean orientation (the chordal L2 mean of its quaternions) for every
    test frame, the error a network scores when it has learned nothing about the
    image."""
    from org_pyg.eval.metrics import constant_pose_errors, summarize
    from org_pyg.train.builders import build_dataset

    e = constant_pose_errors(build_dataset(cfg, "train").poses, build_dataset(cfg, "test").poses)
    return {"model": "constant (train mean)", "params": 0, "epochs": 0, "steps": 0,
            "train_seconds": 0.0, "overall": summarize(e), "ms_per_frame": None}


def _train_and_evaluate(name: str, epochs: int, common: dict, threads: Optional[int],
                        quiet: bool):
    """Trains one demo model and evaluates it on the test split; returns its table
    row and per-frame errors. Runs in a worker process when ``--jobs`` > 1."""
    import torch

    from org_pyg.eval.evaluate import evaluate
    from org_pyg.train.builders import build_model_from_config
    from org_pyg.train.engine import train

    if threads:
        torch.set_num_threads(threads)
    common = dict(common, progress=common["progress"] and not quiet)
    cfg = demo_config(name, epochs=epochs, **common)
    t0 = time.perf_counter()
    result = train(cfg)
    train_s = time.perf_counter() - t0
    metrics = evaluate(cfg, result["checkpoint"], split="test", progress=False,
                       title=f"{name}, synthetic test (appearance-shifted)")
    params = sum(p.numel() for p in build_model_from_config(cfg).parameters())
    o = metrics["overall"]
    print(f"[demo] {name}: {epochs} epochs in {train_s:.0f} s, test median "
          f"{_fmt(o['median_translation'], 3)} m / {_fmt(o['median_rotation'], 2)}°",
          flush=True)
    row = {"model": name, "params": params, "epochs": epochs, "steps": result["steps"],
           "train_seconds": train_s, "overall": o, "sequences": metrics["sequences"],
           "ms_per_frame": metrics["ms_per_frame"],
           "final_train_loss": result["train"].get("loss"), "run": str(cfg.output),
           "threads": torch.get_num_threads()}
    per_frame = json.loads(Path(metrics["paths"]["errors"]).read_text())["frames"]
    errors = {"translation": [f["translation_error_m"] for f in per_frame],
              "rotation": [f["rotation_error_deg"] for f in per_frame]}
    return row, errors


def _plot_cdfs(errors: Dict[str, dict], out: Path) -> None:
    import numpy as np

    from org_pyg.eval.plots import plot_error_cdf

    arrays = {m: {k: np.array([np.nan if x is None else x for x in v], dtype=float)
                  for k, v in e.items()}
              for m, e in errors.items()}
    plot_error_cdf(arrays, "translation", out / "cdf_translation.png",
                   title="test translation error")
    plot_error_cdf(arrays, "rotation", out / "cdf_rotation.png", title="test rotation error")


COMMAND = ("demo", HELP, add_arguments, run)
