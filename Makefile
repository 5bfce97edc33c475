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
.PHONY: help demo test lint bench fuzz figures golden clean venv venv-dev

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

DEMO_SHOT ?= shots/focus_pull.usda
DEMO_RES  ?= 256x256
DEMO_OUT  ?= render/focus_pull

demo: $(VENV)/.installed  ## render the default shot (the focus pull) and print where the frames are
	$(BIN)/cinelens shot render $(DEMO_SHOT) --resolution $(DEMO_RES) -o $(DEMO_OUT) --overwrite

test: $(VENV)/.installed-dev  ## run the whole test suite
	$(BIN)/python -m pytest -q

lint: $(VENV)/.installed-dev  ## ruff check and format check
	$(BIN)/ruff check cinelens tests bench
	$(BIN)/ruff format --check cinelens tests bench

bench: $(VENV)/.installed-dev  ## run the benchmarks; results go to docs/benchmarks.md
	$(BIN)/python -m bench $(ARGS)

MINUTES ?= 10
fuzz: $(VENV)/.installed-dev  ## fuzz every command for MINUTES (default 10) in limited subprocesses; report: docs/fuzz.md
	$(BIN)/python -m tests.fuzz --minutes $(MINUTES) $(ARGS)

figures: $(VENV)/.installed-dev  ## the paper's Figures 11-13 and the validation against ray tracing (docs/)
	$(PY) docs/figures.py && $(PY) docs/validation.py

golden: $(VENV)/.installed-dev  ## render the references for review (contact sheet); ACCEPT=<token> writes tests/golden/
	$(BIN)/python -m tests.sequences $(if $(ACCEPT),accept $(ACCEPT),review)

clean:  ## remove caches and build output (keeps .venv)
	rm -rf .pytest_cache .ruff_cache .hypothesis build dist *.egg-info
	find . -name __pycache__ -prune -exec rm -rf {} +
