# adit — the two commands of the README are the contract: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: venv demo test bench lint clean

# (Re)create the venv whenever pyproject.toml changes; editable install with the dev extras.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: venv
	$(BIN)/adit demo

lint: venv
	$(BIN)/ruff check messages services sim tests

test: venv lint
	$(BIN)/pytest

bench: venv
	$(BIN)/pytest tests/bench -s -q -o addopts=""

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
