"""The graph-model leaderboard runs end to end at its smallest size and writes its
own section of the benchmarks page."""
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rows(text, table=0):
    """Rows of the section's first (leaderboard) or second (ORGOnly study) table:
    name → cells."""
    section = text.split("<!-- graph_leaderboard:begin -->", 1)[1].split(
        "<!-- graph_leaderboard:end -->", 1)[0]
    parts = section.split("### What matters for ORGOnly")
    if table >= len(parts):
        return {}
    rows = {}
    for line in parts[table].splitlines():
        if line.startswith("| ") and not line.startswith(("| model", "| ORGOnly variant")):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def test_graph_leaderboard_smoke(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import graph_leaderboard

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\n<!-- layer_speed:begin -->\nother table\n"
                   "<!-- layer_speed:end -->\n\nkept text\n")
    args = ["--quick", "--root", str(tmp_path / "tiny"), "--graphs",
            str(tmp_path / "graphs"), "--write", str(doc)]
    try:
        assert graph_leaderboard.main(args) == 0
        text = doc.read_text()
        assert "kept text" in text and "other table" in text
        assert "Command: `python benchmarks/graph_leaderboard.py --quick" in text
        assert "Date: " in text and "Machine: " in text
        rows = _rows(text)
        expected = ["constant (train mean)", "nearest set", "ORGOnly", "ORGOnly, one-hot class",
                    "EdgeCNN", "GIN", "GAT", "DeepSets", "sorted-box MLP"]
        assert list(rows) == expected
        for name, (params, seconds, t_err, r_err, fit_t) in rows.items():
            assert math.isfinite(float(t_err)) and float(t_err) >= 0, name
            assert math.isfinite(float(r_err)) and 0 <= float(r_err) <= 180, name
            if name not in ("constant (train mean)", "nearest set"):
                assert int(params.replace(",", "")) > 0 and float(seconds) >= 0, name
        study = _rows(text, 1)
        assert list(study) == [v.name for v in graph_leaderboard.study_variants()]
        assert study["paper"][0].startswith("scalar class id")
        for name, (changed, seconds, t_err, r_err, fit_t) in study.items():
            assert math.isfinite(float(t_err)) and 0 <= float(r_err) <= 180, name
            assert math.isfinite(float(fit_t)) and float(seconds) >= 0, name
        # the study's first row is the leaderboard's ORGOnly: same model, loop and seed
        assert study["paper"][2:] == rows["ORGOnly"][2:]
        # a second run replaces its section instead of appending another
        graph_leaderboard.main(args + ["--models", "DeepSets", "--study"])
        text = doc.read_text()
        assert text.count("<!-- graph_leaderboard:begin -->") == 1
        assert list(_rows(text)) == ["constant (train mean)", "nearest set", "DeepSets"]
        assert _rows(text, 1) == {}
        assert "other table" in text and "kept text" in text
    finally:
        for name in ("graph_leaderboard", "common", "detection_graphs"):
            sys.modules.pop(name, None)
