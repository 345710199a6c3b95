"""org-pyg train-detector and eval-detector: a COCO fixture of solid rectangles,
training a tiny detector through the command line (resume, the protected run
folder, the weights file with its class names and architecture), pycocotools' AP
of detectors whose output is known, and one line for each kind of bad COCO file."""
import json
import pathlib

import cv2
import numpy as np
import pytest
import torch

from org_pyg._errors import DataFileError
from org_pyg.cli import main
from org_pyg.data import Detections, load_npz
from org_pyg.detect import FCOSDetector, output_path
from org_pyg.detect.coco import (best_f1_threshold, detections_by_id, evaluate_detector,
                                  read_coco)
from org_pyg.detect.model import build_detector, save_detector
from org_pyg.train.config import ConfigError
from org_pyg.train.detector_config import load_detector_config

#: category id → (name, RGB colour of its rectangles)
CATEGORIES = {3: ("red_box", (220, 30, 30)), 7: ("blue_box", (30, 30, 220))}
W, H = 64, 48
#: per image: (category id, x, y, w, h) of each rectangle
LAYOUT = [[(3, 4, 6, 20, 14), (7, 36, 20, 22, 24)],
          [(7, 2, 2, 16, 30)],
          [(3, 30, 10, 30, 20), (7, 5, 28, 18, 16)],
          [(3, 10, 12, 40, 28)]]
TINY = ["model.fpn_channels=32", "model.head_convs=1", "model.min_level=3",
        "model.max_level=4", "model.min_size=48", "model.max_size=64", "batch_size=2",
        "epochs=1", "optim.warmup_steps=1", "log_every=1"]


def write_fixture(root: pathlib.Path):
    """Images with rectangles of solid colour on grey, and their COCO file."""
    images, anns = [], []
    for i, rects in enumerate(LAYOUT):
        img = np.full((H, W, 3), 128, np.uint8)
        for cid, x, y, w, h in rects:
            img[y:y + h, x:x + w] = CATEGORIES[cid][1]
            anns.append({"id": len(anns) + 1, "image_id": 10 + i, "category_id": cid,
                         "bbox": [x, y, w, h], "area": w * h, "iscrowd": 0})
        name = f"img{i}.png"
        (root / "images").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "images" / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        images.append({"id": 10 + i, "file_name": name, "width": W, "height": H})
    data = {"images": images, "annotations": anns,
            "categories": [{"id": c, "name": n} for c, (n, _) in CATEGORIES.items()]}
    path = root / "train.json"
    path.write_text(json.dumps(data))
    return root / "images", path


@pytest.fixture
def fixture(tmp_path):
    return write_fixture(tmp_path)


class Oracle(torch.nn.Module):
    """Finds each class's rectangle by its colour: the ground truth, shifted by
    ``shift`` of the box width when asked."""

    def __init__(self, class_names, shift=0.0):
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))
        colours = {n: c for n, c in CATEGORIES.values()}
        self.colours = [torch.tensor(colours[n], dtype=torch.float32) / 255 for n in class_names]
        self.shift = shift

    def forward(self, images):
        out = []
        for img in images:
            boxes, labels = [], []
            for k, colour in enumerate(self.colours):
                mask = ((img - colour[:, None, None]).abs() < 0.02).all(0)
                if mask.any():
                    ys, xs = torch.nonzero(mask, as_tuple=True)
                    x1, x2 = float(xs.min()), float(xs.max()) + 1
                    dx = self.shift * (x2 - x1)
                    boxes.append([x1 + dx, float(ys.min()), x2 + dx, float(ys.max()) + 1])
                    labels.append(k)
            out.append({"boxes": torch.tensor(boxes).reshape(-1, 4),
                        "labels": torch.tensor(labels, dtype=torch.int64),
                        "scores": torch.ones(len(labels))})
        return out


def test_read_coco_orders_classes_by_category_id(fixture):
    images, ann = fixture
    coco = read_coco(ann, images)
    assert coco.class_names == ["red_box", "blue_box"] and coco.category_ids == [3, 7]
    assert len(coco) == 4
    np.testing.assert_allclose(coco.images[0].boxes, [[4, 6, 24, 20], [36, 20, 58, 44]])
    assert coco.images[0].labels.tolist() == [0, 1]


def test_eval_of_the_ground_truth_is_ap_1_and_a_shifted_box_lower(fixture):
    images, ann = fixture
    coco = read_coco(ann, images)
    exact = evaluate_detector(FCOSDetector(model=Oracle(coco.class_names),
                                           class_names=coco.class_names), coco)
    assert exact["AP"] == pytest.approx(1.0) and exact["AP50"] == pytest.approx(1.0)
    assert all(r["AP"] == pytest.approx(1.0) for r in exact["per_class"].values())
    assert exact["per_class"]["blue_box"]["instances"] == 3
    # a box shifted by 20 % of its width: IoU 0.67, a hit at 0.5 only
    shifted = evaluate_detector(FCOSDetector(model=Oracle(coco.class_names, shift=0.2),
                                             class_names=coco.class_names), coco)
    assert shifted["AP50"] == pytest.approx(1.0)
    assert 0.1 < shifted["AP"] < 0.5
    # shifted by 60 %: IoU 0.25, no hit
    far = evaluate_detector(FCOSDetector(model=Oracle(coco.class_names, shift=0.6),
                                         class_names=coco.class_names), coco)
    assert far["AP50"] == pytest.approx(0.0) and far["AP"] == pytest.approx(0.0)


def test_eval_matches_classes_by_name_not_position(fixture):
    """A detector whose classes are in another order is measured by name."""
    images, ann = fixture
    coco = read_coco(ann, images)
    names = ["blue_box", "red_box", "other"]
    report = evaluate_detector(FCOSDetector(model=Oracle(names[:2]), class_names=names), coco)
    assert report["AP"] == pytest.approx(1.0)


def test_best_f1_threshold_keeps_the_true_boxes_and_drops_the_false_ones(fixture):
    """Every true box at score 0.9 and a false one per image at 0.4 (and one at
    0.95): F1 is best at 0.9, where precision and recall are 6/7 and 1."""
    images, ann = fixture
    coco = read_coco(ann, images)
    results = [{"image_id": a["image_id"], "category_id": a["category_id"],
                "bbox": a["bbox"], "score": 0.9} for a in coco.data["annotations"]]
    far = {"category_id": 3, "bbox": [0.0, 0.0, 3.0, 3.0]}
    results += [dict(far, image_id=im.id, score=0.4) for im in coco.images]
    results.append(dict(far, image_id=coco.images[0].id, score=0.95))
    best = best_f1_threshold(coco, results)
    positives = len(coco.data["annotations"])
    assert best["score_threshold"] == pytest.approx(0.9)
    assert best["recall"] == pytest.approx(1.0)
    assert best["precision"] == pytest.approx(positives / (positives + 1))
    assert best_f1_threshold(coco, [])["score_threshold"] is None
    # nothing right at any threshold: no threshold to choose
    assert best_f1_threshold(coco, results[positives:])["score_threshold"] is None


def test_detections_by_id_matches_paths_and_names_a_size_mismatch(fixture):
    images, ann = fixture
    coco = read_coco(ann, images)
    first, second = coco.images[:2]
    det = Detections(np.array([[0.5, 0.5, 0.2, 0.2], [0.2, 0.2, 0.1, 0.1]]), np.array([0, 1]),
                     np.array([0.9, 0.2]), ["red_box", "blue_box"], (first.width, first.height))
    # keyed by another spelling of the same path; images without detections left out
    by_id = detections_by_id(coco, {images / ".." / images.name / first.path.name: det})
    assert list(by_id) == [first.id] and by_id[first.id] == det
    kept = det.above(0.5)
    assert kept.scores.tolist() == pytest.approx([0.9]) and kept.class_names == ["red_box"]
    wrong = Detections.empty((first.width + 1, first.height))
    with pytest.raises(DataFileError, match=rf"image {second.id} .* is {first.width + 1}x"):
        detections_by_id(coco, {second.path: wrong})


@pytest.mark.slow
def test_train_resume_protect_and_load(fixture, tmp_path, capsys):
    images, ann = fixture
    out = tmp_path / "run"
    args = ["train-detector", "--images", str(images), "--annotations", str(ann),
            "--out", str(out), "--no-progress"] + [x for s in TINY for x in ("--set", s)]
    assert main(args) == 0
    weights = out / "detector.pt"
    assert weights.is_file() and (out / "checkpoints" / "last.pt").is_file()
    assert "model:" in (out / "config.yaml").read_text()
    events = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    steps = [e for e in events if e["event"] == "step"]
    assert len(steps) == 2 and all(np.isfinite(e["loss"]) for e in steps)
    first = torch.load(weights, weights_only=True)["model"]

    # the run folder is protected
    capsys.readouterr()
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and err.count("\n") == 1

    # resume continues to epoch 2 from step 2
    assert main(args + ["--set", "epochs=2", "--resume"]) == 0
    events = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    resumed = [e for e in events if e["event"] == "resume"]
    assert len(resumed) == 1 and resumed[0]["step"] == 2
    assert resumed[0]["changed"] == {"epochs": [1, 2]}  # recorded like a pose run's
    assert "resuming with changed settings: epochs 1 -> 2" in capsys.readouterr().err
    assert "epochs: 2" in (out / "config.resume-2.yaml").read_text()
    assert [e["epoch"] for e in events if e["event"] == "epoch"] == [1, 2]
    assert events[-1]["event"] == "end" and events[-1]["step"] == 4
    second = torch.load(weights, weights_only=True)["model"]
    assert any(not torch.equal(first[k], second[k]) for k in first)
    # the architecture of a run cannot change on resume
    assert main(args + ["--set", "epochs=3", "--set", "model.fpn_channels=64",
                        "--resume"]) == 1
    assert "model.fpn_channels" in capsys.readouterr().err

    # the weights load with their class names and architecture
    det = FCOSDetector(weights, device="cpu", score_threshold=0.0)
    assert det.class_names == ["red_box", "blue_box"]
    assert det.model.backbone.out_channels == 32
    assert det.model.transform.min_size == (48,)
    # org-pyg detect takes the stored names when --classes is not given
    capsys.readouterr()
    assert main(["detect", "--images", str(images), "--weights", str(weights), "--out",
                 str(tmp_path / "dets"), "--score-threshold", "0", "--device", "cpu",
                 "--no-progress"]) == 0
    found = [output_path(p, images, tmp_path / "dets") for p in sorted(images.glob("*.png"))]
    assert all(p.is_file() for p in found)
    assert len(found) == 4
    names = {n for p in found for n in load_npz(p).class_names}
    assert names and names <= {"red_box", "blue_box"}
    # and eval-detector measures them
    report_path = tmp_path / "report.json"
    assert main(["eval-detector", "--weights", str(weights), "--images", str(images),
                 "--annotations", str(ann), "--out", str(report_path), "--device", "cpu",
                 "--no-progress", "--errors-at", "0.3"]) == 0
    report = json.loads(report_path.read_text())
    assert set(report["per_class"]) == {"red_box", "blue_box"}
    assert 0.0 <= report["AP"] <= report["AP50"] <= 1.0
    # the errors at the graphs' threshold: every box is found or missed
    errors = report["errors"]
    assert errors["score_threshold"] == 0.3 and errors["frames"] == 4
    assert errors["true_positives_per_frame"] + errors["missed_per_frame"] == pytest.approx(
        errors["objects_per_frame"])
    assert sum(errors["false_positive_kinds"].values()) == pytest.approx(
        errors["false_positives_per_frame"])
    assert "missed" in capsys.readouterr().out
    # a threshold below the kept scores is refused in one line
    assert main(["eval-detector", "--weights", str(weights), "--images", str(images),
                 "--annotations", str(ann), "--device", "cpu", "--no-progress",
                 "--errors-at", "0.01"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--errors-at" in err


def test_the_step_hook_sees_every_step_and_can_stop_the_run(fixture, tmp_path):
    from org_pyg.train.detector import DetectorTrainer
    from org_pyg.train.loop import TrainingInterrupted

    images, ann = fixture
    cfg = load_detector_config(None, TINY + ["epochs=2", f"data.images={images}",
                                             f"data.annotations={ann}",
                                             f"output={tmp_path / 'run'}"])
    seen = []
    trainer = DetectorTrainer(cfg, on_step=lambda e, s: seen.append(
        (e, s, trainer.global_step, trainer.last_step["loss"])))
    trainer.fit()
    assert [x[:3] for x in seen] == [(0, 1, 1), (0, 2, 2), (1, 1, 3), (1, 2, 4)]
    assert all(np.isfinite(x[3]) for x in seen)

    def stop(epoch, step):  # a hook that raises KeyboardInterrupt acts as Ctrl-C
        raise KeyboardInterrupt

    cfg.output = str(tmp_path / "stopped")
    with pytest.raises(TrainingInterrupted):
        DetectorTrainer(cfg, on_step=stop).fit()
    assert (tmp_path / "stopped" / "checkpoints" / "last.pt").is_file()


@pytest.mark.parametrize("seed", range(4))
def test_every_box_side_of_a_new_detector_gets_a_gradient(seed):
    """torchvision's zero bias left a side at 0 everywhere when its weights started
    negative (ReLU: no gradient), and a zero side gives every box zero area, where
    the GIoU loss is 1 with no gradient at all: a detector that never learned a box.
    With the positive start every side is above 0 at every location."""
    torch.manual_seed(seed)
    model = build_detector({"num_classes": 2, "fpn_channels": 32, "head_convs": 1,
                            "min_level": 3, "max_level": 5}).eval()
    reg = model.head.regression_head
    with torch.no_grad():
        for feature in model.backbone(torch.rand(1, 3, 96, 128)).values():
            sides = reg.bbox_reg(reg.conv(feature))  # before the ReLU
            assert (sides > 0).all()


def test_levels_p2_to_p4_read_strides_4_to_16_without_resnets_last_stage():
    """model.min_level=2, model.max_level=4: small objects of a 160 x 120 frame go
    to the stride-4 level, and layer4 (which only P5 needs) is not run."""
    from org_pyg.train.detector_config import architecture_of

    cfg = load_detector_config(None, ["model.min_level=2", "model.max_level=4"])
    model = build_detector(architecture_of(cfg, num_classes=3)).eval()
    with torch.no_grad():
        feats = model.backbone(torch.rand(1, 3, 120, 160))
    assert [tuple(f.shape[-2:]) for f in feats.values()] == [(30, 40), (15, 20), (8, 10)]
    assert not any(name.startswith("layer4") for name, _ in model.backbone.body.named_children())


@pytest.mark.slow
def test_weights_file_rebuilds_its_architecture(tmp_path, fixture):
    """A weights file of another architecture than the default rebuilds to the same
    network: identical outputs."""
    arch = {"backbone": "resnet18", "fpn_channels": 64, "head_convs": 1, "min_level": 2,
            "max_level": 7, "num_classes": 2, "min_size": 48, "max_size": 64,
            "score_threshold": 0.0}
    torch.manual_seed(1)
    model = build_detector(arch).eval()
    path = save_detector(tmp_path / "d.pt", model, ["red_box", "blue_box"], arch)
    det = FCOSDetector(path, device="cpu")
    assert det.class_names == ["red_box", "blue_box"] and det.score_threshold == 0.0
    img = torch.rand(3, H, W)
    with torch.no_grad():
        a, b = model([img])[0], det.model([img])[0]
    assert len(a["boxes"]) > 0
    assert torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["scores"], b["scores"])
    # the levels asked for, P2..P7
    with torch.no_grad():
        feats = det.model.backbone(torch.rand(1, 3, 64, 64))
    assert [f.shape[-1] for f in feats.values()] == [16, 8, 4, 2, 1, 1]
    # eval-detector through the command line on the untrained file
    out = tmp_path / "r.json"
    images, ann = fixture
    assert main(["eval-detector", "--weights", str(path), "--images", str(images),
                 "--annotations", str(ann), "--out", str(out), "--no-progress",
                 "--device", "cpu"]) == 0
    report = json.loads(out.read_text())
    assert {"AP", "AP50", "AP75", "per_class", "images", "detections"} <= set(report)
    assert report["images"] == 4 and report["AP"] < 0.5


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.pop("annotations"), "annotations"),
    (lambda d: d["images"][1].pop("width"), "images[1].width"),
    (lambda d: d["annotations"][2].update(bbox=[50, 10, 30, 20]), "annotations[2].bbox"),
    (lambda d: d["annotations"][0].update(bbox=[1, 2, 0, 5]), "annotations[0].bbox"),
    (lambda d: d["annotations"][1].update(category_id=5), "annotations[1].category_id"),
    (lambda d: d["annotations"][1].update(image_id=99), "annotations[1].image_id"),
    (lambda d: d["images"][2].update(file_name="gone.png"), "images[2].file_name"),
    (lambda d: d["categories"][0].update(name=None), "categories[0].name"),
])
def test_bad_coco_is_one_line_naming_file_and_field(fixture, tmp_path, capsys, edit, field):
    images, ann = fixture
    data = json.loads(ann.read_text())
    edit(data)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    for cmd in (["train-detector", "--images", str(images), "--annotations", str(bad),
                 "--out", str(tmp_path / "run")],
                ["eval-detector", "--weights", str(tmp_path / "unused.pt"), "--images",
                 str(images), "--annotations", str(bad)]):
        assert main(cmd) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(bad) in err and field in err, err


def test_not_json_is_one_line(fixture, tmp_path, capsys):
    images, _ = fixture
    bad = tmp_path / "bad.json"
    bad.write_text("{images: [")
    assert main(["eval-detector", "--weights", "x.pt", "--images", str(images),
                 "--annotations", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a JSON file" in err


def test_detector_config_is_strict(tmp_path):
    with pytest.raises(ConfigError, match="model.bogus|bogus"):
        load_detector_config(None, ["model.bogus=1"])
    path = tmp_path / "c.yaml"
    path.write_text("model:\n  fpn_channel: 64\n")
    with pytest.raises(ConfigError, match=r"c\.yaml.*model\.fpn_channel"):
        load_detector_config(path)
    with pytest.raises(ConfigError, match="model.fpn_channels"):
        load_detector_config(None, ["model.fpn_channels=40"])
    with pytest.raises(ConfigError, match=r"augment\.color_cast: expected in \[0, 1\)"):
        load_detector_config(None, ["augment.color_cast=1.5"])
    cfg = load_detector_config(None, ["model.max_level=7", "augment.flip=0"])
    assert cfg.model.max_level == 7 and cfg.augment.flip == 0.0
    # the image models' photometric augmentation (the demo's recipe) by default, every part
    from org_pyg.experiments.demo import RECIPE
    from org_pyg.train.config import load_config

    image = load_config(None, [k for k in RECIPE if k.startswith("augment.")]).augment
    for part in ("color_jitter", "hue", "color_cast", "blur", "noise"):
        assert getattr(cfg.augment, part) == getattr(image, part), part
    assert (cfg.augment.color_jitter, cfg.augment.blur, cfg.augment.noise) == (0.5, 1.5, 0.03)


def test_hflip_moves_the_boxes_with_the_image():
    from org_pyg.detect.train import hflip

    img = torch.zeros(3, 4, 10)
    img[:, 1:3, 1:4] = 1  # x in [1, 4)
    out, boxes = hflip(img, torch.tensor([[1.0, 1.0, 4.0, 3.0]]))
    assert boxes.tolist() == [[6.0, 1.0, 9.0, 3.0]]
    xs = torch.nonzero(out[0].any(0)).flatten()
    assert (int(xs.min()), int(xs.max()) + 1) == (6, 9)
