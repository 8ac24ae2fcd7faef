# perch-jax: two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test serve bench bench-quick bench-estimation bench-tiles lint clean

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

# the HTTP service on 127.0.0.1:8000 (HOST=0.0.0.0 PORT=... to change; models under $PERCH_DATA_DIR)
serve: install
	$(BIN)/perch-jax serve --host $(or $(HOST),127.0.0.1) --port $(or $(PORT),8000)

bench: install
	$(BIN)/perch-jax bench

bench-quick: install
	$(BIN)/perch-jax bench --quick

# The estimation benchmark of BENCHMARKS.md (about 60 minutes on 2 cores; needs ../shared/ycbv):
# a warm process (20 other images estimated first, untimed), every method at the default w.
bench-estimation: install
	$(BIN)/perch-jax synth --out bench-out/synth30 --scenes 30 --models ycbv --seed 1
	$(BIN)/perch-jax synth --out bench-out/warm20 --scenes 20 --models ycbv --seed 2
	$(BIN)/python benchmarks/estimation.py --bop bench-out/synth30 --warmup bench-out/warm20 \
	  --method cperch,greedy,perch,bficp --out 'bench-out/{method}.csv' --json 'bench-out/{method}.json'

# Thesis Fig. 8.5 on 7x7 sliding tiles (about 18 minutes on one core).
bench-tiles: install
	$(BIN)/python benchmarks/sliding_tiles.py --n 7 --instances 20 --time 5 --steps 150

lint: install
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) demo-out bench-out .pytest_cache
