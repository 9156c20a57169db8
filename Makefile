# dse: the two commands of the README.
#   make evolve   set up (venv, package, Graphviz) and run the main job on the default world
#   make test     set up and run the whole test suite
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
COMPILED := $(VENV)/.compiled

.PHONY: setup evolve test test-fast bench lint clean

setup: $(STAMP) graphviz $(COMPILED)

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "dse needs $(PYTHON) (pybullet ships wheels for CPython 3.11 and older)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e '.[test,ray,ros2]'
	@touch $(STAMP)

# the compiled core (Numba, cached in __pycache__), compiled at set-up rather than by the first run
# (dse_cli/corecache.py, which prints its own progress line); again whenever its sources change
$(COMPILED): $(STAMP) $(wildcard dse_cli/*.py dse_cli/sim/*.py)
	$(BIN)/python -m dse_cli.worldproc
	@touch $(COMPILED)

graphviz:
	@command -v dot >/dev/null 2>&1 || { \
	  echo "installing Debian's graphviz (the dot binary)"; \
	  if [ "$$(id -u)" = 0 ]; then SUDO=; else SUDO=sudo; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq graphviz >/dev/null; }

# the original's full default run (100 generations, population 30) on the default world; the number
# of world processes and bots per world changes the speed only, never the results
NUM_WORLDS ?= $(shell nproc 2>/dev/null || echo 2)
evolve: setup
	$(BIN)/dse evolve --num-worlds $(NUM_WORLDS) --num-bots 4

test: setup
	$(BIN)/python -m pytest tests -p no:cacheprovider

test-fast: setup
	$(BIN)/python -m pytest tests -m "not sim and not slow and not ros2"

bench: setup
	$(BIN)/python tools/bench.py world
	$(BIN)/python tools/bench.py evolve
	$(BIN)/python tools/bench.py ray

lint: setup
	$(BIN)/ruff check dse_cli tests tools

clean:
	rm -rf $(VENV) build *.egg-info
