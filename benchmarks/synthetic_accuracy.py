"""Accuracy on the synthetic benchmark: PoseNet, ORGPoseNet, MapNet, ORGMapNet and
ORGOnly, several seeds each, then the ablation grid of ``org-pyg ablate`` on ORGPoseNet.

The scene is the ``full`` synthetic preset (6 training loops, 4 test loops of 250
frames at 320×240; the test loops have other lighting, fog, blur and noise and
more moving people and cars). Every model starts from its
``synthetic/<model>`` (the paper's optimiser, losses and widths) and
is scaled down to fit a 2-core CPU in the same way for all of them (see
:func:`run_overrides`): ResNet-18 from random weights (no ImageNet offline) at a
64 px short side, backbone lr 1e-3 (random init needs it), the head's lr divided
by 10 halfway. Image models see the same number of frames and optimiser steps:
PoseNet / ORGPoseNet 8 epochs of 16 frames per step, MapNet / ORGMapNet 3 epochs
of 5 three-frame tuples (15 frames) per step; ORGOnly, which has no image branch,
trains 40 epochs, and once more at the image models' 8 epochs (row ``orgonly-8ep``)
so that its gain can be told apart from its longer training.

Each run is evaluated on the appearance-shifted test split and on its own training
split, so underfitting (both high) and failure to generalise (test high only) can
be told apart. Seeds change initialisation, shuffling and augmentation, never the
scene. The table shows the mean over seeds ± their standard deviation; the
constant training-mean pose is the floor every model must beat.

The ablation grid is ``org-pyg ablate`` of the ORGPoseNet configuration above,
seed 0, with its cells trained in parallel processes.

Every run and cell is resumable: a finished one (``result.json`` with the same
configuration) is skipped, an interrupted one resumes from its checkpoint.

Usage::

    python benchmarks/synthetic_accuracy.py                  # full preset, 3 seeds, ablation
    python benchmarks/synthetic_accuracy.py --write docs/benchmarks.md
    python benchmarks/synthetic_accuracy.py --quick          # tiny preset, 1 epoch, 1 seed
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Dict, List, Optional, Sequence

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "benchmarks") not in sys.path:
    sys.path.insert(0, str(ROOT / "benchmarks"))

from common import header, mean_std, write_section  # noqa: E402  (benchmarks/common.py)

NAME = "synthetic_accuracy"
EMBEDDING = ("model.org.class_encoding=embedding", "model.org.num_classes=auto")
#: Table rows, in order: name → (model, epochs, extra overrides). Epochs and the
#: batch size (frames; tuples for the MapNets) give the four image models equal
#: frames seen and optimiser steps; ``orgonly-8ep`` is ORGOnly at the image models'
#: step count; ``orgposenet-emb`` / ``orgmapnet-emb`` use a learned class embedding
#: (the largest single effect of the ablation grid) instead of the scalar class id.
ROWS = {"posenet": ("posenet", 8, ()), "orgposenet": ("orgposenet", 8, ()),
        "mapnet": ("mapnet", 3, ()), "orgmapnet": ("orgmapnet", 3, ()),
        "orgonly": ("orgonly", 40, ()), "orgonly-8ep": ("orgonly", 8, ()),
        "orgposenet-emb": ("orgposenet", 8, EMBEDDING),
        "orgmapnet-emb": ("orgmapnet", 3, EMBEDDING)}
BATCH = {"posenet": 16, "orgposenet": 16, "mapnet": 5, "orgmapnet": 5, "orgonly": 16}
IMAGE_MODELS = ("posenet", "orgposenet", "mapnet", "orgmapnet")
#: Columns: title, summary key, decimals.
COLUMNS = (("median t (m)", "median_translation", 3), ("median r (°)", "median_rotation", 1),
           ("mean t (m)", "mean_translation", 3), ("mean r (°)", "mean_rotation", 1))


def config_path(model: str) -> str:
    """The built-in configuration of ``model`` on the synthetic scene, by name."""
    return f"synthetic/{model}"


def run_overrides(model: str, *, preset: str, seed: int, epochs: int, image_size: int,
                  backbone: str, data_root: str = "") -> List[str]:
    """The ``--set`` overrides of one run (on top of the built-in ``synthetic/<model>``)."""
    sets = [f"dataset.scene={preset}", f"dataset.root={data_root}", "dataset.kwargs.seed=0",
            f"dataset.image_size={image_size}", f"epochs={epochs}",
            f"batch_size={BATCH[model]}", f"seed={seed}",
            f"optim.milestones=[{max(1, epochs // 2)}]", "val_every=0",
            f"checkpoint_every={max(1, epochs // 4)}", "progress=false", "log_every=50",
            "eval.batch_size=32", "eval.plot=false", "device=cpu"]
    if model in IMAGE_MODELS:
        sets += [f"model.kwargs.backbone={backbone}", "optim.backbone_lr=1e-3"]
    return sets


def _same_config(path: Path, config: dict) -> bool:
    """Whether ``path`` holds the result of ``config``, settings that do not change
    results (the run folder, logging, checkpoint frequency) aside."""
    from org_pyg.experiments.ablate import fingerprint

    if not path.is_file():
        return False
    done = json.loads(path.read_text()).get("config")
    return done is not None and fingerprint(done) == fingerprint(config)


def train_and_evaluate(row: str, model: str, seed: int, sets: Sequence[str], out: str,
                       threads: int) -> dict:
    """Trains one run (resuming it when interrupted) and evaluates it on the test and
    training splits; returns (and writes to ``out/result.json``) its summary."""
    import torch

    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.train.checkpoint import LAST
    from org_pyg.train.config import config_to_dict, load_config
    from org_pyg.train.engine import train

    torch.set_num_threads(threads)
    run_dir = Path(out)
    cfg = load_config(config_path(model), list(sets) + [f"output={run_dir}"])
    config = config_to_dict(cfg)
    result_path = run_dir / "result.json"
    if _same_config(result_path, config):
        return json.loads(result_path.read_text())
    ckpt = run_dir / "checkpoints" / LAST
    t0 = time.perf_counter()
    trained = train(cfg, resume=True if ckpt.is_file() else None)
    train_s = time.perf_counter() - t0
    test = evaluate(cfg, ckpt, split=cfg.dataset.test_split, progress=False,
                    out_dir=run_dir / "eval-test")
    cfg.eval.dcre = False
    own = evaluate(cfg, ckpt, split=cfg.dataset.train_split, progress=False,
                   out_dir=run_dir / "eval-train")
    result = {"row": row, "model": model, "seed": seed, "config": config,
              "epochs": trained["epochs"],
              "steps": trained["steps"], "train_seconds": train_s,
              "test": test["overall"], "train": own["overall"],
              "test_frames": test["frames"], "train_frames": own["frames"],
              "dcre": (test.get("dcre") or {}).get("overall"),
              "ms_per_frame": test["ms_per_frame"]}
    tmp = result_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2, default=float) + "\n")
    tmp.replace(result_path)
    print(f"[accuracy] {row} seed {seed}: {trained['epochs']} epochs in {train_s:.0f} s; "
          f"test median {test['overall']['median_translation']:.3f} m / "
          f"{test['overall']['median_rotation']:.1f}°, train median "
          f"{own['overall']['median_translation']:.3f} m", flush=True)
    return result


def constant_row(model: str, sets: Sequence[str]) -> dict:
    """Errors of the constant training-mean pose on the test and training splits."""
    from org_pyg.eval.metrics import constant_pose_errors, summarize
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.config import load_config

    cfg = load_config(config_path(model), list(sets))
    train_poses = build_dataset(cfg, cfg.dataset.train_split).poses
    test_poses = build_dataset(cfg, cfg.dataset.test_split).poses
    return {split: summarize(constant_pose_errors(train_poses, poses))
            for split, poses in (("test", test_poses), ("train", train_poses))}


def format_table(results: Dict[str, List[dict]], constant: dict) -> str:
    """One row per model: test errors (mean ± std over seeds), the training split's
    median errors and the training time."""
    head = ("| model | seeds | " + " | ".join(c[0] for c in COLUMNS)
            + " | train-split median t (m) / r (°) | train (s) |")
    lines = [head, "|---|---:|" + "---:|" * len(COLUMNS) + "---:|---:|"]
    for model, runs in results.items():
        cells = [mean_std([r["test"][key] for r in runs], d) for _, key, d in COLUMNS]
        own = (f"{mean_std([r['train']['median_translation'] for r in runs], 3)} / "
               f"{mean_std([r['train']['median_rotation'] for r in runs], 1)}")
        secs = statistics.mean(r["train_seconds"] for r in runs)
        lines.append(f"| {model} | {len(runs)} | " + " | ".join(cells)
                     + f" | {own} | {secs:.0f} |")
    cells = [f"{constant['test'][key]:.{d}f}" for _, key, d in COLUMNS]
    lines.append("| constant (train mean) | – | " + " | ".join(cells)
                 + f" | {constant['train']['median_translation']:.3f} / "
                   f"{constant['train']['median_rotation']:.1f} | 0 |")
    return "\n".join(lines)


def format_seeds(results: Dict[str, List[dict]]) -> str:
    """Every run: test median translation / rotation per seed."""
    seeds = sorted({r["seed"] for runs in results.values() for r in runs})
    lines = ["| model | " + " | ".join(f"seed {s}" for s in seeds) + " |",
             "|---|" + "---:|" * len(seeds)]
    for model, runs in results.items():
        by_seed = {r["seed"]: r for r in runs}
        cells = [f"{by_seed[s]['test']['median_translation']:.3f} m / "
                 f"{by_seed[s]['test']['median_rotation']:.1f}°" if s in by_seed else "–"
                 for s in seeds]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ablation_table(path: Path) -> str:
    """The table of ``ablation.md`` without its title (the rows and the cell list)."""
    text = Path(path).read_text()
    text = text.split("\n", 1)[1] if text.startswith("# ") else text
    text = text.replace(f"{ROOT}/", "")  # the base config relative to the repository
    return text.replace("\n## Cells\n", "\nCells:\n").strip()


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="full", choices=("tiny", "small", "full"))
    p.add_argument("--seeds", default="0,1,2", help="comma-separated training seeds")
    p.add_argument("--models", default=",".join(ROWS),
                   help="comma-separated table rows (default: all of " + ", ".join(ROWS) + ")")
    p.add_argument("--epochs", type=int, default=None,
                   help="epochs of every row (default: " + ", ".join(
                       f"{r} {e}" for r, (_, e, _) in ROWS.items()) + ")")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--backbone", default="resnet18", choices=("resnet18", "resnet34"))
    p.add_argument("--jobs", type=int, default=2, help="runs at a time, one process each")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--out", default="runs/bench/synthetic_accuracy")
    p.add_argument("--data-root", default="", help="scene folder (default: the cache)")
    p.add_argument("--no-ablation", action="store_true", help="skip the ablation grid")
    p.add_argument("--cells", default=None, help="ablation cells to run (default: all)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: tiny preset, 1 epoch, 1 seed, 32 px, two ablation cells")
    p.add_argument("--write", default=None, metavar="FILE",
                   help="write the section into this Markdown file")
    args = p.parse_args(argv)
    if args.quick:
        args.preset, args.seeds, args.epochs, args.image_size = "tiny", "0", 1, 32
        args.cells = args.cells or "k3,keep0.6"
    import org_pyg  # noqa: F401
    from org_pyg.experiments.ablate import run_ablation
    from org_pyg.train.builders import ensure_synthetic
    from org_pyg.train.config import load_config

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    unknown = sorted(set(models) - set(ROWS))
    if unknown or not models:
        p.error(f"--models: unknown {unknown}; choose from {list(ROWS)}")
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    out = Path(args.out)
    t_start = time.perf_counter()

    def sets_of(row: str, seed: int) -> List[str]:
        model, epochs, extra = ROWS[row]
        return run_overrides(model, preset=args.preset, seed=seed,
                             epochs=args.epochs or epochs, image_size=args.image_size,
                             backbone=args.backbone, data_root=args.data_root) + list(extra)

    first = load_config(config_path(ROWS[models[0]][0]), sets_of(models[0], seeds[0]))
    scene_root, _ = ensure_synthetic(first.dataset, progress=False)
    print(f"[accuracy] scene {scene_root}", flush=True)

    tasks = [(row, ROWS[row][0], s, sets_of(row, s), str(out / "runs" / f"{row}-seed{s}"),
              args.threads) for s in seeds for row in models]
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs,
                                 mp_context=mp.get_context("spawn")) as pool:
            finished = list(pool.map(train_and_evaluate, *zip(*tasks)))
    else:
        finished = [train_and_evaluate(*t) for t in tasks]
    results: Dict[str, List[dict]] = {m: [] for m in models}
    for r in finished:
        results[r.get("row", r["model"])].append(r)
    constant = constant_row(ROWS[models[0]][0], sets_of(models[0], seeds[0]))
    frames = finished[0]

    ablation = None
    if not args.no_ablation:
        cells = [c.strip() for c in args.cells.split(",")] if args.cells else None
        abl = run_ablation(config_path("orgposenet"), out / "ablation",
                           sets_of("orgposenet", seeds[0]), cells, quiet=False,
                           jobs=args.jobs, threads=args.threads)
        ablation = ablation_table(abl["table"])
        cell_seconds = sum(c["seconds"]["train"] + c["seconds"]["eval"] for c in abl["cells"])
    else:
        cell_seconds = 0.0
    wall = time.perf_counter() - t_start
    cpu_minutes = (sum(r["train_seconds"] for r in finished) + cell_seconds) / 60

    cmd = " ".join(argv if argv is not None else sys.argv[1:])
    body = [header("Accuracy on the synthetic benchmark", "synthetic_accuracy.py", cmd),
            "",
            f"Synthetic `{args.preset}` preset: {frames['train_frames']} training frames, "
            f"{frames['test_frames']} appearance-shifted test frames. {args.backbone} from "
            f"random weights at a {args.image_size} px short side; epochs "
            + ", ".join(f"{r} {args.epochs or ROWS[r][1]}" for r in models)
            + f"; {len(seeds)} seed(s) ({', '.join(map(str, seeds))}), "
              f"{args.jobs} run(s) at a time with {args.threads} thread(s) each, "
              f"{cpu_minutes:.0f} process-minutes of training and ablation in all "
              f"(this invocation: {wall / 60:.0f} min; finished runs are reused). "
              "Test errors are the mean over seeds ± their standard deviation.",
            "", format_table(results, constant), "", "Per seed (test median):", "",
            format_seeds(results)]
    if ablation is not None:
        body += ["", f"### Ablation grid on ORGPoseNet (seed {seeds[0]})", "", ablation]
    text = "\n".join(body)
    print(text)
    if args.write:
        write_section(Path(args.write), text, NAME)
        print(f"[accuracy] wrote section '{NAME}' of {args.write}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
