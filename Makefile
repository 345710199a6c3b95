# Set-up and everyday commands. `make demo` and `make test` create .venv on first use.
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
PYTEST_ARGS ?=

.PHONY: install demo test test-fast bench clean

$(PY):
	python3 -m venv $(VENV)
	$(PIP) install --upgrade pip
	# torch first, pinned, so pip takes the local build instead of resolving a newer one
	$(PIP) install torch==2.14.1 torchvision==0.29.1
	$(PIP) install -e ".[dev]"

install: $(PY)

demo: $(PY)
	$(PY) -m org_pyg.cli demo

# a pytest-xdist worker per core, each computing on one torch thread (tests/conftest.py);
# PYTEST_WORKERS=0 runs the suite in one process
PYTEST_WORKERS ?= auto

test: $(PY)
	$(PY) -m pytest -n $(PYTEST_WORKERS) $(PYTEST_ARGS)

test-fast: $(PY)
	$(PY) -m pytest -n $(PYTEST_WORKERS) -m "not slow" $(PYTEST_ARGS)

# Every benchmark script present, in this order, each rewriting its own section of
# docs/benchmarks.md; one missing from the checkout is skipped with a note.
BENCHMARKS := layer_speed knn_scale inference_speed compile_speed malloc_speed train_throughput small_conv graph_leaderboard synthetic_accuracy

bench: $(PY)
	@for b in $(BENCHMARKS); do \
	  if [ -f benchmarks/$$b.py ]; then \
	    echo "== benchmarks/$$b.py"; \
	    $(PY) benchmarks/$$b.py --write docs/benchmarks.md || exit 1; \
	  else \
	    echo "== benchmarks/$$b.py: not in this checkout, skipped"; \
	  fi; \
	done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
