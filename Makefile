# The two commands of the README do all the set-up on a fresh clone:
#   make demo   — the simulated FR3 tabletop in the browser (http://127.0.0.1:8080)
#   make test   — lint + the whole test suite
# GPU users: make TORCH="torch==2.13.0 --index-url <PyTorch's CUDA wheel index>" EXTRAS=dev,gpu
PYTHON ?= python3
VENV   ?= .venv
# A CPU build of torch: a plain "torch" would pull a multi-GB CUDA build onto CPU machines.
TORCH  ?= torch==2.13.0
EXTRAS ?= dev,text
# Every other dependency is pinned to what CI tested: scripts/constraints.txt (make lock).
LOCK   := scripts/constraints.txt
PIP    := pip==26.3.1
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.graspsplats-installed
# numba's kernels compiled into its cache (__pycache__ beside them): redone when one changes.
KERNELS := splat/raster/numba_backend.py grasp/kernels.py
WARM   := $(VENV)/.graspsplats-numba-warm
export MUJOCO_GL ?= egl

.PHONY: demo test lint format bench setup lock system-deps system-deps-browser clean

demo: $(WARM) system-deps
	$(BIN)/graspsplats demo

test: $(STAMP) system-deps-browser
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest

# The two-browser operator flow (headless Chromium) alone; make test runs it too.
test-e2e: $(STAMP) system-deps-browser
	$(BIN)/pytest -m e2e

setup: $(WARM)

$(STAMP): pyproject.toml Makefile $(LOCK)
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 10), "GraspSplats needs Python >= 3.10"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q $(PIP)
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -c $(LOCK) -e ".[$(EXTRAS)]"
	touch $(STAMP)

# A fresh clone compiles the kernels here (~50 s of CPU), with a line per stage, not
# silently inside the first demo's build.
$(WARM): $(STAMP) $(KERNELS)
	$(BIN)/python -m app.warmup
	touch $(WARM)

# Re-pin on purpose: the newest versions pyproject.toml allows, resolved in a fresh
# environment, become constraints.txt; commit it only after make test passes with it.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install -q $(PIP)
	.venv-lock/bin/python -m pip install -q $(TORCH)
	.venv-lock/bin/python -m pip install -q -e ".[$(EXTRAS)]"
	{ sed -n '1,2p' $(LOCK); .venv-lock/bin/python -m pip freeze --exclude-editable | grep -v '^torch=='; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK)
	rm -rf .venv-lock
	@echo "wrote $(LOCK): run make test, then commit it"

system-deps:
	@bash scripts/system-deps.sh

system-deps-browser:
	@bash scripts/system-deps.sh --browser

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: $(WARM) system-deps
	$(BIN)/graspsplats bench capture
	$(BIN)/graspsplats bench raster
	$(BIN)/graspsplats bench build
	$(BIN)/graspsplats bench grasp

clean:
	rm -rf $(VENV) bench-results .pytest_cache .ruff_cache *.egg-info
