"""The allocator benchmark alternates its two settings in processes of their own and
writes its section of the benchmarks page (no timing is checked)."""
import sys
from pathlib import Path

import pytest

from org_pyg.train.malloc import _glibc

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(_glibc() is None, reason="the allocator setting is glibc's")
def test_malloc_speed_quick(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    monkeypatch.delenv("ORG_PYG_MALLOC", raising=False)
    import malloc_speed

    try:
        doc = tmp_path / "benchmarks.md"
        doc.write_text("# Benchmarks\n\nkept text\n")
        assert malloc_speed.main(["--quick", "--write", str(doc)]) == 0
        import common

        begin, end = common.markers(malloc_speed.NAME)
    finally:
        for name in ("malloc_speed", "common", "compile_speed", "layer_speed"):
            sys.modules.pop(name, None)
    row = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| org |")]
    assert len(row) == 1
    cells = [c.strip() for c in row[0].strip("|").split("|")]
    system_ms, keep_ms = (float(c.split()[0]) for c in cells[1:3])
    assert system_ms > 0 and keep_ms > 0 and cells[3].endswith("×")
    assert all(float(c) >= 0 for c in cells[4:8])
    text = doc.read_text()
    assert "kept text" in text and text.count(begin) == 1 and end in text
    assert "Command: `python benchmarks/malloc_speed.py --quick" in text
