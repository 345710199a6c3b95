"""`org-pyg predict` / `Localizer`: poses of images without ground truth, with the
normalisation stored in the checkpoint; `eval` uses the stored normalisation too."""
import json

import cv2
import numpy as np
import pytest

from org_pyg.cli import main
from org_pyg.data import Detections, detection_path, load_npz
from org_pyg.data.stats import write_pose_stats, PoseStats
from org_pyg.experiments import Localizer
from org_pyg.experiments.evaluate import NormalisationWarning, evaluate
from org_pyg.experiments.localize import localize_folder
from org_pyg.train.checkpoint import load_checkpoint
from org_pyg.train.config import dump_config
from org_pyg.train.engine import train
from tests.train.helpers import make_scene, tiny_config


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A trained tiny ORGPoseNet on the 7-Scenes fixture, with computed pose stats so
    that de-normalisation matters: ``(root, scene, cfg, checkpoint)``."""
    tmp = tmp_path_factory.mktemp("predict")
    root = tmp / "data"
    scene = make_scene(root)
    cfg = tiny_config(root, tmp / "run", "orgposenet",
                      ["epochs=1", "dataset.pose_stats=computed", "model.kwargs.dropout=0.0"])
    result = train(cfg)
    return root, scene, cfg, result["checkpoint"]


def read_poses(path):
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# camera-to-world poses predicted by")
    assert lines[1] == "# name tx ty tz qw qx qy qz"
    rows = [ln.split() for ln in lines[2:]]
    return {r[0]: np.array([float(v) for v in r[1:]]) for r in rows}


def test_predict_gives_the_poses_eval_computes(run, tmp_path, capsys):
    root, scene, cfg, ckpt = run
    config = tmp_path / "cfg.yaml"
    config.write_text(dump_config(cfg))
    assert main(["eval", "--config", str(config), "--checkpoint", str(ckpt), "--out",
                 str(tmp_path / "eval"), "--no-progress", "--no-dcre"]) == 0
    frames = json.loads((tmp_path / "eval" / "errors.json").read_text())["frames"]
    out = tmp_path / "poses.txt"
    assert main(["predict", "--checkpoint", str(ckpt), "--images", str(scene / "seq-03"),
                 "--pattern", "*.color.png", "--out", str(out), "--no-progress",
                 "--batch-size", "3"]) == 0
    assert "wrote 4 poses" in capsys.readouterr().out
    poses = read_poses(out)
    assert len(poses) == len(frames) == 4
    for f in frames:
        got = poses[f["image"].rsplit("/", 1)[1]]
        np.testing.assert_allclose(got[:3], f["t_pred"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got[3:], f["q_pred"], rtol=1e-5, atol=1e-6)
        assert got[3] >= 0 and abs(np.linalg.norm(got[3:]) - 1) < 1e-6


def test_localizer_from_python_resizes_other_image_sizes(run):
    root, scene, cfg, ckpt = run
    loc = Localizer.from_checkpoint(ckpt)
    assert loc.takes_graphs and loc.takes_images and loc.image_size == 32
    image = sorted((scene / "seq-03").glob("*.color.png"))[0]
    det = load_npz(detection_path(image))
    t, q = loc([image], [det])
    rgb = cv2.cvtColor(cv2.imread(str(image)), cv2.COLOR_BGR2RGB)
    bigger = cv2.resize(rgb, (rgb.shape[1] * 3, rgb.shape[0] * 3),
                        interpolation=cv2.INTER_NEAREST)
    t2, q2 = loc([rgb, bigger], [det, det])  # an array, and one of another size
    # the same image alone and in a batch of two: float32 products may round
    # differently with the batch's row count (oneDNN's kernels do)
    np.testing.assert_allclose(t2[0], t[0], rtol=1e-5, atol=1e-6)
    assert t2.shape == (2, 3) and q2.shape == (2, 4)
    assert np.abs(t2[1] - t[0]).max() < 0.5  # resized like the training images
    with pytest.raises(ValueError, match="one Detections per image"):
        loc([image])


def test_missing_detections_are_named_or_allowed(run, tmp_path, capsys):
    root, scene, cfg, ckpt = run
    images = tmp_path / "images" / "walk"
    images.mkdir(parents=True)
    src = sorted((scene / "seq-03").glob("*.color.png"))[:2]
    for p in src:
        (images / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "poses.txt"
    args = ["predict", "--checkpoint", str(ckpt), "--images", str(tmp_path / "images"),
            "--out", str(out), "--no-progress"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert src[0].name in err and "--allow-missing-detections" in err and not out.exists()
    assert main(args + ["--allow-missing-detections"]) == 0
    poses = read_poses(out)
    assert sorted(poses) == [f"walk/{p.name}" for p in src]  # relative names, subfolders
    # detections from another root, mirroring the image folder
    dets = tmp_path / "dets"
    for p in src:
        target = detection_path(dets / "walk" / p.name)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(detection_path(p).read_bytes())
    names, t, q = localize_folder(Localizer.from_checkpoint(ckpt), tmp_path / "images",
                                  detections=dets, progress=False)
    assert names == sorted(poses) and not np.allclose(t, np.stack([poses[n][:3]
                                                                     for n in names]))


def test_predict_with_a_detector(run, tmp_path, capsys):
    import torch

    from tests.detect.test_fcos import NAMES, tiny_fcos
    root, scene, cfg, ckpt = run
    weights = tmp_path / "fcos.pth"
    model = tiny_fcos()
    state = model.state_dict()
    torch.save(state, weights)
    from org_pyg.detect import FCOSDetector

    det = FCOSDetector(model=model, class_names=NAMES, score_threshold=0.0)
    loc = Localizer.from_checkpoint(ckpt)
    names, t, q = localize_folder(loc, scene / "seq-03", detector=det, pattern="*.color.png",
                                  progress=False)
    images = [scene / "seq-03" / n for n in names]
    from org_pyg.detect.fcos import read_image
    t2, _ = loc(images, det([read_image(p) for p in images]))
    np.testing.assert_allclose(t, t2, rtol=1e-6)


def test_eval_uses_the_checkpoints_normalisation(run, tmp_path):
    root, scene, cfg, ckpt = run
    state = load_checkpoint(ckpt)
    assert state["image_size"] == 32 and len(state["pixel_stats"]["std"]) == 3
    first = evaluate(cfg, ckpt, out_dir=tmp_path / "a", progress=False)
    # the dataset's statistics change after training (org-pyg stats --overwrite)
    cfg_auto = tiny_config(root, cfg.output, "orgposenet", ["dataset.pose_stats=auto"])
    write_pose_stats(scene / "pose_stats.txt", PoseStats([5.0, 5.0, 5.0], [9.0, 9.0, 9.0]),
                     overwrite=True)
    try:
        with pytest.warns(NormalisationWarning) as record:
            again = evaluate(cfg_auto, ckpt, out_dir=tmp_path / "b", progress=False)
    finally:
        (scene / "pose_stats.txt").unlink()
    assert again.overall == first.overall
    text = str(record[0].message)
    assert "pose_stats.txt" in text and "[5 5 5]" in text and "checkpoint's" in text


def test_eval_prints_one_line_per_changed_setting(run, tmp_path, capsys):
    root, scene, cfg, ckpt = run
    config = tmp_path / "cfg.yaml"
    config.write_text(dump_config(tiny_config(root, cfg.output, "orgposenet",
                                              ["dataset.image_size=48"])))
    assert main(["eval", "--config", str(config), "--checkpoint", str(ckpt), "--out",
                 str(tmp_path / "e"), "--no-progress", "--no-dcre"]) == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(lines) == 2 and all(ln.startswith("org-pyg eval: warning:") for ln in lines)
    assert "trained at dataset.image_size 32" in lines[0] and "says 48" in lines[0]
    assert "trained with pose statistics" in lines[1] and "dataset.pose_stats: auto" in lines[1]
