r"""Oxford RobotCar: the centre stereo camera with INS ground truth.

Layout of one traversal as downloaded (``<root>/<traversal>/`` or
``<root>/<scene>/<traversal>/``)::

    <traversal>/stereo.timestamps               "<µs timestamp> <chunk>" per line
    <traversal>/stereo/centre/<ts>.png          raw Bayer GBRG, 1280x960
    <traversal>/stereo/centre_processed/<ts>.png  written by `org-pyg prepare robotcar`
    <traversal>/gps/ins.csv                     header timestamp,ins_status,latitude,...

Ground truth is computed here, without the SDK: for each image timestamp the two
bracketing ``INS_SOLUTION_GOOD`` rows of ``gps/ins.csv`` are interpolated by the
timestamp fraction ``f = (ts - t0) / (t1 - t0)``, linearly in position and by slerp
in rotation. A row's pose is camera-to-world in absolute UTM metres: position
``(northing, easting, altitude)`` and rotation ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``
(radians). Each image gets the pose at its *own* timestamp (the SDK's helper
inserts the query into the caller's list in place, which shifts every pose by one
frame; nothing here mutates its inputs). A timestamp outside the range of good INS
rows is an error naming the traversal.

Preprocessing (:func:`prepare_robotcar`, ``org-pyg prepare robotcar``): demosaic
GBRG with OpenCV, optionally undistort with the SDK's look-up table of the
``stereo_narrow_left`` camera model (see :class:`Undistorter`), resize the short
side to 256 and write ``stereo/centre_processed/<ts>.png``.
"""
from __future__ import annotations

import csv
import io
import math
import warnings
from pathlib import Path
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from ..._errors import DataFileError
from ..._io import atomic_write
from ...geometry import (quaternion_slerp, quaternion_to_rotation_matrix,
                              rotation_matrix_to_quaternion)
from .._files import read_text, reading
from ..stats import PoseStats
from .common import (FrameIndex, PathLike, RelocDataset, StatsWarning, read_rgb,
                     resize_short_side)

#: Named test traversals of the "full" route.
ALIASES: Dict[str, str] = {
    "FULL1": "2014-12-09-13-21-02",
    "FULL2": "2014-12-12-10-45-15",
    "FULL3": "2014-11-25-09-18-32",
    "FULL4": "2014-12-16-09-14-09",
    "FULL5": "2015-10-30-13-52-14",
}

#: Traversals of each route and split.
TRAVERSALS: Dict[str, Dict[str, Tuple[str, ...]]] = {
    "full": {
        "train": ("2014-11-28-12-07-13", "2014-12-02-15-30-08"),
        "test": tuple(ALIASES[f"FULL{i}"] for i in range(1, 6)),
    },
}

#: Translation statistics of the "full" training split (absolute UTM metres).
POSE_STATS: Dict[str, PoseStats] = {
    "full": PoseStats(np.array([5735463.55, 620011.05, 104.42]),
                      np.array([369.80, 265.42, 3.11])),
}

#: OpenCV conversion for GBRG mosaics. OpenCV names Bayer patterns after the second
#: row's second and third pixels, so GBRG (G B / R G) is its "GR" code
#: (== ``COLOR_BayerGBRG2RGB`` in OpenCV >= 4.8).
BAYER_GBRG_TO_RGB = cv2.COLOR_BayerGR2RGB

CAMERA_MODEL = "stereo_narrow_left"
GOOD = "INS_SOLUTION_GOOD"
INS_COLUMNS = ("timestamp", "ins_status", "northing", "easting", "altitude", "roll", "pitch",
               "yaw")


# --------------------------------------------------------------------------- files
#: The range of a timestamp (µs since the epoch, int64).
_TIMESTAMP_MAX = np.iinfo(np.int64).max


def _timestamp(text: str, where: str, what: str) -> int:
    """An int64 µs timestamp ``>= 0`` parsed from ``text``; DataFileError naming
    ``where`` (the file and line) and ``what`` it should be otherwise."""
    text = text.strip()
    # int() also reads "1_000", "+5" and other scripts' digits (a timestamp is ASCII),
    # and refuses more than 4300 digits with a ValueError of its own
    if not (text.isascii() and text.isdigit() and len(text) <= 19) \
            or int(text) > _TIMESTAMP_MAX:
        raise DataFileError(f"{where}: {what}")
    return int(text)


def read_timestamps(path: PathLike) -> np.ndarray:
    """Image timestamps of a ``stereo.timestamps`` file (``<µs> <chunk>`` per line).

    Returns:
        int64 ``[N]`` microseconds, in file order.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file and line, for text that is not UTF-8, a
            line whose first field is not a timestamp (an integer in
            ``0 .. 2^63 - 1``), or no timestamp at all.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RobotCar timestamps file not found: {path} (expected lines "
                                f"'<timestamp in µs> <chunk>')")
    out = []
    text = read_text(path, "lines '<timestamp in µs> <chunk>'")
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        out.append(_timestamp(parts[0], f"{path}, line {lineno}",
                              f"expected '<timestamp in µs> <chunk>', got {line!r}"))
    if not out:
        raise DataFileError(f"{path}: no timestamps")
    return np.asarray(out, dtype=np.int64)


def read_ins(path: PathLike) -> Dict[str, np.ndarray]:
    """The columns of ``gps/ins.csv`` needed for poses.

    Returns:
        ``{"timestamp": int64 [M] µs, "ins_status": str [M], "northing", "easting",
        "altitude": float64 [M] metres, "roll", "pitch", "yaw": float64 [M]
        radians}``, in file order.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file (and line and field), for text that is not
            UTF-8 CSV, a header without the needed columns, a short row, a
            timestamp that is not an integer in ``0 .. 2^63 - 1`` or a value that
            is not a finite number.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RobotCar INS file not found: {path} (expected gps/ins.csv "
                                f"with header timestamp,ins_status,...,roll,pitch,yaw)")
    text = read_text(path, "the INS CSV of the gps download")
    with reading(path, "CSV", csv.Error):
        reader = csv.reader(io.StringIO(text, newline=""))
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataFileError(f"{path}: empty file (expected a header line)") from None
        missing = [c for c in INS_COLUMNS if c not in header]
        if missing:
            raise DataFileError(f"{path}: missing column(s) {missing} in the header {header}")
        col = {c: header.index(c) for c in INS_COLUMNS}
        rows = []
        for lineno, row in enumerate(reader, 2):
            if not row or not "".join(row).strip():
                continue
            if len(row) < len(header):
                raise DataFileError(f"{path}, line {lineno}: {len(row)} fields, expected "
                                    f"{len(header)}")
            rows.append((lineno, row))
    out: Dict[str, np.ndarray] = {}
    out["timestamp"] = np.array([
        _timestamp(r[col["timestamp"]], f"{path}, line {n}",
                   "field 'timestamp' is not an integer in 0 .. 2^63 - 1 (µs)")
        for n, r in rows], np.int64)
    out["ins_status"] = np.array([r[col["ins_status"]].strip() for _, r in rows], dtype=str)
    for c in INS_COLUMNS[2:]:
        values = []
        for n, r in rows:
            try:
                values.append(float(r[col[c]]))
            except ValueError:
                raise DataFileError(f"{path}, line {n}: field {c!r} is not a number") from None
            if not math.isfinite(values[-1]):
                raise DataFileError(f"{path}, line {n}: field {c!r} is not a finite number, "
                                    f"got {r[col[c]]!r}")
        out[c] = np.array(values, np.float64)
    return out


# --------------------------------------------------------------------------- poses
def euler_to_rotation(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``R = Rz(yaw) · Ry(pitch) · Rx(roll)``; angles in radians, ``[...]`` →
    ``[..., 3, 3]``."""
    roll, pitch, yaw = (np.asarray(a, np.float64) for a in (roll, pitch, yaw))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(np.broadcast(roll, pitch, yaw).shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def interpolate_ins(ins: Dict[str, np.ndarray], timestamps: np.ndarray,
                    traversal: str = "") -> np.ndarray:
    """INS poses at ``timestamps``, from the ``INS_SOLUTION_GOOD`` rows of ``ins``.

    Args:
        ins: as returned by :func:`read_ins`.
        timestamps: int64 ``[N]`` query times (µs); not modified, any order.
        traversal: name used in error messages.

    Returns:
        float64 ``[N, 4, 4]`` camera-to-world poses, absolute UTM metres
        (northing, easting, altitude).

    Raises:
        ValueError: fewer than two good rows, or a query outside their time range.
    """
    where = f"RobotCar traversal {traversal}" if traversal else "RobotCar"
    good = ins["ins_status"] == GOOD
    t = ins["timestamp"][good]
    if t.size < 2:
        raise ValueError(f"{where}: gps/ins.csv has {int(t.size)} {GOOD} rows; at least two "
                         f"are needed to interpolate")
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # duplicate times: first row wins
    order, t = order[keep], t[keep]
    pick = lambda c: ins[c][good][order]  # noqa: E731
    pos = np.stack([pick("northing"), pick("easting"), pick("altitude")], axis=-1)
    rot = euler_to_rotation(pick("roll"), pick("pitch"), pick("yaw"))

    ts = np.asarray(timestamps, dtype=np.int64).reshape(-1)
    outside = (ts < t[0]) | (ts > t[-1])
    if outside.any():
        raise ValueError(f"{where}: {int(outside.sum())} image timestamp(s) outside the "
                         f"{GOOD} INS range [{t[0]}, {t[-1]}] µs, e.g. {int(ts[outside][0])}")
    hi = np.clip(np.searchsorted(t, ts, side="left"), 1, t.size - 1)
    lo = hi - 1
    frac = (ts - t[lo]).astype(np.float64) / (t[hi] - t[lo]).astype(np.float64)
    out = np.zeros((ts.size, 4, 4))
    out[:, :3, 3] = pos[lo] + frac[:, None] * (pos[hi] - pos[lo])
    q = quaternion_slerp(rotation_matrix_to_quaternion(rot[lo]),
                         rotation_matrix_to_quaternion(rot[hi]), frac)
    out[:, :3, :3] = quaternion_to_rotation_matrix(q)
    out[:, 3, 3] = 1.0
    return out


# --------------------------------------------------------------------------- images
def demosaic(raw: np.ndarray) -> np.ndarray:
    """Raw GBRG Bayer ``[H, W]`` (uint8 or uint16) → RGB ``[H, W, 3]`` of the same
    dtype (OpenCV's bilinear demosaicing)."""
    raw = np.asarray(raw)
    if raw.ndim != 2:
        raise ValueError(f"demosaic: expected a single-channel Bayer image [H, W], got shape "
                         f"{list(raw.shape)}")
    return cv2.cvtColor(np.ascontiguousarray(raw), BAYER_GBRG_TO_RGB)


class Undistorter:
    """Undistortion by the RobotCar SDK's bilinear look-up table.

    Accepted ``camera_model``: the SDK's ``models`` folder (the file
    ``stereo_narrow_left_distortion_lut.bin`` is taken from it) or that ``.bin``
    file itself. The file holds float64 values, the ``H·W`` source x (column)
    coordinates of every output pixel in row-major order followed by the ``H·W``
    source y (row) coordinates; the image it applies to must have ``H·W`` pixels
    (1280x960 for the raw centre images). Output pixel ``(r, c)`` takes the input
    bilinearly sampled at ``(x[r, c], y[r, c])``.
    """

    def __init__(self, camera_model: PathLike, model: str = CAMERA_MODEL):
        path = Path(camera_model)
        if path.is_dir():
            path = path / f"{model}_distortion_lut.bin"
        if not path.is_file():
            raise FileNotFoundError(f"RobotCar camera model not found: {path} (expected the "
                                    f"SDK's models folder or its {model}_distortion_lut.bin)")
        lut = np.fromfile(path, dtype=np.float64)
        if lut.size == 0 or lut.size % 2:
            raise DataFileError(f"{path}: expected an even number of float64 values (x then y "
                                f"source coordinates), got {lut.size}")
        self.path = path
        self.lut = lut.reshape(2, -1)

    def __call__(self, img: np.ndarray) -> np.ndarray:
        h, w = img.shape[:2]
        if h * w != self.lut.shape[1]:
            raise ValueError(f"{self.path}: the look-up table covers {self.lut.shape[1]} pixels "
                             f"but the image is {w}x{h} (undistort before resizing)")
        mx = self.lut[0].reshape(h, w).astype(np.float32)
        my = self.lut[1].reshape(h, w).astype(np.float32)
        return cv2.remap(img, mx, my, interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def process_raw(raw: np.ndarray, size: Optional[int] = 256,
                undistort: Optional[Undistorter] = None) -> np.ndarray:
    """Raw GBRG ``[H, W]`` → RGB ``uint8``: demosaic, undistort (optional), resize the
    short side to ``size``. 16-bit input is scaled to 8 bits."""
    rgb = demosaic(raw)
    if undistort is not None:
        rgb = undistort(rgb)
    if rgb.dtype == np.uint16:
        rgb = (rgb.astype(np.float32) / 257.0).round().astype(np.uint8)
    return resize_short_side(rgb, size)


def read_raw(path: PathLike) -> np.ndarray:
    """A raw Bayer centre image as stored, ``[H, W]`` uint8 or uint16.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file, when it cannot be decoded or has several
            channels.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RobotCar raw image not found: {path} (expected a Bayer GBRG "
                                f"PNG from the stereo_centre download)")
    with reading(path, "an image (raw Bayer)", cv2.error):
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataFileError(f"{path}: could not be decoded as an image (raw Bayer)")
    if raw.ndim == 3:
        raise DataFileError(f"{path}: expected a single-channel raw Bayer image, got "
                            f"{raw.shape[2]} channels (already demosaiced?)")
    return raw


# --------------------------------------------------------------------------- traversals
def resolve_traversals(scene: str, split: str,
                       traversal: Union[None, str, Sequence[str]] = None) -> List[str]:
    """Traversal folder names: the given ones (``FULL1`` ... aliases resolved) or
    those of ``scene``'s ``split``."""
    if traversal is None:
        if scene not in TRAVERSALS:
            raise ValueError(f"RobotCar: unknown scene {scene!r}; known routes "
                             f"{sorted(TRAVERSALS)} (or pass traversal=...)")
        return list(TRAVERSALS[scene][split])
    names = [traversal] if isinstance(traversal, str) else list(traversal)
    if not names:
        raise ValueError("RobotCar: traversal list is empty")
    return [ALIASES.get(n.upper(), n) for n in names]


def find_traversal_dir(root: Path, scene: str, traversal: str) -> Path:
    """``<root>/<scene>/<traversal>`` if present, else ``<root>/<traversal>``."""
    candidates = [root / scene / traversal, root / traversal]
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError(f"RobotCar traversal folder not found: tried "
                            f"{', '.join(str(c) for c in candidates)} (expected "
                            f"stereo.timestamps, stereo/centre/ and gps/ins.csv inside)")


class RobotCar(RelocDataset):
    r"""Oxford RobotCar, centre camera, poses from the INS.

    Args:
        root (str or Path): folder holding the traversal folders (directly, or in
            a ``<scene>`` sub-folder).
        scene (str): route, ``"full"``. (default: ``"full"``)
        split (str): ``"train"`` or ``"test"``.
        traversal (str or list, optional): only these traversals (folder names or
            ``FULL1`` ... ``FULL5``); default: all of the split.
        images (str): ``"processed"`` (``stereo/centre_processed``), ``"raw"``
            (``stereo/centre``, demosaiced on reading) or ``"auto"`` (processed
            where that folder exists). (default: ``"auto"``)
        camera_model (str or Path, optional): undistortion for raw images, see
            :class:`Undistorter`.
        skip_missing (bool): leave out timestamps whose image file does not exist
            (a partial download), with a warning that counts them; otherwise a
            missing image is an error when it is read. (default: ``False``)
        **kwargs: see :class:`~org_pyg.data.datasets.common.RelocDataset`.

    Pose statistics default to the paper's "full" numbers (:data:`POSE_STATS`)
    when no ``pose_stats.txt`` is in :attr:`stats_dir` (``<root>/<scene>``).
    Detection files are keyed on the processed image path
    (``stereo/centre_processed.npz/<ts>.npz``) whichever images are read.

    Attributes (besides the base's):
        timestamps: int64 ``[N]`` µs of each frame.
        traversals: the traversal names read.
    """

    name: ClassVar[str] = "RobotCar"
    splits: ClassVar[Tuple[str, ...]] = ("train", "test")

    def __init__(self, root: PathLike, scene: str = "full", split: str = "train", *,
                 traversal: Union[None, str, Sequence[str]] = None, images: str = "auto",
                 camera_model: Optional[PathLike] = None, skip_missing: bool = False,
                 **kwargs):
        if images not in ("auto", "processed", "raw"):
            raise ValueError(f"RobotCar: images must be 'auto', 'processed' or 'raw', got "
                             f"{images!r}")
        if split not in self.splits:
            raise ValueError(f"RobotCar: unknown split {split!r}; expected one of "
                             f"{list(self.splits)}")
        self.traversals = resolve_traversals(scene, split, traversal)
        self.images = images
        self.skip_missing = skip_missing
        self.undistort = Undistorter(camera_model) if camera_model is not None else None
        super().__init__(root, scene, split, **kwargs)

    def _root_contents(self) -> str:
        return "the traversal folders (e.g. 2014-11-28-12-07-13)"

    def _index(self) -> FrameIndex:
        images, det_images, poses, names, stamps, raw_flags = [], [], [], [], [], []
        for trav in self.traversals:
            tdir = find_traversal_dir(self.root, self.scene, trav)
            ts = read_timestamps(tdir / "stereo.timestamps")
            ins = read_ins(tdir / "gps" / "ins.csv")
            processed = tdir / "stereo" / "centre_processed"
            use_raw = self.images == "raw" or (self.images == "auto" and not processed.is_dir())
            folder = tdir / "stereo" / ("centre" if use_raw else "centre_processed")
            pose = interpolate_ins(ins, ts, trav)
            if self.skip_missing:
                present = np.array([(folder / f"{t}.png").is_file() for t in ts.tolist()], bool)
                if not present.all():
                    warnings.warn(f"RobotCar {trav}: left out {int((~present).sum())} of "
                                  f"{ts.size} timestamps whose image is missing from {folder}",
                                  UserWarning, stacklevel=3)
                ts, pose = ts[present], pose[present]
            poses.append(pose)
            images += [str(folder / f"{t}.png") for t in ts.tolist()]
            det_images += [str(processed / f"{t}.png") for t in ts.tolist()]
            names += [trav] * ts.size
            stamps.append(ts)
            raw_flags += [use_raw] * ts.size
        self.timestamps = np.concatenate(stamps)
        self._raw = raw_flags
        return FrameIndex(images, np.concatenate(poses), names,
                          detection_image_paths=det_images)

    def default_stats_dir(self) -> Path:
        return self.root / self.scene

    def default_pose_stats(self) -> PoseStats:
        if self.scene in POSE_STATS:
            return POSE_STATS[self.scene]
        if self.split == self.splits[0]:
            from ..stats import compute_pose_stats

            return compute_pose_stats(self.poses)
        warnings.warn(f"RobotCar {self.scene}: no {self.pose_stats_path} and no default "
                      f"statistics for this route; translations are not normalised (write "
                      f"them with `org-pyg stats robotcar`)", StatsWarning, stacklevel=4)
        return PoseStats.identity()

    def read_image(self, index: int) -> np.ndarray:
        if not self._raw[index]:
            return read_rgb(self.image_paths[index], f"RobotCar processed image of frame {index}",
                            "an RGB PNG written by `org-pyg prepare robotcar`")
        # raw: demosaic (+ undistort) at full resolution; the base resizes afterwards
        return process_raw(read_raw(self.image_paths[index]), None, self.undistort)


# --------------------------------------------------------------------------- prepare
def _write_png_atomic(path: Path, rgb: np.ndarray) -> None:
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not write {path}: PNG encoding failed")
    atomic_write(path, png.tobytes())


def prepare_robotcar(root: PathLike, traversals: Union[None, str, Sequence[str]] = None,
                     scene: str = "full", camera_model: Optional[PathLike] = None,
                     size: Optional[int] = 256, skip_missing: bool = False,
                     overwrite: bool = False, progress: bool = True) -> Dict[str, int]:
    """Demosaic, undistort (optional) and resize the raw centre images.

    For each traversal (default: every one of ``scene``'s train and test splits
    found under ``root``), each timestamp of ``stereo.timestamps`` is processed from
    ``stereo/centre/<ts>.png`` to ``stereo/centre_processed/<ts>.png``. Outputs that
    exist are skipped (so an interrupted run resumes), each is written to a
    temporary name and renamed.

    Args:
        root: folder of the traversal folders (or of ``<scene>/<traversal>``).
        traversals: names or ``FULLn`` aliases; default: all of ``scene``.
        camera_model: see :class:`Undistorter`; ``None`` skips undistortion.
        size: short side of the outputs; ``None`` keeps 1280x960.
        skip_missing: skip timestamps whose raw image is absent (partial downloads)
            instead of failing before any work.
        overwrite: re-process existing outputs.
        progress: show a tqdm bar.

    Returns:
        ``{"written": n, "skipped_existing": n, "missing": n}``.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"RobotCar root not found: {root} (expected the traversal "
                                f"folders)")
    if traversals is None:
        if scene not in TRAVERSALS:
            raise ValueError(f"RobotCar: unknown scene {scene!r}; known routes "
                             f"{sorted(TRAVERSALS)} (or pass traversals)")
        names = [t for split in ("train", "test") for t in TRAVERSALS[scene][split]]
        dirs = []
        for t in names:
            try:
                dirs.append(find_traversal_dir(root, scene, t))
            except FileNotFoundError:
                continue
        if not dirs:
            raise FileNotFoundError(f"RobotCar: none of the {scene!r} traversals {names} "
                                    f"found under {root}")
    else:
        dirs = [find_traversal_dir(root, scene, t)
                for t in resolve_traversals(scene, "train", traversals)]
    undistort = Undistorter(camera_model) if camera_model is not None else None

    jobs, missing = [], []
    for tdir in dirs:
        ts = read_timestamps(tdir / "stereo.timestamps")
        src_dir, dst_dir = tdir / "stereo" / "centre", tdir / "stereo" / "centre_processed"
        for t in ts.tolist():
            src, dst = src_dir / f"{t}.png", dst_dir / f"{t}.png"
            if not src.is_file():
                missing.append(src)
            else:
                jobs.append((src, dst))
    if missing and not skip_missing:
        shown = ", ".join(str(m) for m in missing[:3])
        raise FileNotFoundError(f"RobotCar: {len(missing)} raw image(s) listed in "
                                f"stereo.timestamps are missing, e.g. {shown} (expected Bayer "
                                f"PNGs in stereo/centre/; pass --skip-missing to process the "
                                f"rest)")
    written = existing = 0
    it = jobs
    if progress:
        from tqdm import tqdm

        it = tqdm(jobs, desc="RobotCar prepare", unit="img")
    for src, dst in it:
        if dst.exists() and not overwrite:
            existing += 1
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        _write_png_atomic(dst, process_raw(read_raw(src), size, undistort))
        written += 1
    return {"written": written, "skipped_existing": existing, "missing": len(missing)}


__all__ = ["RobotCar", "ALIASES", "TRAVERSALS", "POSE_STATS", "BAYER_GBRG_TO_RGB",
           "read_timestamps", "read_ins", "euler_to_rotation", "interpolate_ins", "demosaic",
           "Undistorter", "process_raw", "read_raw", "resolve_traversals",
           "find_traversal_dir", "prepare_robotcar"]
