"""Files that are not what they claim: a text or truncated ``.npz``, a pose that is
not rigid, a corrupt depth PNG, a training checkpoint given as detector weights.
Each is reported as an error naming the file (through the API and the CLI)."""
import os

import cv2
import numpy as np
import pytest
import torch

from org_pyg.cli import main
from org_pyg.data import Detections, load_npz, save_npz
from org_pyg.data.datasets import RIO10, SevenScenes
from org_pyg.train.config import dump_config
from tests.data.fixtures import make_rio10, make_seven_scenes
from tests.train.helpers import make_scene, tiny_config


# --------------------------------------------------------------------------- .npz
def _good_npz(path):
    save_npz(path, Detections(np.array([[0.5, 0.5, 0.2, 0.2]]), np.array([1]), np.ones(1),
                              ["chair"], (64, 48)))
    return path


def test_text_file_named_npz_is_not_an_npz_archive(tmp_path):
    path = tmp_path / "frame-000000.color.npz"
    path.write_text("bbox: 1 2 3 4\nthis is a text file\n")
    with pytest.raises(ValueError) as e:
        load_npz(path)
    msg = str(e.value)
    assert "not an npz archive" in msg and str(path) in msg
    assert "allow_pickle" not in msg


@pytest.mark.parametrize("keep", [0.5, 0.05])
def test_truncated_npz_is_not_an_npz_archive(tmp_path, keep):
    good = _good_npz(tmp_path / "good.npz")
    assert len(load_npz(good)) == 1
    data = good.read_bytes()
    path = tmp_path / "truncated.npz"
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ValueError) as e:
        load_npz(path)
    assert "not an npz archive" in str(e.value) and str(path) in str(e.value)


def test_corrupt_npz_member_is_not_an_npz_archive(tmp_path):
    data = bytearray(_good_npz(tmp_path / "good.npz").read_bytes())
    start = data.index(b"\x93NUMPY")  # the first member (an .npy file)
    header = int.from_bytes(data[start + 8: start + 10], "little")
    data[start + 10 + header] ^= 0xFF  # flip a byte of its array data: a CRC mismatch
    path = tmp_path / "corrupt.npz"
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError) as e:
        load_npz(path)
    assert "not an npz archive" in str(e.value) and str(path) in str(e.value)


# --------------------------------------------------------------------------- poses
NON_RIGID = {
    "scaled": np.diag([2.0, 2.0, 2.0, 1.0]),
    "sheared": np.array([[1, 0.01, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]),
    "reflection": np.diag([1.0, 1.0, -1.0, 1.0]),
    "last row": np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0.5, 1.0]]),
}


def _write(path, T):
    path.write_text("".join(" ".join(f"{v:.9e}" for v in row) + "\n" for row in T))


@pytest.mark.parametrize("kind", sorted(NON_RIGID))
def test_non_rigid_pose_is_rejected_when_the_dataset_is_built(tmp_path, kind):
    out = make_seven_scenes(tmp_path, frames=2)
    SevenScenes(tmp_path, "chess", "train", pixel_stats=None)  # the fixture's poses are rigid
    bad = out["scene_dir"] / "seq-02" / "frame-000001.pose.txt"
    _write(bad, NON_RIGID[kind])
    with pytest.raises(ValueError) as e:
        SevenScenes(tmp_path, "chess", "train", pixel_stats=None)
    assert str(bad) in str(e.value) and "not a rigid pose" in str(e.value)
    SevenScenes(tmp_path, "chess", "test", pixel_stats=None)  # the other split is unaffected


def test_nearly_rigid_pose_within_tolerance_is_accepted(tmp_path):
    out = make_seven_scenes(tmp_path, frames=2)
    a = np.radians(10.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, :3] *= 1 + 2e-4  # |R R^T - I| = 4e-4 < 1e-3
    T[:3, 3] = [1.0, -2.0, 0.5]
    _write(out["scene_dir"] / "seq-01" / "frame-000000.pose.txt", T)
    ds = SevenScenes(tmp_path, "chess", "train", pixel_stats=None)
    np.testing.assert_allclose(ds.poses[0], T)


def test_rio10_keeps_skipping_inf_poses_but_rejects_finite_non_rigid_ones(tmp_path):
    from org_pyg.data.datasets import PoseWarning

    make_rio10(tmp_path, frames=4, inf_frames={1: [2]})
    with pytest.warns(PoseWarning, match="skipped 1 frame"):
        ds = RIO10(tmp_path, "seq01", "train", image_size=None, detections="none",
                   pixel_stats=None)
    assert len(ds) == 3
    bad = next(p for p in sorted((tmp_path / "seq01" / "seq01_01").glob("*.pose.txt"))
               if np.all(np.isfinite(np.loadtxt(p))))
    _write(bad, NON_RIGID["scaled"])
    with pytest.raises(ValueError) as e:
        RIO10(tmp_path, "seq01", "train", image_size=None, detections="none",
              pixel_stats=None)
    assert str(bad) in str(e.value) and "not a rigid pose" in str(e.value)


def test_synthetic_scene_poses_are_rigid(tmp_path):
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.config import load_config

    cfg = load_config("synthetic/orgonly", [f"dataset.root={tmp_path}", "dataset.scene=tiny",
                                            "dataset.pixel_stats=imagenet"])
    ds = build_dataset(cfg, "train")  # builds the scene, then reads its pose files
    R = np.asarray(ds.poses)[:, :3, :3]
    assert len(ds) > 0
    assert np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() < 1e-6


def test_train_names_a_non_rigid_pose_file(tmp_path, capsys):
    root = tmp_path / "data"
    scene = make_scene(root)
    bad = sorted((scene / "seq-01").glob("*.pose.txt"))[1]
    _write(bad, NON_RIGID["sheared"])
    config = tmp_path / "cfg.yaml"
    config.write_text(dump_config(tiny_config(root, tmp_path / "run", model="orgonly")))
    assert main(["train", "--config", str(config)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg train: error:") and str(bad) in err
    assert "not a rigid pose" in err and "Traceback" not in err


def test_train_names_a_text_file_posing_as_detections(tmp_path, capsys):
    from org_pyg.data import detection_path

    root = tmp_path / "data"
    scene = make_scene(root)
    bad = detection_path(sorted((scene / "seq-02").glob("*.color.png"))[0])
    bad.write_text("not a zip\n")
    config = tmp_path / "cfg.yaml"
    config.write_text(dump_config(tiny_config(root, tmp_path / "run", model="orgonly")))
    assert main(["train", "--config", str(config)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg train: error:") and str(bad) in err
    assert "not an npz archive" in err and "Traceback" not in err


# --------------------------------------------------------------------------- depth
def test_corrupt_depth_png_is_an_error_and_a_missing_one_is_counted(tmp_path):
    from org_pyg.eval import depth, prediction
    from org_pyg.geometry import matrix_to_tq

    make_seven_scenes(tmp_path, train=(1,), test=(2,), frames=3)
    ds = SevenScenes(tmp_path, "chess", "test", image_size=None, detections="none",
                     pixel_stats=None)
    t, q = (np.asarray(v) for v in matrix_to_tq(ds.poses))
    pred = prediction.Predictions(t=t, q=q, gt_t=t, gt_q=q, sequences=list(ds.sequences))
    ok = depth.frame_dcre(ds, pred, "7scenes")
    assert ok["missing"] == [] and np.all(np.asarray(ok["values"]) < 1e-6)

    missing = ds.depth_paths[0]
    os.remove(missing)
    r = depth.frame_dcre(ds, pred, "7scenes")
    assert r["missing"] == [missing] and np.isnan(r["values"][0])
    assert depth.dcre_report(r, ds.sequences)["missing_depth_files"] == 1

    corrupt = ds.depth_paths[1]
    data = open(corrupt, "rb").read()
    with open(corrupt, "wb") as f:
        f.write(data[: len(data) // 2])  # a truncated PNG
    with pytest.raises(ValueError) as e:
        depth.frame_dcre(ds, pred, "7scenes")
    assert corrupt in str(e.value) and "unreadable depth image" in str(e.value)

    with open(corrupt, "w") as f:
        f.write("not a png\n")
    with pytest.raises(ValueError, match="unreadable depth image"):
        depth.frame_dcre(ds, pred, "7scenes")

    cv2.imwrite(corrupt, np.zeros((24, 32, 3), np.uint8))  # a colour image, not depth
    with pytest.raises(ValueError) as e:
        depth.frame_dcre(ds, pred, "7scenes")
    assert corrupt in str(e.value) and "3 channels" in str(e.value)


# --------------------------------------------------------------------------- detector weights
def _detect(tmp_path, weights):
    images = tmp_path / "images"
    images.mkdir(exist_ok=True)
    cv2.imwrite(str(images / "frame-000000.color.png"), np.zeros((16, 16, 3), np.uint8))
    return main(["detect", "--images", str(images), "--weights", str(weights),
                 "--device", "cpu", "--no-progress"])


def test_detect_refuses_a_training_checkpoint(tmp_path, capsys):
    from org_pyg.train.checkpoint import save_checkpoint

    ckpt = tmp_path / "last.pt"
    save_checkpoint({"model": {"w": torch.zeros(2)}, "optimizer": {}, "epoch": 3,
                     "config": {"model": {"name": "orgonly"}}}, ckpt)
    assert _detect(tmp_path, ckpt) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg detect: error:") and str(ckpt) in err
    assert "training checkpoint" in err and "not an FCOS state dict" in err
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize("content", [b"", b"hello, I am text\n", b"PK\x03\x04 truncated"])
def test_detect_refuses_a_file_that_is_not_a_torch_file(tmp_path, capsys, content):
    weights = tmp_path / "fcos.pth"
    weights.write_bytes(content)
    assert _detect(tmp_path, weights) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg detect: error:") and str(weights) in err
    assert "not a torch file" in err
    assert err.count("\n") == 1 and "Traceback" not in err
