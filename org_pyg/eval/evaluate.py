r"""Running a trained pose network over a dataset split: predictions, per-frame
errors, per-sequence and overall summaries, time per frame and a trajectory plot.

Predictions are mapped back to metres with the split's pose statistics,
``t = t̂ · std + mean``, and rotations to quaternions with ``qexp`` of the
predicted log quaternion; the ground truth is the dataset's camera-to-world poses
as read from disk. MapNet / ORGMapNet are evaluated on single frames through their
per-frame network, as at test time in the paper.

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

DCRE (RIO10's dense correspondence re-projection error, ``reference.md`` §4,
:func:`org_pyg.eval.metrics.dcre`) is reported whenever the split's frames have depth
images (``eval.dcre``, on by default; ``--no-dcre`` turns it off):
``metrics.json["dcre"]`` holds :func:`~org_pyg.eval.metrics.dcre_summary` of all
frames with depth (``DCRE(0.05)``, ``DCRE(0.15)``, ``Outlier(0.5)``,
``Score = 1 + DCRE(0.15) − Outlier(0.5)``, median / mean DCRE) and per sequence.
Depth images are read as uint16 millimetres (65535 and 0 invalid). The camera that
back-projects the depth pixels is, per dataset:

* RIO10 (``frame-NNNNNN.rendered.depth.png``): the sequence's line of
  ``intrinsics.txt`` (colour-image pixels), rescaled to the depth resolution;
* 7-Scenes (``frame-XXXXXX.depth.png``): the *depth* camera, focal 585 px,
  principal point (320, 240) at 640×480. Its depth is not registered to the RGB
  image (whose focal is ≈ 525), and the depth pixels are what is re-projected, so
  the depth camera's intrinsics are the consistent choice; the RGB–depth baseline is
  ignored, i.e. the poses are taken as the depth camera's;
* the synthetic scene: the renderer's own camera from ``synthetic.json`` (depth and
  colour share it), shifted by half a pixel to integer pixel indices;
* any other dataset with depth: its ``intrinsics(i)``, rescaled from the colour
  image's size to the depth resolution.

``eval.dcre_intrinsics: [fx, fy, cx, cy]`` (depth-image pixels) replaces these.
``eval.dcre_stride: s`` evaluates every ``s``-th depth pixel in each direction
(intrinsics divided by ``s`` accordingly; the displacement is then normalised by the
subsampled image's diagonal, so values match the full-resolution metric up to
sampling); the default 1 uses every pixel. Frames whose depth file is missing, or
has no valid pixel, are left out of the DCRE summary and counted in
``frames_without_depth``; a split with no depth at all gets
``metrics.json["dcre"] = {"skipped": reason}`` and the pose errors as usual.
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

__all__ = ["Predictions", "predict", "frame_network", "errors_report", "evaluate",
           "write_report", "frame_dcre", "dcre_report", "depth_intrinsics", "add_arguments",
           "run", "SEVEN_SCENES_DEPTH_INTRINSICS"]

PathLike = Union[str, os.PathLike]

#: 7-Scenes' depth camera ``(fx, fy, cx, cy)`` at 640×480 (the RGB camera's focal is
#: ≈ 525; the depth images are not registered to the RGB ones).
SEVEN_SCENES_DEPTH_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
SEVEN_SCENES_SIZE = (640, 480)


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


def frame_network(model: torch.nn.Module) -> torch.nn.Module:
    """The single-frame network of a model (the inner network of a MapNet)."""
    from org_pyg.pose.models import MapNet

    inner = getattr(model, "module", model)  # DDP
    return inner.model if isinstance(inner, MapNet) else inner


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@torch.no_grad()
def predict(model: torch.nn.Module, model_name: str, dataset, device: torch.device,
            batch_size: int = 16, num_workers: int = 0, progress: bool = False,
            amp: str = "off") -> Predictions:
    """Runs ``model`` (in eval mode) over every frame of ``dataset``.

    Args:
        model: a network of :mod:`org_pyg.pose.models` (MapNets run per frame).
        model_name: its registry name (decides whether graphs are passed).
        dataset: a frame dataset with ``poses``, ``sequences`` and ``pose_stats``.
        device: where to run.
        batch_size, num_workers: of the :class:`~torch.utils.data.DataLoader`.
        progress: show a tqdm bar.
        amp: ``"off"`` (float32), ``"bf16"`` or ``"fp16"`` (CUDA only): the forward
            pass under :func:`torch.autocast` of that dtype; outputs are float32.
    """
    from torch.utils.data import DataLoader

    from org_pyg.data.datasets import collate
    from org_pyg.pose.geometry import matrix_to_tq, qexp
    from org_pyg.train.builders import forward, frame_model_name

    dtypes = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}
    if amp not in dtypes:
        raise ValueError(f"amp: expected one of {list(dtypes)}, got {amp!r}")
    if amp == "fp16" and torch.device(device).type != "cuda":
        raise ValueError(f"amp: fp16 runs on CUDA only, the device is {device}; evaluate "
                         f"with --set amp=bf16 or --set amp=off")

    def cast():
        return torch.autocast(torch.device(device).type, dtype=dtypes[amp] or torch.bfloat16,
                              enabled=dtypes[amp] is not None)

    net = frame_network(model)
    name = frame_model_name(model_name)
    was_training = net.training
    net.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False,
                        num_workers=num_workers, collate_fn=collate)
    outs, fwd = [], 0.0
    it = loader
    if progress:
        from tqdm import tqdm

        it = tqdm(loader, desc="eval", unit="batch", leave=False)
    start = time.perf_counter()
    warm = False
    try:
        for images, graphs, _ in it:
            images = images.to(device, non_blocking=True)
            if not warm:  # first call: allocations, kernel selection; not timed
                with cast():
                    forward(net, name, images, graphs)
                warm = True
            _sync(device)
            t0 = time.perf_counter()
            with cast():
                out = forward(net, name, images, graphs)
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


def errors_report(pred: Predictions) -> Dict[str, Any]:
    """Per-frame errors and their overall / per-sequence summaries.

    Returns:
        ``{"errors": {"translation", "rotation"} arrays, "overall": summary,
        "sequences": {name: summary}, "frames", "ms_per_frame",
        "ms_per_frame_total", "fps"}``.
    """
    from org_pyg.eval.metrics import pose_errors, summarize

    n = len(pred)
    errors = pose_errors((pred.t, pred.q), (pred.gt_t, pred.gt_q))
    seqs = np.asarray(pred.sequences)
    per_seq = {}
    for s in dict.fromkeys(pred.sequences):
        keep = seqs == s
        per_seq[s] = summarize({k: v[keep] for k, v in errors.items()})
    ms = 1000.0 * pred.forward_seconds / n if n else float("nan")
    return {"errors": errors, "overall": summarize(errors), "sequences": per_seq,
            "frames": n, "ms_per_frame": ms,
            "ms_per_frame_total": 1000.0 * pred.total_seconds / n if n else float("nan"),
            "fps": 1000.0 / ms if n and ms > 0 else float("nan")}


def _clean(x):
    """JSON-ready: numpy → Python, non-finite floats → ``None``."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_report(pred: Predictions, report: Dict[str, Any], out_dir: PathLike,
                 extra: Optional[Dict[str, Any]] = None, plot: bool = True,
                 title: Optional[str] = None) -> Dict[str, Path]:
    """Writes ``metrics.json``, ``errors.json`` and (with ``plot``)
    ``trajectory.png`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = {k: v for k, v in report.items() if k != "errors"}
    metrics.update(extra or {})
    paths = {"metrics": out / "metrics.json", "errors": out / "errors.json"}
    paths["metrics"].write_text(json.dumps(_clean(metrics), indent=2) + "\n")
    e = report["errors"]
    per_frame_dcre = e.get("dcre")
    frames = [{"index": i, "sequence": pred.sequences[i],
               "image": pred.image_paths[i] if i < len(pred.image_paths) else None,
               "translation_error_m": e["translation"][i], "rotation_error_deg": e["rotation"][i],
               "dcre": None if per_frame_dcre is None else per_frame_dcre[i],
               "t_pred": pred.t[i], "q_pred": pred.q[i], "t_gt": pred.gt_t[i],
               "q_gt": pred.gt_q[i]} for i in range(len(pred))]
    paths["errors"].write_text(json.dumps(_clean({"frames": frames}), indent=1) + "\n")
    if plot and len(pred):
        from org_pyg.eval.plots import plot_trajectory

        ov = report["overall"]
        label = title or "prediction vs ground truth"
        label += (f" — median {ov['median_translation']:.2f} m, "
                  f"{ov['median_rotation']:.1f}°")
        plot_trajectory(pred.gt_t, pred.t, errors=e, path=out / "trajectory.png", title=label)
        paths["trajectory"] = out / "trajectory.png"
    return paths


# --------------------------------------------------------------------------- DCRE
def _base_dataset(dataset):
    """``(dataset, index map)``: the dataset that holds the files, and for each
    frame of ``dataset`` its index there (unwrapping a ``FrameSubset``)."""
    indices = list(range(len(dataset)))
    while hasattr(dataset, "indices") and hasattr(dataset, "dataset"):
        indices = [dataset.indices[i] for i in indices]
        dataset = dataset.dataset
    return dataset, indices


def _image_size(path: str) -> tuple:
    """``(width, height)`` of an image file."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"DCRE: cannot read the image {path} to learn its size (needed to "
                         f"rescale the intrinsics to the depth resolution)")
    return img.shape[1], img.shape[0]


def depth_intrinsics(cfg, dataset):
    """A function ``K(i, depth_hw)``: the ``[3, 3]`` camera matrix of frame ``i`` of
    ``dataset`` in pixels of its ``(H, W)`` depth image (integer pixel indices), and
    a description of where it came from (see the module docstring).

    Raises:
        ValueError: naming what is missing (no ``intrinsics`` for the dataset, an
            unreadable metadata or image file).
    """
    base, index = _base_dataset(dataset)
    name = cfg.dataset.name

    def fixed(fx, fy, cx, cy, size):
        K0 = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)

        def K(i, hw):
            if size is None:
                return K0
            S = np.diag([hw[1] / size[0], hw[0] / size[1], 1.0])
            return S @ K0
        return K

    given = cfg.eval.dcre_intrinsics
    if given is not None:
        fx, fy, cx, cy = (float(v) for v in given)
        return fixed(fx, fy, cx, cy, None), (f"eval.dcre_intrinsics {list(given)} (depth "
                                             f"pixels)")
    if name == "synthetic":
        from org_pyg.data.datasets.synthetic import read_metadata

        m = read_metadata(base.root)["intrinsics"]
        # synthetic.json: pixel j covers [j, j+1), so index j sits at u = j + 0.5
        return (fixed(m["fx"], m["fy"], m["cx"] - 0.5, m["cy"] - 0.5,
                      (m["width"], m["height"])),
                f"the synthetic camera of synthetic.json (fx {m['fx']:g}, fy {m['fy']:g} at "
                f"{m['width']}x{m['height']})")
    if name == "7scenes":
        fx, fy, cx, cy = SEVEN_SCENES_DEPTH_INTRINSICS
        return (fixed(fx, fy, cx, cy, SEVEN_SCENES_SIZE),
                f"the 7-Scenes depth camera (fx = fy = {fx:g}, centre ({cx:g}, {cy:g}) at "
                f"{SEVEN_SCENES_SIZE[0]}x{SEVEN_SCENES_SIZE[1]})")
    if not hasattr(base, "intrinsics"):
        raise ValueError(f"DCRE: dataset {name!r} gives no intrinsics; set "
                         f"eval.dcre_intrinsics: [fx, fy, cx, cy] (depth-image pixels)")
    sizes: Dict[str, tuple] = {}

    def K(i, hw):
        j = index[i]
        seq = base.sequences[j]
        if seq not in sizes:  # the colour images of a sequence share one size
            sizes[seq] = _image_size(base.image_paths[j])
        w, h = sizes[seq]
        S = np.diag([hw[1] / w, hw[0] / h, 1.0])
        return S @ np.asarray(base.intrinsics(j), np.float64)

    return K, f"{type(base).__name__}.intrinsics (colour-image pixels, rescaled to the depth)"


def _read_depth(path: str):
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2:
        return None
    return d


def frame_dcre(cfg, dataset, pred: "Predictions", stride: int = 1) -> Dict[str, Any]:
    """Per-frame DCRE of the predictions on ``dataset`` (the same frames, in order).

    Returns:
        ``{"values": [N] float (NaN: no depth file / no valid pixel),
        "intrinsics": description, "missing": [paths without a readable depth
        file], "no_valid": [indices with no valid depth pixel], "seconds"}``, or
        ``{"skipped": reason}`` when no frame has depth.
    """
    from org_pyg.eval.metrics import dcre
    from org_pyg.pose.geometry import tq_to_matrix

    paths = getattr(dataset, "depth_paths", None)
    n = len(pred)
    if paths is None:
        return {"skipped": f"{cfg.dataset.name} has no depth images"}
    if n == 0:
        return {"skipped": "no frames"}
    have = [Path(p).is_file() for p in paths]
    if not any(have):
        return {"skipped": f"no depth images found for the {n} frames (e.g. {paths[0]} is "
                           f"missing)"}
    if stride < 1:
        raise ValueError(f"eval.dcre_stride: expected >= 1, got {stride}")
    K_of, source = depth_intrinsics(cfg, dataset)
    T_pred = np.asarray(tq_to_matrix(np.asarray(pred.t), np.asarray(pred.q)), np.float64)
    T_gt = np.asarray(dataset.poses, np.float64)
    values = np.full(n, np.nan)
    missing, no_valid = [], []
    t0 = time.perf_counter()
    S = np.diag([1.0 / stride, 1.0 / stride, 1.0])
    for i in range(n):
        depth = _read_depth(paths[i]) if have[i] else None
        if depth is None:
            missing.append(paths[i])
            continue
        K = K_of(i, depth.shape)
        if stride > 1:
            depth, K = depth[::stride, ::stride], S @ K
        v = dcre(depth, K, T_gt[i], T_pred[i])
        if np.isfinite(v):
            values[i] = v
        else:
            no_valid.append(i)
    return {"values": values, "intrinsics": source, "missing": missing,
            "no_valid": no_valid, "seconds": time.perf_counter() - t0}


def dcre_report(result: Dict[str, Any], sequences, stride: int = 1) -> Dict[str, Any]:
    """The ``metrics.json["dcre"]`` entry of a :func:`frame_dcre` result: the
    overall and per-sequence :func:`~org_pyg.eval.metrics.dcre_summary` of the frames
    with depth, and how many frames had none."""
    from org_pyg.eval.metrics import dcre_summary

    if "skipped" in result:
        return {"skipped": result["skipped"]}
    v = np.asarray(result["values"], np.float64)
    ok = np.isfinite(v)
    seqs = np.asarray(list(sequences))
    per_seq = {s: dcre_summary(v[ok & (seqs == s)]) for s in dict.fromkeys(sequences)
               if (ok & (seqs == s)).any()}
    out = {"overall": dcre_summary(v[ok]), "sequences": per_seq,
           "frames_with_depth": int(ok.sum()), "frames_without_depth": int((~ok).sum()),
           "missing_depth_files": len(result["missing"]),
           "frames_without_valid_depth": len(result["no_valid"]),
           "stride": int(stride), "intrinsics": result["intrinsics"],
           "ms_per_frame": 1000.0 * result["seconds"] / max(int(ok.sum()), 1)}
    if result["missing"]:
        out["first_missing_depth_file"] = result["missing"][0]
    return out


def load_trained_model(cfg, checkpoint: PathLike, device: torch.device):
    """The configuration's model with the weights of ``checkpoint``; returns
    ``(model, state)``."""
    from org_pyg.train.builders import build_model_from_config
    from org_pyg.train.checkpoint import load_checkpoint

    from org_pyg.train.builders import model_kwargs

    state = load_checkpoint(checkpoint)
    model = build_model_from_config(cfg)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as e:
        kwargs = model_kwargs(cfg)
        resolved = "" if kwargs == cfg.model.kwargs else f" (resolved to {kwargs})"
        raise ValueError(f"checkpoint {checkpoint} does not fit model {cfg.model.name!r} "
                           f"with kwargs {cfg.model.kwargs}{resolved}: {e}") from e
    return model.to(device).eval(), state


def evaluate(cfg, checkpoint: PathLike, split: Optional[str] = None,
             out_dir: Optional[PathLike] = None, device: Optional[str] = None,
             progress: bool = True, title: Optional[str] = None) -> Dict[str, Any]:
    """Evaluates ``checkpoint`` on a split and writes the report files.

    Args:
        cfg: the :class:`~org_pyg.train.config.TrainConfig` it was trained with.
        checkpoint: a checkpoint file (or a run folder: its ``checkpoints/last.pt``).
        split: dataset split (default: ``cfg.dataset.test_split``).
        out_dir: where to write (default: ``<cfg.output>/eval-<split>``).
        device: overrides ``cfg.device``.

    With ``cfg.eval.dcre`` the DCRE family is added when the split has depth (see the
    module docstring).

    Returns:
        the metrics (as written to ``metrics.json``) plus ``"paths"``.
    """
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.checkpoint import find_checkpoint
    from org_pyg.train.ddp import resolve_device

    split = split or cfg.dataset.test_split
    ckpt = find_checkpoint(checkpoint, cfg.output)
    dev = resolve_device(device or cfg.device)
    model, state = load_trained_model(cfg, ckpt, dev)
    dataset = build_dataset(cfg, split, train=False)
    pred = predict(model, cfg.model.name, dataset, dev, batch_size=cfg.eval.batch_size,
                   num_workers=cfg.num_workers, progress=progress,
                   amp=getattr(cfg, "amp", "off"))  # as trained; --set amp=off for float32
    report = errors_report(pred)
    if cfg.eval.dcre:
        try:
            result = frame_dcre(cfg, dataset, pred, stride=cfg.eval.dcre_stride)
        except (OSError, KeyError, ValueError) as e:  # e.g. no intrinsics.txt line
            import warnings

            warnings.warn(f"DCRE skipped: {e}", stacklevel=2)
            result = {"skipped": f"failed: {e}"}
        report["dcre"] = dcre_report(result, pred.sequences, cfg.eval.dcre_stride)
        if "values" in result:
            report["errors"]["dcre"] = result["values"]
    else:
        report["dcre"] = {"skipped": "turned off (eval.dcre: false / --no-dcre)"}
    out = Path(out_dir) if out_dir is not None else Path(cfg.output) / f"eval-{split}"
    extra = {"model": cfg.model.name, "dataset": cfg.dataset.name, "scene": cfg.dataset.scene,
             "split": split, "checkpoint": str(ckpt), "epoch": state.get("epoch"),
             "device": str(dev), "keep_ratio": cfg.eval.keep_ratio}
    paths = write_report(pred, report, out, extra=extra, plot=cfg.eval.plot,
                         title=title or f"{cfg.model.name} on {cfg.dataset.scene} / {split}")
    metrics = json.loads(paths["metrics"].read_text())
    metrics["paths"] = {k: str(v) for k, v in paths.items()}
    return metrics


# --------------------------------------------------------------------------- command line
HELP = ("evaluate a checkpoint: median / mean errors per sequence and overall, per-frame "
        "errors JSON, trajectory PNG, time per frame")


def add_arguments(p) -> None:
    p.add_argument("--config", required=True, help="YAML configuration the model was trained "
                                                   "with")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint file or run folder (default: <output>/checkpoints/last.pt)")
    p.add_argument("--split", default=None, help="dataset split (default: dataset.test_split)")
    p.add_argument("--out", default=None, help="output folder (default: <output>/eval-<split>)")
    p.add_argument("--device", default=None, help="overrides the config's device")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a config field (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-dcre", action="store_true",
                   help="skip the DCRE family (same as --set eval.dcre=false)")
    p.add_argument("--dcre-stride", type=int, default=None, metavar="S",
                   help="DCRE on every S-th depth pixel in each direction (same as --set "
                        "eval.dcre_stride=S; default 1, every pixel)")


def format_summary(metrics: Dict[str, Any]) -> str:
    """A few lines: overall and per-sequence median / mean errors and time per frame."""
    def row(name, s):
        return (f"{name:<20} {s['count']:>6.0f} {s['median_translation']:>9.3f} "
                f"{s['median_rotation']:>9.2f} {s['mean_translation']:>9.3f} "
                f"{s['mean_rotation']:>9.2f}")

    def nn(s):
        return {k: (float("nan") if v is None else v) for k, v in s.items()}

    lines = [f"{'sequence':<20} {'frames':>6} {'med t(m)':>9} {'med r(°)':>9} "
             f"{'mean t(m)':>9} {'mean r(°)':>9}"]
    for name, s in metrics["sequences"].items():
        lines.append(row(name, nn(s)))
    lines.append(row("overall", nn(metrics["overall"])))
    ms = metrics.get("ms_per_frame")
    lines.append(f"time per frame: {ms if ms is not None else float('nan'):.2f} ms "
                 f"(network), {metrics.get('ms_per_frame_total') or float('nan'):.2f} ms "
                 f"(with loading)")
    lines.extend(format_dcre(metrics.get("dcre")))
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


def run(args) -> int:
    import sys

    from org_pyg.train.checkpoint import CheckpointError
    from org_pyg.train.config import ConfigError, load_config

    try:
        extra = list(args.overrides)
        if getattr(args, "no_dcre", False):
            extra.append("eval.dcre=false")
        if getattr(args, "dcre_stride", None) is not None:
            extra.append(f"eval.dcre_stride={args.dcre_stride}")
        cfg = load_config(args.config, extra)
        metrics = evaluate(cfg, args.checkpoint, split=args.split, out_dir=args.out,
                           device=args.device, progress=not args.no_progress)
    except (ConfigError, CheckpointError, OSError, ValueError, KeyError) as e:
        # bad input named by the message; anything else is a bug and keeps its traceback
        print(f"org-pyg eval: error: {e}", file=sys.stderr)
        return 1
    print(format_summary(metrics))
    for k, v in metrics["paths"].items():
        print(f"wrote {k}: {v}")
    return 0


COMMAND = ("eval", HELP, add_arguments, run)
