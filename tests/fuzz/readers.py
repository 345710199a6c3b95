"""Every reader of user files, with a valid file to mutate, the mutations that fit
its format, and what a correct load returns; and :func:`run_case`, the property
each mutated file must satisfy.

The property: reading a file ends in a correct load (``check`` passes) or in one
of the package's own errors (an :class:`org_pyg._errors.InputError`) whose message
names the file (and the field, where the mutation broke one), within
:data:`HANG_SECONDS`. Any other exception propagates; a YAML payload must not run.
"""
from __future__ import annotations

import faulthandler
import sys
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Tuple

import numpy as np

from org_pyg._errors import InputError

from . import strategies as S

#: A case taking longer than this is a hang: faulthandler prints every thread's
#: stack and ends the process (a C loop is not interruptible any other way).
HANG_SECONDS = 60
#: The file a YAML payload would create if it ran.
MARKER = "payload-ran"
ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Reader:
    """A reader of one file format.

    Attributes:
        name: shown in the benchmark's table.
        filename: the name the mutated file is written under.
        good: ``good()`` → the bytes of a valid file.
        cases: ``cases(good bytes, marker path)`` → a strategy of ``bytes`` or of
            ``(bytes, field)``.
        read: reads the file at a path, through the public API.
        check: asserts that a load is correct.
        names: ``names(path)`` → the text an error message must hold.
    """
    name: str
    filename: str
    good: Callable[[], bytes]
    cases: Callable[[bytes, Path], Any]
    read: Callable[[Path], Any]
    check: Callable[[Any], None]
    names: Callable[[Path], str] = str


# --------------------------------------------------------------------------- valid files
@lru_cache(maxsize=None)
def _fixtures() -> Path:
    """One folder with a tiny 7-Scenes, RIO10 and RobotCar download (built once per
    process, removed at exit)."""
    from tests.data.fixtures import make_rio10, make_robotcar, make_seven_scenes

    tmp = tempfile.TemporaryDirectory(prefix="org-pyg-fuzz-")
    _fixtures.tmp = tmp  # kept alive with the cache
    root = Path(tmp.name)
    make_seven_scenes(root / "7scenes", frames=2)
    make_rio10(root / "rio10", frames=2)
    make_robotcar(root / "robotcar", images=3)
    return root


def _file(rel: str) -> Callable[[], bytes]:
    return lambda: (_fixtures() / rel).read_bytes()


def _npz() -> bytes:
    return S.npz_bytes({"bbox": np.array([[40.0, 30.0, 20.0, 10.0, 0.9],
                                          [100.0, 120.0, 50.0, 60.0, 0.5]], np.float32),
                        "idx": np.array([1, 3], np.int64),
                        "label_nm": np.array(["chair", "kitchen cabinet"]),
                        "image_size": np.array([160, 120], np.int64)})


def _npz_arrays(data: bytes) -> Dict[str, np.ndarray]:
    import io

    with np.load(io.BytesIO(data)) as z:
        return {k: z[k] for k in z.files}


def _pose_stats() -> bytes:
    return b"1.5 -2.0 0.25\n0.5 1.0 2.0\n"


def _pixel_stats() -> bytes:
    return b"0.485 0.456 0.406\n0.052 0.050 0.051\n"


def _rio10_poses() -> bytes:
    return (b"seq01_02/frame-000000 0.9 0.1 -0.2 0.3 1.0 2.0 3.0\n"
            b"# a comment\n\n"
            b"seq01_02/frame-000001 1 0 0 0 -1.5 0.25 8\n")


def _config_text() -> str:
    return (ROOT / "org_pyg" / "configs" / "synthetic" / "orgposenet.yaml").read_text()


def _grid_text() -> str:
    return (ROOT / "org_pyg" / "configs" / "ablation" / "keep_ratios.yaml").read_text()


def _png(img: np.ndarray) -> Callable[[], bytes]:
    return lambda: S.png_bytes(img)


# --------------------------------------------------------------------------- checks
def _finite(*arrays) -> None:
    for a in arrays:
        assert np.all(np.isfinite(np.asarray(a, np.float64))), a


def _check_detections(det) -> None:
    from org_pyg.data import Detections

    assert isinstance(det, Detections)
    n = len(det)
    assert det.boxes.shape == (n, 4) and det.boxes.dtype == np.float32
    assert det.class_ids.shape == (n,) and det.class_ids.dtype == np.int64
    assert det.scores.shape == (n,) and len(det.class_names) == n
    _finite(det.boxes, det.scores)
    assert np.all((det.boxes >= 0) & (det.boxes <= 1)) and np.all(det.class_ids >= 0)
    assert all(isinstance(c, str) for c in det.class_names)
    w, h = det.image_size
    assert isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0
    det.to_data()


def _check_pose(pose) -> None:
    assert pose.shape == (4, 4) and pose.dtype == np.float64
    if np.all(np.isfinite(pose)):
        R = pose[:3, :3]
        assert np.abs(R @ R.T - np.eye(3)).max() <= 1e-3 and abs(np.linalg.det(R) - 1) <= 1e-3
        assert np.abs(pose[3] - [0, 0, 0, 1]).max() <= 1e-3


def _check_split(seqs) -> None:
    assert seqs and all(isinstance(s, str) and s.startswith("seq-") for s in seqs)


def _check_intrinsics(k) -> None:
    assert isinstance(k, dict)
    for name, v in k.items():
        assert isinstance(name, str) and name and len(v) == 4
        _finite(v)
        assert v[0] > 0 and v[1] > 0, v


def _check_labels(labels) -> None:
    assert isinstance(labels, dict)
    for iid, label in labels.items():
        assert isinstance(iid, int) and isinstance(label, str)
        assert label and label == label.strip().lower()


def _check_mask(m) -> None:
    assert m.ndim == 2 and m.dtype.kind in "iu" and m.size > 0


def _check_rio10_poses(result) -> None:
    from org_pyg.eval.rio10_format import FRAME_NAME

    names, T = result
    T = np.asarray(T)
    assert len(names) == len(set(names)) == len(T) and T.shape == (len(names), 4, 4)
    assert all(FRAME_NAME.match(n) for n in names)
    _finite(T)
    R = T[:, :3, :3]
    assert np.all(np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)) < 1e-6)


def _check_timestamps(ts) -> None:
    assert ts.dtype == np.int64 and ts.ndim == 1 and ts.size > 0 and np.all(ts >= 0)


def _check_ins(ins) -> None:
    from org_pyg.data.datasets.robotcar import INS_COLUMNS

    n = ins["timestamp"].size
    assert set(ins) == set(INS_COLUMNS) and all(v.shape == (n,) for v in ins.values())
    assert ins["timestamp"].dtype == np.int64 and np.all(ins["timestamp"] >= 0)
    _finite(*(ins[c] for c in INS_COLUMNS[2:]))


def _check_rgb(img) -> None:
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.size > 0


def _check_depth(d) -> None:
    assert d.ndim == 2 and d.dtype.kind in "uif" and d.size > 0


def _check_stats(s) -> None:
    _finite(s.mean, *(getattr(s, a) for a in ("std", "var") if hasattr(s, a)))


def _check_config(cfg) -> None:
    from org_pyg.train.config import TrainConfig, config_to_dict

    assert isinstance(cfg, TrainConfig)
    config_to_dict(cfg)


def _check_grid(cells) -> None:
    assert cells and cells[0].name == "base" or any(c.name == "base" for c in cells)
    assert len({c.name for c in cells}) == len(cells)
    assert all(isinstance(o, str) and "=" in o for c in cells for o in c.overrides)


# --------------------------------------------------------------------------- readers
def _read_npz(p):
    from org_pyg.data import load_npz
    return load_npz(p)


def _read_pose(p):
    from org_pyg.data.datasets.common import read_pose_file
    return read_pose_file(p)


def _read_split(p):
    from org_pyg.data.datasets.seven_scenes import read_split_file
    return read_split_file(p)


def _read_intrinsics(p):
    from org_pyg.data.datasets.rio10 import read_intrinsics
    return read_intrinsics(p)


def _read_labels(p):
    from org_pyg.data.datasets.rio10 import read_instance_labels
    return read_instance_labels(p)


def _read_mask(p):
    from org_pyg.data.datasets.rio10 import read_instance_mask
    return read_instance_mask(p)


def _read_rio10_poses(p):
    from org_pyg.eval.rio10_format import read_poses
    return read_poses(p)


def _read_timestamps(p):
    from org_pyg.data.datasets.robotcar import read_timestamps
    return read_timestamps(p)


def _read_ins(p):
    from org_pyg.data.datasets.robotcar import read_ins
    return read_ins(p)


def _read_bayer(p):
    from org_pyg.data.datasets.robotcar import process_raw, read_raw
    return process_raw(read_raw(p), None)


def _read_rgb(p):
    from org_pyg.data.datasets.common import read_rgb
    return read_rgb(p)


def _read_image_size(p):
    from org_pyg.data.datasets.common import read_image_size
    return read_image_size(p)


def _check_size(size) -> None:
    w, h = size
    assert isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0


def _read_depth(p):
    from org_pyg.eval.depth import read_depth
    return read_depth(p)


def _read_pose_stats(p):
    from org_pyg.data.stats import read_pose_stats
    return read_pose_stats(p)


def _read_pixel_stats(p):
    from org_pyg.data.stats import read_pixel_stats
    return read_pixel_stats(p)


def _read_config(p):
    from org_pyg.train.config import load_config
    return load_config(p)


def _read_override(p):
    from org_pyg.train.config import load_config
    return load_config(None, [p.read_bytes().decode("utf-8", "surrogateescape")])


def _read_grid(p):
    from org_pyg.experiments.ablation.grid import load_grid
    return load_grid(p)


def _checkpoint() -> bytes:
    """A small training checkpoint, written by the package's writer."""
    import torch

    from org_pyg.train.checkpoint import save_checkpoint
    from org_pyg.train.engine import rng_state

    folder = Path(tempfile.mkdtemp(prefix="org-pyg-fuzz-ckpt-"))
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters())
    net(torch.ones(1, 3)).sum().backward()
    opt.step()
    state = {"model": net.state_dict(), "criterion": {}, "optimizer": opt.state_dict(),
             "schedule": {}, "epoch": 1, "step_in_epoch": 0, "global_step": 3,
             "rng": [rng_state()], "config": {"seed": 0}, "pose_stats": None}
    path = save_checkpoint(state, folder / "last.pt")
    data = path.read_bytes()
    path.unlink()
    folder.rmdir()
    return data


@lru_cache(maxsize=None)
def _checkpoint_state():
    from org_pyg.train.checkpoint import load_checkpoint

    folder = Path(tempfile.mkdtemp(prefix="org-pyg-fuzz-ckpt-"))
    path = folder / "last.pt"
    path.write_bytes(_good("checkpoint (load_checkpoint)"))
    try:
        return load_checkpoint(path)
    finally:
        path.unlink()
        folder.rmdir()


def _read_checkpoint(p):
    from org_pyg.train.checkpoint import load_checkpoint
    return load_checkpoint(p)


def _check_checkpoint(state) -> None:
    assert isinstance(state, dict)


def _read_training_state(p):
    """What ``--resume`` does with a file before training: load, check the entries,
    load the weights into the network and the optimiser."""
    import torch

    from org_pyg.train.checkpoint import (RESUME_KEYS, check_training_state,
                                          load_checkpoint, load_weights)
    state = check_training_state(load_checkpoint(p), p, RESUME_KEYS)
    net = torch.nn.Linear(3, 2)
    load_weights(net, state["model"], p, "model")
    load_weights(torch.optim.Adam(net.parameters()), state["optimizer"], p, "optimizer")
    return state


def _config_keys():
    from org_pyg.train.config import TrainConfig, config_to_dict
    return S._dotted(config_to_dict(TrainConfig()))


def _text(good: bytes, marker: Path):
    return S.text_mutations(good)


def _png_cases(good: bytes, marker: Path):
    return S.png_cases(good)


_RNG = np.random.default_rng(0)
_SEVEN = "7scenes/chess/seq-01/frame-000000"
_RIO = "rio10/seq01/seq01_01/frame-000000"
_CAR = "robotcar/2014-11-28-12-07-13"

READERS: Tuple[Reader, ...] = (
    Reader("detections .npz (load_npz)", "frame.npz", _npz,
           lambda g, m: S.npz_cases(_npz_arrays(g)), _read_npz, _check_detections),
    Reader("pose .txt (read_pose_file)", "frame.pose.txt", _file(f"{_SEVEN}.pose.txt"),
           _text, _read_pose, _check_pose),
    Reader("7-Scenes split file", "TrainSplit.txt", _file("7scenes/chess/TrainSplit.txt"),
           _text, _read_split, _check_split),
    Reader("RIO10 intrinsics.txt", "intrinsics.txt", _file("rio10/intrinsics.txt"),
           _text, _read_intrinsics, _check_intrinsics),
    Reader("RIO10 instances.txt", "instances.txt", _file("rio10/seq01/seq01_01/instances.txt"),
           _text, _read_labels, _check_labels),
    Reader("RIO10 instance PNG", "frame.instances.png", _file(f"{_RIO}.instances.png"),
           _png_cases, _read_mask, _check_mask),
    Reader("RIO10 pose text (rio10_format)", "poses.txt", _rio10_poses, _text,
           _read_rio10_poses, _check_rio10_poses),
    Reader("RobotCar stereo.timestamps", "stereo.timestamps",
           _file(f"{_CAR}/stereo.timestamps"), _text, _read_timestamps, _check_timestamps),
    Reader("RobotCar gps/ins.csv", "ins.csv", _file(f"{_CAR}/gps/ins.csv"), _text, _read_ins,
           _check_ins),
    Reader("RobotCar Bayer PNG", "raw.png", _png(_RNG.integers(0, 256, (12, 16), np.uint8)),
           _png_cases, _read_bayer, _check_rgb),
    Reader("colour PNG (read_rgb)", "frame.color.png", _file(f"{_SEVEN}.color.png"),
           _png_cases, _read_rgb, _check_rgb),
    Reader("image header (read_image_size)", "frame.color.png", _file(f"{_SEVEN}.color.png"),
           _png_cases, _read_image_size, _check_size),
    Reader("depth PNG (read_depth)", "frame.depth.png", _file(f"{_SEVEN}.depth.png"),
           _png_cases, _read_depth, _check_depth),
    Reader("pose_stats.txt", "pose_stats.txt", _pose_stats, _text, _read_pose_stats,
           _check_stats),
    Reader("pixel stats.txt", "stats.txt", _pixel_stats, _text, _read_pixel_stats,
           _check_stats),
    Reader("config YAML (load_config)", "config.yaml", lambda: _config_text().encode(),
           lambda g, m: S.yaml_cases(g.decode(), str(m)), _read_config, _check_config),
    Reader("--set KEY=VALUE", "override.txt", lambda: b"epochs=3",
           lambda g, m: S.override_cases(_config_keys(), str(m)).map(
               lambda s: s.encode("utf-8", "surrogateescape")),
           _read_override, _check_config, names=lambda p: "--set"),
    Reader("ablation grid YAML", "grid.yaml", lambda: _grid_text().encode(),
           lambda g, m: S.yaml_cases(g.decode(), str(m)), _read_grid, _check_grid),
    Reader("checkpoint (load_checkpoint)", "last.pt", _checkpoint,
           lambda g, m: S.checkpoint_cases(g, str(m)), _read_checkpoint, _check_checkpoint),
    Reader("training state (--resume)", "last.pt", _checkpoint,
           lambda g, m: S.training_state_cases(_checkpoint_state(), str(m)),
           _read_training_state, _check_checkpoint),
)
BY_NAME: Dict[str, Reader] = {r.name: r for r in READERS}


def strategy(reader: Reader, folder: Path):
    """The strategy of ``(bytes, field)`` cases of ``reader``, whose YAML payloads
    would create ``folder / MARKER``."""
    from hypothesis import strategies as st

    good = good_file(reader)
    return reader.cases(good, folder / MARKER).map(
        lambda c: c if isinstance(c, tuple) else (c, None)) | st.just((good, None))


def good_file(reader: Reader) -> bytes:
    """The bytes of ``reader``'s valid file (made once)."""
    return _good(reader.name)


@lru_cache(maxsize=None)
def _good(name: str) -> bytes:
    return BY_NAME[name].good()


def run_case(reader: Reader, folder: Path, data: bytes, field: Optional[str] = None) -> str:
    """Write ``data`` as ``reader``'s file in ``folder``, read it, and return
    ``"load"`` (a correct load) or ``"error"`` (an InputError naming the file, and
    ``field`` when given). Anything else raises: an AssertionError for a wrong load
    or message, or the exception the reader let through."""
    path = folder / reader.filename
    path.write_bytes(data)
    marker = folder / MARKER
    faulthandler.dump_traceback_later(HANG_SECONDS, exit=True, file=sys.__stderr__)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = reader.read(path)
    except InputError as e:
        msg = str(e)
        assert reader.names(path) in msg, f"the message does not name {path}: {msg}"
        assert field is None or field in msg, f"the message does not name field {field}: {msg}"
        assert "\n" not in msg, f"the message is not one line: {msg!r}"
        return "error"
    finally:
        faulthandler.cancel_dump_traceback_later()
        assert not marker.exists(), "a YAML payload ran"
    reader.check(result)
    return "load"
