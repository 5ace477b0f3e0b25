# Two set-up commands: `make demo` and `make test` (see README.md).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP_RUN := $(VENV)/.installed-run
STAMP_DEV := $(VENV)/.installed-dev

.PHONY: demo test lint typecheck pytest bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP_RUN): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP_DEV): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(STAMP_RUN)

# Until the station lands, the main job is the paper's experiment bench.
demo: $(STAMP_RUN)
	$(BIN)/teleop-bench --out bench-out
	@echo "report: $(CURDIR)/bench-out/report.md"

bench: $(STAMP_RUN)
	$(BIN)/teleop-bench --out bench-out

lint: $(STAMP_DEV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP_DEV)
	$(BIN)/mypy

# pytest exits 5 when it collected no tests: that is a failure here, as any non-zero code is.
pytest: $(STAMP_DEV)
	$(BIN)/python -m pytest

test: lint typecheck pytest

clean:
	rm -rf $(VENV) bench-out .pytest_cache .mypy_cache .ruff_cache
