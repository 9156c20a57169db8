# dse: the two commands of the README.
#   make evolve   set up (venv, package, Graphviz) and run the main job on the default world
#   make test     set up and run the whole test suite
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
COMPILED := $(VENV)/.compiled

.PHONY: setup evolve test test-fast bench lint typecheck clean ros2-peers docs

setup: $(STAMP) graphviz $(COMPILED)

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "dse needs $(PYTHON) (pybullet ships wheels for CPython 3.11 and older)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# PYTHONWARNINGS: setuptools' "Editable installation" notice (a layout with data packages mapped from
# worlds/ and templates/ gets its meta-path finder) is information, not a problem; everything else shows
$(STAMP): $(BIN)/python pyproject.toml
	PYTHONWARNINGS="ignore:Editable installation" $(BIN)/python -m pip install -q -e '.[test,ray,ros2]'
	@touch $(STAMP)

# the compiled core (Numba, cached in __pycache__), compiled at set-up rather than by the first run
# (dse_cli/backends/corecache.py, which prints its own progress line); again whenever its sources change
$(COMPILED): $(STAMP) $(wildcard dse_cli/*.py dse_cli/*/*.py)
	$(BIN)/python -m dse_cli.backends.worldproc
	@touch $(COMPILED)

# the real ROS 2 the interop tests talk to (tests/test_ros2_interop.py): rclpy with Fast DDS, ROS 2's
# default middleware, from the ros-<distro>-rclpy pip wheels, one virtual environment per distro beside
# dse's (they pin their own versions). Where they cannot be installed, the reason is kept in
# .venv-ros2/DISTRO.failed and those tests skip with it.
ROS2_DISTROS := kilted jazzy
ROS2_MSGS := sensor-msgs nav-msgs geometry-msgs std-msgs rosgraph-msgs
ros2-peers: $(foreach d,$(ROS2_DISTROS),.venv-ros2/$(d)/.installed)

.venv-ros2/%/.installed:
	@echo "installing ROS 2 $* (rclpy + Fast DDS wheels, ~30 s) as the interop tests' real peer"
	@mkdir -p .venv-ros2 && rm -f .venv-ros2/$*.failed
	@{ $(PYTHON) -m venv .venv-ros2/$* && .venv-ros2/$*/bin/python -m pip install -q "ros-$*-rclpy[fastrtps]" \
	    $(foreach m,$(ROS2_MSGS),ros-$*-$(m)) && .venv-ros2/$*/bin/python -c "import rclpy" && touch $@; \
	  } > .venv-ros2/$*.log 2>&1 || { tail -n 3 .venv-ros2/$*.log > .venv-ros2/$*.failed; \
	    echo "ROS 2 $* could not be installed (.venv-ros2/$*.log); its interop tests skip"; }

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

# the type check is a step of its own (not a test inside pytest: ~20 s of one core, cached in .mypy_cache)
# three pytest-xdist workers on two cores: the real-time ROS 2 drives, the Ray clusters and the docs'
# examples each run on one worker (their xdist groups, tests/conftest.py), mostly waiting on the wall
# clock, while the other two keep the cores busy with worlds; measured in docs/development.md
# Bytecode is cached for the run even where the environment turns it off (PYTHONDONTWRITEBYTECODE, set
# on some CI machines): the suite starts ~450 Python processes, and without the cache every one compiles
# dse's modules from source again (~0.06 s each) and every worker rewrites the test modules (collection
# 4.3 s instead of 1.8); __pycache__ is ignored by git
PYTEST = env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest
TEST_WORKERS ?= 3
test: setup ros2-peers typecheck docs
	$(PYTEST) tests -p no:cacheprovider -n $(TEST_WORKERS) --dist loadgroup

# the documentation site (docs/, mkdocs.yml): --strict fails on a broken link, anchor or missing
# picture; tests/test_docs.py runs every console example of README.md and docs/
docs: setup
	$(BIN)/mkdocs build --strict -d build/site

test-fast: setup
	$(PYTEST) tests -m "not sim and not slow and not ros2"

bench: setup
	$(BIN)/python tools/bench.py world
	$(BIN)/python tools/bench.py evolve
	$(BIN)/python tools/bench.py ray

lint: setup typecheck
	$(BIN)/ruff check dse_cli tests tools

typecheck: setup
	$(BIN)/mypy dse_cli

clean:
	rm -rf $(VENV) .venv-ros2 build *.egg-info
