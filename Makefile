# Fresh machine: `make demo` or `make test` sets up .venv (CPU torch first), installs dugmr, then runs.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: setup demo demo-sim test test-slow lint typecheck bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# The CPU build of torch first: a plain `torch` requirement could pull a multi-GB CUDA build.
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The main job: the whole DUGM-R chain (nominal PPO -> RVF data -> RVF -> thresholds -> recovery PPO ->
# evaluation) on experiment=quick, about 15 minutes on 2 cores, in runs/pipeline/<date>/.
demo: $(STAMP)
	WANDB_MODE=offline $(BIN)/dugmr pipeline=dugm_r experiment=quick

# The simulator demo: one rendered episode (GIF) and the env speed table.
demo-sim: $(STAMP)
	WANDB_MODE=offline $(BIN)/dugmr stage=demo

test: $(STAMP)
	$(BIN)/python -m pytest

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

lint: $(STAMP)
	$(BIN)/ruff check src tests scripts
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/pip install -q -e '.[bench]'
	$(BIN)/python scripts/bench_env.py --json runs/bench_env.json

clean:
	rm -rf $(VENV) runs outputs multirun .pytest_cache .mypy_cache .ruff_cache
