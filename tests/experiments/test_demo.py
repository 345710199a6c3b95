"""`org-pyg demo` end to end on the tiny synthetic scene, and its target lines."""
import json

import pytest

from org_pyg.cli import main
from org_pyg.experiments.demo import (CONSTANT, CONSTANT_LABEL, SPLITS, format_targets,
                                     target_lines, target_summary)


@pytest.mark.slow
def test_demo_tiny_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--preset", "tiny", "--epochs", "1", "--out", str(out),
               "--data-root", str(tmp_path / "scene"), "--jobs", "2", "--threads", "1"])
    assert rc == 0
    printed = capsys.readouterr().out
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
    # ORGPoseNet's graph branch starts from ORGOnly's, which is trained first
    assert data["rows"][1]["graph_weights"].endswith("orgonly")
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
    assert (out / "object_graph.png").read_bytes()[:4] == b"\x89PNG"


def _row(model, ind_t, ind_r, sh_t, sh_r):
    return {"model": model, "splits": {
        "in_distribution": {"overall": {"median_translation": ind_t, "median_rotation": ind_r}},
        "shifted": {"overall": {"median_translation": sh_t, "median_rotation": sh_r}}}}


def test_target_lines_report_ratios_and_verdicts():
    rows = [_row("posenet", 0.4, 10.0, 1.0, 40.0), _row("orgposenet", 0.44, 9.0, 0.6, 20.0),
            _row(CONSTANT, 1.0, 100.0, 1.5, 90.0)]
    lines = target_lines(rows)
    assert len(lines) == 6
    assert lines[0].startswith("met") and "0.40 (target <= 0.5)" in lines[0]
    assert lines[1].startswith("met") and "0.10" in lines[1]
    assert lines[2].startswith("met") and "0.60 (target <= 0.7)" in lines[2]
    assert lines[5].startswith("met") and "1.10 (target <= 1.15)" in lines[5]
    worse = [_row("posenet", 0.6, 10.0, 1.0, 40.0), _row("orgposenet", 0.9, 9.0, 0.8, 95.0),
             _row(CONSTANT, 1.0, 100.0, 1.5, 90.0)]
    verdicts = [line.split()[0] for line in target_lines(worse)]
    assert verdicts == ["NOT", "met", "NOT", "met", "NOT", "NOT"]
    assert len(target_lines([_row("posenet", 1, 1, 1, 1), _row(CONSTANT, 1, 1, 1, 1)])) == 2


def test_targets_say_what_they_measure_and_what_a_miss_means():
    rows = [_row("posenet", 0.4, 10.0, 1.0, 40.0), _row("orgposenet", 0.5, 9.0, 0.8, 20.0),
            _row(CONSTANT, 1.0, 100.0, 1.5, 90.0)]
    # shifted t ratio 0.8 (> 0.7) and in-distribution ratio 1.25 (> 1.15) miss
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
