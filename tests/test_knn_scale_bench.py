"""The kNN scale benchmark runs at its smallest sizes and writes its section of the
benchmarks page (no timing is checked)."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def knn_scale(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import knn_scale

    yield knn_scale
    for name in ("knn_scale", "common"):
        sys.modules.pop(name, None)


def test_knn_scale_quick(tmp_path, capsys, knn_scale):
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    assert knn_scale.main(["--quick", "--threads", "1", "--sizes", "200", "400",
                           "--write", str(doc)]) == 0
    out = capsys.readouterr().out
    assert "(a) ORG regime" in out and "(b) growth" in out and "(c) crossover" in out
    text = doc.read_text()
    begin, end = knn_scale.common.markers(knn_scale.NAME)
    assert "kept text" in text and text.count(begin) == 1 and end in text
    section = text.split(begin, 1)[1].split(end, 1)[0]
    assert "## kNN: exact ranking and scale" in section and "Machine:" in section
    assert "Command: `python benchmarks/knn_scale.py --quick --threads 1" in section
    for features in knn_scale.ORG_FEATURES:  # one A/B row per width, with its ratio
        assert any(line.startswith(f"| {features} | ") and line.count("|") == 7
                   for line in section.splitlines())
    assert "| 200 | " in section and "| 400 | " in section  # growth rows
    assert "| 3 | 64 | " in section and "| 3 | 256 | " in section  # crossover rows
    assert "From 200 to 400 points" in section
    assert "1 torch threads" in section


def test_previous_ranking_is_the_inexact_one(knn_scale):
    """The A/B baseline is the previous ranking: same sets near the origin, wrong
    ones far from it, where the current ranking is exact."""
    import torch

    from org_pyg.nn import knn_table

    x, batch = knn_scale.org_batch(16)
    old = knn_scale.previous_knn_table(x, 5, batch)
    new = knn_table(x, None, 5, batch, loop=True)
    assert torch.equal(old.mask, new.mask)
    assert [set(r.tolist()) for r in old.index] == [set(r.tolist()) for r in new.index]
    far = x + 1e5
    old, new = knn_scale.previous_knn_table(far, 5, batch), knn_table(far, None, 5, batch)
    assert [set(r.tolist()) for r in old.index] != [set(r.tolist()) for r in new.index]
