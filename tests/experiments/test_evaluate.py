"""`org-pyg eval`: metrics JSON, per-frame errors, trajectory PNG, and the DCRE
family (on the 7-Scenes fixture and on the tiny synthetic scene)."""
import json
import shutil

import numpy as np
import pytest

from org_pyg.cli import main
from org_pyg.eval import depth, prediction
from org_pyg.train.config import dump_config
from org_pyg.train.engine import train
from tests.train.helpers import make_scene, tiny_config


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    make_scene(root, frames=4)
    out = tmp_path_factory.mktemp("run")
    cfg = tiny_config(root, out, "orgonly", ["epochs=1", "val_every=0",
                                             "dataset.pose_stats=computed"])
    train(cfg)
    path = out / "config.yaml"
    assert path.read_text() == dump_config(cfg)
    return cfg, path


def run_eval(argv):
    return main(["eval", *argv])


def test_eval_writes_metrics_errors_and_plot(trained, tmp_path, capsys):
    cfg, config_path = trained
    out = tmp_path / "eval"
    assert run_eval(["--config", str(config_path), "--checkpoint", cfg.output,
                     "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "overall" in printed and "time per frame" in printed
    assert "DCRE(0.15)" in printed and "Score" in printed and "7-Scenes depth camera" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 4 and metrics["split"] == "test" and metrics["epoch"] == 1
    assert set(metrics["sequences"]) == {"seq-03"}
    assert metrics["overall"]["count"] == 4
    assert metrics["ms_per_frame"] > 0 and metrics["fps"] > 0
    png = (out / "trajectory.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"

    frames = json.loads((out / "errors.json").read_text())["frames"]
    assert len(frames) == 4
    from org_pyg.train.builders import build_dataset

    ds = build_dataset(cfg, "test")
    t_err, r_err = [], []
    for i, f in enumerate(frames):
        np.testing.assert_allclose(f["t_gt"], ds.poses[i][:3, 3], atol=1e-9)
        t_err.append(np.linalg.norm(np.subtract(f["t_pred"], f["t_gt"])))
        assert f["translation_error_m"] == pytest.approx(t_err[-1], abs=1e-9)
        d = min(1.0, abs(float(np.dot(f["q_pred"], f["q_gt"]))))
        r_err.append(np.degrees(2 * np.arccos(d)))
        assert f["rotation_error_deg"] == pytest.approx(r_err[-1], abs=1e-4)
    assert metrics["overall"]["median_translation"] == pytest.approx(np.median(t_err))
    assert metrics["overall"]["mean_rotation"] == pytest.approx(np.mean(r_err), abs=1e-4)

    # DCRE: every frame of the fixture has a depth image
    values = np.array([f["dcre"] for f in frames], float)
    assert np.all((values >= 0) & (values <= 1))
    d = metrics["dcre"]
    assert d["frames_with_depth"] == 4 and d["frames_without_depth"] == 0 and d["stride"] == 1
    assert_score_matches(d["overall"], values)
    assert d["sequences"]["seq-03"] == d["overall"]


def assert_score_matches(summary, values):
    """The DCRE aggregates recomputed from the per-frame values."""
    values = np.asarray(values, float)
    assert summary["count"] == len(values)
    assert summary["DCRE(0.05)"] == pytest.approx(np.mean(values < 0.05))
    assert summary["DCRE(0.15)"] == pytest.approx(np.mean(values < 0.15))
    assert summary["Outlier(0.5)"] == pytest.approx(np.mean(values >= 0.5))
    assert summary["Score"] == pytest.approx(1 + np.mean(values < 0.15) - np.mean(values >= 0.5))
    assert summary["median_dcre"] == pytest.approx(np.median(values))


def test_dcre_without_depth_is_skipped_and_can_be_turned_off(trained, tmp_path, capsys):
    cfg, config_path = trained
    scene = tmp_path / "scene"
    shutil.copytree(cfg.dataset.root, scene)
    depths = sorted((scene / "chess" / "seq-03").glob("*.depth.png"))
    assert len(depths) == 4
    depths[1].unlink()  # one frame without depth: left out, named
    out = tmp_path / "partial"
    argv = ["--config", str(config_path), "--set", f"dataset.root={scene}",
            "--checkpoint", cfg.output, "--no-progress"]
    assert run_eval(argv + ["--out", str(out), "--dcre-stride", "2"]) == 0
    printed = capsys.readouterr().out
    assert "DCRE over 3 frame(s) with depth, pixel stride 2" in printed and "1 frame(s) left out" in printed
    assert str(depths[1]) in printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["dcre"]["frames_with_depth"] == 3 and m["dcre"]["missing_depth_files"] == 1
    assert m["dcre"]["stride"] == 2
    frames = json.loads((out / "errors.json").read_text())["frames"]
    assert frames[1]["dcre"] is None and all(f["dcre"] is not None for f in frames[::2])

    for p in depths:  # no depth at all: skipped with a message, pose errors as usual
        p.unlink(missing_ok=True)
    out = tmp_path / "none"
    assert run_eval(argv + ["--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "DCRE: skipped (no depth images found for the 4 frames" in printed
    m = json.loads((out / "metrics.json").read_text())
    assert "skipped" in m["dcre"] and m["overall"]["count"] == 4
    assert all(f["dcre"] is None for f in json.loads((out / "errors.json").read_text())["frames"])

    out = tmp_path / "off"
    assert run_eval(["--config", str(config_path), "--checkpoint", cfg.output, "--no-progress",
                     "--no-dcre", "--out", str(out)]) == 0
    assert "DCRE: skipped (turned off" in capsys.readouterr().out
    assert "turned off" in json.loads((out / "metrics.json").read_text())["dcre"]["skipped"]


# --------------------------------------------------------------------------- synthetic DCRE
@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """The tiny synthetic scene's test split (12 frames, 80x60 depth)."""
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.config import load_config

    root = tmp_path_factory.mktemp("synthetic")
    cfg = load_config("synthetic/orgonly",
                      [f"dataset.root={root}", "dataset.scene=tiny",
                       "dataset.pixel_stats=imagenet"])
    return cfg, build_dataset(cfg, "test")


def predictions(ds, dt=None, angle_deg=None):
    """Predictions equal to the ground truth, plus per-frame translation offsets
    ``dt [N, 3]`` and rotations about the camera's vertical axis."""
    from org_pyg.geometry import matrix_to_tq

    T = np.array(ds.poses, dtype=np.float64)
    if angle_deg is not None:
        for i, a in enumerate(np.radians(angle_deg)):
            c, s = np.cos(a), np.sin(a)
            T[i, :3, :3] = T[i, :3, :3] @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if dt is not None:
        T[:, :3, 3] += dt
    t, q = (np.asarray(v) for v in matrix_to_tq(T))
    gt_t, gt_q = (np.asarray(v) for v in matrix_to_tq(ds.poses))
    return prediction.Predictions(t=t, q=q, gt_t=gt_t, gt_q=gt_q, sequences=list(ds.sequences))


def test_synthetic_dcre_identical_poses_is_zero(synthetic):
    from org_pyg.data.datasets.synthetic import read_metadata

    cfg, ds = synthetic
    m = read_metadata(ds.root)["intrinsics"]
    K, source = depth.depth_intrinsics(ds, cfg.dataset.name, cfg.eval.dcre_intrinsics)
    np.testing.assert_allclose(K(0, (m["height"], m["width"])),
                               [[m["fx"], 0, m["cx"] - 0.5], [0, m["fy"], m["cy"] - 0.5],
                                [0, 0, 1]])
    assert "synthetic.json" in source
    r = depth.frame_dcre(ds, predictions(ds), cfg.dataset.name, intrinsics=cfg.eval.dcre_intrinsics)
    assert len(r["values"]) == len(ds) == 12 and not r["missing"] and not r["no_valid"]
    assert np.max(r["values"]) < 1e-5
    d = depth.dcre_report(r, ds.sequences)["overall"]
    assert d["DCRE(0.05)"] == d["DCRE(0.15)"] == 1.0 and d["Outlier(0.5)"] == 0.0
    assert d["Score"] == 2.0


def test_synthetic_dcre_grows_with_the_error_and_matches_the_score(synthetic):
    cfg, ds = synthetic
    n = len(ds)
    dt = np.linspace(0.0, 3.0, n)[:, None] * np.array([1.0, 0.5, 0.0])
    pred = predictions(ds, dt=dt, angle_deg=np.linspace(0, 60, n))
    r = depth.frame_dcre(ds, pred, cfg.dataset.name, intrinsics=cfg.eval.dcre_intrinsics)
    v = r["values"]
    assert np.all((v >= 0) & (v <= 1)) and v[0] < 1e-5
    assert v[-1] > 0.5 and (v < 0.15).sum() >= 2  # both ends of the family are exercised
    report = depth.dcre_report(r, ds.sequences)
    assert_score_matches(report["overall"], v)
    # a pixel stride approximates the full-resolution value
    coarse = depth.frame_dcre(ds, pred, cfg.dataset.name, stride=2, intrinsics=cfg.eval.dcre_intrinsics)["values"]
    np.testing.assert_allclose(coarse, v, atol=0.02)


def test_predictions_are_denormalised(trained):
    """Translations are mapped back with t * std + mean of the training split."""
    cfg, _ = trained
    import torch

    from org_pyg.train.builders import build_dataset

    ds = build_dataset(cfg, "test")
    assert not np.allclose(ds.pose_stats.std, 1.0)  # 'computed' stats in use

    class Constant(torch.nn.Module):
        def forward(self, images, graphs=None):
            return torch.zeros(images.size(0), 6)

    pred = prediction.predict(Constant(), ds, torch.device("cpu"))
    np.testing.assert_allclose(pred.t, np.tile(ds.pose_stats.mean, (len(ds), 1)))
    np.testing.assert_allclose(pred.q, np.tile([1.0, 0, 0, 0], (len(ds), 1)))


def test_eval_errors_are_clear(trained, tmp_path, capsys):
    cfg, config_path = trained
    assert run_eval(["--config", str(config_path), "--checkpoint",
                     str(tmp_path / "none.pt")]) == 1
    assert "checkpoint not found" in capsys.readouterr().err


def test_rio10_dcre_rescales_the_intrinsics_to_the_depth(tmp_path):
    """RIO10's intrinsics.txt is in colour-image pixels: a depth image of half the
    resolution gets half the focal and centre, and (a flat depth) the same DCRE."""
    import cv2

    from org_pyg.data.datasets import RIO10
    from org_pyg.train.config import load_config
    from tests.data.fixtures import make_rio10

    make_rio10(tmp_path, frames=3, size=(36, 64))
    cfg = load_config(None, ["dataset.name=rio10", f"dataset.root={tmp_path}",
                             "dataset.scene=seq01"])
    ds = RIO10(tmp_path, "seq01", "val", image_size=None, detections="none", pixel_stats=None)
    angles = np.array([0.0, 0.002, 0.01])
    T = np.array(ds.poses)
    for i, a in enumerate(angles):  # a roll about the optical axis
        c, s = np.cos(a), np.sin(a)
        T[i, :3, :3] = T[i, :3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    from org_pyg.geometry import matrix_to_tq

    t, q = (np.asarray(v) for v in matrix_to_tq(T))
    gt_t, gt_q = (np.asarray(v) for v in matrix_to_tq(ds.poses))
    pred = prediction.Predictions(t=t, q=q, gt_t=gt_t, gt_q=gt_q, sequences=list(ds.sequences))
    full = depth.frame_dcre(ds, pred, cfg.dataset.name, intrinsics=cfg.eval.dcre_intrinsics)["values"]
    assert full[0] < 1e-6 and 0 < full[1] < full[2] < 1
    for p in ds.depth_paths:
        cv2.imwrite(p, np.full((32, 18), 1500, np.uint16))
    K, source = depth.depth_intrinsics(ds, cfg.dataset.name, cfg.eval.dcre_intrinsics)
    assert "RIO10.intrinsics" in source
    np.testing.assert_allclose(K(1, (32, 18)), np.diag([0.5, 0.5, 1.0]) @ ds.intrinsics(1))
    np.testing.assert_allclose(depth.frame_dcre(ds, pred, cfg.dataset.name, intrinsics=cfg.eval.dcre_intrinsics)["values"], full, rtol=0.01,
                               atol=1e-6)
    # an explicit camera replaces the dataset's
    own = load_config(None, ["dataset.name=rio10", "eval.dcre_intrinsics=[100, 100, 9, 16]"])
    np.testing.assert_allclose(depth.depth_intrinsics(ds, own.dataset.name, own.eval.dcre_intrinsics)[0](0, (32, 18)),
                               [[100, 0, 9], [0, 100, 16], [0, 0, 1]])
