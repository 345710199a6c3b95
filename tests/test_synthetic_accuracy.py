"""The synthetic-accuracy benchmark at its smallest size: every model trains and is
evaluated on both splits, the table matches the runs' results, the ablation grid runs
through `org-pyg ablate`, and a rerun reuses the finished runs (no timing checked)."""
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def accuracy(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import synthetic_accuracy

    yield synthetic_accuracy
    for name in ("synthetic_accuracy", "common"):
        sys.modules.pop(name, None)


@pytest.mark.slow
def test_synthetic_accuracy_smoke(tmp_path, capsys, accuracy):
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    out = tmp_path / "acc"
    argv = ["--quick", "--jobs", "1", "--models", "posenet,orgonly-8ep", "--cells", "keep0.6",
            "--out", str(out), "--write", str(doc)]
    assert accuracy.main(argv) == 0
    text = doc.read_text()
    begin, end = "<!-- synthetic_accuracy:begin -->", "<!-- synthetic_accuracy:end -->"
    assert "kept text" in text and text.count(begin) == 1 and end in text
    section = text.split(begin, 1)[1].split(end, 1)[0]
    assert "## Accuracy on the synthetic benchmark" in section
    assert "Command: `python benchmarks/synthetic_accuracy.py --quick" in section
    rows = {}  # first table only: the per-seed table repeats the model names
    for line in section.split("Per seed")[0].splitlines():
        if line.startswith("| "):
            rows[line.split("|")[1].strip()] = [c.strip() for c in line.split("|")[2:-1]]
    for model in ("posenet", "orgonly-8ep"):
        result = json.loads((out / "runs" / f"{model}-seed0" / "result.json").read_text())
        assert result["test_frames"] == 12 and result["train_frames"] == 24
        assert rows[model][1] == f"{result['test']['median_translation']:.3f}"
        assert rows[model][5].startswith(f"{result['train']['median_translation']:.3f} / ")
        assert (out / "runs" / f"{model}-seed0" / "eval-train" / "metrics.json").is_file()
    assert "constant (train mean)" in rows
    assert "`keep0.6`" in section and "keep ratio = 0.6" in section
    assert "## Cells" not in section and str(ROOT) not in section
    abl = json.loads((out / "ablation" / "cells" / "base" / "result.json").read_text())
    assert abl["metrics"]["overall"]["median_translation"] > 0

    # a rerun reuses every finished run and cell
    watched = [out / "runs" / "posenet-seed0" / "result.json",
               out / "ablation" / "cells" / "base" / "result.json"]
    before = [p.stat().st_mtime_ns for p in watched]
    assert accuracy.main(argv) == 0
    assert [p.stat().st_mtime_ns for p in watched] == before
    assert doc.read_text().count(begin) == 1
