"""The examples and the benchmark run end to end at their smallest size."""
import runpy
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_quickstart_example(capsys):
    runpy.run_path(str(ROOT / "examples" / "quickstart.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "x_g: (7, 1024); rows of the empty images are zero: True" in out
    assert "fast path equals message passing: True" in out


def test_composition_example(capsys):
    runpy.run_path(str(ROOT / "examples" / "compose_gat.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "pose: (4, 6)" in out and "received gradients: True" in out


def test_layer_speed_benchmark_smoke(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import layer_speed

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    assert layer_speed.main(["--sizes", "4", "--graphs", "3", "--reps", "1",
                             "--write", str(doc)]) == 0
    text = doc.read_text()
    assert "kept text" in text and "| 4 |" in text and "org_pyg" in text
    # a second run replaces its section instead of appending another
    layer_speed.main(["--sizes", "4", "--graphs", "3", "--reps", "1", "--no-amp",
                      "--write", str(doc)])
    assert doc.read_text().count(layer_speed.MARK_BEGIN) == 1
    sys.modules.pop("layer_speed", None)


def test_readme_example_runs():
    text = (ROOT / "README.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert tuple(namespace["h"].shape) == (6, 64)
    assert tuple(namespace["x_g"].shape) == (2, 1024)
    assert bool((namespace["x_g"][1] == 0).all())


def test_own_scene_benchmark_smoke(tmp_path, capsys, monkeypatch):
    """--quick: the tiny scene with a stand-in model (the renderer's poses through a
    known similarity), which the alignment must undo exactly."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import own_scene

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    assert own_scene.main(["--quick", "--models", "orgonly", "--out", str(tmp_path / "run"),
                           "--write", str(doc)]) == 0
    text = doc.read_text()
    assert "kept text" in text and text.count("<!-- own_scene:begin -->") == 1
    rows = {ln.split(" | ")[0].strip("| "): ln.split(" | ") for ln in text.splitlines()
            if ln.startswith("| ") and not ln.startswith("| row")}
    assert set(rows) == {"constant pose (train mean)", "orgonly", "SfM poses of the test frames"}
    assert rows["SfM poses of the test frames"][3:5] == ["0.000", "0.0"]  # aligned t, r
    # the alignment's scale is the stand-in's: model-unit errors times it are metres
    s = 1 / own_scene.STAND_IN[0]
    const = rows["constant pose (train mean)"]
    assert float(const[3]) == pytest.approx(s * float(const[1]), rel=2e-3, abs=2e-3)
    assert "scale 2.703 m per model unit" in text
    sys.modules.pop("own_scene", None)


def test_small_conv_benchmark_smoke(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import small_conv

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    assert small_conv.main(["--rounds", "1", "--reps", "1", "--threads", "1",
                            "--engine", "posenet", "--preset", "tiny",  # the session's cache
                            "--write", str(doc)]) == 0
    text = doc.read_text()
    assert "kept text" in text and text.count("<!-- small_conv:begin -->") == 1
    assert "| 1 | layer4 3x3 512->512 | 6 |" in text and "ResNet-18 trunk step" in text
    assert "| 1 | posenet |" in text
    sys.modules.pop("small_conv", None)
