# Two commands do all the set-up: `make demo` and `make test`.
# Each creates .venv from the lock file when it is missing (idempotent).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench perf lock clean

$(STAMP): requirements.lock pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/vtrack demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/vtrack bench

perf: $(STAMP)
	$(BIN)/vtrack bench --perf

# Regenerate the lock file from pyproject.toml (developers only; commit the result).
lock:
	rm -rf .lockenv && $(PYTHON) -m venv .lockenv
	.lockenv/bin/python -m pip install --quiet --disable-pip-version-check ".[dev]" setuptools wheel
	.lockenv/bin/python -m pip freeze --exclude vtrack > requirements.lock
	rm -rf .lockenv

clean:
	rm -rf $(VENV) build *.egg-info
