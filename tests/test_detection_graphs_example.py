"""examples/detection_graphs.py says why the nearest-set lookup beats its learned
models, with the numbers of the run, and says so only when it does."""
import runpy
import sys
from pathlib import Path

import pytest

from org_pyg.data.datasets.synthetic import build_synthetic

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def example():
    argv = sys.argv
    sys.argv = ["detection_graphs.py"]
    try:
        return runpy.run_path(str(ROOT / "examples" / "detection_graphs.py"))
    finally:
        sys.argv = argv


def test_the_example_explains_its_table(example, tmp_path, capsys):
    scene = build_synthetic("tiny", 0, root=tmp_path / "scene")
    rows = example["main"](["--preset", "tiny", "--epochs", "1", "--root", str(scene),
                            "--graphs", str(tmp_path / "graphs")])
    out = " ".join(capsys.readouterr().out.split())  # the explanation is wrapped
    nearest, learned = rows[1], rows[2:]
    assert min(r[3] for r in learned) >= nearest[3]  # 1 epoch: the lookup wins
    assert f"The nearest-set lookup beats the learned models ({nearest[3]:.3f} m" in out
    assert "the test walks follow the training routes" in out
    assert "the test split has more people and cars (--drop-dynamic removes them)" in out
    # overfitting is claimed only when every model fits its training frames better
    import re

    fits = [float(v) for v in re.findall(r"train split median ([0-9.]+) m", out)]
    overfit = all(fit < r[3] for fit, r in zip(fits, learned))
    assert len(fits) == 2
    assert ("they overfit the training walks" in out) == overfit
    assert ("do not fit their training frames yet either" in out) == (not overfit)
    # the lookup answers training poses, so it cannot beat its floor
    from org_pyg.data.datasets.synthetic import SyntheticScene
    from org_pyg.data.graph_dataset import DetectionPoseDataset

    data = {s: DetectionPoseDataset(tmp_path / "graphs" / s, SyntheticScene(scene, "tiny", 0, s))
            for s in ("train", "test")}
    floor = example["lookup_floor"](data["train"], data["test"])
    assert f"is {floor[0]:.3f} m, {floor[1]:.2f} deg" in out
    assert floor[0] <= nearest[3] and floor[1] <= nearest[4] + 1e-6


def test_the_explanation_follows_the_numbers(example):
    rows = [("mean pose", 0, 0.0, 2.0, 90.0), ("nearest set", 0, 0.0, 0.5, 7.0),
            ("ORGOnly", 1, 1.0, 0.9, 20.0), ("EdgeCNN (kNN)", 1, 1.0, 0.4, 15.0)]
    lines = example["explain"](rows, {"ORGOnly": 0.3, "EdgeCNN (kNN)": 0.2}, (0.1, 2.0), False)
    assert lines == ["EdgeCNN (kNN) beats the nearest-set lookup on translation "
                     "(0.400 m against 0.500 m)."]
    rows[3] = ("EdgeCNN (kNN)", 1, 1.0, 0.8, 15.0)
    lines = example["explain"](rows, {"ORGOnly": 0.3, "EdgeCNN (kNN)": 0.2}, (0.1, 2.0), True)
    assert lines[0].startswith("The nearest-set lookup beats the learned models (0.500 m "
                               "against 0.800 m for EdgeCNN (kNN), the best of them)")
    assert "as --drop-dynamic removed the people and cars" in lines[2]
    assert "(ORGOnly 0.300 m train / 0.900 m test, EdgeCNN (kNN) 0.200 m train / 0.800 m " \
           "test): they overfit the training walks" in lines[3]
