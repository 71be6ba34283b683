# hfnav: `make demo`, `make test`. Each target installs what it needs first.
#   make demo       the runtime only (no test tools, no Ray), then one scenario
#   make test       the whole suite on every core (installs the dev extra: pytest, pytest-xdist, ruff,
#                   hypothesis, Ray)
#   make test-fast  the suite without the simulation-heavy tests marked slow
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
RUN_STAMP := $(VENV)/.installed-run
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: install install-dev demo test test-fast lint bench clean

install: $(RUN_STAMP)
install-dev: $(DEV_STAMP)

$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(DEV_STAMP): $(RUN_STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

demo: install
	$(BIN)/hfnav run scenarios/office.toml --out runs --force
	@echo "next: open runs/office_fields.png, or review the run with: $(BIN)/rerun runs/office.rrd"

test: install-dev
	$(BIN)/python -m pytest -q -n auto

test-fast: install-dev
	$(BIN)/python -m pytest -q -n auto -m "not slow"

lint: install-dev
	$(BIN)/ruff check planner sim tools tests
	$(BIN)/ruff format --check planner sim tools tests

bench: install
	$(BIN)/hfnav bench --out runs/bench.json

clean:
	rm -rf runs .pytest_cache
