"""The torch.compile benchmark runs at its smallest size (dynamo with the eager
backend) and writes its section of the benchmarks page (no timing is checked)."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def benchmarks(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    yield
    for name in ("compile_speed", "common"):
        sys.modules.pop(name, None)


@pytest.mark.slow
def test_compile_speed_smoke(tmp_path, capsys, benchmarks):
    import torch

    import compile_speed

    threads = torch.get_num_threads()
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    try:
        assert compile_speed.main(["--quick", "--write", str(doc)]) == 0
    finally:
        torch.set_num_threads(threads)
        torch._dynamo.reset()
    out = capsys.readouterr().out
    assert "| float32 | train step | compiled |" in out
    text = doc.read_text()
    begin, end = compile_speed.common.markers(compile_speed.NAME)
    assert "kept text" in text and text.count(begin) == 1 and end in text
    section = text.split(begin, 1)[1].split(end, 1)[0]
    assert "## torch.compile of ObjectRelationGraph" in section
    assert "Command: `python benchmarks/compile_speed.py --quick" in section
    bound = [line for line in section.splitlines() if "what bounds the training step" in line]
    assert len(bound) == 1 and "% of the float32 eager step" in bound[0]
    share = float(bound[0].split(" are ")[1].split(" %")[0])
    assert 0 < share < 100
    assert "Machine:" in section and "Targets:" in section
    rows = [line for line in section.splitlines() if line.startswith("| float32 |")]
    assert len(rows) == 8  # 2 modes x (eager, tensor-op max, compiled, stock PyG)
    compiled = [c.strip() for c in next(r for r in rows if "| compiled |" in r).strip("|").split("|")]
    assert cells_ok(compiled)
    assert compiled[-1] == "0" and int(compiled[-2]) >= 1  # no graph break, >= 1 graph


def cells_ok(cells):
    return len(cells) == 9 and cells[4].endswith("×") and float(cells[3]) > 0
