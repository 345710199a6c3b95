"""The inference-speed and training-throughput benchmarks run at their smallest size
and write their sections of the benchmarks page (no timing is checked)."""
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def benchmarks(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    yield
    for name in ("inference_speed", "train_throughput", "common"):
        sys.modules.pop(name, None)


def test_sections_replace_each_other_only(tmp_path, benchmarks):
    import common

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    common.write_section(doc, "first a", "a")
    common.write_section(doc, "only b", "b")
    common.write_section(doc, "second a", "a")
    text = doc.read_text()
    assert "kept text" in text and "only b" in text and "second a" in text
    assert "first a" not in text
    assert text.count(common.markers("a")[0]) == 1 and text.count(common.markers("b")[1]) == 1
    assert text.index("second a") < text.index("only b")  # replaced in place


@pytest.mark.slow
def test_inference_speed_smoke(tmp_path, capsys, benchmarks):
    import inference_speed

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    assert inference_speed.main(["--quick", "--device", "cpu", "--write", str(doc)]) == 0
    out = capsys.readouterr().out
    assert "library default" in out and "FCOS" in out
    text = doc.read_text()
    begin, end = inference_speed.common.markers(inference_speed.NAME)
    assert "kept text" in text and text.count(begin) == 1 and end in text
    section = text.split(begin, 1)[1].split(end, 1)[0]
    assert "## Inference speed" in section and "Command: `python benchmarks/inference_speed.py" \
        in section and "Machine:" in section
    for model in ("PoseNet", "ORGPoseNet", "graph (ORG) branch only", "inference_mode",
                  "channels-last"):
        assert model in section
    assert "| 1 |" in section and "| 2 |" in section and "% at batch 1" in section
    assert "CUDA not run" in section or "paper: 51.6 FPS" in section


@pytest.mark.slow
def test_train_throughput_smoke(tmp_path, capsys, benchmarks):
    import train_throughput

    doc = tmp_path / "benchmarks.md"
    assert train_throughput.main(["--quick", "--models", "posenet", "--write", str(doc)]) == 0
    text = doc.read_text()
    begin, end = train_throughput.common.markers(train_throughput.NAME)
    section = text.split(begin, 1)[1].split(end, 1)[0]
    assert "## Training throughput" in section and "Date:" in section
    assert "| posenet | 1 × " in section and "| posenet | 2 × " in section
    assert "images/s" in capsys.readouterr().out
