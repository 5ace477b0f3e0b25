# Two set-up commands: `make demo` and `make test` (see README.md).
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP_RUN := $(VENV)/.installed-run
STAMP_DEV := $(VENV)/.installed-dev

.PHONY: demo test lint typecheck pytest bench system-deps clean lock

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# the demo and the bench run the station and the car on this machine: all three extras
$(STAMP_RUN): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[station,vehicle,bench]'
	touch $@

$(STAMP_DEV): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@ $(STAMP_RUN)

# The main job: station and simulated vehicle over zenoh on loopback; prints the dashboard URL.
demo: $(STAMP_RUN)
	$(BIN)/teleop-demo

bench: $(STAMP_RUN)
	$(BIN)/teleop-bench --out bench-out

lint: $(STAMP_DEV)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP_DEV)
	$(BIN)/mypy

# What the tests need from Debian: Chromium for the browser tests, docker-compose to validate the
# compose files (no engine needed). Installed only when missing; needs root, as on CI.
system-deps:
	@missing=""; \
	command -v chromium >/dev/null || missing="$$missing chromium"; \
	command -v docker-compose >/dev/null || missing="$$missing docker-compose"; \
	if [ -n "$$missing" ]; then \
		echo "installing from Debian:$$missing"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	fi

# pytest exits 5 when it collected no tests: that is a failure here, as any non-zero code is.
pytest: $(STAMP_DEV) system-deps
	$(BIN)/python -m pytest

test: lint typecheck pytest

# The images' pins: every package the station, vehicle and bench extras need, on any platform
# (the car may be arm64); rerun after changing a dependency (a test checks they agree).
lock: $(STAMP_DEV)
	$(BIN)/python -m uv pip compile pyproject.toml --universal --python-version 3.11 \
		--extra station --extra vehicle --extra bench --no-header --no-annotate \
		-o docker/constraints.txt

clean:
	rm -rf $(VENV) bench-out .pytest_cache .mypy_cache .ruff_cache
