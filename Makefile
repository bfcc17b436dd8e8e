PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-fast lint format bench notebooks clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxquad simulate --controller both --out out/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q -n 2 --dist loadfile
	JAXQUAD_TEST_X64=0 $(BIN)/pytest -q tests/f32

test-fast: $(STAMP)
	$(BIN)/pytest -q -n 2 --dist loadfile -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/jaxquad bench --json out/bench.json

notebooks: $(STAMP)  # full size: executed copies with outputs -> out/notebooks/*.ipynb
	$(BIN)/python notebooks/execute.py --out out/notebooks

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
