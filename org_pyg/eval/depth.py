r"""DCRE of predicted poses against the frames' depth images, and the camera
matrix that back-projects each depth image.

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
``metrics.json["dcre"] = {"skipped": reason}`` and the pose errors as usual. A depth
file that exists but cannot be read is an error naming it, not a missing frame.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Dict, Optional, Sequence

import cv2
import numpy as np

from .._errors import DataFileError
from ..data._files import reading
from ..data.datasets.synthetic import read_metadata
from ..geometry import tq_to_matrix
from .metrics import dcre, dcre_summary
from .prediction import Predictions

__all__ = ["depth_intrinsics", "frame_dcre", "dcre_report", "read_depth",
           "SEVEN_SCENES_DEPTH_INTRINSICS"]

#: 7-Scenes' depth camera ``(fx, fy, cx, cy)`` at 640×480 (the RGB camera's focal is
#: ≈ 525; the depth images are not registered to the RGB ones).
SEVEN_SCENES_DEPTH_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
SEVEN_SCENES_SIZE = (640, 480)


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
    with reading(path, "an image", cv2.error):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataFileError(f"DCRE: cannot read the image {path} to learn its size (needed "
                            f"to rescale the intrinsics to the depth resolution)")
    return img.shape[1], img.shape[0]


def depth_intrinsics(dataset, name: str, given: Optional[Sequence[float]] = None):
    """A function ``K(i, depth_hw)``: the ``[3, 3]`` camera matrix of frame ``i`` of
    ``dataset`` in pixels of its ``(H, W)`` depth image (integer pixel indices), and
    a description of where it came from (see the module docstring).

    Args:
        dataset: the frames (a ``FrameSubset`` is looked through).
        name: the dataset's name (``"7scenes"``, ``"rio10"``, ``"synthetic"``, ...).
        given: ``(fx, fy, cx, cy)`` in depth-image pixels, replacing the dataset's.

    Raises:
        ValueError: naming what is missing (no ``intrinsics`` for the dataset, an
            unreadable metadata or image file).
    """
    base, index = _base_dataset(dataset)

    def fixed(fx, fy, cx, cy, size):
        K0 = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)

        def K(i, hw):
            if size is None:
                return K0
            S = np.diag([hw[1] / size[0], hw[0] / size[1], 1.0])
            return S @ K0
        return K

    if given is not None:
        fx, fy, cx, cy = (float(v) for v in given)
        return fixed(fx, fy, cx, cy, None), (f"eval.dcre_intrinsics {list(given)} (depth "
                                             f"pixels)")
    if name == "synthetic":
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


def read_depth(path) -> np.ndarray:
    """The depth image at ``path`` (which exists), ``[H, W]`` as stored (uint16
    millimetres for the supported datasets).

    Raises:
        DataFileError: naming the file, when it cannot be decoded (not a PNG,
            truncated, corrupt) or is not single-channel.
    """
    with reading(path, "a depth image", cv2.error):
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise DataFileError(f"{path}: unreadable depth image (not a PNG, truncated or "
                            f"corrupt); replace the file, or delete it to evaluate the frame "
                            f"without depth")
    if d.ndim != 2:
        raise DataFileError(f"{path}: not a depth image: {d.shape[2]} channels, expected "
                            f"one (uint16 depth in millimetres)")
    return d


def frame_dcre(dataset, pred: Predictions, name: str, stride: int = 1,
               intrinsics: Optional[Sequence[float]] = None) -> Dict[str, Any]:
    """Per-frame DCRE of the predictions on ``dataset`` (the same frames, in order);
    ``name`` and ``intrinsics`` as in :func:`depth_intrinsics`.

    Returns:
        ``{"values": [N] float (NaN: no depth file / no valid pixel),
        "intrinsics": description, "missing": [paths with no depth file],
        "no_valid": [indices with no valid depth pixel], "seconds"}``, or
        ``{"skipped": reason}`` when no frame has depth.

    Raises:
        DataFileError: (a ValueError) naming the file, for a depth file that exists
            but cannot be read (corrupt, truncated, not an image) or is not
            single-channel.
    """
    paths = getattr(dataset, "depth_paths", None)
    n = len(pred)
    if paths is None:
        return {"skipped": f"{name} has no depth images"}
    if n == 0:
        return {"skipped": "no frames"}
    have = [Path(p).is_file() for p in paths]
    if not any(have):
        return {"skipped": f"no depth images found for the {n} frames (e.g. {paths[0]} is "
                           f"missing)"}
    if stride < 1:
        raise ValueError(f"eval.dcre_stride: expected >= 1, got {stride}")
    K_of, source = depth_intrinsics(dataset, name, intrinsics)
    T_pred = np.asarray(tq_to_matrix(np.asarray(pred.t), np.asarray(pred.q)), np.float64)
    T_gt = np.asarray(dataset.poses, np.float64)
    values = np.full(n, np.nan)
    missing, no_valid = [], []
    t0 = time.perf_counter()
    S = np.diag([1.0 / stride, 1.0 / stride, 1.0])
    for i in range(n):
        depth = read_depth(paths[i]) if have[i] else None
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
