# All set-up on a fresh machine: the first target that needs Python creates the venv with the
# pinned versions and every later run reuses it. `make venv` / `make demo` install what the
# package needs to run (requirements.txt) and compile the margin kernels once (warm-up);
# `make test`, `make bench` and `make lint` add the tools (requirements-dev.txt). Both are
# pinned by constraints.txt.
#
# PY picks the Python version: `make test` runs on 3.11 in .venv, `make test PY=3.12` on 3.12
# in .venv-py312 (each version has its own venv; constraints.txt holds the pins of both).
PY     ?= 3.11
PYTHON ?= python$(PY)
VENV   ?= $(if $(filter 3.11,$(PY)),.venv,.venv-py$(subst .,,$(PY)))
BIN    := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
DEV    := $(VENV)/.installed-dev
# make test-stressed: the suite with this many busy processes beside it (a loaded machine)
STRESS ?= 2
# pyenv's shim runs pythonX.Y only while such a version is selected: select the newest
# installed X.Y for the venv's creation (empty, so no effect, without pyenv).
PYENV_SELECT = $(shell v=$$(pyenv versions --bare 2>/dev/null | grep -E '^$(subst .,\.,$(PY))\.[0-9]+$$' | tail -1); [ -n "$$v" ] && echo PYENV_VERSION=$$v)

# The ros-jazzy wheels put share/ament_index under the venv prefix; ament_index look-ups
# (message definitions for bags, get_package_share_directory) need it on AMENT_PREFIX_PATH.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONPATH := $(abspath .)

.PHONY: demo test test-stressed lint bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt
	$(PYENV_SELECT) $(PYTHON) -m venv $(VENV)
	$(BIN) -m pip install -q --disable-pip-version-check -r requirements.txt -c constraints.txt
	$(BIN) -m singularity_monitor warm-up
	touch $(STAMP)

$(DEV): $(STAMP) requirements-dev.txt
	$(BIN) -m pip install -q --disable-pip-version-check -r requirements-dev.txt -c constraints.txt
	touch $(DEV)

demo: $(STAMP)
	$(BIN) -m singularity_monitor demo

# Lint first (seconds), then the tests. Only `ruff check` (pyflakes, pycodestyle, import order,
# bugbear, pyupgrade) and mypy on the ROS-free core: the code keeps its aligned continuation
# lines, which `ruff format` would rewrite in 157 of 169 files (docs/design.md).
lint: $(DEV)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

test: lint
	$(BIN) -m pytest -q

# The suite as on a busy machine: $(STRESS) busy processes run beside it and are ended after,
# whatever the outcome (tests must not depend on the load: issue 19).
test-stressed: lint
	@pids=""; for i in $$(seq $(STRESS)); do $(BIN) -c "while 1: pass" & pids="$$pids $$!"; done; \
	trap 'kill $$pids 2>/dev/null' EXIT INT TERM; \
	echo "== $(STRESS) busy processes:$$pids"; \
	$(BIN) -m pytest -q

bench: $(DEV)
	for b in bench/bench_*.py; do $(BIN) $$b || exit 1; done

clean:
	rm -rf .venv .venv-py3* build install log out
