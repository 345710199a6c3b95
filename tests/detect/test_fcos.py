import pathlib

import cv2
import numpy as np
import pytest
import torch

from org_pyg.cli import main
from org_pyg.data import detection_path, load_npz
from org_pyg.detect import (COCO_CATEGORIES, FCOSDetector, build_fcos, detect_folder,
                            find_images, output_path, read_class_names)

NAMES = ["__background__", "car", "building", "bench"]


def tiny_fcos(num_classes=len(NAMES)):
    """A randomly initialised FCOS small enough for tests (one 32-channel level)."""
    from torchvision.models.detection import FCOS
    from torchvision.models.detection.anchor_utils import AnchorGenerator

    class Backbone(torch.nn.Module):
        out_channels = 32

        def __init__(self):
            super().__init__()
            self.body = torch.nn.Sequential(torch.nn.Conv2d(3, 32, 3, stride=8, padding=1),
                                            torch.nn.ReLU())

        def forward(self, x):
            return self.body(x)

    torch.manual_seed(0)
    return FCOS(Backbone(), num_classes=num_classes, min_size=64, max_size=64,
                anchor_generator=AnchorGenerator(((16,),), ((1.0,),)), score_thresh=0.0,
                detections_per_img=20)


class FixedOutput(torch.nn.Module):
    """Returns the same detections (xyxy pixels) for every image."""

    def __init__(self, boxes, labels, scores):
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))
        self.out = dict(boxes=torch.tensor(boxes, dtype=torch.float32),
                        labels=torch.tensor(labels), scores=torch.tensor(scores))

    def forward(self, images):
        return [dict(self.out) for _ in images]


def write_images(root: pathlib.Path, sizes=((64, 48), (64, 48), (40, 56))):
    rng = np.random.default_rng(0)
    paths = []
    for i, (w, h) in enumerate(sizes):
        p = root / f"seq-0{i % 2 + 1}" / f"frame-{i:06d}.color.png"
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        paths.append(p)
    return paths


def test_coco_names_match_torchvision():
    from torchvision.models.detection import FCOS_ResNet50_FPN_Weights
    assert list(COCO_CATEGORIES) == FCOS_ResNet50_FPN_Weights.COCO_V1.meta["categories"]


def test_conversion_threshold_and_filters():
    model = FixedOutput([[10, 20, 30, 60], [-10, 0, 20, 200], [0, 0, 5, 5], [1, 1, 2, 2]],
                        [1, 2, 0, 3], [0.9, 0.5, 0.99, 0.1])
    det = FCOSDetector(model=model, class_names=NAMES, score_threshold=0.3)(
        torch.zeros(3, 100, 50))[0]
    # background (label 0) and the 0.1 score are dropped; the second box is clipped
    assert det.class_names == ["car", "building"] and det.class_ids.tolist() == [1, 2]
    assert det.image_size == (50, 100)
    np.testing.assert_allclose(det.boxes, [[20 / 50, 40 / 100, 20 / 50, 40 / 100],
                                           [10 / 50, 0.5, 20 / 50, 1.0]], rtol=1e-6)
    np.testing.assert_allclose(det.scores, [0.9, 0.5])
    only = FCOSDetector(model=model, class_names=NAMES, score_threshold=0.0, keep="Building,bench")
    assert only([torch.zeros(3, 10, 10)])[0].class_names == ["building", "bench"]
    static = FCOSDetector(model=model, class_names=NAMES, score_threshold=0.0, drop="dynamic")
    assert static([torch.zeros(3, 10, 10)])[0].class_names == ["building", "bench"]
    outdoor = FCOSDetector(model=model, class_names=NAMES, score_threshold=0.0,
                           keep="outdoor_static")
    assert outdoor([torch.zeros(3, 10, 10)])[0].class_names == ["building", "bench"]


def test_detector_argument_errors(tmp_path):
    with pytest.raises(ValueError, match="exactly one"):
        FCOSDetector()
    with pytest.raises(ValueError, match="class_names"):
        FCOSDetector(model=tiny_fcos())
    with pytest.raises(ValueError, match="3 names"):
        FCOSDetector(model=tiny_fcos(), class_names=NAMES[:3])
    f = tmp_path / "names.txt"
    f.write_text("# ids\n__background__\ncar\n\nbuilding\nbench\n")
    assert read_class_names(f) == NAMES


def test_tiny_fcos_threshold_and_batching():
    model = tiny_fcos()
    images = [torch.rand(3, 48, 64, generator=torch.Generator().manual_seed(i)) for i in range(3)]
    with torch.no_grad():
        raw = model.eval()(images)
    det = FCOSDetector(model=model, class_names=NAMES, score_threshold=0.0, batch_size=2)(images)
    assert len(det) == 3
    for d, r in zip(det, raw):
        b = r["boxes"]
        named = (r["labels"] != 0) & (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
        assert len(d) == int(named.sum()) > 0
        assert d.image_size == (64, 48)
        assert ((d.boxes >= 0) & (d.boxes <= 1)).all()
        # a batch of two and one of three run different conv kernels: equal to rounding
        np.testing.assert_allclose(d.scores, r["scores"][named].numpy(), rtol=1e-5)
    t = float(np.median(det[0].scores))
    high = FCOSDetector(model=model, class_names=NAMES, score_threshold=t)(images[:1])[0]
    assert len(high) == int((det[0].scores >= t).sum()) and (high.scores >= t).all()


def test_detect_folder_round_trip_and_resume(tmp_path):
    images = write_images(tmp_path / "scene")
    (tmp_path / "scene" / "notes.txt").write_text("not an image")
    assert find_images(tmp_path / "scene") == sorted(images)
    detector = FCOSDetector(model=tiny_fcos(), class_names=NAMES, score_threshold=0.0)
    written = detect_folder(detector, tmp_path / "scene", progress=False)
    assert sorted(written) == sorted(detection_path(p) for p in images)
    assert written[0] == tmp_path / "scene" / "seq-01.npz" / "frame-000000.color.npz"
    # the .npz folders are not taken for image folders on a second run, which resumes
    assert find_images(tmp_path / "scene") == sorted(images)
    assert detect_folder(detector, tmp_path / "scene", progress=False) == []
    from org_pyg.detect.fcos import read_image
    for p in images:
        expected = detector(read_image(p))[0]
        back = load_npz(detection_path(p))
        assert back.image_size == expected.image_size and len(back) == len(expected) > 0
        np.testing.assert_allclose(back.boxes, expected.boxes, atol=1e-5)
        np.testing.assert_allclose(back.scores, expected.scores, rtol=1e-5)
        assert back.class_ids.tolist() == expected.class_ids.tolist()
        assert back.class_names == expected.class_names
    # a separate output root mirrors the image tree
    out = detect_folder(detector, tmp_path / "scene", tmp_path / "out", progress=False)
    assert output_path(images[2], tmp_path / "scene", tmp_path / "out") in out
    assert (tmp_path / "out" / "seq-02.npz" / "frame-000001.color.npz").is_file()
    assert len(detect_folder(detector, tmp_path / "scene", overwrite=True, progress=False)) == 3


@pytest.fixture(scope="module")
def fcos_weights(tmp_path_factory):
    """A randomly initialised 4-class fcos_resnet50_fpn saved as a state dict."""
    from torchvision.models.detection import fcos_resnet50_fpn
    torch.manual_seed(0)
    model = fcos_resnet50_fpn(weights=None, weights_backbone=None, num_classes=len(NAMES))
    path = tmp_path_factory.mktemp("weights") / "fcos.pth"
    torch.save({"model": model.state_dict()}, path)
    return path, model.state_dict()


def test_build_fcos_loads_local_weights(fcos_weights):
    path, state = fcos_weights
    model = build_fcos(path, min_size=64, max_size=64)
    for k, v in model.state_dict().items():
        assert torch.equal(v, state[k]), k
    assert model.head.classification_head.num_classes == len(NAMES)


def test_build_fcos_errors(tmp_path, fcos_weights):
    path, state = fcos_weights
    with pytest.raises(ValueError, match=r"fcos\.pth.*4-class.*num_classes=91"):
        build_fcos(path, num_classes=91)
    with pytest.raises(FileNotFoundError, match="none.pth"):
        build_fcos(tmp_path / "none.pth")
    other = tmp_path / "other.pth"
    torch.save(torch.nn.Linear(2, 2).state_dict(), other)
    with pytest.raises(ValueError, match=r"other\.pth.*cls_logits"):
        build_fcos(other)
    partial = tmp_path / "partial.pth"
    cut = {k: v for k, v in state.items() if not k.startswith("backbone.body.layer4")}
    cut["extra.weight"] = torch.zeros(1)
    torch.save(cut, partial)
    with pytest.raises(ValueError, match=r"partial\.pth.*missing: backbone\.body\.layer4.*"
                                         r"1 unexpected: extra\.weight"):
        build_fcos(partial)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"junk")
    with pytest.raises(ValueError, match="junk.pth"):
        build_fcos(junk)


@pytest.mark.slow
def test_cli_detect_writes_round_tripping_files(tmp_path, fcos_weights, capsys):
    path, _ = fcos_weights
    images = write_images(tmp_path / "scene", sizes=((64, 48), (48, 64)))
    names = tmp_path / "names.txt"
    names.write_text("\n".join(NAMES) + "\n")
    args = ["detect", "--images", str(tmp_path / "scene"), "--weights", str(path),
            "--classes", str(names), "--score-threshold", "0.0", "--min-size", "64",
            "--max-size", "64", "--device", "cpu", "--no-progress", "--batch-size", "2"]
    assert main(args) == 0
    assert "wrote 2 detection files" in capsys.readouterr().out
    detector = FCOSDetector(path, class_names=NAMES, score_threshold=0.0, device="cpu",
                            min_size=64, max_size=64)
    from org_pyg.detect.fcos import read_image
    for p in images:
        back = load_npz(detection_path(p))
        expected = detector(read_image(p))[0]
        assert back.image_size == expected.image_size == tuple(cv2.imread(str(p)).shape[1::-1])
        assert len(back) == len(expected) > 0
        np.testing.assert_allclose(back.boxes, expected.boxes, atol=1e-5)
        np.testing.assert_allclose(back.scores, expected.scores, rtol=1e-5)
        assert back.class_names == expected.class_names
        assert set(back.class_names) <= set(NAMES[1:])
    # errors are reported with the file, not a traceback
    bad = args.copy()
    bad[bad.index("--weights") + 1] = str(tmp_path / "missing.pth")
    assert main(bad) == 1
    assert "missing.pth" in capsys.readouterr().err


def test_tiny_fcos_on_device(device):
    images = [torch.rand(3, 48, 64, generator=torch.Generator().manual_seed(i)) for i in range(2)]
    ref = FCOSDetector(model=tiny_fcos(), class_names=NAMES, score_threshold=0.0,
                       device="cpu")(images)
    det = FCOSDetector(model=tiny_fcos(), class_names=NAMES, score_threshold=0.0,
                       device=device)(images)
    for a, b in zip(det, ref):
        # kernels differ slightly across devices: compare the best detection and the count
        assert abs(len(a) - len(b)) <= 2 and a.image_size == b.image_size == (64, 48)
        i, j = int(np.argmax(a.scores)), int(np.argmax(b.scores))
        assert a.scores[i] == pytest.approx(b.scores[j], abs=1e-4)
        assert a.class_names[i] == b.class_names[j]
        np.testing.assert_allclose(a.boxes[i], b.boxes[j], atol=1e-3)


def test_detect_names_a_corrupt_image_or_skips_it(tmp_path, fcos_weights, capsys):
    path, _ = fcos_weights
    names = tmp_path / "names.txt"
    names.write_text("\n".join(NAMES) + "\n")
    images = write_images(tmp_path / "scene")
    images[1].write_bytes(b"\x89PNG not really")
    args = ["detect", "--images", str(tmp_path / "scene"), "--weights", str(path),
            "--classes", str(names), "--min-size", "64", "--max-size", "64",
            "--device", "cpu", "--no-progress", "--batch-size", "2"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg detect: error:") and images[1].name in err
    assert err.count("\n") == 1
    assert main(args + ["--skip-bad", "--overwrite"]) == 0
    captured = capsys.readouterr()
    assert "wrote 2 detection files" in captured.out
    assert "skipped 1 image(s)" in captured.err and images[1].name in captured.err
    assert [detection_path(p).is_file() for p in images] == [True, False, True]
    # from Python: the callback receives the image and its error
    bad = []
    detector = FCOSDetector(model=tiny_fcos(), class_names=NAMES)
    written = detect_folder(detector, tmp_path / "scene", tmp_path / "out", progress=False,
                            on_bad_image=lambda p, e: bad.append((p, e)))
    assert len(written) == 2 and bad[0][0] == images[1] and str(images[1]) in str(bad[0][1])
