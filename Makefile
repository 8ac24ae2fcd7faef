# perch-jax: two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test bench bench-quick lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]" -e clients/python
	touch $(STAMP)

demo: install
	$(BIN)/perch-jax demo --out demo-out

test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/perch-jax bench

bench-quick: install
	$(BIN)/perch-jax bench --quick

lint: install
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) demo-out .pytest_cache
