"""Accuracy on the synthetic benchmark with the demo's training recipe: PoseNet,
ORGPoseNet, MapNet, ORGMapNet and ORGOnly on three scenes, each evaluated on both
test splits, then the paper's ablation grid (Table IV) on ORGPoseNet.

The scene is the demo's ``small`` preset (6 training walks of 3 routes, 80 frames
each; two test splits of 2 walks each: ``in_distribution``, held-out walks under
the training appearance, and ``shifted``, other lighting, fog, blur, noise and more
moving people and cars). As in ``org-pyg demo``, a seed sets both the scene and the
training, so the three seeds are three scenes. ``--train-seeds`` trains each scene
again with other training seeds (the first, ``scene``, is the scene's own seed): the
tables then average over every run of a scene, and the checks list the ratios run by
run, so that one training draw does not decide a scene's verdict.

Every model trains with the demo's recipe, imported from :mod:`org_pyg.experiments.demo` so the
two cannot drift: :data:`~org_pyg.experiments.demo.RECIPE` for every model,
:data:`~org_pyg.experiments.demo.GRAPH_RECIPE` for the graph models, and
:data:`~org_pyg.experiments.demo.FUSION_RECIPE` (image dropout 0.25; the warm start of
:data:`~org_pyg.experiments.demo.WARM_START`, the graph branch from the seed's trained ORGOnly
and the ResNet trunk from its trained image-only twin) for ORGPoseNet and ORGMapNet alike.
ResNet-18 from random weights at a 64 px short side, backbone lr 1e-3, batch 16
frames, the demo's epochs (PoseNet / ORGPoseNet 30, ORGOnly 60). MapNet and
ORGMapNet see as many frames: 10 epochs of 5 three-frame tuples (15 frames) per
step, an epoch holding about one tuple per training frame.

Each run is evaluated on ``in_distribution``, ``shifted`` and its own training
split (underfitting: all high; failure to generalise: test splits high only). Two
baselines per scene: the constant pose (the mean training pose) and the pose of the
nearest training image (L2 distance of standardised 32×24 grey thumbnails).

The ablation grid is :func:`org_pyg.experiments.ablate.default_grid` of the seed-0
ORGPoseNet configuration. A cell that changes the graph (layers, k, aggregation,
update mode, class encoding, box units) trains its own ORGOnly with that change and
then its ORGPoseNet from it, as the recipe does; the base cell is the main table's
seed-0 ORGPoseNet, the "0 layers" cell its seed-0 PoseNet, and the keep-ratio cells
evaluate the base checkpoint with ``eval.keep_ratio``. Every cell is evaluated on
both test splits, beside the direction Table IV of the paper reports.

Runs are scheduled two at a time (``--jobs``) in the order of importance: the main
table's seeds first, then the ablation cells. Every run is resumable: a finished
one (``result.json`` with the same configuration) is skipped, an interrupted one
resumes from its checkpoint. Each result records the source digest of the code that
trained it (``org_pyg._source.source_digest``); the section names the reused runs that other
code trained. With ``--write`` the Markdown section is rewritten
after every finished run, so an interrupted benchmark leaves the table of what is
done.

The graphs come, as in ``org-pyg demo``, from an FCOS detector trained on each
scene's training frames (:mod:`org_pyg.experiments.demo_detector`, cached beside the
scene; its detections on every split, the training frames included; a detector
not cached yet trains as one more task of the pool, the seed's graph runs waiting
for it and the image runs beside it), or with
``--detections oracle`` from the renderer's noisy visible-object boxes. The two
sources write sections of their own (``synthetic_accuracy_detector`` and
``synthetic_accuracy``) and keep their runs apart (``--out``/``<source>``).

Usage::

    python benchmarks/synthetic_accuracy.py --write docs/benchmarks.md
    python benchmarks/synthetic_accuracy.py --detections oracle --write docs/benchmarks.md
    python benchmarks/synthetic_accuracy.py --no-ablation        # main table only
    python benchmarks/synthetic_accuracy.py --quick              # tiny preset, 1 epoch, 1 seed
    python benchmarks/synthetic_accuracy.py --no-ablation --train-seeds scene,100,200
    python benchmarks/synthetic_accuracy.py --no-ablation --out runs/bench/keep0.6 \
        --set orgonly,orgposenet:augment.keep_ratio=0.6            # a variant of the recipe
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
import traceback
from pathlib import Path
from typing import Dict, List, Optional, Sequence

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "benchmarks") not in sys.path:
    sys.path.insert(0, str(ROOT / "benchmarks"))

from common import header, mean_std, write_section  # noqa: E402  (benchmarks/common.py)

from org_pyg._catalogue import kind_of  # noqa: E402
from org_pyg._source import source_digest  # noqa: E402
from org_pyg.train.malloc import keep_freed_memory  # noqa: E402
from org_pyg.train.workers import run_in_worker, worker_initializer  # noqa: E402

#: The Markdown section of each graph source.
SECTIONS = {"oracle": "synthetic_accuracy", "detector": "synthetic_accuracy_detector"}
NAME = SECTIONS["oracle"]
#: Table rows, in order.
MODELS = ("posenet", "orgposenet", "mapnet", "orgmapnet", "orgonly")
#: The demo model each MapNet takes its recipe and epochs from.
DEMO_TWIN = {"mapnet": "posenet", "orgmapnet": "orgposenet"}
#: Models warm-started (:data:`~org_pyg.experiments.demo.WARM_START`) → the image-only
#: model whose trunk each starts from; the graph branch comes from ORGOnly.
WARM_STARTED = {"orgposenet": "posenet", "orgmapnet": "mapnet"}
#: The MapNets' addition to the demo's recipe (the demo trains no MapNet): the
#: relative term's rotation weight starts at -1 like the absolute one
#: (``loss.gamma=-1`` of :data:`~org_pyg.experiments.demo.RECIPE`), not at the config's -3, which
#: weighs the relative rotation e^3 ≈ 20 times the relative translation; with it
#: MapNet stayed at the constant pose's error after 10 epochs.
MAPNET_RECIPE = ("loss.rel_gamma=-1",)
#: Frames per MapNet tuple (the config default, ``tuples.steps``).
TUPLE_STEPS = 3
#: Frames per optimiser step of the single-frame models (the demo's batch).
BATCH = 16
#: The ``kind`` of a task that trains a scene's detector (named ``detector-seed<s>``);
#: the seed's graph runs wait for it, the others run beside it.
DETECTOR_TASK = "detector"
#: Splits evaluated, in table order (the training split is the underfitting check).
SPLITS = ("in_distribution", "shifted")
#: Baseline rows.
CONSTANT = "constant pose (train mean)"
NEAREST = "nearest training image"
#: Thumbnail of the nearest-image baseline (width, height).
THUMB = (32, 24)
#: What Table IV of the paper reports for each cell against its base (4 layers,
#: k = 5, max, dynamic, all detections): the error is higher.
PAPER = {"layers0": "higher", "layers1": "higher", "layers2": "higher", "layers3": "higher",
         "k3": "higher", "aggr_sum": "higher", "static": "higher",
         "keep0.2": "higher", "keep0.6": "higher", "keep0.8": "higher"}
#: Order in which the trained ablation cells run: the paper's ablations first.
PRIORITY = ("layers1", "k3", "aggr_sum", "static", "layers2", "layers3", "class_scalar",
            "class_embedding", "pixel_boxes")


# --------------------------------------------------------------------------- configs
def epochs_of(model: str, epochs: Optional[int] = None) -> int:
    """The demo's epochs; the MapNets a third of their twin's (3 frames a tuple)."""
    from org_pyg.experiments.demo import EPOCHS

    if model in DEMO_TWIN:
        return max(1, (epochs or EPOCHS[DEMO_TWIN[model]]) // TUPLE_STEPS)
    return epochs or EPOCHS[model]


def batch_of(model: str) -> int:
    return max(1, BATCH // TUPLE_STEPS) if model in DEMO_TWIN else BATCH


def run_overrides(model: str, *, preset: str, seed: int, epochs: int, image_size: int,
                  backbone: str, out: str, data_root: str = "",
                  warm: Optional[Dict[str, str]] = None,
                  detections_root: Optional[str] = None,
                  train_seed: Optional[int] = None) -> List[str]:
    """The ``--set`` overrides of one run on the scene of ``seed``, trained with
    ``train_seed`` (default: ``seed``, as the demo does): those of
    :func:`org_pyg.experiments.demo.demo_config` (whose config they reproduce for the demo's
    models) with the demo's recipe (the MapNets: their twin's, plus
    :data:`MAPNET_RECIPE`), plus checkpoints for resuming and no DCRE; the graphs
    from ``detections_root`` (a detector's tree) when given."""
    from org_pyg.experiments.demo import (BACKBONE_LR, model_overrides, recipe_overrides,
                                          warm_overrides)

    # (``warm``: config key of WARM_START → the run folder it starts from)
    warm = warm if model in WARM_STARTED else None
    trained = "trained" if "model.image_weights" in (warm or {}) else "random"

    sets = ["dataset.name=synthetic", f"dataset.root={data_root}", f"dataset.scene={preset}",
            f"dataset.kwargs.seed={seed}", f"dataset.image_size={image_size}",
            "dataset.test_split=shifted", "dataset.val_split=in_distribution",
            f"epochs={epochs}", f"batch_size={batch_of(model)}",
            f"seed={seed if train_seed is None else train_seed}",
            f"optim.milestones=[{max(1, epochs // 2)}]",
            f"optim.backbone_lr={BACKBONE_LR[trained]}",
            f"output={out}", "val_every=0", f"checkpoint_every={max(1, epochs // 4)}",
            "progress=false", "log_every=50", "eval.batch_size=32", "eval.plot=false",
            "eval.dcre=false", "device=cpu"]
    sets += model_overrides(model, backbone, None)
    sets += recipe_overrides(DEMO_TWIN.get(model, model), epochs)
    if model in DEMO_TWIN:
        sets += list(MAPNET_RECIPE)
    if warm:
        sets += warm_overrides(warm)
    if detections_root:
        sets.append(f"dataset.kwargs.detections_root={detections_root}")
    return sets


def with_scene_seed(result: dict) -> dict:
    """``result`` with ``seed`` the scene's (``dataset.kwargs.seed`` of its config)
    and ``train_seed`` the training seed: the tables pair runs by scene, and a
    ``--set seed=N`` run (another training seed) keeps its scene. Results written
    before ``train_seed`` existed stored the training seed as ``seed``."""
    config = result.get("config") or {}
    scene = ((config.get("dataset") or {}).get("kwargs") or {}).get("seed", result["seed"])
    return {**result, "seed": int(scene), "train_seed": config.get("seed", result["seed"])}


def run_name(model: str, seed: int, train_seed: Optional[int] = None) -> str:
    """The run folder of ``model`` on the scene of ``seed`` trained with
    ``train_seed``: ``<model>-seed<s>`` for the scene's own seed (the demo's run),
    ``<model>-seed<s>-train<t>`` for another."""
    own = train_seed is None or train_seed == seed
    return f"{model}-seed{seed}" + ("" if own else f"-train{train_seed}")


def parse_train_seeds(spec: str, error) -> List[Optional[int]]:
    """``--train-seeds``: ``scene`` (``None``: each scene's own seed) or integers,
    comma-separated, in order, without repeats."""
    out: List[Optional[int]] = []
    for item in (t.strip() for t in spec.split(",")):
        if not item:
            continue
        try:
            seed = None if item == "scene" else int(item)
        except ValueError:
            error(f"--train-seeds: {item!r} is neither 'scene' nor an integer")
        if seed in out:
            error(f"--train-seeds: {item} is given twice")
        out.append(seed)
    if not out:
        error("--train-seeds: no seed given")
    return out


def scene_runs(seeds: Sequence[int], train_seeds: Sequence[Optional[int]]):
    """``(scene seed, training seed)`` of every run of a model, scene by scene; a
    listed training seed equal to the scene's is its own run, counted once."""
    pairs = []
    for s in seeds:
        for t in train_seeds:
            t = s if t is None else t
            if (s, t) not in pairs:
                pairs.append((s, t))
    return pairs


def _same_config(path: Path, config: dict) -> bool:
    """Whether ``path`` holds the result of ``config``, settings that do not change
    results (the run folder, logging, checkpoint frequency) aside."""
    from org_pyg.experiments.ablate import fingerprint

    if not path.is_file():
        return False
    if path.suffix == ".yaml":
        import yaml

        done = yaml.safe_load(path.read_text())
    else:
        done = json.loads(path.read_text()).get("config")
    return done is not None and fingerprint(done) == fingerprint(config)


def _write_json(path: Path, data: dict) -> None:
    from org_pyg._io import atomic_write_json

    atomic_write_json(path, data, indent=2, default=float)


# --------------------------------------------------------------------------- one run
def run_task(task: dict) -> dict:
    """Trains one run (resuming it when interrupted), or for an eval-only task
    takes the checkpoint of ``task["checkpoint_of"]``, and evaluates it on both test
    splits and (trained runs) the training split; returns (and writes to
    ``<dir>/result.json``) its summary."""
    import torch

    from org_pyg.eval.prediction import to_json
    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.train.checkpoint import LAST
    from org_pyg.train.config import config_to_dict, load_config
    from org_pyg.train.engine import train

    torch.set_num_threads(task["threads"])
    if task.get("kind") == DETECTOR_TASK:
        return train_detector_task(task)
    run_dir = Path(task["dir"])
    cfg = load_config(None, list(task["sets"]))
    config = config_to_dict(cfg)
    result_path = run_dir / "result.json"
    if _same_config(result_path, config):
        done = with_scene_seed(json.loads(result_path.read_text()))
        if task.get("code") and done.get("code") != task["code"]:
            print(f"[accuracy] {task['name']}: reusing the finished run, trained by other "
                  f"code (source {done.get('code') or 'not recorded'}, now {task['code']}); "
                  f"a new --out trains it again", flush=True)
        return done
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if task.get("checkpoint_of"):
        ckpt = Path(task["checkpoint_of"]) / "checkpoints" / LAST
        trained = {"epochs": None, "steps": None}
        splits = SPLITS
    else:
        ckpt = run_dir / "checkpoints" / LAST
        if ckpt.is_file() and not _same_config(run_dir / "config.yaml", config):
            raise ValueError(f"{run_dir} holds a checkpoint of another configuration; "
                             f"delete the folder to train this one")
        # the folder is this run's (checked above): one stopped before its first
        # checkpoint starts over
        trained = train(cfg, resume=True if ckpt.is_file() else None,
                        overwrite=not ckpt.is_file())
        splits = SPLITS + (cfg.dataset.train_split,)
    train_s = time.perf_counter() - t0
    evaluations = {s: evaluate(cfg, ckpt, split=s, progress=False, out_dir=run_dir / f"eval-{s}")
                   for s in splits}
    result = with_scene_seed({
              "name": task["name"], "model": cfg.model.name, "seed": cfg.seed,
              "config": config, "epochs": trained["epochs"], "steps": trained["steps"],
              "train_seconds": train_s if not task.get("checkpoint_of") else 0.0,
              "eval_seconds": time.perf_counter() - t0 - train_s,
              "splits": {s: to_json(e.overall.to_dict()) for s, e in evaluations.items()},
              "frames": {s: e.frames for s, e in evaluations.items()},
              "ms_per_frame": evaluations[SPLITS[0]].ms_per_frame,
              "code": task.get("code")})
    _write_json(result_path, result)
    print(f"[accuracy] {task['name']}: {trained['epochs']} epochs in {train_s:.0f} s; median "
          + ", ".join(f"{s} {result['splits'][s]['median_translation']:.3f} m / "
                      f"{result['splits'][s]['median_rotation']:.1f}°" for s in splits),
          flush=True)
    return result


def train_detector_task(task: dict) -> dict:
    """Trains (or reuses) the demo detector of one scene and detects its frames
    (:func:`org_pyg.experiments.demo_detector.ensure_detections`); returns its
    summary with ``detections_root``."""
    from org_pyg.experiments.demo_detector import ensure_detections

    prefix = f"[accuracy] seed {task['seed']}:"
    det_root, summary = ensure_detections(
        Path(task["root"]), SPLITS, task["overrides"], progress=False,
        log=lambda m, **kw: print(m.replace("[demo]", prefix), **kw))
    return dict(summary, detections_root=str(det_root))


def code_line(results: Dict[str, dict], code: str) -> str:
    """Which code trained the runs: the source digest of this invocation, and the
    finished runs, reused for their unchanged configuration, that other (or
    unrecorded) code trained."""
    other = sorted(name for name, r in results.items() if r.get("code") != code)
    text = f"Code: `org_pyg` source digest {code} (`org_pyg._source.source_digest`)"
    if not other:
        return text + "; every run listed was trained by it."
    return (text + f"; {len(other)} of the {len(results)} runs were trained by other or "
            f"unrecorded code and reused because their configuration is unchanged: "
            + ", ".join(f"`{n}`" for n in other) + " (a new `--out` trains them again).")


def epoch_seconds(run_dir: Path) -> Optional[float]:
    """Training seconds of a run from its ``metrics.jsonl``: the sum of its epochs'
    times, an epoch trained again after a resume counted once (its last time), so
    a resumed run is not reported by its last leg only; ``None`` without a log."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        return None
    last = {}
    for line in path.read_text().splitlines():
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            continue
        if e.get("event") == "epoch" and "seconds" in e:
            last[e["epoch"]] = float(e["seconds"])
    return sum(last.values()) if last else None


def run_all(tasks: List[dict], jobs: int, on_done=None) -> Dict[str, dict]:
    """Runs ``tasks`` (in list order, each once the tasks in its ``after`` are
    done), ``jobs`` at a time in spawned processes. A failed task is reported and
    its dependants are skipped; the others go on. Returns name → result."""
    results: Dict[str, dict] = {}
    failed: Dict[str, str] = {}
    pending = list(tasks)

    def ready(t):
        return all(a in results for a in t.get("after", ()))

    def blocked(t):
        return any(a in failed for a in t.get("after", ()))

    def finish(name, result=None, error=None):
        if error is None:
            results[name] = result
        else:
            failed[name] = error
            print(f"[accuracy] {name} FAILED: {error}", file=sys.stderr, flush=True)
        if on_done is not None:
            on_done(results, failed)

    if jobs <= 1:
        for t in pending:
            if blocked(t):
                finish(t["name"], error="skipped: a run it starts from failed")
                continue
            try:
                finish(t["name"], run_task(t))
            except Exception:  # noqa: BLE001  (reported, the others go on)
                finish(t["name"], error=traceback.format_exc(limit=3))
        return results
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                             initializer=worker_initializer,
                             initargs=(os.getpid(),)) as pool:
        running = {}
        while pending or running:
            for t in list(pending):
                if blocked(t):
                    pending.remove(t)
                    finish(t["name"], error="skipped: a run it starts from failed")
                elif len(running) < jobs and ready(t):
                    running[pool.submit(run_in_worker, run_task, t)] = t["name"]
                    pending.remove(t)
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                name = running.pop(fut)
                try:
                    finish(name, fut.result())
                except Exception:  # noqa: BLE001
                    finish(name, error="".join(traceback.format_exception_only(
                        type(fut.exception()), fut.exception())).strip())
    return results


# --------------------------------------------------------------------------- baselines
def baselines(cfg) -> Dict[str, Dict[str, dict]]:
    """The constant pose and the nearest training image of one scene:
    ``{row: {split: summary}}``."""
    import cv2
    import numpy as np

    from org_pyg.eval.metrics import constant_pose_errors, pose_errors, summarize
    from org_pyg.train.builders import build_dataset

    def thumbs(ds):
        out = []
        for i in range(len(ds)):
            grey = cv2.cvtColor(ds.read_image(i), cv2.COLOR_RGB2GRAY)
            x = cv2.resize(grey, THUMB, interpolation=cv2.INTER_AREA).astype(np.float64).ravel()
            out.append((x - x.mean()) / (x.std() + 1e-6))
        return np.stack(out)

    train = build_dataset(cfg, cfg.dataset.train_split, train=False)
    train_thumbs = thumbs(train)
    rows: Dict[str, Dict[str, dict]] = {CONSTANT: {}, NEAREST: {}}
    for split in SPLITS:
        ds = build_dataset(cfg, split, train=False)
        rows[CONSTANT][split] = summarize(constant_pose_errors(train.poses, ds.poses)).to_dict()
        d = ((thumbs(ds)[:, None, :] - train_thumbs[None, :, :]) ** 2).sum(-1)
        nearest = train.poses[d.argmin(1)]
        rows[NEAREST][split] = summarize(pose_errors(nearest, ds.poses)).to_dict()
    return rows


# --------------------------------------------------------------------------- tables
def _split_cells(runs: Sequence[dict], split: str) -> List[str]:
    return [mean_std([r["splits"][split]["median_translation"] for r in runs], 3),
            mean_std([r["splits"][split]["median_rotation"] for r in runs], 1)]


def _several_per_scene(results: Dict[str, List[dict]]) -> bool:
    """Whether some scene has runs of more than one training seed."""
    return any(len(runs) > len({r["seed"] for r in runs}) for runs in results.values())


def format_table(results: Dict[str, List[dict]], base: Dict[str, List[dict]]) -> str:
    """One row per model and baseline: both test splits' medians (mean ± std over
    the runs: one per scene, or several training seeds of each), the training
    split's median translation and the training time."""
    unit = "runs" if _several_per_scene(results) else "seeds"
    head = (f"| model | {unit} | " + " | ".join(f"{s} median t (m) | {s} median r (°)"
                                            for s in SPLITS)
            + " | train-split median t (m) | train (s) |")
    lines = [head, "|---|---:|" + "---:|" * (2 * len(SPLITS)) + "---:|---:|"]
    for model, runs in results.items():
        if not runs:
            lines.append(f"| {model} | 0 |" + " not run |" * (2 * len(SPLITS) + 2))
            continue
        cells = [c for s in SPLITS for c in _split_cells(runs, s)]
        own = mean_std([r["splits"]["train"]["median_translation"] for r in runs], 3)
        secs = statistics.mean(r["train_seconds"] for r in runs)
        lines.append(f"| {model} | {len(runs)} | " + " | ".join(cells)
                     + f" | {own} | {secs:.0f} |")
    for row, per_seed in base.items():
        cells = [c for s in SPLITS for c in _split_cells(per_seed, s)]
        lines.append(f"| {row} | {len(per_seed)} | " + " | ".join(cells) + " | – | 0 |")
    return "\n".join(lines)


def format_seeds(results: Dict[str, List[dict]], base: Dict[str, List[dict]],
                 seeds: Sequence[int]) -> str:
    """Every model and baseline: median translation per split and scene seed (the
    mean over the scene's runs where it has several training seeds)."""
    lines = ["| model | " + " | ".join(f"seed {s} {sp} t (m)" for s in seeds for sp in SPLITS)
             + " |", "|---|" + "---:|" * (len(seeds) * len(SPLITS))]
    for model, runs in list(results.items()) + list(base.items()):
        cells = []
        for s in seeds:
            own = [r["splits"] for r in runs if r["seed"] == s]
            cells += [f"{statistics.mean(o[sp]['median_translation'] for o in own):.3f}"
                      if own else "–" for sp in SPLITS]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def check_lines(results: Dict[str, List[dict]], base: Dict[str, List[dict]]) -> List[str]:
    """Counts over the runs (a scene's runs each against its baselines): which
    models beat the constant pose and the nearest image on each split (both medians
    lower), and where ORGPoseNet / ORGMapNet beat their image-only twin on median
    translation, paired run by run (same scene, same training seed)."""
    out = []
    unit = "run(s)" if _several_per_scene(results) else "seed(s)"
    const = {r["seed"]: r for r in base.get(CONSTANT, [])}
    near = {r["seed"]: r for r in base.get(NEAREST, [])}
    keys = ("median_translation", "median_rotation")

    def below(run, ref, split):
        return all(run["splits"][split][k] < ref["splits"][split][k] for k in keys)

    for model, runs in results.items():
        for split in SPLITS:
            paired = [r for r in runs if r["seed"] in const]
            if paired:
                n_c = sum(below(r, const[r["seed"]], split) for r in paired)
                n_n = sum(below(r, near[r["seed"]], split) for r in paired if r["seed"] in near)
                out.append(f"{model} on {split}: both medians below the constant pose's on "
                           f"{n_c} of {len(paired)} {unit}, below the nearest image's on "
                           f"{n_n} of {len(paired)}")
    for graph, image in (("orgposenet", "posenet"), ("orgmapnet", "mapnet")):
        g = {_run_key(r): r for r in results.get(graph, [])}
        i = {_run_key(r): r for r in results.get(image, [])}
        common = [key for key in g if key in i]  # in the runs' order
        for split in SPLITS:
            if not common:
                continue
            ratios = {key: g[key]["splits"][split]["median_translation"]
                      / i[key]["splits"][split]["median_translation"] for key in common}
            below = f"below 1 on {sum(x < 1 for x in ratios.values())} of {len(ratios)}"
            scenes = list(dict.fromkeys(s for s, _ in common))
            if len(scenes) == len(common):  # one run per scene
                out.append(f"{graph} / {image} median translation on {split}: "
                           + ", ".join(f"{x:.2f}" for x in ratios.values())
                           + f" (seeds {', '.join(map(str, scenes))}; {below})")
                continue
            per_scene = []
            for s in scenes:
                own = [(t, x) for (s_, t), x in ratios.items() if s_ == s]
                per_scene.append(f"seed {s}: " + ", ".join(f"{x:.2f}" for _, x in own)
                                 + f" (training seeds {', '.join(str(t) for t, _ in own)}; "
                                 f"mean {statistics.mean(x for _, x in own):.2f})")
            out.append(f"{graph} / {image} median translation on {split}: "
                       + "; ".join(per_scene) + f"; {below} runs, mean "
                       f"{statistics.mean(ratios.values()):.2f}")
    return out


def _run_key(result: dict):
    """``(scene seed, training seed)`` of a run's result."""
    return result["seed"], result.get("train_seed", result["seed"])


def graphs_line(source: str, detectors: Dict[int, dict]) -> str:
    """Where the graphs come from; for the detector, its AP50 and box counts per seed."""
    if source == "oracle":
        return ("Graphs: oracle: the renderer's visible-object boxes with simulated "
                "jitter, misses and false positives, the same on every split (not a "
                "detector).")
    lines = ["Graphs: detector: FCOS trained on each scene's training frames (the "
             "`train-detector` defaults of `org-pyg demo`), its detections on every split "
             "at the score threshold of the best F1 on the training frames; AP from "
             "pycocotools at score 0.05.", "",
             "| seed | threshold | in_distribution AP50 | shifted AP50 | detections / "
             "objects per frame, in_distribution | shifted |",
             "|---:|---:|---:|---:|---:|---:|"]
    for seed, det in sorted(detectors.items()):
        sp = det["splits"]
        ap50 = ["n/a" if sp[s]["ap50"] is None else f"{sp[s]['ap50']:.3f}" for s in SPLITS]
        counts = [f"{sp[s]['detections_per_frame']:.1f} / {sp[s]['objects_per_frame']:.1f}"
                  for s in SPLITS]
        lines.append(f"| {seed} | {det['score_threshold']['value']:.3f} | {ap50[0]} | "
                     f"{ap50[1]} | {counts[0]} | {counts[1]} |")
    return "\n".join(lines)


def ablation_table(cells, results: Dict[str, dict], tasks: Dict[str, str],
                   cell_list: bool = True) -> str:
    """One row per cell: both test splits' medians and the change of the median
    translation against the base, beside the direction Table IV reports."""
    base = results.get("base")
    head = ("| group | configuration | cell | " + " | ".join(
        f"{s} median t (m) / r (°)" for s in SPLITS)
            + " | Δ t vs base (" + " / ".join(SPLITS) + ") | paper (Table IV): error | "
              "ours: error | agrees |")
    lines = [head, "|---|---|---|" + "---|" * len(SPLITS) + "---|---|---|---|"]
    previous = None
    for c in cells:
        group = c.group if c.group != previous else ""
        previous = c.group
        r = results.get(c.name)
        paper = PAPER.get(c.name, "not ablated")
        if r is None:
            lines.append(f"| {group} | {c.label} | `{c.name}` |" + " not run |" * len(SPLITS)
                         + f" – | {paper} | – | – |")
            continue
        vals = [f"{r['splits'][s]['median_translation']:.3f} / "
                f"{r['splits'][s]['median_rotation']:.1f}" for s in SPLITS]
        if c.name == "base" or base is None:
            delta, ours, agree = "–", "–", "–"
        else:
            d = [r["splits"][s]["median_translation"] / base["splits"][s]["median_translation"]
                 - 1 for s in SPLITS]
            delta = " / ".join(f"{100 * x:+.0f} %" for x in d)
            dirs = ["higher" if x > 0 else "lower" for x in d]
            ours = " / ".join(dirs)
            agree = "–" if paper not in ("higher", "lower") else " / ".join(
                "yes" if x == paper else "no" for x in dirs)
        lines.append(f"| {group} | {c.label} | `{c.name}` | " + " | ".join(vals)
                     + f" | {delta} | {paper} | {ours} | {agree} |")
    if not cell_list:
        return "\n".join(lines)
    lines += ["", "Cells (each on top of the seed-0 ORGPoseNet of the main table):", ""]
    for c in cells:
        sets = ", ".join(f"`{o}`" for o in c.overrides) or "no overrides"
        lines.append(f"- `{c.name}` ({tasks.get(c.name, '')}): {sets}")
    return "\n".join(lines)


def parse_model_sets(specs: Sequence[str], error) -> Dict[str, List[str]]:
    """``--set MODELS:KEY=VALUE`` → ``{model: [KEY=VALUE, ...]}``; ``error`` reports
    a malformed one (argparse's ``error``)."""
    out: Dict[str, List[str]] = {}
    for spec in specs:
        names, sep, setting = spec.partition(":")
        chosen = [m.strip() for m in names.split(",") if m.strip()]
        unknown = sorted(set(chosen) - set(MODELS))
        if not sep or "=" not in setting or not chosen or unknown:
            error(f"--set {spec!r}: expected MODELS:KEY=VALUE with MODELS from "
                  f"{list(MODELS)}, e.g. orgposenet:model.freeze_trunk=layer3"
                  + (f" (unknown {unknown})" if unknown else ""))
        for m in chosen:
            out.setdefault(m, []).append(setting)
    return out


# --------------------------------------------------------------------------- main
def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small", choices=("tiny", "small", "full"))
    p.add_argument("--seeds", default="0,1,2", help="comma-separated scene and training seeds")
    p.add_argument("--train-seeds", default="scene",
                   help="comma-separated training seeds of every scene: 'scene' (the scene's "
                        "own seed, as in the demo) or integers, e.g. scene,100,200")
    p.add_argument("--models", default=",".join(MODELS),
                   help="comma-separated models (default: all of " + ", ".join(MODELS) + ")")
    p.add_argument("--epochs", type=int, default=None,
                   help="epochs of the single-frame models, a third of them for the "
                        "MapNets (default: the demo's, posenet / orgposenet 30, orgonly 60)")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--backbone", default="resnet18", choices=("resnet18", "resnet34"))
    p.add_argument("--jobs", type=int, default=2, help="runs at a time, one process each")
    p.add_argument("--threads", type=int, default=1, help="torch threads per process")
    p.add_argument("--detections", default="detector", choices=tuple(SECTIONS),
                   help="the graphs' source: detector (default; FCOS trained on each "
                        "scene's training frames, as in org-pyg demo) or oracle (the "
                        "renderer's noisy boxes)")
    p.add_argument("--detector-set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a train-detector setting (repeatable)")
    p.add_argument("--set", action="append", default=[], dest="model_sets",
                   metavar="MODELS:KEY=VALUE",
                   help="override a setting of the listed models' runs after the recipe, "
                        "e.g. orgonly,orgposenet:augment.keep_ratio=0.6 (repeatable; the "
                        "runs are another configuration: give them their own --out)")
    p.add_argument("--out", default="runs/bench/synthetic_accuracy",
                   help="runs go to <out>/<detections>")
    p.add_argument("--data-root", default="", help="scene folder (default: the cache)")
    p.add_argument("--no-ablation", action="store_true", help="skip the ablation grid")
    p.add_argument("--cells", default=None,
                   help="ablation cells to run (default: all; the base cell always)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: tiny preset, 1 epoch, 1 seed, 32 px, two ablation cells")
    p.add_argument("--report-only", action="store_true",
                   help="train nothing: write the tables of the runs finished so far (e.g. "
                        "of an interrupted benchmark)")
    p.add_argument("--write", default=None, metavar="FILE",
                   help="write the section into this Markdown file (after every run)")
    args = p.parse_args(argv)
    if args.quick:
        args.preset, args.seeds, args.epochs, args.image_size = "tiny", "0", 1, 32
        args.cells = args.cells or "k3,keep0.6"
    keep_freed_memory()  # as org-pyg does for its commands (org_pyg/train/malloc.py)
    import org_pyg  # noqa: F401
    from org_pyg.experiments.ablate import default_grid, select_cells
    from org_pyg.train.builders import ensure_synthetic
    from org_pyg.train.config import load_config

    models = [m.strip() for m in args.models.split(",") if m.strip()]
    unknown = sorted(set(models) - set(MODELS))
    if unknown or not models:
        p.error(f"--models: unknown {unknown}; choose from {list(MODELS)}")
    for m in [m for m in models if m in WARM_STARTED]:
        models += [d for d in ("orgonly", WARM_STARTED[m]) if d not in models]  # its donors
    models = [m for m in MODELS if m in models]
    model_sets = parse_model_sets(args.model_sets, p.error)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    train_seeds = parse_train_seeds(args.train_seeds, p.error)
    grid = scene_runs(seeds, train_seeds)  # (scene, training seed) of every main run
    out = Path(args.out) / args.detections
    section_name = SECTIONS[args.detections]
    t_start = time.perf_counter()

    # the scenes, and their detectors (cached beside each scene)
    scene_roots, detectors, det_roots = {}, {}, {}
    for s in seeds:
        cfg = load_config(None, run_overrides(models[0], preset=args.preset, seed=s, epochs=1,
                                              image_size=args.image_size,
                                              backbone=args.backbone, out=str(out / "scene"),
                                              data_root=args.data_root))
        scene_roots[s], _ = ensure_synthetic(cfg.dataset, progress=False)
        print(f"[accuracy] scene seed {s}: {scene_roots[s]}", flush=True)
        if args.detections == "detector":  # its folder now, its training in the pool
            from org_pyg.experiments.demo_detector import detector_run

            det_roots[s], cached = detector_run(scene_roots[s], args.detector_set)
            if cached:
                detectors[s] = train_detector_task({"seed": s, "root": str(scene_roots[s]),
                                                    "overrides": args.detector_set})

    def run_dir(name: str) -> str:
        return str(out / "runs" / name)

    def sets_of(model: str, seed: int, out_dir: str, extra: Sequence[str] = (),
                warm: Optional[Dict[str, str]] = None,
                train_seed: Optional[int] = None) -> List[str]:
        det = det_roots.get(seed)
        return run_overrides(model, preset=args.preset, seed=seed,
                             epochs=epochs_of(model, args.epochs), image_size=args.image_size,
                             backbone=args.backbone, out=out_dir, data_root=args.data_root,
                             warm=warm, detections_root=det and str(det),
                             train_seed=train_seed) + \
            model_sets.get(model, []) + list(extra)

    def warm_start(model: str, seed: int, graph_run: Optional[str] = None,
                   train_seed: Optional[int] = None):
        """``(runs it waits for, warm)``: ``model`` of ``seed`` (trained with
        ``train_seed``) starts from the graph branch of ``graph_run`` (default: the
        ORGOnly of the same scene and training seed) and its image twin's trunk."""
        if model not in WARM_STARTED:
            return [], None
        graph_run = graph_run or run_name("orgonly", seed, train_seed)
        image_run = run_name(WARM_STARTED[model], seed, train_seed)
        return [graph_run, image_run], {"model.graph_weights": run_dir(graph_run),
                                        "model.image_weights": run_dir(image_run)}

    code = source_digest()

    def task(name, model, seed, out_dir, extra=(), after=(), warm=None, train_seed=None,
             **kw):
        return {"name": name, "dir": out_dir, "threads": args.threads, "code": code,
                "sets": sets_of(model, seed, out_dir, extra, warm, train_seed),
                "after": list(after), "model": model, "seed": seed, **kw}

    # the detectors not trained yet, first: each seed's graph runs wait for its own,
    # the image models train beside them
    tasks: List[dict] = [
        {"name": f"detector-seed{s}", "kind": DETECTOR_TASK, "seed": s, "after": [],
         "root": str(scene_roots[s]), "overrides": list(args.detector_set),
         "threads": args.threads}
        for s in seeds if s in det_roots and s not in detectors]
    detector_tasks = {t["seed"]: t["name"] for t in tasks}

    # the main table: scene by scene and training seed by training seed, ORGOnly
    # first (the warm starts wait for it and for their image twin)
    for s, t in grid:
        for m in sorted(models, key=lambda m: 0 if m == "orgonly" else 1):
            after, warm = warm_start(m, s, train_seed=t)
            if s in detector_tasks and kind_of(m).takes_graphs:
                after = after + [detector_tasks[s]]
            name = run_name(m, s, t)
            tasks.append(task(name, m, s, run_dir(name), after=after, warm=warm,
                              train_seed=t))
    main_names = {t["name"] for t in tasks}

    # the ablation grid on the seed-0 ORGPoseNet
    s0, t0 = grid[0]  # the first scene, with its first training seed
    cells, cell_task, cell_kind, only_task = [], {}, {}, {}
    if not args.no_ablation:
        base_run, base_only = run_name("orgposenet", s0, t0), run_name("orgonly", s0, t0)
        image_run = run_name("posenet", s0, t0)
        base_cfg = load_config(None, sets_of("orgposenet", s0, run_dir(base_run),
                                             warm=warm_start("orgposenet", s0, train_seed=t0)[1],
                                             train_seed=t0))
        chosen = [c.strip() for c in args.cells.split(",") if c.strip()] if args.cells else None
        cells = select_cells(default_grid(base_cfg), chosen)
        if base_run not in main_names:
            p.error("the ablation grid starts from the main table's orgposenet: "
                    "include orgposenet in --models or pass --no-ablation")
        graph_cells = []
        for c in cells:
            if c.name == "base":
                cell_task[c.name], cell_kind[c.name] = base_run, f"the main table's {base_run}"
                only_task[c.name] = base_only
            elif c.name == "layers0":
                if image_run not in main_names:
                    continue
                cell_task[c.name] = image_run
                cell_kind[c.name] = f"the main table's {image_run}"
            elif c.test_only:
                for model, run, names in (("orgposenet", base_run, cell_task),
                                          ("orgonly", base_only, only_task)):
                    name = f"ablation-{c.name}" + ("-orgonly" if model == "orgonly" else "")
                    folder = out / "ablation" / c.name / (model if model == "orgonly" else "")
                    tasks.append(task(name, model, s0, str(folder), extra=c.overrides,
                                      after=[run], warm=warm_start(model, s0, train_seed=t0)[1],
                                      checkpoint_of=run_dir(run), train_seed=t0))
                    names[c.name] = name
                cell_kind[c.name] = f"test time only: evaluates {base_run} and {base_only}"
            else:
                graph_cells.append(c)
        # every cell's ORGOnly first (cheap: the whole grid on the graph branch), then
        # the cells' ORGPoseNets in PRIORITY order
        graph_cells.sort(key=lambda c: PRIORITY.index(c.name) if c.name in PRIORITY
                         else len(PRIORITY))
        for c in graph_cells:
            only_dir = str(out / "ablation" / c.name / "orgonly")
            tasks.append(task(f"ablation-{c.name}-orgonly", "orgonly", s0, only_dir,
                              extra=c.overrides, train_seed=t0))
            only_task[c.name] = f"ablation-{c.name}-orgonly"
        for c in graph_cells:
            only = f"ablation-{c.name}-orgonly"
            after, warm = warm_start("orgposenet", s0, train_seed=t0)
            warm["model.graph_weights"] = str(out / "ablation" / c.name / "orgonly")
            tasks.append(task(f"ablation-{c.name}", "orgposenet", s0,
                              str(out / "ablation" / c.name / "orgposenet"), extra=c.overrides,
                              after=[only, after[1]], warm=warm, train_seed=t0))
            cell_task[c.name] = f"ablation-{c.name}"
            cell_kind[c.name] = "trains its own ORGOnly, then ORGPoseNet from it"

    # the scenes and the baselines (cheap; in this process)
    base_rows: Dict[str, List[dict]] = {CONSTANT: [], NEAREST: []}
    frames = {}
    for s in seeds:
        cfg = load_config(None, sets_of(models[0], s, run_dir("scene")))
        for row, per_split in baselines(cfg).items():
            base_rows[row].append({"seed": s, "splits": per_split})
        if not frames:
            from org_pyg.train.builders import build_dataset

            frames = {sp: len(build_dataset(cfg, sp, train=False))
                      for sp in ("train",) + SPLITS}

    # the command of the benchmark: a --report-only rewrite says so in the text
    cmd = " ".join(a for a in (argv if argv is not None else sys.argv[1:])
                   if a != "--report-only")
    machine_line = None

    dirs = {t["name"]: t["dir"] for t in tasks if "dir" in t}

    def render(results: Dict[str, dict], failed: Dict[str, str]) -> str:
        trained_detectors = {t["seed"]: results[t["name"]] for t in tasks
                             if t.get("kind") == DETECTOR_TASK and t["name"] in results}
        results = {n: r for n, r in results.items() if n in dirs}
        results = {n: {**r, "train_seconds": epoch_seconds(Path(dirs[n])) or r["train_seconds"]}
                   if r.get("train_seconds") else r for n, r in results.items()}
        per_model = {m: [results[run_name(m, s, t)] for s, t in grid
                         if run_name(m, s, t) in results] for m in models}
        wall = time.perf_counter() - t_start
        trained = [r for r in results.values() if r.get("train_seconds")]
        cpu_minutes = sum(r["train_seconds"] + r.get("eval_seconds", 0.0)
                          for r in results.values()) / 60
        epochs = ", ".join(f"{m} {epochs_of(m, args.epochs)}" for m in models)
        title = "Accuracy on the synthetic benchmark" + (
            ", detector graphs" if args.detections == "detector" else "")
        body = [header(title, "synthetic_accuracy.py", cmd, machine_line),
                "",
                f"Synthetic `{args.preset}` preset, one scene per seed ({', '.join(map(str, seeds))}; "
                + (f"the seed sets scene and training, as in `org-pyg demo --seed`): "
                   if train_seeds == [None] else
                   f"each trained with the training seeds {args.train_seeds} (`scene`: the "
                   f"scene's own, as in `org-pyg demo --seed`), {len(grid)} runs of each "
                   f"model): ") +
                f"{frames['train']} training, {frames['in_distribution']} in-distribution and "
                f"{frames['shifted']} appearance-shifted test frames per scene. The demo's "
                f"recipe (`org_pyg.experiments.demo.RECIPE`, `GRAPH_RECIPE` for the graph models, "
                f"`FUSION_RECIPE` with the warm start from the seed's ORGOnly and image "
                f"twin for ORGPoseNet and ORGMapNet); {args.backbone} from random weights at a "
                f"{args.image_size} px short side; epochs {epochs} (batch {BATCH} frames, "
                f"the MapNets {batch_of('mapnet')} tuples of {TUPLE_STEPS} frames: the same "
                f"frames seen). {args.jobs} run(s) at a time with {args.threads} thread(s) "
                f"each; {len(results)} of {len(dirs)} runs finished, "
                f"{cpu_minutes:.0f} process-minutes of training and evaluation "
                f"(this invocation: {wall / 60:.0f} min; finished runs are reused). "
                "Medians are the mean over the runs ± their standard deviation; the "
                "training seconds (the sum of the epochs' times in each run's `metrics.jsonl`, "
                "so a resumed run counts every epoch once) are indicative: the machine is "
                "shared. " + code_line(results, code)
                + (" Written with `--report-only` from the finished runs (a run not "
                   "finished is marked `not run`)."
                   if args.report_only else ""),
                "", graphs_line(args.detections, {**detectors, **trained_detectors}), "",
                format_table(per_model, base_rows), "",
                "Per seed (median translation, m" + (
                    ", the mean over the scene's training seeds" if len(grid) > len(seeds)
                    else "") + "):", "",
                format_seeds(per_model, base_rows, seeds), "", "Checks:", ""]
        body += [f"- {line}" for line in check_lines(per_model, base_rows)]
        if cells:
            abl = {c.name: results[cell_task[c.name]] for c in cells
                   if cell_task.get(c.name) in results}
            body += ["", f"### Ablation grid on ORGPoseNet (seed {s0})", "",
                     ablation_table(cells, abl, cell_kind)]
            only = {c.name: results[only_task[c.name]] for c in cells
                    if only_task.get(c.name) in results}
            body += ["", f"### The same cells on ORGOnly (seed {s0})", "",
                     "The ORGOnly each cell's ORGPoseNet starts from (the base: the main "
                     f"table's {run_name('orgonly', s0, t0)}; the keep ratios evaluate it).", "",
                     ablation_table([c for c in cells if c.name in only_task], only,
                                    {}, cell_list=False)]
        if failed:
            body += ["", "Runs that failed: " + ", ".join(f"`{n}`" for n in sorted(failed))]
        del trained
        return "\n".join(body)

    from common import machine

    machine_line = machine()

    def on_done(results, failed):
        if args.write:
            write_section(Path(args.write), render(results, failed), section_name)

    if args.report_only:
        results = {}
        for t in [t for t in tasks if "dir" in t]:  # a detector is read when cached
            path = Path(t["dir"]) / "result.json"
            from org_pyg.train.config import config_to_dict

            if _same_config(path, config_to_dict(load_config(None, t["sets"]))):
                results[t["name"]] = with_scene_seed(json.loads(path.read_text()))
        text = render(results, {})
    else:
        results = run_all(tasks, args.jobs, on_done)
        failed = {t["name"] for t in tasks} - set(results)
        text = render(results, {n: "" for n in failed})
    print(text)
    if args.write:
        write_section(Path(args.write), text, section_name)
        print(f"[accuracy] wrote section '{section_name}' of {args.write}")
    print(f"[accuracy] wall {time.perf_counter() - t_start:.0f} s", flush=True)
    return 0 if args.report_only or not failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
