r"""The detector of ``org-pyg demo --detections detector``: an FCOS detector
(:func:`~org_pyg.train.detector.train_detector`, the defaults of
``org-pyg train-detector``) trained on the static-class boxes of the scene's
training frames (``train.coco.json``), run on every frame of every split, its
detections written as ``.npz`` files into a tree of their own that mirrors the
build (the renderer's files beside the images stay as they are), and measured
(COCO AP, AP50) on the two test splits. The score threshold of the graphs'
detections is chosen on the training frames: the one of the best F1 at IoU 0.5
(:func:`~org_pyg.detect.coco.best_f1_threshold`), so the graphs hold what the
detector finds reliably and few of its guesses; the test splits play no part.

Everything lives beside the scene build, in ``<build>/detector/<fingerprint>/``
(``detector.pt`` and the training run, ``detections/``, ``detections.json``), the
fingerprint being that of the detector's configuration; a finished folder is
reused.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Dict, Sequence, Tuple

from .._io import atomic_write_json

#: The detector folders of a build: ``<build>/detector/<fingerprint>/``.
DETECTOR_DIR = "detector"
#: Written once the detector is trained, its threshold chosen, every frame detected
#: and the detector measured.
SUMMARY_FILE = "detections.json"
#: Written once the training has finished.
TRAINED_FILE = "trained.json"
#: Score threshold of the AP measurement (that of ``org-pyg eval-detector``).
AP_SCORE_THRESHOLD = 0.05
#: Version of what builds a detector beyond its settings; a new one trains anew
#: (2: the box-side outputs start at a positive bias, see org_pyg.detect.model).
RECIPE = 2
#: The configuration keys that do not change the detector (left out of the fingerprint).
NOT_FINGERPRINTED = ("data", "output", "progress", "threads", "num_workers", "device",
                     "log_every", "checkpoint_every", "val_every")


def detector_config(root: Path, overrides: Sequence[str] = (), progress: bool = True):
    """The :class:`~org_pyg.train.detector_config.DetectorConfig` of the demo's
    detector of the build at ``root``: ``train-detector``'s defaults and
    ``overrides`` (``key=value``), trained on ``train.coco.json``."""
    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.train.detector_config import load_detector_config

    cfg = load_detector_config(None, list(overrides))
    cfg.data.images = str(Path(root) / SCENE)
    cfg.data.annotations = str(coco_path(root, "train"))
    cfg.progress = progress
    return cfg


#: Settings added after detectors were first cached, with the value that trains
#: the detector as before: left out of the fingerprint at that value, so a detector
#: cached earlier is still found (section → key → value).
ADDED_SINCE = {"augment": {"color_cast": 0.0}}


def fingerprint(cfg) -> str:
    """12 hex digits of the settings that make the detector what it is (and of
    :data:`RECIPE`)."""
    from org_pyg.train.config import config_to_dict

    d = {k: v for k, v in config_to_dict(cfg).items() if k not in NOT_FINGERPRINTED}
    for section, added in ADDED_SINCE.items():
        d[section] = {k: v for k, v in d[section].items()
                      if not (k in added and v == added[k])}
    d["recipe"] = RECIPE
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def detector_run(root: Path, overrides: Sequence[str] = ()) -> Tuple[Path, bool]:
    """``(detections root, cached)`` of the demo's detector of the build at ``root``
    with ``overrides``: the folder :func:`ensure_detections` writes its detections
    into, and whether they are written already (nothing to train or detect).
    Raises :class:`~org_pyg.train.config.ConfigError` for a bad override."""
    run_dir = _run_dir(root, detector_config(root, overrides, False))
    return run_dir / "detections", (run_dir / SUMMARY_FILE).is_file()


def _run_dir(root: Path, cfg) -> Path:
    """The cache folder of the detector ``cfg`` of the build at ``root``."""
    return Path(root) / DETECTOR_DIR / fingerprint(cfg)


def ensure_detections(root: Path, splits: Sequence[str], overrides: Sequence[str] = (),
                      progress: bool = True, log=print,
                      trainer_hook=None) -> Tuple[Path, Dict]:
    """Trains the demo's detector of the build at ``root`` (or reuses it), writes its
    detections of every frame and measures it on ``splits``. ``trainer_hook``, if
    given, is called with the :class:`~org_pyg.train.detector.DetectorTrainer`
    before it trains and returns its ``on_step`` hook (or None).

    Returns:
        ``(detections root, summary)``: the folder whose tree mirrors ``root`` (the
        ``dataset.kwargs.detections_root`` of the graph models) and
        ``{"backbone", "input_size", "train_seconds", "epochs", "steps", "weights",
        "reused", "score_threshold": {"value", "f1", "precision", "recall",
        "chosen_on"}, "splits": {split: {"ap", "ap50", "detections_per_frame",
        "objects_per_frame", "found_per_frame", "missed_per_frame", "false_per_frame",
        "frames"}}}`` (the last three: at the graphs' threshold, as
        :func:`~org_pyg.detect.coco.detection_errors` counts them; absent from a
        detector cached before they were measured).
    """
    from org_pyg.train.detector import WEIGHTS_FILE, DetectorTrainer

    root = Path(root)
    cfg = detector_config(root, overrides, progress)
    run_dir = _run_dir(root, cfg)
    out = run_dir / "detections"
    summary_path = run_dir / SUMMARY_FILE
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        log(f"[demo] detector: reusing {run_dir / WEIGHTS_FILE} (trained in "
            f"{summary['train_seconds']:.0f} s) and its detections under {out}")
        return out, dict(summary, reused=True)

    trained_path = run_dir / TRAINED_FILE
    if not trained_path.is_file():
        cfg.output = str(run_dir)
        log(f"[demo] detector: training FCOS ({cfg.model.backbone}, FPN {cfg.model.fpn_channels}"
            f" ch P{cfg.model.min_level}-P{cfg.model.max_level}, input "
            f"{cfg.model.max_size}x{cfg.model.min_size}, {cfg.epochs} epochs, batch "
            f"{cfg.batch_size}) on {cfg.data.annotations} into {run_dir} ...", flush=True)
        t0 = time.perf_counter()
        trainer = DetectorTrainer(cfg, overwrite=True)
        if trainer_hook is not None:
            trainer.on_step = trainer_hook(trainer)
        result = trainer.fit()
        atomic_write_json(trained_path, {"train_seconds": time.perf_counter() - t0,
                                         "epochs": result["epochs"],
                                         "steps": result["steps"]})
    trained = json.loads(trained_path.read_text())
    log(f"[demo] detector: trained in {trained['train_seconds']:.0f} s "
        f"({trained['steps']} steps)", flush=True)
    measured = measure(run_dir / WEIGHTS_FILE, root, out, splits, progress, log)
    summary = {"backbone": cfg.model.backbone,
               "input_size": [cfg.model.max_size, cfg.model.min_size],
               **trained, "weights": str(run_dir / WEIGHTS_FILE),
               "detections_root": str(out),
               "score_threshold": measured.pop("score_threshold"), "splits": measured}
    atomic_write_json(summary_path, summary, indent=2)
    return out, dict(summary, reused=False)


def measure(weights: Path, root: Path, out: Path, splits: Sequence[str], progress: bool,
            log=print) -> Dict[str, dict]:
    """Detects every frame of the build at ``root`` once, at
    :data:`AP_SCORE_THRESHOLD`; chooses the graphs' score threshold on the training
    frames (best F1); writes the detections above it under ``out`` (mirroring
    ``root``); and measures each split: AP and AP50 (pycocotools, from all the
    detections) against ``<split>.coco.json``, the detections per frame written and
    the static objects per frame. The result holds ``"score_threshold": {"value",
    "f1", "precision", "recall", "chosen_on"}`` besides the splits."""
    import numpy as np

    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.data.detections import save_npz
    from org_pyg.detect.coco import (best_f1_threshold, coco_evaluate, detection_errors,
                                     detection_results, detections_by_id, read_coco)
    from org_pyg.detect.fcos import FCOSDetector, find_images, output_path

    scoring = FCOSDetector(weights, batch_size=16, device="cpu",
                           score_threshold=AP_SCORE_THRESHOLD)
    frames = find_images(root, "*.color.png")
    log(f"[demo] detector: detecting all {len(frames)} frames at score "
        f"{AP_SCORE_THRESHOLD} ...", flush=True)
    found = dict(scoring.detect_files(frames, progress=progress))
    names = scoring.class_names

    def results(coco, min_score=None):
        dets = detections_by_id(coco, found)
        if min_score is not None:
            dets = {i: d.above(min_score) for i, d in dets.items()}
        return dets, detection_results(coco, dets, names)

    train = read_coco(coco_path(root, "train"), root / SCENE)
    choice = best_f1_threshold(train, results(train)[1])
    chosen = choice["score_threshold"] is not None
    threshold = (choice["score_threshold"] if chosen
                 else FCOSDetector(weights, device="cpu").score_threshold)
    log(f"[demo] detector: score threshold {threshold:.3f} ("
        + (f"{len(train)} training frames: F1 {choice['f1']:.3f}, precision "
           f"{choice['precision']:.3f}, recall {choice['recall']:.3f} at IoU 0.5" if chosen
           else "its default: no detection on the training frames is right")
        + f"); writing the detections above it into {out}", flush=True)
    for path, det in found.items():
        save_npz(output_path(path, root, out), det.above(threshold))
    result = {"score_threshold": {
        "value": threshold, "f1": choice["f1"], "precision": choice["precision"],
        "recall": choice["recall"], "chosen_on": "train" if chosen else "default"}}
    for split in splits:
        coco = read_coco(coco_path(root, split), root / SCENE)
        entries = results(coco)[1]
        report = coco_evaluate(coco, entries)
        errors = detection_errors(coco, entries, threshold)
        kept = results(coco, threshold)[0]
        counts = [len(kept[im.id]) if im.id in kept else 0 for im in coco.images]
        result[split] = {"ap": report["AP"], "ap50": report["AP50"],
                         "detections_per_frame": float(np.mean(counts)),
                         "objects_per_frame": float(np.mean([len(im.labels)
                                                             for im in coco.images])),
                         "found_per_frame": errors["true_positives_per_frame"],
                         "missed_per_frame": errors["missed_per_frame"],
                         "false_per_frame": errors["false_positives_per_frame"],
                         "frames": len(coco.images)}
        r = result[split]
        ap, ap50 = (("n/a" if v is None else f"{v:.3f}") for v in (r["ap"], r["ap50"]))
        log(f"[demo] detector on {split}: AP {ap}, AP50 {ap50}, "
            f"{r['detections_per_frame']:.1f} detections / frame for "
            f"{r['objects_per_frame']:.1f} static objects ({r['found_per_frame']:.1f} found, "
            f"{r['missed_per_frame']:.1f} missed, {r['false_per_frame']:.1f} false)",
            flush=True)
    return result
