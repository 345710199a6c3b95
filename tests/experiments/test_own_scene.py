"""A scene of one's own, end to end through the command line, as docs/datasets.md
("From images to a trained model") tells a user: images → SfM with pycolmap →
org-pyg prepare colmap → train-detector on a few annotated images → detect → train
→ eval → predict. The images are rendered frames of the synthetic scene; nothing
of the renderer but the images (and, for the annotated few, their boxes) is used."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from org_pyg.cli import main
from org_pyg.data import load_npz
from org_pyg.detect import output_path

UP = 2  # SIFT needs the small scene's 160x120 frames upscaled (tests/data/test_colmap.py)
FRAMES = 40
#: Detector and pose network widths small enough for seconds on a CPU.
DETECTOR = ["model.fpn_channels=32", "model.head_convs=1", "model.min_level=3",
            "model.max_level=4", "model.min_size=120", "model.max_size=160", "batch_size=2",
            "epochs=1", "optim.warmup_steps=1", "log_every=1", "amp=off"]
ORGONLY = ["model.name=orgonly", "model.org.channels=[8,8]", "model.org.fuse_channels=16",
           "model.org.out_channels=16", "model.kwargs.hidden_channels=16", "model.org.k=2",
           "dataset.image_size=32", "epochs=2", "batch_size=4", "val_every=0",
           "progress=false", "eval.plot=false", "device=cpu"]


def sets(overrides):
    return [a for s in overrides for a in ("--set", s)]


def few_annotated(build: Path, images: Path, names, out: Path) -> Path:
    """A COCO file of ``names`` (images under ``images``), boxes from the synthetic
    export scaled to the upscaled images: what a user draws for a few images."""
    coco = json.loads((build / "synthetic/train.coco.json").read_text())
    keep = {im["id"]: im for im in coco["images"] if im["file_name"] in names}
    assert len(keep) == len(names)
    for im in keep.values():
        im["width"], im["height"] = UP * im["width"], UP * im["height"]
        assert (images / im["file_name"]).is_file()
    anns = [dict(a, bbox=[UP * v for v in a["bbox"]], area=UP * UP * a["area"])
            for a in coco["annotations"] if a["image_id"] in keep]
    assert anns
    out.write_text(json.dumps({"images": list(keep.values()), "annotations": anns,
                               "categories": coco["categories"]}))
    return out


@pytest.mark.slow  # about 50 s on 2 cores: rendering, SfM on 40 frames, the stages
def test_from_images_to_a_trained_model(tmp_path, capsys, sfm_walk):
    from org_pyg.data.datasets.colmap import Colmap

    build = sfm_walk["build"]
    root = tmp_path / "data"
    images = root / "walk" / "images"
    shutil.copytree(sfm_walk["images"], images)
    # 1. SfM from the images alone, the known camera fixed (the `sfm_walk` fixture)
    shutil.copytree(sfm_walk["model"], root / "walk/sparse/0")

    # 2. prepare colmap
    assert main(["prepare", "colmap", "--root", str(root), "--scene", "walk", "--test-every",
                 "5", "--size", "0", "--no-progress"]) == 0
    out = capsys.readouterr().out
    train_names = (root / "walk/train.txt").read_text().split()
    test_names = (root / "walk/test.txt").read_text().split()
    registered = len(train_names) + len(test_names)
    assert registered >= 18 and len(test_names) == registered // 5
    assert f"{registered} registered images: {len(train_names)} train, {len(test_names)} " \
           f"test (poses in model units)" in out
    for f in ("pose_stats.txt", "stats.txt"):
        assert (root / "walk" / f).is_file()

    # 3. a detector from a few annotated images
    ann = few_annotated(build, images, train_names[:4], tmp_path / "few.coco.json")
    assert main(["train-detector", "--images", str(images), "--annotations", str(ann),
                 "--out", str(tmp_path / "detector"), "--no-progress", *sets(DETECTOR)]) == 0
    weights = tmp_path / "detector/detector.pt"
    assert weights.is_file()

    # 4. detect: one .npz beside each image, where the loaders look
    assert main(["detect", "--images", str(images), "--weights", str(weights),
                 "--score-threshold", "0", "--device", "cpu", "--no-progress"]) == 0
    frames = sorted(images.rglob("*.png"))
    assert len(frames) == FRAMES
    dets = [load_npz(output_path(p, images, images)) for p in frames]
    assert sum(len(d) for d in dets) > 0
    categories = {c["name"] for c in json.loads(ann.read_text())["categories"]}
    assert {n for d in dets for n in d.class_names} <= categories

    # 5. train ORGOnly on the SfM poses
    run = tmp_path / "run"
    base = ["dataset.name=colmap", f"dataset.root={root}", "dataset.scene=walk",
            "dataset.detections=required", f"output={run}", *ORGONLY]
    assert main(["train", *sets(base)]) == 0
    assert (run / "checkpoints/last.pt").is_file() and (run / "config.yaml").is_file()
    steps = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    assert max(r.get("epoch", 0) for r in steps) == 2

    # 6. eval on the held-out frames, in model units
    assert main(["eval", "--config", str(run / "config.yaml"), "--checkpoint", str(run),
                 "--split", "test", "--no-progress"]) == 0
    assert "translations are in model units, not metres" in capsys.readouterr().out
    metrics = json.loads((run / "eval-test/metrics.json").read_text())
    assert metrics["frames"] == len(test_names) and metrics["units"] == "model units"
    evaluated = json.loads((run / "eval-test/errors.json").read_text())["frames"]
    truth = Colmap(root, "walk", "test", image_size=None).poses
    for f, T in zip(evaluated, truth):  # the ground truth eval uses is the SfM pose
        np.testing.assert_allclose(f["t_gt"], T[:3, 3], atol=1e-5)

    # 7. predict every image; the test images' poses are eval's
    poses_file = tmp_path / "poses.txt"
    assert main(["predict", "--checkpoint", str(run), "--images", str(images), "--out",
                 str(poses_file), "--device", "cpu", "--no-progress"]) == 0
    lines = poses_file.read_text().splitlines()
    assert "model units" in lines[0]
    predicted = {ln.split()[0]: np.array(ln.split()[1:], dtype=float)
                 for ln in lines if not ln.startswith("#")}
    assert len(predicted) == FRAMES  # every image, registered or not
    for name, f in zip(test_names, evaluated):
        assert Path(f["image"]).as_posix().endswith(name)
        t, q = predicted[name][:3], predicted[name][3:]
        np.testing.assert_allclose(t, f["t_pred"], atol=1e-4)
        q_eval = np.asarray(f["q_pred"]) * np.sign(np.dot(q, f["q_pred"]))
        np.testing.assert_allclose(q, q_eval, atol=1e-4)
