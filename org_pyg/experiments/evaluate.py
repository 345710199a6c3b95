r"""Evaluation from a configuration: the model of a
:class:`~org_pyg.train.config.TrainConfig` with a checkpoint's weights, run over a
split of its dataset (prepared exactly as in training, minus augmentation), and the
report written (``org-pyg eval``).

``org-pyg eval --config FILE --checkpoint CKPT [--split test]`` writes, into
``<run>/eval-<split>/`` unless ``--out`` says otherwise:

* ``metrics.json``: ``{"overall": summary, "sequences": {name: summary}, "frames",
  "ms_per_frame", "ms_per_frame_total", "fps", "units", ...}`` with the summaries of
  :func:`org_pyg.eval.metrics.summarize` (median / mean errors in metres and
  degrees, accuracy fractions); ``units`` is ``"metres"``, or ``"model units"`` for
  a COLMAP scene without a scale, whose translation errors are in those units;
* ``errors.json``: one record per frame: sequence, image, translation error (m),
  rotation error (°), predicted and true camera centre and quaternion, and its DCRE
  (``null`` without depth);
* ``trajectory.png``: predicted vs true camera centres (top view), coloured by error.

DCRE (:mod:`org_pyg.eval.depth`) is reported whenever the split's frames have depth
images (``eval.dcre``, on by default; ``--no-dcre`` turns it off).
"""
from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path
from typing import Any, Dict, Optional, Union

import numpy as np
import torch

from ..eval.depth import dcre_report, frame_dcre
from ..eval.prediction import Evaluation, evaluate_predictions, predict, write_report
from ..train.builders import build_dataset, build_model_from_config
from ..train.checkpoint import (PREV, CheckpointError, check_training_state, find_checkpoint,
                                load_checkpoint, load_weights)
from ..train.runs import config_for_checkpoint
from ..train.ddp import resolve_device

__all__ = ["evaluate", "load_trained_model", "read_checkpoint", "run_folder",
           "dataset_as_trained", "stored_normalisation", "NormalisationWarning"]

PathLike = Union[str, os.PathLike]


def run_folder(checkpoint: Path) -> Path:
    """The run folder of a checkpoint file (the folder above ``checkpoints/``)."""
    checkpoint = Path(checkpoint)
    parent = checkpoint.parent
    return parent.parent if parent.name == "checkpoints" else parent


def read_checkpoint(cfg, checkpoint: PathLike):
    """``(cfg, state)``: the checkpoint's contents and the configuration to use it with,
    ``cfg`` with the checkpoint's architecture where ``cfg`` sets none
    (:func:`~org_pyg.train.runs.config_for_checkpoint`).

    Raises:
        CheckpointError: for an unreadable file, naming ``prev.pt`` when it is there.
        ConfigError: when ``cfg`` sets an architecture the checkpoint was not
            trained with, naming both.
    """
    path = Path(checkpoint)
    try:
        state = check_training_state(load_checkpoint(path), path)
    except CheckpointError as e:
        prev = path.with_name(PREV)
        if prev.exists() and prev != path:
            raise CheckpointError(f"{e}; the previous checkpoint {prev} is kept: evaluate it "
                                  f"with --checkpoint {prev}") from e
        raise
    return config_for_checkpoint(cfg, state, path), state


def load_trained_model(cfg, checkpoint: PathLike, device: torch.device,
                       state: Optional[Dict[str, Any]] = None):
    """The configuration's model with the weights of ``checkpoint`` (or of its
    already read ``state``); returns ``(model, state)``."""
    if state is None:
        cfg, state = read_checkpoint(cfg, checkpoint)
    model = build_model_from_config(cfg)
    load_weights(model, state["model"], checkpoint, "model", f"model {cfg.model.name!r} "
                 f"with kwargs {cfg.model.kwargs}")
    return model.to(device).eval(), state


class NormalisationWarning(UserWarning):
    """A dataset's statistics or image size differ from those its checkpoint was
    trained with (the checkpoint's are used)."""


def stored_normalisation(state: Dict[str, Any], checkpoint: PathLike) -> Dict[str, Any]:
    """What a checkpoint stores of its training normalisation: ``pose_stats``
    (:class:`~org_pyg.data.PoseStats`), ``pixel_stats``
    (:class:`~org_pyg.data.PixelStats`) and ``image_size`` (the short side, or
    ``None`` for the stored size), each key only where the file has it (older
    files have the pose statistics only).

    Raises:
        CheckpointError: naming the file and the key for values that are not
            statistics.
    """
    from ..data.stats import PixelStats, PoseStats

    out: Dict[str, Any] = {}
    for key, make in (("pose_stats", PoseStats), ("pixel_stats", PixelStats.from_std)):
        value = state.get(key)
        if value is None:
            continue
        try:
            out[key] = make(value["mean"], value["std"])
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"{checkpoint}: key {key!r} does not hold a mean and a "
                                  f"std ({type(e).__name__}: {e})") from None
    if "image_size" in state:
        size = state["image_size"]
        if size is not None and (isinstance(size, bool) or not isinstance(size, int)
                                 or size < 1):
            raise CheckpointError(f"{checkpoint}: key 'image_size' is {size!r}, expected a "
                                  f"positive int or None")
        out["image_size"] = size
    return out


def _fmt(values) -> str:
    return "[" + " ".join(f"{v:.6g}" for v in values) + "]"


def _stats_source(dataset, cfg, kind: str) -> str:
    """Where a dataset's statistics came from, for a message."""
    setting = getattr(cfg.dataset, kind)
    while hasattr(dataset, "dataset"):  # a subset of every n-th frame
        dataset = dataset.dataset
    path = getattr(dataset, f"{kind}_path", None)
    if setting == "auto" and path is not None and Path(path).is_file():
        return str(path)
    return f"dataset.{kind}: {setting}"


def dataset_as_trained(cfg, state: Dict[str, Any], checkpoint: PathLike, split: str,
                       warn: bool = True):
    """``(cfg, dataset)``: the split's dataset normalised as the checkpoint was trained
    (its pose and pixel statistics and image size), whatever the dataset's statistics
    files say now. Where they differ, a :class:`NormalisationWarning` names the file
    and both values, one line each."""
    stored = stored_normalisation(state, checkpoint)
    notes = []
    if "image_size" in stored and stored["image_size"] != cfg.dataset.image_size:
        notes.append(f"{checkpoint}: trained at dataset.image_size {stored['image_size']}, "
                     f"the configuration says {cfg.dataset.image_size}; using the "
                     f"checkpoint's")
        cfg = dataclasses.replace(cfg, dataset=dataclasses.replace(  # keeps cfg.given
            cfg.dataset, image_size=stored["image_size"]))
    dataset = build_dataset(cfg, split, train=False)
    replace = {}
    for kind, label in (("pose_stats", "pose statistics"), ("pixel_stats", "pixel statistics")):
        want, have = stored.get(kind), getattr(dataset, kind, None)
        if want is None:
            continue
        same = have is not None and np.allclose(want.mean, have.mean, rtol=1e-6, atol=1e-9) \
            and np.allclose(want.std, have.std, rtol=1e-6, atol=1e-9)
        if not same:
            now = ("none" if have is None
                   else f"mean {_fmt(have.mean)} std {_fmt(have.std)}")
            notes.append(f"{checkpoint}: trained with {label} mean {_fmt(want.mean)} std "
                         f"{_fmt(want.std)}; {_stats_source(dataset, cfg, kind)} gives {now}; "
                         f"using the checkpoint's")
            replace[kind] = want
    if warn:
        for note in notes:
            warnings.warn(note, NormalisationWarning, stacklevel=2)
    if replace:
        dataset = build_dataset(cfg, split, train=False, **replace)
    return cfg, dataset


def evaluate(cfg, checkpoint: PathLike, split: Optional[str] = None,
             out_dir: Optional[PathLike] = None, device: Optional[str] = None,
             progress: bool = True, title: Optional[str] = None) -> Evaluation:
    """Evaluates ``checkpoint`` on a split and writes the report files.

    Args:
        cfg: the :class:`~org_pyg.train.config.TrainConfig` it was trained with.
        checkpoint: a checkpoint file (or a run folder: its ``checkpoints/last.pt``).
        split: dataset split (default: ``cfg.dataset.test_split``).
        out_dir: where to write (default: ``eval-<split>`` in the checkpoint's run
            folder, beside its ``checkpoints/``).
        device: overrides ``cfg.device``.

    The network is the checkpoint's: where ``cfg`` sets no architecture value
    (``model.name``, ``model.kwargs``, ``model.org``) the checkpoint's is used, and
    one it sets differently is an error naming both.

    With ``cfg.eval.dcre`` the DCRE family is added when the split has depth (see the
    module docstring).

    Returns:
        the :class:`~org_pyg.eval.prediction.Evaluation`: summaries, per-frame
        errors and predictions in memory, ``info`` (what was evaluated) and
        ``paths`` (the files written; ``metrics.json`` is ``.metrics()``).
    """
    split = split or cfg.dataset.test_split
    ckpt = find_checkpoint(checkpoint, cfg.output)
    dev = resolve_device(device or cfg.device)
    cfg, state = read_checkpoint(cfg, ckpt)
    model, _ = load_trained_model(cfg, ckpt, dev, state=state)
    cfg, dataset = dataset_as_trained(cfg, state, ckpt, split)
    pred = predict(model, dataset, dev, batch_size=cfg.eval.batch_size,
                   num_workers=cfg.num_workers, progress=progress,
                   amp=getattr(cfg, "amp", "off"))  # as trained; --set amp=off for float32
    evaluation = evaluate_predictions(pred)
    if cfg.eval.dcre:
        try:
            result = frame_dcre(dataset, pred, cfg.dataset.name, stride=cfg.eval.dcre_stride,
                                intrinsics=cfg.eval.dcre_intrinsics)
        except (OSError, KeyError, ValueError) as e:  # e.g. no intrinsics.txt line
            warnings.warn(f"DCRE skipped: {e}", stacklevel=2)
            result = {"skipped": f"failed: {e}"}
        evaluation.dcre = dcre_report(result, pred.sequences, cfg.eval.dcre_stride)
        if "values" in result:
            evaluation.dcre_errors = np.asarray(result["values"])
    else:
        evaluation.dcre = {"skipped": "turned off (eval.dcre: false / --no-dcre)"}
    out = Path(out_dir) if out_dir is not None else run_folder(ckpt) / f"eval-{split}"
    evaluation.info = {
        "model": cfg.model.name, "dataset": cfg.dataset.name, "scene": cfg.dataset.scene,
        "split": split, "checkpoint": str(ckpt), "epoch": state.get("epoch"),
        "device": str(dev), "keep_ratio": cfg.eval.keep_ratio,
        "units": getattr(dataset, "units", "metres")}  # COLMAP: "model units" unscaled
    write_report(evaluation, out, plot=cfg.eval.plot,
                 title=title or f"{cfg.model.name} on {cfg.dataset.scene} / {split}")
    return evaluation
