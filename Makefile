# hfnav: `make demo`, `make test`. Each target installs what it needs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: install
	$(BIN)/hfnav run scenarios/office.toml --out runs
	@echo "next: open runs/office_fields.png, or review the run with: $(BIN)/rerun runs/office.rrd"

test: install
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check planner sim tools tests
	$(BIN)/ruff format --check planner sim tools tests

bench: install
	$(BIN)/hfnav bench --out runs/bench.json

clean:
	rm -rf runs .pytest_cache
