r"""Running a trained pose network over a dataset split: predictions, per-frame
errors and their overall / per-sequence summaries, time per frame, and the report
files (``metrics.json``, ``errors.json``, ``trajectory.png``).

Predictions are mapped back to metres with the split's pose statistics,
``t = t̂ · std + mean`` (:meth:`~org_pyg.data.stats.PoseStats.denormalize`, the
one place this happens), and rotations to quaternions with ``qexp`` of the
predicted log quaternion; the ground truth is the dataset's camera-to-world poses
as read from disk. Tuple models (MapNet / ORGMapNet) are evaluated on single frames
through their per-frame network, as at test time in the paper.

This module knows models and datasets, not configurations or checkpoints: the
config-driven evaluation (``org-pyg eval``) is :mod:`org_pyg.experiments.evaluate`.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

import numpy as np
import torch
from torch.utils.data import DataLoader

from .._amp import autocast, resolve_amp
from .._io import atomic_write
from ..data.datasets import collate
from ..geometry import matrix_to_tq, qexp
from ..pose.models import frame_network
from .metrics import ErrorSummary, pose_errors, summarize

__all__ = ["Predictions", "Evaluation", "predict", "evaluate_predictions", "write_report",
           "to_json", "format_summary", "format_dcre"]

PathLike = Union[str, os.PathLike]


@dataclass
class Predictions:
    """Poses predicted for a split, in dataset order.

    Attributes:
        t, q: predicted camera centres ``[N, 3]`` (metres) and quaternions ``[N, 4]``
            ``[w, x, y, z]``, camera-to-world.
        gt_t, gt_q: the ground truth in the same form.
        sequences, image_paths: ``N`` sequence names and image files.
        forward_seconds: time spent in the network (synchronised on accelerators;
            after one untimed warm-up batch).
        total_seconds: wall time including reading and batching the frames.
    """

    t: np.ndarray
    q: np.ndarray
    gt_t: np.ndarray
    gt_q: np.ndarray
    sequences: List[str]
    image_paths: List[str] = field(default_factory=list)
    forward_seconds: float = 0.0
    total_seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.t)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@torch.no_grad()
def predict(model: torch.nn.Module, dataset, device: torch.device,
            batch_size: int = 16, num_workers: int = 0, progress: bool = False,
            amp: str = "off") -> Predictions:
    """Runs ``model`` (in eval mode) over every frame of ``dataset``.

    Args:
        model: a pose network called as ``model(images, graphs)`` (tuple models
            run per frame, through their ``frame_network``).
        dataset: a frame dataset with ``poses``, ``sequences`` and ``pose_stats``.
        device: where to run.
        batch_size, num_workers: of the :class:`~torch.utils.data.DataLoader`.
        progress: show a tqdm bar.
        amp: ``"off"`` (float32), ``"auto"`` (see :func:`~org_pyg._amp.resolve_amp`),
            ``"bf16"`` or ``"fp16"`` (CUDA only): the forward
            pass under :func:`torch.autocast` of that dtype; outputs are float32.
    """
    amp = resolve_amp(amp, device)
    if amp == "fp16" and torch.device(device).type != "cuda":
        raise ValueError(f"amp: fp16 runs on CUDA only, the device is {device}; evaluate "
                         f"with --set amp=bf16 or --set amp=off")

    net = frame_network(model)
    was_training = net.training
    net.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False,
                        num_workers=num_workers, collate_fn=collate)
    outs, fwd = [], 0.0
    it = loader
    if progress:
        from tqdm import tqdm  # only with a progress bar

        it = tqdm(loader, desc="eval", unit="batch", leave=False)
    start = time.perf_counter()
    warm = False
    try:
        for batch in it:
            images, graphs, _ = batch.to(device, non_blocking=True)
            if not warm:  # first call: allocations, kernel selection; not timed
                with autocast(device, amp):
                    net(images, graphs)
                warm = True
            _sync(device)
            t0 = time.perf_counter()
            with autocast(device, amp):
                out = net(images, graphs)
            _sync(device)
            fwd += time.perf_counter() - t0
            outs.append(out.float().cpu())
    finally:
        net.train(was_training)
    total = time.perf_counter() - start
    pred = torch.cat(outs).double().numpy() if outs else np.zeros((0, 6))
    t = dataset.pose_stats.denormalize(pred[:, :3])
    q = qexp(pred[:, 3:]) if len(pred) else np.zeros((0, 4))
    gt_t, gt_q = matrix_to_tq(np.asarray(dataset.poses, dtype=np.float64))
    return Predictions(t=np.asarray(t), q=np.asarray(q, dtype=np.float64),
                       gt_t=np.asarray(gt_t), gt_q=np.asarray(gt_q),
                       sequences=[str(s) for s in dataset.sequences],
                       image_paths=[str(p) for p in getattr(dataset, "image_paths", [])],
                       forward_seconds=fwd, total_seconds=total)


@dataclass
class Evaluation:
    r"""A split's evaluation, in memory: the predictions, their per-frame errors
    and summaries, the timing, and where the report was written.

    Attributes:
        predictions: the :class:`Predictions` (``N`` frames).
        translation_errors, rotation_errors: ``[N]`` metres and degrees (NaN for a
            missing prediction).
        overall: the :class:`~org_pyg.eval.metrics.ErrorSummary` of all frames.
        sequences: sequence name → its frames' summary, in dataset order.
        dcre: the DCRE report (:func:`~org_pyg.eval.depth.dcre_report`), or
            ``None`` when not computed; dcre_errors: its ``[N]`` per-frame values.
        info: what was evaluated (model, dataset, scene, split, checkpoint ...),
            written into ``metrics.json`` as given.
        paths: the files written by :func:`write_report` (``metrics``, ``errors``,
            ``trajectory``), empty before.
    """

    predictions: Predictions
    translation_errors: np.ndarray
    rotation_errors: np.ndarray
    overall: ErrorSummary
    sequences: Dict[str, ErrorSummary]
    dcre: Optional[Dict[str, Any]] = None
    dcre_errors: Optional[np.ndarray] = None
    info: Dict[str, Any] = field(default_factory=dict)
    paths: Dict[str, Path] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.predictions)

    @property
    def ms_per_frame(self) -> float:
        """Network time per frame (ms; NaN for no frame)."""
        n = self.frames
        return 1000.0 * self.predictions.forward_seconds / n if n else float("nan")

    @property
    def ms_per_frame_total(self) -> float:
        """Wall time per frame, reading and batching included (ms)."""
        n = self.frames
        return 1000.0 * self.predictions.total_seconds / n if n else float("nan")

    @property
    def fps(self) -> float:
        ms = self.ms_per_frame
        return 1000.0 / ms if self.frames and ms > 0 else float("nan")

    @property
    def errors(self) -> Dict[str, np.ndarray]:
        """``{"translation": [N], "rotation": [N]}``, as :func:`pose_errors` gives."""
        return {"translation": self.translation_errors, "rotation": self.rotation_errors}

    def metrics(self) -> Dict[str, Any]:
        """The contents of ``metrics.json`` (NaN kept; :func:`to_json` maps it to
        ``null``)."""
        out: Dict[str, Any] = {
            "overall": self.overall.to_dict(),
            "sequences": {k: v.to_dict() for k, v in self.sequences.items()},
            "frames": self.frames, "ms_per_frame": self.ms_per_frame,
            "ms_per_frame_total": self.ms_per_frame_total, "fps": self.fps}
        if self.dcre is not None:
            out["dcre"] = self.dcre
        out.update(self.info)
        return out


def evaluate_predictions(pred: Predictions) -> Evaluation:
    """The per-frame errors of ``pred`` and their overall / per-sequence summaries."""
    errors = pose_errors((pred.t, pred.q), (pred.gt_t, pred.gt_q))
    seqs = np.asarray(pred.sequences)
    per_seq = {s: summarize({k: v[seqs == s] for k, v in errors.items()})
               for s in dict.fromkeys(pred.sequences)}
    return Evaluation(predictions=pred, translation_errors=errors["translation"],
                      rotation_errors=errors["rotation"], overall=summarize(errors),
                      sequences=per_seq)


def to_json(x):
    """JSON-ready: numpy → Python, non-finite floats → ``None``."""
    if isinstance(x, dict):
        return {str(k): to_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_json(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_report(evaluation: Evaluation, out_dir: PathLike, plot: bool = True,
                 title: Optional[str] = None) -> Dict[str, Path]:
    """Writes ``metrics.json`` (:meth:`Evaluation.metrics`), ``errors.json`` (one
    record per frame) and (with ``plot``) ``trajectory.png`` into ``out_dir``;
    returns their paths, also set as ``evaluation.paths``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pred = evaluation.predictions
    paths = {"metrics": out / "metrics.json", "errors": out / "errors.json"}
    atomic_write(paths["metrics"], json.dumps(to_json(evaluation.metrics()), indent=2) + "\n")
    te, re, dc = evaluation.translation_errors, evaluation.rotation_errors, evaluation.dcre_errors
    frames = [{"index": i, "sequence": pred.sequences[i],
               "image": pred.image_paths[i] if i < len(pred.image_paths) else None,
               "translation_error_m": te[i], "rotation_error_deg": re[i],
               "dcre": None if dc is None else dc[i],
               "t_pred": pred.t[i], "q_pred": pred.q[i], "t_gt": pred.gt_t[i],
               "q_gt": pred.gt_q[i]} for i in range(len(pred))]
    atomic_write(paths["errors"], json.dumps(to_json({"frames": frames}), indent=1) + "\n")
    if plot and len(pred):
        from .plots import plot_trajectory  # matplotlib, only when plotting

        ov = evaluation.overall
        label = title or "prediction vs ground truth"
        label += f" — median {ov.median_translation:.2f} m, {ov.median_rotation:.1f}°"
        plot_trajectory(pred.gt_t, pred.t, errors=evaluation.errors,
                        path=out / "trajectory.png", title=label)
        paths["trajectory"] = out / "trajectory.png"
    evaluation.paths = paths
    return paths


def format_summary(evaluation: Evaluation) -> str:
    """A few lines: overall and per-sequence median / mean errors and time per frame."""
    def row(name, s: ErrorSummary):
        return (f"{name:<20} {s.count:>6.0f} {s.median_translation:>9.3f} "
                f"{s.median_rotation:>9.2f} {s.mean_translation:>9.3f} "
                f"{s.mean_rotation:>9.2f}")

    lines = [f"{'sequence':<20} {'frames':>6} {'med t(m)':>9} {'med r(°)':>9} "
             f"{'mean t(m)':>9} {'mean r(°)':>9}"]
    for name, s in evaluation.sequences.items():
        lines.append(row(name, s))
    lines.append(row("overall", evaluation.overall))
    lines.append(f"time per frame: {evaluation.ms_per_frame:.2f} ms (network), "
                 f"{evaluation.ms_per_frame_total:.2f} ms (with loading)")
    lines.extend(format_dcre(to_json(evaluation.dcre)))
    units = evaluation.info.get("units", "metres")
    if units != "metres":
        lines.append(f"translations are in {units}, not metres: the columns headed (m) "
                     f"are in those units")
    return "\n".join(lines)


def format_dcre(d: Optional[Dict[str, Any]]) -> List[str]:
    """Lines of the DCRE part of :func:`format_summary` (none when not computed)."""
    if not d:
        return []
    if "skipped" in d:
        return [f"DCRE: skipped ({d['skipped']})"]

    def f(v, digits=3):
        return "—" if v is None else f"{v:.{digits}f}"

    def row(name, s):
        return (f"{name:<20} {s['count']:>6.0f} {f(s.get('DCRE(0.05)')):>10} "
                f"{f(s.get('DCRE(0.15)')):>10} {f(s.get('Outlier(0.5)')):>12} "
                f"{f(s.get('Score')):>6} {f(s.get('median_dcre'), 4):>8}")

    lines = [f"{'DCRE':<20} {'frames':>6} {'DCRE(0.05)':>10} {'DCRE(0.15)':>10} "
             f"{'Outlier(0.5)':>12} {'Score':>6} {'median':>8}"]
    for name, s in (d.get("sequences") or {}).items():
        lines.append(row(name, s))
    lines.append(row("overall", d["overall"]))
    note = f"DCRE over {d['frames_with_depth']} frame(s) with depth, pixel stride " \
           f"{d['stride']}, camera: {d['intrinsics']}"
    if d.get("frames_without_depth"):
        note += (f"; {d['frames_without_depth']} frame(s) left out (no depth file or no "
                 f"valid depth pixel")
        note += f", e.g. {d['first_missing_depth_file']})" if d.get("first_missing_depth_file") \
            else ")"
    lines.append(note)
    return lines
