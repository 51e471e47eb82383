# Every target bootstraps .venv from pyproject.toml; nothing relies on hand-installed packages.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench lint typecheck clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m sitl.demo

test: $(STAMP)
	$(BIN)/ruff check companion sitl tests bench
	$(BIN)/python -m pytest -n auto -q -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

bench: $(STAMP)
	$(BIN)/python -m bench.run

lint: $(STAMP)
	$(BIN)/ruff check companion sitl tests bench

typecheck: $(STAMP)
	$(BIN)/mypy companion sitl

clean:
	rm -rf $(VENV) build *.egg-info
