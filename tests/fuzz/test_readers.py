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
EXAMPLES = 60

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
