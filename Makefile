# Two commands for a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export DAGSTER_HOME := $(CURDIR)/.dagster

.PHONY: demo test ui venv lint bench clean-data

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade "pip>=24"
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

## demo: set up, generate the embedded sample batch if missing, materialise every asset, print a summary
demo: $(STAMP)
	$(BIN)/h2r demo

## test: set up and run the whole suite
test: $(STAMP)
	$(BIN)/python -m pytest -q h2r_pipeline_tests

## ui: the Dagster web UI on http://127.0.0.1:3000
ui: $(STAMP)
	$(BIN)/dagster dev -m h2r_pipeline.definitions -h 127.0.0.1 -p 3000

lint: $(STAMP)
	$(BIN)/ruff check h2r_pipeline h2r_pipeline_tests benchmarks

bench: $(STAMP)
	$(BIN)/python benchmarks/video_chain.py

clean-data:
	rm -rf data/warehouse data/artifacts data/h2r.duckdb data/h2r.duckdb.wal
