# The two commands of the README do all the set-up on a fresh clone:
#   make demo   — the simulated FR3 tabletop in the browser (http://127.0.0.1:8080)
#   make test   — lint + the whole test suite
# GPU users: make TORCH="torch==2.13.0 --index-url <PyTorch's CUDA wheel index>" EXTRAS=dev,gpu
PYTHON ?= python3
VENV   ?= .venv
# A CPU build of torch: a plain "torch" would pull a multi-GB CUDA build onto CPU machines.
TORCH  ?= torch==2.13.0
EXTRAS ?= dev,text
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.graspsplats-installed
export MUJOCO_GL ?= egl

.PHONY: demo test lint format bench setup system-deps system-deps-browser clean

demo: $(STAMP) system-deps
	$(BIN)/graspsplats demo

test: $(STAMP) system-deps-browser
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest

# The two-browser operator flow (headless Chromium) alone; make test runs it too.
test-e2e: $(STAMP) system-deps-browser
	$(BIN)/pytest -m e2e

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 10), "GraspSplats needs Python >= 3.10"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q $(TORCH)
	$(BIN)/python -m pip install -q -e ".[$(EXTRAS)]"
	touch $(STAMP)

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

bench: $(STAMP) system-deps
	$(BIN)/graspsplats bench capture
	$(BIN)/graspsplats bench raster
	$(BIN)/graspsplats bench build
	$(BIN)/graspsplats bench grasp

clean:
	rm -rf $(VENV) bench-results .pytest_cache .ruff_cache *.egg-info
