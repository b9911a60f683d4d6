# Quickstart targets. Each creates .venv (if missing) and installs what it needs.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench train lint docs docs-serve clean

$(STAMP): pyproject.toml constraints.txt
	$(PY) -m venv $(VENV)
	# torch first, pinned: the CPU build on this machine's disk
	$(BIN)/pip install -q -c constraints.txt torch
	$(BIN)/pip install -q -c constraints.txt -e ".[rl,zoo,dev]"
	touch $(STAMP)

demo: $(STAMP)          ## the main job
	$(BIN)/python -m torchdyn_arm.demo

test: $(STAMP)          ## the whole test suite (float64)
	$(BIN)/python -m pytest -q --durations=15  # the slowest tests, for the CI log

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_integrators.py
	$(BIN)/python benchmarks/bench_envs.py
	$(BIN)/python benchmarks/bench_floating.py
	$(BIN)/python benchmarks/bench_compile.py

train: $(STAMP)         ## the main job: SAC swing-up on the forced double pendulum (writes runs/sac_full/)
	$(BIN)/python -m train.sac

docs: $(STAMP)          ## the docs site, strict (a warning fails): docs/_build/html/index.html
	$(BIN)/sphinx-build -W -n --keep-going -q -b html docs docs/_build/html

docs-serve: docs
	$(BIN)/python -m http.server -d docs/_build/html 8000

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache docs/_build
