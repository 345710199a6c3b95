r"""Evaluation from a configuration: the model of a
:class:`~org_pyg.train.config.TrainConfig` with a checkpoint's weights, run over a
split of its dataset (prepared exactly as in training, minus augmentation), and the
report written (``org-pyg eval``).

``org-pyg eval --config FILE --checkpoint CKPT [--split test]`` writes, into
``<run>/eval-<split>/`` unless ``--out`` says otherwise:

* ``metrics.json``: ``{"overall": summary, "sequences": {name: summary}, "frames",
  "ms_per_frame", "ms_per_frame_total", "fps", ...}`` with the summaries of
  :func:`org_pyg.eval.metrics.summarize` (median / mean errors in metres and
  degrees, accuracy fractions);
* ``errors.json``: one record per frame: sequence, image, translation error (m),
  rotation error (°), predicted and true camera centre and quaternion, and its DCRE
  (``null`` without depth);
* ``trajectory.png``: predicted vs true camera centres (top view), coloured by error.

DCRE (:mod:`org_pyg.eval.depth`) is reported whenever the split's frames have depth
images (``eval.dcre``, on by default; ``--no-dcre`` turns it off).
"""
from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any, Dict, Optional, Union

import torch

from ..eval.depth import dcre_report, frame_dcre
from ..eval.prediction import errors_report, predict, write_report
from ..train.builders import build_dataset, build_model_from_config
from ..train.checkpoint import (PREV, CheckpointError, check_training_state, find_checkpoint,
                                load_checkpoint, load_weights)
from ..train.runs import config_for_checkpoint
from ..train.ddp import resolve_device

__all__ = ["evaluate", "load_trained_model", "read_checkpoint", "run_folder"]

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


def evaluate(cfg, checkpoint: PathLike, split: Optional[str] = None,
             out_dir: Optional[PathLike] = None, device: Optional[str] = None,
             progress: bool = True, title: Optional[str] = None) -> Dict[str, Any]:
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
        the metrics (as written to ``metrics.json``) plus ``"paths"``.
    """
    split = split or cfg.dataset.test_split
    ckpt = find_checkpoint(checkpoint, cfg.output)
    dev = resolve_device(device or cfg.device)
    cfg, state = read_checkpoint(cfg, ckpt)
    model, _ = load_trained_model(cfg, ckpt, dev, state=state)
    dataset = build_dataset(cfg, split, train=False)
    pred = predict(model, dataset, dev, batch_size=cfg.eval.batch_size,
                   num_workers=cfg.num_workers, progress=progress,
                   amp=getattr(cfg, "amp", "off"))  # as trained; --set amp=off for float32
    report = errors_report(pred)
    if cfg.eval.dcre:
        try:
            result = frame_dcre(dataset, pred, cfg.dataset.name, stride=cfg.eval.dcre_stride,
                                intrinsics=cfg.eval.dcre_intrinsics)
        except (OSError, KeyError, ValueError) as e:  # e.g. no intrinsics.txt line
            warnings.warn(f"DCRE skipped: {e}", stacklevel=2)
            result = {"skipped": f"failed: {e}"}
        report["dcre"] = dcre_report(result, pred.sequences, cfg.eval.dcre_stride)
        if "values" in result:
            report["errors"]["dcre"] = result["values"]
    else:
        report["dcre"] = {"skipped": "turned off (eval.dcre: false / --no-dcre)"}
    out = Path(out_dir) if out_dir is not None else run_folder(ckpt) / f"eval-{split}"
    extra = {"model": cfg.model.name, "dataset": cfg.dataset.name, "scene": cfg.dataset.scene,
             "split": split, "checkpoint": str(ckpt), "epoch": state.get("epoch"),
             "device": str(dev), "keep_ratio": cfg.eval.keep_ratio}
    paths = write_report(pred, report, out, extra=extra, plot=cfg.eval.plot,
                         title=title or f"{cfg.model.name} on {cfg.dataset.scene} / {split}")
    metrics = json.loads(paths["metrics"].read_text())
    metrics["paths"] = {k: str(v) for k, v in paths.items()}
    return metrics
