# Every target bootstraps .venv from pyproject.toml ('.[dev]': the companion, the SITL's extras, Ray and the
# test tools); nothing relies on hand-installed packages.
#
#   make test        everything, as CI runs it (.ci/run): ruff, mypy (the files and strictness configured in
#                    pyproject.toml), the suite in parallel, then the `realtime` tests alone (wall-clock runs
#                    over UDP: no CPU starvation from the parallel phase)
#   make test-quick  for development: ruff and the tests marked neither `slow` (long closed-loop flights)
#                    nor `realtime`, in parallel
#
# Each test has a time limit (pytest-timeout, `timeout` in pyproject.toml) so a hung test fails instead of
# stalling the run.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LINT_PATHS := companion sitl tests bench tools

.PHONY: venv demo test test-quick bench lint typecheck clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m sitl.demo

test: $(STAMP)
	$(BIN)/ruff check $(LINT_PATHS)
	$(BIN)/mypy
	$(BIN)/python -m pytest -n auto -q -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

test-quick: $(STAMP)
	$(BIN)/ruff check $(LINT_PATHS)
	$(BIN)/python -m pytest -n auto -q -m "not slow and not realtime"

bench: $(STAMP)
	$(BIN)/python -m bench.run

lint: $(STAMP)
	$(BIN)/ruff check $(LINT_PATHS)

typecheck: $(STAMP)
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build *.egg-info
