# cinelens — set-up-and-go targets. Everything builds its own .venv from Python and pip alone.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
PIP    := $(PY) -m pip
# The CPU build of torch 2.13.0 lies on the development machines' disk; prefer it so pip
# does not fetch a multi-GB CUDA build. Elsewhere pip resolves the range in pyproject.toml.
TORCH_PIN ?= torch==2.13.0

.DEFAULT_GOAL := help
.PHONY: help demo test lint bench figures golden clean venv venv-dev

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 12

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "$(TORCH_PIN)" || echo "note: $(TORCH_PIN) unavailable; pip will resolve torch from pyproject.toml"

$(VENV)/.installed: $(BIN)/activate pyproject.toml
	$(PIP) install -q -e .
	@touch $@

$(VENV)/.installed-dev: $(BIN)/activate pyproject.toml
	$(PIP) install -q -e ".[dev]"
	@touch $@ $(VENV)/.installed

venv: $(VENV)/.installed        ## create .venv and install cinelens
venv-dev: $(VENV)/.installed-dev  ## create .venv and install cinelens with dev extras

demo: $(VENV)/.installed  ## run the main job on the bundled default
	$(BIN)/cinelens dof --criterion paper --focal-length 55 --f-stop 5.6,11,22 --focus 2000,980,550,290

test: $(VENV)/.installed-dev  ## run the whole test suite
	$(BIN)/python -m pytest -q

lint: $(VENV)/.installed-dev  ## ruff check and format check
	$(BIN)/ruff check cinelens tests bench
	$(BIN)/ruff format --check cinelens tests bench

bench: $(VENV)/.installed-dev  ## run the benchmarks; results go to docs/benchmarks.md
	$(BIN)/python -m bench $(ARGS)

clean:  ## remove caches and build output (keeps .venv)
	rm -rf .pytest_cache .ruff_cache .hypothesis build dist *.egg-info
	find . -name __pycache__ -prune -exec rm -rf {} +
