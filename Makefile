# Fresh machine: `make demo` or `make test` sets up .venv (torch first), installs dugmr, then runs.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0
# Where torch comes from. Empty (default): pip's configured indexes (PyPI unless pip.conf says otherwise),
# which also works offline from a local mirror or cache. On Linux x86-64 PyPI's torch is the CUDA build
# (several GB with its nvidia-* wheels); for the CPU-only build: make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu
TORCH_INDEX ?=
STAMP := $(VENV)/.installed

.PHONY: setup demo demo-sim test test-busy test-slow lint typecheck bench clean

$(STAMP): pyproject.toml setup.py
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned, so that dugmr's `torch>=2.5` is already met (see TORCH_INDEX for which build)
	$(BIN)/pip install -q $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX)) $(TORCH)
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The main job: the whole DUGM-R chain (nominal PPO -> RVF data -> RVF -> thresholds -> recovery PPO ->
# evaluation) on experiment=quick, 8-18 minutes on 2 cores (CPU-dependent), in runs/pipeline/<date>/.
demo: $(STAMP)
	WANDB_MODE=offline $(BIN)/dugmr pipeline=dugm_r experiment=quick

# The simulator demo: one rendered episode (GIF) and the env speed table.
demo-sim: $(STAMP)
	WANDB_MODE=offline $(BIN)/dugmr stage=demo

# pytest's exit code is the recipe's: a failure (1), an interruption (2) or nothing collected (5, also set by
# tests/conftest.py when a filter deselects everything) fails make. PYTEST_ARGS: e.g. a test file or -x.
test: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The default suite on a loaded machine: BUSY processes spin (one per core of a 2-core machine) while it runs,
# so that nothing in it may depend on an idle CPU. The spinners are stopped however pytest ends (pass, failure,
# Ctrl-C: the traps), and pytest's exit code is returned (5, nothing collected, fails like any other).
BUSY ?= 2
test-busy: $(STAMP)
	@pids=""; \
	trap 'kill $$pids 2>/dev/null; wait $$pids 2>/dev/null' EXIT; \
	trap 'exit 130' INT; trap 'exit 143' TERM; trap 'exit 129' HUP; \
	for i in $$(seq $(BUSY)); do $(BIN)/python -c 'while True: pass' & pids="$$pids $$!"; done; \
	echo "test-busy: $(BUSY) spinning processes ($$pids)"; \
	$(BIN)/python -m pytest $(PYTEST_ARGS); rc=$$?; \
	exit $$rc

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
