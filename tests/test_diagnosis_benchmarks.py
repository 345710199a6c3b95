"""benchmarks/step_variants.py and benchmarks/detector_diagnosis.py at their
smallest size: the tiny scene, a detector of a few steps (no timing is checked)."""
import re
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: A detector of a few steps on the tiny scene's 80 x 60 images (as tests/experiments/test_demo.py).
TINY_DETECTOR = ["epochs=1", "model.min_size=60", "model.max_size=80", "model.fpn_channels=32",
                 "model.head_convs=0", "optim.warmup_steps=1"]


def _detector_args():
    return [a for s in TINY_DETECTOR for a in ("--detector-set", s)]


@pytest.fixture
def benchmarks(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    yield
    for name in ("step_variants", "detector_diagnosis", "compile_speed", "common"):
        sys.modules.pop(name, None)


@pytest.fixture(scope="module")
def build(tmp_path_factory):
    from org_pyg.data.datasets.synthetic import build_synthetic

    return build_synthetic("tiny", 0, root=tmp_path_factory.mktemp("diagnosis") / "scene")


def _rows(out: str):
    """``{name: (ms, speed-up)}`` of step_variants' printed table."""
    return {m[1]: (float(m[2]), float(m[3])) for m in
            re.finditer(r"^  (\S.*?)\s+([\d.]+) ms\s+([\d.]+)x", out, re.M)}


def test_posenet_step_variants(benchmarks, capsys):
    import torch

    import step_variants

    threads = torch.get_num_threads()
    try:
        assert step_variants.main(["posenet", "channels_last_weights", "--quick"]) == 0
    finally:
        torch.set_num_threads(threads)
    rows = _rows(capsys.readouterr().out)
    assert set(rows) == {"stock", "channels_last_weights"}
    assert rows["stock"][1] == 1.0 and all(ms > 0 for ms, _ in rows.values())
    with pytest.raises(SystemExit):
        step_variants.main(["posenet", "gemm_layer4"])  # a detector variant
    with pytest.raises(SystemExit):
        step_variants.main(["detector", "gemm_layer4"])  # no --scene


@pytest.mark.parametrize("variant", ["gemm_layer4", "p2_p4"])
def test_detector_step_variants_on_real_batches(benchmarks, build, capsys, variant):
    import torch

    import step_variants
    from org_pyg.pose import small_conv

    threads, limit = torch.get_num_threads(), small_conv.MAX_OUTPUT_POSITIONS
    try:
        assert step_variants.main(["detector", variant, "--scene", str(build),
                                   "--quick"] + _detector_args()) == 0
    finally:
        torch.set_num_threads(threads)
        small_conv.MAX_OUTPUT_POSITIONS = limit
    rows = _rows(capsys.readouterr().out)
    assert set(rows) == {"stock", variant}
    assert all(ms > 0 for ms, _ in rows.values())


def test_the_p2_p4_variant_is_the_other_pyramid(benchmarks, build, tmp_path):
    """p2_p4 times the detector with the levels P2..P4 against the default P3..P5."""
    import torch

    import step_variants

    steps, batches = step_variants.detector_steps("p2_p4", build, tmp_path, frames=2)
    strides = {}
    for name, step in steps.items():
        with torch.no_grad():
            feats = step.model.backbone(torch.rand(1, 3, 64, 64))
        strides[name] = [64 // f.shape[-1] for f in feats.values()]
    assert strides == {"stock": [8, 16, 32], "p2_p4": [4, 8, 16]}


def test_the_variant_trains_the_same_weights(benchmarks):
    """A layout change is a speed variant only: both start from the same weights
    and give the same outputs."""
    import torch

    import step_variants

    steps, batches = step_variants.posenet_steps("channels_last", image_size=(32, 43),
                                                 batch_size=2, n_batches=1)
    assert set(steps) == {"stock", "channels_last"}
    models = [step.model for step in steps.values()]
    x = batches[0]
    with torch.no_grad():
        a = models[0].eval()(x)
        b = models[1].eval()(x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_errors_and_the_corrected_trees(benchmarks, build, tmp_path, capsys):
    """``errors`` accounts for every box; ``corrected`` writes trees without false
    detections (``true_positives``) and without misses too (``filled``), and
    evaluates a graph model's run on them."""
    import torch

    import detector_diagnosis
    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.data.detections import load_npz
    from org_pyg.detect.coco import detection_errors, detection_results, read_coco
    from org_pyg.detect.fcos import output_path
    from org_pyg.experiments.demo_detector import detector_run
    from org_pyg.train.config import load_config
    from org_pyg.train.engine import train

    threads = torch.get_num_threads()
    try:
        assert detector_diagnosis.main(["errors", "--scene", str(build)]
                                       + _detector_args()) == 0
        out = capsys.readouterr().out
        for split in ("train", "in_distribution", "shifted"):
            line = next(ln for ln in out.splitlines() if ln.strip().startswith(split + " "))
            objects, found, missed = (float(v) for v in re.findall(
                r"([\d.]+) (?:objects a frame|found|missed)", line))
            assert found + missed == pytest.approx(objects, abs=0.011)
            assert all(k in line for k in ("duplicate", "localization", "confusion",
                                           "background"))
        demo_tree, _ = detector_run(build, TINY_DETECTOR)
        run = tmp_path / "orgonly"
        train(load_config(None, [
            "model.name=orgonly", "dataset.name=synthetic", "dataset.scene=tiny",
            f"dataset.root={build}", f"dataset.kwargs.detections_root={demo_tree}",
            "model.org.channels=[8,8]", "model.org.fuse_channels=16", "model.org.k=2",
            "model.org.out_channels=16", "model.kwargs.hidden_channels=16", "epochs=1",
            "batch_size=4", f"output={run}", "progress=false"]))
        trees = tmp_path / "trees"
        assert detector_diagnosis.main(["corrected", "--scene", str(build), "--out",
                                        str(trees), "--runs", str(run)]
                                       + _detector_args()) == 0
        out = capsys.readouterr().out
        rows = re.findall(r"^  orgonly\s+(\S+)\s+(\S+)\s+median ([\d.]+) m", out, re.M)
        assert {(g, s) for g, s, _ in rows} == {
            (g, s) for g in ("detector", "true_positives", "filled")
            for s in ("in_distribution", "shifted")}
        with pytest.raises(SystemExit, match="not empty"):
            detector_diagnosis.main(["corrected", "--scene", str(build), "--out",
                                     str(trees)] + _detector_args())
    finally:
        torch.set_num_threads(threads)
    for split in ("in_distribution", "shifted"):
        coco = read_coco(coco_path(build, split), build / SCENE)
        for tree, misses in (("true_positives", None), ("filled", 0.0)):
            dets = {im.id: load_npz(output_path(im.path, build, trees / tree))
                    for im in coco.images}
            classes = sorted({n for d in dets.values() for n in d.class_names}
                             | set(coco.class_names))
            e = detection_errors(coco, detection_results(coco, dets, classes), 0.0)
            assert e["false_positives_per_frame"] == 0.0  # only right boxes are left
            if misses is not None:
                assert e["missed_per_frame"] == misses  # and none is missing
    # the training frames' graphs are the demo's
    train_coco = read_coco(coco_path(build, "train"), build / SCENE)
    for im in train_coco.images[:5]:
        a = load_npz(output_path(im.path, build, trees / "filled"))
        b = load_npz(output_path(im.path, build, demo_tree))
        assert np.array_equal(a.boxes, b.boxes) and a.class_names == b.class_names


def test_scores_of_right_and_false_detections(benchmarks, build, capsys):
    """``scores`` splits the demo's detections above its threshold into right and
    false ones, every one counted once, with their score quartiles."""
    import torch

    import detector_diagnosis
    from org_pyg.detect.coco import detection_errors

    threads = torch.get_num_threads()
    try:
        assert detector_diagnosis.main(["scores", "--scene", str(build), "--below", "0.9"]
                                       + _detector_args()) == 0
        printed = capsys.readouterr().out
        found = detector_diagnosis.scores(build, TINY_DETECTOR, below=0.9)
        errors = detector_diagnosis.errors(build, TINY_DETECTOR)
    finally:
        torch.set_num_threads(threads)
    for split, row in found.items():
        e = errors[split]
        assert row["true_count"] == round(e["true_positives_per_frame"] * e["frames"])
        assert row["false_count"] == round(e["false_positives_per_frame"] * e["frames"])
        for kind in ("true", "false"):
            q = row[kind]
            assert q is None or q[0] <= q[1] <= q[2]
        assert f"{split:<16} right {row['true_count']}:" in printed


def test_components_render_the_shifted_frames_under_each_look(benchmarks, build, tmp_path,
                                                              capsys):
    """``components`` renders the shifted split again under the training look, each
    part of the test look added alone, and the whole test look (which reproduces the
    build's frames to the pixel), and counts the detector's boxes on each."""
    import cv2
    import torch

    import detector_diagnosis
    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.detect.coco import read_coco

    threads = torch.get_num_threads()
    out = tmp_path / "looks"
    try:
        assert detector_diagnosis.main(["components", "--scene", str(build), "--out",
                                        str(out)] + _detector_args()) == 0
        printed = capsys.readouterr().out
        with pytest.raises(SystemExit, match="not empty"):
            detector_diagnosis.main(["components", "--scene", str(build), "--out",
                                     str(out)] + _detector_args())
    finally:
        torch.set_num_threads(threads)
    variants = list(detector_diagnosis.look_variants())
    assert variants[0] == "train look" and variants[-1] == "test look"
    assert {v.split(" + ")[-1] for v in variants[1:-1]} == set(detector_diagnosis.LOOK_PARTS)
    light = detector_diagnosis.look_variants()["train look + light direction"].lighting
    test = detector_diagnosis.look_variants()["test look"].lighting
    train = detector_diagnosis.look_variants()["train look"].lighting
    assert light.direction == test.direction and light.colour == train.colour
    rows = re.findall(r"^  (\S.*?)\s+AP50 ([\d.]+)\s+([\d.]+) objects a frame: "
                      r"([\d.]+) found, ([\d.]+) missed", printed, re.M)
    assert [r[0] for r in rows] == variants
    for _, ap50, objects, found, missed in rows:
        assert 0.0 <= float(ap50) <= 1.0
        assert float(found) + float(missed) == pytest.approx(float(objects), abs=0.011)
    assert len({r[2] for r in rows}) == 1  # the same objects in every look
    built = read_coco(coco_path(build, "shifted"), build / SCENE).images
    for im in built[:3]:
        rel = Path(im.path).relative_to(build / SCENE)
        original = cv2.imread(str(im.path))
        assert np.array_equal(cv2.imread(str(out / "test_look" / SCENE / rel)), original)
        assert not np.array_equal(cv2.imread(str(out / "train_look" / SCENE / rel)), original)
        for part in ("fog", "light_direction", "light_colour"):
            one = cv2.imread(str(out / f"train_look+{part}" / SCENE / rel))
            assert one is not None and not np.array_equal(one, original)


@pytest.mark.slow
def test_inductor_option_variant_compiles(benchmarks, capsys):
    import torch

    import step_variants

    threads = torch.get_num_threads()
    try:
        assert step_variants.main(["org", "inductor", "--quick", "--option",
                                   "cpp_wrapper=False"]) == 0
    finally:
        torch.set_num_threads(threads)
        torch._dynamo.reset()
    rows = _rows(capsys.readouterr().out)
    assert set(rows) == {"eager", "compiled", "compiled, cpp_wrapper=False"}


def test_bf16_flag_reaches_the_org_step(benchmarks, capsys, monkeypatch):
    """(A bf16 compile takes a minute here; the plumbing is what this checks.)"""
    import torch

    import step_variants

    seen = []

    def org_steps(options, quick=False, bf16=False):
        seen.append((options, quick, bf16))
        return {"eager": lambda b: None, "compiled": lambda b: None}, [0]
    monkeypatch.setattr(step_variants, "org_steps", org_steps)
    threads = torch.get_num_threads()
    try:
        assert step_variants.main(["org", "inductor", "--bf16", "--option", "a=1",
                                   "--rounds", "1"]) == 0
    finally:
        torch.set_num_threads(threads)
    assert seen == [({"a": 1}, False, True)]
    assert "org training step under bf16 autocast" in capsys.readouterr().out


def test_option_parser():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import step_variants

        assert step_variants._option("cpp_wrapper=True") == ("cpp_wrapper", True)
        assert step_variants._option("threads=4") == ("threads", 4)
        assert step_variants._option("mode=max") == ("mode", "max")
        with pytest.raises(Exception, match="KEY=VALUE"):
            step_variants._option("cpp_wrapper")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
        sys.modules.pop("step_variants", None)
        sys.modules.pop("common", None)


def test_thresholds_and_augmented_training_detections(benchmarks, build, tmp_path, capsys):
    import torch

    import detector_diagnosis
    from org_pyg.data.detections import load_npz
    from org_pyg.experiments.demo_detector import detector_run

    threads = torch.get_num_threads()
    try:
        assert detector_diagnosis.main(["thresholds", "--scene", str(build)]
                                       + _detector_args()) == 0
        out = capsys.readouterr().out
        for split in ("train", "in_distribution", "shifted"):
            line = next(ln for ln in out.splitlines() if ln.strip().startswith(split + " "))
            f1, p, r = (float(v) for v in re.findall(r"(?:F1|precision|recall) ([\d.]+)", line))
            assert 0 <= p <= 1 and 0 <= r <= 1 and 0 <= f1 <= 1

        alt = tmp_path / "alt"
        assert detector_diagnosis.main(["augmented-train", "--scene", str(build), "--out",
                                        str(alt)] + _detector_args()) == 0
        assert "AP50" in capsys.readouterr().out
        # a second run into the same folder refuses instead of overwriting it
        with pytest.raises(SystemExit, match="not empty"):
            detector_diagnosis.main(["augmented-train", "--scene", str(build), "--out",
                                     str(alt)] + _detector_args())
    finally:
        torch.set_num_threads(threads)

    from org_pyg.data.datasets.synthetic import SCENE
    from org_pyg.data.datasets.synthetic.coco import coco_path
    from org_pyg.detect.coco import read_coco
    from org_pyg.detect.fcos import output_path

    demo_tree, cached = detector_run(build, TINY_DETECTOR)
    assert cached
    ours = sorted(p.relative_to(alt) for p in alt.rglob("*.color.npz"))
    assert ours and ours == sorted(p.relative_to(demo_tree)
                                   for p in demo_tree.rglob("*.color.npz"))
    train = {output_path(im.path, build, alt).relative_to(alt)
             for im in read_coco(coco_path(build, "train"), build / SCENE).images}
    assert train < set(ours)
    changed = {"train": 0, "test": 0}
    for rel in ours:
        a, b = load_npz(alt / rel), load_npz(demo_tree / rel)
        same = a.boxes.shape == b.boxes.shape and np.allclose(np.asarray(a.boxes),
                                                              np.asarray(b.boxes))
        changed["train" if rel in train else "test"] += not same
    assert changed["test"] == 0  # the test splits' detections are the demo's
    assert changed["train"] > 0  # the training frames', from augmented images, are not


@pytest.mark.slow
def test_gemm_variant_times_both_libraries_eager_and_compiled(benchmarks, capsys):
    import torch

    import step_variants
    from org_pyg.nn import linear

    threads, before = torch.get_num_threads(), linear._ACTIVE
    try:
        assert step_variants.main(["org", "gemm", "--quick"]) == 0
    finally:
        torch.set_num_threads(threads)
        torch._dynamo.reset()
    assert linear._ACTIVE == before  # every step restores the library it found
    rows = _rows(capsys.readouterr().out)
    assert set(rows) == {"eager, aten", "eager, onednn", "compiled, aten", "compiled, onednn"}


def test_gemm_variant_is_float32_only(benchmarks):
    import step_variants

    with pytest.raises(SystemExit):
        step_variants.main(["org", "gemm", "--bf16"])


def test_gather_max_variant_is_the_same_max_another_way(benchmarks, capsys):
    """``org gather_max``: the argmax + gather form gives the amax's values and, without
    ties, its gradient; the variant times it compiled beside the compiled step."""
    import torch

    import step_variants
    from org_pyg.nn import ObjectRelationConv, knn_table

    torch.manual_seed(0)
    x = torch.randn(40, 3)
    table = knn_table(x, None, 5, torch.arange(40) // 10, loop=True, pad=True)
    sign = torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0, 1.0])
    grads = []
    for fn in (ObjectRelationConv._neighbor_max, step_variants._gather_max):
        neighbor = torch.randn(40, 6, generator=torch.Generator().manual_seed(1),
                               requires_grad=True)
        out = fn(neighbor, table, sign)
        out.backward(torch.arange(240.0).view(40, 6))
        grads.append((out.detach(), neighbor.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0])
    torch.testing.assert_close(grads[0][1], grads[1][1])

    threads = torch.get_num_threads()
    try:
        assert step_variants.main(["org", "gather_max", "--quick"]) == 0
    finally:
        torch.set_num_threads(threads)
        torch._dynamo.reset()
    rows = _rows(capsys.readouterr().out)
    assert set(rows) == {"eager", "compiled", "compiled, max by argmax + gather"}
