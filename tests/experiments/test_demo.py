"""`org-pyg demo` end to end on the tiny synthetic scene, and its target lines."""
import json
from pathlib import Path

import pytest
import torch

from org_pyg.cli import main
from org_pyg.train.builders import build_dataset
from org_pyg.train.config import load_config
from org_pyg.train.checkpoint import load_checkpoint
from org_pyg.experiments.demo import (CONSTANT, CONSTANT_LABEL, DETECTOR, SPLITS, _schedule,
                                     format_targets, target_lines, target_summary)
from tests.experiments.scheduling_standin import scheduled


#: A detector of a few steps on the tiny scene's 80 x 60 images.
TINY_DETECTOR = ["epochs=1", "model.min_size=60", "model.max_size=80", "model.fpn_channels=32",
                 "model.head_convs=0", "optim.warmup_steps=1"]


def _demo(tmp_path, out, *extra):
    args = ["demo", "--preset", "tiny", "--epochs", "1", "--out", str(out), "--data-root",
            str(tmp_path / "scene"), "--jobs", "2", "--threads", "1", "--no-progress"]
    for setting in TINY_DETECTOR:
        args += ["--detector-set", setting]
    return main(args + list(extra))


def _files(root: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(root.rglob("*.npz")) if p.is_file()}


@pytest.mark.slow
def test_demo_tiny_end_to_end(tmp_path, capfd):
    from org_pyg.data.datasets.synthetic import SCENE, build_synthetic

    scene = build_synthetic("tiny", 0, root=tmp_path / "scene")
    oracle = _files(scene / SCENE)
    out = tmp_path / "demo"
    assert _demo(tmp_path, out) == 0  # --detections detector, the default
    printed = capfd.readouterr().out
    # the detector trains in a worker beside PoseNet (it prints there: capfd)
    assert "[demo] detector: training FCOS (resnet18" in printed
    assert ", the detector first, posenet beside it" in printed
    assert "[demo] graphs: detector: FCOS trained on the training frames" in printed
    assert "reduced from the paper" in printed and "short side 64 px (paper: 256)" in printed
    assert "recipe     : rotation weight initialised at gamma = -1" in printed
    table = (out / "table.md").read_text()
    assert CONSTANT_LABEL in table and "in_distribution median t (m)" in table
    for model in ("posenet", "orgposenet", "orgonly"):
        assert f"| {model} |" in printed and f"| {model} |" in table
        for split in SPLITS:
            run = out / model / f"eval-{split}"
            metrics = json.loads((run / "metrics.json").read_text())
            assert metrics["split"] == split and metrics["frames"] == 12  # tiny: 1 x 12
            assert metrics["overall"]["median_translation"] >= 0
            assert (run / "trajectory.png").read_bytes()[:4] == b"\x89PNG"
        assert (out / model / "checkpoints" / "last.pt").is_file()
    data = json.loads((out / "table.json").read_text())
    names = [r["model"] for r in data["rows"]]
    assert names == ["posenet", "orgposenet", "orgonly", CONSTANT]
    assert all(r["epochs"] == 1 and r["steps"] == 1 for r in data["rows"][:3])  # 24 frames, b16
    for row in data["rows"]:
        for split in SPLITS:
            o = row["splits"][split]["overall"]
            assert o["median_translation"] >= 0 and 0 <= o["median_rotation"] <= 180
    # ORGPoseNet starts from ORGOnly's graph branch and PoseNet's trunk, trained first
    assert data["rows"][1]["graph_weights"].endswith("orgonly")
    assert data["rows"][1]["image_weights"].endswith("posenet")
    fused = load_config(out / "orgposenet" / "config.yaml")
    assert fused.model.image_weights == str(out / "posenet")
    # a trunk that starts trained trains at the paper's backbone lr; a random one at 1e-3
    plain = load_config(out / "posenet" / "config.yaml")
    assert (fused.optim.backbone_lr, plain.optim.backbone_lr) == (1e-4, 1e-3)
    assert plain.dataset.in_memory and fused.dataset.in_memory  # each frame decoded once
    assert not fused.model.freeze_trunk  # the trunk trains on (freezing it: benchmarks.md)
    # the recipe averages the weights after the lr drop (one epoch here: from 0 on)
    assert plain.optim.average_from == fused.optim.average_from == 0
    assert "recipe     : the weights averaged over the epochs after" in printed
    assert load_checkpoint(out / "orgposenet" / "checkpoints" / "last.pt")["average_count"] == 1
    assert all(r["train_threads"] == 1 for r in data["rows"][:3])  # --threads 1 holds alone too
    assert data["rows"][1]["all_cores_from_step"] is None  # ORGPoseNet started alone
    assert len(data["targets"]) == 6 and all(t in table for t in data["targets"])
    met = sum(t.startswith("met") for t in data["targets"])
    assert data["target_summary"] == f"{met} of 6 targets met"
    assert f"{met} of 6 targets met." in table and f"Targets ({met} of 6 targets met):" in printed
    assert table.count("  - measures ") == 6
    # one colour scale per split, shared by the models' trajectory plots
    for split in SPLITS:
        low, high = data["trajectory_error_range"][split]
        assert low == 0.0 and high > 0.0
        assert f"{split} 0 to {high:.2f}" in table
    for model in ("posenet", "orgposenet", "orgonly"):
        assert (out / model / "curves.png").read_bytes()[:4] == b"\x89PNG"
    for split in SPLITS:
        for kind in ("translation", "rotation"):
            assert (out / f"cdf_{kind}_{split}.png").read_bytes()[:4] == b"\x89PNG"
    # a detector of a few steps may find fewer than two boxes a frame: then it says so
    if "[demo] object_graph.png: not drawn" not in printed:
        assert (out / "object_graph.png").read_bytes()[:4] == b"\x89PNG"

    # the detector: measured on both test splits, its files in a tree of their own
    det = data["detector"]
    assert data["detections"] == "detector" and det["backbone"] == "resnet18"
    assert det["input_size"] == [80, 60] and det["train_seconds"] > 0 and not det["reused"]
    for split in SPLITS:
        s = det["splits"][split]
        assert 0 <= s["ap"] <= s["ap50"] <= 1 and s["detections_per_frame"] >= 0
        assert s["objects_per_frame"] > 1 and s["frames"] == 12
        # every object found or missed, every detection found or false
        assert s["found_per_frame"] + s["missed_per_frame"] == pytest.approx(
            s["objects_per_frame"])
        assert s["found_per_frame"] + s["false_per_frame"] == pytest.approx(
            s["detections_per_frame"])
        assert (f"| {split} | {s['ap']:.3f} | {s['ap50']:.3f} |" in table
                and f"| {s['found_per_frame']:.1f} / {s['missed_per_frame']:.1f} / "
                    f"{s['false_per_frame']:.1f} |" in table)
    assert "## Detector" in table and "Graphs: detector: FCOS" in table
    # the graphs' score threshold: chosen on the training frames where the detector
    # gets any box right there (a detector of a few steps does not: its default)
    choice = det["score_threshold"]
    assert choice["chosen_on"] in ("train", "default") and 0 < choice["value"] < 1
    assert 0 <= choice["precision"] <= 1 and 0 <= choice["recall"] <= 1
    said = ("chosen on the training frames" if choice["chosen_on"] == "train"
            else "the detector's default")
    assert f"threshold {choice['value']:.3f}, {said}" in table
    det_root = Path(det["detections_root"])
    weights = Path(det["weights"])
    assert weights.parent.parent == scene / "detector" and weights.is_file()
    written = _files(det_root)
    assert len(written) == 48 and all(p.is_relative_to(det_root) for p in written)
    assert _files(scene / SCENE) == oracle  # the renderer's files are untouched
    # the graph models read the detector's files: graphs unlike the oracle's
    cfg = load_config(out / "orgonly" / "config.yaml")
    assert cfg.dataset.kwargs["detections_root"] == str(det_root)
    ds = build_dataset(cfg, "shifted")
    assert all(Path(p) in written for p in ds.detection_paths)
    graphs = [ds[i].graph.x for i in range(len(ds))]
    plain = build_dataset(load_config(None, [f"{k}={v}" for k, v in (
        ("dataset.name", "synthetic"), ("dataset.root", tmp_path / "scene"),
        ("dataset.scene", "tiny"), ("model.name", "orgonly"))]), "shifted")
    assert any(g.shape != plain[i].graph.x.shape or not torch.equal(g, plain[i].graph.x)
               for i, g in enumerate(graphs))

    # benchmarks/fusion_start.py retrains ORGPoseNet on this run's scene and graphs
    _fusion_start(out, capfd)

    # a second run reuses the detector and its detections
    stamp = weights.stat().st_mtime_ns
    assert _demo(tmp_path, tmp_path / "again", "--models", "orgonly") == 0
    assert "[demo] detector: reusing " in capfd.readouterr().out
    again = json.loads((tmp_path / "again" / "table.json").read_text())
    assert again["detector"]["reused"] and weights.stat().st_mtime_ns == stamp
    assert again["detector"]["splits"] == det["splits"] and _files(det_root) == written

    # the oracle: the renderer's boxes, said so; no detector
    assert _demo(tmp_path, tmp_path / "oracle", "--models", "orgonly",
                 "--detections", "oracle") == 0
    printed = capfd.readouterr().out
    assert "[demo] graphs: oracle: the renderer's visible-object boxes" in printed
    assert "graphs     : oracle: " in printed and "Detector (the graphs' source)" not in printed
    table = (tmp_path / "oracle" / "table.md").read_text()
    assert "Graphs: oracle: the renderer's" in table and "## Detector" not in table
    data = json.loads((tmp_path / "oracle" / "table.json").read_text())
    assert data["detections"] == "oracle" and data["detector"] is None
    assert (tmp_path / "oracle" / "object_graph.png").read_bytes()[:4] == b"\x89PNG"
    cfg = load_config(tmp_path / "oracle" / "orgonly" / "config.yaml")
    assert "detections_root" not in cfg.dataset.kwargs
    assert build_dataset(cfg, "shifted").detection_paths == plain.detection_paths


def _row(model, ind_t, ind_r, sh_t, sh_r):
    return {"model": model, "splits": {
        "in_distribution": {"overall": {"median_translation": ind_t, "median_rotation": ind_r}},
        "shifted": {"overall": {"median_translation": sh_t, "median_rotation": sh_r}}}}


def test_target_lines_report_ratios_and_verdicts():
    rows = [_row("posenet", 0.4, 10.0, 1.0, 40.0), _row("orgposenet", 0.42, 9.0, 0.6, 20.0),
            _row(CONSTANT, 1.0, 100.0, 1.5, 90.0)]
    lines = target_lines(rows)
    assert len(lines) == 6
    assert lines[0].startswith("met") and "0.40 (target <= 0.5)" in lines[0]
    assert lines[1].startswith("met") and "0.10" in lines[1]
    assert lines[2].startswith("met") and "0.60 (target <= 0.7)" in lines[2]
    assert lines[5].startswith("met") and "1.05 (target <= 1.05)" in lines[5]
    worse = [_row("posenet", 0.6, 10.0, 1.0, 40.0), _row("orgposenet", 0.9, 9.0, 0.8, 95.0),
             _row(CONSTANT, 1.0, 100.0, 1.5, 90.0)]
    verdicts = [line.split()[0] for line in target_lines(worse)]
    assert verdicts == ["NOT", "met", "NOT", "met", "NOT", "NOT"]
    assert len(target_lines([_row("posenet", 1, 1, 1, 1), _row(CONSTANT, 1, 1, 1, 1)])) == 2


def test_targets_say_what_they_measure_and_what_a_miss_means():
    rows = [_row("posenet", 0.4, 10.0, 1.0, 40.0), _row("orgposenet", 0.5, 9.0, 0.8, 20.0),
            _row(CONSTANT, 1.0, 100.0, 1.5, 90.0)]
    # shifted t ratio 0.8 (> 0.7) and in-distribution ratio 1.25 (> 1.05) miss
    assert target_summary(rows) == "4 of 6 targets met"
    text = format_targets(rows)
    assert text.startswith("4 of 6 targets met.\n")
    lines = text.splitlines()
    for line in target_lines(rows):
        i = lines.index(f"- {line}")
        assert lines[i + 1].startswith("  - measures ")
        verdict = lines[i + 2]
        assert verdict.startswith("  - missed: " if line.startswith("NOT MET")
                                  else "  - if missed: ")
    shifted = lines.index(f"- {target_lines(rows)[2]}")
    assert "at least 30 % below the image-only PoseNet's" in lines[shifted + 1]
    assert "did not make relocalization that much more robust" in lines[shifted + 2]
    # a partial run: only the targets of its models
    assert target_summary([_row("posenet", 1, 1, 1, 1), _row(CONSTANT, 2, 2, 2, 2)]) == \
        "2 of 2 targets met"


def _fusion_start(out: Path, capsys) -> None:
    import runpy

    bench = Path(__file__).resolve().parents[2] / "benchmarks" / "fusion_start.py"
    fusion = runpy.run_path(str(bench))
    capsys.readouterr()
    assert fusion["main"](["--demo", str(out), "--variants", "graph+trunk@1e-3,graph+trunk layer4@1e-4",
                           "--epochs", "1"]) == 0
    printed = capsys.readouterr().out
    cfg = load_config(out / "fusion_start" / "graph+trunk@1e-3" / "orgposenet" / "config.yaml")
    assert cfg.model.graph_weights == str(out / "orgonly")
    assert cfg.model.image_weights == str(out / "posenet")
    assert cfg.optim.backbone_lr == 1e-3  # the variant's, where the demo's trained trunk has 1e-4
    assert not cfg.model.freeze_trunk
    layer4 = load_config(out / "fusion_start" / "graph+trunk_layer4@1e-4" / "orgposenet"
                         / "config.yaml")
    assert layer4.model.freeze_trunk == "layer3"
    assert layer4.model.image_weights == str(out / "posenet")
    assert cfg.dataset.kwargs["detections_root"] == \
        load_config(out / "orgonly" / "config.yaml").dataset.kwargs["detections_root"]
    rows = [line for line in printed.splitlines() if line.startswith("| graph+trunk@1e-3 |")]
    assert len(rows) == 1 and "| the demo's run |" in printed
    assert "| (no training) the mean of PoseNet's and ORGOnly's predictions |" in printed
    with pytest.raises(SystemExit):
        fusion["main"](["--demo", str(out / "nowhere")])
    assert "is missing" in capsys.readouterr().err


def test_orgposenet_waits_for_the_models_it_starts_from():
    schedule = _schedule(["posenet", "orgposenet", "orgonly"], warm_start=True)
    assert list(schedule) == ["orgonly", "posenet", "orgposenet"]
    assert schedule["orgposenet"] == ("orgonly", "posenet")
    assert schedule["posenet"] == schedule["orgonly"] == ()
    assert _schedule(["posenet", "orgposenet"], warm_start=False)["orgposenet"] == ()


def test_a_detector_to_train_starts_first_and_the_graph_models_wait_for_it():
    schedule = _schedule(["posenet", "orgposenet", "orgonly"], warm_start=True, detector=True)
    assert list(schedule) == [DETECTOR, "orgonly", "posenet", "orgposenet"]
    assert schedule[DETECTOR] == schedule["posenet"] == ()  # PoseNet reads no graph
    assert schedule["orgonly"] == (DETECTOR,)
    assert schedule["orgposenet"] == (DETECTOR, "orgonly", "posenet")
    assert _schedule(["orgposenet"], warm_start=False, detector=True)["orgposenet"] == (DETECTOR,)


def test_a_model_left_alone_is_told_to_take_every_core(tmp_path):
    from org_pyg.experiments.demo import _train_all

    # orgonly and posenet start together; orgposenet waits for both, so once
    # orgonly is done posenet trains alone with a free core that nothing can take
    schedule = _schedule(["posenet", "orgposenet", "orgonly"], warm_start=True)
    got = _train_all(schedule, dict.fromkeys(schedule, 1), {"slow": "posenet"}, 1, 2,
                     tmp_path, solo_threads=None, work=scheduled)
    assert got["posenet"]["told_alone"] and not got["posenet"]["alone"]
    assert not got["orgonly"]["told_alone"]  # it never trained alone
    assert not got["orgonly"]["warm"] and not got["posenet"]["warm"]
    # started alone: all cores at once; and from both donors
    assert got["orgposenet"]["alone"] and got["orgposenet"]["warm"]


def test_the_detector_trains_beside_posenet_and_takes_every_core_once_alone(tmp_path):
    from org_pyg.experiments.demo import _train_all

    schedule = _schedule(["posenet", "orgposenet", "orgonly"], warm_start=True, detector=True)
    settings = {"root": "scene", "overrides": ["epochs=1"], "progress": False}
    got = _train_all(schedule, {"posenet": 2, "orgposenet": 3, "orgonly": 4},
                     {"slow": DETECTOR}, 1, 2, tmp_path, work=scheduled, detector=settings)
    assert list(got) == ["posenet", DETECTOR, "orgonly", "orgposenet"]  # in finishing order
    assert got[DETECTOR]["what"] == settings and got["orgonly"]["what"] == 4
    # posenet returned while the detector trained: the detector was told it is alone
    assert got[DETECTOR]["told_alone"] and not got[DETECTOR]["alone"]
    assert not got["orgonly"]["warm"] and got["orgposenet"]["warm"]
    # one process: the same tasks one after the other, the detector first
    got = _train_all(schedule, {"posenet": 2, "orgposenet": 3, "orgonly": 4},
                     {"slow": None}, None, 1, tmp_path, work=scheduled, detector=settings)
    assert list(got) == [DETECTOR, "orgonly", "posenet", "orgposenet"]
    assert got[DETECTOR]["what"] == settings and not got[DETECTOR]["told_alone"]


def test_the_worker_processes_keep_freed_memory(tmp_path, monkeypatch):
    from org_pyg.experiments.demo import _train_all
    from org_pyg.train.malloc import _glibc

    if _glibc() is None:
        pytest.skip("the allocator setting is glibc's; this C library is not glibc")
    schedule = _schedule(["posenet", "orgonly"], warm_start=False)
    common = {"slow": None, "probe": True}
    got = _train_all(schedule, dict.fromkeys(schedule, 1), common, 1, 2, tmp_path,
                     work=scheduled)
    monkeypatch.setenv("ORG_PYG_MALLOC", "system")
    system = _train_all(schedule, dict.fromkeys(schedule, 1), common, 1, 2, tmp_path,
                        work=scheduled)
    for name in schedule:
        assert system[name]["faults"] > 60_000  # each 64 MiB block faulted in again
        assert got[name]["faults"] < system[name]["faults"] / 4


def test_the_all_cores_hook_switches_threads_once_at_the_next_step(tmp_path):
    from types import SimpleNamespace

    from org_pyg.experiments.demo import _AllCoresWhenAlone

    before = torch.get_num_threads()
    trainer = SimpleNamespace(global_step=3)
    flag = tmp_path / "posenet"
    hook = _AllCoresWhenAlone(trainer, str(flag), threads=before + 1)
    try:
        hook(0, 3)
        assert hook.switched_at is None and torch.get_num_threads() == before
        flag.touch()
        trainer.global_step = 4
        hook(0, 4)
        assert hook.switched_at == 4 and torch.get_num_threads() == before + 1
        torch.set_num_threads(before)
        trainer.global_step = 5
        hook(0, 5)  # switched once: a later count set by the caller stays
        assert hook.switched_at == 4 and torch.get_num_threads() == before
    finally:
        torch.set_num_threads(before)


def test_demo_rejects_unknown_models(tmp_path, capsys):
    assert main(["demo", "--models", "posenet,resnet", "--out", str(tmp_path)]) == 2
    assert "unknown ['resnet']" in capsys.readouterr().err


def test_progress_line_names_epoch_loss_elapsed_and_eta(capsys):
    from types import SimpleNamespace

    from org_pyg.experiments.demo import _ProgressLine

    trainer = SimpleNamespace(cfg=SimpleNamespace(epochs=4), steps_per_epoch=10,
                              global_step=0, last_step={})
    line = _ProgressLine("posenet", trainer, every=0.0)
    trainer.global_step, trainer.last_step = 15, {"loss": 0.25}
    line(1, 5)
    out = capsys.readouterr().out
    assert out.startswith("[demo] posenet: epoch 2/4, loss 0.250, ")
    assert "s elapsed, ETA " in out
    quiet = _ProgressLine("posenet", trainer, every=3600.0)
    quiet(1, 6)
    assert capsys.readouterr().out == ""  # at most one line per `every` seconds


def test_freeze_trunk_option_keeps_posenets_trunk_in_orgposenet(tmp_path):
    import argparse

    from org_pyg.experiments.demo import WARM_START, add_arguments, demo_config, reductions

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--freeze-trunk"])
    warm = {key: str(tmp_path / donor) for key, donor in WARM_START.items()}
    common = dict(preset="small", data_root="", out=tmp_path, epochs=2, image_size=64,
                  batch_size=16, backbone="resnet18", backbone_weights=None, seed=0,
                  progress=False, warm=warm)
    assert demo_config("orgposenet", freeze_trunk=args.freeze_trunk, **common).model.freeze_trunk
    assert not demo_config("orgposenet", **common).model.freeze_trunk  # the default trains it
    assert not demo_config("posenet", freeze_trunk=True, **common).model.freeze_trunk
    frames = {"train": 1, "in_distribution": 1, "shifted": 1}
    assert any("frozen (--freeze-trunk)" in line for line in reductions(args, {}, frames))
    assert not any("frozen" in line for line in reductions(p.parse_args([]), {}, frames))


def test_the_detector_table_of_a_detector_cached_before_its_errors_were_counted():
    from org_pyg.experiments.demo import detector_lines

    split = {"ap": 0.5, "ap50": 0.8, "detections_per_frame": 6.0, "objects_per_frame": 7.5}
    det = {"input_size": [160, 120], "backbone": "resnet18", "epochs": 12, "steps": 720,
           "train_seconds": 200.0, "splits": {"in_distribution": dict(split),
                                              "shifted": dict(split, found_per_frame=3.5,
                                                              missed_per_frame=4.0,
                                                              false_per_frame=2.5)}}
    lines = detector_lines(det)
    assert lines[-2] == "| in_distribution | 0.500 | 0.800 | 6.0 | 7.5 | – |"
    assert lines[-1] == "| shifted | 0.500 | 0.800 | 6.0 | 7.5 | 3.5 / 4.0 / 2.5 |"
