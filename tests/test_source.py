"""The source digest that results record: it follows the package's source files
and nothing else."""
from org_pyg._source import source_digest


def test_source_digest_follows_the_source_only(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg" / "sub" / "b.yaml").write_text("k: 1\n")
    first = source_digest(tmp_path / "pkg")
    assert len(first) == 12 and first == source_digest(tmp_path / "pkg")
    (tmp_path / "pkg" / "__pycache__").mkdir()
    (tmp_path / "pkg" / "__pycache__" / "a.py").write_text("cached")
    (tmp_path / "pkg" / "notes.txt").write_text("not source")
    assert source_digest(tmp_path / "pkg") == first
    (tmp_path / "pkg" / "sub" / "b.yaml").write_text("k: 2\n")
    assert source_digest(tmp_path / "pkg") != first
    assert len(source_digest()) == 12  # the installed org_pyg
