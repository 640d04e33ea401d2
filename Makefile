# Two commands do all the set-up: `make demo` and `make test`.
# Each creates .venv from the lock file when it is missing (idempotent).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench perf lock clean

# The firmware core as a shared library for the simulator (sim/firmware_c.py), built with the system's cc;
# without one the simulator runs the Python reference core and says so.
FW_DIR := firmware_protocol/c
FW_LIB := build/libcrawler_fw.so
FW_CFLAGS := -std=c99 -O2 -fPIC -shared -Wall -Wextra -Werror -Wdouble-promotion

$(STAMP): requirements.lock pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $(STAMP)

FW_SOURCES := $(addprefix $(FW_DIR)/,crawler_fw.c crawler_e2e.c crawler.c)
FW_BUILD = $(CC) $(FW_CFLAGS) -o $(FW_LIB) $(FW_SOURCES) -lm

$(FW_LIB): $(FW_SOURCES) $(wildcard $(FW_DIR)/*.h)
	@if command -v $(CC) >/dev/null 2>&1; then mkdir -p build && echo "$(FW_BUILD)" && $(FW_BUILD); \
	else echo "no C compiler ($(CC)): $(FW_LIB) not built, the simulator runs the Python firmware core"; fi

demo: $(STAMP) $(FW_LIB)
	$(BIN)/vtrack demo

test: $(STAMP) $(FW_LIB)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

bench: $(STAMP) $(FW_LIB)
	$(BIN)/vtrack bench

perf: $(STAMP) $(FW_LIB)
	$(BIN)/vtrack bench --perf

# Regenerate the lock file from pyproject.toml (developers only; commit the result).
lock:
	rm -rf .lockenv && $(PYTHON) -m venv .lockenv
	.lockenv/bin/python -m pip install --quiet --disable-pip-version-check ".[dev]" setuptools wheel
	.lockenv/bin/python -m pip freeze --exclude vtrack > requirements.lock
	rm -rf .lockenv

clean:
	rm -rf $(VENV) build *.egg-info
