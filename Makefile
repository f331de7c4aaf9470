# skillmatch: the two commands are `make demo` and `make test` (see README.md).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint clean

$(STAMP): pyproject.toml $(wildcard clients/python/pyproject.toml)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	test ! -f clients/python/pyproject.toml || $(BIN)/pip install -q -e clients/python
	touch $(STAMP)

# Bytecode for our own modules, every time: where the environment sets PYTHONDONTWRITEBYTECODE
# (these machines do), each process would compile them from source again. The suite starts
# about 100 (servers, workers, CLI calls): this cut its CPU by ~2 min (docs/benchmarks.md).
install: $(STAMP)
	$(BIN)/python -m compileall -q -j 0 service trainer clients tests bench

demo: install
	bash scripts/demo.sh

lint: install
	$(BIN)/ruff format --check .
	$(BIN)/ruff check .
	$(BIN)/mypy service trainer $(wildcard clients/python/skillmatch_client)

# Two pytest-xdist workers, each taking whole test files (module-scoped servers start once):
# much of the suite waits on servers and subprocesses, so two workers about halve its time on
# two cores. PYTEST_WORKERS=0 runs it in one process. --no-loadscope-reorder keeps the
# collection order (tests/conftest.py puts the longest files first); xdist's default order,
# by number of tests, left the few long ones (kill -9 workers, Ray, crash) for the end.
PYTEST_WORKERS ?= 2

test: install lint
	bash scripts/ensure_chromium.sh
	SKILLMATCH_TEST_PG_URL=$${SKILLMATCH_TEST_PG_URL:-$$(bash scripts/ensure_postgres.sh)} \
	  $(BIN)/pytest -q -p no:cacheprovider --timeout=600 -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder \
	  $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) .skillmatch .pytest_cache .mypy_cache .ruff_cache
