# All set-up on a fresh machine: the first target that needs Python creates .venv with the
# pinned versions (requirements.txt + constraints.txt) and every later run reuses it.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

# The ros-jazzy wheels put share/ament_index under the venv prefix; ament_index look-ups
# (message definitions for bags, get_package_share_directory) need it on AMENT_PREFIX_PATH.
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export PYTHONPATH := $(abspath .)

.PHONY: demo test bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt -c constraints.txt
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m singularity_monitor demo

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build install log out
