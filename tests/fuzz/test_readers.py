"""Property: every reader of user files, given a mutated file, ends in a correct
load or in one of the package's errors naming the file (and the field) — never
another exception, never a hang (see :func:`tests.fuzz.readers.run_case`).

A fixed seed and a bounded number of cases per reader keep the run reproducible
and short; ``benchmarks/fuzz_readers.py`` runs many more."""
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .readers import MARKER, READERS, good_file, run_case, strategy

#: Cases per reader in the test suite.
EXAMPLES = 100

FUZZ = settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])


@pytest.mark.parametrize("reader", READERS, ids=lambda r: r.name)
def test_the_valid_file_loads(reader, tmp_path):
    assert run_case(reader, tmp_path, good_file(reader)) == "load"


@pytest.mark.parametrize("reader", READERS, ids=lambda r: r.name)
@FUZZ
@given(data=st.data())
def test_a_mutated_file_loads_or_raises_an_error_naming_it(reader, tmp_path, data):
    content, field = data.draw(strategy(reader, tmp_path), label="case")
    assert run_case(reader, tmp_path, content, field) in ("load", "error")
    assert not (tmp_path / MARKER).exists()


def test_the_benchmark_script_runs_and_counts_every_case(capsys):
    import runpy
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_readers.py"
    names = ["pose .txt (read_pose_file)", "detections .npz (load_npz)"]
    argv = sys.argv
    sys.argv = [str(script), "--examples", "5", "--readers", *names]
    try:
        with pytest.raises(SystemExit) as e:
            runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "| reader | cases | correct loads | project errors | other exceptions |" in out
    rows = [line for line in out.splitlines() if line.startswith(("| pose", "| detections"))]
    assert len(rows) == 2
    for row in rows:
        cases, load, error, other = (int(c) for c in row.split("|")[2:6])
        assert 0 < cases <= 5 and cases == load + error and other == 0
